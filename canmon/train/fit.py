"""Training, read top to bottom: config, seeds, features, model, eval, LR schedule, the loop.

``fit(cfg, splits)`` returns the trained network (the best validation epoch's weights: early
stopping) and its history; ``save_checkpoint`` writes weights together with the configs that
rebuild them (``load_checkpoint``).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm import tqdm

from canmon.features import FeatureSpec, feature_spec
from canmon.sim.dataset import Dataset
from canmon.train.data import Splits, features
from canmon.train.nets import NetConfig, RBFNet, build_net, fit_rbf

COMPACT16: dict[str, Any] = {
    "name": "compact16",
    "out_scales": 16,
    "scales": tuple(float(v) for v in np.geomspace(1.0, 100.0, 16)),
}
# the production features: COMPACT16 + the residual plane and its known flag
RESIDUAL16: dict[str, Any] = {**COMPACT16, "name": "residual16"}


@dataclass
class TrainConfig:
    model: str = "production"  # paper | rbf | production
    features: str = "compact"  # a canmon.features preset
    feature_overrides: dict[str, Any] = field(default_factory=dict)  # FeatureSpec fields to replace
    window: int = 256
    epochs: int = 40
    batch_size: int = 128
    optimizer: str = "adamw"  # adam | adamw
    lr: float = 3e-3
    weight_decay: float = 1e-4
    schedule: str = "cosine"  # cosine | constant
    warmup_epochs: float = 1.0
    patience: int = 10  # epochs without a better validation accuracy before stopping
    label_smoothing: float = 0.0
    drop_residual: float = 0.15  # residual planes: the fraction of training windows given without a residual
    seed: int = 0
    threads: int = 2
    net: dict[str, Any] = field(default_factory=dict)  # NetConfig overrides (widths, dropout, ...)
    progress: bool = True

    @classmethod
    def preset(cls, model: str, **overrides: Any) -> TrainConfig:
        """The settings each model is trained with; overrides replace single fields."""
        base: dict[str, dict[str, Any]] = {
            # the paper: Adam, lr 4e-5, cross-entropy, on the 3x224x224 colour scalograms
            "paper": dict(
                model="paper",
                features="paper",
                optimizer="adam",
                lr=4e-5,
                weight_decay=0.0,
                schedule="constant",
                warmup_epochs=0.0,
                batch_size=32,
                epochs=40,
                patience=8,
            ),
            "rbf": dict(model="rbf", features="paper", epochs=0),
            # ours: the compact planes at 16 Morlet scales (3x16x64: about as accurate as 32 scales, for
            # much less feature time) + the window's residual from the other eight channels and where it
            # is known (5x16x64: what tells a drift, and a normal window, from an engine transient),
            # stride-2 stem, 16-32-64-128 conv + BN, global pooling
            "production": dict(
                model="production",
                features="residual",
                feature_overrides=RESIDUAL16,
                net={"stem_stride": 2, "widths": (16, 32, 64, 128)},
            ),
        }
        if model not in base:
            raise ValueError(f"unknown model {model!r}: expected one of {', '.join(base)}")
        return cls(**{**base[model], **overrides})


@dataclass
class FitResult:
    net: nn.Module
    net_cfg: NetConfig
    spec: FeatureSpec
    history: dict[str, list[float]]
    best_epoch: int
    seconds: float


def lr_at(step: int, total: int, warmup: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then constant or cosine decay to 1 % of the peak."""
    if warmup and step < warmup:
        return cfg.lr * (step + 1) / warmup
    if cfg.schedule == "constant":
        return cfg.lr
    p = (step - warmup) / max(1, total - warmup)
    return cfg.lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * min(1.0, p))))


@torch.no_grad()
def predict_logits(net: nn.Module, x: np.ndarray, batch: int = 512) -> np.ndarray:
    net.eval()
    out = [net(torch.from_numpy(x[i : i + batch])).numpy() for i in range(0, len(x), batch)]
    return np.concatenate(out) if out else np.zeros((0, 7), np.float32)


def evaluate(net: nn.Module, x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(mean cross-entropy, accuracy)."""
    logits = torch.from_numpy(predict_logits(net, x))
    t = torch.from_numpy(y.astype(np.int64))
    return float(F.cross_entropy(logits, t)), float((logits.argmax(1) == t).float().mean())



def run_epoch(net: nn.Module, opt: torch.optim.Optimizer, xtr: np.ndarray, ytr: np.ndarray, order: np.ndarray,
              batch_size: int, steps: int, step: int, lr_of: Callable[[int], float],
              label_smoothing: float = 0.0) -> tuple[int, float, float]:
    """One epoch: ``steps`` minibatches of ``batch_size`` in ``order``, the learning rate ``lr_of(step)``
    at each; -> (the step count after it, the epoch's mean training loss, its training accuracy)."""
    run_loss, run_correct, seen = 0.0, 0, 0
    for b in range(steps):
        idx = order[b * batch_size : (b + 1) * batch_size]
        xb, yb = torch.from_numpy(xtr[idx]), torch.from_numpy(ytr[idx])
        for g in opt.param_groups:
            g["lr"] = lr_of(step)
        logits = net(xb)
        loss = F.cross_entropy(logits, yb, label_smoothing=label_smoothing)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        run_loss += float(loss.detach()) * len(idx)
        run_correct += int((logits.argmax(1) == yb).sum())
        seen += len(idx)
    return step, run_loss / max(seen, 1), run_correct / max(seen, 1)

def fit(
    cfg: TrainConfig, splits: Splits, *, train_x: np.ndarray | None = None, val_x: np.ndarray | None = None,
    on_epoch: Callable[[int, nn.Module], None] | None = None,
) -> FitResult:
    """Train ``cfg.model`` on ``splits.train``, early-stopping on ``splits.val``'s accuracy.

    ``on_epoch(epoch, net)``: called after each epoch's validation (a study's record of the net at
    every epoch); it must leave the net as it found it."""
    t0 = time.perf_counter()
    # -- setup and seeds
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    torch.set_num_threads(cfg.threads)

    # -- features (the monitor's own code) and labels
    spec = feature_spec(cfg.features, cfg.window)
    if cfg.feature_overrides:
        spec = replace(spec, **cfg.feature_overrides)
    xtr = features(splits.train, spec, drop_residual=cfg.drop_residual, seed=cfg.seed) if train_x is None else train_x
    xva = features(splits.val, spec) if val_x is None else val_x
    ytr = splits.train.label.astype(np.int64)
    yva = splits.val.label.astype(np.int64)

    # -- model
    net_cfg = NetConfig(cfg.model, *spec.shape)
    net_cfg = NetConfig.from_dict({**net_cfg.to_dict(), **cfg.net})
    net = build_net(net_cfg)
    history: dict[str, list[float]] = {
        k: [] for k in ("train_loss", "train_acc", "val_loss", "val_acc", "lr")
    }

    if isinstance(net, RBFNet):  # closed form: k-means centres, least-squares read-out
        fit_rbf(net, torch.from_numpy(xtr), ytr, seed=cfg.seed)
        net_cfg.n_centres = int(net.centres.shape[0])
        for name, (x, y) in {"train": (xtr, ytr), "val": (xva, yva)}.items():
            loss, acc = evaluate(net, x, y)
            history[f"{name}_loss"].append(loss)
            history[f"{name}_acc"].append(acc)
        history["lr"].append(0.0)
        return FitResult(net, net_cfg, spec, history, 0, time.perf_counter() - t0)

    # -- optimiser and schedule
    opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
    opt = opt_cls(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = max(1, len(xtr) // cfg.batch_size)
    total = steps_per_epoch * cfg.epochs
    warmup = int(cfg.warmup_epochs * steps_per_epoch)

    # -- the loop, with early stopping on validation accuracy
    best_acc, best_epoch, best_state = -1.0, -1, None
    step = 0
    bar = tqdm(range(cfg.epochs), desc=f"train {cfg.model}", disable=not cfg.progress, unit="epoch")
    for epoch in bar:
        net.train()
        order = rng.permutation(len(xtr))
        step, train_loss, train_acc = run_epoch(net, opt, xtr, ytr, order, cfg.batch_size, steps_per_epoch, step,
                                                lambda k: lr_at(k, total, warmup, cfg), cfg.label_smoothing)
        val_loss, val_acc = evaluate(net, xva, yva)
        history["train_loss"].append(train_loss)
        history["train_acc"].append(train_acc)
        history["val_loss"].append(val_loss)
        history["val_acc"].append(val_acc)
        history["lr"].append(opt.param_groups[0]["lr"])
        bar.set_postfix(loss=f"{train_loss:.3f}", val_acc=f"{val_acc:.4f}")
        if on_epoch is not None:
            on_epoch(epoch, net)
        if val_acc > best_acc:
            best_acc, best_epoch = val_acc, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        elif epoch - best_epoch >= cfg.patience:
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    return FitResult(net, net_cfg, spec, history, best_epoch, time.perf_counter() - t0)


# -- checkpoints carry the configs that rebuild the model


def save_checkpoint(path: str | Path, result: FitResult, cfg: TrainConfig, data: dict[str, Any]) -> None:
    torch.save(
        {
            "train_config": asdict(cfg),
            "net_config": result.net_cfg.to_dict(),
            "feature_spec": result.spec.to_dict(),
            "state_dict": result.net.state_dict(),
            "history": result.history,
            "best_epoch": result.best_epoch,
            "seconds": result.seconds,
            "data": data,
        },
        path,
    )


def load_checkpoint(path: str | Path) -> tuple[nn.Module, FeatureSpec, dict[str, Any]]:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    net_cfg = NetConfig.from_dict(ck["net_config"])
    net = build_net(net_cfg)
    net.load_state_dict(ck["state_dict"])
    net.eval()
    return net, FeatureSpec.from_dict(ck["feature_spec"]), ck


def dataset_info(ds: Dataset) -> dict[str, Any]:
    return {
        "seed": int(ds.seed),
        "windows": len(ds),
        "runs": int(len(np.unique(ds.run))),
        "per_class": np.bincount(ds.label, minlength=7).tolist(),
        "digest": dataset_digest(ds),
    }


def dataset_digest(ds: Dataset) -> str:
    """A fingerprint of the windows and their labels: the same seed and size make other windows once
    the simulator or the fault table changes (``faults.clear_of_rails``, for one, turns some biases'
    sign), and a checkpoint trained on them is stale."""
    h = hashlib.sha256(np.ascontiguousarray(ds.x, np.float32).tobytes())
    h.update(np.ascontiguousarray(ds.label, np.int64).tobytes())
    return h.hexdigest()[:16]
