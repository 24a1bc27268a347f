"""An unmeasured input's share of the residuals, found in healthy data and taken out of the evidence.

A residual model fit to a few hours of an engine's recordings predicts each channel well inside the
flight conditions it saw, and between them it is off by an offset per flight. Those offsets are not
independent: the flight condition (inlet temperature, inlet pressure) is an input no sensor of the
nine measures, and a prediction off because of it is off in every channel at once, in fixed
proportions (the temperatures one way, the pressures the other). A sensor fault moves one channel.
That is the unknown-input decoupling of analytical redundancy: the directions in which the healthy
residuals move together are learned from the fit's own residuals (their 30 s means, in units of the
model's own error), and each channel's evidence is judged after the amount of those directions the
*other* channels show is taken out of it (leave-one-out, so a fault of the channel under test does not
hide itself).

    nui = Nuisance.fit(block_means)            # (n, 9) healthy residual means, model-error units
    r_clean = nui.remove(r, scale)             # (g, 9) residuals (NaN: not known) -> decoupled

Only a bundle ``canmon learn`` fits has one (in its residual card's ``nuisance``); the shipped model
was trained on flights all over the envelope and has none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from canmon.channels import NAMES

__all__ = ["BLOCK_SAMPLES", "MAX_DIRECTIONS", "Nuisance"]

N_CH = len(NAMES)
BLOCK_SAMPLES = 3000  # the healthy residuals' means the directions are found in: 30 s at 100 Hz
MAX_DIRECTIONS = 2  # more would leave a leave-one-out estimate of them little to stand on in 8 channels


@dataclass(frozen=True)
class Nuisance:
    """Unit directions (k, 9) in the space of residuals over the model's own error (``scale``, units of
    R, per channel); channels outside ``used`` (the lever, absent channels) are 0 in every direction."""

    directions: np.ndarray  # (k, 9)
    scale: np.ndarray  # (9,) the residual units the directions are in (the model's own error, units of R)
    energy: tuple[float, ...] = ()  # each direction's share of the healthy block means' energy

    @classmethod
    def fit(cls, block_means: np.ndarray, scale: np.ndarray, used: np.ndarray) -> Nuisance:
        """The leading directions of healthy residual block means ``block_means`` (n, 9), units of R, over
        the channels ``used`` (9,) bool: each one that carries more of the energy than all the directions
        after it together (a shared input stands out of the channels' own errors), at most
        MAX_DIRECTIONS, and of those only the ones no channel carries more of than all the others
        together: a direction mostly one channel's is that channel's own error (its prediction off
        where the fit did not reach), which the others would only echo. None kept: an empty Nuisance,
        which changes nothing."""
        scale = np.asarray(scale, np.float64)
        used = np.asarray(used, bool) & (scale > 0)
        z = np.where(used, np.asarray(block_means, np.float64) / np.where(scale > 0, scale, 1.0), 0.0)
        z = z[np.isfinite(z).all(axis=1)]
        if len(z) < 2 * N_CH or used.sum() < 3:
            return cls(np.zeros((0, N_CH)), scale)
        _, s, vt = np.linalg.svd(z, full_matrices=False)
        e = s**2
        total = float(e.sum())
        keep: list[int] = []
        for k in range(min(MAX_DIRECTIONS, len(e) - 1)):
            if total <= 0 or e[k] <= e[k + 1 :].sum():
                break
            if float(np.max(vt[k] ** 2)) <= 0.5:
                keep.append(k)
        d = vt[keep] if keep else np.zeros((0, N_CH))
        return cls(np.where(used[None], d, 0.0), scale, tuple(round(float(e[k] / total), 4) for k in keep))

    @classmethod
    def from_card(cls, card: dict[str, Any] | None) -> Nuisance | None:
        """From a residual card's ``nuisance`` (None where it has none, or none kept)."""
        if not card:
            return None
        d = np.asarray(card.get("directions") or [], np.float64).reshape(-1, N_CH)
        if not len(d):
            return None
        return cls(d, np.asarray(card["scale"], np.float64), tuple(card.get("energy") or ()))

    def to_card(self) -> dict[str, Any]:
        return {"directions": np.round(self.directions, 6).tolist(), "scale": np.round(self.scale, 8).tolist(),
                "energy": list(self.energy), "block_samples": BLOCK_SAMPLES,
                "what": "directions healthy residuals move in together (an unmeasured input: the flight "
                        "condition); each channel's evidence is judged with the others' share of them taken out"}

    def remove(self, r: np.ndarray, left_out: np.ndarray | None = None) -> np.ndarray:
        """r (..., 9) residuals, units of R (NaN: not known) -> the same with each channel's share of the
        directions taken out, as estimated from the other known channels (least squares, leave-one-out).
        A channel is decoupled from a direction only where the other known channels carry at least as
        much of it as the channel itself: the estimate then adds no more noise than the channel's own,
        and a direction mostly one channel's is that channel's own error, not a shared input."""
        if not len(self.directions):
            return r
        z = np.asarray(r, np.float64) / np.where(self.scale > 0, self.scale, 1.0)
        known = np.isfinite(z)
        if left_out is not None:
            known &= ~np.asarray(left_out, bool)
        z0 = np.where(known, z, 0.0)
        out = z.copy()
        for u in self.directions:  # directions are orthonormal: each taken out on its own
            uk = np.where(known, u, 0.0)
            s = (uk * z0).sum(axis=-1, keepdims=True)  # (..., 1)
            q = (uk * uk).sum(axis=-1, keepdims=True)
            others_q = q - uk * uk
            with np.errstate(invalid="ignore", divide="ignore"):
                amount = np.where((others_q >= uk * uk) & (others_q > 0), (s - uk * z0) / others_q, 0.0)
            out = out - uk * amount
        return np.where(known, out * self.scale, r)
