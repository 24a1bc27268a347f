"""A fleet of logs: ``canmon emulate --log``'s scenario sidecar, and ``canmon replay LOG... --jobs/--cluster``
through canmon.cli.main on real logs the emulator writes, with the real DBC and model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canmon.cli import main
from canmon.sim.groundtruth import GroundTruth, KnownFault, load_sidecar, sidecar_path

SCENARIO = Path(__file__).parent / "scenarios" / "bias_T45.toml"  # a T45 bias from 12 s


def test_emulate_log_writes_its_scenario_and_faults_beside_it(tmp_path: Path) -> None:
    log = tmp_path / "flight.log"
    assert main(["emulate", "--fast", "--duration", "15", "--scenario", str(SCENARIO), "--log", str(log), "-q"]) == 0
    assert sidecar_path(log) == tmp_path / "flight.log.scenario.json"
    doc = json.loads(sidecar_path(log).read_text())
    assert doc["scenario"] == "cruise with a T45 bias" and doc["seed"] == 7 and doc["start_time"] == 0.0
    assert [(f["channel"], f["class"], f["onset_time"]) for f in doc["faults"]] == [("T45", "bias", 12.0)]
    truth = load_sidecar(log)
    assert truth is not None and truth.faults == (KnownFault("T45", "bias", 12.0, None),)

    fault_free = tmp_path / "quiet.log"
    assert main(["emulate", "--fast", "--duration", "1", "--seed", "3", "--log", str(fault_free), "-q"]) == 0
    quiet = load_sidecar(fault_free)
    assert quiet is not None and quiet.faults == () and quiet.seed == 3


def test_a_log_without_sidecar_has_no_known_scenario_and_a_broken_one_is_an_error_naming_it(tmp_path: Path) -> None:
    log = tmp_path / "recorded.log"
    assert load_sidecar(log) is None
    sidecar_path(log).write_text("{not json")
    from canmon.errors import CanmonError

    with pytest.raises(CanmonError, match=r"scenario sidecar '.*recorded\.log\.scenario\.json' is not readable"):
        load_sidecar(log)


def test_false_alarms_are_flags_on_healthy_channels_or_before_the_channels_first_fault() -> None:
    truth = GroundTruth("s", "turboshaft", 1, 100.0, (KnownFault("T45", "bias", 112.0, None),
                                                      KnownFault("T45", "drift", 130.0, None)))
    detections = [{"time": 111.9, "channel": "T45", "class": "bias"},  # before the onset: false
                  {"time": 112.5, "channel": "T45", "class": "bias"},  # the fault's
                  {"time": 140.0, "channel": "P3", "class": "spike"}]  # a channel without fault: false
    assert [d["time"] for d in truth.false_alarms(detections)] == [111.9, 140.0]
