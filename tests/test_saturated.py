"""A saturated bus (canmon.hil.saturated, 10 s): the emulator plus cangen-style random traffic at
8,000 frames/s on a python-can virtual bus, the live monitor consuming. Nothing it must read is lost,
the rest is counted, the flags are the injected fault's, and a replay of the recording agrees."""

from __future__ import annotations

from pathlib import Path

from canmon.hil import saturated


def test_monitor_keeps_up_with_a_saturated_bus(tmp_path: Path) -> None:
    res = saturated.run(10.0, fps=8000.0, log_path=tmp_path / "saturated.log")
    c = res.counters
    assert res.sent_total > 0.9 * 8000 * 10  # the generator really loaded the bus
    assert res.frames_in == res.sent_total  # every frame on the bus reached the monitor
    assert c["sensor_frames"] == res.emulator_sent == 3000  # no sensor frame lost
    assert c["crc_errors"] == c["dlc_errors"] == c["range_errors"] == c["counter_errors"] == c["duplicates"] == 0
    assert c["unknown_ids"] == res.traffic.standard > 0  # random standard frames counted as unknown
    assert c["ignored"] == res.traffic.extended > 0  # extended frames ignored, and counted
    assert [(ch, k) for ch, k, _ in res.detections] == [("T5", "open_circuit")], res.detections
    assert res.flags_correct, res.unexplained_flags
    assert res.replay_identical, res.replay_detail
