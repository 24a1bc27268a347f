"""canmon: a CWT + CNN sensor-fault monitor for aero-engine control systems on CAN."""

from canmon.errors import CanmonError

__all__ = ["CanmonError", "__version__"]
__version__ = "0.1.0"
