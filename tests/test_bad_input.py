"""A bad-input corpus through the real command line: one case per class of bad input and per
file kind. Each runs `python -m hil ...` in a subprocess with a timeout, and must end with the
expected exit status and a one-line message naming the problem: never a hang, never
`internal error`, never a traceback, never accepted silently."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DBC = (ROOT / "dbc" / "yric_hil.dbc").read_text()
HX = ROOT / "dbc" / "profiles"


def hil(*argv, cwd=None, timeout=300) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HIL_DEBUG"}
    try:
        return subprocess.run([sys.executable, "-m", "hil", *map(str, argv)], capture_output=True, text=True,
                              timeout=timeout, cwd=cwd, env=env)
    except subprocess.TimeoutExpired:
        pytest.fail(f"hil {' '.join(map(str, argv))}: no answer within {timeout} s (hangs)")


def assert_clean_error(p: subprocess.CompletedProcess, code: int, *words: str) -> str:
    err = p.stderr
    assert "internal error" not in err and "Traceback" not in err, err
    assert p.returncode == code, (p.returncode, p.stdout[-500:], err[-500:])
    lines = [ln for ln in err.splitlines() if ln.startswith("hil")]
    assert lines, err
    msg = lines[-1]
    for w in words:
        assert w in msg, (w, msg)
    assert "\x1b" not in err and "\x00" not in err  # nothing raw from the input reaches the terminal
    return msg


# -- numbers that guard safety, and every other numeric flag ----------------------------------------------
FLAGS = [
    (["bench", "--profile", "hx400", "--max-gap", "nan"], "--max-gap"),
    (["bench", "--profile", "hx400", "--max-gap", "0"], "--max-gap"),
    (["bench", "--profile", "hx400", "--duration", "-1"], "--duration"),
    (["bench", "--profile", "hx400", "--max-missed", "-1"], "--max-missed"),
    (["bench", "--profile", "hx400", "--max-torque", "inf"], "--max-torque"),
    (["run", "--ack-timeout", "-1"], "--ack-timeout"),
    (["run", "--ack-timeout", "0"], "--ack-timeout"),
    (["run", "--ack-timeout", "nan"], "--ack-timeout"),
    (["run", "--controller-period", "nan"], "--controller-period"),
    (["run", "--controller-period", "inf"], "--controller-period"),
    (["run", "--controller-period", "0"], "--controller-period"),
    (["run", "--duration", "1e308"], "--duration"),
    (["run", "--mpc-dt", "1e308"], "--mpc-dt"),
    (["run", "--speed", "1e6"], "--speed"),
    (["run", "--mu", "nan"], "--mu"),
    (["run", "--plot", "x.xyz"], "--plot"),
    (["replay", "x.log", "--rate", "0"], "--rate"),
    (["replay", "x.log", "--rate", "-1"], "--rate"),
    (["replay", "x.log", "--rate", "nan"], "--rate"),
    (["replay", "x.log", "--tolerance", "nan"], "--tolerance"),
    (["replay", "x.log", "--tolerance", "-1"], "--tolerance"),
    (["log", "--bus", "virtual", "-o", "x.log", "--duration", "nan"], "--duration"),
    (["monitor", "--bus", "virtual", "--duration", "nan"], "--duration"),
    (["decode", "x.log", "--csv", "x.csv", "--csv-step", "-1"], "--csv-step"),
    (["decode", "x.log", "--csv", "x.csv", "--csv-step", "nan"], "--csv-step"),
]


@pytest.mark.parametrize("argv,word", FLAGS, ids=[" ".join(a[0][:1] + a[0][-2:]) for a in FLAGS])
def test_bad_numbers_are_usage_errors(tmp_path, argv, word):
    p = hil(*argv, cwd=tmp_path)
    msg = assert_clean_error(p, 2, word)
    assert "must be" in msg or "use one of" in msg  # the allowed values are named


def test_plot_into_a_directory_is_refused(tmp_path):
    (tmp_path / "D").mkdir()
    assert_clean_error(hil("run", "--plot", "D", cwd=tmp_path), 2, "directory")


def test_infinite_fault_delay_is_refused():
    assert_clean_error(hil("run", "--duration", "0.1", "--inject", "delay:*:0.5:inf"), 2, "delay")


def test_unknown_bus_option_is_refused(tmp_path):
    p = hil("log", "--bus", "virtual", "--bus-opt", "recieve_own_messages=1", "-o", "x.log", "--duration", "0.1",
            cwd=tmp_path)
    assert_clean_error(p, 2, "recieve_own_messages", "virtual")


# -- scenario files ---------------------------------------------------------------------------------------
GOOD = {"name": "x", "speed_kmh": 60, "mu": 0.8, "duration": 1.0}
SCENARIOS = [
    ("speed.json", json.dumps({**GOOD, "speed_kmh": 1e6}), "speed_kmh"),
    ("bool.json", json.dumps({**GOOD, "speed_kmh": True}), "speed_kmh"),
    ("nan.json", json.dumps({**GOOD})[:-1] + ', "target_speed_kmh": NaN}', "NaN"),
    ("gain.json", json.dumps({**GOOD, "driver": {"speed_kp": "fast"}}), "driver.speed_kp"),
    ("string.json", json.dumps({**GOOD, "mu": "0.8"}), "mu"),
    ("null.json", json.dumps({**GOOD, "name": None}), "name"),
    ("unknown.json", json.dumps({**GOOD, "sped_kmh": 60}), "sped_kmh"),
    ("deep.json", "[" * 100_000 + "]" * 100_000, "nested"),
    ("deep.toml", "a = " + "[" * 3000 + "]" * 3000 + "\n", "nested"),
    ("lanes.toml", 'name = "x"\nspeed_kmh = 60\nmu = 0.8\nduration = 1.0\n[[lanes]]\nx_start = 0\n', "lanes"),
    ("sine.toml", 'name = "x"\nspeed_kmh = 60\nmu = 0.8\nduration = 1.0\n[sine]\nperiod = nan\n', "sine.period"),
]


@pytest.mark.parametrize("fname,text,word", SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_bad_scenario_files(tmp_path, fname, text, word):
    (tmp_path / fname).write_text(text)
    assert_clean_error(hil("run", "--scenario", fname, "--duration", "0.1", cwd=tmp_path), 2, fname, word)


# -- stability-parameter files ------------------------------------------------------------------------------
PAPER = {"k1_fit": [-12.78, 26.57, 3.18], "c1_fit": [-0.39, 2.15, -0.08], "phi_cr": 0.0995, "phi_dot_cr": 0.3}
PARAMS = [
    ('{"k1_fit": [-12.78, 26.57, 3.18], "c1_fit": [-0.39, 2.15, -0.08], "phi_cr": NaN, "phi_dot_cr": 0.3}', "NaN"),
    (json.dumps({**PAPER, "phi_cr": -0.1}), "phi_cr"),
    (json.dumps({**PAPER, "c1_fit": [0, 0, -1]}), "c1_fit"),
    (json.dumps({**PAPER, "safety_factor": -0.5}), "safety_factor"),
    (json.dumps({"k1fit": PAPER["k1_fit"], "c1fit": PAPER["c1_fit"]}), "k1fit"),
    (json.dumps({**PAPER, "k1_fit": [1, 2]}), "k1_fit"),
    (json.dumps({**PAPER, "phi_dot_cr": "0.3"}), "phi_dot_cr"),
    ("[1, 2, 3]", "top level"),
]


@pytest.mark.parametrize("text,word", PARAMS, ids=[w for _, w in PARAMS])
def test_bad_stability_parameter_files(tmp_path, text, word):
    (tmp_path / "p.json").write_text(text)
    assert_clean_error(hil("run", "--stability-params", "p.json", "--duration", "0.1", cwd=tmp_path), 2, word)


# -- DBC files ----------------------------------------------------------------------------------------------
DBCS = [
    ("dupid", DBC.replace("BO_ 1537 CTRL_TARGET", "BO_ 1536 CTRL_TARGET"), "CTRL_TARGET"),
    ("dupname", DBC.replace("BO_ 1537 CTRL_TARGET", "BO_ 1537 CTRL_STATUS"), "CTRL_STATUS"),
    ("cycle", DBC.replace('BA_ "GenMsgCycleTime" BO_ 257 2;', 'BA_ "GenMsgCycleTime" BO_ 257 -2;'), "INV_FL_CMD"),
    ("counter", DBC.replace('SG_ AliveCounter : 8|4@1+ (1,0) [0|15] "" INV_FL', 'SG_ AliveCounter : 8|4@1+ (1,0) [0|40] "" INV_FL', 1),
     "INV_FL_CMD"),
    ("twocrc", DBC.replace('BA_ "E2E_Role" SG_ 257 AliveCounter 1;', 'BA_ "E2E_Role" SG_ 257 AliveCounter 2;'), "INV_FL_CMD"),
    ("escape", DBC.replace('CM_ BO_ 1537 "Controller', 'CM_ BO_ 1537 "\x1b[2J\x00Controller'), "control character"),
]


@pytest.mark.parametrize("name,text,word", DBCS, ids=[d[0] for d in DBCS])
def test_bad_dbc_files(tmp_path, name, text, word):
    assert text != DBC
    (tmp_path / f"{name}.dbc").write_text(text)
    assert_clean_error(hil("busload", "--dbc", f"{name}.dbc", cwd=tmp_path), 2, word)


# -- profiles: the check rejects what the run would -----------------------------------------------------------
def test_profile_with_negative_cycle_time_fails_the_check_and_the_bench(tmp_path):
    (tmp_path / "hx400.toml").write_text((HX / "hx400.toml").read_text())
    dbc = (HX / "hx400.dbc").read_text()
    bad = dbc.replace('BA_ "GenMsgCycleTime" BO_ 24 2;', 'BA_ "GenMsgCycleTime" BO_ 24 -2;')
    assert bad != dbc
    (tmp_path / "hx400.dbc").write_text(bad)
    p = hil("profile", "check", "hx400.toml", cwd=tmp_path)
    assert p.returncode == 1 and "cycle time -2" in p.stdout and "internal error" not in p.stderr
    assert_clean_error(hil("bench", "--profile", "hx400.toml", "--bus", "virtual", "--dry-run", "--duration", "0.1",
                           cwd=tmp_path), 2, "cycle time")


# -- logs -------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def blf(tmp_path_factory):
    d = tmp_path_factory.mktemp("blf")
    p = hil("run", "--duration", "0.5", "--log", "r.blf", cwd=d)
    assert p.returncode == 0, p.stderr
    return d, (d / "r.blf").read_bytes()


@pytest.mark.parametrize("how,cmd", [("half", "decode"), ("header", "decode"), ("garbage", "decode"),
                                     ("half", "plot"), ("half", "replay"), ("garbage", "replay")])
def test_truncated_or_corrupt_blf_is_reported(blf, how, cmd):
    d, raw = blf
    data = {"half": raw[: len(raw) // 3], "header": raw[:144], "garbage": raw[:144] + bytes(range(256)) * 8}[how]
    f = d / f"{how}-{cmd}.blf"
    f.write_bytes(data)
    argv = {"decode": ["decode", "-q", f.name], "plot": ["plot", f.name, "--out", f"{how}.png"],
            "replay": ["replay", f.name]}[cmd]
    p = hil(*argv, cwd=d)
    assert "internal error" not in p.stderr and "Traceback" not in p.stderr
    assert p.returncode != 0, p.stdout
    if how != "half" and cmd != "decode":
        assert p.returncode == 2 and "truncated or corrupt" in p.stderr  # nothing left to replay: an error
        return
    assert p.returncode == 1
    assert "truncated" in p.stderr and "frames read" in p.stderr and "partial" in p.stderr


def test_odd_hex_digits_are_a_garbled_line(tmp_path):
    (tmp_path / "odd.log").write_text("(0.000000) local 101#9800000 R\n(0.002000) local 102#26000000 R\n")
    p = hil("decode", "odd.log", cwd=tmp_path)
    assert p.returncode == 1 and "internal error" not in p.stderr
    assert "line 1" in p.stdout and "odd number of hex digits" in p.stdout
    assert "1 garbled line" in p.stderr
    assert "0x101" not in p.stdout  # the garbled frame is not decoded as 98 00 00 00


_ASC_HEAD = ("date Fri Dec 25 06:37:58.427 2026\nbase hex  timestamps absolute\ninternal events logged\n"
             "Begin Triggerblock Thu Jan 01 00:00:00.0 2026\n 0.000000 Start of measurement\n")


@pytest.mark.parametrize("line, why", [
    (" 0.002000 1  101             Rx   d 4 98 00 00 1", "is not one byte"),  # cut inside a byte
    (" 0.002000 1  101             Rx   d 4 98 00", "2 data bytes where the DLC gives 4"),  # cut at a byte
    (" 0.002000 1  101             Rx   d 4 98 00 00 00 11 22 33", "more data bytes than the DLC"),
    (" 0.002000 1  1FFFFFFFFFFx    Rx   d 4 98 00 00 00", "wider than 29 bits"),
    (" 0.002000 1  901             Rx   d 4 98 00 00 00", "wider than 11 bits"),
    (" 0.002000 CANFD   1 Rx        101     1 0 4  4 98 00 0", "3 data bytes where the DLC gives 4"),
    (" 0.002000 CANFD   1 Rx        101     1 0 4  4 98 00 0 00    0 0 3000 0 0 0 0 0", "is not one byte"),
])
def test_garbled_asc_frame_lines_are_counted_not_decoded(tmp_path, line, why):
    """python-can's ASC reader makes a frame of each of these (the cut byte `1` read as 01, the
    extra bytes dropped, a 41-bit identifier kept): counted as garbled instead, as the candump
    reader counts its own, and the good frame after it still read."""
    good = " 0.004000 1  102             Rx   d 4 26 00 00 00"
    (tmp_path / "bad.asc").write_text(_ASC_HEAD + line + "\n" + good + "\n")
    p = hil("decode", "bad.asc", cwd=tmp_path)
    assert p.returncode == 1 and "internal error" not in p.stderr, p.stderr
    assert "line 6" in p.stdout and why in p.stdout, p.stdout
    assert "1 garbled line" in p.stderr and "1 frames read" in p.stderr, p.stderr


def test_asc_lines_python_can_writes_are_read_whole(tmp_path):
    """The check does not reject what an ASC writer writes: classic and CAN FD runs, a CANoe-style
    trailer (Length = ..., BitCount = ...), remote and error frames, `base dec`."""
    assert hil("run", "--duration", "0.05", "--log", "c.asc", cwd=tmp_path).returncode == 0
    assert hil("run", "--duration", "0.05", "--fd", "--log", "f.asc", cwd=tmp_path).returncode == 0
    for name, extra in (("c.asc", []), ("f.asc", ["--fd"])):
        p = hil("decode", "-q", name, *extra, cwd=tmp_path)
        assert p.returncode == 0 and "garbled" not in p.stderr and "problems" not in p.stdout, (name, p.stderr)
    lines = [" 0.002000 1  102             Rx   d 4 26 00 00 00  Length = 228000 BitCount = 118 ID = 258",
             " 0.003000 1  103             Rx   r",
             " 0.003500 1  ErrorFrame",
             " 0.004000 1  104x            Rx   d 2 01 02"]
    (tmp_path / "v.asc").write_text(_ASC_HEAD + "\n".join(lines) + "\n")
    p = hil("decode", "v.asc", cwd=tmp_path)
    assert "garbled" not in p.stderr and "bad lines" not in p.stdout, (p.stdout, p.stderr)
    dec = _ASC_HEAD.replace("base hex", "base dec") + " 0.002000 1  258             Rx   d 4 38 0 0 255\n"
    (tmp_path / "d.asc").write_text(dec)
    p = hil("decode", "d.asc", cwd=tmp_path)
    assert "garbled" not in p.stderr and "bad lines" not in p.stdout, (p.stdout, p.stderr)


# -- a run that stops early says how far it got --------------------------------------------------------------
def test_early_stop_reports_the_time_reached(monkeypatch):
    """The vehicle node stops acknowledging at step 150 (0.3 s): the lockstep master gives up
    after --ack-timeout, and the report says 0.300 s of the planned 1.00 s, not 1.00 s."""
    from hil.cli.run import format_metrics
    from hil.nodes.vehicle_node import VehicleNode
    from hil.loop.runner import RunConfig, run

    real = VehicleNode.acknowledge

    def ack(self, k):
        if k < 150:
            real(self, k)

    monkeypatch.setattr(VehicleNode, "acknowledge", ack)
    res = run(RunConfig(duration=1.0, ack_timeout=0.3))
    assert res.error is not None and "VEH_ECU" in res.error
    assert res.timing["sim_s"] == pytest.approx(0.300) and res.timing["planned_s"] == pytest.approx(1.0)
    text = format_metrics(res)
    assert "stopped early: simulated 0.300 s of the planned 1.00 s" in text
    assert "simulated 0.30 s in" in text


def test_replay_onto_a_bus_shortens_long_gaps(tmp_path):
    """A log with a 20-hour gap and a timestamp of 1e300: played onto a bus in about the two
    shortened pauses (not 20 hours, not an OverflowError), said on standard error."""
    (tmp_path / "gap.log").write_text(
        "(1767225600.000000) vcan0 010#0000000000000000\n(1767299600.000000) vcan0 010#0100000000000000\n"
        "(1767299600.200000) vcan0 010#0200000000000000\n(1e300) vcan0 010#0300000000000000\n")
    p = hil("replay", "gap.log", "--bus", "virtual", "--max-pause", "0.3", cwd=tmp_path, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "replayed 4 frames" in p.stdout
    assert "2 gap(s) in gap.log longer than 0.3 s (after --rate) shortened to 0.3 s" in p.stderr


def test_perf_refuses_a_step_count_that_would_only_fill_memory():
    p = hil("perf", "--controller-only", "--steps", "99999999999999")
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "--steps must be at least 100 and at most 1,000,000" in p.stderr


@pytest.mark.parametrize("argv, words", [
    (["run", "--duration", "0.1", "--sensor-seed", "-1"], "--sensor-seed: must be an integer >= 0"),
    (["run", "--duration", "0.1", "--controller-option", "w_beta=1e300"], "w_beta must be at most 1e+12"),
    (["run", "--duration", "0.1", "--controller-option", "ltr_weight_center=nan"], "ltr_weight_center must be a finite"),
    (["run", "--duration", "0.1", "--controller-option", "w_fx_null=nan"], "w_fx_null must be a finite"),
    (["run", "--duration", "0.1", "--json", "/nonexistent-dir/x.json"], "no directory /nonexistent-dir"),
    (["run", "--duration", "0.1", "--plot-estimation", "/nonexistent-dir/e.png"], "no directory /nonexistent-dir"),
    (["compare", "--scenario", "dlc", "--cases", "1", "--markdown", "/nonexistent-dir/t.md"], "no directory"),
])
def test_bad_values_and_unwritable_outputs_fail_before_the_run(tmp_path, argv, words):
    """Refused in one line before anything runs: no internal error at the solver's set-up or at
    the end of the run, and no empty log left behind."""
    p = hil(*argv, "--log", "left.log", cwd=tmp_path) if argv[0] == "run" else hil(*argv, cwd=tmp_path)
    assert p.returncode == 2 and "internal error" not in p.stderr, p.stderr
    assert p.stderr.count("\n") == 1 and words in p.stderr, p.stderr
    assert not (tmp_path / "left.log").exists()


def test_a_scenario_path_with_a_repeated_point_is_refused(tmp_path):
    (tmp_path / "s.json").write_text('{"name": "zp", "speed_kmh": 60, "mu": 0.8, "duration": 2, '
                                     '"path": [[0, 0], [10, 0], [10, 0], [20, 0]]}')
    p = hil("run", "--scenario", "s.json", "--log", "left.log", cwd=tmp_path)
    assert p.returncode == 2 and "field path[2]: the same point as path[1]" in p.stderr, p.stderr
    assert not (tmp_path / "left.log").exists()


def test_a_closed_or_full_standard_output_is_one_line(tmp_path):
    """`hil decode LOG >&-` and `> /dev/full`: a one-line error, not an internal error."""
    assert hil("run", "--duration", "0.05", "--log", "x.log", cwd=tmp_path).returncode == 0
    closed = subprocess.run([sys.executable, "-m", "hil", "decode", "-q", "x.log"], cwd=tmp_path, capture_output=False,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=120,
                            preexec_fn=lambda: os.close(1))
    assert closed.returncode == 2 and "standard output is closed" in closed.stderr, closed.stderr
    if Path("/dev/full").exists():
        with open("/dev/full", "w") as full:
            p = subprocess.run([sys.executable, "-m", "hil", "decode", "x.log"], cwd=tmp_path, stdout=full,
                               stderr=subprocess.PIPE, text=True, timeout=120)
        assert p.returncode == 1 and p.stderr.strip() == "hil: error: No space left on device", p.stderr


def test_a_session_that_is_not_text_is_one_line(tmp_path):
    (tmp_path / "bad.session").write_bytes(b"\xff\xfe\x00garbage")
    p = hil("node", "controller", "--bus", "virtual", "--session", "bad.session", cwd=tmp_path)
    assert p.returncode == 2 and "not UTF-8 text" in p.stderr and "internal error" not in p.stderr, p.stderr


def test_outputs_named_for_another_format_are_refused(tmp_path):
    """`hil compare -o x.csv` wrote Parquet into a .csv (`hil sweep -o` refused it); `phase-plane
    --write-params x.txt` wrote what `hil run --stability-params` then refused (it reads .json)."""
    p = hil("compare", "--scenario", "dlc", "--cases", "1", "-o", "x.csv", cwd=tmp_path)
    assert p.returncode == 2 and "name the file *.parquet" in p.stderr and p.stderr.count("\n") == 1, p.stderr
    p = hil("phase-plane", "--write-params", "x.txt", cwd=tmp_path)
    assert p.returncode == 2 and "name it *.json" in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.txt").exists()
