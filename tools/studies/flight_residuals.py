"""How far off the residual model is on fault-free flights as the campaign flies them, per channel.

    python tools/studies/flight_residuals.py [--flights 100] [--seconds 40] [--seed 123]

For every channel, the share of samples where the mean residual over the last 0.75 s (the monitor's
evidence: 3 hops) is at least 2, 2.5 or 3 noise sigmas from zero. Those are the windows where the
residual alone reads like a small bias, and what ``dataset.flight_windows(min_residual_sigmas=)``
draws from (docs/decisions/training-data.md). The residuals are the whole flights'
(``dataset.flight_evidence``; the lever's from its own model, run over each whole flight).

``--by-noise``: the same share at 3 sigmas split by how noisy each channel is against the channels
that predict it (its noise sigma over the median of the other eight's, in units of each range), and
the correlation of that ratio's log with each flight's largest evidence (docs/decisions/residual.md).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from canmon.channels import NAMES, RANGE
from canmon.redundancy.residual import ResidualModel
from canmon.redundancy.stats import noise_ratio
from canmon.sim.dataset import RESIDUAL_TAIL_S, flight_evidence
from canmon.sim.simulation import random_flights

LEVELS = (2.0, 2.5, 3.0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--flights", type=int, default=100)
    p.add_argument("--seconds", type=float, default=40.0)
    p.add_argument("--seed", type=int, default=123)
    p.add_argument("--by-noise", action="store_true", help="split by the channel's noise against the others'")
    a = p.parse_args(argv)
    model = ResidualModel.load()
    rng = np.random.default_rng(a.seed)
    reading, sigma = random_flights([int(s) for s in rng.integers(2**31, size=a.flights)], a.seconds,
                                    int(rng.integers(2**31)))
    _, mean = flight_evidence(model, reading, sigma)  # (flights, window ends, 9)
    print(f"{a.flights} fault-free flights of {a.seconds:g} s (seed {a.seed}); share of samples whose "
          f"{RESIDUAL_TAIL_S} s mean residual is at least this many noise sigmas off")
    print("| sigmas | " + " | ".join(NAMES) + " |")
    print("|---:|" + "---:|" * len(NAMES))
    for level in LEVELS:
        share = (mean >= level).mean(axis=(0, 1))
        print(f"| {level:g} | " + " | ".join(f"{100 * v:.2f} %" for v in share) + " |")
    if a.by_noise:
        print_by_noise(mean, sigma)
    return 0


def print_by_noise(mean: np.ndarray, sigma: np.ndarray, level: float = 3.0, quiet: float = 0.7) -> None:
    """Share of samples at least ``level`` sigmas off, for flights where the channel is quieter than
    ``quiet`` times the others' median noise and for those where it is at least as noisy."""
    ratio = 1.0 / noise_ratio(sigma / RANGE)  # the channel's noise over the others' median
    share = (mean >= level).mean(axis=1)  # (flights, 9)
    print(f"\nShare of samples at least {level:g} sigmas off, by the channel's noise over the median of the "
          "other eight's (units of each range); corr: of that ratio's log with each flight's largest evidence")
    print(f"| channel | flights, ratio < {quiet:g} | share | flights, ratio >= 1 | share | corr |")
    print("|---|---:|---:|---:|---:|---:|")
    for c, name in enumerate(NAMES):
        q, n = ratio[:, c] < quiet, ratio[:, c] >= 1.0
        corr = np.corrcoef(np.log(ratio[:, c]), mean[:, :, c].max(axis=1))[0, 1]
        print(f"| {name} | {q.sum()} | {100 * share[q, c].mean():.2f} % | {n.sum()} | {100 * share[n, c].mean():.2f} % "
              f"| {corr:+.2f} |")


if __name__ == "__main__":
    sys.exit(main())
