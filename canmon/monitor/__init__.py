"""The monitor: timestamped frames in, SensorHealth / MonitorStatus frames out (:class:`Monitor`).

Stages, one module each: intake (decode, E2E, counters), clock (the tick grid), windows, evidence (the
CNN's votes, the per-window checks, the residual evidence and its isolation), decide, status.

Importing the package loads only its configuration (:class:`MonitorConfig`); the stages' names are
imported when first used, so that ``canmon info`` checks a bundle's thresholds against the config
without loading python-can, cantools and scipy (tests/test_startup.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from canmon.monitor.config import MAX_TIME_S, TICK_S, MonitorConfig, Thresholds

if TYPE_CHECKING:
    from canmon.monitor.checks import line_ratio, rail_band, running_median9
    from canmon.monitor.core import HopTrace, Monitor, WindowClassifier
    from canmon.monitor.evidence import HopView
    from canmon.monitor.intake import Counters
    from canmon.monitor.status import Detection, SignalLoss

__all__ = [
    "MAX_TIME_S",
    "TICK_S",
    "Counters",
    "Detection",
    "HopTrace",
    "HopView",
    "Monitor",
    "MonitorConfig",
    "SignalLoss",
    "Thresholds",
    "WindowClassifier",
    "line_ratio",
    "rail_band",
    "running_median9",
]


def __getattr__(name: str) -> Any:
    """A stage's name, imported the first time it is asked for (PEP 562; import statements, not a table
    of names, so that tests/test_layout.py sees the package's imports)."""
    if name in ("line_ratio", "rail_band", "running_median9"):
        from canmon.monitor import checks as stage
    elif name in ("HopTrace", "Monitor", "WindowClassifier"):
        from canmon.monitor import core as stage  # type: ignore[no-redef]
    elif name == "HopView":
        from canmon.monitor import evidence as stage  # type: ignore[no-redef]
    elif name == "Counters":
        from canmon.monitor import intake as stage  # type: ignore[no-redef]
    elif name in ("Detection", "SignalLoss"):
        from canmon.monitor import status as stage  # type: ignore[no-redef]
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(stage, name)
    globals()[name] = value
    return value
