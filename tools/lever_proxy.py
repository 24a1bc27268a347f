"""Would a better lever estimate lift the CNN's lever windows? A lever specialist (the production net
and features, trained on the lever's windows alone) is given three lever residuals on the same windows:

- ``shipped``: ``canmon.redundancy.lever`` as the monitor runs it (the reading deconvolved, rolled off at 14 rad/s);
- ``trend``: the model driven by an L1 trend-filtered deconvolution of the reading (the lever's own
  prior: piecewise linear, steps at the pilot's 80 deg/s), the reading's noise kept out of the rate
  limit without the roll-off's lag;
- ``known``: the model driven by the lever the noise-free reading implies, which no estimator can
  beat (the same runs simulated with the lever's sensor noise off, residuals taken from there).

Each is trained with two seeds; printed: accuracy on normal lever windows and on lever drifts with
SNR >= 5 (the target's classes), and the residual's size on normal windows.

    python tools/lever_proxy.py                  # ~30 min on 2 cores
    python tools/lever_proxy.py --window 512 --variants shipped   # the same at twice the window
    python tools/lever_proxy.py --per-class 300  # a smoke run
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.signal import lfilter  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import canmon.redundancy.lever  # noqa: E402
import canmon.sim.dataset  # noqa: E402
from canmon.channels import INDEX  # noqa: E402
from canmon.health import FaultClass  # noqa: E402
from canmon.redundancy.residual import ResidualModel  # noqa: E402
from canmon.sim.dataset import Dataset, simulate_windows  # noqa: E402
from canmon.sim.sensor import discrete_filter  # noqa: E402

PLA = INDEX["PLA"]
SEEDS = {"train": 71, "val": 72, "test": 73}
VARIANTS = ("shipped", "trend", "known")
_PAST = 120  # samples of lever before the history the trend filter solves for (the sensor's memory)
_RHO, _ITERS, _LAMBDA = 3.0, 100, 2.0  # ADMM penalty, iterations; the L1 weight in noise sigmas
_designs: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _design(T: int) -> tuple[np.ndarray, np.ndarray]:
    """For histories of T samples: y -> M G^T y and (z - u) -> rho M D^T (z - u) as right products, where
    G (T, T + _PAST) is the sensor's filter, D the second difference, M = (G^T G + rho D^T D)^-1."""
    if T not in _designs:
        b, a = discrete_filter()
        n = T + _PAST
        imp = lfilter(b, a, np.r_[1.0, np.zeros(n - 1)])
        G = np.zeros((T, n))
        for j in range(n):  # column j: the lever at sample j - _PAST
            k = np.arange(max(0, j - _PAST), T)
            G[k, j] = imp[k - (j - _PAST)]
        D = np.diff(np.eye(n), 2, axis=0)
        M = np.linalg.inv(G.T @ G + _RHO * D.T @ D + 1e-6 * np.eye(n))
        _designs[T] = (G @ M, _RHO * D @ M)
    return _designs[T]


def trend_lever(pla: np.ndarray) -> np.ndarray:
    """(g, T) lever readings -> the lever as an L1 trend filter of the deconvolution sees it:
    argmin 1/2 |y - G l|^2 + lambda |D2 l|_1 by ADMM, lambda = _LAMBDA x the reading's noise sigma
    (from its second differences' MAD). Rows with a NaN give NaN."""
    y = np.asarray(pla, np.float64)
    out = np.full_like(y, np.nan)
    ok = np.isfinite(y).all(axis=1)
    if not ok.any():
        return out
    y = y[ok]
    GM, DM = _design(y.shape[1])
    sigma = np.median(np.abs(np.diff(y, 2, axis=1)), axis=1) / 0.6745 / np.sqrt(6.0)
    cut = (_LAMBDA * sigma / _RHO)[:, None]
    base = y @ GM
    z = np.zeros((len(y), GM.shape[1] - 2))
    u = np.zeros_like(z)
    for _ in range(_ITERS):
        v = np.diff(base + (z - u) @ DM, 2, axis=1) + u
        z = np.sign(v) * np.maximum(np.abs(v) - cut, 0.0)
        u = v - z
    out[ok] = (base + (z - u) @ DM)[:, _PAST:]
    return out


def _with_lever(estimate: Callable[[np.ndarray], np.ndarray]) -> Callable[..., np.ndarray]:
    shipped = canmon.redundancy.lever.lever_residuals

    def residuals(history: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        h = np.asarray(history, np.float64)
        return shipped(h, missing, lever=estimate(h[:, :, PLA]))

    return residuals


def _simulate(variant: str, n: int, seed: int, model: ResidualModel, window: int) -> Dataset:
    """The lever's windows of one split, with the variant's lever residual."""
    lever_residuals, draw = canmon.redundancy.lever.lever_residuals, canmon.sim.dataset.draw_sigma
    if variant == "trend":
        canmon.redundancy.lever.lever_residuals = _with_lever(trend_lever)  # type: ignore[assignment]
    if variant == "known":  # the same runs, the lever's noise off: its reading deconvolved at 200 rad/s
        canmon.redundancy.lever.lever_residuals = _with_lever(lambda y: canmon.redundancy.lever.deconvolve(y, 200.0))  # type: ignore[assignment]
        canmon.sim.dataset.draw_sigma = lambda rng, b: draw(rng, b) * np.where(np.arange(9) == PLA, 1e-6, 1.0)  # type: ignore[assignment]
    try:
        ds = simulate_windows(n, window=window, seed=seed, residual_model=model, channels=(PLA,))
    finally:
        canmon.redundancy.lever.lever_residuals, canmon.sim.dataset.draw_sigma = lever_residuals, draw  # type: ignore[assignment]
    return ds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=2000, help="training windows per class (test: as many)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds")
    ap.add_argument("--epochs", type=int, default=25)
    ap.add_argument("--window", type=int, default=256, help="window length W (samples)")
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    args = ap.parse_args(argv)
    from canmon.train.data import Splits, features
    from canmon.train.fit import TrainConfig, fit, predict_logits

    model = ResidualModel.load()
    sizes = {"train": args.per_class, "val": max(20, args.per_class // 5), "test": args.per_class}
    data: dict[str, dict[str, Dataset]] = {}
    for variant in dict.fromkeys(["shipped", *args.variants]):
        t0 = time.perf_counter()
        data[variant] = {k: _simulate(variant, sizes[k], SEEDS[k], model, args.window) for k in SEEDS}
        print(f"{variant}: data in {time.perf_counter() - t0:.0f} s", flush=True)
    for k, ds in data.get("known", {}).items():  # its lever readings are noise-free: the CNN sees the shipped windows
        ref = data["shipped"][k]
        assert np.array_equal(ds.label, ref.label) and np.array_equal(ds.onset, ref.onset)
        ds.x, ds.snr, ds.sigma, ds.context = ref.x, ref.snr, ref.sigma, ref.context
    data = {v: data[v] for v in args.variants}
    test = data["shipped"]["test"] if "shipped" in data else next(iter(data.values()))["test"]
    normal = test.label == FaultClass.normal
    drift = (test.label == FaultClass.drift) & (test.snr >= 5)
    n_train = len(next(iter(data.values()))["train"])
    print(f"\nlever windows of {args.window} samples: train {n_train}, test {len(test)} "
          f"(normal {normal.sum()}, drift with SNR >= 5 {drift.sum()}); production net and features, "
          f"{args.epochs} epochs at most\n")
    print("| lever residual | normal windows' last 0.64 s |mean| p90 / p99 (R) | seed | normal | drift, SNR >= 5 "
          "| epoch |")
    print("|---|---|---:|---:|---:|---:|")
    for variant, splits in data.items():
        res = np.abs(splits["test"].residual[normal][:, -64:].mean(axis=1))
        size = f"{np.nanpercentile(res, 90):.4f} / {np.nanpercentile(res, 99):.4f}"
        for seed in args.seeds:
            cfg = TrainConfig.preset("production", window=args.window, epochs=args.epochs, seed=seed, progress=False,
                                     patience=8)
            result = fit(cfg, Splits(splits["train"], splits["val"], splits["test"]))
            pred = predict_logits(result.net, features(splits["test"], result.spec)).argmax(axis=1)
            ok = pred == splits["test"].label
            print(f"| {variant} | {size} | {seed} | {ok[normal].mean():.2%} | {ok[drift].mean():.2%} | "
                  f"{result.best_epoch} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
