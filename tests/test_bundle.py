"""Model bundles: the shipped one in models/ loads; a bundle incomplete, of another format version, with
a stale file or with parts that do not fit each other is refused naming the part; the monitor's commands
take --model DIR, the bundle's thresholds and the user's flags beside them."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from canmon.bundle import FORMAT_VERSION, MANIFEST, load_bundle, refresh_manifest, sha256_of
from canmon.channels import NAMES
from canmon.classifier import DEFAULT_MODEL
from canmon.cli import build_parser, main
from canmon.cli._monitor_args import build_monitor
from canmon.errors import ModelError
from canmon.paths import MODELS_DIR

SHIPPED = MODELS_DIR


@pytest.fixture
def bundle(tmp_path: Path) -> Path:
    """A copy of the shipped bundle, to break."""
    out = tmp_path / "bundle"
    out.mkdir()
    for name in ("bundle.json", "canmon-production-int8.onnx", "canmon-production-int8.json",
                 "canmon-residual.npz", "canmon-residual.json", "validation.json"):
        shutil.copyfile(SHIPPED / name, out / name)
    return out


def edit_manifest(bundle: Path, change) -> None:  # noqa: ANN001
    m = json.loads((bundle / MANIFEST).read_text())
    change(m)
    (bundle / MANIFEST).write_text(json.dumps(m))


def test_the_shipped_bundle_loads_with_every_part() -> None:
    b = load_bundle()
    assert b.path == SHIPPED and b.cnn == DEFAULT_MODEL and b.residual == SHIPPED / "canmon-residual.npz"
    assert b.lever == {"kind": "canmon.lever/1"} and b.not_available == ()
    assert set(b.channels) == set(NAMES) and b.validation is not None and b.thresholds == {}
    card = json.loads(b.cnn_card.read_text())
    assert card["residual"]["sha256"] == sha256_of(b.residual)  # the parts fit each other


def test_a_copy_loads_and_replays_like_the_shipped_bundle(bundle: Path, tmp_path: Path) -> None:
    log = tmp_path / "flight.log"
    assert main(["emulate", "--fast", "--duration", "8", "--seed", "4", "--log", str(log), "-q"]) == 0
    outs = []
    for model in ([], ["--model", str(bundle)], ["--model", str(DEFAULT_MODEL)]):
        out = tmp_path / f"flags{len(outs)}.log"
        assert main(["replay", str(log), "--output", str(out), *model]) == 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] == outs[2] and len(outs[0]) > 0


@pytest.mark.parametrize(("breakage", "message"), [
    (lambda b: (b / MANIFEST).unlink(), "no bundle.json in this folder"),
    (lambda b: edit_manifest(b, lambda m: m.update(format_version=FORMAT_VERSION + 1)),
     f"format version {FORMAT_VERSION + 1}; this canmon reads version {FORMAT_VERSION}"),
    (lambda b: edit_manifest(b, lambda m: m.update(format="something else")), "is not a canmon bundle manifest"),
    (lambda b: edit_manifest(b, lambda m: m["parts"].pop("cnn")), "part 'cnn' is missing"),
    (lambda b: (b / "canmon-residual.npz").unlink(), "part 'residual': file canmon-residual.npz not found"),
    (lambda b: (b / "canmon-production-int8.json").unlink(), "part 'cnn': card canmon-production-int8.json"),
    (lambda b: edit_manifest(b, lambda m: m["parts"]["cnn"].update(sha256="0" * 64)),
     "part 'cnn': canmon-production-int8.onnx has sha256"),
    (lambda b: edit_manifest(b, lambda m: m["parts"].pop("residual")), "the bundle has no 'residual' part"),
    (lambda b: edit_manifest(b, lambda m: m["parts"].update(lever={"kind": "someone.else/9"})),
     "part 'lever': kind 'someone.else/9'"),
    (lambda b: edit_manifest(b, lambda m: m["parts"].update(extra={"file": "x"})), "unknown parts extra"),
    (lambda b: edit_manifest(b, lambda m: m["channels"].update(P5="sometimes")), "'channels' must give each"),
    (lambda b: edit_manifest(b, lambda m: m["parts"]["cnn"].update(file="../elsewhere.onnx")),
     "must be a name inside the bundle"),
])
def test_a_broken_bundle_is_refused_naming_the_part(bundle: Path, breakage, message: str) -> None:  # noqa: ANN001
    breakage(bundle)
    with pytest.raises(ModelError) as e:
        from canmon.cli._model import resolve_model

        resolve_model(bundle)
    assert message in str(e.value) and str(bundle) in str(e.value)


def test_parts_that_do_not_fit_each_other_are_refused(bundle: Path) -> None:
    # another residual model, its file and manifest consistent, but not the one the CNN was trained on
    with np.load(bundle / "canmon-residual.npz") as z:
        weights = {k: z[k] for k in z.files}
    weights["b3"] = weights["b3"] + 0.01
    np.savez(bundle / "canmon-residual.npz", **weights)
    refresh_manifest(bundle)
    with pytest.raises(ModelError, match="the parts do not fit each other"):
        load_bundle(bundle)


def test_thresholds_come_from_the_bundle_and_the_users_flags_beside_them(bundle: Path) -> None:
    (bundle / "thresholds.json").write_text(json.dumps({"confirm_bias_step": 3, "residual_sigmas": 3.5}))
    edit_manifest(bundle, lambda m: m["parts"].update(thresholds={"file": "thresholds.json"}))
    refresh_manifest(bundle)
    parse = build_parser().parse_args
    m = build_monitor(parse(["replay", "x.log", "--model", str(bundle)]))
    assert (m.config.confirm, m.config.thresholds.confirm_bias_step, m.config.thresholds.residual_sigmas) == (2, 3, 3.5)
    m = build_monitor(parse(["replay", "x.log", "--model", str(bundle), "--confirm", "3"]))
    assert (m.config.confirm, m.config.thresholds.confirm_bias_step, m.config.thresholds.residual_sigmas) == (3, 3, 3.5)
    # a bundle sets thresholds, never what is the user's (MonitorConfig's own fields), nor what does not exist
    for wrong in ("confirm", "confirm_everything"):
        (bundle / "thresholds.json").write_text(json.dumps({wrong: 1}))
        refresh_manifest(bundle)
        with pytest.raises(ModelError, match=f"unknown settings {wrong} "):
            load_bundle(bundle)


def test_the_cli_names_the_broken_part_without_a_traceback(bundle: Path, tmp_path: Path, capsys) -> None:
    (bundle / "canmon-residual.npz").write_bytes(b"not weights")
    assert main(["info", "--model", str(bundle)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("canmon info: error: model bundle") and "part 'residual'" in err
    assert "Traceback" not in err
    assert main(["info", "--model", str(tmp_path / "nothing-here")]) == 1
    assert "not found" in capsys.readouterr().err


def test_classify_takes_a_bundle(bundle: Path, tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(0)
    x = 50.0 + rng.standard_normal((3, 512))
    np.savez(tmp_path / "w.npz", x=x, channel=np.array(["NL", "NL", "P3"]))
    outs = []
    for model in (str(bundle), str(DEFAULT_MODEL)):
        assert main(["classify", str(tmp_path / "w.npz"), "--model", model]) == 0
        outs.append(capsys.readouterr().out)
    assert outs[0] == outs[1] and len(outs[0].splitlines()) == 3
