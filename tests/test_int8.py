"""The shipped INT8 model: its card states what its graph quantizes, and the build's rule chose it."""

from __future__ import annotations

import json

import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("torch")

from canmon.paths import MODELS_DIR  # noqa: E402
from canmon.train import export as ex  # noqa: E402

INT8 = MODELS_DIR / "canmon-production-int8.onnx"


@pytest.fixture(scope="module")
def card() -> dict:
    return json.loads(INT8.with_suffix(".json").read_text())


def test_shipped_int8_card_agrees_with_its_graph(card) -> None:
    assert ex.check_quantization_card(card, INT8) == []
    g = card["quantization"]["graph"]
    assert g["ops"]["Conv"] == {"quantized": 4, "float": 0}
    assert all(c["float"] == 0 for c in g["ops"].values())
    assert g["weights"]["per_tensor"] == 0 and g["weights"]["per_channel"] == sum(
        c["quantized"] for c in g["ops"].values())
    assert g["initializer_elements"]["int8"] > 50 * g["initializer_elements"].get("float32", 0)


def test_shipped_int8_is_small_and_the_rule_chose_it(card) -> None:
    q = card["quantization"]
    assert INT8.stat().st_size == card["onnx"]["bytes"] <= ex.INT8_MAX_BYTES
    rows = q["candidates"]
    assert rows[0]["variant"] == "fp32" and [r["variant"] for r in rows[1:]] == [v.name for v in ex.INT8_VARIANTS]
    chosen = ex.choose_int8(rows)
    assert chosen is not None and chosen["variant"] == q["variant"] and q["rule"] == ex.INT8_RULE
    assert chosen["bytes"] == card["onnx"]["bytes"]
    assert card["metrics"]["agreement_with_fp32"] >= ex.INT8_MIN_AGREEMENT
