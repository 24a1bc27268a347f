"""The monitor: timestamped frames in, SensorHealth / MonitorStatus frames out (:class:`Monitor`).

Stages, one module each: intake (decode, E2E, counters), clock (the tick grid), windows, evidence (the
CNN's votes, the per-window checks, the residual evidence and its isolation), decide, status.
"""

from canmon.monitor.checks import line_ratio, rail_band, running_median9
from canmon.monitor.config import MAX_TIME_S, TICK_S, MonitorConfig
from canmon.monitor.core import HopTrace, Monitor, WindowClassifier
from canmon.monitor.evidence import HopView
from canmon.monitor.intake import Counters
from canmon.monitor.status import Detection

__all__ = [
    "MAX_TIME_S",
    "TICK_S",
    "Counters",
    "Detection",
    "HopTrace",
    "HopView",
    "Monitor",
    "MonitorConfig",
    "WindowClassifier",
    "line_ratio",
    "rail_band",
    "running_median9",
]
