"""Does learn's own validation foretell a learned bundle's false alarms in service?

    python tools/studies/validation_study.py build/held-turboshaft build/third-turbofan ...

Each folder is one ``tools/bench/bench_learn.py --evaluate`` run: the logs learn was given (``logs/``),
the bundle it wrote (``bundle/``) and the campaign's figures (``evaluation.json``). For each, learn's split
is made again from the logs (``canmon.learn.fit.split_blocks``, the bundle's own config and seed), its
calibration and validation flights are replayed fault-free through the bundle with every hop's
evidence kept, and three things are set side by side: the false alarms counted there, the false
alarms an hour the evidence's tail foretells (the excursions that would stay over the bundle's need
for ``confirm_slow`` hops, extrapolated by declustered peaks over threshold, as the calibration sets
the thresholds), and the false alarms an hour the campaign found in 10 fault-free hours.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import NAMES
from canmon.learn.calibrate import MIN_PEAKS, cluster_maxima, kept_ratios, tail_excesses
from canmon.learn.campaign import fly_recorded, recorded_cases
from canmon.learn.fit import LearnConfig, block_arrays, split_blocks
from canmon.learn.recordings import read_recordings
from canmon.learn.screening import screen
from canmon.monitor.config import MonitorConfig


def expected_alarms(traces: Sequence[np.ndarray], hours: float, cfg: MonitorConfig) -> dict[str, float]:
    """Per channel, the excursions an hour that would stay over the need (the traces' model errors carry
    the bundle's ``tail_scale``) for ``confirm_slow`` hops: from the tail where alarms are too rare to
    count, else counted."""
    stats = kept_ratios(traces, cfg)
    need = cfg.thresholds.residual_tail
    rates = {}
    for c, name in enumerate(NAMES):
        cols = [st[:, c][np.isfinite(st[:, c])] for st in stats]
        if not cols:
            continue
        u, peaks = tail_excesses(cols, cfg.confirm_slow)
        if need > u and len(peaks) >= MIN_PEAKS and peaks.mean() > 0:
            rates[name] = len(peaks) / hours * float(np.exp(-(need - u) / peaks.mean()))
        else:
            rates[name] = sum(len(cluster_maxima(col, need, cfg.confirm_slow)) for col in cols) / hours
    return rates


def study(folder: Path) -> dict[str, Any]:
    doc = json.loads((folder / "bundle" / "bundle.json").read_text())
    cfg = LearnConfig(**doc["fit"]["config"])
    screened = screen(read_recordings(sorted(str(p) for p in (folder / "logs").glob("*.log"))))
    _, cal_b, val_b, _ = split_blocks(screened, cfg)
    out: dict[str, Any] = {"folder": folder.name}
    for name, blocks in (("calibration", cal_b), ("validation", val_b)):
        segs, sig = block_arrays(screened, blocks)
        cases = recorded_cases([len(s) for s in segs], 0, None, cfg.seed + 9)
        recs = fly_recorded(cases, segs, sig, folder / "bundle", workers=2, seed=cfg.seed + 9, traces=True)
        hours = sum(r["duration_s"] for r in recs) / 3600
        rates = expected_alarms([r["traces"] for r in recs], hours, MonitorConfig())
        out[name] = {"hours": hours, "counted": sum(len(r["detections"]) for r in recs),
                     "foretold_per_hour": sum(rates.values())}
    ev = json.loads((folder / "evaluation.json").read_text())["learned"]
    out["campaign_per_hour"] = ev["false_alarms_fault_free"] / ev["fault_free_hours"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", type=Path, help="bench_learn.py --evaluate output folders")
    a = p.parse_args(argv)
    print("| run | calibration: counted in h, foretold /h | validation: counted in h, foretold /h | campaign /h |")
    print("|---|---|---|---:|")
    for f in a.folders:
        t0 = time.perf_counter()
        r = study(f)
        c, v = r["calibration"], r["validation"]
        print(f"| {r['folder']} | {c['counted']} in {c['hours']:.2f} h, {c['foretold_per_hour']:.3g} | "
              f"{v['counted']} in {v['hours']:.2f} h, {v['foretold_per_hour']:.3g} | {r['campaign_per_hour']:.1f} |"
              f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
