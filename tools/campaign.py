"""Detection campaign: many simulated flights with random faults, and fault-free flight hours.

Runs the monitor core (the same code `canmon monitor` and `canmon replay` run, with the shipped
model) over flights made by the project's engine, sensor and fault models and encoded to frames by
the project's codec, in fast simulated time on all cores. Reports what a test rig reports:
detection rate, isolation accuracy (confusion matrix), detection delay p50/p95 per class, false
alarms per hour, and detection rate and delay against fault size in noise sigmas. A fault too small
to be seen counts as missed, never excluded.

    python tools/campaign.py                       # 1,008 faults + 10 fault-free hours -> docs/results.md
    python tools/campaign.py --faults 84 --hours 0.5 --no-write   # a quick look

Flights are generated in batches through the vectorised engine (``canmon.sim.engine.Engine``), then each
flight's readings go through ``Codec.encode_sensor_batch`` to frames and ``Monitor.feed_arrays``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from canmon.channels import DT, NAMES  # noqa: E402
from canmon.health import CLASS_NAMES, FAULTS, FaultClass  # noqa: E402
from canmon.report import write_section  # noqa: E402
from canmon.sim.faults import Fault, random_fault  # noqa: E402
from canmon.sim.simulation import random_flights  # noqa: E402

SNR_BINS = ((0, 2), (2, 5), (5, 10), (10, np.inf))
FAULT_FLIGHT_S = 20.0
CLEAN_FLIGHT_S = 120.0
START = 1_000_000.0


@dataclass(frozen=True)
class Case:
    flight: int
    seed: int
    duration_s: float
    fault: Fault | None


def _flights(cases: list[Case], batch_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Readings (n, T, 9) and sigmas (n, 9) of a batch of equally long flights, faults applied."""
    return random_flights([c.seed for c in cases], cases[0].duration_s, batch_seed, [c.fault for c in cases])


def _snr(fault: Fault, reading: np.ndarray, sigma: np.ndarray) -> float:
    """Fault size over noise sigma, as the dataset defines it; drift at the 3 s delay target."""
    ch = NAMES.index(fault.channel)
    onset = int(round(fault.start_s / DT))
    before = float(np.median(reading[max(0, onset - 20) : onset, ch]))
    at = fault.start_s + (3.0 if fault.kind is FaultClass.drift else 0.5)
    return fault.size(at, before) / float(sigma[ch])


def run_batch(args: tuple[list[Case], int, str | None, float, int, dict]) -> list[dict]:
    cases, batch_seed, model, hop_s, confirm, extra = args
    extra = dict(extra)
    residual_path = extra.pop("residual_model", None)
    from canmon.bus.codec import Codec
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor, MonitorConfig
    from canmon.redundancy.residual import ResidualModel

    codec = Codec()
    readings, sigmas = _flights(cases, batch_seed)
    out = []
    config = MonitorConfig(hop_s=hop_s, confirm=confirm, **extra)
    residual = ResidualModel.load(residual_path) if config.residual else None
    with Classifier.load(Path(model) if model else None) as clf:
        for case, reading, sigma in zip(cases, readings, sigmas):
            ids, data = codec.encode_sensor_batch(reading)
            T = reading.shape[0]
            ts = START + np.repeat(np.arange(T), 3) * DT
            mon = Monitor(clf, codec, config, residual)
            step = 3 * 1000  # feed 10 s at a time
            zeros = np.zeros(len(ids), bool)
            dlc = np.full(len(ids), 8)
            t0 = time.perf_counter()
            for a in range(0, len(ids), step):
                sl = slice(a, a + step)
                mon.feed_arrays(ts[sl], ids[sl], data[sl], dlc[sl], zeros[sl], zeros[sl])
            cpu = time.perf_counter() - t0
            dets = [(d.time - START, d.channel, d.health.name) for d in mon.detections]
            rec = {"flight": case.flight, "duration_s": case.duration_s, "detections": dets, "monitor_s": cpu}
            f = case.fault
            if f is not None:
                rec.update(channel=f.channel, fault=f.kind.name, onset_s=f.start_s, snr=_snr(f, reading, sigma))
            out.append(rec)
    return out


def make_cases(n_faults: int, hours: float, seed: int) -> list[Case]:
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n_faults):
        kind = FAULTS[i % len(FAULTS)]
        ch = NAMES[int(rng.integers(len(NAMES)))]
        onset = float(np.round(rng.uniform(6.0, 10.0), 2))
        cases.append(Case(i, int(rng.integers(2**31)), FAULT_FLIGHT_S, random_fault(kind, ch, onset, rng)))
    n_clean = int(np.ceil(hours * 3600 / CLEAN_FLIGHT_S))
    for j in range(n_clean):
        cases.append(Case(n_faults + j, int(rng.integers(2**31)), CLEAN_FLIGHT_S, None))
    return cases


def batches(cases: list[Case], size: int = 48) -> list[list[Case]]:
    """The cases in batches of equally long flights, simulated together; batch i is seeded seed * 1000 + i."""
    groups: list[list[Case]] = []
    for dur in sorted({c.duration_s for c in cases}):
        same = [c for c in cases if c.duration_s == dur]
        groups += [same[i : i + size] for i in range(0, len(same), size)]
    return groups


def summarise(records: list[dict]) -> dict:
    faults = [r for r in records if "fault" in r]
    clean = [r for r in records if "fault" not in r]
    k = len(CLASS_NAMES)
    confusion = np.zeros((k, k + 1), dtype=int)  # last column: missed
    per_class: dict[str, dict] = {}
    false_alarms_fault_flights = 0
    delays: dict[str, list[float]] = {c.name: [] for c in FAULTS}
    detected_any = 0
    snr_table = {c.name: [[0, 0, []] for _ in SNR_BINS] for c in FAULTS}
    for r in faults:
        truth = CLASS_NAMES.index(r["fault"])
        on_ch = [d for d in r["detections"] if d[1] == r["channel"] and d[0] >= r["onset_s"]]
        false_alarms_fault_flights += sum(1 for d in r["detections"] if d[1] != r["channel"] or d[0] < r["onset_s"])
        b = next(i for i, (lo, hi) in enumerate(SNR_BINS) if lo <= r["snr"] < hi)
        cell = snr_table[r["fault"]][b]
        cell[0] += 1
        if on_ch:
            detected_any += 1
            t, _, found = on_ch[0]
            confusion[truth, CLASS_NAMES.index(found)] += 1
            delays[r["fault"]].append(t - r["onset_s"])
            cell[1] += 1
            cell[2].append(t - r["onset_s"])
        else:
            confusion[truth, k] += 1
    hours_clean = sum(r["duration_s"] for r in clean) / 3600
    fa_clean = sum(len(r["detections"]) for r in clean)
    for c in FAULTS:
        row = confusion[int(c)]
        n = int(row.sum())
        d = np.array(delays[c.name]) if delays[c.name] else np.array([np.nan])
        per_class[c.name] = {
            "faults": n, "detected": int(n - row[k]), "correct": int(row[int(c)]),
            "detection_rate": (n - row[k]) / n if n else float("nan"),
            "isolation": row[int(c)] / max(1, n - row[k]),
            "delay_p50": float(np.nanpercentile(d, 50)), "delay_p95": float(np.nanpercentile(d, 95)),
        }
    total = len(faults)
    correct = int(sum(confusion[int(c), int(c)] for c in FAULTS))
    flight_hours = sum(r["duration_s"] for r in records) / 3600
    monitor_s = sum(r["monitor_s"] for r in records)
    return {
        "faults": total, "detected": detected_any, "detection_rate": detected_any / max(1, total),
        "isolation_accuracy": correct / max(1, detected_any), "correct": correct,
        "fault_free_hours": hours_clean, "false_alarms_fault_free": fa_clean,
        "false_alarms_per_hour": fa_clean / hours_clean if hours_clean else float("nan"),
        "false_alarms_in_fault_flights": false_alarms_fault_flights,
        "per_class": per_class, "confusion": confusion.tolist(),
        "snr": {c: [{"bin": f"{lo}-{hi}", "n": n, "detected": d,
                     "p50": float(np.percentile(ds, 50)) if ds else None,
                     "p95": float(np.percentile(ds, 95)) if ds else None} for (lo, hi), (n, d, ds) in zip(SNR_BINS, v)]
                for c, v in snr_table.items()},
        "x_realtime": flight_hours * 3600 / monitor_s if monitor_s else None,
    }


def markdown(s: dict, meta: dict) -> str:
    L = ["## Detection campaign (tools/campaign.py)", "",
         f"{s['faults']} random faults (one per 20 s flight, onset 6-10 s, channel, size, slope and frequency "
         f"drawn from the fault table; random flight condition 0-6 km / Mach 0-0.6, noise 0.2-1 % of range, "
         f"aggressive lever steps and ramps) and {s['fault_free_hours']:.1f} fault-free flight hours (nine channels). "
         f"Monitor: {meta['config']}. Machine: {meta['machine']}; {meta['wall_s']:.0f} s wall on "
         f"{meta['workers']} process{'es' if meta['workers'] != 1 else ''}. Command: `{meta['command']}`.", "",
         "| metric | result | target |", "|---|---|---|",
         f"| detection rate | {100 * s['detection_rate']:.2f} % ({s['detected']}/{s['faults']}) | >= 99.5 % |",
         f"| isolation accuracy (of detected) | {100 * s['isolation_accuracy']:.2f} % | >= 99 % |",
         f"| false alarms, fault-free | {s['false_alarms_fault_free']} in {s['fault_free_hours']:.1f} h "
         f"({s['false_alarms_per_hour']:.2f}/h) | 0 in 10 h |",
         "| false alarms in fault flights (other channel, or before onset) | "
         f"{s['false_alarms_in_fault_flights']} | 0 |",
         "", "| class | faults | detected | correct class | delay p50 (s) | delay p95 (s) | p95 target |",
         "|---|---|---|---|---|---|---|"]
    target = {"short_circuit": 0.5, "open_circuit": 0.5, "spike": 0.5, "bias": 1.5, "periodic_disturbance": 1.5,
              "drift": 3.0}
    for c, v in s["per_class"].items():
        L.append(f"| {c} | {v['faults']} | {100 * v['detection_rate']:.1f} % | {100 * v['isolation']:.1f} % | "
                 f"{v['delay_p50']:.2f} | {v['delay_p95']:.2f} | <= {target[c]} |")
    L += ["", "Confusion (rows: injected; columns: first class confirmed on that channel, or missed):", "",
          "| injected \\ found | " + " | ".join(CLASS_NAMES) + " | missed |",
          "|---|" + "---|" * (len(CLASS_NAMES) + 1)]
    for c in FAULTS:
        L.append(f"| {c.name} | " + " | ".join(str(x) for x in s["confusion"][int(c)]) + " |")
    L += ["", "Detection rate (and delay p50 / p95) against fault size in noise sigmas (the model's SNR bins; drift "
          "sized at its offset 3 s after onset, short/open circuit by the step to the rail):", "",
          "| class | " + " | ".join(f"SNR {b[0]}-{b[1]}" for b in SNR_BINS) + " |",
          "|---|" + "---|" * len(SNR_BINS)]
    for c, bins in s["snr"].items():
        cells = [("-" if b["n"] == 0 else f"{b['detected']}/{b['n']}"
                  + (f" ({b['p50']:.2f} / {b['p95']:.2f} s)" if b.get("p95") is not None
                     else f" ({b['p50']:.2f} s)" if b["p50"] is not None else "")) for b in bins]
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L.append("")
    return "\n".join(L)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _figures_args(argv: list[str]) -> list[str]:
    """The arguments that make the figures: without ``--records PATH`` (a side output)."""
    out, skip = [], False
    for arg in argv:
        if skip or arg.startswith("--records="):
            skip = False
            continue
        skip = arg == "--records"
        if not skip:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--faults", type=int, default=1008)
    p.add_argument("--hours", type=float, default=10.0)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--model", help="model file (default: the shipped one)")
    p.add_argument("--residual", help="residual model file (default: the shipped one; --set residual=0: none)")
    p.add_argument("--hop", type=float, default=0.25)
    p.add_argument("--confirm", type=int, default=2)
    p.add_argument("--batch", type=int, default=48, help="flights simulated together")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="another MonitorConfig field, e.g. --set transient_channels=3 (repeatable)")
    p.add_argument("--json", type=Path, default=ROOT / "docs" / "campaign.json")
    p.add_argument("--no-write", action="store_true", help="print only; do not touch docs/")
    p.add_argument("--records", type=Path, help="also write each flight's record (fault, SNR, detections), JSON lines")
    p.add_argument("--render", action="store_true", help="rewrite the docs/results.md section from --json only")
    a = p.parse_args(argv)
    if a.render:
        saved = json.loads(a.json.read_text())
        write_section(ROOT / "docs" / "results.md", "campaign", markdown(saved["summary"], saved["meta"]))
        return 0
    cases = make_cases(a.faults, a.hours, a.seed)
    groups = batches(cases, a.batch)
    extra = config_overrides(a.set)
    if a.residual:
        extra["residual_model"] = a.residual
    jobs = [(g, a.seed * 1000 + i, a.model, a.hop, a.confirm, extra) for i, g in enumerate(groups)]
    t0 = time.perf_counter()
    records: list[dict] = []
    with ProcessPoolExecutor(a.workers) as pool:
        for i, res in enumerate(pool.map(run_batch, jobs)):
            records += res
            print(f"\r{i + 1}/{len(jobs)} batches", end="", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    print(file=sys.stderr)
    s = summarise(records)
    if a.records:
        a.records.write_text("".join(json.dumps(r) + "\n" for r in records))
    meta = {"machine": f"{cpu_model()}, {os.cpu_count()} cores", "workers": a.workers, "wall_s": wall,
            "command": " ".join(["python tools/campaign.py", *_figures_args(sys.argv[1:] if argv is None else argv)]),
            "config": f"hop {a.hop} s, confirm {a.confirm} hops" + "".join(f", {k} {v}" for k, v in extra.items())}
    text = markdown(s, meta)
    print(text)
    if not a.no_write:
        a.json.write_text(json.dumps({"summary": s, "meta": meta}, indent=1, default=str))
        write_section(ROOT / "docs" / "results.md", "campaign", text)
    return 0


def config_overrides(pairs: list[str]) -> dict[str, object]:
    """--set KEY=VALUE pairs -> MonitorConfig fields (a value with a '.' a float, else an int)."""
    return {k: float(v) if "." in v else int(v) for k, v in (kv.split("=", 1) for kv in pairs)}


if __name__ == "__main__":
    sys.exit(main())
