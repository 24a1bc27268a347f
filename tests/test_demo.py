"""``canmon demo``: its log is in time order and ends with the flight, so its replay ends as the flight did."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from canmon.bus.codec import SENSOR_MESSAGES, Codec
from canmon.bus.logs import read_log
from canmon.cli import main

OUTPUT_IDS = (0x180, 0x181)  # SensorHealth, MonitorStatus


def test_demo_log_is_in_time_order_and_its_replay_ends_without_a_lost_signal(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["demo", "--no-table", "--out", str(out), "--speed", "40"]) == 0
    report = json.loads((out / "demo-report.json").read_text())
    assert report["all_detected_correctly"]
    frames = read_log(out / "demo.log").frames
    ts = frames.timestamp
    assert (np.diff(ts) >= 0).all()  # was 60 steps back: the monitor's frames after later sensor frames
    codec = Codec()
    sensor = np.isin(frames.arbitration_id, [codec.frame_ids[m] for m in SENSOR_MESSAGES])
    assert ts.max() == ts[sensor].max()  # nothing after the flight's last frame (the monitor's ran 0.3 s on)
    assert "signal_lost" not in report["monitor"]["health"].values()
    # the replay: the flight's end is not a lost signal, and the flags are the live run's, bit for bit
    flags, replayed = tmp_path / "flags.log", tmp_path / "replay.json"
    assert main(["replay", str(out / "demo.log"), "--output", str(flags), "--report", str(replayed)]) == 0
    r = json.loads(replayed.read_text())
    assert "signal_lost" not in r["health"].values() and r["health"] == report["monitor"]["health"]
    assert r["counters"]["timestamps_backwards"] == 0

    def own(p: Path) -> list[tuple[float, int, bytes]]:
        f = read_log(p).frames
        keep = np.isin(f.arbitration_id, OUTPUT_IDS)
        return list(zip(f.timestamp[keep].tolist(), f.arbitration_id[keep].tolist(),
                        [bytes(d[:8]) for d in f.data[keep]]))

    assert own(flags) == own(out / "demo.log") != []
