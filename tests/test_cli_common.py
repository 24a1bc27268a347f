"""What every command shares (canmon.cli._common and canmon.cli.main): output paths checked before a
run, a closed stdout. Through canmon.cli.main (or ``python -m canmon``) with real log files, the real
DBC and model, and python-can's virtual bus."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from canmon.bus.logs import open_writer
from canmon.cli import main
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario

SCENARIO = {"seed": 8, "manoeuvre": {"kind": "steps"}}


@pytest.fixture
def flight(tmp_path: Path) -> Path:
    path = tmp_path / "flight.log"
    with open_writer(path) as w:
        w.write_messages(Emulator(parse_scenario(SCENARIO), start_time=100.0).step(300))
    return path


# --- output paths: their folders are made before the run, not found missing after it -------------------


def test_replay_makes_the_folders_of_its_report_and_output(tmp_path: Path, flight: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    report, output = tmp_path / "new" / "dir" / "r.json", tmp_path / "other" / "flags.log"
    assert main(["replay", str(flight), "--report", str(report), "--output", str(output)]) == 0
    assert json.loads(report.read_text())["input"]["frames"] == 900
    assert " 180#" in output.read_text()
    assert f"wrote {report}" in capsys.readouterr().out


def test_monitor_makes_the_folders_of_its_report_and_log(tmp_path: Path, channel_name: str) -> None:
    report, log = tmp_path / "new" / "dir" / "r.json", tmp_path / "logs" / "m.log"
    argv = ["monitor", "-c", channel_name, "--duration", "0.3", "--no-table", "--report", str(report), "--log",
            str(log)]
    assert main(argv) == 0
    assert "counters" in json.loads(report.read_text()) and log.exists()


def test_a_report_path_that_is_a_folder_fails_before_the_run(tmp_path: Path, flight: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    output = tmp_path / "flags.log"
    assert main(["replay", str(flight), "--report", str(tmp_path), "--output", str(output)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"canmon replay: error: --report '{tmp_path}' is a folder; give a file name"
    assert not output.exists()  # nothing was run


def test_emulate_makes_the_folder_of_its_log(tmp_path: Path, channel_name: str,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # a fresh folder: no out/
    assert main(["emulate", "-c", channel_name, "--fast", "--duration", "0.5", "-q", "--log", "out/flight.log"]) == 0
    assert len((tmp_path / "out" / "flight.log").read_text().splitlines()) == 150


def test_figure_writes_into_the_current_folder_by_default_and_says_where(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "docs" / "figures").mkdir(parents=True)  # as in the repository: its figure must stay untouched
    assert main(["figure"]) == 0
    assert (tmp_path / "conditions.png").read_bytes().startswith(b"\x89PNG")
    assert not (tmp_path / "docs" / "figures" / "conditions.png").exists()
    assert capsys.readouterr().out.strip() == f"wrote {tmp_path.resolve() / 'conditions.png'}"


# --- a closed stdout (`canmon replay x.log | head -1`) -----------------------------------------------------


def _with_stdout_closed(argv: list[str]) -> tuple[int, str]:
    """Run ``python -m canmon ARGV`` with its stdout's reader gone before it writes a byte."""
    proc = subprocess.Popen([sys.executable, "-m", "canmon", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read()
    return proc.wait(timeout=120), err


def test_replay_into_a_closed_pipe_ends_quietly_with_its_files_written(tmp_path: Path, flight: Path) -> None:
    report, output = tmp_path / "r.json", tmp_path / "flags.log"
    rc, err = _with_stdout_closed(["replay", str(flight), "--report", str(report), "--output", str(output)])
    assert (rc, err) == (141, "")
    assert json.loads(report.read_text())["input"]["frames"] == 900 and " 180#" in output.read_text()



def test_monitor_into_a_closed_pipe_stops_quietly_with_its_report_written(tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    rc, err = _with_stdout_closed(["monitor", "-c", "closed-stdout", "--no-table", "--duration", "30", "--report",
                                   str(report)])
    assert rc == 141 and "Traceback" not in err, err
    assert json.loads(report.read_text())["live"]["wall_s"] < 20  # it stopped at the first line it could not print


# --- counts and durations out of range: argparse's own error, naming the flag --------------------------

OUT_OF_RANGE = [
    (["replay", "x.log"], "--confirm", "0", "must be an integer >= 1"),
    (["replay", "x.log"], "--confirm", "-3", "must be an integer >= 1"),
    (["replay", "x.log"], "--hop", "0", "must be a finite number > 0"),
    (["replay", "x.log"], "--hop", "nan", "must be a finite number > 0"),
    (["monitor"], "--hop", "-0.25", "must be a finite number > 0"),
    (["monitor"], "--duration", "0", "must be a finite number > 0"),
    (["emulate"], "--duration", "-1", "must be a finite number > 0"),
    (["emulate"], "--seed", "-1", "must be an integer >= 0"),
    (["demo"], "--speed", "inf", "must be a finite number > 0"),
    (["campaign"], "--faults", "-3", "must be an integer >= 0"),
    (["campaign"], "--hours", "-1", "must be a finite number >= 0"),
    (["campaign"], "--workers", "0", "must be an integer >= 1"),
    (["campaign"], "--batch", "0", "must be an integer >= 1"),
    (["campaign"], "--confirm", "two", "must be an integer >= 1"),
    (["hil", "s.toml"], "--load-fps", "-5", "must be a finite number >= 0"),
    (["hil", "s.toml"], "--ready-timeout", "0", "must be a finite number > 0"),
    (["dataset", "o.npz"], "--per-class", "0", "must be an integer >= 1"),
    (["dataset", "o.npz"], "--window", "-256", "must be an integer >= 1"),
    (["train"], "--epochs", "0", "must be an integer >= 1"),
    (["evaluate"], "--test-per-class", "0", "must be an integer >= 1"),
    (["learn", "a.log", "--out", "b"], "--workers", "0", "must be an integer >= 1"),
    (["learn", "a.log", "--out", "b"], "--false-alarms-per-hour", "0", "must be a finite number > 0"),
    (["learn", "a.log", "--out", "b"], "--min-hours", "-0.5", "must be a finite number >= 0"),
    (["learn", "a.log", "--out", "b"], "--validation-faults", "0", "must be an integer >= 1"),
]


@pytest.mark.parametrize(("argv", "flag", "value", "rule"), OUT_OF_RANGE,
                         ids=[f"{a[0]} {f} {v}" for a, f, v, _ in OUT_OF_RANGE])
def test_a_count_or_duration_out_of_range_is_a_usage_error_naming_the_flag(
        argv: list[str], flag: str, value: str, rule: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, flag, value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"canmon {argv[0]}: error: argument {flag}: {rule}, got {value!r}", err


@pytest.mark.parametrize(("argv", "expected"), [
    (["campaign", "--faults", "0", "--hours", "0", "--seed", "0"], {"faults": 0, "hours": 0.0, "seed": 0}),
    (["replay", "x.log", "--confirm", "1", "--hop", "0.05"], {"confirm": 1, "hop": 0.05}),
])
def test_the_edges_of_the_ranges_are_taken(argv: list[str], expected: dict[str, object]) -> None:
    from canmon.cli import build_parser

    args = vars(build_parser().parse_args(argv))
    assert {k: args[k] for k in expected} == expected
