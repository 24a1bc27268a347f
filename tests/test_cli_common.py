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
