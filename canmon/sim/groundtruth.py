"""What a log written by ``canmon emulate --log`` is known to hold: its scenario and faults, in a sidecar.

``canmon emulate --log flight.log`` writes ``flight.log.scenario.json`` beside the log once the run
ends: the scenario's name, engine and seed, the frame time of sample 0, and every fault the emulator
put on a channel (the scenario's scheduled faults and those obeyed from FaultInject frames), each with
its onset as frame time. A replay of the log can then tell the flags that are false alarms.

A **false alarm** is a confirmed flag on a channel that had no fault, or before that channel's first
fault began (the rule of the demo flight, `canmon.hil.demo.evaluate`). A log without a sidecar has no
known scenario: its false alarms are unknown, never zero.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canmon.errors import CanmonError
from canmon.sim.faults import Fault

SUFFIX = ".scenario.json"  # appended to the log's whole name: flight.log.gz -> flight.log.gz.scenario.json
FORMAT = "canmon-scenario/1"


def sidecar_path(log: str | Path) -> Path:
    """Where the sidecar of ``log`` is: beside it, its name plus `SUFFIX`."""
    log = Path(log)
    return log.with_name(log.name + SUFFIX)


@dataclass(frozen=True)
class KnownFault:
    channel: str
    fault: str  # the class name, as the monitor's flags name it
    onset_time: float  # frame time its effect begins
    end_time: float | None  # None: until the log ends (or a FaultClear)


@dataclass(frozen=True)
class GroundTruth:
    scenario: str
    engine: str
    seed: int
    start_time: float  # frame time of sample 0
    faults: tuple[KnownFault, ...]

    def false_alarms(self, detections: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
        """The detections (``Monitor.summary()["detections"]``: time, channel, class) that are false alarms."""
        onset: dict[str, float] = {}
        for f in self.faults:
            onset[f.channel] = min(onset.get(f.channel, math.inf), f.onset_time)
        return [dict(d) for d in detections if float(d["time"]) < onset.get(str(d["channel"]), math.inf)]


def write_sidecar(log: str | Path, *, scenario: str, engine: str, seed: int, start_time: float,
                  faults: Sequence[Fault]) -> Path:
    """Write the sidecar of ``log``; an I/O error is a `CanmonError` naming the file."""
    path = sidecar_path(log)
    doc = {"format": FORMAT, "log": Path(log).name, "scenario": scenario, "engine": engine, "seed": int(seed),
           "start_time": float(start_time),
           "faults": [{"channel": f.channel, "class": f.kind.name, "start_s": f.start_s,
                       "onset_time": start_time + f.start_s,
                       "end_time": None if math.isinf(f.end_s) else start_time + f.end_s} for f in faults]}
    try:
        path.write_text(json.dumps(doc, indent=2) + "\n")
    except OSError as e:
        raise CanmonError(f"writing scenario sidecar '{path}' failed: {e.strerror or e}") from None
    return path


def load_sidecar(log: str | Path) -> GroundTruth | None:
    """The ground truth of ``log`` from its sidecar; None when it has none. A sidecar that cannot be read
    or is not one is a `CanmonError` naming it."""
    path = sidecar_path(log)
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} file")
        faults = tuple(KnownFault(str(f["channel"]), str(f["class"]), float(f["onset_time"]),
                                  None if f.get("end_time") is None else float(f["end_time"]))
                       for f in doc["faults"])
        return GroundTruth(str(doc["scenario"]), str(doc["engine"]), int(doc["seed"]), float(doc["start_time"]),
                           faults)
    except OSError as e:
        raise CanmonError(f"cannot read scenario sidecar '{path}': {e.strerror or e}") from None
    except (ValueError, KeyError, TypeError) as e:
        raise CanmonError(f"scenario sidecar '{path}' is not readable: {type(e).__name__}: {e}") from None
