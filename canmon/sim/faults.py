"""The six sensor faults of the paper's table, injected at the sensor output.

Every size is a fraction of the channel's range R (``canmon.channels``). A :class:`Fault` is a
pure description (class, onset, parameters); :meth:`Fault.apply` adds it to a stretch of readings
given their absolute times, so the emulator can apply it chunk by chunk and the dataset builder
to one window, with the same result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from canmon.channels import DT, channel
from canmon.health import FaultClass

# Parameter ranges (fractions of R), from the project's fault table.
SHORT_LEVEL = (0.0, 0.05)  # reading = lo + level * R
OPEN_LEVEL = (0.0, 0.03)  # reading = hi - level * R
SPIKE_AMPLITUDE = (0.05, 0.3)
SPIKE_COUNT = (1, 5)
SPIKE_WIDTH = (1, 3)  # samples
SPIKE_SPAN_S = 0.5  # the pulses fall within this time after onset
SPREAD_WIDTH = 2  # samples: the width of each pulse of :func:`spread_pulses`
BIAS_OFFSET = (0.02, 0.15)
DRIFT_RATE = (0.02, 0.2)  # R per second
PERIODIC_AMPLITUDE = (0.02, 0.15)
PERIODIC_FREQUENCY = (1.0, 45.0)  # Hz, below Nyquist (50 Hz mains hum aliases to DC at 100 Hz)
# A bias keeps the reading this far (fraction of R) from either rail. Closer, it is the fault table's
# short or open circuit reading (a level within 5 % / 3 % of R of a rail, plus noise up to 1 % of R):
# the same signal under two labels, which no classifier can tell apart.
BIAS_RAIL_CLEARANCE = 0.10


@dataclass(frozen=True)
class Pulse:
    delay_s: float  # after onset
    width: int  # samples
    amplitude: float  # fraction of R, signed


@dataclass(frozen=True)
class Fault:
    """One fault on one channel. ``duration_s`` None means until cleared."""

    channel: str
    kind: FaultClass
    start_s: float
    duration_s: float | None = None
    level: float = 0.0  # short/open circuit: distance from the rail, fraction of R
    magnitude: float = 0.0  # bias offset / periodic amplitude, fraction of R (signed for bias)
    rate: float = 0.0  # drift, R per second (signed)
    frequency_hz: float = 0.0  # periodic disturbance
    phase: float = 0.0  # periodic disturbance, radians
    pulses: tuple[Pulse, ...] = field(default=())

    def __post_init__(self) -> None:
        channel(self.channel)  # validates the name
        if self.kind is FaultClass.normal:
            raise ValueError("a Fault needs a fault class, not 'normal'")

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    def active(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.start_s - 1e-9) & (t < self.end_s - 1e-9)

    def shifted(self, start_s: float) -> Fault:
        return replace(self, start_s=start_s)

    def apply(self, t: np.ndarray, y: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
        """Readings ``y`` (physical, noisy) at times ``t`` with this fault added; returns a new array.

        ``sigma`` is the channel's noise sigma: a short or open circuit replaces the reading by the
        rail level plus fresh noise of the same sigma.
        """
        ch = channel(self.channel)
        on = self.active(t)
        if not on.any():
            return y
        out = np.array(y, dtype=float, copy=True)
        since = t[on] - self.start_s
        k = self.kind
        if k is FaultClass.short_circuit:
            out[on] = ch.lo + self.level * ch.range + rng.standard_normal(on.sum()) * sigma
        elif k is FaultClass.open_circuit:
            out[on] = ch.hi - self.level * ch.range + rng.standard_normal(on.sum()) * sigma
        elif k is FaultClass.spike:
            idx = np.flatnonzero(on)
            for p in self.pulses:
                hit = (since >= p.delay_s - 1e-9) & (since < p.delay_s + p.width * DT - 1e-9)
                out[idx[hit]] += p.amplitude * ch.range
        elif k is FaultClass.bias:
            out[on] += self.magnitude * ch.range
        elif k is FaultClass.drift:
            out[on] += self.rate * ch.range * since
        elif k is FaultClass.periodic_disturbance:
            out[on] += self.magnitude * ch.range * np.sin(2 * np.pi * self.frequency_hz * since + self.phase)
        return out

    def size(self, at_s: float, reading_before: float) -> float:
        """The fault's size in physical units as seen at time ``at_s`` (used for SNR).

        Short/open circuit: the step from the healthy reading to the rail level; spike: the
        largest pulse; bias: the offset; drift: the offset reached at ``at_s``; periodic: amplitude.
        """
        ch = channel(self.channel)
        k = self.kind
        if k is FaultClass.short_circuit:
            return abs(reading_before - (ch.lo + self.level * ch.range))
        if k is FaultClass.open_circuit:
            return abs(ch.hi - self.level * ch.range - reading_before)
        if k is FaultClass.spike:
            seen = [abs(p.amplitude) for p in self.pulses if self.start_s + p.delay_s <= at_s + 1e-9]
            return max(seen, default=0.0) * ch.range
        if k is FaultClass.drift:
            return abs(self.rate) * ch.range * max(0.0, min(at_s, self.end_s) - self.start_s)
        return abs(self.magnitude) * ch.range


def spread_pulses(count: int, amplitude: float) -> tuple[Pulse, ...]:
    """``count`` pulses of one ``amplitude``, evenly spread over :data:`SPIKE_SPAN_S` from the onset,
    each :data:`SPREAD_WIDTH` samples wide: the spike a FaultInject frame describes (its Frequency
    field is the count), and a scenario's ``pulses = N``."""
    delays = np.linspace(0.0, SPIKE_SPAN_S, count) if count > 1 else np.zeros(1)
    return tuple(Pulse(float(np.round(d / DT) * DT), SPREAD_WIDTH, float(amplitude)) for d in delays)


def random_fault(
    kind: FaultClass,
    channel_name: str,
    start_s: float,
    rng: np.random.Generator,
    duration_s: float | None = None,
) -> Fault:
    """A fault of class ``kind`` with size, slope, frequency drawn from the fault table's ranges."""
    sign = float(rng.choice((-1.0, 1.0)))
    base = Fault(channel_name, kind, start_s, duration_s)
    if kind is FaultClass.short_circuit:
        return replace(base, level=float(rng.uniform(*SHORT_LEVEL)))
    if kind is FaultClass.open_circuit:
        return replace(base, level=float(rng.uniform(*OPEN_LEVEL)))
    if kind is FaultClass.spike:
        n = int(rng.integers(SPIKE_COUNT[0], SPIKE_COUNT[1] + 1))
        delays = np.sort(np.concatenate([[0.0], rng.uniform(0.0, SPIKE_SPAN_S, n - 1)]))
        delays = np.round(delays / DT) * DT
        pulses = tuple(
            Pulse(
                float(d),
                int(rng.integers(SPIKE_WIDTH[0], SPIKE_WIDTH[1] + 1)),
                float(rng.choice((-1.0, 1.0)) * rng.uniform(*SPIKE_AMPLITUDE)),
            )
            for d in delays
        )
        return replace(base, pulses=pulses)
    if kind is FaultClass.bias:
        return replace(base, magnitude=sign * float(rng.uniform(*BIAS_OFFSET)))
    if kind is FaultClass.drift:
        return replace(base, rate=sign * float(rng.uniform(*DRIFT_RATE)))
    if kind is FaultClass.periodic_disturbance:
        return replace(
            base,
            magnitude=float(rng.uniform(*PERIODIC_AMPLITUDE)),
            frequency_hz=float(rng.uniform(*PERIODIC_FREQUENCY)),
            phase=float(rng.uniform(0, 2 * np.pi)),
        )
    raise ValueError(f"no fault model for class {kind.name!r}")


def clear_of_rails(fault: Fault, t: np.ndarray, healthy: np.ndarray) -> Fault:
    """``fault``, or, for a bias that would bring the ``healthy`` readings (at times ``t``) within
    :data:`BIAS_RAIL_CLEARANCE` of a rail while it is active, the same bias with the other sign.

    The draws (:func:`random_fault`) do not know the reading; the dataset and the campaign, which do,
    pass their biases through this so that a bias is never a short or open circuit's reading."""
    if fault.kind is not FaultClass.bias:
        return fault
    on = fault.active(t)
    if not on.any():
        return fault
    ch = channel(fault.channel)
    frac = (np.asarray(healthy, dtype=float)[on] - ch.lo) / ch.range

    def clear(m: float) -> bool:
        return bool(np.all((frac + m > BIAS_RAIL_CLEARANCE) & (frac + m < 1.0 - BIAS_RAIL_CLEARANCE)))

    if clear(fault.magnitude) or not clear(-fault.magnitude):
        return fault
    return replace(fault, magnitude=-fault.magnitude)
