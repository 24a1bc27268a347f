"""The lever's residual: its reading against what the gas-generator speed NL says the lever was.

The other channels follow the engine, and :mod:`canmon.redundancy.residual` predicts each of them from the
rest. The lever (PLA) leads the engine: a pilot's step reaches NL through the ECU's speed-demand
schedule, its acceleration limits and the spool's lag, over up to ~4 s, so NL at t cannot tell the
lever at t (the learned model's PLA residual, over a window's last second: p99.9 32 deg on
fault-free flights, ``tools/studies/lever_study.py``; this module's: 2.0 deg).
Run the other way, the lever's reading predicts NL: this module drives a model of the ECU's control
law (``canmon.sim.engine``'s schedule and limits, which the ECU's own monitor knows) and of the spool's
lag with the lever's reading, and compares the NL it predicts with NL's reading. A lever sensor's
bias or drift moves the predicted NL and not the engine: the residual, in lever units (1 deg of
lever = 0.5 % of NL demand), grows to the fault's size as fast as the spool answers (0.5-1.8 s;
a 6 deg bias: 18 % of it in the last second's mean 1 s after its onset, 65 % at 2 s, 88 % at 3 s).

Both readings come through the sensors' G(s) (``canmon.sim.sensor``); the rate limit does not commute
with it, so the lever's reading is first deconvolved (G's second-order part inverted, rolled off by
a critically damped low-pass of ``ROLL_OFF`` rad/s), the model's NL is filtered by G's second-order
part again and NL's reading by the same low-pass (measured in ``tools/studies/lever_study.py``: without the
deconvolution, p99.9 of the 1 s mean error 4.5 deg; with it, 2.4 deg, over whole flights).

Stateless over a history, like :meth:`ResidualModel.window_residuals`: the model starts at the
history's first samples, settled at NL's reading; over its first ``WARM`` samples an observer pulls
it to NL's reading (so a history that starts mid-transient is caught up with), and those are not
given; then it runs free, so the window's residual is the lever's alone.

    r = lever_residuals(history)   # history (g, T, 9) physical units -> (g, T) units of PLA's range

scipy.signal (the filters' design, and their runs: lfilter's C loop, which numpy cannot match without
a Python loop over time) is imported by the functions that use it: its import takes ~1 s (2 cores), which
a process that imports the monitor's modules pays only once it computes a lever residual.
"""

from __future__ import annotations

from bisect import bisect_right
from dataclasses import dataclass
from functools import cache
from typing import Protocol

import numpy as np

from canmon.channels import DT, INDEX, RANGE
from canmon.redundancy.kinds import LEVER_RESIDUAL, RESIDUAL_LEVER
from canmon.redundancy.residual import HISTORY
from canmon.redundancy.stats import median
from canmon.sim.engine import ACCEL_LIMIT, DECEL_LIMIT, IDLE_PLA, MAX_PLA, nl_demand, spool_lag_s
from canmon.sim.sensor import WN, XI, discrete_filter

__all__ = ["CONTROL_LAW", "DEMAND_SMOOTHING_S", "GAIN_DEMAND", "GAIN_SPEED", "LEVER_RESIDUAL", "PER_NL",
           "RESIDUAL_LEVER", "ROLL_OFF", "TAIL_R", "WARM", "ControlLawLever", "LeverModel", "deconvolve",
           "lever_residuals", "lever_window"]

PLA, T1, NL = INDEX["PLA"], INDEX["T1"], INDEX["NL"]
ROLL_OFF = 14.0  # rad/s: the low-pass that tames the deconvolution's noise gain
# the limit sees the demand smoothed over this (s): the deconvolution's noise, clipped by the
# limit's unequal up and down rates, would otherwise bias the model (with ROLL_OFF, 30 ms gives the
# smallest error, p99.9 2.4 deg against 4.0 unsmoothed: tools/studies/lever_study.py)
DEMAND_SMOOTHING_S = 0.03
# the first samples of a history are the model's warm-up, where an observer pulls it to NL's reading
# (started settled instead, in a history that begins mid-transient, it is off by up to 18 deg a window
# later; tools/studies/lever_study.py); then it runs free
WARM = HISTORY - 1  # the samples a window's history has before it
GAIN_SPEED, GAIN_DEMAND = 0.03, 0.03  # the observer's gains, per sample, on the speed error
# p99.9 of a window's last-second mean residual on fault-free aggressive flights, units of R
# (tools/studies/lever_study.py, 40 flights, 8,000 windows: 1.99 deg; the largest 2.50): what the model
# itself can be off by, as a residual card's tails say
TAIL_R = 0.0166
_SETTLE = 10  # samples of NL's reading averaged for the model's starting speed
_SCALAR_ROWS = 2  # histories up to this many run the recurrence on Python floats, more as arrays
_DEMAND_GAIN = 40.0 / (MAX_PLA - IDLE_PLA)  # % of NL demand per degree of lever (inside the schedule)
PER_NL = -1.0 / _DEMAND_GAIN  # deg of lever residual per % of NL reading high: -2



@cache
def _inverse(w: float) -> tuple[np.ndarray, np.ndarray]:
    """G's second-order part inverted and rolled off by a critically damped low-pass of w rad/s, (b, a)."""
    from scipy.signal import cont2discrete

    inv = np.array([1.0, 2.0 * XI * WN, WN * WN]) / (WN * WN) * w * w
    db, da, _ = cont2discrete((inv, [1.0, 2.0 * w, w * w]), DT, method="bilinear")
    return np.ravel(db), np.ravel(da)


@cache
def _filters() -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(low-pass, sensor) as (b, a): the deconvolution's roll-off alone, G's second-order part (ZOH, as
    the sensors apply it)."""
    from scipy.signal import cont2discrete

    w = ROLL_OFF
    lb, la, _ = cont2discrete(([w * w], [1.0, 2.0 * w, w * w]), DT, method="zoh")
    return (np.ravel(lb), np.ravel(la)), discrete_filter()


def deconvolve(pla: np.ndarray, roll_off: float | None = None) -> np.ndarray:
    """pla (g, T) lever readings -> the lever they imply (G's second-order part inverted, rolled off at
    ``roll_off`` rad/s, ``ROLL_OFF`` by default), started settled at the first sample. Still delayed by
    G's dead time, as every reading is."""
    return _settled(_inverse(float(ROLL_OFF if roll_off is None else roll_off)), np.asarray(pla, np.float64))


@cache
def _spool_gain() -> tuple[np.ndarray, np.ndarray]:
    """The spool's per-sample gain 1 - exp(-DT / lag) tabulated over corrected speed (0.01 % steps):
    one interpolation a sample instead of seven array operations (the loop is the model's cost)."""
    grid = np.linspace(0.0, 160.0, 16001)
    return grid, 1.0 - np.exp(-DT / spool_lag_s(grid))


def _settled(ba: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """Filter x (g, T) along time from a steady state at its first sample (DC gain 1)."""
    from scipy.signal import lfilter, lfilter_zi

    b, a = ba
    return lfilter(b, a, x, axis=1, zi=lfilter_zi(b, a)[None, :] * x[:, :1])[0]


@cache
def _spool_gain_lists() -> tuple[list[float], list[float]]:
    grid, gain = _spool_gain()
    return grid.tolist(), gain.tolist()


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """np.interp(x, xp, fp) for one x, the same operations (numpy's arr_interp)."""
    if x < xp[0]:
        return fp[0]
    j = bisect_right(xp, x) - 1  # xp[j] <= x < xp[j + 1]
    if j >= len(xp) - 1:
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


def _run_row(demand: np.ndarray, measured: np.ndarray, x: float, z1: float, z2: float, up: float,
             down: float) -> tuple[np.ndarray, float, float]:
    """lever_residuals' recurrence for one history on Python floats: the same IEEE operations in the
    same order as the array loop (so the same values), without ~8 numpy calls on 1-element arrays a
    sample, which cost several times the arithmetic (the live monitor runs one history a hop).
    -> (speed (T,), and G's state z1, z2 after it)."""
    (b, den) = _filters()[1]
    b0, b1, b2, d1, d2 = (float(v) for v in (b[0], b[1], b[2], den[1], den[2]))
    grid, gain = _spool_gain_lists()
    dem, meas = demand.tolist(), measured.tolist()
    ref = x
    out = [0.0] * len(dem)
    for i, d in enumerate(dem):
        step = min(max(d - ref, -down), up)
        ref += step
        x += (ref - x) * _interp(x, grid, gain)
        out[i] = x
        if i < WARM:
            y = b0 * x + z1
            z1 = b1 * x - d1 * y + z2
            z2 = b2 * x - d2 * y
            e = meas[i] - y
            x += GAIN_SPEED * e
            ref += GAIN_DEMAND * e
    return np.array(out), z1, z2


def lever_residuals(history: np.ndarray, missing: np.ndarray | None = None,
                    lever: np.ndarray | None = None) -> np.ndarray:
    """history (g, T, 9) physical units, aligned in time -> (g, T) lever residual in units of PLA's range.

    Residual = the lever's reading minus the lever that NL's reading implies (positive: the lever
    reads high). NaN for the first ``WARM`` samples, and everywhere in a row whose PLA, NL or T1
    history has a NaN, or when NL or T1 is ``missing`` (9,) bool (the residual needs both).

    ``lever`` (g, T), for studies: the lever's position where it is known otherwise (a simulator's,
    another estimator's), aligned with the readings (the sensor's input, delayed as they are). The
    model is then driven with it instead of the reading's deconvolution, and compared with NL's
    reading unfiltered (no roll-off to match).
    """
    from scipy.signal import lfilter, lfilter_zi

    h = np.asarray(history, np.float64)
    g, T, _ = h.shape
    out = np.full((g, T), np.nan)
    if missing is not None and (missing[NL] or missing[T1]):
        return out
    finite = np.isfinite(h[:, :, [PLA, NL, T1]]).all(axis=(1, 2))
    if lever is not None:
        lever = np.asarray(lever, np.float64)
        if lever.shape != (g, T):
            raise ValueError(f"lever_residuals: lever {lever.shape} does not match the history's {(g, T)}")
        finite &= np.isfinite(lever).all(axis=1)
    ok = np.flatnonzero(finite)
    if not len(ok) or T <= WARM:
        return out
    roll, sensor = _filters()
    pla, nl = h[ok, :, PLA], h[ok, :, NL]
    theta = np.sqrt(median(h[ok, :, T1], 1) / 288.15)[:, None]  # T1 holds still in a flight
    if lever is None:
        a = 1.0 - np.exp(-DT / DEMAND_SMOOTHING_S)
        demand = _settled((np.array([a]), np.array([1.0, a - 1.0])), nl_demand(deconvolve(pla)))
        measured = _settled(roll, nl) / theta  # NL's reading, corrected, through the same roll-off
    else:
        demand, measured = nl_demand(lever[ok]), nl / theta
    x = nl[:, :_SETTLE].mean(axis=1) / theta[:, 0]  # corrected speed, started settled ...
    ref = x.copy()
    b, den = sensor
    z1, z2 = (z * x for z in lfilter_zi(b, den))  # ... and G's state with it
    speed = np.empty_like(pla)
    up, down = ACCEL_LIMIT * DT, DECEL_LIMIT * DT
    if len(ok) <= _SCALAR_ROWS:  # the live monitor's one hop: the loop on Python floats
        for row in range(len(ok)):
            speed[row], z1[row], z2[row] = _run_row(demand[row], measured[row], float(x[row]), float(z1[row]),
                                                    float(z2[row]), up, down)
    else:
        grid, gain = _spool_gain()
        for i in range(T):  # the schedule's rate limit and the spool: engine.Engine.run's recurrence
            step = demand[:, i] - ref
            np.clip(step, -down, up, out=step)
            ref += step
            x += (ref - x) * np.interp(x, grid, gain)
            speed[:, i] = x
            if i < WARM:
                # the warm-up: an observer, pulled to NL's reading through G (a history starts anywhere
                # in a flight, mid-transient, where no guess of the speed demand is right)
                y = b[0] * x + z1
                z1 = b[1] * x - den[1] * y + z2
                z2 = b[2] * x - den[2] * y
                e = measured[:, i] - y
                x += GAIN_SPEED * e
                ref += GAIN_DEMAND * e
    r = np.full_like(speed, np.nan)
    r[:, WARM:] = lfilter(b, den, speed[:, WARM:], axis=1, zi=np.stack([z1, z2], axis=1))[0] - measured[:, WARM:]
    r /= _DEMAND_GAIN * RANGE[PLA]
    out[ok] = r
    return out


class LeverModel(Protocol):
    """What the monitor needs of a model of the lever: the lever's residual over a history (the lever's
    reading against the lever its engine's answer implies), what the model itself can be off by, and
    how NL's own error moves it (an NL fault seen through the lever's model is NL's, not the lever's)."""

    @property
    def kind(self) -> str:
        """Recorded in a CNN's card and a bundle: a CNN trained on another kind of lever residual is refused."""
        ...

    @property
    def tail_r(self) -> float:
        """p99.9 of a window's last-second mean residual on fault-free data, units of PLA's range."""
        ...

    @property
    def per_nl(self) -> float:
        """Deg of lever residual per % of NL reading high."""
        ...

    @property
    def inputs(self) -> tuple[int, ...]:
        """The channels the model reads (PLA and those it compares with)."""
        ...

    def residuals(self, history: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """history (g, T, 9) physical units -> (g, T) lever residual, units of PLA's range (NaN: unknown)."""
        ...


@dataclass(frozen=True)
class ControlLawLever:
    """canmon's simulated ECU's control law and spool written down (:func:`lever_residuals`): the shipped
    bundle's lever model, fit to canmon's own engine."""

    kind: str = LEVER_RESIDUAL
    tail_r: float = TAIL_R
    per_nl: float = PER_NL
    inputs: tuple[int, ...] = (PLA, NL, T1)

    def residuals(self, history: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        return lever_residuals(history, missing)


CONTROL_LAW = ControlLawLever()


def lever_window(history: np.ndarray, window: int, missing: np.ndarray | None = None,
                 model: LeverModel = CONTROL_LAW) -> np.ndarray:
    """(g, window) the lever's residual (``model``'s, units of R) over the last ``window`` samples, its
    model run over the last ``HISTORY - 1 + window`` samples of ``history`` (g, T, 9) (all of them if
    fewer): what a window's residual plane gets for PLA."""
    h = history[:, -min(history.shape[1], HISTORY - 1 + window) :]
    return model.residuals(h, missing)[:, -window:].astype(np.float32)
