"""The decision layer's rules (canmon.monitor.rules), one or more tests each, on constructed inputs, and
decide_hop / lose_signal / reset_channels as pure functions of the decision state."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import pytest

from canmon.bus.codec import ALL_CHANNELS
from canmon.channels import INDEX
from canmon.health import FaultClass, Health
from canmon.monitor import HopView, MonitorConfig
from canmon.monitor.config import N_CH, PLA
from canmon.monitor.decide import DecisionState, EvidenceView, decide_hop, latched_mask, lose_signal, reset_channels
from canmon.monitor.rules import (
    PULSE_PROB,
    Seen,
    awaits_evidence,
    candidate_classes,
    choose_class,
    evidence_doubt,
    gate_doubt,
    held_spike_waits,
    holds_jump,
    hops_needed,
    is_transient,
    misfit_channels,
    over_need,
    pulse_vote,
    rejects_vote,
    residual_alone_vote,
    residual_doubt,
    spike_without_jump,
    strongest_other,
    unsure_periodic,
    uses_residual,
    waits_for_next_vote,
)

CFG = MonitorConfig()
TH = CFG.thresholds
T45, P3, NL, T5 = INDEX["T45"], INDEX["P3"], INDEX["NL"], INDEX["T5"]
C = FaultClass


def probs(**p: float) -> np.ndarray:
    """A probability vector: the classes named, the rest on normal."""
    out = np.zeros(len(FaultClass))
    for name, v in p.items():
        out[FaultClass[name]] = v
    out[FaultClass.normal] += 1.0 - out.sum()
    return out


def seen(cls: FaultClass, p: float = 0.95, ch: int = T45, **flags: bool) -> Seen:
    return Seen(ch, int(cls), probs(**{cls.name: p}) if cls != C.normal else probs(), **flags)


def evidence(**by_channel: float) -> np.ndarray:
    """Every channel's evidence 0 but those named (noise sigmas)."""
    e = np.zeros(N_CH)
    for name, v in by_channel.items():
        e[INDEX[name]] = v
    return e


@dataclass
class FakeChecks:
    """Leave-one-out checks with fixed answers (see canmon.monitor.rules.Checks)."""

    need_of: float = 3.0
    leans: bool = False
    kept: bool = False
    without: tuple[int | None, float] = (None, 0.0)
    lever_inputs: bool = False
    asked: list[str] = field(default_factory=list)

    def need(self, ch: int, transient: bool) -> float:
        return self.need_of

    def leans_on_another(self, ch: int, evidence: np.ndarray, need: float, transient: bool = False) -> bool:
        self.asked.append("leans_on_another")
        return self.leans

    def kept_without(self, ch: int, need: float, evidence: np.ndarray, transient: bool) -> bool:
        self.asked.append("kept_without")
        return self.kept

    def strongest_without(self, ch: int) -> tuple[int | None, float]:
        return self.without

    def lever_leans_on_its_inputs(self, evidence: np.ndarray, transient: bool) -> bool:
        return self.lever_inputs


# --- small helpers --------------------------------------------------------------------------------


def test_a_transient_is_enough_other_channels_moving() -> None:
    assert is_transient(T45, {P3, NL}, CFG)
    assert not is_transient(T45, {T45, NL}, CFG)  # the channel itself does not count
    assert not is_transient(T45, set(), CFG)


def test_the_lever_uses_the_residual_only_with_its_own_model() -> None:
    assert uses_residual(T45, lever=False) and uses_residual(PLA, lever=True)
    assert not uses_residual(PLA, lever=False)


def test_strongest_other_leaves_out_the_channel_and_the_lever() -> None:
    e = evidence(T45=9.0, PLA=20.0, P3=-4.0)
    e[NL] = np.nan
    assert strongest_other(e, T45) == 4.0
    assert strongest_other(e, P3) == 9.0


# --- residual gating ------------------------------------------------------------------------------


def test_a_bias_vote_with_evidence_under_the_need_is_doubtful() -> None:
    assert evidence_doubt(seen(C.bias), evidence(T45=2.5), FakeChecks(need_of=3.0))


def test_a_bias_vote_over_the_need_and_strongest_is_not_doubtful() -> None:
    checks = FakeChecks(need_of=3.0, kept=True)
    assert not evidence_doubt(seen(C.bias), evidence(T45=5.0, P3=4.0), checks)
    assert "kept_without" not in checks.asked  # the strongest needs no leave-one-out


def test_a_bias_vote_weaker_than_another_is_doubtful_only_where_the_others_still_disagree() -> None:
    e = evidence(T45=5.0, P3=8.0)
    assert evidence_doubt(seen(C.bias), e, FakeChecks(kept=True))
    assert not evidence_doubt(seen(C.bias), e, FakeChecks(kept=False))


def test_evidence_leaning_on_another_channel_makes_a_slow_vote_doubtful_not_a_spike() -> None:
    e = evidence(T45=6.0)
    assert evidence_doubt(seen(C.drift), e, FakeChecks(leans=True))
    assert not evidence_doubt(seen(C.spike, abrupt=True), e, FakeChecks(leans=True))


def test_the_levers_evidence_explained_by_its_inputs_is_doubtful_but_not_a_lever_bias_that_jumped() -> None:
    e = evidence(PLA=6.0)
    assert evidence_doubt(seen(C.drift, ch=PLA), e, FakeChecks(lever_inputs=True))
    assert not evidence_doubt(seen(C.drift, ch=PLA), e, FakeChecks(lever_inputs=False))
    assert not evidence_doubt(seen(C.bias, ch=PLA, abrupt=True), evidence(PLA=1.0), FakeChecks())
    assert evidence_doubt(seen(C.bias, ch=PLA), evidence(PLA=1.0), FakeChecks())


def test_a_channel_waits_for_its_evidence_a_while_after_a_start_or_gap() -> None:
    kw = {"lever": True, "has_model": True, "fit": True}
    assert awaits_evidence(T45, CFG, no_evidence=TH.residual_wait_hops, **kw)
    assert not awaits_evidence(T45, CFG, no_evidence=TH.residual_wait_hops + 1, **kw)
    assert not awaits_evidence(T45, CFG, no_evidence=0, lever=True, has_model=False, fit=True)
    assert not awaits_evidence(T45, CFG, no_evidence=0, lever=True, has_model=True, fit=False)
    assert not awaits_evidence(PLA, CFG, no_evidence=0, lever=False, has_model=True, fit=True)


def test_the_transient_gate_doubts_slow_votes_while_the_engine_moves_but_not_a_bias_that_jumped() -> None:
    none = np.full(N_CH, np.nan)
    assert gate_doubt(seen(C.bias, transient=True), none, FakeChecks(), CFG, lever=True)
    assert not gate_doubt(seen(C.bias, transient=True, abrupt=True), none, FakeChecks(), CFG, lever=True)
    assert not gate_doubt(seen(C.drift), none, FakeChecks(), CFG, lever=True)


def test_the_levers_learned_residual_out_of_a_transient_must_show_the_offset() -> None:
    assert gate_doubt(seen(C.bias, ch=PLA), evidence(PLA=TH.lever_residual_sigmas - 0.5), FakeChecks(), CFG,
                      lever=False)
    assert not gate_doubt(seen(C.bias, ch=PLA), evidence(PLA=TH.lever_residual_sigmas + 0.5), FakeChecks(), CFG,
                          lever=False)
    assert gate_doubt(seen(C.drift, ch=PLA), evidence(PLA=9.0), FakeChecks(leans=True), CFG, lever=False)


def test_residual_doubt_picks_the_rule_and_a_rail_is_never_doubtful() -> None:
    checks, none = FakeChecks(need_of=3.0), np.full(N_CH, np.nan)
    assert residual_doubt(seen(C.bias), evidence(T45=1.0), checks, CFG, lever=True, waiting=False)
    assert not residual_doubt(seen(C.bias, at_rail=True), evidence(T45=1.0), checks, CFG, lever=True, waiting=True)
    assert residual_doubt(seen(C.bias), none, checks, CFG, lever=True, waiting=True)
    assert not residual_doubt(seen(C.bias), none, checks, CFG, lever=True, waiting=False)  # the gate: steady
    assert residual_doubt(seen(C.bias, transient=True), none, checks, CFG, lever=True, waiting=False)


def test_the_residual_alone_votes_where_the_cnn_sees_nothing() -> None:
    def vote(e: np.ndarray, checks: FakeChecks | None = None, own_error: float = 0.0,
             s: Seen | None = None) -> int | None:
        return residual_alone_vote(s or seen(C.normal), e, checks or FakeChecks(), CFG, lever=True,
                                   own_error=own_error, shape=lambda ch: int(C.drift))

    assert vote(evidence(T45=8.0)) == C.drift
    assert vote(evidence(T45=TH.residual_alone_sigmas - 0.1)) is None
    assert vote(evidence(T45=4.5), s=seen(C.normal, transient=True)) is None  # stricter in a transient
    assert vote(evidence(T45=8.0), own_error=8.0 / TH.residual_alone_tail + 1.0) is None  # the model's error
    assert vote(evidence(T45=8.0), FakeChecks(leans=True)) is None
    assert vote(evidence(T45=8.0), FakeChecks(without=(P3, 5.0))) is None  # the others disagree without it
    # where the model takes no second channel left out, the others as they are
    assert vote(evidence(T45=8.0, P3=5.0), FakeChecks(without=(None, np.inf))) is None
    assert vote(evidence(T45=8.0, P3=1.0), FakeChecks(without=(None, np.inf))) == C.drift
    assert vote(evidence(T45=8.0), s=seen(C.bias)) is None  # the CNN's vote stands
    assert residual_alone_vote(seen(C.normal), evidence(T45=8.0), FakeChecks(), CFG, lever=True, own_error=0.0,
                               shape=lambda ch: None) is None  # too early to tell bias from drift


# --- the window checks ----------------------------------------------------------------------------


def test_strong_isolated_pulses_with_a_jump_are_a_spike_vote() -> None:
    assert pulse_vote(seen(C.normal, strong=True, abrupt=True), CFG)
    assert pulse_vote(seen(C.bias, strong=True, abrupt=True), CFG)
    assert not pulse_vote(seen(C.normal, strong=True), CFG)  # no jump
    assert not pulse_vote(seen(C.normal, strong=True, abrupt=True, crowded=True), CFG)
    assert not pulse_vote(seen(C.normal, strong=True, abrupt=True, at_rail=True), CFG)
    assert pulse_vote(seen(C.periodic_disturbance, strong=True, abrupt=True), CFG)
    assert not pulse_vote(seen(C.periodic_disturbance, strong=True, abrupt=True, lined=True), CFG)
    assert not pulse_vote(seen(C.normal, strong=True, abrupt=True), MonitorConfig.of(pulse_vote=False))
    assert PULSE_PROB[C.spike] == 0.5 and PULSE_PROB.sum() == 0.5


def test_a_spike_vote_without_a_jump_is_rejected() -> None:
    assert spike_without_jump(seen(C.spike))
    assert spike_without_jump(seen(C.spike, abrupt=True, crowded=True))
    assert not spike_without_jump(seen(C.spike, abrupt=True))
    assert not spike_without_jump(seen(C.bias))
    assert rejects_vote(seen(C.spike), doubtful=False, cfg=CFG)
    assert not rejects_vote(seen(C.spike, abrupt=True), doubtful=False, cfg=CFG)


def test_an_unsure_periodic_vote_in_a_transient_is_rejected() -> None:
    p = TH.transient_periodic_p
    assert unsure_periodic(seen(C.periodic_disturbance, p - 0.1, transient=True), CFG)
    assert not unsure_periodic(seen(C.periodic_disturbance, p + 0.05, transient=True), CFG)
    assert not unsure_periodic(seen(C.periodic_disturbance, p - 0.1), CFG)
    assert rejects_vote(seen(C.periodic_disturbance, p - 0.1, transient=True), doubtful=False, cfg=CFG)


def test_normal_and_doubtful_slow_votes_end_a_streak() -> None:
    assert rejects_vote(seen(C.normal), doubtful=False, cfg=CFG)
    assert rejects_vote(seen(C.bias), doubtful=True, cfg=CFG)
    assert not rejects_vote(seen(C.bias), doubtful=False, cfg=CFG)
    assert not rejects_vote(seen(C.short_circuit, at_rail=True), doubtful=True, cfg=CFG)  # not a slow class


def test_a_jump_the_vote_does_not_explain_is_held() -> None:
    assert holds_jump(seen(C.normal, abrupt=True), doubtful=False, cfg=CFG)
    assert holds_jump(seen(C.bias, abrupt=True), doubtful=True, cfg=CFG)
    assert not holds_jump(seen(C.bias, abrupt=True), doubtful=False, cfg=CFG)
    assert holds_jump(seen(C.drift, abrupt=True), doubtful=False, cfg=CFG)
    assert holds_jump(seen(C.spike, abrupt=True), doubtful=False, cfg=CFG)  # not a spike's few pulses
    assert not holds_jump(seen(C.spike, abrupt=True, sparse=True), doubtful=False, cfg=CFG)
    assert not holds_jump(seen(C.normal), doubtful=False, cfg=CFG)
    assert not holds_jump(seen(C.normal, abrupt=True, crowded=True), doubtful=False, cfg=CFG)
    assert not holds_jump(seen(C.normal, abrupt=True, at_rail=True), doubtful=False, cfg=CFG)
    assert not holds_jump(seen(C.normal, abrupt=True), doubtful=False, cfg=MonitorConfig.of(hold_jumps=False))


# --- the class and the confirmation ---------------------------------------------------------------


def test_the_class_is_the_largest_summed_probability_of_those_the_window_fits() -> None:
    total = probs(bias=0.6, short_circuit=1.8, spike=1.6) + probs(bias=0.9)
    before = total.copy()
    p = candidate_classes(total, seen(C.bias))
    assert np.array_equal(total, before)  # a new array
    assert p[C.normal] == p[C.spike] == p[C.short_circuit] == p[C.open_circuit] == -1.0
    assert choose_class(p) == Health.bias
    # on the rail, a short circuit fits; with pulses (or a spike vote), a spike does
    assert choose_class(candidate_classes(total, seen(C.bias, at_rail=True))) == Health.short_circuit
    assert choose_class(candidate_classes(total, seen(C.bias, pulses=True))) == Health.spike
    assert choose_class(candidate_classes(total, seen(C.spike, abrupt=True))) == Health.spike
    assert choose_class(candidate_classes(total, seen(C.spike, pulses=True, crowded=True))) == Health.bias


def test_no_class_is_chosen_where_none_fits() -> None:
    assert choose_class(candidate_classes(probs(short_circuit=1.0), seen(C.short_circuit))) is None


def test_an_unsure_spike_or_periodic_vote_waits_a_hop() -> None:
    assert waits_for_next_vote(Health.spike, seen(C.spike, TH.sure_spike_p - 0.01, abrupt=True), CFG)
    assert not waits_for_next_vote(Health.spike, seen(C.spike, TH.sure_spike_p + 0.005, abrupt=True), CFG)
    assert not waits_for_next_vote(Health.spike, seen(C.spike, 0.5, abrupt=True, pulses=True), CFG)
    assert waits_for_next_vote(Health.periodic_disturbance, seen(C.periodic_disturbance, 0.8), CFG)
    assert not waits_for_next_vote(Health.periodic_disturbance, seen(C.periodic_disturbance, 0.95), CFG)
    assert not waits_for_next_vote(Health.bias, seen(C.periodic_disturbance, 0.5), CFG)


def test_hops_needed_by_class_and_evidence() -> None:
    def needed(found: Health, s: Seen, *, lever: bool = True, e: float = 6.0, doubtful: bool = False,
               cfg: MonitorConfig = CFG) -> int:
        return hops_needed(found, s, cfg, lever=lever, evidence=e, doubtful=doubtful)

    assert needed(Health.short_circuit, seen(C.short_circuit)) == CFG.confirm
    # a window on a rail: the range check and the CNN agree
    assert needed(Health.short_circuit, seen(C.short_circuit, at_rail=True)) == TH.confirm_quick
    assert needed(Health.bias, seen(C.bias)) == CFG.confirm_slow
    assert needed(Health.bias, seen(C.bias, abrupt=True)) == TH.confirm_bias_step
    assert needed(Health.bias, seen(C.bias, abrupt=True), doubtful=True) == CFG.confirm_slow
    assert needed(Health.bias, seen(C.bias, abrupt=True), e=np.nan) == CFG.confirm_slow
    assert needed(Health.bias, seen(C.bias, ch=PLA), lever=False) == TH.confirm_lever
    assert needed(Health.bias, seen(C.bias, ch=PLA)) == CFG.confirm_slow  # its own model saw the engine answer
    assert needed(Health.bias, seen(C.bias, ch=PLA, abrupt=True), lever=False) == CFG.confirm_slow
    assert needed(Health.periodic_disturbance, seen(C.periodic_disturbance)) == TH.confirm_periodic_unlined
    assert needed(Health.periodic_disturbance, seen(C.periodic_disturbance, lined=True)) == CFG.confirm
    assert needed(Health.spike, seen(C.spike, 0.95, abrupt=True, pulses=True)) == TH.confirm_quick
    assert needed(Health.spike, seen(C.spike, 0.85, abrupt=True, pulses=True)) == CFG.confirm
    assert needed(Health.bias, seen(C.drift)) == CFG.confirm_slow  # the latest vote is not the class found


def test_a_spike_on_a_held_jump_and_one_vote_waits_unless_the_evidence_is_strong() -> None:
    s = seen(C.spike, 0.95, abrupt=True)
    kw = {"held": True, "streak": 2, "needed": 2}
    assert held_spike_waits(Health.spike, s, CFG, by_pulses=False, **kw)
    assert not held_spike_waits(Health.spike, s, CFG, by_pulses=True, **kw)
    assert not held_spike_waits(Health.spike, seen(C.spike, 0.95, abrupt=True, strong=True), CFG, by_pulses=False,
                                **kw)
    assert not held_spike_waits(Health.spike, seen(C.spike, 0.999, abrupt=True), CFG, by_pulses=False, **kw)
    assert not held_spike_waits(Health.spike, s, CFG, by_pulses=False, held=False, streak=2, needed=2)
    assert not held_spike_waits(Health.spike, s, CFG, by_pulses=False, held=True, streak=3, needed=2)


def test_the_models_misfit_where_many_channels_are_over_their_need_whichever_is_left_out() -> None:
    e = evidence(T45=5.0, P3=5.0, NL=5.0, T5=5.0, P5=1.0)
    checks = FakeChecks(need_of=3.0)
    assert over_need(e, checks) == sorted([T45, P3, NL, T5])
    assert misfit_channels(e, checks, lambda k: e, CFG) == sorted([T45, P3, NL, T5])
    # one channel's fault: with it left out the others fall under their need
    one = evidence(**{"NL": 5.0})
    assert misfit_channels(e, checks, lambda k: one if k == NL else e, CFG) == []
    assert misfit_channels(evidence(T45=5.0, P3=5.0), checks, lambda k: e, CFG) == sorted([T45, P3])  # too few


# --- the decision state -----------------------------------------------------------------------------


def hop(votes: dict[int, tuple[FaultClass, np.ndarray]], **sets: set[int]) -> HopView:
    return HopView(votes={ch: (int(c), p) for ch, (c, p) in votes.items()}, **sets)


def normal_votes() -> dict[int, tuple[FaultClass, np.ndarray]]:
    return {ch: (C.normal, probs()) for ch in range(N_CH)}


def view(values: np.ndarray, checks: FakeChecks | None = None) -> EvidenceView:
    return EvidenceView(values, np.zeros(N_CH), checks or FakeChecks(), lambda k: values, lambda ch: None)


def started() -> DecisionState:
    """A state whose channels all have a health (their windows full)."""
    return DecisionState(health=[Health.normal] * N_CH)


def assert_same(a: DecisionState, b: DecisionState) -> None:
    for f in fields(DecisionState):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, f.name


def test_decide_hop_is_a_pure_function_of_its_arguments() -> None:
    votes = {**normal_votes(), T45: (C.short_circuit, probs(short_circuit=0.97)), P3: (C.bias, probs(bias=0.9))}
    h = hop(votes, at_rail={T45}, abrupt={P3}, moving={NL, T5})
    ev = view(evidence(P3=6.0))
    state = started()
    state.streak[P3], state.streak_prob[P3] = 2, 2 * probs(bias=0.9)
    kept = state.copy()
    first = decide_hop(state, 1.0, h, ev, CFG)
    assert_same(state, kept)  # not changed
    second = decide_hop(state, 1.0, h, ev, CFG)
    assert_same(first[0], second[0])
    assert first[1:] == second[1:] and first[1] is True
    assert [(d.channel, d.health) for d in first[2]] == [("P3", Health.bias), ("T45", Health.short_circuit)]
    assert first[0] is not state and first[0].recent_moving == [frozenset({NL, T5})]


def test_a_rail_confirms_a_short_circuit_in_confirm_quick_hops() -> None:
    votes = {**normal_votes(), T45: (C.short_circuit, probs(short_circuit=0.97))}
    state, changed, found = decide_hop(started(), 1.0, hop(votes, at_rail={T45}), view(np.zeros(N_CH)), CFG)
    assert TH.confirm_quick == 1 and changed and state.latched[T45] == Health.short_circuit
    assert state.health[T45] == Health.short_circuit and [d.channel for d in found] == ["T45"]
    # off the rail the same vote is no short circuit (the CNN can call a large bias one)
    state, changed, found = decide_hop(started(), 1.0, hop(votes), view(np.zeros(N_CH)), CFG)
    assert not found and state.streak[T45] == 1


def test_a_held_jump_starts_a_streak_without_a_class() -> None:
    state, changed, found = decide_hop(started(), 1.0, hop(normal_votes(), abrupt={T45}), view(np.zeros(N_CH)), CFG)
    assert not changed and not found
    assert state.streak[T45] == 1 and state.held[T45] and not state.streak_prob[T45].any()
    # the next hop's vote names it; a normal one ends it
    state, _, _ = decide_hop(state, 1.25, hop(normal_votes()), view(np.zeros(N_CH)), CFG)
    assert state.streak[T45] == 0 and not state.held[T45]


def test_the_class_confirmed_is_the_streaks_not_the_latest_votes() -> None:
    state, e = started(), view(evidence(T45=8.0))
    found = []
    votes = [(C.bias, probs(bias=0.6, drift=0.3))] * 3 + [(C.drift, probs(drift=0.5, bias=0.4))]
    for k, (cls, p) in enumerate(votes):
        state, _, found = decide_hop(state, 1.0 + 0.25 * k, hop({**normal_votes(), T45: (cls, p)}), e, CFG)
        assert bool(found) == (k == CFG.confirm_slow - 1)
    assert found[0].health == Health.bias and found[0].probability == pytest.approx((3 * 0.6 + 0.4) / 4)


def test_a_latched_channel_stays_latched_until_reset() -> None:
    state = started()
    state.latched[T45], state.health[T45] = Health.bias, Health.bias
    for k in range(5):
        state, changed, found = decide_hop(state, 1.0 + 0.25 * k, hop(normal_votes()), view(np.zeros(N_CH)), CFG)
        assert not changed and not found
    assert state.latched[T45] == state.health[T45] == Health.bias
    assert latched_mask(state.latched).tolist() == [ch == T45 for ch in range(N_CH)]
    other = reset_channels(state, P3)
    assert other.latched[T45] == Health.bias
    cleared = reset_channels(state, T45)
    assert state.latched[T45] == Health.bias  # not changed
    assert cleared.latched[T45] is None and cleared.health[T45] == Health.normal
    assert reset_channels(state, ALL_CHANNELS).latched == [None] * N_CH


def test_signal_lost_clears_the_streak_and_shows_the_latch_when_back() -> None:
    state = started()
    state.streak[T45], state.held[T45], state.streak_prob[T45] = 3, True, probs(bias=0.9)
    state.latched[P3], state.health[P3] = Health.spike, Health.spike
    lost = [ch in (T45, P3) for ch in range(N_CH)]
    gone, changed, timeouts = lose_signal(state, lost)
    assert changed and timeouts == 2 and state.streak[T45] == 3  # not changed
    assert gone.streak[T45] == 0 and not gone.held[T45] and not gone.streak_prob[T45].any()
    assert gone.health[T45] == gone.health[P3] == Health.signal_lost
    assert lose_signal(gone, lost)[1:] == (False, 0)  # still lost: nothing new
    # a lost channel is not decided
    after, _, _ = decide_hop(gone, 1.0, hop({**normal_votes(), T45: (C.bias, probs(bias=0.9))}),
                             view(evidence(T45=8.0)), CFG)
    assert after.streak[T45] == 0
    back, changed, _ = lose_signal(gone, [False] * N_CH)
    assert changed and back.health[P3] == Health.spike and back.health[T45] == Health.not_available


def test_models_that_do_not_fit_are_found_and_their_evidence_ignored() -> None:
    e = evidence(T45=5.0, P3=5.0, NL=5.0, T5=5.0)
    state = started()
    for k in range(TH.mismatch_hops):
        assert state.mismatch is None
        state, _, _ = decide_hop(state, 1.0 + k, hop(normal_votes()), view(e), CFG)
    assert state.mismatch == (1.0 + TH.mismatch_hops - 1, tuple(sorted([T45, P3, NL, T5])))
    assert (state.no_evidence == 1).all()  # the evidence counts for nothing from the hop it was found
    state, _, _ = decide_hop(state, 9.0, hop(normal_votes()), view(e), CFG)
    assert (state.no_evidence == 2).all() and state.mismatch[0] == 1.0 + TH.mismatch_hops - 1
