"""The harness's ear on the bus: a python-can listener that counts sensor frames and keeps the monitor's output."""

from __future__ import annotations

import threading
import time

import can

from canmon.bus.codec import HEALTH_MESSAGE, SENSOR_MESSAGES, STATUS_MESSAGE, Codec, health_signal
from canmon.channels import NAMES
from canmon.health import Health

__all__ = ["Observer"]


class Observer(can.Listener):
    """Listens to everything on the bus: counts sensor frames, keeps SensorHealth and MonitorStatus."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._sensor_ids = {codec.frame_ids[n] for n in SENSOR_MESSAGES}
        self._health_id = codec.frame_ids[HEALTH_MESSAGE]
        self._status_id = codec.frame_ids[STATUS_MESSAGE]
        self.lock = threading.Lock()
        self.sensor_frames = 0
        self.counter_gaps = 0  # E2E counter steps other than +1 (frames lost before the harness)
        self.start_ts: float | None = None  # timestamp of the emulator's sample 0
        self.first_counter: int | None = None
        self.latest_ts: float | None = None
        self.latest_wall = 0.0
        self.health: list[tuple[float, float, tuple[Health, ...]]] = []  # (ts, wall, states)
        self.status: list[tuple[float, int, int]] = []  # (ts, FramesReceived, state)
        self.other_frames = 0
        self.error: Exception | None = None
        self._counters: dict[int, int] = {}

    def on_message_received(self, msg: can.Message) -> None:
        i = msg.arbitration_id
        if msg.is_extended_id:
            self.other_frames += 1
        elif i in self._sensor_ids:
            c = msg.data[1] & 0x0F if len(msg.data) > 1 else -1
            with self.lock:
                self.sensor_frames += 1
                if self.start_ts is None:
                    self.start_ts, self.first_counter = msg.timestamp, c
                if i in self._counters and (c - self._counters[i]) % 16 != 1:
                    self.counter_gaps += 1
                self._counters[i] = c
                if self.latest_ts is None or msg.timestamp > self.latest_ts:
                    self.latest_ts = msg.timestamp
                self.latest_wall = time.time()
        elif i == self._health_id:
            _, sig = self.codec.decode(msg)
            states = tuple(Health(int(sig[health_signal(n)])) for n in NAMES)
            with self.lock:
                self.health.append((msg.timestamp, time.time(), states))
        elif i == self._status_id:
            _, sig = self.codec.decode(msg)
            with self.lock:
                self.status.append((msg.timestamp, int(sig["FramesReceived"]), int(sig[f"{STATUS_MESSAGE}_State"])))
        else:
            self.other_frames += 1

    def on_error(self, exc: Exception) -> None:
        self.error = exc

    def flight_time(self) -> float | None:
        """Flight time of the latest sensor frame heard (None before the first)."""
        with self.lock:
            if self.start_ts is None or self.latest_ts is None:
                return None
            return self.latest_ts - self.start_ts
