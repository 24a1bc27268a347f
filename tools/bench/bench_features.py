"""Benchmark canmon.features against PyWavelets on one thread; prints a markdown table.

    .venv/bin/python tools/bench/bench_features.py [--min-time 1.0] [--json OUT]

Times are medians (and minima) of repeated calls, wall clock and thread CPU time; the cases take
turns so that load from other processes hits them alike. The last column is pywt.cwt(method='fft')
time / this time (> 1: faster than pywt). BLAS/OpenMP threads are pinned to 1 before numpy loads.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import pywt  # noqa: E402
import scipy.fft  # noqa: E402

from canmon.features import FeatureSpec, MorletBank, feature_spec  # noqa: E402
from canmon.paths import MODELS_DIR  # noqa: E402
from canmon.perf import measure  # noqa: E402

SHIPPED_CARD = MODELS_DIR / "canmon-production-int8.json"


def windows(n: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = np.zeros(n), np.full(n, 120.0)
    t = np.arange(w)
    x = 60 + 10 * np.sin(2 * np.pi * rng.uniform(0.01, 0.3, (n, 1)) * t) + rng.standard_normal((n, w))
    return x, lo, hi


def run(min_time: float) -> list[dict[str, object]]:
    cases: dict[str, Callable[[], object]] = {}
    refs: dict[str, str] = {}
    scales100 = np.arange(1, 101)

    def add(case: str, fn: Callable[[], object], ref: str | None = None) -> None:
        cases[case] = fn
        if ref:
            refs[case] = ref

    # The CWT itself at scales 1..100
    for n_win, w in ((1, 256), (9, 256), (9, 1000)):
        x = windows(n_win, w)[0]
        x1 = x[0] if n_win == 1 else x
        tag = f"{n_win} x {w}"
        ref = f"pywt.cwt fft, scales 1..100, {tag}"
        add(ref, lambda x1=x1: pywt.cwt(x1, scales100, "morl", method="fft"))
        add(f"pywt.cwt conv, scales 1..100, {tag}", lambda x1=x1: pywt.cwt(x1, scales100, "morl", method="conv"), ref)
        b32, b64 = MorletBank(w, scales100), MorletBank(w, scales100, np.float64)
        x32 = x1.astype(np.float32)
        add(f"MorletBank float32, scales 1..100, {tag}", lambda b=b32, x=x32: b(x), ref)
        add(f"MorletBank float64, scales 1..100, {tag}", lambda b=b64, x=x1: b(x), ref)

    # 32 log-spaced scales only (what the compact features compute)
    x, lo, hi = windows(9, 256)
    compact = feature_spec("compact")
    sc32 = np.array(compact.scales)
    ref32 = "pywt.cwt fft, 32 log scales, 9 x 256"
    add(ref32, lambda: pywt.cwt(x, sc32, "morl", method="fft"))
    b32 = MorletBank(256, sc32)
    x32 = x.astype(np.float32)
    add("MorletBank float32, 32 log scales, 9 x 256", lambda: b32(x32), ref32)

    # FFT backend for the bank's inverse transform (the dominant cost)
    for s in (32, 100):
        bank = MorletBank(256, np.geomspace(1, 100, s))
        prod = np.fft.rfft(x32, bank.nfft)[:, None, :] * bank.filters
        out = np.empty((9, s, bank.nfft), np.float32)
        tag = f"9 x {s} x {bank.nfft}"
        add(f"irfft numpy.fft (out=), {tag}", lambda p=prod, o=out, n=bank.nfft: np.fft.irfft(p, n, out=o))
        add(f"irfft scipy.fft workers=1, {tag}", lambda p=prod, n=bank.nfft: scipy.fft.irfft(p, n, workers=1))

    # Whole feature transforms for one monitor hop (9 windows of 256)
    ref100 = "pywt.cwt fft, scales 1..100, 9 x 256"
    out = np.empty((9, *compact.shape), np.float32)
    pool100 = dataclasses.replace(compact, name="compact-pool100", scales=tuple(float(s) for s in range(1, 101)))
    zabs, paper = feature_spec("zabs"), feature_spec("paper")
    add("compact transform, 9 x 256 -> 9 x 3 x 32 x 64", lambda: compact.transform(x, lo, hi), ref32)
    add("compact transform, out= preallocated", lambda: compact.transform(x, lo, hi, out=out), ref32)
    add("compact via scales 1..100 pooled to 32", lambda: pool100.transform(x, lo, hi), ref100)
    add("zabs transform, 9 x 256 -> 9 x 1 x 32 x 64", lambda: zabs.transform(x, lo, hi), ref32)
    add("paper transform, 9 x 256 -> 9 x 3 x 224 x 224", lambda: paper.transform(x, lo, hi), ref100)

    # The shipped model's features (its card's spec) for one hop of 9 windows, at its window and longer
    # ones (same image size, so the ONNX part costs the same): what a longer window costs in features
    shipped = FeatureSpec.from_dict(json.loads(SHIPPED_CARD.read_text())["feature_spec"])
    for w in (shipped.window, 384, 512):
        spec = dataclasses.replace(shipped, window=w)
        xw, low, high = windows(9, w)
        res = np.random.default_rng(1).normal(0.0, 0.003, (9, w)).astype(np.float32)
        add(f"shipped features ({shipped.name}), 9 x {w} -> 9 x {' x '.join(map(str, spec.shape))}",
            lambda spec=spec, x=xw, lo=low, hi=high, r=res: spec.transform(x, lo, hi, residual=r))

    stats = measure(cases, min_time)
    return [{"case": k, **stats[k], "ref": refs.get(k)} for k in cases]


def table(rows: list[dict[str, object]]) -> str:
    by_case = {r["case"]: r for r in rows}
    lines = [
        "| case | median ms | min ms | CPU median ms | runs | vs pywt fft (median) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        ref = by_case.get(r["ref"]) if r["ref"] else None
        ratio = ""
        if ref:
            ratio = f"{float(ref['median_ms']) / float(r['median_ms']):.1f}x"  # type: ignore[arg-type]
        lines.append(
            f"| {r['case']} | {r['median_ms']:.3f} | {r['min_ms']:.3f} | {r['cpu_median_ms']:.3f} "
            f"| {r['runs']} | {ratio} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--min-time", type=float, default=1.0, help="seconds per case (default 1)")
    parser.add_argument("--json", metavar="OUT", help="also write the rows as JSON")
    args = parser.parse_args(argv)
    try:
        rows = run(args.min_time)
    except KeyboardInterrupt:
        return 130
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"numpy {np.__version__}, scipy {scipy.__version__}, pywt {pywt.__version__}, "
        f"{platform.processor() or platform.machine()}, 1 thread, load average {load:.2f}\n"
    )
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fp:
            json.dump(rows, fp, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
