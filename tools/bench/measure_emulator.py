"""Emulator timing: per-message period and jitter in --realtime, CPU share, and --fast frames/s.

    python tools/bench/measure_emulator.py --seconds 60

A receiver on the same python-can virtual bus stamps each frame on arrival (the virtual bus sets
the receive timestamp with time.time() at send); period and jitter are computed per message ID.
CPU share is the emulator thread's process CPU time over wall time (the receiver's share is
measured apart and subtracted).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import can
import numpy as np

from canmon.sim.emulator import Emulator, run
from canmon.sim.scenario import parse_scenario


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0)
    a = p.parse_args()
    sc = parse_scenario({"seed": 1, "manoeuvre": {"kind": "random"}})
    arrivals: dict[int, list[float]] = {}
    with can.Bus(interface="virtual", channel="measure") as tx, can.Bus(interface="virtual", channel="measure") as rx:
        stop = threading.Event()
        rx_cpu = [0.0]

        def receive() -> None:
            t0 = time.thread_time()
            while not stop.is_set():
                m = rx.recv(0.1)
                if m is not None:
                    arrivals.setdefault(m.arbitration_id, []).append(m.timestamp)
            rx_cpu[0] = time.thread_time() - t0

        th = threading.Thread(target=receive)
        th.start()
        wall0, cpu0 = time.perf_counter(), time.process_time()
        stats = run(Emulator(sc), tx, duration_s=a.seconds, realtime=True)
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        stop.set()
        th.join()
    print(f"## emulator --realtime, {a.seconds:g} s, python-can virtual bus\n")
    print("| message | frames | mean period (ms) | jitter std (ms) | p99 abs dev (ms) | max abs dev (ms) |")
    print("|---|---|---|---|---|---|")
    for fid, ts in sorted(arrivals.items()):
        d = np.diff(np.array(ts)) * 1e3
        dev = np.abs(d - 10.0)
        print(f"| 0x{fid:X} | {len(ts)} | {d.mean():.4f} | {d.std():.3f} | {np.percentile(dev, 99):.3f} "
              f"| {dev.max():.3f} |")
    share = 100 * (cpu - rx_cpu[0]) / wall
    print(f"\nframes sent {stats.frames_sent}, worst lateness {stats.late_s * 1e3:.2f} ms, "
          f"emulator CPU {share:.1f} % of one core (receiver's {100 * rx_cpu[0] / wall:.1f} % excluded)")
    with can.Bus(interface="virtual", channel="fast") as tx:
        t0 = time.perf_counter()
        st = run(Emulator(sc), tx, duration_s=600.0, realtime=False)
        dt = time.perf_counter() - t0
    print(f"--fast: {st.frames_sent} frames (600 s simulated) in {dt:.2f} s = {st.frames_sent / dt:,.0f} frames/s "
          f"= {600 / dt:.0f}x real time (no receiver)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
