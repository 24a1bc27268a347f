"""What the monitor says of itself: its state for ``MonitorStatus``, the status frame, and the summary
of a run (counters, first confirmed fault per channel, every detection, every signal lost)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import can

from canmon.bus.codec import Codec, MonitorState
from canmon.channels import NAMES
from canmon.health import Health
from canmon.monitor.dbcfit import DBC_ADVICE, DbcFit, DbcMisfit
from canmon.monitor.intake import Counters


@dataclass(frozen=True)
class Detection:
    """A confirmed fault: when the decision was taken, on which channel, which class."""

    time: float
    channel: str
    health: Health
    probability: float


@dataclass(frozen=True)
class SignalLoss:
    """A channel's signal lost: from the tick its timeout ran out to the tick it was back (None: lost
    still at the end of the run). Frame times, as a detection's."""

    channel: str
    start: float
    end: float | None = None


def monitor_state(bus_error: bool, health: Sequence[Health], lost: Sequence[bool],
                  mismatch: bool = False, dbc_mismatch: bool = False, shedding: bool = False) -> MonitorState:
    """``bus_error`` when the live runner's bus failed; ``dbc_mismatch`` once a signal was found mostly
    beyond the DBC's range (:mod:`~canmon.monitor.dbcfit`; before ``model_mismatch``, which a wrong DBC
    also brings about); ``model_mismatch`` once the models were found not to fit the engine; ``degraded``
    while the monitor skips hops to keep up (``shedding``, and a while after: ``Monitor.shedding``);
    ``starting`` until a channel has a health; ``degraded`` while a channel is lost; else ``running``."""
    if bus_error:
        return MonitorState.bus_error
    if dbc_mismatch:
        return MonitorState.dbc_mismatch
    if mismatch:
        return MonitorState.model_mismatch
    if shedding:
        return MonitorState.degraded
    if all(h == Health.not_available for h in health):
        return MonitorState.starting
    if any(lost):
        return MonitorState.degraded
    return MonitorState.running


def status_frame(codec: Codec, state: MonitorState, counts: tuple[int, int, int], timeouts: int,
                 b: float) -> can.Message:
    """The ``MonitorStatus`` frame at time b; ``counts``: (frames, rejected, counter errors) before b."""
    frames, rejected, seq = counts
    return codec.encode_status(state, frames_received=frames, crc_errors=rejected, counter_errors=seq,
                               timeouts=timeouts, timestamp=b)


def status_counts(codec: Codec, counters: Counters) -> str:
    """The counts ``MonitorStatus`` carries, as they truly are (for the terminal), each error count that
    went past what its signal holds marked with what the bus got: 'timeouts 3336 (MonitorStatus: 255,
    its maximum)'."""
    true = {"FramesReceived": counters.frames,
            "CrcErrors": counters.crc_errors + counters.dlc_errors + counters.range_errors,
            "CounterErrors": counters.counter_errors + counters.duplicates, "Timeouts": counters.timeouts}
    label = {"FramesReceived": "frames received", "CrcErrors": "rejected (crc, dlc, range)",
             "CounterErrors": "counter errors", "Timeouts": "timeouts"}
    parts = []
    for name, value in true.items():
        limit = codec.status_limit(name)
        held = f" (MonitorStatus: {limit}, its maximum)" if limit is not None and value > limit else ""
        parts.append(f"{label[name]} {value}{held}")
    return ", ".join(parts)


MISMATCH_ADVICE = "this model does not fit this engine: run canmon learn on its healthy recordings"


def dbc_line(misfit: DbcMisfit, start: float = 0.0) -> str:
    """What the terminal says, once, of a channel found mostly beyond the DBC's range; its time as
    seconds since ``start`` (the first sensor frame)."""
    return (f"{NAMES[misfit.channel]}: {misfit.out_of_range} of {misfit.frames} frames out of the DBC's range "
            f"since t={misfit.since - start:.2f} s: {DBC_ADVICE}")


def summary(counters: Counters, health: Sequence[Health], detections: Sequence[Detection],
            mismatch: tuple[float, tuple[int, ...]] | None = None,
            dbc_fit: DbcFit | None = None, signal_lost: Sequence[SignalLoss] = ()) -> dict[str, object]:
    """Counters, first confirmed fault per channel, every detection, every signal lost, and whether the
    models and the DBC fit the engine (for reports)."""
    first: dict[str, dict[str, object]] = {}
    for d in detections:
        first.setdefault(d.channel, {"class": d.health.name, "time": d.time, "probability": d.probability})
    return {
        "counters": vars(counters).copy(),
        "health": {NAMES[i]: h.name for i, h in enumerate(health)},
        "first_fault": {ch: first.get(ch) for ch in NAMES},
        "detections": [{"time": d.time, "channel": d.channel, "class": d.health.name,
                        "probability": d.probability} for d in detections],
        # in the order they began; end None: lost still when the run ended
        "signal_lost": [{"channel": s.channel, "start": s.start, "end": s.end} for s in signal_lost],
        "model_mismatch": None if mismatch is None else {
            "time": mismatch[0], "channels": [NAMES[c] for c in mismatch[1]], "advice": MISMATCH_ADVICE},
        # per channel found: when; the span's frames out of range then (from `since`); and from its first
        # frame out of range to the end of the run
        "dbc_mismatch": None if dbc_fit is None or not dbc_fit.found else [
            {"channel": NAMES[f.channel], "time": f.time, "since": f.since, "out_of_range": f.out_of_range,
             "frames": f.frames, "first_out_of_range": float(dbc_fit.first_out[f.channel]),
             "out_of_range_to_end": int(dbc_fit.out_since[f.channel]),
             "frames_to_end": int(dbc_fit.frames_since[f.channel]), "advice": DBC_ADVICE}
            for f in dbc_fit.found],
    }
