"""The shipped classifier: an ONNX model plus its JSON model card (onnxruntime + numpy, no torch).

The card (same stem as the model, ``.json``) says what the model expects: classes in order,
window length, sample rate, the feature recipe (``FeatureSpec.to_dict()``), tensor names and
the ONNX file's sha256. :meth:`Classifier.load` checks all of it against the file and the
running code, so a stale, corrupt or mismatched model fails at start-up with a
:class:`ModelError` naming the file, never later with wrong flags. :func:`check_model` makes the same
checks without onnxruntime, reading the graph's inputs and outputs from the file (``canmon info``);
onnxruntime is imported by :meth:`Classifier.load` alone.

    with Classifier.load(expected_window=256) as clf:
        cls, prob = clf.classify(windows, channel_idx)   # (n,), (n, 7)
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from canmon.channels import HI, LO, NAMES, SAMPLE_RATE_HZ
from canmon.errors import CanmonError, InputError, ModelError
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES
from canmon.paths import MODELS_DIR

if TYPE_CHECKING:
    import onnxruntime as ort

__all__ = ["DEFAULT_MODEL", "MODELS_DIR", "REQUIRED_CARD_KEYS", "Classifier", "card_path_for", "check_model",
           "graph_io", "read_card"]

DEFAULT_MODEL = MODELS_DIR / "canmon-production-int8.onnx"
REQUIRED_CARD_KEYS = ("classes", "window", "sample_rate_hz", "feature_spec", "input", "output", "onnx")


def card_path_for(model_path: str | Path) -> Path:
    """The card next to a model: same stem, ``.json``."""
    return Path(model_path).with_suffix(".json")


def read_card(model_path: str | Path) -> dict[str, Any]:
    """The checked card of a model file (its keys; not the model against it: :meth:`Classifier.load`)."""
    return Classifier._read_card(card_path_for(model_path))


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


Shape = list[int | str | None]  # a tensor's dimensions as onnxruntime gives them: int, a symbolic name, or unknown


def check_model(model_path: str | Path | None = None, card_path: str | Path | None = None, *,
                expected_window: int | None = None) -> dict[str, Any]:
    """The card of a model file (default: the shipped model) after the checks :meth:`Classifier.load`
    makes, in the same order and with the same errors, without starting onnxruntime: the graph's
    inputs and outputs are read from the ONNX file itself (:func:`graph_io`)."""
    path, cpath, card, data = _read(model_path, card_path)
    try:
        inputs, outputs = graph_io(data)
    except ValueError as e:
        raise ModelError(f"model file {path}: not a valid ONNX model ({e})") from None
    _checked(path, cpath, card, data, inputs, outputs, expected_window)
    return card


def _read(model_path: str | Path | None, card_path: str | Path | None) -> tuple[Path, Path, dict[str, Any], bytes]:
    path = Path(model_path) if model_path is not None else DEFAULT_MODEL
    cpath = Path(card_path) if card_path is not None else card_path_for(path)
    if not path.is_file():
        raise ModelError(f"model file {path}: not found")
    if not cpath.is_file():
        raise ModelError(f"model card {cpath} (for {path.name}): not found")
    card = Classifier._read_card(cpath)
    return path, cpath, card, path.read_bytes()


def _checked(path: Path, cpath: Path, card: dict[str, Any], data: bytes, inputs: dict[str, Shape],
             outputs: dict[str, Shape], expected_window: int | None) -> FeatureSpec:
    """The card against the file's sha256, the running code and the graph's inputs and outputs; its
    feature spec."""
    want = card["onnx"].get("sha256") if isinstance(card["onnx"], dict) else None
    got = _sha256(data)
    if want != got:
        raise ModelError(
            f"model file {path}: sha256 {got[:12]}... does not match its card {cpath.name} "
            f"({str(want)[:12]}...): the model or the card is stale"
        )
    try:
        spec = FeatureSpec.from_dict(card["feature_spec"])
    except CanmonError as e:
        raise ModelError(f"model card {cpath}: bad feature_spec: {e}") from None
    classes, window = list(card["classes"]), int(card["window"])
    input_name, output_name = card["input"]["name"], card["output"]["name"]
    if classes != list(CLASS_NAMES):
        raise ModelError(f"model card {cpath}: classes {classes} differ from canmon's {list(CLASS_NAMES)}")
    if window != spec.window:
        raise ModelError(f"model card {cpath}: window {window} differs from its feature spec's {spec.window}")
    if float(card["sample_rate_hz"]) != SAMPLE_RATE_HZ:
        raise ModelError(
            f"model card {cpath}: sample rate {card['sample_rate_hz']} Hz, canmon samples at {SAMPLE_RATE_HZ} Hz"
        )
    if expected_window is not None and int(expected_window) != window:
        raise ModelError(f"model {path}: built for windows of {window} samples, the caller uses {expected_window}")
    if input_name not in inputs:
        raise ModelError(f"model file {path}: no input {input_name!r} (has {sorted(inputs)})")
    if output_name not in outputs:
        raise ModelError(f"model file {path}: no output {output_name!r} (has {sorted(outputs)})")
    shape = inputs[input_name]
    if len(shape) != 4 or [int(s) if isinstance(s, int) else -1 for s in shape[1:]] != list(spec.shape):
        raise ModelError(
            f"model file {path}: input shape {shape} does not match the feature spec "
            f"(batch, {', '.join(map(str, spec.shape))})"
        )
    oshape = outputs[output_name]
    if len(oshape) != 2 or oshape[1] != len(CLASS_NAMES):
        raise ModelError(f"model file {path}: output shape {oshape}, expected (batch, {len(CLASS_NAMES)})")
    return spec


# ---- the graph's inputs and outputs, read from the ONNX file's protobuf encoding (onnx.proto's field numbers)
# Hand-read because the two libraries that can read them cost more than `canmon info`'s whole budget:
# importing onnxruntime takes ~0.3 s here, and the onnx package (~1.9 s, the train extra only) is no
# runtime dependency. Tested against onnxruntime's get_inputs/get_outputs on both shipped models.

_MODEL_GRAPH = 7  # ModelProto.graph
_GRAPH_INITIALIZER, _GRAPH_INPUT, _GRAPH_OUTPUT = 5, 11, 12  # GraphProto
_TENSOR_NAME = 8  # TensorProto.name
_VALUE_NAME, _VALUE_TYPE = 1, 2  # ValueInfoProto
_TYPE_TENSOR = 1  # TypeProto.tensor_type
_TENSOR_SHAPE = 2  # TypeProto.Tensor.shape
_SHAPE_DIM = 1  # TensorShapeProto.dim
_DIM_VALUE, _DIM_PARAM = 1, 2  # TensorShapeProto.Dimension


def _varint(buf: memoryview, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if i >= len(buf):
            raise ValueError("truncated varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("varint longer than 10 bytes")


def _fields(buf: memoryview) -> Iterator[tuple[int, int | memoryview]]:
    """(field number, value) of a protobuf message: an int, or the bytes of a length-delimited field."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        value: int | memoryview
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value, i = int.from_bytes(buf[i:i + size], "little"), i + size
        elif wire == 2:
            size, i = _varint(buf, i)
            value, i = buf[i:i + size], i + size
        else:
            raise ValueError(f"field {field}: protobuf wire type {wire}, which ONNX does not use")
        if i > n or field == 0:
            raise ValueError("truncated or malformed protobuf")
        yield field, value


def _messages(buf: memoryview, number: int) -> Iterator[memoryview]:
    for field, value in _fields(buf):
        if field == number:
            if not isinstance(value, memoryview):
                raise ValueError(f"field {number}: a number where a message is expected")
            yield value


def _text(buf: memoryview, number: int) -> str:
    return "".join(bytes(v).decode() for v in _messages(buf, number))


def _shape(value_info: memoryview) -> Shape:
    dims: Shape = []
    for t in _messages(value_info, _VALUE_TYPE):
        for tensor in _messages(t, _TYPE_TENSOR):
            for shape in _messages(tensor, _TENSOR_SHAPE):
                for dim in _messages(shape, _SHAPE_DIM):
                    d: int | str | None = None
                    for field, value in _fields(dim):
                        if field == _DIM_VALUE and isinstance(value, int):
                            d = value - (1 << 64) if value >= 1 << 63 else value  # int64
                        elif field == _DIM_PARAM and isinstance(value, memoryview):
                            d = bytes(value).decode()
                    dims.append(d)
    return dims


def graph_io(data: bytes) -> tuple[dict[str, Shape], dict[str, Shape]]:
    """The graph's inputs (its initializers left out) and outputs, name -> shape, as onnxruntime's
    ``get_inputs()`` and ``get_outputs()`` give them; ValueError if ``data`` is not an ONNX model."""
    try:
        graphs = list(_messages(memoryview(data), _MODEL_GRAPH))
        if not graphs:
            raise ValueError("no graph")
        graph = memoryview(b"".join(graphs))  # a message field given more than once is merged, as protobuf does
        initializers = {_text(t, _TENSOR_NAME) for t in _messages(graph, _GRAPH_INITIALIZER)}
        inputs = {_text(v, _VALUE_NAME): _shape(v) for v in _messages(graph, _GRAPH_INPUT)}
        outputs = {_text(v, _VALUE_NAME): _shape(v) for v in _messages(graph, _GRAPH_OUTPUT)}
    except UnicodeDecodeError as e:
        raise ValueError(f"a name is not UTF-8 ({e.reason})") from None
    if not outputs:
        raise ValueError("the graph has no output")
    return {k: v for k, v in inputs.items() if k not in initializers}, outputs


class Classifier:
    """An onnxruntime session over one model and its card. Close it (or use ``with``)."""

    def __init__(
        self, session: ort.InferenceSession, card: dict[str, Any], spec: FeatureSpec, model_path: Path
    ) -> None:
        self._session: ort.InferenceSession | None = session
        self.card = card
        self.spec = spec
        self.model_path = model_path
        self.window: int = int(card["window"])
        self.classes: tuple[str, ...] = tuple(card["classes"])
        self.input_name: str = card["input"]["name"]
        self.output_name: str = card["output"]["name"]

    # ---- loading

    @classmethod
    def load(
        cls,
        model_path: str | Path | None = None,
        card_path: str | Path | None = None,
        *,
        expected_window: int | None = None,
        threads: int = 1,
    ) -> Classifier:
        """Load a model and its card (default: the shipped model in ``models/``) and check them.

        ``expected_window``: the window length the caller feeds (the monitor's); a model built
        for another length is refused. ``threads``: onnxruntime intra-op threads (default 1).
        """
        import onnxruntime as ort

        path, cpath, card, data = _read(model_path, card_path)
        try:
            so = ort.SessionOptions()
            so.intra_op_num_threads = int(threads)
            so.inter_op_num_threads = 1
            session = ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ModelError(f"model file {path}: not a valid ONNX model ({first})") from None
        inputs = {i.name: list(i.shape) for i in session.get_inputs()}
        outputs = {o.name: list(o.shape) for o in session.get_outputs()}
        spec = _checked(path, cpath, card, data, inputs, outputs, expected_window)
        return cls(session, card, spec, path)

    @staticmethod
    def _read_card(cpath: Path) -> dict[str, Any]:
        try:
            card = json.loads(cpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ModelError(f"model card {cpath}: not readable JSON ({e})") from None
        if not isinstance(card, dict):
            raise ModelError(f"model card {cpath}: must be a JSON object")
        missing = [k for k in REQUIRED_CARD_KEYS if k not in card]
        if missing:
            raise ModelError(f"model card {cpath}: missing keys {', '.join(missing)}")
        for k in ("input", "output", "onnx"):
            if not isinstance(card[k], dict):
                raise ModelError(f"model card {cpath}: {k!r} must be an object")
        for k, sub in (("input", "name"), ("output", "name"), ("onnx", "sha256")):
            if sub not in card[k]:
                raise ModelError(f"model card {cpath}: missing key {k}.{sub}")
        return card

    # ---- resource handling

    @property
    def closed(self) -> bool:
        return self._session is None

    def close(self) -> None:
        """Release the session; calling it again does nothing."""
        self._session = None

    def __enter__(self) -> Classifier:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"Classifier({self.model_path.name!r}, window={self.window}, {state})"

    # ---- inference

    def check_input(self, windows: Any, channel_idx: Any) -> tuple[np.ndarray, np.ndarray]:
        """-> (n, W) float64 windows and (n,) int channel indices; InputError names the bad row."""
        rows = windows if isinstance(windows, np.ndarray) and windows.dtype != object else None
        if rows is None:  # a list of rows, perhaps of different lengths
            seq = list(windows)
            for i, r in enumerate(seq):
                if np.ndim(r) != 1 or len(r) != self.window:
                    raise InputError(
                        f"row {i}: window has shape {np.shape(r)}, the model expects {self.window} samples"
                    )
            rows = np.asarray(seq, dtype=np.float64).reshape(len(seq), self.window)
        x = np.ascontiguousarray(rows, dtype=np.float64)  # rows in memory order: the features read by rows
        if x.ndim != 2:
            raise InputError(f"windows have shape {x.shape}: expected (rows, {self.window})")
        if x.shape[1] != self.window:
            raise InputError(f"row 0: window has {x.shape[1]} samples, the model expects {self.window}")
        ch = np.asarray(channel_idx)
        if ch.ndim != 1 or len(ch) != len(x):
            raise InputError(f"channel indices have shape {ch.shape}: expected ({len(x)},), one per window")
        if ch.dtype.kind not in "iu":
            raise InputError(f"channel indices have dtype {ch.dtype}: expected integers 0..{len(NAMES) - 1}")
        if len(ch) and (np.minimum.reduce(ch) < 0 or np.maximum.reduce(ch) >= len(NAMES)):
            bad = np.flatnonzero((ch < 0) | (ch >= len(NAMES)))
            raise InputError(
                f"row {bad[0]}: unknown channel index {int(ch[bad[0]])}: expected 0..{len(NAMES) - 1} "
                f"({', '.join(NAMES)})"
            )
        if not np.isfinite(x).all():  # one reduction over the whole array, cheaper than one by rows
            i = int(np.argmin(np.isfinite(x).all(axis=1)))
            raise InputError(f"row {i}: window contains NaN or inf: every sample must be finite")
        return x, ch.astype(np.intp)

    @property
    def cwt_span(self) -> int:
        """Samples at each window's end that its CWT planes cover: the window, or its last
        ``FeatureSpec.tail`` (the monitor's per-window checks read the same)."""
        return self.spec.cwt_window * self.spec.decimate

    @property
    def needs_context(self) -> bool:
        """Whether the model also takes each window's engine context (``features.engine_context``)."""
        return self.spec.needs_context

    @property
    def needs_residual(self) -> bool:
        """Whether the model takes each window's residual (``ResidualModel.window_residuals``); it
        still classifies a window given none (``residual=None``, or a row of NaN), less well."""
        return self.spec.needs_residual

    def features(self, windows: Any, channel_idx: Any, context: Any = None, residual: Any = None) -> np.ndarray:
        """Feature tensor (n, P, H, W) float32 of physical windows on the given channels."""
        x, ch = self.check_input(windows, channel_idx)
        return self.spec.transform(x, LO[ch], HI[ch], context=context, residual=residual, checked=True)

    def predict_features(self, feats: np.ndarray) -> np.ndarray:
        """Probabilities (n, 7) of a feature tensor: one batched ONNX call."""
        if self._session is None:
            raise ModelError(f"model {self.model_path}: the classifier is closed")
        if len(feats) == 0:
            return np.zeros((0, len(self.classes)), np.float32)
        return self._session.run(
            [self.output_name], {self.input_name: np.ascontiguousarray(feats, np.float32)}
        )[0]

    def classify(self, windows: Any, channel_idx: Any, context: Any = None,
                 residual: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Class indices (n,) and probabilities (n, 7) of windows (n, W) in physical units.

        ``context`` (n, W): each window's engine context, for a model whose features need it.
        ``residual`` (n, W): each window's residual in units of its channel's range, for a model
        with the residual planes (NaN in a row, or None: not known).
        """
        prob = self.predict_features(self.features(windows, channel_idx, context, residual))
        return prob.argmax(axis=1).astype(np.int64), prob
