"""The monitor's settings (:class:`MonitorConfig`: the user's, and the bundle's :class:`Thresholds`) and the
facts of its time grid and channels."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from canmon.channels import DT, NAMES

TICK_S = 0.05
TICK_US = 50_000  # ticks live on the microsecond grid of the frame times: exact comparisons
MAX_TIME_S = 1e10  # |timestamp| beyond this (the year 2286) cannot be placed in time: rejected
N_CH = len(NAMES)
T1 = NAMES.index("T1")
PLA = NAMES.index("PLA")
NL = NAMES.index("NL")


@dataclass(frozen=True)
class Thresholds:
    """The decision's tuned settings: measured on the fault-free flights and fault campaigns of the
    engine a bundle was fit to (docs/decisions/ tells how each was chosen), so they belong to the model
    bundle, whose ``thresholds.json`` overrides them (``canmon learn`` writes ``tail_scale``). Not for a
    user to set; ``canmon campaign --set KEY=VALUE`` changes one to study it."""

    # the CNN's spike votes
    quick_spike_p: float = 0.9  # a spike vote with isolated pulses confirms in confirm_quick hops, the CNN this sure
    sure_spike_p: float = 0.99  # a spike vote without isolated pulses confirms only with the CNN this sure
    pulse_vote: bool = True  # isolated pulses and a jump are a spike vote where the CNN sees nothing abrupt
    pulse_vote_sigmas: float = 9.0  # ... pulses this many (robust) noise sigmas off their running median
    pulse_vote_unlined: bool = True  # ... and where the CNN sees a periodic disturbance the spectrum does not show
    pulse_shoulder_sigmas: float = 3.0  # a pulse's neighbours are no further than this (or PULSE_SHOULDER of it) off
    hold_jumps: bool = True  # a jump the CNN's vote does not explain starts a streak
    # confirmation where the evidence beside the vote says more, or less, than the vote
    confirm_quick: int = 1  # hops that confirm a short/open circuit the range check sees, a spike that is a pulse
    confirm_lever: int = 10  # ... a bias or drift of PLA: the time the engine takes to answer a real lever move
    confirm_bias_step: int = 2  # ... a bias that stepped (a jump no engine makes) and the residual confirms
    # the engine-transient gate
    transient_channels: int = 2  # this many OTHER channels moving: the engine moved, not one sensor
    transient_hops: int = 4  # ... within this many hops (1 s)
    transient_sigmas: float = 6.0  # a channel "moves" when its window's ends differ by this many noise sigmas
    transient_periodic_p: float = 0.9  # in an engine transient a periodic vote needs the CNN this sure
    periodic_latest_p: float = 0.9  # a periodic disturbance confirms on a vote this sure (else waits a hop)
    # a periodic disturbance confirms in ``confirm`` hops where a spectral line shows (line_ratio at least
    # this), else in ``confirm_periodic_unlined`` hops (the CNN's periodic calls in noise, 0.9-1.0 sure, last
    # up to 3 hops at line ratios of at most 24; a real onset's ratio is 33 or more by the time the CNN
    # confirms it)
    periodic_line_ratio: float = 40.0
    confirm_periodic_unlined: int = 6
    # the window checks
    jump_sigmas: float = 6.0  # a one-sample jump this large (in sigmas of the differences) is no engine's
    rail_short: float = 0.065  # hop median below lo + this * R: at the low rail (short circuit)
    rail_open: float = 0.955  # hop median above lo + this * R: at the top rail (open circuit)
    # the residual evidence
    residual_max_left_out: int = 1  # with more channels left out (latched or lost), no residual evidence
    residual_hops: int = 3  # hops whose mean residual is the channel's evidence (0.75 s)
    residual_wait_hops: int = 6  # bias/drift votes wait this many hops for the evidence (start, gap); then the gate
    residual_sigmas: float = 3.0  # a bias/drift vote counts when that mean is this many noise sigmas off
    # ... while the engine is in a transient: no more, since the model's own error (residual_tail, its card's
    # tails, measured on flights of aggressive manoeuvres) is part of the need already; a higher fixed floor
    # would hold back biases of 4-5 sigmas on the channels whose model is good to 1 sigma in a transient
    residual_sigmas_transient: float = 3.0
    residual_alone_sigmas: float = 3.5  # the residual alone is a bias/drift vote from this many sigmas ...
    # ... or this many in a transient, where no CNN vote backs it and the engine's moves add to the model's
    # error (canmon campaign; see docs/decisions/)
    residual_alone_sigmas_transient: float = 5.0
    residual_tail: float = 1.0  # a vote's need: this many times the model's own error now (its card's tails, of R)
    residual_alone_tail: float = 1.5  # ... the residual alone: this many times the model's own error now
    # experimental: the model's own error times (the other channels' median noise / this channel's) ** this,
    # where > 1; 0: off
    residual_noise_power: float = 0.0
    lever_residual_sigmas: float = 3.0  # PLA's bias/drift vote out of a transient needs this residual
    lever_evidence: bool = True  # PLA's evidence is its own model's (redundancy.lever), as for the other channels
    lever_tail: float = 1.5  # ... and its bias/drift votes need this many times that model's own error now
    echo_check: bool = True  # a channel whose evidence is another's fault seen through its prediction is not its own
    echo_by_change: bool = True  # ... judged by each evidence's change since BASELINE_LAG hops before too
    drift_growth: float = 1.5  # a residual-alone vote is a drift while its residual grows this many sigmas a second
    # the models do not fit this engine when this many channels' evidence is over its need at once, for
    # mismatch_hops hops in a row: no sensor fault is raised on residual evidence from then on
    mismatch_channels: int = 4
    mismatch_hops: int = 2
    # per channel, a multiplier of the residual model's own error (its card's tails), as canmon learn
    # calibrates it on held-out healthy data for the false-alarm target; () is 1 for every channel
    tail_scale: tuple[float, ...] = ()


@dataclass(frozen=True)
class MonitorConfig:
    """The monitor's settings: what a user sets, and the bundle's tuned :class:`Thresholds`.

    A user sets what is theirs to choose, not measured on an engine: how often to decide
    (``hop_s``) and how long a fault must last to be confirmed (``confirm``, ``confirm_slow``: the
    trade of delay against false alarms), when a silent channel is lost (``timeout_periods``,
    ``max_fill``), how often the status frames go out and how long one says ``degraded`` after the
    monitor skipped hops to keep up (``recover_hops``), whether to use the residual model at all,
    the classifier's batch (speed, not results), and the channels not there (``not_available``,
    which a bundle fit without them sets too). Every other setting is a threshold.
    :meth:`of` builds one from flat settings of either kind.
    """

    hop_s: float = 0.25  # classify every channel this often (a multiple of 50 ms)
    confirm: int = 2  # consecutive faulty hops that confirm an abrupt fault (short, open, spike, periodic)
    confirm_slow: int = 4  # ... that confirm a bias or a drift, the classes an engine transient mimics
    timeout_periods: int = 10  # sensor periods (10 ms) without a valid frame -> signal_lost
    max_fill: int = 3  # lost frames (skipped counters) held at the last value; more: a gap
    health_period_s: float = 0.1  # SensorHealth every this often (and on change)
    status_period_s: float = 1.0  # MonitorStatus every this often
    residual: bool = True  # analytical redundancy (canmon.redundancy.residual) decides bias/drift votes where it can
    batch_windows: int = 1024  # windows per classifier call
    # after hops were skipped to keep up (live, behind the bus), MonitorStatus stays degraded until this many
    # hops in a row were classified (2 s)
    recover_hops: int = 8
    not_available: tuple[str, ...] = ()  # channels the bundle was fit without: never classified, never lost,
    # left out of every prediction; their health stays not_available
    thresholds: Thresholds = field(default_factory=Thresholds)  # the bundle's

    @classmethod
    def of(cls, **settings: Any) -> MonitorConfig:
        """From flat settings, each a field of MonitorConfig or of :class:`Thresholds` (as a bundle's
        thresholds, ``--set KEY=VALUE`` and the command line's flags give them). ValueError: an unknown name."""
        own = {f.name for f in fields(cls)} - {"thresholds"}
        tuned = {f.name for f in fields(Thresholds)}
        unknown = sorted(set(settings) - own - tuned)
        if unknown:
            raise ValueError(f"unknown monitor settings {', '.join(unknown)}: expected fields of MonitorConfig "
                             "or Thresholds (canmon.monitor.config)")
        return cls(**{k: v for k, v in settings.items() if k in own},
                   thresholds=Thresholds(**{k: v for k, v in settings.items() if k in tuned}))

    def ticks(self, seconds: float, what: str) -> int:
        k = round(seconds / TICK_S)
        if k < 1 or abs(k * TICK_S - seconds) > 1e-9:
            raise ValueError(f"{what} = {seconds} s is not a positive multiple of {TICK_S} s")
        return k

    @property
    def timeout_s(self) -> float:
        return self.timeout_periods * DT
