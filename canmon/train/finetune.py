"""Fitting the shipped CNN to another engine: its weights back from the ONNX file, a fine-tune on
windows of that engine (``canmon.learn.windows.recorded_windows``), the export into a bundle.

- :func:`shipped_net`: the shipped production CNN as a torch module, its weights read from the fp32
  ONNX file's initializers. The export folded each BatchNorm into the Conv before it, so the Convs
  get the folded weights and biases and the BatchNorms become identities; the net computes the
  file's logits (:func:`onnx_logits`) to float32 rounding.
- :func:`fresh_net`: the same architecture, freshly initialised (training from scratch, to measure
  against).
- :func:`finetune`: training as :func:`canmon.train.fit.fit` trains (cross-entropy, Adam with weight
  decay, cosine learning rate, early stopping on validation accuracy, the residual withheld from some
  training windows), from the net given; the BatchNorms frozen in eval mode (the folded net has no
  batch statistics left to adapt, and a few thousand windows would move them more than they teach).
- :func:`export_bundle_cnn`: fp32 ONNX, static INT8 of every Conv, Gemm and MatMul in the shipped
  build's variant (format, activation type),
  the model cards as ``tools/build/build_model.py`` writes them, naming the residual model the
  windows' residuals came from, with metrics on the validation windows.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn
from tqdm import tqdm

from canmon.classifier import Classifier
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES
from canmon.paths import MODELS_DIR
from canmon.perf import median_ms
from canmon.redundancy.residual import STEP
from canmon.sim.dataset import Dataset
from canmon.train import export as ex
from canmon.train.data import features
from canmon.train.fit import TrainConfig, dataset_info, evaluate, lr_at, predict_logits, run_epoch
from canmon.train.metrics import Scores
from canmon.train.nets import ConvBlock, NetConfig, ProductionCNN, n_params

__all__ = ["EPOCHS", "LOGITS_ATOL", "LOGITS_RTOL", "LR", "SCRATCH_LR", "SHIPPED_FP32", "SHIPPED_INT8",
           "card_net_config", "export_bundle_cnn", "finetune", "fresh_net", "net_config_of", "onnx_logits",
           "shipped_net", "shipped_variant"]

SHIPPED_FP32 = MODELS_DIR / "canmon-production-fp32.onnx"
SHIPPED_INT8 = MODELS_DIR / "canmon-production-int8.onnx"  # its card says which op types the build quantized
# torch against onnxruntime on the fp32 file, in logits: 1e-4, and 1e-5 of the logit (float32 rounding of
# two conv implementations: the shipped net's logits reach |120|, where ten float32 steps are 7.6e-5)
LOGITS_ATOL = 1e-4
LOGITS_RTOL = 1e-5
CALIBRATION_WINDOWS = 1024  # INT8 calibration feature tensors, as the shipped build's
# canmon learn's fine-tune (with canmon.learn.windows.WINDOWS_PER_CLASS): on a second engine, more epochs or
# windows gained nothing and a fresh net trained as long was worse (tools/studies/finetune_study.py)
EPOCHS = 10
LR = 1e-3
SCRATCH_LR = 3e-3  # a fresh net's (fit's production preset)


def _card(card: str | Path | dict[str, Any] | None, model: Path) -> dict[str, Any]:
    if isinstance(card, dict):
        return card
    path = Path(card) if card is not None else model.with_suffix(".json")
    try:
        out = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"model card {path}: not readable JSON ({e})") from None
    if not isinstance(out, dict):
        raise ValueError(f"model card {path}: must be a JSON object")
    return out


def card_net_config(card: dict[str, Any]) -> NetConfig:
    """The production net's config a card records (``training.net``, as build_model writes it)."""
    net = card.get("training", {}).get("net")
    if not isinstance(net, dict):
        raise ValueError(f"model card {card.get('name')!r}: no training.net (the net config that rebuilds it)")
    cfg = NetConfig.from_dict(net)
    if cfg.arch != "production":
        raise ValueError(f"model card {card.get('name')!r}: net arch {cfg.arch!r}, expected 'production'")
    return cfg


def fresh_net(card: str | Path | dict[str, Any] | None = None, seed: int = 0) -> ProductionCNN:
    """A freshly initialised production CNN (torch seed ``seed``) of the net config of ``card`` (default:
    the shipped fp32 model's card): the from-scratch baseline against :func:`shipped_net`."""
    cfg = card_net_config(_card(card, SHIPPED_FP32))
    torch.manual_seed(seed)
    return ProductionCNN(cfg)


def shipped_net(onnx_fp32: str | Path = SHIPPED_FP32, card: str | Path | dict[str, Any] | None = None) -> ProductionCNN:
    """The production CNN of an fp32 ONNX file (default: the shipped one) with its weights.

    ``card``: the model card whose ``training.net`` rebuilds the architecture (default: the file's
    own, same stem ``.json``). The export folded each BatchNorm into the Conv before it (weight
    scaled, a bias added), so each Conv here gets the folded weight and a bias, and each BatchNorm
    is made an identity (weight 1, bias 0, running mean 0, running variance 1 - eps: exactly 1 after
    its eps is added). The net is returned in eval mode.
    """
    path = Path(onnx_fp32)
    cfg = card_net_config(_card(card, path))
    try:
        model = onnx.load(str(path))
    except Exception as e:  # onnx raises its own types (a protobuf DecodeError for a file that is not one)
        raise ValueError(f"model file {path}: not a readable ONNX model ({e})") from None
    init = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    convs = [n for n in model.graph.node if n.op_type == "Conv"]
    net = ProductionCNN(cfg)
    blocks = [b for b in net.features if isinstance(b, ConvBlock)]
    if len(convs) != len(blocks):
        raise ValueError(f"model file {path}: {len(convs)} Conv nodes, the card's net has {len(blocks)} conv blocks")
    with torch.no_grad():
        for node, block in zip(convs, blocks):
            old, bn = block[0], block[1]
            if len(node.input) < 3 or node.input[1] not in init or node.input[2] not in init:
                raise ValueError(f"model file {path}: Conv {node.name!r} has no folded weight and bias initializers")
            w, b = init[node.input[1]], init[node.input[2]]
            if tuple(w.shape) != tuple(old.weight.shape):
                raise ValueError(f"model file {path}: Conv {node.name!r} weight {w.shape}, the card's net "
                                 f"{tuple(old.weight.shape)}")
            conv = nn.Conv2d(old.in_channels, old.out_channels, old.kernel_size, stride=old.stride,
                             padding=old.padding, bias=True)
            conv.weight.copy_(torch.from_numpy(w.copy()))
            assert conv.bias is not None
            conv.bias.copy_(torch.from_numpy(b.copy()))
            block[0] = conv
            bn.weight.fill_(1.0)
            bn.bias.zero_()
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        weight, bias = _head(model, init, path)
        if weight.shape != tuple(net.head.weight.shape) or bias.shape != tuple(net.head.bias.shape):
            raise ValueError(f"model file {path}: head {weight.shape} + {bias.shape}, the card's net "
                             f"{tuple(net.head.weight.shape)}")
        net.head.weight.copy_(torch.from_numpy(weight))
        net.head.bias.copy_(torch.from_numpy(bias))
    return net.eval()


def _head(model: onnx.ModelProto, init: dict[str, np.ndarray], path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The dense head's (7, 2C) weight and (7,) bias. The head is two products (mean-pooled features,
    then max-pooled ones with the bias: ``ProductionCNN.forward``); the export keeps the whole weight
    as ``net.head.weight`` and slices it in the graph, or (the constant halves) stores each half as
    the MatMul's (C, 7) and the Gemm's (7, C) (transB) initializer."""
    by_output = {o: n for n in model.graph.node for o in n.output}
    gemm = [n for n in model.graph.node if n.op_type == "Gemm"]
    if len(gemm) != 1 or len(gemm[0].input) < 3 or gemm[0].input[2] not in init:
        raise ValueError(f"model file {path}: expected one Gemm (the head's max-pooled half, with its bias)")
    bias = init[gemm[0].input[2]].astype(np.float32).copy()
    if "net.head.weight" in init:
        return init["net.head.weight"].astype(np.float32).copy(), bias
    matmul = [n for n in model.graph.node if n.op_type == "MatMul"]
    if len(matmul) != 1 or matmul[0].input[1] not in init or gemm[0].input[1] not in init:
        raise ValueError(f"model file {path}: expected the head's weight as 'net.head.weight' or as the "
                         "initializers of one MatMul and one Gemm")
    src = {by_output[i].op_type if i in by_output else "" for i in (matmul[0].input[0], gemm[0].input[0])}
    if src != {"ReduceMean", "ReduceMax"} or by_output[matmul[0].input[0]].op_type != "ReduceMean":
        raise ValueError(f"model file {path}: the head's MatMul must read the mean-pooled features, its Gemm "
                         "the max-pooled ones")
    trans_b = {a.name: onnx.helper.get_attribute_value(a) for a in gemm[0].attribute}.get("transB", 0)
    peak = init[gemm[0].input[1]]
    mean = init[matmul[0].input[1]].T
    return np.concatenate([mean, peak if trans_b else peak.T], axis=1).astype(np.float32), bias


def onnx_logits(onnx_path: str | Path, x: np.ndarray, batch: int = 1024) -> np.ndarray:
    """The logits (n, 7) an exported model computes for feature tensors ``x``: its graph run up to
    the softmax's input (the file's output is the probabilities)."""
    model = onnx.load(str(onnx_path))
    soft = [n for n in model.graph.node if n.op_type == "Softmax"]
    if len(soft) != 1:
        raise ValueError(f"model file {onnx_path}: {len(soft)} Softmax nodes, expected one")
    name = soft[0].input[0]
    model.graph.output.insert(0, onnx.helper.make_tensor_value_info(name, onnx.TensorProto.FLOAT, None))
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    out = [sess.run([name], {ex.INPUT_NAME: x[i : i + batch]})[0] for i in range(0, len(x), batch)]
    return np.concatenate(out) if out else np.zeros((0, len(CLASS_NAMES)), np.float32)


def net_config_of(net: nn.Module, spec: FeatureSpec) -> NetConfig:
    """The NetConfig that rebuilds a production net's architecture (for its card's ``training.net``)."""
    if not isinstance(net, ProductionCNN):
        raise ValueError(f"{type(net).__name__}: only a ProductionCNN is exported into a bundle")
    convs = [b[0] for b in net.features]
    return NetConfig("production", *spec.shape, n_classes=net.head.out_features,
                     widths=tuple(int(c.out_channels) for c in convs), stem_stride=int(convs[0].stride[0]),
                     dropout=float(net.drop.p))


def _freeze_batchnorm(net: nn.Module) -> None:
    """BatchNorms in eval mode (their running statistics used, not updated), their affine parameters fixed."""
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
            for p in m.parameters():
                p.requires_grad_(False)


def finetune(
    net: nn.Module, train: Dataset, val: Dataset, spec: FeatureSpec, *, epochs: int = EPOCHS, lr: float = LR,
    seed: int = 0, progress: bool = True, batch_size: int = 128, weight_decay: float = 1e-4, patience: int = 10,
    drop_residual: float = 0.15, freeze_bn: bool = True, threads: int = 2,
    train_x: np.ndarray | None = None, val_x: np.ndarray | None = None,
) -> tuple[nn.Module, dict[str, Any]]:
    """Train ``net`` on ``train``, early-stopping on ``val``'s accuracy; -> (the net of the best
    validation epoch, or the net as given if no epoch beat it; its history).

    As :func:`canmon.train.fit.fit` trains: features by :func:`canmon.train.data.features` (the
    residual withheld from ``drop_residual`` of the training windows), cross-entropy, AdamW, a cosine
    learning rate from ``lr`` to 1 % of it (no warm-up: the weights are trained already), stopping
    after ``patience`` epochs without a better validation accuracy. ``freeze_bn``: BatchNorms in
    eval mode with fixed parameters (for :func:`shipped_net`, whose BatchNorms are identities);
    False trains them too (for :func:`fresh_net`, at SCRATCH_LR). ``train_x`` / ``val_x``: their feature tensors,
    if already made. The history holds fit's per-epoch lists, ``start_val_acc`` (before training),
    ``best_epoch`` (0-based; -1: the start), ``seconds`` and ``feature_seconds``.
    """
    if not len(val):
        raise ValueError("finetune needs validation windows: early stopping chooses the epoch on them")
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    torch.set_num_threads(threads)
    xtr = features(train, spec, drop_residual=drop_residual, seed=seed) if train_x is None else train_x
    xva = features(val, spec) if val_x is None else val_x
    ytr, yva = train.label.astype(np.int64), val.label.astype(np.int64)
    t_feat = time.perf_counter() - t0

    cfg = TrainConfig(lr=lr, epochs=epochs, schedule="cosine", warmup_epochs=0.0)
    params = [p for p in net.parameters() if p.requires_grad]
    if freeze_bn:
        bn_params = {id(p) for m in net.modules() if isinstance(m, nn.BatchNorm2d) for p in m.parameters()}
        params = [p for p in params if id(p) not in bn_params]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    steps_per_epoch = max(1, len(xtr) // batch_size)
    total = steps_per_epoch * epochs
    history: dict[str, Any] = {k: [] for k in ("train_loss", "train_acc", "val_loss", "val_acc", "lr")}
    _, start_acc = evaluate(net, xva, yva)
    history["start_val_acc"] = start_acc
    best_acc, best_epoch = start_acc, -1
    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    step = 0
    bar = tqdm(range(epochs), desc="fine-tune", disable=not progress, unit="epoch")
    for epoch in bar:
        net.train()
        if freeze_bn:
            _freeze_batchnorm(net)
        order = rng.permutation(len(xtr))
        step, train_loss, train_acc = run_epoch(net, opt, xtr, ytr, order, batch_size, steps_per_epoch, step,
                                                lambda k: lr_at(k, total, 0, cfg))
        val_loss, val_acc = evaluate(net, xva, yva)
        history["train_loss"].append(train_loss)
        history["train_acc"].append(train_acc)
        history["val_loss"].append(val_loss)
        history["val_acc"].append(val_acc)
        history["lr"].append(opt.param_groups[0]["lr"])
        bar.set_postfix(loss=f"{train_loss:.3f}", val_acc=f"{val_acc:.4f}")
        if val_acc > best_acc:
            best_acc, best_epoch = val_acc, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        elif epoch - best_epoch >= patience:
            break
    net.load_state_dict(best_state)
    net.eval()
    history["best_epoch"] = best_epoch
    history["best_val_acc"] = best_acc
    history["seconds"] = round(time.perf_counter() - t0, 2)
    history["feature_seconds"] = round(t_feat, 2)
    return net, history


def shipped_variant(int8_card: str | Path | dict[str, Any] | None = None) -> ex.Int8Variant:
    """The INT8 variant the shipped build chose (its card's ``quantization.variant``)."""
    card = _card(int8_card, SHIPPED_INT8)
    name = card.get("quantization", {}).get("variant")
    if not isinstance(name, str):
        raise ValueError(f"model card {card.get('name')!r}: no quantization.variant")
    return ex.Int8Variant.from_name(name)


def _metrics(int8: Path, fp32: Path, val: Dataset) -> dict[Path, dict[str, Any]]:
    """Each file's scores on the validation windows through the monitor's loading code, its agreement
    with the fp32 file, and its latency (features included, one thread)."""
    preds, lats = {}, {}
    k = min(9, len(val))
    for path in (fp32, int8):
        with Classifier.load(path, expected_window=val.window) as clf:
            preds[path] = clf.classify(val.x, val.channel, residual=val.residual)[0]
            lats[path] = {f"b{b}_ms": median_ms(lambda b=b: clf.classify(val.x[:b], val.channel[:b],
                                                                          residual=val.residual[:b]), reps=200)
                          for b in sorted({1, k})}
    out = {}
    for path in (fp32, int8):
        s = Scores(path.stem, val.label.astype(int), preds[path], val.snr)
        out[path] = {
            "test_set": f"validation windows: {len(val)}, {len(np.unique(val.run))} runs",
            "overall": round(s.overall, 5),
            "per_class": dict(zip(CLASS_NAMES, np.round(s.per_class(), 5).tolist())),
            "per_class_snr_ge_5": dict(zip(CLASS_NAMES, np.round(s.per_class(s.high_snr_mask()), 5).tolist())),
            "agreement_with_fp32": round(float((preds[path] == preds[fp32]).mean()), 5),
            "latency_one_thread_features_included": lats[path],
        }
    return out


def export_bundle_cnn(
    net: nn.Module, spec: FeatureSpec, calib: Dataset, out_dir: str | Path, *, name: str,
    residual_card: dict[str, Any], lever_kind: str, val: Dataset | None = None, residual_file: str | None = None,
    training: dict[str, Any] | None = None, data: dict[str, Any] | None = None,
    variant: ex.Int8Variant | None = None,
) -> Path:
    """Write ``{name}-fp32.onnx`` and ``{name}-int8.onnx`` with their cards into ``out_dir``; -> the INT8 file.

    The fp32 file is one self-contained ONNX file, checked against the torch net (logits within
    LOGITS_ATOL + LOGITS_RTOL on ``calib``'s windows). The INT8 file quantizes every Conv, Gemm and
    MatMul (:func:`canmon.train.export.quantize_int8`: per-channel int8 weights) in the variant the
    shipped INT8 card names (``variant`` to override), activations calibrated on up to
    CALIBRATION_WINDOWS of ``calib``'s feature tensors (training windows); its card's quantization
    section counts what the graph quantizes (:func:`canmon.train.export.quantization_card`). The
    cards are :func:`canmon.train.export.make_card`'s,
    with ``residual`` = {file, sha256, step, lever} naming the residual model the windows' residuals came
    from (``residual_card``: that model's card, ``ResidualModel.card``, for its sha256; ``residual_file``
    its file name, else the card's ``file``), ``lever_kind`` the lever model's (``canmon.bundle``
    checks both against the bundle's parts). ``training``: what the caller records of the fit (the
    net config is added); ``data``: of the windows (default: their sizes and digests). With ``val``,
    the cards' metrics are the INT8 model's on those windows: overall, per class, per class at SNR >= 5,
    agreement with fp32, latency at batch 1 and 9. Both files are loaded by
    :meth:`canmon.classifier.Classifier.load`, whose checks (classes, window, feature spec) they pass.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if "sha256" not in residual_card:
        raise ValueError("residual_card: needs the residual model's 'sha256' (ResidualModel.card)")
    net.eval()
    fp32, int8 = out / f"{name}-fp32.onnx", out / f"{name}-int8.onnx"
    ex.export_onnx(net, spec, fp32)
    rows = np.random.default_rng(0).permutation(len(calib))[:CALIBRATION_WINDOWS]
    xcal = features(calib.subset(rows), spec)
    want, got = predict_logits(net, xcal), onnx_logits(fp32, xcal)
    if not np.allclose(got, want, atol=LOGITS_ATOL, rtol=LOGITS_RTOL):
        raise RuntimeError(f"{fp32}: ONNX fp32 and torch logits differ by {float(np.abs(got - want).max()):.2e} "
                           f"(more than {LOGITS_ATOL} + {LOGITS_RTOL} of the logit)")
    chosen = variant if variant is not None else shipped_variant()
    ex.quantize_int8(fp32, int8, xcal, chosen)
    quant = ex.quantization_card(
        int8, chosen, f"{len(xcal)} training feature tensors, min-max",
        rule="the shipped build's choice (models/canmon-production-int8.json: quantization.variant)"
        if variant is None else "given by the caller")
    train_info = {**(training or {}), "net": net_config_of(net, spec).to_dict(), "params": n_params(net)}
    data_info = data if data is not None else {"calibration": dataset_info(calib),
                                               **({"val": dataset_info(val)} if val is not None else {})}
    res_file = residual_file if residual_file is not None else residual_card.get("file")
    residual = {"file": res_file, "sha256": residual_card["sha256"], "step": STEP, "lever": lever_kind}
    cards = {}
    for path in (fp32, int8):
        card = ex.make_card(path, spec, name=path.stem, quantization=quant if path == int8 else {"format": "none"},
                            training=train_info, data=data_info, metrics={})
        card["residual"] = residual
        ex.write_card(card, path.with_suffix(".json"))
        cards[path] = card
        with Classifier.load(path, expected_window=spec.window):  # the monitor's checks of file and card
            pass
    if val is not None and len(val):
        for path, m in _metrics(int8, fp32, val).items():
            cards[path]["metrics"] = m
            ex.write_card(cards[path], path.with_suffix(".json"))
    return int8
