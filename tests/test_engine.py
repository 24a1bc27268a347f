"""The engine model: plausible, correlated, deterministic, clear of the sensor rails."""

import numpy as np
import pytest

from canmon.channels import HI, INDEX, LO, RANGE
from canmon.sim.engine import IDLE_PLA, MAX_PLA, Engine, FlightCondition, steady_state


@pytest.mark.parametrize("alt", [0.0, 3000.0, 6000.0])
@pytest.mark.parametrize("mach", [0.0, 0.3, 0.6])
@pytest.mark.parametrize("pla", [IDLE_PLA, MAX_PLA])
def test_envelope_clear_of_rails(alt: float, mach: float, pla: float) -> None:
    v = (steady_state(pla, FlightCondition(alt, mach)) - LO) / RANGE
    assert v.min() > 0.09 and v.max() < 0.91, dict(zip(INDEX, v.round(3)))


def test_isa_inlet_conditions() -> None:
    t1, p1 = FlightCondition(0.0, 0.0).inlet()
    assert t1 == pytest.approx(288.15) and p1 == pytest.approx(101.325)
    t1, p1 = FlightCondition(5000.0, 0.0).inlet()
    assert t1 == pytest.approx(255.65) and p1 == pytest.approx(54.0, rel=0.01)


def test_step_response_is_lagged_and_correlated() -> None:
    e = Engine(pla0=IDLE_PLA, rng=np.random.default_rng(0))
    pla = np.full((1, 1500), MAX_PLA)
    out = e.run(pla)[0]
    nl, p3, t45, t5 = (out[:, INDEX[c]] for c in ("NL", "P3", "T45", "T5"))
    # all rise from idle to max, none instantly, and they settle at the steady-state map
    for sig, name in ((nl, "NL"), (p3, "P3"), (t45, "T45"), (t5, "T5")):
        assert sig[-1] > sig[0] * 1.1, name
        assert sig[5] < sig[0] + 0.2 * (sig[-1] - sig[0]), name
    ss = steady_state(MAX_PLA)
    np.testing.assert_allclose(out[-1, 2:], ss[2:], rtol=0.01)
    # exhaust temperature lags the turbine inlet temperature (thermal lag)
    half = lambda s: np.argmax(s > s[0] + 0.5 * (s[-1] - s[0]))  # noqa: E731
    assert half(t5) > half(t45) > half(p3)


def test_deterministic_per_seed() -> None:
    pla = np.linspace(20, 100, 600)[None]
    a = Engine(rng=np.random.default_rng(5)).run(pla)
    b = Engine(rng=np.random.default_rng(5)).run(pla)
    c = Engine(rng=np.random.default_rng(6)).run(pla)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_batch_runs_are_independent_flight_conditions() -> None:
    e = Engine(altitude_m=np.array([0.0, 6000.0]), mach=np.array([0.0, 0.5]), batch=2)
    out = e.run(np.full((2, 10), 70.0))
    assert out[0, -1, INDEX["P3"]] > out[1, -1, INDEX["P3"]]
    assert np.all((out >= LO) & (out <= HI))
