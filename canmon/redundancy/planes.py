"""The CNN's residual plane: each window's readings less their predictions, the learned model's
(:mod:`canmon.redundancy.residual`) for eight channels and the lever's own model's
(:mod:`canmon.redundancy.lever`) for PLA, which leads the engine and which no other channel predicts.
The dataset (training) and the monitor (at run time) both compute it this way."""

from __future__ import annotations

import numpy as np

from canmon.channels import NAMES
from canmon.redundancy.lever import CONTROL_LAW, LeverModel, lever_window
from canmon.redundancy.residual import STEP, ResidualModel

__all__ = ["channel_window_residuals", "window_residuals"]

PLA = NAMES.index("PLA")


def window_residuals(model: ResidualModel, history: np.ndarray, window: int, missing: np.ndarray | None = None,
                     step: int = STEP, chunk: int = 16, lever: LeverModel | None = CONTROL_LAW) -> np.ndarray:
    """history (g, T, 9) physical units -> (g, window, 9) float32: what the classifier's residual plane
    sees (:meth:`ResidualModel.window_residuals`, PLA's column from :func:`lever_window` of ``lever``; with
    ``lever=None``, the residual model's own)."""
    out = model.window_residuals(history, window, missing, step, chunk)
    if lever is not None:
        out[:, :, PLA] = lever_window(history, window, missing, lever)
    return out


def channel_window_residuals(model: ResidualModel, history: np.ndarray, window: int, channel: np.ndarray,
                             missing: np.ndarray | None = None, step: int = STEP, chunk: int = 256,
                             lever: LeverModel | None = CONTROL_LAW) -> np.ndarray:
    """history (g, T, 9), channel (g,) int -> (g, window) float32: of each history, one channel's column
    of :func:`window_residuals`, computed alone."""
    channel = np.asarray(channel, np.intp)
    if channel.shape != (len(history),):
        raise ValueError(f"channel: expected shape ({len(history)},), got {channel.shape}")
    out = np.empty((len(history), window), np.float32)
    learned = np.flatnonzero(channel != PLA) if lever is not None else np.arange(len(history))
    if len(learned):
        out[learned] = model.channel_window_residuals(history[learned], window, channel[learned], missing, step, chunk)
    lever_rows = np.flatnonzero(channel == PLA) if lever is not None else np.empty(0, np.intp)
    if lever is not None and len(lever_rows):
        out[lever_rows] = lever_window(history[lever_rows], window, missing, lever)
    return out
