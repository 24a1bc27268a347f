"""Host side of the vcan VM rig: compare what the live monitor said on vcan0 with the replay of candump's log.

usage: python tools/vcan-vm/check.py OUTDIR [--vm-rc N] [--vm-wall S] [--timeout S] [--console LOG] [--host-replay]

OUTDIR holds what ``inside.sh`` wrote in the VM: candump.log (``candump -L vcan0``, everything on the
bus), monitor.log (the live monitor's --log: its input and its own output frames), replay.flags.log
(``canmon replay candump.log``, run in the VM), the reports and the emulator's stderr. Checks:

1. every SensorHealth frame the monitor logged went on the bus, in order (candump saw the same bytes);
2. the replay of candump's log gives the same SensorHealth frames as the live monitor, bit for bit
   (tick time, counter, CRC, nine states), up to the end of the flight;
3. nothing was lost: the emulator's frames all reached candump and the monitor.

It also measures whether the monitor kept up inside the VM: its lag (when a SensorHealth frame hit
the bus minus the frame time it speaks for) and the rates on the bus. Writes OUTDIR/vcan-result.json;
exit status 0 only if 1-3 hold and every process in the VM exited 0.

A run that did not finish (the VM timed out, ended without a result, or inside.sh gave up) has no
logs to check: the result then says the stage it reached (:func:`stage_report`, from steps.txt,
the logs and the VM's kernel console), e.g. "VM booted, monitor not ready after 600 s; ...".
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

from canmon.bus.codec import Codec
from canmon.bus.logs import read_log
from canmon.health import Health

HEALTH, STATUS, LOAD = 0x180, 0x181, 0x7F0
SENSORS = (0x100, 0x101, 0x102)


def frames(path: Path) -> tuple[np.ndarray, np.ndarray, list[bytes]]:
    """(timestamps, ids, payloads) of a log."""
    f = read_log(path).frames
    data = [bytes(f.data[i, : f.dlc[i]]) for i in range(len(f))]
    return f.timestamp, f.arbitration_id.astype(np.int64), data


def pick(log: tuple[np.ndarray, np.ndarray, list[bytes]], ids: tuple[int, ...]) -> list[tuple[float, bytes]]:
    ts, fid, data = log
    return [(round(float(ts[i]), 6), data[i]) for i in np.flatnonzero(np.isin(fid, ids))]


def states(codec: Codec, payload: bytes) -> list[str]:
    import can

    _, sig = codec.decode(can.Message(arbitration_id=HEALTH, data=payload, is_extended_id=False))
    return [Health(int(v)).name for k, v in sig.items() if k.endswith("_Health")]


def rate(ts: list[float]) -> float | None:
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else None


def host_replay(candump: Path, model: Path | None) -> list[tuple[float, bytes]]:
    import can

    from canmon.bus.replay import replay
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor

    out: list[can.Message] = []
    with Classifier.load(model) as clf:
        replay(Monitor(clf), candump, on_output=out.extend)
    return [(round(m.timestamp, 6), bytes(m.data)) for m in out if m.arbitration_id == HEALTH]


# inside.sh's steps (its `say` lines in steps.txt, guest seconds first), in the order it says them:
# the step's prefix, the stage a run whose last step it is has reached, the logs that show what came next
STAGES: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("start", "VM booted, the venv python not yet run", ()),
    ("the venv python does not run in the VM", "VM booted, the venv python does not run in it", ()),
    ("python ok", "VM booted, monitor not ready", ("monitor.err", "monitor.out")),
    ("rmem_default", "VM booted, monitor not ready", ("monitor.err", "monitor.out")),
    ("monitor ready", "monitor ready, emulator and replay not imported", ("emulator.err", "replay.out")),
    ("emulator and replay imported", "emulator and replay imported, flight not started", ("emulator.err",)),
    ("flight start", "flight started, no sensor frame on vcan0", ("emulator.err",)),
    ("first sensor frame", "phase A flying (the emulator runs), not done", ("emulator.err",)),
    ("flight done", "phase A flown, monitor not drained", ("monitor.out",)),
    ("phase A: last sensor frame", "phase A flown, monitor not drained", ("monitor.out",)),
    ("phase A: monitor drained", "phase A drained, phase B not started", ("monitor.out",)),
    ("phase B start", "phase B playing (canplayer), not done", ("monitor.out",)),
    ("phase B done", "phase B played, monitor not drained", ("monitor.out",)),
    ("phase B: last sensor frame", "phase B played, monitor not drained", ("monitor.out",)),
    ("phase B: monitor drained", "flights done, monitor not stopped", ("monitor.err",)),
    ("monitor stopped", "monitor stopped, candump not stopped", ("candump.err",)),
    ("candump stopped", "candump stopped, replay of its log not done", ("replay.out",)),
    ("replay done", "replay done, VM not powered off", ()),
)
NOTES = ("process ",)  # stop_wait's "process PID ignored SIGTERM for N s: killed": a note, no stage
_GAVE_UP = re.compile(r": (not within \d+ s|process \d+ died)$")  # waitfor's failures: the step was not reached


def _tail(path: Path, n: int) -> list[str]:
    if not path.is_file():
        return []
    lines = [ln.strip()[:200] for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-n:]


def stage_report(out: Path, console: Path | None, timeout_s: float | None, vm_rc: int | None, lines: int = 6) -> str:
    """What a run that did not finish reached, from what it left: OUTDIR/steps.txt (inside.sh's steps,
    written through the VM's writable share as they happen), its logs, and the VM's kernel console.

    Names the stage ("VM booted, monitor not ready after 600 s"), the last step said, and the last
    ``lines`` lines of the logs that show what the stage was waiting for."""
    steps = [ln.split(" ", 1) for ln in _tail(out / "steps.txt", 10_000) if " " in ln]
    said = [(t, msg) for t, msg in steps if not msg.startswith(NOTES)]
    reached = [(t, msg) for t, msg in said if not _GAVE_UP.search(msg)]
    console_lines = _tail(console, 10_000) if console is not None else []
    logs: tuple[str, ...] = ()
    if reached:
        msg = reached[-1][1]
        stage, logs = next(((st, lg) for prefix, st, lg in STAGES if msg.startswith(prefix)),
                           (f"after step {msg!r}", ()))
    elif any("vcanvm-init: running command" in ln for ln in console_lines):
        stage = "VM booted, inside.sh not started"
    elif any("vcanvm-init: stage1 up" in ln for ln in console_lines):
        stage = "the VM's kernel is up, its command not started"
    else:
        stage = "the VM did not boot (no command started)"
    if vm_rc == 124:
        text = f"{stage} after {timeout_s:g} s" if timeout_s else f"{stage} when the VM timed out"
    elif vm_rc == 125:
        text = f"{stage}; then the VM ended without a result"
    elif vm_rc:
        text = f"{stage}; the VM command exited {vm_rc}"
    else:
        text = stage
    if said:
        text += f"; last step: {said[-1][1]} (at {said[-1][0]} s guest time)"
    shown = [(name, _tail(out / name, lines)) for name in logs]
    if not reached or vm_rc == 125 or not any(tail for _, tail in shown):
        shown.append(("the VM's console", console_lines[-lines:]))
    for name, tail in shown:
        if tail:
            text += f"; last lines of {name}: " + " | ".join(tail)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--vm-rc", type=int)
    ap.add_argument("--vm-wall", type=float)
    ap.add_argument("--timeout", type=float, help="the VM's time limit (VCANVM_TIMEOUT), for the stage report")
    ap.add_argument("--console", type=Path, help="the VM's kernel console log (VCANVM_LOG), for the stage report")
    ap.add_argument("--host-replay", action="store_true", help="also replay candump.log on this host (other CPU)")
    ap.add_argument("--model", type=Path, help="model for --host-replay (default: the shipped one)")
    a = ap.parse_args(argv)
    out: Path = a.out
    codec = Codec()
    res: dict[str, Any] = {"vm_rc": a.vm_rc, "vm_wall_s": a.vm_wall}
    rcs = (out / "rcs.txt").read_text().split() if (out / "rcs.txt").exists() else []
    res["rc"] = dict(zip(("emulator", "monitor", "replay", "canplayer"), map(int, rcs)))
    steps = [ln.split(" ", 1) for ln in (out / "steps.txt").read_text().splitlines()] if (out / "steps.txt").exists() \
        else []
    res["steps_guest_s"] = {s: float(t) for t, s in steps}
    problems: list[str] = []
    need = ("candump.log", "monitor.log", "replay.flags.log", "monitor.json")
    missing = [n for n in need if not (out / n).exists()]
    if a.vm_rc in (124, 125) or missing:  # the run did not finish: say how far it got
        res["stage"] = stage_report(out, a.console, a.timeout, a.vm_rc)
        problems.append(res["stage"])
        if missing:
            problems.append("missing: " + ", ".join(missing))
        res.update(passed=False, problems=problems)
        (out / "vcan-result.json").write_text(json.dumps(res, indent=2))
        print("\n".join(f"FAIL {p}" for p in problems))
        return 1
    if a.vm_rc not in (0, None):
        problems.append(f"the VM command exited with {a.vm_rc}")
    bus, live_log, rep_log = frames(out / "candump.log"), frames(out / "monitor.log"), frames(out / "replay.flags.log")
    report = json.loads((out / "monitor.json").read_text())
    sensor_bus = pick(bus, SENSORS)
    load_bus = pick(bus, (LOAD,))
    t_first, t_last = sensor_bus[0][0], sensor_bus[-1][0]
    live, on_bus, replayed = pick(live_log, (HEALTH,)), pick(bus, (HEALTH,)), pick(rep_log, (HEALTH,))
    # 1. the monitor's output reached the bus
    same_bytes = [d for _, d in live] == [d for _, d in on_bus]
    if not same_bytes:
        problems.append(f"SensorHealth frames logged by the monitor ({len(live)}) differ from those on the bus "
                        f"({len(on_bus)})")
    # 2. live == replay, up to the end of the flight
    live_f = [x for x in live if x[0] <= t_last]
    rep_f = [x for x in replayed if x[0] <= t_last]
    first_diff = next((i for i, (x, y) in enumerate(zip(live_f, rep_f)) if x != y), None)
    same_flags = live_f == rep_f
    if not same_flags:
        i = first_diff if first_diff is not None else min(len(live_f), len(rep_f))
        detail = (f"live {live_f[i][0]:.6f} {states(codec, live_f[i][1])} vs replay {rep_f[i][0]:.6f} "
                  f"{states(codec, rep_f[i][1])}" if i < min(len(live_f), len(rep_f)) else "lengths differ")
        problems.append(f"replay differs from the live monitor at SensorHealth #{i} of {len(live_f)}/{len(rep_f)}: "
                        f"{detail}")
    shown = {s for _, d in live_f for s in states(codec, d)}
    if not live_f or shown <= {"not_available"}:
        problems.append("the live monitor never classified anything (only not_available)")
    # 3. nothing lost
    c = report["counters"]
    emu_err = (out / "emulator.err").read_text() if (out / "emulator.err").exists() else ""
    m = re.search(r"sent (\d+) frames \(([\d.]+) s simulated\) in ([\d.]+) s = ([\d,]+) frames/s", emu_err)
    emu_sent = int(m.group(1)) if m else None
    st = np.array([t for t, _ in sensor_bus])
    cuts = [0, *(np.flatnonzero(np.diff(st) > 1.0) + 1).tolist(), len(st)]  # phase A, phase B: 1 s apart
    played = len(pick(frames(out / "player.log"), SENSORS)) if (out / "player.log").exists() else 0
    sent = (emu_sent or 0) + played
    lost_bus = None if emu_sent is None else sent - len(sensor_bus)
    lost_mon = len(sensor_bus) - int(c["sensor_frames"])
    if lost_bus or lost_mon or c["counter_errors"] or c["duplicates"]:
        problems.append(f"frames lost: emulator {emu_sent} + canplayer {played}, candump {len(sensor_bus)}, "
                        f"monitor accepted {c['sensor_frames']} (counter errors {c['counter_errors']}, "
                        f"duplicates {c['duplicates']})")
    # keeping up, per phase (A: the emulator flies; B: canplayer plays 400 frames/s): the lag of each
    # SensorHealth frame on the bus behind the frame time it speaks for, and the rates on the bus
    phases = []
    for name, (a0, a1) in zip("AB", zip(cuts[:-1], cuts[1:])):
        p0, p1 = float(st[a0]), float(st[a1 - 1])
        lag = [b[0] - x[0] for x, b in zip(live, on_bus) if p0 <= x[0] <= p1]
        loads = [t for t, _ in load_bus if p0 <= t <= p1]
        third = max(1, len(lag) // 3)
        phases.append({
            "phase": name, "span_s": round(p1 - p0, 3), "sensor_frames": a1 - a0,
            "sensor_fps": rate(st[a0:a1].tolist()), "load_fps": rate(loads),
            "into_monitor_fps": (a1 - a0 + len(loads)) / (p1 - p0) if p1 > p0 else None,
            "lag_s": {"median": statistics.median(lag) if lag else None, "max": max(lag) if lag else None,
                      "first_third_median": statistics.median(lag[:third]) if lag else None,
                      "last_third_median": statistics.median(lag[-third:]) if lag else None},
            # kept up: the lag stays bounded (it does not grow over the phase) and under 1 s
            "kept_up": bool(lag) and max(lag) < 1.0
            and statistics.median(lag[-third:]) - statistics.median(lag[:third]) < 0.1,
        })
    live_stats = report.get("live", {})
    cpu = 100 * live_stats["cpu_s"] / live_stats["wall_s"] if live_stats.get("wall_s") else None
    res.update({
        "frames": {"emulator_sent": emu_sent, "canplayer_sent": played, "candump_sensor": len(sensor_bus),
                   "candump_load": len(load_bus),
                   "monitor_accepted": c["sensor_frames"], "monitor_frames": c["frames"],
                   "counter_errors": c["counter_errors"], "duplicates": c["duplicates"],
                   "unknown_ids": c["unknown_ids"], "lost_on_bus": lost_bus, "lost_by_monitor": lost_mon},
        "emulator": {"fps_reported": float(m.group(4).replace(",", "")) if m else None,
                     "simulated_s": float(m.group(2)) if m else None, "wall_s": float(m.group(3)) if m else None},
        "phases": phases,
        "monitor": {"cpu_s": live_stats.get("cpu_s"), "wall_s": live_stats.get("wall_s"),
                    "cpu_percent": cpu,
                    "detections": report.get("detections", []),
                    "kept_up": all(ph["kept_up"] for ph in phases) and not lost_mon},
        "health_frames": {"live": len(live), "on_bus": len(on_bus), "replay": len(replayed),
                          "compared": len(live_f), "identical": same_flags, "reached_bus": same_bytes},
    })
    if a.host_replay:
        hr = [x for x in host_replay(out / "candump.log", a.model) if x[0] <= t_last]
        res["host_replay_identical"] = hr == live_f
    rc_bad = {k: v for k, v in res["rc"].items() if v != 0}
    if rc_bad or len(res["rc"]) < 4:
        problems.append(f"processes in the VM failed: {rc_bad or 'no exit statuses'}")
    res["passed"] = not problems
    res["problems"] = problems
    (out / "vcan-result.json").write_text(json.dumps(res, indent=2, default=str))
    f, e = res["frames"], res["emulator"]
    print(f"frames: emulator sent {emu_sent} ({e['fps_reported']} frames/s, {e['simulated_s']} s simulated in "
          f"{e['wall_s']} s), canplayer {played}, candump saw {f['candump_sensor']} sensor + {f['candump_load']} "
          f"load frames, monitor "
          f"accepted {f['monitor_accepted']} (counter errors {f['counter_errors']}, duplicates {f['duplicates']})")
    for ph in phases:
        lg = ph["lag_s"]
        print(f"phase {ph['phase']}: {ph['sensor_fps'] or 0:.0f} sensor + {ph['load_fps'] or 0:.0f} load frames/s = "
              f"{ph['into_monitor_fps'] or 0:.0f} frames/s into the monitor over {ph['span_s']} s; lag median "
              f"{lg['median'] or 0:.3f} s, max {lg['max'] or 0:.3f} s (first third {lg['first_third_median'] or 0:.3f},"
              f" last third {lg['last_third_median'] or 0:.3f}); kept up: {ph['kept_up']}")
    print(f"monitor: {res['monitor']['cpu_percent'] or 0:.0f} % of a core over its run")
    print(f"SensorHealth: live {len(live)}, on the bus {len(on_bus)}, replay {len(replayed)}; compared {len(live_f)} "
          f"up to the end of the flight: {'identical' if same_flags else 'DIFFERENT'}"
          + (f"; host replay identical: {res['host_replay_identical']}" if a.host_replay else ""))
    found = [(d["channel"], d["class"], round(d["time"] - t_first, 2)) for d in res["monitor"]["detections"]]
    print(f"detections: {found} (s after the first sensor frame)")
    print("PASS" if not problems else "\n".join(f"FAIL {p}" for p in problems))
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
