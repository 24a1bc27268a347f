"""What a run ran: a fingerprint of canmon's sources and the model the monitor loaded."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["code_fingerprint", "model_card"]


def code_fingerprint() -> str:
    """sha256 over canmon's own sources (every ``*.py`` of the package, with its path): the harness
    notes it, so a tree edited during a run shows."""
    root = Path(__file__).resolve().parents[1]  # canmon/, not canmon/hil/
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def model_card(monitor_args: Sequence[str]) -> dict[str, Any]:
    """Which model the monitor ran: the bundle (or bare ONNX file), the CNN's sha256 and creation time
    from its card."""
    from canmon.bundle import DEFAULT_BUNDLE, MANIFEST

    args = list(monitor_args)
    path = Path(args[args.index("--model") + 1]) if "--model" in args else DEFAULT_BUNDLE
    try:
        out: dict[str, Any] = {"path": str(path)}
        card_path = path.with_suffix(".json")
        if path.is_dir():
            manifest = json.loads((path / MANIFEST).read_text())
            out["bundle"] = manifest.get("name")
            cnn = manifest["parts"]["cnn"]
            card_path = path / cnn.get("card", Path(cnn["file"]).with_suffix(".json").name)
        card = json.loads(card_path.read_text())
        return {**out, "sha256": card["onnx"]["sha256"], "created_utc": card.get("created_utc")}
    except (OSError, ValueError, KeyError, TypeError) as e:
        return {"path": str(path), "error": str(e)}
