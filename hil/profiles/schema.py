"""Inverter profiles: a TOML file that maps the abstract inverter interface onto any DBC.

The abstract interface (what the controller and the simulated inverter speak), per wheel:

- command: torque (N*m) every command period, and an enable: a mode OFF / ENABLE / RESET in the
  torque frame (optionally with an enable lockout), named state requests (event frames, e.g.
  "CLOSED_LOOP_CONTROL"), or none (the set-point itself, guarded by the device's timeout);
- feedback: actual torque (N*m), speed (rad/s), state OFF / READY / ENABLED / FAULT, faults
  (watchdog, overspeed, overcurrent, overtemp, other), torque-limited flag.

A profile says, for each of these, which DBC message and signal carries it and how: torque with
a scale and offset from N*m, or a current with a torque constant; speed in rad/s, r/min,
electrical r/min with pole pairs, or turns/s; enumerations as value tables; faults as one flag
signal each or as bits of an error word. Message names may contain `{wheel}` (FL..RR), `{axle}`
(F/R), `{side}` (L/R) and `{node}`; messages listed in `node_addressed` get one copy per node with
frame ID `node_id << node_id_shift | cmd_id` (the DBC's own ID is the cmd_id). Counters and
checksums per message (`[messages.NAME].e2e`): the DBC's attributes, none, the AUTOSAR E2E
profile 1 or 2 algorithm, or a CRC-8 by polynomial/init/xor-out/reflection, covered bytes and
data ID. Start-up, shutdown and reset are sequences of steps (`[[startup]]`, `[[shutdown]]`,
`[[reset]]`). `[wheels]` gives node IDs, ID offsets and a sign per wheel (mirrored motors);
`[profile]` include/exclude selects DBC messages, and every frame ID is checked against our own
protocol's. `[[vectors]]` are golden frames checked through the codec (`hil.profiles.vectors`).

Each table's keys, types, ranges and defaults are declared once on its typed model
(`hil.profiles.models`, which also writes docs/profile-reference.md); this checker validates each
table with its model as it reaches it and makes the checks a model cannot: against the DBC
(messages, signals, ranges, cycle times, frame IDs), across sections (the wheel mapping, the
sequences against the modes, requests and states, E2E against the signals). What it builds is
`hil.profiles.maps` (`Profile`, `WheelMap`, ...).

`load(path)` returns a validated `Profile` or raises `HilError` naming the first problem's line;
`check(path)` returns every problem (errors and warnings) with its line, for `hil profile check`.
"""

from __future__ import annotations

import copy
import fnmatch
import os
import re
import tomllib
import weakref
from pathlib import Path
from typing import Any

from controller.params import DEFAULT, WHEELS
from hil.errors import HilError
from hil.profiles.checks import TORQUE_RANGE_TOL, CrossChecks, _signal_range  # noqa: F401 (re-exported)
from hil.profiles.fields import Problem, _Ctx, _is_int, _Skip
from hil.profiles.maps import (  # noqa: F401 (re-exported: the profile's types and names)
    AXLE, DEVICE_MODELS, E2E_PRESETS, FAULT_BITS, FAULT_NAMES, MODES, SIDE, SPEED_UNITS, STATES, STEP_ACTIONS,
    Device, EnumMap, FaultMap, Linear, Profile, StateMap, StateRequest, Step, Watchdog, WheelMap)
from hil.profiles.tomlpos import key_lines

PROFILES_DIR_NAME = "profiles"


def _quiet_cantools():
    """cantools logs "Overwriting message ..." for every duplicate ID it indexes; the checker
    reports each collision itself (naming both messages and the fix), so the chatter would only
    bury it."""
    from hil.validate import quiet_logger

    return quiet_logger("cantools")


class _Checker(CrossChecks):
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.ctx = _Ctx(key_lines(text))
        self.text = text

    def _valid(self, model, raw, path: tuple, prune: bool = False):
        """`raw` validated on `model`, each error recorded on its line; `prune`: the keys in error
        dropped (their defaults stand in) so the rest of the table is still used. _Skip if not."""
        from pydantic import ValidationError

        try:
            return model.model_validate(raw)
        except ValidationError as exc:
            found = self.M.problems(exc, model)
        for loc, msg in found:
            self.ctx.err(path + loc, msg)
        bad = {loc[0] for loc, _ in found if loc}
        if prune and isinstance(raw, dict) and all(loc for loc, _ in found):
            try:
                return model.model_validate({k: v for k, v in raw.items() if k not in bad})
            except ValidationError:
                pass
        raise _Skip

    def _part(self, doc: dict, key: str) -> dict:
        """A top-level table (its type already checked by `ProfileFile`), {} if absent or wrong."""
        v = doc.get(key)
        return v if isinstance(v, dict) else {}

    # ---------------------------------------------------------------------------------------
    def run(self) -> Profile | None:
        """The whole check, in the order its parts depend on each other (TOML, [profile], the DBC
        and its runtime copies, each wheel, E2E, the period, the sequences, [device], coverage,
        collisions, vectors); one function so that order reads in one place. The Profile, or
        None after any error (every problem is in `ctx.problems`)."""
        ctx = self.ctx
        try:
            doc = tomllib.loads(self.text)
        except tomllib.TOMLDecodeError as exc:
            m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
            line = int(m.group(1)) if m else None
            msg = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(exc)) or "TOML syntax error"
            ctx.problems.append(Problem("error", line, "", f"TOML syntax: {msg}"))
            return None
        if "profile" not in doc:
            ctx.err((), "missing [profile]")
            return None
        try:
            self._valid(self.M.ProfileFile, doc, ())
        except _Skip:
            pass
        try:
            prof = self._valid(self.M.ProfileSection, doc["profile"], ("profile",), prune=True)
        except _Skip:
            return None
        self.db = self._load_dbc(prof.dbc)
        if self.db is None:
            return None
        self._runtime_database(doc, prof)
        wheels = []
        for i, w in enumerate(WHEELS):
            try:
                wheels.append(self._wheel(doc, w, i))
            except _Skip:
                wheels.append(None)
        schemes = self._schemes()
        constants = {}
        for tmpl, cfg in self.msg_cfg.items():
            for rt in self._runtime_names(tmpl):
                constants[rt] = cfg.get("constants", {})
        period = self._command_period(prof, wheels)
        startup = self._sequence(doc, "startup", wheels)
        shutdown = self._sequence(doc, "shutdown", wheels)
        reset = self._sequence(doc, "reset", wheels)
        device = self._device(doc)
        good = [w for w in wheels if w is not None]
        if not ctx.errors:  # (after a mapping error, missing signals would only repeat it)
            self._coverage(schemes, constants)
            self._periods(good, period)
        # one of the project's own protocol DBCs (classic or CAN FD), by content (a checkout's
        # dbc/yric_hil.dbc or a copy of it, not only the installed file): the whole run speaks it
        native = self.db is not None and native_dbc(self.db) is not None
        if not native:
            self._collisions()
        if ctx.errors or any(w is None for w in wheels):
            return None
        prof_obj = Profile(
            name=prof.name, description=prof.description, path=self.path, dbc_path=self.dbc_path,
            db=self.runtime_db, schemes=schemes, wheels=tuple(wheels), constants=constants,
            startup=startup, shutdown=shutdown, command_period=period, peak_torque=self.peak_torque,
            native=native, warnings=[], reset=reset, excluded=self.excluded, shared_bus=self.shared_bus,
            owners={k: tuple(v) for k, v in self.owners.items()}, device=device,
        )
        from hil.profiles.vectors import check_vectors

        prof_obj.vectors = check_vectors(self, doc, prof_obj)
        prof_obj.warnings = [p for p in ctx.problems if p.severity == "warning"]
        if ctx.errors:
            return None
        return prof_obj

    def _runtime_database(self, doc: dict, prof) -> None:
        """The DBC's messages the profile loads, their node-addressed copies, the wheels' node IDs
        and each message's settings: the runtime database the wheel mapping is checked against."""
        self.names = {m.name: m for m in self.db.messages}
        self.excluded = self._select(prof)
        self.shared_bus = prof.bus != "separate"
        self.peak_torque = prof.peak_torque_nm or DEFAULT.motor.peak_torque
        self.peak_speed = DEFAULT.motor.peak_speed
        self._addressing(prof)
        self.default_e2e = prof.e2e
        self.node_ids = self._wheels(doc)
        self.used: dict[str, set[str]] = {}  # runtime message -> signals the profile fills (sent frames)
        self.sent_by: dict[str, str] = {}  # runtime message -> "controller" | "inverter"
        self.msg_cfg = self._messages_cfg(doc)
        self.runtime, self.template_of = self._expand()

    # -- pieces -------------------------------------------------------------------------------
    def _device(self, doc: dict) -> Device:
        """[device] model and [device.watchdog]."""
        if "device" not in doc:
            return Device()
        try:
            dev = self._valid(self.M.DeviceSection, self._part(doc, "device"), ("device",), prune=True)
        except _Skip:
            return Device()
        watchdog = None
        if dev.watchdog is not None:
            try:
                wd = self._valid(self.M.WatchdogSection, dev.watchdog, ("device", "watchdog"), prune=True)
                timeout = wd.timeout_ms / 1e3 if wd.timeout_ms is not None else None
                watchdog = Watchdog(timeout, wd.enabled_by_default, wd.enabled)
            except _Skip:
                pass
        return Device(model=dev.model, watchdog=watchdog)

    def _load_dbc(self, rel: str):
        from hil.protocol.codec import load_dbc

        p = Path(rel)
        if not p.is_absolute():
            p = self.path.parent / p
        self.dbc_path = Path(os.path.normpath(p))
        try:
            with _quiet_cantools():
                return load_dbc(p)
        except HilError as exc:
            self.ctx.err(("profile", "dbc"), str(exc))
            return None

    def _addressing(self, prof) -> None:
        self.shift = prof.node_id_shift
        self.addressed: list[str] = []
        for j, n in enumerate(prof.node_addressed):
            hits = [m for m in self.names if fnmatch.fnmatchcase(m, n)]
            if not hits:
                why = " (excluded by [profile] include/exclude)" if any(fnmatch.fnmatchcase(m, n) for m in self.all_names) else ""
                self.ctx.err(("profile", "node_addressed", j), f"no message {n!r} in {self.dbc_path.name}{why}")
            self.addressed += [m for m in hits if m not in self.addressed]

    def _select(self, prof) -> tuple[str, ...]:
        """[profile] include / exclude: the DBC messages the profile loads (globs)."""
        self.all_names = dict(self.names)
        keep = set(self.names)
        for key in ("include", "exclude"):
            pats = getattr(prof, key)
            if pats is None:
                continue
            chosen = set()
            for j, pat in enumerate(pats):
                hits = {m for m in self.all_names if fnmatch.fnmatchcase(m, pat)}
                if not hits:
                    self.ctx.err(("profile", key, j), f"matches no message of {self.dbc_path.name} "
                                                      f"({', '.join(sorted(self.all_names)[:8])}, ...)")
                chosen |= hits
            keep = keep & chosen if key == "include" else keep - chosen
        self.names = {n: m for n, m in self.all_names.items() if n in keep}
        return tuple(sorted(set(self.all_names) - keep))

    def _wheels(self, doc: dict) -> dict[str, int | None]:
        ctx = self.ctx
        out: dict[str, int | None] = {w: None for w in WHEELS}
        self.wheel_over: dict[str, dict] = {w: {} for w in WHEELS}
        self.sign: dict[str, int] = {w: 1 for w in WHEELS}
        self.id_offset: dict[str, int] = {w: 0 for w in WHEELS}
        if not isinstance(doc.get("wheels"), dict):
            if self.addressed:
                ctx.err(("profile", "node_addressed"), "node-addressed messages need [wheels] with a node_id per wheel")
            return out
        try:
            wt = self._valid(self.M.WheelsSection, doc["wheels"], ("wheels",), prune=True)
        except _Skip:
            return out
        for w in WHEELS:
            t = getattr(wt, w)
            if t is None and w in doc["wheels"]:
                continue  # (not a table: reported)
            if t is None:
                if self.addressed:
                    ctx.err(("wheels",), f"missing {w} = {{ node_id = N }}")
                continue
            try:
                e = self._valid(self.M.WheelSection, t, ("wheels", w), prune=True)
            except _Skip:
                e = self.M.WheelSection()
            # a negative node ID (reported) still names this wheel's copies, so their checks go on
            nid = t.get("node_id") if e.node_id is None and _is_int(t.get("node_id")) else e.node_id
            self.sign[w], self.id_offset[w], out[w] = e.sign, e.id_offset, nid
            if nid is None and self.addressed and self.shift is not None:
                ctx.err(("wheels", w), "needs node_id (node-addressed messages with node_id_shift)")
            for part in ("command", "feedback"):
                if getattr(e, part) is not None:
                    self.wheel_over[w][part] = getattr(e, part)
        ids = [n for n in out.values() if n is not None]
        if len(set(ids)) != len(ids) and self.addressed and self.shift is not None:
            ctx.err(("wheels",), "node IDs must differ between wheels")
        if self.addressed and self.shift is None and not any(self.id_offset.values()):
            ctx.err(("profile", "node_addressed"), "node-addressed messages need node_id_shift (frame ID = DBC ID + "
                                                   "(node_id << shift)) or a per-wheel id_offset")
        return out

    def _messages_cfg(self, doc: dict) -> dict[str, dict]:
        """[messages.NAME] (a template: one entry per wheel's message): constants, cycle_ms, e2e."""
        ctx = self.ctx
        out: dict[str, dict] = {}
        for key_name, cfg in self._part(doc, "messages").items():
            path = ("messages", key_name)
            try:
                targets = list(dict.fromkeys(self._resolve_name(key_name, w, path) for w in WHEELS)) \
                    if "{" in key_name else [key_name]
                m = self._valid(self.M.MessageSection, cfg, path, prune=True)
            except _Skip:
                continue
            for name in targets:
                if name not in self.names:
                    why = " (excluded by [profile] include/exclude)" if name in self.all_names else ""
                    ctx.err(path, f"no message {name!r} in {self.dbc_path.name}{why}")
                    continue
                good = {}
                for sname, v in m.constants.items():
                    sig = next((s for s in self.names[name].signals if s.name == sname), None)
                    if sig is None:
                        ctx.err(path + ("constants", sname), f"no signal {sname!r} in {name}")
                        continue
                    lo, hi = _signal_range(sig)
                    if not lo - 1e-9 <= v <= hi + 1e-9:
                        ctx.err(path + ("constants", sname), f"{v} is outside the signal's range {lo:g}..{hi:g}")
                    good[sname] = cfg["constants"][sname]  # as written (an integer stays one)
                c: dict = {"constants": good}
                if m.cycle_ms is not None:
                    c["cycle_ms"] = m.cycle_ms
                if m.e2e is not None:
                    c["e2e"], c["e2e_path"] = m.e2e, path + ("e2e",)
                out[name] = c
        return out

    def _expand(self):
        """The runtime database: node-addressed messages copied per node with their frame IDs."""
        from cantools.database.can import Database

        msgs = []
        template_of: dict[str, str] = {}
        for m in self.db.messages:
            if m.name not in self.names:  # left out by [profile] include/exclude
                continue
            cfg = self.msg_cfg.get(m.name, {})
            if m.name in self.addressed:
                continue
            if "cycle_ms" in cfg:
                m = copy.deepcopy(m)
                m.cycle_time = int(round(cfg["cycle_ms"]))
            msgs.append(m)
            template_of[m.name] = m.name
        self.unit_suffix = {}
        self.owners: dict[str, list[int]] = {}
        for tmpl in self.addressed:
            for m in self._node_copies(tmpl):
                msgs.append(m)
                template_of[m.name] = tmpl
        self._unique_ids(msgs)
        with _quiet_cantools():
            self.runtime_db = Database(messages=msgs, nodes=list(self.db.nodes), version=self.db.version,
                                       dbc_specifics=self.db.dbc)
            self.runtime_db.refresh()
        return {m.name: m for m in msgs}, template_of

    def _node_copies(self, tmpl: str) -> list:
        """The copies of node-addressed message `tmpl`, one per node (wheels sharing a node share
        one): named with the node's suffix (`_N<id>`, or `_<wheel>` without node IDs), its frame
        ID the DBC's plus the wheel's `id_offset` plus the node field; each ID must fit the frame."""
        ctx = self.ctx
        base = self.names[tmpl]
        cfg = self.msg_cfg.get(tmpl, {})
        made: dict[str, Any] = {}
        for w in WHEELS:
            nid = self.node_ids.get(w)
            suffix = f"_N{nid}" if nid is not None else f"_{w}"
            self.unit_suffix[w] = suffix
            name = tmpl + suffix
            fid = base.frame_id + self.id_offset[w]
            if self.shift is not None and nid is not None:
                field_bits = nid << self.shift
                if base.frame_id & field_bits:
                    ctx.err(("profile", "node_addressed"), f"{tmpl}: DBC frame ID {base.frame_id:#x} overlaps the node "
                                                           f"field (node {nid} << {self.shift}): give the node-0 ID in the DBC")
                fid += field_bits
            self.owners.setdefault(name, []).append(WHEELS.index(w))
            if name in made:
                if made[name].frame_id != fid:
                    ctx.err(("wheels", w), f"{name}: wheels with node {nid} need the same id_offset")
                continue
            limit = 0x1FFFFFFF if base.is_extended_frame else 0x7FF
            if fid > limit:
                ctx.err(("wheels", w, "node_id") if nid is not None else ("wheels", w, "id_offset"),
                        f"{name}: frame ID {fid:#x} does not fit "
                        f"{'29' if base.is_extended_frame else 'an 11'}-bit frame ID")
            m = copy.deepcopy(base)
            m.name = name
            m.frame_id = fid & limit
            if "cycle_ms" in cfg:
                m.cycle_time = int(round(cfg["cycle_ms"]))
            if m.name in self.names:
                ctx.err(("profile", "node_addressed"), f"expanded name {m.name} collides with a DBC message")
            made[name] = m
        return list(made.values())

    def _unique_ids(self, msgs) -> None:
        """No two messages of the profile (the node-addressed copies included) share a frame ID."""
        seen: dict[tuple[int, bool], str] = {}
        for m in msgs:
            key = (m.frame_id, bool(m.is_extended_frame))
            if key in seen:
                self.ctx.err(("profile", "node_addressed") if self.addressed else ("profile", "dbc"),
                             f"frame ID {m.frame_id:#x} of {m.name} collides with {seen[key]} (both in the profile)")
            seen[key] = m.name

    def _runtime_names(self, tmpl: str) -> list[str]:
        return [rt for rt, t in self.template_of.items() if t == tmpl]

    def _periods(self, wheels, period: float) -> None:
        """Every cyclic message needs a period: the commands go at the command period, each
        feedback message at its DBC cycle time or [messages.NAME] cycle_ms."""
        for w in wheels:
            for rt in w.feedback_messages:
                if not self.runtime[rt].cycle_time:
                    tmpl = self.template_of[rt]
                    self.ctx.err(("messages", tmpl) if tmpl in self.msg_cfg else ("feedback",),
                                 f"feedback message {tmpl} has no period (no GenMsgCycleTime in {self.dbc_path.name}): "
                                 f"give the device's configured rate as [messages.{tmpl}] cycle_ms = N")

    def _collisions(self) -> None:
        """Every frame ID of the profile against our own protocol's (dbc/yric_hil.dbc): a simulated
        run, and a bench with one bus, carry both."""
        from hil.protocol.codec import load_dbc

        ctx = self.ctx
        ours = {(m.frame_id, bool(m.is_extended_frame)): m.name for m in load_dbc(None).messages}
        for rt, m in self.runtime.items():
            key = (m.frame_id, bool(m.is_extended_frame))
            if key not in ours:
                continue
            tmpl = self.template_of[rt]
            ident = f"{m.frame_id:#05x}" + ("x" if m.is_extended_frame else "")
            what = f"{tmpl}" + (f" ({rt})" if rt != tmpl else "")
            if rt in self.sent_by:
                fix = ("the profile uses it: give the inverter another node ID or id_offset, or put the inverters on "
                       "their own bus ([profile] bus = \"separate\", `hil bench`)")
            else:
                fix = f"the profile does not use it: add [profile] exclude = [\"{tmpl}\"]"
            path = ("profile", "exclude") if ("profile", "exclude") in ctx.lines else ("profile", "dbc")
            text = (f"frame ID {ident} of {what} collides with {ours[key]} of our protocol (dbc/yric_hil.dbc) "
                    f"on a shared bus; {fix}")
            if self.shared_bus:
                ctx.err(path, text)
            else:
                ctx.warn(path, text + " (bus = \"separate\": only a shared bus would break)")

    def _coverage(self, schemes, constants) -> None:
        """Every signal of every message the profile sends is filled: mapped, E2E, or a constant."""
        for rt, filled in self.used.items():
            msg = self.runtime[rt]
            sch = schemes.get(rt)
            e2e = {sch.counter_signal, sch.crc_signal} if sch is not None else set()
            missing = [s.name for s in msg.signals
                       if s.name not in filled and s.name not in e2e and s.name not in constants.get(rt, {})]
            if missing:
                who = "the controller" if self.sent_by.get(rt) == "controller" else "the simulated inverter"
                tmpl = self.template_of[rt]
                self.ctx.err(("messages", tmpl) if tmpl in self.msg_cfg else (),
                             f"{tmpl}: signal(s) {', '.join(missing)} are neither mapped, E2E nor given a value: "
                             f"{who} must fill them (add [messages.{tmpl}] constants = {{ {missing[0]} = 0 }})")


# -- public --------------------------------------------------------------------------------
def _layout(db) -> frozenset:
    """What makes a DBC our protocol: every message's ID, name, length, framing, cycle time and
    attributes (the E2E ones) and every signal's layout and scaling (comments and order aside)."""
    def attrs(obj):
        return tuple(sorted((k, str(a.value)) for k, a in (getattr(obj.dbc, "attributes", None) or {}).items())) \
            if getattr(obj, "dbc", None) is not None else ()

    return frozenset(
        (m.frame_id, bool(m.is_extended_frame), m.name, m.length, bool(m.is_fd), m.cycle_time, attrs(m),
         tuple(sorted((s.name, s.start, s.length, s.byte_order, bool(s.is_signed), bool(s.is_float), s.scale,
                       s.offset, s.minimum, s.maximum) for s in m.signals)))
        for m in db.messages)


_OURS: dict = {}  # shipped DBC name -> its layout, each loaded only when a comparison needs it
_LAYOUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # database -> its layout


def _layout_of(db) -> frozenset:
    """`_layout(db)`, made once per database object (`load_dbc` gives the same object for the
    same file, and callers treat it as read-only)."""
    try:
        lay = _LAYOUTS.get(db)
    except TypeError:  # not weakly referable: not cached
        return _layout(db)
    if lay is None:
        lay = _LAYOUTS[db] = _layout(db)
    return lay


def native_dbc(db) -> str | None:
    """The name of the shipped protocol DBC (`yric_hil.dbc`, `yric_hil_fd.dbc`) a loaded DBC is
    the same as, by content, or None: a copy or a checkout's file is ours wherever it lies. The
    shipped files are loaded in that order and only as far as needed (a run on the classic
    protocol does not parse the FD one)."""
    import dbc as dbc_pkg
    from hil.protocol.codec import load_dbc

    lay = _layout_of(db)
    for n in (dbc_pkg.DEFAULT_DBC, dbc_pkg.FD_DBC):
        ours = _OURS.get(n)
        if ours is None:
            ours = _OURS[n] = _layout_of(load_dbc(dbc_pkg.dbc_path(n)))
        if ours == lay:
            return n
    return None


def shipped_profiles_dir() -> Path:
    import dbc as dbc_pkg

    return Path(dbc_pkg.dbc_path()).parent / PROFILES_DIR_NAME


def resolve_profile_path(spec: str | Path) -> Path:
    """A path, or the name of a shipped profile (`yric`, `hx400`)."""
    p = Path(spec)
    if p.suffix.lower() == ".toml" or p.exists() or "/" in str(spec):
        return p
    return shipped_profiles_dir() / f"{spec}.toml"


def shipped_profile_names() -> list[str]:
    """The names `--profile NAME` takes: the profiles shipped in dbc/profiles/."""
    return sorted(q.stem for q in shipped_profiles_dir().glob("*.toml"))


def _shipped_hint(spec) -> str:
    """For a bare name that is not shipped: the names that are."""
    s = str(spec)
    if "/" in s or s.lower().endswith(".toml"):
        return ""
    return f" (not a shipped profile; shipped: {', '.join(shipped_profile_names())}; or give a .toml file)"


def check(path: str | Path) -> tuple[Profile | None, list[Problem]]:
    """Validate a profile against its DBC: (the profile or None, every problem found)."""
    from hil.validate import InputError, escape, read_data_text

    p = resolve_profile_path(path)
    if not p.exists():
        return None, [Problem("error", None, "", f"profile not found: {p}{_shipped_hint(path)}")]
    try:
        text = read_data_text(p, "profile")  # size and nesting refused before any parser sees it
    except InputError as exc:
        msg = str(exc)
        for prefix in (f"profile {p}: ", f"profile {escape(p)}: "):
            msg = msg[len(prefix):] if msg.startswith(prefix) else msg
        return None, [Problem("error", None, "", msg)]
    c = _Checker(p, text)
    prof = c.run()
    return prof, c.ctx.problems


_cache: dict[Path, Profile] = {}


def load(path: str | Path) -> Profile:
    """A validated profile; HilError (one line, the first problem with its line) otherwise.
    Cached per resolved path (profiles are immutable once loaded)."""
    p = resolve_profile_path(path)
    key = p.resolve()
    hit = _cache.get(key)
    if hit is not None:
        return hit
    prof, problems = check(p)
    errors = [x for x in problems if x.severity == "error"]
    if prof is None or errors:
        first = errors[0].format(str(p), severity=False) if errors else f"{p}: invalid profile"
        more = f" (and {len(errors) - 1} more: run `hil profile check {p}`)" if len(errors) > 1 else ""
        raise HilError(first + more)
    _cache[key] = prof
    return prof
