"""The lockstep time master and the run-side listener (log + recorder) on one bus object.

The master sends SYNC(k, t_k), then collects STEP_DONE(k) from every node. It never waits
forever: a node that does not acknowledge within `ack_timeout` seconds of wall time ends the run
with `LockstepError` naming the node and the step. Everything the master's bus receives, and the
SYNC frames it sends, go to the log (stamped with simulated time, so logs are reproducible) and
to the recorder that rebuilds the run from the frames.
"""

from __future__ import annotations

import time
from typing import Callable

import can

from hil.protocol.codec import Codec, FrameStatus, Receiver  # noqa: F401
from hil.errors import HilError
from hil.ports import yric

# Lockstep logs are stamped with simulated time from a fixed epoch, 2026-01-01 00:00:00 UTC, not
# from 0: the same run gives the same bytes every time, and tools that take a time near 0 for
# "no time yet" (can-utils' log2asc repeats its header for every frame of the first second,
# dated 1970) read them cleanly. Subtract it to get the simulated time (the SYNC frames carry it too).
LOCKSTEP_LOG_EPOCH = 1767225600.0
_OK = FrameStatus.OK


class LockstepError(HilError):
    pass


class BusObserver:
    """Logs and records every frame seen on a bus. `on_decoded(name, signals, t)` gets valid frames
    of our protocol; `listen(protocol, fold)` adds another protocol on the same bus (an inverter
    profile's), whose valid frames go to `fold(name, signals)`; frames are told apart by ID."""

    def __init__(self, codec, writer: can.Listener | None = None,
                 on_decoded: Callable[[str, dict, float], None] | None = None, channel: str | None = None) -> None:
        self.codec = codec
        self.channel = channel  # the channel name written to the log (None: as received)
        self.writer = writer
        self.on_decoded = on_decoded
        self.receiver = Receiver(codec)
        self.others: dict[tuple[int, bool], tuple[Receiver, Callable]] = {}
        self._other_receivers: list[Receiver] = []
        self.skip_ids: frozenset = frozenset()
        self.frames = 0
        self.now = 0.0

    def listen(self, protocol, fold: Callable[[str, dict], None]) -> None:
        rx = Receiver(protocol)
        self._other_receivers.append(rx)
        for key in protocol.frame_keys():
            self.others[key] = (rx, fold)

    @property
    def rejected(self) -> int:
        """Frames rejected by the checks, over every protocol observed."""
        return self.receiver.stats.total.rejected + sum(r.stats.total.rejected for r in self._other_receivers)

    @property
    def unknown(self) -> int:
        """Frames of an ID no observed protocol has."""
        return self.receiver.stats.unknown

    def observe(self, msg: can.Message, stamp: float | None) -> str | None:
        """Log, check and record one frame; returns its message name if accepted."""
        if stamp is not None and self.writer is not None:  # the log gets the frame as seen here
            # positional up to bitrate_switch (the order hil.protocol.codec checks at import)
            msg = can.Message(LOCKSTEP_LOG_EPOCH + stamp, msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                              msg.is_error_frame, self.channel or msg.channel, msg.dlc, msg.data, msg.is_fd, True,
                              msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
        self.frames += 1
        if self.writer is not None:
            self.writer.on_message_received(msg)
        if msg.arbitration_id in self.skip_ids and not msg.is_extended_id:
            return None  # lockstep acknowledgements: read by the master directly, not recorded
        if self.others:
            other = self.others.get((msg.arbitration_id, bool(msg.is_extended_id)))
            if other is not None:
                dec = other[0].feed(msg, self.now)
                if dec is not None:
                    other[1](dec.name, dec.signals)
                return None
        r = self.receiver._check(msg, self.now)  # Receiver.take without its call: every frame
        if r[0] is not _OK:
            return None
        name = r[1].name
        if self.on_decoded is not None:
            self.on_decoded(name, r[2], float(msg.timestamp if stamp is None else stamp))
        return name


class LockstepMaster:
    def __init__(self, bus: can.BusABC, codec: Codec, tick: float, nodes: tuple[str, ...],
                 observer: BusObserver, ack_timeout: float = 5.0) -> None:
        self.bus = bus
        self.codec = codec
        self.tick = tick
        self.nodes = tuple(nodes)
        self.observer = observer
        self.ack_timeout = ack_timeout
        self._ack_ids = {codec.frame_id(yric.ACK[n]): n for n in self.nodes}
        observer.skip_ids = frozenset(self._ack_ids)
        self.tx_frames = 0
        self.step = -1
        self._time_memo = (None, 0.0)  # (k, t_k) of the last `time_of`

    def time_of(self, k: int) -> float:
        """t_k = k * tick, rounded to the ns (the last one kept: SYNC, the collection and the
        floods of a step ask for the same k)."""
        memo = self._time_memo
        if memo[0] == k:
            return memo[1]
        t = round(k * self.tick, 9)
        self._time_memo = (k, t)
        return t

    def send_sync(self, k: int) -> None:
        self.step = k
        t = self.time_of(k)
        self.observer.now = t
        msg = self.codec.encode(yric.SYNC, yric.sync_signals(k, t), timestamp=t)
        self.bus.send(msg)
        self.tx_frames += 1
        self.observer.observe(msg, t)

    def send_end(self) -> None:
        """The end-of-run SYNC: nodes in other processes shut down and exit."""
        t = self.time_of(self.step + 1)
        msg = self.codec.encode(yric.SYNC, yric.sync_signals(yric.END_STEP, t), timestamp=t)
        self.bus.send(msg)
        self.tx_frames += 1
        self.observer.observe(msg, t)

    def collect(self, k: int, timeout: float | None = None) -> None:
        """Read the bus until every node has acknowledged step k (or time out with a clear error)."""
        pending = set(self.nodes)
        t = self.time_of(k)
        timeout = self.ack_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        recv = self.bus.recv
        queued = getattr(self.bus, "pending", None)  # a `local` bus's receive queue (hil.buses.localbus)
        observe = self.observer.observe
        ack_ids = self._ack_ids
        # STEP_DONE(k)'s payload (DBC: StepCounter 0|32@1+, the whole 4 bytes): compared as bytes
        done = yric.ack_frame_data(k) if 0 <= k <= yric.END_STEP else None
        while pending:
            # what is queued already (in one process: everything), no clock read
            if queued is not None:
                msg = queued.popleft() if queued else None
            else:
                msg = recv(0.0)
            if msg is None:
                msg = recv(max(0.0, deadline - time.monotonic()))
            if msg is None:
                if time.monotonic() >= deadline:
                    names = ", ".join(sorted(pending))
                    raise LockstepError(
                        f"lockstep: node(s) {names} did not acknowledge step {k} (t = {t:.3f} s) "
                        f"within {timeout:g} s; run stopped")
                continue
            observe(msg, t)
            node = ack_ids.get(msg.arbitration_id)
            if node is not None and node in pending and msg.data == done:
                pending.discard(node)

    def drain(self, stamp: float | None) -> None:
        """Observe whatever is left on the bus now (end of run, or real-time mode)."""
        while True:
            msg = self.bus.recv(0.0)
            if msg is None:
                return
            self.observer.observe(msg, stamp)
