"""`hil sweep`: the spec and its points, one point = one `hil run`, the Dask engine (embedded and
through --scheduler against hand-started processes), the Parquet results, --resume, the maps and
`hil compare` as a preset. Runs are short (0.3-0.6 s simulated) to keep the suite quick."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.cli import build_parser, main
from hil.errors import HilError
from hil.sweep import load_spec, run_sweep, spec_from_dict
from hil.sweep.point import MACHINE_COLUMNS, run_config, run_point
from hil.sweep.store import ResultStore, read_table

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "examples" / "sweep-small.toml"


def small_spec(duration: float = 0.4, samples: int = 2):
    """examples/sweep-small.toml with shorter runs (same axes and seed)."""
    import tomllib

    data = tomllib.loads(SMALL.read_text())
    data["base"]["duration_s"] = duration
    data["random"]["samples"] = samples
    return spec_from_dict(data, "small")


def hil_run_json(tmp_path: Path, inputs: dict) -> dict:
    """The same point through the `hil run` command line, its --json output."""
    out = tmp_path / f"run-{abs(hash(json.dumps(inputs, sort_keys=True, default=list)))}.json"
    argv = ["run", "--scenario", inputs["scenario"], "--speed", repr(inputs["speed_kmh"]), "--mu",
            repr(inputs["mu"]), "--controller", inputs["controller"], "--duration", repr(inputs["duration_s"]),
            "--json", str(out)]
    assert set(inputs) <= {"scenario", "speed_kmh", "mu", "controller", "duration_s"}, inputs
    assert main(argv) == 0
    return json.loads(out.read_text())


def comparable(rows):
    return sorted(({k: v for k, v in r.items() if k not in MACHINE_COLUMNS} for r in rows), key=lambda r: r["key"])


def same_value(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


# ---- the spec ----------------------------------------------------------------------------------
def test_small_example_is_small_and_its_points_are_stable():
    spec = load_spec(SMALL)
    pts = spec.points()
    assert len(pts) == 8  # the docs promise at most 8 runs
    assert all(p["inputs"]["duration_s"] <= 2.0 for p in pts)
    # grid first axis slowest, samples fastest
    assert [p["inputs"]["controller"] for p in pts] == ["off"] * 4 + ["yric"] * 4
    assert [p["tags"]["sample"] for p in pts] == [0, 1] * 4
    # the same samples for every grid point (common random numbers)
    assert {p["inputs"]["mu"] for p in pts} == {pts[0]["inputs"]["mu"], pts[1]["inputs"]["mu"]}
    again = load_spec(SMALL).points()
    assert [p["key"] for p in again] == [p["key"] for p in pts]
    assert len({p["key"] for p in pts}) == 8


def test_a_key_is_the_inputs_not_their_spelling():
    a = spec_from_dict({"grid": {"speed_kmh": [60, 80]}}).points()
    b = spec_from_dict({"grid": {"speed_kmh": [60.0, 80.0]}}).points()
    c = spec_from_dict({"base": {"speed_kmh": 80}}).points()
    assert [p["key"] for p in a] == [p["key"] for p in b]
    assert a[1]["key"] == c[0]["key"]  # the same run in another spec: the same key


def test_latin_hypercube_puts_one_sample_in_each_stratum_and_monte_carlo_is_plain():
    n = 20
    lhs = spec_from_dict({"sweep": {"seed": 3}, "random": {"method": "lhs", "samples": n,
                                                           "mu": {"low": 0.2, "high": 1.0},
                                                           "speed_kmh": {"low": 40, "high": 120}}})
    pts = lhs.points()
    for name, lo, hi in (("mu", 0.2, 1.0), ("speed_kmh", 40.0, 120.0)):
        u = np.array([(p["inputs"][name] - lo) / (hi - lo) for p in pts])
        assert sorted(np.floor(u * n).astype(int)) == list(range(n))  # the defining property of an LHS
    mc = spec_from_dict({"sweep": {"seed": 3}, "random": {"method": "mc", "samples": n,
                                                          "mu": {"low": 0.2, "high": 1.0}}}).points()
    u = np.array([(p["inputs"]["mu"] - 0.2) / 0.8 for p in mc])
    expected = np.random.default_rng(3).random((n, 1))[:, 0]
    assert np.allclose(u, expected)
    assert sorted(np.floor(u * n).astype(int)) != list(range(n))  # this seed's MC is not stratified
    other = spec_from_dict({"sweep": {"seed": 4}, "random": {"samples": n, "mu": {"low": 0.2, "high": 1.0}}})
    assert [p["inputs"]["mu"] for p in other.points()] != [p["inputs"]["mu"] for p in pts]


def test_nominal_and_spread_and_normal_axes():
    spec = spec_from_dict({"random": {"samples": 200, "vehicle.m": {"nominal": 1413, "spread": 0.1},
                                      "vehicle.h": {"nominal": 0.71, "spread": 0.05, "distribution": "normal"}}})
    m = np.array([p["inputs"]["vehicle.m"] for p in spec.points()])
    h = np.array([p["inputs"]["vehicle.h"] for p in spec.points()])
    assert m.min() >= 1413 * 0.9 and m.max() <= 1413 * 1.1 and m.max() - m.min() > 1413 * 0.19
    assert abs(h.mean() - 0.71) < 0.005 and abs(h.std() - 0.0355) < 0.004


def test_linked_axes_move_together_with_their_labels():
    spec = spec_from_dict({"grid": {"case": {"case": [1, 4], "speed_kmh": [60, 80], "mu": [0.6, 0.85]},
                                    "controller": ["off", "yric"]}})
    pts = spec.points()
    assert [(p["tags"]["case"], p["inputs"]["speed_kmh"], p["inputs"]["mu"], p["inputs"]["controller"])
            for p in pts] == [(1, 60.0, 0.6, "off"), (1, 60.0, 0.6, "yric"), (4, 80.0, 0.85, "off"),
                              (4, 80.0, 0.85, "yric")]


@pytest.mark.parametrize("data, message", [
    ({"grid": {"speeed_kmh": [60]}}, "unknown axis 'speeed_kmh'"),
    ({"grid": {"vehicle.mass": [1]}}, "no field 'mass'"),
    ({"grid": {"speed_kmh": ["fast"]}}, "a number is needed"),
    ({"grid": {"speed_kmh": []}}, "non-empty list"),
    ({"grid": {"speed_kmh": [60, 60.0]}}, "comes twice"),
    ({"grid": {"case": {"speed_kmh": [60, 80], "mu": [0.6]}}}, "one length"),
    ({"random": {"samples": 0, "mu": {"low": 0.2, "high": 1}}}, "samples"),
    ({"random": {"samples": 4, "mu": {"low": 1, "high": 0.2}}}, "low < high"),
    ({"random": {"samples": 4, "method": "sobol", "mu": {"low": 0.2, "high": 1}}}, "lhs"),
    ({"random": {"samples": 4, "controller": {"low": 0, "high": 1}}}, "not numeric"),
    ({"sweep": {"timeout": 3}}, "unknown key"),
    ({"bases": {}}, "unknown table"),
    # accepted silently before: an empty spec ran one default point, a number named the results,
    # a negative spread was taken as its absolute value, low/high beside nominal/spread dropped the latter
    ({}, "the spec is empty"),
    ({"sweep": {"name": 5}}, "name must be a short text"),
    ({"sweep": {"name": "../x"}}, "name must be a short text"),
    ({"random": {"samples": 2, "mu": {"nominal": 0.7, "spread": -0.05}}}, "spread must be > 0"),
    ({"random": {"samples": 2, "mu": {"low": 0.5, "high": 0.9, "nominal": 0.7, "spread": 0.05}}}, "not both"),
])
def test_bad_specs_are_one_line_errors(data, message):
    with pytest.raises(HilError, match=message):
        spec_from_dict(data)


def test_cli_bad_spec_exit_2(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nspeed_kmh = [60,\n")
    assert main(["sweep", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("hil: error: sweep spec not found") and "not valid TOML" in err[1]


def test_resume_and_force_together_are_refused(capsys):
    assert main(["sweep", str(SMALL), "--resume", "--force", "--dry-run"]) == 2
    assert "give one" in capsys.readouterr().err


def test_dry_run_lists_points(capsys):
    assert main(["sweep", str(SMALL), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "8 runs" in out and "controller=yric" in out and "Latin hypercube" in out


# ---- one point -----------------------------------------------------------------------------------
def test_a_point_runs_exactly_hil_runs_config():
    inputs = {"scenario": "sine", "speed_kmh": 70.0, "mu": 0.7, "controller": "dyc", "duration_s": 1.5,
              "controller_period_ms": 4.0, "mpc_dt_ms": 1.0, "inject": ("drop:INV_FL_STATUS:0.1",),
              "profile": "hx400"}
    args = build_parser().parse_args(["run", "--scenario", "sine", "--speed", "70", "--mu", "0.7", "--controller",
                                      "dyc", "--duration", "1.5", "--controller-period", "4", "--inject",
                                      "drop:INV_FL_STATUS:0.1", "--profile", "hx400"])
    from dataclasses import replace

    from hil.cli.run import config_from_args

    assert run_config(inputs) == replace(config_from_args(args), progress=False)
    cfg = run_config({"vehicle.m": 1500.0, "stability.safety_factor": 0.4})
    assert cfg.params.vehicle.m == 1500.0 and cfg.params.stability.safety_factor == 0.4
    assert cfg.params.vehicle.iz == run_config({}).params.vehicle.iz


def _point(inputs, **kw):
    from hil.sweep.spec import point_key

    return {"index": 0, "key": point_key(inputs), "inputs": inputs, "tags": {}, "timeout_s": 300.0,
            "spin_beta_deg": 10.0, **kw}


def test_failing_points_are_rows_with_their_status(tmp_path):
    base = {"scenario": "dlc", "speed_kmh": 80.0, "mu": 0.6, "controller": "yric"}
    slow = run_point(_point({**base, "duration_s": 30.0}, timeout_s=0.5))
    assert slow["status"] == "timeout" and "0.5 s" in slow["error"] and slow["wall_s"] < 60.0  # stopped, not run to its end
    missing = run_point(_point({**base, "scenario": str(tmp_path / "nope.toml")}))
    assert missing["status"] == "error" and "scenario file not found" in missing["error"]
    bad = run_point(_point({**base, "inject": ("drop:INV_FL_STATUS:7",)}))
    assert bad["status"] == "error" and bad["error"]
    # The same finished run is "spin" or "ok" by the spec's max |beta| limit alone.
    short = {**base, "duration_s": 0.6}
    ok = run_point(_point(short))
    spun = run_point(_point(short, spin_beta_deg=ok["max_abs_beta_deg"] * 0.99))
    assert ok["status"] == "ok" and not ok["spin"]
    assert spun["status"] == "spin" and spun["spin"]
    assert spun["max_abs_beta_deg"] == ok["max_abs_beta_deg"]
    # The closed loop after a timeout in this thread is unharmed.
    assert run_point(_point(short))["max_abs_beta_deg"] == ok["max_abs_beta_deg"]


# ---- the engine ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cluster2():
    from hil.sweep.engine import open_client

    with open_client(None, 2, quiet=True) as client:
        client.wait_for_workers(2)
        yield client


def test_small_sweep_on_two_workers_gives_hil_runs_rows(cluster2, tmp_path):
    # The small example's axes less its sampled mass (which `hil run` cannot set): 4 runs.
    spec = spec_from_dict({"base": {"scenario": "dlc", "duration_s": 0.4},
                           "grid": {"controller": ["off", "yric"], "speed_kmh": [60, 80]},
                           "random": {"samples": 1, "mu": {"low": 0.5, "high": 0.9}}}, "small2")
    out = tmp_path / "small2.parquet"
    summary = run_sweep(spec, out, client=cluster2, progress=False)
    assert summary.counts == {"ok": 4} and summary.rows == 4
    rows = read_table(out).to_pylist()
    assert [r["point"] for r in rows] == [0, 1, 2, 3]
    assert len({r["worker"] for r in rows}) == 2  # both workers took part
    for r in rows:
        ref = hil_run_json(tmp_path, {k: r[k] for k in ("scenario", "speed_kmh", "mu", "controller", "duration_s")})
        assert ref["error"] is None and r["status"] == "ok"
        for k, v in ref["metrics"].items():
            assert same_value(r[k], v), (k, r[k], v)
        assert r["can_frames"] == ref["can"]["frames"]


def test_same_rows_on_one_and_two_workers(cluster2, tmp_path):
    from hil.sweep.engine import open_client

    spec = small_spec(0.3, samples=1)
    two = run_sweep(spec, tmp_path / "two.parquet", client=cluster2, progress=False)
    with open_client(None, 1, quiet=True) as c1:
        one = run_sweep(spec, tmp_path / "one.parquet", client=c1, progress=False)
    assert one.counts == two.counts == {"ok": 4}
    a = read_table(tmp_path / "one.parquet").to_pylist()
    b = read_table(tmp_path / "two.parquet").to_pylist()
    assert len({r["worker"] for r in a}) == 1
    assert comparable(a) == comparable(b)


def test_resume_skips_what_is_done_also_after_an_interruption(cluster2, tmp_path):
    spec = small_spec(0.3, samples=1)
    pts = spec.points()
    out = tmp_path / "r.parquet"
    # An interrupted sweep: two rows in a part, no results file yet.
    store = ResultStore(out, meta=spec.meta())
    for p in pts[:2]:
        store.add(run_point(p))
    store.flush()
    assert not out.exists() and (tmp_path / "r.parquet.parts").is_dir()
    with pytest.raises(HilError, match="--resume"):
        run_sweep(spec, out, client=cluster2, progress=False)
    s = run_sweep(spec, out, client=cluster2, progress=False, resume=True)
    assert (s.skipped, s.ran, s.rows) == (2, 2, 4)
    assert not (tmp_path / "r.parquet.parts").exists()
    again = run_sweep(spec, out, client=cluster2, progress=False, resume=True)
    assert (again.skipped, again.ran, again.rows) == (4, 0, 4)
    # A grown spec: only the new points run; the old rows stay.
    import tomllib

    data = tomllib.loads(SMALL.read_text())
    data["base"]["duration_s"] = 0.3
    data["random"]["samples"] = 1
    data["grid"]["speed_kmh"] = [60, 80, 100]
    grown = run_sweep(spec_from_dict(data, "small"), out, client=cluster2, progress=False, resume=True)
    assert (grown.skipped, grown.ran, grown.rows) == (4, 2, 6)
    rows = read_table(out).to_pylist()
    assert len({r["key"] for r in rows}) == 6


def test_cli_sweep_and_maps(tmp_path, capsys):
    spec = tmp_path / "tiny.toml"
    spec.write_text(SMALL.read_text().replace("duration_s = 2.0", "duration_s = 0.3"))
    out = tmp_path / "tiny.parquet"
    rc = main(["sweep", str(spec), "-o", str(out), "--workers", "2", "--plot", str(tmp_path / "maps")])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "8 of 8 runs" in captured.out and "ok 8" in captured.out
    names = {p.name for p in (tmp_path / "maps").iterdir()}
    assert {"map_max_abs_beta_deg.png", "map_max_ltr.png", "map_rms_yaw_rate_error_degps.png",
            "map_time_outside_yaw_region_s.png", "map_time_outside_roll_region_s.png", "map_spin.png",
            "hist_mu.png", "hist_vehicle.m.png"} <= names
    assert main(["sweep", str(spec), "-o", str(out)]) == 2  # exists: no silent overwrite
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep-plot", str(out), "-o", str(tmp_path / "m2"), "--map-axes", "speed_kmh,nope"]) == 2
    assert main(["sweep-plot", str(out), "--plot", str(tmp_path / "m2"), "--map-axes", "speed_kmh,vehicle.m"]) == 0
    capsys.readouterr()
    # a column that is not numbers, or one column twice: one line, exit 2 (a ValueError before)
    for axes, says in (("controller,mu", "'controller' of"), ("mu,mu", "two different columns")):
        assert main(["sweep-plot", str(out), "--plot", str(tmp_path / "m3"), "--map-axes", axes]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and says in err and "internal error" not in err, err


def test_the_map_cells_hold_the_worst_run(tmp_path):
    """The heat-map grid against rows made by hand (no runs)."""
    from hil.sweep import maps

    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = []
    for i, (c, v, mu, beta) in enumerate([("off", 40.0, 0.2, 1.0), ("off", 40.0, 0.2, 3.0), ("off", 80.0, 0.2, 2.0),
                                          ("yric", 40.0, 0.2, 0.5), ("yric", 80.0, 0.4, 0.7)]):
        rows.append({"key": f"k{i}", "point": i, "controller": c, "speed_kmh": v, "mu": mu, "status": "ok",
                     "spin": beta > 2.5, "max_abs_beta_deg": beta})
    f = tmp_path / "h.parquet"
    pq.write_table(pa.Table.from_pylist(rows), f)
    grids = {}
    orig = maps._aggregate

    def spy(values, how):
        out = orig(values, how)
        grids.setdefault(how, []).append((sorted(values), out))
        return out

    maps._aggregate = spy
    try:
        maps.plot_results(f, tmp_path / "m", axes=("speed_kmh", "mu"))
    finally:
        maps._aggregate = orig
    assert ([1.0, 3.0], 3.0) in grids["max"]  # two runs in one cell: the worst
    assert ([0.0, 1.0], 0.5) in grids["mean"]  # spin map: the fraction of runs that spun


# ---- --scheduler: a scheduler and a worker started here ----------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def hand_cluster(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("dask")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).parent / "dask")
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen([dask, "worker", addr, "--nthreads", "1", "--nworkers", "2", "--no-dashboard",
                                       "--local-directory", str(tmp_path)], cwd=tmp_path, env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        import distributed

        deadline = time.monotonic() + 90
        while True:
            try:
                with distributed.Client(addr, timeout="5s") as c:
                    c.wait_for_workers(2, timeout=90)
                break
            except (OSError, TimeoutError):
                if time.monotonic() > deadline or procs[0].poll() is not None:
                    raise
                time.sleep(0.5)
        yield addr
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs[::-1]:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert all(p.poll() is not None for p in procs)


def test_sweep_through_scheduler_gives_hil_runs_rows(hand_cluster, tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text('[base]\nscenario = "fishhook"\nduration_s = 0.4\n'
                    '[grid]\ncontroller = ["off", "yric"]\nmu = [0.4, 0.9]\n')
    out = tmp_path / "s.parquet"
    assert main(["sweep", str(spec), "-o", str(out), "--scheduler", hand_cluster]) == 0
    assert hand_cluster in capsys.readouterr().err
    rows = read_table(out).to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * 4
    for r in rows:
        ref = hil_run_json(tmp_path, {"scenario": "fishhook", "speed_kmh": 80.0, "mu": r["mu"],
                                      "controller": r["controller"], "duration_s": 0.4})
        assert r["speed_kmh"] == 80.0 and r["scenario"] == "fishhook"  # hil run's default speed, in the row
        for k, v in ref["metrics"].items():
            assert same_value(r[k], v), (k, r[k], v)


def test_a_killed_worker_loses_no_row(hand_cluster, tmp_path):
    """SIGKILL one worker process while it runs a closed loop: its nanny starts a new one, the
    scheduler gives the task to a worker again, and every row comes back finished."""
    import signal
    import threading

    import distributed

    spec = spec_from_dict({"base": {"scenario": "sine", "duration_s": 1.0},
                           "grid": {"controller": ["off", "yric"], "mu": [0.5, 0.7, 0.9]}}, "kill")
    out = tmp_path / "k.parquet"
    box = {}
    th = threading.Thread(target=lambda: box.setdefault("s", run_sweep(spec, out, scheduler=hand_cluster,
                                                                         progress=False, quiet=True)))
    with distributed.Client(hand_cluster, timeout="10s") as watch:
        pids = watch.run(os.getpid)
        th.start()
        deadline = time.monotonic() + 120
        victim, held = None, []
        while victim is None and time.monotonic() < deadline:
            busy = {w: [str(k)[len("hil-run-"):].split("-")[0] for k in keys if str(k).startswith("hil-run-")]
                    for w, keys in watch.processing().items()}
            victim = next((w for w, keys in busy.items() if keys), None)
            held = busy.get(victim, [])
            time.sleep(0.02)
        assert victim is not None, "no worker ever ran a task"
        os.kill(pids[victim], signal.SIGKILL)
        th.join(300)
        assert not th.is_alive()
        watch.wait_for_workers(2, timeout=60)  # the nanny's new worker, for the tests after this one
    s = box["s"]
    rows = read_table(out).to_pylist()
    assert s.counts == {"ok": 6} and len(rows) == 6
    # The tasks the victim held were finished by another process.
    by_key = {r["key"]: int(r["worker"].rsplit(":", 1)[1]) for r in rows}
    assert any(by_key[k] != pids[victim] for k in held)
    # ... with the rows a clean run gives.
    points = {p["key"]: p for p in spec.points()}
    k = next(k for k in held if by_key[k] != pids[victim])
    clean = {x: v for x, v in run_point(points[k]).items() if x not in MACHINE_COLUMNS}
    assert {x: v for x, v in next(r for r in rows if r["key"] == k).items() if x not in MACHINE_COLUMNS} == clean


def test_cli_scheduler_unreachable_is_one_line(tmp_path, capsys):
    port = _free_port()
    assert main(["sweep", str(SMALL), "-o", str(tmp_path / "x.parquet"), "--scheduler",
                 f"tcp://127.0.0.1:{port}"]) == 2
    assert "cannot reach the Dask scheduler" in capsys.readouterr().err


# ---- hil compare as a preset ------------------------------------------------------------------------
def test_compare_param_is_a_what_if_car_for_plant_and_controller_alike(cluster2):
    """`hil compare --param vehicle.kr=V`: every point's run is the direct run on that car (one
    `Params`, the plant's and the controller model's), and the car differs from Table 1's."""
    from dataclasses import replace

    from controller.params import DEFAULT
    from hil.cli.compare import compare_spec, parse_params, run_compare
    from hil.loop.runner import RunConfig, run
    from hil.sweep.point import run_config

    params = parse_params(["vehicle.kr=-79868.6"])
    assert params == {"vehicle.kr": -79868.6}
    spec = compare_spec(("fishhook",), (4,), 1.2, params=params)  # steering from 1 s
    assert {run_config(p["inputs"]).params.vehicle.kr for p in spec.points()} == {-79868.6}
    got = run_compare(("fishhook",), (4,), 1.2, client=cluster2, progress=False, params=params)
    car = replace(DEFAULT, vehicle=replace(DEFAULT.vehicle, kr=-79868.6))
    for r in got:
        d = run(RunConfig(scenario="fishhook", speed_kmh=80.0, mu=0.85, controller=r["controller"], duration=1.2,
                          state="truth", params=car)).to_json()
        table1 = run(RunConfig(scenario="fishhook", speed_kmh=80.0, mu=0.85, controller=r["controller"],
                               duration=1.2, state="truth")).to_json()
        assert r["metrics"] == d["metrics"]
        assert r["metrics"] != table1["metrics"]


def test_the_what_if_label_gives_each_value_exactly_as_run():
    from hil.cli.compare import car_label, parse_params

    params = parse_params(["vehicle.kr=-79868.60703981243", "tyre.c_y=1.3"])
    label = car_label(params)
    assert "vehicle.kr = -79868.60703981243" in label and "tyre.c_y = 1.3" in label
    given = [item.replace(" = ", "=") for item in label.split(": ", 1)[1].split(" (")[0].split(", ")]
    assert parse_params(given) == params  # the label, given back to --param, is the same car


@pytest.mark.parametrize("arg, says", [
    ("vehicle.kr", "GROUP.FIELD=VALUE is needed"),
    ("vehicle.no_such=1", "vehicle parameters have no field 'no_such'"),
    ("vehicle.kr=soft", "a number is needed"),
    ("vehicle.kr=nan", "not a finite number"),
    ("mu=0.6", "a parameter such as vehicle.kr is needed"),
    ("vehicle.kr=5", "outside its physical range"),
])
def test_compare_bad_param_is_one_line(arg, says, capsys):
    assert main(["compare", "--param", arg, "--scenario", "dlc", "--cases", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_compare_preset_tables_equal_direct_runs(cluster2):
    from hil.cli.compare import CONTROLLERS, compare_spec, run_compare, tables
    from hil.report.paper import CASES
    from hil.loop.runner import RunConfig, run

    spec = compare_spec(("dlc", "fishhook"), (1, 4), 0.4)
    assert [(p["inputs"]["scenario"], p["tags"]["case"], p["inputs"]["controller"]) for p in spec.points()] == [
        (m, c, k) for m in ("dlc", "fishhook") for c in (1, 4) for k in CONTROLLERS]
    got = run_compare(("fishhook",), (1, 4), 0.4, client=cluster2, progress=False)
    direct = []
    for m in ("fishhook",):
        for c in (1, 4):
            for k in CONTROLLERS:  # what `hil compare` ran before it was a preset
                d = run(RunConfig(scenario=m, speed_kmh=CASES[c][0], mu=CASES[c][1], controller=k,
                                  duration=0.4, state="truth")).to_json()  # the paper's tables: truth-fed
                d["case"] = c
                direct.append(d)
    for a, b in zip(got, direct):
        a, b = dict(a), dict(b)
        a.pop("timing"), b.pop("timing")
        assert a == b
    assert tables(got, ("fishhook",), (1, 4), True) == tables(direct, ("fishhook",), (1, 4), True)
