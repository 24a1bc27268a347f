"""Build the shipped model: ``make model`` runs this (<= 30 min on 2 CPU cores).

simulate -> features -> train the production CNN -> ONNX fp32 (one file) -> static INT8 variants
(every Conv, Gemm and MatMul quantized; the variant chosen by measured latency, INT8/fp32 agreement
asserted) -> model card.
Writes ``models/canmon-production-int8.onnx`` + ``.json`` and the fp32 model + card beside them,
the checkpoint under ``build/models/`` and the training curves under ``docs/figures/`` (with
``--out``: both under its ``work/``).

    python tools/build/build_model.py            # the shipped model (--recipe shipped)
    python tools/build/build_model.py --quick    # smoke run into build/quick (a minute)
    python tools/build/build_model.py --requantize    # the INT8 file and card again from the shipped fp32 file
    python tools/build/build_model.py --recipe w256    # the W = 256 release (every option at its base value)
    python tools/build/build_model.py --recipe w256 --window 512 --decimate 2 --pulse --late-per-class 2000 \
        --lever-per-class 3000 --val-per-class 1000 --out build/w512d2pl    # docs/decisions/window.md
    python tools/build/build_model.py --widths 8,16,32,128 --out build/w512n    # docs/decisions/cnn-size.md
    python tools/build/build_model.py --out-time 32 --out build/t32    # half the time cells: cnn-size.md
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from canmon.bundle import refresh_manifest
from canmon.classifier import Classifier, read_card
from canmon.features import FeatureSpec, feature_spec
from canmon.health import CLASS_NAMES, FaultClass
from canmon.paths import ROOT
from canmon.perf import machine, median_ms
from canmon.redundancy.lever import LEVER_RESIDUAL
from canmon.redundancy.residual import STEP, ResidualModel
from canmon.sim.dataset import Dataset
from canmon.train import export as ex
from canmon.train import plots
from canmon.train.calibrate import add_to_class_logit, choose_normal_offset
from canmon.train.data import (
    CALIB_SEED,
    LATE_ONSETS,
    TEST_SEED,
    TRAIN_SEED,
    VAL_SEED,
    Splits,
    calibration_set,
    features,
    large_test,
    production_splits,
)
from canmon.train.fit import (
    FitResult,
    TrainConfig,
    dataset_info,
    fit,
    load_checkpoint,
    predict_logits,
    save_checkpoint,
)
from canmon.train.metrics import Scores
from canmon.train.nets import NetConfig, n_params

# Every candidate quantizes all four convolutions and the head's two products (mean-pooled and
# max-pooled features, each with its own scale: the one with the bias exports as Gemm, the other
# as MatMul); they differ in graph format, activation type and weight range (ex.INT8_VARIANTS).
CALIBRATION_WINDOWS = 1024
TIMING_SECONDS = 1.0  # per candidate and batch size, in interleaved turns (canmon.perf.measure)
# What `make model` builds (docs/decisions/window.md, training-data.md): 5.12 s windows whose CWT reads their last
# 2.56 s, the pulse plane, the late, lever, left-out and flight training sets, the normal class's
# logit offset. "w256" is the release before (every option at its base value).
RECIPES: dict[str, dict[str, object]] = {
    "shipped": {"window": 512, "tail": 256, "pulse": True, "late_per_class": 2000, "late_until": 0.975,
                "lever_per_class": 3000, "val_per_class": 1000, "left_out_normal": 6000, "flight_normal": 8000,
                "flight_normal_hard": 4000, "calibrate_normal": 2000},
    "w256": {},
}
QUICK_CAP = 40  # --quick: every extra training set (and the calibration set) at most this many a class


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", choices=list(RECIPES), default="shipped",
                   help="the defaults of every option below: the shipped model's (default) or the W = 256 "
                   "release's; options given on the command line override them")
    p.add_argument("--quick", action="store_true", help="tiny data and 2 epochs, into build/quick")
    p.add_argument("--out", type=Path, help="output folder (default: models/, or build/quick with --quick)")
    p.add_argument("--per-class", type=int, help="training windows per class (default 15000)")
    p.add_argument("--epochs", type=int, help="epochs (default 30)")
    p.add_argument("--window", type=int, default=256, help="samples a window (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="torch/numpy seed of training")
    p.add_argument("--test-per-class", type=int, help="large test set windows per class (default 2000)")
    p.add_argument("--late-per-class", type=int, default=0,
                   help="extra training faults per class (every fault class but drift: LATE_CLASSES) with onsets at "
                   "75-95 %% of the window (default %(default)s)")
    p.add_argument("--late-until", type=float, default=LATE_ONSETS[1],
                   help=f"where the late faults' onsets end, a fraction of the window (default %(default)s; "
                   f"{LATE_ONSETS[1]}: 0.13 s before its end at 256 samples, 0.975: 0.13 s at 512)")
    p.add_argument("--lever-per-class", type=int, default=0,
                   help="extra training windows per class of the lever (PLA) alone, for normal, bias and drift "
                   "(LEVER_CLASSES; default %(default)s)")
    p.add_argument("--left-out-normal", type=int, default=0,
                   help="extra normal training windows whose residual leaves another channel out, as the monitor's "
                   "do while a channel is latched faulty (seed LEFT_OUT_SEED; default %(default)s)")
    p.add_argument("--flight-normal", type=int, default=0,
                   help="extra normal training windows cut from fault-free flights as the campaign flies them, a "
                   "lever move every 1-8 s (seed FLIGHT_SEED; default %(default)s)")
    p.add_argument("--flight-normal-hard", type=int, default=0,
                   help="extra normal training windows of such flights whose residual over their last 0.75 s is off by "
                   "HARD_RESIDUAL_SIGMAS (2.5) noise sigmas, as much as a small bias (seed HARD_SEED; "
                   "default %(default)s)")
    p.add_argument("--val-per-class", type=int,
                   help="validation windows per class, for early stopping (default %(default)s, or 300; 1,000 "
                   "resolve 0.1 %% overall)")
    p.add_argument("--range-plane", choices=("full", "pooled"), default="full",
                   help="the range-normalised CWT plane: pooled at full resolution (cwt_range, default) or made "
                   "from the pooled z plane (cwt_range_pooled: 0.1 ms less a hop at 512 samples)")
    p.add_argument("--decimate", type=int, default=1,
                   help="the CWT and level planes from the means of this many samples (2: a 512-sample window at "
                   "about the cost of 256; default 1)")
    p.add_argument("--tail", type=int, default=0,
                   help="the CWT planes from the window's last this many samples at full rate, the level and "
                   "residual planes from all of it (256 at --window 512: the lever's 5.12 s at the CWT cost of "
                   "2.56 s; default %(default)s; 0: all)")
    p.add_argument("--pulse", action=argparse.BooleanOptionalAction, default=False,
                   help="add the full-rate 'pulse' plane after the level plane (what --decimate averages away: "
                   "the short spikes)")
    p.add_argument("--pulse-before-tail", action="store_true",
                   help="with --tail: the pulse plane of the samples before the tail only (the CWT sees the tail's "
                   "pulses; half the plane's cost at --tail 256 of 512)")
    p.add_argument("--widths", type=lambda v: tuple(int(w) for w in v.split(",")), metavar="W1,W2,...",
                   help="the CNN's conv block widths (default %(default)s; "
                   "none: 16,32,64,128; 8,16,32,128: about 0.085 ms less ONNX time a hop, the 8-filter stem)")
    p.add_argument("--out-time", type=int, default=0, metavar="CELLS",
                   help="time cells of the feature image (default %(default)s; 0: the preset's 64; 32: about "
                   "0.09 ms less ONNX time a hop)")
    p.add_argument("--calibrate-normal", type=int, default=0, metavar="PER_CLASS",
                   help="choose an offset to the normal class's logit on a calibration set of this many windows "
                   "a class (seed CALIB_SEED; canmon.train.calibrate) and build it into the model (default "
                   "%(default)s; 0: none)")
    p.add_argument("--requantize", action="store_true",
                   help="skip training and export: quantize the fp32 file in the output folder again (its card "
                   "gives the feature spec, training and data sections; the recipe's training set is simulated "
                   "again for the calibration windows and checked against the card's digest) and write the INT8 "
                   "file and card; the fp32 file and card stay as they are")
    p.add_argument(
        "--checkpoint",
        type=Path,
        help="skip training: export this checkpoint of a previous run "
        "(its training data must be the one given by --per-class)",
    )
    pre = argparse.ArgumentParser(add_help=False)  # the recipe first: its values are the defaults --help shows
    pre.add_argument("--recipe", choices=list(RECIPES), default="shipped")
    recipe = pre.parse_known_args(argv)[0].recipe
    p.set_defaults(**RECIPES[recipe])
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    quick = args.quick
    if quick:  # a smoke run: the recipe's extra sets, small
        for name in ("late_per_class", "lever_per_class", "left_out_normal", "flight_normal", "flight_normal_hard",
                     "calibrate_normal", "val_per_class"):
            if getattr(args, name):
                setattr(args, name, min(getattr(args, name), QUICK_CAP))
    out = args.out or (ROOT / "build" / "quick" if quick else ROOT / "models")
    # a study's build (--out) keeps its checkpoint and curves beside its model: build/models holds the
    # shipped model's checkpoint (canmon evaluate reads it) and docs/figures its curves
    work = out / "work" if args.out else ROOT / "build" / ("quick-work" if quick else "models")
    figures = work if quick or args.out else ROOT / "docs" / "figures"
    for d in (out, work, figures):
        d.mkdir(parents=True, exist_ok=True)
    per_class = args.per_class or (40 if quick else 15000)
    epochs = args.epochs or (2 if quick else 30)
    test_per_class = args.test_per_class or (30 if quick else 2000)

    # -- data (simulation is cheap; every split its own seed)
    val_per_class = args.val_per_class or (20 if quick else 300)
    splits = production_splits(args.window, per_class=per_class, val_per_class=val_per_class,
                               late_per_class=args.late_per_class, lever_per_class=args.lever_per_class,
                               late_onsets=(LATE_ONSETS[0], args.late_until), left_out_normal=args.left_out_normal,
                               flight_normal=args.flight_normal, flight_normal_hard=args.flight_normal_hard)
    test = large_test(args.window, test_per_class)
    cfg = TrainConfig.preset("production", window=args.window, epochs=epochs, seed=args.seed)
    planes = list(cfg.feature_overrides.get("planes", feature_spec(cfg.features).planes))
    if args.range_plane == "pooled":
        planes = ["cwt_range_pooled" if q == "cwt_range" else q for q in planes]
    if args.pulse or args.pulse_before_tail:
        planes.insert(planes.index("level") + 1, "pulse_before_tail" if args.pulse_before_tail else "pulse")
    if args.range_plane == "pooled" or args.pulse or args.pulse_before_tail:
        cfg.feature_overrides = {**cfg.feature_overrides, "planes": tuple(planes)}
    if args.decimate != 1:
        cfg.feature_overrides = {**cfg.feature_overrides, "decimate": args.decimate}
    if args.tail:
        cfg.feature_overrides = {**cfg.feature_overrides, "tail": args.tail}
    if args.out_time:
        cfg.feature_overrides = {**cfg.feature_overrides, "out_time": args.out_time}
    if args.widths:
        cfg.net = {**cfg.net, "widths": args.widths}
    print(
        f"data: {len(splits.train)} train, {len(splits.val)} val, {len(test)} test windows "
        f"({time.perf_counter() - t0:.0f} s)",
        flush=True,
    )
    if args.requantize:
        return requantize(args, argv, recipe, out, work, splits.train, test, test_per_class, t0)

    # -- train (or reuse a checkpoint of this script)
    if args.checkpoint:
        net, spec, ck = load_checkpoint(args.checkpoint)
        cfg = TrainConfig(**ck["train_config"])
        result = FitResult(
            net, NetConfig.from_dict(ck["net_config"]), spec, ck["history"], ck["best_epoch"], ck["seconds"]
        )
    else:
        result = fit(cfg, Splits(splits.train, splits.val, test))
    print(
        f"trained: best epoch {result.best_epoch + 1}, {result.seconds:.0f} s, {n_params(result.net)} params",
        flush=True,
    )
    data_info = {
        "train": dataset_info(splits.train),
        "val": dataset_info(splits.val),
        "test": dataset_info(test),
        "seeds": {"train": TRAIN_SEED, "val": VAL_SEED, "test": TEST_SEED},
    }
    if not args.checkpoint:
        save_checkpoint(work / "production.pt", result, cfg, data_info)
    plots.training_curves(result.history, "production", figures / "training-production.png")

    # -- the normal class's threshold, on its own seed
    spec = result.spec
    calibration: dict[str, object] = {"normal_logit_offset": 0.0}
    if args.calibrate_normal:
        cal = calibration_set(args.window, args.calibrate_normal)
        offset, rows = choose_normal_offset(predict_logits(result.net, features(cal, spec)), cal.label, cal.snr)
        add_to_class_logit(result.net, int(FaultClass.normal), offset)
        calibration = {"normal_logit_offset": offset, "set": f"seed {CALIB_SEED}, {args.calibrate_normal} windows "
                       "per class", "rule": "best worst class at SNR >= 5 (normal: all), then fewest errors, then "
                       "the smallest offset", "offsets": rows}
        print(f"normal logit offset {offset} (calibration set: worst class "
              f"{max(r['worst'] for r in rows):.4f}; without {rows[0]['worst']:.4f})", flush=True)

    # -- export fp32, then INT8 candidates
    fp32 = work / "canmon-production-fp32.onnx"
    ex.export_onnx(result.net, spec, fp32)
    xte = features(test, spec)
    logits = predict_logits(result.net, xte)
    prob_torch = np.exp(logits - logits.max(1, keepdims=True))
    prob_torch /= prob_torch.sum(1, keepdims=True)
    prob32 = ex.run_onnx(ex.session(fp32), xte)
    diff = float(np.abs(prob32 - prob_torch).max())
    assert diff < 1e-4, f"ONNX fp32 and torch differ by {diff}"
    calib = calibration_features(splits.train, spec)
    chosen, quant = quantize_candidates(fp32, work, calib, xte, test.label, quick)
    int8 = out / "canmon-production-int8.onnx"
    shutil.copyfile(work / f"int8-{chosen}.onnx", int8)
    fp32_out = out / "canmon-production-fp32.onnx"
    shutil.copyfile(fp32, fp32_out)

    training = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "net": result.net_cfg.to_dict(),
        "params": n_params(result.net),
        "best_epoch": result.best_epoch + 1,
        "epochs_run": len(result.history["train_loss"]),
        "seconds": round(result.seconds, 1),
        "calibration": calibration,
    }
    res_model = ResidualModel.load() if spec.needs_residual else None
    residual = None
    if res_model is not None:  # the residuals its inputs were built with: the monitor checks them
        residual = {"file": res_model.path.name if res_model.path else None, "sha256": res_model.card["sha256"],
                    "step": STEP, "lever": LEVER_RESIDUAL}
    pred32 = prob32.argmax(1)
    for path, name in ((fp32_out, "canmon-production-fp32"), (int8, "canmon-production-int8")):
        card = write_card_with_metrics(path, spec, name, quant if path == int8 else {"format": "none"}, training,
                                       data_info, residual, test, test_per_class, pred32, args, argv, recipe, t0)
    if refresh_manifest(out):  # the bundle the model went into (models/: the shipped one)
        print(f"updated {out / 'bundle.json'}")
    print(json.dumps(card["metrics"], indent=1))
    print(f"done in {(time.perf_counter() - t0) / 60:.1f} min")
    return 0


def calibration_features(train: Dataset, spec: FeatureSpec) -> np.ndarray:
    """The calibration tensors: 1,024 training windows, drawn with their own seed."""
    return features(train.subset(np.random.default_rng(0).permutation(len(train))[:CALIBRATION_WINDOWS]), spec)


def quantize_candidates(fp32: Path, work: Path, calib: np.ndarray, xte: np.ndarray, labels: np.ndarray,
                        quick: bool) -> tuple[str, dict[str, Any]]:
    """Every INT8 variant of ``fp32`` (written to ``work/int8-<variant>.onnx``), measured on the test
    tensors ``xte``, and the one ``ex.INT8_RULE`` chooses: its name, and the INT8 card's quantization section."""
    pred32 = ex.run_onnx(ex.session(fp32), xte).argmax(1)
    paths: dict[str, Path] = {"fp32": fp32}
    rows = [{"variant": "fp32", "format": "none", "activations": "float32", "reduce_range": False,
             "bytes": fp32.stat().st_size, "agreement": 1.0, "accuracy": float((pred32 == labels).mean())}]
    for v in ex.INT8_VARIANTS:
        path = ex.quantize_int8(fp32, work / f"int8-{v.name}.onnx", calib, v)
        pred = ex.run_onnx(ex.session(path), xte).argmax(1)
        paths[v.name] = path
        rows.append({"variant": v.name, "format": v.format, "activations": v.activations,
                     "reduce_range": v.reduce_range, "bytes": path.stat().st_size,
                     "agreement": float((pred == pred32).mean()), "accuracy": float((pred == labels).mean())})
    lat = ex.onnx_latencies(paths, xte, min_time=TIMING_SECONDS)
    for r in rows:
        ms = lat[r["variant"]]
        r.update(b1_ms=ms[1], b9_ms=ms[9], b9_vs_fp32=ms[9] / lat["fp32"][9])
        print(f"  {r['variant']:18s} {r['bytes'] / 1024:4.0f} KB  batch 9 {r['b9_ms']:.3f} ms "
              f"({r['b9_vs_fp32']:.2f}x fp32)  agreement {r['agreement']:.4%}", flush=True)
    chosen = ex.choose_int8(rows)
    if chosen is None and quick:  # a smoke run's barely trained model: report, do not fail
        print(f"warning (--quick): no INT8 variant meets the rule ({ex.INT8_RULE})", flush=True)
        chosen = max(rows[1:], key=lambda r: r["agreement"])
    assert chosen is not None, f"no INT8 variant meets the rule ({ex.INT8_RULE}): {rows}"
    variant = ex.Int8Variant.from_name(chosen["variant"])
    quant = ex.quantization_card(paths[variant.name], variant, f"{len(calib)} training feature tensors, min-max",
                                 rule=ex.INT8_RULE, candidates=rows)
    print(f"  chosen: {variant.name}", flush=True)
    return variant.name, quant


def write_card_with_metrics(path: Path, spec: FeatureSpec, name: str, quant: dict[str, Any], training: dict[str, Any],
                            data_info: dict[str, Any], residual: dict[str, Any] | None, test: Dataset,
                            test_per_class: int, pred32: np.ndarray, args: argparse.Namespace,
                            argv: list[str] | None, recipe: str, t0: float) -> dict[str, Any]:
    """Write the card of ``path``, then its test metrics through the monitor's own loading code."""
    card = ex.make_card(path, spec, name=name, quantization=quant, training=training, data=data_info, metrics={})
    if residual is not None:
        card["residual"] = residual
    card_file = path.with_suffix(".json")
    ex.write_card(card, card_file)
    with Classifier.load(path, expected_window=args.window) as clf:
        prob = clf.classify(test.x, test.channel, residual=test.residual)[1]
        lat = {
            f"b{b}_ms": median_ms(
                lambda b=b: clf.classify(test.x[:b], test.channel[:b], residual=test.residual[:b]), reps=200)
            for b in (1, 9)
        }
    s = Scores(name, test.label.astype(int), prob.argmax(1), test.snr)
    card["metrics"] = {
        "test_set": f"seed {TEST_SEED}, {test_per_class} windows per class",
        "overall": round(s.overall, 5),
        "per_class": dict(zip(CLASS_NAMES, np.round(s.per_class(), 5).tolist())),
        "per_class_snr_ge_5": dict(
            zip(CLASS_NAMES, np.round(s.per_class(s.high_snr_mask()), 5).tolist())
        ),
        "agreement_with_fp32": round(float((prob.argmax(1) == pred32).mean()), 5),
        "latency_one_thread_features_included": lat,
    }
    usage = resource.getrusage(resource.RUSAGE_SELF)
    card["build"] = {
        "seconds": round(time.perf_counter() - t0, 1),
        "machine": machine(),
        "cpu_seconds": round(usage.ru_utime + usage.ru_stime, 1),
        "load_average": [round(v, 2) for v in os.getloadavg()],
        "command": " ".join(["tools/build/build_model.py", *(sys.argv[1:] if argv is None else argv)]),
        "recipe": recipe,
    }
    ex.write_card(card, card_file)
    print(
        f"{path.name}: {path.stat().st_size / 1024:.0f} KB, overall {s.overall:.4f}, worst class "
        f"{np.nanmin(s.per_class()):.4f}, batch 9 {lat['b9_ms']:.3f} ms",
        flush=True,
    )
    return card


def requantize(args: argparse.Namespace, argv: list[str] | None, recipe: str, out: Path, work: Path, train: Dataset,
               test: Dataset, test_per_class: int, t0: float) -> int:
    """--requantize: the INT8 file and card again from the fp32 file in ``out`` (not retrained)."""
    fp32 = out / "canmon-production-fp32.onnx"
    card32 = read_card(fp32)
    spec = FeatureSpec.from_dict(card32["feature_spec"])
    built_on = card32.get("data", {}).get("train", {}).get("digest")
    now = dataset_info(train)["digest"]
    if built_on != now:  # other calibration windows than the build's: say so, as the card will
        print(f"warning: the training set simulated now (digest {now}) is not the fp32 card's ({built_on})", flush=True)
    calib = calibration_features(train, spec)
    xte = features(test, spec)
    chosen, quant = quantize_candidates(fp32, work, calib, xte, test.label, args.quick)
    quant["calibration"] += f" (training set digest {now}" + (", the fp32 card's)" if built_on == now else
                                                               f"; the fp32 card's is {built_on})")
    int8 = out / "canmon-production-int8.onnx"
    shutil.copyfile(work / f"int8-{chosen}.onnx", int8)
    pred32 = ex.run_onnx(ex.session(fp32), xte).argmax(1)
    card = write_card_with_metrics(int8, spec, "canmon-production-int8", quant, card32["training"], card32["data"],
                                   card32.get("residual"), test, test_per_class, pred32, args, argv, recipe, t0)
    if refresh_manifest(out):
        print(f"updated {out / 'bundle.json'}")
    print(json.dumps(card["metrics"], indent=1))
    print(f"done in {(time.perf_counter() - t0) / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
