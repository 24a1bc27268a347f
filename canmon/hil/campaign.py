"""Detection campaign: many simulated flights with random faults, and fault-free flight hours.

Runs the monitor core (the same code `canmon monitor` and `canmon replay` run, with the shipped
model) over flights made by the project's engine, sensor and fault models and encoded to frames by
the project's codec, in fast simulated time on all cores. Reports what a test rig reports:
detection rate, isolation accuracy (confusion matrix), detection delay p50/p95 per class, false
alarms per hour, and detection rate and delay against fault size in noise sigmas. A fault too small
to be seen counts as missed, never excluded. ``canmon campaign`` is the command:

    canmon campaign                       # 1,008 faults + 10 fault-free hours -> docs/results.md
    canmon campaign --faults 84 --hours 0.5 --no-write   # a quick look

``make_cases`` draws the flights, ``batches`` groups equally long ones (batch i is seeded
seed * 1000 + i), ``flights`` simulates one batch through the vectorised engine
(``canmon.sim.engine.Engine``), ``run_batch`` sends each flight's readings through
``Codec.encode_sensor_batch`` to frames and ``Monitor.feed_arrays``, ``fly`` runs every batch on a
process pool, ``summarise`` and ``markdown`` make the report.
"""

from __future__ import annotations

import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import DT, NAMES
from canmon.confidence import proportion_lower, rate_upper
from canmon.health import CLASS_NAMES, FAULTS, FaultClass
from canmon.sim.faults import Fault, random_fault
from canmon.sim.simulation import random_flights

__all__ = ["CLEAN_FLIGHT_S", "FAULT_FLIGHT_S", "SECTION", "SNR_BINS", "START", "Case", "batches", "config_overrides",
           "flights", "fly", "make_cases", "markdown", "run_batch", "snr_of", "summarise"]

SECTION = "campaign"  # its marked section of docs/results.md (canmon.report)
SNR_BINS = ((0, 2), (2, 5), (5, 10), (10, np.inf))
FAULT_FLIGHT_S = 20.0
CLEAN_FLIGHT_S = 120.0
START = 1_000_000.0


@dataclass(frozen=True)
class Case:
    """One flight of the campaign: its number, simulator seed, length and fault (None: fault-free)."""

    flight: int
    seed: int
    duration_s: float
    fault: Fault | None


def flights(cases: list[Case], batch_seed: int, engine: str = "turboshaft") -> tuple[np.ndarray, np.ndarray]:
    """Readings (n, T, 9) and sigmas (n, 9) of a batch of equally long flights of ``engine``, faults applied."""
    return random_flights([c.seed for c in cases], cases[0].duration_s, batch_seed, [c.fault for c in cases],
                          engine=engine)


def snr_of(fault: Fault, reading: np.ndarray, sigma: np.ndarray) -> float:
    """Fault size over noise sigma, as the dataset defines it; drift at the 3 s delay target."""
    ch = NAMES.index(fault.channel)
    onset = int(round(fault.start_s / DT))
    before = float(np.median(reading[max(0, onset - 20) : onset, ch]))
    at = fault.start_s + (3.0 if fault.kind is FaultClass.drift else 0.5)
    return fault.size(at, before) / float(sigma[ch])


def run_batch(args: tuple[list[Case], int, str | None, float, int, dict[str, Any]]) -> list[dict[str, Any]]:
    """One batch through the monitor: (cases, batch seed, model bundle folder or ONNX file or None, hop,
    confirm, other monitor settings (``MonitorConfig.of``) with ``residual_model``: a residual model file,
    and ``engine``: the engine the flights are flown on) -> a record per flight."""
    cases, batch_seed, model, hop_s, confirm, extra = args
    extra = dict(extra)
    residual_path = extra.pop("residual_model", None)
    engine = extra.pop("engine", "turboshaft")
    from canmon.bundle import is_bundle, load_bundle
    from canmon.bus.codec import Codec
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor, MonitorConfig
    from canmon.redundancy.lever import CONTROL_LAW
    from canmon.redundancy.residual import ResidualModel

    codec = Codec()
    readings, sigmas = flights(cases, batch_seed, engine)
    out = []
    cnn: Path | None = Path(model) if model else None
    lever: Any = CONTROL_LAW
    if cnn is None or is_bundle(cnn):  # a bundle: its CNN, residual and lever models, its thresholds first
        bundle = load_bundle(cnn)
        cnn, lever = bundle.cnn, bundle.lever_model()
        residual_path = residual_path or bundle.residual
        extra = {**bundle.config_overrides(), **extra}
    config = MonitorConfig.of(hop_s=hop_s, confirm=confirm, **extra)
    residual = ResidualModel.load(residual_path) if config.residual else None
    with Classifier.load(cnn) as clf:
        for case, reading, sigma in zip(cases, readings, sigmas):
            ids, data = codec.encode_sensor_batch(reading)
            T = reading.shape[0]
            ts = START + np.repeat(np.arange(T), 3) * DT
            mon = Monitor(clf, codec, config, residual, lever=lever)
            step = 3 * 1000  # feed 10 s at a time
            zeros = np.zeros(len(ids), bool)
            dlc = np.full(len(ids), 8)
            t0 = time.perf_counter()
            for a in range(0, len(ids), step):
                sl = slice(a, a + step)
                mon.feed_arrays(ts[sl], ids[sl], data[sl], dlc[sl], zeros[sl], zeros[sl])
            cpu = time.perf_counter() - t0
            dets = [(d.time - START, d.channel, d.health.name) for d in mon.detections]
            rec = {"flight": case.flight, "duration_s": case.duration_s, "detections": dets, "monitor_s": cpu,
                   "mismatch": mon.decider.mismatch is not None}
            f = case.fault
            if f is not None:
                rec.update(channel=f.channel, fault=f.kind.name, onset_s=f.start_s, snr=snr_of(f, reading, sigma))
            out.append(rec)
    return out


def make_cases(n_faults: int, hours: float, seed: int) -> list[Case]:
    """``n_faults`` fault flights of 20 s (the classes in turn) and fault-free flights of 120 s for ``hours``."""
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


def fly(cases: list[Case], seed: int, *, workers: int, model: str | None = None, hop_s: float = 0.25,
        confirm: int = 2, batch: int = 48, extra: dict[str, Any] | None = None,
        progress: bool = False) -> list[dict[str, Any]]:
    """Every case through the monitor on ``workers`` processes, in ``batches`` of ``batch`` (batch i
    seeded seed * 1000 + i); the records batch by batch. ``extra``: see ``run_batch``; ``progress``:
    a count of the batches done on stderr."""
    groups = batches(cases, batch)
    jobs = [(g, seed * 1000 + i, model, hop_s, confirm, dict(extra or {})) for i, g in enumerate(groups)]
    records: list[dict[str, Any]] = []
    with ProcessPoolExecutor(workers) as pool:
        for i, res in enumerate(pool.map(run_batch, jobs)):
            records += res
            if progress:
                print(f"\r{i + 1}/{len(jobs)} batches", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    return records


def summarise(records: list[dict]) -> dict:
    """The campaign's figures from its records (``fly``): detection, isolation, delays, false alarms, SNR bins."""
    faults = [r for r in records if "fault" in r]
    clean = [r for r in records if "fault" not in r]
    k = len(CLASS_NAMES)
    confusion = np.zeros((k, k + 1), dtype=int)  # last column: missed
    per_class: dict[str, dict] = {}
    false_alarms_fault_flights = 0
    delays: dict[str, list[float]] = {c.name: [] for c in FAULTS}
    detected_any = 0
    snr_table: dict[str, list[list[Any]]] = {c.name: [[0, 0, []] for _ in SNR_BINS] for c in FAULTS}  # n, found, delays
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
        # what the counts show at 95 % confidence (canmon.confidence)
        "false_alarms_per_hour_upper": rate_upper(fa_clean, hours_clean),
        "detection_rate_lower": proportion_lower(detected_any, total),
        "false_alarms_in_fault_flights": false_alarms_fault_flights,
        "per_class": per_class, "confusion": confusion.tolist(),
        "snr": {c: [{"bin": f"{lo}-{hi}", "n": n, "detected": d,
                     "p50": float(np.percentile(ds, 50)) if ds else None,
                     "p95": float(np.percentile(ds, 95)) if ds else None} for (lo, hi), (n, d, ds) in zip(SNR_BINS, v)]
                for c, v in snr_table.items()},
        "x_realtime": flight_hours * 3600 / monitor_s if monitor_s else None,
    }


def _upper(s: dict) -> str:
    u = s.get("false_alarms_per_hour_upper")  # summaries written before the bounds have none
    return f"; at most {u:.2g}/h at 95 %" if u is not None and math.isfinite(u) else ""


def _lower(s: dict) -> str:
    lo = s.get("detection_rate_lower")
    return f"; at least {100 * lo:.1f} % at 95 %" if lo is not None else ""


def markdown(s: dict, meta: dict) -> str:
    """The docs/results.md section: ``summarise``'s figures; ``meta``: config, machine, wall_s, workers, command."""
    flights = meta.get("flights", "random flight condition 0-6 km / Mach 0-0.6, noise 0.2-1 % of range, "
                                  "aggressive lever steps and ramps")
    L = [f"## {meta.get('title', 'Detection campaign (canmon campaign)')}", "",
         f"{s['faults']} random faults (one per 20 s flight, onset 6-10 s, channel, size, slope and frequency "
         f"drawn from the fault table; {flights}) and {s['fault_free_hours']:.1f} fault-free flight hours. "
         f"Monitor: {meta['config']}. Machine: {meta['machine']}; {meta['wall_s']:.0f} s wall on "
         f"{meta['workers']} process{'es' if meta['workers'] != 1 else ''}. Command: `{meta['command']}`.", "",
         "| metric | result | target |", "|---|---|---|",
         f"| detection rate | {100 * s['detection_rate']:.2f} % ({s['detected']}/{s['faults']}{_lower(s)}) "
         "| >= 99.5 % |",
         f"| isolation accuracy (of detected) | {100 * s['isolation_accuracy']:.2f} % | >= 99 % |",
         f"| false alarms, fault-free | {s['false_alarms_fault_free']} in {s['fault_free_hours']:.1f} h "
         f"({s['false_alarms_per_hour']:.2f}/h{_upper(s)}) | 0 in 10 h |",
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


def config_overrides(pairs: list[str]) -> dict[str, object]:
    """--set KEY=VALUE pairs -> monitor settings for ``MonitorConfig.of`` (a value with a '.' a float, else an int)."""
    return {k: float(v) if "." in v else int(v) for k, v in (kv.split("=", 1) for kv in pairs)}

