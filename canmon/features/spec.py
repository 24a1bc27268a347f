"""Feature specs: the JSON-able recipe window -> (P, H, W) float32 image that a model card carries.

:class:`FeatureSpec` names the scales, the planes (kinds from :data:`PLANES`), the image size and
the pooling, so that the monitor rebuilds exactly the features the model was trained on;
:func:`feature_spec` names the presets (:data:`PRESETS`). :meth:`FeatureSpec.transform` checks the
windows, makes the window's own planes through :mod:`canmon.features.transform` and the others
(engine context, pulse, residual) beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from canmon.errors import CanmonError, InputError
from canmon.features.fullrate import _noise_scale, _pulse_plane, _residual_plane
from canmon.features.pooling import _BLOCK_POOLINGS, POOLINGS
from canmon.features.transform import _CHUNK, _Engine

__all__ = [
    "COMPACT_SCALES",
    "FEATURES_VERSION",
    "PAPER_SCALES",
    "PLANES",
    "PRESETS",
    "FeatureSpec",
    "feature_spec",
]

FEATURES_VERSION = 1
PAPER_SCALES: tuple[float, ...] = tuple(float(s) for s in range(1, 101))
COMPACT_SCALES: tuple[float, ...] = tuple(float(s) for s in np.geomspace(1.0, 100.0, 32))

PLANES: dict[str, str] = {
    "cwt_range": "signed CWT of the range-normalised window, times range_gain",
    "cwt_z": "signed CWT of the z-scored window",
    "cwt_range_pooled": "cwt_range from the pooled cwt_z: range_gain * (std / R * the pooled cwt_z + (mean - lo) / R "
    "* the pooled CWT of a window of ones), where cwt_range pools their sum (a third of its cost)",
    "abs_cwt_z": "|CWT| of the z-scored window",
    "jet_z": "signed CWT of the z-scored window, symmetric-normalised, jet colour map (3 planes)",
    "level": "range-normalised window, mean-pooled (or resized) to the time grid, repeated over scales",
    "cwt_ctx": "signed CWT of the engine context (the median z-scored window of the other engine channels)",
    "residual": "the window's residual (reading minus the prediction from the other eight channels), "
    "mean-pooled to the time grid, over the noise sigma (floored at residual_floor of the range), "
    "arcsinh(v / 2), repeated over scales; 0 where the residual is not known",
    "residual_known": "1 in the time cells where the window's residual is given, 0 where not, repeated over scales",
    "pulse": "the full-rate local deviation x[t] - (x[t-2] + x[t+2]) / 2 (a pulse of 1-3 samples keeps its height), "
    "max-abs pooled to the time grid, over the noise sigma as in 'residual', arcsinh(v / 2), repeated over scales: "
    "what a decimated window's planes average away, and the pulses before a tail spec's CWT (FeatureSpec.tail)",
    "pulse_before_tail": "the 'pulse' plane of the samples before a tail spec's CWT only, 0 in the tail's time cells "
    "(the CWT sees those pulses at full rate): half the cost at tail = window / 2",
}
_PULSE_PLANES = ("pulse", "pulse_before_tail")
_EXTRA_PLANES = ("cwt_ctx", "residual", "residual_known", *_PULSE_PLANES)  # planes not made by the window's fast path
PRESETS: dict[str, str] = {
    "paper": "3x224x224: z-score, signed CWT at scales 1..100, symmetric jet colour map, bilinear resize",
    "compact": "3x32x64: signed CWT of range-normalised and z-scored window + level plane, maxabs pooled",
    "zabs": "1x32x64: |CWT| of the z-scored window (the paper-like ablation), max pooled",
    "context": "4x32x64: compact + the signed CWT of the engine context (cross-channel redundancy)",
    "residual": "5x32x64: compact + the residual plane and its known flag (analytical redundancy)",
}


def _check_windows(windows: ArrayLike, window: int) -> np.ndarray:
    """-> (n, window) float64; InputError names the first bad row."""
    try:
        a = np.asarray(windows, dtype=np.float64)
    except (ValueError, TypeError):
        for i, row in enumerate(windows):  # type: ignore[arg-type]
            if np.shape(row) != (window,):
                raise InputError(f"window row {i} has shape {np.shape(row)}: expected ({window},)") from None
        raise InputError("windows: cannot be read as a float array") from None
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2:
        raise InputError(f"windows have shape {a.shape}: expected (rows, {window})")
    if a.shape[1] != window:
        raise InputError(f"window row 0 has {a.shape[1]} samples: expected {window}")
    if not np.isfinite(a).all():
        i = int(np.argmin(np.isfinite(a).all(axis=1)))
        raise InputError(f"window row {i} contains NaN or inf: every sample must be finite")
    return a


def _check_limits(lo: ArrayLike, hi: ArrayLike, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    try:
        if lo_.shape != (n,) or hi_.shape != (n,):
            lo_, hi_ = np.broadcast_to(lo_, (n,)), np.broadcast_to(hi_, (n,))
    except ValueError:
        raise InputError(f"lo/hi have shapes {np.shape(lo)}/{np.shape(hi)}: expected scalars or ({n},)") from None
    ok = hi_ - lo_ > 0  # False for NaN as well
    if not ok.all():
        i = int(np.argmin(ok))
        raise InputError(f"window row {i}: range lo={lo_[i]!r} hi={hi_[i]!r} must be finite with hi > lo")
    return lo_, hi_


@dataclass(frozen=True)
class FeatureSpec:
    """Recipe (window,) -> (P, H, W) float32 image; JSON-able via :meth:`to_dict` for the model card.

    scales: Morlet scales computed (pywt 'morl', in samples); planes: kinds from PLANES, in output
    order; out_scales x out_time: the image size (maxabs/mean pooling pools cells of consecutive
    scales when out_scales < len(scales)); pooling: one of POOLINGS; range_gain multiplies
    'cwt_range' (4: a mid-window step of 10 % of the range changes it by up to ~1, the edge response
    of a mid-range level is ~3.7, like the z plane's values); eps: a window whose std is <= eps
    z-scores to zeros. decimate: the window's own planes (CWT and level) are made from the means of
    runs of ``decimate`` samples (``cwt_window`` of them; scales are in those samples), while the
    residual planes keep every sample: a 512-sample window at decimate 2 costs about what 256
    samples do. tail: the CWT planes are made from the window's last
    ``tail`` samples at full rate (``cwt_window`` = tail), while the level plane and the full-rate
    planes (pulse, residual) span the whole window: a long memory for the slow planes at the cost
    of a short CWT. 0: the CWT reads the whole window.
    """

    name: str
    window: int = 256
    scales: tuple[float, ...] = COMPACT_SCALES
    planes: tuple[str, ...] = ("cwt_range", "cwt_z", "level")
    out_scales: int = 32
    out_time: int = 64
    pooling: str = "maxabs"
    range_gain: float = 4.0
    eps: float = 1e-8
    residual_floor: float = 0.003  # 'residual' plane: noise sigmas floored at this fraction of the range
    decimate: int = 1  # the CWT planes see the window's means over runs of this many samples
    tail: int = 0  # the CWT planes see only the window's last this many samples (0: all)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scales", tuple(float(s) for s in self.scales))
        object.__setattr__(self, "planes", tuple(str(p) for p in self.planes))
        where = f"feature spec {self.name!r}"
        bad = [p for p in self.planes if p not in PLANES]
        if bad or not self.planes:
            raise CanmonError(f"{where}: planes {list(self.planes)}: each must be one of {list(PLANES)}")
        if self.pooling not in POOLINGS:
            raise CanmonError(f"{where}: pooling {self.pooling!r}: must be one of {list(POOLINGS)}")
        if not self.scales or not all(s > 0 and math.isfinite(s) for s in self.scales):
            raise CanmonError(f"{where}: scales must be a non-empty list of positive numbers")
        if min(self.window, self.out_scales, self.out_time, self.decimate) < 1:
            raise CanmonError(f"{where}: window, out_scales, out_time and decimate must be >= 1")
        if self.window % self.decimate:
            raise CanmonError(f"{where}: decimate {self.decimate} must divide the window ({self.window})")
        if not 0 <= self.tail <= self.window or (self.tail and self.decimate != 1):
            raise CanmonError(f"{where}: tail {self.tail} must be 0 or 1..window ({self.window}), without decimate")
        cell = self.window // self.out_time if self.window % self.out_time == 0 else 0
        if "pulse_before_tail" in self.planes and not (self.tail and cell and (self.window - self.tail) % cell == 0):
            raise CanmonError(f"{where}: pulse_before_tail needs a tail and whole time cells of window / out_time "
                              f"samples before it (window {self.window}, tail {self.tail}, out_time {self.out_time})")
        if self.pooling in _BLOCK_POOLINGS and (self.out_time > self.cwt_window or self.out_scales > len(self.scales)):
            raise CanmonError(
                f"{where}: {self.pooling} pooling needs out_time <= window / decimate or tail ({self.cwt_window}) "
                f"and out_scales <= len(scales) ({len(self.scales)})"
            )

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k in _FIELDS}  # buffers and cached values stay behind

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    @property
    def cwt_window(self) -> int:
        """Samples the CWT planes are made from: the window's last ``tail``, or its ``decimate``
        means (then the level plane's too)."""
        return self.tail or self.window // self.decimate

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def n_planes(self) -> int:
        return sum(3 if p == "jet_z" else 1 for p in self.planes)

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def shape(self) -> tuple[int, int, int]:
        """(P, H, W) of one transformed window."""
        return (self.n_planes, self.out_scales, self.out_time)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (with a version) that :meth:`from_dict` turns back into an equal spec."""
        return {
            "version": FEATURES_VERSION,
            "name": self.name,
            "window": self.window,
            "scales": list(self.scales),
            "planes": list(self.planes),
            "out_scales": self.out_scales,
            "out_time": self.out_time,
            "pooling": self.pooling,
            "range_gain": self.range_gain,
            "eps": self.eps,
            "residual_floor": self.residual_floor,
            **({"decimate": self.decimate} if self.decimate != 1 else {}),  # older cards: no key, 1
            **({"tail": self.tail} if self.tail else {}),  # older cards: no key, 0
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureSpec:
        """Inverse of :meth:`to_dict`; every key is required (but residual_floor, decimate and tail,
        newer than the cards of the first models) and no other is allowed."""
        keys = set(cls(name="_").to_dict()) | {"decimate", "tail"}
        d = {"residual_floor": cls.residual_floor, "decimate": cls.decimate, "tail": cls.tail, **d}
        missing, extra = sorted(keys - set(d)), sorted(set(d) - keys)
        if missing or extra:
            raise CanmonError(f"feature spec dict: missing keys {missing}, unknown keys {extra}")
        if d["version"] != FEATURES_VERSION:
            raise CanmonError(f"feature spec version {d['version']!r}: this canmon reads {FEATURES_VERSION}")
        return cls(
            name=str(d["name"]),
            window=int(d["window"]),
            scales=tuple(float(s) for s in d["scales"]),
            planes=tuple(str(p) for p in d["planes"]),
            out_scales=int(d["out_scales"]),
            out_time=int(d["out_time"]),
            pooling=str(d["pooling"]),
            range_gain=float(d["range_gain"]),
            eps=float(d["eps"]),
            residual_floor=float(d["residual_floor"]),
            decimate=int(d["decimate"]),
            tail=int(d["tail"]),
        )

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def needs_context(self) -> bool:
        """Whether :meth:`transform` needs the engine context (see :func:`engine_context`)."""
        return "cwt_ctx" in self.planes

    @cached_property  # of the fields only (a frozen dataclass: they never change)
    def needs_residual(self) -> bool:
        """Whether :meth:`transform` takes each window's residual (``ResidualModel.window_residuals``)."""
        return "residual" in self.planes or "residual_known" in self.planes

    @cached_property
    def _has_extras(self) -> bool:
        return any(p in _EXTRA_PLANES for p in self.planes)

    def transform(
        self, windows: ArrayLike, lo: ArrayLike, hi: ArrayLike, *, out: np.ndarray | None = None,
        context: ArrayLike | None = None, residual: ArrayLike | None = None, checked: bool = False,
    ) -> np.ndarray:
        """(n, window) windows in physical units, lo/hi per row (n,) or scalars -> float32 (n, P, H, W).

        lo/hi are checked (finite, hi > lo) even when no plane uses them. ``out``: an optional
        float32 (n, P, H, W) array to write into. ``context`` (n, window): each row's engine context,
        required by the ``cwt_ctx`` plane. ``residual`` (n, window): each row's residual in units of
        its range, for the ``residual`` planes; NaN where it is not known (the first seconds after
        a start or a gap; ``residual=None``: nowhere), which the ``residual_known`` plane tells the
        model. InputError names the first bad row. ``checked``: the caller has made sure of what
        these checks would (windows a finite float64 (n, window) array, lo/hi finite (n,) arrays with
        hi > lo), as ``Classifier.features`` does: they are skipped.
        """
        if self.needs_context and context is None:
            raise InputError(f"feature spec {self.name!r} has a 'cwt_ctx' plane: it needs the engine context")
        x: np.ndarray
        lo_: np.ndarray
        hi_: np.ndarray
        if checked:
            x, lo_, hi_ = np.asarray(windows), np.asarray(lo), np.asarray(hi)
        else:
            x = _check_windows(windows, self.window)
            lo_, hi_ = _check_limits(lo, hi, x.shape[0])
        shape = (x.shape[0], *self.shape)
        if out is None:
            out = np.empty(shape, dtype=np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            raise InputError(f"out has shape {out.shape} and dtype {out.dtype}: expected {shape} float32")
        if self._has_extras:
            self._with_extras(x, lo_, hi_, out, context, residual)
        else:
            self._run(x, lo_, hi_, out)
        return out

    def _run(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
        """The window's own planes of checked inputs into out (n, P, H, W), which may be a view."""
        engine = self.__dict__.get("_engine")
        if engine is None:  # built on first use, kept on the instance (not a field: not compared)
            engine = self.__dict__["_engine"] = _Engine(self)
        for i in range(0, x.shape[0], _CHUNK):
            j = i + _CHUNK
            engine.run(x[i:j], lo[i:j], hi[i:j], out[i:j])

    def _with_extras(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray,
                     context: ArrayLike | None, residual: ArrayLike | None) -> None:
        """The window's own planes through the fast path (straight into out when they come first),
        then the planes that need more than it."""
        parts = self.__dict__.get("_parts")
        if parts is None:  # the plan, made once per spec (not a field: not compared)
            own = tuple(p for p in self.planes if p not in _EXTRA_PLANES)
            own_spec = replace(self, name=self.name + "-own", planes=own)
            pulses = [p for p in self.planes if p in _PULSE_PLANES]
            parts = self.__dict__["_parts"] = (
                own_spec,
                replace(self, name=self.name + "-ctx", planes=("cwt_z",)),
                self.planes[: len(own)] == own,  # the own planes come first: made straight into out
                # the pulse plane's extent: False none, None the whole window, n the first n samples
                (self.window - self.tail if pulses[0] == "pulse_before_tail" else None) if pulses else False,
                [(k, p) for k, p in enumerate(self.planes) if p in _EXTRA_PLANES],
                [k for k, p in enumerate(self.planes) if p not in _EXTRA_PLANES],
            )
        own_spec, ctx_spec, in_front, before, extras, own_at = parts
        n = x.shape[0]
        a = out[:, : own_spec.n_planes] if in_front else np.empty((n, *own_spec.shape), dtype=np.float32)
        own_spec._run(x, lo, hi, a)
        rows: dict[str, np.ndarray] = {}  # each extra plane's (n, out_time) row or (n, H, W) map
        span = hi - lo
        scale = _noise_scale(x, span, self.residual_floor) if self.needs_residual or before is not False else None
        if before is not False:
            rows["pulse"] = rows["pulse_before_tail"] = _pulse_plane(
                x, span, scale, self.window, self.out_time, before)  # type: ignore[arg-type]
        if self.needs_context:
            ctx = np.asarray(context, dtype=np.float64)
            if ctx.shape != (n, self.window):
                raise InputError(f"context has shape {ctx.shape}: expected ({n}, {self.window})")
            rows["cwt_ctx"] = ctx_spec.transform(ctx, 0.0, 1.0)[:, 0]
        if self.needs_residual:
            rows["residual"], rows["residual_known"] = _residual_plane(
                residual, scale, n, self.window, self.out_time)  # type: ignore[arg-type]
        for k, p in extras:
            v = rows[p]
            out[:, k] = v if v.ndim == 3 else v[:, None, :]
        if not in_front:
            for i, k in enumerate(own_at):
                out[:, k] = a[:, i]


_FIELDS = frozenset(f.name for f in fields(FeatureSpec))  # what a pickled spec keeps


def feature_spec(name: str, window: int = 256) -> FeatureSpec:
    """A named preset (see PRESETS) for windows of ``window`` samples."""
    return _preset(str(name), int(window))


@lru_cache(maxsize=32)
def _preset(name: str, window: int) -> FeatureSpec:
    if name == "paper":
        return FeatureSpec(name, window, PAPER_SCALES, ("jet_z",), 224, 224, "bilinear")
    if name == "compact":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level"), 32, 64, "maxabs")
    if name == "context":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level", "cwt_ctx"), 32, 64, "maxabs")
    if name == "residual":
        return FeatureSpec(name, window, COMPACT_SCALES, ("cwt_range", "cwt_z", "level", "residual", "residual_known"),
                           32, 64, "maxabs")
    if name == "zabs":
        return FeatureSpec(name, window, COMPACT_SCALES, ("abs_cwt_z",), 32, 64, "maxabs")
    raise CanmonError(f"unknown feature preset {name!r}: expected one of {', '.join(PRESETS)}")
