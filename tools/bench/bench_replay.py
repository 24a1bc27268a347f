"""Replay speed: the monitor core (decode, windows, features, INT8 CNN, decisions) over a log.

Simulates a nine-channel 100 Hz flight (default one hour), writes it as a candump log, then times
`canmon.bus.replay.replay` over it with the shipped model, on one thread: log parsing, decoding, windows,
features and INT8 inference and decisions all included. Reports x real time.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from canmon.bus.logs import open_writer  # noqa: E402
from canmon.bus.replay import replay  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.monitor import Monitor  # noqa: E402
from canmon.sim.emulator import Emulator  # noqa: E402
from canmon.sim.scenario import parse_scenario  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3600.0)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "flight.log"
        em = Emulator(parse_scenario({"seed": 4, "manoeuvre": {"kind": "random"}}), start_time=1e6)
        with open_writer(path) as w:
            for _ in range(int(a.seconds / 10)):
                w.write_messages(em.step(1000))
        with Classifier.load() as clf:
            mon = Monitor(clf)
            t0 = time.perf_counter()
            res = replay(mon, path)
            wall = time.perf_counter() - t0
    print("| log | frames | wall (s) | x real time | windows classified (features + INT8 ONNX) |")
    print("|---|---:|---:|---:|---:|")
    print(f"| {a.seconds:.0f} s, 9 channels, 100 Hz, candump | {res.stats.frames:,} | {wall:.2f} | "
          f"{a.seconds / wall:.0f}x | {mon.counters.windows_classified:,} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
