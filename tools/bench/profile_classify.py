"""Where a hop's classify call spends its time: cProfile of ``Classifier.classify`` on 9 windows.

    .venv/bin/python tools/bench/profile_classify.py [--model FILE] [--calls 3000]

The windows are one hop of the flight tools/bench/bench_inference.py times (``canmon.perf.hop_windows``:
real emulator readings and their residuals), at the model's own window. Prints the functions with the
most time of their own; the profiler's overhead inflates every figure, so read them as shares, and
take times from tools/bench/bench_inference.py.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from canmon.classifier import DEFAULT_MODEL, Classifier  # noqa: E402
from canmon.perf import hop_windows  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--calls", type=int, default=3000)
    p.add_argument("--top", type=int, default=20)
    a = p.parse_args(argv)
    with Classifier.load(a.model, threads=1) as clf:
        x, res = hop_windows(clf.window)
        hop, chans = len(x) // 3, np.arange(x.shape[1])
        clf.classify(x[hop], chans, residual=res[hop])
        prof = cProfile.Profile()
        prof.enable()
        for _ in range(a.calls):
            clf.classify(x[hop], chans, residual=res[hop])
        prof.disable()
    stats = pstats.Stats(prof)
    print(f"{a.model}: {a.calls} calls, {stats.total_tt / a.calls * 1e3:.3f} ms a call under the profiler")  # type: ignore[attr-defined]
    stats.sort_stats("tottime").print_stats(a.top)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
