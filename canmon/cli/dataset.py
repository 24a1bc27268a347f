"""``canmon dataset``: write labelled windows (.npz) from the simulator."""

from __future__ import annotations

import argparse
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._types import nonnegative_int, positive_int


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="simulate labelled sensor windows into an .npz file")
    p.set_defaults(func=_do_dataset)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("output", type=Path, help="output .npz file")
    p.add_argument("--per-class", type=positive_int, default=500, help="windows per class (default: 500, the paper's)")
    p.add_argument("--window", type=positive_int,
                   help="samples a window at 100 Hz (default: the shipped model's, which canmon classify reads)")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--residual", type=Path, metavar="NPZ",
                   help="residual model whose residuals each window records (default: the shipped one)")
    p.add_argument("--no-residual", action="store_true",
                   help="record no residuals (the windows alone: faster; the shipped CNN classifies better with them)")


def _do_dataset(args: argparse.Namespace) -> int:
    import numpy as np

    from canmon.health import CLASS_NAMES
    from canmon.redundancy.residual import ResidualModel
    from canmon.sim.dataset import simulate_windows

    model = None if args.no_residual else ResidualModel.load(args.residual)
    if args.window is None:
        from canmon.classifier import DEFAULT_MODEL, read_card

        args.window = int(read_card(DEFAULT_MODEL)["window"])
    ds = simulate_windows(args.per_class, window=args.window, seed=args.seed, residual_model=model)
    ds.save(args.output)
    counts = np.bincount(ds.label, minlength=len(CLASS_NAMES))
    print(f"wrote {len(ds)} windows of {ds.window} samples ({len(np.unique(ds.run))} runs, seed {ds.seed}) "
          f"to {args.output}" + ("" if model is None else f", with their residuals ({model.path})"))
    for name, n in zip(CLASS_NAMES, counts):
        print(f"  {name:22s} {n}")
    return 0
