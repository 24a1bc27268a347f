"""``canmon evaluate``: score every model on the same splits, write docs/results.md and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._types import positive_int


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate", help="evaluate paper, rbf, production and MiniRocket; write docs/results.md"
    )
    p.set_defaults(func=_do_evaluate)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--models-dir",
        type=Path,
        help="checkpoints of paper/rbf (missing ones are trained; default: build/models)",
    )
    p.add_argument("--model", type=Path, help="production INT8 model (default: the shipped one)")
    p.add_argument("--results", type=Path, help="markdown output (default: docs/results.md)")
    p.add_argument("--figures", type=Path, help="figure folder (default: docs/figures)")
    p.add_argument("--test-per-class", type=positive_int, default=2000, help="large test set size (default: 2000)")
    p.add_argument(
        "--minirocket-python", type=Path, help="Python with aeon (default: build/aeon-venv/bin/python)"
    )
    p.add_argument(
        "--paper-epochs",
        type=int,
        help="maximum epochs of the paper's LeNet when it is trained "
        "(default: 40, early stopping on validation)",
    )
    p.add_argument("--no-progress", action="store_true")


def _do_evaluate(args: argparse.Namespace) -> int:
    from canmon.errors import CanmonError

    try:
        from canmon.train.evaluate import EvalConfig, run
    except ImportError as e:
        raise CanmonError(f"canmon evaluate needs the train extra (pip install -e '.[train]'): {e}") from None
    cfg = EvalConfig(test_per_class=args.test_per_class, progress=not args.no_progress)
    if args.paper_epochs:
        cfg.epochs["paper"] = args.paper_epochs
    if args.models_dir:
        cfg.models_dir = args.models_dir
    if args.model:
        cfg.production = args.model
        cfg.production_fp32 = args.model.with_name(args.model.name.replace("int8", "fp32"))
    if args.results:
        cfg.results = args.results
    if args.figures:
        cfg.figures = args.figures
    if args.minirocket_python:
        cfg.minirocket_python = args.minirocket_python
    run(cfg)
    print(f"wrote {cfg.results} and figures in {cfg.figures}")
    return 0
