"""Live monitoring on a python-can bus: Notifier -> the monitor core -> flags back on the bus.

The core gets frames in small batches (whatever arrived within ``poll_s``, 50 ms: flags leave at
most that much later than their decision time); its results do not depend on the batching. When
the bus falls silent the runner lets frame time pass by the wall clock (``Monitor.advance_to``), so
``signal_lost`` still shows. When the bus fails, the runner
reports it (``MonitorStatus_State = bus_error``, an event), closes it, and reopens it with
exponential backoff, then resumes. Closing a failed bus never raises or hangs the runner
(python-can-remote's close handshake with a server that died does both). The log it is given gets
the frames in time order: each of the monitor's frames before the frames heard after its time.
"""

from __future__ import annotations

import contextlib
import heapq
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from canmon.errors import CanmonError
from canmon.monitor import Monitor

SILENCE_S = 0.2  # no frame at all for this long: let time pass by the wall clock
# no frame at all for this long (wall time) and the terminal is told once: a monitor on another bus than
# the emulator's (python-can's virtual bus is in-process only) hears nothing, and said nothing of it
NO_FRAMES_S = 3.0
CLOSE_TIMEOUT_S = 2.0  # a bus that takes longer to shut down is left behind (marked shut down)


@dataclass
class LiveStats:
    frames_in: int = 0
    frames_out: int = 0
    send_errors: int = 0
    bus_failures: int = 0
    reconnects: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    events: list[str] = field(default_factory=list)


class _Collector(can.Listener):
    """Queues frames and remembers a bus error reported by the Notifier thread."""

    def __init__(self) -> None:
        self.reader = can.BufferedReader()
        self.error: Exception | None = None

    def on_message_received(self, msg: can.Message) -> None:
        self.reader.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.error = exc

    def drain(self, timeout: float) -> list[can.Message]:
        first = self.reader.get_message(timeout)
        if first is None:
            return []
        out = [first]
        while (m := self.reader.get_message(0.0)) is not None:
            out.append(m)
        return out


def silence_warning(name: str, interface: str) -> str:
    """What the terminal is told when the bus ``name`` ('virtual:canmon') brought no frame in NO_FRAMES_S."""
    text = f"no frames on {name} in {NO_FRAMES_S:g} s; is the emulator on the same bus?"
    if interface == "virtual":
        text += (" python-can's virtual bus is in-process only: a canmon emulate in another process cannot "
                 "reach it; share a bus across processes with SocketCAN (-i socketcan -c vcan0) or "
                 "python-can-remote (-i remote -c ws://HOST:PORT/), see docs/hil.md")
    return text


def _send(bus: can.BusABC, frames: list[can.Message], stats: LiveStats) -> None:
    """Put the monitor's frames on the bus (a failed send is counted, not fatal)."""
    for m in frames:
        try:
            bus.send(m)
            stats.frames_out += 1
        except can.CanError:
            stats.send_errors += 1


def _record(log: Callable[[can.Message], None] | None, heard: list[can.Message], sent: list[can.Message]) -> None:
    """Log a batch's frames in time order: the monitor's frames carry the frame time of the tick that
    made them, earlier than the batch's last frames (at 20x real time a batch holds 1 s of frames). The
    frames heard keep their arrival order; each of the monitor's goes before the first frame heard after
    its time (after those of the same time)."""
    if log is None:
        return
    for m in heapq.merge(heard, sent, key=lambda m: m.timestamp):
        log(m)


def _shutdown(bus: can.BusABC, event: Callable[[str], None]) -> None:
    """Shut a bus down, in a thread with a timeout: an error or a hang is reported, not raised, and
    the bus is marked shut down so that python-can does not try again (and warn) at exit."""
    error: list[Exception] = []

    def close() -> None:
        try:
            bus.shutdown()
        except Exception as e:
            error.append(e)

    closer = threading.Thread(target=close, name="canmon-bus-close", daemon=True)
    closer.start()
    closer.join(CLOSE_TIMEOUT_S)
    if error or closer.is_alive():
        event("closing the bus failed: " + (f"{type(error[0]).__name__}: {error[0]}" if error
                                            else f"no answer within {CLOSE_TIMEOUT_S:g} s"))
        with contextlib.suppress(Exception):
            can.BusABC.shutdown(bus)


def run_live(
    monitor: Monitor,
    open_bus: Callable[[], can.BusABC],
    *,
    stop: threading.Event,
    log: Callable[[can.Message], None] | None = None,
    on_update: Callable[[], None] | None = None,
    on_event: Callable[[str], None] | None = None,
    poll_s: float = 0.05,
    backoff_s: tuple[float, float] = (0.5, 10.0),
    duration_s: float | None = None,
    silence_warning: str | None = None,
) -> LiveStats:
    """Monitor the bus ``open_bus()`` gives until ``stop`` is set (or ``duration_s``); ``on_event``
    hears each bus failure, retry and reopen as it happens (they are kept in ``LiveStats.events``),
    and ``silence_warning`` once, the first time no frame came for ``NO_FRAMES_S``."""
    stats = LiveStats()

    def event(text: str) -> None:
        stats.events.append(text)
        if on_event is not None:
            on_event(text)

    t_wall0, t_cpu0 = time.monotonic(), time.process_time()
    delay = backoff_s[0]
    last_frame_wall = time.monotonic()
    last_frame_clock: float | None = None
    warned = silence_warning is None
    while not stop.is_set():
        try:
            bus = open_bus()
        except Exception as e:
            stats.bus_failures += 1
            what = str(e) if isinstance(e, CanmonError) else f"cannot open bus: {type(e).__name__}: {e}"
            event(f"{what}; retrying in {delay:.1f} s")
            monitor.bus_error = True
            stop.wait(delay)
            delay = min(delay * 2, backoff_s[1])
            continue
        if stats.bus_failures:
            stats.reconnects += 1
            event("bus reopened")
        monitor.bus_error = False
        delay = backoff_s[0]
        collector = _Collector()
        notifier = can.Notifier(bus, [collector], timeout=0.1)
        next_poll = time.monotonic()
        try:
            while not stop.is_set():
                if duration_s is not None and time.monotonic() - t_wall0 >= duration_s:
                    stop.set()
                    break
                if collector.error is not None:
                    raise collector.error
                # batch what arrives within poll_s: one numpy pass per batch instead of per frame
                next_poll += poll_s
                stop.wait(max(0.0, next_poll - time.monotonic()))
                if time.monotonic() - next_poll > poll_s:
                    next_poll = time.monotonic()  # fell behind (a slow hop): do not try to catch up
                frames = collector.drain(0.0)
                if frames:
                    stats.frames_in += len(frames)
                    last_frame_wall = time.monotonic()
                    last_frame_clock = None
                    out = monitor.feed(frames)
                elif time.monotonic() - last_frame_wall > SILENCE_S:
                    # silence: frame time follows the wall clock, so timeouts still show
                    if last_frame_clock is None:
                        last_frame_clock = monitor.clock
                    out = monitor.advance_to(last_frame_clock + time.monotonic() - last_frame_wall)
                else:
                    out = []
                if not warned and time.monotonic() - last_frame_wall >= NO_FRAMES_S:
                    assert silence_warning is not None
                    event(silence_warning)
                    warned = True
                _send(bus, out, stats)
                _record(log, frames, out)
                if on_update is not None:
                    on_update()
            # stopping: take what already arrived (in the reader and in the bus queue), then end
            notifier.stop()
            rest = collector.drain(0.0)
            while (late := bus.recv(0.0)) is not None:
                rest.append(late)
            if rest:
                stats.frames_in += len(rest)
                out = monitor.feed(rest)
                _send(bus, out, stats)
                _record(log, rest, out)
        except CanmonError:
            raise  # ours, not the bus's (the log cannot be written): retrying would not help
        except Exception as e:  # the bus failed: report, close, reopen with backoff
            stats.bus_failures += 1
            monitor.bus_error = True
            event(f"bus failed: {type(e).__name__}: {e}; retrying in {delay:.1f} s")
            stop.wait(delay)
            delay = min(delay * 2, backoff_s[1])
        finally:
            notifier.stop()
            _shutdown(bus, event)
    stats.wall_s = time.monotonic() - t_wall0
    stats.cpu_s = time.process_time() - t_cpu0
    return stats
