"""The second engine (canmon.sim.turbofan): clear of the rails over its envelope, built differently from
the turboshaft, deterministic, its sensors chunk-exact, selectable in scenarios, the emulator and the CLI;
and the turboshaft's readings unchanged by the choice."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from conftest import virtual_bus

from canmon.bus.codec import DEFAULT_DBC
from canmon.bus.logs import read_log
from canmon.channels import BY_NAME, DT, HI, INDEX, LO, NAMES, RANGE
from canmon.cli import main
from canmon.errors import ScenarioError
from canmon.sim import engine as turboshaft
from canmon.sim import turbofan as tf
from canmon.sim.emulator import Emulator, run
from canmon.sim.engine import FlightCondition
from canmon.sim.scenario import Scenario, load_scenario, parse_scenario
from canmon.sim.simulation import Simulator, random_flights, run_scenario, turbofan_flights

ALTITUDES = (0.0, 2000.0, 4000.0, 6000.0, 8000.0)
MACH_SHARES = (0.0, 0.5, 1.0)  # of the envelope's limit at the altitude
CORNERS = ((0.0, 0.0), (0.0, 0.35), (8000.0, 0.0), (8000.0, 0.75), (4000.0, 0.55), (4000.0, 0.0))
MARGIN = 0.09  # a short circuit sits within 5 % of lo, an open circuit within 3 % of hi


def _margins(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel, the smallest distance (fraction of R) from lo and from hi over all leading axes."""
    v = ((values - LO) / RANGE).reshape(-1, len(NAMES))
    return v.min(axis=0), 1.0 - v.max(axis=0)


def _half_rise(s: np.ndarray, lo: float, hi: float) -> int:
    return int(np.argmax(s > lo + 0.5 * (hi - lo)))


# --- envelope --------------------------------------------------------------------------------------

@pytest.mark.parametrize("alt", ALTITUDES)
@pytest.mark.parametrize("share", MACH_SHARES)
@pytest.mark.parametrize("pla", [tf.IDLE_PLA, tf.MAX_PLA])
def test_envelope_steady_clear_of_rails(alt: float, share: float, pla: float) -> None:
    ss = tf.steady_state(pla, FlightCondition(alt, share * tf.mach_limit(alt)))
    low, high = _margins(ss)
    assert low.min() > MARGIN and high.min() > MARGIN, dict(zip(NAMES, np.minimum(low, high).round(3)))


def test_envelope_transients_clear_of_rails() -> None:
    """Slams idle -> max -> idle at the envelope's corners and over its grid, with the process
    disturbances (fuel metering, inlet turbulence, off-take) on: no true value within 9 % of a rail."""
    flights = list(CORNERS) + [(a, s * tf.mach_limit(a)) for a in ALTITUDES for s in MACH_SHARES]
    alt = np.array([f[0] for f in flights])
    mach = np.array([f[1] for f in flights])
    t = np.arange(3200) * DT
    pla = np.where(t < 2.0, tf.IDLE_PLA, np.where(t < 16.0, tf.MAX_PLA, tf.IDLE_PLA))
    pla = np.where((t > 24.0) & (t < 25.0), tf.MAX_PLA, pla)  # a short burst off idle, slammed back
    out = tf.TurbofanEngine(alt, mach, pla0=tf.IDLE_PLA, batch=len(flights),
                            rng=np.random.default_rng(11)).run(np.repeat(pla[None], len(flights), 0))
    low, high = _margins(out)
    assert low.min() > MARGIN and high.min() > MARGIN, dict(zip(NAMES, np.minimum(low, high).round(3)))


def test_envelope_limits() -> None:
    assert tf.mach_limit(0.0) == 0.35 and tf.mach_limit(4000.0) == 0.55 and tf.mach_limit(8000.0) == 0.75
    assert tf.in_envelope(FlightCondition(8000.0, 0.75)) and not tf.in_envelope(FlightCondition(0.0, 0.4))
    assert not tf.in_envelope(FlightCondition(8500.0, 0.3))


# --- structure -------------------------------------------------------------------------------------

def test_flight_idle_rises_with_altitude_and_the_schedule_is_monotone() -> None:
    lever = np.linspace(0.0, 120.0, 121)
    ground, high = tf.nl_demand(lever, 0.0), tf.nl_demand(lever, 8000.0)
    assert ground[0] == pytest.approx(25.0) and high[0] == pytest.approx(45.0)
    assert ground[-1] == high[-1] == pytest.approx(100.0)  # held at the ends
    assert np.all(np.diff(ground) >= 0) and np.all(np.diff(high) >= 0)


def test_fan_answers_the_lever_and_the_core_leads_it() -> None:
    """NL settles at the lever's demand; in an acceleration NH rises first and NL follows it: the
    order the turboshaft has the other way round (its NL leads, NH lags a load line of NL)."""
    n = 1500
    fan = tf.TurbofanEngine(pla0=tf.IDLE_PLA, rng=np.random.default_rng(0), disturbance=0.0)
    out = fan.run(np.full((1, n), tf.MAX_PLA))[0]
    idle, top = tf.steady_state(tf.IDLE_PLA), tf.steady_state(tf.MAX_PLA)
    nl, nh = out[:, INDEX["NL"]], out[:, INDEX["NH"]]
    assert nl[-1] == pytest.approx(float(tf.nl_demand(np.array(tf.MAX_PLA), 0.0)), abs=0.05)
    assert nl[20] < idle[INDEX["NL"]] + 1.0  # no instant answer
    lead = _half_rise(nl, idle[INDEX["NL"]], top[INDEX["NL"]]) - _half_rise(nh, idle[INDEX["NH"]], top[INDEX["NH"]])
    assert lead * DT > 0.5
    # and the turboshaft: NL first
    shaft = turboshaft.Engine(pla0=turboshaft.IDLE_PLA, rng=np.random.default_rng(0))
    o = shaft.run(np.full((1, n), turboshaft.MAX_PLA))[0]
    s0, s1 = turboshaft.steady_state(turboshaft.IDLE_PLA), turboshaft.steady_state(turboshaft.MAX_PLA)
    assert (_half_rise(o[:, INDEX["NL"]], s0[INDEX["NL"]], s1[INDEX["NL"]])
            < _half_rise(o[:, INDEX["NH"]], s0[INDEX["NH"]], s1[INDEX["NH"]]))


def test_acceleration_overshoots_turbine_temperature() -> None:
    """The fuel leads the core's airflow: T45 peaks above its new steady value in a slam (a coupling
    through the fuel-air ratio that the turboshaft's maps of NL do not have)."""
    out = tf.TurbofanEngine(pla0=tf.IDLE_PLA, disturbance=0.0).run(np.full((1, 1500), tf.MAX_PLA))[0]
    t45 = out[:, INDEX["T45"]]
    assert t45.max() > tf.steady_state(tf.MAX_PLA)[INDEX["T45"]] + 30.0
    assert t45[-1] == pytest.approx(tf.steady_state(tf.MAX_PLA)[INDEX["T45"]], rel=1e-3)


@pytest.mark.parametrize("pla", [tf.IDLE_PLA, 50.0, tf.CRUISE_PLA, tf.MAX_PLA])
@pytest.mark.parametrize("flight", [(0.0, 0.0), (3000.0, 0.4), (8000.0, 0.75)])
def test_steady_state_matches_the_run(pla: float, flight: tuple[float, float]) -> None:
    fc = FlightCondition(*flight)
    ss = tf.steady_state(pla, fc)
    # started settled at the lever, the noise-free engine stays there
    quiet = tf.TurbofanEngine(*flight, pla0=pla, disturbance=0.0).run(np.full((1, 300), pla))[0]
    np.testing.assert_allclose(quiet, np.repeat(ss[None], 300, 0), rtol=1e-9)
    # started at idle, it settles there; with disturbances on, it wanders about it
    moved = tf.TurbofanEngine(*flight, pla0=tf.IDLE_PLA, disturbance=0.0).run(np.full((1, 3000), pla))[0]
    np.testing.assert_allclose(moved[-1], ss, rtol=2e-3)
    noisy = tf.TurbofanEngine(*flight, pla0=pla, rng=np.random.default_rng(4)).run(np.full((1, 3000), pla))[0]
    np.testing.assert_allclose(noisy[:, INDEX["NL"]].mean(), ss[INDEX["NL"]], rtol=5e-3)
    np.testing.assert_allclose(noisy.mean(axis=0), ss, rtol=0.03)


def test_offtake_moves_t45_and_p3_but_not_the_lever_or_fan() -> None:
    """At a constant lever the slow off-take costs fuel: T45 up, P3 down, NL held by the FADEC."""
    fc = FlightCondition(3000.0, 0.4)
    out = tf.TurbofanEngine(fc.altitude_m, fc.mach, pla0=tf.CRUISE_PLA, batch=4, rng=np.random.default_rng(2)).run(
        np.full((4, 12000), tf.CRUISE_PLA))
    slow = out[:, 2000:].reshape(4, -1, 100, 9).mean(axis=2)  # 1 s means: the off-take, not the turbulence
    rel = slow / slow.mean(axis=1, keepdims=True) - 1.0
    assert np.all(out[:, :, INDEX["PLA"]] == tf.CRUISE_PLA)
    assert np.abs(slow[:, :, INDEX["NL"]] - tf.steady_state(tf.CRUISE_PLA, fc)[INDEX["NL"]]).max() < 1.0
    assert np.ptp(rel[:, :, INDEX["T45"]], axis=1).min() > 0.015
    corr = np.corrcoef(rel[:, :, INDEX["T45"]].ravel(), rel[:, :, INDEX["P3"]].ravel())[0, 1]
    assert corr < -0.8


def test_deterministic_per_seed_and_chunk_exact() -> None:
    pla = np.linspace(25, 95, 600)[None]
    a = tf.TurbofanEngine(rng=np.random.default_rng(5)).run(pla)
    b = tf.TurbofanEngine(rng=np.random.default_rng(5)).run(pla)
    c = tf.TurbofanEngine(rng=np.random.default_rng(6)).run(pla)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    e = tf.TurbofanEngine(rng=np.random.default_rng(5))
    chunks = np.concatenate([e.run(pla[:, i : i + 77]) for i in range(0, 600, 77)], axis=1)
    assert np.array_equal(a, chunks)


def test_batch_runs_are_independent() -> None:
    alt, mach, pla0 = np.array([0.0, 8000.0, 3000.0]), np.array([0.3, 0.7, 0.0]), np.array([30.0, 90.0, 60.0])
    lever = np.stack([np.full(400, 90.0), np.full(400, 30.0), np.linspace(60, 80, 400)])
    both = tf.TurbofanEngine(alt, mach, pla0=pla0, batch=3, disturbance=0.0).run(lever)
    for i in range(3):
        alone = tf.TurbofanEngine(alt[i], mach[i], pla0=pla0[i], disturbance=0.0).run(lever[i : i + 1])
        np.testing.assert_allclose(both[i], alone[0], rtol=1e-12)
    assert both[0, -1, INDEX["P3"]] > both[1, -1, INDEX["P3"]]
    assert np.all((both >= LO) & (both <= HI))


# --- sensors ---------------------------------------------------------------------------------------

def test_sensor_chunks_equal_one_long_call() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 500, 9)).cumsum(axis=1) * RANGE / 500 + (LO + HI) / 2
    sigma = tf.draw_sigma(np.random.default_rng(2), 3)
    one = tf.TurbofanSensors(x[:, 0], sigma, np.random.default_rng(7)).measure(x)
    s = tf.TurbofanSensors(x[:, 0], sigma, np.random.default_rng(7))
    parts = [s.measure(x[:, i : i + 37]) for i in range(0, 500, 37)]
    for k in (0, 1):  # clean and reading, noise included, exactly
        assert np.array_equal(one[k], np.concatenate([p[k] for p in parts], axis=1))


def test_sensor_lags_delay_and_settled_start() -> None:
    s = tf.TurbofanSensors(np.zeros((1, 9)), np.zeros((1, 9)), np.random.default_rng(0))
    y = s.clean(np.ones((1, 400, 9)))[0]
    d = tf.SENSOR_DELAY
    assert np.all(y[:d] == 0.0) and np.all(y[d] > 0.0)
    for c, tau in tf.SENSOR_LAG_S.items():  # 63 % of the step one time constant after the delay
        k = d + int(round(tau / DT))
        np.testing.assert_allclose(y[k - 1, INDEX[c]], 1.0 - np.exp(-1.0), atol=1e-6)
    slow = [tf.SENSOR_LAG_S[c] for c in ("T1", "T25", "T45", "T5")]
    fast = [tf.SENSOR_LAG_S[c] for c in ("PLA", "NL", "NH", "P3", "P5")]
    assert min(slow) >= 0.3 and max(slow) <= 0.8 and max(fast) <= 0.05
    init = np.array([tf.steady_state(60.0)])
    const = tf.TurbofanSensors(init, np.zeros((1, 9)), np.random.default_rng(0)).clean(np.repeat(init[:, None], 50, 1))
    np.testing.assert_allclose(const, np.repeat(init[:, None], 50, 1), rtol=1e-12)


def test_sensor_noise_colour_and_quantisation() -> None:
    sig = tf.draw_sigma(np.random.default_rng(2), 1000) / RANGE
    assert sig.min() >= 0.0015 and sig.max() <= 0.007
    sigma = np.full((1, 9), 0.004) * RANGE
    mid = (LO + HI) / 2
    s = tf.TurbofanSensors(mid[None], sigma, np.random.default_rng(3))
    clean, reading = s.measure(np.repeat(mid[None, None], 40000, 1))
    noise = (reading - clean)[0] / sigma[0]
    np.testing.assert_allclose(noise.std(axis=0), np.sqrt(1 + tf.COLOURED_RATIO**2), rtol=0.03)
    lag1 = np.mean(noise[1:] * noise[:-1], axis=0) / noise.var(axis=0)
    colour = tf.COLOURED_RATIO**2 / (1 + tf.COLOURED_RATIO**2) * np.exp(-DT / tf.COLOURED_TAU_S)
    np.testing.assert_allclose(lag1, colour, atol=0.03)  # white alone would be 0
    steps = (reading[0] - LO) / tf.QUANTUM
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


# --- selection: scenarios, simulator, batches ------------------------------------------------------

def test_scenario_engine_key_levels_and_envelope(tmp_path: Path) -> None:
    sc = parse_scenario({"engine": "turbofan", "flight": {"altitude_m": 8000, "mach": 0.75},
                         "manoeuvre": {"kind": "steps", "levels": ["idle", "max", 50]}})
    assert sc.engine == "turbofan" and sc.manoeuvre["levels"] == (tf.IDLE_PLA, tf.MAX_PLA, 50.0)
    assert parse_scenario({}).engine == "turboshaft"
    assert parse_scenario({"flight": {"altitude_m": 4000, "mach": 0.55}}, engine="turbofan").flight.mach == 0.55
    pla = run_scenario(parse_scenario({"engine": "turbofan", "seed": 3, "manoeuvre": {"kind": "random"}}), 60.0).true
    assert pla[:, 0].min() >= tf.IDLE_PLA - 1e-9 and pla[:, 0].max() <= tf.MAX_PLA + 1e-9 and np.ptp(pla[:, 0]) > 10
    hold = run_scenario(Scenario(engine="turbofan", manoeuvre={"kind": "hold"}), 1.0).true
    assert np.all(hold[:, 0] == tf.IDLE_PLA)


@pytest.mark.parametrize(
    "text, key, words",
    [
        ("engine = 'turbojet'", "engine", "unknown engine 'turbojet': expected one of turboshaft, turbofan"),
        ("engine = 3", "engine", "expected one of turboshaft, turbofan"),
        ("engine = 'turbofan'\n[flight]\naltitude_m = 9000", "flight.altitude_m", "outside"),
        ("engine = 'turbofan'\n[flight]\nmach = 0.5", "flight.mach", "outside the turbofan's envelope at 0 m"),
        ("engine = 'turbofan'\n[manoeuvre]\nstart = 'takeoff'", "manoeuvre.start", "unknown level"),
    ],
)
def test_engine_errors_name_file_key_and_choices(tmp_path: Path, text: str, key: str, words: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as e:
        load_scenario(p)
    msg = str(e.value)
    assert str(p) in msg and f"'{key}'" in msg and words in msg


def test_override_checks_the_flight_against_the_chosen_engine(tmp_path: Path) -> None:
    p = tmp_path / "fast.toml"
    p.write_text("[flight]\naltitude_m = 0\nmach = 0.5\n")
    assert load_scenario(p).engine == "turboshaft"
    with pytest.raises(ScenarioError, match=r"fast.toml: key 'flight.mach': 0.5 is outside the turbofan"):
        load_scenario(p, engine="turbofan")
    with pytest.raises(ScenarioError, match=r"key 'engine': unknown engine 'jet'"):
        Simulator(Scenario(engine="jet"))


def test_simulator_runs_the_turbofan_chunk_by_chunk() -> None:
    sc = parse_scenario({"engine": "turbofan", "seed": 4, "flight": {"altitude_m": 5000, "mach": 0.5},
                         "manoeuvre": {"kind": "ramps", "hold_s": [1, 3], "ramp_s": [0.5, 2]}})
    whole = run_scenario(sc, 20.0)
    s = Simulator(sc)
    chunks = np.concatenate([s.advance(13).reading for _ in range(154)])[:2000]
    assert np.array_equal(chunks, whole.reading)
    assert isinstance(s.engine, tf.TurbofanEngine) and isinstance(s.sensors, tf.TurbofanSensors)
    low, high = _margins(whole.reading)
    assert low.min() > 0.05 and high.min() > 0.05  # noisy readings too: nothing looks like a short or open
    shaft = run_scenario(parse_scenario({"seed": 4, "flight": {"altitude_m": 5000, "mach": 0.5}}), 20.0)
    assert not np.allclose(shaft.true, whole.true)


def test_turbofan_flights() -> None:
    reading, sigma = random_flights([1, 2, 3, 4], 30.0, batch_seed=5, engine="turbofan")
    again, _ = turbofan_flights([1, 2, 3, 4], 30.0, batch_seed=5)
    assert reading.shape == (4, 3000, 9) and sigma.shape == (4, 9) and np.array_equal(reading, again)
    frac = sigma / RANGE
    assert frac.min() >= 0.0015 and frac.max() <= 0.007
    lever = reading[:, :, INDEX["PLA"]]
    assert lever.min() > tf.IDLE_PLA - 5.0 and lever.max() < tf.MAX_PLA + 5.0  # readings: noise on
    assert np.all(np.ptp(lever, axis=1) > 10)  # aggressive profiles
    low, high = _margins(reading)
    assert low.min() > 0.05 and high.min() > 0.05
    with pytest.raises(ValueError, match="unknown engine 'jet'"):
        random_flights([1], 1.0, batch_seed=1, engine="jet")


# --- the turboshaft unchanged -------------------------------------------------------------------------

# run_scenario(Scenario(), 5.0, seed=3).reading rows 0, 250, 499 and random_flights([1, 2, 3], 10.0,
# batch_seed=7)'s flight 1 rows 0 and 999 with its sigmas, as the commit before the turbofan gave them
HEAD_DEFAULT = {
    0: [19.22385160312764, 288.2174578083058, 60.28849034583757, 88.3723511017318, 374.5360154341541,
        492.7521123762074, 730.315038024068, 575.6154979424185, 103.54748537618447],
    250: [19.898441571505142, 289.2010218309026, 61.90485557147303, 88.42857307414612, 373.23805629152355,
          488.6120948873937, 728.9715398392955, 585.266265789999, 102.51496427634225],
    499: [68.95755756966936, 288.1801185123697, 68.83803525841692, 88.3824823058739, 390.46160131921124,
          652.0022023095773, 791.4780801252364, 611.1745241655644, 105.42150542746293],
}
HEAD_FLIGHT = {
    0: [58.13544093969319, 254.93664799752258, 74.16803838651732, 87.24921987165173, 361.7110203924559,
        435.95231457112095, 834.4707817103808, 659.272417925416, 55.61346852194291],
    999: [29.244788919991503, 253.5406112595099, 56.55565129682263, 82.94027260798954, 331.5293269860485,
          250.61239886340402, 649.8343638620368, 518.6895073427822, 53.988090643046256],
}
HEAD_SIGMA = [0.3938035525035308, 1.035047525127637, 0.28218432764292806, 0.2742530676226523, 3.059555281085481,
              14.324120506505782, 11.204810622651383, 7.033810035928084, 1.1003294111033]


def test_the_turboshaft_is_unchanged() -> None:
    default = run_scenario(Scenario(), 5.0, seed=3).reading
    named = run_scenario(Scenario(engine="turboshaft"), 5.0, seed=3).reading
    parsed = run_scenario(parse_scenario({"engine": "turboshaft"}), 5.0, seed=3).reading
    assert np.array_equal(default, named) and np.array_equal(default, parsed)
    for row, values in HEAD_DEFAULT.items():
        np.testing.assert_allclose(default[row], values, rtol=1e-12)
    reading, sigma = random_flights([1, 2, 3], 10.0, batch_seed=7)
    named_r, named_s = random_flights([1, 2, 3], 10.0, batch_seed=7, engine="turboshaft")
    assert np.array_equal(reading, named_r) and np.array_equal(sigma, named_s)
    for row, values in HEAD_FLIGHT.items():
        np.testing.assert_allclose(reading[1, row], values, rtol=1e-12)
    np.testing.assert_allclose(sigma[1], HEAD_SIGMA, rtol=1e-12)


# --- emulator and CLI ------------------------------------------------------------------------------

def test_emulator_frames_decode_inside_the_signal_ranges(channel_name: str) -> None:
    sc = parse_scenario({"engine": "turbofan", "duration_s": 4, "seed": 6, "flight": {"altitude_m": 7000, "mach": 0.7},
                         "manoeuvre": {"kind": "steps", "hold_s": [0.5, 1.0]}})
    with virtual_bus(channel_name) as tx, virtual_bus(channel_name) as rx:
        stats = run(Emulator(sc), tx, duration_s=4.0, realtime=False)
        frames = []
        while (m := rx.recv(0.0)) is not None:
            frames.append(m)
    assert stats.frames_sent == len(frames) == 1200
    db = cantools.database.load_file(DEFAULT_DBC, strict=True)
    expected = run_scenario(sc, duration_s=4.0).reading
    got = np.zeros_like(expected)
    for k, m in enumerate(frames):
        msg = db.get_message_by_frame_id(m.arbitration_id)
        for name, value in msg.decode(m.data).items():
            if name in INDEX:
                sig = msg.get_signal_by_name(name)
                assert sig.minimum <= value <= sig.maximum, (name, value)
                got[k // 3, INDEX[name]] = value
    step = np.array([db.get_message_by_name(BY_NAME[n].message).get_signal_by_name(n).scale for n in NAMES])
    assert np.all(np.abs(got - expected) <= step / 2 + 1e-9)
    low, high = _margins(got)
    assert low.min() > 0.05 and high.min() > 0.05


def test_cli_emulate_turbofan_writes_a_log_replay_reads(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "fan.log"
    assert main(["emulate", "--engine", "turbofan", "--fast", "--duration", "5", "--log", str(log), "-q"]) == 0
    result = read_log(log)
    assert result.stats.malformed_count == 0
    frames = result.frames.to_messages()
    assert len(frames) == 1500
    expected = run_scenario(Scenario(engine="turbofan"), 5.0).reading
    db = cantools.database.load_file(DEFAULT_DBC, strict=True)
    first = {n: v for m in frames[:3] for n, v in db.decode_message(m.arbitration_id, m.data).items() if n in INDEX}
    np.testing.assert_allclose([first[n] for n in NAMES], expected[0], atol=0.05)
    capsys.readouterr()
    assert main(["replay", str(log), "--output", str(tmp_path / "flags.log")]) == 0
    out = capsys.readouterr().out
    assert "1500 frames" in out and "sensor frames accepted: 1,500 of 1,500; errors: none" in out
    with pytest.raises(SystemExit):
        main(["emulate", "--engine", "turbojet", "--fast", "--duration", "1"])
