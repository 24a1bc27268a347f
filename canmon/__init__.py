"""canmon: a CWT + CNN sensor-fault monitor for aero-engine control systems on CAN."""

import os

# The monitor's matrices are small (a hop's residuals: 225 x 160); OpenBLAS threads only cost
# there: measured 0.42 ms a hop on one thread against 0.83 ms on two, and several ms when the
# other core is busy. Takes effect when canmon is imported before numpy; set it yourself to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from canmon.errors import CanmonError  # noqa: E402

__all__ = ["CanmonError", "__version__"]
__version__ = "0.1.0"
