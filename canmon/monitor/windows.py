"""Windows and histories cut from the intake's streams: a channel's latest window before a hop, and
the nine channels' histories aligned by sample index (the three sensor messages are sent together every
10 ms), each from one unbroken segment (a silence longer than the timeout starts a new one)."""

from __future__ import annotations

import numpy as np

from canmon.monitor.config import N_CH
from canmon.monitor.intake import Intake, Stream


def unbroken(st: Stream, before: np.ndarray, n: int) -> np.ndarray:
    """Per hop: are the ``n`` samples before index ``before`` there, all from one unbroken segment?"""
    ok = before >= n
    if len(st.segment) >= n:
        i = np.clip(before, n, len(st.segment))
        ok &= st.segment[i - 1] == st.segment[i - n]
    return ok


def unbroken_length(st: Stream, before: np.ndarray) -> np.ndarray:
    """Per hop: how many samples before index ``before`` there are in one unbroken segment."""
    if not len(st.segment):
        return np.zeros(len(before), np.int64)
    i = np.clip(before, 1, len(st.segment))
    start = np.searchsorted(st.segment, st.segment[i - 1], side="left")  # segment ids only grow
    return np.where(before > 0, i - start, 0)


def latest_windows(intake: Intake, hops: np.ndarray, before_tick: list[np.ndarray], lost: np.ndarray,
                   W: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every channel's window at each hop (an index into the ticks): the last W samples before the hop,
    all from one unbroken segment, of the channels not lost then. Returns (x (n, W) float32, the hop of
    each row, its channel), hop-major and by channel within a hop, so that results do not depend on
    how frames were batched."""
    parts, owners_h, owners_c = [], [], []
    for m, st in enumerate(intake.streams):
        i = before_tick[m][hops]
        ok = unbroken(st, i, W)
        chans = np.flatnonzero(intake.msg_of_channel == m)
        for ch in chans:
            good = np.flatnonzero(ok & ~lost[hops, ch])
            if not len(good):
                continue
            rows = i[good][:, None] - W + np.arange(W)
            parts.append(st.values[rows, intake.slot_of_channel[ch]])
            owners_h.append(good)
            owners_c.append(np.full(len(good), ch))
    if not parts:
        return np.empty((0, W), np.float32), np.empty(0, np.int64), np.empty(0, np.int64)
    x = np.concatenate(parts).astype(np.float32)
    hop_of = np.concatenate(owners_h)
    chans = np.concatenate(owners_c)
    order = np.lexsort((chans, hop_of))  # hop-major: results do not depend on the batching
    return x[order], hop_of[order], chans[order]


def aligned_history(intake: Intake, hops: np.ndarray, before_tick: list[np.ndarray], T: int,
                    at_least: int | None = None) -> np.ndarray:
    """(hops, T, 9): the last T samples of every channel before each hop, aligned by sample index
    (the three messages are sent together every 10 ms); NaN where a message's are not all there
    from one unbroken segment. With ``at_least``: a message with only n < T such samples, n at
    least ``at_least``, gives its last n (the first T - n NaN)."""
    hist = np.full((len(hops), T, N_CH), np.nan)
    for m, st in enumerate(intake.streams):
        i = before_tick[m][hops]
        if at_least is None:
            n = np.where(unbroken(st, i, T), T, 0)
        else:
            n = np.minimum(unbroken_length(st, i), T)
            n[n < at_least] = 0
        good = np.flatnonzero(n > 0)
        if not len(good):
            continue
        rows = i[good][:, None] - T + np.arange(T)
        chans = np.flatnonzero(intake.msg_of_channel == m)
        vals = np.moveaxis(st.values[np.maximum(rows, 0)][..., intake.slot_of_channel[chans]], 2, 1)
        if (n[good] < T).any():  # a shorter history: its first T - n samples are not its own
            have = np.arange(T)[None, :] >= (T - n[good])[:, None]  # (good, T)
            vals = np.where(have[:, None, :], vals, np.nan)
        hist[good[:, None], :, chans[None, :]] = vals
    return hist
