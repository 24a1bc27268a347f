"""Flights to simulate: flight condition, manoeuvre (the PLA profile) and faults, from a TOML file.

One scenario format serves ``canmon emulate``, which schedules the ``[[faults]]`` in the simulation,
and ``canmon hil``, which sends them over the bus as FaultInject frames and checks the monitor's
flags against ``[[expect]]``; ``docs/scenarios.md`` describes every key. This module reads all of it
but the harness's own keys (:data:`HARNESS_KEYS`), which it accepts and leaves to
:mod:`canmon.hil.scenario`. Every mistake is a :class:`ScenarioError` naming the file, the key and
the problem; the spellings of the old HIL format are refused with the key that replaced them.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import NAMES
from canmon.errors import ScenarioError
from canmon.health import CLASS_NAMES, FaultClass
from canmon.sim import turbofan
from canmon.sim.engine import IDLE_PLA, MAX_PLA, PLA_LEVELS, FlightCondition
from canmon.sim.faults import Fault, Pulse, random_fault, spread_pulses

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MANOEUVRES = ("hold", "steps", "ramps", "random", "profile")
ENGINES = ("turboshaft", "turbofan")  # canmon.sim.engine, canmon.sim.turbofan


def pla_levels(engine: str) -> dict[str, float]:
    """The named lever positions (idle, cruise, max) of an engine, degrees."""
    return turbofan.PLA_LEVELS if engine == "turbofan" else PLA_LEVELS


def lever_defaults(engine: str) -> dict[str, Any]:
    """The :class:`Manoeuvre` fields that depend on the engine: its levels, its idle start and the
    range random levels are drawn from. Empty for the turboshaft, whose values are the defaults."""
    if engine == "turboshaft":
        return {}
    lv = pla_levels(engine)
    return {"levels": (lv["idle"], lv["cruise"], lv["max"]), "start": lv["idle"],
            "lever_range": (lv["idle"], lv["max"])}


@dataclass
class Manoeuvre:
    """A PLA profile, generated lazily as piecewise-linear breakpoints from its own random stream."""

    kind: str = "steps"
    levels: tuple[float, ...] = (IDLE_PLA, PLA_LEVELS["cruise"], MAX_PLA)
    hold_s: tuple[float, float] = (2.0, 10.0)
    ramp_s: tuple[float, float] = (2.0, 8.0)
    start: float = IDLE_PLA
    points: tuple[tuple[float, float], ...] = ()
    seed: int = 0
    lever_range: tuple[float, float] = (IDLE_PLA, MAX_PLA)  # where "random" draws its levels
    _t: list[float] = field(default_factory=list, repr=False)
    _v: list[float] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        if self.kind == "profile":
            self._t = [float(p[0]) for p in self.points]
            self._v = [float(p[1]) for p in self.points]
        else:
            self._t, self._v = [0.0], [float(self.start)]

    def _level(self, current: float) -> float:
        if self.kind == "random":
            return float(self._rng.uniform(*self.lever_range))
        choices = [lv for lv in self.levels if abs(lv - current) > 1e-6] or list(self.levels)
        return float(self._rng.choice(choices))

    def _extend(self, until_s: float) -> None:
        while self._t[-1] < until_s:
            t, v = self._t[-1], self._v[-1]
            hold = float(self._rng.uniform(*self.hold_s))
            self._t.append(t + hold)
            self._v.append(v)
            target = self._level(v)
            ramp = self.kind == "ramps" or (self.kind == "random" and self._rng.random() < 0.5)
            dt = float(self._rng.uniform(*self.ramp_s)) if ramp else 0.01
            self._t.append(t + hold + dt)
            self._v.append(target)

    def pla(self, t: np.ndarray) -> np.ndarray:
        """Lever position (deg) at times t (s)."""
        t = np.asarray(t, float)
        if self.kind == "hold":
            return np.full(t.shape, float(self.start))
        if self.kind != "profile" and t.size:
            self._extend(float(t.max()))
        return np.interp(t, self._t, self._v)


@dataclass
class Scenario:
    name: str = "default"
    duration_s: float | None = 60.0
    seed: int = 0
    flight: FlightCondition = field(default_factory=FlightCondition)
    manoeuvre: dict[str, Any] = field(default_factory=dict)
    noise_fraction: float | None = None  # fixed sigma / R for every channel; None draws per run
    faults: list[Fault] = field(default_factory=list)
    source: str = "<built-in>"
    engine: str = "turboshaft"  # one of ENGINES
    description: str = ""
    harness_keys: tuple[str, ...] = ()  # the HARNESS_KEYS the file holds: canmon hil's, not flown

    def make_manoeuvre(self, seed: int | None = None) -> Manoeuvre:
        """The lever profile; what the scenario leaves out is the engine's (levels, idle start)."""
        fields = {**lever_defaults(self.engine), **self.manoeuvre}
        return Manoeuvre(seed=self.seed if seed is None else seed, **fields)


# --- loading ---------------------------------------------------------------------------------

_TOP_KEYS = {"name", "description", "duration_s", "seed", "engine", "flight", "manoeuvre", "noise", "faults"}
HARNESS_KEYS = ("bus", "expect", "no_other_flags")  # canmon hil's checks (canmon.hil.scenario); emulate ignores them
_FAULT_KEYS = {"channel", "class", "start_s", "duration_s", "level", "magnitude", "rate", "frequency_hz",
               "phase", "pulses"}
SIZE_KEYS: dict[FaultClass, tuple[str, ...]] = {  # the size keys that apply to each class
    FaultClass.short_circuit: ("level",),
    FaultClass.open_circuit: ("level",),
    FaultClass.spike: ("magnitude", "pulses"),
    FaultClass.bias: ("magnitude",),
    FaultClass.drift: ("rate",),
    FaultClass.periodic_disturbance: ("magnitude", "frequency_hz", "phase"),
}
# The ranges a FaultInject frame carries (dbc/engine.dbc; the frequency in 0.25 Hz steps, below the
# 50 Hz Nyquist frequency), so that a file means the same scheduled by emulate or sent by hil.
_LIMITS = {"level": (0.0, 0.5), "magnitude": (-1.0, 1.0), "rate": (-3.0, 3.0), "frequency_hz": (0.25, 49.75),
           "phase": (-10.0, 10.0)}
PULSES_MAX = 63  # a FaultInject frame's Frequency field holds the count of a spike's pulses
_FORMAT = "one scenario format for canmon emulate and canmon hil: docs/scenarios.md"
_RENAMED_TOP = {"inject": "renamed: write [[faults]] for [[inject]], and in it start_s for at_s and frequency_hz "
                          f"for frequency ({_FORMAT})"}
_RENAMED_FAULT = {"at_s": f"renamed to start_s ({_FORMAT})", "frequency": f"renamed to frequency_hz ({_FORMAT})"}


def _fail(src: str, key: str, problem: str) -> ScenarioError:
    return ScenarioError(f"{src}: key '{key}': {problem}")


def _number(src: str, key: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(src, key, f"expected a number, got {value!r}")
    if not (lo <= value <= hi):
        raise _fail(src, key, f"{value!r} is outside [{lo}, {hi}]")
    return float(value)


def _pair(src: str, key: str, value: Any, lo: float = 0.0) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2):
        raise _fail(src, key, f"expected [min, max], got {value!r}")
    a, b = (_number(src, key, v, lo) for v in value)
    if a > b:
        raise _fail(src, key, f"min {a} is larger than max {b}")
    return a, b


def _level(src: str, key: str, value: Any, levels: dict[str, float] = PLA_LEVELS) -> float:
    if isinstance(value, str):
        if value not in levels:
            raise _fail(src, key, f"unknown level {value!r}: expected a number or one of {sorted(levels)}")
        return levels[value]
    return _number(src, key, value, 0.0, 110.0)


def _check_keys(src: str, prefix: str, table: dict[str, Any], allowed: set[str],
                renamed: dict[str, str] | None = None) -> None:
    for k in table:
        if renamed and k in renamed:
            raise _fail(src, f"{prefix}{k}", renamed[k])
        if k not in allowed:
            raise _fail(src, f"{prefix}{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _manoeuvre(src: str, m: Any, levels: dict[str, float] = PLA_LEVELS) -> dict[str, Any]:
    if not isinstance(m, dict):
        raise _fail(src, "manoeuvre", "expected a table")
    _check_keys(src, "manoeuvre.", m, {"kind", "levels", "hold_s", "ramp_s", "start", "points"})
    out: dict[str, Any] = {}
    kind = m.get("kind", "steps")
    if kind not in MANOEUVRES:
        raise _fail(src, "manoeuvre.kind", f"unknown kind {kind!r}: expected one of {', '.join(MANOEUVRES)}")
    out["kind"] = kind
    if "levels" in m:
        if not isinstance(m["levels"], list) or not m["levels"]:
            raise _fail(src, "manoeuvre.levels", "expected a non-empty list")
        out["levels"] = tuple(_level(src, "manoeuvre.levels", v, levels) for v in m["levels"])
    for k in ("hold_s", "ramp_s"):
        if k in m:
            out[k] = _pair(src, f"manoeuvre.{k}", m[k], lo=0.01)
    if "start" in m:
        out["start"] = _level(src, "manoeuvre.start", m["start"], levels)
    if kind == "profile":
        pts = m.get("points")
        if not isinstance(pts, list) or len(pts) < 1:
            raise _fail(src, "manoeuvre.points", "a profile needs a list of [time_s, pla] points")
        parsed = []
        for i, p in enumerate(pts):
            if not (isinstance(p, list) and len(p) == 2):
                raise _fail(src, f"manoeuvre.points[{i}]", f"expected [time_s, pla], got {p!r}")
            parsed.append((_number(src, f"manoeuvre.points[{i}]", p[0], 0.0),
                           _level(src, f"manoeuvre.points[{i}]", p[1], levels)))
        if any(b[0] < a[0] for a, b in zip(parsed, parsed[1:])):
            raise _fail(src, "manoeuvre.points", "times must not decrease")
        out["points"] = tuple(parsed)
        out["start"] = parsed[0][1]
    return out


def _pulses(src: str, key: str, value: Any) -> int | tuple[Pulse, ...]:
    """``pulses``: a count (spread like a FaultInject's spike) or a list of [delay_s, width_samples, amplitude]."""
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= PULSES_MAX:
            raise _fail(src, key, f"expected a count in [1, {PULSES_MAX}], got {value!r}")
        return value
    if not isinstance(value, list) or not value:
        raise _fail(src, key, f"expected a count in [1, {PULSES_MAX}] or a list of [delay_s, width_samples, "
                              f"amplitude], got {value!r}")
    parsed = []
    for j, p in enumerate(value):
        if not (isinstance(p, list) and len(p) == 3):
            raise _fail(src, f"{key}[{j}]", f"expected [delay_s, width_samples, amplitude], got {p!r}")
        width = _number(src, f"{key}[{j}]", p[1], 1, 100)
        parsed.append(Pulse(_number(src, f"{key}[{j}]", p[0], 0.0), int(width),
                            _number(src, f"{key}[{j}]", p[2], -1.0, 1.0)))
    return tuple(parsed)


def _fault(src: str, i: int, f: Any, rng: np.random.Generator) -> Fault:
    key = f"faults[{i}]"
    if not isinstance(f, dict):
        raise _fail(src, key, "expected a table")
    _check_keys(src, key + ".", f, _FAULT_KEYS, _RENAMED_FAULT)
    for required in ("channel", "class", "start_s"):
        if required not in f:
            raise _fail(src, f"{key}.{required}", "missing")
    if f["channel"] not in NAMES:
        raise _fail(src, f"{key}.channel", f"unknown channel {f['channel']!r}: expected one of {', '.join(NAMES)}")
    if f["class"] not in CLASS_NAMES or f["class"] == "normal":
        raise _fail(src, f"{key}.class",
                    f"unknown fault class {f['class']!r}: expected one of {', '.join(CLASS_NAMES[1:])}")
    kind = FaultClass[f["class"]]
    for k in (*_LIMITS, "pulses"):
        if k in f and k not in SIZE_KEYS[kind]:
            raise _fail(src, f"{key}.{k}", f"does not apply to {kind.name} (it takes: {', '.join(SIZE_KEYS[kind])})")
    start = _number(src, f"{key}.start_s", f["start_s"], 0.0)
    duration = _number(src, f"{key}.duration_s", f["duration_s"], 0.0) if "duration_s" in f else 0.0
    # drawn first, whatever the file gives, so that each fault's draws do not depend on the keys of another
    drawn = random_fault(kind, f["channel"], start, rng, duration or None)  # 0: until the end
    params: dict[str, Any] = {k: _number(src, f"{key}.{k}", f[k], *lim) for k, lim in _LIMITS.items() if k in f}
    if kind is FaultClass.periodic_disturbance and params.get("magnitude", 0.0) < 0:
        raise _fail(src, f"{key}.magnitude", "a periodic amplitude must not be negative")
    if kind is FaultClass.spike and ("pulses" in f or "magnitude" in f):
        pulses = _pulses(src, f"{key}.pulses", f["pulses"]) if "pulses" in f else len(drawn.pulses)
        magnitude = params.pop("magnitude", None)
        if isinstance(pulses, int):  # a count: as the emulator spreads a FaultInject's spike
            params["pulses"] = spread_pulses(pulses, drawn.pulses[0].amplitude if magnitude is None else magnitude)
        elif magnitude is not None:
            raise _fail(src, f"{key}.magnitude", "not with a list of pulses: the list gives each pulse's amplitude")
        else:
            params["pulses"] = pulses
    return replace(drawn, **params)


def _engine(src: str, value: Any) -> str:
    if not isinstance(value, str) or value not in ENGINES:
        raise _fail(src, "engine", f"unknown engine {value!r}: expected one of {', '.join(ENGINES)}")
    return value


def _flight(src: str, fl: Any, engine: str) -> FlightCondition:
    if not isinstance(fl, dict):
        raise _fail(src, "flight", "expected a table")
    _check_keys(src, "flight.", fl, {"altitude_m", "mach"})
    if engine != "turbofan":
        return FlightCondition(
            _number(src, "flight.altitude_m", fl.get("altitude_m", 0.0), 0.0, 6000.0),
            _number(src, "flight.mach", fl.get("mach", 0.0), 0.0, 0.6),
        )
    alt = _number(src, "flight.altitude_m", fl.get("altitude_m", 0.0), 0.0, turbofan.ALTITUDE_MAX_M)
    mach = _number(src, "flight.mach", fl.get("mach", 0.0), 0.0)
    if not turbofan.in_envelope(FlightCondition(alt, mach)):
        raise _fail(src, "flight.mach", f"{mach!r} is outside the turbofan's envelope at {alt:g} m: Mach 0 to "
                                        f"{turbofan.mach_limit(alt):.3g} (0.35 on the ground, +0.05 per km, "
                                        "0.75 at most)")
    return FlightCondition(alt, mach)


def parse_scenario(data: dict[str, Any], source: str = "<string>", engine: str | None = None) -> Scenario:
    """A parsed TOML document -> Scenario. ``engine``, if given, overrides the document's ``engine``
    key (``canmon emulate --engine``): the flight and named levels are then checked against it.
    ``source`` names the file in errors, and its stem is the name where the file gives none."""
    _check_keys(source, "", data, _TOP_KEYS | set(HARNESS_KEYS), _RENAMED_TOP)
    sc = Scenario(source=source, harness_keys=tuple(k for k in HARNESS_KEYS if k in data))
    if engine is not None or "engine" in data:
        sc.engine = _engine(source, engine if engine is not None else data["engine"])
    if "name" in data:
        sc.name = str(data["name"])
    elif not source.startswith("<"):
        sc.name = Path(source).stem
    if "description" in data:
        sc.description = str(data["description"])
    if "duration_s" in data:
        sc.duration_s = _number(source, "duration_s", data["duration_s"], 0.01)
    if "seed" in data:
        if isinstance(data["seed"], bool) or not isinstance(data["seed"], int) or data["seed"] < 0:
            raise _fail(source, "seed", f"expected a non-negative integer, got {data['seed']!r}")
        sc.seed = data["seed"]
    if "flight" in data:
        sc.flight = _flight(source, data["flight"], sc.engine)
    if "manoeuvre" in data:
        sc.manoeuvre = _manoeuvre(source, data["manoeuvre"], pla_levels(sc.engine))
    if "noise" in data:
        nz = data["noise"]
        if not isinstance(nz, dict):
            raise _fail(source, "noise", "expected a table")
        _check_keys(source, "noise.", nz, {"sigma_fraction"})
        if "sigma_fraction" in nz:
            sc.noise_fraction = _number(source, "noise.sigma_fraction", nz["sigma_fraction"], 0.0, 0.1)
    faults = data.get("faults", [])
    if not isinstance(faults, list):
        raise _fail(source, "faults", "expected an array of tables ([[faults]])")
    rng = np.random.default_rng([sc.seed, 1])
    sc.faults = [_fault(source, i, f, rng) for i, f in enumerate(faults)]
    return sc


def read_toml(path: str | Path) -> dict[str, Any]:
    """A scenario-like TOML file as a dict; ScenarioError naming the file if unreadable or not TOML."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read scenario file: {e.strerror or e}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{path}: not valid TOML: {e}") from None


def load_scenario(path: str | Path, engine: str | None = None) -> Scenario:
    """A scenario file; ``engine`` overrides its ``engine`` key (see :func:`parse_scenario`)."""
    return parse_scenario(read_toml(path), str(path), engine)
