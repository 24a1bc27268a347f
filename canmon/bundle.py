"""A model bundle: everything the monitor knows of one engine's "normal", in one folder.

``DIR/bundle.json`` names the parts, each with its sha256, and says what the bundle was fit on::

    {"format": "canmon-bundle", "format_version": 1, "name": ..., "engine": ...,
     "channels": {"PLA": "monitored", ..., "P5": "not_available"},
     "parts": {"cnn":      {"file": "cnn.onnx", "card": "cnn.json", "sha256": ...},
               "residual": {"file": "residual.npz", "card": "residual.json", "sha256": ...},
               "lever":    {"kind": "canmon.lever/1"},
               "thresholds": {"file": "thresholds.json", "sha256": ...},
               "validation": {"file": "validation.json", "sha256": ...}},
     "fit": {"by": ..., "inputs": [{"file": ..., "sha256": ..., "hours": ...}], ...}}

The shipped bundle is ``models/`` (canmon's simulated turboshaft); ``canmon learn`` writes others.
:func:`load_bundle` checks the whole folder before anything runs: a part missing, a file whose
sha256 is not the manifest's, a manifest of another format version, or parts that do not fit each
other (a CNN trained on another residual model's residuals) is refused with a
:class:`~canmon.errors.ModelError` naming the bundle and the part. It reads JSON and hashes files
only: no onnxruntime, no scipy, so ``canmon info`` stays quick.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canmon.channels import NAMES
from canmon.errors import ModelError
from canmon.paths import MODELS_DIR
from canmon.redundancy.kinds import LEVER_KINDS, LEVER_RESIDUAL

if TYPE_CHECKING:
    from canmon.redundancy.lever import LeverModel

__all__ = ["CHANNEL_STATES", "DEFAULT_BUNDLE", "FORMAT", "FORMAT_VERSION", "MANIFEST", "Bundle", "is_bundle",
           "load_bundle", "refresh_manifest", "sha256_of", "write_manifest"]

FORMAT = "canmon-bundle"
FORMAT_VERSION = 1
MANIFEST = "bundle.json"
DEFAULT_BUNDLE = MODELS_DIR
CHANNEL_STATES = ("monitored", "not_available")
REQUIRED_PARTS = ("cnn",)
FILE_PARTS = ("cnn", "residual", "lever", "thresholds", "validation")  # the parts that may have a file


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def is_bundle(path: str | Path) -> bool:
    """Is ``path`` a folder with a bundle manifest?"""
    return (Path(path) / MANIFEST).is_file()


@dataclass(frozen=True)
class Bundle:
    """A checked bundle: the paths of its parts and what the manifest says."""

    path: Path
    manifest: dict[str, Any]
    cnn: Path  # the ONNX file; its card is cnn_card
    cnn_card: Path
    residual: Path | None  # the residual model's .npz (its card beside it), None: the bundle has none
    lever: dict[str, Any]  # {"kind": ...}: the lever's own model
    thresholds: dict[str, Any] = field(default_factory=dict)  # Thresholds fields the fit set
    validation: dict[str, Any] | None = None  # the validation report, if the bundle has one
    channels: dict[str, str] = field(default_factory=dict)  # channel -> "monitored" | "not_available"

    @property
    def name(self) -> str:
        return str(self.manifest.get("name", self.path.name))

    @property
    def engine(self) -> str:
        return str(self.manifest.get("engine", "unknown"))

    @property
    def not_available(self) -> tuple[str, ...]:
        """The channels the bundle was fit without: never monitored."""
        return tuple(ch for ch in NAMES if self.channels.get(ch) == "not_available")

    def lever_model(self) -> LeverModel | None:
        """The lever's model the monitor runs (None: PLA predicted by the residual model like any channel)."""
        from canmon.redundancy.lever import CONTROL_LAW

        return CONTROL_LAW if self.lever.get("kind") == LEVER_RESIDUAL else None

    @property
    def fit(self) -> dict[str, Any]:
        return dict(self.manifest.get("fit", {}))

    def config_overrides(self) -> dict[str, Any]:
        """The monitor settings the bundle sets (its thresholds, the channels it has no model of), flat,
        to apply before the user's flags (``MonitorConfig.of``)."""
        out = {k: tuple(v) if isinstance(v, list) else v for k, v in self.thresholds.items()}
        if self.not_available:
            out["not_available"] = self.not_available
        return out


def _fail(bundle: Path, what: str) -> ModelError:
    return ModelError(f"model bundle {bundle}: {what}")


def _read_json(bundle: Path, path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise _fail(bundle, f"{what} {path.name}: not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _fail(bundle, f"{what} {path.name}: not readable JSON ({e})") from None


def _part_file(bundle: Path, parts: dict[str, Any], name: str, check_sha: bool = True) -> Path | None:
    """The checked file of part ``name`` (None where the part has none)."""
    part = parts.get(name)
    if part is None:
        return None
    if not isinstance(part, dict):
        raise _fail(bundle, f"part {name!r} must be an object in {MANIFEST}")
    if "file" not in part:
        return None
    rel = Path(str(part["file"]))
    if rel.is_absolute() or ".." in rel.parts:
        raise _fail(bundle, f"part {name!r}: file {rel} must be a name inside the bundle")
    path = bundle / rel
    if not path.is_file():
        raise _fail(bundle, f"part {name!r}: file {rel} not found")
    if check_sha:
        want = part.get("sha256")
        got = sha256_of(path)
        if want != got:
            raise _fail(bundle, f"part {name!r}: {rel} has sha256 {got[:12]}..., {MANIFEST} says "
                                f"{str(want)[:12]}...: the file or the manifest is stale")
    return path


def load_bundle(path: str | Path | None = None) -> Bundle:
    """Check and describe the bundle in folder ``path`` (default: the shipped one, ``models/``)."""
    from canmon.monitor.config import Thresholds  # the fields thresholds may set

    bundle = Path(path) if path is not None else DEFAULT_BUNDLE
    if not bundle.is_dir():
        raise ModelError(f"model bundle {bundle}: not a folder (a bundle is a folder with {MANIFEST})")
    manifest = _read_json(bundle, bundle / MANIFEST, "manifest")
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise _fail(bundle, f"{MANIFEST} is not a canmon bundle manifest (format {manifest.get('format')!r} "
                            f"where {FORMAT!r} is expected)" if isinstance(manifest, dict)
                    else f"{MANIFEST} must be a JSON object")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise _fail(bundle, f"format version {version!r}; this canmon reads version {FORMAT_VERSION}")
    parts = manifest.get("parts")
    if not isinstance(parts, dict):
        raise _fail(bundle, f"{MANIFEST} has no 'parts' object")
    unknown = sorted(set(parts) - set(FILE_PARTS))
    if unknown:
        raise _fail(bundle, f"unknown parts {', '.join(unknown)} (this canmon knows {', '.join(FILE_PARTS)})")
    for name in REQUIRED_PARTS:
        if name not in parts:
            raise _fail(bundle, f"part {name!r} is missing from {MANIFEST}")
    files = {name: _part_file(bundle, parts, name) for name in FILE_PARTS}
    cnn = files["cnn"]
    if cnn is None:
        raise _fail(bundle, "part 'cnn' names no file")
    card_rel = parts["cnn"].get("card", cnn.with_suffix(".json").name)
    cnn_card = bundle / str(card_rel)
    card = _read_json(bundle, cnn_card, "part 'cnn': card")
    if not isinstance(card, dict):
        raise _fail(bundle, f"part 'cnn': card {cnn_card.name} must be a JSON object")
    residual = files["residual"]
    lever = parts.get("lever", {"kind": LEVER_RESIDUAL})  # a bundle without one runs canmon's control law
    if lever.get("kind") not in LEVER_KINDS:
        raise _fail(bundle, f"part 'lever': kind {lever.get('kind')!r} (this canmon runs {', '.join(LEVER_KINDS)})")
    # the parts must fit each other: the CNN takes the residuals of the residual model it was trained on
    wants = card.get("residual")
    if isinstance(wants, dict) and wants.get("sha256"):
        if residual is None:
            raise _fail(bundle, f"part 'cnn' ({cnn.name}) was trained on the residuals of residual model "
                                f"{wants.get('file')} but the bundle has no 'residual' part")
        got = sha256_of(residual)
        if got != wants["sha256"]:
            raise _fail(bundle, f"part 'cnn' ({cnn.name}) was trained on residual model sha256 "
                                f"{str(wants['sha256'])[:12]}..., part 'residual' ({residual.name}) is "
                                f"{got[:12]}...: the parts do not fit each other")
        if wants.get("lever", LEVER_RESIDUAL) != lever.get("kind"):
            raise _fail(bundle, f"part 'cnn' was trained on lever residuals {wants.get('lever')!r}, part 'lever' "
                                f"is {lever.get('kind')!r}: the parts do not fit each other")
    if residual is not None and not residual.with_suffix(".json").is_file():
        raise _fail(bundle, f"part 'residual': card {residual.with_suffix('.json').name} not found")
    thresholds: dict[str, Any] = {}
    if files["thresholds"] is not None:
        thresholds = _read_json(bundle, files["thresholds"], "part 'thresholds':")
        if not isinstance(thresholds, dict):
            raise _fail(bundle, f"part 'thresholds': {files['thresholds'].name} must be a JSON object")
        known = {f.name for f in dataclasses.fields(Thresholds)}
        bad = sorted(set(thresholds) - known)
        if bad:
            raise _fail(bundle, f"part 'thresholds': unknown settings {', '.join(bad)} (a bundle sets the fields of "
                                "canmon.monitor.config.Thresholds; the others are the user's)")
    validation = None
    if files["validation"] is not None:
        validation = _read_json(bundle, files["validation"], "part 'validation':")
    channels = manifest.get("channels", {ch: "monitored" for ch in NAMES})
    if not isinstance(channels, dict) or set(channels) != set(NAMES) \
            or any(v not in CHANNEL_STATES for v in channels.values()):
        raise _fail(bundle, f"'channels' must give each of {', '.join(NAMES)} one of {', '.join(CHANNEL_STATES)}")
    return Bundle(bundle, manifest, cnn, cnn_card, residual, lever, thresholds, validation, dict(channels))


def write_manifest(bundle: Path, *, name: str, engine: str, parts: dict[str, dict[str, Any]],
                   channels: dict[str, str] | None = None, fit: dict[str, Any] | None = None) -> Path:
    """Write ``bundle/bundle.json`` for the parts' files already in the folder (their sha256 taken now)."""
    out: dict[str, dict[str, Any]] = {}
    for pname, part in parts.items():
        p = dict(part)
        if "file" in p:
            p["sha256"] = sha256_of(bundle / p["file"])
        out[pname] = p
    manifest = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "engine": engine,
                "channels": channels or {ch: "monitored" for ch in NAMES}, "parts": out, "fit": fit or {}}
    path = bundle / MANIFEST
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    return path


def refresh_manifest(bundle: Path) -> Path | None:
    """Take the sha256 of every part's file anew in an existing manifest (after a build rewrote a part
    in place, as ``make model`` and ``make residual`` do in ``models/``); None where ``bundle`` has none."""
    path = bundle / MANIFEST
    if not path.is_file():
        return None
    manifest = json.loads(path.read_text())
    for part in manifest.get("parts", {}).values():
        if isinstance(part, dict) and "file" in part:
            part["sha256"] = sha256_of(bundle / part["file"])
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    return path
