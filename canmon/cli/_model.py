"""``--model``: a model bundle folder (the shipped one, ``models/``, by default) or a bare ONNX file."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.errors import ModelError

if TYPE_CHECKING:
    from canmon.bundle import Bundle

MODEL_HELP = ("model bundle: a folder with bundle.json, as `canmon learn` writes (default: the shipped one, "
              "models/); an .onnx file runs that CNN alone, with its card beside it and the shipped residual model")


def add_model_argument(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument("--model", type=Path, metavar="DIR", help=MODEL_HELP)


@dataclass(frozen=True)
class ModelChoice:
    """What ``--model`` selected: the CNN file, the residual model (None: the default one), and the
    bundle they came from (None for a bare ONNX file)."""

    cnn: Path
    residual: Path | None
    bundle: Bundle | None


def resolve_model(path: Path | None) -> ModelChoice:
    """The bundle (checked) or ONNX file ``--model`` names; a clear error for anything else."""
    from canmon.bundle import is_bundle, load_bundle

    if path is None or path.is_dir():
        if path is not None and not is_bundle(path):
            raise ModelError(f"model bundle {path}: no bundle.json in this folder (a bundle is what "
                             "`canmon learn --out DIR` writes; the shipped one is models/)")
        bundle = load_bundle(path)
        return ModelChoice(bundle.cnn, bundle.residual, bundle)
    if path.suffix.lower() == ".onnx":
        return ModelChoice(path, None, None)  # the classifier checks the file and its card
    if not path.exists():
        raise ModelError(f"model bundle {path}: not found (--model takes a bundle folder or an .onnx file)")
    raise ModelError(f"model {path}: not a bundle folder or an .onnx file")
