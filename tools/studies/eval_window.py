"""Choose the window length W by measurement: train the production model briefly at W = 128, 256
and 512 on the same kind of data, score it on a test set of its own seed, time features + ONNX
for a batch of 9 on one thread. Writes docs/figures/window_study.json (``canmon evaluate`` puts
it into docs/results.md).

    python tools/studies/eval_window.py [--per-class 2000] [--epochs 12]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from canmon.health import CLASS_NAMES
from canmon.paths import ROOT
from canmon.perf import median_ms
from canmon.sim.dataset import simulate_windows
from canmon.train import export as ex
from canmon.train.data import Splits, features
from canmon.train.fit import TrainConfig, fit, predict_logits
from canmon.train.metrics import Scores

SEEDS = {"train": 11, "val": 12, "test": 13}


def choose(rows: list[dict], budget_ms: float = 1.0, margin: float = 0.005) -> tuple[int, str]:
    """The most accurate W within the latency budget; 256 (the monitor's default) unless that W beats
    it by at least ``margin`` overall (smaller differences are within the spread of short trainings)."""
    fast = [r for r in rows if r["b9_ms"] <= budget_ms] or rows
    best = max(fast, key=lambda r: r["overall"])
    at256 = next((r for r in rows if r["window"] == 256), best)
    slow = [
        f"W={r['window']} ({r['overall'] * 100:.2f} %, {r['b9_ms']:.2f} ms)" for r in rows if r not in fast
    ]
    why = (
        f"Rule: the most accurate W whose batch of 9 (features + ONNX) fits the {budget_ms:g} ms budget, and "
        f"W = 256 unless that W beats it by >= {margin:.1%} overall. "
    )
    if slow:
        why += f"Over the budget: {', '.join(slow)}; a longer window also delays detection. "
    if best["overall"] - at256["overall"] >= margin:
        gain = (best["overall"] - at256["overall"]) * 100
        return int(best["window"]), why + f"W={best['window']} wins by {gain:.2f} %."
    return 256, why + (
        f"Best within budget W={best['window']} is {(best['overall'] - at256['overall']) * 100:+.2f} % "
        "against W=256: within the spread, so 256 stays."
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--per-class", type=int, default=2000)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--test-per-class", type=int, default=1000)
    p.add_argument("--windows", type=int, nargs="+", default=[128, 256, 512])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "window_study.json")
    args = p.parse_args(argv)
    rows = []
    for w in args.windows:
        tr = simulate_windows(args.per_class, w, seed=SEEDS["train"])
        va = simulate_windows(200, w, seed=SEEDS["val"])
        te = simulate_windows(args.test_per_class, w, seed=SEEDS["test"])
        cfg = TrainConfig.preset("production", window=w, epochs=args.epochs, progress=False)
        r = fit(cfg, Splits(tr, va, te))
        xte = features(te, r.spec)
        s = Scores(f"W={w}", te.label.astype(int), predict_logits(r.net, xte).argmax(1), te.snr)
        lo, hi = te.lo_hi()
        with tempfile.TemporaryDirectory() as d:
            path = ex.export_onnx(r.net, r.spec, Path(d) / "m.onnx")
            sess = ex.session(path)

            def call(sess=sess, spec=r.spec, x=te.x[:9], lo=lo[:9], hi=hi[:9]) -> None:
                sess.run(None, {ex.INPUT_NAME: spec.transform(x, lo, hi)})

            b9 = median_ms(call, reps=300)
        pc = s.per_class()
        rows.append(
            {
                "window": w,
                "seconds_of_data": w / 100.0,
                "overall": s.overall,
                "per_class": pc.tolist(),
                "worst": f"{CLASS_NAMES[int(np.nanargmin(pc))]} {np.nanmin(pc) * 100:.1f}",
                "b9_ms": b9,
                "seconds": r.seconds,
            }
        )
        print(rows[-1], flush=True)
    chosen, why = choose(rows)
    out = {
        "note": f"Production model trained {args.epochs} epochs on {args.per_class} windows per class "
        "at each W "
        f"(seeds {SEEDS}), tested on {args.test_per_class} per class; batch-9 features + ONNX on one "
        "thread. Per class order: " + ", ".join(CLASS_NAMES) + ".",
        "features": f"{r.spec.name} {'x'.join(map(str, r.spec.shape))} ({len(r.spec.scales)} scales)",
        "rows": rows,
        "chosen": chosen,
        "why": why,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"chosen W = {chosen}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
