"""The seven sensor conditions (the classifier's classes) and the monitor's extra health states.

One enum, used by the fault injector, the dataset, the model card, the DBC value tables and the CLI.
"""

from __future__ import annotations

from enum import IntEnum


class FaultClass(IntEnum):
    """A sensor condition; the value is the class index and the ``<CH>_Health`` code."""

    normal = 0
    short_circuit = 1
    open_circuit = 2
    spike = 3
    bias = 4
    drift = 5
    periodic_disturbance = 6


class Health(IntEnum):
    """What the monitor says about a channel: a condition, or why it cannot say."""

    normal = 0
    short_circuit = 1
    open_circuit = 2
    spike = 3
    bias = 4
    drift = 5
    periodic_disturbance = 6
    signal_lost = 7
    not_available = 15


CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in FaultClass)
FAULTS: tuple[FaultClass, ...] = tuple(c for c in FaultClass if c is not FaultClass.normal)
# faults that move a channel's level: the monitor leaves a channel latched with one out of the other
# channels' predictions, and the training data's residuals of the healthy channels are made the same way
LEVEL_FAULTS: tuple[FaultClass, ...] = (FaultClass.short_circuit, FaultClass.open_circuit, FaultClass.bias,
                                        FaultClass.drift)


def fault_class(name: str) -> FaultClass:
    from canmon.errors import CanmonError

    try:
        return FaultClass[name]
    except KeyError:
        raise CanmonError(f"unknown class {name!r}: expected one of {', '.join(CLASS_NAMES)}") from None
