"""``canmon info``: print the model card (JSON) of the shipped or another model, after checking it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="print the model card of the shipped (or another) model as JSON")
    p.add_argument(
        "--model", type=Path, help="ONNX model (default: the shipped one); card = same stem + .json"
    )
    p.set_defaults(func=_do_info)


def _do_info(args: argparse.Namespace) -> int:
    from canmon.classifier import Classifier

    with Classifier.load(args.model) as clf:
        print(json.dumps(clf.card, indent=2))
    return 0
