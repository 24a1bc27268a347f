"""Replay one campaign flight and print what the monitor saw of one channel, hop by hop.

    python tools/studies/campaign_trace.py --flight 35 --channel P5 --faults 0 --from 15 --to 19 \\
        --model models/canmon-production-int8.onnx --model build/w512h/canmon-production-int8.onnx

The flight is the one ``canmon campaign`` flies with the same ``--faults``, ``--hours`` and
``--seed`` (``--faults 0``: the other fault-free hours). For every hop between ``--from`` and
``--to`` (seconds into the flight): the channel's vote (class and probabilities), its hop residual
(noise sigmas), the residual model's own error there (the evidence a bias or drift needs is the
larger of that and ``residual_sigmas``), the channels moving and those latched (the model error
and the latches as they stood when the hop began); then each model's detections. A diagnostic: it
reads each hop's ``HopTrace`` (``Monitor(on_hop=...)``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from canmon.bus.codec import Codec
from canmon.channels import DT, NAMES
from canmon.classifier import Classifier
from canmon.health import Health
from canmon.hil import campaign
from canmon.monitor import HopTrace, Monitor, MonitorConfig
from canmon.redundancy.residual import ResidualModel


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--flight", type=int, required=True)
    p.add_argument("--channel", choices=NAMES, required=True)
    p.add_argument("--faults", type=int, default=1008)
    p.add_argument("--hours", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--model", type=Path, action="append", help="model file (repeatable; default: the shipped one)")
    p.add_argument("--from", dest="t0", type=float, default=0.0)
    p.add_argument("--to", dest="t1", type=float, default=float("inf"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="another monitor setting, as in canmon campaign (repeatable)")
    a = p.parse_args(argv)
    extra = campaign.config_overrides(a.set)
    cases = campaign.make_cases(a.faults, a.hours, a.seed)
    groups = campaign.batches(cases)
    i = next((k for k, g in enumerate(groups) if any(c.flight == a.flight for c in g)), None)
    if i is None:
        p.error(f"flight {a.flight}: the campaign has flights 0..{len(cases) - 1}")
    batch = groups[i]
    readings, _ = campaign.flights(batch, a.seed * 1000 + i)
    case = next(c for c in batch if c.flight == a.flight)
    reading = readings[[c.flight for c in batch].index(a.flight)]
    print(f"flight {a.flight}: {case.duration_s:g} s, fault {case.fault}")
    ch = NAMES.index(a.channel)
    codec, residual = Codec(), ResidualModel.load()
    ids, data = codec.encode_sensor_batch(reading)
    ts = campaign.START + np.repeat(np.arange(reading.shape[0]), 3) * DT
    zeros = np.zeros(len(ids), bool)

    for m in a.model or [None]:
        with Classifier.load(m) as clf:
            print(f"{m or 'shipped model'} (window {clf.window}):")
            mon = Monitor(clf, codec, MonitorConfig.of(**extra), residual, on_hop=_Printer(ch, a.t0, a.t1))
            mon.feed_arrays(ts, ids, data, np.full(len(ids), 8), zeros, zeros)
            print("  detections:", [(round(d.time - campaign.START, 2), d.channel, d.health.name)
                                    for d in mon.detections])
    return 0


class _Printer:
    """An ``on_hop`` that prints channel ``ch``'s line for each hop from ``t0`` to ``t1`` s into the flight.
    The model error and the latches it prints are the previous hop's, after its decision: what this hop
    began with (a fresh monitor's before the first)."""

    def __init__(self, ch: int, t0: float, t1: float) -> None:
        self.ch, self.t0, self.t1 = ch, t0, t1
        self.model_error = np.zeros(len(NAMES))
        self.latched: tuple[Health | None, ...] = (None,) * len(NAMES)

    def __call__(self, trace: HopTrace) -> None:
        hop, t, ch = trace.view, trace.time - campaign.START, self.ch
        if self.t0 <= t <= self.t1 and ch in hop.votes:
            cls, prob = hop.votes[ch]
            res = None if hop.residual is None else round(float(hop.residual[0][ch]), 1)
            print(f"  t {t:6.2f}  vote {cls} p {np.round(prob, 2)}  hop residual {res}  "
                  f"model error {self.model_error[ch]:.2f}  moving {sorted(NAMES[k] for k in hop.moving)}  "
                  f"latched {[NAMES[k] for k, v in enumerate(self.latched) if v is not None]}")
        self.model_error, self.latched = trace.model_error, trace.latched


if __name__ == "__main__":
    sys.exit(main())
