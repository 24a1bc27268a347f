"""The monitor core with the shipped INT8 ONNX model, fed frames from the real emulator."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import dbc_without_load

from canmon.bus.codec import SENSOR_MESSAGES, Codec, MonitorState
from canmon.channels import DT, INDEX, NAMES, RANGE
from canmon.classifier import Classifier
from canmon.errors import ModelError
from canmon.health import FaultClass, Health
from canmon.monitor import Monitor, MonitorConfig, line_ratio
from canmon.monitor.checks import window_checks
from canmon.monitor.core import FEED_FRAMES
from canmon.redundancy.planes import window_residuals
from canmon.redundancy.residual import HISTORY, ResidualModel
from canmon.redundancy.stats import noise_ratio
from canmon.sim.emulator import Emulator
from canmon.sim.faults import Fault
from canmon.sim.scenario import parse_scenario
from canmon.sim.simulation import random_flights

START = 1000.0
CRUISE = {"seed": 3, "flight": {"altitude_m": 2000, "mach": 0.2}, "manoeuvre": {"kind": "hold", "start": "cruise"}}


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    with Classifier.load() as c:
        yield c


def flight(seconds: float, faults: list[dict] | None = None, **kw: object) -> list[can.Message]:
    sc = parse_scenario({**CRUISE, **kw, "faults": faults or []})
    return Emulator(sc, start_time=START).step(int(seconds * 100))


def health_frames(out: list[can.Message], codec: Codec) -> list[tuple[float, list[int]]]:
    hid = codec.frame_ids["SensorHealth"]
    return [(m.timestamp, [int(codec.decode(m)[1][f"{ch}_Health"]) for ch in NAMES])
            for m in out if m.arbitration_id == hid]


def as_tuples(out: list[can.Message]) -> list[tuple[float, int, bytes]]:
    return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in out]


def random_flight_detections(classifier: Classifier, seed: int, seconds: float, faults: list[Fault], *,
                             batch_seed: int, config: MonitorConfig | None = None,
                             prepare: Callable[[Monitor], None] | None = None) -> list[tuple[str, str, float]]:
    """One random flight (``canmon.sim.simulation``: lever steps and ramps) through the codec and a monitor:
    its detections as (channel, class, seconds after START). ``prepare`` alters the monitor first."""
    codec = Codec()
    readings, _ = random_flights([seed], seconds, batch_seed=batch_seed, faults=faults)
    ids, data = codec.encode_sensor_batch(readings[0])
    ts = START + np.repeat(np.arange(readings.shape[1]), 3) * DT
    flags = np.zeros(len(ids), bool)
    m = Monitor(classifier, codec, config or MonitorConfig())
    if prepare is not None:
        prepare(m)
    m.feed_arrays(ts, ids, data, np.full(len(ids), 8), flags, flags)
    return [(d.channel, d.health.name, d.time - START) for d in m.detections]


def noise_size(seed: int, channel: str, sigmas: float) -> float:
    """``sigmas`` of the channel's noise in random flight ``seed`` (its own batch), as a fraction of R."""
    _, sigma = random_flights([seed], 1.0, batch_seed=seed)
    return sigmas * sigma[0, INDEX[channel]] / RANGE[INDEX[channel]]


def test_same_flags_whatever_the_batching(classifier: Classifier) -> None:
    frames = flight(12.0, [{"channel": "P5", "class": "open_circuit", "start_s": 6.0}])
    whole = Monitor(classifier).feed(frames)
    one_by_one: list[can.Message] = []
    m = Monitor(classifier)
    for f in frames:
        one_by_one += m.feed(f)
    rng = np.random.default_rng(0)
    chunked: list[can.Message] = []
    m2 = Monitor(classifier)
    i = 0
    while i < len(frames):
        k = int(rng.integers(1, 400))
        chunked += m2.feed(frames[i : i + k])
        i += k
    assert as_tuples(whole) == as_tuples(one_by_one) == as_tuples(chunked)
    assert len(whole) > 100


def test_health_every_100ms_status_every_second_and_startup(classifier: Classifier) -> None:
    codec = Codec()
    out = Monitor(classifier).feed(flight(7.0))  # the first full window at 5.12 s
    hs = health_frames(out, codec)
    t = np.array([h[0] for h in hs])
    grid = np.isclose((t * 10) % 1, 0) | np.isclose((t * 10) % 1, 1)
    assert np.allclose(np.diff(t[grid]), 0.1) and grid.sum() == 69
    for i in np.flatnonzero(~grid):  # an extra frame is sent at once when a state changes
        assert hs[i][1] != hs[i - 1][1]
    assert hs[0][1] == [Health.not_available] * 9  # no full window yet
    assert hs[-1][1] == [Health.normal] * 9
    status = [m for m in out if m.arbitration_id == codec.frame_ids["MonitorStatus"]]
    assert len(status) == 6 and all(abs(s.timestamp % 1.0) < 1e-6 or abs(s.timestamp % 1.0 - 1) < 1e-6
                                    for s in status)
    _, sig = codec.decode(status[-1], choices=True)
    assert sig["MonitorStatus_State"] == "running" and sig["FramesReceived"] == 3 * 100 * 6  # frames before t=1006


@pytest.mark.parametrize("kind, channel", [("open_circuit", "P5"), ("short_circuit", "NH")])
def test_fault_detected_latched_and_reset(classifier: Classifier, kind: str, channel: str) -> None:
    codec = Codec()
    frames = flight(10.0, [{"channel": channel, "class": kind, "start_s": 5.0}])
    m = Monitor(classifier)
    m.feed(frames)
    (det,) = m.detections
    assert det.channel == channel and det.health.name == kind
    assert 0 < det.time - (START + 5.0) <= 1.0
    assert m.health[INDEX[channel]].name == kind
    assert all(h == Health.normal for i, h in enumerate(m.health) if i != INDEX[channel])
    # a MonitorReset clears the latch; the fault is still there, so it is confirmed again
    reset = codec.encode_monitor_reset(INDEX[channel], timestamp=START + 10.0)
    more = Emulator(parse_scenario({**CRUISE, "faults": [{"channel": channel, "class": kind, "start_s": 5.0}]}),
                    start_time=START)
    more.step(1000)
    m.feed([reset])
    assert m.health[INDEX[channel]] == Health.normal and m.latched[INDEX[channel]] is None
    m.feed(more.step(300))
    assert m.health[INDEX[channel]].name == kind and len(m.detections) == 2


def test_no_false_alarm_on_a_healthy_flight_with_manoeuvres(classifier: Classifier) -> None:
    m = Monitor(classifier)
    m.feed(flight(60.0, manoeuvre={"kind": "random"}, seed=11))
    assert m.detections == []
    assert m.counters.windows_classified > 9 * 200


def test_corrupted_crc_skipped_counter_duplicate_unknown_and_silence(classifier: Classifier) -> None:
    frames = flight(8.0)
    codec = Codec()
    bad = list(frames)
    # one corrupted CRC, one lost frame (skipped counter), one duplicate, noise on the bus
    bad[600] = can.Message(timestamp=bad[600].timestamp, arbitration_id=bad[600].arbitration_id,
                           data=bytes([bad[600].data[0] ^ 0xFF]) + bytes(bad[600].data[1:]), is_extended_id=False)
    del bad[900]
    bad.insert(1200, bad[1199])
    bad.insert(50, can.Message(timestamp=bad[50].timestamp, arbitration_id=0x7AB, data=b"\x01", is_extended_id=False))
    bad.insert(51, can.Message(timestamp=bad[51].timestamp, arbitration_id=0x100, data=b"\x01\x02",
                               is_extended_id=False))  # wrong DLC
    bad.insert(52, can.Message(timestamp=bad[52].timestamp, arbitration_id=0x100, is_remote_frame=True,
                               is_extended_id=False))
    m = Monitor(classifier)
    m.feed(bad)
    c = m.counters
    assert (c.crc_errors, c.duplicates, c.unknown_ids, c.dlc_errors, c.ignored) == (1, 1, 1, 1, 1)
    assert c.counter_errors == 2  # after the CRC-rejected frame and after the dropped one
    assert m.detections == [] and all(h == Health.normal for h in m.health)
    # silence EngineSensors3 (T45, T5, P5) for 2 s: signal_lost on exactly those channels, then back
    later = Emulator(parse_scenario(CRUISE), start_time=START)
    later.step(800)
    rest = later.step(400)
    quiet = [f for f in rest if not (f.arbitration_id == 0x102 and f.timestamp < START + 10.0)]
    out = m.feed(quiet[: 2 * 190])  # up to t = 1009.9: EngineSensors3 silent since 1008.0
    lost = {NAMES[i] for i, h in enumerate(m.health) if h == Health.signal_lost}
    assert lost == {"T45", "T5", "P5"} and m.counters.timeouts == 3
    status = [codec.decode(f, choices=True)[1] for f in out if f.arbitration_id == codec.frame_ids["MonitorStatus"]]
    assert status and status[-1]["MonitorStatus_State"] == "degraded"
    # each channel's loss is kept, from the tick its timeout ran out, open while it lasts ...
    assert [(s.channel, s.end) for s in m.signal_lost] == [("T45", None), ("T5", None), ("P5", None)]
    start = m.signal_lost[0].start
    assert {s.start for s in m.signal_lost} == {start} and 1008.0 < start <= 1008.0 + m.config.timeout_s + 0.05
    m.feed(quiet[2 * 190 :])
    assert all(m.health[INDEX[ch]] != Health.signal_lost for ch in ("T45", "T5", "P5"))
    assert m.detections == []
    # ... and closed at the tick it was back; the report has them
    assert {s.end for s in m.signal_lost} == {m.signal_lost[0].end} and 1010.0 < m.signal_lost[0].end <= 1010.1
    assert m.summary()["signal_lost"] == [{"channel": ch, "start": start, "end": m.signal_lost[0].end}
                                          for ch in ("T45", "T5", "P5")]


def test_timestamps_backwards_and_huge_gap_never_raise(classifier: Classifier) -> None:
    frames = flight(4.0)
    shuffled = frames[:200] + frames[100:150] + frames[200:]
    m = Monitor(classifier)
    m.feed(shuffled)
    assert m.counters.timestamps_backwards > 0 and m.counters.duplicates > 0
    late = [can.Message(timestamp=f.timestamp + 86400.0, arbitration_id=f.arbitration_id, data=f.data,
                        is_extended_id=False) for f in flight(4.0)]
    out = m.feed(late)
    assert m.counters.gaps_skipped == 1 and len(out) < 200
    nan = can.Message(timestamp=float("nan"), arbitration_id=0x100, data=bytes(8), is_extended_id=False)
    m.feed(nan)


def test_config_validation(classifier: Classifier) -> None:
    with pytest.raises(ValueError, match="hop_s"):
        Monitor(classifier, config=MonitorConfig(hop_s=0.12))


def test_periodic_onset_is_no_spike_whatever_its_phase_to_the_hop(classifier: Classifier) -> None:
    # the HIL scenario two_faults_short_NL_periodic_T5 once failed live: a 12 Hz disturbance's first
    # crests passed for spike pulses (3 of these 25 onsets did, before the crowded/quiet checks);
    # live timing moves the onset within the hop, so every phase of it is tried
    found = []
    for k in range(25):
        fault = {"channel": "T5", "class": "periodic_disturbance", "start_s": 5.9 + 0.01 * k,
                 "magnitude": 0.07, "frequency_hz": 12.0}
        m = Monitor(classifier)
        m.feed(flight(9.0, [fault], seed=116, flight={"altitude_m": 3000, "mach": 0.3},
                      manoeuvre={"kind": "steps", "levels": ["cruise", "max"], "hold_s": [3, 5], "start": "cruise"}))
        found.append([(d.channel, d.health.name) for d in m.detections])
    assert found == [[("T5", "periodic_disturbance")]] * 25


def test_spike_train_found_quickly_whatever_its_phase_to_the_hop(classifier: Classifier) -> None:
    delays, other = [], []
    for k in range(13):
        start = 6.0 + 0.02 * k
        m = Monitor(classifier)
        m.feed(flight(9.0, [{"channel": "NH", "class": "spike", "start_s": start}], seed=116 + k))
        found = [(d.channel, d.health.name) for d in m.detections]
        if found != [("NH", "spike")]:
            other.append(found)
            continue
        delays.append(m.detections[0].time - START - start)
    # the CNN retrained on the lever's own residual calls one of these 13 trains periodic (the one
    # before: none); docs/monitor.md
    assert len(other) <= 1 and all(f == [("NH", "periodic_disturbance")] for f in other), other
    assert max(delays) <= 0.75  # three hops at most


def test_a_pulse_train_is_confirmed_while_its_pulses_keep_coming(classifier: Classifier) -> None:
    # the pulse check wants quiet samples after a pulse, any of them, not after the last, which held a
    # train back a hop where its next pulse had just come: two pulses 0.2 s apart, 0.50 and 0.58 s at 2
    # of these 10 onset phases before. Two pulses 0.09 s apart: after the first only, never quiet
    for pulses in ([[0.0, 2, 0.08], [0.2, 1, -0.1]], [[0.0, 2, 0.14], [0.09, 1, 0.166]]):
        delays = []
        for k in range(10):
            start = 6.0 + 0.025 * k
            fault = {"channel": "T5", "class": "spike", "start_s": start, "pulses": pulses}
            m = Monitor(classifier)
            m.feed(flight(9.0, [fault], seed=70 + k))
            assert [(d.channel, d.health.name) for d in m.detections] == [("T5", "spike")], (pulses, k)
            delays.append(m.detections[0].time - START - start)
        assert max(delays) <= 0.46, (pulses, delays)  # (0.45: the hop after the held one)


def test_a_lone_pulse_is_confirmed_by_the_second_hop_whatever_its_phase(classifier: Classifier) -> None:
    # the CNN never saw a window whose first pulse lies in its last 0.64 s (training onsets are by
    # 75 %): the jump holds the hop, and the isolated pulse, quiet after, is a spike vote of its own
    def delays(config: MonitorConfig) -> list[float]:
        out = []
        for k in range(25):
            start = 6.0 + 0.01 * k
            m = Monitor(classifier, config=config)
            m.feed(flight(8.0, [{"channel": "T25", "class": "spike", "start_s": start, "pulses": [[0.0, 1, 0.1]]}],
                          seed=30 + k))
            assert [(d.channel, d.health.name) for d in m.detections] == [("T25", "spike")]
            out.append(m.detections[0].time - START - start)
        return out

    now = delays(MonitorConfig())
    before = delays(MonitorConfig.of(pulse_vote=False, hold_jumps=False))
    # a hop within 0.08 s of the onset sees no quiet pulse yet, only the jump it holds; the next one's
    # strong pulse confirms it beside a CNN spike vote of any sureness (0.57 on a campaign flight: a
    # third hop; this test allowed 2 of these 25 over 0.5 s before that)
    assert max(now) <= 0.5, now
    # the case this guards: the 2.56 s model confirmed 3 or more of these 25 after 0.5 s without the
    # two rules; the 5.12 s one (docs/decisions/window.md: a full-rate CWT of the last 2.56 s beside
    # the pulse plane) confirms them all by itself. The rules must never hold one back.
    assert all(n <= b + 1e-9 for n, b in zip(now, before, strict=True)), (now, before)


class _Wrapped:
    """A wrapper of the real classifier with what the monitor reads of one (WindowClassifier)."""

    def __init__(self, clf: Classifier) -> None:
        self.clf, self.window, self.needs_residual, self.cwt_span = clf, clf.window, clf.needs_residual, clf.cwt_span


class _LongMemory(_Wrapped):
    """The real classifier on the last ``clf.window`` samples of ``window``-sample windows, telling
    the monitor that its CWT covers the last ``cwt_span``: a model whose slow planes reach further
    back than its CWT (as ``FeatureSpec.tail``), or, at cwt_span = window, one whose CWT covers all."""

    def __init__(self, clf: Classifier, window: int, cwt_span: int) -> None:
        super().__init__(clf)
        self.window, self.cwt_span = window, cwt_span

    def classify(self, windows, channel, context=None, residual=None):  # noqa: ANN001, ANN201
        w = self.clf.window
        return self.clf.classify(windows[:, -w:], channel, residual=None if residual is None else residual[:, -w:])


def test_the_window_checks_read_the_samples_the_cwt_covers(classifier: Classifier) -> None:
    # a lone pulse, confirmed as a spike, and a MonitorReset 3 s later: the pulse is still in the
    # 5.12 s window, but not in the last 2.56 s the CWT covers. Checks over those (as tuned at 2.56 s)
    # leave the channel normal; checks over the whole window still take the old pulse for a spike's
    codec = Codec()
    frames = flight(12.0, [{"channel": "T25", "class": "spike", "start_s": 6.0, "pulses": [[0.0, 1, 0.1]]}])
    reset = codec.encode_monitor_reset(INDEX["T25"], timestamp=START + 9.0)

    # a model with a tail (the shipped one: 5.12 s, its CWT the last 2.56 s) as it is; one without,
    # on 512-sample windows of which it reads the last 256
    span = classifier.cwt_span
    window = classifier.window if span < classifier.window else 2 * classifier.window

    def found(cwt_span: int) -> list[tuple[str, str, float]]:
        m = Monitor(_LongMemory(classifier, window, cwt_span), codec)
        m.feed([f for f in frames if f.timestamp < START + 9.0])
        m.feed([reset])
        m.feed([f for f in frames if f.timestamp >= START + 9.0])
        return [(d.channel, d.health.name, round(d.time - START, 2)) for d in m.detections]

    tail = found(span)
    assert [d[:2] for d in tail] == [("T25", "spike")] and tail[0][2] <= 6.5, tail
    whole = found(window)
    assert [d[:2] for d in whole] == [("T25", "spike")] * 2 and 9.0 < whole[1][2] < 11.2, whole


def test_a_periodic_onset_at_28_hz_is_no_spike_whatever_its_phase(classifier: Classifier) -> None:
    # 0.3 s into a 28 Hz disturbance the CNN is unsure whether it sees a spike; with the pulse check
    # seeing none (too many crests), that vote waits for the next hop, where the CNN sees the oscillation
    def found(config: MonitorConfig) -> list[list[tuple[str, str]]]:
        out = []
        for k in range(25):
            fault = {"channel": "T1", "class": "periodic_disturbance", "start_s": 6.0 + 0.01 * k,
                     "magnitude": 0.085, "frequency_hz": 28.6}
            m = Monitor(classifier, config=config)
            m.feed(flight(8.0, [fault], seed=40 + k))
            out.append([(d.channel, d.health.name) for d in m.detections])
        return out

    assert found(MonitorConfig()) == [[("T1", "periodic_disturbance")]] * 25
    # (with sure_spike_p=0.0 the CNN before the lever's own residual made 2 spikes of these 25; the
    # one retrained on it makes none: the rule stays for the models it guards against)


def test_a_spectral_line_tells_an_oscillation_from_noise() -> None:
    rng = np.random.default_rng(1)
    noise = line_ratio(rng.standard_normal((50_000, 256)).astype(np.float32))
    assert np.count_nonzero(noise >= MonitorConfig().thresholds.periodic_line_ratio) <= 5  # 13 of 400,000 measured
    t = np.arange(100) * DT
    for f in (3.0, 10.0, 25.0, 45.0):  # the fault table's smallest amplitude over 1 s: 2 sigmas
        x = rng.standard_normal((500, 256))
        x[:, -100:] += 2.0 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi, (500, 1)))
        assert line_ratio(x.astype(np.float32)).min() >= MonitorConfig().thresholds.periodic_line_ratio, f
    ramp = np.linspace(0, 50, 256) ** 2 / 50 + rng.standard_normal(256)  # an engine's smooth move
    assert line_ratio(ramp[None].astype(np.float32))[0] < 20


def _calls_at(classifier: Classifier, t: float, n: int = 1) -> range:
    """The numbers of the classifier's calls, one a hop, for the n hops from t s into a flight: its first
    call is the first hop with a full window (2.75 s at W = 256, 5.25 s at 512)."""
    hop = MonitorConfig().hop_s
    first = int(np.ceil(classifier.window * DT / hop - 1e-9))
    return range(round(t / hop) - first, round(t / hop) - first + n)


class _Hallucinating(_Wrapped):
    """The real classifier, but sure of a periodic disturbance on one channel for a few hops, as the
    shipped CNN was on P3 in noise for 3 hops in a fault-free flight of the seed-11 campaign."""

    def __init__(self, clf: Classifier, channel: str, calls: range, p: float = 0.99) -> None:
        super().__init__(clf)
        self.ch, self.calls, self.p, self.n, self.forced = INDEX[channel], calls, p, 0, 0

    def classify(self, windows, channel, context=None, residual=None):  # noqa: ANN001, ANN201
        cls, prob = self.clf.classify(windows, channel, residual=residual)
        if self.n in self.calls:
            mine = channel == self.ch
            cls[mine] = int(FaultClass.periodic_disturbance)
            prob[mine] = (1.0 - self.p) / 6
            prob[mine, FaultClass.periodic_disturbance] = self.p
            self.forced += int(mine.sum())
        self.n += 1
        return cls, prob


def test_a_periodic_call_the_spectrum_does_not_show_must_last(classifier: Classifier) -> None:
    frames = flight(10.0, seed=11)

    def found(config: MonitorConfig, hops: range) -> list[tuple[str, str]]:
        clf = _Hallucinating(classifier, "P3", hops)
        m = Monitor(clf, config=config)
        for a in range(0, len(frames), 75):  # a hop's frames at a time: one hop per classifier call
            m.feed(frames[a : a + 75])
        assert clf.forced == len(hops)
        return [(d.channel, d.health.name) for d in m.detections]

    three, six = _calls_at(classifier, 7.75, 3), _calls_at(classifier, 7.75, 6)  # calls 20-22, 20-25 at W = 256
    assert found(MonitorConfig(), three) == []
    assert found(MonitorConfig.of(confirm_periodic_unlined=2), three) == [("P3", "periodic_disturbance")]
    assert found(MonitorConfig(), six) == [("P3", "periodic_disturbance")]  # 6 hops: it lasted


def test_a_pulse_the_cnn_calls_periodic_is_still_a_spike_without_a_spectral_line(classifier: Classifier) -> None:
    # the CNN called 5 of the seed-2026 campaign's lever pulses periodic (0.56-0.89) the hop after the
    # first pulse; in an engine transient a periodic call that unsure resets the streak, and they were
    # confirmed at 0.55-0.93 s. The pulse check's strong pulses, where the spectrum shows no line, are
    # a spike vote then too. (Lever steps: at 6.25 s the engine is in a transient)
    frames = flight(9.0, [{"channel": "T25", "class": "spike", "start_s": 6.05, "pulses": [[0.0, 1, 0.1]]}],
                    seed=104, manoeuvre={"kind": "steps", "levels": ["cruise", "max"], "hold_s": [3, 5],
                                         "start": "cruise"})

    def found(config: MonitorConfig) -> list[tuple[str, str, float]]:
        clf = _Hallucinating(classifier, "T25", _calls_at(classifier, 6.25), p=0.7)  # the first hop to see it
        m = Monitor(clf, config=config)
        for a in range(0, len(frames), 75):  # a hop's frames at a time: one hop per classifier call
            m.feed(frames[a : a + 75])
        assert clf.forced == 1
        return [(d.channel, d.health.name, round(d.time - START - 6.05, 2)) for d in m.detections]

    assert found(MonitorConfig()) == [("T25", "spike", 0.45)]
    before = found(MonitorConfig.of(pulse_vote_unlined=False))
    # the case this guards: the 2.56 s model then confirmed it later (or not at all); the 5.12 s one's
    # next hops call it a spike, sure, by themselves. The rule must never hold it back.
    assert before[:1] == [("T25", "spike", before[0][2])] and before[0][2] >= 0.45, before


def test_the_smallest_periodic_disturbance_is_not_held_back_by_the_line_check(classifier: Classifier) -> None:
    # 2 % of R, the fault table's smallest, on the noisiest sensor the simulator draws (1 % of R): from
    # 2 Hz the spectrum shows it by the time the CNN is sure of it (at 1-1.5 Hz it must last 6 hops)
    for seed, f in ((62, 2.0), (63, 4.0), (65, 12.0), (66, 20.0), (68, 38.0), (69, 44.0)):
        fault = {"channel": "T45", "class": "periodic_disturbance", "start_s": 6.0, "magnitude": 0.02,
                 "frequency_hz": f}
        frames = flight(10.0, [fault], seed=seed, noise={"sigma_fraction": 0.01})
        now, before = Monitor(classifier), Monitor(classifier, config=MonitorConfig.of(confirm_periodic_unlined=2))
        now.feed(frames)
        before.feed(frames)
        assert [(d.channel, d.health.name) for d in now.detections] == [("T45", "periodic_disturbance")], f
        assert now.detections[0].time == before.detections[0].time <= START + 6.0 + 1.25, f


def test_pulses_strong_enough_for_a_vote_of_their_own_are_beyond_any_noise(classifier: Classifier) -> None:
    # a 4.6-sigma noise sample measured 6 robust sigmas off its running median made a false spike
    # in 10 fault-free hours; a pulse vote needs 9
    rng = np.random.default_rng(0)
    x = rng.standard_normal((3, 256))
    x[1, 200] += 7.0
    x[2, 200] += 12.0
    moving, abrupt, pulse, crowded, sparse, strong = window_checks(x, 25, MonitorConfig())
    assert pulse.tolist() == [False, True, True] and sparse.tolist() == [False, True, True]
    assert strong.tolist() == [False, False, True]


def test_a_pulse_rises_from_its_baseline_a_slow_crest_has_shoulders(classifier: Classifier) -> None:
    # a 5 Hz disturbance's first crest, 10-14 sigmas off its running median, passed for a spike's
    # pulse (the CNN then 0.98 sure of a spike: a false spike at once); its neighbours sit 4-6 off
    t = np.arange(40) * 0.01
    crest = np.random.default_rng(0).standard_normal((40, 256))
    crest[:, 190:230] += 30.0 * np.sin(2 * np.pi * 5.0 * t) * (t < 0.1)  # half a period: one crest, quiet after
    pulse = np.random.default_rng(1).standard_normal((40, 256))
    pulse[:, 200] += 14.0
    assert window_checks(pulse, 25, MonitorConfig())[2].all()
    assert window_checks(crest, 25, MonitorConfig())[2].sum() <= 4
    no_shoulders = MonitorConfig.of(pulse_shoulder_sigmas=100.0)
    assert window_checks(crest, 25, no_shoulders)[2].sum() >= 20  # the case this guards


def test_bias_and_drift_votes_wait_for_the_residual_evidence(classifier: Classifier) -> None:
    # in the first seconds (2.8 s of history, then 3 hops) the residual has no evidence yet; the
    # transient gate alone once raised false drifts there, so the votes wait for it
    if classifier.window * DT >= 2.8 + 0.75:
        pytest.skip(f"the first full window ({classifier.window * DT:.2f} s) comes after the evidence")
    frames = flight(10.0, [{"channel": "T45", "class": "drift", "start_s": 1.5, "rate": 0.02}])
    waits = Monitor(classifier)
    waits.feed(frames)
    gate = Monitor(classifier, config=MonitorConfig.of(residual_wait_hops=0))
    gate.feed(frames)
    assert [(d.channel, d.health.name) for d in waits.detections] == [("T45", "drift")]
    assert [(d.channel, d.health.name) for d in gate.detections] == [("T45", "drift")]
    assert gate.detections[0].time - START < 2.8 + 0.75  # 4 CNN hops from the first full window (2.56 s)
    assert waits.detections[0].time - START > 2.8 + 0.75  # the evidence first, then its votes


def test_the_evidence_needs_its_own_history_not_the_levers_longer_one(classifier: Classifier) -> None:
    # a channel's evidence needs HISTORY - 1 + hop samples (2.8 s); the lever's own model reads a
    # window's whole history (5.11 s at W = 256, 7.67 s at 512), and once held every channel's
    # evidence back until then: this bias, begun 0.74 s after the first window (3.3 s at 256), waited out
    # its votes' residual_wait_hops
    start = round(classifier.window * DT + 0.74, 2)  # 3.3 s at W = 256, before the lever's history is in
    frames = flight(start + 6.7, [{"channel": "T45", "class": "bias", "start_s": start, "magnitude": 0.02}])
    m = Monitor(classifier)
    m.feed(frames)
    assert [(d.channel, d.health.name) for d in m.detections] == [("T45", "bias")]
    assert m.detections[0].time - START - start < 1.0  # 0.45 s (1.45 s behind the lever's history)


def test_a_drift_is_found_while_another_channel_is_latched_faulty(classifier: Classifier) -> None:
    # the demo's sequence: T45's bias is latched (left out of the predictions), then NL drifts; the
    # residual model takes one channel out, not two, so NL's leave-one-out check cannot be had and
    # the others as they are decide (this drift once waited 14 s, until the CNN alone saw it)
    from canmon.hil.demo import SCENARIO

    sc = parse_scenario({**SCENARIO, "faults": [
        {"channel": "T45", "class": "bias", "start_s": 6.0, "magnitude": 0.08},
        {"channel": "NL", "class": "drift", "start_s": 22.0, "rate": -0.04}]})
    m = Monitor(classifier)
    m.feed(Emulator(sc, start_time=START).step(3000))
    assert [(d.channel, d.health.name) for d in m.detections] == [("T45", "bias"), ("NL", "drift")]
    assert m.detections[1].time - START - 22.0 < 6.0


class _Recording(_Wrapped):
    """The real classifier, with the inputs the monitor gives it kept."""

    def __init__(self, clf: Classifier) -> None:
        super().__init__(clf)
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray | None]] = []

    def classify(self, windows, channel, context=None, residual=None):  # noqa: ANN001, ANN201
        self.calls.append((windows.copy(), channel.copy(), None if residual is None else residual.copy()))
        return self.clf.classify(windows, channel, residual=residual)


def test_a_batch_longer_than_a_step_is_taken_in_steps_with_the_same_flags(classifier: Classifier) -> None:
    frames = flight(20.0, [{"channel": "T45", "class": "bias", "start_s": 9.0, "magnitude": 0.08}])
    assert len(frames) > 1.4 * FEED_FRAMES
    rec = _Recording(classifier)
    m = Monitor(rec)
    whole = m.feed(frames)
    small: list[can.Message] = []
    m2 = Monitor(classifier)
    for a in range(0, len(frames), 500):
        small += m2.feed(frames[a : a + 500])
    assert as_tuples(whole) == as_tuples(small)
    assert [d.channel for d in m.detections] == ["T45"]
    # the memory a call holds is bounded by a step's hops: 9 windows a hop, a hop every 0.25 s of 300 frames/s
    assert len(rec.calls) >= 2
    assert max(len(x) for x, _, _ in rec.calls) <= 9 * (FEED_FRAMES // 75 + 1)


def test_the_cnn_gets_each_windows_residual_as_its_training_data_had_it(classifier: Classifier) -> None:
    assert classifier.needs_residual
    frames = flight(9.0, manoeuvre={"kind": "steps", "start": "cruise"})
    codec = Codec()
    series: dict[str, list[float]] = {n: [] for n in NAMES}
    for f in frames:
        name, sig = codec.decode(f)
        if name in SENSOR_MESSAGES:
            for n in NAMES:
                if n in sig:
                    series[n].append(float(sig[n]))
    hist = np.stack([np.asarray(series[n]) for n in NAMES], axis=1)  # (samples, 9), aligned by index
    rec = _Recording(classifier)
    Monitor(rec).feed(frames)  # one batch: one call, every hop's nine windows in it, hop by hop
    model = ResidualModel.load()
    W = classifier.window
    x, ch, res = rec.calls[0]
    assert res is not None and res.shape == x.shape
    for i in [*range(9), *range(len(x) - 9, len(x))]:  # the first hop's windows and the last's
        end = next(e for e in range(W, len(hist) + 1)
                   if np.array_equal(hist[e - W : e, ch[i]].astype(np.float32), x[i]))
        want = window_residuals(model, hist[max(0, end - (HISTORY - 1 + W)) : end][None], W)[0, :, ch[i]]
        np.testing.assert_allclose(res[i], want, atol=1e-6)  # the dataset's own function, the same history
    assert np.isnan(res[0, 0]) and np.isfinite(res[0, -1])  # just after the start: its end only
    assert np.isfinite(res[-9:]).all()  # 9 s in: all known
    # frames a few at a time, as live: each point's prediction kept from the hop that first held it
    few = _Recording(classifier)
    m = Monitor(few)
    for a in range(0, len(frames), 40):
        m.feed(frames[a : a + 40])
    got = np.concatenate([r for _, _, r in few.calls if r is not None])
    np.testing.assert_allclose(got, res, atol=1e-6, equal_nan=True)
    assert len(m.evidence._point_cache) <= 4 * 52  # kept only while a window holds them


def test_a_drifting_lever_is_flagged_alone_not_on_the_channels_that_lean_on_it(classifier: Classifier) -> None:
    # the other channels' predictions lean on the lever: its drift moves their residuals, and without
    # the check that a vote survives leaving the lever out, T45 here was called a bias at 11.5 s
    m = Monitor(classifier)
    m.feed(flight(16.0, [{"channel": "PLA", "class": "drift", "start_s": 6.0, "rate": 0.04}], seed=3,
                  manoeuvre={"kind": "steps", "start": "cruise"}))
    assert [(d.channel, d.health.name) for d in m.detections] == [("PLA", "drift")]
    # (the lever's own model now finds its drift before T45 is called: the guard shown without it)
    no_check = Monitor(classifier, config=MonitorConfig.of(lever_evidence=False))
    no_check.decider.iso.leans_on_another = lambda ch, evidence, need, transient=False: False  # type: ignore[method-assign]
    no_check.feed(flight(16.0, [{"channel": "PLA", "class": "drift", "start_s": 6.0, "rate": 0.04}], seed=3,
                         manoeuvre={"kind": "steps", "start": "cruise"}))
    assert any(d.channel != "PLA" for d in no_check.detections)  # the case this guards


def test_a_slow_lever_drift_in_lever_ramps_is_found_sooner_with_the_levers_own_model(classifier: Classifier) -> None:
    # the slowest drift of the fault table (2.4 deg/s) in flights of aggressive lever steps and ramps:
    # the lever's own model (canmon.redundancy.lever) sees the engine not answer it; without it (the learned
    # model's residual, and the engine-transient gate) it is found 1-5 s later, or not at all
    for seed in range(40, 45):
        fault = Fault("PLA", FaultClass.drift, start_s=8.0, rate=0.02)
        found = {use: random_flight_detections(classifier, seed, 20.0, [fault], batch_seed=3,
                                               config=MonitorConfig.of(lever_evidence=use))
                 for use in (True, False)}
        assert [f[:2] for f in found[True]] == [("PLA", "drift")], (seed, found)
        assert found[True][0][2] <= 8.0 + 5.0, (seed, found)
        assert not found[False] or found[False][0][2] > found[True][0][2], (seed, found)


def test_the_levers_model_runs_once_per_history_and_flags_the_same(classifier: Classifier, monkeypatch) -> None:
    # a hop's window plane and its evidence (and a lever vote's evidence without another channel)
    # read the same history: its model's run is kept, not repeated
    import canmon.monitor.evidence as monitor_module
    import canmon.redundancy.lever as lever_module

    codec = Codec()
    readings, _ = random_flights([40], 16.0, batch_seed=3, faults=[Fault("PLA", FaultClass.drift, 8.0, rate=0.04)])
    ids, data = codec.encode_sensor_batch(readings[0])
    ts = START + np.repeat(np.arange(readings.shape[1]), 3) * DT
    flags = np.zeros(len(ids), bool)
    real, rows = lever_module.lever_residuals, []

    def counted(history: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        rows.extend(h.tobytes() for h in history)
        return real(history, missing)

    monkeypatch.setattr(lever_module, "lever_residuals", counted)
    found, runs = {}, {}
    for keep in (1024, 0):
        monkeypatch.setattr(monitor_module, "_LEVER_CACHE", keep)
        rows.clear()
        m = Monitor(classifier, codec)
        for a in range(0, len(ids), 300):  # a second at a time, as live
            sl = slice(a, a + 300)
            m.feed_arrays(ts[sl], ids[sl], data[sl], np.full(len(ids[sl]), 8), flags[sl], flags[sl])
        found[keep], runs[keep] = [(d.channel, d.health.name, d.time) for d in m.detections], list(rows)
    assert found[1024] == found[0] and found[0][:1] and found[0][0][:2] == ("PLA", "drift")
    assert len(runs[1024]) == len(set(runs[1024])) == len(set(runs[0])) > 20  # each history once
    assert len(runs[0]) > 1.5 * len(set(runs[0]))  # the case this guards: 85 runs of 53 histories


def test_a_small_bias_in_an_engine_transient_counts_at_the_models_own_error(classifier: Classifier) -> None:
    # NL biased by 4.5 noise sigmas while the lever steps and ramps: the residual model's own error is
    # under 1 sigma there, so the bias shows (4.5-5 sigmas) where the older fixed floor of 6 sigmas in
    # a transient held it back, or held it 2 s longer
    found = {}
    for floor in (MonitorConfig().thresholds.residual_sigmas_transient, 6.0):
        for seed in (46, 53, 54):
            fault = Fault("NL", FaultClass.bias, 8.0, magnitude=-noise_size(seed, "NL", 4.5))
            found[floor, seed] = random_flight_detections(classifier, seed, 16.0, [fault], batch_seed=seed,
                                                          config=MonitorConfig.of(residual_sigmas_transient=floor))
    new = MonitorConfig().thresholds.residual_sigmas_transient
    assert all([f[:2] for f in found[new, s]] == [("NL", "bias")] and found[new, s][0][2] <= 8.0 + 2.0
               for s in (46, 53, 54)), found
    assert all(not found[6.0, s] or found[6.0, s][0][2] > found[new, s][0][2] for s in (46, 53, 54)), found


def test_a_p3_bias_is_not_taken_for_p5s_whose_prediction_leans_on_p3(classifier: Classifier) -> None:
    # a P3 bias of 6 noise sigmas drags the P5 (and NL) predictions: P5's evidence outgrows P3's own and,
    # P5's model being poor without P3, stays above the need without P3. It halves, though, while P3's
    # keeps without P5: P5's is P3's echo (6 of the three campaigns' 21 misses were such P3 biases).
    # Where P5's model without P3 is offset (-16 sigmas in steady flight), P5's level keeps without P3 and
    # P3's collapses without P5: the changes since before the onset tell (the last five flights)
    by_levels = ((0, 1), (0, -1), (13, 1), (24, 1), (24, -1))
    by_changes = ((1, 1), (7, 1), (8, 1), (19, 1), (28, 1))
    configs = {"changes": MonitorConfig(), "levels": MonitorConfig.of(echo_by_change=False),
               "none": MonitorConfig.of(echo_check=False)}
    right: dict[str, list[bool]] = {name: [] for name in configs}
    for seed, sign in (*by_levels, *by_changes):
        fault = Fault("P3", FaultClass.bias, 8.0, magnitude=sign * noise_size(seed, "P3", 6.0))
        for name, config in configs.items():
            if name == "none" and (seed, sign) in by_changes:
                continue
            found = random_flight_detections(classifier, seed, 16.0, [fault], batch_seed=seed, config=config)
            right[name].append([d[:2] for d in found] == [("P3", "bias")])
    assert all(right["changes"]), right
    assert all(right["levels"][:5]) and sum(right["levels"][5:]) <= 1, right  # the case the changes guard (0 of 5)
    assert sum(right["none"]) <= 1, right  # the case the levels guard (measured: 0 of 5)


def test_an_nl_drift_is_not_taken_for_the_levers_whose_model_runs_on_nl(classifier: Classifier) -> None:
    # NL reading low makes the lever's residual high (2 deg per %): the lever's evidence is NL's
    # where NL's own residual, predicted without the lever, explains it
    def unchecked(m: Monitor) -> None:
        m.decider.iso.lever_leans_on_its_inputs = lambda evidence, transient: False  # type: ignore[method-assign]

    found = {}
    for check in (True, False):
        for seed in (44, 45, 46):
            fault = Fault("NL", FaultClass.drift, start_s=8.0, rate=-0.12)
            found[check, seed] = [d[:2] for d in random_flight_detections(
                classifier, seed, 16.0, [fault], batch_seed=3, prepare=None if check else unchecked)]
    assert all(found[True, seed] == [("NL", "drift")] for seed in (44, 45, 46)), found
    assert any(("PLA", "drift") in found[False, seed] for seed in (44, 45, 46)), found  # the case this guards


def test_a_bias_step_is_no_spike_whatever_its_phase_to_the_hop(classifier: Classifier) -> None:
    # a step at the very end of a window passes for a pulse's start; the class confirmed must fit the
    # latest window, where neither the CNN nor the pulse check sees a spike any more (2 of these 25
    # onsets were confirmed as spikes before that rule)
    found = []
    for k in range(25):
        m = Monitor(classifier)
        m.feed(flight(10.0, [{"channel": "P3", "class": "bias", "start_s": 6.0 + 0.01 * k, "magnitude": -0.08}],
                      seed=20 + k))
        found.append([(d.channel, d.health.name) for d in m.detections])
    assert not any(h == "spike" for f in found for _, h in f), found
    assert sum(f == [("P3", "bias")] for f in found) >= 24, found


def test_a_residual_model_other_than_the_one_the_cnn_was_trained_on_is_refused(classifier: Classifier) -> None:
    model = ResidualModel.load()
    assert classifier.card["residual"]["sha256"] == model.card["sha256"]  # the shipped pair matches
    other = ResidualModel(model.w, {**model.card, "sha256": "0" * 64}, model.path)
    with pytest.raises(ModelError, match=r"canmon-production-int8.onnx was trained on the residuals of residual "
                                         r"model sha256 .*the monitor loaded .*canmon-residual.npz"):
        Monitor(classifier, residual=other)


def test_running_median_of_nine_is_numpys() -> None:
    """The pulse check's running median (a min/max network) gives np.median's values, ties and NaN."""
    from canmon.monitor import running_median9

    rng = np.random.default_rng(8)
    for dtype in (np.float32, np.float64):
        x = rng.standard_normal((40, 80)).astype(dtype)
        x[:, ::3] = np.round(x[:, ::3], 1)  # ties
        x[5, 20] = np.nan
        want = np.median(np.lib.stride_tricks.sliding_window_view(x, 9, axis=1), axis=2)
        got = running_median9(x)
        assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)
    perms = np.array([rng.permutation(9) for _ in range(5000)], np.float64)  # every order of 0..8
    assert (running_median9(perms)[:, 0] == 4.0).all()


def test_noise_ratio_of_a_quiet_channel() -> None:
    # the factor of Thresholds.residual_noise_power (an experiment, off by default): the others'
    # median noise over the channel's own; a sigma not known is NaN and left out of the medians
    sigma = np.array([0.002, 0.004, 0.004, 0.004, 0.004, 0.004, 0.004, 0.008, np.nan])
    ratio = noise_ratio(sigma)
    assert ratio[0] == pytest.approx(2.0) and ratio[7] == pytest.approx(0.5) and np.isnan(ratio[8])
    assert np.allclose(ratio[1:7], 1.0)
    assert np.allclose(noise_ratio(np.stack([sigma, sigma[::-1]]))[1], ratio[::-1], equal_nan=True)
    assert np.isnan(noise_ratio(np.full(9, np.nan))).all()
    assert MonitorConfig().thresholds.residual_noise_power == 0.0


def test_on_hop_traces_every_decided_hop_and_changes_nothing(classifier: Classifier) -> None:
    frames = flight(12.0, [{"channel": "P5", "class": "open_circuit", "start_s": 8.0}])
    plain = Monitor(classifier)
    plain_out = plain.feed(frames)
    traces: list = []
    hooked = Monitor(classifier, on_hop=traces.append)
    assert as_tuples(hooked.feed(frames)) == as_tuples(plain_out)
    assert hooked.detections == plain.detections and len(plain.detections) == 1
    times = [t.time for t in traces]
    assert len(traces) == hooked.counters.hops and np.allclose(np.diff(times), 0.25)
    found = plain.detections[0]
    p5 = INDEX["P5"]
    at = next(t for t in traces if t.latched[p5] is not None)
    assert at.time == found.time and at.health[p5] == found.health
    assert all(t.latched[p5] is None for t in traces if t.time < found.time)
    assert traces[-1].evidence.shape == traces[-1].model_error.shape == (9,)
    assert p5 in traces[-1].view.votes


def test_a_channel_the_bundle_has_no_model_of_is_never_judged_and_never_lost(classifier: Classifier) -> None:
    # P5 "not_available": its open circuit is not flagged, its health stays not_available, the others are judged
    frames = flight(14.0, [{"channel": "P5", "class": "open_circuit", "start_s": 7.0},
                           {"channel": "NH", "class": "short_circuit", "start_s": 9.0}])
    m = Monitor(classifier, config=MonitorConfig(not_available=("P5",)))
    out = m.feed(frames)
    assert [(d.channel, d.health.name) for d in m.detections] == [("NH", "short_circuit")]
    states = health_frames(out, Codec())
    assert {s[INDEX["P5"]] for _, s in states} == {int(Health.not_available)}
    assert states[-1][1][INDEX["T45"]] == int(Health.normal)
    # the channels of a message that never comes: no signal_lost, the monitor runs, the others are judged
    e3 = Codec().frame_ids[SENSOR_MESSAGES[2]]
    m = Monitor(classifier, config=MonitorConfig(not_available=("T45", "T5", "P5"), residual=False))
    out = m.feed([f for f in flight(10.0) if f.arbitration_id != e3])
    states = health_frames(out, Codec())
    assert all(s[INDEX[c]] == int(Health.not_available) for _, s in states for c in ("T45", "T5", "P5"))
    assert states[-1][1][INDEX["NL"]] == int(Health.normal) and m.counters.timeouts == 0
    assert m.state().name == "running" and m.detections == []
    with pytest.raises(ValueError, match="unknown channels XX"):
        Monitor(classifier, config=MonitorConfig(not_available=("XX",)))


def _flight_arrays(reading: np.ndarray, codec: Codec) -> tuple[np.ndarray, ...]:
    ids, data = codec.encode_sensor_batch(reading)
    ts = START + np.repeat(np.arange(reading.shape[0]), 3) * DT
    flags = np.zeros(len(ids), bool)
    return ts, ids, data, np.full(len(ids), 8), flags, flags


def test_models_that_do_not_fit_the_engine_are_reported_and_raise_no_more_than_the_windows(
        classifier: Classifier) -> None:
    # the shipped bundle (canmon's turboshaft) hears the turbofan: most residuals off together at once
    codec = Codec()
    readings, _ = random_flights([21, 22], 60.0, batch_seed=6, engine="turbofan")
    status_id = codec.frame_ids["MonitorStatus"]
    for reading in readings:
        arrays = _flight_arrays(reading, codec)
        m = Monitor(classifier, codec)
        out = m.feed_arrays(*arrays)
        assert m.decider.mismatch is not None and m.decider.mismatch[0] - START <= 30.0
        assert len(m.decider.mismatch[1]) >= MonitorConfig().thresholds.mismatch_channels
        states = [int(codec.decode(f)[1]["MonitorStatus_State"]) for f in out if f.arbitration_id == status_id]
        assert states[-1] == int(MonitorState.model_mismatch)
        assert m.summary()["model_mismatch"]["advice"].startswith("this model does not fit this engine")
        windows_alone = Monitor(classifier, codec, MonitorConfig(residual=False))
        windows_alone.feed_arrays(*arrays)
        assert len(m.detections) <= len(windows_alone.detections)


def test_one_sensors_fault_seen_through_the_predictions_is_no_mismatch(classifier: Classifier) -> None:
    # an NL drift moves the predictions of T25, P3, T5 and the lever, which lean on NL: leaving NL out clears them
    for cls, rate in (("drift", 0.06), ("bias", None)):
        fault = {"channel": "NL", "class": cls, "start_s": 6.0, **({"rate": rate} if rate else {"magnitude": 0.08})}
        m = Monitor(classifier)
        m.feed(flight(20.0, [fault], seed=3, manoeuvre={"kind": "steps", "start": "cruise"}))
        assert m.decider.mismatch is None, cls
        assert [(d.channel, d.health.name) for d in m.detections][:1] == [("NL", cls)]


# --- a DBC that is not the ECU's ------------------------------------------------------------------------------


def test_a_dbc_misfit_is_found_at_the_same_frame_whatever_the_batching() -> None:
    from canmon.monitor.dbcfit import DBC_MISMATCH_SPAN_S, DbcFit

    t = 100.0 + np.arange(1500) * DT
    out = (np.arange(1500) >= 300) & (np.arange(1500) % 3 != 0)  # 2 of 3 frames out of range from 3 s on
    whole, framewise, chunked = DbcFit(1), DbcFit(1), DbcFit(1)
    whole.take(0, t, out)
    for i in range(len(t)):
        framewise.take(0, t[i : i + 1], out[i : i + 1])
    for a in range(0, len(t), 37):
        chunked.take(0, t[a : a + 37], out[a : a + 37])
    assert whole.found == framewise.found == chunked.found and len(whole.found) == 1
    f = whole.found[0]
    assert f.time - 100.0 >= DBC_MISMATCH_SPAN_S and f.since >= f.time - DBC_MISMATCH_SPAN_S
    assert f.out_of_range > f.frames / 2
    # a third out of range is a bad link, not a DBC
    third = DbcFit(1)
    third.take(0, t, np.arange(1500) % 3 == 0)
    assert not third.found


def test_a_dbc_that_cannot_carry_dbc_mismatch_reports_degraded(classifier: Classifier, tmp_path: Path) -> None:
    """A DBC written before dbc_mismatch (MonitorStatus_State up to 5), with T45's scale 2.5x the ECU's."""
    import cantools

    from canmon.paths import DBC_DIR

    text = (DBC_DIR / "engine.dbc").read_text()
    old = [' SG_ T45 : 16|16@1+ (0.02,300)', ' SG_ MonitorStatus_State : 0|4@1+ (1,0) [0|6]', ' 6 "dbc_mismatch"']
    assert all(s in text for s in old)
    text = text.replace(old[0], ' SG_ T45 : 16|16@1+ (0.05,300)').replace(old[1], old[1].replace("6]", "5]"))
    path = tmp_path / "old.dbc"
    path.write_text(text.replace(old[2], ""))
    codec = Codec(cantools.database.load_file(str(path)))
    assert not codec.carries_state(MonitorState.dbc_mismatch) and Codec().carries_state(MonitorState.dbc_mismatch)
    m = Monitor(classifier, codec=Codec(cantools.database.load_file(str(path))))
    out = m.feed(Emulator(parse_scenario({"seed": 0}), start_time=100.0).step(1500))
    assert m.intake.dbc_fit.found, "the scale change went unseen"
    found = m.intake.dbc_fit.found[0].time
    states = [(f.timestamp, codec.decode(f)[1]["MonitorStatus_State"]) for f in out
              if f.arbitration_id == codec.frame_ids["MonitorStatus"]]
    assert {s for t, s in states if t > found} == {int(MonitorState.degraded)}


def fed_live(classifier: Classifier, frames: list[can.Message], shed: Callable[[int, float], bool],
             codec: Codec | None = None) -> tuple[Monitor, list[can.Message]]:
    """``frames`` fed as the live runner feeds a monitor, a hop of frame time (25 samples) at a time; where
    ``shed(i, t)`` says so for chunk i ending at frame time t, with every hop due in it skipped."""
    m = Monitor(classifier, codec)
    out: list[can.Message] = []
    for i, a in enumerate(range(0, len(frames), 75)):
        chunk = frames[a : a + 75]
        end = chunk[-1].timestamp
        out += m.feed(chunk, shed_before=end + 1e-3 if shed(i, end - START) else None)
    return m, out


def test_skipped_hops_are_counted_said_and_raise_no_false_flag(classifier: Classifier) -> None:
    codec = Codec()
    frames = flight(40.0, manoeuvre={"kind": "random"}, seed=11)
    whole = Monitor(classifier)
    replayed = whole.feed(frames)
    # fed a hop at a time without shed_before: the replay's frames bit for bit
    unshed, out = fed_live(classifier, frames, lambda i, t: False)
    assert as_tuples(out) == as_tuples(replayed) and unshed.counters.hops_skipped == 0
    # two hops in three skipped from 10 s to 30 s: counted, said, and no flag raised
    m, out = fed_live(classifier, frames, lambda i, t: 10.0 <= t < 30.0 and i % 3 != 0, codec)
    c = m.counters
    assert c.hops_skipped > 50 and c.hops + c.hops_skipped == whole.counters.hops
    assert m.detections == [] and whole.detections == []
    health = health_frames(out, codec)
    assert [t for t, _ in health] == [t for t, _ in health_frames(replayed, codec)]  # every tick ran
    assert all(h == [Health.normal] * 9 for t, h in health if t > START + 6.0)
    status = [(f.timestamp - START, codec.decode(f, choices=True)[1]) for f in out
              if f.arbitration_id == codec.frame_ids["MonitorStatus"]]
    load = [(f.timestamp - START, codec.decode(f)[1]["HopsSkipped"]) for f in out
            if f.arbitration_id == codec.frame_ids["MonitorLoad"]]
    assert [t for t, _ in load] == [t for t, _ in status]
    # degraded from the first hop skipped (10 s, the status of that tick says it) until 8 hops in a row were
    # classified after the last (29.75 s): 30.0 to 31.75
    degraded = [round(t) for t, s in status if s["MonitorStatus_State"] == "degraded"]
    assert degraded == list(range(10, 32)), degraded
    skipped = {round(t): n for t, n in load}
    assert skipped[9] == 0 and skipped[10] == 1 and load[-1][1] == c.hops_skipped
    assert not m.shedding


def test_a_fault_is_confirmed_while_hops_are_skipped_and_never_cleared_by_them(classifier: Classifier) -> None:
    codec = Codec()
    frames = flight(30.0, [{"channel": "P5", "class": "open_circuit", "start_s": 15.0}])
    m, out = fed_live(classifier, frames, lambda i, t: 10.0 <= t < 25.0 and i % 3 != 0, codec)
    (det,) = m.detections
    assert det.channel == "P5" and det.health.name == "open_circuit"
    assert 0 < det.time - (START + 15.0) <= 1.0 and m.counters.hops_skipped > 30
    after = [h[INDEX["P5"]] for t, h in health_frames(out, codec) if t > det.time]
    assert set(after) == {Health.open_circuit}


def test_a_dbc_without_monitor_load_gets_none_and_our_own_fed_back_are_echoes(classifier: Classifier,
                                                                             tmp_path: Path) -> None:
    from canmon.bus.codec import DEFAULT_DBC, load_dbc

    path = tmp_path / "old.dbc"
    path.write_text(dbc_without_load(DEFAULT_DBC.read_text()))
    frames = flight(3.0)
    out = Monitor(classifier, Codec(load_dbc(path))).feed(frames)
    assert {f.arbitration_id for f in out} == {0x180, 0x181}
    out = Monitor(classifier).feed(frames)
    assert {f.arbitration_id for f in out} == {0x180, 0x181, 0x182}
    again = Monitor(classifier)
    again.feed(sorted([*frames, *out], key=lambda f: f.timestamp))
    assert again.counters.echoes == len(out) and again.counters.unknown_ids == 0


def test_prepare_loads_ahead_and_changes_nothing(classifier: Classifier) -> None:
    frames = flight(8.0, [{"channel": "P5", "class": "open_circuit", "start_s": 6.0}])
    prepared = Monitor(classifier)
    prepared.prepare()
    assert as_tuples(prepared.feed(frames)) == as_tuples(Monitor(classifier).feed(frames))
    assert len(prepared.detections) == 1
