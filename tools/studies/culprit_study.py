"""Which channel the monitor blames for a bias on one channel: echo check (by changes and levels), by levels, none.

    python tools/studies/culprit_study.py                          # P3 biases of 6 noise sigmas, seeds 0-29, both signs
    python tools/studies/culprit_study.py --channel T45 --sigmas 4 --seeds 10

Each flight is a random flight (``canmon.sim.simulation.random_flights``: flight condition, noise, aggressive
lever steps and ramps) of 16 s with the bias from 8 s. For each it prints what the monitor confirmed in each
configuration (columns in that order), and at the end how often each found the right channel and class, another
channel, or nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from canmon.bus.codec import Codec  # noqa: E402
from canmon.channels import DT, INDEX, NAMES, RANGE  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.health import FaultClass  # noqa: E402
from canmon.monitor import Monitor, MonitorConfig  # noqa: E402
from canmon.sim.faults import Fault  # noqa: E402
from canmon.sim.simulation import random_flights  # noqa: E402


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
    configs = {"echo check": MonitorConfig(), "by levels only": MonitorConfig.of(echo_by_change=False),
               "no echo check": MonitorConfig.of(echo_check=False)}
    tally: dict[str, Counter[str]] = {name: Counter() for name in configs}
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
                for name, config in configs.items():
                    m = Monitor(clf, codec, config)
                    m.feed_arrays(ts, ids, data, np.full(len(ids), 8), z, z)
                    found = [(d.channel, d.health.name) for d in m.detections]
                    tally[name][outcome(found, a.channel)] += 1
                    row.append(", ".join(f"{c} {h} {d.time - 1008.0:.2f} s" for (c, h), d in zip(found, m.detections))
                               or "-")
                print(f"seed {seed:3d} {'+' if sign > 0 else '-'}: " + " | ".join(f"{r:32s}" for r in row), flush=True)
    for name in configs:
        print(f"{name:15s}: " + ", ".join(f"{k} {v}" for k, v in tally[name].most_common()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
