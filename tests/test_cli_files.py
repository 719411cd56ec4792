"""No command writes over a file it reads, or writes two of its outputs to one file: refused in
one line (exit 2) before anything runs, the input left byte for byte as it was."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from hil.cli import main
from hil.logs.logio import read_log

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("files") / "run.log"
    assert main(["run", "--duration", "0.1", "--log", str(path)]) == 0
    return path


def _refused(capsys, argv: list[str], keep: list[Path], words: str) -> None:
    before = {p: p.read_bytes() for p in keep}
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("hil: error: ") and words in err[0], err
    for p, data in before.items():
        assert p.read_bytes() == data, f"{p} was changed"


def test_decode_refuses_to_write_its_csv_over_the_log(tmp_path, log, capsys):
    work = tmp_path / "x.log"
    shutil.copy(log, work)
    (tmp_path / "sub").mkdir()
    link = tmp_path / "link.log"
    link.symlink_to(work)
    for out in (work, tmp_path / "sub" / ".." / "x.log", link):  # the path, another spelling, a link
        _refused(capsys, ["decode", "-q", str(work), "--csv", str(out)], [work], "is the file LOG reads")
    assert len(list(read_log(work))) > 100
    # another name is fine
    assert main(["decode", "-q", str(work), "--csv", str(tmp_path / "x.csv")]) == 0
    assert (tmp_path / "x.csv").stat().st_size > 0


def test_two_outputs_onto_one_file_are_refused(tmp_path, capsys):
    out = tmp_path / "out"
    _refused(capsys, ["run", "--duration", "0.1", "--log", str(out) + ".log", "--json", str(out) + ".log"], [],
             "name the same file")
    assert not (tmp_path / "out.log").exists()  # refused before the run
    _refused(capsys, ["phase-plane", "--json", str(out), "--write-params", str(out)], [], "name the same file")
    _refused(capsys, ["compare", "--scenario", "dlc", "--cases", "1", "--json", str(out), "--markdown", str(out)], [],
             "name the same file")
    assert not out.exists()


def test_inputs_of_other_commands_are_not_overwritten(tmp_path, capsys):
    dbc = tmp_path / "y.dbc"
    shutil.copy(ROOT / "dbc" / "yric_hil.dbc", dbc)
    _refused(capsys, ["busload", "--dbc", str(dbc), "--json", str(dbc)], [dbc], "is the file --dbc reads")
    scenario = tmp_path / "s.json"
    scenario.write_text('{"kind": "dlc", "speed_kmh": 60}')
    _refused(capsys, ["run", "--scenario", str(scenario), "--json", str(scenario)], [scenario],
             "is the file --scenario reads")


def test_export_dbc_refuses_the_profiles_own_files(tmp_path, capsys):
    profiles = tmp_path / "profiles"
    shutil.copytree(ROOT / "dbc" / "profiles", profiles)
    toml = profiles / "cascadia.toml"
    own = profiles / "cascadia_cm_pm.dbc"
    assert own.is_file()
    _refused(capsys, ["profile", "export-dbc", str(toml), str(own)], [toml, own], "is the profile's DBC")
    _refused(capsys, ["profile", "export-dbc", str(toml), "-o", str(toml)], [toml, own], "is the profile:")
    assert main(["profile", "check", str(toml)]) == 0
    capsys.readouterr()
    assert main(["profile", "export-dbc", str(toml), "-o", str(tmp_path / "out.dbc")]) == 0
    assert (tmp_path / "out.dbc").stat().st_size > 0


def test_an_empty_file_name_is_refused_before_the_run(tmp_path, capsys):
    """`--log ''` ran the whole run and wrote no log, silently; an empty name for any file
    option or argument is one line now."""
    for argv, label in ((["run", "--log", ""], "--log"), (["run", "--json", " "], "--json"),
                        (["decode", ""], "LOG"), (["run", "--plot", ""], "--plot")):  # (the figure's type check says it first)
        _refused(capsys, argv, [], f"{label}: an empty file name")


def test_bench_keeps_no_log_only_when_told(capsys):
    """A bench run without a log is `--no-log` (it was `--log ''`, which now names no file and is
    refused as for every command); the two together contradict."""
    _refused(capsys, ["bench", "--profile", "hx400", "--dry-run", "--log", ""], [], "--log: an empty file name")
    _refused(capsys, ["bench", "--profile", "hx400", "--dry-run", "--no-log", "--log", "x.log"], [],
             "--log and --no-log contradict")
