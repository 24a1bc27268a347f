"""The decision layer: each channel's votes, checked against the per-window checks and the residual
evidence, confirmed over consecutive hops and latched (docs/monitor.md tells why each rule is there).

The rules are pure functions in :mod:`canmon.monitor.rules`; here they are applied in order, hop by
hop, to each channel's :class:`DecisionState` by :func:`decide_hop`, a pure function of (state, this
hop's votes and checks, its evidence, config). :class:`Decider` is the stateful wrapper the monitor
holds.

- a range check runs beside the CNN (:mod:`canmon.monitor.checks`): a window on a rail is a short or
  open circuit, unless the CNN says drift and the window has no jump;
- a CNN bias/drift vote counts only with residual evidence that is this channel's own
  (:mod:`canmon.monitor.evidence`, :mod:`canmon.monitor.isolation`); without a residual, while the
  engine moves (``transient_channels`` other channels within ``transient_hops``), it does not count
  (:func:`~canmon.monitor.rules.residual_doubt`);
- without a CNN vote, evidence well beyond the model's own error that leaves the others consistent is a
  bias (or a drift, while it grows) by itself (:func:`~canmon.monitor.rules.residual_alone_vote`);
- a spike vote needs a jump no engine makes through G(s) and a window no more crowded than a spike
  makes; isolated strong pulses are a spike vote where the CNN sees none
  (:func:`~canmon.monitor.rules.pulse_vote`);
- a jump the CNN's vote does not explain starts a streak without a class (``hold_jumps``,
  :func:`~canmon.monitor.rules.holds_jump`);
- ``confirm`` consecutive faulty hops confirm an abrupt fault, ``confirm_slow`` a bias or drift,
  ``confirm_quick`` where a second kind of evidence agrees (:func:`~canmon.monitor.rules.hops_needed`);
  the class is the fault class with the largest summed probability over those hops
  (:func:`~canmon.monitor.rules.candidate_classes`); a confirmed fault is latched until a
  ``MonitorReset`` frame (:func:`reset_channels`); a channel whose signal is lost starts again
  (:func:`lose_signal`);
- where the models do not fit the engine (:func:`~canmon.monitor.rules.misfit_channels`, ``mismatch_hops``
  hops in a row), residual evidence counts for nothing from then on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from canmon.bus.codec import ALL_CHANNELS
from canmon.channels import NAMES
from canmon.health import LEVEL_FAULTS, FaultClass, Health
from canmon.monitor.config import N_CH, T1, MonitorConfig
from canmon.monitor.evidence import HopView, ResidualEvidence
from canmon.monitor.intake import Counters
from canmon.monitor.isolation import Isolation
from canmon.monitor.rules import (
    N_CLASSES,
    PULSE_PROB,
    Checks,
    Seen,
    awaits_evidence,
    candidate_classes,
    choose_class,
    held_spike_waits,
    holds_jump,
    hops_needed,
    is_transient,
    misfit_channels,
    pulse_vote,
    rejects_vote,
    residual_alone_vote,
    residual_doubt,
    waits_for_next_vote,
)
from canmon.monitor.status import Detection, SignalLoss

__all__ = ["DecisionState", "Decider", "EvidenceView", "decide_hop", "latched_mask",
           "lose_signal", "reset_channels"]


@dataclass
class DecisionState:
    """Each channel's decision state between hops (every field per channel unless said)."""

    health: list[Health] = field(default_factory=lambda: [Health.not_available] * N_CH)
    latched: list[Health | None] = field(default_factory=lambda: [None] * N_CH)  # the confirmed fault
    last_class: list[FaultClass] = field(default_factory=lambda: [FaultClass.normal] * N_CH)  # for display
    lost: list[bool] = field(default_factory=lambda: [False] * N_CH)
    streak: np.ndarray = field(default_factory=lambda: np.zeros(N_CH, np.int64))  # faulty hops in a row
    held: np.ndarray = field(default_factory=lambda: np.zeros(N_CH, bool))  # the streak began with a held jump
    streak_prob: np.ndarray = field(default_factory=lambda: np.zeros((N_CH, N_CLASSES)))  # summed over it
    no_evidence: np.ndarray = field(default_factory=lambda: np.zeros(N_CH, np.int64))  # hops in a row without
    # per recent hop (the last transient_hops): the channels whose level moved, T1 aside
    recent_moving: list[frozenset[int]] = field(default_factory=list)
    # the models do not fit this engine: (when it was found, the channels whose evidence was over its
    # need then); residual evidence counts for nothing after it (the window and range checks decide)
    mismatch: tuple[float, tuple[int, ...]] | None = None
    mismatch_hops: int = 0  # hops in a row the evidence said so

    def copy(self) -> DecisionState:
        """A copy that shares nothing mutable with this one."""
        return DecisionState(list(self.health), list(self.latched), list(self.last_class), list(self.lost),
                             self.streak.copy(), self.held.copy(), self.streak_prob.copy(), self.no_evidence.copy(),
                             list(self.recent_moving), self.mismatch, self.mismatch_hops)

    def clear_streak(self, ch: int) -> None:
        """Start a channel's streak again: no faulty hops, no held jump, nothing summed."""
        self.streak[ch] = 0
        self.held[ch] = False
        self.streak_prob[ch] = 0

    def set_health(self, ch: int, state: Health) -> bool:
        """Set a channel's health; True if it changed."""
        if self.health[ch] == state:
            return False
        self.health[ch] = state
        return True


@dataclass(frozen=True)
class EvidenceView:
    """One hop's residual evidence as the decision reads it. ``checks`` and the callables only read the
    evidence of the hop (:class:`~canmon.monitor.evidence.ResidualEvidence` after its ``evidence``
    call for that hop, and :class:`~canmon.monitor.isolation.Isolation` over it)."""

    values: np.ndarray  # each channel's evidence, noise sigmas (NaN: none)
    own_error: np.ndarray  # the model's own error now, noise sigmas (older cards: its tails in sigmas)
    checks: Checks  # the leave-one-out checks
    without: Callable[[int], np.ndarray]  # every channel's evidence with a channel left out too
    shape: Callable[[int], int | None]  # bias or drift by a channel's residuals (None: not known yet)
    lever: bool = True  # the lever's evidence is its own model's
    has_model: bool = True  # a residual model runs

    @classmethod
    def of(cls, ev: ResidualEvidence, iso: Isolation, values: np.ndarray) -> EvidenceView:
        """The view of ``ev`` (advanced to this hop) and its checks ``iso``; ``values``: its evidence."""
        return cls(values, ev.model_error if ev.has_tail_r else ev.tail, iso, ev.evidence_without,
                   ev.residual_shape, ev.lever, ev.model is not None)


def decide_hop(state: DecisionState, b: float, hop: HopView, evidence: EvidenceView,
               cfg: MonitorConfig) -> tuple[DecisionState, bool, list[Detection]]:
    """Decide one hop at frame time ``b``: (the state after it, whether a channel's health changed,
    the faults confirmed).

    A pure function of its arguments: ``state``, ``hop`` and ``evidence`` are not changed (the new
    state is a copy) and ``evidence``'s checks are only asked (the monitor's keep what they computed
    for the hop, which changes no answer), so the same arguments give the same result.
    """
    s = state.copy()
    moving = frozenset(hop.moving - {T1})  # the inlet temperature follows the flight, not the engine
    s.recent_moving = [*s.recent_moving[-(cfg.thresholds.transient_hops - 1):], moving]
    recent = frozenset().union(*s.recent_moving)
    values = evidence.values
    if s.mismatch is None:
        over = misfit_channels(values, evidence.checks, evidence.without, cfg)
        s.mismatch_hops = s.mismatch_hops + 1 if len(over) >= cfg.thresholds.mismatch_channels else 0
        if s.mismatch_hops >= cfg.thresholds.mismatch_hops:
            s.mismatch = (b, tuple(over))
    if s.mismatch is not None:
        values = np.full(N_CH, np.nan)
    windowed = np.isin(np.arange(N_CH), list(hop.votes))  # the channels with a window
    s.no_evidence = np.where(np.isfinite(values), 0, s.no_evidence + windowed)
    lever, checks = evidence.lever, evidence.checks
    changed = False
    found_now: list[Detection] = []
    for ch in range(N_CH):
        if s.lost[ch] or ch not in hop.votes:
            continue
        seen = Seen.of(hop, ch, is_transient(ch, recent, cfg))
        s.last_class[ch] = FaultClass(seen.cls)
        if s.latched[ch] is not None:
            continue
        waiting = awaits_evidence(ch, cfg, lever=lever, has_model=evidence.has_model, fit=s.mismatch is None,
                                  no_evidence=int(s.no_evidence[ch]))
        doubtful = residual_doubt(seen, values, checks, cfg, lever=lever, waiting=waiting)
        alone = residual_alone_vote(seen, values, checks, cfg, lever=lever, own_error=evidence.own_error[ch],
                                    shape=evidence.shape)
        if alone is not None:
            seen = _voting(seen, alone, np.eye(N_CLASSES)[alone])
        by_pulses = pulse_vote(seen, cfg)  # the vote is the pulse check's, not the CNN's
        if by_pulses:
            seen = _voting(seen, int(FaultClass.spike), PULSE_PROB)
        if holds_jump(seen, doubtful, cfg):
            s.held[ch] |= s.streak[ch] == 0
            s.streak[ch] = max(s.streak[ch], 1)
            continue
        if rejects_vote(seen, doubtful, cfg):
            s.clear_streak(ch)
            changed |= s.set_health(ch, Health.normal)
            continue
        s.streak[ch] += 1
        s.streak_prob[ch] += seen.prob
        p = candidate_classes(s.streak_prob[ch], seen)
        found = choose_class(p)
        if found is None or waits_for_next_vote(found, seen, cfg):
            continue  # no class fits the latest window yet, or not sure enough: keep the streak
        needed = hops_needed(found, seen, cfg, lever=lever, evidence=values[ch], doubtful=doubtful)
        if held_spike_waits(found, seen, cfg, held=bool(s.held[ch]), streak=int(s.streak[ch]), needed=needed,
                            by_pulses=by_pulses):
            continue
        if s.streak[ch] >= needed:
            s.latched[ch] = found
            found_now.append(Detection(b, NAMES[ch], found, float(p[found] / s.streak[ch])))
            changed |= s.set_health(ch, found)
        elif s.health[ch] == Health.not_available:
            changed |= s.set_health(ch, Health.normal)  # the window is full: no longer unknown
    return s, changed, found_now


def _voting(seen: Seen, cls: int, prob: np.ndarray) -> Seen:
    return Seen(seen.ch, cls, prob, seen.abrupt, seen.at_rail, seen.pulses, seen.crowded, seen.sparse, seen.strong,
                seen.lined, seen.transient)


def lose_signal(state: DecisionState, lost: list[bool]) -> tuple[DecisionState, bool, int]:
    """The channels' signals lost (or back) as ``lost`` says: (the new state, whether a health changed,
    how many channels were lost just now). A channel lost starts its streak again; one back shows its
    latched fault, or not_available until its window is full. ``state`` is not changed."""
    s = state.copy()
    changed, timeouts = False, 0
    for ch, now in enumerate(lost):
        if now and not s.lost[ch]:
            timeouts += 1
            s.clear_streak(ch)
        s.lost[ch] = now
        if now:
            changed |= s.set_health(ch, Health.signal_lost)
        elif s.health[ch] == Health.signal_lost:
            changed |= s.set_health(ch, s.latched[ch] or Health.not_available)
    return s, changed, timeouts


def reset_channels(state: DecisionState, ch: int) -> DecisionState:
    """A ``MonitorReset`` of channel ``ch`` (``ALL_CHANNELS``: every one; another number: none): its
    latch and streak cleared, its health normal unless lost or not yet known. ``state`` is not changed."""
    s = state.copy()
    for c in range(N_CH) if ch == ALL_CHANNELS else ([ch] if 0 <= ch < N_CH else []):
        s.latched[c] = None
        s.clear_streak(c)
        if not s.lost[c] and s.health[c] != Health.not_available:
            s.health[c] = Health.normal
    return s


def latched_mask(latched: list[Health | None]) -> np.ndarray:
    """Channels latched with a fault that moves their level (a spike or a periodic disturbance leaves
    the level, and the channel's use for the others' predictions, in place)."""
    return np.array([h in LEVEL_FAULTS for h in latched])


class Decider:
    """Each channel's health, hop by hop: holds the :class:`DecisionState`, advances the residual
    evidence (``ev``) to each hop and applies :func:`decide_hop`; :meth:`decide` takes one hop's
    :class:`HopView`. Keeps every detection and every signal lost, and counts timeouts and resets in
    ``counters``."""

    def __init__(self, config: MonitorConfig, ev: ResidualEvidence, counters: Counters) -> None:
        self.config = config
        self.ev = ev
        self.iso = Isolation(ev, config)
        self.counters = counters
        self.state = DecisionState()
        self.detections: list[Detection] = []
        self.signal_lost: list[SignalLoss] = []  # in the order they began
        self._lost_since: dict[int, int] = {}  # channel -> its open entry in signal_lost
        self.hop_evidence = np.full(N_CH, np.nan)  # the latest hop's evidence

    @property
    def health(self) -> list[Health]:
        return self.state.health

    @property
    def latched(self) -> list[Health | None]:
        return self.state.latched

    @property
    def last_class(self) -> list[FaultClass]:
        """The latest window's class, for display."""
        return self.state.last_class

    @property
    def lost(self) -> list[bool]:
        return self.state.lost

    @property
    def mismatch(self) -> tuple[float, tuple[int, ...]] | None:
        """(when the models were found not to fit this engine, the channels over their need then)."""
        return self.state.mismatch

    def decide(self, b: float, hop: HopView) -> bool:
        """Decide one hop (frame time b) from what it saw; True if a channel's health changed."""
        values = self.ev.evidence(hop.residual, self.latched_mask())
        self.hop_evidence = values
        self.state, changed, found = decide_hop(self.state, b, hop, EvidenceView.of(self.ev, self.iso, values),
                                                self.config)
        self.detections.extend(found)
        return changed

    def update_lost(self, lost: list[bool], at: float) -> bool:
        """The channels' signals lost (or back) as ``lost`` says at the tick at frame time ``at``."""
        before = self.state.lost
        self.state, changed, timeouts = lose_signal(self.state, lost)
        self.counters.timeouts += timeouts
        for ch, (was, now) in enumerate(zip(before, lost)):
            if now and not was:
                self._lost_since[ch] = len(self.signal_lost)
                self.signal_lost.append(SignalLoss(NAMES[ch], at))
            elif was and not now and ch in self._lost_since:
                i = self._lost_since.pop(ch)
                self.signal_lost[i] = SignalLoss(NAMES[ch], self.signal_lost[i].start, at)
        return changed

    def reset(self, ch: int) -> None:
        self.counters.resets += 1
        self.state = reset_channels(self.state, ch)

    def latched_mask(self) -> np.ndarray:
        """Channels latched with a fault that moves their level (:func:`latched_mask`)."""
        return latched_mask(self.state.latched)

