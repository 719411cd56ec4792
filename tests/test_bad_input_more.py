"""Inputs that reached an internal error, a hang or a silent contradiction: each is now one
clear line and a nonzero exit (or the correct behaviour), on the public CLI."""

from __future__ import annotations

import uuid

import pytest

from hil.cli import main


def _one_line_error(capsys, rc: int, *needles: str) -> str:
    out = capsys.readouterr()
    assert rc not in (0, 70), (rc, out)  # 70: an internal error
    lines = [ln for ln in out.err.strip().splitlines() if ln.startswith("hil")]  # (a sweep says what it runs first)
    assert len(lines) == 1, out.err
    err = lines[0]
    assert "internal error" not in err and "Traceback" not in err, err
    for n in needles:
        assert n in err, err
    return err


# -- --bus-kwargs ---------------------------------------------------------------------------------
def _chan() -> str:
    return f"virtual:kw-{uuid.uuid4().hex[:6]}"


def test_bitrate_as_a_bus_keyword_works_in_every_command(tmp_path, capsys):
    log = tmp_path / "run.log"
    assert main(["run", "--duration", "0.05", "--bus", "virtual", "--bus-kwargs", "bitrate=500000",
                 "--log", str(log)]) == 0
    assert main(["log", "--bus", _chan(), "--bus-kwargs", "bitrate=500000", "-o", str(tmp_path / "l.log"),
                 "--duration", "0.05"]) == 0
    assert main(["monitor", "--bus", _chan(), "--bus-kwargs", "bitrate=500000", "--duration", "0.05"]) == 0
    assert main(["replay", str(log), "--bus", _chan(), "--bus-kwargs", "bitrate=500000"]) == 0
    assert main(["bench", "--profile", "yric", "--bus", _chan(), "--bus-kwargs", "bitrate=500000", "--dry-run",
                 "--duration", "0.05", "--no-log", "--max-missed", "500", "--max-gap", "500"]) == 0
    out = capsys.readouterr()
    assert "internal error" not in out.err, out.err


@pytest.mark.parametrize("argv, needle", [
    (["run", "--fd", "--bus-kwargs", "fd=false"], "contradicts profile yric-fd"),
    (["run", "--bus-kwargs", "fd=true"], "classic CAN"),
    (["run", "--bus", "virtual", "--bus-kwargs", "interface=socketcan"], "interface"),
    (["run", "--bus-kwargs", "receive_own_messages=maybe"], "must be true or false"),
    (["run", "--bus", "virtual", "-b", "250000", "--bus-kwargs", "bitrate=500000"], "disagree"),
    (["run", "--bus", "virtual:a", "--bus-kwargs", "channel=b"], "disagree"),
    (["log", "--bus", "virtual", "--fd", "--bus-kwargs", "fd=false", "--duration", "0.05", "-o", "/dev/null"],
     "contradicts --fd"),
    (["monitor", "--bus", "virtual", "--bus-kwargs", "interface=socketcan", "--duration", "0.05"], "interface"),
    (["bench", "--profile", "yric-fd", "--bus", "virtual", "--bus-kwargs", "fd=false", "--dry-run",
      "--duration", "0.05", "--no-log"], "contradicts the profile"),
])
def test_contradicting_bus_keywords_are_refused(capsys, argv, needle):
    rc = main([*argv, *(["--duration", "0.05"] if argv[0] == "run" else [])])
    _one_line_error(capsys, rc, needle)


# -- TOML and JSON nested too deeply, or too big: refused before any parser sees them ---------------
def _deep_tables(n: int) -> str:
    return "[profile]\nname = \"x\"\na = " + "{ b = " * n + "1" + " }" * n + "\n"


def _deep_headers(lines: int, depth: int) -> str:
    return "".join("[" + ".".join([f"a{k}"] * depth) + "]\n" for k in range(lines))


@pytest.mark.parametrize("text", [_deep_tables(1000), "x = " + "[" * 1000 + "]" * 1000 + "\n",
                                  _deep_headers(1000, 1000), _deep_headers(300, 1000)])
@pytest.mark.parametrize("argv", [["profile", "check"], ["run", "--duration", "0.01", "--profile"],
                                  ["sweep", "--dry-run"], ["run", "--duration", "0.01", "--scenario"]])
def test_deep_or_huge_toml_is_refused_before_parsing(tmp_path, capsys, text, argv):
    import time

    f = tmp_path / "deep.toml"
    f.write_text(text)
    t0 = time.process_time()
    rc = main([*argv, str(f)])
    assert time.process_time() - t0 < 20.0  # a guard, not minutes of tomllib (loose: a loaded machine)
    out = capsys.readouterr()
    assert rc in (1, 2), (rc, out)
    text_out = out.out + out.err
    assert "nested too deeply" in text_out or "bytes" in text_out, text_out
    assert "internal error" not in text_out and "RecursionError" not in text_out


def test_deep_json_parameter_file_is_refused(tmp_path, capsys):
    f = tmp_path / "deep.json"
    f.write_text("[" * 1000 + "]" * 1000)
    _one_line_error(capsys, main(["run", "--duration", "0.01", "--stability-params", str(f)]), "nested too deeply")


def test_our_own_files_pass_the_guard():
    from pathlib import Path

    from hil.validate import MAX_DEPTH, text_nesting

    repo = Path(__file__).resolve().parents[1]
    files = list((repo / "dbc" / "profiles").glob("*.toml")) + list(repo.glob("examples/**/*.toml")) \
        + list(repo.glob("benchmarks/**/*.toml"))
    assert len(files) >= 6
    for f in files:
        assert text_nesting(f.read_text()) <= 10 < MAX_DEPTH, f  # an upper bound: 7 at most today


@pytest.mark.parametrize("text, depth", [
    ("a = 1\n", 1), ("[a.b]\nc = 1\n", 3), ("[[a]]\nb = { c = [1, 2] }\n", 5), ('x = "[[[[" # [[[\n', 1),
    ("a.b.c = 1.5\n", 3), ("s = '''\n[a.b.c.d.e]\n'''\n", 1),
])
def test_nesting_scan_counts_tables_keys_and_brackets_not_strings(text, depth):
    from hil.validate import text_nesting

    assert text_nesting(text) == depth


# -- sweep specs: every value checked at load ---------------------------------------------------------
@pytest.mark.parametrize("spec, needle", [
    ("[sweep]\nseed = -1\n[random]\nsamples = 4\nmu = { low = 0.3, high = 0.9 }\n", "seed"),
    ("[random]\nsamples = 2000000000\nmu = { low = 0.3, high = 0.9 }\n", "samples"),
    ("[grid.case]\ncase = [1, 2]\n", "only its labels"),
    ("[sweep]\nspin_beta_deg = nan\n[grid]\nmu = [0.5]\n", "spin_beta_deg"),
    ("[base]\ntick_ms = 0\n", "--tick"),
    ("[base]\nduration_s = 1e308\n", "--duration"),
    ("[base]\ncontroller = \"bogus\"\n", "unknown controller"),
    ("[grid]\n\"vehicle.m\" = [1e300]\n", "vehicle.m = 1e+300 is outside its physical range: a finite number in [200, 10000] kg"),
    ("[grid]\n\"vehicle.m\" = [-5]\n", "physical range"),
    ("[grid]\n\"vehicle.hs\" = [0.8]\n", "below the ground"),
    ("[base]\ntick_ms = 0.8\ncontroller_period_ms = 4\n", "refused, never stretched"),
    # the wheel commands keep the DBC's 2 ms cycle: a controller period off it is refused too
    ("[base]\ncontroller_period_ms = 5\n", "not a whole multiple of profile yric's 2 ms command cycle"),
    ("[grid]\ncontroller_period_ms = [1, 2]\n", "shorter than profile yric's 2 ms command cycle"),
])
def test_sweep_spec_values_are_refused_at_load(tmp_path, capsys, spec, needle):
    f = tmp_path / "s.toml"
    f.write_text(spec)
    _one_line_error(capsys, main(["sweep", str(f), "--dry-run"]), needle)


def test_a_huge_grid_is_refused_at_once(tmp_path, capsys):
    import time

    f = tmp_path / "s.toml"
    f.write_text("[grid]\nspeed_kmh = [%s]\nmu = [%s]\n\"vehicle.m\" = [%s]\n" % (
        ", ".join(str(40 + i * 0.01) for i in range(2000)), ", ".join(str(0.3 + i * 1e-4) for i in range(2000)),
        ", ".join(str(1000 + i) for i in range(500))))
    t0 = time.process_time()
    _one_line_error(capsys, main(["sweep", str(f), "--dry-run"]), "2000000000 points")
    assert time.process_time() - t0 < 20.0


# -- sweep results ----------------------------------------------------------------------------------
TINY = "[base]\nduration_s = 0.05\n[grid]\nmu = [0.5, 0.6]\n"


def _tiny(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(TINY)
    return f


def test_results_that_are_not_ours_are_refused(tmp_path, capsys):
    import os

    import pyarrow as pa
    import pyarrow.parquet as pq

    spec = _tiny(tmp_path)
    out = tmp_path / "r.parquet"
    parts = tmp_path / "r.parquet.parts"
    parts.mkdir()
    (parts / "part-000001.parquet").write_bytes(os.urandom(3000))
    _one_line_error(capsys, main(["sweep", str(spec), "-o", str(out), "--resume"]), "cannot read results")
    (parts / "part-000001.parquet").unlink()
    pq.write_table(pa.table({"a": [1]}), str(parts / "part-abc.parquet"))
    _one_line_error(capsys, main(["sweep", str(spec), "-o", str(out), "--resume"]), "part-abc.parquet")
    (parts / "part-abc.parquet").unlink()
    parts.rmdir()
    nokey = tmp_path / "nokey.parquet"
    pq.write_table(pa.table({"a": [1]}), str(nokey))
    _one_line_error(capsys, main(["sweep", str(spec), "-o", str(nokey), "--resume"]), "no 'key' column")
    (tmp_path / "file").write_text("x")
    # (refused before the sweep runs, by the command line's check of its outputs)
    _one_line_error(capsys, main(["sweep", str(spec), "-o", str(tmp_path / "file" / "r.parquet")]),
                    "file is not a directory")


# -- the commissioning record: a regular file only --------------------------------------------------
@pytest.mark.parametrize("kind", ["dev-zero", "fifo", "huge"])
def test_commissioning_record_must_be_a_regular_file(tmp_path, capsys, kind):
    import os

    rec = tmp_path / "commissioning.json"
    if kind == "dev-zero":
        rec.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(rec)
    else:
        rec.write_text('{"records": [' + " " * (5 << 20) + "]}")
    rc = main(["bench", "commission", "--profile", "yric", "--bus", _chan(), "--dry-run", "--arm",
               "--state-dir", str(tmp_path)])
    err = _one_line_error(capsys, rc, "commissioning record")
    assert ("not a regular file" in err) if kind != "huge" else ("bytes" in err)


# -- hil run --processes: a child killed during its start-up --------------------------------------
def test_a_node_process_killed_during_start_up_ends_the_run_promptly():
    """The parent watches every child at once: one killed before it is ready ends the run within
    seconds (it waited for the other child's 30 s SYNC timeout before), one line, nonzero exit."""
    import os
    import random
    import signal
    import subprocess
    import sys
    import time

    group = f"239.{random.randint(1, 254)}.{random.randint(1, 254)}.{random.randint(1, 254)}"
    parent = subprocess.Popen([sys.executable, "-m", "hil", "run", "--processes", "--bus", f"udp_multicast:{group}",
                               "--duration", "0.05"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    try:
        deadline = time.monotonic() + 60.0
        while killed is None and time.monotonic() < deadline and parent.poll() is None:
            try:
                kids = open(f"/proc/{parent.pid}/task/{parent.pid}/children").read().split()
            except OSError:
                kids = []
            for pid in kids:
                try:
                    cmd = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
                except OSError:
                    continue
                if b"node" in cmd and b"sim-ecu" in cmd:  # our own child, by its pid
                    os.kill(int(pid), signal.SIGKILL)
                    killed = time.monotonic()
                    break
            time.sleep(0.005)
        assert killed is not None, "no node process seen"
        out, err = parent.communicate(timeout=60)
        waited = time.monotonic() - killed
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.communicate()
    assert parent.returncode not in (0, 70), (parent.returncode, err)
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("hil")]
    assert len(lines) == 1 and "'sim-ecu'" in lines[0] and "SIGKILL" in lines[0], err
    assert waited < 15.0, waited  # the other child ended at once (SIGTERM), not after 30 s


@pytest.mark.parametrize("argv, says", [
    (["run", "--rt-priority", "500", "--duration", "0.05"], "must be an integer in [1, 99]"),
    (["run", "--cpu", "4096", "--duration", "0.05"], "not a CPU this process may use"),
    (["run", "--no-rt", "--cpu", "0", "--duration", "0.05"], "--cpu or --no-rt"),
])
def test_realtime_options_are_checked_in_a_lockstep_run_too(argv, says, capsys):
    """A lockstep run has no use for them, but took any value silently before."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


def test_unclear_messages_now_say_what_is_wrong(tmp_path, capsys):
    """Each said something beside the point before: 'DBC file not found' for a directory,
    'unpack requires a buffer of 72 bytes' for an empty BLF, '----scenario', 'expected one
    argument' for a negative list value."""
    (tmp_path / "d").mkdir()
    (tmp_path / "s.json").mkdir()
    (tmp_path / "e.blf").write_bytes(b"")
    log = tmp_path / "x.log"
    assert main(["run", "--duration", "0.05", "--log", str(log)]) == 0
    capsys.readouterr()
    for argv, says in ((["decode", "--dbc", str(tmp_path / "d"), str(log)], "is a directory; give a .dbc file"),
                       (["run", "--scenario", str(tmp_path / "s.json")], "is a directory; give a .json or .toml"),
                       (["decode", str(tmp_path / "e.blf")], "the file is empty (0 bytes)"),
                       (["compare", "--scenario", "bogus"], "error: --scenario: 'bogus' is not one of"),
                       (["phase-plane", "--mu", "-1,0.5"], "is written --option=VALUE")):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], (argv, err)


def test_replay_of_a_cut_log_reports_no_spurious_difference(tmp_path, capsys):
    """A log cut mid-line: the step the cut went through lacks some of its command frames, which
    was reported as a difference (with the hint about the run's controller settings). Now that
    step is left out, no difference is found, and the run says the log is partial (exit 1)."""
    log = tmp_path / "r.log"
    assert main(["run", "--duration", "0.3", "--log", str(log)]) == 0
    raw = log.read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(raw[: len(raw) // 2])
    capsys.readouterr()
    assert main(["replay", str(cut)]) == 1
    out = capsys.readouterr().out
    assert ": 0 difference(s) from the commands in the log; the log is partial" in out, out
    assert "controller settings" not in out
    assert main(["replay", str(log)]) == 0


def test_no_timed_controller_step_is_said_not_printed_as_nan():
    """After a `--processes` node was killed no controller step may be timed: the summary said
    'controller step median nan ms'."""
    from hil.cli.run import _step_times
    from hil.loop.runner import step_time_summary

    assert _step_times(step_time_summary([])) == "times: none (no controller step was timed)"
    assert _step_times(step_time_summary([0.001, 0.003])) == "median 2.000 ms, p99 3.000 ms, max 3.000 ms"
