"""How the production CNN's large-test accuracy moves from epoch to epoch: a study, never a selection.

Trains the production model as ``tools/build_model.py`` does (same data, seed and schedule) but
through every epoch (no early stop), and after each one records its validation figures and its
accuracy on the large test set per class at SNR >= 5 (normal: all). It shows how much the target's
margin depends on which epoch early stopping keeps; the model that ships is still chosen on
validation alone. Prints a markdown table; ``--json`` writes the rows.

    python tools/epoch_curve.py --window 512 --val-per-class 1000     # ~15 min at W = 512 on 2 cores
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from torch import nn  # noqa: E402

from canmon.features import feature_spec  # noqa: E402
from canmon.health import CLASS_NAMES  # noqa: E402
from canmon.train.data import Splits, features, large_test, production_splits  # noqa: E402
from canmon.train.fit import TrainConfig, evaluate, fit, predict_logits  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--window", type=int, default=256)
    p.add_argument("--per-class", type=int, default=15000)
    p.add_argument("--val-per-class", type=int, default=300)
    p.add_argument("--late-per-class", type=int, default=0)
    p.add_argument("--test-per-class", type=int, default=2000)
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path)
    a = p.parse_args(argv)
    t0 = time.perf_counter()
    splits = production_splits(a.window, per_class=a.per_class, val_per_class=a.val_per_class,
                               late_per_class=a.late_per_class)
    test = large_test(a.window, a.test_per_class)
    cfg = TrainConfig.preset("production", window=a.window, epochs=a.epochs, seed=a.seed, patience=a.epochs)
    spec = replace(feature_spec(cfg.features, a.window), **cfg.feature_overrides)
    xte, xva = features(test, spec), features(splits.val, spec)
    target = (test.label == 0) | (test.snr >= 5)
    rows: list[dict] = []

    def record(epoch: int, net: nn.Module) -> None:
        pred = predict_logits(net, xte).argmax(1)
        val_loss, val_acc = evaluate(net, xva, splits.val.label)
        per = {n: float((pred[target & (test.label == c)] == c).mean()) for c, n in enumerate(CLASS_NAMES)}
        rows.append({"epoch": epoch + 1, "val_loss": val_loss, "val_acc": val_acc,
                     "test": float((pred == test.label).mean()), "snr_ge_5": per})

    result = fit(cfg, Splits(splits.train, splits.val, test), val_x=xva, on_epoch=record)
    print(f"W = {a.window}, {len(splits.train)} training windows, {len(splits.val)} validation, "
          f"{len(test)} test; early stopping would keep epoch {result.best_epoch + 1} "
          f"({time.perf_counter() - t0:.0f} s)\n")
    print("| epoch | val loss | val acc | test | " + " | ".join(CLASS_NAMES) + " | worst |")
    print("|---:|---:|---:|---:|" + "---:|" * (len(CLASS_NAMES) + 1))
    for r in rows:
        per = r["snr_ge_5"]
        mark = " (kept)" if r["epoch"] == result.best_epoch + 1 else ""
        print(f"| {r['epoch']}{mark} | {r['val_loss']:.4f} | {100 * r['val_acc']:.2f} | {100 * r['test']:.2f} | "
              + " | ".join(f"{100 * per[n]:.2f}" for n in CLASS_NAMES) + f" | {100 * min(per.values()):.2f} |")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
