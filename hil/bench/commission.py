"""Commissioning: one wheel at a time, a small torque step, checked against what the wheel did
(the `hil bench commission` command is `hil.cli.bench`; `Commission(CommissionConfig(...)).run()`).

    hil bench commission --profile PROFILE.toml --bus SPEC --arm [--dry-run] [--step-fraction F]
                         [--step-s S] [--wheel-inertia J] [--no-direction-check] [--log FILE]

Before a closed-loop `hil bench --arm`, the profile must have shown on the real installation
that each wheel's command reaches that wheel, with the right sign and scale. The run is a bench
run (`hil.bench.runtime.Bench`: the same bench bus and bridge, log, real-time driver, `CommandGate` and
limits, start-up and shutdown sequences, stops on signals, missed deadlines and lost feedback);
only the controller is replaced by `StepSchedule`:

    for each wheel FL, FR, RL, RR:   zero 0.2 s | +T for step_s | zero 0.3 s | -T for step_s | zero 0.3 s

with T = `step_fraction` x the profile's peak torque (default 5 %, 0.5 s), every other wheel at
zero. The negative step is there because a profile can be right for positive torque only: a
torque signal declared unsigned in a DBC, a wrong offset (signal = T * scale + offset), or a
sign applied to the command but not to the feedback show only as an asymmetry between the two
steps; it also brings the wheel back to rest before the next one.

The steps begin once every wheel reports ENABLED without a fault; a wheel that stops doing so
stops the run (zero torque, then the shutdown sequence), as lost feedback does.

The checks per wheel and step (`evaluate`), each against something the profile does not decide:

- scale: the reported torque (torque feedback, or current x the torque constant), averaged over
  the second half of the step, within `TORQUE_TOL` (20 %) of the commanded torque and of its sign
  (not checked where the device reports neither: the row says "model");
- speed: the reported speed change over the step and the zero after it against the change the
  stand's inertia gives, dω = ∫T dt / J (T the torque the gate let through, J `wheel_inertia`,
  default 1.2 kg*m^2: wheel, tyre and hub-motor rotor), within `SPEED_BAND` (0.6..1.4: the
  bearing drag and a stand's true inertia are known roughly; a wrong speed unit, r/min for rad/s,
  is a factor 9.5, a wrong torque scale a factor 2 or more);
- mapping: every other wheel stayed still (its speed changed by less than `STILL_FRACTION`, 10 %,
  of the stepped wheel's expected change), in the profile's feedback and on the stand;
- in a dry run, the stand's own measured speed change in the same band: the torque that really
  reached the wheel (a profile's wrong torque scale can hide behind a matching feedback scale);
- direction, in the vehicle's convention (positive: forward), from a witness independent of
  the profile. A flipped `sign` flips both the command and the feedback through the profile, so
  the profile's own feedback cannot show it. In a dry run the witness is the commissioning stand
  (`sim_ecu.stand.WheelStand.wheel_speed()`: the installation's truth); on a real bench the
  operator, asked on the terminal after each wheel ("did wheel FL turn forward, then back, and
  no other wheel? [y/N]", zero torque while the question waits), or nobody (`direction_check`
  False: the row says "direction not observed").

In a dry run the simulated inverters (`hil.simdevices.simulated_inverters`) speak `sim_profile`
(default: the profile under test; give the device's known-good profile to rehearse an edited
copy against the device as it is) and turn the wheels of a `WheelStand`.

The refusals of an `--arm` (`Bench.check_arming`): commissioning drives torque, so a device
whose own watchdog the profile does not declare active is refused here too; the commissioning
record is of course not required.

A pass is recorded (`record_result`) in `$XDG_STATE_HOME/yric-hil/commissioning.json`: the
profile's name, the SHA-256 of its TOML and its DBC, the bus (`interface:channel`) and bit rate,
the date, dry run or not, and the table. A closed-loop `hil bench --arm` looks for a real (not
dry-run) pass of the same digests on the same bus (`commissioning_refusal`). A failed run on the
same profile and bus removes an earlier pass.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from hil import validate
from hil.bench.records import (  # noqa: F401 (re-exported: the record's functions lived here)
    STATE_FILE, bus_key, commissioning_refusal, digests, find_pass, load_records, record_path, record_result,
    state_dir)
from hil.bench.runtime import Bench, BenchConfig, BenchResult
from hil.bench.commission_defaults import STEP_FRACTION, STEP_S, WHEEL_INERTIA
from hil.errors import HilError
from hil.nodes.controller_node import ZERO, ControllerNode

SETTLE_S = 0.2  # s of zero torque before a wheel's first step
COAST_S = 0.3  # s of zero torque after each step (the speed change is measured to its end)
TORQUE_TOL = 0.2  # reported torque within +/- 20 % of the commanded
SPEED_BAND = (0.6, 1.4)  # measured / expected speed change
STILL_FRACTION = 0.1  # another wheel "stayed still": changed less than this x the expected change
TURNED_FRACTION = 0.2  # on the stand, the stepped wheel "turned": at least this x the expected change
WHEEL_NAMES = {"FL": "front left", "FR": "front right", "RL": "rear left", "RR": "rear right"}


# -- the torque steps ------------------------------------------------------------------------
@dataclass
class Segment:
    wheel: int
    name: str  # settle, +, coast+, -, coast-
    torque: float  # N*m requested on `wheel` (before the gate)
    t0: float  # bench clock, s
    t1: float | None = None  # None: the run stopped inside it


class StepSchedule:
    """The torque requests of commissioning, one command period at a time (`torques(now)`):
    one wheel at a time, the others zero, the segments above. After a wheel's last segment,
    `ask(wheel index)` (if given) runs in a thread and the torques stay zero until it answers
    (True/False/None); its answer is kept in `answers`. `events`: (time, text) to print."""

    def __init__(self, torque: float, step_s: float, names, *, ask=None, wheels=(0, 1, 2, 3),
                 settle: float = SETTLE_S, coast: float = COAST_S) -> None:
        self.torque = float(torque)
        self.plan = (("settle", settle, 0.0), ("+", step_s, 1.0), ("coast+", coast, 0.0),
                     ("-", step_s, -1.0), ("coast-", coast, 0.0))
        self.names = tuple(names)
        self.wheels = tuple(wheels)
        self.ask = ask
        self.segments: list[Segment] = []
        self.answers: dict[int, bool | None] = {}
        self.events: list[tuple[float, str]] = []
        self.done = not self.wheels
        self._w = 0
        self._j = 0
        self._t: float | None = None
        self._thread: threading.Thread | None = None
        self._answer: bool | None = None

    def _ask(self, wheel: int) -> None:
        try:
            self._answer = self.ask(wheel)
        except Exception:  # a closed terminal: no answer, which fails the row
            self._answer = False

    def torques(self, now: float) -> tuple[float, float, float, float]:
        while not self.done:
            w = self.wheels[self._w]
            if self._j < len(self.plan):
                name, dur, sign = self.plan[self._j]
                if self._t is None:
                    self._t = now
                    self.segments.append(Segment(w, name, sign * self.torque, now))
                    if sign:
                        self.events.append((now, f"{self.names[w]}: {sign * self.torque:+.4g} N*m for {dur:g} s "
                                                 f"(the {WHEEL_NAMES.get(self.names[w], self.names[w])} wheel should "
                                                 f"turn {'forward' if sign > 0 else 'back'})"))
                if now - self._t < dur - 1e-9:
                    out = [0.0, 0.0, 0.0, 0.0]
                    out[w] = sign * self.torque
                    return tuple(out)
                self.segments[-1].t1 = now
                self._j += 1
                self._t = None
                continue
            if self.ask is not None:  # the operator's answer, zero torque meanwhile
                if self._thread is None:
                    self._answer = None
                    self._thread = threading.Thread(target=self._ask, args=(w,), daemon=True)
                    self._thread.start()
                    self.events.append((now, f"{self.names[w]}: zero torque, waiting for the operator's answer"))
                    return ZERO
                if self._thread.is_alive():
                    return ZERO
                self.answers[w] = self._answer
                self._thread = None
            self._w += 1
            self._j = 0
            if self._w >= len(self.wheels):
                self.done = True
        return ZERO


def terminal_question(names, stdin=None, prompt_to=None):
    """The operator's question per wheel on a terminal: True for y/yes, else False."""
    def ask(wheel: int) -> bool:
        i = stdin if stdin is not None else sys.stdin
        o = prompt_to if prompt_to is not None else sys.stderr
        w = names[wheel]
        print(f"commission: did wheel {w} ({WHEEL_NAMES.get(w, w)}) turn forward, then back, and no other wheel? [y/N] ",
              end="", file=o, flush=True)
        return i.readline().strip().lower() in ("y", "yes")
    return ask


@dataclass
class Sample:
    t: float  # bench clock, s (one command period)
    sent: tuple  # N*m, what the gate let through, per wheel
    torque: tuple  # N*m, reported (vehicle convention, through the profile)
    speed: tuple  # rad/s, reported
    valid: tuple  # feedback valid per wheel
    stand: tuple | None  # rad/s, the stand's own wheel speed sensor (dry run), vehicle frame


class CommissionNode(ControllerNode):
    """The controller node with `StepSchedule` in place of the controller: the same start-up
    and shutdown sequences, the same `CommandGate`, the same feedback supervision. Records one
    `Sample` per command period once the start-up completed."""

    def __init__(self, *args, schedule: StepSchedule, stand=None, **kw) -> None:
        super().__init__(*args, **kw)
        self.schedule = schedule
        self.stand = stand
        self.samples: list[Sample] = []
        self.steps_started = False

    def step(self, now: float, dt: float) -> None:
        if not self.due(self._cmd0):
            return
        torques = ZERO
        if self.phase == "running":
            # Any doubt, zero torque: the steps begin once every wheel reports ENABLED without a
            # fault; a wheel that stops doing so afterwards stops the run.
            avail = self._wheel_available()
            if all(avail):
                self.steps_started = True
                torques = self.schedule.torques(now)
            elif self.steps_started:
                bad = ", ".join(f"{w.wheel} ({fb.state}, faults {fb.faults:#x})"
                                for w, fb, ok in zip(self.port.wheels, self.feedback, avail) if not ok)
                self.trip(f"{bad} not available during the torque steps")
                return
        self._command_cycle(now, torques)
        if self.started_at is not None and self.phase == "running":
            fb = self.feedback
            self.samples.append(Sample(now, tuple(self.sent_torques), tuple(f.torque for f in fb),
                                       tuple(f.speed for f in fb), tuple(self.feedback_valid()),
                                       self.stand.wheel_speed() if self.stand is not None else None))


# -- the checks ------------------------------------------------------------------------------
@dataclass
class StepCheck:
    commanded: float  # N*m
    reported: float | None  # N*m, mean over the second half of the step; None: not measured
    speed_change: float  # rad/s, reported, over the step and the zero after it
    expected: float  # rad/s, the integral of the sent torque over J
    stand_change: float | None  # rad/s, the stand's (dry run)


@dataclass
class WheelRow:
    wheel: str
    steps: list = field(default_factory=list)  # StepCheck for + and -
    torque_source: str = "torque"
    direction: str = "not run"
    mapping: str = "not run"
    passed: bool = False
    reasons: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def _sign(x: float) -> int:
    return (x > 0) - (x < 0)


def _fmt_pair(a, b, fmt="+.3g") -> str:
    return " / ".join("-" if v is None else format(v, fmt) for v in (a, b))


def evaluate(samples: list[Sample], segments: list[Segment], names, *, period: float, wheel_inertia: float,
             torque_measured, torque_sources, witness: str, answers: dict | None = None) -> list[WheelRow]:
    """One row per wheel from the samples of a commissioning run (see the module docstring).
    `witness`: "stand" (the samples carry the stand's speeds), "operator" (`answers`) or "none"."""
    answers = answers or {}
    rows = []
    for w, name in enumerate(names):
        row = WheelRow(wheel=name, torque_source=torque_sources[w])
        segs = {s.name: s for s in segments if s.wheel == w}
        if not all(k in segs and segs[k].t1 is not None for k in ("settle", "+", "coast+", "-", "coast-")):
            row.reasons.append("not run to the end (the run stopped)")
            rows.append(row)
            continue
        window = [s for s in samples if segs["settle"].t0 <= s.t <= segs["coast-"].t1]
        if any(not s.valid[w] for s in window):
            row.reasons.append(f"the feedback of {name} was not valid during its steps")
        others = [o for o in range(len(names)) if o != w]
        moved, stand_moved = {}, {}
        turned = True
        for key, coast in (("+", "coast+"), ("-", "coast-")):
            seg, end = segs[key], segs[coast].t1
            part = [s for s in samples if seg.t0 <= s.t <= end]
            plateau = [s for s in part if seg.t0 + 0.5 * (seg.t1 - seg.t0) <= s.t < seg.t1]
            if len(part) < 2 or not plateau:
                row.reasons.append(f"too few samples in the {key} step")
                continue
            expected = sum(s.sent[w] for s in part if s.t < end) * period / wheel_inertia
            step = _step_check(row, w, seg.torque, part, plateau, expected, torque_measured[w], witness, wheel_inertia)
            _others_moved(window, others, STILL_FRACTION * abs(expected), witness, moved, stand_moved)
            if witness == "stand" and not _turned_on_stand(row, step, expected):
                turned = False
        _mapping(row, name, names, witness, moved, stand_moved, turned)
        _direction(row, name, witness, turned, answers.get(w))
        row.passed = not row.reasons
        rows.append(row)
    return rows


def _step_check(row: WheelRow, w: int, cmd: float, part: list[Sample], plateau: list[Sample], expected: float,
                measured: bool, witness: str, wheel_inertia: float) -> StepCheck:
    """One torque step of wheel `w`: the torque it reports (over the plateau, the step's second
    half) against the command, its speed change against J * dw = sum(T) * dt (SPEED_BAND); the
    step's record appended to the row."""
    dw = part[-1].speed[w] - part[0].speed[w]
    reported = (sum(s.torque[w] for s in plateau) / len(plateau)) if measured else None
    stand = (part[-1].stand[w] - part[0].stand[w]) if witness == "stand" else None
    step = StepCheck(cmd, reported, dw, expected, stand)
    row.steps.append(step)
    if reported is not None:
        if _sign(reported) != _sign(cmd):
            row.reasons.append(f"reported torque {reported:+.3g} N*m for {cmd:+.3g} N*m commanded: wrong sign "
                               "between command and feedback")
        elif abs(reported / cmd - 1.0) > TORQUE_TOL:
            row.reasons.append(f"reported torque {reported:+.3g} N*m is {100 * reported / cmd:.0f} % of the "
                               f"{cmd:+.3g} N*m commanded (tolerance {100 * TORQUE_TOL:g} %): a torque or "
                               "current scale")
    if _sign(dw) != _sign(cmd):
        row.reasons.append(f"reported speed change {dw:+.3g} rad/s for {cmd:+.3g} N*m: wrong sign between "
                           "command and speed feedback")
    elif expected and not (SPEED_BAND[0] <= dw / expected <= SPEED_BAND[1]):
        row.reasons.append(f"reported speed change {dw:+.3g} rad/s is {dw / expected:.2f} x the {expected:+.3g} "
                           f"rad/s expected from J = {wheel_inertia:g} kg*m^2 (band {SPEED_BAND[0]:g}..."
                           f"{SPEED_BAND[1]:g}): a torque or speed scale, or the stand's inertia")
    return step


def _others_moved(window: list[Sample], others: list[int], still: float, witness: str, moved: dict,
                  stand_moved: dict) -> None:
    """The other wheels' largest speed change over the wheel's window (reported, and on the
    stand), where above `still`: into `moved` / `stand_moved`."""
    for o in others:
        d = max(abs(s.speed[o] - window[0].speed[o]) for s in window)
        if d > still:
            moved[o] = max(moved.get(o, 0.0), d)
        if witness == "stand":
            d = max(abs(s.stand[o] - window[0].stand[o]) for s in window)
            if d > still:
                stand_moved[o] = max(stand_moved.get(o, 0.0), d)


def _turned_on_stand(row: WheelRow, step: StepCheck, expected: float) -> bool:
    """Whether the stand saw the wheel turn in the step (TURNED_FRACTION of the expected change);
    a turn the right way but outside SPEED_BAND is a reason (the torque reaching the wheel)."""
    stand, cmd = step.stand_change, step.commanded
    if abs(stand) < TURNED_FRACTION * abs(expected):
        return False
    if expected and _sign(stand) == _sign(cmd) and not (SPEED_BAND[0] <= stand / expected <= SPEED_BAND[1]):
        row.reasons.append(f"on the stand the wheel's speed changed {stand:+.3g} rad/s, {stand / expected:.2f} x "
                           f"the {expected:+.3g} rad/s expected (band {SPEED_BAND[0]:g}...{SPEED_BAND[1]:g}): "
                           "the torque reaching the wheel is not the torque commanded (a torque scale)")
    return True


def _mapping(row: WheelRow, name: str, names, witness: str, moved: dict, stand_moved: dict, turned: bool) -> None:
    """The wheel mapping: only the commanded wheel moved (reported, and on the stand)."""
    if moved:
        row.reasons.append(", ".join(f"{names[o]} reported {d:.3g} rad/s" for o, d in moved.items())
                           + f" while only {name} was commanded: wheel mapping")
    if witness == "stand":
        if not turned:
            row.reasons.append(f"wheel {name} did not turn on the stand"
                               + (f"; {', '.join(names[o] for o in stand_moved)} turned instead: wheel mapping "
                                  "(node IDs / message names of the wheels swapped?)" if stand_moved else ""))
        elif stand_moved:
            row.reasons.append(", ".join(f"{names[o]} turned {d:.3g} rad/s on the stand" for o, d in stand_moved.items())
                               + f" while only {name} was commanded: wheel mapping")
    row.mapping = "ok" if not moved and not stand_moved and turned else (
        "moved: " + ", ".join(names[o] for o in sorted(set(moved) | set(stand_moved))) if (moved or stand_moved)
        else f"{name} did not turn")


def _direction(row: WheelRow, name: str, witness: str, turned: bool, answer) -> None:
    """The direction, from the independent witness: the stand's speeds (forward then back), the
    operator's answer, or none."""
    if witness == "stand":
        signs = [_sign(c.stand_change) for c in row.steps]
        if not turned:
            row.direction = "did not turn (stand)"
        elif signs == [1, -1]:
            row.direction = "forward, back (stand)"
        else:
            row.direction = ("backward, forward (stand)" if signs == [-1, 1] else
                             "wrong (stand): " + ", ".join(f"{c.stand_change:+.3g}" for c in row.steps))
            row.reasons.append(f"wheel {name} turned {'backwards' if signs and signs[0] < 0 else 'the wrong way'} "
                               f"on the stand for a forward torque: wrong sign ([wheels] {name} sign)")
    elif witness == "operator":
        if answer:
            row.direction = "forward, back (operator)"
        else:
            row.direction = "not confirmed (operator)"
            row.reasons.append(f"the operator did not confirm that {name} turned forward, then back, and no other "
                               "wheel: wrong sign or mapping")
    else:
        row.direction = "direction not observed"


def format_table(rows: list[WheelRow]) -> list[str]:
    """The pass/fail table, one line per wheel (+ step / - step in each cell)."""
    head = ("wheel", "commanded N*m", "reported N*m", "speed change rad/s (expected)", "direction", "mapping", "verdict")
    body = []
    for r in rows:
        p = r.steps + [None] * (2 - len(r.steps))
        cmd = _fmt_pair(*(s.commanded if s else None for s in p))
        if r.torque_source == "model":
            rep = "model (not measured)"
        else:
            rep = _fmt_pair(*(s.reported if s else None for s in p)) + (" (current)" if r.torque_source == "current" else "")
        spd = (_fmt_pair(*(s.speed_change if s else None for s in p)) + " ("
               + _fmt_pair(*(s.expected if s else None for s in p)) + ")")
        body.append((r.wheel, cmd, rep, spd, r.direction, r.mapping, "pass" if r.passed else "FAIL"))
    widths = [max(len(x[i]) for x in [head] + body) for i in range(len(head))]
    lines = ["  ".join(c.ljust(widths[i]) for i, c in enumerate(head)).rstrip()]
    for r, cells in zip(rows, body):
        lines.append("  ".join(c.ljust(widths[i]) for i, c in enumerate(cells)).rstrip())
        for why in r.reasons:
            lines.append(f"    {r.wheel}: {why}")
    return lines


# -- the run ---------------------------------------------------------------------------------
@dataclass
class CommissionConfig(BenchConfig):
    step_fraction: float = STEP_FRACTION  # of the peak torque
    step_s: float = STEP_S  # s
    wheel_inertia: float = WHEEL_INERTIA  # kg*m^2, what the expected speed change is computed with
    direction_check: bool = True  # a real bench: ask the operator (False: "direction not observed")
    sim_profile: str | None = None  # dry run: the profile the simulated inverters speak (None: the profile)
    ask: object = None  # the operator's question, wheel index -> bool (None: the terminal)
    stdin: object = None  # for the terminal question (None: sys.stdin)
    state_dir: str | None = None  # the record's directory (None: state_dir())
    record: bool = True


@dataclass
class CommissionResult:
    bench: BenchResult
    rows: list
    passed: bool
    record: str | None  # the file the result went to
    witness: str

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1


class Commission(Bench):
    tag = "commission"
    require_commissioning = False  # commissioning is what the others require

    @staticmethod
    def _check_record_writable(path: Path) -> None:
        """Before any torque: the record can be read (a corrupt one: one line) and its directory
        made and written, so a run is not lost for want of a place to record it."""
        load_records(path)
        for d in (path.parent, *path.parent.parents):
            if d.exists():
                if not d.is_dir() or not os.access(d, os.W_OK):
                    raise HilError(f"cannot write the commissioning record {path}: {d} is not a writable "
                                   "directory (--state-dir)")
                break
        try:  # made now, not after the steps: a place such as /proc/x passes the test above as root
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise HilError(f"cannot write the commissioning record {path}: cannot make {path.parent}: "
                           f"{exc.strerror or exc} (--state-dir)") from None

    def __init__(self, cfg: CommissionConfig) -> None:
        cfg.controller = "off"  # the torque steps replace the controller
        if cfg.log is None:
            cfg.log = time.strftime("commission-%Y%m%d-%H%M%S.log")
        validate.commission_config(cfg)
        super().__init__(cfg)
        if not cfg.arm:
            raise HilError("commissioning drives torque: give --arm (with --dry-run nothing is sent: the "
                           "simulated inverters get the steps)")
        self._check_record_writable(record_path(cfg.state_dir))
        peak = self.port.peak_torque
        self.step_torque = cfg.step_fraction * peak
        if self.step_torque > self.max_torque + 1e-9:
            raise HilError(f"the step ({self.step_torque:g} N*m, {100 * cfg.step_fraction:g} % of the {peak:g} N*m "
                           f"peak) is above --max-torque {self.max_torque:g} N*m: lower --step-fraction or raise "
                           "--max-torque")
        if cfg.dry_run:
            self.witness = "stand"
        elif not cfg.direction_check:
            self.witness = "none"
        else:
            self.witness = "operator"
            if cfg.ask is None:
                stdin = cfg.stdin if cfg.stdin is not None else sys.stdin
                try:
                    tty = stdin.isatty()
                except (AttributeError, ValueError):
                    tty = False
                if not tty:
                    raise HilError("no terminal to confirm each wheel's direction on: run it on a terminal, or give "
                                   "--no-direction-check (the rows then say 'direction not observed')")
        self.stand = None

    def _nodes(self, local, veh_c, veh_v, inv_c, inv_v, gate):
        from hil.profiles import get_port
        from hil.simdevices import simulated_inverters
        from sim_ecu.stand import WheelStand

        cfg, port = self.cfg, self.port
        sims = None
        if cfg.dry_run:
            self.stand = WheelStand()  # the installation's truth: J 1.2 kg*m^2, whatever --wheel-inertia says
            sim_port = get_port(cfg.sim_profile) if cfg.sim_profile else port
            sims = simulated_inverters(sim_port, lambda: local("inverters"), cfg.tick, stand=self.stand)
        names = [w.wheel for w in port.wheels]
        ask = None
        if self.witness == "operator":
            ask = cfg.ask or terminal_question(names, cfg.stdin)
        self.schedule = StepSchedule(self.step_torque, cfg.step_s, names, ask=ask)
        ctrl = CommissionNode(veh_c, cfg.tick, self.params, self.session.controller, lockstep=False, port=port,
                              inverter_bus=inv_c, gate=gate, stop_on_feedback_loss=True,
                              schedule=self.schedule, stand=self.stand)
        self._events = 0
        return ctrl, (), sims, 0.0

    def _finished(self, ctrl, t: float, duration: float) -> str | None:
        return "end of the torque steps" if ctrl.schedule.done else None

    def _report(self, t: float) -> None:
        ev = self.schedule.events
        while self._events < len(ev):
            at, what = ev[self._events]
            self._say(f"{self.tag}: t={at:8.3f} s  {what}")
            self._events += 1

    def _banner(self, real, listen: str, log_path, duration: float) -> None:
        cfg, port = self.cfg, self.port
        mode = "DRY RUN, nothing is sent; ARMED" if cfg.dry_run else "ARMED"
        self._say(f"{self.tag}: profile {port.name} on {cfg.bus or 'python-can configuration'} "
                  f"({getattr(real, 'channel_info', '')}); {mode}")
        if cfg.dry_run:
            self._say(f"{self.tag}: {listen}; simulated inverters on a commissioning stand (wheels lifted) answer "
                      "in-process")
            self._say(f"{self.tag}: {self.sims.note}")
        self._say(f"{self.tag}: one wheel at a time: {self.step_torque:g} N*m ({100 * cfg.step_fraction:g} % of the "
                  f"{port.peak_torque:g} N*m peak) for {cfg.step_s:g} s forward, then back; torque limit "
                  f"{self.max_torque:g} N*m, rate limit {self.max_rate:g} N*m/s; expected speed change from "
                  f"J = {cfg.wheel_inertia:g} kg*m^2; direction from "
                  + {"stand": "the stand's wheel-speed sensor", "operator": "the operator (asked after each wheel)",
                     "none": "nobody (--no-direction-check)"}[self.witness]
                  + f"; log {log_path or '(none)'}")

    def run(self) -> CommissionResult:
        res = super().run()
        port, cfg = self.port, self.cfg
        names = [w.wheel for w in port.wheels]
        rows = evaluate(self.ctrl.samples, self.schedule.segments, names, period=self.session.controller.period,
                        wheel_inertia=cfg.wheel_inertia, torque_measured=port.torque_measured,
                        torque_sources=[w.torque_source if w.fb_torque is not None else "model" for w in port.wheels],
                        witness=self.witness, answers=self.schedule.answers)
        for line in format_table(rows):
            self._say(f"{self.tag}: {line}")
        passed = (not res.fault) and all(r.passed for r in rows)
        where = None
        withdrawn = False
        if cfg.record:
            path = record_path(cfg.state_dir)
            p_sha, d_sha = digests(port)
            rec = {"profile": port.name, "profile_path": str(port.profile.path), "profile_sha256": p_sha,
                   "dbc_path": str(port.profile.dbc_path), "dbc_sha256": d_sha, "bus": bus_key(cfg.bus, cfg.bus_opts),
                   "bitrate": cfg.bitrate, "data_bitrate": cfg.data_bitrate, "dry_run": bool(cfg.dry_run),
                   "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                   "direction_witness": self.witness, "step_nm": self.step_torque, "step_s": cfg.step_s,
                   "wheel_inertia": cfg.wheel_inertia, "log": res.log, "table": [r.as_dict() for r in rows]}
            withdrawn = record_result(rec, passed, path)
            where = str(path)
        verdict = "PASS" if passed else "FAIL"
        self._say(f"{self.tag}: {verdict}: {sum(r.passed for r in rows)} of {len(rows)} wheels pass"
                  + (f"; {res.reason}" if res.fault else "")
                  + (f"; recorded as {'a dry run (does not count for a real bus)' if cfg.dry_run else 'commissioned'}"
                     f" in {where}" if passed and where else "")
                  + (f"; an earlier pass of this profile on this bus is withdrawn ({where})" if withdrawn else ""))
        return CommissionResult(res, rows, passed, where, self.witness)
