"""``canmon dataset``: write labelled windows (.npz) from the simulator."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="simulate labelled sensor windows into an .npz file")
    p.add_argument("output", type=Path, help="output .npz file")
    p.add_argument("--per-class", type=int, default=500, help="windows per class (default: 500, the paper's)")
    p.add_argument("--window", type=int, default=256, help="window length in samples at 100 Hz (default: 256)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_do_dataset)


def _do_dataset(args: argparse.Namespace) -> int:
    from canmon.dataset import simulate_windows
    from canmon.health import CLASS_NAMES

    ds = simulate_windows(args.per_class, window=args.window, seed=args.seed)
    ds.save(args.output)
    counts = np.bincount(ds.label, minlength=len(CLASS_NAMES))
    print(f"wrote {len(ds)} windows of {ds.window} samples ({len(np.unique(ds.run))} runs, seed {ds.seed}) "
          f"to {args.output}")
    for name, n in zip(CLASS_NAMES, counts):
        print(f"  {name:22s} {n}")
    return 0
