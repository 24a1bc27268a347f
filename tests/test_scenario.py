"""Scenario files: parsing, manoeuvres, determinism, and errors that name the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from canmon.errors import ScenarioError
from canmon.sim.scenario import load_scenario, parse_scenario
from canmon.sim.simulation import Simulator, run_scenario

GOOD = """
name = "climb"
duration_s = 30
seed = 11
[flight]
altitude_m = 3000
mach = 0.3
[manoeuvre]
kind = "steps"
levels = ["idle", "max", 55]
hold_s = [2, 4]
[[faults]]
channel = "P3"
class = "periodic_disturbance"
start_s = 12.5
frequency_hz = 7.5
"""


def test_load_good_file(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text(GOOD)
    sc = load_scenario(p)
    assert sc.name == "climb" and sc.flight.altitude_m == 3000 and sc.seed == 11
    (f,) = sc.faults
    assert f.frequency_hz == 7.5 and 0.02 <= f.magnitude <= 0.15  # magnitude drawn from the table
    assert load_scenario(p).faults == sc.faults  # drawn parameters are deterministic


@pytest.mark.parametrize(
    "text, key, words",
    [
        ("duration_s = 'long'", "duration_s", "expected a number"),
        ("[flight]\naltitude_m = 20000", "flight.altitude_m", "outside"),
        ("[manoeuvre]\nkind = 'loop'", "manoeuvre.kind", "unknown kind"),
        ("[[faults]]\nchannel = 'T9'\nclass = 'bias'\nstart_s = 1", "faults[0].channel", "unknown channel"),
        ("[[faults]]\nchannel = 'T5'\nclass = 'melted'\nstart_s = 1", "faults[0].class", "unknown fault class"),
        ("[[faults]]\nchannel = 'T5'\nclass = 'bias'", "faults[0].start_s", "missing"),
        ("[[faults]]\nchannel = 'T5'\nclass = 'bias'\nstart_s = 1\nsize = 3", "faults[0].size", "unknown key"),
        ("[[faults]]\nchannel='T5'\nclass='periodic_disturbance'\nstart_s=1\nfrequency_hz=50",
         "faults[0].frequency_hz", ""),
        ("colour = 'red'", "colour", "unknown key"),
    ],
)
def test_errors_name_file_key_problem(tmp_path: Path, text: str, key: str, words: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and f"'{key}'" in msg and words in msg


def test_not_toml_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "nope.toml")


@pytest.mark.parametrize("kind", ["hold", "steps", "ramps", "random"])
def test_manoeuvres_stay_in_lever_range_and_move(kind: str) -> None:
    sc = parse_scenario({"duration_s": 60, "seed": 2, "manoeuvre": {"kind": kind}})
    pla = run_scenario(sc).true[:, 0]
    assert pla.min() >= 19.9 and pla.max() <= 100.1
    assert (np.ptp(pla) > 10) == (kind != "hold")


def test_profile_points() -> None:
    sc = parse_scenario({"manoeuvre": {"kind": "profile", "points": [[0, "idle"], [10, "max"], [20, "max"]]}})
    pla = sc.make_manoeuvre().pla(np.array([0.0, 5.0, 15.0, 30.0]))
    np.testing.assert_allclose(pla, [20, 60, 100, 100])


def test_determinism_per_seed() -> None:
    sc = parse_scenario({"duration_s": 10, "seed": 1, "manoeuvre": {"kind": "random"}})
    a, b = run_scenario(sc), run_scenario(sc)
    c = run_scenario(sc, seed=2)
    assert np.array_equal(a.reading, b.reading) and not np.array_equal(a.reading, c.reading)
    s = Simulator(sc)
    chunks = np.concatenate([s.advance(7).reading for _ in range(143)])
    np.testing.assert_allclose(chunks[:1000], a.reading[:1000], atol=1e-9)
