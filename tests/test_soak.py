"""A short soak (canmon.hil.soak, 0.3 simulated hours at full speed): memory stays flat after warm-up,
the injected faults are confirmed with their class, the 16-bit FramesReceived rolls over correctly
and the 4-bit E2E counters never raise a counter error."""

from __future__ import annotations

from canmon.hil.soak import soak


def test_short_soak_keeps_memory_flags_and_counters() -> None:
    res = soak(0.3, sample_h=0.05)
    c = res.counters
    assert [(f.kind.name, found) for f, found, _ in res.faults] == [("open_circuit", "open_circuit"),
                                                                      ("short_circuit", "short_circuit")]
    assert c["sensor_frames"] == 0.3 * 3600 * 300 and c["frames"] == c["sensor_frames"] + c["reset_frames"]
    assert c["crc_errors"] == c["dlc_errors"] == c["range_errors"] == c["counter_errors"] == c["duplicates"] == 0
    assert c["timestamps_backwards"] == c["bad_timestamps"] == 0
    assert res.status_frames > 1000 and res.status_bad == 0  # FramesReceived = previous + frames fed, mod 2**16
    assert c["frames"] // (1 << 16) - 1 <= res.frames_rollovers <= c["frames"] // (1 << 16)
    rss = [mib for _, mib in res.rss]
    assert len(rss) >= 6 and max(rss[1:]) - rss[1] < 16.0, rss  # flat after the first sample
