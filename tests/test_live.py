"""The live runner's intake queue and its load shedding, on a real python-can virtual bus with the shipped model."""

from __future__ import annotations

import threading
import time

import can
import numpy as np
import pytest

from canmon.bus.codec import Codec
from canmon.bus.live import FrameQueue, run_live
from canmon.classifier import Classifier
from canmon.monitor import Monitor
from canmon.perf import SlowClassifier
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario

START = 5000.0


def frame(ts: float, i: int = 0) -> can.Message:
    return can.Message(timestamp=ts, arbitration_id=0x100, data=i.to_bytes(8, "little"), is_extended_id=False)


def test_the_queue_drops_the_oldest_when_full_and_counts_them() -> None:
    q = FrameQueue(size=3)
    for i in range(5):
        q.on_message_received(frame(START + i * 0.01, i))
    assert q.dropped == 2 and q.high_water == 3 and len(q) == 3
    assert [int.from_bytes(m.data, "little") for m in q.take()] == [2, 3, 4]
    assert len(q) == 0 and q.take() == [] and q.waited(time.monotonic()) == 0.0
    with pytest.raises(ValueError, match="not positive"):
        FrameQueue(0)


def test_the_queue_gives_a_hop_at_a_time_and_where_the_fresh_frames_begin() -> None:
    q = FrameQueue()
    assert q.fresh_from(0.0) is None and q.take(0.25) == []
    for i in range(100):  # 1 s of frame time, 10 ms apart
        q.on_message_received(frame(START + i * 0.01, i))
    cut = time.monotonic()
    for i in range(100, 110):  # arrived later: fresh
        q.on_message_received(frame(START + i * 0.01, i))
    assert q.fresh_from(cut) == START + 1.0
    assert q.fresh_from(time.monotonic() + 1.0) == pytest.approx(START + 1.09)  # all stale: the newest
    chunk = q.take(0.25)
    assert len(chunk) == 25 and chunk[0].timestamp == START and len(q) == 85
    # behind, the frames of the hops skipped go at once: all those before the fresh ones
    stale = q.take_before(START + 1.0)
    assert len(stale) == 75 and stale[-1].timestamp == pytest.approx(START + 0.99) and len(q) == 10
    assert len(q.take_before(START)) == 1  # at least one: a turn always makes progress
    assert len(q.take()) == 9


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    with Classifier.load() as c:
        yield c


def paced_send(bus: can.BusABC, frames: list[can.Message], speed: list[tuple[float, float]],
               sent_at: dict[float, float], stop: threading.Event) -> None:
    """Send ``frames`` paced to the wall clock: from frame time ``t`` (seconds after the first frame) on,
    ``speed`` times real time (a list of (t, speed), in order); note when each frame time went out."""
    t0, wall = frames[0].timestamp, time.monotonic()
    at = 0.0  # wall seconds after the start at which the current segment began
    seg = 0
    for m in frames:
        t = m.timestamp - t0
        while seg + 1 < len(speed) and t >= speed[seg + 1][0]:
            at += (speed[seg + 1][0] - speed[seg][0]) / speed[seg][1]
            seg += 1
        due = wall + at + (t - speed[seg][0]) / speed[seg][1]
        delay = due - time.monotonic()
        if delay > 0 and stop.wait(delay):
            return
        bus.send(m)
        sent_at[round(m.timestamp, 6)] = time.monotonic()


def test_a_slow_monitor_skips_hops_loses_no_frame_says_degraded_and_catches_up(classifier: Classifier,
                                                                               channel_name: str) -> None:
    # a flight with an open circuit on T5 at 9 s; 8 s to 16 s of it at 4x real time, the rest at real time.
    # Each hop's classification takes 0.18 s (0.02 s per window, nine windows): real time leaves 0.25 s per
    # hop, 4x real time 62 ms: the monitor falls behind in the fast part and keeps up in the rest.
    codec = Codec()
    scenario = parse_scenario({"seed": 4, "manoeuvre": {"kind": "hold", "start": "cruise"},
                               "faults": [{"channel": "T5", "class": "open_circuit", "start_s": 9.0}]})
    frames = Emulator(scenario, start_time=START).step(2400)  # 24 s
    speed = [(0.0, 8.0), (8.0, 4.0), (16.0, 1.0)]
    slow = SlowClassifier(classifier, per_window_s=0.02)
    monitor = Monitor(slow, codec)
    kw = {"interface": "virtual", "channel": channel_name, "preserve_timestamps": True}
    stop, quit_sender = threading.Event(), threading.Event()
    heard: list[tuple[float, can.Message]] = []
    sent_at: dict[float, float] = {}
    with can.Bus(**kw) as ecu, can.Bus(**kw) as rig, can.Bus(**kw) as monitor_bus:
        rig_reader = can.Notifier(rig, [lambda m: heard.append((time.monotonic(), m))])
        sender = threading.Thread(target=paced_send, args=(ecu, frames, speed, sent_at, quit_sender))

        def finish() -> None:
            sender.join()
            stop.wait(1.0)  # what arrived at the end gets its turn
            stop.set()

        sender.start()
        threading.Thread(target=finish).start()
        try:
            stats = run_live(monitor, lambda: monitor_bus, stop=stop, max_lag_s=0.5)
        finally:
            quit_sender.set()
            stop.set()
            sender.join()
        rig_reader.stop()
    c = monitor.counters
    # no frame lost: the monitor was fed every frame sent, and said so on the bus
    assert stats.frames_in == c.frames == len(frames) and stats.frames_dropped == 0
    assert 0 < stats.queue_high_water < len(frames)
    status = [(w, m.timestamp, codec.decode(m, choices=True)[1]) for w, m in heard
              if m.arbitration_id == codec.frame_ids["MonitorStatus"]]
    load = [(m.timestamp, codec.decode(m)[1]) for _, m in heard if m.arbitration_id == codec.frame_ids["MonitorLoad"]]
    in_flight = [s for s in status if s[1] < frames[-1].timestamp]
    assert in_flight[-1][2]["FramesReceived"] == round((in_flight[-1][1] - START) * 300) % 65536
    # it fell behind and skipped hops, said degraded meanwhile and how many it skipped; then caught up
    assert c.hops_skipped > 0 and c.hops > 0
    states = [s[2]["MonitorStatus_State"] for s in in_flight]
    assert "degraded" in states and states[-1] == "running", states
    assert max(v["HopsSkipped"] for _, v in load) == c.hops_skipped
    assert [v["FramesDropped"] for _, v in load] == [0] * len(load)
    # the open circuit found, nothing else
    assert [(d.channel, d.health.name) for d in monitor.detections] == [("T5", "open_circuit")]
    assert 0 < monitor.detections[0].time - (START + 9.0) <= 1.0
    # how late the flags went out, wall time after the frame time they carry was sent: bounded while behind
    # (max_lag_s and a hop or two of work), and back to a poll and a hop's work once caught up
    late = np.array([(w - sent_at[round(m.timestamp, 6)], m.timestamp - START) for w, m in heard
                     if m.arbitration_id == codec.frame_ids["SensorHealth"] and round(m.timestamp, 6) in sent_at])
    assert late[:, 0].max() < 0.5 + 1.0, late[:, 0].max()
    assert stats.lag_max_s < 0.5 + 1.0
    assert np.median(late[late[:, 1] > 21.0, 0]) < 0.3
