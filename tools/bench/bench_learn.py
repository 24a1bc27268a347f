"""``canmon learn`` end to end: healthy logs of an engine -> a bundle -> its campaign, timed.

    python tools/bench/bench_learn.py --engine turbofan --hours 2 --seed 958221 --out build/learn-turbofan
    python tools/bench/bench_learn.py --engine turbofan --hours 2 --seed 958221 --out build/learn-turbofan \\
        --evaluate --eval-seed 855819 --eval-faults 504 --eval-hours 10      # the judged evaluation
    python tools/bench/bench_learn.py --engine turboshaft --hours 2 --seed 26453 --out build/learn-turboshaft \\
        --evaluate --eval-seed 395549

1. Healthy logs: ``--hours`` of fault-free flights of ``--engine`` (``canmon.sim.simulation.random_flights``:
   each 10 min flight its own flight condition within the engine's envelope, its own sensor noise,
   aggressive lever steps and ramps), encoded by canmon's codec (E2E CRC and counters, as the emulator
   sends them) and written as candump logs, one a flight.
2. ``canmon learn LOGS --out OUT/bundle``, timed (its budget: 2 h of logs in <= 20 min on 2 cores).
3. With ``--evaluate``: ``canmon campaign --engine ENGINE --model OUT/bundle --seed EVAL_SEED``, the
   learned bundle on flights it never saw (and the shipped bundle on the same flights for the
   comparison), written to OUT/evaluation.json.
The seeds in the examples are docs/evaluation.md's held-out ones.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np

from canmon.bus.codec import Codec
from canmon.bus.logs import open_writer
from canmon.channels import DT
from canmon.confidence import rate_upper
from canmon.learn.fit import LearnConfig, learn
from canmon.perf import machine
from canmon.sim.simulation import random_flights

FLIGHT_S = 600.0
START = 1_700_000_000.0


def write_logs(engine: str, hours: float, seed: int, folder: Path) -> list[Path]:
    """``hours`` of healthy flights of ``engine`` as candump logs of FLIGHT_S each; -> their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    n = max(1, int(round(hours * 3600 / FLIGHT_S)))
    codec = Codec()
    paths = []
    for i in range(n):
        readings, _ = random_flights([seed * 1000 + i], FLIGHT_S, seed + i, engine=engine)
        ids, data = codec.encode_sensor_batch(readings[0])
        ts = START + i * 10_000.0 + np.repeat(np.arange(readings.shape[1]), 3) * DT
        path = folder / f"{engine}-{seed}-{i:02d}.log"
        with open_writer(path) as w:
            w.write_messages(can.Message(timestamp=float(t), arbitration_id=int(a), data=bytes(d),
                                         is_extended_id=False, channel="can0") for t, a, d in zip(ts, ids, data))
        paths.append(path)
    return paths


def campaign(engine: str, model: Path | None, seed: int, faults: int, hours: float, out: Path) -> dict:
    """``canmon campaign`` as a user runs it; -> its summary."""
    cmd = [sys.executable, "-m", "canmon", "campaign", "--engine", engine, "--seed", str(seed), "--faults",
           str(faults), "--hours", f"{hours:g}", "--no-write", "--json", str(out)]
    if model is not None:
        cmd += ["--model", str(model)]
    subprocess.run(cmd + ["--workers", str(os.cpu_count() or 1)], check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())["summary"] if out.exists() else {}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--engine", choices=("turboshaft", "turbofan"), default="turbofan")
    p.add_argument("--hours", type=float, default=2.0, help="hours of healthy logs learn is given")
    p.add_argument("--seed", type=int, default=958221, help="the logs' seed (docs/evaluation.md)")
    p.add_argument("--out", type=Path, default=Path("build/learn"))
    p.add_argument("--learn-seed", type=int, default=0)
    p.add_argument("--evaluate", action="store_true", help="then the campaign of the learned and the shipped bundle")
    p.add_argument("--eval-seed", type=int, default=855819)
    p.add_argument("--eval-faults", type=int, default=504)
    p.add_argument("--eval-hours", type=float, default=10.0)
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    logs = write_logs(a.engine, a.hours, a.seed, a.out / "logs")
    made = time.perf_counter() - t0
    log(f"wrote {len(logs)} logs of {FLIGHT_S:g} s ({a.engine}, seed {a.seed}) in {made:.0f} s")
    result = learn(logs, a.out / "bundle", LearnConfig(seed=a.learn_seed), say=log)
    doc = {"machine": machine(), "engine": a.engine, "hours": a.hours, "seed": a.seed, "learn_s": result.seconds,
           "stages": result.stages, "validation": result.validation["campaign"]}
    if a.evaluate:
        doc["eval_seed"], doc["eval_hours"] = a.eval_seed, a.eval_hours
        doc["learned"] = campaign(a.engine, a.out / "bundle", a.eval_seed, a.eval_faults, a.eval_hours,
                                  a.out / "campaign-learned.json")
        doc["shipped"] = campaign(a.engine, None, a.eval_seed, a.eval_faults, a.eval_hours,
                                  a.out / "campaign-shipped.json")
        for name in ("learned", "shipped"):
            s = doc[name]
            log(f"{name} bundle on {a.eval_faults} faults and {a.eval_hours:g} fault-free hours "
                  f"(seed {a.eval_seed}): "
                  f"detection {100 * s['detection_rate']:.2f} %, isolation {100 * s['isolation_accuracy']:.2f} %, "
                  f"{s['false_alarms_fault_free']} false alarms fault-free, {s['false_alarms_in_fault_flights']} in "
                  f"fault flights; delay p95 " + ", ".join(f"{c} {v['delay_p95']:.2f} s"
                                                          for c, v in s["per_class"].items()))
    (a.out / "evaluation.json").write_text(json.dumps(doc, indent=1, default=float))
    log(f"learn took {result.seconds / 60:.1f} min on {machine()} (budget 20 min); wrote {a.out / 'evaluation.json'}")
    print("\n".join(table(doc)))
    return 0


def log(line: str) -> None:
    """Progress, on stderr: stdout is the table (make bench keeps it)."""
    print(line, file=sys.stderr, flush=True)


def table(doc: dict) -> list[str]:
    """The markdown table of one run: learn's time by stage, its validation, the campaigns."""
    v = doc["validation"]
    lines = [f"`canmon learn` on {doc['hours']:g} h of healthy {doc['engine']} logs (seed {doc['seed']}): "
             f"{doc['learn_s'] / 60:.1f} min (budget 20 min) on {doc['machine']}.", "",
             "| stage | s |", "|---|---:|"]
    lines += [f"| {k} | {s:.0f} |" for k, s in doc["stages"].items()]
    lines += ["", "| | detection | isolation | false alarms | fault-free hours |", "|---|---:|---:|---:|---:|",
              f"| learn's validation (held-out blocks) | {v['detected']}/{v['faults']} | "
              f"{100 * v['isolation_accuracy']:.1f} % | {v['false_alarms_fault_free']} "
              f"(+{v['false_alarms_in_fault_flights']} in fault flights; at most "
              f"{rate_upper(v['false_alarms_fault_free'], v['fault_free_hours']):.1f}/h at 95 %) | "
              f"{v['fault_free_hours']:.2f} |"]
    for name in ("learned", "shipped"):
        if name in doc:
            s = doc[name]
            lines.append(f"| {name} bundle, campaign seed {doc['eval_seed']} | {100 * s['detection_rate']:.2f} % | "
                         f"{100 * s['isolation_accuracy']:.2f} % | {s['false_alarms_fault_free']} "
                         f"(+{s['false_alarms_in_fault_flights']} in fault flights) | {doc['eval_hours']:g} |")
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
