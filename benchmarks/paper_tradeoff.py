"""YRIC against the paper's DYC: what the roll term buys and what it costs, in numbers.

    python benchmarks/paper_tradeoff.py [--plant NAME] [--scenarios dlc,sine,fishhook] [--case 3]
                                        [--variants NAME,...] [--jobs N] [--json FILE] [--markdown FILE]
    python benchmarks/paper_tradeoff.py --agreement [--cells] [--plant NAME] [--variants NAME,...] [--jobs N]
    python benchmarks/paper_tradeoff.py --describe-plants
    python benchmarks/paper_tradeoff.py --paper-own

Each row is one lockstep closed loop over CAN, as `hil run --scenario S --speed V --mu MU
--controller C [--controller-option K=V] [--horizon MS]` (default case 3: 80 km/h, mu 0.6). Per
row: max |LTR| from the loads and its reduction against no control in the same scenario beside
the paper's at that cell (Tables 5-7: 10.2 / 13.4 / 15.2 % at case 3), RMS sideslip and RMS
yaw-rate error (yaw_rate - omega_d) beside those of the row's DYC (the paper's DYC with the same
shared settings: the input-weight readings apply to DYC as well), RMS(yaw rate) - RMS(omega_d)
(the paper's signed "RMS error of yaw rate": negative when the car turns less than eq. 16 asks
in the RMS), and "meets": the LTR reduction
at least the paper's with RMS sideslip and yaw-rate error no worse than DYC's (the issue's target
per cell).

`--agreement` runs, for each YRIC variant, the 12 cells of Tables 5-7 (dlc, sine, fishhook x
cases 1-4) with no control and its DYC (shared between variants that share them) and prints the
counts of `hil compare --paper --agreement` (`hil.report.paper.agreement`), one line per variant
(`--cells`: the cell-by-cell table per variant).

`--plant` picks a what-if car (`PLANTS`; never the default): Table 1 with one or two parameters
changed, for the controller's model and the plant alike (one `Params`, as everywhere here). Not
tuning: each is a different car, labelled so in docs/controller.md.
Figures in docs/controller.md ("What the targets that do not hold would take").
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# name -> (controller, controller options, horizon ms or None, the DYC variant it is judged against)
_D = "dyc"
YAW_SCALES = (0.01, 0.03, 0.1, 0.3)


def _yaw_weights(scale: float) -> tuple[str, ...]:
    """Table 4's yaw weights (W_beta 0.2, W_omega 20) times `scale`, as controller options."""
    return (f"w_beta={0.2 * scale:g}", f"w_yaw_rate={20.0 * scale:g}")


VARIANTS = {
    "off": ("off", (), None, None),
    "dyc": ("dyc", (), None, None),
    # the input term per 1 ms sample of eq. 23 (each 2 ms move counts twice), for DYC and YRIC alike
    "dyc-wfx-sample": ("dyc", ("w_fx_move_time=0.001",), None, None),
    "yric": ("yric", (), None, _D),
    **{f"yric-wltr-x{s:g}": ("yric", (f"ltr_weight_scale={s:g}",), None, _D) for s in (0.25, 0.5, 2, 4, 8, 16)},
    "yric-h100": ("yric", (), 100.0, _D),
    "yric-h200": ("yric", (), 200.0, _D),
    "yric-loads": ("yric", ("ltr_output=loads",), None, _D),
    "yric-loads-x4": ("yric", ("ltr_output=loads", "ltr_weight_scale=4"), None, _D),
    "yric-ltr-step": ("yric", ("ltr_weight_update=step",), None, _D),
    "yric-wfx-sample": ("yric", ("w_fx_move_time=0.001",), None, "dyc-wfx-sample"),
    # beyond Table 4: Roll mode keeping the yaw weights, with the roll term scaled
    **{f"roll-yaw-x{s:g}": ("yric", ("roll_mode_yaw_weights=true", f"ltr_weight_scale={s:g}"), None, _D)
       for s in (0.25, 0.5, 1, 2, 4)},
    # beyond Table 4: the yaw weights in every mode (the paper's DYC plus the roll term)
    **{f"yaw-always-x{s:g}": ("yric", ("yaw_weights_every_mode=true", f"ltr_weight_scale={s:g}"), None, _D)
       for s in (0.25, 1, 4, 16)},
    # Table 4's yaw weights [W_beta, W_omega] times S against W_Fx, for DYC and YRIC alike (the paper
    # keeps DYC's yaw weights equal to YRIC's). The paper gives the weights no units: read in deg
    # (ours, S = 1) or in rad (S = 1/3283, where DYC does nothing at W_Fx per N^2) they bracket S.
    "dyc-rad": ("dyc", ("weight_units=rad",), None, None),
    **{f"dyc-yaw-x{s:g}": ("dyc", _yaw_weights(s), None, None) for s in YAW_SCALES},
    **{f"yric-yaw-x{s:g}": ("yric", _yaw_weights(s), None, f"dyc-yaw-x{s:g}") for s in YAW_SCALES},
    **{f"yric-yaw-x{s:g}-wltr-x{k:g}": ("yric", _yaw_weights(s) + (f"ltr_weight_scale={k:g}",), None,
                                          f"dyc-yaw-x{s:g}") for s in YAW_SCALES for k in (1.5, 2, 3, 4, 5, 6, 7, 8)},
    # beyond Table 4, at yaw scale S: Roll mode keeping the yaw weights ("roll-yaw"), or the yaw
    # weights in every mode ("yaw-always": the paper's DYC plus the roll term), W_LTR times k
    **{f"{fam}-yaw-x{s:g}-wltr-x{k:g}": ("yric", (f"{opt}=true",) + _yaw_weights(s) + (f"ltr_weight_scale={k:g}",),
                                         None, f"dyc-yaw-x{s:g}")
       for fam, opt in (("roll-yaw", "roll_mode_yaw_weights"), ("yaw-always", "yaw_weights_every_mode"))
       for s in YAW_SCALES for k in (4, 5, 6, 7, 8)},
}
TRADEOFF = ("off", "dyc", "yric", "yric-wltr-x0.25", "yric-wltr-x0.5", "yric-wltr-x2", "yric-wltr-x4",
            "yric-wltr-x8", "yric-wltr-x16", "yric-h100", "yric-h200", "yric-loads", "yric-loads-x4",
            "yric-ltr-step", "dyc-wfx-sample", "yric-wfx-sample", "roll-yaw-x0.25", "roll-yaw-x1", "roll-yaw-x2",
            "roll-yaw-x4", "yaw-always-x0.25", "yaw-always-x1", "yaw-always-x4", "yaw-always-x16")


def _kr_for_stability_factor(f: float) -> float:
    """The rear axle cornering stiffness (N/rad, negative as Table 1's) that makes eq. 16's
    K = m/l^2 (a/kr - b/kf) equal f times Table 1's, with m, a, b and kf kept."""
    from controller.params import VehicleParams

    v = VehicleParams()
    a_over_kr = f * (v.a / v.kr - v.b / v.kf) + v.b / v.kf
    return v.a / a_over_kr


def _understeer_plant(f: float, what: str) -> tuple[dict, str]:
    """A PLANTS entry: Table 1's car with kr set for K = f times Table 1's, labelled with both kr."""
    from controller.params import VehicleParams

    kr = _kr_for_stability_factor(f)
    return {"kr": kr}, f"what-if: {what} (kr {VehicleParams().kr:.0f} -> {kr:.0f} N/rad)"


# What-if cars (not the default plant): name -> (vehicle field overrides, what it is).
# Table 1: hs 0.54 m above a roll axis 0.213 m high (h 0.71 m, unsprung masses at rw), Ix 536.6
# kg m^2 about the roll axis, K_phi 65890 N m/rad, C_phi 5729.6 N m s/rad.
PLANTS = {
    "table1": ({}, "Table 1 (the default plant)"),
    # the roll axis lowered to 0.053 m with h kept: hs 0.70 m; Ix about the roll axis keeps the
    # sprung mass's own inertia (536.6 - 1270 * 0.54^2 = 166.3 kg m^2) plus ms hs^2
    "roll-arm-0.70": ({"hs": 0.70, "ix": 166.3 + 1270.0 * 0.70 ** 2},
                      "what-if: roll arm hs 0.54 -> 0.70 m (roll axis 0.213 -> 0.053 m), Ix 536.6 -> 788.6 kg m^2"),
    # half the roll stiffness, damping ratio kept (C_phi x sqrt(0.5))
    "soft-roll-0.5": ({"k_phi": 65890.1 * 0.5, "c_phi": 5729.6 * 0.5 ** 0.5},
                      "what-if: K_phi x0.5 (32945 N m/rad), C_phi x0.707 (4051 N m s/rad)"),
    # less understeer (a car that turns more per steering angle near the limit, as the paper's
    # CarSim car does in the lane change): the rear axle's cornering stiffness kr set so that eq.
    # 16's stability factor K is f times Table 1's (1.56e-3 s^2/m^2), front axle and all else kept.
    # The controller's model follows (one Params): omega_d rises with the car's own steady gain.
    "understeer-0.5": _understeer_plant(0.5, "K x0.5"),
    "neutral-steer": _understeer_plant(0.0, "K = 0"),
}
AGREEMENT = ("yric", "yric-ltr-step", "yric-wfx-sample", "yric-wltr-x2", "yric-wltr-x4", "yaw-always-x4")


def params_of(plant: str):
    from controller.params import DEFAULT

    fields, _ = PLANTS[plant]
    return DEFAULT if not fields else replace(DEFAULT, vehicle=replace(DEFAULT.vehicle, **fields))


def plant_markdown() -> str:
    """Each car's steady cornering at 0.6 g (eq. 9 linearised): roll angle, the share of the load
    transfer through the springs and dampers (K_phi phi against the roll axis and unsprung masses,
    `controller.model.direct_load_transfer_arm`), the LTR from the loads, the roll mode's
    undamped natural frequency; eq. 16's stability factor K."""
    import math

    from controller.model import direct_load_transfer_arm, roll_axis_height
    from controller.params import G

    out = ["| plant | what it is | roll axis m | roll at 0.6 g deg | springs' share of the load transfer | "
           "LTR at 0.6 g | roll frequency Hz | K s^2/m^2 |", "|---|---|---|---|---|---|---|---|"]
    for name, (_, what) in PLANTS.items():
        v = params_of(name).vehicle
        ay = 0.6 * G
        phi = v.ms * ay * v.hs / (v.k_phi - v.ms * G * v.hs)
        springs, direct = v.k_phi * phi, direct_load_transfer_arm(v) * ay
        ltr = 2.0 * (springs + direct) / (v.m * G * v.bs)
        freq = math.sqrt((v.k_phi - v.ms * G * v.hs) / v.ix) / (2.0 * math.pi)
        out.append(f"| `{name}` | {what} | {roll_axis_height(v):.3f} | {math.degrees(phi):.2f} | "
                   f"{springs / (springs + direct):.3f} | {ltr:.3f} | {freq:.2f} | {v.stability_factor:.2e} |")
    return "\n".join(out)


def one_run(scenario: str, variant: str, speed: float, mu: float, plant: str) -> dict:
    from hil.loop.runner import RunConfig, run

    controller, options, horizon, _ = VARIANTS[variant]
    cfg = RunConfig(scenario=scenario, speed_kmh=speed, mu=mu, controller=controller, controller_options=options,
                    horizon=None if horizon is None else horizon / 1e3, params=params_of(plant),
                    state="truth")  # the paper's tables: its states known
    res = run(cfg)
    m = res.metrics
    keys = ("max_ltr", "rms_beta_deg", "rms_yaw_rate_degps", "yaw_rate_rms_diff_degps", "rms_yaw_rate_error_degps",
            "time_outside_yaw_region_s")
    return {"scenario": scenario, "variant": variant, "speed_kmh": speed, "mu": mu, "plant": plant,
            "error": res.error, **{k: float(m[k]) for k in keys}}


def _run_args(a):
    return one_run(*a)


def run_all(jobs: list[tuple], workers: int) -> list[dict]:
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            return list(ex.map(_run_args, jobs))
    return [one_run(*j) for j in jobs]


COLUMNS = ("scenario", "variant", "max LTR", "vs off %", "paper %", "RMS beta deg", "DYC's", "RMS r err deg/s",
           "DYC's", "RMS r - RMS omega_d deg/s", "meets")


def paper_reduction(scenario: str, case: int) -> float:
    from hil.report.paper import PAPER

    p = PAPER[scenario]["max_ltr"][case]
    return 1.0 - p[2] / p[0]


def markdown(rows: list[dict], case: int) -> str:
    by = {(r["scenario"], r["variant"]): r for r in rows}
    out = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        s, v = r["scenario"], r["variant"]
        off = by[(s, "off")]
        red = 1.0 - r["max_ltr"] / off["max_ltr"]
        pap = paper_reduction(s, case)
        dyc_name = VARIANTS[v][3]
        dyc = by.get((s, dyc_name)) if dyc_name else None
        if dyc is None:
            dyc_beta = dyc_err = meets = "-"
        else:
            ok = (red >= pap and r["rms_beta_deg"] <= dyc["rms_beta_deg"]
                  and r["rms_yaw_rate_error_degps"] <= dyc["rms_yaw_rate_error_degps"])
            dyc_beta, dyc_err = f"{dyc['rms_beta_deg']:.2f}", f"{dyc['rms_yaw_rate_error_degps']:.2f}"
            meets = ("yes" if ok else "no" + (" (LTR)" if red < pap else "")
                     + (" (beta)" if r["rms_beta_deg"] > dyc["rms_beta_deg"] else "")
                     + (" (r err)" if r["rms_yaw_rate_error_degps"] > dyc["rms_yaw_rate_error_degps"] else ""))
        cells = [s, v, f"{r['max_ltr']:.3f}", f"{-100 * red:+.1f}", f"{-100 * pap:+.1f}", f"{r['rms_beta_deg']:.2f}",
                 dyc_beta, f"{r['rms_yaw_rate_error_degps']:.2f}", dyc_err, f"{r['yaw_rate_rms_diff_degps']:+.2f}", meets]
        if r["error"]:
            cells[-1] = f"error: {r['error']}"
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def _as_results(rows: list[dict], variant: str) -> list[dict]:
    """The rows of one YRIC variant, its DYC and no control as `hil compare`'s results (the
    shape `hil.report.paper.agreement` reads)."""
    from hil.report.paper import CASES

    case_of = {v: c for c, v in CASES.items()}
    roles = {"off": "off", VARIANTS[variant][3]: "dyc", variant: "yric"}
    return [{"scenario": {"name": r["scenario"]}, "case": case_of[(r["speed_kmh"], r["mu"])],
             "controller": roles[r["variant"]], "error": r["error"],
             "metrics": {k: r[k] for k in ("max_ltr", "rms_beta_deg", "rms_yaw_rate_degps",
                                           "yaw_rate_rms_diff_degps", "rms_yaw_rate_error_degps")}}
            for r in rows if r["variant"] in roles]


def agreement_cells(rows: list[dict], variants: list[str]) -> str:
    """Per YRIC variant, `hil compare --paper --agreement`'s cell-by-cell table (each cell's
    metrics, ours and the paper's strict order, DYC against none, the LTR reduction)."""
    from hil.report.paper import CASES, COUNTED, agreement_markdown

    return "\n\n".join(f"`{v}` against `{VARIANTS[v][3]}`:\n\n"
                        + agreement_markdown(_as_results(rows, v), COUNTED, tuple(CASES)) for v in variants)


def agreement_rows(rows: list[dict], variants: list[str]) -> str:
    """One line of `hil compare --paper --agreement`'s counts per YRIC variant."""
    from hil.report.paper import CASES, COUNTED, DIFFERS, agreement

    out = ["| YRIC variant | its DYC | strict order holds, ours | agrees with the paper's | DYC differs from none "
           "(> 3 %) | YRIC max-LTR reduction >= the paper's | ... with RMS sideslip and yaw-rate error no worse "
           "than DYC's |", "|---|---|---|---|---|---|---|"]
    for v in variants:
        dyc_name = VARIANTS[v][3]
        cells = [c for c in agreement(_as_results(rows, v), COUNTED, tuple(CASES)) if c["counted"]]
        n = 4 * len(cells)
        ours = sum(m["ours"] for c in cells for m in c["metrics"].values())
        agree = sum(m["ours"] == m["paper"] for c in cells for m in c["metrics"].values())
        differs = sum(c["dyc_vs_none_max_rel"] > DIFFERS for c in cells)
        ltr_ok = [c["ltr_reduction"] >= c["ltr_reduction_paper"] - 1e-12 for c in cells]
        both = sum(ok and c["yric_beta_le_dyc"] and c["yric_rerr_le_dyc"] for ok, c in zip(ltr_ok, cells))
        k = len(cells)
        out.append(f"| `{v}` | `{dyc_name}` | {ours} of {n} | {agree} of {n} | {differs} of {k} | "
                   f"{sum(ltr_ok)} of {k} | {both} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plant", default="table1", help=f"one of {', '.join(PLANTS)}")
    ap.add_argument("--scenarios", default="dlc,sine,fishhook")
    ap.add_argument("--case", type=int, default=3, help="the paper's case (1-4): speed and mu")
    ap.add_argument("--variants", default=None, help="comma list (default: the trade-off set; with --agreement: "
                                                     + ",".join(AGREEMENT) + ")")
    ap.add_argument("--agreement", action="store_true", help="the 12 cells' agreement counts per YRIC variant")
    ap.add_argument("--cells", action="store_true", help="with --agreement: each variant's cell-by-cell table "
                                                         "instead of its line of counts")
    ap.add_argument("--describe-plants", action="store_true",
                    help="print each car's steady cornering figures (no runs) and exit")
    ap.add_argument("--paper-own", action="store_true",
                    help="the paper's own tables: where its YRIC's sideslip and yaw-rate error are no worse "
                         "than its DYC's (no runs)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", default=None, metavar="FILE")
    ap.add_argument("--markdown", default=None, metavar="FILE", help="'-': the table alone on standard output")
    a = ap.parse_args(argv)
    from hil.report.paper import CASES, COUNTED

    if a.describe_plants:
        print(plant_markdown())
        return 0
    if a.paper_own:
        from hil.report.paper import paper_own_joint_markdown

        print(paper_own_joint_markdown())
        return 0

    def fail(msg):
        print(f"paper_tradeoff: {msg}", file=sys.stderr)
        return 2

    if a.plant not in PLANTS:
        return fail(f"unknown plant {a.plant!r} (one of {', '.join(PLANTS)})")
    if a.case not in CASES:
        return fail(f"unknown case {a.case} (one of {', '.join(map(str, CASES))})")
    if a.jobs < 1:
        return fail("--jobs must be >= 1")
    names = [v.strip() for v in (a.variants or ",".join(AGREEMENT if a.agreement else TRADEOFF)).split(",")
             if v.strip()]
    for v in names:
        if v not in VARIANTS:
            return fail(f"unknown variant {v!r} (one of {', '.join(VARIANTS)})")
    scenarios = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    for s in scenarios:
        if s not in COUNTED:
            return fail(f"unknown scenario {s!r} (one of {', '.join(COUNTED)})")
    if a.agreement:
        yrics = [v for v in names if VARIANTS[v][3] is not None]
        needed = ["off"] + sorted({VARIANTS[v][3] for v in yrics}) + yrics
        jobs = [(s, v, *CASES[c], a.plant) for s in COUNTED for c in CASES for v in needed]
        rows = run_all(jobs, a.jobs)
        table = agreement_cells(rows, yrics) if a.cells else agreement_rows(rows, yrics)
    else:
        needed = ["off"] + [v for v in names if v != "off"]
        for v in list(needed):  # each YRIC row's DYC is run too
            d = VARIANTS[v][3]
            if d is not None and d not in needed:
                needed.insert(1, d)
        speed, mu = CASES[a.case]
        jobs = [(s, v, speed, mu, a.plant) for s in scenarios for v in needed]
        rows = run_all(jobs, a.jobs)
        table = markdown(rows, a.case)
    if a.markdown == "-":
        print(table)
    else:
        print(f"plant: {PLANTS[a.plant][1]}")
        print(table)
        if a.markdown:
            Path(a.markdown).write_text(table + "\n")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
