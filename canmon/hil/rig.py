"""The rig: emulator, monitor and harness as three processes on one loopback bus, for one scenario.

For one scenario (:func:`canmon.hil.scenario.load_hil_scenario`) :func:`run_scenario`

1. starts the bus server (:class:`canmon.hil.processes.RemoteServer`) and connects the harness's own
   client, on which an :class:`canmon.hil.observer.Observer` listens;
2. starts ``canmon monitor --no-table`` and waits until its live loop runs;
3. starts ``canmon emulate`` with the scenario's flight and manoeuvre (no scheduled faults);
4. sends a ``FaultInject`` frame for every ``[[faults]]`` table at its time, as a rig's fault-insertion
   unit would, and optionally extra frames of an unknown id (``load_fps``) to load the bus;
5. waits for the flight to end and the monitor to have drained the bus, stops everything;
6. replays the monitor's log (:func:`replay_check`), checks the ``SensorHealth`` frames it heard
   against the ``[[expect]]`` tables (:func:`canmon.hil.evaluation.evaluate`) and counts the frames
   sent and received, into a :class:`canmon.hil.result.ScenarioResult`.

Times in results are seconds of flight: sample k of the emulator is at k * 10 ms. The onset of an
injected fault is where the emulator put it (it obeys commands at its 0.1 s block boundaries and
says so on stderr); a detection delay is the frame time of the first ``SensorHealth`` frame that
shows the expected class minus that onset.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from canmon.bus.codec import HEALTH_MESSAGE, Codec
from canmon.channels import DT
from canmon.errors import CanmonError
from canmon.hil.evaluation import HealthSample, evaluate
from canmon.hil.observer import Observer
from canmon.hil.processes import Child, HilError, RemoteServer, close_bus, open_remote_bus
from canmon.hil.provenance import code_fingerprint
from canmon.hil.result import ScenarioResult
from canmon.hil.scenario import HilScenario, Injection

__all__ = ["LOAD_ID", "SEND_LEAD_S", "replay_check", "run_scenario"]

SEND_LEAD_S = 0.08  # a FaultInject is sent this long before the block boundary where it should act
LOAD_ID = 0x7F0  # the id of the harness's load frames: not in the DBC, the monitor counts them as unknown
_INJECT_LINE = re.compile(r"t=(?P<t>[\d.]+)s inject (?P<cls>\w+) on (?P<ch>\w+) at (?P<at>[\d.]+)s")
_SENT_LINE = re.compile(r"sent (?P<n>\d+) frames")


def _parse_onsets(emulator_stderr: str, injections: Sequence[Injection]) -> list[float | None]:
    """Onset of each injection, from the emulator's 'inject ... at X s' lines, in the order sent."""
    lines = [m.groupdict() for m in _INJECT_LINE.finditer(emulator_stderr)]
    onsets: list[float | None] = []
    for inj in injections:
        j = next((k for k, g in enumerate(lines) if g["ch"] == inj.channel and g["cls"] == inj.fault.name), None)
        onsets.append(None if j is None else float(lines.pop(j)["at"]))
    return onsets


def _load_sender(bus: can.BusABC, obs: Observer, fps: float, stop: threading.Event, sent: list[int]) -> None:
    """Frames of LOAD_ID at ``fps``, paced drift-free, stamped with the latest sensor frame's time."""
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        due = t0 + k / fps
        wait = due - time.monotonic()
        if wait > 0 and stop.wait(wait):
            break
        ts = obs.latest_ts or 0.0
        bus.send(can.Message(timestamp=ts, arbitration_id=LOAD_ID, is_extended_id=False,
                             data=(k & 0xFFFFFFFF).to_bytes(4, "little") + b"LOAD"))
        sent[0] += 1
        k += 1


def run_scenario(scenario: HilScenario, workdir: Path, *, python: str = sys.executable,
                 monitor_args: Sequence[str] = (), load_fps: float | None = None,
                 ready_timeout_s: float = 90.0, on_event: Callable[[str], None] | None = None) -> ScenarioResult:
    """Run one scenario in real time with three processes on a fresh bus server; never raises for a
    rig failure (it is the result's ``error``), only for KeyboardInterrupt."""
    say = on_event or (lambda s: None)
    workdir.mkdir(parents=True, exist_ok=True)
    result = ScenarioResult(scenario.name, scenario.source, passed=False, duration_s=scenario.duration_s,
                            no_other_flags=scenario.no_other_flags, workdir=str(workdir))
    fps = scenario.load_fps if load_fps is None else load_fps
    result.code_sha256 = code_fingerprint()
    codec = Codec()
    obs = Observer(codec)
    t_wall0 = time.monotonic()
    emu_file = workdir / "emulator.toml"
    emu_file.write_text(scenario.emulator_toml())
    sent_at: list[tuple[float | None, float]] = []  # per injection: (flight time when sent, wall)
    load_sent = [0]
    monitor = emulator = None
    try:
        with contextlib.ExitStack() as stack:
            server = stack.enter_context(RemoteServer(workdir, python=python))
            if server.child is not None and server.child.pid is not None:
                result.pids["server"] = server.child.pid
            say(f"{scenario.name}: bus server on {server.url}")
            bus = open_remote_bus(server.url)
            stack.callback(close_bus, bus)
            notifier = can.Notifier(bus, [obs], timeout=0.1)
            stack.callback(notifier.stop)
            bus_args = ["-i", "remote", "-c", server.url, "--bus-kwargs", "preserve_timestamps=True"]
            monitor = Child("monitor", [python, "-m", "canmon", "monitor", *bus_args, "--no-table",
                                        "--log", str(workdir / "monitor.log"),
                                        "--report", str(workdir / "monitor.json"),
                                        "--duration", f"{scenario.duration_s + ready_timeout_s + 60:g}",
                                        *monitor_args], workdir)
            stack.enter_context(monitor)
            result.pids["monitor"] = monitor.pid or 0
            # its first state line (no 't=' before its first frame): the live loop runs
            monitor.wait_for_output(r"^(t=\S+ )?PLA=", ready_timeout_s)
            emulator = Child("emulator", [python, "-m", "canmon", "emulate", *bus_args, "--scenario", str(emu_file),
                                          "--log", str(workdir / "emulator.log")], workdir)
            stack.enter_context(emulator)
            result.pids["emulator"] = emulator.pid or 0
            deadline = time.monotonic() + ready_timeout_s
            while obs.flight_time() is None:
                if not emulator.alive():
                    raise HilError(f"emulator exited with status {emulator.returncode} before sending: "
                                   f"{emulator.tail()}")
                if time.monotonic() > deadline:
                    raise HilError(f"no sensor frame within {ready_timeout_s:g} s of starting the emulator")
                time.sleep(0.01)
            say(f"{scenario.name}: flying {scenario.duration_s:g} s")
            stop_load = threading.Event()
            if fps > 0:
                loader = threading.Thread(target=_load_sender, args=(bus, obs, fps, stop_load, load_sent), daemon=True)
                loader.start()
                stack.callback(loader.join, 2.0)
                stack.callback(stop_load.set)
            pending = sorted(range(len(scenario.injections)), key=lambda i: scenario.injections[i].acts_at_s)
            sent_at = [(None, math.nan)] * len(scenario.injections)
            end = time.monotonic() + scenario.duration_s + ready_timeout_s
            while emulator.alive():
                now = obs.flight_time() or 0.0
                while pending and now >= scenario.injections[pending[0]].acts_at_s - SEND_LEAD_S:
                    i = pending.pop(0)
                    inj = scenario.injections[i]
                    bus.send(codec.encode_fault_inject(inj.command(), timestamp=obs.latest_ts or 0.0))
                    sent_at[i] = (now, time.time())
                    say(f"{scenario.name}: t={now:.2f} s FaultInject {inj.describe()}")
                if obs.error is not None:
                    raise HilError(f"the harness's bus failed: {type(obs.error).__name__}: {obs.error}")
                if time.monotonic() > end:
                    raise HilError(f"emulator still running {ready_timeout_s:g} s after the flight should have ended")
                time.sleep(0.005)
            stop_load.set()
            if emulator.returncode != 0:
                raise HilError(f"emulator exited with status {emulator.returncode}: {emulator.tail()}")
            # The flight is over. The monitor lets time run on by the wall clock after 0.2 s of silence;
            # a SensorHealth frame beyond the last sample shows it has drained and fed every frame.
            last_ts = obs.latest_ts or 0.0
            drain_deadline = time.monotonic() + 10.0
            while time.monotonic() < drain_deadline and monitor.alive():
                with obs.lock:
                    if obs.health and obs.health[-1][0] > last_ts + 0.1:
                        break
                time.sleep(0.02)
            monitor.stop(30.0)
            if monitor.returncode != 0:
                raise HilError(f"monitor exited with status {monitor.returncode}: {monitor.tail()}")
    except HilError as e:
        result.error = str(e)
    result.wall_s = time.monotonic() - t_wall0
    if result.error is None:
        result.replay = replay_check(workdir / "monitor.log", monitor_args,
                                     until=obs.latest_ts if obs.latest_ts is not None else math.inf, python=python)
    _collect(result, scenario, obs, emulator, monitor, workdir, sent_at, load_sent[0], fps)
    return result


def replay_check(log: Path, monitor_args: Sequence[str], until: float, *,
                 python: str = sys.executable) -> dict[str, Any]:
    """Replay the live monitor's --log with ``canmon replay`` and the same monitor arguments, and compare
    the SensorHealth frames up to frame time ``until`` (the last sensor frame): the core is a pure
    function of its frames, so any difference means the live run was disturbed (or the code changed)."""
    from canmon.bus.logs import read_log

    health_id = Codec().frame_ids[HEALTH_MESSAGE]
    flags = log.with_name(log.stem + ".replayed.log")
    proc = subprocess.run([python, "-m", "canmon", "replay", str(log), *monitor_args, "--output", str(flags)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {"identical": False, "detail": f"replay failed (status {proc.returncode}): "
                                              f"{proc.stderr.strip()[-400:]}"}
    try:
        frames = read_log(log).frames
        out = read_log(flags).frames
    except (CanmonError, OSError) as e:
        return {"identical": False, "detail": f"replay failed: {e}"}
    live = [(round(float(t), 6), bytes(d[:8])) for t, i, d in zip(frames.timestamp, frames.arbitration_id, frames.data)
            if int(i) == health_id and t <= until + 1e-9]
    rep = [(round(float(t), 6), bytes(d[:8])) for t, i, d in zip(out.timestamp, out.arbitration_id, out.data)
           if int(i) == health_id and t <= until + 1e-9]
    if live == rep:
        return {"identical": True, "frames": len(live), "detail": f"{len(live)} SensorHealth frames identical"}
    i = next((k for k, (a, b) in enumerate(zip(live, rep)) if a != b), min(len(live), len(rep)))
    return {"identical": False, "frames": len(live), "first_difference": i,
            "detail": f"SensorHealth #{i} differs (live {len(live)}, replay {len(rep)} frames)"}


def _collect(result: ScenarioResult, scenario: HilScenario, obs: Observer, emulator: Child | None,
             monitor: Child | None, workdir: Path, sent_at: Sequence[tuple[float | None, float]], load_sent: int,
             fps: float) -> None:
    emu_err = emulator.stderr() if emulator else ""
    m = _SENT_LINE.search(emu_err)
    emu_sent = int(m.group("n")) if m else None
    result.emulator = {"frames_sent": emu_sent, "stderr_tail": emu_err.strip().splitlines()[-3:]}
    report: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError):
        report = json.loads((workdir / "monitor.json").read_text())
    counters = report.get("counters", {})
    live = report.get("live", {})
    result.monitor = {"counters": counters, "live": {k: live.get(k) for k in ("frames_in", "frames_out", "send_errors",
                                                                             "bus_failures", "cpu_s", "wall_s")},
                      "cpu_percent": 100 * live["cpu_s"] / live["wall_s"] if live.get("wall_s") else None,
                      "detections": report.get("detections", [])}
    start = obs.start_ts
    onsets = _parse_onsets(emu_err, scenario.injections)
    result.injections = [{"start_s": inj.start_s, "acts_at_s": round(inj.acts_at_s, 6), "sent_at_s": s[0],
                          "onset_s": o, "what": inj.describe()}
                         for inj, s, o in zip(scenario.injections, sent_at, onsets)]
    end_s = (obs.latest_ts - start) if start is not None and obs.latest_ts is not None else 0.0
    status = [s for s in obs.status if start is not None and s[0] - start <= end_s + 1e-9]
    accepted = counters.get("sensor_frames")
    lost = None if emu_sent is None or accepted is None else emu_sent - int(accepted)
    seq = int(counters.get("counter_errors", 0)) + int(counters.get("duplicates", 0)) if counters else None
    load_recv = counters.get("unknown_ids")
    flight = max(end_s + DT, 1e-9)
    f: dict[str, Any] = {
        "emulator_sent": emu_sent, "harness_received": obs.sensor_frames, "harness_counter_gaps": obs.counter_gaps,
        "first_counter": obs.first_counter, "monitor_accepted": accepted, "monitor_sequence_errors": seq,
        "monitor_crc_errors": counters.get("crc_errors"), "monitor_frames_in": live.get("frames_in"),
        "monitor_status_frames_received": status[-1][1] if status else None,
        "load_fps": fps, "load_sent": load_sent, "load_received": load_recv if fps > 0 else None,
        "lost": lost, "flight_s": round(flight, 3),
        "emulator_fps": None if emu_sent is None else emu_sent / flight,
        "monitor_input_fps": None if accepted is None else (int(accepted) + (int(load_recv or 0) if fps > 0 else 0))
        / flight,
    }
    ok = (emu_sent is not None and lost == 0 and seq == 0 and obs.sensor_frames == emu_sent
          and obs.counter_gaps == 0 and obs.first_counter == 0 and (fps <= 0 or load_recv == load_sent))
    detail = (f"{emu_sent} sent, {accepted} accepted by the monitor, {obs.sensor_frames} heard by the harness"
              + (f", {seq} sequence errors" if seq else "")
              + (f"; load {load_recv}/{load_sent}" if fps > 0 else "")
              + (f"; {f['monitor_input_fps']:.0f} frames/s into the monitor" if f["monitor_input_fps"] else ""))
    f["ok"], f["detail"] = ok, detail
    result.frames = f
    if result.error is None:
        # the emulator stamps sample k with its wall clock at start + k * 10 ms: arrival - start is
        # how long after the onset sample was due the harness heard the flag
        samples = [HealthSample(ts - start, wall - start, states) for ts, wall, states in obs.health] \
            if start is not None else []
        exp, flags, never = evaluate(scenario, onsets, samples, end_s)
        result.expectations, result.unexpected_flags, result.never_normal = exp, flags, never
    result.passed = (result.error is None and all(r.passed for r in result.expectations)
                     and (not scenario.no_other_flags or not result.unexpected_flags)
                     and not result.never_normal and bool(result.frames.get("ok"))
                     and bool(result.replay.get("identical")))
