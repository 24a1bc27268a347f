"""What ``canmon train`` runs: data, fit, checkpoint, curves, ONNX (+ card), in one folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from canmon.train import export as ex
from canmon.train import plots
from canmon.train.data import paper_splits, production_splits
from canmon.train.fit import TrainConfig, dataset_info, fit, save_checkpoint
from canmon.train.nets import n_params


def train_command(
    model: str,
    *,
    per_class: int | None,
    epochs: int | None,
    window: int,
    seed: int,
    out: Path,
    progress: bool = True,
) -> int:
    out.mkdir(parents=True, exist_ok=True)
    if model == "production":
        splits = production_splits(window, per_class=per_class or 6000)
    else:
        splits = paper_splits(window, per_class=per_class or 500)
    overrides: dict = {"window": window, "seed": seed, "progress": progress}
    if epochs is not None:
        overrides["epochs"] = epochs
    cfg = TrainConfig.preset(model, **overrides)
    print(f"{model}: {len(splits.train)} training windows, {len(splits.val)} validation windows", flush=True)
    result = fit(cfg, splits)
    data = {"train": dataset_info(splits.train), "val": dataset_info(splits.val)}
    save_checkpoint(out / f"{model}.pt", result, cfg, data)
    if result.history["train_loss"] and model != "rbf":
        plots.training_curves(result.history, model, out / f"training-{model}.png")
    onnx_path = ex.export_onnx(result.net, result.spec, out / f"{model}-fp32.onnx")
    paths = [onnx_path]
    if model == "production":
        from canmon.train.data import features

        calib = features(splits.train.subset(np.arange(min(1024, len(splits.train)))), result.spec)
        paths.append(ex.quantize_int8(onnx_path, out / f"{model}-int8.onnx", calib))
    training = {
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
        "net": result.net_cfg.to_dict(),
        "params": n_params(result.net),
        "best_epoch": result.best_epoch + 1,
    }
    for p in paths:
        card = ex.make_card(
            p,
            result.spec,
            name=p.stem,
            quantization=ex.quantization_card(p, ex.Int8Variant(), f"{len(calib)} training feature tensors, "
                                              "min-max") if "int8" in p.name else {"format": "none"},
            training=training,
            data=data,
            metrics={"val_acc": max(result.history["val_acc"])},
        )
        ex.write_card(card, p.with_suffix(".json"))
    best = max(result.history["val_acc"]) if result.history["val_acc"] else float("nan")
    written = ", ".join(str(p) for p in paths)
    print(f"best validation accuracy {best:.4f} (epoch {result.best_epoch + 1}); wrote {written}")
    return 0
