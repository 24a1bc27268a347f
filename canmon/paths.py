"""Where canmon's data files live: the DBC and the shipped models, beside the package in the repository."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DBC_DIR = ROOT / "dbc"
MODELS_DIR = ROOT / "models"
