"""A value limited to its signal's DBC range is counted per signal, and shown: the run summary and
`--json`'s `saturated` (empty in the default run), and `hil bench`'s summary."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest

from hil.cli import main
from hil.profiles.schema import shipped_profiles_dir

SPEED = " SG_ Motor_Speed : 16|16@1- (1,0) [-32768|32767]"


@pytest.fixture
def narrow_speed_profile(tmp_path: Path) -> Path:
    """The Cascadia profile with its speed signal's range cut to +/-500 r/min: at 80 km/h the
    wheel turns at about 700 r/min, beyond it."""
    src = shipped_profiles_dir()
    text = (src / "cascadia_cm_pm.dbc").read_text()
    assert SPEED in text
    (tmp_path / "cascadia_cm_pm.dbc").write_text(text.replace(SPEED, " SG_ Motor_Speed : 16|16@1- (1,0) [-500|500]"))
    # without its golden vectors: their speeds (up to 3000 r/min) no longer fit the narrowed signal
    (tmp_path / "cascadia.toml").write_text((src / "cascadia.toml").read_text().split("[[vectors]]")[0])
    return tmp_path / "cascadia.toml"


def test_a_clamped_speed_is_counted_per_signal(narrow_speed_profile, tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["run", "--profile", str(narrow_speed_profile), "--duration", "0.2", "--controller", "off",
               "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    sat = json.loads(out.read_text())["saturated"]
    # the speed frame every 4 ms for 0.2 s, every one of them beyond 500 r/min: 50 per wheel
    for w in ("FL", "FR", "RL", "RR"):
        assert sat[f"M165_Motor_Position_Info_{w}.Motor_Speed"] == 50, sat
    line = next(ln for ln in text.splitlines() if ln.startswith("  saturated"))
    assert "M165_Motor_Position_Info_FL.Motor_Speed 50" in line


def test_the_default_run_saturates_nothing(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["run", "--duration", "0.5", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert json.loads(out.read_text())["saturated"] == {}
    assert "saturated" not in text


def test_bench_reports_saturated_signals(narrow_speed_profile, capsys):
    """A dry run on the generic simulated inverters (no [device] model: four of our inverter
    nodes speaking the profile): their clamped speed frames are counted in the bench summary."""
    text = narrow_speed_profile.read_text()
    assert '\nmodel = "cascadia"\n' in text
    narrow_speed_profile.write_text(text.replace('\nmodel = "cascadia"\n', "\n"))
    rc = main(["bench", "--profile", str(narrow_speed_profile), "--bus", f"virtual:sat-{uuid.uuid4().hex[:6]}",
               "--dry-run", "--controller", "off", "--duration", "0.1", "--no-log", "--max-missed", "500",
               "--max-gap", "500"])
    out = capsys.readouterr().out
    assert rc == 0, out
    line = next(ln for ln in out.splitlines() if ln.startswith("bench: saturated"))
    for w in ("FL", "FR", "RL", "RR"):
        assert f"M165_Motor_Position_Info_{w}.Motor_Speed " in line, line
