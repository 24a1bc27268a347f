"""The CNN on an engine it was not trained on: shipped as it is, fine-tuned from it, trained from scratch.

    python tools/studies/finetune_study.py [--runs shipped,ft:10:1e-3:4000,sc:10:3e-3:4000] [--export DIR]

Healthy flights of canmon's second engine (the turbofan, ``random_flights(..., engine="turbofan")``,
120 s each) stand for a user's recordings: ``--train-flights`` (60: 2 h) give the training windows,
``--val-flights`` others the validation windows (early stopping), ``--test-flights`` others the test
windows every run is judged on. All are cut by ``canmon.learn.windows.recorded_windows`` (the six
faults injected, onsets at 10-75 %), their residuals from the shipped residual model (the learned one
is ``canmon learn``'s other part: ``--residual``). A run is ``shipped`` or ``KIND:EPOCHS:LR:PER_CLASS``: KIND ``ft``
fine-tunes ``shipped_net()`` (BatchNorms frozen), ``sc`` trains ``fresh_net()`` (BatchNorms trained),
both by ``canmon.train.finetune.finetune`` on the first PER_CLASS training windows of each class.
``--calibrate``: each run also with the normal class's logit offset chosen on the validation windows
(``canmon.train.calibrate``). ``--export DIR``: the last run exported as canmon learn would
(``export_bundle_cnn``), timed. Wall times are this machine's, whatever else it runs: rerun on an
idle machine before reading them as a budget.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from canmon.channels import NAMES
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES, FaultClass
from canmon.learn.windows import recorded_windows
from canmon.redundancy.lever import LEVER_RESIDUAL
from canmon.redundancy.planes import channel_window_residuals
from canmon.redundancy.residual import ResidualModel
from canmon.sim.dataset import Dataset
from canmon.sim.simulation import random_flights
from canmon.train.calibrate import choose_normal_offset
from canmon.train.data import features
from canmon.train.finetune import SHIPPED_FP32, export_bundle_cnn, finetune, fresh_net, shipped_net
from canmon.train.fit import predict_logits
from canmon.train.metrics import Scores

FLIGHT_S = 120.0
SEEDS = {"train": 910_000, "val": 920_000, "test": 930_000}  # first flight seed of each set: no flight in two


def flights_windows(kind: str, n_flights: int, per_class: int, spec: FeatureSpec, model: ResidualModel,
                    seed: int) -> tuple[Dataset, float, float]:
    """-> windows of ``n_flights`` fresh turbofan flights, seconds to fly them, seconds to cut the windows."""
    t0 = time.perf_counter()
    segs: list[np.ndarray] = []
    sigmas: list[np.ndarray] = []
    for b in range(0, n_flights, 20):
        seeds = list(range(SEEDS[kind] + b, SEEDS[kind] + min(b + 20, n_flights)))
        reading, sigma = random_flights(seeds, FLIGHT_S, SEEDS[kind] + 7 * b + 1, engine="turbofan")
        segs += list(reading)
        sigmas += list(sigma)
    t1 = time.perf_counter()

    def residual(h: np.ndarray, c: np.ndarray) -> np.ndarray:
        return channel_window_residuals(model, h, spec.window, c)

    ds = recorded_windows(segs, sigmas, per_class, spec.window, np.random.default_rng(seed), None,
                          channel_residual_fn=residual)
    return ds, t1 - t0, time.perf_counter() - t1


def first_per_class(ds: Dataset, per_class: int) -> Dataset:
    return ds.subset(np.sort(np.concatenate([np.flatnonzero(ds.label == c)[:per_class] for c in FaultClass])))


def row(name: str, logits: np.ndarray, test: Dataset, seconds: float, offset: float = 0.0) -> str:
    z = logits.copy()
    z[:, int(FaultClass.normal)] += offset
    s = Scores(name, test.label.astype(int), z.argmax(1), test.snr)
    pc = s.per_class()
    worst5 = float(np.nanmin(s.per_class(s.high_snr_mask())))
    return (f"| {name} | {seconds:.0f} | {100 * s.overall:.2f} | " + " | ".join(f"{100 * v:.1f}" for v in pc)
            + f" | {100 * worst5:.1f} |")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="shipped,ft:10:1e-3:4000,sc:10:3e-3:4000",
                   help="comma-separated: shipped, or KIND:EPOCHS:LR:PER_CLASS with KIND ft or sc")
    p.add_argument("--train-flights", type=int, default=60)
    p.add_argument("--val-flights", type=int, default=10)
    p.add_argument("--test-flights", type=int, default=10)
    p.add_argument("--val-per-class", type=int, default=500)
    p.add_argument("--test-per-class", type=int, default=500)
    p.add_argument("--seed", type=int, default=0, help="torch/numpy seed of the training runs")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--calibrate", action="store_true", help="also each run with the normal logit offset of val")
    p.add_argument("--export", type=Path, metavar="DIR", help="export the last run into DIR, timed")
    p.add_argument("--residual", type=Path, metavar="NPZ", help="the residual model (default: the shipped one)")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    runs = [r.split(":") for r in a.runs.split(",")]
    per_class = max([int(r[3]) for r in runs if r[0] != "shipped"], default=a.val_per_class)
    spec = FeatureSpec.from_dict(json.loads(SHIPPED_FP32.with_suffix(".json").read_text())["feature_spec"])
    model = ResidualModel.load(a.residual)

    train, tf, tw = flights_windows("train", a.train_flights, per_class, spec, model, 1)
    print(f"train: {a.train_flights} flights ({tf:.0f} s), {len(train)} windows ({tw:.0f} s, "
          f"{1000 * tw / len(train):.2f} ms a window)", flush=True)
    val, _, _ = flights_windows("val", a.val_flights, a.val_per_class, spec, model, 2)
    test, _, _ = flights_windows("test", a.test_flights, a.test_per_class, spec, model, 3)
    xva, xte = features(val, spec), features(test, spec)
    print(f"val {len(val)}, test {len(test)} windows; residuals of {model.path}; channels {', '.join(NAMES)}",
          flush=True)
    print("\n| run | train s | test overall % | " + " | ".join(CLASS_NAMES) + " | worst at SNR >= 5 |")
    print("|---|---:|---:|" + "---:|" * (len(CLASS_NAMES) + 1))
    feats: dict[int, np.ndarray] = {}
    net = None
    for r in runs:
        if r[0] == "shipped":
            net = shipped_net()
            logits = predict_logits(net, xte)
            print(row("shipped", logits, test, 0.0), flush=True)
            if a.calibrate:
                off, _ = choose_normal_offset(predict_logits(net, xva), val.label, val.snr)
                print(row(f"shipped, normal offset {off:+g}", logits, test, 0.0, off), flush=True)
            continue
        kind, epochs, lr, n = r[0], int(r[1]), float(r[2]), int(r[3])
        if kind not in ("ft", "sc"):
            raise SystemExit(f"run {':'.join(r)!r}: KIND must be ft or sc")
        tr = first_per_class(train, n)
        t0 = time.perf_counter()
        if n not in feats:
            feats[n] = features(tr, spec, drop_residual=0.15, seed=a.seed)
        t_feat = time.perf_counter() - t0
        net = shipped_net() if kind == "ft" else fresh_net(seed=a.seed)
        net, h = finetune(net, tr, val, spec, epochs=epochs, lr=lr, seed=a.seed, progress=False,
                          freeze_bn=kind == "ft", threads=a.threads, train_x=feats[n], val_x=xva)
        name = f"{kind} {epochs} ep, lr {lr:g}, {n}/class (best epoch {h['best_epoch'] + 1}, features {t_feat:.0f} s)"
        logits = predict_logits(net, xte)
        print(row(name, logits, test, h["seconds"]), flush=True)
        if a.calibrate:
            off, _ = choose_normal_offset(predict_logits(net, xva), val.label, val.snr)
            print(row(f"... normal offset {off:+g}", logits, test, 0.0, off), flush=True)
    if a.export and net is not None:
        t0 = time.perf_counter()
        int8 = export_bundle_cnn(net, spec, train, a.export, name="study", residual_card=model.card,
                                 residual_file=model.path.name if model.path else None,
                                 lever_kind=LEVER_RESIDUAL, val=val)
        print(f"\nexported {int8} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
