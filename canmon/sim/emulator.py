"""The engine ECU emulator: simulation -> E2E-protected sensor frames -> a python-can bus or log.

:class:`Emulator` is the pure part (samples in, frames out, ``FaultInject`` / ``FaultClear``
frames obeyed); :func:`run` paces it onto a bus, drift-free against the wall clock or as fast as
possible, and writes every frame to an optional log writer.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from canmon.bus.codec import FAULT_CLEAR, FAULT_INJECT, Codec, FaultCommand, FrameError
from canmon.channels import DT, NAMES
from canmon.health import FaultClass
from canmon.sim.faults import Fault, random_fault, spread_pulses
from canmon.sim.scenario import Scenario
from canmon.sim.simulation import Simulator

BLOCK = 10  # samples simulated at a time (0.1 s): a received FaultInject takes effect within it


@dataclass
class EmulatorStats:
    frames_sent: int = 0
    samples: int = 0
    commands: int = 0
    rejected_commands: list[str] = field(default_factory=list)
    send_errors: int = 0
    late_s: float = 0.0  # worst lateness of a realtime send against its schedule


class Emulator:
    """Turns a :class:`Simulator` into sensor frames; ``start_time`` stamps sample 0."""

    def __init__(self, scenario: Scenario, seed: int | None = None, codec: Codec | None = None,
                 start_time: float = 0.0) -> None:
        self.sim = Simulator(scenario, seed)
        self.codec = codec or Codec()
        self.start_time = start_time
        self._cmd_rng = np.random.default_rng([self.sim.seed, 2])
        self._inject_id = self.codec.frame_ids[FAULT_INJECT]
        self._clear_id = self.codec.frame_ids[FAULT_CLEAR]

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def step(self, n: int = BLOCK) -> list[can.Message]:
        """The frames of the next ``n`` samples: per sample EngineSensors1..3, 10 ms apart."""
        first = self.sim.sample
        chunk = self.sim.advance(n)
        ids, data = self.codec.encode_sensor_batch(chunk.reading, counters=first % 16)
        per = len(ids) // n
        stamps = self.start_time + (first + np.repeat(np.arange(n), per)) * DT
        return [
            can.Message(timestamp=float(ts), arbitration_id=int(i), data=bytes(d), is_extended_id=False,
                        is_rx=False)
            for ts, i, d in zip(stamps, ids, data)
        ]

    def handle(self, msg: can.Message) -> str | None:
        """Obey a FaultInject / FaultClear frame; returns a description, None for other frames.

        Raises FrameError for a malformed command (bad channel or class).
        """
        if msg.is_extended_id or msg.arbitration_id not in (self._inject_id, self._clear_id):
            return None
        if msg.arbitration_id == self._clear_id:
            _, sig = self.codec.decode(msg)
            ch = int(sig[f"{FAULT_CLEAR}_Channel"])
            if ch != 255 and not 0 <= ch < len(NAMES):
                raise FrameError(f"{FAULT_CLEAR}: channel {ch} is neither 0..{len(NAMES) - 1} nor 255 (all)")
            self.sim.clear(None if ch == 255 else NAMES[ch])
            return f"t={self.time_s:.2f}s clear {'all' if ch == 255 else NAMES[ch]}"
        fault = self.fault_from_command(self.codec.decode_fault_inject(msg))
        self.sim.inject(fault)
        return f"t={self.time_s:.2f}s inject {fault.kind.name} on {fault.channel} at {fault.start_s:.2f}s"

    def fault_from_command(self, cmd: FaultCommand) -> Fault:
        """A FaultInject command as a Fault starting ``start_delay`` after now.

        A zero magnitude (bias, periodic), rate (drift) or frequency (periodic) is drawn from the
        fault table; spike's ``frequency`` field is its number of pulses (0: drawn).
        """
        name = NAMES[cmd.channel]
        start = self.time_s + cmd.start_delay
        duration = cmd.duration or None
        f = random_fault(cmd.fault, name, start, self._cmd_rng, duration)
        k = cmd.fault
        if k in (FaultClass.short_circuit, FaultClass.open_circuit):
            return Fault(name, k, start, duration, level=abs(cmd.magnitude))
        if k is FaultClass.bias and cmd.magnitude:
            return Fault(name, k, start, duration, magnitude=cmd.magnitude)
        if k is FaultClass.drift and cmd.rate:
            return Fault(name, k, start, duration, rate=cmd.rate)
        if k is FaultClass.periodic_disturbance:
            return Fault(name, k, start, duration, magnitude=abs(cmd.magnitude) or f.magnitude,
                         frequency_hz=cmd.frequency or f.frequency_hz, phase=f.phase)
        if k is FaultClass.spike and (cmd.magnitude or cmd.frequency):
            count = int(cmd.frequency) or len(f.pulses)
            amp = cmd.magnitude or f.pulses[0].amplitude
            return Fault(name, k, start, duration, pulses=spread_pulses(count, amp))
        return f


def run(
    emulator: Emulator,
    bus: can.BusABC,
    *,
    duration_s: float | None,
    realtime: bool = True,
    log: Callable[[can.Message], None] | None = None,
    stop: threading.Event | None = None,
    on_event: Callable[[str], None] | None = None,
    speed: float = 1.0,
    on_progress: Callable[[EmulatorStats], None] | None = None,
) -> EmulatorStats:
    """Send the emulator's frames on ``bus`` until ``duration_s`` (None: until ``stop`` is set).

    Realtime pacing is drift-free: sample k is due at start + k * 10 ms on the monotonic clock,
    whatever the lateness of earlier sends; ``speed`` > 1 runs that schedule faster (the frames'
    timestamps stay simulated time). Frames received on the bus are passed to
    :meth:`Emulator.handle` between blocks of 0.1 s; ``on_progress`` is given the stats after each block.
    """
    stop = stop or threading.Event()
    stats = EmulatorStats()
    reader = can.BufferedReader()
    notifier = can.Notifier(bus, [reader], timeout=0.05)
    end_sample = None if duration_s is None else int(round(duration_s / DT))
    t0 = time.monotonic()
    if realtime and speed == 1.0:
        emulator.start_time = time.time()
    try:
        while not stop.is_set() and (end_sample is None or emulator.sim.sample < end_sample):
            while (msg := reader.get_message(0.0)) is not None:
                try:
                    what = emulator.handle(msg)
                except Exception as e:  # a bad command is reported and skipped, never fatal
                    stats.rejected_commands.append(f"frame 0x{msg.arbitration_id:X}: {e}")
                    what = None
                if what is not None:
                    stats.commands += 1
                    if log is not None:
                        log(msg)
                    if on_event is not None:
                        on_event(what)
            n = BLOCK if end_sample is None else min(BLOCK, end_sample - emulator.sim.sample)
            first = emulator.sim.sample
            frames = emulator.step(n)
            per = len(frames) // n
            for k in range(n):
                if realtime:
                    due = t0 + (first + k) * DT / speed
                    wait = due - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
                    else:
                        stats.late_s = max(stats.late_s, -wait)
                for msg in frames[k * per : (k + 1) * per]:
                    try:
                        bus.send(msg)
                        stats.frames_sent += 1
                    except can.CanError:
                        stats.send_errors += 1
                    if log is not None:
                        log(msg)
            stats.samples += n
            if on_progress is not None:
                on_progress(stats)
    finally:
        notifier.stop()
    return stats
