"""The demo flight: emulator and monitor in one process on a virtual bus, six faults, a report.

A 60 s flight at 3 km / Mach 0.3 with lever steps and ramps; each of the six faults is injected on
a different channel at its own time (as a rig would, with ``FaultInject`` frames on the bus). The
report gives, per injected fault, the detection time, latency and class found, and every false
alarm (a confirmed flag on a channel without a fault, or before its onset).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from canmon.bus.codec import Codec, FaultCommand
from canmon.channels import INDEX, NAMES
from canmon.health import FaultClass
from canmon.monitor import Monitor
from canmon.monitor.status import Detection
from canmon.sim.emulator import Emulator
from canmon.sim.emulator import run as run_emulator
from canmon.sim.scenario import parse_scenario


@dataclass(frozen=True)
class Injection:
    time_s: float
    command: FaultCommand

    @property
    def channel(self) -> str:
        return NAMES[self.command.channel]


DURATION_S = 60.0
SCENARIO = {
    "name": "demo flight", "duration_s": DURATION_S, "seed": 2026,
    "flight": {"altitude_m": 3000.0, "mach": 0.3},
    "manoeuvre": {"kind": "random", "start": "cruise", "hold_s": [3.0, 6.0], "ramp_s": [2.0, 4.0]},
}
INJECTIONS = (
    Injection(6.0, FaultCommand(INDEX["T45"], FaultClass.bias, magnitude=0.08)),
    Injection(14.0, FaultCommand(INDEX["P3"], FaultClass.spike, magnitude=0.2, frequency=4)),
    Injection(22.0, FaultCommand(INDEX["NL"], FaultClass.drift, rate=-0.04)),
    Injection(30.0, FaultCommand(INDEX["T5"], FaultClass.periodic_disturbance, magnitude=0.06, frequency=12.0)),
    Injection(38.0, FaultCommand(INDEX["NH"], FaultClass.short_circuit, magnitude=0.02)),
    Injection(46.0, FaultCommand(INDEX["P5"], FaultClass.open_circuit, magnitude=0.01)),
)


class _Rig(can.Listener):
    """Sends each injection when the emulator's frame time reaches it (a fault-insertion unit).

    It hears each frame the emulator sends as the emulator sends it (the emulator's ``log``), so its
    ``FaultInject`` goes on the bus right after the frame whose time it carries: a rig listening on a
    bus of its own, in a thread of its own, sent it up to a batch of frames later, and demo.log held
    frames with times before the ones already heard."""

    def __init__(self, bus: can.BusABC, codec: Codec, start: float) -> None:
        self.bus, self.codec, self.start = bus, codec, start
        self.pending = sorted(INJECTIONS, key=lambda i: i.time_s)
        self.sent: list[tuple[float, Injection]] = []

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != 0x100 or not self.pending:
            return
        t = msg.timestamp - self.start
        while self.pending and t >= self.pending[0].time_s:
            inj = self.pending.pop(0)
            self.bus.send(self.codec.encode_fault_inject(inj.command, timestamp=msg.timestamp))
            self.sent.append((t, inj))


def evaluate(monitor: Monitor, start: float, injected: list[tuple[float, Injection]]) -> dict[str, Any]:
    """Per injected fault: detection, latency, class; plus false alarms."""
    faults = []
    onset = {inj.channel: t for t, inj in injected}
    for t, inj in injected:
        det = next((d for d in monitor.detections if d.channel == inj.channel and d.time - start >= t), None)
        faults.append({
            "channel": inj.channel, "injected": inj.command.fault.name, "onset_s": round(t, 3),
            "detected": det is not None,
            "detection_s": None if det is None else round(det.time - start, 3),
            "latency_s": None if det is None else round(det.time - start - t, 3),
            "class_found": None if det is None else det.health.name,
            "correct": det is not None and det.health.name == inj.command.fault.name,
        })
    false_alarms = [
        {"channel": d.channel, "class": d.health.name, "time_s": round(d.time - start, 3)}
        for d in monitor.detections
        if d.channel not in onset or d.time - start < onset[d.channel]
    ]
    return {"faults": faults, "false_alarms": false_alarms,
            "all_detected_correctly": all(f["correct"] for f in faults) and not false_alarms}


def run_demo(monitor: Monitor, out_dir: Path, *, speed: float = 20.0, realtime: bool = False,
             on_update: Any = None, channel: str = "canmon-demo") -> dict[str, Any]:
    from canmon.bus.live import MAX_LAG_S, run_live
    from canmon.bus.logs import open_writer

    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "demo.log"
    scenario = parse_scenario(SCENARIO)
    start = 1_800_000_000.0  # frame time of sample 0 (simulated time, epoch-like)
    emulator = Emulator(scenario, start_time=start)
    stop = threading.Event()
    codec = Codec()
    kwargs: dict[str, Any] = {"interface": "virtual", "channel": channel, "preserve_timestamps": True}
    with can.Bus(**kwargs) as ecu_bus, can.Bus(**kwargs) as rig_bus, open_writer(log_path) as writer:
        rig = _Rig(rig_bus, codec, start)
        ecu = threading.Thread(target=run_emulator, args=(emulator, ecu_bus), daemon=True,
                               kwargs={"duration_s": DURATION_S, "realtime": True,
                                       "speed": 1.0 if realtime else speed, "log": rig.on_message_received})
        # the emulator stamps frames with simulated time; at speed 1 it uses the wall clock
        if realtime:
            emulator.start_time = start
        monitor_bus = can.Bus(**kwargs)  # listening before the ECU sends its first frame
        ecu.start()

        def watch() -> None:
            # the flight's end is the end of the run: stopped at once, the runner still takes every
            # frame sent (the virtual bus queues them before send returns), and lets no silence pass
            # after the last one, which would turn every channel signal_lost (in the report, and in
            # the replay of demo.log, whose last monitor frames it would carry past the flight's end)
            ecu.join()
            stop.set()

        threading.Thread(target=watch, daemon=True).start()
        # faster than real time the flight is shown in seconds, and no monitor keeps up with it: it never
        # skips hops then (its flags are its replay's); in real time it sheds load as canmon monitor does
        live = run_live(monitor, lambda: monitor_bus if not monitor_bus._is_shutdown else can.Bus(**kwargs),
                        stop=stop, log=writer.write, on_update=on_update, max_lag_s=MAX_LAG_S if realtime else None)
    report = {"scenario": SCENARIO, "speed": "realtime" if realtime else f"{speed:g}x",
              **evaluate(monitor, start, rig.sent),
              "monitor": monitor.summary(),
              "live": {"frames_in": live.frames_in, "frames_out": live.frames_out, "wall_s": live.wall_s,
                       "cpu_s": live.cpu_s}}
    (out_dir / "demo-report.json").write_text(json.dumps(report, indent=2, default=str))
    try:
        timeline(log_path, out_dir / "demo-timeline.png", start, rig.sent, codec, monitor.detections)
        report["timeline"] = str(out_dir / "demo-timeline.png")
    except ImportError:
        report["timeline"] = None  # matplotlib not installed: pip install 'canmon[plot]'
    return report


def timeline(log_path: Path, png: Path, start: float, injected: list[tuple[float, Injection]], codec: Codec,
             detections: list[Detection] | None = None) -> None:
    """The flight's readings, its injected faults, the monitor's flags and confirmed faults, one row per
    channel (`canmon.timeline`), from demo.log (which holds the monitor's SensorHealth frames too)."""
    from canmon.bus.logs import open_log
    from canmon.timeline import Timeline

    picture = Timeline(codec)
    with open_log(log_path) as log:
        for batch in log:
            picture.add_input(batch)
            picture.add_output(batch)
    picture.draw(png, start, detections=detections or [],
                 injected=[(t, inj.channel, inj.command.fault.name) for t, inj in injected],
                 title="canmon demo: readings, injected faults, flags and confirmed faults")
