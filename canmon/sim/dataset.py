"""Labelled windows for training and evaluation, from the same engine, sensor and fault code the
emulator runs (numpy only: the monitor's tools can build data without torch).

Every run is an independent simulation: its own flight condition (0-6 km, Mach 0-0.6), noise
sigmas, and a PLA manoeuvre with steps and ramps placed so that many windows hold an engine
transient. A run carries at most one faulty channel; a fault window has its onset between 10 %
and 75 % of the window. Each window records its SNR: the fault size (``Fault.size``) over the
channel's noise sigma. Splits come from different seeds, so they never share a run. Given a
residual model, every window also records its residual (``canmon.redundancy.planes.window_residuals``: the
reading minus its prediction from the other eight channels, as the monitor computes it), for
models with the ``residual`` planes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import DT, HI, LO, NAMES, RANGE
from canmon.features import engine_context
from canmon.health import CLASS_NAMES, LEVEL_FAULTS, FaultClass
from canmon.redundancy.planes import channel_window_residuals, window_residuals
from canmon.redundancy.residual import HISTORY, ResidualModel
from canmon.sim.engine import IDLE_PLA, MAX_PLA, Engine, FlightCondition, steady_state
from canmon.sim.faults import clear_of_rails, random_fault
from canmon.sim.sensor import SensorArray, draw_sigma

# samples simulated before the window: it does not start in a textbook steady state, and the
# residual of its first sample has the history it needs
WARMUP = 300
assert WARMUP >= HISTORY - 1
ONSET_RANGE = (0.10, 0.75)


@dataclass
class Dataset:
    x: np.ndarray  # (n, W) float32 readings, physical units
    channel: np.ndarray  # (n,) int8 channel index
    label: np.ndarray  # (n,) int8 FaultClass
    snr: np.ndarray  # (n,) float32 fault size / noise sigma (0 for normal)
    onset: np.ndarray  # (n,) int16 onset sample in the window (-1 for normal)
    run: np.ndarray  # (n,) int32 run id (unique within a dataset)
    sigma: np.ndarray  # (n,) float32 noise sigma, physical units
    seed: int
    window: int
    context: np.ndarray | None = None  # (n, W) float32 engine context (features.engine_context)
    residual: np.ndarray | None = None  # (n, W) float32 residual, units of R (redundancy.planes.window_residuals)

    def __len__(self) -> int:
        return len(self.label)

    def save(self, path: str | Path) -> None:
        extra: dict[str, Any] = {k: v for k, v in (("context", self.context), ("residual", self.residual))
                                 if v is not None}
        np.savez_compressed(path, x=self.x, channel=self.channel, label=self.label, snr=self.snr,
                            onset=self.onset, run=self.run, sigma=self.sigma, seed=self.seed,
                            window=self.window, classes=np.array(CLASS_NAMES), channels=np.array(NAMES), **extra)

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        with np.load(path) as z:
            return cls(z["x"], z["channel"], z["label"], z["snr"], z["onset"], z["run"], z["sigma"],
                       int(z["seed"]), int(z["window"]), z["context"] if "context" in z else None,
                       z["residual"] if "residual" in z else None)

    @classmethod
    def concatenate(cls, a: Dataset, b: Dataset) -> Dataset:
        """a's windows, then b's (of the same window length; b's run ids moved past a's, so that runs
        stay apart); a's seed is kept. The residual and context are kept where both have them."""
        if a.window != b.window:
            raise ValueError(f"datasets of windows of {a.window} and {b.window} samples cannot be joined")

        def both(u: np.ndarray | None, v: np.ndarray | None) -> np.ndarray | None:
            return None if u is None or v is None else np.concatenate([u, v])

        return cls(np.concatenate([a.x, b.x]), np.concatenate([a.channel, b.channel]),
                   np.concatenate([a.label, b.label]), np.concatenate([a.snr, b.snr]),
                   np.concatenate([a.onset, b.onset]),
                   np.concatenate([a.run, b.run + (int(a.run.max()) + 1 if len(a) else 0)]),
                   np.concatenate([a.sigma, b.sigma]), a.seed, a.window, both(a.context, b.context),
                   both(a.residual, b.residual))

    def subset(self, idx: np.ndarray) -> Dataset:
        return Dataset(self.x[idx], self.channel[idx], self.label[idx], self.snr[idx], self.onset[idx],
                       self.run[idx], self.sigma[idx], self.seed, self.window,
                       None if self.context is None else self.context[idx],
                       None if self.residual is None else self.residual[idx])

    def lo_hi(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-window channel range, for range normalisation."""
        return LO[self.channel], HI[self.channel]


def simulate_runs(rng: np.random.Generator, runs: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``runs`` fault-free runs of ``n`` samples as the dataset draws them (flight condition, lever
    profile, engine, noise sigmas, sensors, in that order from ``rng``) -> true values, clean and noisy
    sensor outputs (runs, n, 9), and the noise sigmas (runs, 9)."""
    alt = rng.uniform(0.0, 6000.0, runs)
    mach = rng.uniform(0.0, 0.6, runs)
    pla = _pla_profiles(rng, runs, n)
    engine = Engine(alt, mach, pla0=pla[:, 0], batch=runs, rng=np.random.default_rng(rng.integers(2**63)))
    true = engine.run(pla)
    sigma = draw_sigma(rng, runs)
    init = np.stack([steady_state(p, fc) for p, fc in zip(pla[:, 0], engine_flights(alt, mach))])
    clean, noisy = SensorArray(init, sigma, np.random.default_rng(rng.integers(2**63))).measure(true)
    return true, clean, noisy, sigma


def _pla_profiles(rng: np.random.Generator, runs: int, n: int) -> np.ndarray:
    """Lever profiles (runs, n): a hold, then 0-2 steps or ramps, many of them inside the window."""
    t = np.arange(n)
    start = rng.uniform(IDLE_PLA, MAX_PLA, runs)
    pla = np.repeat(start[:, None], n, axis=1)
    n_moves = rng.choice([0, 1, 2], size=runs, p=[0.3, 0.45, 0.25])
    for r in range(runs):
        level = start[r]
        times = np.sort(rng.uniform(WARMUP * 0.3, n - 20, n_moves[r]))
        for t0 in times:
            target = rng.uniform(IDLE_PLA, MAX_PLA)
            dur = 1.0 if rng.random() < 0.5 else rng.uniform(50, 600)  # a step or a 0.5-6 s ramp
            ramp = np.clip((t - t0) / dur, 0.0, 1.0)
            pla[r] = np.where(t >= t0, level + (target - level) * ramp, pla[r])
            level = target
    return pla


def simulate_windows(
    n_per_class: int,
    window: int = 256,
    seed: int = 0,
    classes: tuple[FaultClass, ...] = tuple(FaultClass),
    batch: int = 2000,
    residual_model: ResidualModel | None = None,
    channels: tuple[int, ...] | None = None,
    onset_range: tuple[float, float] = ONSET_RANGE,
    leave_one_out: bool = False,
) -> Dataset:
    """``n_per_class`` windows of each class; every fault window from its own run.

    Normal windows are taken from the healthy channels of the fault runs (and from fault-free
    runs when there are not enough), so the classes are balanced and normal data spans all nine
    channels and all manoeuvres. With ``residual_model``, each window's residual is recorded too.
    ``channels``: the channel indices whose windows are taken (a fault's channel is drawn from
    them, normal windows too; default all nine). The engine and every sensor are simulated alike.
    ``onset_range``: where in the window a fault begins, as fractions of it (default ``ONSET_RANGE``,
    10-75 %: some healthy signal before, the fault long enough after).
    ``leave_one_out``: the residual of a window whose run leaves no channel out is computed with
    another channel, drawn at random, left out, as the monitor computes it while that channel is
    latched faulty (its own generator: the windows are those drawn without it).
    """
    if not 0.0 <= onset_range[0] <= onset_range[1] < 1.0:
        raise ValueError(f"onset_range {onset_range!r}: expected 0 <= start <= end < 1")
    rng = np.random.default_rng(seed)
    out_rng = np.random.default_rng([seed, 1]) if leave_one_out else None
    chs = tuple(range(len(NAMES))) if channels is None else tuple(int(c) for c in channels)
    if not chs or any(not 0 <= c < len(NAMES) for c in chs) or len(set(chs)) != len(chs):
        raise ValueError(f"channels {channels!r}: expected distinct indices 0..{len(NAMES) - 1}")
    faults = [c for c in classes if c is not FaultClass.normal]
    want_normal = n_per_class if FaultClass.normal in classes else 0
    n_fault_runs = n_per_class * len(faults)
    if channels is None:
        n_clean_runs = max(0, -(-(want_normal - n_fault_runs * 8) // 9)) if want_normal else 0
    else:  # a fault run gives one normal window where another channel is taken, a clean run len(chs)
        per_fault_run = 1 if len(chs) > 1 else 0
        n_clean_runs = max(0, -(-(want_normal - n_fault_runs * per_fault_run) // len(chs))) if want_normal else 0
    total_runs = n_fault_runs + n_clean_runs
    run_class = np.array([c for c in faults for _ in range(n_per_class)] + [FaultClass.normal] * n_clean_runs,
                         dtype=np.int8)
    rng.shuffle(run_class)
    n = WARMUP + window
    xs, chans, labels, snrs, onsets, runs, sigmas, ctxs, ress = [], [], [], [], [], [], [], [], []
    normal_budget = want_normal
    t = np.arange(window) * DT
    for b0 in range(0, total_runs, batch):
        cls_b = run_class[b0 : b0 + batch]
        nb = len(cls_b)
        _, clean, noisy, sigma = simulate_runs(rng, nb, n)
        readings = np.clip(noisy, LO, HI)  # (nb, n, 9): what the bus carries, each run's fault put in below
        faulty = np.full(nb, -1)
        fault_info: dict[int, tuple[int, float]] = {}
        for r in np.flatnonzero(cls_b != FaultClass.normal).tolist():
            c = faulty[r] = chs[int(rng.integers(len(chs)))]
            onset = int(rng.integers(int(onset_range[0] * window), int(onset_range[1] * window) + 1))
            f = clear_of_rails(random_fault(FaultClass(int(cls_b[r])), NAMES[c], onset * DT, rng),
                               t, clean[r, WARMUP:, c])
            y = np.clip(f.apply(t, noisy[r, WARMUP:, c], float(sigma[r, c]), rng), LO[c], HI[c])
            readings[r, WARMUP:, c] = y
            fault_info[r] = (onset, f.size(t[-1], float(clean[r, WARMUP + onset, c])))
        # the windows taken: (run in the batch, channel, label, SNR, onset)
        picks: list[tuple[int, int, int, float, int]] = []
        for r in range(nb):
            if faulty[r] >= 0:
                onset, size = fault_info[r]
                picks.append((r, int(faulty[r]), int(cls_b[r]), size / float(sigma[r, faulty[r]]), onset))
            healthy = [c for c in chs if c != faulty[r]]
            if normal_budget > 0 and healthy:
                k = min(normal_budget, len(healthy) if faulty[r] < 0 else 1)
                picks += [(r, int(c), 0, 0.0, -1) for c in rng.choice(healthy, size=k, replace=False)]
                normal_budget -= k
        if not picks:
            continue
        ii, cc = (np.array([p[j] for p in picks]) for j in (0, 1))
        xs.append(readings[ii, WARMUP:, cc])
        ctxs.append(engine_context(readings[ii, WARMUP:].transpose(0, 2, 1), channels=cc))  # the windows' only
        if residual_model is not None:
            ress.append(_residuals(residual_model, readings, window, faulty, cls_b, ii, cc, out_rng))
        chans.append(cc)
        labels.append([p[2] for p in picks])
        snrs.append([p[3] for p in picks])
        onsets.append([p[4] for p in picks])
        runs.append(b0 + ii)
        sigmas.append(sigma[ii, cc])
    labels_a = np.concatenate(labels).astype(np.int8)
    order = rng.permutation(len(labels_a))

    def cat(parts: list[Any], dtype: Any) -> np.ndarray:
        return np.concatenate([np.asarray(p, dtype) for p in parts])[order]

    return Dataset(
        cat(xs, np.float32), cat(chans, np.int8), labels_a[order], cat(snrs, np.float32), cat(onsets, np.int16),
        cat(runs, np.int32), cat(sigmas, np.float32), seed, window, cat(ctxs, np.float32),
        cat(ress, np.float32) if residual_model is not None else None,
    )


def _residuals(model: ResidualModel, readings: np.ndarray, window: int, faulty: np.ndarray,
               cls: np.ndarray, runs: np.ndarray, chans: np.ndarray,
               out_rng: np.random.Generator | None = None) -> np.ndarray:
    """(picks, W) residuals of the windows taken (run ``runs[i]``, channel ``chans[i]``) as the monitor
    sees them: a faulty channel's own with every channel in (its fault is not known yet), a healthy
    channel's in a run whose fault moves a level with the faulty one left out (the monitor latches it
    and leaves it out: its rail or offset would otherwise move the others' predictions, up to tens of
    sigmas for a short circuit). Only the channel taken is predicted (``channel_window_residuals``):
    the other eight would be most of the dataset's time."""
    bad = faulty[runs]
    left_out = np.where((bad >= 0) & (bad != chans) & np.isin(cls[runs], LEVEL_FAULTS), bad, -1)
    if out_rng is not None:  # another channel than the window's own
        drawn = (chans + out_rng.integers(1, len(NAMES), len(chans))) % len(NAMES)
        left_out = np.where(left_out < 0, drawn, left_out)
    out = np.empty((len(runs), window), np.float32)
    for k in np.unique(left_out).tolist():
        sel = np.flatnonzero(left_out == k)
        missing = None if k < 0 else np.arange(len(NAMES)) == k
        out[sel] = channel_window_residuals(model, readings[runs[sel]], window, chans[sel], missing)
    return out


def flight_windows(n: int, window: int = 256, seed: int = 0, residual_model: ResidualModel | None = None,
                   flight_s: float = 40.0, per_flight: int = 4, batch: int = 250,
                   min_residual_sigmas: float = 0.0) -> Dataset:
    """``n`` normal windows cut from fault-free flights as the campaign flies them
    (:func:`canmon.sim.simulation.random_flights`: a lever move every 1-8 s, one transient on another's
    heels), where :func:`simulate_windows`' runs make at most two moves. ``per_flight`` windows of
    each flight, each of a channel and an end drawn at random (the residual's history whole: at
    least ``WARMUP`` samples before the window).

    ``min_residual_sigmas`` (needs ``residual_model``): only windows whose residual over their last
    ``RESIDUAL_TAIL_S`` (the monitor's evidence: 3 hops) is off by at least this many noise sigmas,
    the residual model's own error as large as a small bias (at 2.5 sigmas: 13 % of T1's flight
    samples, 4 % of P5's and of the lever's, 1.5 % of P3's; NH's, T25's and T5's almost never:
    ``tools/studies/flight_residuals.py``)."""
    from canmon.sim.simulation import random_flights

    if min_residual_sigmas > 0 and residual_model is None:
        raise ValueError("min_residual_sigmas needs a residual_model")

    T = int(round(flight_s / DT))
    if T < WARMUP + window:
        raise ValueError(f"flight_s {flight_s}: a flight must hold {WARMUP + window} samples (WARMUP + window)")
    rng = np.random.default_rng(seed)
    xs, chans, runs, sigmas, ctxs, ress = [], [], [], [], [], []
    left, f0 = n, 0
    while left > 0:  # batches of flights until n windows (with min_residual_sigmas a flight may have none)
        nb = min(batch, -(-left // per_flight))
        reading, sigma = random_flights([int(s) for s in rng.integers(2**31, size=nb)], flight_s,
                                        int(rng.integers(2**31)))
        if min_residual_sigmas > 0:  # the ends whose evidence is that far off, from the whole flights'
            fl, ch, end = _large_residual_ends(residual_model, reading, sigma, WARMUP + window,  # type: ignore[arg-type]
                                               min_residual_sigmas, min(left, nb * per_flight), rng)
            k = len(fl)
        else:
            k = min(left, nb * per_flight)
            fl = np.repeat(np.arange(nb), per_flight)[:k]
            ch = rng.integers(len(NAMES), size=k)
            end = rng.integers(WARMUP + window, T + 1, size=k)
        f0 += nb
        if k == 0:
            continue
        hist = np.stack([reading[f, e - WARMUP - window : e] for f, e in zip(fl, end)])  # (k, WARMUP+W, 9)
        if residual_model is not None:
            res = channel_window_residuals(residual_model, hist, window, ch)
            if min_residual_sigmas > 0:  # each window's own residual decides (the lever's model starts
                # afresh on every window's history: off by up to 2 sigmas from the whole flight's)
                m = int(round(RESIDUAL_TAIL_S / DT))
                keep = np.abs(res[:, -m:].mean(axis=1)) >= min_residual_sigmas * sigma[fl, ch] / RANGE[ch]
                hist, res, fl, ch, k = hist[keep], res[keep], fl[keep], ch[keep], int(keep.sum())
            ress.append(res)
        xs.append(hist[np.arange(k), WARMUP:, ch])
        ctxs.append(engine_context(hist[:, WARMUP:].transpose(0, 2, 1), channels=ch))
        chans.append(ch)
        runs.append(f0 - nb + fl)
        sigmas.append(sigma[fl, ch])
        left -= k
    order = rng.permutation(n)

    def cat(parts: list[Any], dtype: Any) -> np.ndarray:
        return np.concatenate([np.asarray(p, dtype) for p in parts])[order]

    return Dataset(
        cat(xs, np.float32), cat(chans, np.int8), np.zeros(n, np.int8), np.zeros(n, np.float32),
        np.full(n, -1, np.int16), cat(runs, np.int32), cat(sigmas, np.float32), seed, window,
        cat(ctxs, np.float32), cat(ress, np.float32) if residual_model is not None else None,
    )


RESIDUAL_TAIL_S = 0.75  # the window's last seconds whose mean residual flight_windows(min_residual_sigmas=) reads


def flight_evidence(model: ResidualModel, reading: np.ndarray, sigma: np.ndarray,
                    first_end: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Whole flights' readings (g, T, 9) and noise sigmas (g, 9) -> window ends (e,) (exclusive, in
    samples of the flight, from ``first_end``; default the first with RESIDUAL_TAIL_S of residual)
    and |mean residual| over the RESIDUAL_TAIL_S before each (g, e, 9), in noise sigmas: every
    channel's residual of the whole flights at once (the predictions' points line up with the
    flights' ends, not each window's: close enough to choose windows by, or to count them)."""
    g, T, _ = reading.shape
    r = window_residuals(model, reading, T - HISTORY + 1) / (sigma / RANGE)[:, None, :]  # (g, T', 9)
    m = int(round(RESIDUAL_TAIL_S / DT))
    c = np.concatenate([np.zeros((g, 1, len(NAMES))), np.cumsum(np.nan_to_num(r, nan=0.0), axis=1)], axis=1)
    ends = np.arange(HISTORY - 1 + m if first_end is None else first_end, T + 1)
    at = ends - (HISTORY - 1)  # ... in samples of r
    return ends, np.abs(c[:, at] - c[:, at - m]) / m


def _large_residual_ends(model: ResidualModel, reading: np.ndarray, sigma: np.ndarray, first_end: int,
                         sigmas: float, k: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Up to ``k`` (flight, channel, end) drawn among those whose residual's mean over the last
    RESIDUAL_TAIL_S before ``end`` is ``sigmas`` noise sigmas off (:func:`flight_evidence`)."""
    ends, mean = flight_evidence(model, reading, sigma, first_end)
    f, e, ch = np.nonzero(mean >= sigmas)
    pick = rng.choice(len(f), size=min(k, len(f)), replace=False)
    return f[pick], ch[pick], ends[e[pick]]


def engine_flights(alt: np.ndarray, mach: np.ndarray) -> list[FlightCondition]:
    return [FlightCondition(float(a), float(m)) for a, m in zip(alt, mach)]


def split_by_run(ds: Dataset, fraction: float, seed: int = 0) -> tuple[Dataset, Dataset]:
    """The paper's 70/30 split, by run so that no run is on both sides."""
    runs = np.unique(ds.run)
    rng = np.random.default_rng(seed)
    first = set(rng.choice(runs, size=int(round(fraction * len(runs))), replace=False).tolist())
    mask = np.array([r in first for r in ds.run])
    return ds.subset(np.flatnonzero(mask)), ds.subset(np.flatnonzero(~mask))
