"""The picture of a run (a PNG, matplotlib): one row per channel, its readings in its unit, the periods its
``SensorHealth`` said a fault shaded orange and ``signal_lost`` grey, each confirmed fault marked with its
class, and, where known, when a fault was injected. ``canmon demo`` draws its flight with it, ``canmon replay
LOG --plot`` a log.

A :class:`Timeline` gathers what it draws as the run goes, batch by batch: the readings of the sensor frames
that came in (:meth:`Timeline.add_input`) and the states of the ``SensorHealth`` frames that went out
(:meth:`Timeline.add_output`). Times on the picture are flight time, seconds since ``start`` (the first
sensor frame: ``canmon.cli._times``). matplotlib is imported by :meth:`Timeline.draw` alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import can
import numpy as np

from canmon.bus.codec import HEALTH_MESSAGE, SENSOR_MESSAGES, Codec, health_signal
from canmon.bus.logs import FrameBatch
from canmon.channels import CHANNELS, NAMES
from canmon.health import Health
from canmon.monitor.status import Detection

__all__ = ["Timeline"]

POINTS = 2000  # (min, max) pairs drawn per channel at most: a long flight is drawn as its envelope
LABEL = {"facecolor": "white", "alpha": 0.7, "lw": 0, "pad": 1}  # behind a label: the trace stays readable
GAP_S = 0.2  # readings further apart than this are not joined by a line (a lost signal shows as a gap)


class Timeline:
    """The readings and health states of a run, and :meth:`draw` to picture them."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._times: list[list[np.ndarray]] = [[] for _ in SENSOR_MESSAGES]  # per sensor message
        self._values: list[list[np.ndarray]] = [[] for _ in SENSOR_MESSAGES]
        self._health_times: list[np.ndarray] = []
        self._health_states: list[np.ndarray] = []
        self._decoded: dict[bytes, np.ndarray] = {}  # a SensorHealth payload (counter, CRC left out) -> states

    def add_input(self, batch: FrameBatch) -> None:
        """The readings of ``batch``'s sensor frames (those of the right length, CRC and range)."""
        dec = self.codec.decode_sensor_batch(batch.arbitration_id.astype(np.int64), batch.data, batch.dlc,
                                             batch.is_extended)
        ok = dec.ok
        for m in range(len(SENSOR_MESSAGES)):
            rows = ok & (dec.index == m)
            if rows.any():
                self._times[m].append(batch.timestamp[rows])
                self._values[m].append(dec.values[rows])

    def add_output(self, frames: FrameBatch | Sequence[can.Message]) -> None:
        """The health states of the ``SensorHealth`` frames among ``frames`` (other frames are passed over)."""
        if not isinstance(frames, FrameBatch):
            hid = self.codec.frame_ids[HEALTH_MESSAGE]
            mine = [m for m in frames if m.arbitration_id == hid and not m.is_extended_id]
            if not mine:
                return
            frames = FrameBatch.from_messages(mine)
        rows = np.flatnonzero((frames.arbitration_id == self.codec.frame_ids[HEALTH_MESSAGE]) & ~frames.is_extended
                              & (frames.dlc >= 8))
        if not len(rows):
            return
        keys = frames.data[rows, :8].copy()
        keys[:, 0] = 0  # the CRC
        keys[:, 1] &= 0xF0  # the counter
        self._health_times.append(frames.timestamp[rows])
        self._health_states.append(np.stack([self._states(bytes(k)) for k in keys]))

    def _states(self, payload: bytes) -> np.ndarray:
        states = self._decoded.get(payload)
        if states is None:
            msg = can.Message(arbitration_id=self.codec.frame_ids[HEALTH_MESSAGE], data=payload, is_extended_id=False)
            sig = self.codec.decode(msg)[1]
            states = self._decoded[payload] = np.array([int(sig[health_signal(ch)]) for ch in NAMES])
        return states

    def readings(self, channel: int) -> tuple[np.ndarray, np.ndarray]:
        """(frame times, values) of a channel, in arrival order."""
        m, slot = (int(i) for i in np.argwhere(self.codec.channel_index == channel)[0])
        if not self._times[m]:
            return np.empty(0), np.empty(0)
        return np.concatenate(self._times[m]), np.concatenate(self._values[m])[:, slot]

    def health(self) -> tuple[np.ndarray, np.ndarray]:
        """(frame times (n,), each channel's Health code (n, 9)) of the SensorHealth frames."""
        if not self._health_times:
            return np.empty(0), np.empty((0, len(NAMES)), np.int64)
        return np.concatenate(self._health_times), np.concatenate(self._health_states)

    def draw(self, png: Path, start: float, *, detections: Sequence[Detection] = (),
             injected: Sequence[tuple[float, str, str]] = (), title: str = "canmon") -> None:
        """Write the picture to ``png``; ``detections`` at their frame times, ``injected`` as (flight time,
        channel, class)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ht, hs = self.health()
        ht = ht - start
        fig, axes = plt.subplots(len(NAMES), 1, figsize=(11, 1.45 * len(NAMES) + 0.9), sharex=True)
        for ch, ax in enumerate(axes):
            t, y = self.readings(ch)
            ax.plot(*_trace(t - start, y), lw=0.6, color="tab:blue")
            ax.set_ylabel(f"{NAMES[ch]}\n{CHANNELS[ch].unit}", rotation=0, ha="right", va="center", fontsize=8)
            ax.tick_params(labelsize=7)
            span = ax.get_xaxis_transform()  # x in data, y from 0 to 1 of the axes
            code = hs[:, ch]
            faulty = (code >= int(Health.short_circuit)) & (code <= int(Health.periodic_disturbance))
            for a, b in _spans(ht, faulty):
                ax.axvspan(a, b, color="orange", alpha=0.3, lw=0)
            for a, b in _spans(ht, code == int(Health.signal_lost)):
                ax.axvspan(a, b, color="grey", alpha=0.35, lw=0)
            for d in detections:
                if d.channel == NAMES[ch]:
                    ax.axvline(d.time - start, color="darkorange", lw=1.0)
                    ax.text(d.time - start, 0.96, f" {d.health.name}", transform=span, color="darkorange",
                            fontsize=7, va="top", bbox=LABEL)
            for t_s, channel, kind in injected:
                if channel == NAMES[ch]:
                    ax.axvline(t_s, color="red", ls=":", lw=1)
                    ax.text(t_s, 0.04, f" injected: {kind}", transform=span, color="red", fontsize=7, bbox=LABEL)
        axes[-1].set_xlabel("flight time (s): orange = a fault flagged (line: confirmed, with its class), "
                            "grey = signal lost" + (", red = fault injected" if injected else ""), fontsize=8)
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        fig.savefig(png, dpi=100)
        plt.close(fig)


def _spans(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """(from, to) of each run of frames with ``on``: from its first frame to the frame after it (the last
    frame, at the end), as a state holds until the next frame says otherwise (a silence the monitor skipped
    sends none)."""
    edges = np.diff(np.concatenate([[0], on.astype(np.int8), [0]]))
    first, after = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    last = len(t) - 1
    return [(float(t[i]), float(t[min(int(j), last)])) for i, j in zip(first.tolist(), after.tolist())]


def _trace(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line to draw: at most ``POINTS`` buckets' (min, max) of a long series (spikes stay visible), cut
    where readings are further apart than ``GAP_S`` (or than a bucket)."""
    gap = GAP_S
    if len(t) > 2 * POINTS:
        k = -(-len(t) // POINTS)  # readings per bucket, so that there are POINTS buckets at most
        n = len(t) // k * k
        t = np.repeat(t[:n:k], 2)
        pairs = y[:n].reshape(-1, k)
        y = np.column_stack([pairs.min(axis=1), pairs.max(axis=1)]).ravel()
        gap = max(gap, 3 * float(np.median(np.diff(t[::2]))))
    if len(t) < 2:
        return t, y
    cut = np.flatnonzero(np.diff(t) > gap) + 1
    return np.insert(t.astype(float), cut, np.nan), np.insert(y.astype(float), cut, np.nan)
