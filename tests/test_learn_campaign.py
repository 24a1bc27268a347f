"""A campaign on recorded healthy data (canmon.learn.campaign): faults injected into recordings, a
bundle's monitor over them, the campaign's table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from canmon.health import FAULTS
from canmon.hil.campaign import summarise
from canmon.learn.campaign import classes_found, fly_recorded, recorded_cases
from canmon.paths import MODELS_DIR
from canmon.sim.simulation import random_flights


def test_cases_cover_the_classes_and_the_recordings() -> None:
    cases = recorded_cases([12000, 6000, 1500], 12, None, seed=3)
    faults = [c for c in cases if c.fault is not None]
    clean = [c for c in cases if c.fault is None]
    assert [c.fault.kind for c in faults] == [FAULTS[i % 6] for i in range(12)]
    assert all(c.start + 2000 <= [12000, 6000, 1500][c.segment] for c in faults)
    assert all(6.0 <= c.fault.start_s <= 10.0 for c in faults)
    assert [(c.segment, c.start) for c in clean] == [(0, k * 12000) for k in range(1)]  # one 120 s slice fits
    assert recorded_cases([12000, 6000, 1500], 12, None, seed=3) == cases  # deterministic
    assert len([c for c in recorded_cases([36000], 0, 0.05, seed=1)]) == 2  # hours caps the fault-free slices


def test_the_shipped_bundle_on_its_own_engines_recordings_finds_the_faults() -> None:
    readings, sigmas = random_flights([40], 130.0, batch_seed=7)
    segs, sig = list(readings), list(sigmas)
    cases = recorded_cases([len(r) for r in segs], 6, None, seed=5)
    records = fly_recorded(cases, segs, sig, MODELS_DIR)
    s = summarise(records)
    assert classes_found(records) == {c.name: 1 for c in FAULTS}
    assert s["detected"] == 6 and s["isolation_accuracy"] == 1.0
    assert s["false_alarms_fault_free"] == 0 and s["fault_free_hours"] > 0
    # seconds of healthy data bound the rate only loosely: 0 false alarms, at most 3/T an hour at 95 %
    assert s["false_alarms_per_hour_upper"] == pytest.approx(-np.log(0.05) / s["fault_free_hours"])
    assert 0.5 < s["detection_rate_lower"] < 1.0
    assert not any(r["mismatch"] for r in records)
    again = fly_recorded(cases, segs, sig, MODELS_DIR)
    assert [r["detections"] for r in again] == [r["detections"] for r in records]


def test_on_another_engines_recordings_the_shipped_bundle_says_it_does_not_fit() -> None:
    readings, sigmas = random_flights([50], 125.0, batch_seed=8, engine="turbofan")
    records = fly_recorded(recorded_cases([readings.shape[1]], 0, None, seed=1), list(readings), list(sigmas),
                           MODELS_DIR)
    assert len(records) == 1 and records[0]["mismatch"]
    assert np.isfinite(records[0]["monitor_s"])


def test_canmon_campaign_on_healthy_recordings(tmp_path, capsys) -> None:
    import can

    from canmon.bus.codec import Codec
    from canmon.bus.logs import open_writer
    from canmon.channels import DT
    from canmon.cli import main

    readings, _ = random_flights([60], 130.0, batch_seed=9)
    ids, data = Codec().encode_sensor_batch(readings[0])
    ts = 5000.0 + np.repeat(np.arange(readings.shape[1]), 3) * DT
    log = tmp_path / "healthy.log"
    with open_writer(log) as w:
        w.write_messages(can.Message(timestamp=float(t), arbitration_id=int(a), data=bytes(d), is_extended_id=False)
                         for t, a, d in zip(ts, ids, data))
    summary = tmp_path / "summary.json"
    assert main(["campaign", "--healthy", str(log), "--faults", "6", "--no-write", "--workers", "1",
                 "--json", str(summary)]) == 0
    out = capsys.readouterr().out
    assert json.loads(summary.read_text())["summary"]["faults"] == 6  # --json is written with --no-write too
    assert "injected into the healthy recordings healthy.log" in out
    assert "| detection rate | 100.00 % (6/6; at least 60.7 % at 95 %)" in out
    assert "canmon campaign --healthy" in out and "--model" not in out.split("Command:")[1].split("`")[1]
