"""Labelled windows cut from a user's healthy recordings, the six faults injected (numpy only).

``canmon learn`` adapts the CNN to an engine it was not trained on from that engine's healthy
recordings alone. The normal windows are the recordings as they are; each fault window is a recorded
window with one of the six faults put onto one channel, drawn as :func:`canmon.sim.dataset.simulate_windows`
draws its faults: the fault table's ranges (:func:`canmon.sim.faults.random_fault`), an onset between
10 % and 75 % of the window, a bias kept clear of the rails (:func:`canmon.sim.faults.clear_of_rails`,
the recorded reading standing for the clean signal), the fault applied to the recorded reading with
the channel's noise sigma (a short or open circuit's fresh noise) and clipped to the channel's range
as the bus would. Each window's residual is computed by the caller's residual model on the history
as the monitor would see it, the fault in it: a fault moves its own channel's residual.

A window's run id is its segment's index, so that a split by run keeps every window of one recording
segment on one side (windows of one segment overlap and share its flight).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from canmon.channels import DT, HI, LO, NAMES
from canmon.features import engine_context
from canmon.health import FaultClass
from canmon.redundancy.residual import HISTORY
from canmon.sim.dataset import ONSET_RANGE, Dataset
from canmon.sim.faults import clear_of_rails, random_fault

__all__ = ["RECORDED_SEED", "WINDOWS_PER_CLASS", "ChannelResidualFn", "ResidualFn", "recorded_windows"]

# history (g, HISTORY - 1 + W, 9) physical units -> (g, W, 9) residuals in units of R
ResidualFn = Callable[[np.ndarray], np.ndarray]
# history (g, HISTORY - 1 + W, 9), channel (g,) int -> (g, W): one channel's column of a ResidualFn's
ChannelResidualFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
RECORDED_SEED = -1  # Dataset.seed of recorded windows: no simulator seed made them
# canmon learn's training windows a class (2 h of recordings hold them many times over, overlapping);
# fewer cost accuracy on a second engine, more gained none (tools/studies/finetune_study.py)
WINDOWS_PER_CLASS = 4000
BATCH = 256  # windows whose histories are held at once (HISTORY - 1 + 512 samples x 9 channels: 14 MB)


def recorded_windows(
    segments: Sequence[np.ndarray],
    sigmas: Sequence[np.ndarray],
    n_per_class: int,
    window: int,
    rng: np.random.Generator,
    residual_fn: ResidualFn | None,
    channels: Sequence[int] | None = None,
    onset_range: tuple[float, float] = ONSET_RANGE,
    *,
    channel_residual_fn: ChannelResidualFn | None = None,
    classes: Sequence[FaultClass] = tuple(FaultClass),
) -> Dataset:
    """``n_per_class`` windows of each of ``classes`` (default the seven), cut from healthy recordings.

    ``segments``: (n_i, 9) float64 physical readings, each a stretch without gaps; a channel the
    recording lacks is a column of NaN. ``sigmas``: per segment the (9,) noise sigma of each channel,
    physical units (NaN or anything for an absent channel). ``channels``: the channel indices whose
    windows are drawn (default: every channel some segment has); a window is drawn from a segment
    that has its channel. A window needs ``HISTORY - 1`` samples before it for its residual, so a
    segment shorter than ``HISTORY - 1 + window`` gives none; (segment, channel) pairs are drawn in
    proportion to the windows they hold, the window's place uniformly.

    ``residual_fn(history)``: (g, HISTORY - 1 + window, 9) -> (g, window, 9), the residuals as the
    monitor computes them (``canmon.redundancy.planes.window_residuals(model, h, window, missing)``);
    it is called on the histories with the fault in them, and the window's own channel's column is
    kept (``Dataset.residual``). The histories of one call share their absent (NaN) channels, so the
    function may take ``missing`` from its input (``~np.isfinite(h[0, 0])``).
    ``channel_residual_fn(history, channel)``: if given, used instead, (g, W) of one channel per
    history (``canmon.redundancy.planes.channel_window_residuals``): the same column, without the
    other eight channels' predictions (about 7x less time, most of this function's); ``residual_fn``
    may then be None.

    Returns a :class:`~canmon.sim.dataset.Dataset` in random order: ``run`` the segment's index,
    ``snr`` the fault's size over the channel's sigma (0 for normal), ``onset`` the fault's first
    sample in the window (-1 for normal), ``seed`` :data:`RECORDED_SEED`.
    """
    if n_per_class < 0:
        raise ValueError(f"n_per_class {n_per_class}: expected >= 0")
    if not 0.0 <= onset_range[0] <= onset_range[1] < 1.0:
        raise ValueError(f"onset_range {onset_range!r}: expected 0 <= start <= end < 1")
    if residual_fn is None and channel_residual_fn is None:
        raise ValueError("recorded_windows needs residual_fn or channel_residual_fn: the windows' residuals")
    segs, sigs, present = _checked(segments, sigmas)
    chs = _channels(channels, present)
    span = HISTORY - 1 + window  # samples of a window's history, the window its last
    pairs = [(i, c) for i, s in enumerate(segs) for c in chs if present[i, c] and len(s) >= span]
    if not pairs:
        raise ValueError(f"no segment holds a window of channels {', '.join(NAMES[c] for c in chs)}: a window "
                         f"needs {span} samples (HISTORY - 1 + {window}); the longest segment has "
                         f"{max((len(s) for s in segs), default=0)}")
    for i, c in pairs:
        if not (np.isfinite(sigs[i][c]) and sigs[i][c] > 0):
            raise ValueError(f"segment {i}: channel {NAMES[c]} has noise sigma {sigs[i][c]!r}: expected > 0")

    # the windows' places and classes, then their faults, in one order from rng
    weight = np.array([len(segs[i]) - span + 1 for i, _ in pairs], float)
    labels = np.repeat(np.array([int(c) for c in classes], np.int64), n_per_class)
    pick = rng.choice(len(pairs), size=len(labels), p=weight / weight.sum())
    seg = np.array([pairs[k][0] for k in pick], np.intp)
    chan = np.array([pairs[k][1] for k in pick], np.intp)
    start = np.array([int(rng.integers(len(segs[i]) - span + 1)) for i in seg], np.intp)
    lo_on, hi_on = int(onset_range[0] * window), int(onset_range[1] * window)
    onset = np.where(labels > 0, rng.integers(lo_on, hi_on + 1, size=len(labels)), -1)

    n = len(labels)
    x = np.empty((n, window), np.float32)
    res = np.empty((n, window), np.float32)
    ctx = np.empty((n, window), np.float32)
    snr = np.zeros(n, np.float32)
    t = np.arange(window) * DT
    # batches of windows that share their absent channels (one residual_fn call each)
    groups: dict[bytes, list[int]] = {}
    for k in range(n):
        groups.setdefault(present[seg[k]].tobytes(), []).append(k)
    for rows in groups.values():
        for b in range(0, len(rows), BATCH):
            idx = np.array(rows[b : b + BATCH], np.intp)
            hist = np.stack([segs[seg[k]][start[k] : start[k] + span] for k in idx])  # (g, span, 9) copies
            for j, k in enumerate(idx.tolist()):
                if labels[k]:
                    snr[k] = _inject(hist[j, -window:], int(chan[k]), FaultClass(int(labels[k])), int(onset[k]),
                                     float(sigs[seg[k]][chan[k]]), t, rng)
            rows_ = np.arange(len(idx))
            if channel_residual_fn is not None:
                r = np.asarray(channel_residual_fn(hist, chan[idx]))
                if r.shape != (len(idx), window):
                    raise ValueError(f"channel_residual_fn returned shape {r.shape}: expected ({len(idx)}, {window})")
                res[idx] = r
            else:
                assert residual_fn is not None
                r = np.asarray(residual_fn(hist))
                if r.shape != (len(idx), window, len(NAMES)):
                    raise ValueError(f"residual_fn returned shape {r.shape}: expected "
                                     f"({len(idx)}, {window}, {len(NAMES)})")
                res[idx] = r[rows_, :, chan[idx]]
            x[idx] = hist[rows_, -window:, chan[idx]]
            ctx[idx] = engine_context(hist[:, -window:].transpose(0, 2, 1), channels=chan[idx])

    order = rng.permutation(n)
    return Dataset(x[order], chan[order].astype(np.int8), labels[order].astype(np.int8), snr[order],
                   onset[order].astype(np.int16), seg[order].astype(np.int32),
                   np.array([sigs[i][c] for i, c in zip(seg, chan)], np.float32)[order], RECORDED_SEED, window,
                   ctx[order], res[order])


def _inject(win: np.ndarray, c: int, kind: FaultClass, onset: int, sigma: float, t: np.ndarray,
            rng: np.random.Generator) -> float:
    """Put a random fault of ``kind`` on channel ``c`` of ``win`` (W, 9), in place, from sample ``onset``
    -> its SNR (size at the window's end over ``sigma``), as ``simulate_windows`` measures it."""
    recorded = win[:, c].copy()
    f = clear_of_rails(random_fault(kind, NAMES[c], onset * DT, rng), t, recorded)
    win[:, c] = np.clip(f.apply(t, recorded, sigma, rng), LO[c], HI[c])
    return f.size(float(t[-1]), float(recorded[onset])) / sigma


def _checked(segments: Sequence[np.ndarray], sigmas: Sequence[np.ndarray]) -> tuple[
        list[np.ndarray], list[np.ndarray], np.ndarray]:
    """-> segments as float64 (n_i, 9), sigmas as (9,), and (segments, 9) bool: the channels each has."""
    if len(segments) != len(sigmas):
        raise ValueError(f"{len(segments)} segments but {len(sigmas)} sigma rows: one (9,) row per segment")
    segs, sigs = [], []
    present = np.zeros((len(segments), len(NAMES)), bool)
    for i, (s, sg) in enumerate(zip(segments, sigmas)):
        a = np.asarray(s, np.float64)
        if a.ndim != 2 or a.shape[1] != len(NAMES):
            raise ValueError(f"segment {i}: shape {a.shape}, expected (samples, {len(NAMES)})")
        g = np.asarray(sg, np.float64)
        if g.shape != (len(NAMES),):
            raise ValueError(f"segment {i}: sigma shape {g.shape}, expected ({len(NAMES)},)")
        finite = np.isfinite(a)
        present[i] = finite.all(axis=0)
        partial = finite.any(axis=0) & ~present[i]
        if len(a) and partial.any():
            c = int(np.flatnonzero(partial)[0])
            raise ValueError(f"segment {i}: channel {NAMES[c]} is NaN in {int((~finite[:, c]).sum())} of {len(a)} "
                             "samples: a channel is either recorded throughout a segment or a column of NaN "
                             "(cut the segment at the gap)")
        if not len(a):
            present[i] = False
        segs.append(a)
        sigs.append(g)
    return segs, sigs, present


def _channels(channels: Sequence[int] | None, present: np.ndarray) -> tuple[int, ...]:
    if channels is None:
        chs = tuple(int(c) for c in np.flatnonzero(present.any(axis=0)))
        if not chs:
            raise ValueError("no segment has any channel recorded (every column is NaN)")
        return chs
    chs = tuple(int(c) for c in channels)
    if not chs or any(not 0 <= c < len(NAMES) for c in chs) or len(set(chs)) != len(chs):
        raise ValueError(f"channels {channels!r}: expected distinct indices 0..{len(NAMES) - 1}")
    return chs
