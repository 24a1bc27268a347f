"""A reduced-order dynamic model of the paper's turboshaft engine (see docs/engine-model.md).

PLA -> lever rate limit -> gas-generator speed demand -> acceleration/deceleration schedule ->
spool lag -> NL; power-turbine speed NH lags a load line of NL; T25, P3, T45, T5 and P5 come from
corrected-parameter maps of NL and the flight condition, each with its own thermal or pressure lag;
T1 from the flight condition (ISA + ram rise). The model is vectorised over a batch of independent
runs (axis 0) so that datasets of thousands of runs are cheap; the emulator uses batch = 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from canmon.channels import DT, NAMES

IDLE_PLA = 20.0
CRUISE_PLA = 70.0
MAX_PLA = 100.0
PLA_LEVELS = {"idle": IDLE_PLA, "cruise": CRUISE_PLA, "max": MAX_PLA}

LEVER_RATE = 80.0  # deg/s, how fast the pilot's lever can move
ACCEL_LIMIT = 10.0  # %/s, gas-generator speed demand acceleration schedule
DECEL_LIMIT = 14.0  # %/s
# first-order lags (s) of the gas path quantities (thermal inertia, volume dynamics)
LAG_S = {"NH": 1.6, "T25": 0.35, "P3": 0.06, "T45": 0.7, "T5": 1.1, "P5": 0.08}


@dataclass(frozen=True)
class FlightCondition:
    altitude_m: float = 0.0
    mach: float = 0.0

    def inlet(self) -> tuple[float, float]:
        """Compressor-inlet total temperature (K) and pressure (kPa): ISA troposphere + ram rise."""
        h = min(max(self.altitude_m, 0.0), 11000.0)
        t0 = 288.15 - 0.0065 * h
        p0 = 101.325 * (t0 / 288.15) ** 5.2559
        ram = 1.0 + 0.2 * self.mach**2
        return t0 * ram, p0 * ram**3.5


def nl_demand(pla: np.ndarray) -> np.ndarray:
    """Corrected gas-generator speed demanded by the lever: idle 60 %, maximum 100 %."""
    return 60.0 + 40.0 * np.clip((pla - IDLE_PLA) / (MAX_PLA - IDLE_PLA), -0.1, 1.05)


def spool_lag_s(nl_corr: np.ndarray) -> np.ndarray:
    """Time constant (s) of the gas generator's answer to its speed demand: slower towards idle."""
    return 0.45 + 0.9 * np.clip((100.0 - nl_corr) / 40.0, 0.0, 1.5)


def gas_path(nl_corr: np.ndarray, t1: np.ndarray, p1: np.ndarray) -> dict[str, np.ndarray]:
    """Steady-state maps of the gas path for a corrected speed, in physical units."""
    f = np.clip((nl_corr - 50.0) / 50.0, 0.0, 1.2)  # power fraction: idle 0.2, max 1.0
    pr = 4.0 + 11.0 * f**1.6  # overall pressure ratio: idle ~4.8, max 15
    theta = t1 / 288.15
    t45 = t1 * (2.2 + 2.2 * f**1.2)
    return {
        "NH": 70.0 + 0.3 * nl_corr,  # governed power turbine: load line with droop
        "T25": t1 * np.sqrt(pr) ** (0.2857 / 0.85),
        "P3": p1 * pr,
        "T45": t45,
        "T5": t45 * (0.82 - 0.1 * f),
        "P5": p1 * (1.02 + 0.08 * f**2),
        "theta": theta,
    }


class Engine:
    """The engine, integrated at 100 Hz for a batch of runs; call :meth:`run` with PLA chunks.

    ``flight`` gives each run's altitude and Mach number; ``rng`` drives a small coloured process
    disturbance (combustion and governor noise) so normal signals are not unnaturally smooth.
    """

    def __init__(
        self,
        altitude_m: np.ndarray | float = 0.0,
        mach: np.ndarray | float = 0.0,
        pla0: np.ndarray | float = IDLE_PLA,
        batch: int = 1,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.batch = batch
        alt = np.broadcast_to(np.asarray(altitude_m, float), (batch,))
        mach_a = np.broadcast_to(np.asarray(mach, float), (batch,))
        inlet = np.array([FlightCondition(a, m).inlet() for a, m in zip(alt, mach_a)])
        self.t1, self.p1 = inlet[:, 0], inlet[:, 1]
        self.rng = rng if rng is not None else np.random.default_rng(0)
        pla = np.broadcast_to(np.asarray(pla0, float), (batch,)).copy()
        self.lever = pla
        self.nl_ref = nl_demand(pla)
        self.nl_corr = self.nl_ref.copy()
        self.disturbance = np.zeros(batch)
        ss = gas_path(self.nl_corr, self.t1, self.p1)
        self.lagged = {k: ss[k].copy() for k in LAG_S}

    def run(self, pla: np.ndarray) -> np.ndarray:
        """Advance by ``pla.shape[1]`` samples; returns true values (batch, n, 9) in channel order."""
        pla = np.asarray(pla, float).reshape(self.batch, -1)
        n = pla.shape[1]
        out = np.empty((self.batch, n, len(NAMES)))
        alpha = {k: 1.0 - np.exp(-DT / tau) for k, tau in LAG_S.items()}
        # OU disturbance on the speed demand: sigma 0.15 %, correlation time 0.5 s
        a_ou = np.exp(-DT / 0.5)
        kicks = self.rng.standard_normal((n, self.batch)) * 0.15 * np.sqrt(1 - a_ou**2)
        theta_sqrt = np.sqrt(self.t1 / 288.15)
        for i in range(n):
            step = np.clip(pla[:, i] - self.lever, -LEVER_RATE * DT, LEVER_RATE * DT)
            self.lever = self.lever + step
            self.disturbance = a_ou * self.disturbance + kicks[i]
            demand = nl_demand(self.lever) + self.disturbance
            self.nl_ref = self.nl_ref + np.clip(demand - self.nl_ref, -DECEL_LIMIT * DT, ACCEL_LIMIT * DT)
            tau_spool = spool_lag_s(self.nl_corr)
            self.nl_corr = self.nl_corr + (self.nl_ref - self.nl_corr) * (1.0 - np.exp(-DT / tau_spool))
            ss = gas_path(self.nl_corr, self.t1, self.p1)
            for k, a in alpha.items():
                self.lagged[k] += a * (ss[k] - self.lagged[k])
            out[:, i, 0] = self.lever
            out[:, i, 1] = self.t1
            out[:, i, 2] = self.nl_corr * theta_sqrt
            out[:, i, 3] = self.lagged["NH"] * theta_sqrt
            out[:, i, 4] = self.lagged["T25"]
            out[:, i, 5] = self.lagged["P3"]
            out[:, i, 6] = self.lagged["T45"]
            out[:, i, 7] = self.lagged["T5"]
            out[:, i, 8] = self.lagged["P5"]
        return out


def steady_state(pla: float, flight: FlightCondition = FlightCondition()) -> np.ndarray:
    """True channel values (9,) of the engine settled at a lever position."""
    t1, p1 = flight.inlet()
    nl_corr = float(nl_demand(np.array(pla)))
    ss = gas_path(np.array(nl_corr), np.array(t1), np.array(p1))
    th = np.sqrt(t1 / 288.15)
    return np.array(
        [pla, t1, nl_corr * th, float(ss["NH"]) * th, ss["T25"], ss["P3"], ss["T45"], ss["T5"], ss["P5"]],
        dtype=float,
    )
