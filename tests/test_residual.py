"""The analytical-redundancy model: numpy inference equals the trained network, the shipped model
predicts fault-free flights to about the noise, and a sensor's bias shows on its own residual most."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from canmon.channels import DT, NAMES, RANGE
from canmon.errors import ModelError
from canmon.health import FaultClass
from canmon.redundancy.planes import channel_window_residuals, window_residuals
from canmon.redundancy.residual import DEFAULT_RESIDUAL, EDGES, HISTORY, STEP, ResidualModel, bin_features
from canmon.redundancy.stats import median, noise_sigma
from canmon.sim.dataset import RESIDUAL_TAIL_S, Dataset, flight_windows, simulate_windows
from canmon.sim.faults import DRIFT_RATE, Fault
from canmon.sim.simulation import random_flights

N_CH = len(NAMES)
NB = len(EDGES) - 1


@pytest.fixture(scope="module")
def model() -> ResidualModel:
    return ResidualModel.load()


@pytest.fixture(scope="module")
def flights() -> tuple[np.ndarray, np.ndarray]:
    return random_flights([11, 12, 13, 14], 40.0, batch_seed=99)


def test_bins_are_means_over_sample_ages() -> None:
    rng = np.random.default_rng(0)
    u = rng.normal(size=(2, 300, N_CH))
    f = bin_features(u, 3)
    assert f.shape == (2, 3, N_CH, NB)
    t = 300 - 2  # the middle of the last three samples
    for j, (a, b) in enumerate(zip(EDGES[:-1], EDGES[1:])):
        want = u[:, t - b + 1 : t - a + 1].mean(axis=1)
        np.testing.assert_allclose(f[:, 1, :, j], want, atol=1e-12)
    with pytest.raises(ValueError):
        bin_features(u[:, : HISTORY - 1], 1)


def test_numpy_inference_equals_the_torch_network() -> None:
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    hidden = 16
    net = torch.nn.Sequential(torch.nn.Linear(N_CH * NB + 2 * N_CH, hidden), torch.nn.GELU(approximate="tanh"),
                              torch.nn.Linear(hidden, hidden), torch.nn.GELU(approximate="tanh"),
                              torch.nn.Linear(hidden, 1))
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    w = {}
    for j, layer in enumerate(lin, 1):
        w[f"w{j}"] = layer.weight.detach().numpy().T
        w[f"b{j}"] = layer.bias.detach().numpy()
    m = ResidualModel(w, {})
    rng = np.random.default_rng(1)
    feats = rng.uniform(0, 1, (5, N_CH, NB))
    missing = np.zeros(N_CH, bool)
    missing[4] = True
    got = m.predict_normalised(feats, missing)
    for c in range(N_CH):
        f = feats.copy()
        f[:, c] = 0.0
        f[:, 4] = 0.0
        flags = np.zeros((5, N_CH))
        flags[:, 4] = 1.0
        x = np.concatenate([f.reshape(5, -1), np.tile(np.eye(N_CH)[c], (5, 1)), flags], axis=1)
        want = net(torch.tensor(x, dtype=torch.float32)).detach().numpy()[:, 0]
        np.testing.assert_allclose(got[:, c], want, atol=2e-5)


def test_shipped_model_matches_its_card(model: ResidualModel) -> None:
    card = json.loads(DEFAULT_RESIDUAL.with_suffix(".json").read_text())
    assert card["edges"] == list(EDGES) and card["channels"] == list(NAMES)
    assert model.card["sha256"] == card["sha256"]


def test_stale_or_missing_model_names_the_file(tmp_path: Path) -> None:
    copy = tmp_path / "r.npz"
    shutil.copy(DEFAULT_RESIDUAL, copy)
    with pytest.raises(ModelError, match="card .*r.json.*not found"):
        ResidualModel.load(copy)
    shutil.copy(DEFAULT_RESIDUAL.with_suffix(".json"), copy.with_suffix(".json"))
    ResidualModel.load(copy)
    copy.write_bytes(copy.read_bytes()[:-10])
    with pytest.raises(ModelError, match=r"r\.npz: sha256 .* stale or corrupt"):
        ResidualModel.load(copy)
    with pytest.raises(ModelError, match="nope.npz: not found"):
        ResidualModel.load(tmp_path / "nope.npz")


def _means(model: ResidualModel, reading: np.ndarray, sigma: np.ndarray,
           missing: np.ndarray | None = None) -> np.ndarray:
    """1 s mean residuals (T', 9) of one flight, in noise sigmas."""
    r = model.residuals(reading[None], reading.shape[0] - HISTORY + 1, missing)[0] / (sigma / RANGE)
    cs = np.cumsum(r, axis=0)
    return (cs[100:] - cs[:-100]) / 100


def test_fault_free_flights_are_predicted_to_about_the_noise(model: ResidualModel, flights) -> None:
    readings, sigmas = flights
    for reading, sigma in zip(readings, sigmas):
        m = _means(model, reading, sigma)
        engine = np.abs(m[:, 1:])  # PLA (the lever) leads the engine and is not predicted in transients
        p99 = np.percentile(engine, 99, axis=0)
        assert p99.max() < 5.0 and np.median(p99) < 1.5, p99


@pytest.mark.parametrize("channel", ["NH", "T45", "P3", "T1", "P5"])
def test_a_bias_shows_on_its_own_residual_and_leaving_it_out_clears_the_others(
        model: ResidualModel, flights, channel: str) -> None:
    readings, sigmas = flights
    c = NAMES.index(channel)
    gone = np.zeros(N_CH, bool)
    gone[c] = True
    for reading, sigma in zip(readings, sigmas):
        biased = reading.copy()
        onset = int(20.0 / DT)
        biased[onset:, c] += 8 * sigma[c]
        after = slice(onset - HISTORY + 1 + 100, None)  # 1 s after the onset onwards
        m = _means(model, biased, sigma)[after]
        own = np.median(m[:, c])
        assert own > 5.0
        # the others' predictions move too (a biased P3 drags the inlet pressure P5 is predicted
        # from), but once the faulty channel is left out they agree again: that is what isolates it
        left_out = np.abs(np.delete(_means(model, biased, sigma, gone)[after], [0, c], axis=1)).max(axis=1)
        assert np.median(left_out) < 0.5 * own


def test_leaving_the_faulty_channel_out_clears_the_others(model: ResidualModel, flights) -> None:
    reading, sigma = flights[0][0].copy(), flights[1][0]
    c = NAMES.index("NL")
    reading[:, c] = 0.05 * RANGE[c]  # short circuit from the start
    near = _means(model, reading, sigma)
    missing = np.zeros(N_CH, bool)
    missing[c] = True
    out = _means(model, reading, sigma, missing)
    assert np.isnan(out[:, c]).all() or np.all(np.isfinite(out[:, c]))  # the target's own value is still there
    others = [k for k in range(1, N_CH) if k != c]
    assert np.abs(out[:, others]).mean() < 0.5 * np.abs(near[:, others]).mean()
    assert np.percentile(np.abs(out[:, others]), 99) < 3.0


def test_noise_sigma_ignores_steps_and_ramps() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(0, 0.5, 2000) + np.where(np.arange(2000) > 1000, 30.0, 0.0) + np.linspace(0, 20, 2000)
    assert noise_sigma(x) == pytest.approx(0.5, rel=0.1)


def test_monitor_finds_a_drift_hidden_in_an_engine_ramp() -> None:
    """A slow drift during lever ramps: the window alone looks like the engine; the residual does not."""
    from canmon.bus.codec import Codec
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor, MonitorConfig

    # the fault table's slowest drift, 2 % of R per second (at 1 %, half of it, 1.6 noise sigmas a
    # second here, the residual alone now finds it 1 s sooner but, growing under drift_growth, as a bias)
    fault = Fault("T45", FaultClass.drift, start_s=8.0, rate=DRIFT_RATE[0])
    readings, _ = random_flights([5], 20.0, batch_seed=3, faults=[fault])
    codec = Codec()
    ids, data = codec.encode_sensor_batch(readings[0])
    ts = 1000.0 + np.repeat(np.arange(readings.shape[1]), 3) * DT
    zeros = np.zeros(len(ids), bool)
    with Classifier.load() as clf:
        found = {}
        for use in (True, False):
            mon = Monitor(clf, codec, MonitorConfig(residual=use))
            mon.feed_arrays(ts, ids, data, np.full(len(ids), 8), zeros, zeros)
            found[use] = [(d.channel, d.health.name, round(d.time - 1000.0, 2)) for d in mon.detections]
    assert found[True] and found[True][0][:2] == ("T45", "drift"), found
    assert all(ch == "T45" for ch, _, _ in found[True]), found
    assert ("T45", "drift") not in [d[:2] for d in found[False]], found  # the CNN and the gate alone miss it


def test_hop_means_match_the_per_sample_residuals(model: ResidualModel, flights) -> None:
    reading, sigma = flights[0][0][:600], flights[1][0]
    h = np.stack([reading[a : a + HISTORY - 1 + 25] for a in (0, 100, 250)])
    full = model.residuals(h, 25).mean(axis=1)
    np.testing.assert_allclose(model.mean_residuals(h, 25, stride=1), full, atol=1e-6)
    z = (model.mean_residuals(h, 25) - full) / (sigma / RANGE)  # every 5th prediction only
    assert np.abs(z[:, 1:]).max() < 0.3, z  # a fraction of a noise sigma (PLA aside)


def test_card_tails_are_the_models_own_error_and_a_bad_table_names_the_card(
        model: ResidualModel, flights, tmp_path: Path) -> None:
    # the card's tails (p99.9 of the 1 s mean residual, units of R, 100 validation flights) hold on
    # other flights: the monitor divides them by the hop's noise sigma to know how far off the
    # model itself can be
    readings, _ = flights
    none = model.tail_r[0]
    assert model.tail_r.shape == (N_CH + 1, N_CH) and (none[1:] > 0).all()
    p5_out = np.zeros(N_CH, bool)
    p5_out[NAMES.index("P5")] = True
    for missing, tails in ((None, none), (p5_out, model.tail_r[1 + NAMES.index("P5")])):
        worst = []
        for reading in readings:
            r = model.residuals(reading[None], reading.shape[0] - HISTORY + 1, missing)[0]
            cs = np.cumsum(r, axis=0)
            worst.append(np.abs((cs[100:] - cs[:-100]) / 100).max(axis=0))
        engine = [NAMES.index(n) for n in ("NL", "NH", "T25", "P3", "T45", "T5")]
        assert (np.max(worst, axis=0)[engine] < 2.0 * tails[engine]).all(), (np.max(worst, axis=0), tails)
    # P3 leans on P5: without it, the card says (and the monitor allows) a larger error
    assert model.tail_r[1 + NAMES.index("P5"), NAMES.index("P3")] > 2 * none[NAMES.index("P3")]
    copy = tmp_path / "r.npz"
    shutil.copy(DEFAULT_RESIDUAL, copy)
    card = json.loads(DEFAULT_RESIDUAL.with_suffix(".json").read_text())
    card["validation"]["tails"]["mean1s_p999_R"] = card["validation"]["tails"]["mean1s_p999_R"][:3]
    copy.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match=r"r\.json: tails shape \(3, 9\)"):
        ResidualModel.load(copy)


def test_window_residuals_hold_each_prediction_over_its_step(model: ResidualModel, flights) -> None:
    reading, sigma = flights[0][0][:900], flights[1][0]
    h = np.stack([reading[a : a + HISTORY - 1 + 256] for a in (0, 130, 333)])
    every = model.residuals(h, 256)  # a prediction for every sample
    held = model.window_residuals(h, 256)  # the lever's own model: tests/test_lever.py
    assert held.shape == (3, 256, N_CH) and held.dtype == np.float32
    # at every STEP-th sample back from the last the prediction is that sample's own ...
    np.testing.assert_allclose(held[:, ::-STEP], every[:, ::-STEP], atol=1e-5)
    # ... and the samples before it take it too: in the cells of 4 samples the plane averages,
    # under a noise sigma off even in transients (the lever leads the engine: left aside)
    z = ((held - every) / (sigma / RANGE)).reshape(3, 64, 4, N_CH).mean(axis=2)
    assert np.abs(z[..., 1:]).max() < 1.0, np.abs(z).max(axis=(0, 1))
    assert np.median(np.abs(z[..., 1:])) < 0.05


def test_window_residuals_are_nan_where_the_history_is_short(model: ResidualModel, flights) -> None:
    reading = flights[0][0][:600]
    full = model.window_residuals(reading[None, -(HISTORY - 1 + 256) :], 256)[0]
    assert np.isfinite(full).all()
    # 300 samples: 45 of history before the window (the lever's own model: tests/test_lever.py)
    short = model.window_residuals(reading[None, -300:], 256)[0]
    known = np.isfinite(short).all(axis=1)
    first = int(np.argmax(known))
    assert first > 0 and (256 - first) % STEP == 0 and known[first:].all() and not known[:first].any()
    np.testing.assert_allclose(short[first:], full[first:], atol=1e-6)  # the same samples, the same history
    only = model.window_residuals(reading[None, -256:], 256)[0]  # the last sample alone has its history
    assert np.isnan(only[:-STEP]).all() and np.isfinite(only[-STEP:]).all()
    with pytest.raises(ValueError, match="at least 256 samples"):
        model.window_residuals(reading[None, :200], 256)


def test_one_channel_residuals_are_that_column_of_all_nine(model: ResidualModel, flights) -> None:
    # what the dataset computes (one channel of each history) is the monitor's column, to float32
    # rounding: with every channel in, with one left out, with a short history (NaN where it lacks)
    reading = flights[0][0][:900]
    h = np.stack([reading[a : a + HISTORY - 1 + 256] for a in (0, 130, 333, 380, 389)])
    ch = np.array([0, 3, 8, 3, 6])  # PLA (the lever's own model) among them
    for missing in (None, np.arange(N_CH) == 5):
        every = window_residuals(model, h, 256, missing)[np.arange(5), :, ch]
        one = channel_window_residuals(model, h, 256, ch, missing)
        assert one.shape == (5, 256) and one.dtype == np.float32 and np.isfinite(one).all()
        np.testing.assert_allclose(one, every, rtol=0, atol=1e-6)
        short = channel_window_residuals(model, reading[None, -300:], 256, np.array([1]), missing)[0]
        want = window_residuals(model, reading[None, -300:], 256, missing)[0, :, 1]
        assert np.array_equal(np.isnan(short), np.isnan(want)) and np.isnan(short).any()
        np.testing.assert_allclose(short, want, rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="channel: expected shape"):
        channel_window_residuals(model, h, 256, ch[:2])


def test_dataset_windows_carry_their_residual(model: ResidualModel) -> None:
    ds = simulate_windows(25, seed=31, residual_model=model)
    assert ds.residual is not None and ds.residual.shape == ds.x.shape
    # known everywhere, but the lever's where its model's NL or T1 had a fault that moves its level
    # (left out of the predictions, as the monitor leaves a latched channel out)
    lever = ds.channel == NAMES.index("PLA")
    assert np.isfinite(ds.residual[~lever]).all()
    assert np.isfinite(ds.residual[lever]).all(axis=1).mean() > 0.9
    sigma_r = ds.sigma / RANGE[ds.channel]
    # a bias shows on its own residual from its onset on: the offset over the noise is its SNR (the
    # lever's from the time the spool answers it, up to 1.8 s: by the window's end, with 1.5 s to go)
    for i in np.flatnonzero((ds.label == FaultClass.bias) & (ds.snr >= 5)):
        on = int(ds.onset[i])
        after = ds.residual[i, -30:] if lever[i] else ds.residual[i, on + 8 :]
        if lever[i] and on > 256 - 150:
            continue
        shift = abs(after.mean() - ds.residual[i, : on - 2].mean()) / sigma_r[i]
        assert shift > 0.5 * ds.snr[i], (i, shift, ds.snr[i])
    # a healthy channel's stays near the noise: well under any fault this size
    normal = ds.label == FaultClass.normal
    level = np.abs(ds.residual[normal, -64:].mean(axis=1)) / sigma_r[normal]
    assert np.nanmedian(level) < 2.0, np.nanpercentile(level, [50, 90])
    assert ds.subset(np.arange(3)).residual.shape == (3, 256)
    # and the datasets without a model (the paper's inputs need none) have none
    assert simulate_windows(2, seed=31).residual is None


@pytest.mark.parametrize("shape, axis", [((9, 255), 1), ((9, 256), 1), ((3, 101, 9), -2), ((4, 100, 9), 1), ((7,), 0)])
def test_noise_sigma_median_is_numpys(shape: tuple[int, ...], axis: int) -> None:
    """noise_sigma's median by partition gives np.median's values, NaN rows included."""
    rng = np.random.default_rng(5)
    for dtype in (np.float64, np.float32):
        d = np.abs(rng.standard_normal(shape)).astype(dtype)
        assert np.array_equal(median(d, axis), np.median(d, axis=axis))
        d.flat[3] = np.nan
        assert np.array_equal(median(d, axis), np.median(d, axis=axis), equal_nan=True)


def test_windows_left_one_out_carry_the_residual_of_a_monitor_with_a_channel_latched(model: ResidualModel) -> None:
    """leave_one_out: the same windows, each residual computed with another channel left out. The
    lever's needs NL and T1 (canmon.redundancy.lever): with one of the eight others left out at random, about a
    quarter of its windows have none; another channel's stays near the noise."""
    pla, p3 = NAMES.index("PLA"), NAMES.index("P3")
    kw = {"seed": 41, "residual_model": model, "classes": (FaultClass.normal,)}
    lever = simulate_windows(40, channels=(pla,), **kw)
    lever_out = simulate_windows(40, channels=(pla,), leave_one_out=True, **kw)
    np.testing.assert_array_equal(lever_out.x, lever.x)
    assert np.isfinite(lever.residual).all()
    blind = ~np.isfinite(lever_out.residual).any(axis=1)
    assert 4 <= blind.sum() <= 18, blind.sum()  # 40 x 2/8 = 10
    np.testing.assert_array_equal(lever_out.residual[~blind], lever.residual[~blind])  # its own model's
    other = simulate_windows(40, channels=(p3,), **kw)
    other_out = simulate_windows(40, channels=(p3,), leave_one_out=True, **kw)
    assert np.isfinite(other_out.residual).all()
    assert (np.abs(other_out.residual - other.residual).max(axis=1) > 0).mean() > 0.9
    level = np.abs(other_out.residual[:, -64:].mean(axis=1)) / (other_out.sigma / RANGE[p3])
    assert np.median(level) < 2.0, np.percentile(level, [50, 90])


def test_flight_windows_are_normal_windows_of_busier_flights_with_their_residuals(model: ResidualModel) -> None:
    """flight_windows: normal windows cut from fault-free flights as the campaign flies them (a lever
    move every 1-8 s): they move more than simulate_windows' normal windows (at most two moves a
    run; the median window's span 7.1-8.1 noise sigmas against 6.2 over seeds 5-7), and each
    carries the residual of its own samples (a window cut from one place with the residual of
    another would be tens of sigmas off in a transient)."""
    kw = {"window": 256, "seed": 5, "residual_model": model}
    flights = flight_windows(240, **kw)
    runs = simulate_windows(240, classes=(FaultClass.normal,), **kw)
    assert len(flights) == 240 and (flights.label == FaultClass.normal).all() and (flights.onset == -1).all()
    assert flights.x.shape == flights.residual.shape == flights.context.shape == (240, 256)
    np.testing.assert_array_equal(flight_windows(240, **kw).x, flights.x)  # its seed's

    def span(ds: Dataset) -> float:
        return float(np.median(np.ptp(ds.x, axis=1) / ds.sigma))

    assert span(flights) > 1.05 * span(runs), (span(flights), span(runs))
    level = np.abs(flights.residual[:, -64:].mean(axis=1)) / (flights.sigma / RANGE[flights.channel])
    assert np.isfinite(flights.residual).all() and np.median(level) < 1.0, np.percentile(level, [50, 90])


def test_flight_windows_can_take_only_windows_where_the_residual_model_is_off(model: ResidualModel) -> None:
    """min_residual_sigmas: windows whose residual over their last RESIDUAL_TAIL_S is that far off
    (candidates from whole flights' residuals, then each window's own, as the monitor computes it,
    decides), the hard normal windows where the evidence alone looks like a bias's."""
    hard = flight_windows(60, window=256, seed=3, residual_model=model, min_residual_sigmas=2.5)
    m = int(round(RESIDUAL_TAIL_S / DT))
    level = np.abs(hard.residual[:, -m:].mean(axis=1)) / (hard.sigma / RANGE[hard.channel])
    assert len(hard) == 60 and (hard.label == FaultClass.normal).all()
    assert level.min() >= 2.5 - 1e-6, np.sort(level)[:5]
    plain = flight_windows(60, window=256, seed=3, residual_model=model)
    plain_level = np.abs(plain.residual[:, -m:].mean(axis=1)) / (plain.sigma / RANGE[plain.channel])
    assert np.mean(plain_level >= 2.5) < 0.2  # drawn at random, few are
    with pytest.raises(ValueError, match="residual_model"):
        flight_windows(10, min_residual_sigmas=2.5)


def test_without_a_lever_model_the_plane_takes_the_residual_models_own_pla_column() -> None:
    from canmon.redundancy.lever import CONTROL_LAW

    model = ResidualModel.load()
    reading, _ = random_flights([3], 8.0, batch_seed=3)
    h = reading[:, -(HISTORY - 1 + 256):]
    own = model.window_residuals(h, 256)
    none = window_residuals(model, h, 256, lever=None)
    with_lever = window_residuals(model, h, 256, lever=CONTROL_LAW)
    np.testing.assert_array_equal(none, own)
    np.testing.assert_array_equal(with_lever[..., 1:], own[..., 1:])
    assert not np.allclose(with_lever[..., 0], own[..., 0], equal_nan=True)
    ch = np.array([0, 3])
    hh = np.repeat(h, 2, axis=0)
    np.testing.assert_allclose(channel_window_residuals(model, hh, 256, ch, lever=None),
                               own[[0, 0], :, ch], atol=1e-5)  # the one channel's net: float32 rounding
