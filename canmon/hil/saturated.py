"""Saturated bus: the emulator's frames plus cangen-style random traffic at the 1 Mbit/s frame rate.

``run(seconds)`` runs it and returns a :class:`Result`; ``report(res)`` is its markdown.
``tools/bench/saturated_bus.py`` is the command (``make bench`` runs it for 30 s).

Three nodes on one python-can ``virtual`` bus, in one process: the ECU emulator (real time, a fault
scenario), a random-traffic generator (like can-utils ``cangen``: random standard IDs outside the
DBC, a share of extended IDs, random DLC and data) topping the bus up to ``fps`` frames/s in
total, and the live monitor (``canmon.bus.live.run_live``, the production runner: Notifier, 50 ms
batches, flags back on the bus) recording everything it hears and sends. Every sending node stamps
its frames on send (the virtual bus's ``time.time()``), as a receiving controller would.

Reported: frames sent per source, frames the monitor received, sensor frames accepted vs sent
(must be equal: nothing the monitor is meant to read was lost), unknown-ID and extended frames
counted, the monitor's CPU share of one core (its own thread plus its Notifier thread, from
/proc/self/task), how far behind the bus it ran, whether the confirmed faults are exactly the
injected ones with no other flag, and whether a replay of the recording gives the same
SensorHealth and MonitorStatus frames bit for bit.

python-can's virtual bus queues every frame for every other node without limit: a frame can only
be lost inside the monitor (its Notifier, its batching, its drain at stop), which is what the counts
check; whether it keeps up shows in its lag behind the bus and its CPU share.
"""

from __future__ import annotations

import bisect
import itertools
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from canmon.bus.codec import HEALTH_MESSAGE, SENSOR_MESSAGES, STATUS_MESSAGE, Codec
from canmon.bus.live import run_live
from canmon.bus.logs import open_writer
from canmon.bus.replay import replay
from canmon.channels import BY_NAME, DT, INDEX, NAMES
from canmon.classifier import Classifier
from canmon.health import Health
from canmon.monitor import Monitor
from canmon.sim.emulator import Emulator
from canmon.sim.emulator import run as run_emulator
from canmon.sim.scenario import parse_scenario

__all__ = ["RandomTraffic", "Result", "TrafficStats", "faults_for", "report", "run"]

EMULATOR_FPS = 300  # three sensor frames every 10 ms
MONITOR_INFO = "saturated-bus monitor"  # the monitor bus's channel_info: names its Notifier thread
REJECTIONS = ("crc_errors", "dlc_errors", "range_errors", "counter_errors", "duplicates")
BURST_S = 0.002  # the generator sends what is due every 2 ms
_channels = itertools.count()


def frame_bits(dlc: np.ndarray, extended: np.ndarray) -> np.ndarray:
    """Bits on the wire per classic frame without stuffing, 3-bit interframe space included."""
    return np.where(extended, 67, 47) + 8 * dlc


DRAIN_S = 30.0  # at most this long for the monitor to take the last frames off the bus after the run

def faults_for(seconds: float) -> list[dict[str, Any]]:
    """The injected faults: an open circuit at 40 % of the run, a short circuit at 70 % when there is time."""
    faults: list[dict[str, Any]] = [{"channel": "T5", "class": "open_circuit", "start_s": round(0.4 * seconds, 2)}]
    if seconds >= 20:
        faults.append({"channel": "P3", "class": "short_circuit", "start_s": round(0.7 * seconds, 2)})
    return faults


@dataclass
class TrafficStats:
    standard: int = 0
    extended: int = 0
    bits: int = 0
    cpu_s: float = 0.0


class RandomTraffic:
    """cangen-style frames: IDs outside ``exclude`` (standard) or any 29-bit ID, DLC random or fixed."""

    def __init__(self, exclude: set[int], *, seed: int = 0, extended_share: float = 0.1,
                 dlc: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.allowed = np.array(sorted(set(range(0x800)) - exclude))
        self.extended_share = extended_share
        self.dlc = dlc

    def frames(self, n: int, stats: TrafficStats) -> list[can.Message]:
        rng = self.rng
        ext = rng.random(n) < self.extended_share
        ids = np.where(ext, rng.integers(0x800, 1 << 29, n), self.allowed[rng.integers(0, len(self.allowed), n)])
        dlc = np.full(n, self.dlc) if self.dlc is not None else rng.integers(0, 9, n)
        data = rng.integers(0, 256, (n, 8), dtype=np.uint8)
        stats.extended += int(ext.sum())
        stats.standard += int(n - ext.sum())
        stats.bits += int(frame_bits(dlc, ext).sum())
        return [can.Message(arbitration_id=int(i), is_extended_id=bool(e), data=bytes(d[:k]))
                for i, e, k, d in zip(ids, ext, dlc, data)]


def send_traffic(bus: can.BusABC, gen: RandomTraffic, fps: float, stop: threading.Event, stats: TrafficStats) -> None:
    """Send ``fps`` frames/s, drift-free in 2 ms bursts, until ``stop``; drain (and drop) what the bus brings."""
    c0 = time.thread_time()
    t0 = time.monotonic()
    sent = 0
    while not stop.is_set():
        due = int((time.monotonic() - t0) * fps) - sent
        for msg in gen.frames(due, stats) if due > 0 else []:
            bus.send(msg)
        sent += max(due, 0)
        while bus.recv(0.0) is not None:
            pass
        stop.wait(BURST_S)
    stats.cpu_s = time.thread_time() - c0


def thread_cpu_s(native_id: int) -> float | None:
    """utime + stime of one thread of this process (Linux /proc), None if it is gone or unknown."""
    try:
        text = Path(f"/proc/self/task/{native_id}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Result:
    seconds: float
    fps_target: float
    faults: list[dict[str, Any]]
    emulator_sent: int = 0
    emulator_late_s: float = 0.0
    traffic: TrafficStats = field(default_factory=TrafficStats)
    frames_in: int = 0
    frames_out: int = 0
    counters: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    monitor_cpu_s: float = 0.0
    notifier_cpu_s: float | None = None  # the monitor's Notifier thread, when it was found
    process_cpu_s: float = 0.0
    lag_s: list[float] = field(default_factory=list)
    detections: list[tuple[str, str, float]] = field(default_factory=list)  # channel, class, delay after onset
    unexplained_flags: list[str] = field(default_factory=list)
    replay_identical: bool = False
    replay_detail: str = ""
    live_flag_frames: int = 0

    @property
    def sent_total(self) -> int:
        return self.emulator_sent + self.traffic.standard + self.traffic.extended

    @property
    def monitor_cpu_share(self) -> float:
        return self.monitor_cpu_s / self.wall_s if self.wall_s else float("nan")

    @property
    def expected(self) -> list[tuple[str, str]]:
        return [(f["channel"], f["class"]) for f in self.faults]

    @property
    def flags_correct(self) -> bool:
        return [(c, k) for c, k, _ in self.detections] == self.expected and not self.unexplained_flags \
            and all(0 < d <= 2.0 for _, _, d in self.detections)

    @property
    def no_sensor_frame_lost(self) -> bool:
        c = self.counters
        rejected = sum(c.get(k, 0) for k in REJECTIONS)
        return c.get("sensor_frames") == self.emulator_sent and self.frames_in == self.sent_total and rejected == 0


def _outputs(frames: list[can.Message], ids: tuple[int, int]) -> list[tuple[float, int, bytes]]:
    return [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in frames if m.arbitration_id in ids]


def run(seconds: float = 30.0, *, fps: float = 8000.0, dlc: int | None = None, extended_share: float = 0.1,
        seed: int = 8, log_path: Path | None = None, classifier: Classifier | None = None) -> Result:
    """One saturated-bus run (see the module docstring); the log goes to ``log_path`` or a temporary file."""
    codec = Codec()
    faults = faults_for(seconds)
    res = Result(seconds, fps, faults)
    out_ids = (codec.frame_ids[HEALTH_MESSAGE], codec.frame_ids[STATUS_MESSAGE])
    kw: dict[str, Any] = {"interface": "virtual", "channel": f"saturated-{os.getpid()}-{next(_channels)}"}
    clf = classifier or Classifier.load()
    tmp = tempfile.TemporaryDirectory() if log_path is None else None
    path = Path(tmp.name) / "saturated.log" if tmp is not None else Path(log_path)  # type: ignore[arg-type]
    try:
        monitor = Monitor(clf)
        emulator = Emulator(parse_scenario({"seed": seed, "manoeuvre": {"kind": "steps"}, "faults": faults}))
        live_out: list[can.Message] = []
        # when each sample of each sensor message went out: a fault's onset is the sending of its first
        # faulty sample, later than its place on the emulator's schedule when the emulator runs behind
        # (a loaded machine), and a silence of the emulator longer than the timeout is a lost signal
        watched: dict[int, list[float]] = {codec.frame_ids[m]: [] for m in SENSOR_MESSAGES}
        stop, stop_load = threading.Event(), threading.Event()
        emu_stats: list[Any] = []
        mon_threads: dict[str, float] = {}
        with can.Bus(**kw) as ecu, can.Bus(**kw) as load, open_writer(path) as writer:
            gen = RandomTraffic(set(codec.frame_ids.values()), seed=seed, extended_share=extended_share, dlc=dlc)

            heard = [0]  # frames the monitor has taken off the bus (its own output not counted)

            def ecu_thread() -> None:
                emu_stats.append(run_emulator(emulator, ecu, duration_s=seconds, realtime=True))
                stop_load.set()
                threads[1].join()  # the generator has sent its last frame
                total = emu_stats[0].frames_sent + res.traffic.standard + res.traffic.extended
                deadline = time.monotonic() + DRAIN_S
                while heard[0] < total and time.monotonic() < deadline:  # the monitor drains the bus
                    time.sleep(0.02)
                stop.wait(0.3)  # its last hops and flags, then it stops
                stop.set()

            def log(m: can.Message) -> None:
                writer.write(m)
                if m.arbitration_id not in out_ids or m.is_extended_id:
                    heard[0] += 1
                if m.arbitration_id in watched and not m.is_extended_id:
                    watched[m.arbitration_id].append(m.timestamp)
                if m.arbitration_id in out_ids and not m.is_extended_id:
                    live_out.append(m)

            def on_update() -> None:
                if monitor.clock > 0 and not stop_load.is_set():  # while traffic flows
                    res.lag_s.append(time.time() - monitor.clock)
                if "tid" not in mon_threads:
                    for th in threading.enumerate():
                        if th.name == f'Notifier for bus "{MONITOR_INFO}"' and th.native_id is not None:
                            mon_threads["tid"] = th.native_id
                elif (cpu := thread_cpu_s(int(mon_threads["tid"]))) is not None:
                    mon_threads["notifier_cpu"] = cpu - mon_threads.setdefault("notifier_cpu0", cpu)

            mon_bus = can.Bus(**kw)
            mon_bus.channel_info = MONITOR_INFO
            threads = [threading.Thread(target=ecu_thread, name="ecu"),
                       threading.Thread(target=send_traffic, name="cangen",
                                        args=(load, gen, max(fps - EMULATOR_FPS, 0.0), stop_load, res.traffic))]
            wall0, cpu0, main0 = time.monotonic(), time.process_time(), time.thread_time()
            for th in threads:
                th.start()
            stats = run_live(monitor, lambda: mon_bus, stop=stop, log=log, on_update=on_update)
            main_cpu = time.thread_time() - main0
            for th in threads:
                th.join()
            res.wall_s = time.monotonic() - wall0
            res.process_cpu_s = time.process_time() - cpu0
        res.emulator_sent, res.emulator_late_s = emu_stats[0].frames_sent, emu_stats[0].late_s
        res.frames_in, res.frames_out = stats.frames_in, stats.frames_out
        res.notifier_cpu_s = mon_threads.get("notifier_cpu")
        res.monitor_cpu_s = main_cpu + (res.notifier_cpu_s or 0.0)
        res.counters = dict(vars(monitor.counters))
        _check_flags(res, monitor, emulator, live_out, codec, watched)
        rep_out: list[can.Message] = []
        replay(Monitor(clf), path, on_output=rep_out.extend)
        live, rep = _outputs(live_out, out_ids), _outputs(rep_out, out_ids)
        res.replay_identical = live == rep and len(live) > 0
        res.live_flag_frames = len(live)
        if res.replay_identical:
            res.replay_detail = f"{len(live)} SensorHealth + MonitorStatus frames identical"
        else:
            i = next((k for k, (x, y) in enumerate(zip(live, rep)) if x != y), min(len(live), len(rep)))
            res.replay_detail = f"frame #{i} differs (live {len(live)}, replay {len(rep)} frames)"
    finally:
        if classifier is None:
            clf.close()
        if tmp is not None:
            tmp.cleanup()
    return res


def _check_flags(res: Result, monitor: Monitor, emulator: Emulator, live_out: list[can.Message], codec: Codec,
                 sent: dict[int, list[float]]) -> None:
    """Detections against the injected faults, their delays from the sending of the first faulty sample
    (``sent``: per watched message id, when each of its samples went out); any other non-normal
    SensorHealth state up to the last sensor frame is unexplained, but ``signal_lost`` where the
    channel's message really went unsent for longer than the timeout. Sample 0 went out at
    ``emulator.start_time`` (the wall clock)."""
    start = emulator.start_time
    timeout = monitor.config.timeout_s

    def silent(ch: str, t: float) -> bool:
        times = sent[codec.frame_ids[BY_NAME[ch].message]]
        i = bisect.bisect_left(times, t)
        return i > 0 and t - times[i - 1] > timeout

    def onset_of(f: dict[str, Any]) -> float:
        times = sent[codec.frame_ids[BY_NAME[f["channel"]].message]]
        k = int(round(f["start_s"] / DT))
        return times[k] if k < len(times) else start + f["start_s"]

    onset = {f["channel"]: onset_of(f) for f in res.faults}
    kind = {f["channel"]: f["class"] for f in res.faults}
    res.detections = [(d.channel, d.health.name, d.time - onset.get(d.channel, np.inf)) for d in monitor.detections]
    last_sensor = start + emulator.sim.sample * DT
    hid = codec.frame_ids[HEALTH_MESSAGE]
    prev: list[Health | None] = [None] * len(NAMES)
    for m in live_out:
        if m.arbitration_id != hid or m.timestamp > last_sensor:
            continue
        sig = codec.decode(m)[1]
        for ch in NAMES:
            s = Health(int(sig[f"{ch}_Health"]))
            i = INDEX[ch]
            ok = s in (Health.normal, Health.not_available) or (
                ch in kind and s.name == kind[ch] and m.timestamp >= onset[ch]) or (
                s == Health.signal_lost and silent(ch, m.timestamp))
            if not ok and s != prev[i]:
                res.unexplained_flags.append(f"{ch} {s.name} at t={m.timestamp - start:.2f} s")
            prev[i] = s


def report(res: Result) -> str:
    t = res.traffic
    c = res.counters
    emu_bits = res.emulator_sent * 111
    load = (t.bits + emu_bits) / res.seconds / 1e6
    lag = np.array(res.lag_s) if res.lag_s else np.zeros(1)
    notifier = "not found" if res.notifier_cpu_s is None else f"{res.notifier_cpu_s / res.wall_s:.1%}"
    rows = [
        "| source / sink | frames | frames/s |",
        "|---|---:|---:|",
        f"| emulator (EngineSensors1..3) sent | {res.emulator_sent:,} | {res.emulator_sent / res.seconds:,.0f} |",
        f"| random traffic, standard IDs sent | {t.standard:,} | {t.standard / res.seconds:,.0f} |",
        f"| random traffic, extended IDs sent | {t.extended:,} | {t.extended / res.seconds:,.0f} |",
        f"| **total on the bus** | **{res.sent_total:,}** | **{res.sent_total / res.seconds:,.0f}** |",
        f"| monitor received | {res.frames_in:,} | |",
        f"| monitor: sensor frames accepted | {c['sensor_frames']:,} | |",
        f"| monitor: unknown IDs counted | {c['unknown_ids']:,} | |",
        f"| monitor: extended / other frames ignored | {c['ignored']:,} | |",
        f"| monitor: CRC, DLC, range, counter errors, duplicates | {c['crc_errors']}, {c['dlc_errors']}, "
        f"{c.get('range_errors', 0)}, {c['counter_errors']}, {c['duplicates']} | |",
        f"| monitor sent (SensorHealth, MonitorStatus) | {res.frames_out:,} | |",
    ]
    lines = [
        f"{res.seconds:g} s on a python-can virtual bus, target {res.fps_target:,.0f} frames/s; "
        f"bus load {load:.2f} Mbit/s by bits without stuffing ({load:.0%} of 1 Mbit/s; random DLC 0-8 unless --dlc).",
        "",
        *rows,
        "",
        f"- sensor frames accepted = sent: **{c['sensor_frames'] == res.emulator_sent}**; "
        f"received = sent by all sources: **{res.frames_in == res.sent_total}**; "
        f"unknown IDs = random standard frames: **{c['unknown_ids'] == t.standard}**",
        f"- monitor CPU: **{res.monitor_cpu_share:.1%} of one core** (its thread + its Notifier thread: "
        f"{notifier}); "
        f"whole process (emulator, generator, three Notifiers) {res.process_cpu_s / res.wall_s:.0%}; "
        f"generator thread {t.cpu_s / res.wall_s:.0%}",
        f"- monitor behind the bus (wall clock - latest frame time, after each batch): median "
        f"{np.median(lag) * 1e3:.0f} ms, p99 {np.percentile(lag, 99) * 1e3:.0f} ms, max {lag.max() * 1e3:.0f} ms; "
        f"emulator's worst send lateness {res.emulator_late_s * 1e3:.1f} ms; "
        f"frames out of time order at the monitor (two sender threads) {c['timestamps_backwards']:,}",
        "- injected: " + ", ".join(f"{f['channel']} {f['class']} at {f['start_s']:g} s" for f in res.faults)
        + "; confirmed: " + (", ".join(f"{ch} {k} after {d:.2f} s" for ch, k, d in res.detections) or "none")
        + f"; other flags: {', '.join(res.unexplained_flags) or 'none'}; **flags correct: {res.flags_correct}**",
        f"- replay of the recording: {res.replay_detail}: **{res.replay_identical}**",
    ]
    return "\n".join(lines)
