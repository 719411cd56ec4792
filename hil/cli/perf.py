"""`hil perf`: controller step time in the paper's configuration (Section 3.5: T = 1 ms, Np = 50,
Nc = 10, model refresh every 5 samples), beside the paper's MATLAB figures (2.3 ms mean, 4.8 ms
worst per step).

The controller runs alone over a synthetic but physical state trajectory: `BenchPlant` (the
5-state vehicle of eq. 17 with Pacejka tyres from `sim_ecu.tyre` and quasi-static load transfer)
driven open loop (equal split of the driver's demand) in one continuous run at 80 km/h through
three sine-steer manoeuvres on roads of mu 0.2, 1.0 and 0.6 with straights between them, chosen
so that every mode of Table 4 occurs. Timing covers `Controller.step` completely (decision
layer, MPC, allocation), measured from outside with `time.perf_counter_ns` (wall time) and
`time.thread_time_ns` (CPU time of the stepping thread).

Structure for extension: `synthetic_trajectory()` -> states, `controller_benchmark()` -> dict,
`print_report()`; the closed-loop part of `hil perf` can add its own keys to the same dict.
"""

from __future__ import annotations

from hil.validate import ranged

import math
import statistics
import time

from hil.cli._files import declare_files
from hil.errors import HilError, write_json

NAME = "perf"
HELP = "controller step time (decision + MPC + allocation) against the paper's 2.3 ms / 4.8 ms"

PAPER_MEAN_MS = 2.3  # Section 3.5.1, MATLAB/Simulink, per step
PAPER_WORST_MS = 4.8
TARGET_MEDIAN_MS = 0.3  # issue 4, this 2-core machine
TARGET_P99_MS = 1.0


# The reduced plant and its trajectory live in sim_ecu (models, no frames); the names stay here too.
from sim_ecu.reduced_plant import (  # noqa: E402,F401
    COUNTERSTEER,
    COUNTERSTEER_DEADBAND,
    SCENARIO,
    SCENARIO_SPEED,
    BenchPlant,
    scenario_steer,
    synthetic_trajectory,
)


def _percentile(sorted_values, q: float) -> float:
    if not sorted_values:
        return math.nan
    k = (len(sorted_values) - 1) * q
    lo = int(math.floor(k))
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (k - lo)


def _summary_ms(ns_values) -> dict:
    values = sorted(x / 1e6 for x in ns_values)
    if not values:
        return {"n": 0, "median": math.nan, "mean": math.nan, "p99": math.nan, "p99.9": math.nan, "max": math.nan}
    return {
        "n": len(values),
        "median": round(_percentile(values, 0.5), 4),
        "mean": round(sum(values) / len(values), 4),
        "p99": round(_percentile(values, 0.99), 4),
        "p99.9": round(_percentile(values, 0.999), 4),
        "max": round(values[-1], 4),
    }


SCENARIO_STEPS = int(round(sum(seg[2] + seg[3] for seg in SCENARIO) / 0.001))


def controller_benchmark(steps: int = SCENARIO_STEPS, kind: str = "yric", formulation: str = "condensed",
                         params=None, states=None, repeat_check: bool = True) -> dict:
    """Time `Controller.step` over `steps` states of `synthetic_trajectory` in the paper's
    configuration (period = T = 1 ms, Np 50, Nc 10, refresh 5). Returns a JSON-able dict with
    `controller_step_ms` (median, mean, p99, max), per-mode and refresh/no-refresh breakdowns,
    mode counts, QP iteration statistics and fallbacks."""
    from controller import ControllerConfig, make_controller
    from controller.params import DEFAULT

    params = params or DEFAULT
    cfg = ControllerConfig(kind=kind, period=0.001, mpc_dt=0.001, np=50, nc=10, refresh_every=5,
                           formulation=formulation)
    if states is None:
        states = synthetic_trajectory(steps, cfg.mpc_dt, params)
    ctl = make_controller(params, cfg)
    times, cpu, modes, iters = [], [], [], []
    by_mode: dict[str, list[int]] = {}
    refresh_t, plain_t = [], []
    outputs = []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for st in states:
        c0 = cpu_clock()
        t0 = clock()
        out = ctl.step(st)
        dt_ns = clock() - t0
        cpu.append(cpu_clock() - c0)
        times.append(dt_ns)
        modes.append(out.mode.name)
        by_mode.setdefault(out.mode.name, []).append(dt_ns)
        it = out.diagnostics.get("iterations")
        if it is not None:
            iters.append(it)
        (refresh_t if out.diagnostics.get("refreshed") else plain_t).append(dt_ns)
        outputs.append(out.torque)
    deterministic = None
    if repeat_check:
        ctl2 = make_controller(params, cfg)
        deterministic = all(ctl2.step(st).torque == tq for st, tq in zip(states, outputs))
    iters_sorted = sorted(iters)
    return {
        "controller_step_ms": _summary_ms(times),
        # CPU time of the stepping thread: equals the wall time on an idle machine; when other
        # processes compete for the two cores, the wall-time tail grows and this one does not.
        "controller_step_cpu_ms": _summary_ms(cpu),
        "config": {"kind": kind, "formulation": formulation, "period_s": cfg.period, "mpc_dt_s": cfg.mpc_dt,
                   "np": cfg.np, "nc": cfg.nc, "refresh_every": cfg.refresh_every, "steps": len(states)},
        "by_mode_ms": {k: _summary_ms(v) for k, v in sorted(by_mode.items())},
        "refresh_step_ms": _summary_ms(refresh_t),
        "other_step_ms": _summary_ms(plain_t),
        "mode_counts": {k: modes.count(k) for k in sorted(set(modes))},
        "qp_iterations": {"n": len(iters), "median": _percentile(iters_sorted, 0.5) if iters else None,
                          "max": iters_sorted[-1] if iters else None},
        "fallbacks": ctl.stats.fallbacks,
        "fallback_reasons": dict(ctl.stats.fallback_reasons),
        "deterministic_repeat": deterministic,
        "paper_ms": {"mean": PAPER_MEAN_MS, "worst": PAPER_WORST_MS},
        "target_ms": {"median": TARGET_MEDIAN_MS, "p99": TARGET_P99_MS},
    }


def estimator_benchmark(states, params=None) -> dict:
    """Time `StateEstimator.step` (controller.estimator) over the sensor inputs of `states` (the
    recorded trajectory's: the IMU's readings as a body-fixed IMU would give them, exact; the cost
    does not depend on the noise). Wall and CPU time per step, ms."""
    from controller.estimator import SensorInputs, StateEstimator
    from controller.params import DEFAULT, G

    params = params or DEFAULT
    est = StateEstimator(params)
    rw = params.vehicle.rw
    inputs = [SensorInputs(t=st.t, vx=st.vx, yaw_rate=st.yaw_rate, roll_rate=st.phi_dot, ax=st.ax,
                           ay=st.ay + G * math.sin(st.phi), delta_f=st.delta_f,
                           wheel_torque=(st.fx_demand * rw / 4.0,) * 4) for st in states]
    times, cpu = [], []
    clock, cpu_clock = time.perf_counter_ns, time.thread_time_ns
    for m in inputs:
        c0 = cpu_clock()
        t0 = clock()
        est.step(m)
        times.append(clock() - t0)
        cpu.append(cpu_clock() - c0)
    return {"estimator_step_ms": _summary_ms(times), "estimator_step_cpu_ms": _summary_ms(cpu), "steps": len(inputs)}


def print_estimator(r: dict) -> None:
    s, c = r["estimator_step_ms"], r["estimator_step_cpu_ms"]
    print(f"state estimator (--state estimated; runs inside the controller step), {r['steps']} steps:")
    print(f"  step time  median {s['median']:.3f} ms  p99 {s['p99']:.3f} ms  max {s['max']:.3f} ms")
    print(f"  CPU time   median {c['median']:.3f} ms  p99 {c['p99']:.3f} ms  max {c['max']:.3f} ms")


def print_report(result: dict) -> None:
    s = result["controller_step_ms"]
    c = result["config"]
    print(f"controller {c['kind']} ({c['formulation']}), T = {c['mpc_dt_s'] * 1e3:g} ms, Np = {c['np']}, "
          f"Nc = {c['nc']}, refresh every {c['refresh_every']}, {c['steps']} steps")
    print(f"  step time  median {s['median']:.3f} ms  p99 {s['p99']:.3f} ms  max {s['max']:.3f} ms  "
          f"(mean {s['mean']:.3f} ms)")
    c_ = result["controller_step_cpu_ms"]
    print(f"  CPU time   median {c_['median']:.3f} ms  p99 {c_['p99']:.3f} ms  p99.9 {c_['p99.9']:.3f} ms  "
          f"max {c_['max']:.3f} ms  "
          f"(the wall time above includes waiting for a core when the machine is busy)")
    print(f"  paper      mean {PAPER_MEAN_MS} ms  worst {PAPER_WORST_MS} ms (MATLAB/Simulink)")
    print(f"  target     median <= {TARGET_MEDIAN_MS} ms  p99 <= {TARGET_P99_MS} ms: "
          f"{'met' if s['median'] <= TARGET_MEDIAN_MS and s['p99'] <= TARGET_P99_MS else 'NOT met'}")
    for name, m in result["by_mode_ms"].items():
        print(f"  {name:<10} {m['n']:>6} steps  median {m['median']:.3f}  p99 {m['p99']:.3f}  max {m['max']:.3f} ms")
    r, o = result["refresh_step_ms"], result["other_step_ms"]
    print(f"  refresh steps median {r['median']:.3f} / p99 {r['p99']:.3f} ms; others median {o['median']:.3f} / "
          f"p99 {o['p99']:.3f} ms (medians {r['median'] / o['median'] if o['median'] else math.nan:.2f} : 1)")
    q = result["qp_iterations"]
    print(f"  QP solves {q['n']}, iterations median {q['median']} max {q['max']}; fallbacks {result['fallbacks']}; "
          f"same output on a repeat run: {result['deterministic_repeat']}")


def run(args) -> int:
    if not 100 <= args.steps <= MAX_STEPS:
        # every step's time and output are kept for the report: an unbounded count would only
        # fill memory (25 MB a second of steps) before it printed anything
        raise HilError(f"--steps must be at least 100 and at most {MAX_STEPS:,} (1000 s of 1 ms steps), "
                       f"got {args.steps}")
    if args.repeat < 1:
        raise HilError(f"--repeat must be at least 1, got {args.repeat}")
    formulations = ("condensed", "sparse") if args.formulation == "both" else (args.formulation,)
    results = {}
    from controller.params import DEFAULT

    if args.trajectory == "recorded":
        states = recorded_trajectory(DEFAULT)
        print(f"trajectory: {len(states)} controller steps recorded in a lockstep double lane change "
              f"(80 km/h, mu 0.6, YRIC, 1 ms)")
    else:
        states = synthetic_trajectory(args.steps, 0.001, DEFAULT)
        print(f"trajectory: synthetic, {len(states)} steps (BenchPlant, mu 0.2 / 1.0 / 0.6)")
    for f in formulations:
        results[f] = controller_benchmark(args.steps, args.controller, f, states=states)
        print_report(results[f])
    main = results[formulations[0]]
    main = dict(main)
    main["trajectory"] = args.trajectory
    main["estimator"] = estimator_benchmark(states, DEFAULT)
    print_estimator(main["estimator"])
    if len(formulations) > 1:
        main["formulations"] = {f: results[f]["controller_step_ms"] for f in formulations}
    if not args.controller_only:
        main["closed_loop"] = closed_loop_benchmark(args.duration, args.repeat)
        print_closed_loop(main["closed_loop"])
    if args.json:
        write_json(args.json, main)
    return 0


MAX_STEPS = 1_000_000


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(NAME, help=HELP, description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=SCENARIO_STEPS,
                   help=f"controller steps to time, 1 ms each (default {SCENARIO_STEPS}: the whole scenario once)")
    p.add_argument("--controller", choices=("yric", "dyc"), default="yric", help="controller (default yric)")
    p.add_argument("--formulation", choices=("condensed", "sparse", "both"), default="condensed",
                   help="QP formulation to time (default condensed, the faster one here)")
    p.add_argument("--trajectory", choices=("recorded", "synthetic"), default="recorded",
                   help="states to time the controller on: recorded from a closed-loop double lane change "
                        "(default) or the synthetic BenchPlant run that visits every mode (--steps)")
    p.add_argument("--controller-only", action="store_true", help="skip the closed-loop figures")
    p.add_argument("--duration", type=ranged("duration_s"), default=None, metavar="S",
                   help="closed-loop runs: simulated seconds (default: the whole double lane change)")
    p.add_argument("--repeat", type=int, default=5, metavar="N",
                   help="closed-loop runs on the local bus: repeats, the median reported (default 5)")
    p.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    declare_files(p, outputs={"json": "--json"})
    p.set_defaults(func=run)


# -- the recorded trajectory and the closed loop (issue 6) ---------------------------------------
def recorded_trajectory(params=None):
    """The states the controller node sees in a lockstep double lane change at 80 km/h, mu 0.6,
    run at the paper's sample (tick = controller period = 1 ms, on the CAN FD protocol, whose
    commands are 1 ms messages; the classic protocol's are 2 ms and a 1 ms controller on it is
    refused): one `VehicleState` per step."""
    import hil.nodes.controller_node as cn
    from hil.loop.runner import RunConfig, run

    states = []
    real = cn.make_controller

    def recording(params_, config):
        ctl = real(params_, config)
        step = ctl.step

        def step_and_record(state):
            states.append(state)
            return step(state)

        ctl.step = step_and_record
        return ctl

    cn.make_controller = recording
    try:
        run(RunConfig(profile="yric-fd", tick=0.001, state="truth"))
    finally:
        cn.make_controller = real
    return states


def _timed_run(**kw) -> dict:
    from hil.loop.runner import RunConfig, run

    kw.setdefault("state", "truth")  # the loop's own cost, as the figures before the estimator; its step is timed apart
    c0 = time.process_time()
    res = run(RunConfig(**kw))
    cpu = time.process_time() - c0
    t = res.timing
    return {"sim_s": t["sim_s"], "wall_s": t["wall_s"], "cpu_s": cpu, "realtime_factor": t["realtime_factor"],
            "realtime_factor_cpu": t["sim_s"] / cpu if cpu > 0 else float("inf"),
            "frames": res.can_stats["frames"], "controller_step_ms": t["controller_step_ms"], "error": res.error}


def _instrumented_parts(duration: float) -> dict:
    """Per simulated 2 ms step, the time spent in each part of a default lockstep run (wrappers
    around the controller, the plant, the inverter models, the codec and the bus)."""
    import can

    import hil.buses.localbus as lb
    from controller.controller import Controller
    from hil.protocol.codec import Encoder, Receiver
    from sim_ecu.inverter import InverterModel
    from sim_ecu.vehicle import VehiclePlant

    parts = {"controller": [(Controller, "step")], "plant": [(VehiclePlant, "step")],
             "inverter models": [(InverterModel, "step")],
             # Encoder.encode: what every node's channel calls (Codec only inherits it)
             "codec (encode, check/decode)": [(Encoder, "encode"), (Receiver, "_check")],
             "bus (send, recv)": [(lb.LocalBus, "send"), (can.BusABC, "recv")]}
    totals = {k: 0.0 for k in parts}
    saved = []
    clock = time.perf_counter
    depth = {"n": 0}

    def wrap(part, fn):
        def timed(*a, **kw):
            if depth["n"]:
                return fn(*a, **kw)  # count nested calls (check inside feed) once
            depth["n"] += 1
            t0 = clock()
            try:
                return fn(*a, **kw)
            finally:
                totals[part] += clock() - t0
                depth["n"] -= 1
        return timed

    for part, targets in parts.items():
        for cls, name in targets:
            fn = getattr(cls, name)
            saved.append((cls, name, fn))
            setattr(cls, name, wrap(part, fn))
    try:
        r = _timed_run(duration=duration)
    finally:
        for cls, name, fn in saved:
            setattr(cls, name, fn)
    steps = r["sim_s"] / 0.002
    out = {k: v / steps * 1e6 for k, v in totals.items()}
    out["everything else (nodes, lockstep, recorder, log)"] = max(0.0, r["wall_s"] / steps * 1e6 - sum(out.values()))
    return out


def codec_throughput(frames: int = 20000) -> dict:
    """Frames per second through the codec: encode (cantools strict, and the fast path the
    nodes use) and receive-check-decode, over the protocol's cyclic messages."""
    from hil.protocol.codec import Codec, Receiver

    out = {}
    for label, fast in (("encode_cantools", False), ("encode_fast", True)):
        codec = Codec(fast=fast)
        names = list(codec.cyclic())
        sig = {n: {s.name: 0.0 for s in codec.message(n).signals
                   if s.name not in (codec.scheme(n).counter_signal, codec.scheme(n).crc_signal)} for n in names}
        msgs = []
        t0 = time.perf_counter()
        for i in range(frames):
            n = names[i % len(names)]
            msgs.append(codec.encode(n, sig[n]))
        out[label] = frames / (time.perf_counter() - t0)
    for label, fast in (("receive_check_decode_cantools", False), ("receive_check_decode_fast", True)):
        rx = Receiver(Codec(fast=fast))
        t0 = time.perf_counter()
        for i, m in enumerate(msgs):
            rx.feed(m, i * 1e-4)
        out[label] = frames / (time.perf_counter() - t0)
    return out


def _repeated(samples: list[dict]) -> dict:
    """One entry of `runs`: the median run's figures, with every repeat's real-time factor."""
    rtf = sorted(x["realtime_factor"] for x in samples)
    med = statistics.median(rtf)
    out = dict(min(samples, key=lambda x: abs(x["realtime_factor"] - med)))
    out.update(realtime_factor=med, realtime_factor_min=rtf[0], realtime_factor_max=rtf[-1],
               realtime_factor_cpu=statistics.median(x["realtime_factor_cpu"] for x in samples),
               repeats=len(samples), realtime_factors=[x["realtime_factor"] for x in samples])
    return out


def closed_loop_benchmark(duration: float | None = None, repeat: int = 5) -> dict:
    """Real-time factors of lockstep double lane changes (80 km/h, mu 0.6, YRIC): default period
    (2 ms) on our `local` bus and on python-can's `virtual`, and the paper's T = 1 ms as the CAN
    period (the CAN FD protocol, `yric-fd`: the classic one's commands are 2 ms messages); the
    cost per step of each part; frames per second through the codec.

    The machine is shared and one run's wall time varies by tens of percent: the `local` runs are
    repeated `repeat` times, the two periods taking turns so that a busy spell hits both, and the
    median is reported (and judged against the target) with the spread. python-can's `virtual`,
    a reference point only, runs once."""
    default, paper = [], []
    for _ in range(max(1, repeat)):
        default.append(_timed_run(duration=duration))
        paper.append(_timed_run(duration=duration, profile="yric-fd", tick=0.001))
    runs = {
        "default_2ms_local": _repeated(default),
        "default_2ms_python_can_virtual": _repeated([_timed_run(duration=duration, bus="virtual")]),
        "paper_T_1ms_local": _repeated(paper),
    }
    return {"runs": runs, "parts_us_per_2ms_step": _instrumented_parts(duration or 4.0),
            "codec_frames_per_s": codec_throughput(),
            "targets": {"default_realtime_factor": 3.0, "paper_T_1ms_realtime_factor": 1.5}}


def print_closed_loop(r: dict) -> None:
    print("closed loop, lockstep double lane change, 80 km/h, mu 0.6, YRIC:")
    for name, x in r["runs"].items():
        spread = (f"median of {x['repeats']}, {x['realtime_factor_min']:.2f}-{x['realtime_factor_max']:.2f}x"
                  if x["repeats"] > 1 else "one run")
        print(f"  {name:<32} {x['sim_s']:.2f} s simulated: {x['realtime_factor']:.2f}x real time ({spread}; "
              f"{x['realtime_factor_cpu']:.2f}x on CPU time), {x['frames']} frames")
    t = r["targets"]
    d = r["runs"]["default_2ms_local"]["realtime_factor"]
    f = r["runs"]["paper_T_1ms_local"]["realtime_factor"]
    print(f"  targets: default >= {t['default_realtime_factor']}x: {'met' if d >= t['default_realtime_factor'] else 'NOT met'}; "
          f"T = 1 ms >= {t['paper_T_1ms_realtime_factor']}x: {'met' if f >= t['paper_T_1ms_realtime_factor'] else 'NOT met'}")
    print("  cost per simulated 2 ms step (instrumented run; the wrappers add a little):")
    for k, v in r["parts_us_per_2ms_step"].items():
        print(f"    {k:<48} {v:8.1f} us")
    c = r["codec_frames_per_s"]
    print(f"  codec, frames/s: encode {c['encode_cantools']:.0f} (cantools strict), {c['encode_fast']:.0f} "
          f"(generated, byte-identical); receive+check+decode {c['receive_check_decode_cantools']:.0f} (cantools), "
          f"{c['receive_check_decode_fast']:.0f} (generated)")
