"""The residual model's training as a library (canmon.train.residual): on equal-length flights it gives
what tools/build/build_residual.py gave before it was a script over it, it takes segments of any length
and channels absent from the recordings, and ``fit_residual_model`` writes a model that loads and
leaves its absent channels out of every prediction.

``tests/files/residual_head.npz`` holds what build_residual's own ``rows``, ``train`` and
``validation`` gave before the move (commit 4f412e5), on three 6 s turboshaft flights
(``random_flights([501, 502, 503], 6.0, 77)`` as float32): ``rows(reading, sigma, 60, 0.5, 0.5,
default_rng(5))`` -> X, Y, C, S; ``train(X, Y, 16, 2, 3)`` -> weights_*; ``validation`` of those
weights (an empty card) -> validation (JSON). The flights are stored, not flown again, so that the
comparison does not hang on the simulator.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from canmon.channels import LO, NAMES, RANGE
from canmon.errors import ModelError
from canmon.redundancy.residual import EDGES, HISTORY, ResidualModel, bin_features
from canmon.sim.simulation import random_flights
from canmon.train import residual as tr
from canmon.train.residual import fit_residual_model, residual_card, train_mlp, training_rows, validation

FILES = Path(__file__).parent / "files"
N_CH = len(NAMES)
NB = len(EDGES) - 1
P5 = NAMES.index("P5")


@pytest.fixture(scope="module")
def head() -> dict[str, np.ndarray]:
    with np.load(FILES / "residual_head.npz") as z:
        return {k: z[k] for k in z.files}


def _weights(head: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k.removeprefix("weights_"): v for k, v in head.items() if k.startswith("weights_")}


@pytest.fixture(scope="module")
def flights() -> tuple[np.ndarray, np.ndarray]:
    """Four fault-free 9 s flights."""
    r, s = random_flights([601, 602, 603, 604], 9.0, 78)
    return r.astype(np.float32), s.astype(np.float32)


@pytest.fixture(scope="module")
def p5_absent(flights, tmp_path_factory: pytest.TempPathFactory) -> ResidualModel:
    """A small model fit with P5 absent from the recordings (its readings NaN there)."""
    reading, sigma = flights
    segs = [reading[0], reading[1, :700], reading[2, :500]]
    for s in segs:
        s[:, P5] = np.nan
    sig = sigma[:3].copy()
    sig[:, P5] = np.nan
    absent = np.zeros(N_CH, bool)
    absent[P5] = True
    val = reading[3].copy()
    val[:, P5] = np.nan
    return fit_residual_model(segs, sig, [val], sigma[3:], out_dir=tmp_path_factory.mktemp("res"), rows=3000,
                              epochs=1, hidden=16, absent=absent, progress=False)


def test_rows_are_the_old_scripts_on_equal_length_flights(head) -> None:
    X, Y, C, S = training_rows(list(head["reading"]), head["sigma"], 3 * 60, 0.5, 0.5, np.random.default_rng(5))
    for got, key in ((X, "X"), (Y, "Y"), (C, "C"), (S, "S")):
        assert got.dtype == head[key].dtype, key
        np.testing.assert_array_equal(got, head[key], err_msg=key)


def test_train_mlp_is_the_old_scripts_train(head, capsys: pytest.CaptureFixture[str]) -> None:
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    w = train_mlp(head["X"], head["Y"], 16, 2, 3, progress=False, threads=1)
    assert torch.get_num_threads() == threads  # restored
    assert capsys.readouterr().err == ""  # no bar
    want = _weights(head)
    assert set(w) == set(want)
    for k in want:
        assert w[k].shape == want[k].shape and w[k].dtype == np.float32
        # equal here, bit for bit, at 2 threads; other CPUs' float32 kernels may differ in the last bits
        np.testing.assert_allclose(w[k], want[k], rtol=0, atol=1e-6, err_msg=k)
    again = train_mlp(head["X"], head["Y"], 16, 2, 3, progress=False, threads=1)
    assert all(np.array_equal(again[k], w[k]) for k in w)


def _close_validation(got: dict, want: dict) -> None:
    """Equal to the rounding (the model's float32 kernels may differ in the last bits between CPUs)."""
    for n in NAMES:
        for k, v in want["per_channel_sigmas"][n].items():
            assert got["per_channel_sigmas"][n][k] == pytest.approx(v, abs=1.01e-3), (n, k)
    assert got["tails"]["left_out"] == want["tails"]["left_out"]
    for row_g, row_w in zip(got["tails"]["mean1s_p999_R"], want["tails"]["mean1s_p999_R"], strict=True):
        for g, w in zip(row_g, row_w, strict=True):
            assert (g is None) == (w is None)
            if w is not None:
                assert g == pytest.approx(w, abs=1.01e-6)


def test_validation_is_the_old_scripts_on_equal_length_flights(head) -> None:
    got = validation(ResidualModel(_weights(head), {}), list(head["reading"]), head["sigma"])
    want = json.loads(str(head["validation"]))
    assert list(got) == list(want) == ["per_channel_sigmas", "tails"]
    _close_validation(got, want)


def test_rows_spread_over_segments_of_any_length(flights) -> None:
    reading, sigma = flights
    segs = [reading[0, :300], reading[1], reading[2, :HISTORY]]  # usable samples 45, 645, 1
    counts = tr._row_counts([len(s) for s in segs], 1000)
    assert list(counts) == [65, 933, 2]  # 65.1, 933.4, 1.4: the largest remainder gets the one left
    assert list(tr._row_counts([900] * 4, 2000)) == [500] * 4
    # each segment's rows are its own: the same as one call per segment with the rng carried on
    X, Y, C, S = training_rows(segs, sigma[:3], 1000, 0.15, 0.3, np.random.default_rng(2))
    rng = np.random.default_rng(2)
    parts = [training_rows([s], sigma[i : i + 1], int(n), 0.15, 0.3, rng) for i, (s, n) in enumerate(zip(segs, counts))]
    for got, want in zip((X, Y, C, S), (np.concatenate(p) for p in zip(*parts)), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(S, sigma[np.repeat(np.arange(3), counts), C] / RANGE[C])
    # uncorrupted, a row is one sample t >= HISTORY - 1 of its segment: the target's reading at t, the
    # other channels' bins at t
    X, Y, C, _ = training_rows(segs, sigma[:3], 1000, 0.0, 0.0, np.random.default_rng(4))
    for i in (0, 64, 65, 500, 997, 998, 999):
        seg = segs[0 if i < 65 else 1 if i < 998 else 2]
        u = (seg.astype(np.float64) - LO) / RANGE
        t = np.arange(HISTORY - 1, len(u))
        feats = bin_features(u[None], 0, at=t)[0]
        feats[:, C[i]] = 0.0
        same_bins = np.abs(feats.reshape(len(t), -1) - X[i, : N_CH * NB]).max(axis=1) < 1e-6
        hit = same_bins & (u[t, C[i]].astype(np.float32) == Y[i])
        assert hit.any(), i
    with pytest.raises(ValueError, match="segment 1: 200 samples"):
        training_rows([segs[0], reading[0, :200]], sigma[:2], 10, 0.1, 0.1, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"sigmas: expected shape \(3, 9\)"):
        training_rows(segs, sigma[:2], 10, 0.1, 0.1, np.random.default_rng(0))


def test_rows_never_use_an_absent_channel(flights) -> None:
    reading, sigma = flights
    segs = [reading[0].copy(), reading[1, :600].copy()]
    for s in segs:
        s[:, P5] = np.nan  # not in the recordings
    absent = np.zeros(N_CH, bool)
    absent[P5] = True
    X, Y, C, S = training_rows(segs, sigma[:2], 4000, 0.5, 0.5, np.random.default_rng(3), absent=absent)
    assert np.isfinite(X).all() and np.isfinite(Y).all() and np.isfinite(S).all()
    assert P5 not in set(C.tolist()) and set(C.tolist()) == set(range(N_CH)) - {P5}
    bins = X[:, : N_CH * NB].reshape(-1, N_CH, NB)
    assert (bins[:, P5] == 0).all()  # never corrupted (an offset or rail would show), always left out
    flags = X[:, N_CH * NB + N_CH :]
    assert (flags[:, P5] == 1).all()
    other = np.delete(flags, P5, axis=1).sum(axis=1)
    assert other.max() == 1 and 0.4 < other.mean() < 0.6  # one more left out, in about half the rows
    assert (flags[np.arange(len(C)), C] == 0).all()  # never the target
    with pytest.raises(ValueError, match=r"segment 0: P5 not finite throughout"):
        training_rows(segs, sigma[:2], 10, 0.1, 0.1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least 2 present"):
        training_rows(segs, sigma[:2], 10, 0.1, 0.1, np.random.default_rng(0), absent=~np.eye(N_CH, dtype=bool)[0])


def test_validation_keeps_means_within_segments_and_pieces_long_ones(head, flights, monkeypatch) -> None:
    model = ResidualModel(_weights(head), {})
    reading, sigma = flights
    segs = [reading[0], reading[1, :500], reading[2, :HISTORY + 50]]  # the last has no 1 s mean: counts for none
    got = validation(model, segs, sigma[:3])
    # by hand: the |1 s means| of each segment's residuals, concatenated
    means = []
    for s in segs[:2]:
        r = model.residuals(s[None].astype(np.float64), len(s) - HISTORY + 1)[0]
        cs = np.cumsum(r, axis=0)
        means.append(np.abs((cs[100:] - cs[:-100]) / 100))
    p = np.percentile(np.concatenate(means), 99.9, axis=0)
    assert got["tails"]["mean1s_p999_R"][0] == [round(float(v), 6) for v in p]
    # a segment longer than the validation's piece is computed in pieces, to the same numbers
    monkeypatch.setattr(tr, "_VAL_CHUNK", 97)
    _close_validation(validation(model, segs, sigma[:3]), got)
    with pytest.raises(ValueError, match="no segment of more than 355 samples"):
        validation(model, segs[2:], sigma[2:3])


def test_a_model_fit_with_p5_absent_never_reads_p5(p5_absent: ResidualModel, flights) -> None:
    model = p5_absent
    assert model.absent.tolist() == [n == "P5" for n in NAMES]
    assert ResidualModel.load().absent.sum() == 0  # the shipped model: none
    reading, _ = flights
    h = np.stack([reading[3, :600], reading[0, 100:700]]).astype(np.float64)
    other = h.copy()
    other[..., P5] = np.random.default_rng(0).uniform(LO[P5], LO[P5] + RANGE[P5], other.shape[:2])
    nan = h.copy()
    nan[..., P5] = np.nan
    keep = np.arange(N_CH) != P5
    f = bin_features((h - LO) / RANGE, 50)
    f_other = bin_features((other - LO) / RANGE, 50)
    np.testing.assert_array_equal(model.predict_normalised(f), model.predict_normalised(f_other))
    ch = np.array([1, 5])
    np.testing.assert_array_equal(model.predict_channel(f, ch), model.predict_channel(f_other, ch))
    for hh in (other, nan):
        for call in (lambda x: model.residuals(x, 50), lambda x: model.mean_residuals(x, 50)[:, None],
                     lambda x: model.window_residuals(x, 256)):
            np.testing.assert_array_equal(call(hh)[..., keep], call(h)[..., keep])
        np.testing.assert_array_equal(model.channel_window_residuals(hh, 256, ch),
                                      model.channel_window_residuals(h, 256, ch))
    # as if flagged missing, with another channel left out too
    gone = np.zeros(N_CH, bool)
    gone[2] = True
    np.testing.assert_array_equal(model.residuals(nan, 50, gone), model.residuals(h, 50, gone | ~keep))
    # a model without absent channels reads P5
    plain = ResidualModel({k: model.w[k] for k in model.w}, {})
    assert not np.array_equal(plain.predict_normalised(f), plain.predict_normalised(f_other))


def test_the_card_records_the_data_and_the_absent_channels(p5_absent: ResidualModel) -> None:
    model = p5_absent
    assert model.path is not None and model.path.name == "canmon-residual.npz"
    card = json.loads(model.path.with_suffix(".json").read_text())
    assert card == model.card
    assert card["format"] == "canmon-residual-card" and card["channels"] == list(NAMES)
    assert card["edges"] == list(EDGES) and card["hidden"] == [16, 16] and card["activation"] == "gelu_tanh"
    assert card["absent"] == ["P5"]
    assert card["training"] == {"segments": 3, "hours": round((900 + 700 + 500) / 100 / 3600, 3), "rows": 3000,
                                "epochs": 1, "hidden": 16, "corrupt": 0.15, "missing": 0.3, "seed": 1,
                                "threads": 1}
    val = card["validation"]
    assert val["segments"] == 1 and val["hours"] == 0.003 and isinstance(card["build_s"], float)
    tails = val["tails"]["mean1s_p999_R"]
    assert all(row[P5] is None for row in tails)
    assert tails[1 + P5] == tails[0]  # P5 left out too: what "none" leaves out
    assert all(v is not None and v > 0 for c, v in enumerate(tails[0]) if c != P5)
    assert val["per_channel_sigmas"]["P5"] is None and val["per_channel_sigmas"]["NL"]["rms"] > 0
    assert model.tail[P5] == 0 and model.tail_r[:, P5].max() == 0 and model.tail_r[0, 2] > 0


def test_residual_card_fields(tmp_path: Path, head) -> None:
    w = _weights(head)
    npz = tmp_path / "m.npz"
    np.savez(npz, **w)
    card = residual_card(w, npz, {"flights": 3}, {"flights": 1}, command="x", build_s=1.234,
                         created_utc="2026-01-01T00:00:00Z")
    assert list(card) == ["format", "format_version", "channels", "edges", "hidden", "activation", "sha256",
                          "created_utc", "training", "validation", "command", "build_s"]
    assert card["build_s"] == 1.2 and card["hidden"] == [16, 16]
    npz.with_suffix(".json").write_text(json.dumps(card))
    assert ResidualModel.load(npz).absent.sum() == 0
    card["absent"] = ["P6"]
    npz.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match=r"m\.json: absent channel 'P6' is not one of PLA, T1"):
        ResidualModel.load(npz)
