"""ONNX export (one file, dynamic batch axis), static INT8 quantization, latency, the model card.

The exported graph takes the feature tensor ``features`` (batch, P, H, W) float32 and returns
``probabilities`` (batch, 7) (softmax inside the graph). Quantization is static: every Conv, Gemm
and MatMul gets per-channel symmetric INT8 weights and activations calibrated on training feature
tensors (min-max); the graph format (QDQ or QOperator) and the activation type are an
:class:`Int8Variant`, chosen by measurement in ``tools/build/build_model.py``.
:func:`graph_quantization` counts, from the graph itself, what a file quantizes: the card states it
and :func:`check_quantization_card` holds the two together.
"""

from __future__ import annotations

import hashlib
import json
import platform
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import helper, numpy_helper, shape_inference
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


QUANTIZED_OPS = ("Conv", "Gemm", "MatMul")  # every op of the CNN with weights
_QOPERATOR = {"QLinearConv": "Conv", "QGemm": "Gemm", "QLinearMatMul": "MatMul",
              "ConvInteger": "Conv", "MatMulInteger": "MatMul"}  # integer forms of QUANTIZED_OPS


@dataclass(frozen=True)
class Int8Variant:
    """How the graph is quantized. ``format``: "QDQ" (float ops between QuantizeLinear/DequantizeLinear
    pairs, which onnxruntime fuses into integer kernels) or "QOperator" (QLinearConv, QGemm,
    QLinearMatMul written into the file). ``activations``: "uint8" (asymmetric; onnxruntime's U8S8
    kernels) or "int8". ``reduce_range``: 7-bit weights, so that AVX2's 16-bit pair sums of
    u8 x s8 products cannot saturate."""

    format: str = "QDQ"
    activations: str = "uint8"
    reduce_range: bool = False

    @property
    def name(self) -> str:
        act = {"uint8": "U8S8", "int8": "S8S8"}[self.activations]
        return f"{self.format}-{act}" + ("-7bit" if self.reduce_range else "")

    @classmethod
    def from_name(cls, name: str) -> Int8Variant:
        for v in INT8_VARIANTS:
            if v.name == name:
                return v
        raise ValueError(f"unknown INT8 variant {name!r} (known: {', '.join(v.name for v in INT8_VARIANTS)})")


# The build's candidates, in the order that breaks a tie (QDQ first: onnxruntime's recommended
# format, which other runtimes read too).
INT8_VARIANTS = tuple(Int8Variant(f, a, r) for f in ("QDQ", "QOperator")
                      for a, r in (("uint8", False), ("int8", False), ("uint8", True)))


INT8_MIN_AGREEMENT = 0.995  # same class as fp32 on at least this share of the large test
INT8_MAX_BYTES = 150 * 1024
INT8_TIE = 0.05  # latencies within 5 % of the fastest are a tie, broken by agreement with fp32
INT8_RULE = (f"the fastest batch-9 variant (ONNX alone, one thread, candidates timed in turns) with agreement >= "
             f"{INT8_MIN_AGREEMENT:.1%} and file <= {INT8_MAX_BYTES // 1024} KB; latencies within {INT8_TIE:.0%} of "
             "the fastest are a tie, broken by the higher agreement, then by the candidates' order")


def choose_int8(candidates: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The candidate INT8_RULE picks from rows with ``variant``, ``bytes``, ``b9_ms`` and ``agreement``
    (the fp32 row, ``variant`` "fp32", is no candidate); None if none qualifies."""
    ok = [c for c in candidates if c["variant"] != "fp32" and c["agreement"] >= INT8_MIN_AGREEMENT
          and c["bytes"] <= INT8_MAX_BYTES]
    if not ok:
        return None
    fastest = min(c["b9_ms"] for c in ok)
    return max((c for c in ok if c["b9_ms"] <= fastest * (1 + INT8_TIE)), key=lambda c: c["agreement"])


def fold_static_shapes(fp32_path: str | Path, out_path: str | Path) -> Path:
    """The fp32 graph with the head's weight slices folded into initializers.

    The exporter slices the head's weight at run time, at ``Gather(Shape(pooled), 1)`` (the channel
    count, static but read from a tensor with a dynamic batch axis), so the quantizer would see two
    activations instead of two weights: no per-channel INT8 weights for the head. That Gather becomes
    a constant, onnxruntime's basic level folds the rest (with MatMul+Add fusion off: a Gemm whose C
    is another product's output is not quantized) and unused nodes are dropped.
    """
    import onnxruntime as ort

    model = onnx.load(str(fp32_path))
    inferred = shape_inference.infer_shapes(model)
    dims = {v.name: [d.dim_value if d.HasField("dim_value") else None for d in v.type.tensor_type.shape.dim]
            for v in (*inferred.graph.value_info, *inferred.graph.input, *inferred.graph.output)}
    made_by = {o: n for n in model.graph.node for o in n.output}
    consts = {n.output[0]: numpy_helper.to_array(n.attribute[0].t) for n in model.graph.node
              if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value"}
    nodes = []
    for n in model.graph.node:
        shape_of = made_by.get(n.input[0]) if n.op_type == "Gather" else None
        if shape_of is not None and shape_of.op_type == "Shape" and n.input[1] in consts:
            d = dims.get(shape_of.input[0])
            picked = np.asarray(d, dtype=object)[consts[n.input[1]]] if d else None
            if picked is not None and all(v is not None for v in np.atleast_1d(picked)):
                value = numpy_helper.from_array(np.asarray(picked, np.int64))
                nodes.append(helper.make_node("Constant", [], [n.output[0]], value=value))
                continue
        nodes.append(n)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    out_path = Path(out_path)
    staged = out_path.with_suffix(".stage.onnx")
    onnx.save(model, str(staged))
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC  # portable: no layout changes
    so.optimized_model_filepath = str(out_path)
    so.log_severity_level = 3
    try:
        ort.InferenceSession(str(staged), so, providers=["CPUExecutionProvider"],
                             disabled_optimizers=["MatMulAddFusion"])
    finally:
        staged.unlink(missing_ok=True)
    folded = onnx.load(str(out_path))
    used = {i for n in folded.graph.node for i in n.input} | {o.name for o in folded.graph.output}
    live = [n for n in folded.graph.node if any(o in used for o in n.output)]
    del folded.graph.node[:]
    folded.graph.node.extend(live)
    onnx.checker.check_model(folded)
    onnx.save(folded, str(out_path))
    return out_path


def quantize_int8(
    fp32_path: str | Path,
    int8_path: str | Path,
    calibration: np.ndarray,
    variant: Int8Variant = Int8Variant(),
    method: str = "minmax",
) -> Path:
    """Static INT8 of every Conv, Gemm and MatMul: per-channel symmetric int8 weights, activations
    of ``variant.activations`` calibrated on ``calibration`` (feature tensors), in ``variant.format``.
    Raises if any of those ops is left float (:func:`graph_quantization`)."""
    fp32_path, int8_path = Path(fp32_path), Path(int8_path)
    folded, pre = int8_path.with_suffix(".folded.onnx"), int8_path.with_suffix(".pre.onnx")
    methods = {
        "minmax": CalibrationMethod.MinMax,
        "entropy": CalibrationMethod.Entropy,
        "percentile": CalibrationMethod.Percentile,
    }
    act = {"uint8": QuantType.QUInt8, "int8": QuantType.QInt8}[variant.activations]
    try:
        fold_static_shapes(fp32_path, folded)
        # shape inference only: the graph is already optimized (another pass would fuse MatMul+Add again)
        quant_pre_process(str(folded), str(pre), skip_symbolic_shape=True, skip_optimization=True)
        quantize_static(
            str(pre),
            str(int8_path),
            FeatureReader(calibration),
            quant_format=QuantFormat.QDQ if variant.format == "QDQ" else QuantFormat.QOperator,
            per_channel=True,
            reduce_range=variant.reduce_range,
            activation_type=act,
            weight_type=QuantType.QInt8,
            op_types_to_quantize=list(QUANTIZED_OPS),
            calibrate_method=methods[method],
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
    finally:
        folded.unlink(missing_ok=True)
        pre.unlink(missing_ok=True)
    left = {op: c["float"] for op, c in graph_quantization(int8_path)["ops"].items() if c["float"]}
    if left:
        raise RuntimeError(f"{int8_path}: left float by the quantizer: {left}")
    return int8_path


_TYPE_NAMES = {onnx.TensorProto.FLOAT: "float32", onnx.TensorProto.INT8: "int8", onnx.TensorProto.UINT8: "uint8",
               onnx.TensorProto.INT32: "int32", onnx.TensorProto.INT64: "int64"}


def graph_quantization(path: str | Path) -> dict[str, Any]:
    """What an ONNX file quantizes, counted from its graph.

    ``ops``: for Conv, Gemm and MatMul, how many nodes are quantized (QDQ: the data and the weight
    input both come from a DequantizeLinear; QOperator: QLinearConv, QGemm, QLinearMatMul or the
    *Integer ops) and how many are float. ``nodes``: the count of each quantization op type
    (QuantizeLinear, DequantizeLinear, QLinear*, QGemm, *Integer). ``initializer_elements``: the
    stored elements by data type. ``weights``: the integer weight tensors (rank >= 2) by their
    scale: ``per_channel`` or ``per_tensor``, and their data types. ``activation_types``: the data
    types of the QuantizeLinear outputs and of the QOperator nodes' data inputs' zero points.
    """
    model = onnx.load(str(path))
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    made_by = {o: n for n in g.node for o in n.output}
    elements: dict[str, int] = {}
    for t in g.initializer:
        name = _TYPE_NAMES.get(t.data_type, onnx.TensorProto.DataType.Name(t.data_type).lower())
        elements[name] = elements.get(name, 0) + int(np.prod(t.dims, dtype=np.int64))
    ops = {op: {"quantized": 0, "float": 0} for op in QUANTIZED_OPS}
    nodes: dict[str, int] = {}
    weights = {"per_channel": 0, "per_tensor": 0, "types": set()}
    acts: set[str] = set()

    def dequantized(name: str) -> bool:
        n = made_by.get(name)
        return n is not None and n.op_type == "DequantizeLinear"

    for n in g.node:
        if n.op_type in ("QuantizeLinear", "DequantizeLinear") or n.op_type in _QOPERATOR:
            nodes[n.op_type] = nodes.get(n.op_type, 0) + 1
        if n.op_type in QUANTIZED_OPS:
            quantized = len(n.input) > 1 and dequantized(n.input[0]) and dequantized(n.input[1])
            ops[n.op_type]["quantized" if quantized else "float"] += 1
        elif n.op_type in _QOPERATOR:
            ops[_QOPERATOR[n.op_type]]["quantized"] += 1
            if n.op_type.startswith("QLinear") or n.op_type == "QGemm":  # (x, x_scale, x_zero_point, w, ...)
                zp = inits.get(n.input[2]) if len(n.input) > 2 else None
                if zp is not None:
                    acts.add(_TYPE_NAMES.get(zp.data_type, str(zp.data_type)))
        if n.op_type == "QuantizeLinear" and len(n.input) > 2 and n.input[2] in inits:
            acts.add(_TYPE_NAMES.get(inits[n.input[2]].data_type, str(inits[n.input[2]].data_type)))
        for i, name in enumerate(n.input):  # a weight: an integer initializer of rank >= 2, its scale next
            t = inits.get(name)
            if t is None or len(t.dims) < 2 or t.data_type not in (onnx.TensorProto.INT8, onnx.TensorProto.UINT8):
                continue
            scale = inits.get(n.input[i + 1]) if i + 1 < len(n.input) else None
            per_channel = scale is not None and int(np.prod(scale.dims, dtype=np.int64)) > 1
            weights["per_channel" if per_channel else "per_tensor"] += 1  # type: ignore[operator]
            weights["types"].add(_TYPE_NAMES[t.data_type])  # type: ignore[union-attr]
    return {
        "ops": ops,
        "nodes": dict(sorted(nodes.items())),
        "initializer_elements": dict(sorted(elements.items())),
        "weights": {"per_channel": weights["per_channel"], "per_tensor": weights["per_tensor"],
                    "types": sorted(weights["types"])},  # type: ignore[arg-type]
        "activation_types": sorted(acts),
    }


def quantization_card(path: str | Path, variant: Int8Variant, calibration: str, **extra: Any) -> dict[str, Any]:
    """The card's ``quantization`` section of an INT8 file: the variant, and what the graph holds
    (:func:`graph_quantization`) with the summary fields written from those counts."""
    graph = graph_quantization(path)
    quantized = [op for op, c in graph["ops"].items() if c["quantized"]]
    w = graph["weights"]
    return {
        "variant": variant.name,
        "format": variant.format,
        "per_channel": bool(w["per_channel"]) and not w["per_tensor"],
        "weights": f"{'/'.join(w['types']) or 'none'} (symmetric"
        + (", 7-bit range" if variant.reduce_range else "") + ")",
        "activations": "/".join(graph["activation_types"]) or "float32",
        "calibration": calibration,
        "op_types": quantized,
        "graph": graph,
        **extra,
    }


def check_quantization_card(card: dict[str, Any], path: str | Path) -> list[str]:
    """How an INT8 card's ``quantization`` section disagrees with the file's graph (empty: it agrees)."""
    q = card.get("quantization") or {}
    graph = graph_quantization(path)
    problems = []
    if q.get("graph") != graph:
        problems.append(f"quantization.graph {q.get('graph')} != the graph's {graph}")
    quantized = [op for op, c in graph["ops"].items() if c["quantized"]]
    floating = {op: c["float"] for op, c in graph["ops"].items() if c["float"]}
    if list(q.get("op_types") or []) != quantized:
        problems.append(f"quantization.op_types {q.get('op_types')} != quantized in the graph {quantized}")
    if floating:
        problems.append(f"ops left float in the graph: {floating}")
    w = graph["weights"]
    if q.get("per_channel") != (bool(w["per_channel"]) and not w["per_tensor"]):
        problems.append(f"quantization.per_channel {q.get('per_channel')} but the graph's weights are {w}")
    if not str(q.get("weights", "")).startswith("/".join(w["types"]) or "none"):
        problems.append(f"quantization.weights {q.get('weights')!r} but the graph's weight types are {w['types']}")
    if q.get("activations") != ("/".join(graph["activation_types"]) or "float32"):
        problems.append(f"quantization.activations {q.get('activations')!r} but the graph quantizes activations "
                        f"to {graph['activation_types']}")
    has_q = any(k in graph["nodes"] for k in ("QuantizeLinear", "DequantizeLinear"))
    if q.get("format") == "QDQ" and (not has_q or any(k in graph["nodes"] for k in _QOPERATOR)):
        problems.append(f"quantization.format QDQ but the graph's quantization nodes are {graph['nodes']}")
    if q.get("format") == "QOperator" and not any(k in graph["nodes"] for k in _QOPERATOR):
        problems.append(f"quantization.format QOperator but the graph's quantization nodes are {graph['nodes']}")
    return problems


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


def onnx_latencies(
    paths: dict[str, Path], x: np.ndarray, batches: Sequence[int] = (1, 9), min_time: float = 1.0
) -> dict[str, dict[int, float]]:
    """Median ms per call of each ONNX file at each batch size, one intra-op thread, the files and
    batch sizes timed in turns (:func:`canmon.perf.measure`) so that other load hits them alike."""
    from canmon.perf import measure

    sessions = {name: session(path, threads=1) for name, path in paths.items()}
    cases = {f"{name}|{b}": (lambda s=s, b=b: s.run(None, {INPUT_NAME: x[:b]}))
             for name, s in sessions.items() for b in batches}
    stats = measure(cases, min_time * len(cases))
    return {name: {b: stats[f"{name}|{b}"]["median_ms"] for b in batches} for name in paths}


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
