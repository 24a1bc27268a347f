"""Training, export and quantization with real parts: a tiny production model end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from canmon.classifier import Classifier  # noqa: E402
from canmon.features import FeatureSpec, feature_spec  # noqa: E402
from canmon.health import CLASS_NAMES  # noqa: E402
from canmon.redundancy.residual import ResidualModel  # noqa: E402
from canmon.sim.dataset import simulate_windows  # noqa: E402
from canmon.train import export as ex  # noqa: E402
from canmon.train.data import Splits, features  # noqa: E402
from canmon.train.fit import TrainConfig, fit, load_checkpoint, lr_at, predict_logits, save_checkpoint  # noqa: E402
from canmon.train.metrics import Scores  # noqa: E402
from canmon.train.nets import NetConfig, PaperCNN, RBFNet, build_net, fit_rbf, n_params  # noqa: E402


@pytest.fixture(scope="module")
def tiny() -> tuple:
    torch.set_num_threads(2)
    model = ResidualModel.load()
    train = simulate_windows(12, seed=101, residual_model=model)
    val = simulate_windows(4, seed=102, residual_model=model)
    cfg = TrainConfig.preset("production", epochs=2, batch_size=32, progress=False)
    return cfg, fit(cfg, Splits(train, val, val)), train, val


def test_tiny_production_model_exports_and_classifies(tiny, tmp_path) -> None:
    cfg, result, train, val = tiny
    assert len(result.history["val_acc"]) >= 1
    fp32 = ex.export_onnx(result.net, result.spec, tmp_path / "m-fp32.onnx")
    assert not (tmp_path / "m-fp32.onnx.data").exists()  # one file, no external data
    # the head's two products read constant halves of its weights: no shape ops run every call
    ops = {n.op_type for n in onnx.load(str(fp32)).graph.node}
    assert not ops & {"Shape", "Gather", "Slice", "Unsqueeze"}, ops
    x = features(val, result.spec)
    expected = torch.softmax(torch.from_numpy(predict_logits(result.net, x)), 1).numpy()
    int8 = ex.quantize_int8(fp32, tmp_path / "m-int8.onnx", features(train, result.spec))
    for path in (fp32, int8):
        card = ex.make_card(
            path, result.spec, name=path.stem, quantization={}, training={}, data={}, metrics={}
        )
        ex.write_card(card, path.with_suffix(".json"))
    with Classifier.load(fp32, expected_window=256) as clf:
        assert clf.needs_residual
        cls, prob = clf.classify(val.x, val.channel, residual=val.residual)
        np.testing.assert_allclose(prob, expected, atol=1e-4)  # ONNX fp32 == torch
        assert clf.classes == CLASS_NAMES
    with Classifier.load(int8) as clf:
        cls8, prob8 = clf.classify(val.x, val.channel, residual=val.residual)
    for c, p in ((cls, prob), (cls8, prob8)):
        assert c.shape == (len(val),) and p.shape == (len(val), 7)
        assert ((c >= 0) & (c < 7)).all()
        np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-5)
    # the dynamic batch axis: a single window works too
    with Classifier.load(int8) as clf:
        assert clf.classify(val.x[:1], val.channel[:1])[1].shape == (1, 7)


def _weights_of(path) -> tuple[dict[str, int], int]:
    """The Conv/Gemm/MatMul node counts of an fp32 file and its weight elements (their input 1)."""
    m = onnx.load(str(path))
    inits = {t.name: t for t in m.graph.initializer}
    counts = {op: sum(n.op_type == op for n in m.graph.node) for op in ex.QUANTIZED_OPS}
    elements = sum(int(np.prod(inits[n.input[1]].dims)) for n in m.graph.node
                   if n.op_type in ex.QUANTIZED_OPS and n.input[1] in inits)
    return counts, elements


@pytest.mark.parametrize("variant", [ex.Int8Variant("QDQ", "uint8"), ex.Int8Variant("QOperator", "int8")],
                         ids=lambda v: v.name)
def test_int8_quantizes_every_weighted_op_and_its_card_says_so(tiny, tmp_path, variant) -> None:
    _, result, train, val = tiny
    fp32 = ex.export_onnx(result.net, result.spec, tmp_path / "m-fp32.onnx")
    int8 = ex.quantize_int8(fp32, tmp_path / "m-int8.onnx", features(train, result.spec), variant)
    counts, weight_elements = _weights_of(fp32)
    assert counts["Conv"] == 4 and counts["Gemm"] + counts["MatMul"] >= 1
    q = ex.quantization_card(int8, variant, "the tiny set")
    g = q["graph"]
    assert {op: c["quantized"] for op, c in g["ops"].items()} == counts  # every one of them, none float
    assert all(c["float"] == 0 for c in g["ops"].values())
    assert q["op_types"] == [op for op in ex.QUANTIZED_OPS if counts[op]]
    assert g["weights"] == {"per_channel": sum(counts.values()), "per_tensor": 0, "types": ["int8"]}
    assert q["per_channel"] and q["activations"] == variant.activations
    assert g["initializer_elements"]["int8"] >= weight_elements  # the weights, stored as int8
    assert g["initializer_elements"].get("float32", 0) < weight_elements / 20  # scales and the like
    if variant.format == "QDQ":
        assert g["nodes"]["QuantizeLinear"] >= 1 and not {"QLinearConv", "QGemm"} & set(g["nodes"])
    else:
        assert g["nodes"]["QLinearConv"] == 4
    card = {"quantization": q}
    assert ex.check_quantization_card(card, int8) == []
    # the check fails where card and graph disagree: the fp32 file, the old head-only claim, other types
    assert any("left float" in p for p in ex.check_quantization_card(card, fp32))
    assert ex.check_quantization_card({"quantization": {**q, "op_types": ["MatMul"]}}, int8)
    other = "int8" if variant.activations == "uint8" else "uint8"
    assert ex.check_quantization_card({"quantization": {**q, "activations": other}}, int8)
    assert ex.check_quantization_card({"quantization": {**q, "format": "QOperator" if variant.format == "QDQ"
                                                        else "QDQ"}}, int8)
    # the monitor loads it, and its classes mostly agree with fp32's even for a barely trained net
    x = features(val, result.spec)
    p32, p8 = (ex.run_onnx(ex.session(p), x) for p in (fp32, int8))
    assert np.abs(p32 - p8).max() < 0.5


def test_checkpoint_carries_the_config_that_rebuilds_the_model(tiny, tmp_path) -> None:
    cfg, result, _, val = tiny
    save_checkpoint(tmp_path / "m.pt", result, cfg, {"note": "test"})
    net, spec, ck = load_checkpoint(tmp_path / "m.pt")
    assert spec == result.spec and ck["train_config"]["model"] == "production"
    x = features(val, spec)
    np.testing.assert_allclose(predict_logits(net, x), predict_logits(result.net, x), atol=1e-6)


def test_training_withholds_the_residual_of_some_windows(tiny) -> None:
    _, result, train, _ = tiny
    spec = result.spec
    known = spec.planes.index("residual_known")
    full = features(train, spec)
    # known, but the lever's where its model's NL or T1 had a fault that moves its level (left out)
    has = np.isfinite(train.residual).all(axis=1)
    assert (full[has, known] == 1.0).all() and (full[~has, known] == 0.0).all()
    assert (train.channel[~has] == 0).all()
    some = features(train, spec, drop_residual=0.5, seed=3)[has]
    full = full[has]
    frac = some[:, known].mean(axis=(1, 2))  # per window: the share of its time cells known
    assert 0.3 < (frac < 1.0).mean() < 0.7  # about half withheld ...
    assert (frac == 0.0).any() and ((frac > 0.0) & (frac < 1.0)).any()  # ... wholly, or its first part
    cells = some[:, known, 0]
    assert (np.diff(cells, axis=1) >= 0).all()  # never known before unknown: a missing start, as after a gap
    np.testing.assert_array_equal(some[frac == 1.0], full[frac == 1.0])
    np.testing.assert_array_equal(some, features(train, spec, drop_residual=0.5, seed=3)[has])  # seeded


def test_training_is_deterministic() -> None:
    model = ResidualModel.load()
    train = simulate_windows(5, seed=7, residual_model=model)
    val = simulate_windows(2, seed=8, residual_model=model)
    cfg = TrainConfig.preset("production", epochs=1, batch_size=16, progress=False)
    a = fit(cfg, Splits(train, val, val))
    seen: list[tuple[int, dict[str, torch.Tensor]]] = []
    b = fit(cfg, Splits(train, val, val),
            on_epoch=lambda e, net: seen.append((e, {k: v.clone() for k, v in net.state_dict().items()})))
    for (ka, va), (_, vb) in zip(a.net.state_dict().items(), b.net.state_dict().items()):
        assert torch.equal(va, vb), ka  # and a study's look at every epoch changes nothing
    assert [e for e, _ in seen] == [0] and all(torch.equal(seen[0][1][k], v) for k, v in b.net.state_dict().items())


def test_paper_net_is_table_3() -> None:
    spec = feature_spec("paper")
    net = PaperCNN(NetConfig("paper", *spec.shape))
    assert spec.shape == (3, 224, 224)
    assert (net.c1.out_channels, net.c1.kernel_size, net.c2.out_channels, net.c2.kernel_size) == (
        6,
        (5, 5),
        16,
        (5, 5),
    )
    assert net.f1.in_features == 16 * 53 * 53 == 44944
    assert (net.f1.out_features, net.f2.out_features, net.f3.out_features) == (120, 84, 7)
    assert 5.3e6 < n_params(net) < 5.5e6
    assert net(torch.zeros(2, 3, 224, 224)).shape == (2, 7)
    assert TrainConfig.preset("paper").lr == 4e-5


def test_rbf_network_fits_separable_data() -> None:
    rng = np.random.default_rng(0)
    y = np.repeat(np.arange(7), 20)
    x = (rng.normal(size=(140, 1, 8, 8)) * 0.3 + y[:, None, None, None]).astype(np.float32)
    net = build_net(NetConfig("rbf", 1, 8, 8, pool=(4, 4), n_centres=14))
    assert isinstance(net, RBFNet)
    fit_rbf(net, torch.from_numpy(x), y)
    pred = predict_logits(net, x).argmax(1)
    assert (pred == y).mean() > 0.95


def test_cosine_schedule_warms_up_and_decays() -> None:
    cfg = TrainConfig(lr=1.0)
    assert lr_at(0, 100, 10, cfg) == pytest.approx(0.1)
    assert lr_at(10, 100, 10, cfg) == pytest.approx(1.0)
    assert lr_at(100, 100, 10, cfg) == pytest.approx(0.01)


def test_scores_per_class_snr_and_prf() -> None:
    y = np.array([0, 0, 1, 1, 5, 5])
    pred = np.array([0, 5, 1, 1, 5, 0])
    snr = np.array([0, 0, 12.0, 3.0, 1.0, 7.0])
    s = Scores("t", y, pred, snr)
    pc = s.per_class()
    assert pc[0] == 0.5 and pc[1] == 1.0 and pc[5] == 0.5 and np.isnan(pc[2])
    table = s.snr_table()
    assert table[5, 0] == 1.0 and table[5, 2] == 0.0 and table[1, 3] == 1.0
    p, r, f = s.prf()
    assert p[0] == 0.5 and r[0] == 0.5 and f[1] == 1.0
    assert s.confusion().sum() == 6


def test_card_round_trips_feature_spec(tiny, tmp_path) -> None:
    _, result, _, _ = tiny
    path = ex.export_onnx(result.net, result.spec, tmp_path / "m.onnx")
    card = ex.make_card(path, result.spec, name="m", quantization={}, training={}, data={}, metrics={})
    card = json.loads(json.dumps(card))
    assert FeatureSpec.from_dict(card["feature_spec"]) == result.spec
    assert card["onnx"]["sha256"] == ex.sha256(path) and card["onnx"]["opset"] == ex.OPSET


def test_canmon_train_cli_writes_a_loadable_model(tmp_path, capsys) -> None:
    from canmon.cli import main

    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--model",
                "production",
                "--per-class",
                "6",
                "--epochs",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    assert "best validation accuracy" in capsys.readouterr().out
    for name in (
        "production.pt",
        "production-fp32.onnx",
        "production-fp32.json",
        "production-int8.onnx",
        "production-int8.json",
        "training-production.png",
    ):
        assert (out / name).is_file(), name
    ds = simulate_windows(1, seed=3)
    f = tmp_path / "w.npz"
    from canmon.channels import NAMES

    np.savez(f, x=ds.x, channel=np.array([NAMES[c] for c in ds.channel]))
    assert main(["classify", str(f), "--model", str(out / "production-int8.onnx")]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(ds) and set(lines) <= set(CLASS_NAMES)


def test_a_checkpoint_trained_on_other_windows_is_trained_again(tiny, tmp_path, capsys) -> None:
    from canmon.train.evaluate import EvalConfig, trained

    _, _, train, val = tiny
    cfg = EvalConfig(models_dir=tmp_path, progress=False)
    path = trained("rbf", cfg, Splits(train, val, val))
    first = path.stat().st_mtime_ns
    assert trained("rbf", cfg, Splits(train, val, val)) == path and path.stat().st_mtime_ns == first  # kept
    assert "training it again" not in capsys.readouterr().out
    other = train.subset(np.arange(len(train) - 1))  # one window fewer: not the windows it learnt
    trained("rbf", cfg, Splits(other, val, val))
    assert "trained on other windows" in capsys.readouterr().out and path.stat().st_mtime_ns != first


def test_normal_offset_moves_only_the_doubtful_normal_calls_and_goes_into_the_last_bias(tiny, tmp_path) -> None:
    """choose_normal_offset: the smallest offset with the best worst class on the target's windows
    (normal: all, faults: SNR >= 5), fewest errors breaking ties; add_to_class_logit shifts the
    exported model's normal logit by exactly that much."""
    from canmon.train.calibrate import add_to_class_logit, choose_normal_offset, target_accuracies

    label = np.array([0, 0, 0, 0, 4, 4, 5, 5])
    snr = np.array([0, 0, 0, 0, 9, 9, 9, 1.0])
    logits = np.zeros((8, 7))
    logits[np.arange(8), label] = 5.0
    logits[2, 5] = 5.6  # a doubtful normal window called drift: 0.6 behind
    logits[3, 4] = 6.1  # a surer one, 1.1 behind
    logits[5, 0] = 4.1  # a bias window whose normal logit is 0.9 behind: called normal from offset 1.0 on
    logits[7, 0] = 6.0  # a faint drift (SNR 1) called normal: outside the target whatever the offset
    offset, rows = choose_normal_offset(logits, label, snr)
    assert offset == 0.75  # the only one with 3 of 4 normal windows right and both biases
    assert [r["errors"] for r in rows] == [2, 2, 2, 1, 2, 1, 1, 1, 1]
    assert [r["worst"] for r in rows][2:5] == [0.5, 0.75, 0.5]
    np.testing.assert_allclose(target_accuracies(logits, label, snr, 0.75)[[0, 4, 5]], [0.75, 1.0, 1.0])
    assert choose_normal_offset(logits[[0, 1, 4, 6]], label[[0, 1, 4, 6]], snr[[0, 1, 4, 6]])[0] == 0.0

    cfg, result, train, val = tiny
    x = features(val, result.spec)
    before = predict_logits(result.net, x)
    add_to_class_logit(result.net, 0, 0.5)
    try:
        np.testing.assert_allclose(predict_logits(result.net, x) - before, np.eye(7)[[0] * len(x)] * 0.5, atol=1e-5)
    finally:
        add_to_class_logit(result.net, 0, -0.5)


def test_evaluate_notes_name_the_paper_models_largest_confusions() -> None:
    from canmon.train.evaluate import Entry, notes

    rng = np.random.default_rng(3)
    y = np.repeat(np.arange(7), 20)
    paper_pred = y.copy()
    paper_pred[y == 4] = 0  # every bias called normal
    entries = []
    for name, pred in (("paper", paper_pred), ("production INT8", np.where(rng.random(len(y)) < 0.05, 0, y))):
        s = Scores(name, y, pred, np.full(len(y), 10.0))
        entries.append(Entry(name, s, s, {"b1": 0.1, "b9": 0.5}))
    text = notes(entries)
    assert any(line.startswith("Why the paper's LeNet") and "bias -> normal 20" in line for line in text), text
    assert len(notes(entries[1:])) == len(text) - 1  # no paper model: no such line
