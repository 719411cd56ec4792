"""The node base class and the two ways of keeping time.

Lockstep (in the manner of CANopen SYNC): a time master sends SYNC(k, t_k); every node, on
receiving it, takes the frames that arrived before it (sent during step k-1), runs its step at
t_k, sends that step's frames and then STEP_DONE(k). The master sends SYNC(k+1) only when every
node has acknowledged k. Because a CAN bus delivers frames in order, a node's step-k frames reach
every other node before SYNC(k+1): each hop costs exactly one step, whatever the transport and
however slow a node is, so the run is deterministic in one process or across processes.

Real time: every node ticks on the wall clock against absolute deadlines (t0 + k*tick); late
ticks and missed ticks are counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import can

from hil.protocol.channel import Channel
from hil.protocol.codec import FrameStatus, Protocol
from hil.ports import yric


_OK = FrameStatus.OK


@dataclass
class NodeStats:
    tx_frames: int = 0
    rx_frames: int = 0
    steps: int = 0
    tx_errors: int = 0
    late_ticks: int = 0
    missed_ticks: int = 0
    max_lateness_s: float = 0.0
    lateness: list = field(default_factory=list)


class Node:
    """A CAN node. Subclasses set `name` (the DBC node) and `rx` (message names of our protocol
    listened to), implement `on_frame(name, signals, now)` and `step(now, dt)`, and add a channel
    for any other protocol they speak (`speak(...)`); `send(name, signals[, channel])` transmits.

    `self.own` is the channel of our protocol on `bus`. Every channel's frames are routed by
    (frame ID, extended) to its receiver and callback; a channel on another bus (a bench: the
    inverters' bus) is drained with the node's bus (real time only).

    The public API the drivers (`hil.loop.drivers`) and replay use: `service` (lockstep: frames up to
    the next SYNC, the step, STEP_DONE), `drain` + `run_step` (real time), `receive(frame)`,
    `acknowledge`, `listened_ids`, `shutdown`, `summary`.
    """

    name = "NODE"
    rx: tuple[str, ...] = ()
    # The last SYNC payload parsed and what it gave, (payload bytes, (k, t) or None): every node
    # of a process reads the same SYNC (a pure function of the bytes, as MessageSpec.check_memo)
    _sync_memo: tuple = (None, None)
    _ack_memo: tuple = (None, b"")  # (k, STEP_DONE(k) payload): `acknowledge`

    def __init__(self, bus: can.BusABC, tick: float, *, lockstep: bool = True, protocol: Protocol | None = None,
                 stale_multiple: float = 5.0, max_consecutive_errors: int = 5) -> None:
        self.bus = bus
        self.tick = tick
        self.lockstep = lockstep
        self._rx_opts = dict(stale_multiple=stale_multiple, max_consecutive_errors=max_consecutive_errors, tick=tick)
        self.channels: list[Channel] = []
        # per bus: frame ID -> (receiver, callback, message name, rejected too); standard and extended apart
        self._tables: dict[int, tuple[dict, dict]] = {}
        self.buses: list[can.BusABC] = []
        protocol = protocol if protocol is not None else Protocol.of()  # ours: classic or CAN FD
        self.own = self.speak(protocol, tuple(self.rx) + ((yric.SYNC,) if lockstep else ()), self.on_frame)
        self.receiver = self.own.receiver
        self._ids, self._ext_ids = self._tables[id(bus)]
        self._sync_id = protocol.frame_id(yric.SYNC)
        self._ack_id = protocol.frame_id(yric.ACK[self.name]) if self.name in yric.ACK else None
        ack = protocol.spec(yric.ACK[self.name]) if self.name in yric.ACK else None
        self._ack_fd = (ack.fd, ack.brs) if ack is not None else (False, False)  # an FD frame in the FD protocol
        self.now = 0.0
        self.step_index = -1
        self.stats = NodeStats()
        self._cycles = {}
        self.stopped = False
        self.ended = False  # the master sent the end-of-run SYNC
        self.last_sync_wall = time.monotonic()
        # the bus's receive queue, where it offers it (`local`): lockstep frames taken without a
        # recv() call each
        self._pending = getattr(bus, "pending", None)

    def speak(self, protocol, listen, on_frame, *, bus: can.BusABC | None = None, rejected_too=()) -> Channel:
        """Add a channel: `protocol` on `bus` (default the node's bus), the messages `listen`ed to
        going to `on_frame`. Returns it (send through it with `send(name, signals, channel)`)."""
        bus = self.bus if bus is None else bus
        if bus is not self.bus and self.lockstep:
            raise ValueError("a separate bus works in real time only (lockstep orders frames on one bus)")
        ch = Channel(bus, protocol, listen, on_frame, rejected_too=rejected_too, **self._rx_opts)
        self.channels.append(ch)
        if id(bus) not in self._tables:
            self._tables[id(bus)] = ({}, {})
            self.buses.append(bus)
        std, ext = self._tables[id(bus)]
        for (fid, extended), entry in ch.routes().items():
            (ext if extended else std)[fid] = entry
        # Receive only our frames (the kernel filters on SocketCAN, `local` at delivery).
        self._set_filters(bus, [f for c in self.channels if c.bus is bus for f in c.filters()])
        return ch

    def listened_ids(self) -> frozenset:
        """(frame ID, extended) of every frame this node takes (SYNC too, in lockstep)."""
        return frozenset((fid, extended) for std, ext in self._tables.values()
                         for extended, table in ((False, std), (True, ext)) for fid in table)

    @staticmethod
    def _set_filters(bus: can.BusABC, filters: list) -> None:
        # Only where the filtering happens below python-can (the kernel for SocketCAN, delivery for
        # `local`): with python-can's software filtering, `recv(0)` returns None after a filtered-out
        # frame even when more frames wait, which would stall a lockstep node (measured on `virtual`).
        real = bus
        while hasattr(real, "inner"):  # a wrapper (hil.buses.faults.FaultyBus) passes filters to its bus
            real = real.inner
        if type(real).__name__ not in ("SocketcanBus", "LocalBus"):
            return
        try:
            bus.set_filters(filters)
        except (NotImplementedError, can.CanError):
            pass

    # -- scheduling of this node's cyclic messages, on the step grid ---------------------------
    def every(self, name: str, period: float | None = None, channel: Channel | None = None) -> None:
        """Send `name` every `period` (default its cycle time in the channel's protocol, default
        our own), as a multiple of the tick."""
        protocol = (self.own if channel is None else channel).protocol
        period = period if period is not None else (protocol.cycle_time(name) or self.tick)
        self._cycles[name] = max(1, round(period / self.tick))

    def due(self, name: str) -> bool:
        n = self._cycles.get(name, 1)
        return self.step_index % n == 0

    # -- transmit ---------------------------------------------------------------------------
    def send(self, name: str, signals: dict, channel: Channel | None = None) -> None:
        """A frame of `name` through `channel` (default our protocol's): counter and CRC from the
        channel's encoder, values limited to the DBC range (counted: a node never stops on a
        value), onto the channel's bus."""
        ch = self.own if channel is None else channel
        msg = ch.encoder.encode(name, signals, clamp=True, timestamp=self.now)
        try:  # `_transmit` inline: every frame of a node passes here
            ch.bus.send(msg)
            self.stats.tx_frames += 1
        except can.CanError:
            self.stats.tx_errors += 1

    def _transmit(self, msg: can.Message, bus: can.BusABC | None = None) -> None:
        try:
            (self.bus if bus is None else bus).send(msg)
            self.stats.tx_frames += 1
        except can.CanError:
            self.stats.tx_errors += 1

    # -- receive ----------------------------------------------------------------------------
    def receive(self, msg: can.Message) -> int | None:
        """Take one frame of the node's bus; returns the SYNC step index if it was a SYNC."""
        return self._handle(msg)

    def _handle(self, msg: can.Message, tables: tuple | None = None) -> int | None:
        """Feed one frame (`tables`: the routes of the bus it came from, default the node's bus);
        returns the SYNC step index if it was a SYNC."""
        self.stats.rx_frames += 1
        if msg.arbitration_id == self._sync_id and not msg.is_extended_id:
            # SYNC has a fixed layout and no E2E (event frame from the time master): parsed here
            # directly, it is the one frame every node reads every step.
            data = msg.data
            memo = Node._sync_memo
            if memo[0] == data:  # the SYNC payload the node before this one read
                sync = memo[1]
            else:
                sync = yric.parse_sync(data)
                Node._sync_memo = (bytes(data), sync)
            if sync is None:
                self.receiver.check(msg, self.now)  # counted as a length error
                return None
            self._sync_time = sync[1]
            return sync[0]
        if tables is None:
            entry = (self._ext_ids if msg.is_extended_id else self._ids).get(msg.arbitration_id)
        else:
            entry = tables[1 if msg.is_extended_id else 0].get(msg.arbitration_id)
        if entry is None:
            self.receiver.check(msg, self.now)  # counts unknown / ignored
            return None
        receiver, cb, name, rejected_too = entry
        r = receiver._check(msg, self.now)  # Receiver.accept without its call: every frame passes here
        if r[0] is _OK:
            cb(name, r[2], self.now)
        elif rejected_too:
            cb(name, None, self.now)
        return None

    def drain(self) -> None:
        """Real time: take every frame waiting now, on every bus of the node's channels."""
        for bus in self.buses:
            tables = self._tables[id(bus)]
            while True:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                self._handle(msg, tables)

    def service(self, timeout: float = 0.0) -> bool:
        """Lockstep: read frames up to the next SYNC; on SYNC run the step and acknowledge it.

        Frames after the SYNC stay queued for the next step. Returns True if a step ran.
        """
        deadline = None
        recv = self.bus.recv
        handle = self._handle
        pending = self._pending if timeout <= 0.0 else None
        while True:
            if pending is not None:  # recv(0) without the call
                if not pending:
                    return False
                msg = pending.popleft()
            else:
                wait = 0.0
                if timeout > 0.0:
                    if deadline is None:
                        deadline = time.monotonic() + timeout
                    wait = max(0.0, deadline - time.monotonic())
                msg = recv(wait)
                if msg is None:
                    return False
            k = handle(msg)
            if k is not None:
                self.last_sync_wall = time.monotonic()
                if k == yric.END_STEP:
                    self.ended = True
                    return False
                self.run_step(k, self._sync_time)
                self.acknowledge(k)
                return True

    def acknowledge(self, k: int) -> None:
        """STEP_DONE(k): fixed layout, no E2E, so built directly (it is sent by every node every step)."""
        # positional, in the order hil.protocol.codec checks at import (keyword matching is a
        # third of the constructor): timestamp, id, extended, remote, error, channel, dlc, data,
        # is_fd, is_rx, bitrate_switch
        fd, brs = self._ack_fd
        memo = Node._ack_memo  # STEP_DONE(k)'s payload, as the node before this one made it
        if memo[0] != k:
            memo = Node._ack_memo = (k, yric.ack_frame_data(k))
        msg = can.Message(self.now, self._ack_id, False, False, False, None, None, memo[1], fd, True, brs)
        try:  # `_transmit` inline, as in `send`
            self.bus.send(msg)
            self.stats.tx_frames += 1
        except can.CanError:
            self.stats.tx_errors += 1

    def run_step(self, k: int, now: float) -> None:
        self.step_index = k
        self.now = now
        self.step(now, self.tick)
        self.stats.steps += 1

    # -- to implement -----------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, now: float) -> None:  # pragma: no cover
        pass

    def step(self, now: float, dt: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def shutdown(self) -> None:
        """Called once at the end (normal or not). Inverters go to zero torque here."""
        self.stopped = True

    def saturated(self) -> dict[str, int]:
        """"MESSAGE.Signal" -> frames in which the value was limited to the signal's DBC range
        (counted by the encoders only when a value is actually clamped)."""
        out: dict[str, int] = {}
        for enc in {id(ch.encoder): ch.encoder for ch in self.channels}.values():
            for (msg, sig), n in enc.clamped.items():
                key = f"{msg}.{sig}"
                out[key] = out.get(key, 0) + n
        return out

    def summary(self) -> dict:
        totals = [ch.receiver.stats.total for ch in self.channels]
        rejected = sum(t.rejected for t in totals)
        return {
            "saturated": self.saturated(),
            "node": self.name,
            "tx_frames": self.stats.tx_frames,
            "rx_frames": self.stats.rx_frames,
            "steps": self.stats.steps,
            "e2e_rejected": rejected,
            "lost_frames": sum(t.lost for t in totals),  # missing inside accepted counter jumps
            "late_ticks": self.stats.late_ticks,
            "missed_ticks": self.stats.missed_ticks,
        }
