"""The lever's residual (canmon.redundancy.lever): the control-law model explains fault-free lever moves, where
the learned model cannot, and a lever sensor's bias or drift shows on it at its size and sign."""

from __future__ import annotations

import numpy as np
import pytest

from canmon.channels import DT, INDEX, NAMES, RANGE
from canmon.health import FaultClass
from canmon.redundancy.lever import WARM, lever_residuals, lever_window
from canmon.redundancy.residual import HISTORY, ResidualModel
from canmon.sim.faults import Fault
from canmon.sim.simulation import random_flights

PLA, NL, T1 = INDEX["PLA"], INDEX["NL"], INDEX["T1"]
R = float(RANGE[PLA])
SEEDS = list(range(700, 712))


def _mean_1s(r: np.ndarray) -> np.ndarray:
    k = int(round(1.0 / DT))
    c = np.cumsum(r, axis=1)
    return (c[:, k:] - c[:, :-k]) / k


@pytest.fixture(scope="module")
def clean() -> tuple[np.ndarray, np.ndarray]:
    return random_flights(SEEDS, 60.0, batch_seed=41)  # aggressive lever steps and ramps


def test_fault_free_lever_moves_are_explained_where_the_learned_model_cannot(clean) -> None:
    reading, _ = clean
    r = lever_residuals(reading)
    assert np.isnan(r[:, :WARM]).all() and np.isfinite(r[:, WARM:]).all()
    ours = np.abs(_mean_1s(r[:, WARM:])) * R  # deg
    # tools/studies/lever_study.py, 60 flights: p99.9 2.4 deg; the learned model's 35 deg
    assert np.percentile(ours, 99.9) < 4.0, np.percentile(ours, [50, 99, 99.9])
    learned = ResidualModel.load().window_residuals(reading, reading.shape[1] - HISTORY + 1)
    theirs = np.abs(_mean_1s(learned[:, WARM:, PLA].astype(float))) * R
    assert np.percentile(theirs, 99.9) > 4 * np.percentile(ours, 99.9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_lever_bias_shows_at_its_size_and_sign(sign: float) -> None:
    size = 0.05  # of R: 6 deg
    faults = [Fault("PLA", FaultClass.bias, 30.0, magnitude=sign * size) for _ in SEEDS]
    reading, _ = random_flights(SEEDS, 40.0, batch_seed=41, faults=faults)
    r = lever_residuals(reading)
    before = r[:, 2500:2990].mean(axis=1)
    after = r[:, 3300:].mean(axis=1)  # from 3 s after the onset: the spool has answered
    shift = sign * (after - before) / size
    assert (shift > 0.7).all() and (shift < 1.3).all(), shift


def test_a_lever_drift_grows_on_it() -> None:
    rate = 0.02  # R per second, the slowest drift of the fault table: 2.4 deg/s
    faults = [Fault("PLA", FaultClass.drift, 30.0, rate=rate) for _ in SEEDS]
    reading, _ = random_flights(SEEDS, 36.0, batch_seed=41, faults=faults)
    r = lever_residuals(reading)
    m = _mean_1s(r[:, WARM:])
    k = int(round(1.0 / DT)) + WARM
    grew = m[:, 3500 - k] - m[:, 2900 - k]  # the 1 s means ending 5 s and -1 s from the onset
    # 5 s of drift is 0.1 R; the spool answers it ~1 s late, and a lever near the top of the
    # schedule (104 deg) drives it less
    assert (grew > 0.2 * rate * 5.0).all() and np.median(grew) > 0.5 * rate * 5.0, grew / rate


def test_nothing_is_given_without_nl_or_t1_or_with_a_gap(clean) -> None:
    reading = clean[0][:3, :600]
    for ch in (NL, T1):
        assert np.isnan(lever_residuals(reading, np.arange(len(NAMES)) == ch)).all()
    gap = reading.copy()
    gap[1, 300, NL] = np.nan
    r = lever_residuals(gap)
    assert np.isnan(r[1]).all() and np.isfinite(r[[0, 2], WARM:]).all()
    np.testing.assert_array_equal(r[[0, 2]], lever_residuals(reading[[0, 2]]))  # rows do not mix
    # a window's: the model over the window and the HISTORY - 1 samples before it, whatever came earlier
    w = lever_window(reading, 256)
    np.testing.assert_allclose(w, lever_window(reading[:, -(HISTORY - 1 + 256):], 256))
    assert w.shape == (3, 256) and w.dtype == np.float32


def test_windows_anywhere_in_a_flight_are_explained_thanks_to_the_warm_up_observer(clean, monkeypatch) -> None:
    # as the monitor runs it: each window's residual from its own 5.1 s history, which starts
    # anywhere in the flight, often mid-transient
    reading, _ = clean
    span = HISTORY - 1 + 256
    ends = np.arange(span + 300, reading.shape[1] + 1, 50)
    hist = np.stack([reading[:, e - span : e] for e in ends], axis=1).reshape(-1, span, len(NAMES))

    def worst() -> float:
        return float(np.abs(lever_window(hist, 256)[:, -100:].mean(axis=1)).max() * R)

    assert worst() < 4.0  # tools/studies/lever_study.py, 40 flights: max 2.5 deg
    import canmon.redundancy.lever

    monkeypatch.setattr(canmon.redundancy.lever, "GAIN_SPEED", 0.0)
    monkeypatch.setattr(canmon.redundancy.lever, "GAIN_DEMAND", 0.0)
    assert worst() > 6.0  # started settled, with no observer: off by the transient it started in


def test_one_history_on_python_floats_gives_the_array_loops_values(clean) -> None:
    """The live monitor's single history runs the recurrence on Python floats: the same values, bit for
    bit, as the same history run in a batch through the array loop."""
    reading, _ = clean
    T = HISTORY - 1 + 256
    hist = np.stack([reading[f, e - T : e] for f in range(0, len(reading), 3) for e in range(T, reading.shape[1], 700)])
    hist[0, 10:, T1] += 5.0  # another theta, and a T1 history that does not hold still
    batch = lever_residuals(hist)  # many rows: the array loop
    assert np.isfinite(batch[:, WARM:]).all()
    for i in range(len(hist)):
        np.testing.assert_array_equal(lever_residuals(hist[i : i + 1])[0], batch[i])
    np.testing.assert_array_equal(lever_residuals(hist[:2]), batch[:2])


def test_a_known_lever_drives_the_model_in_place_of_the_readings_deconvolution() -> None:
    """``lever=``: the simulator's own lever (delayed as the readings are) explains NL's reading in the
    transients where the reading's deconvolution leaves the model's mismatch; an offset of it shows as
    the residual at its size."""
    from canmon.sim.engine import Engine, FlightCondition, steady_state
    from canmon.sim.scenario import Manoeuvre
    from canmon.sim.sensor import SensorArray, delay_samples

    n, T = len(SEEDS), 6000
    t = np.arange(T) * DT
    pla = np.stack([Manoeuvre(kind="steps", start=40.0, hold_s=(2.0, 5.0), seed=s).pla(t) for s in SEEDS])
    true = Engine(1000.0, 0.3, pla0=pla[:, 0], batch=n, rng=np.random.default_rng(3)).run(pla)
    init = np.stack([steady_state(p, FlightCondition(1000.0, 0.3)) for p in pla[:, 0]])
    sigma = np.full((n, len(NAMES)), 0.002) * RANGE
    _, reading = SensorArray(init, sigma, np.random.default_rng(4)).measure(true)
    d = delay_samples()
    lever = np.concatenate([np.repeat(true[:, :1, PLA], d, axis=1), true[:, :-d, PLA]], axis=1)
    known = np.abs(_mean_1s(lever_residuals(reading, lever=lever)[:, WARM:]))
    read = np.abs(_mean_1s(lever_residuals(reading)[:, WARM:]))
    assert np.percentile(known, 99) < 0.5 * np.percentile(read, 99), (np.percentile(known, 99), np.percentile(read, 99))
    shifted = (lever_residuals(reading, lever=lever + 0.05 * R) - lever_residuals(reading, lever=lever))[:, WARM:]
    # the schedule's slope, 0.5 % of NL per degree; a lever at the top (100 deg) moved past its end (104) drives it less
    assert 0.04 < np.median(shifted[:, 1000:]) < 0.055
    with pytest.raises(ValueError, match="lever"):
        lever_residuals(reading, lever=lever[:, 1:])
