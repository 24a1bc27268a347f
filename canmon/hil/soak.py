"""Soak: many simulated hours through the monitor core at full speed; memory, flags and counters over time.

``soak(hours)`` runs it and returns a :class:`SoakResult`; ``report(res)`` is its markdown table and
``passed(res)`` its verdict. ``tools/bench/soak.py`` (``make soak``: 24 simulated hours) is the command.

The simulator (engine, sensors, faults; a random lever profile) makes the nine channels chunk by
chunk (10 s at a time: never more in memory), the codec turns them into the EngineSensors frames
(E2E CRC, 4-bit counters), and the monitor core takes them as arrays (``Monitor.feed_arrays``, the
replay fast path) with a clock starting at a 2023 epoch time, 1.7e9 s. Its output frames are checked
as they come:

- faults: one abrupt fault (open/short circuit, spike, periodic disturbance, 20 s, channel and class
  in turn) in the middle of each of ``n_faults`` equal slices of the run. Correct: the channel is
  confirmed with the injected class within 5 s of the onset. 5 s after the fault ends a
  ``MonitorReset`` frame clears the channel's latch. Any other confirmed fault is a false alarm; it
  is counted, and reset at the next chunk (an operator acknowledging it), so that it cannot hide a
  later fault;
- counters: every ``MonitorStatus`` frame's ``FramesReceived`` (16 bits, rolling over by design)
  must be the previous one plus the frames fed in that second, modulo 2**16; the E2E counters of
  the sensor frames (4 bits) roll over every 16 frames: no counter error or duplicate may appear;
- memory: resident set size (VmRSS) every ``sample_h`` simulated hours.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from canmon.bus.codec import MONITOR_RESET, STATUS_MESSAGE, Codec
from canmon.channels import DT, INDEX, NAMES
from canmon.classifier import Classifier
from canmon.health import FaultClass
from canmon.monitor import Monitor
from canmon.sim.faults import Fault, Pulse
from canmon.sim.scenario import parse_scenario
from canmon.sim.simulation import Simulator

__all__ = ["SECTION", "START", "SoakResult", "fault_plan", "passed", "report", "rss_mib", "soak"]

SECTION = "Soak: 24 simulated hours through the monitor core"
START = 1.7e9  # frame time of sample 0 (2023-11-14): float64 microseconds hold at this size
CHUNK_S = 10.0
FAULT_S = 20.0
DETECT_WITHIN_S = 5.0
RESET_AFTER_S = 5.0  # after the fault ends: the window is clean again
FRAMES_BITS = 16  # MonitorStatus FramesReceived
KINDS = (FaultClass.open_circuit, FaultClass.short_circuit, FaultClass.spike, FaultClass.periodic_disturbance)


def fault_plan(hours: float, n: int) -> list[Fault]:
    """n abrupt faults, one in the middle of each of n equal slices of the run, channel and class in turn."""
    span = hours * 3600 / n
    plan = []
    for i in range(n):
        start = round((i + 0.5) * span / DT) * DT
        ch, kind = NAMES[(2 * i + 1) % len(NAMES)], KINDS[i % len(KINDS)]
        if kind is FaultClass.spike:
            f = Fault(ch, kind, start, FAULT_S, pulses=(Pulse(0.0, 2, 0.2), Pulse(0.2, 2, -0.2), Pulse(0.4, 2, 0.2)))
        elif kind is FaultClass.periodic_disturbance:
            f = Fault(ch, kind, start, FAULT_S, magnitude=0.1, frequency_hz=5.0)
        else:
            f = Fault(ch, kind, start, FAULT_S, level=0.01)
        plan.append(f)
    return plan


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


@dataclass
class SoakResult:
    hours: float
    sample_h: float = 1.0
    wall_s: float = 0.0
    rss: list[tuple[float, float]] = field(default_factory=list)  # (simulated hour, MiB)
    faults: list[tuple[Fault, str, float | None]] = field(default_factory=list)  # fault, found class, delay
    false_alarms: list[tuple[float, str, str]] = field(default_factory=list)  # (hour, channel, class)
    status_frames: int = 0
    status_bad: int = 0  # FramesReceived steps that do not match the frames fed
    frames_rollovers: int = 0
    counters: dict[str, int] = field(default_factory=dict)
    final_time: float = 0.0
    lever_points: int = 0  # the simulator's lever profile: grows with simulated time (the harness, not the monitor)
    detections: int = 0  # Monitor.detections: a record of every confirmed fault, kept by design

    @property
    def correct(self) -> int:
        return sum(found == f.kind.name for f, found, _ in self.faults)


def soak(hours: float, *, n_faults: int | None = None, sample_h: float = 1.0, seed: int = 12,
         classifier: Classifier | None = None, progress: bool = False) -> SoakResult:
    """``hours`` simulated hours through a fresh monitor (the shipped model unless ``classifier``), with
    ``n_faults`` faults (default: one per hour, at least 2); ``progress``: a line on stderr per RSS sample."""
    res = SoakResult(hours, sample_h)
    n_faults = n_faults if n_faults is not None else max(2, round(hours))
    plan = fault_plan(hours, n_faults)
    sim = Simulator(parse_scenario({"seed": seed, "manoeuvre": {"kind": "random"}}))
    for f in plan:
        sim.inject(f)
    codec = Codec()
    status_id = codec.frame_ids[STATUS_MESSAGE]
    reset_id = codec.frame_ids[MONITOR_RESET]
    clf = classifier or Classifier.load()
    mon = Monitor(clf)
    n_chunk = int(round(CHUNK_S / DT))
    total = int(round(hours * 3600 / DT))
    pending_resets = sorted((f.end_s + RESET_AFTER_S, INDEX[f.channel]) for f in plan)
    found: dict[int, tuple[str, float | None]] = {}
    seen_detections = 0
    fed_times: list[np.ndarray] = []  # frame times fed since the previous status frame's time
    prev_status: tuple[float, int] | None = None
    next_sample_h = 0.0
    ones = np.ones(3 * n_chunk, np.int64) * 8
    zeros = np.zeros(3 * n_chunk, bool)
    t0 = time.perf_counter()
    try:
        while sim.sample < total:
            first = sim.sample
            n = min(n_chunk, total - first)
            chunk = sim.advance(n)
            ids, data = codec.encode_sensor_batch(chunk.reading, counters=first % 16)
            ts = START + (first + np.repeat(np.arange(n), 3)) * DT
            out = mon.feed_arrays(ts, ids, data, ones[: 3 * n], zeros[: 3 * n], zeros[: 3 * n])
            fed_times.append(np.round(ts * 1e6) / 1e6)
            now_s = (first + n) * DT
            resets = []
            while pending_resets and pending_resets[0][0] <= now_s:
                resets.append(pending_resets.pop(0)[1])
            # new detections: an injected fault's, or false alarms (reset at once, like an operator would)
            for d in mon.detections[seen_detections:]:
                t = d.time - START
                i = next((k for k, f in enumerate(plan) if INDEX[f.channel] == INDEX[d.channel]
                          and f.start_s - 1e-6 <= t <= f.start_s + DETECT_WITHIN_S), None)
                if i is not None and i not in found:
                    found[i] = (d.health.name, t - plan[i].start_s)
                else:
                    res.false_alarms.append((t / 3600, d.channel, d.health.name))
                    resets.append(INDEX[d.channel])
            seen_detections = len(mon.detections)
            if resets:
                rt = np.round((START + now_s - DT / 2) * 1e6) / 1e6  # between this chunk and the next
                k = len(resets)
                rdata = np.zeros((k, 8), np.uint8)
                rdata[:, 0] = resets
                out += mon.feed_arrays(np.full(k, rt), np.full(k, reset_id), rdata, np.ones(k, np.int64),
                                       np.zeros(k, bool), np.zeros(k, bool))
                fed_times.append(np.full(k, rt))
            prev_status = _check_status(res, out, status_id, codec, fed_times, prev_status)
            if now_s / 3600 >= next_sample_h - 1e-9 or sim.sample >= total:
                res.rss.append((now_s / 3600, rss_mib()))
                next_sample_h += sample_h
                if progress:
                    print(f"  {now_s / 3600:6.2f} h simulated, {time.perf_counter() - t0:7.1f} s wall, "
                          f"RSS {res.rss[-1][1]:.1f} MiB, false alarms {len(res.false_alarms)}",
                          file=sys.stderr, flush=True)
    finally:
        if classifier is None:
            clf.close()
    res.wall_s = time.perf_counter() - t0
    res.faults = [(f, *found.get(i, ("missed", None))) for i, f in enumerate(plan)]
    res.counters = dict(vars(mon.counters))
    res.final_time = mon.clock
    res.lever_points = len(sim.manoeuvre._t)
    res.detections = len(mon.detections)
    return res


def _check_status(res: SoakResult, out: list[can.Message], status_id: int, codec: Codec, fed_times: list[np.ndarray],
                  prev: tuple[float, int] | None) -> tuple[float, int] | None:
    """Each MonitorStatus FramesReceived = previous + frames fed between their times, mod 2**16."""
    status = [m for m in out if m.arbitration_id == status_id]
    if not status:
        return prev
    times = np.concatenate(fed_times)
    for m in status:
        value = int(codec.decode(m)[1]["FramesReceived"])
        res.status_frames += 1
        if prev is not None:
            fed = int(np.count_nonzero((times >= prev[0]) & (times < m.timestamp)))
            if value != (prev[1] + fed) % (1 << FRAMES_BITS):
                res.status_bad += 1
            if value < prev[1]:
                res.frames_rollovers += 1
        prev = (m.timestamp, value)
    assert prev is not None
    keep = times >= prev[0]
    fed_times[:] = [times[keep]]
    return prev


def report(res: SoakResult) -> str:
    c = res.counters
    resets = c.get("reset_frames", c["resets"])
    rss = res.rss
    first, last = rss[1] if len(rss) > 1 else rss[0], rss[-1]
    curve = ", ".join(f"{v:.1f}" for _, v in rss)
    missed = [f"{f.channel} {f.kind.name} at {f.start_s / 3600:.2f} h: {found}"
              for f, found, _ in res.faults if found != f.kind.name]
    delays = [d for f, found, d in res.faults if found == f.kind.name and d is not None]
    per_hour = len(res.false_alarms) / res.hours
    halves = [sum(1 for h, _, _ in res.false_alarms if (h < res.hours / 2) == first) for first in (True, False)]
    kinds: dict[str, int] = {}
    for _, ch, k in res.false_alarms:
        kinds[f"{ch} {k}"] = kinds.get(f"{ch} {k}", 0) + 1
    fa = ", ".join(f"{name} {n}" for name, n in sorted(kinds.items(), key=lambda kv: -kv[1])[:8])
    hourly = np.bincount(np.array([int(h) for h, _, _ in res.false_alarms], int), minlength=int(np.ceil(res.hours)))
    lines = [
        f"{res.hours:g} simulated hours ({c['frames']:,} frames) in {res.wall_s:,.0f} s wall = "
        f"{res.hours * 3600 / res.wall_s:.0f}x real time (one thread; simulator, encoder and checks included).",
        "",
        "| check | result |",
        "|---|---|",
        f"| RSS (VmRSS) after the first {CHUNK_S:g} s, after {first[0]:.2g} h, at the end | {rss[0][1]:.1f}, "
        f"{first[1]:.1f}, {last[1]:.1f} MiB: **{last[1] - first[1]:+.1f} MiB** after {first[0]:.2g} h |",
        f"| RSS curve, every {res.sample_h:g} simulated h (MiB) | {curve} |",
        f"| injected faults confirmed with the right class within {DETECT_WITHIN_S:g} s | "
        f"**{res.correct} / {len(res.faults)}**" + (f" (not: {'; '.join(missed)})" if missed else "")
        + (f"; delay median {np.median(delays):.2f} s, max {max(delays):.2f} s" if delays else "") + " |",
        f"| false alarms (confirmed faults where none was injected) | {len(res.false_alarms)} "
        f"({per_hour:.2f}/h; first half {halves[0]}, second half {halves[1]}"
        + (f"; per simulated hour {hourly.min()}-{hourly.max()}" if res.hours >= 2 else "") + ")"
        + (f"; most: {fa}" if fa else "") + (" ..." if len(kinds) > 8 else "") + " |",
        f"| sensor frames accepted / fed | {c['sensor_frames']:,} / {c['frames'] - resets:,} |",
        f"| CRC, DLC, range, counter errors, duplicates, timestamps backwards | {c['crc_errors']}, "
        f"{c['dlc_errors']}, {c.get('range_errors', 0)}, {c['counter_errors']}, {c['duplicates']}, "
        f"{c['timestamps_backwards']} |",
        f"| MonitorStatus frames; FramesReceived steps wrong | {res.status_frames:,}; {res.status_bad} |",
        f"| FramesReceived (16 bits) rollovers seen; frames / 2^16 | {res.frames_rollovers}; "
        f"{c['frames'] / (1 << FRAMES_BITS):.1f} |",
        f"| E2E counters (4 bits) rolled over per message | ~{c['sensor_frames'] // 3 // 16:,} times, no error |",
        f"| hops, windows classified, resets, timeouts | {c['hops']:,}, {c['windows_classified']:,}, "
        f"{c['resets']}, {c['timeouts']} |",
        f"| lists that grow by design | the simulator's lever profile {res.lever_points:,} breakpoints "
        f"(~{res.lever_points * 64 / 2**20:.1f} MiB), the monitor's detection record {res.detections:,} entries |",
        f"| last frame time | {res.final_time:.6f} (start {START:.0f} + {res.final_time - START:,.2f} s) |",
    ]
    return "\n".join(lines)


def passed(res: SoakResult) -> bool:
    c = res.counters
    bad = sum(c.get(k, 0) for k in ("crc_errors", "dlc_errors", "range_errors", "counter_errors", "duplicates",
                                     "timestamps_backwards", "bad_timestamps"))
    return res.correct == len(res.faults) and res.status_bad == 0 and bad == 0
