"""Load shedding, measured: a live monitor pinned to one core beside a CPU hog, across processes, before and after.

    python tools/bench/measure_shedding.py [--seconds 60] [--slow 0.02] [--baseline main] [--write docs/benchmarks.md]

The emulator (``canmon emulate``, real time, 300 frames/s, a flight with three faults) and the monitor
run as separate processes on one python-can bus across processes: ``udp_multicast`` by default, inside a
network namespace of its own that holds only ``lo`` (the script makes one when run as root, and runs
itself in it; udp_multicast cannot be bound to loopback otherwise, and is never used outside such a
namespace), or python-can-remote on 127.0.0.1 (``--bus remote``). udp_multicast stamps each frame with the
kernel's receive time and drops what its socket buffer cannot hold, as SocketCAN does: frames lost while
the monitor's reader does not get the CPU show. The monitor runs on core 0 (``taskset -c 0``) beside
``python -c 'while 1: pass'`` on the same core; the emulator on core 1.

Each case runs once, in turns, in one run: the monitor of ``--baseline`` (a git ref, default ``main``:
its tree exported by ``git archive``) and this tree's, each at the machine's own speed and with
classification slowed (``--slow`` seconds of Python CPU per window, ``canmon.perf.SlowClassifier`` of this
tree for both: a CPU that many times slower). Reported per case: frames sent and received (lost), counter
errors, hops classified and skipped, the lag of the SensorHealth frames (wall time at send less the frame
time they carry, median, p95, max), each fault's detection delay, false alarms, the monitor's CPU share,
the intake queue's high-water mark. A fault's delay is given in frame time (the decision's frame time
less the onset's) and in wall time (when the first SensorHealth frame that says it went out, less the
onset: what a receiver sees). The frames' times are the kernel's receive times (udp_multicast's, as
SocketCAN's): the wall clock's. ``--write FILE`` puts the table in FILE's marked
"shedding" section (docs/benchmarks.md; ``make bench`` keeps it).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
GROUP = "239.74.163.2"  # python-can's udp_multicast IPv4 group (UdpMulticastBus.DEFAULT_GROUP_IPv4)
HEALTH_ID = 0x180
SCENARIO = """\
name = "measure_shedding: random manoeuvres, a spike, an open circuit and a bias"
seed = 21
[manoeuvre]
kind = "random"
[[faults]]
channel = "NH"
class = "spike"
start_s = {spike}
[[faults]]
channel = "T5"
class = "open_circuit"
start_s = {open}
level = 0.02
[[faults]]
channel = "T45"
class = "bias"
start_s = {bias}
magnitude = 0.08
"""


# --- the monitor, in its own process ---------------------------------------------------------------


def child(a: argparse.Namespace) -> int:
    """Run the monitor of the canmon on sys.path (``--src`` first) until SIGTERM; write what it saw."""
    import can

    import canmon
    from canmon.bus.live import run_live
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor

    spec = importlib.util.spec_from_file_location("slowdown", ROOT / "canmon" / "perf.py")  # this tree's, for both
    assert spec is not None and spec.loader is not None
    slowdown = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(slowdown)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sent: list[tuple[float, float]] = []  # (frame time, wall time at send) of each SensorHealth frame

    def log(m: can.Message) -> None:  # run_live hands it each batch's frames right after sending its own
        if m.arbitration_id == HEALTH_ID:
            sent.append((m.timestamp, time.time()))

    kw: dict[str, Any] = {"interface": a.interface, "channel": a.channel}
    if a.interface == "remote":
        kw["preserve_timestamps"] = False  # the server stamps each frame on arrival, as a kernel would
    with Classifier.load() as clf, can.Bus(**kw) as bus:
        classifier = slowdown.SlowClassifier(clf, a.slow, busy=True) if a.slow > 0 else clf
        monitor = Monitor(classifier)
        print("ready", flush=True)
        cpu0, wall0 = time.process_time(), time.monotonic()
        stats = run_live(monitor, lambda: bus, stop=stop, log=log)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    out = {"canmon": str(Path(canmon.__file__).resolve().parent), "start": monitor.intake.start,
           "counters": vars(monitor.counters), "live": {k: v for k, v in vars(stats).items() if k != "events"},
           "detections": [(d.time, d.channel, d.health.name) for d in monitor.detections],
           "health_sent": sent, "cpu_share": cpu / wall, "switch_interval": sys.getswitchinterval()}
    Path(a.out).write_text(json.dumps(out))
    return 0


def reader(a: argparse.Namespace) -> int:
    """The Notifier's intake while the main thread computes in Python: frames it took of those sent."""
    import can

    from canmon.bus.live import FrameQueue

    sys.setswitchinterval(a.switch)
    with can.Bus(interface="udp_multicast", channel=GROUP) as bus:
        queue = FrameQueue(10**7)
        notifier = can.Notifier(bus, [queue], timeout=0.1)
        print("ready", flush=True)
        end = time.monotonic() + a.busy
        x = 0
        while time.monotonic() < end:  # the interpreter busy, as a monitor's hop in Python is
            for i in range(1000):
                x += i
        notifier.stop()
        print(len(queue), flush=True)
    return 0


def sender(a: argparse.Namespace) -> int:
    """Send ``--frames`` frames at ``--fps``, paced."""
    import can

    with can.Bus(interface="udp_multicast", channel=GROUP) as bus:
        t0 = time.perf_counter()
        for i in range(a.frames):
            bus.send(can.Message(arbitration_id=0x7F0, data=i.to_bytes(8, "little"), is_extended_id=False))
            delay = t0 + (i + 1) / a.fps - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
    return 0


def reader_table(fps: float, frames: int, rounds: int) -> str:
    """The Notifier's intake beside a busy main thread, by GIL switch interval, unpinned (two cores)."""
    got: dict[float, list[int]] = {0.005: [], 0.001: []}
    for _ in range(rounds):  # in turns: a change of the machine's load hits both alike
        for switch, counts in got.items():
            rd = subprocess.Popen([sys.executable, __file__, "reader", "--switch", str(switch), "--busy",
                                   str(frames / fps + 2.0)], stdout=subprocess.PIPE, text=True)
            assert rd.stdout is not None and rd.stdout.readline().strip() == "ready"
            subprocess.run([sys.executable, __file__, "sender", "--frames", str(frames), "--fps", str(fps)], check=True)
            counts.append(int(rd.stdout.readline()))
            rd.wait()
    rows = [f"| {1000 * switch:g} | {frames:,} at {fps:,.0f}/s | "
            + ", ".join(f"{100 * g / frames:.0f} %" for g in counts) + " |" for switch, counts in got.items()]
    return ("| switch interval (ms) | frames sent | frames the Notifier took, each round |\n|---|---|---|\n"
            + "\n".join(rows))


# --- the run ---------------------------------------------------------------------------------------


def inside_own_netns() -> bool:
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def in_netns(argv: list[str]) -> int:
    """Run this script again inside a fresh network namespace with only ``lo`` (multicast routed to it)."""
    ns = f"canmon-shedding-{os.getpid()}"
    steps = [["ip", "netns", "add", ns], ["ip", "-n", ns, "link", "set", "lo", "up"],
             ["ip", "-n", ns, "link", "set", "lo", "multicast", "on"],
             ["ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", "lo"]]
    try:
        for step in steps:
            subprocess.run(step, check=True)
        return subprocess.run(["ip", "netns", "exec", ns, sys.executable, __file__, *argv]).returncode
    finally:
        subprocess.run(["ip", "netns", "delete", ns], check=False)


def export_tree(ref: str, into: Path) -> Path:
    """The tree of git ref ``ref`` of this repository, exported under ``into``."""
    into.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def one_case(label: str, src: Path, slow: float, a: argparse.Namespace, bus: tuple[str, str], work: Path,
             faults: dict[str, float]) -> dict[str, Any]:
    out = work / f"{label}.json"
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    mon = subprocess.Popen(["taskset", "-c", "0", sys.executable, __file__, "child", "--src", str(src), "--out",
                            str(out), "--interface", bus[0], "--channel", bus[1], "--slow", str(slow)],
                           stdout=subprocess.PIPE, stderr=open(work / f"{label}.monitor.err", "wb"), env=env,
                           text=True)
    assert mon.stdout is not None
    if mon.stdout.readline().strip() != "ready":
        mon.wait()
        raise SystemExit(f"{label}: the monitor did not start: {(work / f'{label}.monitor.err').read_text()}")
    emu_env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.time()
    emu = subprocess.run(["taskset", "-c", "1", sys.executable, "-m", "canmon", "emulate", "-i", bus[0], "-c", bus[1],
                          "--scenario", str(work / "flight.toml"), "--duration", str(a.seconds)],
                         capture_output=True, text=True, env=emu_env, check=True)
    sent = int(emu.stderr.rsplit("sent ", 1)[1].split()[0])
    end = time.time()
    time.sleep(a.drain)  # what is still on its way in gets its turn; then stop (the runner feeds what it holds)
    mon.send_signal(signal.SIGTERM)
    try:
        mon.wait(timeout=a.stop_timeout)
    except subprocess.TimeoutExpired:
        mon.kill()
        mon.wait()
        raise SystemExit(f"{label}: the monitor did not stop within {a.stop_timeout} s") from None
    r = json.loads(out.read_text())
    start = r["start"]
    import numpy as np

    # the lag of the flags of the flight (the end's timeouts aside): wall time at send less their frame time
    lags = np.array([w - t for t, w in r["health_sent"] if t <= end])
    # each fault's delay: in frame time (the decision's), and in wall time (the first SensorHealth frame at
    # or after the decision went out; the frame times are the kernel's receive times: the wall clock's)
    sent_at = sorted(r["health_sent"])
    hits: dict[str, tuple[float, float]] = {}
    false = 0
    for t, ch, cls in r["detections"]:
        onset = next((start + s for k, s in faults.items() if k == f"{ch}:{cls}"), None)
        if onset is not None and t >= onset and f"{ch}:{cls}" not in hits:
            wall = next((w for ft, w in sent_at if ft >= t - 1e-6), float("nan"))
            hits[f"{ch}:{cls}"] = (t - onset, wall - onset)
        elif not any(k.startswith(f"{ch}:") and t >= start + s for k, s in faults.items()):
            false += 1
    c, live = r["counters"], r["live"]
    return {"case": label, "sent": sent, "received": c["frames"], "lost": sent - c["frames"],
            "counter_errors": c["counter_errors"], "hops": c["hops"], "skipped": c.get("hops_skipped", 0),
            "lag_median": float(np.median(lags)) if len(lags) else float("nan"),
            "lag_p95": float(np.percentile(lags, 95)) if len(lags) else float("nan"),
            "lag_max": float(lags.max()) if len(lags) else float("nan"),
            "delays": {k: hits.get(k) for k in faults}, "false_alarms": false, "cpu": 100 * r["cpu_share"],
            "high_water": live.get("queue_high_water"), "dropped": live.get("frames_dropped"),
            "switch_ms": 1000 * r["switch_interval"], "wall_s": end - t0, "canmon": r["canmon"]}


def table(rows: list[dict[str, Any]], faults: dict[str, float]) -> str:
    def delay(x: tuple[float, float] | None) -> str:
        return "missed" if x is None else f"{x[0]:.2f} / {x[1]:.2f}"

    names = [k.replace(":", " ") for k in faults]
    head = ("| case | frames sent | received | lost | counter errors | hops classified | skipped | lag median / p95 / "
            "max (s) | " + " | ".join(f"{n} delay, frame / wall (s)" for n in names)
            + " | false alarms | monitor CPU (% of a core) | queue high water (frames) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        hw = "-" if r["high_water"] is None else f"{r['high_water']:,}"
        lines.append(f"| {r['case']} | {r['sent']:,} | {r['received']:,} | {r['lost']:,} | {r['counter_errors']:,} | "
                     f"{r['hops']:,} | {r['skipped']:,} | {r['lag_median']:.2f} / {r['lag_p95']:.2f} / "
                     f"{r['lag_max']:.2f} | " + " | ".join(delay(r["delays"][k]) for k in faults)
                     + f" | {r['false_alarms']} | {r['cpu']:.0f} | {hw} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] in (["reader"], ["sender"]):
        p = argparse.ArgumentParser()
        p.add_argument("mode")
        p.add_argument("--switch", type=float, default=0.005)
        p.add_argument("--busy", type=float, default=5.0)
        p.add_argument("--frames", type=int, default=0)
        p.add_argument("--fps", type=float, default=300.0)
        a = p.parse_args(argv)
        return reader(a) if a.mode == "reader" else sender(a)
    if argv[:1] == ["child"]:
        p = argparse.ArgumentParser()
        p.add_argument("child")
        for flag in ("--src", "--out", "--interface", "--channel"):
            p.add_argument(flag, required=True)
        p.add_argument("--slow", type=float, default=0.0)
        return child(p.parse_args(argv))
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="flight length (default 60)")
    p.add_argument("--slow", type=float, default=0.02,
                   help="seconds of Python CPU per window the slowed cases add to classification (default 0.02)")
    p.add_argument("--baseline", default="main", help="git ref of the monitor to compare with (default main)")
    p.add_argument("--bus", choices=("udp_multicast", "remote"), default="udp_multicast")
    p.add_argument("--no-hog", action="store_true", help="no CPU hog on the monitor's core")
    p.add_argument("--drain", type=float, default=3.0, help="seconds after the flight before the monitor is stopped")
    p.add_argument("--stop-timeout", type=float, default=300.0)
    p.add_argument("--write", type=Path, metavar="FILE", help="put the table in FILE's shedding section")
    p.add_argument("--reader-fps", type=float, default=4000.0,
                   help="frames/s offered to the Notifier beside a busy main thread (0: no such table)")
    a = p.parse_args(argv)
    if a.bus == "udp_multicast" and not inside_own_netns():
        if os.geteuid() != 0:
            p.error("udp_multicast needs a network namespace with only lo (run as root, or use --bus remote)")
        return in_netns(argv)
    faults = {"NH:spike": 0.25 * a.seconds, "T5:open_circuit": 0.5 * a.seconds, "T45:bias": 0.75 * a.seconds}
    work = Path(tempfile.mkdtemp(prefix="canmon-shedding-"))
    hog = None
    server = None
    try:
        (work / "flight.toml").write_text(SCENARIO.format(spike=faults["NH:spike"], open=faults["T5:open_circuit"],
                                                          bias=faults["T45:bias"]))
        baseline = export_tree(a.baseline, work / "baseline")
        bus = ("udp_multicast", GROUP)
        if a.bus == "remote":
            from canmon.hil.processes import RemoteServer

            server = RemoteServer(work).start()
            bus = ("remote", server.url)
        if not a.no_hog:
            hog = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while 1: pass"])
        rows = []
        for slow in (0.0, a.slow):
            for name, src in ((a.baseline, baseline), ("this tree", ROOT)):
                label = f"{name}, {'slowed' if slow else 'own speed'}"
                print(f"{label} ...", file=sys.stderr, flush=True)
                rows.append(one_case(label.replace(" ", "_").replace(",", ""), src, slow, a, bus, work, faults))
                rows[-1]["case"] = label
        body = table(rows, faults)
        if a.bus == "udp_multicast" and a.reader_fps > 0:
            print("the Notifier beside a busy main thread ...", file=sys.stderr, flush=True)
            body += ("\n\nThe Notifier's intake while the main thread computes in Python (no hog, unpinned: two "
                     "cores, where a thread that gives up the GIL for a system call waits for it again):\n\n"
                     + reader_table(a.reader_fps, int(5 * a.reader_fps), 5))
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
        if server is not None:
            server.stop()
        shutil.rmtree(work, ignore_errors=True)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", a.baseline], capture_output=True,
                            text=True).stdout.strip()
    from canmon.perf import cpu_model

    head = (f"Written by tools/bench/measure_shedding.py on {time.strftime('%Y-%m-%d')} (kept by `make bench`): "
            f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
            f"bus {a.bus}{' in its own network namespace' if a.bus == 'udp_multicast' else ''}; monitor on core 0"
            f"{'' if a.no_hog else ' beside a CPU hog'}, emulator on core 1; {a.seconds:g} s flight at 300 frames/s; "
            f"baseline {a.baseline} ({commit}); slowed: {a.slow:g} s of Python CPU per window "
            f"({9 * a.slow:g} s per hop of 0.25 s)")
    print(head + "\n\n" + body)
    if a.write:
        from canmon.report import write_section

        cmd = " ".join(["python", "tools/bench/measure_shedding.py", *argv])
        write_section(a.write, "shedding", f"## Load shedding: a slow monitor on one core beside a CPU hog\n\n"
                                           f"{head}.\n\n`{cmd}`\n\n{body}")
        print(f"wrote the shedding section of {a.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
