"""INT8 on this CPU: what the shipped variant's speed depends on (docs/decisions/int8.md's table).

    .venv/bin/python tools/studies/int8_study.py [--min-time 1.0] [--work build/models]

Times, ONNX alone, one intra-op thread, batch 9 of the large test's feature tensors (interleaved
turns, ``canmon.perf.measure``), against the shipped fp32 file at onnxruntime's default level
(ORT_ENABLE_ALL):

- the build's INT8 candidates (``<work>/int8-<variant>.onnx``, written by tools/build/build_model.py;
  QDQ against QOperator, uint8 against int8 activations, 7-bit weights);
- the shipped INT8 file and the fp32 file at each graph optimization level, with a static batch of
  9, and saved optimized offline then loaded with optimizations off;
- dynamic quantization (``quantize_dynamic``: ConvInteger and MatMulInteger with float rescaling),
  with its agreement with fp32.

Needs the train extra (onnx, torch). Prints a markdown table (median ms and the ratio to fp32) and
the nodes onnxruntime runs for both shipped files at ORT_ENABLE_ALL (where the ReLUs went: fused into
the fp32 NCHWc convolutions, and into the INT8 convolutions' requantization).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import tempfile  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime as ort  # noqa: E402
from onnxruntime.quantization import QuantType, quantize_dynamic  # noqa: E402

from canmon.classifier import read_card  # noqa: E402
from canmon.features import FeatureSpec  # noqa: E402
from canmon.paths import MODELS_DIR, ROOT  # noqa: E402
from canmon.perf import machine, measure  # noqa: E402
from canmon.train import export as ex  # noqa: E402
from canmon.train.data import features, large_test  # noqa: E402

FP32 = MODELS_DIR / "canmon-production-fp32.onnx"
INT8 = MODELS_DIR / "canmon-production-int8.onnx"
LEVELS = {"basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
          "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
          "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL, "off": ort.GraphOptimizationLevel.ORT_DISABLE_ALL}


def session(path: Path, level: str = "all", save: Path | None = None) -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    so.graph_optimization_level = LEVELS[level]
    so.log_severity_level = 3
    if save is not None:
        so.optimized_model_filepath = str(save)
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def static_batch(path: Path, out: Path, batch: int) -> Path:
    m = onnx.load(str(path))
    for v in (*m.graph.input, *m.graph.output):
        v.type.tensor_type.shape.dim[0].dim_value = batch
    del m.graph.value_info[:]
    onnx.save(m, str(out))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--min-time", type=float, default=1.0, help="seconds per case (default 1)")
    p.add_argument("--work", type=Path, default=ROOT / "build" / "models",
                   help="where the build left its candidates (default build/models)")
    p.add_argument("--test-per-class", type=int, default=300, help="test windows per class for agreement")
    a = p.parse_args(argv)
    spec = FeatureSpec.from_dict(read_card(FP32)["feature_spec"])
    test = large_test(spec.window, a.test_per_class)
    x = np.ascontiguousarray(features(test, spec), np.float32)
    x9 = x[:9]
    pred32 = ex.run_onnx(session(FP32), x).argmax(1)
    variant = read_card(INT8)["quantization"].get("variant", "?")
    tmp = Path(tempfile.mkdtemp(prefix="int8-study-"))
    sessions: dict[str, ort.InferenceSession] = {"fp32 (ALL)": session(FP32)}
    for v in ex.INT8_VARIANTS:
        f = a.work / f"int8-{v.name}.onnx"
        if f.is_file():
            sessions[f"candidate {v.name} (ALL)"] = session(f)
    for lv in ("basic", "extended"):
        sessions[f"fp32 ({lv.upper()})"] = session(FP32, lv)
        sessions[f"shipped INT8 {variant} ({lv.upper()})"] = session(INT8, lv)
    sessions[f"shipped INT8 {variant} (ALL)"] = session(INT8)
    sessions["fp32, static batch 9"] = session(static_batch(FP32, tmp / "fp32-b9.onnx", 9))
    sessions[f"shipped INT8 {variant}, static batch 9"] = session(static_batch(INT8, tmp / "int8-b9.onnx", 9))
    session(INT8, save=tmp / "int8-opt.onnx")
    session(FP32, save=tmp / "fp32-opt.onnx")
    runs = {}
    for name, f in (("fp32", tmp / "fp32-opt.onnx"), ("INT8", tmp / "int8-opt.onnx")):
        counts: dict[str, int] = {}
        for n in onnx.load(str(f)).graph.node:
            counts[n.op_type] = counts.get(n.op_type, 0) + 1
        runs[name] = ", ".join(f"{v} {k}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1]))
    sessions[f"shipped INT8 {variant}, optimized offline, loaded with optimizations off"] = session(
        tmp / "int8-opt.onnx", "off")
    dyn = tmp / "dynamic.onnx"
    quantize_dynamic(str(FP32), str(dyn), weight_type=QuantType.QUInt8, op_types_to_quantize=list(ex.QUANTIZED_OPS))
    sessions["dynamic (ConvInteger, MatMulInteger)"] = session(dyn)
    agree = {"dynamic (ConvInteger, MatMulInteger)": float((ex.run_onnx(sessions[
        "dynamic (ConvInteger, MatMulInteger)"], x).argmax(1) == pred32).mean())}
    cases: dict[str, Callable[[], object]] = {k: (lambda s=s: s.run(None, {ex.INPUT_NAME: x9}))
                                              for k, s in sessions.items()}
    stats = measure(cases, a.min_time * len(cases))
    base = stats["fp32 (ALL)"]["median_ms"]
    print(f"{machine()}, onnxruntime {ort.__version__}, one intra-op thread, batch 9, ONNX alone; medians of "
          f"interleaved runs\n")
    print("| graph, session | batch 9 ms | / fp32 (ALL) |\n|---|---:|---:|")
    for k, st in stats.items():
        extra = f" (agreement {agree[k]:.2%} on {len(x)} test windows)" if k in agree else ""
        print(f"| {k}{extra} | {st['median_ms']:.3f} | {st['median_ms'] / base:.2f}x |")
    for name, nodes in runs.items():
        print(f"\n{name} as onnxruntime runs it (ORT_ENABLE_ALL): {nodes}.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
