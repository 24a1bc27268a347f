"""``canmon train``: train one model (paper, rbf or production) and write its checkpoint, ONNX
files and training curves into a folder. The shipped model is built by ``make model``."""

from __future__ import annotations

import argparse
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._types import nonnegative_int, positive_int


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a classifier (needs the train extra: torch)")
    p.set_defaults(func=_do_train)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=("paper", "rbf", "production"), default="production")
    p.add_argument(
        "--per-class",
        type=int,
        help="training windows per class (default: 500 for paper and rbf, "
        "as in the paper, split 70/30 by run; 6000 for production)",
    )
    p.add_argument("--epochs", type=positive_int, help="maximum epochs (early stopping on validation accuracy)")
    p.add_argument("--window", type=positive_int, default=256, help="window length in samples (default: 256)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="torch/numpy seed")
    p.add_argument(
        "--out", type=Path, default=Path("build/train"), help="output folder (default: build/train)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _do_train(args: argparse.Namespace) -> int:
    from canmon.errors import CanmonError

    try:
        from canmon.train.cli import train_command
    except ImportError as e:
        raise CanmonError(f"canmon train needs the train extra (pip install -e '.[train]'): {e}") from None
    return train_command(
        args.model,
        per_class=args.per_class,
        epochs=args.epochs,
        window=args.window,
        seed=args.seed,
        out=args.out,
        progress=not args.no_progress,
    )
