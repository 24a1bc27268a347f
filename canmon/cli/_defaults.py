"""The defaults the command line shows, as constants: the modules they come from import numpy, scipy
or torch, which ``canmon <cmd> --help`` must not wait for. tests/test_startup.py checks that they
equal those modules' values."""

from __future__ import annotations

HOP_S = 0.25  # canmon.monitor.MonitorConfig.hop_s
CONFIRM = 2  # canmon.monitor.MonitorConfig.confirm
MAX_LAG_S = 1.0  # canmon.bus.live.MAX_LAG_S
ENGINES = ("turboshaft", "turbofan")  # canmon.sim.scenario.ENGINES
# canmon.learn.fit.LearnConfig's fields that `canmon learn` takes flags for
LEARN = {"seed": 0, "workers": 2, "false_alarms_per_hour": 0.1, "validation_faults": 120, "min_hours": 0.5}
