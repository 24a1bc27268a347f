"""MiniRocket reference (aeon) for ``canmon evaluate``: fit on the training windows, predict the
test sets, time one-thread prediction of 1 and 9 windows.

Runs in its own environment, because aeon 1.6 pins numba < 0.64, which needs numpy < 2.4 (the
project's .venv has numpy 2.4); it needs only numpy and aeon:

    python3 -m venv build/aeon-venv && build/aeon-venv/bin/pip install aeon==1.6.0
    build/aeon-venv/bin/python tools/build/eval_minirocket.py IN.npz OUT.npz

IN.npz: train_x (n, W) range-normalised windows, train_y (n,), small_x, large_x.
OUT.npz: small_pred, large_pred, fit_s, b1_ms, b9_ms, aeon_version.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def main(argv: list[str]) -> int:
    import aeon
    from aeon.classification.convolution_based import MiniRocketClassifier

    src, dst = argv[1], argv[2]
    with np.load(src) as z:
        train_x, train_y = z["train_x"], z["train_y"].astype(int)
        small_x, large_x = z["small_x"], z["large_x"]
    clf = MiniRocketClassifier(random_state=0, n_jobs=1)
    t = time.perf_counter()
    clf.fit(train_x[:, None, :].astype(np.float64), train_y)
    fit_s = time.perf_counter() - t
    small = clf.predict(small_x[:, None, :].astype(np.float64))
    large = np.concatenate(
        [clf.predict(large_x[i : i + 2000, None, :].astype(np.float64)) for i in range(0, len(large_x), 2000)]
    )
    import numba

    numba.set_num_threads(1)  # latency on one core
    times = {}
    for b in (1, 9):
        xb = large_x[:b, None, :].astype(np.float64)
        for _ in range(5):
            clf.predict(xb)
        ts = []
        for _ in range(50):
            t = time.perf_counter()
            clf.predict(xb)
            ts.append(time.perf_counter() - t)
        times[b] = float(np.median(ts) * 1e3)
    np.savez(
        dst,
        small_pred=small.astype(int),
        large_pred=large.astype(int),
        fit_s=fit_s,
        b1_ms=times[1],
        b9_ms=times[9],
        aeon_version=aeon.__version__,
    )
    print(f"MiniRocket: fit {fit_s:.1f} s, predict b1 {times[1]:.2f} ms b9 {times[9]:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
