"""The profile format as typed models (pydantic v2): every key's type, range, default and meaning
declared once. The checker (`hil.profiles.schema`) validates each TOML table with its model and
keeps only the checks a model cannot make (against the DBC, across sections); the key reference
(`hil profile keys`, docs/profile-reference.md) is generated from these models.

A model is one table of the file; a table nested in it is a field of type `Table` (checked to be
a table) validated on its own model by the checker when it reaches it, so one bad entry stops
that entry only and the others are still checked (`hil profile check` lists every mistake).
`problems(exc, model)` turns pydantic's errors into (key path, one-line message) pairs, the key
path then mapped to its `FILE:LINE` through `hil.profiles.tomlpos`.

Why pydantic rather than msgspec: the checker needs every error of a table at once, each with
its location (msgspec stops at the first), and custom messages per field.
"""

from __future__ import annotations

from types import UnionType
from typing import Annotated, Any, Literal, Union, get_args, get_origin

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from hil.protocol.e2e import PRESET_NAMES
from hil.profiles.fields import _is_int
from hil.profiles.maps import DEVICE_MODELS, SPEED_UNITS, STATES, STEP_ACTIONS

Table = dict[str, Any]


def _fail(msg: str, key: str | None = None):
    """A one-line error, at `key` of the table when given (else at the table)."""
    return PydanticCustomError("hil", msg, {"key": key} if key else None)


def _rule(ok, msg: str):
    """A constraint with its own message: `msg` may name the value as {v} (a format field)."""
    def check(v):
        if v is not None and not ok(v):
            raise _fail(msg.format(v=v))
        return v
    return AfterValidator(check)


def _before(ok, msg: str):
    """A value checked before any coercion; `msg` may name it as {v!r}."""
    def check(v):
        if not ok(v):
            raise _fail(msg.replace("{v!r}", repr(v)))
        return v
    return BeforeValidator(check)


def _kind(ok, what: str):
    """A value that must be `what`: "must be <what>, not <value>"."""
    return _before(ok, f"must be {what}, not {{v!r}}")


def F(doc: str, default: Any = ..., kind: str | None = None, bad: str | None = None, **kw):
    """A field: its meaning (the reference's text), its type as the reference shows it (default:
    from the annotation) and the message for a value outside its choices (`bad`, naming it as {v!r})."""
    extra = {k: v for k, v in (("kind", kind), ("bad", bad)) if v is not None}
    return Field(default, description=doc, json_schema_extra=extra or None, **kw)


class _Model(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, defer_build=True)


_SIG = "DBC signal name; may contain placeholders"
_MSG = "DBC message name or template (`{wheel}`, `{axle}`, `{side}`, `{node}`); default: the section's `message`"
MsgName = Annotated[str, _kind(lambda v: isinstance(v, str), "a message name")]
Glob = Annotated[str, _kind(lambda v: isinstance(v, str), "a message name or glob")]
Positive = Annotated[float, _rule(lambda v: v > 0, "must be > 0")]


# -- [profile], [wheels.<W>], [device] -------------------------------------------------------
class ProfileSection(_Model):
    name: str = F("profile name (shown by `hil run`, `hil bench`, the run record)")
    description: str = F("one line about the device", "")
    dbc: str = F("the device's DBC, relative to the profile file")
    e2e: Literal["dbc", "none"] = F("default protection of every message: `\"dbc\"` (the DBC's E2E attributes) or `\"none\"`; per message under `[messages.NAME].e2e`",
                                    "dbc", bad="must be 'dbc' or 'none' (per-message schemes go under [messages.NAME].e2e), not {v!r}")
    include: list[Glob] | None = F("only these DBC messages (names or globs) are loaded; the others are ignored on the bus", None, kind="array of strings")
    exclude: list[Glob] | None = F("these DBC messages (names or globs) are not loaded (e.g. a vendor message whose ID collides with ours and is not used)", None, kind="array of strings")
    bus: Literal["shared", "separate"] = F("`\"shared\"` (default: the inverters and our vehicle frames on one bus, as in `hil run`; an ID collision is an error) or `\"separate\"` (the inverters alone on their bus, as `hil bench` drives them; a collision is then a warning and `hil run` refuses the profile)",
                                           "shared", kind="string", bad="must be \"shared\" or \"separate\", not {v!r}")
    node_addressed: list[MsgName] = F("messages sent once per inverter: the DBC gives the node-0 ID; each wheel's copy is named `NAME_N<node_id>` (or `NAME_<wheel>` without node IDs) with frame ID = DBC ID + (node_id << node_id_shift) + id_offset", [], kind="array of strings")
    node_id_shift: Annotated[int | None, _rule(lambda v: 0 <= v <= 28, "must be 0..28, not {v}")] = F(
        "bit position of the node ID in the frame ID: 5 for ODrive (`node_id << 5 | cmd_id`), 0 for VESC (`cmd_id << 8 | controller_id`, the DBC ID holding `cmd_id << 8`)", None)
    command_period_ms: Positive | None = F("the cyclic command period, ms (default: the command message's DBC cycle time)", None)
    peak_torque_nm: Positive | None = F("the device's peak torque, N*m (default: the motor's Table 2 value); the torque signals must cover +/- this within 1 %", None)


class WheelSection(_Model):
    node_id: Annotated[int | None, _rule(lambda v: v >= 0, "must be >= 0")] = F("the inverter's node ID (ODrive axis node_id, VESC controller ID); fills `{node}`", None)
    id_offset: Annotated[int, _rule(lambda v: v >= 0, "must be >= 0")] = F("added to the frame ID of every node-addressed message of this wheel (Cascadia: the inverter's CAN ID offset from the default base 0x0A0)", 0)
    sign: Annotated[int, _rule(lambda v: v in (1, -1), "must be 1 or -1 (a mirrored motor), not {v}")] = F(
        "+1 or -1: -1 for a motor mounted mirrored (its positive torque and speed drive the vehicle backwards); applies to torque/current commands and torque, current and speed feedback", 1)
    command: Table | None = F("this wheel's overrides of `[command]` keys", None)
    feedback: Table | None = F("this wheel's overrides of `[feedback]` keys", None)


class WheelsSection(_Model):
    """[wheels]: one entry per wheel (each on `WheelSection`)."""
    FL: Table | None = None
    FR: Table | None = None
    RL: Table | None = None
    RR: Table | None = None


class DeviceSection(_Model):
    model: str | None = F("the device this profile talks to, for the vendor-faithful simulated inverters of a dry run and of `hil bench commission --dry-run`: `\"odrive\"`, `\"vesc\"`, `\"cascadia\"` (written from the vendor's documentation, independent of the profile: a wrong scale, sign, enable sequence shows as a failed start-up or commissioning), `\"yric\"`, `\"hx400\"` (the shipped profile of that protocol as the reference, CRC included); leave out for your own device: the generic simulator then speaks whatever the profile says (and says so)", None)
    watchdog: Table | None = F("the device's own command timeout: `[device.watchdog]` (below)", None)

    @model_validator(mode="after")
    def _known(self):
        if self.model is not None and self.model not in DEVICE_MODELS:
            raise _fail(f"unknown model {self.model!r}; known: {', '.join(DEVICE_MODELS)} "
                        "(leave it out for a device of your own)", "model")
        return self


class WatchdogSection(_Model):
    timeout_ms: Annotated[float | None, _rule(lambda v: 0 < v < 60_000, "must be in (0, 60000) ms, not {v:g}")] = F(
        "the device's own command timeout, ms: after this long without a valid command it drops its torque by itself (the last line of defence if the host dies)", None)
    enabled_by_default: bool | None = F("whether the device ships with that watchdog on (ODrive: off; Cascadia, VESC: on)", None)
    enabled: bool | None = F("whether it is on in *your* device's configuration (default: `enabled_by_default`); `hil bench --arm` refuses a device whose watchdog is not on, or not declared, unless `--accept-no-device-watchdog`", None)

    @model_validator(mode="after")
    def _timeout(self):
        on = self.enabled if self.enabled is not None else self.enabled_by_default
        if on and self.timeout_ms is None:
            raise _fail("an enabled watchdog needs timeout_ms")
        return self


# -- [command] and [feedback]: which signal carries what --------------------------------------
class CommandSection(_Model):
    message: str | None = F(_MSG, None)
    torque: Table | None = F("the torque set-point signal: `{ signal, scale, offset }`, signal = T * scale + offset (T in N*m)", None)
    current: Table | None = F("a current set-point instead of torque: `{ signal, torque_constant }` (N*m/A), signal = T / torque_constant * scale + offset", None)
    mode: Table | None = F("optional enable in the command frame: `{ signal, values = { OFF = .., ENABLE = .., RESET = .. }, lockout }`; leave out for a device enabled by a state request or by the set-point itself", None)
    state_request: Table | None = F("optional state-request message: `{ message, signal, values = { NAME = raw }, enable_requires, reset }`", None)


class SignalMap(_Model):
    message: str | None = F(_MSG, None)
    signal: str = F(_SIG)


class TorqueMap(SignalMap):
    scale: Annotated[float, _rule(lambda v: v != 0.0, "must not be 0")] = F("signal units per N*m (default 1)", 1.0)
    offset: float = F("signal value at 0 N*m (default 0)", 0.0)


class CurrentMap(SignalMap):
    torque_constant: Annotated[float, _rule(lambda v: v > 0.0, "must be > 0 N*m/A, not {v:g}")] = F("kt, N*m per A (> 0)")
    scale: Annotated[float, _rule(lambda v: v != 0.0, "must not be 0")] = F("signal units per A (default 1)", 1.0)
    offset: float = F("signal value at 0 A (default 0)", 0.0)


RawValues = Annotated[Table, _kind(lambda v: isinstance(v, dict) and bool(v), "a table of NAME = raw value")]


class ModeMap(SignalMap):
    values: RawValues = F("abstract mode -> raw value (or list of raw values): OFF and ENABLE required, RESET optional", kind="table")
    lockout: bool = F("the device ignores ENABLE until it has received OFF (Cascadia's enable lockout); the start-up must then send OFF first", False)


class RequestMap(_Model):
    message: str = F(_MSG)
    signal: str = F(_SIG)
    values: RawValues = F("request name -> raw value (e.g. `IDLE = 1, CLOSED_LOOP = 8`)", kind="table")
    enable_requires: str | None = F("the request that enables the device (it follows its set-point only after it)", None)
    reset: str | None = F("the request that clears latched faults", None)


def _table_or_model(v):
    if v != "model" and not isinstance(v, dict):
        raise _fail(f"must be a table like {{ signal = \"NAME\" }} or \"model\", not {v!r}")
    return v


class FeedbackSection(_Model):
    message: str | None = F(_MSG, None)
    torque: Annotated[Any, AfterValidator(_table_or_model)] = F("measured torque `{ signal, scale, offset }`; `\"model\"` for a device that reports neither torque nor current: the commanded torque through the motor model (eq. 12) stands in, flagged not measured in the run record, the metrics and `hil decode --profile`", None, kind="table or \"model\"")
    current: Table | None = F("measured current instead of torque: `{ signal, torque_constant }` (torque = kt * current)", None)
    speed: Table | None = F("motor speed `{ signal, unit, pole_pairs, scale, offset }`", None)
    state: Table | None = F("optional device state: `{ signal, values }` or `{ rules = [...], otherwise, fault_on_faults }`; leave out for a device that reports none (then ENABLED while its feedback is valid)", None)
    faults: Table | None = F("optional faults: `{ flags = { watchdog = \"SIG\" } }`, `{ signal, bits = { overspeed = 0x04 } }`, or `{ words = [ { message, signal, bits, other }, ... ] }`", None)
    limited: Table | None = F("optional torque-limited flag `{ signal }`", None)


class SpeedMap(SignalMap):
    unit: str = F("`rad/s`, `rpm` (mechanical r/min), `erpm` (electrical r/min, needs pole_pairs) or `turns/s`")
    pole_pairs: Annotated[int | None, _rule(lambda v: v >= 1, "must be a positive integer, not {v}")] = F("with unit erpm: the motor's pole pairs", None)
    scale: Annotated[float, _rule(lambda v: v != 0.0, "must not be 0")] = F("extra factor on the unit (default 1)", 1.0)
    offset: float = F("signal value at standstill", 0.0)

    @model_validator(mode="after")
    def _unit(self):
        if self.unit not in SPEED_UNITS:
            raise _fail(f"unknown unit {self.unit!r} (one of {', '.join(SPEED_UNITS)})", "unit")
        if self.unit == "erpm" and self.pole_pairs is None:
            raise _fail("unit 'erpm' needs pole_pairs = N (the motor's pole pairs)", "pole_pairs")
        if self.unit != "erpm" and self.pole_pairs is not None:
            raise _fail(f"pole_pairs only applies to unit 'erpm', not {self.unit!r}", "pole_pairs")
        return self


State = Annotated[str, _before(lambda v: v in STATES, f"unknown state {{v!r}} (one of {', '.join(STATES)})")]


class StateSection(_Model):
    message: str | None = F(_MSG, None)
    signal: str | None = F("single-signal form: the state signal", None)
    values: Table | None = F("single-signal form: OFF / READY / ENABLED / FAULT -> raw value or list", None)
    rules: Annotated[list[Table] | None, _kind(lambda v: isinstance(v, list) and bool(v), "a list of { state = \"ENABLED\", when = { SIGNAL = value } }")] = F(
        "composed form: `[ { state = \"ENABLED\", when = { Axis_State = 8 } }, ... ]`, tried in order; `when` maps signals of the message to a raw value or list", None, kind="array of tables")
    otherwise: State | None = F("composed form: the state when no rule matches (default: UNKNOWN, which never counts as ENABLED)", None, kind="string")
    fault_on_faults: bool = F("any fault bit of `[feedback].faults` reads as FAULT (ODrive: a non-zero Axis_Error)", False)


class StateRule(_Model):
    """One of [feedback.state].rules (no key of its own in the reference: its parent's meaning)."""
    state: State
    when: Annotated[Table, _kind(lambda v: isinstance(v, dict) and bool(v), "a table of SIGNAL = value or [values]")]


class FaultsSection(_Model):
    message: str | None = F(_MSG, None)
    flags: Table | None = F("abstract fault -> 1-bit signal: watchdog, overspeed, overcurrent, overtemp", None)
    signal: str | None = F("an error word", None)
    bits: Table | None = F("abstract fault -> mask in the error word", None)
    other: bool = F("a set bit no mask names counts as fault \"other\" (default true)", True)
    words: Annotated[list[Table] | None, _kind(lambda v: isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v), "a list of { message, signal, bits = { ... } }")] = F(
        "several error words: `{ message, signal, bits, other }` each", None, kind="array of tables")


class FaultWord(_Model):
    """One of [feedback.faults].words (or the single-word form of [feedback.faults] itself)."""
    message: str | None = None
    signal: str
    bits: Table = {}
    other: bool = True


class LimitedMap(SignalMap):
    pass


# -- [messages.<NAME>] ------------------------------------------------------------------------
def _e2e_value(v):
    if not isinstance(v, (str, dict)):
        raise _fail(f"must be a preset name or a table, not {v!r}")
    return v


Number = Annotated[float, _kind(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number")]


class MessageSection(_Model):
    e2e: Annotated[Any, AfterValidator(_e2e_value)] = F("`\"none\"`, `\"dbc\"`, or a scheme table (below)", None, kind="string or table")
    constants: Annotated[dict[str, Number], _kind(lambda v: isinstance(v, dict), "a table of signal = value")] = F(
        "signal -> value for signals the profile does not map (the sender fills them)", {}, kind="table")
    cycle_ms: Positive | None = F("the message's period, ms, when the DBC gives none or the device is configured otherwise; every cyclic command and feedback message needs one", None)


Byte = Annotated[int | None, _rule(lambda v: 0 <= v <= 0xFF, "must be 0..0xFF (CRC-8), not {v:#x}")]


def _data_id(v):
    if isinstance(v, list):
        if not all(_is_int(x) and 0 <= x <= 0xFF for x in v):
            raise _fail("a data-ID list holds bytes 0..0xFF")
        return tuple(v)
    if v is not None and not (_is_int(v) and 0 <= v <= 0xFFFF):
        raise _fail(f"must be 0..0xFFFF or a list of bytes, not {v!r}")
    return v


class E2ESection(_Model):
    preset: Annotated[str, _before(lambda v: v in PRESET_NAMES, f"unknown preset {{v!r}} (one of {', '.join(PRESET_NAMES)})")] = F(
        "`crc8` (default), `autosar_p1`, `autosar_p2`, `dbc`, `none`", "crc8", kind="string")
    counter: str | None = F("the alive-counter signal", None)
    crc: str | None = F("the 8-bit CRC signal", None)
    counter_modulo: int | None = F("counter runs 0..modulo-1 (default: the signal's DBC maximum + 1)", None)
    max_delta_counter: int | None = F("the largest accepted counter jump", None)
    poly: Byte = F("CRC-8 polynomial (normal form, e.g. 0x1D, 0x2F, 0xD5)", None, kind="integer")
    init: Byte = F("CRC register start value", None, kind="integer")
    xor_out: Byte = F("final XOR", None, kind="integer")
    reflect: bool = F("reflect input and output (CRC-8/MAXIM style)", False)
    reflect_in: bool | None = F("reflect each input byte", None, kind="boolean")
    reflect_out: bool | None = F("reflect the register before the final XOR", None, kind="boolean")
    # Only its type here: its shape and range need the frame's length (checks.CrossChecks._scheme
    # says "must be [first_byte, end_byte] inside the N-byte frame" for every wrong value).
    crc_range: list | None = F("`[first_byte, end_byte]` covered (default: every byte but the CRC's)", None, kind="array")
    crc_byte_order: Literal["forward", "reverse"] = F("`forward` (default) or `reverse`: the covered bytes enter the CRC last byte first (comma body)",
                                                      "forward", kind="string", bad="must be \"forward\" or \"reverse\", not {v!r}")
    data_id: Annotated[Any, AfterValidator(_data_id)] = F("16-bit data ID, or a list of bytes indexed by the counter (profile 2)", None, kind="integer or array")
    data_id_mode: str | None = F("`both`, `low`, `alt`, `list`, `none`", None)
    data_id_position: str | None = F("`before` or `after` the payload", None)
    data_id_node: bool = F("add the wheel's node ID to data_id (node-addressed messages)", False)


# -- [[startup]], [[shutdown]], [[reset]] -----------------------------------------------------
NonNegative = Annotated[float, _rule(lambda v: v >= 0, "must be >= 0")]


class StepEntry(_Model):
    mode: str | None = F("set the cyclic command's mode (OFF / ENABLE / RESET)", None)
    for_ms: NonNegative | None = F("with mode: hold it this long", None)
    request: str | None = F("send a state request (a name of `[command.state_request].values`)", None)
    send: Annotated[Table | None, _kind(lambda v: isinstance(v, dict), "{ message = \"NAME\", signals = { ... } }")] = F(
        "send raw frames `{ message, signals }` (a template: one per wheel; a 0-byte message needs no signals)", None)
    wait_ms: Positive | None = F("wait", None)
    wait_state: str | None = F("wait until every wheel reports this state", None)
    timeout_ms: Positive | None = F("with wait_state: fail after this long", None)

    @model_validator(mode="after")
    def _one_action(self):
        acts = [a for a in STEP_ACTIONS if a in self.model_fields_set]
        if len(acts) != 1:
            raise _fail(f"needs exactly one of {', '.join(STEP_ACTIONS)} (got {', '.join(acts) or 'none'})")
        for key, act in (("for_ms", "mode"), ("timeout_ms", "wait_state")):
            if acts != [act] and key in self.model_fields_set:
                raise _fail(f"{key} goes with {act}", key)
        if acts == ["wait_state"] and self.timeout_ms is None:
            raise _fail("missing key 'timeout_ms'")
        return self

    @property
    def action(self) -> str:
        return next(a for a in STEP_ACTIONS if getattr(self, a) is not None)


class SendStep(_Model):
    message: str
    signals: Annotated[dict[str, Number], _kind(lambda v: isinstance(v, dict), "a table")] = {}


class VectorEntry(_Model):
    """[[vectors]]: documented here; checked by `hil.profiles.vectors` against the codec."""
    source: str = F("where the frame comes from (manual section, log file): required")
    id: int = F("the raw frame ID")
    extended: bool | None = F("29-bit ID (default: as the message)", None, kind="boolean")
    data: str = F("the payload bytes in hex, e.g. `\"00 00 C0 3F\"`")
    message: str | None = F("the DBC message (template) expected for this ID", None)
    signals: Table = F("signal -> value, every signal but counter and CRC; encoded, the bytes must equal `data`, decoded, the values must equal these", {})
    counter: int | None = F("for protected frames: the alive counter the frame carries", None)
    wheel: str | None = F("FL/FR/RL/RR: also check the profile's mapping of this frame for that wheel", None)
    torque_nm: float | None = F("with wheel: the torque (N*m, vehicle sign convention) the frame means, through the profile's scale, torque constant and sign", None)
    speed_rads: float | None = F("with wheel: the motor speed (rad/s, vehicle sign convention) the frame means", None)
    state: str | None = F("with wheel: the state (OFF, READY, ENABLED, FAULT) the frame means through the profile's state rules", None)
    faults: list[str] | None = F("with wheel: the fault bits (watchdog, overspeed, overcurrent, overtemp, other) the frame means; `[]`: none", None, kind="array")
    mode: str | None = F("with wheel: the command mode (OFF, ENABLE, RESET) the command frame carries through the profile's modes", None)
    request: str | None = F("with wheel: the state request the frame carries through the profile's [commands] request values", None)


class ProfileFile(_Model):
    """The file's top level: which tables it may hold."""
    profile: Table
    device: Table | None = None
    wheels: Table | None = None
    command: Table | None = None
    feedback: Table | None = None
    messages: Table | None = None
    startup: Annotated[list[Any], _kind(lambda v: isinstance(v, list), "an array of tables ([[startup]])")] = []
    shutdown: Annotated[list[Any], _kind(lambda v: isinstance(v, list), "an array of tables ([[shutdown]])")] = []
    reset: Annotated[list[Any], _kind(lambda v: isinstance(v, list), "an array of tables ([[reset]])")] = []
    vectors: Any = None  # checked by hil.profiles.vectors


# The reference's sections, in its order: section (as written in TOML, `<W>` a wheel, `<NAME>` a
# DBC message name or template, `[]` an array of tables) -> its model.
SECTIONS: dict[str, type[_Model]] = {
    "profile": ProfileSection, "wheels.<W>": WheelSection, "command": CommandSection,
    "command.torque": TorqueMap, "command.current": CurrentMap, "command.mode": ModeMap,
    "command.state_request": RequestMap, "feedback": FeedbackSection, "feedback.torque": TorqueMap,
    "feedback.current": CurrentMap, "feedback.speed": SpeedMap, "feedback.state": StateSection,
    "feedback.faults": FaultsSection, "feedback.limited": LimitedMap, "messages.<NAME>": MessageSection,
    "messages.<NAME>.e2e": E2ESection, "startup[] / shutdown[] / reset[]": StepEntry, "device": DeviceSection,
    "device.watchdog": WatchdogSection, "vectors[]": VectorEntry,
}

_WORDS = {str: "string", int: "integer", float: "number", bool: "boolean", dict: "table", list: "array", tuple: "array"}


def keys(model: type[_Model]) -> tuple[str, ...]:
    """The keys a table of this model may hold, in declaration order."""
    return tuple(model.model_fields)


def _kind_of(t) -> str:
    origin, args = get_origin(t), get_args(t)
    if origin is Annotated:
        return _kind_of(args[0])
    if origin is Literal:
        return _WORDS[type(args[0])]
    if origin in (Union, UnionType):
        return " or ".join(_kind_of(a) for a in args if a is not type(None))
    if origin is list:
        inner = _kind_of(args[0])
        return f"array of {inner}s" if inner in ("string", "table") else "array"
    return _WORDS.get(origin or t, "table")


def key_docs(model: type[_Model]) -> dict[str, tuple[str, str]]:
    """key -> (type as the reference shows it, meaning)."""
    return {n: ((f.json_schema_extra or {}).get("kind") or _kind_of(f.annotation), f.description or "")
            for n, f in model.model_fields.items()}


# -- pydantic's errors as the checker's one-line messages ------------------------------------
_TYPES = {"string_type": "str", "int_type": "int", "int_from_float": "int", "float_type": "int/float",
          "bool_type": "bool", "list_type": "list", "tuple_type": "list"}


def problems(exc: ValidationError, model: type[_Model]) -> list[tuple[tuple, str]]:
    """(key path inside the table, message) for each of pydantic's errors."""
    out = []
    for e in exc.errors(include_url=False):
        loc, t, v = tuple(e["loc"]), e["type"], e.get("input")
        field = model.model_fields.get(loc[0]) if loc and isinstance(loc[0], str) else None
        if t == "extra_forbidden":
            msg = f"unknown key {loc[-1]!r} (expected one of: {', '.join(keys(model))})"
        elif t == "missing":
            loc, msg = loc[:-1], f"missing key {loc[-1]!r}"
        elif t in ("dict_type", "model_type"):
            msg = f"must be a table, not {type(v).__name__}"
        elif t in _TYPES:
            msg = f"must be {_TYPES[t]}, not {type(v).__name__} ({v!r})"
        elif t == "finite_number":
            msg = f"must be a finite number, not {v}"
        elif t == "literal_error" and field is not None and (field.json_schema_extra or {}).get("bad"):
            msg = field.json_schema_extra["bad"].replace("{v!r}", repr(v))
        elif t == "hil":
            msg = e["msg"]
            if (e.get("ctx") or {}).get("key"):
                loc = loc + (e["ctx"]["key"],)
        else:
            msg = e["msg"]
        out.append((loc, msg))
    return out
