"""Residual evidence: analytical redundancy turned into each channel's evidence at each hop.

Every hop, each channel is predicted from the other eight (:mod:`canmon.redundancy.residual`); its
*evidence* is its mean residual over the last ``residual_hops`` hops, in noise sigmas. The lever (PLA)
leads the engine, so no other channel predicts it: its evidence is its own model's
(:mod:`canmon.redundancy.lever`). Channels latched faulty, or lost, are left out of every prediction;
the kept hops are recomputed when that set changes. The CNN's residual plane (each window's residual)
is made here too, each prediction point computed once, by the first hop whose window holds it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from canmon.channels import RANGE
from canmon.health import FaultClass
from canmon.monitor.config import N_CH, NL, PLA, T1, MonitorConfig
from canmon.monitor.intake import Intake
from canmon.monitor.windows import aligned_history, unbroken_length
from canmon.redundancy.lever import CONTROL_LAW, LeverModel
from canmon.redundancy.residual import HISTORY, STEP, ResidualModel, bin_features, normalised, window_points
from canmon.redundancy.stats import noise_ratio, noise_sigma

_LEVER_CACHE = 1024  # lever residual series kept: more than the hops of a batch fed at once (4 MiB)
# The echo check also weighs each evidence's change since BASELINE_LAG hops before (1.5 s: before the
# onset of a bias found within that time), which a model's own offset without a channel does not move
BASELINE_LAG = 6
_KEY_COMBOS = 1 << 16  # ids of (the streams' offsets, the channels left out) a point's key can hold


class _PointCache:
    """The windows' residual predictions kept by their keys (int64, see ``window_residuals``): sorted
    keys and their (9,) predictions, so that a batch of hops looks up all its points at once."""

    def __init__(self) -> None:
        self.keys = np.empty(0, np.int64)
        self.values = np.empty((0, N_CH))

    def __len__(self) -> int:
        return len(self.keys)

    def _find(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        at = np.minimum(np.searchsorted(self.keys, keys), max(len(self.keys) - 1, 0))
        return at, (self.keys[at] == keys) if len(self.keys) else np.zeros(len(keys), bool)

    def holds(self, keys: np.ndarray) -> np.ndarray:
        return self._find(keys)[1]

    def get(self, keys: np.ndarray) -> np.ndarray:
        """The predictions of ``keys``, every one of them kept."""
        at, found = self._find(keys)
        assert found.all()
        return self.values[at]

    def add(self, keys: np.ndarray, values: np.ndarray) -> None:
        """Keep new ``keys`` (none kept already, none twice)."""
        k = np.concatenate([self.keys, keys])
        order = np.argsort(k, kind="stable")
        self.keys, self.values = k[order], np.concatenate([self.values, values])[order]

    def keep_from(self, oldest: int) -> None:
        """Forget the keys below ``oldest``."""
        i = int(np.searchsorted(self.keys, oldest))
        self.keys, self.values = self.keys[i:], self.values[i:]


@dataclass
class HopView:
    """What one hop saw: each channel's vote from its latest window, and the per-window checks, as
    sets of channels."""

    votes: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)  # channel -> (class, probabilities)
    moving: set[int] = field(default_factory=set)  # level moved by ``transient_sigmas``
    abrupt: set[int] = field(default_factory=set)  # a one-sample jump no engine makes
    pulses: set[int] = field(default_factory=set)  # isolated sharp pulses, quiet after
    crowded: set[int] = field(default_factory=set)  # more samples off their running median than a spike makes
    sparse: set[int] = field(default_factory=set)  # samples off: no more than a spike's pulses
    strong: set[int] = field(default_factory=set)  # pulses ``pulse_vote_sigmas`` off: no noise makes them
    lined: set[int] = field(default_factory=set)  # a spectral line stands out of the noise (line_ratio)
    at_rail: set[int] = field(default_factory=set)  # the range check gave the class
    residual: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None  # see Monitor._hop_residuals


def noise_in_r(history: np.ndarray) -> np.ndarray:
    """(..., T, 9) histories -> (..., 9) noise sigma per channel in units of R (floor 0.1 % of R)."""
    with np.errstate(invalid="ignore"):
        return np.maximum(noise_sigma(history, axis=-2) / RANGE, 1e-3)


class ResidualEvidence:
    """The residual model's evidence, hop by hop, and the per-hop state it keeps (the last hops'
    residuals and histories, the model's own error now). Without a model (``model=None``) every
    evidence is NaN."""

    def __init__(self, model: ResidualModel | None, config: MonitorConfig, intake: Intake, window: int,
                 hop_samples: int, lever_history: int, lever_model: LeverModel | None = CONTROL_LAW,
                 unavailable: np.ndarray | None = None) -> None:
        self.model = model
        self.config = config
        self.intake = intake
        self.window = window
        self._hop_samples = hop_samples
        # the lever's own model (None: PLA is predicted from the other channels like any channel) and the
        # samples it reads (0: its evidence is not used)
        self.lever_model = lever_model
        self._lever_history = lever_history if lever_model is not None else 0
        self._lever_inputs = list(lever_model.inputs) if lever_model is not None else []
        self.tail = model.tail if model is not None else np.zeros(N_CH)
        self.tail_r = model.tail_r if model is not None else np.zeros((N_CH + 1, N_CH))
        self.has_tail_r = bool(self.tail_r.any())  # a card from before the tails: sigma-based tails
        # channels the bundle has no model of: always left out, and not counted as left out (the
        # residual model was fit without them)
        self._unavailable = np.zeros(N_CH, bool) if unavailable is None else np.asarray(unavailable, bool)
        self.model_error = np.zeros(N_CH)  # the residual model's own p99.9 error now, noise sigmas
        self.sigma_r = np.full(N_CH, np.nan)  # the latest hop's noise sigmas, units of R
        # the windows' residuals: the prediction at each point, kept while a window still holds it
        self._points = window_points(window)
        self._point_cache = _PointCache()
        self._combos: dict[tuple[int, int, int], int] = {}  # (stream 1's, stream 2's offset, left-out bits) -> id
        # the lever model's residual series, by the readings it ran on (see lever_residuals)
        self._lever_cache: dict[bytes, np.ndarray] = {}
        # per recent hop: mean residual per channel (sigmas), the channels left out, the histories
        self._recent_residual: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._without: dict[tuple[int, bool], np.ndarray] = {}  # this hop's evidence with a channel left out
        # the channels left out and the histories of the last residual_hops + BASELINE_LAG hops, the
        # channels left out now, and the evidence BASELINE_LAG hops ago (with a channel left out too)
        self._older: list[tuple[np.ndarray, np.ndarray]] = []
        self._want = np.zeros(N_CH, bool)
        self._base: dict[int | None, np.ndarray] = {}
        self._hop_means: list[np.ndarray] = []  # the last 8 hops' residual means, for the shape of a fault

    def _combo_id(self, combo: tuple[int, int, int]) -> int:
        """The id of (stream 1's and stream 2's offset from stream 0, the bits of the channels left out)."""
        if combo not in self._combos:
            self._combos[combo] = len(self._combos)
        return self._combos[combo]

    @property
    def lever(self) -> bool:
        """Is the lever's evidence its own model's?"""
        return bool(self._lever_history)

    def hop_residuals(self, hops: np.ndarray, before_tick: list[np.ndarray], lost: np.ndarray,
                      latched: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per hop: (mean residual per channel over the hop's samples in noise sigmas (9,), the channels
        left out of the predictions (9,) bool, the nine aligned histories (T, 9) it came from, their
        noise sigmas in units of R (9,)).

        The nine channels' histories are aligned by sample index (the three messages are sent
        together every 10 ms). Left out: the channels latched faulty now and those lost at the hop;
        a hop where another channel lacks an unbroken history gets NaN. :meth:`_decide` recomputes a
        hop whose left-out set has changed since (a latch or a reset earlier in the same batch).
        """
        short = HISTORY - 1 + self._hop_samples
        # the lever's longer history where a hop has it, else as much as it has (at least ``short``):
        # the other channels' evidence needs only ``short``, 2.8 s after a start or a gap, where
        # waiting for a full lever history would hold it back until HISTORY - 1 + W (7.67 s at W = 512)
        # and find a bias begun before then late
        hist = aligned_history(self.intake, hops, before_tick, max(short, self._lever_history), at_least=short)
        left_out = lost[hops] | latched[None, :]
        out = np.full((len(hops), N_CH), np.nan)
        for mask in np.unique(left_out, axis=0):
            sel = np.flatnonzero((left_out == mask).all(axis=1))
            out[sel] = self.residual_means(hist[sel], mask)
        sigma = noise_in_r(hist[:, -short:])  # (hops, 9): for the model's own error in sigmas (NaN: unknown)
        return [(out[h], left_out[h], hist[h], sigma[h]) for h in range(len(hops))]

    def window_residuals(self, hops: np.ndarray, before_tick: list[np.ndarray], lost: np.ndarray,
                         latched: np.ndarray) -> np.ndarray:
        """(hops, W, 9) float32: each channel's residual over its window, as ``canmon.sim.dataset`` made
        them for training (``ResidualModel.window_residuals``), with the channels latched faulty or
        lost left out of the predictions; NaN where not known (a history not all there, a channel
        left out, too many left out). The CNN then classifies that window alone.

        A window's points (every STEP-th sample back from its last) are the last hop's, shifted by
        the hop: each point's prediction is computed once, by the first hop that holds it, and kept
        by its samples' absolute indices and the channels left out, rather than all of a window's
        points at every hop.
        """
        assert self.model is not None
        W, n_points = self.window, int(self._points[0]) + 1
        left_out = lost[hops] | latched[None, :]
        # the history each hop has: the shortest unbroken one of the messages whose channels are used
        # (shorter than the full one after a start or a gap: the window's first residuals are NaN then)
        length = np.full(len(hops), HISTORY - 1 + W)
        for m, st in enumerate(self.intake.streams):
            used = ~left_out[:, self.intake.msg_of_channel == m].all(axis=1)
            length = np.where(used, np.minimum(length, unbroken_length(st, before_tick[m][hops])), length)
        ok = (left_out & ~self._unavailable).sum(axis=1) <= self.config.thresholds.residual_max_left_out
        valid = np.where(ok & (length >= W), np.minimum(n_points - 1, (length - HISTORY) // STEP), -1)  # newest k
        end = np.stack([st.base + before_tick[m][hops] for m, st in enumerate(self.intake.streams)], axis=1)
        bits = left_out @ (1 << np.arange(N_CH))
        if len(self._combos) + len(hops) > _KEY_COMBOS:  # ids run out (streams that slip a lot): start again
            self._combos, self._point_cache = {}, _PointCache()
        # a point is kept by its sample (stream 0's absolute index), the other streams' offsets from it and
        # the channels left out: one int64, the sample times _KEY_COMBOS plus the id of the other three
        combo = np.array([self._combo_id((int(end[h, 1] - end[h, 0]), int(end[h, 2] - end[h, 0]), int(bits[h])))
                          for h in range(len(hops))], np.int64)
        cand_h, cand_k = np.nonzero(np.arange(n_points)[None, :] <= valid[:, None])  # each hop's points, k rising
        keys = (end[cand_h, 0] - 1 - STEP * cand_k) * _KEY_COMBOS + combo[cand_h]
        # the points not kept yet, each from the hop that holds it nearest its end (the first such hop)
        new = ~self._point_cache.holds(keys)
        order = np.lexsort((cand_h[new], cand_k[new], keys[new]))
        nk, nh, nkk = keys[new][order], cand_h[new][order], cand_k[new][order]
        first = np.ones(len(nk), bool)
        first[1:] = nk[1:] != nk[:-1]
        own_h, own_k, own_key = nh[first], nkk[first], nk[first]
        newest = np.full(len(hops), -1)
        np.maximum.at(newest, own_h, own_k)
        todo = np.flatnonzero(newest >= 0)
        for b, kmax in sorted({(int(bits[h]), int(newest[h])) for h in todo.tolist()}, key=lambda g: g[::-1]):
            sel = todo[(bits[todo] == b) & (newest[todo] == kmax)]
            mask = left_out[sel[0]]
            T = HISTORY + STEP * kmax
            u = normalised(aligned_history(self.intake, hops[sel], before_tick, T), mask)
            at = T - 1 - STEP * np.arange(kmax + 1)
            pred = self.model.predict_normalised(bin_features(u, 0, at), mask)  # (g, kmax + 1, 9)
            row = np.full(len(hops), -1)
            row[sel] = np.arange(len(sel))
            mine = row[own_h] >= 0
            self._point_cache.add(own_key[mine], pred[row[own_h[mine]], own_k[mine]])
        # each window: its readings less the predictions of its points
        out = np.full((len(hops), W, N_CH), np.nan, np.float32)
        has = np.flatnonzero(valid >= 0)
        if len(has):
            P = np.full((len(hops), n_points, N_CH), np.nan)
            P[cand_h, cand_k] = self._point_cache.get(keys)
            P = P[has]
            u = normalised(aligned_history(self.intake, hops[has], before_tick, W), None)
            r = (u - P[:, self._points]).astype(np.float32)
            if self.lever_model is not None:
                # the lever's: its own model, over the history each hop has (as residual.lever_window runs it)
                span = np.minimum(length[has], HISTORY - 1 + W)
                for n in np.unique(span).tolist():
                    sel = np.flatnonzero(span == n)
                    lever = self.lever_residuals(aligned_history(self.intake, hops[has[sel]], before_tick, n), None)
                    r[sel, :, PLA] = lever[:, -W:]
                r[left_out[has][:, NL] | left_out[has][:, T1], :, PLA] = np.nan
            r[np.broadcast_to(left_out[has][:, None, :], r.shape)] = np.nan
            out[has] = r
            oldest = int(end[:, 0].max()) - 1 - STEP * n_points - 2 * self._hop_samples
            if len(self._point_cache) > 4 * n_points:
                self._point_cache.keep_from(oldest * _KEY_COMBOS)
        return out

    def residual_means(self, hist: np.ndarray, left_out: np.ndarray, lever: bool = True) -> np.ndarray:
        """hist (g, T, 9) -> (g, 9) mean residual of the last hop in noise sigmas (NaN: unknown;
        the lever's too with ``lever=False``, which spares its model's run)."""
        assert self.model is not None
        out = np.full((len(hist), N_CH), np.nan)
        if (left_out & ~self._unavailable).sum() > self.config.thresholds.residual_max_left_out:
            return out  # the model was trained with one channel missing at most: no evidence
        short = hist[:, -(HISTORY - 1 + self._hop_samples):]
        full = np.flatnonzero(~np.isnan(short[:, :, ~left_out]).any(axis=(1, 2)))
        if len(full):
            h = short[full]
            r = self.model.mean_residuals(h, self._hop_samples, left_out)  # (g, 9), units of R
            if self.model.nuisance is not None:  # each channel's share of what the others show moving together
                r = self.model.nuisance.remove(r, left_out)
            sigma = noise_in_r(h)  # (g, 9)
            out[full] = np.where(left_out, np.nan, r / sigma)
            if lever and self._lever_history and not left_out[PLA]:
                # the lever's: its own model's, over the longer history, or as much of it as the hop
                # has after a start or a gap (as the window plane runs it: _window_residuals)
                hf = hist[full]
                have = np.isfinite(hf[:, :, self._lever_inputs]).all(axis=2).sum(axis=1)  # NaN lead only
                own = np.full(len(full), np.nan)
                for n in np.unique(have[have >= short.shape[1]]).tolist():
                    sel = np.flatnonzero(have == n)
                    own[sel] = self.lever_residuals(hf[sel, -n:], left_out)[:, -self._hop_samples:].mean(axis=1)
                out[full, PLA] = own / sigma[:, PLA]
        return out

    def lever_residuals(self, hist: np.ndarray, missing: np.ndarray | None) -> np.ndarray:
        """:func:`canmon.redundancy.lever.lever_residuals` of ``hist`` (g, T, 9), each history's run once: a hop's
        window plane, its evidence and its evidence without another channel (``_evidence_without``) run
        the lever's model over the same readings. Kept by a digest of the readings it reads (PLA, NL,
        T1), so that the model, whose per-sample loop is its cost, runs once per history however many
        ask, and no caller needs to know where its history came from."""
        if missing is not None and (missing[NL] or missing[T1]):
            return np.full(hist.shape[:2], np.nan)
        # (a digest, not the 12 KiB of readings: 1,024 of those would be 12 MiB of keys)
        keys = [hashlib.blake2b(row.tobytes(), digest_size=16).digest() for row in hist[:, :, self._lever_inputs]]
        todo = [i for i, k in enumerate(keys) if k not in self._lever_cache]
        assert self.lever_model is not None
        for i, r in zip(todo, self.lever_model.residuals(hist[todo]) if todo else ()):
            self._lever_cache[keys[i]] = r
        out = np.stack([self._lever_cache[k] for k in keys])
        for old in list(self._lever_cache)[: max(0, len(self._lever_cache) - _LEVER_CACHE)]:
            del self._lever_cache[old]  # the oldest first (dicts keep insertion order)
        return out

    def evidence(self, hop: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None,
                 latched: np.ndarray) -> np.ndarray:
        """Each channel's mean residual over the last ``residual_hops`` hops (noise sigmas; NaN: unknown).

        The hops are kept with their histories; when the channels left out change (one latched
        faulty, or reset), the kept hops are recomputed without them, so a fault found on one
        channel stops weighing on the others' evidence at once.
        """
        cfg = self.config
        self._without, self._base = {}, {}
        if hop is None:
            self._older = []
            return np.full(N_CH, np.nan)
        res, left_out, hist, sigma = hop
        want = left_out | latched
        self._want = want
        self._older = [*self._older[-(cfg.thresholds.residual_hops + BASELINE_LAG - 1):], (left_out, hist)]
        self._recent_residual = [*self._recent_residual[-(cfg.thresholds.residual_hops - 1):], (res, left_out, hist)]
        self._hop_means = [*self._hop_means[-7:], res]
        kept = []
        for r, used, h in self._recent_residual:
            if not np.array_equal(used | want, used):
                used = used | want
                r = self.residual_means(h[None], used)[0]
            kept.append((r, used, h))
        self._recent_residual = kept
        # what the model itself can be off by now, in this hop's noise sigmas (its card's tails in
        # units of R, for the channel left out now, if one is)
        used = kept[-1][1] & ~self._unavailable
        row = 1 + int(np.flatnonzero(used)[0]) if used.sum() == 1 else 0
        tail = self.tail_r[row].copy()
        if self._lever_history and self.lever_model is not None:
            tail[PLA] = self.lever_model.tail_r
        if cfg.thresholds.residual_noise_power:  # a channel quieter than those that predict it
            ratio = np.maximum(np.nan_to_num(noise_ratio(sigma), nan=1.0), 1.0)
            tail = tail * ratio**cfg.thresholds.residual_noise_power
        if cfg.thresholds.tail_scale:  # a bundle's per-channel calibration of the model's error (canmon learn)
            tail = tail * np.asarray(cfg.thresholds.tail_scale, np.float64)
        self.model_error = tail / np.nan_to_num(sigma, nan=1.0)
        self.sigma_r = sigma  # this hop's noise sigmas, units of R
        if len(kept) < cfg.thresholds.residual_hops:
            return np.full(N_CH, np.nan)
        return np.mean([r for r, _, _ in kept], axis=0)

    def residual_shape(self, ch: int) -> int | None:
        """Bias or drift, from the channel's hop residuals: still growing, away from zero, is a drift
        (None until 6 hops of them are there to tell)."""
        m = np.array([r[ch] for r in self._hop_means])
        if len(m) < 6 or not np.isfinite(m[-6:]).all():
            return None
        recent, older = float(np.mean(m[-2:])), float(np.mean(m[-6:-4]))  # 1 s apart
        growing = recent * older > 0 and abs(recent) - abs(older) > self.config.thresholds.drift_growth
        return int(FaultClass.drift if growing else FaultClass.bias)

    def evidence_without(self, ch: int, lever: bool = False) -> np.ndarray:
        """Every channel's evidence over the kept hops with ``ch`` left out too (NaN where that leaves
        too many out for the model; the lever's unless ``lever``). Kept for the hop: one vote's checks ask
        for the same channel left out up to four times."""
        if (ch, lever) not in self._without:
            gone = np.zeros(N_CH, bool)
            gone[ch] = True
            self._without[ch, lever] = self._mean_evidence([(used, h) for _, used, h in self._recent_residual],
                                                           gone, lever)
        return self._without[ch, lever]

    def _mean_evidence(self, hops: list[tuple[np.ndarray, np.ndarray]], also_out: np.ndarray,
                       lever: bool) -> np.ndarray:
        """The mean over ``hops`` (the channels each left out, its history) of their residual means
        with ``also_out`` left out too: evidence recomputed for another set of channels left out."""
        return np.mean([self.residual_means(h[None], used | also_out, lever)[0] for used, h in hops], axis=0)

    def baseline(self, gone: int | None = None) -> np.ndarray:
        """Every channel's evidence ``BASELINE_LAG`` hops before this one, with the channels left out
        now (and ``gone`` too; NaN where unknown, the lever's always). Kept for the hop."""
        if gone not in self._base:
            n = self.config.thresholds.residual_hops
            base = np.full(N_CH, np.nan)
            if len(self._older) == n + BASELINE_LAG:
                extra = np.zeros(N_CH, bool)
                if gone is not None:
                    extra[gone] = True
                base = self._mean_evidence(self._older[:n], self._want | extra, lever=False)
            self._base[gone] = base
        return self._base[gone]
