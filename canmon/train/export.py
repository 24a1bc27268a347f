"""ONNX export (one file, dynamic batch axis), static INT8 quantization, latency, the model card.

The exported graph takes the feature tensor ``features`` (batch, P, H, W) float32 and returns
``probabilities`` (batch, 7) (softmax inside the graph). Quantization is static QDQ with
per-channel weights, calibrated on training feature tensors; which op types are quantized is a
parameter, chosen by measurement in ``tools/build/build_model.py``.
"""

from __future__ import annotations

import hashlib
import json
import platform
import warnings
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process
from torch import nn

from canmon import __version__
from canmon.channels import SAMPLE_RATE_HZ
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES
from canmon.perf import median_ms

INPUT_NAME = "features"
OUTPUT_NAME = "probabilities"
OPSET = 17
CARD_FORMAT = "canmon-model-card"
CARD_VERSION = 1


class _WithSoftmax(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.net(x), dim=1)


def export_onnx(net: nn.Module, spec: FeatureSpec, path: str | Path, opset: int = OPSET) -> Path:
    """Write ``net`` (+ softmax) as ONE self-contained ONNX file with a dynamic batch axis.

    Uses the TorchScript exporter (``dynamo=False``): it writes weights inline, whereas torch
    2.13's default dynamo exporter writes them to an external ``.onnx.data`` file.
    """
    path = Path(path)
    model = _WithSoftmax(net).eval()
    dummy = torch.zeros(2, *spec.shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
    onnx.checker.check_model(str(path))
    if any(Path(str(path) + s).exists() for s in (".data",)):
        raise RuntimeError(f"{path}: the exporter wrote external data; the model must be one file")
    return path


class FeatureReader(CalibrationDataReader):
    """Feeds calibration feature tensors to ``quantize_static`` in batches."""

    def __init__(self, x: np.ndarray, batch: int = 64) -> None:
        self.x = np.ascontiguousarray(x, np.float32)
        self.batch = batch
        self.i = 0

    def get_next(self) -> dict[str, np.ndarray] | None:
        if self.i >= len(self.x):
            return None
        b = self.x[self.i : self.i + self.batch]
        self.i += self.batch
        return {INPUT_NAME: b}

    def rewind(self) -> None:
        self.i = 0


def quantize_int8(
    fp32_path: str | Path,
    int8_path: str | Path,
    calibration: np.ndarray,
    op_types: Sequence[str] = ("Conv", "Gemm"),
    nodes_to_exclude: Sequence[str] = (),
    method: str = "minmax",
) -> Path:
    """Static INT8 (QDQ, per-channel, signed weights and activations) of the op types given."""
    fp32_path, int8_path = Path(fp32_path), Path(int8_path)
    pre = int8_path.with_suffix(".pre.onnx")
    quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
    methods = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }
    try:
        quantize_static(
            str(pre),
            str(int8_path),
            FeatureReader(calibration),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QInt8,
            weight_type=QuantType.QInt8,
            op_types_to_quantize=list(op_types),
            nodes_to_exclude=list(nodes_to_exclude),
            calibrate_method=methods[method],
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
    finally:
        pre.unlink(missing_ok=True)
    return int8_path


def session(path: str | Path, threads: int = 1) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def run_onnx(sess: ort.InferenceSession, x: np.ndarray, batch: int = 1024) -> np.ndarray:
    out = [sess.run(None, {INPUT_NAME: x[i : i + batch]})[0] for i in range(0, len(x), batch)]
    return np.concatenate(out) if out else np.zeros((0, len(CLASS_NAMES)), np.float32)


def onnx_latency(
    path: str | Path, x: np.ndarray, batches: Sequence[int] = (1, 9), reps: int = 200
) -> dict[int, float]:
    """Median ms per call of the ONNX model at each batch size, one intra-op thread."""
    sess = session(path, threads=1)
    return {b: median_ms(lambda b=b: sess.run(None, {INPUT_NAME: x[:b]}), reps=reps) for b in batches}


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def tool_versions() -> dict[str, str]:
    import onnxruntime.quantization  # noqa: F401  (same package as ort)
    import scipy

    return {
        "canmon": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnx": onnx.__version__,
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
    }


def make_card(
    onnx_path: str | Path,
    spec: FeatureSpec,
    *,
    name: str,
    quantization: dict[str, Any],
    training: dict[str, Any],
    data: dict[str, Any],
    metrics: dict[str, Any],
) -> dict[str, Any]:
    """The model card: everything the monitor needs to rebuild the inputs and check the file."""
    onnx_path = Path(onnx_path)
    model = onnx.load(str(onnx_path))
    opset = max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx"))
    return {
        "format": CARD_FORMAT,
        "format_version": CARD_VERSION,
        "name": name,
        "created_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "classes": list(CLASS_NAMES),
        "window": spec.window,
        "sample_rate_hz": SAMPLE_RATE_HZ,
        "feature_spec": spec.to_dict(),
        "input": {"name": INPUT_NAME, "shape": ["batch", *spec.shape], "dtype": "float32"},
        "output": {
            "name": OUTPUT_NAME,
            "shape": ["batch", len(CLASS_NAMES)],
            "dtype": "float32",
            "meaning": "class probabilities (softmax), columns in the order of 'classes'",
        },
        "onnx": {
            "file": onnx_path.name,
            "sha256": sha256(onnx_path),
            "bytes": onnx_path.stat().st_size,
            "opset": opset,
        },
        "quantization": quantization,
        "training": training,
        "data": data,
        "metrics": metrics,
        "tools": tool_versions(),
    }


def write_card(card: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(card, indent=2) + "\n")
