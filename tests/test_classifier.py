"""The shipped model and its card, and every way Classifier.load refuses a bad one (onnxruntime +
numpy only: no torch here)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from canmon.classifier import DEFAULT_MODEL, REQUIRED_CARD_KEYS, Classifier, card_path_for, check_model, graph_io
from canmon.errors import InputError, ModelError
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES
from canmon.sim.dataset import simulate_windows

SHIPPED_WINDOW = json.loads(card_path_for(DEFAULT_MODEL).read_text())["window"]


@pytest.fixture(scope="module")
def card() -> dict:
    return json.loads(card_path_for(DEFAULT_MODEL).read_text())


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """The shipped model and card copied into tmp_path."""
    dst = tmp_path / "model.onnx"
    shutil.copyfile(DEFAULT_MODEL, dst)
    shutil.copyfile(card_path_for(DEFAULT_MODEL), dst.with_suffix(".json"))
    return dst


def test_shipped_model_matches_its_card(card: dict) -> None:
    assert DEFAULT_MODEL.name == "canmon-production-int8.onnx"
    assert hashlib.sha256(DEFAULT_MODEL.read_bytes()).hexdigest() == card["onnx"]["sha256"]
    assert card["classes"] == list(CLASS_NAMES)
    assert card["window"] == 512 and card["sample_rate_hz"] == 100.0
    spec = FeatureSpec.from_dict(card["feature_spec"])
    assert spec.to_dict() == card["feature_spec"]
    assert card["input"]["shape"][1:] == list(spec.shape)
    assert DEFAULT_MODEL.stat().st_size <= 500 * 1024
    for key in ("data", "metrics", "tools", "quantization"):
        assert key in card
    assert spec.tail == 256  # 5.12 s windows, the CWT planes of their last 2.56 s
    with Classifier.load(expected_window=512) as clf:
        assert clf.window == 512 and clf.cwt_span == 256 and clf.classes == CLASS_NAMES and clf.spec == spec
        assert clf.card["onnx"]["sha256"] == card["onnx"]["sha256"]


def test_shipped_model_classifies_fresh_windows() -> None:
    ds = simulate_windows(60, window=SHIPPED_WINDOW, seed=4242)  # a seed no split of the build used
    keep = np.flatnonzero((ds.label == 0) | (ds.snr >= 5))
    ds = ds.subset(keep)
    with Classifier.load() as clf:
        cls, prob = clf.classify(ds.x, ds.channel)
    assert prob.shape == (len(ds), 7)
    np.testing.assert_allclose(prob.sum(1), 1.0, atol=1e-4)
    acc = (cls == ds.label).mean()
    per_class = [(cls[ds.label == c] == c).mean() for c in range(7)]
    assert acc >= 0.90, per_class
    assert min(per_class) >= 0.7, per_class


def test_missing_model_and_card(tmp_path: Path, copy: Path) -> None:
    with pytest.raises(ModelError, match="nothing.onnx.*not found"):
        Classifier.load(tmp_path / "nothing.onnx")
    copy.with_suffix(".json").unlink()
    with pytest.raises(ModelError, match=r"model\.json.*not found"):
        Classifier.load(copy)


def test_corrupt_model_names_the_file(copy: Path) -> None:
    copy.write_bytes(b"this is not an onnx model")
    with pytest.raises(ModelError, match=r"model\.onnx.*not a valid ONNX model"):
        Classifier.load(copy)


def test_stale_model_sha256_mismatch(copy: Path) -> None:
    card_file = copy.with_suffix(".json")
    c = json.loads(card_file.read_text())
    c["onnx"]["sha256"] = "0" * 64
    card_file.write_text(json.dumps(c))
    with pytest.raises(ModelError, match=r"model\.onnx.*sha256.*stale"):
        Classifier.load(copy)


@pytest.mark.parametrize("key", REQUIRED_CARD_KEYS)
def test_card_missing_key(copy: Path, key: str) -> None:
    card_file = copy.with_suffix(".json")
    c = json.loads(card_file.read_text())
    del c[key]
    card_file.write_text(json.dumps(c))
    with pytest.raises(ModelError, match=f"missing keys {key}"):
        Classifier.load(copy)


def test_card_not_json(copy: Path) -> None:
    copy.with_suffix(".json").write_text("{not json")
    with pytest.raises(ModelError, match="not readable JSON"):
        Classifier.load(copy)


def test_feature_spec_must_match_the_input_shape(copy: Path) -> None:
    card_file = copy.with_suffix(".json")
    c = json.loads(card_file.read_text())
    c["feature_spec"]["out_time"] //= 2  # any other size than the ONNX input's
    card_file.write_text(json.dumps(c))
    with pytest.raises(ModelError, match="input shape .* does not match the feature spec"):
        Classifier.load(copy)


def test_classes_must_be_canmons(copy: Path) -> None:
    card_file = copy.with_suffix(".json")
    c = json.loads(card_file.read_text())
    c["classes"] = list(reversed(c["classes"]))
    card_file.write_text(json.dumps(c))
    with pytest.raises(ModelError, match="classes"):
        Classifier.load(copy)


def test_expected_window_mismatch() -> None:
    other = 2 * SHIPPED_WINDOW
    with pytest.raises(ModelError, match=f"built for windows of {SHIPPED_WINDOW} samples, the caller uses {other}"):
        Classifier.load(expected_window=other)


@pytest.mark.parametrize("model", ["canmon-production-int8.onnx", "canmon-production-fp32.onnx"])
def test_the_graphs_inputs_and_outputs_read_from_the_file_are_onnxruntimes(model: str) -> None:
    import onnxruntime as ort

    data = (DEFAULT_MODEL.parent / model).read_bytes()
    session = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    assert graph_io(data) == ({i.name: list(i.shape) for i in session.get_inputs()},
                              {o.name: list(o.shape) for o in session.get_outputs()})


def test_check_model_gives_the_card_classifier_load_gives() -> None:
    with Classifier.load() as clf:
        assert check_model() == clf.card
    assert check_model(expected_window=SHIPPED_WINDOW) == clf.card


EDITS = {
    "stale sha256": lambda c: c["onnx"].update(sha256="0" * 64),
    "classes": lambda c: c.update(classes=list(reversed(c["classes"]))),
    "window": lambda c: c.update(window=c["window"] // 2),
    "sample rate": lambda c: c.update(sample_rate_hz=50.0),
    "input shape": lambda c: c["feature_spec"].update(out_time=c["feature_spec"]["out_time"] // 2),
    "input name": lambda c: c["input"].update(name="windows"),
    "output name": lambda c: c["output"].update(name="logits"),
    "missing key": lambda c: c.pop("onnx"),
    "bad feature spec": lambda c: c["feature_spec"].update(colour="jet"),
}


@pytest.mark.parametrize("edit", EDITS.values(), ids=EDITS.keys())
def test_check_model_refuses_what_classifier_load_refuses_in_its_words(copy: Path, edit) -> None:
    card_file = copy.with_suffix(".json")
    c = json.loads(card_file.read_text())
    edit(c)
    card_file.write_text(json.dumps(c))
    with pytest.raises(ModelError) as loaded:
        Classifier.load(copy)
    with pytest.raises(ModelError) as checked:
        check_model(copy)
    assert str(checked.value) == str(loaded.value)
    with pytest.raises(ModelError, match="the caller uses 3"):
        check_model(expected_window=3)


@pytest.mark.parametrize("data", [b"this is not an onnx model", b"", b"\x08\x07", b"\x3a\x05\x5a\x03\x0a\x01"],
                         ids=["text", "empty", "no graph", "truncated"])
def test_check_model_refuses_a_file_that_is_no_onnx_model(copy: Path, data: bytes) -> None:
    copy.write_bytes(data)
    with pytest.raises(ModelError, match=r"model\.onnx: not a valid ONNX model \("):
        check_model(copy)
    with pytest.raises(ValueError):
        graph_io(DEFAULT_MODEL.read_bytes()[:-7])  # cut short


def test_input_errors_name_the_row() -> None:
    ds = simulate_windows(1, window=SHIPPED_WINDOW, seed=9)
    x, ch = ds.x.astype(np.float64), ds.channel
    with Classifier.load() as clf:
        bad = x.copy()
        bad[3, 17] = np.nan
        with pytest.raises(InputError, match="row 3: .*NaN"):
            clf.classify(bad, ch)
        bad = x.copy()
        bad[5, 0], bad[2, 9] = -np.inf, np.inf
        with pytest.raises(InputError, match="row 2: .*inf"):
            clf.classify(bad, ch)
        with pytest.raises(InputError, match="row 0: window has 255 samples"):
            clf.classify(x[:, :255], ch)
        rows = [x[0], x[1], x[2][:100]]
        with pytest.raises(InputError, match=r"row 2: window has shape \(100,\)"):
            clf.classify(rows, ch[:3])
        bad_ch = ch.copy()
        bad_ch[4] = 9
        with pytest.raises(InputError, match="row 4: unknown channel index 9"):
            clf.classify(x, bad_ch)
        with pytest.raises(InputError, match="one per window"):
            clf.classify(x, ch[:2])
        assert clf.classify(x[:0], ch[:0])[1].shape == (0, 7)


def test_context_manager_and_idempotent_close() -> None:
    clf = Classifier.load()
    with clf as c:
        assert not c.closed
    assert clf.closed
    clf.close()  # again: nothing happens
    with pytest.raises(ModelError, match="closed"):
        clf.classify(np.zeros((1, SHIPPED_WINDOW)), np.zeros(1, int))
