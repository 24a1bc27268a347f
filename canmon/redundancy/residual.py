"""Analytical redundancy: each channel predicted from the other eight, the residual is what is left.

A sensor fault moves one channel; an engine transient moves all of them together, in the ways the
engine's physics ties them. A window classifier sees one channel alone and cannot always tell a
drifting sensor from a spooling engine (``docs/results.md``); the residual can. For every sample t
and every channel c, a small network (trained on fault-free simulated flights by
``tools/build/build_residual.py``, or on an engine's own healthy recordings by ``canmon learn``, both
through ``canmon.train.residual``) predicts the channel's range-normalised reading at t from the other
channels' last 2.56 s, summarised as bin means over the age intervals in ``EDGES`` (fine for the
latest samples, coarse for the oldest). The channel's own history is never an input, so its fault
cannot leak into its own prediction; training corrupts one other input channel at a time (an
offset, a rail, a ramp) so that one faulty sensor moves the other channels' predictions little.

The model is a numpy MLP (inputs: 9 channels x 8 bins with the target's zeroed, plus a one-hot of
the target; two hidden layers, tanh-GELU); weights in ``models/canmon-residual.npz``, card in
``models/canmon-residual.json`` (bins, layer sizes, the npz's sha256, validation figures).

    model = ResidualModel.load()
    r = model.residuals(history)   # history (g, T, 9) physical units -> (g, n, 9) residuals, range units
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import LO, NAMES, RANGE
from canmon.errors import ModelError
from canmon.paths import MODELS_DIR
from canmon.redundancy.nuisance import Nuisance

__all__ = ["DEFAULT_RESIDUAL", "EDGES", "HISTORY", "STEP", "ResidualModel", "bin_features", "normalised",
           "window_points"]

DEFAULT_RESIDUAL = MODELS_DIR / "canmon-residual.npz"
EDGES = (0, 2, 4, 8, 16, 32, 64, 128, 256)  # sample ages: bin j averages ages EDGES[j] .. EDGES[j+1]-1
HISTORY = EDGES[-1]  # samples of history a prediction needs (ending at the predicted sample)
N_CH = len(NAMES)
# window residuals: a prediction every STEP samples back from the window's last one, held over the
# STEP - 1 samples before it; the monitor's hops are whole 50 ms ticks (5 samples), so the points of
# one hop's window are those of the last hop's, shifted, and it computes only the newest
STEP = 5
_LAYERS = ("w1", "b1", "w2", "b2", "w3", "b3")


def bin_features(u: np.ndarray, last: int, at: np.ndarray | None = None) -> np.ndarray:
    """u (g, T, 9) normalised readings -> (g, last, 9, bins): bin means for each of the last ``last`` samples
    (or for the sample indices ``at``, each at least ``HISTORY - 1``: then (g, len(at), 9, bins))."""
    g, T, _ = u.shape
    if at is None:
        if T < HISTORY - 1 + last:
            raise ValueError(f"residuals of the last {last} samples need {HISTORY - 1 + last} samples, got {T}")
        at = np.arange(T - last, T)
    cs = np.concatenate([np.zeros((g, 1, u.shape[2])), np.cumsum(u, axis=1, dtype=np.float64)], axis=1)
    out = np.empty((g, len(at), u.shape[2], len(EDGES) - 1), np.float64)
    for j, (a, b) in enumerate(zip(EDGES[:-1], EDGES[1:])):
        out[..., j] = (cs[:, at - a + 1] - cs[:, at - b + 1]) / (b - a)
    return out


def normalised(history: np.ndarray, missing: np.ndarray | None) -> np.ndarray:
    """Physical readings -> fractions of each channel's range; the channels left out are zeroed."""
    u = (np.asarray(history, np.float64) - LO) / RANGE
    if missing is not None:
        u[..., np.asarray(missing, bool)] = 0.0
    return u


def _gelu(x: np.ndarray) -> np.ndarray:
    """tanh-GELU, 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))), in place on one temporary: the
    one-expression form makes five (n, 160) temporaries and takes several times as long, and this is
    most of the dataset's residual time."""
    t = x * x
    t *= 0.044715
    t += 1.0
    t *= x
    t *= 0.7978845608028654
    np.tanh(t, out=t)
    t += 1.0
    t *= x
    t *= 0.5
    return t


class ResidualModel:
    """The predictor of each channel from the others; :meth:`residuals` is all the monitor calls."""

    def __init__(self, weights: dict[str, np.ndarray], card: dict[str, Any], path: Path | None = None) -> None:
        self.card = card
        self.path = path
        self.w = {k: np.asarray(weights[k], np.float32) for k in _LAYERS}
        nb = len(EDGES) - 1
        if self.w["w1"].shape[0] != N_CH * nb + 2 * N_CH or self.w["w3"].shape[1] != 1:
            raise ModelError(f"residual model {path}: layer shapes {self.w['w1'].shape}, {self.w['w3'].shape} "
                             f"do not fit {N_CH} channels x {nb} bins")
        # validation: the 99.9th percentile of each channel's 1 s mean residual on fault-free flights,
        # in noise sigmas: how far the model itself can be off (0 where the card does not say)
        # (None for a channel absent from the recordings it was fit to)
        per = card.get("validation", {}).get("per_channel_sigmas", {})
        self.tail = np.array([float((per.get(n) or {}).get("mean1s_p999", 0.0)) for n in NAMES])
        # ... and in units of R, the model's own error whatever the noise: row 0 with every channel
        # in, row 1 + k with channel k left out (as once it is latched faulty); 0 where not given
        tails = card.get("validation", {}).get("tails", {}).get("mean1s_p999_R")
        self.tail_r = np.zeros((N_CH + 1, N_CH))
        if tails is not None:
            t = np.array([[np.nan if v is None else float(v) for v in row] for row in tails], dtype=float)
            if t.shape != self.tail_r.shape:
                where = path.with_suffix(".json") if path is not None else "(in memory)"
                raise ModelError(f"residual model card {where}: tails shape {t.shape}, "
                                 f"expected {self.tail_r.shape}")
            self.tail_r = np.nan_to_num(t, nan=0.0)
        # the channels absent from the recordings it was fit to: left out of every prediction
        self._absent = np.zeros(N_CH, bool)
        for name in card.get("absent") or ():
            if name not in NAMES:
                where = path.with_suffix(".json") if path is not None else "(in memory)"
                raise ModelError(f"residual model card {where}: absent channel {name!r} is not one of "
                                 f"{', '.join(NAMES)}")
            self._absent[NAMES.index(name)] = True
        # the directions its healthy residuals move in together (a bundle canmon learn fits; None: none)
        try:
            self.nuisance = Nuisance.from_card(card.get("nuisance"))
        except (KeyError, TypeError, ValueError) as e:
            where = path.with_suffix(".json") if path is not None else "(in memory)"
            raise ModelError(f"residual model card {where}: nuisance is not {N_CH} channels' directions "
                             f"({e})") from None
        # split the first layer: the bins of every channel, and the one-hot rows (a bias per target)
        self._w1_bins = self.w["w1"][: N_CH * nb].reshape(N_CH, nb, -1)
        self._w1_target = self.w["w1"][N_CH * nb : N_CH * nb + N_CH] + self.w["b1"]
        self._w1_missing = self.w["w1"][N_CH * nb + N_CH :]

    @classmethod
    def load(cls, path: str | Path | None = None) -> ResidualModel:
        p = Path(path) if path is not None else DEFAULT_RESIDUAL
        cpath = p.with_suffix(".json")
        if not p.is_file():
            raise ModelError(f"residual model {p}: not found")
        if not cpath.is_file():
            raise ModelError(f"residual model card {cpath} (for {p.name}): not found")
        try:
            card = json.loads(cpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ModelError(f"residual model card {cpath}: not readable JSON ({e})") from None
        if not isinstance(card, dict) or "sha256" not in card or "edges" not in card:
            raise ModelError(f"residual model card {cpath}: needs keys 'sha256' and 'edges'")
        if tuple(card["edges"]) != EDGES or list(card.get("channels", NAMES)) != list(NAMES):
            raise ModelError(f"residual model card {cpath}: bins {card['edges']} or channels do not match this canmon")
        data = p.read_bytes()
        got = hashlib.sha256(data).hexdigest()
        if got != card["sha256"]:
            raise ModelError(f"residual model {p}: sha256 {got[:12]}... does not match its card {cpath.name} "
                             f"({str(card['sha256'])[:12]}...): stale or corrupt file")
        try:
            with np.load(p) as z:
                weights = {k: z[k] for k in _LAYERS}
        except (OSError, ValueError, KeyError) as e:
            raise ModelError(f"residual model {p}: not a residual weight file ({e})") from None
        return cls(weights, card, p)

    @property
    def absent(self) -> np.ndarray:
        """(9,) bool: the channels absent from the recordings the model was fit to (its card's
        ``absent``), which every call leaves out as if flagged in its ``missing``; none for the
        shipped model."""
        return self._absent.copy()

    def _with_absent(self, missing: np.ndarray | None) -> np.ndarray | None:
        """``missing`` with the absent channels added (unchanged for a model with none)."""
        if not self._absent.any():
            return missing
        return self._absent if missing is None else np.asarray(missing, bool) | self._absent

    def predict_normalised(self, feats: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """feats (..., 9, bins) of all channels -> (..., 9): each channel predicted without its own bins
        (and without those of the channels flagged in ``missing`` (9,) bool)."""
        missing = self._with_absent(missing)
        lead = feats.shape[:-2]
        f = feats.reshape(-1, N_CH, feats.shape[-1]).astype(np.float32)
        per_ch = np.matmul(f.transpose(1, 0, 2), self._w1_bins).transpose(1, 0, 2)  # (n, 9, hidden): shares
        flags = np.zeros(self._w1_missing.shape[1], np.float32)
        if missing is not None and np.any(missing):
            gone = np.asarray(missing, bool)
            per_ch[:, gone] = 0.0
            flags = self._w1_missing[gone].sum(axis=0)
        total = per_ch.sum(axis=1, keepdims=True)
        h = _gelu(total - per_ch + (self._w1_target + flags)[None])  # row c: all channels but c, target c
        h = _gelu(h.reshape(-1, h.shape[-1]) @ self.w["w2"] + self.w["b2"])  # 2-D: one BLAS call
        y = h @ self.w["w3"][:, 0] + self.w["b3"][0]
        return y.reshape(*lead, N_CH)

    def predict_channel(self, feats: np.ndarray, channel: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """feats (g, k, 9, bins) -> (g, k): the prediction of one channel per row, ``channel`` (g,) int, as
        :meth:`predict_normalised` makes it, to float32 rounding (its first layer is one product over
        the other channels' bins, not the sum of per-channel shares less the target's), without the
        other eight channels' layers: a dataset keeps one channel of each history."""
        missing = self._with_absent(missing)
        g, k = feats.shape[:2]
        f = feats.reshape(-1, N_CH, feats.shape[-1]).astype(np.float32)  # (g k, 9, bins)
        c = np.repeat(np.asarray(channel, np.intp), k)
        f[np.arange(len(c)), c] = 0.0  # the target's own bins are no input
        flags = np.zeros(self._w1_missing.shape[1], np.float32)
        if missing is not None and np.any(missing):
            gone = np.asarray(missing, bool)
            f[:, gone] = 0.0
            flags = self._w1_missing[gone].sum(axis=0)
        h = _gelu(f.reshape(len(c), -1) @ self._w1_bins.reshape(-1, self._w1_bins.shape[-1])
                  + (self._w1_target[c] + flags))
        h = _gelu(h @ self.w["w2"] + self.w["b2"])
        y = h @ self.w["w3"][:, 0] + self.w["b3"][0]
        return y.reshape(g, k)

    def mean_residuals(self, history: np.ndarray, last: int, missing: np.ndarray | None = None,
                       stride: int = 5) -> np.ndarray:
        """history (g, T, 9) -> (g, 9): mean reading minus mean prediction over the last ``last`` samples.

        The prediction is smooth in time (its inputs are bin means), so it is computed at every
        ``stride``-th of those samples only, while every reading counts: the network over every
        sample would be most of the monitor's time, and the mean moves by a small fraction of a
        noise sigma.
        """
        missing = self._with_absent(missing)
        u = normalised(history, missing)
        feats = bin_features(u, last)[:, stride // 2 :: stride]
        return u[:, -last:, :].mean(axis=1) - self.predict_normalised(feats, missing).mean(axis=1)

    def residuals(self, history: np.ndarray, last: int, missing: np.ndarray | None = None) -> np.ndarray:
        """history (g, T, 9) in physical units, aligned in time -> (g, last, 9) residuals in units of R.

        Residual = reading minus prediction, for each of the last ``last`` samples; T must be at
        least ``HISTORY - 1 + last``. NaN in a channel's history makes NaN of every residual it feeds,
        unless the channel is ``missing`` (9,) bool: then it is left out of the other predictions.
        """
        missing = self._with_absent(missing)
        u = normalised(history, missing)
        return u[:, -last:, :] - self.predict_normalised(bin_features(u, last), missing)

    def window_residuals(self, history: np.ndarray, window: int, missing: np.ndarray | None = None,
                         step: int = STEP, chunk: int = 16) -> np.ndarray:
        """history (g, T, 9) physical units -> (g, window, 9) float32 residuals of the last ``window`` samples,
        every channel's from this model (the lever's too; the CNN's plane takes the lever's from its own
        model: :func:`canmon.redundancy.planes.window_residuals`).

        The prediction is computed at every ``step``-th sample back from the last
        (:func:`window_points`) and held over the ``step - 1`` samples before it: it is smooth in
        time (its inputs are bin means), while every reading counts. Where T is under
        ``HISTORY + window - 1`` (but at least ``window``), the first samples, whose prediction
        lacks its history, are NaN.
        """
        missing = self._with_absent(missing)
        g, T, _ = history.shape
        at, valid = _prediction_points(T, window, step)
        out = np.empty((g, window, N_CH), np.float32)
        pred = np.full((min(g, chunk), len(at), N_CH), np.nan)
        for a in range(0, g, chunk):
            u = normalised(history[a : a + chunk], missing)
            p = pred[: len(u)]
            if valid.any():
                p[:, valid] = self.predict_normalised(bin_features(u, 0, at[valid]), missing)
            out[a : a + chunk] = u[:, -window:] - p[:, window_points(window, step)]
        return out

    def channel_window_residuals(self, history: np.ndarray, window: int, channel: np.ndarray,
                                 missing: np.ndarray | None = None, step: int = STEP,
                                 chunk: int = 256) -> np.ndarray:
        """history (g, T, 9), channel (g,) int -> (g, window) float32: of each history, one channel's
        column of :meth:`window_residuals`, computed alone."""
        missing = self._with_absent(missing)
        g, T, _ = history.shape
        channel = np.asarray(channel, np.intp)
        if channel.shape != (g,):
            raise ValueError(f"channel: expected shape ({g},), got {channel.shape}")
        at, valid = _prediction_points(T, window, step)
        points = window_points(window, step)
        out = np.empty((g, window), np.float32)
        for a in range(0, g, chunk):
            rows = np.arange(a, min(a + chunk, g))
            u = normalised(history[rows], missing)
            p = np.full((len(rows), len(at)), np.nan)
            if valid.any():
                p[:, valid] = self.predict_channel(bin_features(u, 0, at[valid]), channel[rows], missing)
            out[rows] = u[:, -window:][np.arange(len(rows)), :, channel[rows]] - p[:, points]
        return out


def _prediction_points(T: int, window: int, step: int) -> tuple[np.ndarray, np.ndarray]:
    """A window's prediction points in a history of T samples (every ``step``-th back from the last,
    the newest first) and whether each has its history."""
    if T < window:
        raise ValueError(f"residuals of the last {window} samples need at least {window} samples, got {T}")
    at = T - 1 - step * np.arange(-(-window // step))
    return at, at >= HISTORY - 1


def window_points(window: int, step: int = STEP) -> np.ndarray:
    """(window,) for each sample of a window, the index k of the prediction it takes: the point
    ``window - 1 - step * k``, the first at or after it."""
    return (window - 1 - np.arange(window)) // step
