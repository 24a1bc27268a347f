"""The monitor: timestamped frames in, SensorHealth / MonitorStatus frames out."""

from canmon.monitor.core import (
    MAX_TIME_S,
    TICK_S,
    Counters,
    Detection,
    HopTrace,
    HopView,
    Monitor,
    MonitorConfig,
    WindowClassifier,
    line_ratio,
    rail_band,
    running_median9,
)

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
