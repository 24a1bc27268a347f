"""canmon.timeline: what the picture of a run is drawn from, with the real codec and the emulator's frames."""

from __future__ import annotations

import numpy as np

from canmon.bus.codec import Codec
from canmon.bus.logs import FrameBatch
from canmon.channels import INDEX
from canmon.health import Health
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario
from canmon.timeline import POINTS, Timeline, _spans, _trace


def test_readings_are_the_accepted_sensor_values_and_health_the_sensorhealth_states() -> None:
    codec = Codec()
    frames = Emulator(parse_scenario({"seed": 1}), start_time=10.0).step(200)
    bad = frames[4]  # T1's message with a bad CRC: not a reading
    frames[4] = bad.__class__(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id, is_extended_id=False,
                              data=bytes([bad.data[0] ^ 0xFF]) + bytes(bad.data[1:]))
    picture = Timeline(codec)
    picture.add_input(FrameBatch.from_messages(frames))
    t, y = picture.readings(INDEX["T45"])
    assert len(t) == 200 and np.all(np.diff(t) > 0) and np.isfinite(y).all()
    assert len(picture.readings(INDEX["T5"])[0]) == 200
    lost = [int(Health.normal)] * 9
    lost[INDEX["P3"]] = int(Health.signal_lost)
    states = [[int(Health.normal)] * 9, lost, [int(Health.bias)] * 9]
    out = [codec.encode_health(s, timestamp=11.0 + k) for k, s in enumerate(states)]
    picture.add_output([*out, *frames[:3]])  # the sensor frames among them are passed over
    ht, hs = picture.health()
    assert ht.tolist() == [11.0, 12.0, 13.0] and hs.tolist() == states


def test_a_state_holds_until_the_next_frame_says_otherwise() -> None:
    t = np.array([0.0, 0.1, 0.2, 5.0, 5.1, 5.2])  # no frame from 0.2 s to 5 s: a silence skipped
    assert _spans(t, np.array([0, 1, 1, 0, 1, 1], bool)) == [(0.1, 5.0), (5.1, 5.2)]
    assert _spans(t, np.zeros(6, bool)) == []


def test_a_long_series_is_drawn_as_its_envelope_spikes_kept_and_gaps_cut() -> None:
    t = np.arange(100_000) * 0.01
    y = np.sin(t)
    y[54_321] = 50.0  # one spike
    keep = (t < 300) | (t > 310)  # a lost signal
    tt, yy = _trace(t[keep], y[keep])
    assert len(tt) <= 2 * POINTS + 1 and np.nanmax(yy) == 50.0  # a (min, max) per bucket, and the cut
    (cut,) = np.flatnonzero(np.isnan(tt))
    assert np.isnan(yy[cut]) and 299 <= tt[cut - 1] < 300 and 310 < tt[cut + 1] < 311  # bucket starts, 0.5 s each
    short_t, short_y = _trace(t[:100], y[:100])
    assert np.array_equal(short_t, t[:100]) and np.array_equal(short_y, y[:100])
