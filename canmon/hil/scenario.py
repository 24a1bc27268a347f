"""HIL scenario files: a flight for the emulator, the faults to inject over the bus, what the monitor must show.

The file format is documented in ``docs/hil.md``. :func:`load_hil_scenario` reads one file,
:func:`parse_hil_scenario` checks a parsed document (every mistake is a ``ScenarioError`` naming the
file and the key), :func:`find_scenarios` expands folders into their files.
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

_TOP_KEYS = {"name", "description", "duration_s", "seed", "no_other_flags", "flight", "manoeuvre", "noise",
             "bus", "inject", "expect"}
_INJECT_KEYS = {"at_s", "channel", "class", "level", "magnitude", "rate", "frequency", "pulses", "duration_s"}
_PARAMS: dict[FaultClass, set[str]] = {  # which size keys apply to which class
    FaultClass.short_circuit: {"level"},
    FaultClass.open_circuit: {"level"},
    FaultClass.spike: {"magnitude", "pulses"},
    FaultClass.bias: {"magnitude"},
    FaultClass.drift: {"rate"},
    FaultClass.periodic_disturbance: {"magnitude", "frequency"},
}
_FAULT_NAMES = tuple(f.name for f in FAULTS)


@dataclass(frozen=True)
class Injection:
    """One ``[[inject]]``: a FaultInject frame sent at ``at_s`` seconds of flight."""

    at_s: float
    channel: str
    fault: FaultClass
    level: float = 0.0  # short/open circuit: distance from the rail, fraction of R
    magnitude: float = 0.0  # bias offset (signed), periodic amplitude, spike amplitude (signed), fraction of R
    rate: float = 0.0  # drift, R per second (signed)
    frequency: float = 0.0  # periodic disturbance, Hz
    pulses: int = 0  # spike: number of pulses
    duration_s: float = 0.0  # 0: until the end of the flight

    @property
    def acts_at_s(self) -> float:
        """The emulator block boundary where the fault should start: ``at_s`` rounded up to 0.1 s."""
        return math.ceil(self.at_s / BLOCK_S - 1e-6) * BLOCK_S

    def command(self) -> FaultCommand:
        """The FaultInject command (zero sizes are drawn by the emulator from the fault table)."""
        k = self.fault
        magnitude = self.level if k in (FaultClass.short_circuit, FaultClass.open_circuit) else self.magnitude
        frequency = float(self.pulses) if k is FaultClass.spike else self.frequency
        return FaultCommand(channel=INDEX[self.channel], fault=k, magnitude=magnitude, rate=self.rate,
                            frequency=frequency, start_delay=0.0, duration=self.duration_s)

    def describe(self) -> str:
        k = self.fault
        size = {FaultClass.short_circuit: f"level {self.level:g} R", FaultClass.open_circuit: f"level {self.level:g} R",
                FaultClass.spike: f"{self.pulses or '?'} x {self.magnitude:+g} R",
                FaultClass.bias: f"{self.magnitude:+g} R", FaultClass.drift: f"{self.rate:+g} R/s",
                FaultClass.periodic_disturbance: f"{self.magnitude:g} R at {self.frequency:g} Hz"}[k]
        return f"{self.channel} {k.name} ({size})"


@dataclass(frozen=True)
class Expectation:
    """One ``[[expect]]``: ``channel`` shows ``fault`` within ``within_s`` of its injection's onset."""

    channel: str
    fault: FaultClass
    within_s: float


@dataclass
class HilScenario:
    """One scenario file: the emulator's flight, the injections sent over the bus, the expectations."""

    name: str
    source: str
    duration_s: float
    seed: int
    emulator: dict[str, Any]  # the emulator's scenario (name, duration_s, seed, flight, manoeuvre, noise)
    injections: list[Injection] = field(default_factory=list)
    expectations: list[Expectation] = field(default_factory=list)
    no_other_flags: bool = True
    load_fps: float = 0.0
    description: str = ""

    def injection_for(self, e: Expectation) -> int:
        """Index of the injection an expectation refers to (the one on its channel)."""
        return next(i for i, inj in enumerate(self.injections) if inj.channel == e.channel)

    def emulator_toml(self) -> str:
        """The emulator's scenario file: everything but the injections, which come over the bus."""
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


def _injection(src: str, i: int, t: Any, duration: float) -> Injection:
    key = f"inject[{i}]"
    t = _keys(src, key + ".", t, _INJECT_KEYS)
    for required in ("at_s", "channel", "class"):
        if required not in t:
            raise _fail(src, f"{key}.{required}", "missing")
    at = _num(src, f"{key}.at_s", t["at_s"], 0.0, duration)
    ch = _channel(src, f"{key}.channel", t["channel"])
    k = _fault_class(src, f"{key}.class", t["class"])
    for p in ("level", "magnitude", "rate", "frequency", "pulses"):
        if p in t and p not in _PARAMS[k]:
            raise _fail(src, f"{key}.{p}", f"does not apply to {k.name} (it takes: {', '.join(sorted(_PARAMS[k]))})")
    kw: dict[str, Any] = {}
    limits = {"level": (0.0, 0.5), "magnitude": (-1.0, 1.0), "rate": (-3.0, 3.0), "frequency": (0.25, 49.75),
              "duration_s": (0.0, 127.5)}  # FaultInject's signal ranges, frequency below Nyquist
    for p, (lo, hi) in limits.items():
        if p in t:
            kw[p] = _num(src, f"{key}.{p}", t[p], lo, hi)
    if "pulses" in t:
        if isinstance(t["pulses"], bool) or not isinstance(t["pulses"], int) or not 1 <= t["pulses"] <= 63:
            raise _fail(src, f"{key}.pulses", f"expected an integer in [1, 63], got {t['pulses']!r}")
        kw["pulses"] = t["pulses"]
    if k is FaultClass.periodic_disturbance and "magnitude" in kw and kw["magnitude"] < 0:
        raise _fail(src, f"{key}.magnitude", "a periodic amplitude must not be negative")
    return Injection(at_s=at, channel=ch, fault=k, **kw)


def parse_hil_scenario(data: dict[str, Any], source: str = "<string>") -> HilScenario:
    """A parsed TOML document -> HilScenario; every mistake is a ScenarioError naming file and key."""
    _keys(source, "", data, _TOP_KEYS)
    for required in ("duration_s",):
        if required not in data:
            raise _fail(source, required, "missing")
    duration = _num(source, "duration_s", data["duration_s"], 1.0, 600.0)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(source, "seed", f"expected a non-negative integer, got {seed!r}")
    name = str(data.get("name", Path(source).stem))
    emu: dict[str, Any] = {"name": name, "duration_s": duration, "seed": seed}
    for k in ("flight", "manoeuvre", "noise"):
        if k in data:
            emu[k] = data[k]
    parse_scenario(emu, source)  # the emulator's own checks, with this file's name, now rather than later
    no_other = data.get("no_other_flags", True)
    if not isinstance(no_other, bool):
        raise _fail(source, "no_other_flags", f"expected true or false, got {no_other!r}")
    load = 0.0
    if "bus" in data:
        bus = _keys(source, "bus.", data["bus"], {"load_fps"})
        load = _num(source, "bus.load_fps", bus.get("load_fps", 0.0), 0.0, 5000.0)
    inj_raw, exp_raw = data.get("inject", []), data.get("expect", [])
    for k, v in (("inject", inj_raw), ("expect", exp_raw)):
        if not isinstance(v, list):
            raise _fail(source, k, f"expected an array of tables ([[{k}]])")
    injections = [_injection(source, i, t, duration) for i, t in enumerate(inj_raw)]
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
            raise _fail(source, f"{key}.channel", f"{len(on_channel)} injections on {e.channel}: an expectation "
                                                  "needs exactly one [[inject]] on its channel")
        if on_channel[0].acts_at_s + e.within_s > duration + 1e-9:
            raise _fail(source, f"{key}.within_s", f"the flight ends at {duration:g} s, before the onset "
                                                   f"{on_channel[0].acts_at_s:g} s + {e.within_s:g} s")
        if any(x.channel == e.channel for x in expectations):
            raise _fail(source, f"{key}.channel", f"a second expectation on {e.channel}")
        expectations.append(e)
    return HilScenario(name=name, source=source, duration_s=duration, seed=seed, emulator=emu,
                       injections=injections, expectations=expectations, no_other_flags=no_other,
                       load_fps=load, description=str(data.get("description", "")))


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
