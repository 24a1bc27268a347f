"""Where the shipped model errs on the large test set: by channel, and on the rails.

The model's target is >= 99.5 % for every class on windows with SNR >= 5. This script shows where the
errors that miss it come from: the lever (PLA), whose reading leads the engine, so that a lever ramp
and a sensor drift look alike until the engine fails to follow; and biases that pushed the reading
onto a rail, where a bias and a short or open circuit are the same reading (the fault table: short
circuit = reading close to the low rail). Writes its section of docs/results.md.

    python tools/studies/model_errors.py            # ~2 min: simulates the large test set (seed 3000)
    python tools/studies/model_errors.py --no-write
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from canmon.channels import DT, NAMES  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.health import CLASS_NAMES, FaultClass  # noqa: E402
from canmon.monitor import MonitorConfig, rail_band  # noqa: E402
from canmon.paths import ROOT  # noqa: E402
from canmon.report import write_section  # noqa: E402
from canmon.sim.dataset import Dataset  # noqa: E402
from canmon.studies import LAST, lever_moving, predict  # noqa: E402
from canmon.train.data import TEST_SEED, large_test  # noqa: E402

PLA = NAMES.index("PLA")


def on_rail(ds: Dataset) -> np.ndarray:
    """Windows whose last hop sits in the monitor's short- or open-circuit band (its range check)."""
    cfg = MonitorConfig()
    hop = round(cfg.hop_s / DT)
    return rail_band(ds.x[:, -hop:], ds.channel.astype(int), cfg) >= 0


def classify(ds: Dataset, model: Path | None) -> np.ndarray:
    return predict(ds, model)[0]


def markdown(ds: Dataset, pred: np.ndarray, model: str) -> str:
    sel = (ds.label == FaultClass.normal) | (ds.snr >= 5)
    lever = ds.channel == PLA
    rail = on_rail(ds)
    L = ["## Where the model errs (tools/studies/model_errors.py)", "",
         f"Production model `{model}` on the large test set ({len(ds)} windows, seed {ds.seed}), "
         "fault windows with SNR >= 5 and all normal windows, as in the target. 'On a rail': the window's "
         "last 0.25 s sits in the monitor's short/open-circuit band (below 6.5 % or above 95.5 % of the "
         "range), where the fault table's short or open circuit and a large bias read the same.", "",
         "| class | windows | accuracy | errors | of them PLA | of them on a rail | accuracy without PLA "
         "| accuracy without PLA and rail windows |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for c in FaultClass:
        m = sel & (ds.label == c)
        wrong = m & (pred != c)
        rest = m & ~lever
        rest2 = rest & ~rail
        L.append(f"| {c.name} | {m.sum()} | {100 * (1 - wrong.sum() / m.sum()):.2f} % | {wrong.sum()} | "
                 f"{(wrong & lever).sum()} | {(wrong & rail).sum()} | "
                 f"{100 * (1 - (wrong & rest).sum() / max(1, rest.sum())):.2f} % | "
                 f"{100 * (1 - (wrong & rest2).sum() / max(1, rest2.sum())):.2f} % |")
    L += ["", "The largest confusions (true -> found, channel: windows):", ""]
    wrong = sel & (pred != ds.label)
    keys, counts = np.unique(np.stack([ds.label[wrong], pred[wrong], ds.channel[wrong]], axis=1), axis=0,
                             return_counts=True)
    for i in np.argsort(-counts)[:8]:
        t, f, ch = keys[i]
        L.append(f"- {CLASS_NAMES[t]} -> {CLASS_NAMES[f]}, {NAMES[ch]}: {counts[i]}")
    L.append("")
    if ds.residual is not None:
        L += lever_table(ds, pred, sel)
    return "\n".join(L)


def lever_table(ds: Dataset, pred: np.ndarray, sel: np.ndarray) -> list[str]:
    """The lever's normal and drift windows by the lever residual (canmon.redundancy.lever) they end with."""
    res = np.abs(ds.residual[:, -LAST:].mean(axis=1))  # type: ignore[index]
    moving = lever_moving(ds.x)
    lever = sel & (ds.channel == PLA)
    normal, drift = lever & (ds.label == FaultClass.normal), lever & (ds.label == FaultClass.drift)
    rows = [("normal, the lever still (moves < 2 % of R)", normal & ~moving),
            ("normal, the lever moving", normal & moving),
            ("drift, found", drift & (pred == FaultClass.drift)),
            ("drift, missed", drift & (pred != FaultClass.drift))]
    L = ["### The lever's windows and their lever residual", "",
         f"The size of the mean lever residual over the window's last {LAST / 100:.2f} s (`canmon.redundancy.lever`, "
         "units of PLA's range R) of the PLA windows above. A lever drift's first second shows there only "
         "through the "
         "engine's reply; the lever model's own error during a lever move is what it has to exceed. "
         "'No residual': windows without one over those samples (their run's fault is on NL or T1, which the "
         "monitor leaves out, and the lever's model needs both).", "",
         "| PLA windows | windows | errors | no residual | p50 | p90 | p99 | max |",
         "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name, m in rows:
        known = m & np.isfinite(res)
        q = np.percentile(res[known], [50, 90, 99, 100]) if known.any() else [np.nan] * 4
        L.append(f"| {name} | {m.sum()} | {(m & (pred != ds.label)).sum()} | {(m & ~np.isfinite(res)).sum()} | "
                 + " | ".join(f"{v:.4f}" for v in q) + " |")
    L.append("")
    return L


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", type=Path, help="model file (default: the shipped one)")
    p.add_argument("--data", type=Path, help="a saved large test set (.npz) instead of simulating it")
    p.add_argument("--no-write", action="store_true", help="print only; do not touch docs/")
    a = p.parse_args(argv)
    if a.data:
        ds = Dataset.load(a.data)
    else:  # at the model's own window length
        with Classifier.load(a.model) as clf:
            ds = large_test(window=clf.window)
    if ds.seed != TEST_SEED:
        print(f"note: {a.data} has seed {ds.seed}, not the large test's {TEST_SEED}", file=sys.stderr)
    pred = classify(ds, a.model)
    text = markdown(ds, pred, a.model.name if a.model else "models/canmon-production-int8.onnx")
    print(text)
    if not a.no_write:
        write_section(ROOT / "docs" / "results.md", "model-errors", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
