"""The monitor's streaming core: timestamped frames in, SensorHealth / MonitorStatus frames out.

A pure function of the frames it is fed: it never reads the wall clock, so live monitoring and the
replay of a recorded log give the same flags bit for bit, whatever the batching or the speed.

The stages, one module each, data flowing one way:

- :mod:`~canmon.monitor.intake`: frames decoded and checked (E2E CRC, DLC, counters, ranges), accepted
  samples kept per sensor message, every frame counted once;
- :mod:`~canmon.monitor.clock`: a grid of ticks every 50 ms of frame time; a tick at time b is processed
  once a frame with timestamp >= b has been seen, using only the samples received before b. Every tick:
  timeouts (``signal_lost`` after ``timeout_periods`` sensor periods without a valid frame);
- :mod:`~canmon.monitor.windows`: every ``hop_s`` (0.25 s), each channel's latest window and the aligned
  histories;
- evidence: the CNN's vote for every window of every due hop in one batched classifier call, the
  per-window checks (:mod:`~canmon.monitor.checks`), the residual evidence
  (:mod:`~canmon.monitor.evidence`, :mod:`~canmon.monitor.isolation`);
- :mod:`~canmon.monitor.decide`: votes confirmed over hops and latched;
- :mod:`~canmon.monitor.status`: a ``SensorHealth`` frame every 100 ms and at once on any change, a
  ``MonitorStatus`` and a ``MonitorLoad`` every 1 s.

A live runner that falls behind may have hops skipped (``feed(..., shed_before=t)``): an explicit input,
so the core stays a pure function of its inputs; replay never gives one (docs/decisions/load-shedding.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import can
import numpy as np

from canmon.bus.codec import Codec, MonitorState
from canmon.channels import DT, HI, LO, NAMES
from canmon.errors import ModelError
from canmon.health import FaultClass, Health
from canmon.monitor.checks import line_ratio, rail_check, window_checks
from canmon.monitor.clock import SILENCE_S, candidate_ticks, silent
from canmon.monitor.config import MAX_TIME_S, N_CH, TICK_S, TICK_US, MonitorConfig
from canmon.monitor.decide import Decider
from canmon.monitor.evidence import HopView, ResidualEvidence
from canmon.monitor.intake import Counters, Intake
from canmon.monitor.status import Detection, SignalLoss, monitor_state, status_frame, summary
from canmon.monitor.windows import latest_windows
from canmon.redundancy.lever import CONTROL_LAW, RESIDUAL_LEVER, LeverModel
from canmon.redundancy.residual import HISTORY, STEP, ResidualModel

# Frames the core takes in one step at most (14 s of a nine-channel bus): a replay's batch of 65,536
# frames at once held 620 MiB of histories, windows and features for its 900 hops; in steps of 4,096
# it holds 210 MiB, and runs no slower (its arrays stay in the caches). The flags are the same, as
# they are for any batching.
FEED_FRAMES = 4096


class WindowClassifier(Protocol):
    """What the monitor needs of a classifier (``canmon.classifier.Classifier``)."""

    window: int  # samples a window holds (and, where it has no ``cwt_span``, its checks read)

    def classify(self, windows: np.ndarray, channel: np.ndarray, context: np.ndarray | None = None,
                 residual: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass(frozen=True)
class HopTrace:
    """What one hop saw and decided, handed to ``Monitor(on_hop=...)`` after the decision: for tools
    that study the decision layer hop by hop without reaching into the monitor."""

    time: float  # frame time of the hop
    view: HopView  # each channel's vote and the per-window checks
    evidence: np.ndarray  # (9,) each channel's mean residual over the last hops, noise sigmas (NaN: none)
    model_error: np.ndarray  # (9,) what the residual model itself can be off by now, noise sigmas
    latched: tuple[Health | None, ...]  # per channel: the confirmed fault, if any
    health: tuple[Health, ...]  # per channel: the health state after this hop


class Monitor:
    """The streaming core; feed it frames (:meth:`feed`, :meth:`feed_arrays`), send what it returns."""

    def __init__(self, classifier: WindowClassifier, codec: Codec | None = None,
                 config: MonitorConfig | None = None, residual: ResidualModel | None = None,
                 on_hop: Callable[[HopTrace], None] | None = None, lever: LeverModel | None = CONTROL_LAW) -> None:
        self.classifier = classifier
        self.lever = lever  # the lever's own model (None: PLA predicted from the other channels like any)
        self.on_hop = on_hop  # called with each hop's HopTrace, after its decision
        self.codec = codec or Codec()
        self.config = config or MonitorConfig()
        cfg = self.config
        self.residual = residual if residual is not None or not cfg.residual else ResidualModel.load()
        self.window = int(classifier.window)
        # the per-window checks (jumps, pulses, transients, rails, spectral lines) read the samples the
        # CNN's CWT spans: a model whose slow planes reach further back (FeatureSpec.tail) keeps them
        # on the 2.56 s windows their thresholds are set for
        self._check_window = min(self.window, int(getattr(classifier, "cwt_span", self.window)))
        self._hop_ticks = cfg.ticks(cfg.hop_s, "hop_s")
        self._hop_samples = self._hop_ticks * round(TICK_S / DT)
        # the CNN takes each window's residual when its model has the residual planes
        self._window_residual = self.residual is not None and bool(getattr(classifier, "needs_residual", False))
        if self._window_residual:
            self._check_residual_of(classifier)
        # the lever's evidence: its own model (redundancy.lever) over the history a window's residual has
        lever_history = HISTORY - 1 + self.window if cfg.thresholds.lever_evidence and self.residual is not None \
            and lever is not None else 0
        self._history = max(self.window, HISTORY - 1 + self._hop_samples,  # samples a hop reads
                            HISTORY - 1 + self.window if self._window_residual else 0, lever_history)
        if cfg.thresholds.tail_scale and len(cfg.thresholds.tail_scale) != N_CH:
            raise ValueError(f"tail_scale: {len(cfg.thresholds.tail_scale)} values, one per channel ({N_CH}) expected")
        if cfg.recover_hops < 0:
            raise ValueError(f"recover_hops = {cfg.recover_hops} is negative")
        unknown = sorted(set(cfg.not_available) - set(NAMES))
        if unknown:
            raise ValueError(f"not_available: unknown channels {', '.join(unknown)} (channels: {', '.join(NAMES)})")
        # channels the bundle has no model of: never classified and left out of every prediction
        self._unavailable = np.isin(np.array(NAMES), list(cfg.not_available))
        self._health_ticks = cfg.ticks(cfg.health_period_s, "health_period_s")
        self._status_ticks = cfg.ticks(cfg.status_period_s, "status_period_s")
        self.intake = Intake(self.codec, cfg)
        self.counters: Counters = self.intake.counters
        self.evidence = ResidualEvidence(self.residual, cfg, self.intake, self.window, self._hop_samples,
                                         lever_history, lever, self._unavailable)
        self.decider = Decider(cfg, self.evidence, self.counters)
        self.clock = -math.inf  # latest frame time seen
        self._tick: int | None = None  # index of the last processed tick
        self.last_value = np.full(N_CH, np.nan)
        self.bus_error = False  # set by the live runner when the bus fails
        self.frames_dropped = 0  # set by the live runner: frames its full intake queue dropped (MonitorLoad)
        self._since_skip: int | None = None  # hops classified since the last one skipped (None: none skipped)

    @property
    def shedding(self) -> bool:
        """Skipping hops to keep up, or fewer than ``recover_hops`` classified in a row since the last skipped:
        ``MonitorStatus`` says ``degraded``."""
        return self._since_skip is not None and self._since_skip < self.config.recover_hops

    @property
    def health(self) -> list[Health]:
        """Each channel's health state now."""
        return self.decider.health

    @property
    def latched(self) -> list[Health | None]:
        """Each channel's confirmed fault, latched until a MonitorReset frame (None: none)."""
        return self.decider.latched

    @property
    def detections(self) -> list[Detection]:
        """Every confirmed fault so far, in order."""
        return self.decider.detections

    @property
    def signal_lost(self) -> list[SignalLoss]:
        """Every signal lost so far (and back, or not yet), in the order they began."""
        return self.decider.signal_lost

    @property
    def last_class(self) -> list[FaultClass]:
        """Each channel's latest window's class, for display."""
        return self.decider.last_class

    def prepare(self) -> None:
        """Load now what the first hop with a full window would load (the lever model's filters import
        scipy.signal: ~1 s, ~3 s on a core shared with another process), so that a live run's first hop
        costs what the others do. Changes nothing the monitor computes."""
        if self.lever is not None and self.evidence.lever_model is not None:
            mid = (LO + HI) / 2
            self.lever.residuals(np.repeat(mid[None, None, :], self._history, axis=1))

    def _check_residual_of(self, classifier: WindowClassifier) -> None:
        """A CNN given residuals must get those it was trained on: the same residual model, the same step."""
        assert self.residual is not None
        card = getattr(classifier, "card", None)
        want = card.get("residual") if isinstance(card, dict) else None
        if not isinstance(want, dict):
            return  # a classifier without a card (a test's own): nothing to check against
        where = getattr(classifier, "model_path", "the classifier")
        got = self.residual.card.get("sha256")
        if want.get("sha256") != got or want.get("step") != STEP:
            raise ModelError(
                f"model {where} was trained on the residuals of residual model sha256 "
                f"{str(want.get('sha256'))[:12]}... (step {want.get('step')}), the monitor loaded "
                f"{self.residual.path} (sha256 {str(got)[:12]}..., step {STEP}): rebuild one to match (make model)")
        kind = self.lever.kind if self.lever is not None else RESIDUAL_LEVER
        if want.get("lever") != kind:
            raise ModelError(
                f"model {where} was trained on lever residuals {want.get('lever') or 'of the learned model'}, "
                f"the monitor gives the CNN {kind}'s: rebuild it (make model), or use its bundle")

    def feed(self, frames: Sequence[can.Message] | can.Message, shed_before: float | None = None) -> list[can.Message]:
        """Feed ``can.Message``s (one or many, in arrival order); returns the frames to send.

        ``shed_before``: the hops due in this call whose frame time is before it are skipped, not
        classified (the live runner's way to keep up when it is behind, :mod:`canmon.bus.live`); None, the
        default and replay's, classifies every hop."""
        if isinstance(frames, can.Message):
            frames = [frames]
        n = len(frames)
        if n == 0:
            return []
        ts = np.fromiter((m.timestamp for m in frames), np.float64, n)
        ids = np.fromiter((m.arbitration_id for m in frames), np.int64, n)
        dlc = np.fromiter((len(m.data) for m in frames), np.int64, n)
        ext = np.fromiter((m.is_extended_id for m in frames), bool, n)
        other = np.fromiter((m.is_remote_frame or m.is_error_frame or m.is_fd for m in frames), bool, n)
        data = np.zeros((n, 8), np.uint8)
        for i, m in enumerate(frames):
            d = bytes(m.data[:8])
            data[i, : len(d)] = np.frombuffer(d, np.uint8)
        return self.feed_arrays(ts, ids, data, dlc, ext, other, shed_before)

    def feed_batch(self, batch: object) -> list[can.Message]:
        """Feed a ``canmon.bus.logs.FrameBatch`` (the fast replay path)."""
        b = batch  # duck-typed to keep canmon.bus.logs out of the core
        other = b.is_remote | b.is_error | b.is_fd  # type: ignore[attr-defined]
        data = b.data  # type: ignore[attr-defined]  # at least 8 bytes wide
        return self.feed_arrays(b.timestamp, b.arbitration_id.astype(np.int64), data,  # type: ignore[attr-defined]
                                b.dlc.astype(np.int64), b.is_extended, other)  # type: ignore[attr-defined]

    def feed_arrays(self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray,
                    is_extended: np.ndarray, ignore: np.ndarray, shed_before: float | None = None) -> list[can.Message]:
        """Feed frames as arrays (one row per frame, arrival order); returns the frames to send
        (``shed_before``: as :meth:`feed`'s)."""
        if len(ts) > FEED_FRAMES:  # a long batch in steps: the same result, bounded memory
            out: list[can.Message] = []
            for a in range(0, len(ts), FEED_FRAMES):
                s = slice(a, a + FEED_FRAMES)
                out += self.feed_arrays(ts[s], ids[s], data[s], dlc[s], is_extended[s], ignore[s], shed_before)
            return out
        taken = self.intake.take(ts, ids, data, dlc, is_extended, ignore, self.clock)
        if taken is None:
            return []
        out = self._advance(taken.clock, taken.resets, taken.times, shed_before)
        self.clock = max(self.clock, taken.clock)
        return out

    # --- time ------------------------------------------------------------------------------------

    def advance_to(self, t: float) -> list[can.Message]:
        """Let frame-less time pass (a live runner calls this when the bus is silent)."""
        if not abs(t) <= MAX_TIME_S or t <= self.clock:
            return []
        out = self._advance(t, [], np.empty(0))
        self.clock = t
        return out

    def _advance(self, new_clock: float, resets: list[tuple[float, int]],
                 frame_times: np.ndarray, shed_before: float | None = None) -> list[can.Message]:
        out: list[can.Message] = []
        if self.intake.start is None or not math.isfinite(new_clock):
            return out
        last = round(new_clock * 1e6) // TICK_US
        if self._tick is None:
            self._tick = round(self.intake.start * 1e6) // TICK_US
        first = self._tick + 1
        if last < first:
            self._apply_resets(resets, new_clock + 1.0)
            return out
        # A long silence (no frame at all) is fast-forwarded: ticks more than 2 s after the latest
        # frame are skipped, which is enough for every timeout to show.
        seen = np.concatenate([[self.clock], frame_times])
        ticks = candidate_ticks(first, last, seen)
        tt = ticks * TICK_US / 1e6  # the same float as a frame stamped at that microsecond
        before = seen[np.maximum(np.searchsorted(seen, tt, side="left") - 1, 0)]
        quiet = tt - before > SILENCE_S
        if quiet.any() or len(ticks) < last - first + 1:
            kept = ticks[~quiet]  # runs of skipped ticks, over the whole range first..last
            self.counters.gaps_skipped += 1 if not len(kept) else (
                int(kept[0] > first) + int(np.count_nonzero(np.diff(kept) > 1)) + int(kept[-1] < last))
            ticks = kept
            tt = tt[~quiet]
        # per stream: how many samples came before each tick, and is the stream silent then
        before_tick = [np.searchsorted(st.times, tt, side="left") for st in self.intake.streams]
        lost_stream = np.stack([silent(st, i, tt, self.intake.start, self.config.timeout_s)
                                for st, i in zip(self.intake.streams, before_tick)], axis=1)
        lost = lost_stream[:, self.intake.msg_of_channel]  # (ticks, channels)
        excluded = lost | self._unavailable[None, :]  # no window, no part in any prediction
        lost &= ~self._unavailable[None, :]  # a channel that is not available has no signal to lose
        is_hop = ticks % self._hop_ticks == 0
        # hops before shed_before are skipped: no windows, no votes, no residual evidence, no decision (the
        # channels' decision state and health stay as they are); every tick's timeouts and frames still run
        skipped = is_hop & (tt < shed_before) if shed_before is not None else np.zeros(len(ticks), bool)
        is_hop &= ~skipped
        hops = np.flatnonzero(is_hop)
        latched_when_classified = self.decider.latched_mask()
        fit_when_classified = self.decider.mismatch is None
        results = self._classify_hops(hops, tt, before_tick, excluded)
        r = 0
        pending = sorted(resets)
        for j, k in enumerate(ticks):
            b = float(tt[j])
            while pending and pending[0][0] < b:
                self.decider.reset(pending.pop(0)[1])
            row = lost[j].tolist()
            changed = self.decider.update_lost(row, b) if row != self.decider.lost else False
            if skipped[j]:
                self.counters.hops_skipped += 1
                self._since_skip = 0
            elif is_hop[j]:
                if self._window_residual and (
                        not np.array_equal(self.decider.latched_mask(), latched_when_classified)
                        or fit_when_classified != (self.decider.mismatch is None)):
                    # a latch or a reset earlier in this batch changed the channels left out of the
                    # windows' residuals, or the models were found not to fit (no residual planes from
                    # then on): the hops from here on again, as a smaller batch would have them
                    latched_when_classified = self.decider.latched_mask()
                    fit_when_classified = self.decider.mismatch is None
                    results[r:] = self._classify_hops(hops[r:], tt, before_tick, excluded, count=False)
                changed |= self.decider.decide(b, results[r])
                if self.on_hop is not None:
                    self.on_hop(HopTrace(b, results[r], self.decider.hop_evidence.copy(),
                                         self.evidence.model_error.copy(), tuple(self.latched), tuple(self.health)))
                r += 1
                if self._since_skip is not None:
                    self._since_skip += 1
            if changed or k % self._health_ticks == 0:
                out.append(self.codec.encode_health([int(h) for h in self.health], timestamp=b))
            if k % self._status_ticks == 0:
                out.append(status_frame(self.codec, self.state(b), self.intake.counts_before(b),
                                        self.counters.timeouts, b))
                if self.codec.has_load:
                    out.append(self.codec.encode_load(self.counters.hops_skipped, self.frames_dropped, timestamp=b))
        self._apply_resets(pending, math.inf)
        self._tick = int(last)
        for ch in range(N_CH):
            st = self.intake.streams[self.intake.msg_of_channel[ch]]
            if len(st.values):
                self.last_value[ch] = st.values[-1, self.intake.slot_of_channel[ch]]
        self.intake.trim(self._history)
        return out

    def _apply_resets(self, resets: list[tuple[float, int]], before: float) -> None:
        for t, ch in sorted(resets):
            if t < before:
                self.decider.reset(ch)

    # --- classification --------------------------------------------------------------------------

    def _classify_hops(self, hops: np.ndarray, tt: np.ndarray, before_tick: list[np.ndarray],
                       lost: np.ndarray, count: bool = True) -> list[HopView]:
        """For each hop (an index into the ticks): what it saw (:class:`HopView`), each channel's vote
        from its latest window.

        A channel's window is the last W samples before the hop, all from one unbroken segment.
        """
        W = self.window
        results = [HopView() for _ in hops]
        if count:
            self.counters.hops += len(hops)
        if not len(hops):
            return results
        x, hop_of, chans = latest_windows(self.intake, hops, before_tick, lost, W)
        if not len(x):
            return results
        context = self._context(x, hop_of, chans, len(hops)) if getattr(self.classifier, "needs_context", False) \
            else None
        residual = None
        if self._window_residual and self.decider.mismatch is None:  # models that do not fit: the window alone
            latched = self.decider.latched_mask()
            residual = self.evidence.window_residuals(hops, before_tick, lost, latched)[hop_of, :, chans]
        step = self.config.batch_windows
        checked = x[:, -self._check_window :]
        rail, arrived = rail_check(checked, chans, self._hop_samples, self.config)
        moving, abrupt, pulse, crowded, sparse, strong = window_checks(checked, self._hop_samples, self.config)
        lined = line_ratio(checked) >= self.config.thresholds.periodic_line_ratio
        for h, view in enumerate(results):
            mine = hop_of == h
            view.moving, view.abrupt = set(chans[mine & moving].tolist()), set(chans[mine & abrupt].tolist())
            view.pulses, view.crowded = set(chans[mine & pulse].tolist()), set(chans[mine & crowded].tolist())
            view.sparse, view.strong = set(chans[mine & sparse].tolist()), set(chans[mine & strong].tolist())
            view.lined = set(chans[mine & lined].tolist())
        if self.residual is not None:
            hop_residuals = self.evidence.hop_residuals(hops, before_tick, lost, self.decider.latched_mask())
            for view, hop_residual in zip(results, hop_residuals):
                view.residual = hop_residual
        for a in range(0, len(x), step):
            extra: dict[str, np.ndarray] = {}
            if context is not None:
                extra["context"] = context[a : a + step]
            if residual is not None:
                extra["residual"] = residual[a : a + step]
            cls, prob = self.classifier.classify(x[a : a + step], chans[a : a + step], **extra)
            # the range check overrides the CNN (a window that starts inside a short/open circuit
            # looks flat to it, one that holds its onset looks like a bias step); a drift that ran
            # into the rail stays a drift (it has no jump: a short or open circuit does), if the window
            # holds its arrival (one wholly on the rail, after a reset, is the rail's whatever the CNN says)
            r = np.where((cls != FaultClass.drift) | abrupt[a : a + step] | ~arrived[a : a + step],
                         rail[a : a + step], -1)
            # ... and a reading that went onto the rail smoothly, without a jump, drifted there
            r = np.where((rail[a : a + step] >= 0) & arrived[a : a + step] & ~abrupt[a : a + step],
                         int(FaultClass.drift), r)
            cls = np.where(r >= 0, r, cls)
            prob = np.where(r[:, None] >= 0, np.eye(len(FaultClass))[np.maximum(r, 0)], prob)
            for j in range(len(cls)):
                hop_j, ch_j = int(hop_of[a + j]), int(chans[a + j])
                results[hop_j].votes[ch_j] = (int(cls[j]), prob[j])
                if r[j] >= 0:
                    results[hop_j].at_rail.add(ch_j)
        if count:
            self.counters.windows_classified += len(x)
        return results

    def _context(self, x: np.ndarray, hop_of: np.ndarray, chans: np.ndarray, n_hops: int) -> np.ndarray:
        """Each window's engine context: the other channels' windows of the same hop (missing: skipped)."""
        from canmon.features import engine_context

        groups = np.full((n_hops, N_CH, x.shape[1]), np.nan)
        groups[hop_of, chans] = x
        return engine_context(groups)[hop_of, chans]

    # --- status ----------------------------------------------------------------------------------

    def state(self, at: float = math.inf) -> MonitorState:
        """The monitor's state for a ``MonitorStatus`` at frame time ``at`` (default: now). A DBC that
        cannot carry ``dbc_mismatch`` (written before it was added) gets ``degraded`` for it: a channel
        whose frames are mostly rejected is as good as lost."""
        dbc = self.intake.dbc_fit.found_before(at)
        mismatch = self.decider.mismatch is not None
        if dbc and not self.codec.carries_state(MonitorState.dbc_mismatch):
            state = monitor_state(self.bus_error, self.health, self.decider.lost, mismatch, shedding=self.shedding)
            return MonitorState.degraded if state in (MonitorState.running, MonitorState.starting) else state
        return monitor_state(self.bus_error, self.health, self.decider.lost, mismatch, dbc, self.shedding)

    def summary(self) -> dict[str, object]:
        """Counters, first confirmed fault per channel, every detection, every signal lost, and whether the
        models and the DBC fit (for reports)."""
        return summary(self.counters, self.health, self.detections, self.decider.mismatch, self.intake.dbc_fit,
                       self.signal_lost)
