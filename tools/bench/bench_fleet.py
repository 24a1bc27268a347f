"""A fleet of logs: `canmon replay LOG... --jobs 2` against `--jobs 1`, the speed-up (target >= 1.7x on 2 cores).

Simulates ``--logs`` nine-channel 100 Hz flights of ``--hours`` each (default 8 of one hour; each its own
seed), writes them as candump logs, then times `canmon.fleet.run_fleet` over all of them with 1 worker
and with 2 (local processes, what ``--jobs`` runs; their start-up is counted), and checks that both give
the same rows. Prints a markdown table.

    python tools/bench/bench_fleet.py                       # full size: 8 logs of 1 h (~10 min on 2 cores)
    python tools/bench/bench_fleet.py --logs 4 --hours 0.083  # a quick check (5 min logs)
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # inherited by the spawned workers too

from canmon.bus.logs import open_writer  # noqa: E402
from canmon.cli._monitor_args import monitor_builder  # noqa: E402
from canmon.fleet import run_fleet  # noqa: E402
from canmon.sim.emulator import Emulator  # noqa: E402
from canmon.sim.scenario import parse_scenario  # noqa: E402

BLOCK = 1000  # samples simulated and written at a time (10 s)


def write_flight(path: Path, seconds: float, seed: int) -> None:
    em = Emulator(parse_scenario({"seed": seed, "manoeuvre": {"kind": "random"}}), start_time=1e6)
    with open_writer(path) as w:
        for _ in range(max(1, round(seconds * 100 / BLOCK))):
            w.write_messages(em.step(BLOCK))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--logs", type=int, default=8, help="logs in the fleet (default 8)")
    p.add_argument("--hours", type=float, default=1.0, help="hours of traffic in each log (default 1)")
    a = p.parse_args()
    make_monitor = monitor_builder(argparse.Namespace())  # the shipped bundle, as `canmon replay` without flags
    with tempfile.TemporaryDirectory() as d:
        logs = [Path(d) / f"flight{i}.log" for i in range(a.logs)]
        t0 = time.perf_counter()
        for i, log in enumerate(logs):
            write_flight(log, a.hours * 3600, seed=100 + i)
        print(f"wrote {a.logs} logs of {a.hours:.3g} h in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        walls, rows = {}, {}
        for jobs in (1, 2):
            t0 = time.perf_counter()
            rows[jobs] = run_fleet(logs, make_monitor, jobs=jobs)
            walls[jobs] = time.perf_counter() - t0
            failed = [r for r in rows[jobs] if not r.ok]
            if failed:
                print(f"{len(failed)} logs failed with {jobs} worker(s): {failed[0].error}", file=sys.stderr)
                return 1
    same = [{k: v for k, v in r.record().items() if k != "wall_s"} for r in rows[1]] == \
        [{k: v for k, v in r.record().items() if k != "wall_s"} for r in rows[2]]
    frames = sum(r.frames or 0 for r in rows[1])
    hours = a.logs * a.hours
    print("| workers | logs | traffic (h) | frames | wall (s) | x real time | speed-up |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for jobs in (1, 2):
        speed = hours * 3600 / walls[jobs]
        print(f"| {jobs} | {a.logs} | {hours:.3g} | {frames:,} | {walls[jobs]:.1f} | {speed:.0f}x | "
              f"{walls[1] / walls[jobs]:.2f}x |")
    print()
    print(f"2 workers vs 1: **{walls[1] / walls[2]:.2f}x** (target >= 1.7x on 2 cores); rows of both runs "
          f"{'identical' if same else 'DIFFERENT'} (flags, first times, counts; wall time aside). "
          f"{os.cpu_count()} cores; local processes (`--jobs`), spawned, their start-up counted.")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
