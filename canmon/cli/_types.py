"""argparse ``type=`` functions that check a number's range where it is parsed, so that a bad value
is argparse's own one-line usage error naming the flag (``argument --confirm: must be an integer >= 1,
got '0'``), not a crash or a silent misrun later. Light: argparse and math only."""

from __future__ import annotations

import argparse
import math

__all__ = ["nonnegative_float", "nonnegative_int", "positive_float", "positive_int"]


def _int(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
    return value


def _float(text: str, zero_ok: bool) -> float:
    rule = f"must be a finite number {'>=' if zero_ok else '>'} 0"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{rule}, got {text!r}") from None
    if not math.isfinite(value) or value < 0 or (value == 0 and not zero_ok):
        raise argparse.ArgumentTypeError(f"{rule}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: --confirm, --workers, --batch ...)."""
    return _int(text, 1)


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (--seed, --faults where 0 means fault-free hours only)."""
    return _int(text, 0)


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, periods, rates: --hop, --duration, --speed ...)."""
    return _float(text, zero_ok=False)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (--hours, --load-fps, --min-hours, where 0 means none)."""
    return _float(text, zero_ok=True)
