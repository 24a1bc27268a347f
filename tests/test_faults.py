"""Scheduled faults: the right channel, the right time, the specified shape and parameter ranges."""

from dataclasses import replace

import numpy as np
import pytest

from canmon.channels import BY_NAME, DT, INDEX, LO, RANGE
from canmon.health import FAULTS, FaultClass
from canmon.sim import dataset
from canmon.sim.dataset import simulate_windows
from canmon.sim.faults import (
    BIAS_OFFSET,
    BIAS_RAIL_CLEARANCE,
    DRIFT_RATE,
    OPEN_LEVEL,
    PERIODIC_AMPLITUDE,
    PERIODIC_FREQUENCY,
    SHORT_LEVEL,
    SPIKE_AMPLITUDE,
    Fault,
    clear_of_rails,
    random_fault,
)
from canmon.sim.scenario import parse_scenario
from canmon.sim.simulation import run_scenario

T = np.arange(1000) * DT


def _apply(f: Fault, sigma: float = 0.0) -> np.ndarray:
    base = np.full(T.shape, 700.0)
    return f.apply(T, base, sigma, np.random.default_rng(0)) - base


@pytest.mark.parametrize("kind", FAULTS)
def test_random_parameters_within_table(kind: FaultClass) -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        f = random_fault(kind, "T45", 1.0, rng)
        if kind is FaultClass.short_circuit:
            assert SHORT_LEVEL[0] <= f.level <= SHORT_LEVEL[1]
        elif kind is FaultClass.open_circuit:
            assert OPEN_LEVEL[0] <= f.level <= OPEN_LEVEL[1]
        elif kind is FaultClass.spike:
            assert 1 <= len(f.pulses) <= 5
            assert all(1 <= p.width <= 3 and SPIKE_AMPLITUDE[0] <= abs(p.amplitude) <= SPIKE_AMPLITUDE[1]
                       for p in f.pulses)
        elif kind is FaultClass.bias:
            assert BIAS_OFFSET[0] <= abs(f.magnitude) <= BIAS_OFFSET[1]
        elif kind is FaultClass.drift:
            assert DRIFT_RATE[0] <= abs(f.rate) <= DRIFT_RATE[1]
        else:
            assert PERIODIC_AMPLITUDE[0] <= f.magnitude <= PERIODIC_AMPLITUDE[1]
            assert PERIODIC_FREQUENCY[0] <= f.frequency_hz <= PERIODIC_FREQUENCY[1] < 50


def test_shapes() -> None:
    ch = BY_NAME["T45"]
    R = ch.range
    onset = 300
    d = _apply(Fault("T45", FaultClass.bias, 3.0, magnitude=0.1))
    assert np.all(d[:onset] == 0) and np.allclose(d[onset:], 0.1 * R)
    d = _apply(Fault("T45", FaultClass.drift, 3.0, rate=0.05))
    assert np.all(d[:onset] == 0) and np.allclose(d[onset:], 0.05 * R * (T[onset:] - 3.0))
    d = _apply(Fault("T45", FaultClass.periodic_disturbance, 3.0, magnitude=0.1, frequency_hz=10.0))
    spec = np.abs(np.fft.rfft(d[onset : onset + 500]))
    assert np.argmax(spec) == 50  # 10 Hz over 5 s
    y = Fault("T45", FaultClass.short_circuit, 3.0, level=0.01).apply(T, np.full(T.shape, 700.0), 0.0,
                                                                     np.random.default_rng(0))
    assert np.all(y[:onset] == 700) and np.allclose(y[onset:], ch.lo + 0.01 * R)
    y = Fault("T45", FaultClass.open_circuit, 3.0, level=0.02).apply(T, np.full(T.shape, 700.0), 0.0,
                                                                    np.random.default_rng(0))
    assert np.allclose(y[onset:], ch.hi - 0.02 * R)


def test_spike_pulses_and_duration() -> None:
    f = random_fault(FaultClass.spike, "P3", 2.0, np.random.default_rng(3))
    d = _apply(f)
    hit = np.flatnonzero(d)
    assert hit.min() == 200 and hit.max() < 200 + 50 + 3
    assert len(hit) <= sum(p.width for p in f.pulses)
    assert np.abs(d).max() == pytest.approx(max(abs(p.amplitude) for p in f.pulses) * BY_NAME["P3"].range)
    g = Fault("T45", FaultClass.bias, 2.0, duration_s=1.0, magnitude=0.05)
    d = _apply(g)
    assert np.all(d[200:300] != 0) and np.all(d[300:] == 0) and np.all(d[:200] == 0)


def test_fault_size_for_snr() -> None:
    f = Fault("T45", FaultClass.drift, 1.0, rate=-0.1)
    assert f.size(3.0, 0.0) == pytest.approx(0.2 * BY_NAME["T45"].range)
    s = Fault("T45", FaultClass.short_circuit, 1.0, level=0.0)
    assert s.size(2.0, 700.0) == pytest.approx(400.0)


def test_scheduled_faults_in_simulation_on_the_right_channel() -> None:
    sc = parse_scenario({
        "duration_s": 20, "seed": 4, "manoeuvre": {"kind": "hold", "start": "cruise"},
        "faults": [{"channel": "T5", "class": "open_circuit", "start_s": 5.0},
                   {"channel": "NL", "class": "bias", "start_s": 10.0, "magnitude": 0.1, "duration_s": 5.0}],
    })
    healthy = run_scenario(parse_scenario({"duration_s": 20, "seed": 4, "manoeuvre": {"kind": "hold",
                                                                                      "start": "cruise"}}))
    faulty = run_scenario(sc)
    diff = faulty.reading - healthy.reading
    changed = np.flatnonzero(np.abs(diff).max(axis=0) > 0)
    assert set(changed) == {INDEX["T5"], INDEX["NL"]}
    t5 = faulty.reading[:, INDEX["T5"]]
    assert np.all(t5[500:] > BY_NAME["T5"].hi - 0.06 * BY_NAME["T5"].range)
    assert np.all(np.abs(diff[:500, INDEX["T5"]]) == 0)
    nl = diff[:, INDEX["NL"]]
    assert np.allclose(nl[1000:1500], 0.1 * BY_NAME["NL"].range) and np.all(nl[1500:] == 0)
    assert np.all(faulty.label[500:, INDEX["T5"]] == FaultClass.open_circuit)
    assert np.all(faulty.label[:, INDEX["P3"]] == 0)
    assert faulty.reading.max(axis=0).tolist() <= [c.hi for c in BY_NAME.values()]


def test_a_bias_that_would_reach_a_rail_takes_the_other_sign() -> None:
    p3 = BY_NAME["P3"]
    near_low = np.full(T.shape, p3.lo + 0.12 * p3.range)  # P3 at idle: 12 % of R above the low rail
    down = Fault("P3", FaultClass.bias, 2.0, magnitude=-0.08)
    assert clear_of_rails(down, T, near_low).magnitude == pytest.approx(0.08)  # 4 % of R: a short's reading
    assert clear_of_rails(down.shifted(20.0), T, near_low) == down.shifted(20.0)  # not active in these readings
    up = Fault("P3", FaultClass.bias, 2.0, magnitude=0.08)
    assert clear_of_rails(up, T, near_low) == up
    mid = np.full(T.shape, p3.lo + 0.5 * p3.range)
    assert clear_of_rails(down, T, mid) == down
    # the reading rises towards the top rail only after the fault ends: the sign is kept
    rising = np.where(T < 5.0, p3.lo + 0.12 * p3.range, p3.lo + 0.95 * p3.range)
    assert clear_of_rails(replace(up, duration_s=2.0), T, rising) == replace(up, duration_s=2.0)
    assert clear_of_rails(up, T, rising) == up  # both signs reach a rail: the draw is kept
    drift = Fault("P3", FaultClass.drift, 2.0, rate=-0.2)
    assert clear_of_rails(drift, T, near_low) == drift  # a drift runs into the rail as a drift


def test_dataset_biases_stay_clear_of_the_rails(monkeypatch) -> None:
    def tails() -> np.ndarray:
        ds = simulate_windows(300, seed=31, classes=(FaultClass.bias,))
        ch = ds.channel.astype(int)
        return np.median((ds.x[:, -32:] - LO[ch, None]) / RANGE[ch, None], axis=1)

    noise = 3 * 0.01  # three sigmas of the largest noise
    tail = tails()
    assert tail.min() > BIAS_RAIL_CLEARANCE - noise and tail.max() < 1 - BIAS_RAIL_CLEARANCE + noise
    # the guard: the same draws, every sign kept, end some biases on the low rail (a short's reading)
    monkeypatch.setattr(dataset, "clear_of_rails", lambda f, t, healthy: f)
    assert tails().min() < 0.065
