"""Isolation: is a channel's residual evidence its own fault, or another channel's seen through the
predictions that lean on it? Leave-one-out checks over :class:`~canmon.monitor.evidence.ResidualEvidence`:
with another channel left out, does this one's evidence collapse (an echo), and with this one left
out, do the others agree (the fault is here)?"""

from __future__ import annotations

import math

import numpy as np

from canmon.channels import RANGE
from canmon.monitor.config import N_CH, NL, PLA, T1, MonitorConfig
from canmon.monitor.evidence import ResidualEvidence


class Isolation:
    """The leave-one-out checks of one hop's evidence (``ev``), with the monitor's config."""

    def __init__(self, ev: ResidualEvidence, config: MonitorConfig) -> None:
        self.ev = ev
        self.config = config

    def need(self, ch: int, transient: bool) -> float:
        """The evidence a bias/drift vote of ``ch`` needs: ``residual_sigmas`` (``..._transient``) and
        ``residual_tail`` times the model's own error now (the lever's model: ``lever_tail``, a heavier tail)."""
        t = self.config.thresholds
        tail = t.lever_tail if ch == PLA else t.residual_tail
        return max(t.residual_sigmas_transient if transient else t.residual_sigmas, tail * self.ev.model_error[ch])

    def leans_on_another(self, ch: int, evidence: np.ndarray, need: float, transient: bool = False) -> bool:
        """Is ``ch``'s evidence another channel's fault seen through the predictions: does it
        collapse (under ``need`` and under half of what it was) once the lever, or the channel with
        the strongest other evidence, is left out too? (A drifting lever sensor moves the NL and P3
        predictions; the CNN, given their residuals, can call them drifts before the lever's own is
        confirmed.) A fault of ``ch`` stays in its reading whatever the others' predictions lean on,
        give or take the model's error without that channel (so not a plain 'under need': a bias just
        above its need may fall a little under it without the lever, and would be held back).
        Or is it that channel's echo (:meth:`echoes`)?"""
        mag = np.abs(np.nan_to_num(evidence))
        mag[[ch, PLA]] = 0.0
        own = abs(float(evidence[ch]))
        for k in sorted({PLA, int(np.argmax(mag))} - {ch}):
            e = self.ev.evidence_without(k, lever=ch == PLA)[ch]
            if (np.isfinite(e) and abs(e) < min(need, 0.5 * own)
                    # ... where the model without k is not merely offset: k's evidence is ch's echo
                    # by the changes since the baseline (a P3 bias: P3's evidence falls without P5 because
                    # P3's model is offset without P5, before the fault as well; P5's change is P3's echo)
                    and not (self.config.thresholds.echo_check and self.echoes_by_change(k, ch, evidence, transient))):
                return True
        # (a P3 bias moves the NL and the P5 predictions: P5's strongest other is NL's echo, not P3)
        return self.config.thresholds.echo_check and any(self.echoes(ch, k, evidence, transient) for k in range(N_CH)
                                              if k != ch and mag[k] >= self.need(k, transient))

    def strongest_without(self, ch: int) -> tuple[int | None, float]:
        """The channel (not the lever) with the largest evidence once ``ch`` is left out too, and its
        size (None and infinite where that leaves too many out for the model: not consistent)."""
        wo = self.ev.evidence_without(ch)
        if not np.isfinite(np.delete(wo, [ch, PLA])).any():
            return None, math.inf
        mag = np.abs(np.where(np.isfinite(wo), wo, 0.0))
        mag[[ch, PLA]] = 0.0
        k = int(np.argmax(mag))
        return k, float(mag[k])

    def kept_without(self, ch: int, need: float, evidence: np.ndarray, transient: bool) -> bool:
        """With ``ch`` left out too, do the others still disagree: does one keep ``need`` and half of
        ``ch``'s evidence (a fault elsewhere stays; one of ``ch``'s leaves with it), unless that one's
        is ``ch``'s echo?"""
        k, others = self.strongest_without(ch)
        return others >= max(need, 0.5 * abs(float(evidence[ch]))) and not (
            self.config.thresholds.echo_check and k is not None and self.echoes(k, ch, evidence, transient))

    def echoes(self, k: int, ch: int, evidence: np.ndarray, transient: bool) -> bool:
        """Is ``k``'s evidence ``ch``'s fault seen through ``k``'s prediction, and not the other way
        round: with ``ch`` left out, ``k``'s falls under half of what it was (in its own
        direction), while ``ch``'s, with ``k`` left out, keeps its need and half of itself, with its
        sign? Where one model is poor without the other, its
        evidence does not collapse to nothing: a P3 bias drags the P5 prediction, which leans on it,
        until P5's evidence outgrows P3's own, while without P3 it stays at P5's model's own offset
        there, above its need: without this check P5 is taken for the faulty channel and P3's bias
        missed. Judged on each evidence's change since before the onset (:meth:`echoes_by_change`),
        or else on the levels, unless the changes say the reverse.
        Never the lever's (its evidence is its own model's)."""
        if PLA in (k, ch) or k == ch or not (np.isfinite(evidence[k]) and np.isfinite(evidence[ch])):
            return False
        if self.echoes_by_change(k, ch, evidence, transient):
            return True
        # ... by the levels, unless the changes say the reverse (the model without k offset: k's fault
        # seen through ch's prediction, ch's evidence collapsing without k by that offset alone)
        return (self.echo(k, ch, evidence, self.ev.evidence_without(ch)[k], self.ev.evidence_without(k)[ch], transient)
                and not self.echoes_by_change(ch, k, evidence, transient))

    def echoes_by_change(self, k: int, ch: int, evidence: np.ndarray, transient: bool) -> bool:
        """:meth:`echoes` on each evidence's change since ``BASELINE_LAG`` hops before: where the
        model without the other channel is offset (P5's without P3 is off by many sigmas in steady
        flight), its level says nothing of the fault, its change does (a P3 bias is otherwise taken for
        P5's fault where P3's own evidence also collapses without P5, whose absence offsets it)."""
        if PLA in (k, ch) or k == ch or not self.config.thresholds.echo_by_change:
            return False
        base = self.ev.baseline()
        return self.echo(k, ch, evidence - base, self.ev.evidence_without(ch)[k] - self.ev.baseline(ch)[k],
                          self.ev.evidence_without(k)[ch] - self.ev.baseline(k)[ch], transient)

    def echo(self, k: int, ch: int, evidence: np.ndarray, k_without: float, ch_without: float,
              transient: bool) -> bool:
        """k's evidence halves in its own direction without ch, while ch's keeps its need and half of
        itself without k (``evidence``: each channel's, or its change)."""
        if not (np.isfinite(evidence[k]) and np.isfinite(evidence[ch])
                and np.isfinite(k_without) and np.isfinite(ch_without)):
            return False
        # signed: what is left of each in its own direction (one that changes sign without the other keeps
        # no part of itself)
        k_left = k_without * np.sign(evidence[k])
        ch_left = ch_without * np.sign(evidence[ch])
        return bool(k_left < 0.5 * abs(evidence[k])
                    and ch_left >= max(self.need(ch, transient), 0.5 * abs(evidence[ch])))

    def lever_leans_on_its_inputs(self, evidence: np.ndarray, transient: bool) -> bool:
        """Is the lever's evidence a fault of NL or T1, the readings its model runs on? NL reading 1 %
        high makes the lever's residual 2 deg low (``canmon.redundancy.lever.PER_NL``): where NL's own residual
        (predicted without the lever) is off by ``residual_sigmas`` and, so converted, makes at least
        half of the lever's, with its sign, the lever's evidence is NL's (a small NL bias, 3-5 sigmas
        of NL's noise, is 10-20 of a quiet lever's; an NL drift reaches the lever's residual before
        NL's own confirms). T1 (the corrected
        speed's temperature): its own evidence where it counts."""
        cfg = self.config
        without = self.ev.evidence_without(PLA)
        own = float(evidence[PLA])
        # (with another channel left out already the model takes no second: NL's evidence as it is)
        nl = without[NL] if np.isfinite(without[NL]) else evidence[NL]
        if np.isfinite(nl) and abs(nl) >= cfg.thresholds.residual_sigmas:
            nl_pct = nl * self.ev.sigma_r[NL] * RANGE[NL]
            per_nl = self.ev.lever_model.per_nl if self.ev.lever_model is not None else 0.0
            expected = per_nl * nl_pct / RANGE[PLA] / self.ev.sigma_r[PLA]  # in the lever's sigmas
            if np.isfinite(expected) and expected * own > 0 and abs(expected) >= 0.5 * abs(own):
                return True
        return bool(np.isfinite(without[T1]) and abs(without[T1]) >= self.need(T1, transient))
