"""A sweep spec: the base settings of every run, grid axes and seeded random axes, as points.

A spec is TOML (or built in code, as `hil compare` does):

    [sweep]
    seed = 18              # the random axes' seed (same seed: same samples)
    timeout_s = 300        # wall-time limit of one run; over it the row's status is "timeout"
    spin_beta_deg = 10     # max |beta| at or above which a finished run's status is "spin"

    [base]                 # `hil run`'s settings for every run (same names as the columns)
    scenario = "fishhook"
    duration_s = 5.0

    [grid]                 # the full cross product, in the order written
    controller = ["off", "dyc", "yric"]
    speed_kmh = [40, 60, 80]
    [grid.case]            # a linked axis: these values move together (column `case` = 1, 2, ...)
    speed_kmh = [60, 60, 80, 80]
    mu = [0.6, 0.85, 0.6, 0.85]

    [random]               # N samples, crossed with every grid point (common random numbers)
    method = "lhs"         # "lhs": Latin hypercube (scipy.stats.qmc); "mc": plain Monte Carlo
    samples = 16
    mu = { low = 0.3, high = 0.9 }                       # uniform on [low, high]
    "vehicle.m" = { nominal = 1413.0, spread = 0.1 }     # uniform on nominal * (1 +/- spread)
    "vehicle.h" = { nominal = 0.71, spread = 0.05, distribution = "normal" }  # sd = spread * nominal

A point is a dict of inputs (axis name -> value); its key is a hash of the complete inputs,
so the same run has the same key in every spec and `--resume` can recognise it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hil.errors import HilError

# The settings of `hil run` a spec may set or sweep: name -> (type, unit or None).
RUN_INPUTS = {
    "scenario": (str, None),  # dlc | sine | fishhook | a scenario file
    "speed_kmh": (float, "km/h"),
    "mu": (float, None),
    "controller": (str, None),  # yric | dyc | dyc-gated | off
    "controller_options": (tuple, None),  # ControllerConfig settings as KEY=VALUE, e.g. ["ltr_output=loads"]
    "horizon_ms": (float, "ms"),  # the MPC's prediction horizon (default: the paper's 50 ms)
    "duration_s": (float, "s"),
    "tick_ms": (float, "ms"),
    "controller_period_ms": (float, "ms"),
    "mpc_dt_ms": (float, "ms"),
    "profile": (str, None),  # inverter profile (a shipped name or a .toml file)
    "inject": (tuple, None),  # fault-injection specs (hil.buses.faults), e.g. ["drop:INV_*_STATUS:0.2"]
    "stability_params": (str, None),  # `hil phase-plane --write-params` JSON
    "state": (str, None),  # truth | estimated (what feeds the controller's state)
    "sensors": (str, None),  # production | ideal
    "sensor_seed": (int, None),
}
# Plant and controller parameters: "<group>.<field>" of controller.params.Params.
PARAM_GROUPS = ("vehicle", "motor", "stability", "tyre")
# Columns of a result row that are not inputs (they must not be used as axis names).
RESERVED = {"key", "point", "status", "error", "spin"}
METHODS = {"lhs": "Latin hypercube (scipy.stats.qmc.LatinHypercube)", "mc": "plain Monte Carlo (numpy Generator)"}
MAX_POINTS = 100_000  # runs in one spec (at a few seconds each, more than a day on 8 workers)
MAX_SEED = 2**63 - 1


@dataclass(frozen=True)
class RandomAxis:
    name: str
    distribution: str  # "uniform" | "normal"
    low: float | None = None
    high: float | None = None
    nominal: float | None = None
    spread: float | None = None

    def value(self, u: float) -> float:
        """The axis value for a uniform sample u in [0, 1)."""
        if self.distribution == "uniform":
            return self.low + u * (self.high - self.low)
        from scipy.stats import norm

        sd = abs(self.spread * self.nominal)
        v = float(norm.ppf(min(max(u, 1e-12), 1.0 - 1e-12), loc=self.nominal, scale=sd))
        if self.low is not None:  # optional truncation, e.g. to keep a mass positive
            v = max(v, self.low)
        if self.high is not None:
            v = min(v, self.high)
        return v

    def describe(self) -> str:
        if self.distribution == "normal":
            return f"{self.name}: normal, mean {self.nominal:g}, sd {abs(self.spread * self.nominal):g}"
        return f"{self.name}: uniform on [{self.low:g}, {self.high:g}]"


@dataclass
class Spec:
    base: dict = field(default_factory=dict)
    # Each grid entry: (label, {input name: [values]}); a plain axis has one input named like its label
    # and no label column; a linked group `case` adds a column `case` with its labels.
    grid: list = field(default_factory=list)
    random_axes: list[RandomAxis] = field(default_factory=list)
    method: str = "lhs"
    samples: int = 0
    seed: int = 0
    timeout_s: float = 300.0
    spin_beta_deg: float = 10.0
    name: str = "sweep"

    # ---- building -------------------------------------------------------------------------
    def points(self) -> list[dict]:
        """Every point, in a stable order: grid points (first axis slowest), each crossed with the
        random samples (sample index fastest). Each: {"index", "key", "inputs", "tags"}."""
        check_inputs(self.base, "[base]")
        axes = []
        for label, group in self.grid:
            n = len(next(iter(group.values())))
            linked = len(group) > 1 or label not in group
            labels = group.get(label) if linked else None
            entries = []
            for i in range(n):
                inputs = {k: v[i] for k, v in group.items() if k != label or not linked}
                tags = {}
                if linked:  # a linked group: its label column
                    tags[label] = labels[i] if labels is not None else i + 1
                entries.append((inputs, tags))
            axes.append(entries)
        n_points = max(1, self.samples if self.random_axes else 1)
        for entries in axes:
            n_points *= len(entries)
        if n_points > MAX_POINTS:
            raise HilError(f"spec {self.name}: {n_points} points, more than the {MAX_POINTS} a sweep may have "
                           "(fewer grid values or samples, or several specs)")
        samples = self.random_samples()
        out: list[dict] = []
        seen: dict[str, int] = {}
        checked: dict = {}
        for combo in itertools.product(*axes) if axes else [()]:
            g_inputs, g_tags = {}, {}
            for inputs, tags in combo:
                g_inputs.update(inputs)
                g_tags.update(tags)
            for j, sample in enumerate(samples):
                inputs = {**run_defaults(), **self.base, **g_inputs, **sample}
                inputs = {k: canonical(k, v) for k, v in inputs.items()}
                check_point(inputs, checked, f"spec {self.name}")
                tags = dict(g_tags)
                if self.random_axes:
                    tags["sample"] = j
                key = point_key(inputs)
                if key in seen:
                    raise HilError(f"spec {self.name}: the point {describe_inputs(inputs)} comes twice "
                                   f"(points {seen[key]} and {len(out)}); remove the repeated value")
                seen[key] = len(out)
                out.append({"index": len(out), "key": key, "inputs": inputs, "tags": tags,
                            "timeout_s": self.timeout_s, "spin_beta_deg": self.spin_beta_deg})
        return out

    def random_samples(self) -> list[dict]:
        if not self.random_axes:
            return [{}]
        import numpy as np

        d, n = len(self.random_axes), self.samples
        if self.method == "lhs":
            from scipy.stats import qmc

            try:
                engine = qmc.LatinHypercube(d=d, rng=np.random.default_rng(self.seed))
            except TypeError:  # scipy < 1.15 names it seed
                engine = qmc.LatinHypercube(d=d, seed=np.random.default_rng(self.seed))
            u = engine.random(n)
        else:
            u = np.random.default_rng(self.seed).random((n, d))
        return [{ax.name: ax.value(float(u[j, i])) for i, ax in enumerate(self.random_axes)} for j in range(n)]

    def describe(self) -> str:
        parts = [f"{len(self.points())} runs"]
        for label, group in self.grid:
            n = len(next(iter(group.values())))
            parts.append(f"{label} x{n}" if len(group) == 1 else f"{label} ({', '.join(group)}) x{n}")
        if self.random_axes:
            parts.append(f"{self.samples} samples by {METHODS[self.method]}, seed {self.seed}: "
                         + "; ".join(a.describe() for a in self.random_axes))
        return ", ".join(parts)

    def input_columns(self) -> list[str]:
        cols = list(run_defaults()) + list(self.base)
        for label, group in self.grid:
            cols += [k for k in group if k in RUN_INPUTS or is_param(k)]
        cols += [a.name for a in self.random_axes]
        return list(dict.fromkeys(cols))

    def meta(self) -> dict:
        """What the results file keeps of the spec (its schema metadata `hil.sweep`)."""
        return {"name": self.name, "grid_axes": [k for k in self.map_axes() if k not in
                                                 {a.name for a in self.random_axes}],
                "random_axes": [a.name for a in self.random_axes],
                "random": [a.describe() for a in self.random_axes], "method": self.method if self.random_axes
                else None, "seed": self.seed, "samples": self.samples, "spin_beta_deg": self.spin_beta_deg,
                "timeout_s": self.timeout_s}

    def map_axes(self) -> list[str]:
        """The numeric axes a stability map can be drawn over (grid first, then random)."""
        cols = []
        for label, group in self.grid:
            cols += [k for k in group if (k in RUN_INPUTS and RUN_INPUTS[k][0] is float) or is_param(k)]
        return list(dict.fromkeys(cols + [a.name for a in self.random_axes]))


# ---- names and values ---------------------------------------------------------------------------
def run_defaults() -> dict:
    """`hil run`'s manoeuvre, speed, friction and controller when a spec does not set them: every
    row names them, and a spec that leaves them out gives the same keys as one that spells them."""
    from hil.sweep.point import run_options

    ns = run_options({})
    return {"scenario": ns.scenario, "speed_kmh": float(ns.speed), "mu": float(ns.mu), "controller": ns.controller}


def is_param(name: str) -> bool:
    return "." in name and name.split(".", 1)[0] in PARAM_GROUPS


def check_name(name: str, where: str) -> None:
    if name in RUN_INPUTS:
        return
    if is_param(name):
        from controller.params import DEFAULT

        group, fld = name.split(".", 1)
        obj = getattr(DEFAULT, group)
        names = {f.name for f in dataclasses.fields(obj)}
        if fld not in names:
            raise HilError(f"{where}: {name!r}: {group} parameters have no field {fld!r} "
                           f"(fields: {', '.join(sorted(names))})")
        if not isinstance(getattr(obj, fld), (int, float)) or isinstance(getattr(obj, fld), bool):
            raise HilError(f"{where}: {name!r} is not a numeric parameter")
        return
    raise HilError(f"{where}: unknown axis {name!r} (choose from {', '.join(RUN_INPUTS)}, "
                   f"or a parameter such as vehicle.m, tyre.c_y, stability.safety_factor)")


def canonical(name: str, value):
    """One representation per value, so 60 and 60.0 give the same point and the same key."""
    kind = RUN_INPUTS.get(name, (float, None))[0]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise HilError(f"{name} = {value!r}: a number is needed")
        v = float(value)
        if not math.isfinite(v):
            raise HilError(f"{name} = {value!r}: not a finite number")
        return v
    if kind is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise HilError(f"{name} = {value!r}: a whole number is needed")
        return int(value)
    if kind is tuple:
        if isinstance(value, str):
            value = [x for x in value.split(",") if x.strip()]
        if not isinstance(value, (list, tuple)) or not all(isinstance(x, str) for x in value):
            raise HilError(f"{name} = {value!r}: a list of strings is needed")
        return tuple(x.strip() for x in value)
    if not isinstance(value, str):
        raise HilError(f"{name} = {value!r}: a string is needed")
    return value


def check_inputs(inputs: dict, where: str) -> None:
    for k in inputs:
        check_name(k, where)


def check_point(inputs: dict, cache: dict, where: str) -> None:
    """A point's values as `hil run` would take them, at load (not on a worker, row after row):
    each parameter in its physical range (`hil.validate.PARAM_RANGES`), the parameters together
    (roll axis above the ground), and the run's settings through `RunConfig.validate` (ranges,
    controller and scenario names, periods, the profile), once per distinct combination."""
    from controller.params import DEFAULT
    from hil.validate import InputError, param_range, plant_params

    params = {k: v for k, v in inputs.items() if is_param(k)}
    for k, v in params.items():
        if (k, v) not in cache:
            group, fld = k.split(".", 1)
            rng = param_range(k, getattr(getattr(DEFAULT, group), fld))
            if not rng.ok(v):
                raise HilError(f"{where}: {k} = {v:g} is outside its physical range: {rng.allowed()}")
            cache[(k, v)] = True
    pkey = tuple(sorted(params.items()))
    if params and ("params", pkey) not in cache:
        from dataclasses import replace

        groups: dict = {}
        for k, v in params.items():
            group, fld = k.split(".", 1)
            groups.setdefault(group, {})[fld] = v
        p = DEFAULT
        for group, fields in groups.items():
            p = replace(p, **{group: replace(getattr(p, group), **fields)})
        try:
            plant_params(p, where)
        except InputError as exc:
            raise HilError(str(exc)) from None
        cache[("params", pkey)] = True
    rkey = tuple(sorted((k, v) for k, v in inputs.items() if k in RUN_INPUTS and k not in ("speed_kmh", "mu")))
    if ("run", rkey) not in cache:
        from hil.loop.session import resolve
        from hil.sweep.point import run_config

        try:  # the whole resolution a run makes (fields, the port, periods and wire cycles, the fault plan)
            resolve(run_config({k: v for k, v in inputs.items() if k in RUN_INPUTS}))
        except HilError as exc:
            raise HilError(f"{where}: the point {describe_inputs(inputs)}: {exc}") from None
        cache[("run", rkey)] = True
    for k in ("speed_kmh", "mu"):
        if k in inputs and (k, inputs[k]) not in cache:
            from hil.validate import RANGES

            if not RANGES[k].ok(inputs[k]):
                raise HilError(f"{where}: {k} = {inputs[k]:g}: {RANGES[k].allowed()}")
            cache[(k, inputs[k])] = True


def point_key(inputs: dict) -> str:
    """A stable 16-hex-digit key of the complete inputs (floats by their exact repr)."""
    text = json.dumps({k: (list(v) if isinstance(v, tuple) else v) for k, v in sorted(inputs.items())},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def describe_inputs(inputs: dict) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in inputs.items())


# ---- TOML -----------------------------------------------------------------------------------------
def load_spec(path: str | Path) -> Spec:
    from hil.validate import read_data_text

    p = Path(path)
    text = read_data_text(p, "sweep spec")  # size and nesting refused before tomllib sees it
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise HilError(f"sweep spec {p}: nested too deeply to read") from None
    except tomllib.TOMLDecodeError as exc:
        raise HilError(f"{p}: not valid TOML: {exc}") from None
    return spec_from_dict(data, p.stem, where=str(p))


def spec_from_dict(data: dict, name: str = "sweep", where: str = "spec") -> Spec:
    """A sweep spec from its tables: [sweep] (name, seed, limits), [base] (the inputs every run
    shares), [grid] (axes and linked groups), [random] (sampled axes); every value is checked
    here (HilError naming `where` and the table), not on a worker."""
    unknown = set(data) - {"sweep", "base", "grid", "random"}
    if unknown:
        raise HilError(f"{where}: unknown table(s) {', '.join(sorted(unknown))} (sweep, base, grid, random)")
    if not data:
        raise HilError(f"{where}: the spec is empty: give at least one of [base], [grid], [random] "
                       "(see examples/sweep-small.toml)")
    spec = _sweep_table(dict(data.get("sweep", {})), name, where)
    base = data.get("base", {})
    check_inputs(base, f"{where}: [base]")
    spec.base = {k: canonical(k, v) for k, v in base.items()}
    for label, values in data.get("grid", {}).items():
        if isinstance(values, dict):  # a linked group
            spec.grid.append((label, _linked_group(label, values, where)))
        else:
            check_name(label, f"{where}: [grid]")
            if not isinstance(values, list) or not values:
                raise HilError(f"{where}: [grid] {label} must be a non-empty list")
            spec.grid.append((label, {label: values}))
    rnd = dict(data.get("random", {}))
    if rnd:
        _random_table(spec, rnd, where)
    names = [k for _, g in spec.grid for k in g] + [a.name for a in spec.random_axes]
    dup = {k for k in names if names.count(k) > 1}
    if dup:
        raise HilError(f"{where}: axis {', '.join(sorted(dup))} is swept twice")
    spec.points()  # every value checked now, not on a worker
    return spec


def _sweep_table(sw: dict, name: str, where: str) -> Spec:
    """[sweep]: the spec's name (default: the file's), its seed and the per-run limits."""
    given = sw.pop("name", name)
    if not isinstance(given, str) or not given.strip() or len(given) > 100 or any(
            c in given for c in "/\\") or not given.isprintable():
        raise HilError(f"{where}: [sweep] name must be a short text without / or \\ (it names the results), "
                       f"not {given!r}")
    spec = Spec(name=given)
    if "seed" in sw:
        seed = sw.pop("seed")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise HilError(f"{where}: [sweep] seed must be a whole number in [0, 2^63 - 1], not {seed!r}")
        spec.seed = seed
    for k, lo, hi in (("timeout_s", 0.0, 7 * 86400.0), ("spin_beta_deg", 0.0, 180.0)):
        if k in sw:
            v = sw.pop(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo < v <= hi):
                raise HilError(f"{where}: [sweep] {k} must be a number in ({lo:g}, {hi:g}], not {v!r}")
            setattr(spec, k, float(v))
    if sw:
        raise HilError(f"{where}: [sweep]: unknown key(s) {', '.join(sorted(sw))} (name, seed, timeout_s, spin_beta_deg)")
    return spec


def _linked_group(label: str, values: dict, where: str) -> dict:
    """[grid.LABEL]: inputs that move together (lists of one length), optionally with their labels."""
    group = {}
    for k, v in values.items():
        if k != label:  # `label` itself: the group's labels (default 1, 2, ...)
            check_name(k, f"{where}: [grid.{label}]")
        if not isinstance(v, list) or not v:
            raise HilError(f"{where}: [grid.{label}] {k} must be a non-empty list")
        group[k] = v
    if not any(k != label for k in group):
        raise HilError(f"{where}: [grid.{label}] gives only its labels: a linked group moves inputs "
                       f"together (e.g. speed_kmh = [...] and mu = [...] beside {label})")
    lens = {len(v) for v in group.values()}
    if len(lens) != 1:
        raise HilError(f"{where}: [grid.{label}]: the linked lists must have one length (got "
                       + ", ".join(f"{k} {len(v)}" for k, v in group.items()) + ")")
    if label in RESERVED or label in RUN_INPUTS or is_param(label) or label == "sample":
        raise HilError(f"{where}: [grid.{label}]: name the linked group other than an input or a "
                       "result column (e.g. [grid.case])")
    if label in group and any(not isinstance(x, (str, int, float)) for x in group[label]):
        raise HilError(f"{where}: [grid.{label}] {label}: labels must be numbers or strings")
    return group


def _random_table(spec: Spec, rnd: dict, where: str) -> None:
    """[random]: the sampling method (Latin hypercube or Monte Carlo), the sample count, the axes."""
    method = str(rnd.pop("method", "lhs")).lower()
    if method in ("montecarlo", "monte-carlo", "monte_carlo"):
        method = "mc"
    if method not in METHODS:
        raise HilError(f"{where}: [random] method {method!r}: choose lhs (Latin hypercube) or mc (Monte Carlo)")
    spec.method = method
    n = rnd.pop("samples", None)
    if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_POINTS:
        raise HilError(f"{where}: [random] samples must be a whole number in [1, {MAX_POINTS}]")
    spec.samples = n
    for k, d in rnd.items():
        spec.random_axes.append(_random_axis(k, d, f"{where}: [random]"))
    if not spec.random_axes:
        raise HilError(f"{where}: [random] gives no axis")


def _random_axis(name: str, d, where: str) -> RandomAxis:
    check_name(name, where)
    if RUN_INPUTS.get(name, (float,))[0] is not float:
        raise HilError(f"{where}: {name} is not numeric; sweep it in [grid]")
    if not isinstance(d, dict):
        raise HilError(f"{where}: {name} must be a table such as {{ low = 0.3, high = 0.9 }} "
                       "or {{ nominal = 1413, spread = 0.1 }}")
    d = dict(d)
    dist = str(d.pop("distribution", "uniform")).lower()
    vals = {}
    for k in ("low", "high", "nominal", "spread"):
        if k in d:
            v = d.pop(k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise HilError(f"{where}: {name}.{k} must be a finite number")
            vals[k] = float(v)
    if d:
        raise HilError(f"{where}: {name}: unknown key(s) {', '.join(sorted(d))} "
                       "(low, high, nominal, spread, distribution)")
    if dist == "uniform" and ({"low", "high"} & set(vals)) and ({"nominal", "spread"} & set(vals)):
        raise HilError(f"{where}: {name}: a uniform axis is low and high, or nominal and spread, not both")
    if "spread" in vals and not vals["spread"] > 0:
        raise HilError(f"{where}: {name}.spread must be > 0 (a fraction of the nominal), not {vals['spread']:g}")
    if dist == "uniform":
        if "nominal" in vals and "spread" in vals and "low" not in vals and "high" not in vals:
            half = abs(vals["spread"] * vals["nominal"])
            vals["low"], vals["high"] = vals["nominal"] - half, vals["nominal"] + half
        if "low" not in vals or "high" not in vals or not vals["low"] < vals["high"]:
            raise HilError(f"{where}: {name}: a uniform axis needs low < high, or nominal and spread > 0")
        return RandomAxis(name, "uniform", low=vals["low"], high=vals["high"])
    if dist == "normal":
        if "nominal" not in vals or not vals.get("spread", 0.0) > 0:
            raise HilError(f"{where}: {name}: a normal axis needs nominal and spread > 0 (sd = spread * nominal)")
        return RandomAxis(name, "normal", low=vals.get("low"), high=vals.get("high"),
                          nominal=vals["nominal"], spread=vals["spread"])
    raise HilError(f"{where}: {name}: distribution {dist!r}: choose uniform or normal")
