"""Which channel the monitor blames for a bias of a given size on one channel, with and without the echo check.

    python tools/culprit_study.py                          # P3 biases of 6 noise sigmas, seeds 0-29, both signs
    python tools/culprit_study.py --channel T45 --sigmas 4 --seeds 10

Each flight is a random flight (``canmon.simulation.random_flights``: flight condition, noise, aggressive
lever steps and ramps) of 16 s with the bias from 8 s. For each it prints what the monitor confirmed with
``echo_check`` on and off, and at the end how often each found the right channel and class, another
channel, or nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from canmon.channels import DT, INDEX, NAMES, RANGE  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.codec import Codec  # noqa: E402
from canmon.faults import Fault  # noqa: E402
from canmon.health import FaultClass  # noqa: E402
from canmon.monitor import Monitor, MonitorConfig  # noqa: E402
from canmon.simulation import random_flights  # noqa: E402


def outcome(found: list[tuple[str, str]], channel: str) -> str:
    if not found:
        return "missed"
    ch, cls = found[0]
    return "right" if (ch, cls) == (channel, "bias") else f"{ch} {cls}" if ch != channel else f"as {cls}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--channel", default="P3", choices=NAMES)
    p.add_argument("--sigmas", type=float, default=6.0, help="bias size in the flight's noise sigmas")
    p.add_argument("--seeds", type=int, default=30)
    a = p.parse_args(argv)
    codec = Codec()
    tally: dict[bool, Counter[str]] = {True: Counter(), False: Counter()}
    with Classifier.load() as clf:
        for seed in range(a.seeds):
            _, sigma = random_flights([seed], 1.0, batch_seed=seed)
            for sign in (1, -1):
                size = sign * a.sigmas * sigma[0, INDEX[a.channel]] / RANGE[INDEX[a.channel]]
                readings, _ = random_flights([seed], 16.0, batch_seed=seed,
                                             faults=[Fault(a.channel, FaultClass.bias, 8.0, magnitude=size)])
                ids, data = codec.encode_sensor_batch(readings[0])
                ts = 1000.0 + np.repeat(np.arange(readings.shape[1]), 3) * DT
                z = np.zeros(len(ids), bool)
                row = []
                for echo in (True, False):
                    m = Monitor(clf, codec, MonitorConfig(echo_check=echo))
                    m.feed_arrays(ts, ids, data, np.full(len(ids), 8), z, z)
                    found = [(d.channel, d.health.name) for d in m.detections]
                    tally[echo][outcome(found, a.channel)] += 1
                    row.append(", ".join(f"{c} {h} {d.time - 1008.0:.2f} s" for (c, h), d in zip(found, m.detections))
                               or "-")
                print(f"seed {seed:3d} {'+' if sign > 0 else '-'}: with {row[0]:40s} without {row[1]}", flush=True)
    for echo in (True, False):
        print(f"echo check {'on ' if echo else 'off'}: " + ", ".join(f"{k} {v}" for k, v in tally[echo].most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
