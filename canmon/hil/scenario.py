"""HIL scenario files: the flight for the emulator, the faults to inject over the bus, what the monitor must show.

The file format is the one ``canmon emulate`` reads (:mod:`canmon.sim.scenario`, described in
``docs/scenarios.md``): that module parses the flight and the ``[[faults]]``, this one the harness's
keys (``[[expect]]``, ``no_other_flags``, ``[bus]``) and what a FaultInject frame cannot carry.
:func:`load_hil_scenario` reads one file, :func:`parse_hil_scenario` checks a parsed document (every
mistake is a ``ScenarioError`` naming the file and the key), :func:`find_scenarios` expands folders.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from canmon.bus.codec import FaultCommand
from canmon.channels import INDEX, NAMES
from canmon.errors import ScenarioError
from canmon.health import FAULTS, FaultClass
from canmon.sim.faults import Fault, spread_pulses
from canmon.sim.scenario import parse_scenario, read_toml

__all__ = [
    "BLOCK_S",
    "Expectation",
    "HilScenario",
    "Injection",
    "find_scenarios",
    "load_hil_scenario",
    "parse_hil_scenario",
]

BLOCK_S = 0.1  # the emulator obeys bus commands between blocks of 0.1 s (canmon.sim.emulator.BLOCK)
DURATION_S = (1.0, 600.0)  # a rig flight: long enough to start, short enough to run in a suite
FAULT_DURATION_MAX_S = 127.5  # FaultInject_Duration's range (dbc/engine.dbc)
_EMULATOR_KEYS = ("name", "duration_s", "seed", "engine", "flight", "manoeuvre", "noise")
_FAULT_NAMES = tuple(f.name for f in FAULTS)


@dataclass(frozen=True)
class Injection:
    """One ``[[faults]]`` table as canmon hil sends it: a FaultInject frame, acting at ``start_s``
    seconds of flight (rounded up to the emulator's next 0.1 s block)."""

    start_s: float
    channel: str
    fault: FaultClass
    level: float = 0.0  # short/open circuit: distance from the rail, fraction of R
    magnitude: float = 0.0  # bias offset (signed), periodic amplitude, spike amplitude (signed), fraction of R
    rate: float = 0.0  # drift, R per second (signed)
    frequency_hz: float = 0.0  # periodic disturbance
    pulses: int = 0  # spike: number of pulses
    duration_s: float = 0.0  # 0: until the end of the flight

    @classmethod
    def of(cls, f: Fault) -> Injection:
        """The FaultInject form of a parsed fault (its sizes as given, or as drawn with the scenario's seed)."""
        spike = f.kind is FaultClass.spike
        return cls(start_s=f.start_s, channel=f.channel, fault=f.kind, level=f.level,
                   magnitude=f.pulses[0].amplitude if spike else f.magnitude, rate=f.rate,
                   frequency_hz=f.frequency_hz, pulses=len(f.pulses) if spike else 0,
                   duration_s=f.duration_s or 0.0)

    @property
    def acts_at_s(self) -> float:
        """The emulator block boundary where the fault should start: ``start_s`` rounded up to 0.1 s."""
        return math.ceil(self.start_s / BLOCK_S - 1e-6) * BLOCK_S

    def command(self) -> FaultCommand:
        """The FaultInject command."""
        k = self.fault
        magnitude = self.level if k in (FaultClass.short_circuit, FaultClass.open_circuit) else self.magnitude
        frequency = float(self.pulses) if k is FaultClass.spike else self.frequency_hz
        return FaultCommand(channel=INDEX[self.channel], fault=k, magnitude=magnitude, rate=self.rate,
                            frequency=frequency, start_delay=0.0, duration=self.duration_s)

    def describe(self) -> str:
        k = self.fault
        size = {FaultClass.short_circuit: f"level {self.level:g} R", FaultClass.open_circuit: f"level {self.level:g} R",
                FaultClass.spike: f"{self.pulses or '?'} x {self.magnitude:+g} R",
                FaultClass.bias: f"{self.magnitude:+g} R", FaultClass.drift: f"{self.rate:+g} R/s",
                FaultClass.periodic_disturbance: f"{self.magnitude:g} R at {self.frequency_hz:g} Hz"}[k]
        return f"{self.channel} {k.name} ({size})"


@dataclass(frozen=True)
class Expectation:
    """One ``[[expect]]``: ``channel`` shows ``fault`` within ``within_s`` of its injection's onset."""

    channel: str
    fault: FaultClass
    within_s: float


@dataclass
class HilScenario:
    """One scenario file: the emulator's flight, the faults sent over the bus, the expectations."""

    name: str
    source: str
    duration_s: float
    seed: int
    emulator: dict[str, Any]  # the emulator's scenario: the file's, without the faults and the harness's keys
    injections: list[Injection] = field(default_factory=list)
    expectations: list[Expectation] = field(default_factory=list)
    no_other_flags: bool = True
    load_fps: float = 0.0
    description: str = ""

    def injection_for(self, e: Expectation) -> int:
        """Index of the injection an expectation refers to (the one on its channel)."""
        return next(i for i, inj in enumerate(self.injections) if inj.channel == e.channel)

    def emulator_toml(self) -> str:
        """The emulator's scenario file: everything but the faults, which come over the bus."""
        return _toml(self.emulator)


def _fail(src: str, key: str, problem: str) -> ScenarioError:
    return ScenarioError(f"{src}: key '{key}': {problem}")


def _num(src: str, key: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(src, key, f"expected a number, got {value!r}")
    if not lo <= value <= hi:
        raise _fail(src, key, f"{value!r} is outside [{lo:g}, {hi:g}]")
    return float(value)


def _keys(src: str, prefix: str, table: Any, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise _fail(src, prefix.rstrip("."), "expected a table")
    for k in table:
        if k not in allowed:
            raise _fail(src, prefix + k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return table


def _channel(src: str, key: str, value: Any) -> str:
    if value not in NAMES:
        raise _fail(src, key, f"unknown channel {value!r}: expected one of {', '.join(NAMES)}")
    return str(value)


def _fault_class(src: str, key: str, value: Any) -> FaultClass:
    if value not in _FAULT_NAMES:
        raise _fail(src, key, f"unknown fault class {value!r}: expected one of {', '.join(_FAULT_NAMES)}")
    return FaultClass[value]


def _injection(src: str, i: int, table: dict[str, Any], fault: Fault, duration: float) -> Injection:
    """A parsed fault as a FaultInject frame; what the frame cannot carry is an error naming the key."""
    key = f"faults[{i}]"
    if fault.start_s > duration:
        raise _fail(src, f"{key}.start_s", f"{fault.start_s:g} s is after the end of the flight ({duration:g} s)")
    if "phase" in table:
        raise _fail(src, f"{key}.phase", "a FaultInject frame carries no phase, so canmon hil cannot send it: "
                                         "leave it out (the emulator draws it)")
    if isinstance(table.get("pulses"), list) and fault.pulses != spread_pulses(len(fault.pulses),
                                                                              fault.pulses[0].amplitude):
        raise _fail(src, f"{key}.pulses", "a FaultInject frame carries a count of pulses and one amplitude, not a "
                                          "list: write pulses = N and magnitude for canmon hil")
    if (fault.duration_s or 0.0) > FAULT_DURATION_MAX_S:
        raise _fail(src, f"{key}.duration_s", f"a FaultInject frame carries at most {FAULT_DURATION_MAX_S:g} s "
                                              "(0 or absent: until the end of the flight)")
    return Injection.of(fault)


def parse_hil_scenario(data: dict[str, Any], source: str = "<string>") -> HilScenario:
    """A parsed TOML document -> HilScenario; every mistake is a ScenarioError naming file and key."""
    sc = parse_scenario(data, source)  # the format's own checks: flight, manoeuvre, noise, faults
    duration = _num(source, "duration_s", sc.duration_s, *DURATION_S)
    emu: dict[str, Any] = {"name": sc.name, "duration_s": duration, "seed": sc.seed}
    emu.update({k: data[k] for k in _EMULATOR_KEYS if k in data and k not in emu})
    no_other = data.get("no_other_flags", True)
    if not isinstance(no_other, bool):
        raise _fail(source, "no_other_flags", f"expected true or false, got {no_other!r}")
    load = 0.0
    if "bus" in data:
        bus = _keys(source, "bus.", data["bus"], {"load_fps"})
        load = _num(source, "bus.load_fps", bus.get("load_fps", 0.0), 0.0, 5000.0)
    exp_raw = data.get("expect", [])
    if not isinstance(exp_raw, list):
        raise _fail(source, "expect", "expected an array of tables ([[expect]])")
    injections = [_injection(source, i, t, f, duration) for i, (t, f) in enumerate(zip(data.get("faults", []),
                                                                                         sc.faults))]
    expectations: list[Expectation] = []
    for i, t in enumerate(exp_raw):
        key = f"expect[{i}]"
        t = _keys(source, key + ".", t, {"channel", "class", "within_s"})
        for required in ("channel", "class", "within_s"):
            if required not in t:
                raise _fail(source, f"{key}.{required}", "missing")
        e = Expectation(_channel(source, f"{key}.channel", t["channel"]),
                        _fault_class(source, f"{key}.class", t["class"]),
                        _num(source, f"{key}.within_s", t["within_s"], 0.05, 60.0))
        on_channel = [inj for inj in injections if inj.channel == e.channel]
        if len(on_channel) != 1:
            raise _fail(source, f"{key}.channel", f"{len(on_channel)} faults on {e.channel}: an expectation "
                                                  "needs exactly one [[faults]] table on its channel")
        if on_channel[0].acts_at_s + e.within_s > duration + 1e-9:
            raise _fail(source, f"{key}.within_s", f"the flight ends at {duration:g} s, before the onset "
                                                   f"{on_channel[0].acts_at_s:g} s + {e.within_s:g} s")
        if any(x.channel == e.channel for x in expectations):
            raise _fail(source, f"{key}.channel", f"a second expectation on {e.channel}")
        expectations.append(e)
    return HilScenario(name=sc.name, source=source, duration_s=duration, seed=sc.seed, emulator=emu,
                       injections=injections, expectations=expectations, no_other_flags=no_other,
                       load_fps=load, description=sc.description)


def load_hil_scenario(path: str | os.PathLike[str]) -> HilScenario:
    return parse_hil_scenario(read_toml(Path(path)), str(path))


def find_scenarios(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Files as given, folders as their ``*.toml`` files (sorted); a missing path is a ScenarioError."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.toml"))
            if not found:
                raise ScenarioError(f"{p}: folder has no *.toml scenario files")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise ScenarioError(f"{p}: no such scenario file or folder")
    return out


def _toml(d: dict[str, Any]) -> str:
    """A TOML document of scalars, lists and one level of tables (what emulator scenarios use)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")

    lines = [f"{k} = {value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
