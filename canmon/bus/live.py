"""Live monitoring on a python-can bus: Notifier -> a bounded queue -> the monitor core -> flags back on the bus.

The Notifier's thread drains the bus on its own into a :class:`FrameQueue` (bounded: when full it drops
the oldest frame and counts it, ``MonitorLoad_FramesDropped``), so no frame waits in a socket buffer
while the core computes; the GIL's switch interval is shortened while the runner runs (``SWITCH_S``), so
that thread gets the interpreter within a millisecond of a frame's arrival. The core gets frames in
small batches (whatever arrived within ``poll_s``, 50 ms: flags leave at most that much later than
their decision time); its results do not depend on the batching. When the oldest frame held has
waited more than ``max_lag_s`` (1 s), the runner is behind: it has the core skip the hops before the
first frame that arrived within ``max_lag_s`` (``Monitor.feed(shed_before=)``, their frames in one call),
the oldest first, then feeds one hop of frame time at a time until it has caught up; MonitorStatus says
``degraded`` meanwhile (docs/decisions/load-shedding.md). When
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
import math
import sys
import threading
import time
from collections import deque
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
MAX_LAG_S = 1.0  # the oldest frame held waited longer than this (wall time): behind, hops are skipped
QUEUE_FRAMES = 20_000  # frames the intake queue holds (50 s of the engine's 400 frames/s; ~10 MB)
# the GIL switch interval while monitoring live (CPython's default: 5 ms): a thread that wants the
# interpreter while another computes in Python waits this long for it, the Notifier's reader at every
# frame (docs/decisions/load-shedding.md)
SWITCH_S = 0.001


@dataclass
class LiveStats:
    frames_in: int = 0
    frames_out: int = 0
    send_errors: int = 0
    bus_failures: int = 0
    reconnects: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    frames_dropped: int = 0  # by the full intake queue (the oldest first)
    queue_high_water: int = 0  # the most frames the intake queue held at once
    lag_max_s: float = 0.0  # the longest a frame waited in the queue before the core got it (wall time)
    behind_s: float = 0.0  # wall time the runner spent behind (skipping hops)
    events: list[str] = field(default_factory=list)


class FrameQueue(can.Listener):
    """The intake queue: the Notifier's thread puts each frame in with the wall time it arrived
    (``time.monotonic``), the runner takes them out; at most ``size`` frames, the oldest dropped and
    counted (``dropped``) when a frame arrives at a full queue. Remembers its high-water mark, and a bus
    error the Notifier reports."""

    def __init__(self, size: int = QUEUE_FRAMES) -> None:
        if size < 1:
            raise ValueError(f"intake queue size {size} is not positive")
        self.size = size
        self.dropped = 0
        self.high_water = 0
        self.error: Exception | None = None
        self._frames: deque[tuple[float, can.Message]] = deque()
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        now = time.monotonic()
        with self._lock:
            if len(self._frames) >= self.size:
                self._frames.popleft()
                self.dropped += 1
            self._frames.append((now, msg))
            self.high_water = max(self.high_water, len(self._frames))

    def on_error(self, exc: Exception) -> None:
        self.error = exc

    def __len__(self) -> int:
        return len(self._frames)

    def waited(self, now: float) -> float:
        """How long (wall seconds) the oldest frame held has waited; 0 when none is held."""
        with self._lock:
            return now - self._frames[0][0] if self._frames else 0.0

    def take(self, span_s: float | None = None) -> list[can.Message]:
        """The oldest frames held: every one, or those within ``span_s`` of frame time of the first (at
        least one; a timestamp that is not a number ends the span too)."""
        with self._lock:
            if span_s is None:
                held, self._frames = self._frames, deque()
                return [m for _, m in held]
            return self._pop_before(self._frames[0][1].timestamp + span_s) if self._frames else []

    def take_before(self, t: float) -> list[can.Message]:
        """The oldest frames held with a frame time before ``t`` (at least one; a timestamp that is not a
        number ends them too)."""
        with self._lock:
            return self._pop_before(t)

    def _pop_before(self, t: float) -> list[can.Message]:
        """(The lock held) the oldest frames with a frame time before ``t``, at least one when any is held."""
        frames = self._frames
        if not frames:
            return []
        taken = [frames.popleft()[1]]
        while frames and frames[0][1].timestamp < t:
            taken.append(frames.popleft()[1])
        return taken

    def fresh_from(self, since: float) -> float | None:
        """The frame time of the first frame held that arrived at or after ``since`` (wall time), else of
        the newest (every frame held is older); None when none is held."""
        with self._lock:
            if not self._frames:
                return None
            return next((m.timestamp for t, m in self._frames if t >= since), self._frames[-1][1].timestamp)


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
    max_lag_s: float | None = MAX_LAG_S,
    queue_frames: int = QUEUE_FRAMES,
) -> LiveStats:
    """Monitor the bus ``open_bus()`` gives until ``stop`` is set (or ``duration_s``); ``on_event``
    hears each bus failure, retry and reopen as it happens (they are kept in ``LiveStats.events``),
    and ``silence_warning`` once, the first time no frame came for ``NO_FRAMES_S``. Hops are skipped
    while a frame has waited more than ``max_lag_s`` (None: never; every frame then waits its turn,
    however late); the intake queue holds ``queue_frames``."""
    stats = LiveStats()

    def event(text: str) -> None:
        stats.events.append(text)
        if on_event is not None:
            on_event(text)

    monitor.prepare()  # before the first frame: the first hop then costs what every hop costs
    t_wall0, t_cpu0 = time.monotonic(), time.process_time()
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, SWITCH_S))
    delay = backoff_s[0]
    last_frame_wall = time.monotonic()
    last_frame_clock: float | None = None
    warned = silence_warning is None
    hop_s = monitor.config.hop_s
    try:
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
            queue = FrameQueue(queue_frames)
            notifier = can.Notifier(bus, [queue], timeout=0.1)
            next_poll = last_turn = time.monotonic()
            behind = more = False
            try:
                while not stop.is_set():
                    if duration_s is not None and time.monotonic() - t_wall0 >= duration_s:
                        stop.set()
                        break
                    if queue.error is not None:
                        raise queue.error
                    if not more:
                        # batch what arrives within poll_s: one numpy pass per batch instead of per frame
                        next_poll += poll_s
                        stop.wait(max(0.0, next_poll - time.monotonic()))
                        if time.monotonic() - next_poll > poll_s:
                            next_poll = time.monotonic()  # fell behind (a slow hop): do not try to catch up
                    now = time.monotonic()
                    waited = queue.waited(now)
                    stats.lag_max_s = max(stats.lag_max_s, waited)
                    if behind:
                        stats.behind_s += now - last_turn
                    last_turn = now
                    # behind: the hops before the first frame that arrived within max_lag_s are skipped
                    behind = max_lag_s is not None and waited > max_lag_s
                    shed = queue.fresh_from(now - max_lag_s) if behind and max_lag_s is not None else None
                    if shed is not None and not math.isfinite(shed):
                        shed = None
                    # at most a hop of frame time at a time: the core's work comes in chunks, and between
                    # them the runner sees how far behind it is; behind, the frames of the hops it skips go
                    # in one call (they cost the core their ticks only: a turn a hop of them would be the
                    # lag itself on a CPU whose turn takes longer than a hop)
                    frames = queue.take_before(shed) if shed is not None else queue.take(hop_s)
                    more = len(queue) > 0
                    monitor.frames_dropped = stats.frames_dropped + queue.dropped
                    if frames:
                        stats.frames_in += len(frames)
                        last_frame_wall = time.monotonic()
                        last_frame_clock = None
                        out = monitor.feed(frames, shed_before=shed)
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
                # stopping: take what already arrived (in the queue and in the bus), then end
                notifier.stop()
                rest = queue.take()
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
                stats.frames_dropped += queue.dropped
                stats.queue_high_water = max(stats.queue_high_water, queue.high_water)
                monitor.frames_dropped = stats.frames_dropped
    finally:
        sys.setswitchinterval(switch)
    stats.wall_s = time.monotonic() - t_wall0
    stats.cpu_s = time.process_time() - t_cpu0
    return stats
