"""Inference: the shipped INT8 model vs its fp32 original, batch 1 and 9, features excluded and included.

    .venv/bin/python tools/bench/bench_inference.py [--min-time 1.0]
    .venv/bin/python tools/bench/bench_inference.py --other build/w512/canmon-production-int8.onnx   # + another file

Windows are real emulator readings (``canmon.perf.hop_windows``: a 120 s flight with a few faults,
nine channels), so the ONNX sessions see the values the monitor feeds them. "features excluded"
times one ONNX call on a ready feature tensor (``Classifier.predict_features``); "features included"
times what the monitor calls per hop (``Classifier.classify``: input checks, the Morlet filter bank,
ONNX). Batch 9 is one hop of the nine channels, batch 1 one channel. The ratio column is fp32 time /
INT8 time (> 1: INT8 is faster); the line under the table gives INT8 / fp32 at batch 9. Both
sessions run on one intra-op thread, and the cases take turns
(``canmon.perf.measure``) so that load from other processes hits them alike. The last line is the
agreement of the two models' classes over every window of the flight. ``--other`` times another
model file (its own window, from the same flight) beside the shipped INT8 one, in the same turns
(repeatable).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from canmon.classifier import MODELS_DIR, Classifier  # noqa: E402
from canmon.features import engine_context  # noqa: E402
from canmon.perf import hop_windows, measure  # noqa: E402

MODELS = {"INT8": MODELS_DIR / "canmon-production-int8.onnx", "fp32": MODELS_DIR / "canmon-production-fp32.onnx"}


def weights_line() -> str:
    """What the two files hold, counted from their graphs (canmon.train.export.graph_quantization:
    needs onnx): the Conv/Gemm/MatMul nodes quantized, initializer elements by data type, Q/DQ nodes."""
    try:
        from canmon.train.export import graph_quantization
    except ImportError:
        return "(onnx not installed: the graphs not inspected)"
    parts = []
    for name, path in MODELS.items():
        g = graph_quantization(path)
        ops = ", ".join(f"{op} {c['quantized']}/{c['quantized'] + c['float']}" for op, c in g["ops"].items())
        types = ", ".join(f"{v:,} {k}" for k, v in sorted(g["initializer_elements"].items(), key=lambda kv: -kv[1]))
        nodes = ", ".join(f"{v} {k}" for k, v in g["nodes"].items()) or "no quantization nodes"
        parts.append(f"{name} file: quantized {ops}; initializer elements {types}; {nodes}")
    return "; ".join(parts) + "."


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--min-time", type=float, default=1.0, help="seconds per case (default 1)")
    p.add_argument("--other", type=Path, action="append", default=[],
                   help="another model file to time beside the shipped INT8 one (repeatable: each in the same turns)")
    a = p.parse_args(argv)
    clfs = {k: Classifier.load(v) for k, v in MODELS.items()}
    others = [Classifier.load(o) for o in a.other]
    try:
        w = clfs["INT8"].window
        groups, residuals = hop_windows(w)
        chans9 = np.arange(9)
        g, gr = groups[len(groups) // 2], residuals[len(groups) // 2]  # one hop, nine channels
        cases: dict[str, Callable[[], object]] = {}
        for i, other in enumerate(others):  # its own window length, a hop of the same flight
            og, ogr = hop_windows(other.window)
            og, ogr = og[len(og) // 2], ogr[len(og) // 2]
            ores = ogr if other.needs_residual else None
            cases[f"other {i} batch 9 incl"] = lambda o=other, x=og, r=ores: o.classify(x, chans9, None, r)
        for name, clf in clfs.items():
            for batch in (1, 9):
                x, ch = g[:batch], chans9[:batch]
                ctx = engine_context(g[None])[0][:batch] if clf.needs_context else None
                res = gr[:batch] if clf.needs_residual else None
                feats = clf.features(x, ch, ctx, res)
                cases[f"{name} batch {batch} excl"] = lambda c=clf, f=feats: c.predict_features(f)
                cases[f"{name} batch {batch} incl"] = (
                    lambda c=clf, x=x, ch=ch, ctx=ctx, res=res: c.classify(x, ch, ctx, res))
        stats = measure(cases, a.min_time)
        # agreement over every window of the flight
        flat = groups.reshape(-1, w)
        ch_all = np.tile(chans9, len(groups))
        ctx_all = engine_context(groups).reshape(-1, w) if clfs["INT8"].needs_context else None
        res_all = residuals.reshape(-1, w) if clfs["INT8"].needs_residual else None
        cls = {k: c.classify(flat, ch_all, ctx_all, res_all)[0] for k, c in clfs.items()}
    finally:
        for c in (*clfs.values(), *others):
            c.close()
    sizes = {k: v.stat().st_size / 1024 for k, v in MODELS.items()}
    print(f"models: {MODELS['INT8'].name} ({sizes['INT8']:.0f} KiB), {MODELS['fp32'].name} ({sizes['fp32']:.0f} KiB); "
          f"onnxruntime, 1 intra-op thread; feature spec {clfs['INT8'].spec.name} (the windows' residuals given, "
          f"not their cost: the monitor computes them, see the replay figures); medians of interleaved runs\n")
    print("| batch | features | INT8 median ms | fp32 median ms | INT8 per window ms | fp32 / INT8 |")
    print("|---:|---|---:|---:|---:|---:|")
    for batch in (1, 9):
        for part, label in (("excl", "excluded (ONNX only)"), ("incl", "included (classify)")):
            i8 = stats[f"INT8 batch {batch} {part}"]["median_ms"]
            f32 = stats[f"fp32 batch {batch} {part}"]["median_ms"]
            print(f"| {batch} | {label} | {i8:.3f} | {f32:.3f} | {i8 / batch:.3f} | {f32 / i8:.2f}x |")
    i8, f32 = stats["INT8 batch 9 incl"]["median_ms"], stats["fp32 batch 9 incl"]["median_ms"]
    print(f"\nINT8 / fp32, batch 9 with features: {i8 / f32:.2f}x (ONNX alone: "
          f"{stats['INT8 batch 9 excl']['median_ms'] / stats['fp32 batch 9 excl']['median_ms']:.2f}x)")
    if others:
        mine = stats["INT8 batch 9 incl"]
        print(f"\n| batch 9, features included | window | median ms | minimum ms | against shipped |\n"
              f"|---|---:|---:|---:|---:|\n"
              f"| {MODELS['INT8'].name} (shipped) | {w} | {mine['median_ms']:.3f} | {mine['min_ms']:.3f} | |")
        for i, (path, other) in enumerate(zip(a.other, others)):
            theirs = stats[f"other {i} batch 9 incl"]
            print(f"| {path} | {other.window} | {theirs['median_ms']:.3f} | {theirs['min_ms']:.3f} | "
                  f"{theirs['median_ms'] / mine['median_ms']:.2f}x |")
    agree = float(np.mean(cls["INT8"] == cls["fp32"]))
    print(f"\n{weights_line()}")
    print(f"INT8 and fp32 give the same class on {agree:.2%} of {len(flat)} windows "
          f"(every hop of a 120 s flight with a bias, a spike and a periodic disturbance).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
