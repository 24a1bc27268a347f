"""The decision's rules, one small pure function each (docs/monitor.md tells why each rule is there).

A rule takes what one hop saw of one channel (:class:`Seen`: its vote and the per-window checks as
flags), the hop's residual evidence as an array, the config and, where it must ask whether the
evidence is this channel's own, the hop's leave-one-out checks (:class:`Checks`; the monitor's are a
:class:`canmon.monitor.isolation.Isolation`). It returns a plain value and keeps no state:
:func:`canmon.monitor.decide.decide_hop` applies them in order, with the streaks and latches.

- residual gating: :func:`residual_doubt` (:func:`evidence_doubt` where the channel has evidence,
  :func:`awaits_evidence` just after a start or a gap, :func:`gate_doubt`, the engine-transient gate,
  elsewhere); a window on a rail is never doubtful;
- :func:`residual_alone_vote`: without a CNN vote, evidence well beyond the model's own error, this
  channel's own, is a bias or drift vote by itself;
- :func:`pulse_vote`: isolated strong pulses and a jump are a spike vote where the CNN sees none;
- :func:`spike_without_jump`, :func:`unsure_periodic`, :func:`rejects_vote`: the votes that end a streak;
- :func:`holds_jump`: a jump the vote does not explain starts a streak without a class;
- :func:`candidate_classes`, :func:`choose_class`: the class with the largest summed probability over
  the streak, among those that fit the latest window; :func:`waits_for_next_vote`,
  :func:`held_spike_waits`: a class not sure enough yet keeps the streak for a hop;
- :func:`hops_needed`: the confirmation count for the class found and the evidence beside it;
- :func:`misfit_channels`: the channels that say the models do not fit this engine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from canmon.health import FaultClass, Health
from canmon.monitor.config import N_CH, PLA, MonitorConfig
from canmon.monitor.evidence import HopView

SLOW = (FaultClass.bias, FaultClass.drift)  # what an engine transient can look like
QUICK = (FaultClass.short_circuit, FaultClass.open_circuit, FaultClass.drift)  # with the range check
N_CLASSES = len(FaultClass)
PULSE_PROB = 0.5 * np.eye(N_CLASSES)[FaultClass.spike]  # the pulse check's spike vote: half a CNN vote


class Checks(Protocol):
    """The leave-one-out checks of one hop's evidence that the rules ask (see
    :class:`canmon.monitor.isolation.Isolation`, which is one)."""

    def need(self, ch: int, transient: bool) -> float: ...

    def leans_on_another(self, ch: int, evidence: np.ndarray, need: float, transient: bool = False) -> bool: ...

    def kept_without(self, ch: int, need: float, evidence: np.ndarray, transient: bool) -> bool: ...

    def strongest_without(self, ch: int) -> tuple[int | None, float]: ...

    def lever_leans_on_its_inputs(self, evidence: np.ndarray, transient: bool) -> bool: ...


@dataclass(frozen=True)
class Seen:
    """What one hop saw of one channel: its vote (class index, probabilities) and the per-window
    checks of :class:`~canmon.monitor.evidence.HopView` as flags; ``transient``: the rest of the
    engine moves (:func:`is_transient`)."""

    ch: int
    cls: int
    prob: np.ndarray
    abrupt: bool = False  # a one-sample jump no engine makes
    at_rail: bool = False  # the range check gave the class
    pulses: bool = False  # isolated sharp pulses, quiet after
    crowded: bool = False  # more samples off their running median than a spike makes
    sparse: bool = False  # samples off: no more than a spike's pulses
    strong: bool = False  # pulses pulse_vote_sigmas off
    lined: bool = False  # a spectral line stands out of the noise
    transient: bool = False

    @classmethod
    def of(cls, hop: HopView, ch: int, transient: bool) -> Seen:
        """Channel ``ch``'s part of ``hop`` (which must hold its vote)."""
        vote, prob = hop.votes[ch]
        return cls(ch, vote, prob, abrupt=ch in hop.abrupt, at_rail=ch in hop.at_rail, pulses=ch in hop.pulses,
                   crowded=ch in hop.crowded, sparse=ch in hop.sparse, strong=ch in hop.strong,
                   lined=ch in hop.lined, transient=transient)


def is_transient(ch: int, recent: Collection[int], cfg: MonitorConfig) -> bool:
    """The rest of the engine moves: ``transient_channels`` other channels among those whose level
    moved within the last ``transient_hops`` hops (``recent``)."""
    return len(set(recent) - {ch}) >= cfg.thresholds.transient_channels


def uses_residual(ch: int, lever: bool) -> bool:
    """Does the residual evidence weigh ``ch``'s votes: every channel's, the lever's only where its
    evidence is its own model's (``lever``)."""
    return ch != PLA or lever


def strongest_other(evidence: np.ndarray, ch: int) -> float:
    """The largest evidence of the channels other than ``ch``, never the lever's: the learned model's
    lever residual is large in every transient, and the lever's own model's echoes NL's faults (an NL
    drift would be held back as weaker than the lever's echo of it)."""
    mag = np.abs(np.where(np.isfinite(evidence), evidence, 0.0))
    mag[PLA] = 0.0
    return float(np.max(np.delete(mag, ch)))


# --- residual gating --------------------------------------------------------------------------------


def evidence_doubt(seen: Seen, evidence: np.ndarray, checks: Checks) -> bool:
    """Is the vote doubtful by the channel's evidence (finite): analytical redundancy. Any vote with
    evidence under the need; a bias or drift vote also where the evidence is not this channel's
    own: weaker than another's while, with this channel left out, the others still disagree (a fault
    here moves their predictions; one elsewhere stays), or another channel's fault seen through the
    predictions, or, for the lever, a fault of NL or T1 (its model runs on them). A lever bias that
    jumped needs no more: no lever move through G(s) jumps, and the lever's model is slow (the
    spool's lag) or blind (the schedule's ends)."""
    ch, cls, transient = seen.ch, seen.cls, seen.transient
    need = checks.need(ch, transient)
    e = abs(evidence[ch])
    doubtful = e < need or (cls in SLOW and e < strongest_other(evidence, ch)
                            and checks.kept_without(ch, need, evidence, transient))
    doubtful = doubtful or (cls in SLOW and checks.leans_on_another(ch, evidence, need, transient))
    doubtful = doubtful or (ch == PLA and cls in SLOW and checks.lever_leans_on_its_inputs(evidence, transient))
    return bool(doubtful and not (ch == PLA and cls == FaultClass.bias and seen.abrupt))


def awaits_evidence(ch: int, cfg: MonitorConfig, *, lever: bool, has_model: bool, fit: bool,
                    no_evidence: int) -> bool:
    """Does a channel without evidence wait for it: a residual model that fits, and no more than
    ``residual_wait_hops`` hops gone without (the residual's history, 2.8 s, and its hops are not
    there yet just after the start or a gap, where the transient gate alone raises false drifts)."""
    return bool(uses_residual(ch, lever) and has_model and fit and no_evidence <= cfg.thresholds.residual_wait_hops)


def gate_doubt(seen: Seen, evidence: np.ndarray, checks: Checks, cfg: MonitorConfig, *, lever: bool) -> bool:
    """The engine-transient gate, where the residual does not decide: a vote while the rest of the
    engine moves is doubtful (this channel's change is smooth like the engine's), unless a bias that
    jumped. The lever leads the engine by up to ~2 s, so its learned residual is large in every move
    and it is left to this gate; out of a transient the engine has answered the lever: an offset must
    show (``lever_residual_sigmas``) and be the lever's own (an NL drift moves the lever's prediction)."""
    ch, cls = seen.ch, seen.cls
    doubtful = seen.transient and not (cls == FaultClass.bias and seen.abrupt)
    if ch == PLA and not lever and not doubtful and np.isfinite(evidence[ch]):
        need = cfg.thresholds.lever_residual_sigmas
        doubtful = abs(evidence[ch]) < need or (cls in SLOW and checks.leans_on_another(
            ch, evidence, need, seen.transient))
    return bool(doubtful)


def residual_doubt(seen: Seen, evidence: np.ndarray, checks: Checks, cfg: MonitorConfig, *, lever: bool,
                   waiting: bool) -> bool:
    """Is the vote doubtful (a doubtful bias or drift vote does not count): never on a rail no engine
    reaches (the range check is evidence enough); by :func:`evidence_doubt` where the channel has
    evidence; while it waits for it (``waiting``: :func:`awaits_evidence`), always; else by the
    engine-transient gate (:func:`gate_doubt`)."""
    if seen.at_rail:
        return False
    if uses_residual(seen.ch, lever) and np.isfinite(evidence[seen.ch]):
        return evidence_doubt(seen, evidence, checks)
    if waiting:
        return True
    return gate_doubt(seen, evidence, checks, cfg, lever=lever)


def residual_alone_vote(seen: Seen, evidence: np.ndarray, checks: Checks, cfg: MonitorConfig, *, lever: bool,
                        own_error: float, shape: Callable[[int], int | None]) -> int | None:
    """The residual's vote where the CNN's is normal: an offset too small, or a drift too slow, for the
    CNN to see in one window. Stricter than a vote's need: ``residual_alone_sigmas`` (``..._transient``)
    and ``residual_alone_tail`` times the model's own error (``own_error``), this channel's own, and
    the others consistent once this channel is left out (as they are where the model takes no
    second channel left out, else a latched bias elsewhere keeps a fast drift unseen for seconds).
    The class is ``shape(ch)``, bias or drift by the residual's growth; None: no vote."""
    ch, transient = seen.ch, seen.transient
    if not (seen.cls == FaultClass.normal and uses_residual(ch, lever) and np.isfinite(evidence[ch])):
        return None
    e, t = abs(evidence[ch]), cfg.thresholds
    alone = max(t.residual_alone_sigmas_transient if transient else t.residual_alone_sigmas,
                t.residual_alone_tail * own_error)
    if (e >= alone and not checks.leans_on_another(ch, evidence, alone, transient)
            and not (ch == PLA and checks.lever_leans_on_its_inputs(evidence, transient))):
        _, others = checks.strongest_without(ch)
        if math.isinf(others):
            others = strongest_other(evidence, ch)
        if others < max(t.residual_sigmas, 0.5 * e):
            return shape(ch)
    return None


# --- the window checks ------------------------------------------------------------------------------


def pulse_vote(seen: Seen, cfg: MonitorConfig) -> bool:
    """Is it a spike vote of the pulse check's (:data:`PULSE_PROB`), whatever the CNN says: isolated
    pulses, quiet after, far beyond any noise (``pulse_vote_sigmas``), and a jump no engine makes,
    where the CNN sees nothing abrupt (it is slow to see a lone small pulse, or the lever's): a
    normal, bias or drift vote, or (``pulse_vote_unlined``) a periodic one without a spectral line
    (the CNN can call a train of lever pulses periodic the hop after the first)."""
    cls = seen.cls
    return bool(cfg.thresholds.pulse_vote and seen.strong and seen.abrupt and not seen.crowded and not seen.at_rail
                and (cls in (FaultClass.normal, *SLOW) or (cfg.thresholds.pulse_vote_unlined and not seen.lined
                                                           and cls == FaultClass.periodic_disturbance)))


def spike_without_jump(seen: Seen) -> bool:
    """A spike vote in a window without a jump no engine makes (through G(s)), or one more crowded
    than a spike makes: no spike."""
    return seen.cls == FaultClass.spike and (not seen.abrupt or seen.crowded)


def unsure_periodic(seen: Seen, cfg: MonitorConfig) -> bool:
    """A periodic vote in an engine transient less sure than ``transient_periodic_p``: a transient seen
    through a pressure's dynamics can pass for a slow oscillation."""
    return bool(seen.cls == FaultClass.periodic_disturbance and seen.transient
                and seen.prob[seen.cls] < cfg.thresholds.transient_periodic_p)


def holds_jump(seen: Seen, doubtful: bool, cfg: MonitorConfig) -> bool:
    """Is the hop held (``hold_jumps``): a jump no engine makes, not on a rail nor in a crowded window,
    that the vote does not explain: normal, a doubtful bias or drift, a drift, or a spike without a
    spike's few pulses (an oscillation's crests). Something abrupt at the window's very end (a
    spike's first pulse, a periodic disturbance's first crest), where the CNN has never seen a fault
    begin (its training windows have their onset by 75 %): it starts a streak, or keeps one going,
    without a class, and the next hop's vote names it."""
    cls = seen.cls
    return bool(cfg.thresholds.hold_jumps and seen.abrupt and not seen.crowded and not seen.at_rail and (
        cls == FaultClass.normal or (doubtful and cls in SLOW) or cls == FaultClass.drift
        or (cls == FaultClass.spike and not seen.sparse)))


def rejects_vote(seen: Seen, doubtful: bool, cfg: MonitorConfig) -> bool:
    """Does the vote end the channel's streak: normal, a doubtful bias or drift, a spike without a
    jump, an unsure periodic vote in a transient."""
    return bool(seen.cls == FaultClass.normal or (doubtful and seen.cls in SLOW) or spike_without_jump(seen)
                or unsure_periodic(seen, cfg))


# --- the class and the confirmation -----------------------------------------------------------------


def candidate_classes(streak_prob: np.ndarray, seen: Seen) -> np.ndarray:
    """The streak's summed probabilities with the classes that do not fit the latest window (which has
    seen most of the fault) at -1: normal; a spike where the window is crowded (an earlier spike vote
    may have been a periodic disturbance's first crests) or where neither the CNN nor the pulse check
    sees one now (a bias step at a window's very end can pass for a pulse's start); a short or open
    circuit off the rails (the CNN can call a large bias one). A new array."""
    p = streak_prob.copy()
    p[FaultClass.normal] = -1.0
    if seen.crowded or (not seen.pulses and seen.cls != FaultClass.spike):
        p[FaultClass.spike] = -1.0
    if not seen.at_rail:
        p[[FaultClass.short_circuit, FaultClass.open_circuit]] = -1.0
    return p


def choose_class(p: np.ndarray) -> Health | None:
    """The class of largest summed probability (:func:`candidate_classes`); None where none fits."""
    return None if p.max() <= 0.0 else Health(int(np.argmax(p)))


def waits_for_next_vote(found: Health, seen: Seen, cfg: MonitorConfig) -> bool:
    """Keep the streak and decide next hop: a spike vote the pulse check does not see, the CNN less sure
    than ``sure_spike_p`` (a periodic disturbance just begun looks like one, 28-35 Hz, 0.3 s in); a
    periodic disturbance found on a vote less sure than ``periodic_latest_p`` (the CNN grows surer of a
    real oscillation as the window sees more of it; of noise it takes for one, less sure a hop later)."""
    cls, prob = seen.cls, seen.prob
    if cls == FaultClass.spike and not seen.pulses and prob[cls] < cfg.thresholds.sure_spike_p:
        return True
    return bool(found == cls == FaultClass.periodic_disturbance and prob[cls] < cfg.thresholds.periodic_latest_p)


def hops_needed(found: Health, seen: Seen, cfg: MonitorConfig, *, lever: bool, evidence: float,
                doubtful: bool) -> int:
    """Consecutive faulty hops that confirm ``found`` on this hop's vote (``evidence``: the channel's).
    ``confirm`` an abrupt fault, ``confirm_slow`` a bias or drift; the lever's bias or drift
    ``confirm_lever``, the time the engine takes to answer, unless it jumped (a bias step) or its
    own model's evidence is there (that has seen the engine answer); a periodic disturbance without a
    spectral line at least ``confirm_periodic_unlined`` (the CNN's periodic calls in noise do not
    last); ``confirm_quick`` where a second kind of evidence agrees with the vote (the range check on
    a short, open circuit or drift; isolated pulses and a CNN ``quick_spike_p`` sure on a spike); at
    most ``confirm_bias_step`` for a bias with a jump that the residual confirms (CNN, jump, residual)."""
    ch, cls, prob, t = seen.ch, seen.cls, seen.prob, cfg.thresholds
    lever_wait = ch == PLA and not (found == FaultClass.bias and seen.abrupt) and not (
        lever and np.isfinite(evidence))
    needed = cfg.confirm if found not in SLOW else t.confirm_lever if lever_wait else cfg.confirm_slow
    if found == FaultClass.periodic_disturbance and not seen.lined:
        needed = max(needed, t.confirm_periodic_unlined)
    if found == cls and ((found in QUICK and seen.at_rail) or (
            found == FaultClass.spike and seen.pulses and prob[cls] >= t.quick_spike_p)):
        needed = t.confirm_quick
    if (found == cls == FaultClass.bias and uses_residual(ch, lever) and seen.abrupt
            and np.isfinite(evidence) and not doubtful):
        needed = min(needed, t.confirm_bias_step)
    return needed


def held_spike_waits(found: Health, seen: Seen, cfg: MonitorConfig, *, held: bool, streak: int, needed: int,
                     by_pulses: bool) -> bool:
    """A spike found on a held jump and fewer than ``needed`` votes since waits for another hop unless
    the vote is the pulse check's, the pulses are strong, or the CNN is as sure as for a quick spike
    (``quick_spike_p`` with pulses, else ``sure_spike_p``): a periodic disturbance's first crests
    (the CNN less sure of a spike, then periodic), a lone pulse (the CNN only half sure a hop later)."""
    cls, t = seen.cls, cfg.thresholds
    sure = found == cls and seen.prob[cls] >= (t.quick_spike_p if seen.pulses else t.sure_spike_p)
    return bool(found == FaultClass.spike and held and streak - 1 < needed
                and not (by_pulses or seen.strong or sure))


# --- do the models fit ------------------------------------------------------------------------------


def over_need(evidence: np.ndarray, checks: Checks) -> list[int]:
    """The channels whose evidence is at least its need out of a transient."""
    return [ch for ch in range(N_CH) if np.isfinite(evidence[ch]) and abs(evidence[ch]) >= checks.need(ch, False)]


def misfit_channels(evidence: np.ndarray, checks: Checks, without: Callable[[int], np.ndarray],
                    cfg: MonitorConfig) -> list[int]:
    """The channels over their need (:func:`over_need`), or none where ``mismatch_channels`` of them
    are and leaving one of them out (``without(k)``: the evidence with channel k left out) leaves
    fewer than ``mismatch_channels - 1`` others over: one sensor's fault moves its own residual and,
    through the predictions that lean on it, several others (an NL drift moves T25's, P3's, T5's and
    the lever's); an engine the models were not fit to moves most of them whichever is left out."""
    over = over_need(evidence, checks)
    if len(over) >= cfg.thresholds.mismatch_channels:
        left = min(len([c for c in over_need(without(k), checks) if c != k]) for k in over)
        if left < cfg.thresholds.mismatch_channels - 1:
            over = []
    return over
