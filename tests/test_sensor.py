"""The paper's sensor model: the discrete filter reproduces G(s) exactly at the sample instants."""

import numpy as np

from canmon.channels import DT, RANGE
from canmon.sim.sensor import SensorArray, delay_samples, discrete_filter, draw_sigma, step_response


def _unit_step(n: int) -> np.ndarray:
    s = SensorArray(np.zeros((1, 9)), np.zeros((1, 9)), np.random.default_rng(0))
    y = s.clean(np.ones((1, n, 9)))
    return y[0, :, 0]


def test_step_response_matches_analytic_zoh() -> None:
    n = 300
    y = _unit_step(n)
    t = np.arange(n) * DT
    # ZOH is exact for a step input: the samples equal the continuous response, to rounding.
    np.testing.assert_allclose(y, step_response(t), atol=1e-12)


def test_delay_overshoot_and_settling() -> None:
    y = _unit_step(400)
    d = delay_samples()
    assert d == 12
    assert np.all(y[: d + 1] == 0.0)  # nothing until the 0.12 s dead time has passed
    assert y[d + 1] > 0.0
    assert y.max() <= 1.0 + 1e-12  # xi = 1.25: overdamped, no overshoot
    assert np.all(np.diff(y) >= -1e-15)  # monotone
    settle = np.flatnonzero(np.abs(1 - y) > 0.02).max() * DT
    # dominant pole at wn (xi - sqrt(xi^2-1)) = 4.5 rad/s: 2 % settling ~ 0.12 + ln(50*18/13.5)/4.5
    expected = 0.12 + np.log(50 * 18 / 13.5) / 4.5
    assert abs(settle - expected) < 0.03


def test_discrete_filter_dc_gain_is_one() -> None:
    b, a = discrete_filter()
    assert abs(b.sum() / a.sum() - 1.0) < 1e-12


def test_chunks_equal_one_long_call_and_steady_start() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2, 500, 9)).cumsum(axis=1) + 50
    init = x[:, 0]
    a = SensorArray(init, np.zeros((2, 9)), rng).clean(x)
    s = SensorArray(init, np.zeros((2, 9)), rng)
    b = np.concatenate([s.clean(x[:, i : i + 37]) for i in range(0, 500, 37)], axis=1)
    np.testing.assert_allclose(a, b, atol=1e-10)
    const = SensorArray(init, np.zeros((2, 9)), rng).clean(np.repeat(init[:, None], 50, axis=1))
    np.testing.assert_allclose(const, np.repeat(init[:, None], 50, axis=1), atol=1e-9)


def test_noise_sigma_range_and_statistics() -> None:
    rng = np.random.default_rng(2)
    sig = draw_sigma(rng, 1000)
    frac = sig / RANGE
    assert frac.min() >= 0.002 and frac.max() <= 0.01
    s = SensorArray(np.zeros((1, 9)), np.full((1, 9), 0.5), rng)
    _, noisy = s.measure(np.zeros((1, 20000, 9)))
    assert abs(noisy.std() - 0.5) < 0.01
