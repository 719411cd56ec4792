"""The habits python-can, cantools and can-utils users bring, through the real command line."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def hil(*argv, timeout=300, stdin=None):
    env = dict(os.environ, HIL_NO_PROGRESS="1")
    return subprocess.run([sys.executable, "-m", "hil", *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout, input=stdin, cwd=ROOT, env=env)


def test_log_takes_python_can_flags_and_says_what_it_opened(tmp_path):
    out = tmp_path / "f.log"
    r = hil("log", "-i", "virtual", "-c", "x", "-b", "500000", "-o", out, "--duration", "0.2")
    assert r.returncode == 0, r.stderr
    assert out.exists()
    assert "recording virtual:x" in r.stderr
    assert "process-local" in r.stderr  # python-can's virtual bus cannot see another shell's run


def test_bus_and_interface_flags_together_are_refused():
    r = hil("log", "--bus", "virtual:a", "-i", "virtual", "-o", "x.log", "--duration", "0.1")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["hil: error: give --bus SPEC or -i/-c, not both"]


def test_bus_kwargs_is_python_can_spelling_of_bus_opt(tmp_path):
    r = hil("log", "-i", "virtual", "-c", "y", "--bus-kwargs", "receive_own_messages=true",
            "-o", tmp_path / "g.log", "--duration", "0.1")
    assert r.returncode == 0, r.stderr


def test_mistyped_option_is_one_line_naming_the_subcommands_help_and_the_nearest_option():
    r = hil("run", "--sped", "80")
    assert r.returncode == 2
    assert r.stderr.strip() == ("hil: error: unrecognized arguments: --sped 80 (did you mean --speed?) "
                                "(see `hil run --help`)")
    r = hil("bench", "commission", "--zzz")  # a nested subcommand's own help
    assert r.returncode == 2
    assert r.stderr.strip() == "hil: error: unrecognized arguments: --zzz (see `hil bench commission --help`)"


def test_hil_alone_lists_the_commands():
    r = hil()
    assert r.returncode == 0
    for command in ("run", "compare", "decode", "log", "monitor", "bench", "replay", "phase-plane"):
        assert f"    {command}" in r.stdout


def test_json_dash_is_standard_output_and_nothing_else_is():
    r = hil("busload", "--json", "-")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)  # the whole of stdout is the JSON
    assert data["total_percent"] > 0
    assert not Path(ROOT / "-").exists()
    assert "%" in r.stderr  # the human-readable table went to standard error


def test_plot_takes_dash_o(tmp_path):
    log = tmp_path / "run.log"
    assert hil("run", "--duration", "0.5", "--log", log).returncode == 0
    png = tmp_path / "p.png"
    r = hil("plot", log, "-o", png)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*") if p.suffix in (".toml", ".json")
                                        and not p.name.startswith("sweep") and "map" not in p.name))
def test_shipped_example_scenarios_run(name):
    r = hil("run", "--scenario", EXAMPLES / name, "--duration", "0.6")
    assert r.returncode == 0, r.stderr
    assert f"examples/{name}" in r.stdout


def test_phase_plane_speaks_speed_in_kmh_like_run():
    r = hil("phase-plane", "--speed", "-3")
    assert r.returncode == 2
    assert "argument --speed" in r.stderr and "km/h" in r.stderr


# -- logs from can-utils and other tools ---------------------------------------------------------
@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("logs") / "run.log"
    r = hil("run", "--duration", "0.3", "--log", log)
    assert r.returncode == 0, r.stderr
    return log


def _frames(log):
    import re

    out = []
    for line in Path(log).read_text().splitlines():
        m = re.match(r"\((\S+)\) (\S+) ([0-9A-F]+)#([0-9A-F]*)", line)
        if m:
            out.append((float(m[1]), m[2], m[3], m[4]))
    return out


def _plain(frames, stamp=None):
    """candump's default output (no -L), with the -t a/d/z time column if `stamp` says so."""
    lines, prev, t0 = [], None, frames[0][0]
    for t, iface, fid, data in frames:
        body = f"{iface}  {fid:>3}   [{len(data) // 2}]  " + " ".join(data[i:i + 2] for i in range(0, len(data), 2))
        if stamp == "a":
            body = f"({1.7e9 + t:.6f})  " + body
        elif stamp == "z":
            body = f"({t - t0:010.6f})  " + body
        elif stamp == "d":
            body = f"({0.0 if prev is None else t - prev:010.6f})  " + body
        prev = t
        lines.append("  " + body)
    return "\n".join(lines) + "\n"


def _decoded(r):
    line = [x for x in r.stdout.splitlines() if " frames, " in x][-1]
    return int(line.split(" frames, ")[1].split()[0])


@pytest.mark.parametrize("stamp", [None, "a", "d", "z"])
def test_decode_reads_plain_candump_on_stdin(run_log, stamp):
    frames = _frames(run_log)
    r = hil("decode", "-", "-q", stdin=_plain(frames, stamp))
    assert r.returncode == 0, r.stderr
    assert _decoded(r) == len(frames)  # every frame decoded, none rejected by E2E
    assert " 0 rejected" in r.stdout


def test_decode_reads_candump_l_on_stdin(run_log):
    r = hil("decode", "-", "-q", stdin=Path(run_log).read_text())
    assert r.returncode == 0, r.stderr
    assert _decoded(r) == len(_frames(run_log))


def test_txt_and_unknown_suffix_are_read_by_content(run_log, tmp_path):
    n = len(_frames(run_log))
    txt = tmp_path / "dump.txt"
    txt.write_text(_plain(_frames(run_log), "a"))
    odd = tmp_path / "capture.candump"
    odd.write_text(Path(run_log).read_text())
    for f in (txt, odd):
        r = hil("decode", f, "-q")
        assert r.returncode == 0, r.stderr
        assert _decoded(r) == n
    junk = tmp_path / "notes.xyz"
    junk.write_text("hello\nworld\n")
    r = hil("decode", junk)
    assert r.returncode == 2 and "cannot tell the log format" in r.stderr


def test_decode_csv_prints_a_summary_and_headers_carry_units(run_log, tmp_path):
    out = tmp_path / "o.csv"
    r = hil("decode", run_log, "--csv", out)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.splitlines()) < 10  # the summary, not one line per frame
    assert f"# csv: {out}" in r.stdout
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "time (s)"
    assert "VEH_IMU.YawRate (rad/s)" in header


def test_replay_playback_factor_is_rate_not_speed(run_log):
    r = hil("replay", run_log, "--bus", "virtual:rp", "--rate", "50")
    assert r.returncode == 0, r.stderr
    r = hil("replay", run_log, "--bus", "virtual:rp", "--speed", "2")
    assert r.returncode == 2 and "unrecognized arguments: --speed" in r.stderr


def test_scenario_file_with_speed_flag_uses_the_flag_and_says_so():
    r = hil("run", "--scenario", EXAMPLES / "slalom-sine.json", "--speed", "50", "--duration", "0.4", "--json", "-")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["scenario"]["speed_kmh"] == 50.0
    assert "--speed from the command line, over the scenario file's own value" in r.stderr
    r = hil("run", "--scenario", EXAMPLES / "slalom-sine.json", "--duration", "0.4", "--json", "-")
    assert json.loads(r.stdout)["scenario"]["speed_kmh"] == 60.0  # the file's own


def test_every_run_option_has_help():
    from hil.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._subparsers._group_actions).choices["run"]
    assert [a.option_strings for a in sub._actions if not a.help] == []


def test_unknown_profile_name_lists_the_shipped_ones():
    r = hil("run", "--profile", "nope", "--duration", "0.1")
    assert r.returncode == 2
    line = r.stderr.strip().splitlines()[-1]
    for name in ("yric", "odrive", "vesc", "cascadia", "hx400"):
        assert name in line


def test_run_and_node_take_python_can_bus_flags():
    r = hil("run", "-i", "virtual", "-c", "habits-run", "--duration", "0.2", "--json", "-")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["metrics"]
    r = hil("run", "--bus-kwargs", "no_such_option=1", "--duration", "0.2")
    assert r.returncode == 2 and "no_such_option" in r.stderr  # never silently ignored
    # a node opens its bus and says `ready` (then waits for a lockstep master: stopped here)
    p = subprocess.Popen([sys.executable, "-m", "hil", "node", "controller", "-i", "virtual", "-c", "habits-node"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert p.stdout.readline().strip() == "ready", p.stderr.read() if p.poll() is not None else ""
    finally:
        p.terminate()
        p.wait(30)


def test_profile_export_dbc_takes_dash_o(tmp_path):
    out = tmp_path / "hx400-expanded.dbc"
    r = hil("profile", "export-dbc", "hx400", "-o", out)
    assert r.returncode == 0, r.stderr
    assert out.read_text().startswith("VERSION")
    r = hil("profile", "export-dbc", "hx400")
    assert r.returncode == 2 and "-o OUT.dbc" in r.stderr


def _on_a_terminal(*argv, timeout=300):
    """Run `hil ARGV` with standard output and error on a pseudo-terminal; all it wrote."""
    import pty
    import select

    env = dict(os.environ)
    env.pop("HIL_NO_PROGRESS", None)
    env.update(COLUMNS="120", LINES="40", TERM="xterm")
    pid, fd = pty.fork()
    if pid == 0:  # the child: hil on the terminal
        os.chdir(ROOT)
        os.execve(sys.executable, [sys.executable, "-m", "hil", *map(str, argv)], env)
    chunks = []
    import time as _time

    end = _time.monotonic() + timeout
    while _time.monotonic() < end:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                data = os.read(fd, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), b"".join(chunks).decode(errors="replace")


def test_progress_on_a_terminal_only():
    rc, text = _on_a_terminal("run", "--duration", "2.5")
    assert rc == 0, text
    assert "simulating" in text and "left" in text  # rich's bar: what is done, the time left
    r = hil("run", "--duration", "2.5")  # piped: no bar anywhere
    env_free = subprocess.run([sys.executable, "-m", "hil", "run", "--duration", "2.5"], capture_output=True,
                              text=True, cwd=ROOT, env={k: v for k, v in os.environ.items() if k != "HIL_NO_PROGRESS"})
    for out in (r.stdout + r.stderr, env_free.stdout + env_free.stderr):
        assert "simulating" not in out


def test_monitor_live_table_on_a_terminal():
    rc, text = _on_a_terminal("monitor", "-i", "virtual", "-c", "habits-mon", "--duration", "1.0")
    assert rc == 0, text
    assert "message" in text and "rate/s" in text and "frames 0" in text


def test_shell_completion_of_commands_and_options(tmp_path):
    """argcomplete's protocol (what `eval "$(register-python-argcomplete hil)"` runs): the
    candidates come back on file descriptor 8."""
    pytest.importorskip("argcomplete")
    for line, want in (("hil ru", "run"), ("hil run --sc", "--scenario"), ("hil decode --pro", "--profile")):
        import shlex

        out = tmp_path / "completions"
        env = dict(os.environ, _ARGCOMPLETE="1", COMP_LINE=line, COMP_POINT=str(len(line)), _ARGCOMPLETE_IFS="\n")
        # 8: the candidates, 9: argcomplete's debug output (as the shell hook opens them)
        r = subprocess.run(f"{shlex.quote(sys.executable)} -m hil 8>{shlex.quote(str(out))} 9>/dev/null", shell=True,
                           env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        assert want in out.read_text().split(), (line, out.read_text())


def _run_env(home, **env):
    """The environment of a user whose python-can configuration is only what the test gives."""
    e = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    e.update(HOME=str(home), HIL_NO_PROGRESS="1", **env)
    return e


@pytest.mark.parametrize("how", ["env", "canrc", "none", "option"])
def test_run_takes_python_cans_configuration_when_bus_is_omitted(tmp_path, how):
    """`hil run` without --bus opens what python-can's configuration names (CAN_INTERFACE /
    CAN_CHANNEL, ~/.canrc), as `hil log` and `python -m can.logger` do; with none, local. The
    summary and --json name the bus used and where it came from."""
    env = _run_env(tmp_path)
    argv = [sys.executable, "-m", "hil", "run", "--duration", "0.2", "--controller", "off", "--json", "-"]
    if how == "env":
        env.update(CAN_INTERFACE="virtual", CAN_CHANNEL="from-env")
        want, source = "virtual:from-env", "python-can configuration"
    elif how == "canrc":
        (tmp_path / ".canrc").write_text("[default]\ninterface = virtual\nchannel = from-canrc\n")
        want, source = "virtual:from-canrc", "python-can configuration"
    elif how == "none":
        want, source = "local", "default"
    else:
        env.update(CAN_INTERFACE="virtual", CAN_CHANNEL="from-env")
        argv += ["--bus", "local"]
        want, source = "local", "option"
    r = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["bus"] == {"spec": want, "from": source}
    assert f"  bus: {want} (" in r.stderr  # the summary (on stderr while --json - has standard output)


def test_run_with_a_bad_python_can_configuration_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil", "run", "--duration", "0.2"], capture_output=True, text=True,
                       env=_run_env(tmp_path, CAN_INTERFACE="nope"), cwd=tmp_path, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "hil: error: python-can's configuration: Unknown interface type \"nope\""]


def test_run_help_lists_every_shipped_profile_and_every_log_format():
    from hil.logs.logio import FORMATS

    r = hil("run", "--help")
    text = " ".join(r.stdout.split())
    shipped = sorted(p.stem for p in (ROOT / "dbc" / "profiles").glob("*.toml"))
    assert len(shipped) == 6
    profile_help = text.split("--profile PROFILE", 2)[2].split("--inject")[0]
    for name in shipped:
        assert name in profile_help, name
    log_help = text.split("--log FILE", 2)[2].split("--plot")[0]
    for fmt in [*FORMATS, ".gz", ".mf4"]:
        assert fmt in log_help, fmt


def test_readme_names_every_dependency():
    import re
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    readme = (ROOT / "README.md").read_text()
    for d in deps:
        name = re.match(r"[A-Za-z0-9_.\-]+(\[[^\]]+\])?", d).group(0)
        assert name in readme, name


def test_sweeps_doc_parquet_snippet_runs_with_what_hil_installs(tmp_path):
    """docs/sweeps.md's first read-back snippet runs in the README's venv (pyarrow, no pandas)."""
    import re

    import pyarrow as pa
    import pyarrow.parquet as pq

    doc = (ROOT / "docs" / "sweeps.md").read_text()
    code = next(b for b in re.findall(r"```python\n(.*?)```", doc, re.S) if "read_parquet" in b or "read_table" in b)
    assert "pandas" not in code and "polars" not in code
    pq.write_table(pa.table({"controller": ["yric", "off", "yric"], "max_abs_beta_deg": [1.0, 2.0, 3.0],
                             "max_ltr": [0.1, 0.5, 0.3]}), tmp_path / "small.parquet")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "'max_ltr_max': 0.3" in r.stdout and "'max_ltr_max': 0.5" in r.stdout


def test_one_vocabulary_with_the_old_spellings_hidden_but_working():
    from hil.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._subparsers._group_actions).choices
    cmp_help, plot_help = sub["compare"].format_help(), sub["sweep-plot"].format_help()
    assert "--scenario" in cmp_help and "--workers" in cmp_help and "--maneuvers" not in cmp_help and "--jobs" not in cmp_help
    assert "--plot DIR" in plot_help and "--output" not in plot_help
    new = sub["compare"].parse_args(["--scenario", "dlc", "--workers", "2"])
    old = sub["compare"].parse_args(["--maneuvers", "dlc", "--jobs", "2"])
    assert (new.scenario, new.workers) == (old.scenario, old.workers) == ("dlc", 2)
    assert sub["compare"].parse_args([]).scenario == "dlc,sine,sine-implied,fishhook"
    assert sub["sweep-plot"].parse_args(["r.parquet", "-o", "m"]).plot == sub["sweep-plot"].parse_args(["r.parquet", "--plot", "m"]).plot == "m"
    assert sub["sweep-plot"].parse_args(["r.parquet"]).plot == "sweep-maps"


def test_profile_show_e2e_lines():
    r = hil("profile", "show", "hx400")
    assert r.returncode == 0, r.stderr
    e2e = r.stdout.split("  E2E: ", 1)[1].splitlines()
    assert e2e[0] == "14 protected messages"
    group = next(ln for ln in e2e if ln.strip().startswith("HX_TORQUE_GROUP_F:"))
    assert "max_delta_counter 3" in group and "crc_byte_order forward" in group and "mod 16" in group
    r = hil("profile", "show", "odrive")
    assert "  E2E: none (no message of this profile carries a counter or CRC)" in r.stdout


def test_bench_odrive_dry_run_honours_print_every(monkeypatch, capsys):
    """ODrive's Set_Input_Torque has no cycle time in its DBC; it is sent every command period
    all the same, so --print-every paces its printed copies (the frames themselves all go).
    On the simulated clock (tests/simclock.py): the same ticks at any load."""
    import re

    from hil.cli import main
    from simclock import use_sim_clock

    use_sim_clock(monkeypatch)
    rc = main(["bench", "--profile", "odrive", "--bus", "virtual:pe-odrive", "--dry-run", "--duration", "0.3",
               "--no-log", "--no-rt", "--print-every", "0.1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    sent = re.search(r"would have sent: (.*)", out).group(1)
    torque_sent = int(re.search(r"Set_Input_Torque_N0 x(\d+)", sent).group(1))
    printed = [ln for ln in out.splitlines() if ln.startswith("would send") and " Set_Input_Torque_N0 " in ln]
    assert torque_sent >= 0.3 / 0.004  # every 4 ms command period went
    # a copy every 0.1 s of bench time (plus the stop's forced zero-torque one), not one per frame
    assert 2 <= len(printed) <= 8, (len(printed), torque_sent)


def test_a_refused_bench_start_leaves_no_log(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil", "bench", "--profile", "hx400", "--bus", "nosuchif:can0",
                        "--dry-run", "--no-rt"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 2 and r.stderr.strip().startswith("hil: error:"), r.stderr
    assert list(tmp_path.iterdir()) == []  # no bench-*.log


def test_decode_csv_times_absolute_or_relative(run_log, tmp_path):
    first = min(m.timestamp for m in __import__("hil.logs.logio", fromlist=["read_log"]).read_log(run_log))
    rows = {}
    for how in ("absolute", "relative"):
        out = tmp_path / f"{how}.csv"
        r = hil("decode", run_log, "--csv", out, "--signals", "YawRate", "--time", how)
        assert r.returncode == 0, r.stderr
        rows[how] = out.read_text().splitlines()
    assert rows["absolute"][0].startswith("time (s),") and rows["relative"][0].startswith("time from the first frame (s),")
    a = [float(x.split(",")[0]) for x in rows["absolute"][1:]]
    rel = [float(x.split(",")[0]) for x in rows["relative"][1:]]
    assert a[0] > 1e9  # a lockstep log: simulated time from its fixed epoch
    assert rel == pytest.approx([x - first for x in a], abs=2e-6) and rel[0] >= 0.0
    assert [x.split(",")[1:] for x in rows["absolute"][1:]] == [x.split(",")[1:] for x in rows["relative"][1:]]
    r = hil("decode", run_log, "--csv", tmp_path / "x.csv", "--time", "epoch")
    assert r.returncode == 2 and "invalid choice: 'epoch'" in r.stderr


def _option_help(argv: list[str], option: str) -> str:
    """The help text `hil ARGV --help` prints for `option` (an option, or a positional's metavar),
    on one line."""
    r = subprocess.run([sys.executable, "-m", "hil", *argv, "--help"], capture_output=True, text=True, cwd=ROOT,
                       timeout=300, env=dict(os.environ, COLUMNS="100"))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\noptions:", 1)[0].splitlines() if not option.startswith("-") else r.stdout.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(f"  {option}"))
    block = [lines[start]]
    for ln in lines[start + 1:]:
        if not ln.startswith(" " * 10) or not ln.strip():
            break
        block.append(ln)
    return " ".join(" ".join(block).split())


@pytest.mark.parametrize("argv, option", [
    (["run"], "--profile"), (["node", "controller"], "--profile"), (["bench"], "--profile"),
    (["bench", "commission"], "--profile"), (["bench", "commission"], "--sim-profile"), (["decode"], "--profile"),
    (["profile", "check"], "PROFILE.toml"), (["profile", "show"], "PROFILE.toml"),
    (["profile", "export-dbc"], "PROFILE.toml")])
def test_every_profile_option_lists_every_shipped_profile(argv, option):
    """Every command that takes a profile names all six shipped ones in its help (`hil bench
    --profile odrive` works; its help used to list three)."""
    shipped = sorted(p.stem for p in (ROOT / "dbc" / "profiles").glob("*.toml"))
    assert len(shipped) == 6
    text = _option_help(argv, option)
    missing = [n for n in shipped if not re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", text)]
    assert missing == [], (argv, option, text)


def test_replay_says_what_an_omitted_bus_means_and_refuses_playback_flags_without_one(run_log, tmp_path):
    """`hil replay LOG` without a bus re-runs the controller offline (its help said "omitted:
    python-can's configuration", which it never opened); -c alone plays onto python-can's
    configured interface; a playback flag without a bus is refused, not ignored."""
    text = _option_help(["replay"], "--bus SPEC")
    assert "omitted: no playback" in text and "python-can's configuration (CAN_INTERFACE" not in text
    r = hil("replay", run_log, "--rate", "5")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "hil: error: --rate is for playback onto a bus: give --bus SPEC (or -i/-c); without one the controller is "
        "re-run offline"]
    env = dict(_run_env(tmp_path), CAN_INTERFACE="virtual")
    r = subprocess.run([sys.executable, "-m", "hil", "replay", str(run_log), "-c", "rp-c", "--rate", "100"],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("replayed ") and "python-can's configured interface, channel rp-c" in r.stdout


def test_lockstep_logs_same_bytes_every_time_asc_but_its_date_line(tmp_path):
    """docs/logging.md: two runs give the same bytes in .log and .blf; two .asc logs differ in
    python-can's `date ...` header line only (the wall-clock time the file was made)."""
    logs = {}
    for k in (1, 2):
        for suffix in (".log", ".blf", ".asc"):
            out = tmp_path / f"r{k}{suffix}"
            r = hil("run", "--duration", "0.2", "--log", out)
            assert r.returncode == 0, r.stderr
            logs[k, suffix] = out.read_bytes()
    assert logs[1, ".log"] == logs[2, ".log"] and logs[1, ".blf"] == logs[2, ".blf"]
    a, b = (logs[k, ".asc"].decode().splitlines() for k in (1, 2))
    assert len(a) == len(b) > 100
    differ = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
    assert all(a[i].startswith("date ") for i in differ), [a[i] for i in differ]


@pytest.mark.parametrize("flag", ["--controller-option", "--tick", "--controller-period", "--mpc-dt", "--horizon",
                                  "--delay-compensation"])
def test_run_and_replay_describe_the_controller_flags_identically(flag):
    """One `add_controller_arguments` for both: the same help, and the same ranges (a value one
    takes the other takes; a value one refuses the other refuses in the same words)."""
    assert _option_help(["run"], flag) == _option_help(["replay"], flag)
    from hil.cli import build_parser

    sub = next(a for a in build_parser()._subparsers._group_actions).choices
    run, replay = (next(a for a in sub[c]._actions if flag in a.option_strings) for c in ("run", "replay"))
    assert (run.default, run.choices, run.metavar, run.nargs) == (replay.default, replay.choices, replay.metavar,
                                                                   replay.nargs)

    def outcome(action, text):
        try:
            return action.type(text) if action.type else text
        except Exception as exc:  # argparse's ArgumentTypeError: the refusal's words
            return f"refused: {exc}"

    samples = ["0", "0.5", "1", "2", "4", "20", "50", "1000", "-1", "nan", "inf", "x", "ltr_max=0.5"]
    assert [outcome(run, v) for v in samples] == [outcome(replay, v) for v in samples]


def test_a_log_name_of_no_known_format_fails_before_the_buses_open(tmp_path):
    """One line: the format was checked after the buses were open, and python-can added
    'LocalBus was not properly shut down' to the error."""
    r = hil("run", "--duration", "0.05", "--log", tmp_path / "x.unknownext")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"hil: error: {tmp_path / 'x.unknownext'}: unknown log format '.unknownext'; use one of "
        ".asc .blf .csv .db .log .mf4 .trc"]


def test_the_command_line_starts_without_the_controller_or_scipy_optimize():
    """Building `hil`'s parser (every command's start-up, `hil --help` alone) imports neither the
    controller (OSQP, scipy.sparse) nor scipy.optimize: half a second and 44 MiB of every command
    before they were kept out. An import check, not a timing: it holds on a busy machine."""
    code = ("import sys; from hil.cli import build_parser; build_parser(); "
            "print(' '.join(m for m in ('controller.controller', 'controller.mpc', 'osqp', 'scipy.optimize', "
            "'scipy.sparse', 'hil.bench.commission', 'hil.nodes.controller_node') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"imported at start-up: {r.stdout.strip()}"
    # and the commands still find what they need when they run
    r = hil("bench", "commission", "--help")
    assert r.returncode == 0 and "default 0.05" in r.stdout, r.stdout
