"""Whether the DBC fits the ECU: a signal whose values lie beyond the DBC's range in most of its frames.

A value beyond its signal's range rejects its frame (:mod:`~canmon.monitor.intake`, ``range_errors``). A
sensor or a link that goes wrong now and then makes a few such frames; a DBC that does not match what the
ECU sends (another scale, offset or layout for one signal) makes them in most frames of that signal for as
long as it is used, and the values that do pass are decoded wrong (a false ``bias`` is the usual sign).
That is the monitor's own problem, not the sensor's: it is told once per channel (the terminal, the
report, ``MonitorStatus`` = ``dbc_mismatch``) and never cleared, as ``model_mismatch`` is not.

Found per frame, in frame time, so that a live run and the replay of its log find it at the same frame
whatever the batching.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# More than half of a channel's frames (those of the right length with a good CRC) out of range over the
# last 5 s. A half: a sensor fault does not put a reading beyond its range (a short or open circuit sits
# on a rail inside it; canmon's emulator, as an ECU, holds a reading on its signal's range), so a channel
# out of range in half its frames is being decoded with another scale or offset than it was encoded
# with. An ECU that sends an out-of-range value to mean "invalid" for a failed sensor counts the same:
# hence the terminal asks, it does not claim. 5 s: about the monitor's window (5.12 s), the span a flag
# is decided over, and long enough (500 frames at 100 Hz) that a burst of bad frames from a connector
# is not taken for a DBC; the first 5 s of a channel's frames are only counted.
DBC_MISMATCH_SHARE = 0.5
DBC_MISMATCH_SPAN_S = 5.0
DBC_ADVICE = "is the DBC the one the ECU uses?"


@dataclass(frozen=True)
class DbcMisfit:
    """One channel found out of the DBC's range in most of its frames of the last span."""

    channel: int
    time: float  # frame time of the frame it was found at
    since: float  # frame time of the span's first frame out of range
    out_of_range: int  # the channel's frames out of range from ``since`` to ``time``
    frames: int  # the channel's frames (right length, good CRC) from ``since`` to ``time``


class DbcFit:
    """Per channel: the frames of the last ``DBC_MISMATCH_SPAN_S`` and whether each was out of range; and,
    for reports, the frames from its first one out of range on."""

    def __init__(self, n_channels: int) -> None:
        self._times = [np.empty(0) for _ in range(n_channels)]
        self._out = [np.empty(0, bool) for _ in range(n_channels)]
        self._first = np.full(n_channels, np.nan)  # the channel's first frame
        self.first_out = np.full(n_channels, np.nan)  # the channel's first frame out of range
        self.frames_since = np.zeros(n_channels, np.int64)  # frames from `first_out` on
        self.out_since = np.zeros(n_channels, np.int64)  # frames out of range from `first_out` on
        self.found: list[DbcMisfit] = []  # in the order found, a channel at most once
        self._found = np.zeros(n_channels, bool)

    def take(self, ch: int, t: np.ndarray, out: np.ndarray) -> None:
        """A batch of channel ``ch``'s frames: their times (monotonic) and which were out of range."""
        if not len(t):
            return
        if np.isnan(self._first[ch]):
            self._first[ch] = t[0]
        if np.isnan(self.first_out[ch]) and out.any():
            k = int(np.argmax(out))
            self.first_out[ch] = t[k]
            self.frames_since[ch] -= k  # the frames before it in this batch are not counted
        if not np.isnan(self.first_out[ch]):
            self.frames_since[ch] += len(t)
            self.out_since[ch] += int(out.sum())
        times = np.concatenate([self._times[ch], t])
        flags = np.concatenate([self._out[ch], out])
        if not self._found[ch] and out.any():
            self._check(ch, times, flags, len(t))
        keep = times > times[-1] - DBC_MISMATCH_SPAN_S
        self._times[ch], self._out[ch] = times[keep], flags[keep]

    def _check(self, ch: int, times: np.ndarray, flags: np.ndarray, n_new: int) -> None:
        """The first new frame at which the last span holds more than the share out of range, if any."""
        cum = np.concatenate([[0], np.cumsum(flags)])
        new = np.arange(len(times) - n_new, len(times))
        lo = np.searchsorted(times, times[new] - DBC_MISMATCH_SPAN_S, side="right")
        bad = cum[new + 1] - cum[lo]
        hit = (times[new] - self._first[ch] >= DBC_MISMATCH_SPAN_S) & (bad > DBC_MISMATCH_SHARE * (new + 1 - lo))
        if not hit.any():
            return
        j = int(new[np.argmax(hit)])
        f = int(lo[np.argmax(hit)]) + int(np.argmax(flags[lo[np.argmax(hit)] : j + 1]))  # the span's first bad
        self._found[ch] = True
        self.found.append(DbcMisfit(channel=ch, time=float(times[j]), since=float(times[f]),
                                    out_of_range=int(cum[j + 1] - cum[f]), frames=j + 1 - f))

    def found_before(self, b: float) -> bool:
        """Whether a channel was found before frame time ``b`` (``MonitorStatus`` at ``b``)."""
        return any(f.time < b for f in self.found)
