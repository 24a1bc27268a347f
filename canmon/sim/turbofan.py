"""A second engine: a two-spool high-bypass turbofan with a FADEC, and a sensor model of its own.

canmon's monitor is fit to the turboshaft of :mod:`canmon.sim.engine`; this engine is written so
that fitting the monitor to *another* engine (``canmon learn``) can be tested on one that no shipped
model was trained on. It carries the same nine channels (``canmon.channels``) in the same DBC
frames, but is built differently (docs/engine-model.md, "Second engine"):

- the lever sets a fan-speed (NL) demand through a schedule whose flight idle rises with altitude;
  the FADEC meters fuel flow (a state) from a feed-forward (the inverse steady-state map) plus a
  PI correction on the NL error, within fuel-rate limits that depend on core speed;
- the core (NH) answers fuel flow with a speed-dependent lag, and the fan (NL) follows the core
  through its own lag: NH leads NL, where the turboshaft's NL leads and NH follows it;
- T25 comes from NL (booster), P3 from NH (overall pressure ratio), T45 and T5 from the fuel-air
  ratio, so they overshoot in an acceleration while the core catches up; P5 from NL;
- a slowly wandering power off-take (an Ornstein-Uhlenbeck process, 30 s) costs fuel at a
  constant NL, moving T45, T5 and P3 without moving the lever;
- process disturbances: fuel-metering noise, inlet turbulence on T1 and P1.

Speeds are integrated in corrected form (referred to the inlet's nominal T1) and reported as
physical speeds. Vectorised over a batch of runs (axis 0) like :class:`canmon.sim.engine.Engine`.
"""

from __future__ import annotations

import numpy as np

from canmon.channels import DT, LO, NAMES, RANGE
from canmon.sim.engine import FlightCondition

# --- flight envelope and lever -------------------------------------------------------------------
IDLE_PLA = 25.0
CRUISE_PLA = 68.0
MAX_PLA = 95.0
PLA_LEVELS = {"idle": IDLE_PLA, "cruise": CRUISE_PLA, "max": MAX_PLA}
ALTITUDE_MAX_M = 8000.0
LEVER_RATE = 120.0  # deg/s, how fast the throttle lever can move


def mach_limit(altitude_m: float) -> float:
    """The envelope's largest Mach number at an altitude: 0.35 on the ground, +0.05 per km, 0.75 at most."""
    return min((7.0 + max(float(altitude_m), 0.0) / 1000.0) / 20.0, 0.75)


def in_envelope(flight: FlightCondition) -> bool:
    """Whether a flight condition is inside this engine's envelope (0-8 km, Mach 0 to :func:`mach_limit`)."""
    return 0.0 <= flight.altitude_m <= ALTITUDE_MAX_M and 0.0 <= flight.mach <= mach_limit(flight.altitude_m) + 1e-9


# --- the FADEC's schedules -------------------------------------------------------------------------
GROUND_IDLE_NL = 25.0  # % corrected fan speed at idle lever on the ground
IDLE_NL_PER_KM = 2.5  # flight idle rises with altitude (combustor stability, bleed pressure): 45 % at 8 km
MAX_NL = 100.0
# PI on the NL error, in ratio units (fractions of the feed-forward fuel), so the loop gain is alike
# at idle and at max; the integral trims only within INTEGRAL_BAND of the demand (a slam's large,
# passing error would wind it up) and within INTEGRAL_CLIP
KP = 0.02  # per % of NL
KI = 0.01  # per % of NL per second
INTEGRAL_BAND = 2.0  # % of NL
INTEGRAL_CLIP = 0.2
W_MIN, W_MAX = 0.03, 1.05  # fuel-flow limits (flame-out, maximum fuel), corrected, fraction of max


def idle_nl(altitude_m: np.ndarray | float) -> np.ndarray:
    """Corrected fan speed (%) at idle lever: ground idle 25 %, rising 2.5 % per km."""
    return GROUND_IDLE_NL + IDLE_NL_PER_KM * np.clip(np.asarray(altitude_m, float), 0.0, ALTITUDE_MAX_M) / 1000.0


def nl_demand(pla: np.ndarray, altitude_m: np.ndarray | float) -> np.ndarray:
    """Corrected fan-speed demand (%) of the lever: flight idle at 25 deg, 100 % at 95 deg, concave
    (steep off idle, flat near max, as a thrust-linear lever gives), held at the ends."""
    x = np.clip((np.asarray(pla, float) - IDLE_PLA) / (MAX_PLA - IDLE_PLA), 0.0, 1.0)
    idle = idle_nl(altitude_m)
    return idle + (MAX_NL - idle) * (1.6 * x - 0.6 * x**2)


def accel_limit(nh_corr: np.ndarray) -> np.ndarray:
    """Largest fuel-flow rise (fraction of max per s) at a core speed: small near idle (surge margin)."""
    return 0.10 + 0.40 * np.clip((nh_corr - 62.0) / 38.0, 0.0, 1.0)


def decel_limit(nh_corr: np.ndarray) -> np.ndarray:
    """Largest fuel-flow fall (fraction of max per s) at a core speed: small near idle (flame-out margin)."""
    return 0.20 + 0.60 * np.clip((nh_corr - 62.0) / 38.0, 0.0, 1.0)


# --- spool and gas-path maps -----------------------------------------------------------------------
OFFTAKE_FUEL = 0.02  # extra fuel per unit (one standard deviation) of power off-take, fraction
OFFTAKE_P3 = 0.012  # P3 lost to customer bleed per unit of off-take, fraction
OFFTAKE_CLIP = 3.0  # the off-take process's excursions are capped at 3 standard deviations
OFFTAKE_TAU_S = 30.0
# first-order lags (s) of the gas path: metal and gas heat soak, volume filling
LAG_S = {"T25": 0.25, "P3": 0.03, "T45": 0.15, "T5": 0.5, "P5": 0.06}
# process disturbances: (standard deviation, correlation time s)
FUEL_NOISE = (0.004, 0.1)  # fuel metering, fraction of the metered flow
T1_TURBULENCE = (0.12, 0.4)  # K
P1_TURBULENCE = (0.002, 0.2)  # fraction of P1


def core_speed(fuel: np.ndarray, offtake: np.ndarray | float = 0.0) -> np.ndarray:
    """Steady corrected core speed NH (%) for a corrected fuel flow (1 = maximum); off-take costs fuel."""
    w = np.maximum(np.asarray(fuel, float) / (1.0 + OFFTAKE_FUEL * np.asarray(offtake, float)), 0.0)
    return 40.0 + 60.0 * np.cbrt(w)


def core_fuel(nh_corr: np.ndarray) -> np.ndarray:
    """Inverse of :func:`core_speed` without off-take: the fuel that holds a core speed."""
    return (np.maximum(np.asarray(nh_corr, float) - 40.0, 0.0) / 60.0) ** 3


def fan_speed(nh_corr: np.ndarray) -> np.ndarray:
    """Steady corrected fan speed NL (%) driven by a core speed: the LP turbine's share of the work."""
    return 100.0 * (np.maximum(np.asarray(nh_corr, float) - 45.0, 0.0) / 55.0) ** 1.5


def core_for_fan(nl_corr: np.ndarray) -> np.ndarray:
    """Inverse of :func:`fan_speed`: the core speed that drives a fan speed."""
    return 45.0 + 55.0 * (np.maximum(np.asarray(nl_corr, float), 0.0) / 100.0) ** (2.0 / 3.0)


def feed_forward(nl_corr: np.ndarray) -> np.ndarray:
    """The FADEC's inverse steady-state map: fuel that settles the engine at a fan speed."""
    return core_fuel(core_for_fan(nl_corr))


def core_lag_s(nh_corr: np.ndarray) -> np.ndarray:
    """Time constant (s) of the core's answer to fuel: 1.2 s at ground idle, 0.35 s at maximum."""
    return 0.35 + 0.9 * np.clip((100.0 - nh_corr) / 35.0, 0.0, 1.3)


def fan_lag_s(nl_corr: np.ndarray) -> np.ndarray:
    """Time constant (s) of the fan's answer to the core: the fan's inertia, 2 s at idle, 0.6 s at maximum."""
    return 0.6 + 1.4 * np.clip((100.0 - nl_corr) / 75.0, 0.0, 1.2)


def gas_path(nl_corr: np.ndarray, nh_corr: np.ndarray, fuel: np.ndarray, offtake: np.ndarray | float,
             t1: np.ndarray, p1: np.ndarray) -> dict[str, np.ndarray]:
    """Steady-state T25, P3, T45, T5, P5 (physical units) for the spool speeds, fuel flow and off-take."""
    lf = nl_corr / 100.0
    opr = 1.0 + 18.0 * (np.maximum(nh_corr - 35.0, 0.0) / 65.0) ** 2  # overall pressure ratio, 19 at max
    airflow = (np.maximum(nh_corr - 20.0, 1.0) / 80.0) ** 2  # corrected core airflow, 1 at max
    far = fuel / airflow  # fuel-air ratio, 1 at max: leads the core in a transient
    t45 = t1 * (1.9 + 1.7 * np.maximum(far, 0.0) ** 0.9)
    return {
        "T25": t1 * (1.0 + 1.6 * lf**2) ** (0.2857 / 0.88),  # booster, pressure ratio 2.6 at max, 88 % efficient
        "P3": p1 * opr * (1.0 - OFFTAKE_P3 * np.asarray(offtake, float)),
        "T45": t45,
        "T5": t45 * (0.88 - 0.14 * np.maximum(lf, 0.0) ** 1.2),  # LP turbine expansion grows with fan work
        "P5": p1 * (1.02 + 0.55 * lf**2),
    }


class TurbofanEngine:
    """The turbofan, integrated at 100 Hz for a batch of runs; call :meth:`run` with PLA chunks.

    The same constructor as :class:`canmon.sim.engine.Engine`. ``rng`` drives the process
    disturbances (fuel metering, inlet turbulence, power off-take), drawn time-major so a run in
    chunks equals one long run; ``disturbance`` scales them all (0: the noise-free engine). Each
    run starts settled at its lever with the off-take at its mean.
    """

    def __init__(
        self,
        altitude_m: np.ndarray | float = 0.0,
        mach: np.ndarray | float = 0.0,
        pla0: np.ndarray | float = IDLE_PLA,
        batch: int = 1,
        rng: np.random.Generator | None = None,
        disturbance: float = 1.0,
    ) -> None:
        self.batch = batch
        self.altitude = np.broadcast_to(np.asarray(altitude_m, float), (batch,)).copy()
        mach_a = np.broadcast_to(np.asarray(mach, float), (batch,))
        inlet = np.array([FlightCondition(a, m).inlet() for a, m in zip(self.altitude, mach_a)])
        self.t1, self.p1 = inlet[:, 0], inlet[:, 1]
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.scale = float(disturbance)
        self.lever = np.broadcast_to(np.asarray(pla0, float), (batch,)).copy()
        self.nl_corr = nl_demand(self.lever, self.altitude)
        self.nh_corr = core_for_fan(self.nl_corr)
        self.fuel = core_fuel(self.nh_corr)
        self.integral = np.zeros(batch)
        # OU states, unit variance: fuel metering, T1 and P1 turbulence, power off-take
        self.ou = np.zeros((4, batch))
        ss = gas_path(self.nl_corr, self.nh_corr, self.fuel, 0.0, self.t1, self.p1)
        self.lagged = np.stack([ss[k] for k in LAG_S])

    def run(self, pla: np.ndarray) -> np.ndarray:
        """Advance by ``pla.shape[1]`` samples; returns true values (batch, n, 9) in channel order."""
        pla = np.asarray(pla, float).reshape(self.batch, -1)
        n = pla.shape[1]
        out = np.empty((self.batch, n, len(NAMES)))
        alpha = np.array([1.0 - np.exp(-DT / tau) for tau in LAG_S.values()])[:, None]
        taus = np.array([FUEL_NOISE[1], T1_TURBULENCE[1], P1_TURBULENCE[1], OFFTAKE_TAU_S])
        a_ou = np.exp(-DT / taus)[:, None]
        kicks = self.rng.standard_normal((n, 4, self.batch)) * np.sqrt(1.0 - a_ou**2)
        sig_fuel, sig_t1, sig_p1 = (s * self.scale for s in (FUEL_NOISE[0], T1_TURBULENCE[0], P1_TURBULENCE[0]))
        sig_off = self.scale
        theta_sqrt = np.sqrt(self.t1 / 288.15)
        for i in range(n):
            self.lever = self.lever + np.clip(pla[:, i] - self.lever, -LEVER_RATE * DT, LEVER_RATE * DT)
            self.ou = a_ou * self.ou + kicks[i]
            offtake = sig_off * np.clip(self.ou[3], -OFFTAKE_CLIP, OFFTAKE_CLIP)
            # FADEC: feed-forward + PI on the fan-speed error, within the core-speed fuel-rate limits
            demand = nl_demand(self.lever, self.altitude)
            err = demand - self.nl_corr
            command = feed_forward(demand) * (1.0 + KP * err + self.integral)
            up, down = accel_limit(self.nh_corr) * DT, decel_limit(self.nh_corr) * DT
            step = command - self.fuel
            limited = (step > up) | (step < -down) | ((command > W_MAX) & (err > 0)) | ((command < W_MIN) & (err < 0))
            trim = np.where(limited | (np.abs(err) > INTEGRAL_BAND), 0.0, KI * err * DT)
            self.integral = np.clip(self.integral + trim, -INTEGRAL_CLIP, INTEGRAL_CLIP)
            self.fuel = np.clip(self.fuel + np.clip(step, -down, up), W_MIN, W_MAX)
            metered = self.fuel * (1.0 + sig_fuel * self.ou[0])
            # spools: the core answers fuel, the fan follows the core
            nh_ss = core_speed(metered, offtake)
            self.nh_corr = self.nh_corr + (nh_ss - self.nh_corr) * (1.0 - np.exp(-DT / core_lag_s(self.nh_corr)))
            nl_ss = fan_speed(self.nh_corr)
            self.nl_corr = self.nl_corr + (nl_ss - self.nl_corr) * (1.0 - np.exp(-DT / fan_lag_s(self.nl_corr)))
            t1 = self.t1 + sig_t1 * self.ou[1]
            p1 = self.p1 * (1.0 + sig_p1 * self.ou[2])
            ss = gas_path(self.nl_corr, self.nh_corr, metered, offtake, t1, p1)
            self.lagged += alpha * (np.stack([ss[k] for k in LAG_S]) - self.lagged)
            out[:, i, 0] = self.lever
            out[:, i, 1] = t1
            out[:, i, 2] = self.nl_corr * theta_sqrt
            out[:, i, 3] = self.nh_corr * theta_sqrt
            out[:, i, 4:] = self.lagged.T
        return out


def steady_state(pla: float, flight: FlightCondition | None = None) -> np.ndarray:
    """True channel values (9,) of the turbofan settled at a lever position, off-take at its mean
    (``flight`` None: sea level, static)."""
    flight = flight if flight is not None else FlightCondition()
    t1, p1 = flight.inlet()
    nl_corr = nl_demand(np.array(pla), flight.altitude_m)
    nh_corr = core_for_fan(nl_corr)
    ss = gas_path(nl_corr, nh_corr, core_fuel(nh_corr), 0.0, np.array(t1), np.array(p1))
    th = np.sqrt(t1 / 288.15)
    return np.array([pla, t1, float(nl_corr) * th, float(nh_corr) * th] + [float(ss[k]) for k in LAG_S], dtype=float)


# --- sensors ---------------------------------------------------------------------------------------
# first-order lag (s) per channel: lever resolver, inlet and gas-path thermocouples (slow), pressure
# transducers and speed probes (fast)
SENSOR_LAG_S = {"PLA": 0.01, "T1": 0.8, "NL": 0.01, "NH": 0.01, "T25": 0.5, "P3": 0.02, "T45": 0.3, "T5": 0.6,
                "P5": 0.03}
SENSOR_DELAY = 3  # samples of transport delay (acquisition and the FADEC's frame), every channel
NOISE_FRACTION = (0.0015, 0.007)  # white noise sigma, fraction of R, drawn per run and channel
COLOURED_RATIO = 0.5  # the AR(1) component's standard deviation, in white sigmas
COLOURED_TAU_S = 0.2  # its correlation time
QUANTUM = RANGE / 2**14  # a 14-bit converter over each channel's range


def draw_sigma(rng: np.random.Generator, batch: int) -> np.ndarray:
    """White-noise sigma per run and channel, physical units: uniform in [0.0015, 0.007] * R.

    This is the channel's noise sigma the faults use (a short or open circuit's fresh noise)."""
    return rng.uniform(*NOISE_FRACTION, size=(batch, len(RANGE))) * RANGE


class TurbofanSensors:
    """The turbofan's sensors on every channel of a batch of runs: lag, delay, noise, quantisation.

    Same contract as :class:`canmon.sim.sensor.SensorArray`: ``initial`` (batch, 9) settled values,
    ``sigma`` (batch, 9) the white noise's sigma; :meth:`measure` returns (clean, reading). The lag,
    delay line and coloured noise carry their state across calls and the noise is drawn time-major,
    so a stream of chunks gives exactly the samples of one long call.
    """

    def __init__(self, initial: np.ndarray, sigma: np.ndarray, rng: np.random.Generator) -> None:
        initial = np.asarray(initial, float)
        self.decay = np.exp(-DT / np.array([SENSOR_LAG_S[c] for c in NAMES]))  # (ch,)
        self.zi = self.decay * initial  # lag state (batch, ch), settled
        self.pending = np.repeat(initial[:, None, :], SENSOR_DELAY, axis=1)  # delay line (batch, d, ch)
        self.sigma = np.asarray(sigma, float)  # (batch, ch) physical units
        self.rng = rng
        self.phi = float(np.exp(-DT / COLOURED_TAU_S))
        self.colour = rng.standard_normal(self.sigma.shape)  # AR(1) state, unit variance, stationary start

    def clean(self, x: np.ndarray) -> np.ndarray:
        """Lagged, delayed, noise-free sensor output for true values x (batch, n, ch)."""
        from scipy.signal import lfilter  # here, not at the top: its import takes ~1 s

        x = np.asarray(x, float)
        y = np.empty_like(x)
        for c in range(x.shape[2]):
            e = self.decay[c]
            y[:, :, c], zf = lfilter([1.0 - e], [1.0, -e], x[:, :, c], axis=1, zi=self.zi[:, c : c + 1])
            self.zi[:, c] = zf[:, 0]
        joined = np.concatenate([self.pending, y], axis=1)
        n = x.shape[1]
        self.pending = joined[:, n:]
        return joined[:, :n]

    def measure(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(clean output, reading) for true values x (batch, n, ch): the reading adds white and
        AR(1) noise and is quantised to :data:`QUANTUM`."""
        from scipy.signal import lfilter

        y = self.clean(x)
        batch, n, ch = y.shape
        draws = self.rng.standard_normal((n, 2, batch, ch))
        white = draws[:, 0].transpose(1, 0, 2)
        kicks = draws[:, 1].transpose(1, 0, 2) * np.sqrt(1.0 - self.phi**2)
        colour, _ = lfilter([1.0], [1.0, -self.phi], kicks, axis=1, zi=(self.phi * self.colour)[:, None, :])
        self.colour = colour[:, -1] if n else self.colour
        noise = (white + COLOURED_RATIO * colour) * self.sigma[:, None, :]
        reading = LO + np.round((y + noise - LO) / QUANTUM) * QUANTUM
        return y, reading


__all__ = ["CRUISE_PLA", "IDLE_PLA", "MAX_PLA", "PLA_LEVELS", "TurbofanEngine", "TurbofanSensors", "draw_sigma",
           "in_envelope", "mach_limit", "nl_demand", "steady_state"]
