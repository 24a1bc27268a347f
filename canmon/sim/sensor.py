"""The paper's sensor model (eq. 10): G(s) = wn^2 / (s^2 + 2 xi wn s + wn^2) * exp(-tau s).

Discretised exactly at 100 Hz: zero-order hold for the second-order part, the delay as whole
samples (tau = 0.12 s = 12 samples). Then Gaussian measurement noise, sigma drawn per run in
[0.002, 0.01] * R. Vectorised over (batch, time, channel); the filter state carries across calls,
so a stream of chunks gives exactly the same samples as one long call. scipy.signal is imported where
it is used (its import takes ~1 s; the lever's model imports this module for G's constants).
"""

from __future__ import annotations

import numpy as np

from canmon.channels import DT, RANGE

XI = 1.25
WN = 9.0  # rad/s
TAU = 0.12  # s
NOISE_FRACTION = (0.002, 0.01)


def discrete_filter(xi: float = XI, wn: float = WN, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    """ZOH-discretised numerator and denominator of the second-order part of G(s)."""
    from scipy.signal import cont2discrete

    num, den, _ = cont2discrete(([wn**2], [1.0, 2 * xi * wn, wn**2]), dt, method="zoh")
    b = np.asarray(num, float).ravel()
    return b, np.asarray(den, float)


def delay_samples(tau: float = TAU, dt: float = DT) -> int:
    return int(round(tau / dt))


def step_response(t: np.ndarray, xi: float = XI, wn: float = WN, tau: float = TAU) -> np.ndarray:
    """Analytic unit-step response of G(s) for an overdamped xi > 1 (used by the tests)."""
    s = t - tau
    r = np.sqrt(xi**2 - 1.0)
    p1, p2 = wn * (xi - r), wn * (xi + r)  # the two real poles
    y = 1.0 - (p2 * np.exp(-p1 * s) - p1 * np.exp(-p2 * s)) / (p2 - p1)
    return np.where(s >= 0, y, 0.0)


class SensorArray:
    """G(s) on every channel of a batch of runs, then noise. ``initial`` is (batch, 9) steady values."""

    def __init__(self, initial: np.ndarray, sigma: np.ndarray, rng: np.random.Generator) -> None:
        from scipy.signal import lfilter_zi

        initial = np.asarray(initial, float)
        self.b, self.a = discrete_filter()
        self.delay = delay_samples()
        self.zi = lfilter_zi(self.b, self.a)[None, :, None] * initial[:, None, :]  # (batch, order, ch)
        self.pending = np.repeat(initial[:, None, :], self.delay, axis=1)  # delay line (batch, d, ch)
        self.sigma = np.asarray(sigma, float)  # (batch, ch) physical units
        self.rng = rng

    def clean(self, x: np.ndarray) -> np.ndarray:
        """Filtered, delayed, noise-free sensor output for true values x (batch, n, ch)."""
        from scipy.signal import lfilter

        y, self.zi = lfilter(self.b, self.a, x, axis=1, zi=self.zi)
        joined = np.concatenate([self.pending, y], axis=1)
        n = x.shape[1]
        self.pending = joined[:, n:]
        return joined[:, :n]

    def measure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(clean output, noisy reading) for true values x (batch, n, ch)."""
        y = self.clean(x)
        return y, y + self.rng.standard_normal(y.shape) * self.sigma[:, None, :]


def draw_sigma(rng: np.random.Generator, batch: int) -> np.ndarray:
    """Noise sigma per run and channel, physical units: uniform in [0.002, 0.01] * R."""
    return rng.uniform(*NOISE_FRACTION, size=(batch, len(RANGE))) * RANGE
