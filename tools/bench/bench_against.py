"""This checkout's classify call against another commit's, on the same model files, in turns.

    .venv/bin/python tools/bench/bench_against.py --ref 48bc808 models/canmon-production-int8.onnx [MORE.onnx ...]

For each model file: one hop of nine windows of the flight ``tools/bench/bench_inference.py`` times
(``canmon.perf.hop_windows``: real emulator readings and their residuals, made once by this checkout
and given to both sides), through ``Classifier.classify`` (input checks, features, ONNX),
``Classifier.features`` alone and ``Classifier.predict_features`` alone, on one thread. The other
commit is checked out into ``build/bench-against/<ref>`` (a git worktree) and each side runs in its
own process, the two taking turns ``--rounds`` times, so that load from other processes hits them
alike. Prints a markdown table of the medians over the rounds and this checkout's speedup. The model
files are read by both sides: a file needs only what the older commit's code reads.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from canmon.classifier import Classifier
from canmon.paths import ROOT
from canmon.perf import hop_windows, worktree

# run in each tree's own interpreter, from that tree's root: ``python -c`` puts the working directory
# first on the module path, so ``canmon`` is that tree's. Self-contained: an older tree has no canmon.perf.
_TIMER = r"""
import os, sys, json, time
for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[v] = "1"
seconds, inputs, models = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
import numpy as np
from canmon.classifier import Classifier

def median_ms(fn):
    for _ in range(30):
        fn()
    ts, t0 = [], time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - a)
    return float(np.median(ts) * 1e3)

out = {}
with np.load(inputs) as z:
    for i, m in enumerate(models):
        with Classifier.load(m, threads=1) as clf:
            x, res, ch = z[f"x{i}"], z[f"residual{i}"], np.arange(9)
            res = res if clf.needs_residual else None
            f = clf.features(x, ch, residual=res)
            out[m] = {"classify": median_ms(lambda: clf.classify(x, ch, residual=res)),
                      "features": median_ms(lambda: clf.features(x, ch, residual=res)),
                      "onnx": median_ms(lambda: clf.predict_features(f)), "window": clf.window}
print(json.dumps(out))
"""


def hop_inputs(models: list[str], path: Path) -> None:
    """The middle hop of ``canmon.perf.hop_windows`` at each model's window, and its residuals, into ``path``."""
    arrays: dict[str, np.ndarray] = {}
    for i, m in enumerate(models):
        with Classifier.load(m, threads=1) as clf:
            window = clf.window
        g, r = hop_windows(window)
        arrays[f"x{i}"], arrays[f"residual{i}"] = g[len(g) // 2], r[len(g) // 2]
    np.savez(path, **arrays)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+", type=Path, help="model files (.onnx with their cards)")
    p.add_argument("--ref", required=True, help="the commit to compare against (any git revision)")
    p.add_argument("--rounds", type=int, default=3, help="turns of each side (default 3)")
    p.add_argument("--seconds", type=float, default=1.5, help="seconds a case a turn (default 1.5)")
    a = p.parse_args(argv)
    trees = {"this checkout": ROOT, a.ref: worktree(a.ref)}
    models = [str(m.resolve()) for m in a.models]
    runs: dict[str, list[dict[str, dict[str, float]]]] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory() as tmp:
        inputs = Path(tmp) / "hops.npz"
        hop_inputs(models, inputs)
        for _ in range(a.rounds):
            for name, tree in trees.items():
                done = subprocess.run([sys.executable, "-c", _TIMER, str(a.seconds), str(inputs), *models],
                                      check=True, capture_output=True, text=True, cwd=tree)
                runs[name].append(json.loads(done.stdout.splitlines()[-1]))
    mine, theirs = trees
    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", a.ref],
                         check=True, capture_output=True, text=True).stdout.strip()
    print(f"one hop (9 windows), one thread, medians of {a.rounds} turns of {a.seconds:g} s each; {theirs} = {rev}\n")
    print(f"| model | window | part | {theirs} ms | this checkout ms | speedup |")
    print("|---|---:|---|---:|---:|---:|")
    for m, path in zip(models, a.models):
        for part in ("classify", "features", "onnx"):
            old = float(np.median([r[m][part] for r in runs[theirs]]))
            new = float(np.median([r[m][part] for r in runs[mine]]))
            print(f"| {path} | {runs[mine][0][m]['window']:.0f} | {part} | {old:.3f} | {new:.3f} | {old / new:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
