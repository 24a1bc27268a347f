"""What every command shares (canmon.cli._common and canmon.cli.main): output paths checked before a
run. Through canmon.cli.main with real log files, the real DBC and model, and python-can's virtual bus."""

from __future__ import annotations

import json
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
