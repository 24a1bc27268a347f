"""``canmon classify`` and ``canmon info``: golden output through canmon.cli.main, and errors that
name the row."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from canmon.channels import NAMES
from canmon.classifier import DEFAULT_MODEL, Classifier, card_path_for
from canmon.cli import main
from canmon.health import CLASS_NAMES
from canmon.redundancy.residual import ResidualModel
from canmon.sim.dataset import simulate_windows

SHIPPED_WINDOW = json.loads(card_path_for(DEFAULT_MODEL).read_text())["window"]


@pytest.fixture(scope="module")
def windows() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two clear windows of each class (high SNR), in physical units with channel names."""
    ds = simulate_windows(12, window=SHIPPED_WINDOW, seed=777)
    idx = np.concatenate(
        [np.flatnonzero((ds.label == c) & ((ds.snr >= 20) | (c == 0)))[:2] for c in range(7)]
    )
    names = np.array([NAMES[c] for c in ds.channel[idx]])
    return ds.x[idx], names, ds.label[idx]


def _write(path: Path, x: np.ndarray, channel: np.ndarray) -> Path:
    np.savez(path, x=x, channel=channel)
    return path


def test_classify_golden_output(tmp_path: Path, capsys, windows) -> None:
    x, names, label = windows
    f = _write(tmp_path / "w.npz", x, names)
    assert main(["classify", str(f)]) == 0
    lines = capsys.readouterr().out.splitlines()
    with Classifier.load() as clf:
        cls, _ = clf.classify(x, np.array([NAMES.index(n) for n in names]))
    assert lines == [CLASS_NAMES[k] for k in cls]  # one class name per window, in order
    assert all(line in CLASS_NAMES for line in lines)
    assert np.mean([line == CLASS_NAMES[y] for line, y in zip(lines, label)]) >= 0.85


def test_classify_takes_the_windows_residual(tmp_path: Path, capsys) -> None:
    ds = simulate_windows(40, window=SHIPPED_WINDOW, seed=778, residual_model=ResidualModel.load())
    names = np.array([NAMES[c] for c in ds.channel])
    f = tmp_path / "r.npz"
    np.savez(f, x=ds.x, channel=names, residual=ds.residual)
    assert main(["classify", str(f)]) == 0
    with_residual = capsys.readouterr().out.splitlines()
    with Classifier.load() as clf:
        assert clf.needs_residual  # the shipped model has the residual planes
        cls, _ = clf.classify(ds.x, ds.channel, residual=ds.residual)
        alone, _ = clf.classify(ds.x, ds.channel)
    assert with_residual == [CLASS_NAMES[k] for k in cls]
    right = np.mean([line == CLASS_NAMES[y] for line, y in zip(with_residual, ds.label)])
    assert right >= 0.9 and right >= (alone == ds.label).mean()  # the residual helps, never hurts here
    np.savez(f, x=ds.x, channel=names, residual=ds.residual[:, :100])
    assert main(["classify", str(f)]) == 1
    assert f"residual has shape (280, 100): expected (280, {SHIPPED_WINDOW}), like x" in capsys.readouterr().err


def test_classify_with_another_model_and_probabilities(tmp_path: Path, capsys, windows) -> None:
    x, names, _ = windows
    other = tmp_path / "other.onnx"
    shutil.copyfile(DEFAULT_MODEL, other)
    shutil.copyfile(card_path_for(DEFAULT_MODEL), other.with_suffix(".json"))
    f = _write(tmp_path / "w.npz", x[:3], names[:3])
    assert main(["classify", str(f), "--model", str(other), "--probabilities"]) == 0
    header, *rows = capsys.readouterr().out.splitlines()
    assert header.split() == ["class", *CLASS_NAMES]  # the columns named, in the model's order
    assert len(rows) == 3
    for line in rows:
        name, *probs = line.split()
        assert name in CLASS_NAMES and len(probs) == 7
        assert abs(sum(map(float, probs)) - 1.0) < 1e-3


@pytest.mark.parametrize(
    "case, message",
    [
        ("nan", "row 2: window contains NaN"),
        ("length", f"row 0: window has 200 samples, the model expects {SHIPPED_WINDOW}"),
        ("channel", "row 1: unknown channel 'XYZ'"),
        ("missing", "missing array"),
    ],
)
def test_classify_errors_name_the_row(tmp_path: Path, capsys, windows, case: str, message: str) -> None:
    x, names, _ = windows
    x, names = x[:4].copy(), names[:4].copy().astype("<U8")
    if case == "nan":
        x[2, 5] = np.nan
    elif case == "length":
        x = x[:, :200]
    elif case == "channel":
        names[1] = "XYZ"
    f = tmp_path / "bad.npz"
    if case == "missing":
        np.savez(f, x=x)
    else:
        _write(f, x, names)
    assert main(["classify", str(f)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("canmon classify: error:") and message in err


def test_classify_missing_model(tmp_path: Path, capsys, windows) -> None:
    x, names, _ = windows
    f = _write(tmp_path / "w.npz", x, names)
    assert main(["classify", str(f), "--model", str(tmp_path / "gone.onnx")]) == 1
    assert "gone.onnx: not found" in capsys.readouterr().err


def test_info_json_prints_the_bundle_and_the_card(capsys) -> None:
    assert main(["info", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    card = out["card"]
    assert card == json.loads(card_path_for(DEFAULT_MODEL).read_text())
    assert card["classes"] == list(CLASS_NAMES) and card["window"] == SHIPPED_WINDOW
    assert out["bundle"] == json.loads((DEFAULT_MODEL.parent / "bundle.json").read_text())


def test_info_summarises_the_shipped_bundle(capsys) -> None:
    assert main(["info"]) == 0
    text = capsys.readouterr().out
    rate = 100
    assert f"window      {SHIPPED_WINDOW} samples ({SHIPPED_WINDOW / rate:g} s at {rate} Hz)" in text
    assert "classes (" + ", ".join(CLASS_NAMES) + ")" in text
    assert "canmon-residual.npz" in text and "all nine monitored" in text


def test_info_summarises_a_bare_cnn_with_its_residual_model_and_training(capsys) -> None:
    assert main(["info", "--model", str(DEFAULT_MODEL)]) == 0
    text = capsys.readouterr().out
    card = json.loads(card_path_for(DEFAULT_MODEL).read_text())
    assert "(a bare CNN, not a bundle)" in text and "quantized   QDQ" in text
    assert f"residual    {card['residual']['file']} (step {card['residual']['step']}), as trained" in text
    assert f"trained     on {card['data']['train']['windows']} labelled windows" in text
    assert "{" not in text and len(text.splitlines()) < 12  # a summary: the card whole only with --json


def test_info_refuses_a_stale_model(tmp_path: Path, capsys) -> None:
    other = tmp_path / "m.onnx"
    shutil.copyfile(DEFAULT_MODEL, other)
    c = json.loads(card_path_for(DEFAULT_MODEL).read_text())
    c["onnx"]["sha256"] = "f" * 64
    other.with_suffix(".json").write_text(json.dumps(c))
    assert main(["info", "--model", str(other)]) == 1
    assert "stale" in capsys.readouterr().err


def test_dataset_command_records_the_residuals(tmp_path: Path, capsys) -> None:
    from canmon.sim.dataset import Dataset

    out = tmp_path / "d.npz"
    assert main(["dataset", str(out), "--per-class", "2", "--seed", "5"]) == 0
    assert "with their residuals" in capsys.readouterr().out
    ds = Dataset.load(out)
    assert len(ds) == 14 and ds.residual is not None and ds.residual.shape == ds.x.shape
    assert main(["dataset", str(out), "--per-class", "2", "--seed", "5", "--no-residual"]) == 0
    alone = Dataset.load(out)
    assert alone.residual is None
    np.testing.assert_array_equal(alone.x, ds.x)  # the same windows either way


def test_canmon_dataset_then_canmon_classify(tmp_path: Path, capsys) -> None:
    # the project's own tools chain: the dataset's windows are the shipped model's length and its
    # channel indices are read as channels
    f = tmp_path / "d.npz"
    assert main(["dataset", str(f), "--per-class", "2", "--seed", "3"]) == 0
    with np.load(f) as z:
        assert z["x"].shape[1] == SHIPPED_WINDOW and np.issubdtype(z["channel"].dtype, np.integer)
    capsys.readouterr()
    assert main(["classify", str(f)]) == 0
    assert len([line for line in capsys.readouterr().out.splitlines() if line.strip()]) >= 2 * len(CLASS_NAMES)


def test_classify_refuses_a_channel_index_out_of_range(tmp_path: Path, capsys, windows) -> None:
    x, _, _ = windows
    f = tmp_path / "bad.npz"
    np.savez(f, x=x[:3], channel=np.array([0, 9, 2], np.int8))
    assert main(["classify", str(f)]) == 1
    assert "row 1: unknown channel 9" in capsys.readouterr().err
