"""The decision layer: each channel's votes, checked against the per-window checks and the residual
evidence, confirmed over consecutive hops and latched (docs/monitor.md tells why each rule is there).

- a range check runs beside the CNN (:mod:`canmon.monitor.checks`): a window on a rail is a short or
  open circuit, unless the CNN says drift and the window has no jump;
- a CNN bias/drift vote counts only with residual evidence that is this channel's own
  (:mod:`canmon.monitor.evidence`, :mod:`canmon.monitor.isolation`); without a residual, while the
  engine moves (``transient_channels`` other channels within ``transient_hops``), it does not count;
- without a CNN vote, evidence well beyond the model's own error that leaves the others consistent is a
  bias (or a drift, while it grows) by itself;
- a spike vote needs a jump no engine makes through G(s) and a window no more crowded than a spike
  makes; isolated strong pulses are a spike vote where the CNN sees none;
- a jump the CNN's vote does not explain starts a streak without a class (``hold_jumps``);
- ``confirm`` consecutive faulty hops confirm an abrupt fault, ``confirm_slow`` a bias or drift,
  ``confirm_quick`` where a second kind of evidence agrees; the class is the fault class with the largest
  summed probability over those hops; a confirmed fault is latched until a ``MonitorReset`` frame.
"""

from __future__ import annotations

import math

import numpy as np

from canmon.bus.codec import ALL_CHANNELS
from canmon.channels import NAMES
from canmon.health import LEVEL_FAULTS, FaultClass, Health
from canmon.monitor.config import N_CH, PLA, T1, MonitorConfig
from canmon.monitor.evidence import HopView, ResidualEvidence
from canmon.monitor.intake import Counters
from canmon.monitor.isolation import Isolation
from canmon.monitor.status import Detection

SLOW = (FaultClass.bias, FaultClass.drift)  # what an engine transient can look like
QUICK = (FaultClass.short_circuit, FaultClass.open_circuit, FaultClass.drift)  # with the range check


class Decider:
    """Each channel's health, hop by hop: the streaks of faulty votes, the latched faults, the
    channels lost; :meth:`decide` takes one hop's :class:`HopView`."""

    def __init__(self, config: MonitorConfig, ev: ResidualEvidence, counters: Counters) -> None:
        self.config = config
        self.ev = ev
        self.iso = Isolation(ev, config)
        self.counters = counters
        self.health = [Health.not_available] * N_CH
        self.latched: list[Health | None] = [None] * N_CH
        self.detections: list[Detection] = []
        self.last_class = [FaultClass.normal] * N_CH  # the latest window's class, for display
        self.hop_evidence = np.full(N_CH, np.nan)  # the latest hop's evidence
        self._streak = np.zeros(N_CH, np.int64)
        self._held = np.zeros(N_CH, bool)  # the streak began with a held jump, not a vote
        self._streak_prob = np.zeros((N_CH, len(FaultClass)))
        self._lost = [False] * N_CH
        self._recent_slow: list[set[int]] = []  # per recent hop: channels whose level moved
        self._no_evidence = np.zeros(N_CH, np.int64)  # hops in a row each channel has gone without evidence
        # the models do not fit this engine: (when it was found, the channels whose evidence was over its
        # need then); residual evidence counts for nothing after it (the window and range checks decide)
        self.mismatch: tuple[float, tuple[int, ...]] | None = None
        self._mismatch_hops = 0

    @property
    def lost(self) -> list[bool]:
        return self._lost

    def decide(self, b: float, hop: HopView) -> bool:
        """Decide one hop (frame time b) from what it saw; True if a channel's health changed."""
        cfg = self.config
        votes, abrupt, at_rail, pulses = hop.votes, hop.abrupt, hop.at_rail, hop.pulses
        crowded, sparse, strong = hop.crowded, hop.sparse, hop.strong
        moving = hop.moving - {T1}  # the inlet temperature follows the flight, not the engine
        self._recent_slow = [*self._recent_slow[-(cfg.transient_hops - 1):], moving]
        recent = set().union(*self._recent_slow)
        evidence = self.ev.evidence(hop.residual, self.latched_mask())
        self.hop_evidence = evidence
        self._check_fit(b, evidence)
        if self.mismatch is not None:
            evidence = np.full(N_CH, np.nan)
        windowed = np.isin(np.arange(N_CH), list(votes))  # the channels with a window
        self._no_evidence = np.where(np.isfinite(evidence), 0, self._no_evidence + windowed)
        mag = np.abs(np.where(np.isfinite(evidence), evidence, 0.0))
        lever = self.ev.lever  # the lever's evidence is its own model's (canmon.redundancy.lever)
        # never another channel's strongest: the learned model's lever residual is large in every
        # transient, and the lever's own model's echoes NL's faults (an NL drift would be held back as
        # weaker than the lever's echo of it)
        mag[PLA] = 0.0

        def strongest_other(ch: int) -> float:
            return float(np.max(np.delete(mag, ch)))

        changed = False
        for ch in range(N_CH):
            if self._lost[ch] or ch not in votes:
                continue
            cls, prob = votes[ch]
            by_pulses = False  # the vote is the pulse check's, not the CNN's
            self.last_class[ch] = FaultClass(cls)
            if self.latched[ch] is not None:
                continue
            # the rest of the engine moves too
            transient = len(recent - {ch}) >= cfg.transient_channels
            if (ch != PLA or lever) and np.isfinite(evidence[ch]):
                # analytical redundancy: a bias or drift must show against what the other channels
                # predict, and more than on any other; or, with this channel left out, the others
                # must agree among themselves (a fault here moves their predictions; one elsewhere stays)
                need = self.iso.need(ch, transient)
                e = abs(evidence[ch])
                doubtful = e < need or (cls in SLOW and e < strongest_other(ch)
                                        and self.iso.kept_without(ch, need, evidence, transient))
                # ... and it must be this channel's own: not another's fault seen through the predictions
                doubtful = doubtful or (cls in SLOW and self.iso.leans_on_another(ch, evidence, need, transient))
                # the lever's model runs on NL and T1: their own fault moves it
                doubtful = doubtful or (ch == PLA and cls in SLOW
                                        and self.iso.lever_leans_on_its_inputs(evidence, transient))
                # ... but a lever bias that jumped needs no more (no lever move through G(s) jumps, and
                # the lever's model is slow, the spool's lag, or blind, the schedule's ends)
                doubtful = doubtful and not (ch == PLA and cls == FaultClass.bias and ch in abrupt)
            elif ((ch != PLA or lever) and self.ev.model is not None and self.mismatch is None
                  and self._no_evidence[ch] <= cfg.residual_wait_hops):
                # the residual's history (2.8 s) and its hops are not there yet: just after the
                # start or a gap, where the transient gate alone raises false drifts; wait for them
                doubtful = True
            else:
                # ... and this channel's change is smooth like the engine's (the lever leads the
                # engine by up to ~2 s, so its residual is large in every move: it is left to this gate)
                doubtful = transient and not (cls == FaultClass.bias and ch in abrupt)
                if ch == PLA and not lever and not doubtful and np.isfinite(evidence[ch]):
                    # out of a transient the engine has answered the lever: an offset must show, and
                    # be the lever's own (an NL drift moves the lever's prediction: a false lever drift)
                    need = cfg.lever_residual_sigmas
                    doubtful = abs(evidence[ch]) < need or (cls in SLOW and self.iso.leans_on_another(
                        ch, evidence, need, transient))
            if cls == FaultClass.normal and (ch != PLA or lever) and np.isfinite(evidence[ch]):
                # the residual alone: an offset too small, or a drift too slow, for the CNN to see in
                # one window; stricter: well above what the model itself misses by on fault-free
                # flights, and the others consistent once this channel is left out
                e = abs(evidence[ch])
                own = self.ev.model_error[ch] if self.ev.has_tail_r else self.ev.tail[ch]  # older cards: sigmas
                alone = max(cfg.residual_alone_sigmas_transient if transient else cfg.residual_alone_sigmas,
                            cfg.residual_alone_tail * own)
                if (e >= alone and not self.iso.leans_on_another(ch, evidence, alone, transient)
                        and not (ch == PLA and self.iso.lever_leans_on_its_inputs(evidence, transient))):
                    _, others = self.iso.strongest_without(ch)
                    if math.isinf(others):
                        # one channel is left out already and the model takes no second: the others
                        # as they are (else a latched bias elsewhere keeps a fast drift unseen for seconds)
                        others = strongest_other(ch)
                    shape = self.ev.residual_shape(ch) if others < max(cfg.residual_sigmas, 0.5 * e) else None
                    if shape is not None:
                        cls = shape
                        prob = np.eye(len(FaultClass))[cls]
            if ch in at_rail:
                doubtful = False  # on a rail no engine reaches: the range check is evidence enough
            # a spike is a jump no engine makes (through G(s)); a window without one is no spike
            no_jump = cls == FaultClass.spike and (ch not in abrupt or ch in crowded)
            # an engine transient seen through a pressure's dynamics can pass for a slow oscillation
            unsure = cls == FaultClass.periodic_disturbance and transient and prob[cls] < cfg.transient_periodic_p
            if (cfg.pulse_vote and ch in strong and ch in abrupt and ch not in crowded and ch not in at_rail
                    and (cls in (FaultClass.normal, *SLOW) or (cfg.pulse_vote_unlined and ch not in hop.lined
                                                                and cls == FaultClass.periodic_disturbance))):
                # isolated pulses, quiet after, far beyond any noise, and a jump no engine makes: a spike
                # vote whatever the CNN says (it is slow to see a lone small pulse, or the lever's); never
                # a quick one. (pulse_vote_sigmas is well above 6 robust sigmas, where noise samples pass.)
                # A periodic call without a spectral line too: the CNN can call a train of lever pulses
                # periodic the hop after the first, which would reset their streak
                cls, prob = int(FaultClass.spike), 0.5 * np.eye(len(FaultClass))[FaultClass.spike]
                by_pulses, unsure = True, False
            if (cfg.hold_jumps and ch in abrupt and ch not in crowded and ch not in at_rail and (
                    cls == FaultClass.normal or (doubtful and cls in SLOW) or cls == FaultClass.drift
                    or (cls == FaultClass.spike and ch not in sparse))):
                # a jump no engine makes, in a window the CNN calls normal or a doubtful bias/drift, or
                # a spike without a spike's few pulses (an oscillation's crests): something abrupt at
                # the window's very end (the first pulse of a spike, the first crest of a periodic
                # disturbance), where the CNN has never seen a fault begin (its training windows have
                # their onset by 75 %). It starts a streak (or keeps one going), without a class: the
                # next hop's vote names it (a spike or a periodic disturbance is confirmed a hop sooner)
                self._held[ch] |= self._streak[ch] == 0
                self._streak[ch] = max(self._streak[ch], 1)
                continue
            if cls == FaultClass.normal or (doubtful and cls in SLOW) or no_jump or unsure:
                self._streak[ch] = 0
                self._held[ch] = False
                self._streak_prob[ch] = 0
                changed |= self._set(ch, Health.normal)
                continue
            self._streak[ch] += 1
            self._streak_prob[ch] += prob
            p = self._streak_prob[ch].copy()
            p[FaultClass.normal] = -1.0
            # the class must fit the latest window, which has seen most of the fault:
            if ch in crowded or (ch not in pulses and cls != FaultClass.spike):
                # no spike where more samples are off than any spike makes (an earlier hop's spike
                # vote may have been a periodic disturbance's first crests), nor where the CNN and the
                # pulse check now both see none (a bias step at the very end of a window can pass for
                # a pulse's start)
                p[FaultClass.spike] = -1.0
            if ch not in at_rail:
                # a short or open circuit sits on its rail (the CNN can call a large bias one)
                p[[FaultClass.short_circuit, FaultClass.open_circuit]] = -1.0
            if p.max() <= 0.0:
                continue  # no class fits the latest window yet: keep the streak, decide next hop
            if cls == FaultClass.spike and ch not in pulses and prob[cls] < cfg.sure_spike_p:
                # the CNN is unsure of a spike the pulse check does not see: a periodic disturbance
                # just begun looks like one (28-35 Hz, 0.3 s in); keep the streak, decide next hop
                continue
            found = Health(int(np.argmax(p)))
            if found == cls == FaultClass.periodic_disturbance and prob[cls] < cfg.periodic_latest_p:
                # the latest window has seen most of an oscillation: the CNN grows surer of a real one
                # (of noise it takes for one in steady flight, it is less sure a hop later); keep the
                # streak, decide next hop
                continue
            # the lever's bias or drift waits for the engine to have had time to answer, unless the
            # reading jumped: a bias step, which no lever move through G(s) makes
            lever_wait = ch == PLA and not (found == FaultClass.bias and ch in abrupt) and not (
                lever and np.isfinite(evidence[ch]))  # (its own model's evidence has seen the engine answer)
            needed = cfg.confirm if found not in SLOW else cfg.confirm_lever if lever_wait else cfg.confirm_slow
            if found == FaultClass.periodic_disturbance and ch not in hop.lined:
                # an oscillation the spectrum does not show yet (small, slow, or just begun) must last:
                # the CNN's periodic calls in noise do not (up to 3 hops: MonitorConfig.confirm_periodic_unlined)
                needed = max(needed, cfg.confirm_periodic_unlined)
            if found == cls and ((found in QUICK and ch in at_rail) or (
                    found == FaultClass.spike and ch in pulses and prob[cls] >= cfg.quick_spike_p)):
                needed = cfg.confirm_quick  # the CNN and a second kind of evidence agree
            if (found == cls == FaultClass.bias and (ch != PLA or lever) and ch in abrupt
                    and np.isfinite(evidence[ch]) and not doubtful):
                needed = min(needed, cfg.confirm_bias_step)  # three kinds of evidence: CNN, jump, residual
            sure = found == cls and prob[cls] >= (cfg.quick_spike_p if ch in pulses else cfg.sure_spike_p)
            if (found == FaultClass.spike and self._held[ch] and self._streak[ch] - 1 < needed
                    and not (by_pulses or ch in strong or sure)):
                # a spike on the held jump and one CNN vote needs that vote as sure as a quick one (a
                # periodic disturbance's first crests: the CNN less sure than that of a spike, then periodic), or
                # the pulse check's strong pulses beside it (a lone pulse, of which the CNN may be only
                # half sure a hop later)
                continue
            if self._streak[ch] >= needed:
                self.latched[ch] = found
                self.detections.append(Detection(b, NAMES[ch], found, float(p[found] / self._streak[ch])))
                changed |= self._set(ch, found)
            elif self.health[ch] == Health.not_available:
                changed |= self._set(ch, Health.normal)  # the window is full: no longer unknown
        return changed

    def _check_fit(self, b: float, evidence: np.ndarray) -> None:
        """Do the models fit this engine? Not where ``mismatch_channels`` channels' evidence is over its
        need at once, and stays so with any one channel left out, ``mismatch_hops`` hops in a row. One
        sensor's fault moves its own residual and, through the predictions that lean on it, several
        others (an NL drift moves T25's, P3's, T5's and the lever's): leaving that one channel out
        clears them. An engine the models were not fit to moves most of them together, whichever
        channel is left out, from the first evidence on."""
        if self.mismatch is not None:
            return
        cfg = self.config
        over = self._over_need(evidence)
        if len(over) >= cfg.mismatch_channels:
            left = min(len([c for c in self._over_need(self.ev.evidence_without(k)) if c != k]) for k in over)
            if left < cfg.mismatch_channels - 1:
                over = []  # one channel's fault, seen through the others' predictions
        self._mismatch_hops = self._mismatch_hops + 1 if len(over) >= cfg.mismatch_channels else 0
        if self._mismatch_hops >= cfg.mismatch_hops:
            self.mismatch = (b, tuple(over))

    def _over_need(self, evidence: np.ndarray) -> list[int]:
        """The channels whose evidence is at least its need out of a transient."""
        return [ch for ch in range(N_CH) if np.isfinite(evidence[ch]) and abs(evidence[ch]) >= self.iso.need(ch, False)]

    def _set(self, ch: int, state: Health) -> bool:
        if self.health[ch] == state:
            return False
        self.health[ch] = state
        return True

    def update_lost(self, lost: list[bool]) -> bool:
        changed = False
        for ch, now in enumerate(lost):
            if now and not self._lost[ch]:
                self.counters.timeouts += 1
                self._streak[ch] = 0
                self._held[ch] = False
                self._streak_prob[ch] = 0
            self._lost[ch] = now
            if now:
                changed |= self._set(ch, Health.signal_lost)
            elif self.health[ch] == Health.signal_lost:
                changed |= self._set(ch, self.latched[ch] or Health.not_available)
        return changed

    def reset(self, ch: int) -> None:
        targets = range(N_CH) if ch == ALL_CHANNELS else ([ch] if 0 <= ch < N_CH else [])
        self.counters.resets += 1
        for c in targets:
            self.latched[c] = None
            self._streak[c] = 0
            self._held[c] = False
            self._streak_prob[c] = 0
            if not self._lost[c] and self.health[c] != Health.not_available:
                self.health[c] = Health.normal

    def latched_mask(self) -> np.ndarray:
        """Channels latched with a fault that moves their level (a spike or a periodic disturbance
        leaves the level, and the channel's use for the others' predictions, in place)."""
        return np.array([h in LEVEL_FAULTS for h in self.latched])
