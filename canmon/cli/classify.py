"""``canmon classify FILE.npz``: one class name per window, from the shipped (or another) model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.cli._common import define_arguments
from canmon.cli._model import add_model_argument
from canmon.errors import InputError

if TYPE_CHECKING:
    import numpy as np


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("classify", help="classify sensor windows from an .npz file (arrays x and channel)")
    p.set_defaults(func=_do_classify)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "input", type=Path, help=".npz with x (n, W) in physical units and channel (n,) channel names or indices; "
        "optionally residual (n, W): each window's residual in units of its channel's range (NaN: not known), "
        "which the shipped model classifies better with (canmon.redundancy.planes.window_residuals)"
    )
    add_model_argument(p)
    p.add_argument(
        "--probabilities", action="store_true",
        help="print the class probabilities after the name, under a header row naming the classes"
    )


def read_windows(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """x (n, W), channel indices (n,) and the optional residual (n, W) from an .npz; InputError
    names the file or the row."""
    import numpy as np

    from canmon.channels import INDEX, NAMES

    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("x", "channel") if k not in z.files]
            if missing:
                raise InputError(
                    f"{path}: missing array(s) {', '.join(missing)} (has {', '.join(z.files) or 'none'})"
                )
            x, names = z["x"], z["channel"]
            residual = z["residual"] if "residual" in z.files else None
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a readable .npz file ({e})") from None
    if x.ndim != 2:
        raise InputError(f"{path}: x has shape {x.shape}: expected (windows, samples)")
    if names.ndim != 1 or len(names) != len(x):
        raise InputError(
            f"{path}: channel has shape {names.shape}: expected ({len(x)},), one name per row of x"
        )
    idx = np.empty(len(names), np.intp)
    for i, name in enumerate(names.tolist()):
        # a name, or an index in channel order (canmon dataset writes indices)
        if isinstance(name, (int, np.integer)) and not isinstance(name, bool) and 0 <= int(name) < len(NAMES):
            idx[i] = int(name)
        elif str(name) in INDEX:
            idx[i] = INDEX[str(name)]
        else:
            raise InputError(f"row {i}: unknown channel {name!r}: expected one of {', '.join(NAMES)} "
                             f"or an index 0-{len(NAMES) - 1}")
    if residual is not None and residual.shape != x.shape:
        raise InputError(f"{path}: residual has shape {residual.shape}: expected {x.shape}, like x")
    return x, idx, residual


def _do_classify(args: argparse.Namespace) -> int:
    from canmon.classifier import Classifier
    from canmon.cli._model import resolve_model

    x, ch, residual = read_windows(args.input)
    with Classifier.load(resolve_model(args.model).cnn) as clf:
        cls, prob = clf.classify(x, ch, residual=residual if clf.needs_residual else None)
        if args.probabilities:  # which column is which class: the model's own order, from its card
            print("class " + " ".join(clf.classes))
        for k, p in zip(cls, prob):
            line = clf.classes[int(k)]
            if args.probabilities:
                line += " " + " ".join(f"{v:.4f}" for v in p)
            print(line)
    return 0
