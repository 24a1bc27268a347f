"""Live monitoring cost: CPU share of one core at the nominal 300 frames/s (nine channels), and peak RSS.

The emulator runs in a thread in real time on a python-can virtual bus; the monitor runs in the
main thread (`canmon.bus.live.run_live`). The monitor's share is its own thread's CPU time (the
Notifier thread that feeds it is counted too) over wall time.

    python tools/bench/measure_live.py --seconds 30
"""

from __future__ import annotations

import argparse
import resource
import sys
import threading
import time

import can

from canmon.bus.live import run_live
from canmon.classifier import Classifier
from canmon.monitor import Monitor
from canmon.sim.emulator import Emulator
from canmon.sim.emulator import run as run_emulator
from canmon.sim.scenario import parse_scenario


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0)
    a = p.parse_args()
    kw = {"interface": "virtual", "channel": "measure-live"}
    stop = threading.Event()
    emu_cpu = [0.0]
    with can.Bus(**kw) as ecu, Classifier.load() as clf:
        monitor = Monitor(clf)

        def ecu_thread() -> None:
            t0 = time.thread_time()
            run_emulator(Emulator(parse_scenario({"seed": 2, "manoeuvre": {"kind": "random"}})), ecu,
                         duration_s=a.seconds, realtime=True)
            emu_cpu[0] = time.thread_time() - t0
            stop.set()

        mon_bus = can.Bus(**kw)
        th = threading.Thread(target=ecu_thread)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        th.start()
        stats = run_live(monitor, lambda: mon_bus, stop=stop)
        th.join()
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    share = 100 * (cpu - emu_cpu[0]) / wall
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("| frames in | frames out | wall (s) | monitor CPU (% of one core) | peak RSS (MiB, whole process) |")
    print("|---|---|---|---|---|")
    print(f"| {stats.frames_in} | {stats.frames_out} | {wall:.1f} | {share:.1f} | {rss:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
