"""How well is the lever's reading explained: the learned residual (canmon.redundancy.residual) against the
forward model of the control law (canmon.redundancy.lever), on fault-free aggressive flights and on lever faults.

    python tools/studies/lever_study.py                 # 40 flights of 60 s, seed 5
    python tools/studies/lever_study.py --flights 100

Every window is judged as the monitor sees it: the window's residual from its own history (the 2.55 s
before it and the window, 5.1 s), at windows ending every 0.25 s. Printed: on fault-free flights,
the 99th / 99.9th percentile and the largest |mean residual| over each window's last second (deg of
lever); for lever biases and drifts, that mean at windows ending 1, 2 and 3 s after the onset, as a
fraction of the offset the fault has reached by then (median, and the 5th percentile).
"""

from __future__ import annotations

import argparse

import numpy as np

from canmon.channels import DT
from canmon.health import FaultClass
from canmon.redundancy.lever import lever_residuals
from canmon.redundancy.residual import HISTORY, ResidualModel
from canmon.sim.faults import Fault
from canmon.sim.simulation import random_flights
from canmon.studies import LAST, PLA_R, lever_moving


def learned_window(model: ResidualModel, hist: np.ndarray) -> np.ndarray:
    """(n, 256) the learned model's PLA residual (deg) over the window at the end of each history."""
    return model.window_residuals(hist, 256)[:, :, 0] * PLA_R


def windows(readings: np.ndarray, ends: np.ndarray, span: int = HISTORY - 1 + 256) -> np.ndarray:
    """(n * len(ends), span, 9): each flight's history of ``span`` samples ending at each of ``ends``."""
    return np.stack([readings[:, e - span : e] for e in ends], axis=1).reshape(-1, span, readings.shape[2])


def last_second(fn, hist: np.ndarray) -> np.ndarray:
    """The mean residual (deg) over each window's last second."""
    return fn(hist)[:, -int(round(1.0 / DT)) :].mean(axis=1)


class _Still:
    """A random generator whose normal draws are zeros: the engine's speed-demand disturbance off."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def standard_normal(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.zeros(shape)

    def __getattr__(self, name: str):  # noqa: ANN204
        return getattr(self._rng, name)


def flown_windows(seeds: list[int], seconds: float, seed: int, still: bool = False,
                  quiet: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Fault-free histories (windows ending every 0.25 s) and whether each window's lever moves (its
    last and first 0.32 s differ by 2 % of R); ``still``: without the engine's speed-demand
    disturbance, ``quiet``: without sensor noise."""
    import canmon.sim.simulation as sim

    engine, draw = sim.Engine, sim.draw_sigma
    if still:
        sim.Engine = lambda *a, rng=None, **k: engine(*a, rng=_Still(rng), **k)  # type: ignore[misc]
    if quiet:
        sim.draw_sigma = lambda rng, n: draw(rng, n) * 1e-6
    try:
        readings, _ = random_flights(seeds, seconds, seed)
    finally:
        sim.Engine, sim.draw_sigma = engine, draw
    hist = windows(readings, np.arange(HISTORY - 1 + 256 + 500, readings.shape[1] + 1, 25))
    return hist, lever_moving(hist[:, -256:, 0])


def last_cells(hist: np.ndarray) -> np.ndarray:
    """|mean lever residual| (units of R) over each window's last 0.64 s, the CNN's last 16 time cells."""
    return np.abs(lever_residuals(hist)[:, -LAST:].mean(axis=1))


def error_floor(seeds: list[int], seconds: float, seed: int) -> None:
    """What the forward model's error over a window's last 0.64 s is made of, the lever still and
    moving: as flown, without the engine's speed-demand disturbance, without sensor noise, and without
    both (what is left is the model's own mismatch in transients)."""
    print("  error floor, forward model, window's last 0.64 s |mean| (units of R) p50 / p90 / p99:")
    for name, still, quiet in (("as flown", False, False), ("no demand disturbance", True, False),
                               ("no sensor noise", False, True), ("neither", True, True)):
        hist, moving = flown_windows(seeds, seconds, seed, still, quiet)
        a = last_cells(hist)
        parts = [f"{k} {' / '.join(f'{v:.4f}' for v in np.percentile(a[m], [50, 90, 99]))}"
                 for k, m in (("still", ~moving), ("moving", moving))]
        print(f"    {name:22s} " + "; ".join(parts))


def roll_off_sweep(seeds: list[int], seconds: float, seed: int,
                   roll_offs: tuple[float, ...] = (14.0, 25.0, 40.0)) -> None:
    """The deconvolution's roll-off, as flown and with neither disturbance nor noise: a faster one
    leaves less of the model's mismatch in transients and lets more sensor noise through."""
    import canmon.redundancy.lever as lever

    shipped = lever.ROLL_OFF
    print("  roll-off sweep, forward model, window's last 0.64 s |mean| (units of R), moving p90 / p99, still p99:")
    for name, quiet in (("as flown", False), ("neither", True)):
        hist, moving = flown_windows(seeds, seconds, seed, still=quiet, quiet=quiet)
        parts = []
        for w in roll_offs:
            lever.ROLL_OFF = w
            lever._filters.cache_clear()
            try:
                a = last_cells(hist)
            finally:
                lever.ROLL_OFF = shipped
                lever._filters.cache_clear()
            mv, st = np.percentile(a[moving], [90, 99]), np.percentile(a[~moving], 99)
            parts.append(f"{w:.0f} rad/s {mv[0]:.4f} / {mv[1]:.4f}, {st:.4f}")
        print(f"    {name:22s} " + "; ".join(parts))


def engine_evidence(runs: int, seed: int, W: int = 256) -> None:
    """How much of a lever drift the engine shows at all, whatever the lever estimator: lever drifts
    drawn as the dataset draws them (``canmon.sim.dataset``: its lever profiles, onsets and SNR), the model
    driven with what no monitor has, the simulator's own lever plus the drift as the reading implies it
    (G's second-order part inverted: the offset, plus 2 xi / wn times its slope). Its residual over the
    window's last 0.64 s, on noise-free readings, is the engine's evidence; it is set against the same
    model on the same runs without the fault and with NL as read (what a perfect lever estimate leaves:
    NL's noise and the engine's speed-demand disturbance), and with NL noise-free (the disturbance,
    which no lever model knows)."""
    from canmon.channels import HI, LO
    from canmon.sim.dataset import ONSET_RANGE, WARMUP, simulate_runs
    from canmon.sim.faults import random_fault
    from canmon.sim.sensor import WN, XI, delay_samples

    rng = np.random.default_rng(seed)
    t = np.arange(W) * DT
    true, clean, noisy, sigma = simulate_runs(rng, runs, WARMUP + W)
    d = delay_samples()
    lever = np.concatenate([np.repeat(true[:, :1, 0], d, axis=1), true[:, :-d, 0]], axis=1)  # as read, delayed
    implied, snr = lever.copy(), np.zeros(runs)
    for r in range(runs):
        onset = int(rng.integers(int(ONSET_RANGE[0] * W), int(ONSET_RANGE[1] * W) + 1))
        f = random_fault(FaultClass.drift, "PLA", onset * DT, rng)
        off = f.apply(t, np.zeros(W), float(sigma[r, 0]), rng)
        slope = np.gradient(off, DT)
        implied[r, WARMUP:] += off + 2.0 * XI / WN * slope + np.gradient(slope, DT) / WN**2
        snr[r] = f.size(t[-1], float(clean[r, WARMUP + onset, 0])) / sigma[r, 0]
    span = HISTORY - 1 + W

    def last(readings: np.ndarray, lev: np.ndarray) -> np.ndarray:
        return np.abs(lever_residuals(readings[:, -span:], lever=lev[:, -span:])[:, -LAST:].mean(axis=1))

    evidence, floor, own = last(clean, implied), last(np.clip(noisy, LO, HI), lever), last(clean, lever)
    big, moving = snr >= 5, lever_moving(clean[:, -W:, 0])
    p99, own99 = float(np.percentile(floor, 99)), float(np.percentile(own, 99))
    print(f"  engine evidence of lever drifts, windows of {W} samples ({runs} runs as canmon.sim.dataset draws them, "
          f"seed {seed}; {int(big.sum())} with SNR >= 5, the lever moving in {moving[big].mean():.1%} of those),")
    print(f"  window's last 0.64 s |mean| in units of R; without the fault, the lever known: "
          f"p50 {np.median(floor):.4f}, "
          f"p99 {p99:.4f} (NL noise-free: p99 {own99:.4f}, the engine's speed-demand disturbance)")
    for name, thr in ((f"p99 without the fault ({p99:.4f})", p99), (f"the disturbance's p99 ({own99:.4f})", own99)):
        weak = big & (evidence < thr)
        print(f"    SNR >= 5 drifts whose evidence is under {name}: {weak.sum() / big.sum():.1%} "
              f"({(weak & moving).sum() / big.sum():.1%} with the lever moving); as a share of the drift class "
              f"(the lever has a ninth of its windows): {weak.sum() / big.sum() / 9:.2%}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--evidence-runs", type=int, default=3000, help="lever drift runs for engine_evidence")
    ap.add_argument("--evidence-windows", type=int, nargs="+", default=[256, 512], help="window lengths (samples)")
    args = ap.parse_args(argv)
    model = ResidualModel.load()
    residuals = {"learned (canmon.redundancy.residual)": lambda h: learned_window(model, h),
                 "forward (canmon.redundancy.lever)": lambda h: lever_residuals(h) * PLA_R}
    seeds = list(range(args.seed * 10_000, args.seed * 10_000 + args.flights))
    clean, sigma = random_flights(seeds, args.seconds, args.seed)
    span = HISTORY - 1 + 256
    T = clean.shape[1]
    ends = np.arange(span + 500, T + 1, 25)
    print(f"{args.flights} fault-free flights of {args.seconds:.0f} s (seed {args.seed}), {len(ends)} windows each; "
          f"lever noise sigma {sigma[:, 0].min():.2f}-{sigma[:, 0].max():.2f} deg")
    hist = windows(clean, ends)
    for name, fn in residuals.items():
        a = np.abs(last_second(fn, hist))
        p = np.percentile(a, [99, 99.9])
        print(f"  {name:26s} window's last second |mean|: p99 {p[0]:6.2f}, p99.9 {p[1]:6.2f}, max {a.max():6.2f} deg")
    onset = args.seconds / 2
    i0 = int(round(onset / DT))
    rng = np.random.default_rng(args.seed)
    signs = rng.choice((-1.0, 1.0), args.flights)
    cases = {"bias 0.05 R (6 deg)": ([Fault("PLA", FaultClass.bias, onset, magnitude=0.05 * g) for g in signs],
                                     lambda t: 0.05 * PLA_R),
             "drift 0.02 R/s (2.4 deg/s)": ([Fault("PLA", FaultClass.drift, onset, rate=0.02 * g) for g in signs],
                                            lambda t: 0.02 * PLA_R * t)}
    for cname, (faults, size) in cases.items():
        readings, _ = random_flights(seeds, args.seconds, args.seed, faults=list(faults))
        for name, fn in residuals.items():
            seen = []
            for after in (1.0, 2.0, 3.0):
                m = last_second(fn, windows(readings, np.array([i0 + int(round(after / DT))]))) * signs
                f = m / size(after)
                seen.append(f"{after:.0f} s: {np.median(f):5.2f} (p5 {np.percentile(f, 5):5.2f})")
            print(f"  {cname:26s} {name:26s} seen " + ", ".join(seen))
    error_floor(seeds, args.seconds, args.seed)
    roll_off_sweep(seeds, args.seconds, args.seed)
    for w in args.evidence_windows:
        engine_evidence(args.evidence_runs, args.seed, w)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
