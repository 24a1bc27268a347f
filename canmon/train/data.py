"""Data preparation, a separate step from training: simulated splits and their feature tensors.

Every split comes from its own simulator seed, so no run is in two of them. The paper's setting
is one 500-per-class set split 70/30 by run (``split_by_run``); the large test set (seed
``TEST_SEED``, >= 1000 windows per class) resolves 0.5 % per class.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canmon.channels import NAMES
from canmon.features import FeatureSpec
from canmon.health import FaultClass
from canmon.redundancy.residual import STEP, ResidualModel
from canmon.sim.dataset import Dataset, flight_windows, simulate_windows, split_by_run

# Simulator seeds of the splits: every one different.
PAPER_SEED = 500  # the paper's 500 per class, split 70/30 by run
TRAIN_SEED = 1000  # production training set
VAL_SEED = 2000  # validation (early stopping)
TEST_SEED = 3000  # the large test set
LATE_SEED = 4000  # extra training faults that begin late in their windows (production_splits)
LATE_ONSETS = (0.75, 0.95)  # ... there: the monitor's windows in the second after an onset
# ... of every fault class but drift: a drift begun late has barely moved, so its late windows teach
# the net to call normal ones drift, and the monitor finds drifts as soon without them (see docs/decisions/)
LATE_CLASSES = tuple(c for c in FaultClass if c not in (FaultClass.normal, FaultClass.drift))
LEVER_SEED = 5000  # extra training windows of the lever alone (production_splits)
# ... of the classes whose lever windows the models confuse: a sensor drift or bias of the lever
# and a pilot's lever move look alike until the engine fails to follow
LEVER_CLASSES = (FaultClass.normal, FaultClass.bias, FaultClass.drift)
CALIB_SEED = 6000  # the normal class's threshold (canmon.train.calibrate), never the test set's
LEFT_OUT_SEED = 7000  # extra normal windows whose residual leaves another channel out (production_splits)
FLIGHT_SEED = 8000  # extra normal windows cut from fault-free flights as the campaign flies them (production_splits)
HARD_SEED = 9000  # ... of those, windows whose residual is off by HARD_RESIDUAL_SIGMAS (production_splits)
HARD_RESIDUAL_SIGMAS = 2.5  # the monitor's evidence needs 3 noise sigmas for a bias or drift
SPLIT_SEED = 0  # the 70/30 run split


@dataclass
class Splits:
    train: Dataset
    val: Dataset
    test: Dataset  # may be empty-sized when not wanted


def _residual_model() -> ResidualModel:
    """The shipped residual model (models/canmon-residual.npz): every split records each window's
    residual through it, as the monitor computes it."""
    return ResidualModel.load()


def paper_splits(window: int = 256, per_class: int = 500, val_per_class: int = 100) -> Splits:
    """The paper's data: ``per_class`` windows per class, 70 % of runs to train, 30 % to test;
    plus a validation set from its own seed for early stopping."""
    model = _residual_model()
    full = simulate_windows(per_class, window=window, seed=PAPER_SEED, residual_model=model)
    train, test = split_by_run(full, 0.7, seed=SPLIT_SEED)
    val = simulate_windows(val_per_class, window=window, seed=VAL_SEED, residual_model=model)
    return Splits(train, val, test)


def production_splits(window: int = 256, per_class: int = 6000, val_per_class: int = 300,
                      late_per_class: int = 0, lever_per_class: int = 0,
                      late_onsets: tuple[float, float] = LATE_ONSETS, left_out_normal: int = 0,
                      flight_normal: int = 0, flight_normal_hard: int = 0) -> Splits:
    """Our training data: simulation is cheap, so many more windows; the test split is left to
    :func:`large_test`. ``late_per_class``: as many more fault windows a class of LATE_CLASSES
    (their own seed) whose onset lies at 75-95 % of the window, as the monitor's windows hold a
    fault in its first second (``late_onsets``: another range); validation and test keep the
    dataset's 10-75 %.
    ``lever_per_class``: as many more windows a class of LEVER_CLASSES on the lever (PLA) alone,
    from their own seed. ``left_out_normal``: as many more normal windows whose residual leaves
    another channel out (``simulate_windows(leave_one_out=True)``), as the monitor's do while a
    channel is latched faulty. ``flight_normal``: as many more normal windows cut from fault-free
    flights (``flight_windows``: a lever move every 1-8 s, where a run makes at most two);
    ``flight_normal_hard``: as many more whose residual over their last 0.75 s is off by
    HARD_RESIDUAL_SIGMAS noise sigmas, the residual model's own error as large as a small bias's."""
    model = _residual_model()
    train = simulate_windows(per_class, window=window, seed=TRAIN_SEED, residual_model=model)
    if late_per_class:
        late = simulate_windows(late_per_class, window=window, seed=LATE_SEED, residual_model=model,
                                classes=LATE_CLASSES, onset_range=late_onsets)
        train = Dataset.concatenate(train, late)
    if lever_per_class:
        lever = simulate_windows(lever_per_class, window=window, seed=LEVER_SEED, residual_model=model,
                                 classes=LEVER_CLASSES, channels=(NAMES.index("PLA"),))
        train = Dataset.concatenate(train, lever)
    if left_out_normal:
        out = simulate_windows(left_out_normal, window=window, seed=LEFT_OUT_SEED, residual_model=model,
                               classes=(FaultClass.normal,), leave_one_out=True)
        train = Dataset.concatenate(train, out)
    if flight_normal:
        train = Dataset.concatenate(train, flight_windows(flight_normal, window=window, seed=FLIGHT_SEED,
                                                          residual_model=model))
    if flight_normal_hard:
        train = Dataset.concatenate(train, flight_windows(flight_normal_hard, window=window, seed=HARD_SEED,
                                                          residual_model=model,
                                                          min_residual_sigmas=HARD_RESIDUAL_SIGMAS))
    val = simulate_windows(val_per_class, window=window, seed=VAL_SEED, residual_model=model)
    return Splits(train, val, val.subset(np.arange(0)))


def large_test(window: int = 256, per_class: int = 2000) -> Dataset:
    return simulate_windows(per_class, window=window, seed=TEST_SEED, residual_model=_residual_model())


def calibration_set(window: int = 256, per_class: int = 2000) -> Dataset:
    """Windows as the test set's, from their own seed: where the normal class's threshold is chosen."""
    return simulate_windows(per_class, window=window, seed=CALIB_SEED, residual_model=_residual_model())


def features(ds: Dataset, spec: FeatureSpec, chunk: int = 2048, drop_residual: float = 0.0,
             seed: int = 0) -> np.ndarray:
    """Feature tensors (n, P, H, W) float32 of a whole dataset, in chunks (bounded temporaries).

    ``drop_residual``: the fraction of windows (drawn with ``seed``) whose residual is withheld,
    wholly for half of them, over a random first part of the window for the others, so that a model
    with the residual planes also learns to classify a window alone or with its residual's start
    missing (the monitor in the seconds after a start or a gap; ``canmon classify`` given none)."""
    lo, hi = ds.lo_hi()
    out = np.empty((len(ds), *spec.shape), np.float32)
    if spec.needs_context and ds.context is None:
        raise ValueError(f"feature spec {spec.name!r} needs the engine context: the dataset has none")
    if spec.needs_residual and ds.residual is None:
        raise ValueError(f"feature spec {spec.name!r} needs the residuals: the dataset has none "
                         f"(simulate_windows(..., residual_model=...))")
    rng = np.random.default_rng(seed)
    dropped = rng.random(len(ds)) < drop_residual
    missing = np.where(rng.random(len(ds)) < 0.5, ds.window, rng.integers(1, ds.window // STEP, len(ds)) * STEP)
    for i in range(0, len(ds), chunk):
        ctx = ds.context[i : i + chunk] if spec.needs_context and ds.context is not None else None
        res = None
        if spec.needs_residual and ds.residual is not None:
            res = ds.residual[i : i + chunk].copy()
            gone = np.arange(ds.window)[None, :] < np.where(dropped, missing, 0)[i : i + chunk, None]
            res[gone] = np.nan
        out[i : i + chunk] = spec.transform(
            ds.x[i : i + chunk], lo[i : i + chunk], hi[i : i + chunk], context=ctx, residual=res
        )
    return out
