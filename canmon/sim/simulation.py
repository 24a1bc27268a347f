"""Engine + sensors + faults: the simulated ECU's readings, chunk by chunk, deterministic per seed.

The emulator streams it onto a bus; the dataset builder uses the same engine, sensor and fault
code (vectorised over many runs), so what the model is trained on is what the emulator sends.
The scenario's ``engine`` picks the turboshaft (``canmon.sim.engine`` with ``canmon.sim.sensor``,
the default) or the turbofan (``canmon.sim.turbofan``, engine and sensors of its own).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canmon.channels import DT, HI, INDEX, LO, NAMES, RANGE
from canmon.errors import ScenarioError
from canmon.sim import turbofan
from canmon.sim.engine import Engine, steady_state
from canmon.sim.faults import Fault, clear_of_rails
from canmon.sim.scenario import ENGINES, Scenario, lever_defaults
from canmon.sim.sensor import SensorArray, draw_sigma
from canmon.sim.turbofan import TurbofanEngine, TurbofanSensors


@dataclass
class Chunk:
    t: np.ndarray  # (n,) seconds since the start
    true: np.ndarray  # (n, 9) engine values
    reading: np.ndarray  # (n, 9) what the sensors report: G(s), noise, faults, clipped to the range
    label: np.ndarray  # (n, 9) FaultClass code of the active fault per channel (0 = normal)


class Simulator:
    """Runs a :class:`Scenario`; :meth:`advance` returns the next ``n`` samples at 100 Hz.

    Faults can be added and cleared while running (the emulator obeys ``FaultInject`` frames).
    """

    def __init__(self, scenario: Scenario, seed: int | None = None) -> None:
        if scenario.engine not in ENGINES:
            raise ScenarioError(f"{scenario.source}: key 'engine': unknown engine {scenario.engine!r}: "
                                f"expected one of {', '.join(ENGINES)}")
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        ss = np.random.SeedSequence(self.seed)
        r_engine, r_noise, r_fault, r_sigma = (np.random.default_rng(s) for s in ss.spawn(4))
        self.manoeuvre = scenario.make_manoeuvre(self.seed)
        pla0 = float(self.manoeuvre.pla(np.array([0.0]))[0])
        fl = scenario.flight
        self.engine: Engine | TurbofanEngine
        self.sensors: SensorArray | TurbofanSensors
        fan = scenario.engine == "turbofan"
        if fan:
            self.engine = TurbofanEngine(fl.altitude_m, fl.mach, pla0=pla0, batch=1, rng=r_engine)
        else:
            self.engine = Engine(fl.altitude_m, fl.mach, pla0=pla0, batch=1, rng=r_engine)
        if scenario.noise_fraction is not None:
            self.sigma = np.full((1, len(NAMES)), scenario.noise_fraction) * RANGE
        else:
            self.sigma = turbofan.draw_sigma(r_sigma, 1) if fan else draw_sigma(r_sigma, 1)
        if fan:
            self.sensors = TurbofanSensors(turbofan.steady_state(pla0, fl)[None], self.sigma, r_noise)
        else:
            self.sensors = SensorArray(steady_state(pla0, fl)[None], self.sigma, r_noise)
        self.fault_rng = r_fault
        self.faults: list[Fault] = list(scenario.faults)
        self.sample = 0

    @property
    def time_s(self) -> float:
        return self.sample * DT

    def inject(self, fault: Fault) -> None:
        self.faults.append(fault)

    def clear(self, channel: str | None = None) -> None:
        """End the active faults of one channel (None: all) now; scheduled future ones are dropped too."""
        now = self.time_s
        kept = []
        for f in self.faults:
            if channel is not None and f.channel != channel:
                kept.append(f)
            elif f.start_s < now and f.end_s > now:
                kept.append(Fault(**{**f.__dict__, "duration_s": now - f.start_s}))
        self.faults = kept

    def advance(self, n: int) -> Chunk:
        t = (self.sample + np.arange(n)) * DT
        self.sample += n
        pla = self.manoeuvre.pla(t)
        true = self.engine.run(pla[None])
        _, reading = self.sensors.measure(true)
        true, reading = true[0], reading[0]
        label = np.zeros((n, len(NAMES)), dtype=np.int8)
        for f in self.faults:
            c = INDEX[f.channel]
            on = f.active(t)
            if on.any():
                reading[:, c] = f.apply(t, reading[:, c], float(self.sigma[0, c]), self.fault_rng)
                label[on, c] = int(f.kind)
        np.clip(reading, LO, HI, out=reading)
        return Chunk(t, true, reading, label)


def random_flights(seeds: list[int], duration_s: float, batch_seed: int, faults: list[Fault | None] | None = None,
                   engine: str = "turboshaft") -> tuple[np.ndarray, np.ndarray]:
    """Readings (n, T, 9) and noise sigmas (n, 9) of n equally long random flights, run as one batch.

    Each flight draws its altitude (0-6 km), Mach number (0-0.6), noise and an aggressive lever
    profile (steps, ramps or random levels; holds of 1-8 s, ramps of 0.5-6 s); ``faults[i]``, if
    given, is applied to flight i (a bias with the sign that keeps it clear of the rails:
    ``faults.clear_of_rails``). The campaign (canmon campaign) and the residual model's training
    (tools/build/build_residual.py) fly these. ``engine="turbofan"`` flies the turbofan instead
    (:func:`turbofan_flights`); the sigmas are then its sensors' white-noise sigmas.
    """
    if engine == "turbofan":
        return turbofan_flights(seeds, duration_s, batch_seed, faults)
    if engine != "turboshaft":
        raise ValueError(f"unknown engine {engine!r}: expected one of {', '.join(ENGINES)}")
    from canmon.sim.engine import FlightCondition
    from canmon.sim.scenario import Manoeuvre

    rng = np.random.default_rng(batch_seed)
    n = len(seeds)
    T = int(round(duration_s / DT))
    t = np.arange(T) * DT
    alt = rng.uniform(0.0, 6000.0, n)
    mach = rng.uniform(0.0, 0.6, n)
    kinds = rng.choice(["steps", "ramps", "random"], n)
    pla = np.stack([Manoeuvre(kind=str(k), start=float(rng.uniform(20, 100)), hold_s=(1.0, 8.0),
                              ramp_s=(0.5, 6.0), seed=s).pla(t) for k, s in zip(kinds, seeds)])
    shaft = Engine(alt, mach, pla0=pla[:, 0], batch=n, rng=np.random.default_rng(rng.integers(2**63)))
    true = shaft.run(pla)
    sigma = draw_sigma(rng, n)
    init = np.stack([steady_state(p, FlightCondition(a, m)) for p, a, m in zip(pla[:, 0], alt, mach)])
    clean, reading = SensorArray(init, sigma, np.random.default_rng(rng.integers(2**63))).measure(true)
    _apply_faults(faults, t, clean, reading, sigma, rng)
    return reading, sigma


def turbofan_flights(seeds: list[int], duration_s: float, batch_seed: int,
                     faults: list[Fault | None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`random_flights` for the turbofan (``canmon.sim.turbofan``), in its own envelope.

    Each flight draws its altitude (0-8 km), Mach number (uniform from 0 to the envelope's limit at
    that altitude, ``turbofan.mach_limit``), its sensors' noise and an aggressive lever profile
    between the turbofan's idle (25 deg) and max (95 deg): steps, ramps or random levels, holds of
    1-8 s, ramps of 0.5-6 s. Returns readings (n, T, 9) and white-noise sigmas (n, 9); faults as
    :func:`random_flights`.
    """
    from canmon.sim.engine import FlightCondition
    from canmon.sim.scenario import Manoeuvre

    rng = np.random.default_rng(batch_seed)
    n = len(seeds)
    T = int(round(duration_s / DT))
    t = np.arange(T) * DT
    alt = rng.uniform(0.0, turbofan.ALTITUDE_MAX_M, n)
    mach = rng.uniform(0.0, 1.0, n) * np.array([turbofan.mach_limit(a) for a in alt])
    kinds = rng.choice(["steps", "ramps", "random"], n)
    lever = lever_defaults("turbofan")
    pla = np.stack([Manoeuvre(**{**lever, "kind": str(k), "start": float(rng.uniform(*lever["lever_range"])),
                                 "hold_s": (1.0, 8.0), "ramp_s": (0.5, 6.0), "seed": s}).pla(t)
                    for k, s in zip(kinds, seeds)])
    fan = TurbofanEngine(alt, mach, pla0=pla[:, 0], batch=n, rng=np.random.default_rng(rng.integers(2**63)))
    true = fan.run(pla)
    sigma = turbofan.draw_sigma(rng, n)
    init = np.stack([turbofan.steady_state(p, FlightCondition(a, m)) for p, a, m in zip(pla[:, 0], alt, mach)])
    clean, reading = TurbofanSensors(init, sigma, np.random.default_rng(rng.integers(2**63))).measure(true)
    _apply_faults(faults, t, clean, reading, sigma, rng)
    return reading, sigma


def _apply_faults(faults: list[Fault | None] | None, t: np.ndarray, clean: np.ndarray, reading: np.ndarray,
                  sigma: np.ndarray, rng: np.random.Generator) -> None:
    """Flight i's fault (if any) onto its readings, a bias kept clear of the rails; then the DBC's clip."""
    for i, f in enumerate(faults or []):
        if f is not None:
            ch = INDEX[f.channel]
            f = clear_of_rails(f, t, clean[i, :, ch])
            reading[i, :, ch] = f.apply(t, reading[i, :, ch], float(sigma[i, ch]), rng)
    np.clip(reading, LO, HI, out=reading)


def run_scenario(scenario: Scenario, duration_s: float | None = None, seed: int | None = None) -> Chunk:
    """The whole scenario in one chunk."""
    duration = duration_s if duration_s is not None else (scenario.duration_s or 60.0)
    return Simulator(scenario, seed).advance(int(round(duration / DT)))


__all__ = ["Chunk", "Simulator", "random_flights", "run_scenario", "turbofan_flights"]
