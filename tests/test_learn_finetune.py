"""canmon learn's CNN part: windows cut from recordings with faults injected (canmon.learn.windows),
the shipped CNN back from its ONNX file, a fine-tune and its export into a bundle (canmon.train.finetune)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from canmon.bundle import load_bundle, write_manifest  # noqa: E402
from canmon.channels import NAMES, RANGE  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.features import FeatureSpec  # noqa: E402
from canmon.health import CLASS_NAMES, FaultClass  # noqa: E402
from canmon.learn.windows import RECORDED_SEED, recorded_windows  # noqa: E402
from canmon.redundancy.lever import LEVER_RESIDUAL  # noqa: E402
from canmon.redundancy.planes import channel_window_residuals, window_residuals  # noqa: E402
from canmon.redundancy.residual import HISTORY, STEP, ResidualModel  # noqa: E402
from canmon.sim.simulation import random_flights  # noqa: E402
from canmon.train import export as ex  # noqa: E402
from canmon.train.data import features  # noqa: E402
from canmon.train.finetune import (  # noqa: E402
    LOGITS_ATOL,
    LOGITS_RTOL,
    SHIPPED_FP32,
    export_bundle_cnn,
    finetune,
    fresh_net,
    onnx_logits,
    shipped_net,
    shipped_variant,
)
from canmon.train.fit import predict_logits  # noqa: E402

W = 512
SPAN = HISTORY - 1 + W
PER_CLASS = 30
ONSETS = (0.10, 0.75)


@pytest.fixture(scope="module")
def model() -> ResidualModel:
    return ResidualModel.load()


@pytest.fixture(scope="module")
def spec() -> FeatureSpec:
    return FeatureSpec.from_dict(json.loads(SHIPPED_FP32.with_suffix(".json").read_text())["feature_spec"])


@pytest.fixture(scope="module")
def recordings() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Three healthy turbofan flights of 20 s, a segment too short for a window, and one without T45."""
    reading, sigma = random_flights([11, 12, 13, 14], 20.0, 5, engine="turbofan")
    segs = [reading[0], reading[1], reading[2], reading[3][: SPAN - 1], reading[3].copy()]
    segs[4][:, NAMES.index("T45")] = np.nan
    return segs, [sigma[0], sigma[1], sigma[2], sigma[3], sigma[3]]


@pytest.fixture(scope="module")
def windows(recordings, model):
    segs, sigmas = recordings
    calls: list[np.ndarray] = []

    def fn(h: np.ndarray) -> np.ndarray:
        calls.append(h.copy())
        missing = ~np.isfinite(h[0, 0])
        return window_residuals(model, h, W, missing if missing.any() else None)

    ds = recorded_windows(segs, sigmas, PER_CLASS, W, np.random.default_rng(3), fn, onset_range=ONSETS)
    return ds, calls


def test_recorded_windows_are_balanced_with_onsets_and_snrs(windows) -> None:
    ds, _ = windows
    assert len(ds) == 7 * PER_CLASS and ds.window == W and ds.seed == RECORDED_SEED
    assert np.bincount(ds.label, minlength=7).tolist() == [PER_CLASS] * 7
    fault = ds.label != FaultClass.normal
    assert (ds.onset[~fault] == -1).all() and (ds.snr[~fault] == 0).all()
    assert (ds.onset[fault] >= int(ONSETS[0] * W)).all() and (ds.onset[fault] <= int(ONSETS[1] * W)).all()
    assert (ds.snr[fault] > 0).all()
    assert ds.residual is not None and ds.residual.shape == (len(ds), W) and np.isfinite(ds.residual).all()
    assert ds.context is not None and ds.context.shape == (len(ds), W)
    assert len(np.unique(ds.channel)) > 4  # windows of many channels


def _start(ds, k: int, segs: list[np.ndarray]) -> int:
    """Where window k begins in its segment: the first place whose samples before the fault are its own."""
    seg, c = segs[int(ds.run[k])], int(ds.channel[k])
    n_clean = W if ds.onset[k] < 0 else int(ds.onset[k])
    rows = np.lib.stride_tricks.sliding_window_view(seg[:, c].astype(np.float32), W)
    starts = np.flatnonzero((rows[:, :n_clean] == ds.x[k, :n_clean]).all(axis=1))
    assert len(starts), k
    return int(starts[0])


def test_recorded_windows_lie_inside_their_segments(windows, recordings) -> None:
    ds, _ = windows
    segs, sigmas = recordings
    assert 3 not in ds.run  # the segment shorter than HISTORY - 1 + W gives none
    assert not ((ds.run == 4) & (ds.channel == NAMES.index("T45"))).any()  # nor a channel it lacks
    for k in range(len(ds)):
        assert ds.sigma[k] == np.float32(sigmas[int(ds.run[k])][int(ds.channel[k])])
        start = _start(ds, k, segs)
        assert HISTORY - 1 <= start and start + W <= len(segs[int(ds.run[k])]), k


def test_the_residual_is_the_faulty_historys(windows, recordings, model) -> None:
    ds, calls = windows
    segs, _ = recordings
    assert all(c.shape[1:] == (SPAN, 9) for c in calls)
    # the histories of one call share their absent channels; the segment without T45 makes calls of its own
    assert all((np.isfinite(c[:, 0]) == np.isfinite(c[0, 0])).all() for c in calls)
    assert sum(not np.isfinite(c[0, 0]).all() for c in calls) >= 1
    # a bias moves its own channel's residual by its offset, from its onset (no prediction reads its own channel)
    bias = np.flatnonzero((ds.label == FaultClass.bias) & (ds.channel != NAMES.index("PLA")))[:6]
    assert len(bias) >= 3
    for k in bias.tolist():
        seg, c, on = segs[int(ds.run[k])], int(ds.channel[k]), int(ds.onset[k])
        start = _start(ds, k, segs)
        clean = seg[None, start - HISTORY + 1 : start + W]
        missing = ~np.isfinite(clean[0, 0])
        healthy = window_residuals(model, clean, W, missing if missing.any() else None)[0, :, c]
        shift = ds.residual[k] - healthy
        size = ds.snr[k] * ds.sigma[k] / RANGE[c]
        np.testing.assert_allclose(shift[:on], 0.0, atol=1e-5)
        np.testing.assert_allclose(np.abs(shift[on:]), size, rtol=1e-3, atol=1e-5)
        assert len(np.unique(np.sign(shift[on:]))) == 1


def test_channel_residual_fn_gives_the_same_windows(recordings, model) -> None:
    segs, sigmas = recordings[0][:3], recordings[1][:3]
    a = recorded_windows(segs, sigmas, 4, W, np.random.default_rng(8), lambda h: window_residuals(model, h, W))
    b = recorded_windows(segs, sigmas, 4, W, np.random.default_rng(8), None,
                         channel_residual_fn=lambda h, c: channel_window_residuals(model, h, W, c))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.label, b.label)
    np.testing.assert_allclose(a.residual, b.residual, atol=1e-5)


def test_recorded_windows_refuse_what_they_cannot_use(recordings) -> None:
    segs, sigmas = recordings
    with pytest.raises(ValueError, match="needs 767 samples"):
        recorded_windows([segs[3]], [sigmas[3]], 2, W, np.random.default_rng(0), lambda h: h[:, -W:])
    gap = segs[0].copy()
    gap[100:200, 2] = np.nan
    with pytest.raises(ValueError, match="channel NL is NaN in 100 of"):
        recorded_windows([gap], [sigmas[0]], 2, W, np.random.default_rng(0), lambda h: h[:, -W:])
    with pytest.raises(ValueError, match="noise sigma"):
        recorded_windows([segs[0]], [np.zeros(9)], 2, W, np.random.default_rng(0), lambda h: h[:, -W:])


def test_shipped_net_computes_the_fp32_files_logits(windows, spec) -> None:
    ds, _ = windows
    x = features(ds, spec)
    net = shipped_net()
    np.testing.assert_allclose(predict_logits(net, x), onnx_logits(SHIPPED_FP32, x), atol=LOGITS_ATOL,
                               rtol=LOGITS_RTOL)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):  # an identity: the Conv before it carries the folded weights
            assert m.weight.detach().eq(1).all() and m.bias.detach().eq(0).all() and m.running_mean.eq(0).all()


def test_a_finetune_exports_a_model_the_monitor_loads(windows, spec, model, tmp_path) -> None:
    ds, _ = windows
    train, val = ds.subset(np.flatnonzero(ds.run != 1)), ds.subset(np.flatnonzero(ds.run == 1))
    net = shipped_net()
    bn_before = [m.running_var.clone() for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    net, history = finetune(net, train, val, spec, epochs=1, lr=1e-4, seed=0, progress=False, batch_size=32)
    assert len(history["val_acc"]) == 1 and history["best_epoch"] in (-1, 0)
    bn_after = [m.running_var for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert all(torch.equal(a, b) for a, b in zip(bn_before, bn_after))  # frozen
    card = {**model.card, "file": "learned-residual.npz"}
    int8 = export_bundle_cnn(net, spec, train, tmp_path, name="learned", residual_card=card,
                             lever_kind=LEVER_RESIDUAL, val=val, training={"from": "shipped"})
    assert int8 == tmp_path / "learned-int8.onnx" and (tmp_path / "learned-fp32.onnx").is_file()
    written = json.loads(int8.with_suffix(".json").read_text())
    assert written["residual"] == {"file": "learned-residual.npz", "sha256": model.card["sha256"], "step": STEP,
                                   "lever": LEVER_RESIDUAL}
    assert written["quantization"]["variant"] == shipped_variant().name
    assert written["quantization"]["op_types"] == ["Conv", "Gemm", "MatMul"]
    assert ex.check_quantization_card(written, int8) == []  # the card says what the graph quantizes
    assert written["training"]["net"]["widths"] == [16, 32, 64, 128] and written["training"]["from"] == "shipped"
    assert set(written["metrics"]["per_class"]) == set(CLASS_NAMES)
    assert "b9_ms" in written["metrics"]["latency_one_thread_features_included"]
    with Classifier.load(int8, expected_window=W) as clf:
        cls, prob = clf.classify(val.x, val.channel, residual=val.residual)
    assert cls.shape == (len(val),) and np.allclose(prob.sum(1), 1, atol=1e-4)
    # a bundle of it and the residual model it names passes the bundle's checks (the parts fit each other)
    assert model.path is not None
    shutil.copyfile(model.path, tmp_path / "learned-residual.npz")
    shutil.copyfile(model.path.with_suffix(".json"), tmp_path / "learned-residual.json")
    write_manifest(tmp_path, name="learned", engine="turbofan (simulated)", parts={
        "cnn": {"file": int8.name, "card": int8.with_suffix(".json").name},
        "residual": {"file": "learned-residual.npz", "card": "learned-residual.json"},
        "lever": {"kind": LEVER_RESIDUAL}})
    assert load_bundle(tmp_path).cnn == int8
    # the exported fp32 file rebuilds the fine-tuned net
    again = shipped_net(tmp_path / "learned-fp32.onnx")
    x = features(val, spec)
    np.testing.assert_allclose(predict_logits(again, x), predict_logits(net, x), atol=LOGITS_ATOL, rtol=LOGITS_RTOL)


def test_fresh_net_trains_its_batchnorms(windows, spec) -> None:
    ds, _ = windows
    net = fresh_net(seed=1)
    before = [m.running_mean.clone() for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    net, history = finetune(net, ds, ds.subset(np.arange(20)), spec, epochs=1, lr=3e-3, seed=0, progress=False,
                            batch_size=64, freeze_bn=False)
    after = [m.running_mean for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(history["val_acc"]) == 1
    assert not torch.equal(before[0], after[0])
