"""The foundation's subcommands end to end, and every CLI error path: exit 2, one line, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest

from hil.buses.bus import open_bus
from hil.cli import main
from hil.protocol.codec import Codec
from hil.logs.logio import open_log_writer, read_log


def _one_line_error(capsys, argv, match):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2, (argv, out, err)
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("hil: error: "), err
    assert "Traceback" not in err and match in lines[0], lines[0]


def test_help_lists_foundation_commands(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("busload", "log", "decode", "monitor"):
        assert cmd in out


def test_busload_json(tmp_path, capsys):
    out = tmp_path / "load.json"
    assert main(["busload", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "total cyclic load" in text and "INV_FL_CMD" in text
    data = json.loads(out.read_text())
    assert set(data) == {"bitrate", "total_percent", "messages"}
    # 69.6 %: the default run's 60 % budget plus the frames of modelled sensors and estimated states (test_dbc)
    assert data["bitrate"] == 1_000_000 and data["total_percent"] <= 70.0
    for row in data["messages"]:
        assert set(row) == {"name", "frame_id", "length", "cycle_ms", "bits_worst", "percent"}
    assert main(["busload", "--bitrate", "500000", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["total_percent"] == pytest.approx(2 * data["total_percent"], abs=1e-3)


def _sender(chan: str, n: int, stop_after: float, buses: int = 2):
    """Sends n frames on virtual:chan once `buses` buses are open on it (this one and the command
    under test's, and a spy's), `stop_after` s later: no race with the command's start-up."""
    codec = Codec()
    bus = open_bus(f"virtual:{chan}")
    sent = []

    def run():
        from can.interfaces import virtual

        deadline = time.monotonic() + 60.0
        while len(virtual.channels.get(chan, ())) < buses and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(stop_after)
        for k in range(n):
            f = codec.encode("INV_FL_STATUS", {"InvState": "ENABLED", "TorqueLimited": 0, "TorqueAct": 10.0 + k,
                                               "MotorSpeed": 20.0, "FaultWatchdog": 0, "FaultOverSpeed": 0,
                                               "FaultOverCurrent": 0, "FaultOverTemp": 0})
            bus.send(f)
            sent.append(f)
            time.sleep(0.002)
        bus.send(can.Message(arbitration_id=0x7AB, is_extended_id=False, data=b"\xde\xad"))
        sent.append(None)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, bus, sent


def test_log_on_virtual_bus_then_decode(tmp_path, capsys):
    chan = f"log-{uuid.uuid4().hex}"
    out = tmp_path / "run.log"
    th, bus, sent = _sender(chan, 50, 0.1)
    try:
        assert main(["log", "--bus", f"virtual:{chan}", "-o", str(out), "--duration", "3"]) == 0
    finally:
        th.join(5)
        bus.shutdown()
    capsys.readouterr()
    frames = list(read_log(out))
    assert len(frames) == 51
    assert main(["decode", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    assert sum("INV_FL_STATUS" in x and "TorqueAct=" in x for x in lines) == 50
    assert "TorqueAct=59.0 Nm" in text and "InvState=ENABLED" in text
    assert any("0x7AB (not in DBC)  DE AD" in x for x in lines)
    assert "50 decoded, 0 rejected" in text and "1 not in the DBC" in text


def test_decode_shows_e2e_failures_csv_and_signal_glob(tmp_path, capsys):
    c = Codec()
    p = tmp_path / "mixed.asc"
    w = open_log_writer(p)
    t = 0.0
    for k in range(10):
        f = c.encode("VEH_IMU", {"YawRate": 0.01 * k, "Ay": 1.0, "RollRate": 0.0}, timestamp=t)
        if k == 4:  # corrupt one frame
            d = bytearray(f.data)
            d[3] ^= 0x04
            f = can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=d, timestamp=t)
        w.on_message_received(f)
        if k == 6:  # repeat one frame
            w.on_message_received(can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=f.data, timestamp=t + 0.001))
        w.on_message_received(c.encode("DRIVER_DEMAND", {"StabCtrlRequest": "ON", "FxDemand": 100.0 * k}, timestamp=t + 0.0005))
        t += 0.002
    w.stop()
    csv_out = tmp_path / "sig.csv"
    assert main(["decode", str(p), "--signals", "YawRate,FxDemand", "--csv", str(csv_out), "--print"]) == 0
    text = capsys.readouterr().out
    assert "[E2E CRC: rejected]" in text and "[E2E REPEAT: rejected]" in text
    assert "crc 1, counter repeat 1" in text
    assert "Ay=" not in text  # glob selected only two signals
    rows = csv_out.read_text().splitlines()
    assert rows[0] == "time (s),VEH_IMU.YawRate (rad/s),DRIVER_DEMAND.FxDemand (N)"
    assert len(rows) == 1 + 9 + 10  # accepted frames only
    assert rows[-1].split(",")[1:] == ["0.0900", "900.0"]
    # on a grid
    assert main(["decode", str(p), "-q", "--signals", "FxDemand", "--csv", str(csv_out), "--csv-step", "0.004"]) == 0
    grid = csv_out.read_text().splitlines()
    assert grid[0] == "time (s),DRIVER_DEMAND.FxDemand (N)" and len(grid) >= 5


def test_monitor_never_sends_and_shows_rows(capsys):
    chan = f"mon-{uuid.uuid4().hex}"
    spy = open_bus(f"virtual:{chan}")
    th, bus, sent = _sender(chan, 100, 0.1, buses=3)
    try:
        assert main(["monitor", "--bus", f"virtual:{chan}", "--once", "--duration", "3", "--filter", "STATUS"]) == 0
    finally:
        th.join(5)
    seen = []
    while (m := spy.recv(timeout=0.2)) is not None:
        seen.append(m)
    spy.shutdown()
    bus.shutdown()
    out = capsys.readouterr().out
    row = next(x for x in out.splitlines() if "INV_FL_STATUS" in x)
    assert " ok " in row and "TorqueAct=" in row and "InvState=ENABLED" in row
    assert "not in the DBC: 1 frames" in out
    assert len(seen) == len(sent)  # the spy saw only the sender's frames: the monitor sent none


@pytest.mark.parametrize(
    "argv, match",
    [
        (["decode", "/nonexistent/run.log"], "log file not found"),
        (["decode", "run.xyz"], "log file not found"),  # an unknown suffix is read by its content
        (["decode", "@LOG@", "--dbc", "/nonexistent.dbc"], "DBC file not found"),
        (["decode", "@LOG@", "--dbc", "@BADDBC@"], "cannot load DBC"),
        (["decode", "@LOG@", "--signals", "Nothing*", "--csv", "@TMP@/o.csv"], "selects no signal"),
        (["busload", "--dbc", "@BADDBC@"], "malformed"),
        (["busload", "--dbc", "@GARBAGE@"], "cannot load DBC"),
        (["busload", "--dbc", "/nonexistent.dbc"], "DBC file not found"),
        (["log", "--bus", "nosuchif:0", "-o", "@TMP@/x.log", "--duration", "0.1"], "unknown CAN interface"),
        (["log", "--bus", "socketcan:hilnosuch9", "-o", "@TMP@/x.log", "--duration", "0.1"], "cannot open socketcan"),
        (["log", "--bus", "virtual", "-o", "@TMP@/x.unknown", "--duration", "0.1"], "unknown log format"),
        (["log", "--bus", "virtual", "-o", "/nonexistent/dir/x.log", "--duration", "0.1"], "does not exist"),
        (["monitor", "--bus", "nosuchif", "--once"], "unknown CAN interface"),
        (["monitor", "--bus", "virtual", "--once", "--filter", "("], "--filter"),
        (["monitor", "--bus", "virtual", "--dbc", "@BADDBC@", "--once"], "cannot load DBC"),
    ],
)
def test_cli_error_paths(tmp_path, capsys, argv, match):
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBO_ 1 X: 8 Y\n SG_ broken here\n')
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text("this is { not a DBC\n")
    log = tmp_path / "run.log"
    log.write_text("(1.0) vcan0 101#00112233\n")
    argv = [a.replace("@BADDBC@", str(bad)).replace("@GARBAGE@", str(garbage)).replace("@LOG@", str(log)).replace("@TMP@", str(tmp_path)) for a in argv]
    _one_line_error(capsys, argv, match)


def test_error_exit_code_in_a_real_process(tmp_path):
    for argv in (["decode", str(tmp_path / "missing.log")], ["log", "--bus", "nosuchif:0", "-o", str(tmp_path / "x.log")]):
        r = subprocess.run([sys.executable, "-m", "hil", *argv], capture_output=True, text=True, timeout=300)
        assert r.returncode == 2
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def _log_cli(tmp_path, capsys, *extra, n=50, buses=2):
    """`hil log` with python -m can.logger's options on a virtual bus while 50 INV_FL_STATUS
    frames (0x1A0 range) and one 0x7AB frame are sent."""
    chan = f"logopt-{uuid.uuid4().hex}"
    th, bus, sent = _sender(chan, n, 0.1, buses=buses)
    try:
        rc = main(["log", "-i", "virtual", "-c", chan, "--duration", "3", *map(str, extra)])
    finally:
        th.join(5)
        bus.shutdown()
    return rc, capsys.readouterr()


def test_log_takes_can_loggers_options(tmp_path, capsys):
    status_id = Codec().message("INV_FL_STATUS").frame_id
    out = tmp_path / "f.log"
    rc, cap = _log_cli(tmp_path, capsys, "-f", out, "--filter", "7AB:7FF")  # -f, an ID:MASK filter
    assert rc == 0 and [m.arbitration_id for m in read_log(out)] == [0x7AB]
    assert "filters 7AB:7FF" in cap.err
    rc, cap = _log_cli(tmp_path, capsys, "-f", out, "--filter", "7AB~7FF")  # inverted: everything else
    ids = [m.arbitration_id for m in read_log(out)]
    assert rc == 0 and len(ids) == 50 and set(ids) == {status_id}
    rc, cap = _log_cli(tmp_path, capsys, "-f", out, "-a", "--filter", "7AB:7FF", f"{status_id:X}:7FF")  # -a appends
    ids = [m.arbitration_id for m in read_log(out)]
    assert rc == 0 and len(ids) == 50 + 51
    # -s: python-can's SizedRotatingLogger, a new file each time one reaches the size
    rot = tmp_path / "rot" / "r.log"
    rot.parent.mkdir()
    rc, cap = _log_cli(tmp_path, capsys, "-f", rot, "-s", "600")
    files = sorted(rot.parent.iterdir())
    assert rc == 0 and len(files) >= 3 and "rotations" in cap.err
    assert sum(len(list(read_log(f))) for f in files) == 51  # every frame in one of the files
    assert all(f.stat().st_size < 600 + 200 for f in files)
    # no file: every frame on standard output (python-can's Printer)
    rc, cap = _log_cli(tmp_path, capsys, "--filter", "7AB:7FF")
    assert rc == 0 and "7ab" in cap.out.lower() and "de ad" in cap.out.lower()


@pytest.mark.parametrize("argv, match", [
    (["--filter", "12G:7FF"], "hex numbers"),
    (["--filter", "100"], "ID:MASK or ID~MASK"),
    (["-s", "1000"], "-s/--file_size rotates a log file"),
    (["-f", "x.db", "-s", "1000"], "size rotation (-s) writes"),
    (["--passive"], "--passive: VirtualBus cannot be set passive"),
])
def test_log_option_errors_are_one_line(tmp_path, argv, match, capsys):
    rc = main(["log", "--bus", f"virtual:e-{uuid.uuid4().hex[:6]}", "--duration", "0.1",
               *[str(tmp_path / a) if a == "x.db" else a for a in argv]])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and match in err[-1] and err[-1].startswith("hil")


def test_log_help_shows_can_loggers_options():
    r = subprocess.run([sys.executable, "-m", "hil", "log", "--help"], capture_output=True, text=True, timeout=300)
    for opt in ("-f LOG_FILE, --file_name LOG_FILE", "-a, --append", "-v", "-s BYTES, --file_size BYTES", "--filter ID:MASK",
                "--active", "--passive", "-i INTERFACE", "-c CHANNEL", "-b B, --bitrate B", "--bus-kwargs", "--fd",
                "--data-bitrate", "--app-name"):
        assert opt in r.stdout, opt


def test_bus_kwargs_takes_several_values_after_one_flag_as_can_logger(tmp_path, capsys):
    """`--bus-kwargs A=1 B=2`, python -m can.logger's spelling (nargs +), and the flag repeated:
    every value reaches the bus options (an unknown second one is named in the one-line error)."""
    chan = f"bk-{uuid.uuid4().hex[:6]}"
    rc = main(["log", "-i", "virtual", "-c", chan, "--bus-kwargs", "receive_own_messages=true", "preserve_timestamps=false",
               "-f", str(tmp_path / "a.log"), "--duration", "0.1"])
    err = capsys.readouterr().err
    assert rc == 0, err
    _one_line_error(capsys, ["log", "-i", "virtual", "-c", chan, "--bus-kwargs", "receive_own_messages=true", "nosuch=1",
                             "-f", str(tmp_path / "b.log"), "--duration", "0.1"], "--bus-opt nosuch")
    _one_line_error(capsys, ["log", "-i", "virtual", "-c", chan, "--bus-kwargs", "receive_own_messages=true",
                             "--bus-opt", "nosuch=1", "-f", str(tmp_path / "b.log"), "--duration", "0.1"], "--bus-opt nosuch")
    # a positional after the list is not taken for a KEY=VALUE silently: one line saying what to do
    rc = main(["replay", "--bus", f"virtual:{chan}", "--bus-kwargs", "receive_own_messages=true", str(tmp_path / "a.log")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "end the list with --" in err[0], err


def test_log_v_sets_python_cans_logging_level_as_can_logger(tmp_path, capsys):
    import logging

    logger = logging.getLogger("can")
    before, handlers = logger.level, list(logger.handlers)
    try:
        for flag, level in (("-v", logging.INFO), ("-vv", logging.DEBUG)):
            rc = main(["log", "--bus", f"virtual:v-{uuid.uuid4().hex[:6]}", flag, "-f", str(tmp_path / "v.log"),
                       "--duration", "0.1"])
            err = capsys.readouterr().err
            assert rc == 0, err
            assert logger.level == level and logger.handlers
    finally:
        logger.setLevel(before)
        logger.handlers[:] = handlers
