"""Would onnxruntime pool the CWT maps faster than numpy? A study, not a benchmark of the shipped path.

    .venv/bin/python tools/bench_pooling.py [--window 512] [--min-time 3]

The shipped features' two CWT maps (the z-scored window's, and the range-normalised one's,
a * z + b * CWT(ones)) are maxabs-pooled over time cells in numpy (``canmon.features``). This
builds the same pooling as an ONNX graph (Mul, Add, MaxPool of the maps and of their negation,
Where), checks that it gives the numpy features bit for bit, and times, in alternating turns on
one thread (tools/bench_features.py ``measure``), for one hop's 9 windows: numpy's whole own-plane
transform, its CWT alone, and the graph given that CWT. If the graph pooled much faster, the
pooling could move into the model file.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_features import SHIPPED_CARD, measure  # noqa: E402

from canmon.features import FeatureSpec  # noqa: E402
from canmon.features.transform import _Engine  # noqa: E402


def pooling_session(c1: np.ndarray, m: int, k: int):  # noqa: ANN201
    """onnxruntime session: z (m, S, W), a, b (m, 1, 1) -> (m, 2, S, W / k) maxabs-pooled maps."""
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper

    s, w = c1.shape
    node = helper.make_node
    nodes = [
        node("Mul", ["z", "a"], ["za"]), node("Mul", ["c1", "b"], ["cb"]), node("Add", ["za", "cb"], ["rn"]),
        node("Unsqueeze", ["rn", "ax1"], ["rn4"]), node("Unsqueeze", ["z", "ax1"], ["z4"]),
        node("Concat", ["rn4", "z4"], ["maps"], axis=1),
        node("MaxPool", ["maps"], ["mx"], kernel_shape=[1, k], strides=[1, k]),
        node("Neg", ["maps"], ["neg"]), node("MaxPool", ["neg"], ["nmn"], kernel_shape=[1, k], strides=[1, k]),
        node("GreaterOrEqual", ["mx", "nmn"], ["mx_wins"]), node("Neg", ["nmn"], ["mn"]),
        node("Where", ["mx_wins", "mx", "mn"], ["y"]),
    ]
    io = helper.make_tensor_value_info
    graph = helper.make_graph(
        nodes, "maxabs_pool",
        [io("z", TensorProto.FLOAT, [m, s, w]), io("a", TensorProto.FLOAT, [m, 1, 1]),
         io("b", TensorProto.FLOAT, [m, 1, 1])],
        [io("y", TensorProto.FLOAT, [m, 2, s, w // k])],
        [numpy_helper.from_array(c1[None], "c1"), numpy_helper.from_array(np.array([1], np.int64), "ax1")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--window", type=int, default=512)
    p.add_argument("--min-time", type=float, default=3.0, help="seconds per case (default 3)")
    a = p.parse_args(argv)
    shipped = FeatureSpec.from_dict(json.loads(SHIPPED_CARD.read_text())["feature_spec"])
    own = dataclasses.replace(shipped, window=a.window, planes=("cwt_range", "cwt_z"))
    m, k = 9, a.window // own.out_time
    engine = _Engine(own)
    bank = engine.bank
    sess = pooling_session(bank.ones_response.astype(np.float32), m, k)
    rng = np.random.default_rng(0)
    x, lo, hi = 50 + rng.standard_normal((m, a.window)), np.zeros(m), np.full(m, 100.0)
    out = np.empty((m, *own.shape), np.float32)
    own.transform(x, lo, hi, out=out)
    mu, sd = x.mean(axis=1), x.std(axis=1)
    v = ((x - mu[:, None]) / sd[:, None]).astype(np.float32)
    f = bank.filters.shape[1]
    bufs = (np.empty((m, f), np.complex64), np.empty((m, bank.n_scales, f), np.complex64),
            np.empty((m, bank.n_scales, bank.nfft), np.float32))

    def cwt() -> np.ndarray:
        return bank._apply(v, *bufs)

    gain = (own.range_gain * sd / (hi - lo)).astype(np.float32)[:, None, None]
    level = (own.range_gain * (mu - lo) / (hi - lo)).astype(np.float32)[:, None, None]
    feeds = {"z": np.ascontiguousarray(cwt()), "a": gain, "b": level}
    same = np.array_equal(sess.run(None, feeds)[0], out)
    stats = measure({
        "numpy: the two maps' whole transform (CWT + pooling)": lambda: own.transform(x, lo, hi, out=out),
        "numpy: the CWT alone": cwt,
        "onnxruntime: the pooling alone, given the CWT": lambda: sess.run(None, feeds),
    }, a.min_time)
    print(f"W = {a.window}, 9 windows, {own.shape[1]} scales, cells of {k} samples; onnxruntime's pooling "
          f"{'equals' if same else 'DIFFERS from'} numpy's bit for bit\n")
    print("| case | median ms | min ms |\n|---|---:|---:|")
    for name, st in stats.items():
        print(f"| {name} | {st['median_ms']:.3f} | {st['min_ms']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
