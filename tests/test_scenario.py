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


# --- one format for canmon emulate and canmon hil ---------------------------------------------------

ROOT = Path(__file__).resolve().parent.parent
SCENARIO_FILES = sorted((ROOT / "tests" / "scenarios").rglob("*.toml")) + [ROOT / "tools" / "vcan-vm" / "flight.toml"]


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_scenario_file_loads_in_emulate_and_in_hil_alike(path: Path, tmp_path: Path) -> None:
    from canmon.hil import load_hil_scenario

    sc, hil = load_scenario(path), load_hil_scenario(path)
    assert (sc.name, sc.duration_s, sc.seed) == (hil.name, hil.duration_s, hil.seed)
    assert [(f.channel, f.kind, f.start_s) for f in sc.faults] == \
        [(i.channel, i.fault, i.start_s) for i in hil.injections]
    # the emulator the rig starts flies the same flight, and gets the faults over the bus instead
    (tmp_path / "emulator.toml").write_text(hil.emulator_toml())
    emu = load_scenario(tmp_path / "emulator.toml")
    assert emu.faults == [] and (emu.flight, emu.manoeuvre, emu.engine) == (sc.flight, sc.manoeuvre, sc.engine)


def test_the_harness_keys_are_read_and_left_to_canmon_hil(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('description = "a P3 disturbance"\nno_other_flags = false\n' + GOOD + '[bus]\nload_fps = 10\n'
                 '[[expect]]\nchannel = "P3"\nclass = "periodic_disturbance"\nwithin_s = 3\n')
    sc = load_scenario(p)
    assert sc.description == "a P3 disturbance" and len(sc.faults) == 1
    assert sc.harness_keys == ("bus", "expect", "no_other_flags")


@pytest.mark.parametrize(("old", "new"), [
    ("[[inject]]\nat_s = 5\nchannel = 'T45'\nclass = 'bias'", "[[faults]]"),
    ("[[faults]]\nat_s = 5\nchannel = 'T45'\nclass = 'bias'", "start_s"),
    ("[[faults]]\nstart_s = 5\nchannel = 'T45'\nclass = 'periodic_disturbance'\nfrequency = 8", "frequency_hz"),
])
def test_old_hil_spellings_are_refused_with_the_new_key(tmp_path: Path, old: str, new: str) -> None:
    p = tmp_path / "old.toml"
    p.write_text("duration_s = 10\n" + old)
    with pytest.raises(ScenarioError, match=rf"^{p}: key .*renamed") as e:
        load_scenario(p)
    assert new in str(e.value) and "docs/scenarios.md" in str(e.value)


def test_a_spike_given_as_a_count_is_the_spike_a_faultinject_gives() -> None:
    from canmon.bus.codec import Codec, FaultCommand
    from canmon.channels import INDEX
    from canmon.health import FaultClass
    from canmon.sim.emulator import Emulator

    sc = parse_scenario({"duration_s": 10, "faults": [
        {"channel": "P3", "class": "spike", "start_s": 4, "magnitude": 0.2, "pulses": 3}]})
    codec = Codec()
    cmd = FaultCommand(INDEX["P3"], FaultClass.spike, magnitude=0.2, frequency=3)
    sent = Emulator(sc).fault_from_command(codec.decode_fault_inject(codec.encode_fault_inject(cmd)))
    assert sc.faults[0].pulses == sent.pulses and len(sent.pulses) == 3


@pytest.mark.parametrize(("fault", "key", "words"), [
    ({"class": "bias", "rate": 0.1}, "faults[0].rate", "does not apply to bias"),
    ({"class": "spike", "magnitude": 0.2, "pulses": [[0, 2, 0.2]]}, "faults[0].magnitude", "list of pulses"),
    ({"class": "spike", "pulses": 0}, "faults[0].pulses", "[1, 63]"),
])
def test_fault_size_mistakes_name_the_key(fault: dict, key: str, words: str) -> None:
    with pytest.raises(ScenarioError, match=r"^f\.toml: key '" + key.replace("[", r"\[").replace("]", r"\]")) as e:
        parse_scenario({"faults": [{"channel": "T45", "start_s": 5, **fault}]}, "f.toml")
    assert words in str(e.value)


def test_a_fault_duration_of_zero_lasts_to_the_end() -> None:
    sc = parse_scenario({"faults": [{"channel": "T45", "class": "bias", "start_s": 5, "duration_s": 0}]})
    assert sc.faults[0].duration_s is None


def test_canmon_emulate_flies_a_hil_scenario_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    from canmon.cli import main

    monkeypatch.chdir(tmp_path)
    path = ROOT / "tests" / "scenarios" / "hil" / "bias_T45_cruise.toml"
    assert main(["emulate", "--scenario", str(path), "--fast", "--duration", "2", "--log", "out.log"]) == 0
    err = capsys.readouterr().err
    assert "emulating 'bias_T45_cruise'" in err and "[[expect]]" in err and "canmon hil" in err
    assert (tmp_path / "out.log").stat().st_size > 0
