"""The paper's Tables 5-7 (Yang et al. 2026), for `hil compare --paper`.

Each cell: (no control, DYC, YRIC). Cases: 1 = (60 km/h, mu 0.6), 2 = (60, 0.85), 3 = (80, 0.6),
4 = (80, 0.85). Units as printed: deg, deg/s ("RMS of yaw rate (deg)" in the paper is deg/s).
The "RMS error of yaw rate" is signed in the paper; we compare it with RMS(yaw_rate) - RMS(omega_d).
"""

CASES = {1: (60.0, 0.6), 2: (60.0, 0.85), 3: (80.0, 0.6), 4: (80.0, 0.85)}
TABLE_OF = {"dlc": 5, "sine": 6, "sine-implied": 6, "fishhook": 7}
ROWS = (
    ("rms_beta_deg", "RMS of sideslip angle (deg)"),
    ("rms_yaw_rate_degps", "RMS of yaw rate (deg/s)"),
    ("yaw_rate_rms_diff_degps", "RMS error of yaw rate (deg/s)"),
    ("max_ltr", "Maximum LTR"),
)

PAPER = {
    "dlc": {
        "rms_beta_deg": {1: (0.22, 0.07, 0.16), 2: (0.11, 0.05, 0.17), 3: (1.47, 0.56, 0.34), 4: (0.69, 0.46, 0.31)},
        "rms_yaw_rate_degps": {1: (7.63, 7.24, 6.78), 2: (7.36, 7.11, 6.86), 3: (10.38, 7.41, 6.64), 4: (8.45, 7.54, 7.1)},
        "yaw_rate_rms_diff_degps": {1: (1.82, -0.63, -1.09), 2: (1.79, 0.01, -0.24), 3: (4.16, 0.76, 0.006), 4: (2.59, 0.45, 0.014)},
        "max_ltr": {1: (0.87, 0.85, 0.79), 2: (0.89, 0.88, 0.85), 3: (0.98, 0.95, 0.88), 4: (1.0, 0.96, 0.91)},
    },
    "sine": {
        "rms_beta_deg": {1: (0.2, 0.05, 0.14), 2: (0.12, 0.05, 0.16), 3: (1.56, 0.70, 0.37), 4: (0.96, 0.55, 0.34)},
        "rms_yaw_rate_degps": {1: (8.81, 7.66, 6.47), 2: (8.84, 7.76, 6.72), 3: (11.79, 8.88, 7.36), 4: (11.28, 9.28, 8.08)},
        "yaw_rate_rms_diff_degps": {1: (2.11, 0.97, -0.22), 2: (2.14, 1.07, 0.03), 3: (4.42, 1.47, -0.05), 4: (3.69, 1.7, 0.5)},
        "max_ltr": {1: (0.79, 0.74, 0.67), 2: (0.82, 0.77, 0.7), 3: (0.97, 0.92, 0.84), 4: (1.0, 0.98, 0.93)},
    },
    "fishhook": {
        "rms_beta_deg": {1: (0.83, 0.23, 0.33), 2: (0.33, 0.04, 0.42), 3: (2.54, 1.69, 0.47), 4: (2.19, 1.52, 0.53)},
        "rms_yaw_rate_degps": {1: (16.09, 14.09, 10.44), 2: (16.94, 14.62, 11.48), 3: (13.83, 13.03, 10.6), 4: (17.64, 16.23, 12.93)},
        "yaw_rate_rms_diff_degps": {1: (3.23, 1.23, -2.33), 2: (4.06, 1.74, -1.31), 3: (2.35, 1.55, -0.88), 4: (3.51, 2.13, -1.07)},
        "max_ltr": {1: (0.96, 0.87, 0.72), 2: (0.99, 0.9, 0.78), 3: (0.99, 0.95, 0.84), 4: (1.0, 0.97, 0.89)},
    },
}
# The sine with the amplitude Table 6 implies (sim_ecu.scenarios, "sine-implied") is set beside
# the same Table 6.
PAPER["sine-implied"] = PAPER["sine"]


def implied_rms_omega_d(maneuver: str = "sine") -> dict[int, float]:
    """RMS(omega_d) (deg/s) implied by a table per case: RMS(yaw rate) - its signed "RMS error",
    averaged over the three controllers (they agree to 0.04 deg/s in Table 6)."""
    t = PAPER[maneuver]
    return {c: sum(r - e for r, e in zip(t["rms_yaw_rate_degps"][c], t["yaw_rate_rms_diff_degps"][c])) / 3.0
            for c in CASES}


def implied_sine_amplitude(params=None, dt: float = 0.001) -> dict[int, float]:
    """Front-wheel sine amplitude (rad) per case that reproduces Table 6's implied RMS(omega_d).

    omega_d is eq. 16 at the case's constant speed and friction over the sine scenario's 10 s
    window (`sim_ecu.scenarios`: 2 s period, 4 periods from t = 1 s), the same window and
    definition as the metrics of `hil compare`. Solved by bisection (RMS(omega_d) grows with the
    amplitude; the 0.85 mu g / vx cap, where it binds, makes it grow more slowly)."""
    import math

    import numpy as np

    from controller.params import DEFAULT
    from controller.reference import yaw_rate_reference
    from sim_ecu.scenarios import make_scenario

    params = params or DEFAULT
    veh = params.vehicle
    target = implied_rms_omega_d("sine")
    out = {}
    for case, (speed, mu) in CASES.items():
        sc = make_scenario("sine", speed, mu, params)
        ts = np.arange(0.0, sc.duration + 0.5 * dt, dt)
        unit = np.array([sc.swa(t) for t in ts]) / math.radians(sc.sine.amplitude_deg)  # sin(...) on the window
        vx = speed / 3.6

        def rms_deg(amp: float) -> float:
            w = [yaw_rate_reference(vx, amp * u, mu, veh) for u in unit]
            return math.degrees(math.sqrt(sum(x * x for x in w) / len(w)))

        lo, hi = 0.0, math.radians(20.0)
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rms_deg(mid) < target[case] else (lo, mid)
        out[case] = 0.5 * (lo + hi)
    return out


COUNTED = ("dlc", "sine", "fishhook")  # the 12 cells of Tables 5-7 (sine-implied is listed apart)
DIFFERS = 0.03  # DYC "differs from no control" in a cell: some metric more than 3 % apart


def _strict(values) -> bool:
    a, b, c = values
    return a > b > c


def agreement(results: list[dict], maneuvers, cases) -> list[dict]:
    """Per cell (manoeuvre, case): where the strict order none > DYC > YRIC holds, per metric of
    Tables 5-7, in ours and in the paper's; DYC's largest relative difference from no control;
    YRIC's relative max-LTR reduction against no control, ours and the paper's; and whether
    YRIC's RMS sideslip and RMS yaw-rate error (yaw_rate - omega_d) are no worse than DYC's."""
    by = {(r["scenario"]["name"], r["case"], "dyc" if r["controller"].startswith("dyc") else r["controller"]): r
          for r in results}
    out = []
    for m in maneuvers:
        for c in cases:
            runs = [by.get((m, c, k)) for k in ("off", "dyc", "yric")]
            if any(r is None or r.get("error") for r in runs):
                continue
            ms = [r["metrics"] for r in runs]
            cell = {"maneuver": m, "case": c, "counted": m in COUNTED, "metrics": {}}
            for key, _ in ROWS:
                ours = tuple(x[key] for x in ms)
                paper = PAPER[m][key][c]
                cell["metrics"][key] = {"ours": _strict(ours), "paper": _strict(paper)}
            rel = [abs(ms[1][k] - ms[0][k]) / max(abs(ms[0][k]), 1e-9) for k, _ in ROWS]
            cell["dyc_vs_none_max_rel"] = max(rel)
            p = PAPER[m]["max_ltr"][c]
            cell["ltr_reduction"] = 1.0 - ms[2]["max_ltr"] / ms[0]["max_ltr"] if ms[0]["max_ltr"] > 0 else 0.0
            cell["ltr_reduction_paper"] = 1.0 - p[2] / p[0]
            cell["yric_beta_le_dyc"] = ms[2]["rms_beta_deg"] <= ms[1]["rms_beta_deg"]
            cell["yric_rerr_le_dyc"] = ms[2]["rms_yaw_rate_error_degps"] <= ms[1]["rms_yaw_rate_error_degps"]
            out.append(cell)
    return out


def paper_own_joint(maneuvers=COUNTED, cases=tuple(CASES)) -> list[dict]:
    """Per cell of the paper's own Tables 5-7: whether its YRIC's RMS sideslip and its yaw-rate
    error are no worse than its DYC's (the joint condition `agreement` asks of ours beside the
    LTR cut). The paper prints only the signed "RMS error of yaw rate", RMS(yaw rate) -
    RMS(omega_d), so its size |.| stands for the error here; the LTR cut is the paper's own, so
    only the other two conditions can fail."""
    out = []
    for m in maneuvers:
        for c in cases:
            beta, rdiff = PAPER[m]["rms_beta_deg"][c], PAPER[m]["yaw_rate_rms_diff_degps"][c]
            beta_ok, rerr_ok = beta[2] <= beta[1], abs(rdiff[2]) <= abs(rdiff[1])
            out.append({"maneuver": m, "case": c, "beta": beta, "r_diff": rdiff, "yric_beta_le_dyc": beta_ok,
                        "yric_rerr_le_dyc": rerr_ok, "both": beta_ok and rerr_ok})
    return out


def _yn(b: bool) -> str:
    return "y" if b else "n"


def paper_own_joint_markdown() -> str:
    """`paper_own_joint` as a Markdown table and a count."""
    cells = paper_own_joint()
    lines = ["| cell | RMS beta deg, DYC / YRIC | RMS(r) - RMS(omega_d) deg/s, DYC / YRIC | YRIC beta <= DYC | "
             "YRIC abs r err <= DYC | both |", "|---|---|---|---|---|---|"]
    for c in cells:
        lines.append(f"| {c['maneuver']} {c['case']} | {c['beta'][1]:g} / {c['beta'][2]:g} | "
                     f"{c['r_diff'][1]:+g} / {c['r_diff'][2]:+g} | {_yn(c['yric_beta_le_dyc'])} | "
                     f"{_yn(c['yric_rerr_le_dyc'])} | {_yn(c['both'])} |")
    lines += ["", f"The paper's own YRIC has RMS sideslip and yaw-rate error no worse than its DYC's in "
              f"{sum(c['both'] for c in cells)} "
              f"of {len(cells)} cells (sideslip alone: {sum(c['yric_beta_le_dyc'] for c in cells)}; yaw-rate error "
              f"alone: {sum(c['yric_rerr_le_dyc'] for c in cells)})."]
    return "\n".join(lines)


def agreement_markdown(results: list[dict], maneuvers, cases) -> str:
    """The counts of `agreement` as a Markdown table and a totals paragraph."""
    cells = agreement(results, maneuvers, cases)
    short = {"rms_beta_deg": "beta", "rms_yaw_rate_degps": "r", "yaw_rate_rms_diff_degps": "r err",
             "max_ltr": "LTR"}

    lines = ["| cell | strict none > DYC > YRIC, ours/paper: " + ", ".join(short[k] for k, _ in ROWS)
             + " | agree | DYC vs none, max diff % | YRIC max-LTR reduction %, ours / paper | "
             "YRIC RMS beta <= DYC | YRIC RMS r err <= DYC |", "|---|---|---|---|---|---|---|"]
    agree = ours_n = paper_n = differs = ltr_ok = ltr_ok_both = counted = 0
    for cell in cells:
        mm = cell["metrics"]
        a = sum(v["ours"] == v["paper"] for v in mm.values())
        name = f"{cell['maneuver']} {cell['case']}" + ("" if cell["counted"] else " (not counted)")
        lines.append(f"| {name} | " + " ".join(f"{_yn(v['ours'])}/{_yn(v['paper'])}" for v in mm.values())
                     + f" | {a}/4 | {100 * cell['dyc_vs_none_max_rel']:.1f} | {100 * cell['ltr_reduction']:.1f} / "
                     f"{100 * cell['ltr_reduction_paper']:.1f} | {_yn(cell['yric_beta_le_dyc'])} | "
                     f"{_yn(cell['yric_rerr_le_dyc'])} |")
        if not cell["counted"]:
            continue
        counted += 1
        agree += a
        ours_n += sum(v["ours"] for v in mm.values())
        paper_n += sum(v["paper"] for v in mm.values())
        differs += cell["dyc_vs_none_max_rel"] > DIFFERS
        ok = cell["ltr_reduction"] >= cell["ltr_reduction_paper"] - 1e-12
        ltr_ok += ok
        ltr_ok_both += ok and cell["yric_beta_le_dyc"] and cell["yric_rerr_le_dyc"]
    n = 4 * counted
    lines += ["", f"Over the {counted} cells of Tables 5-7 ({n} metric-cells): the strict order none > DYC > YRIC "
              f"holds in {ours_n} of ours and {paper_n} of the paper's; ours agrees with the paper's (both hold "
              f"or both do not) in {agree} of {n}. DYC differs from no control by more than "
              f"{100 * DIFFERS:.0f} % in some metric in {differs} of {counted} cells. YRIC's max-LTR reduction "
              f"against no control is at least the paper's in {ltr_ok} of {counted} cells; in {ltr_ok_both} of "
              f"them with its RMS sideslip and RMS yaw-rate error no worse than DYC's."]
    return "\n".join(lines)
