"""The transform that runs a :class:`~canmon.features.spec.FeatureSpec`'s CWT and level planes.

:class:`_Engine` holds what the transform needs that does not depend on the windows (the filter
bank, the cells, the level plane's matrix, where the pooled maps go) and per-thread buffers. One
CWT of the z-scored window gives every CWT map: the range-normalised window's CWT is an affine
function of it, ``a CWT(z) + b CWT(ones)``. The maps are pooled in a phase-major layout where the
time cells are uniform, straight into the output when the maps are consecutive output planes.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import numpy as np

from canmon.features.bank import _bank
from canmon.features.colour import _jet_into, _symmetric_unit
from canmon.features.pooling import (
    _BLOCK_POOLINGS,
    _cell_means,
    _edges,
    _mean_weights,
    _pool_cells,
    _pool_phase_major,
    _resize,
    _resize_matrix,
)

if TYPE_CHECKING:
    from canmon.features.spec import FeatureSpec

_MAP_OF_PLANE = {"cwt_range": "range", "cwt_z": "z", "jet_z": "z", "abs_cwt_z": "abs"}
_CHUNK = 16  # rows per pass: bounds the working set and the per-thread buffers


class _Engine:
    """What FeatureSpec.transform needs that does not depend on the windows, and per-thread buffers."""

    def __init__(self, spec: FeatureSpec) -> None:
        self.spec = spec
        w, ot = spec.cwt_window, spec.out_time
        need = {_MAP_OF_PLANE[p] for p in spec.planes if p in _MAP_OF_PLANE}
        if "cwt_range_pooled" in spec.planes:
            need.add("z")
        self.maps = [m for m in ("range", "z", "abs") if m in need]
        self.block = spec.pooling in _BLOCK_POOLINGS
        self.k = w // ot if self.block and w % ot == 0 else 0  # uniform time cells of k samples
        self.t_edges = _edges(w, ot)
        self.s_edges = _edges(len(spec.scales), spec.out_scales)
        self.mean_weights = _mean_weights(w, np.dtype(np.float64))
        if self.maps:
            self.bank = _bank(w, spec.scales)
            c1 = self.bank.ones_response
            # phase-major (1, k * S * ot), so that it lines up with a row of the pooling buffer
            self.c1 = c1.reshape(c1.shape[0], ot, self.k).transpose(2, 0, 1).reshape(1, -1).copy() if self.k else c1
        if "cwt_range_pooled" in spec.planes:  # the pooled CWT of a window of ones, (out_scales, out_time)
            ones = _bank(w, spec.scales).ones_response.astype(np.float32)
            self.ones_pooled = np.ascontiguousarray(self._pool_image(ones), dtype=np.float32)
        lw = spec.window if spec.tail else w  # the level plane spans the whole window, the CWT its tail
        self.k_level = lw // ot if self.block and lw % ot == 0 else 0
        if self.block:
            cells = np.r_[_edges(lw, ot), lw]
            self.level_matrix = np.zeros((lw, ot))
            for j in range(ot):
                self.level_matrix[cells[j] : cells[j + 1], j] = 1.0 / (cells[j + 1] - cells[j])
        else:
            self.level_matrix = _resize_matrix(lw, ot, spec.pooling).T.astype(np.float64)
        # pool straight into the output when the maps are consecutive planes in map order
        cwt = [i for i, p in enumerate(spec.planes) if p in _MAP_OF_PLANE]
        direct = (
            bool(cwt)
            and self.k > 0
            and "jet_z" not in spec.planes
            and spec.out_scales == len(spec.scales)
            and [_MAP_OF_PLANE[spec.planes[i]] for i in cwt] == self.maps
            and cwt == list(range(cwt[0], cwt[0] + len(cwt)))
        )
        self.direct_at: int | None = cwt[0] if direct else None
        self._local = threading.local()

    def _buffers(self) -> dict[str, np.ndarray]:
        ws: dict[str, np.ndarray] | None = getattr(self._local, "ws", None)
        if ws is None:
            b, spec = self.bank, self.spec
            c, s, f, nm, ot = _CHUNK, b.n_scales, b.filters.shape[1], len(self.maps), spec.out_time
            ws = {
                "v": np.empty((c, spec.cwt_window), np.float32),
                "spec": np.empty((c, f), np.complex64),
                "prod": np.empty((c, s, f), np.complex64),
                "y": np.empty((c, s, b.nfft), np.float32),
            }
            if self.k:  # flat: each chunk of m rows takes a contiguous (nm, m, k, s, ot) view (_pool_maps)
                ws["full"] = np.empty(nm * self.k * c * s * ot, np.float32)
                for name in ("res", "mx", "mn"):
                    ws[name] = np.empty(nm * c * s * ot, np.float32)
            self._local.ws = ws
        return ws

    def run(self, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> None:
        """One chunk: x (m, window) float64 -> out (m, P, H, W)."""
        spec = self.spec
        pooled: dict[str, np.ndarray] = {}
        span = hi - lo
        if spec.decimate > 1:  # every plane of the window's own from the means of decimate samples
            x = _cell_means(x.reshape(x.shape[0], spec.cwt_window, spec.decimate))
        whole, x = x, x[:, -spec.cwt_window :]  # the CWT's samples: all, or the tail
        if self.maps:
            ws = self._buffers()
            m, n = x.shape
            mu = x @ self.mean_weights  # the rows' means: x.mean(axis=1) to the last bits, in one product
            d = x - mu[:, None]
            sd = np.sqrt(np.vecdot(d, d) * (1.0 / n))
            ok = sd > spec.eps  # a window with sd <= eps z-scores to zeros (and its CWT is 0)
            every = ok.all()
            inv = 1.0 / sd if every else np.where(ok, 1.0 / np.where(ok, sd, 1.0), 0.0)
            v = ws["v"][:m]
            np.multiply(d, inv[:, None], out=v)
            c = self.bank._apply(v, ws["spec"][:m], ws["prod"][:m], ws["y"][:m])  # (m, S, window)
            # rn = (mu - lo) / R + (sd / R) * z, so CWT(rn) = ((mu - lo) / R) CWT(1) + (sd / R) CWT(z):
            # both signed planes come from one transform of the z-scored window.
            g = spec.range_gain / span
            a_rn = (sd * g if every else np.where(ok, sd, 0.0) * g).astype(np.float32)
            b_rn = ((mu - lo) * g).astype(np.float32)
            d0 = self.direct_at
            dest = None if d0 is None else out[:, d0 : d0 + len(self.maps)]
            pooled = self._pool_maps(c, a_rn, b_rn, ws, dest)
        i = 0
        for p in spec.planes:
            if p == "level":
                row = ((self._level(whole) - lo[:, None]) / span[:, None]).astype(np.float32)
                out[:, i] = row[:, None, :]  # cast the (m, out_time) row once, then broadcast it over the scales
            elif p == "cwt_range_pooled":
                np.multiply(pooled["z"], a_rn[:, None, None], out=out[:, i])
                out[:, i] += b_rn[:, None, None] * self.ones_pooled
            elif p == "jet_z":
                _jet_into(_symmetric_unit(pooled["z"]), out[:, i : i + 3].swapaxes(0, 1))
                i += 2
            elif self.direct_at is None:
                out[:, i] = pooled[_MAP_OF_PLANE[p]]
            i += 1

    def _level(self, x: np.ndarray) -> np.ndarray:
        """x (m, window) -> (m, out_time) cell means (uniform cells: :func:`_cell_means`)."""
        k = self.k_level
        return _cell_means(x.reshape(x.shape[0], -1, k)) if k else x @ self.level_matrix

    def _pool_maps(
        self,
        c: np.ndarray,
        a_rn: np.ndarray,
        b_rn: np.ndarray,
        ws: dict[str, np.ndarray],
        dest: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Full-resolution maps from c (m, S, window), each pooled to (m, out_scales, out_time).

        dest: (m, n_maps, out_scales, out_time) view of the output to write the pooled maps into, when the
        maps are consecutive output planes and no scale pooling follows.
        """
        spec, k = self.spec, self.k
        m, s, w = c.shape
        ot = spec.out_time
        nm = len(self.maps)
        if k:  # uniform cells: (map, m, k, S, ot), phase-major within each row, so that pooling runs on
            # contiguous blocks and each map is one block. numpy copies one operand of a ufunc between
            # two maps whose bounds overlap, as interleaved maps, (k, m, map, S, ot), do: the map-major
            # layout avoids that copy (tools/bench/bench_features.py times the transform)
            src = c.reshape(m, s, ot, k).transpose(0, 3, 1, 2)
            full = ws["full"][: nm * m * k * s * ot].reshape(nm, m, k, s, ot)
            maps = list(full)
        else:
            src = c
            full = np.empty((m, nm, s, w), dtype=np.float32)
            maps = [full[:, j] for j in range(nm)]
        dst = dict(zip(self.maps, maps, strict=True))
        if "z" in dst:  # one strided read of the bank output; the other maps read the contiguous copy
            np.copyto(dst["z"], src)
            src = dst["z"]
        if "range" in dst:
            # a CWT(z) + b CWT(1) = a (CWT(z) + (b / a) CWT(1)), and every pooling commutes with a
            # factor a > 0: the map is made without a's full-size product, the pooled one takes it
            # (a = 0, a flat window: CWT(z) = 0, and the map is b CWT(1) itself)
            pos = a_rn > 0
            post = a_rn if pos.all() else np.where(pos, a_rn, np.float32(1.0))
            shift = b_rn / post
            if k:  # one outer product, (m, 1) x (1, k * S * ot)
                np.multiply(shift[:, None], self.c1, out=dst["range"].reshape(m, -1))
            else:
                np.multiply(self.c1, shift[:, None, None], out=dst["range"])
            dst["range"] += src
        if "abs" in dst:
            np.abs(src, out=dst["abs"])
        if k:  # into the contiguous buffer, then one copy into dest: the selection's bit operations
            # run slower on dest's strided view than the copy costs
            res, mx, mn = (ws[name][: nm * m * s * ot].reshape(nm, m, s, ot) for name in ("res", "mx", "mn"))
            _pool_phase_major(full.transpose(2, 0, 1, 3, 4), spec.pooling, res, mx, mn)
            res = self._pool_scales(res.swapaxes(0, 1))  # (m, map, S, ot)
        else:
            res = self._pool_image(full)
        if "range" in dst:
            res[:, self.maps.index("range")] *= post[:, None, None]
        if dest is not None:
            np.copyto(dest, res)
            res = dest
        return {name: res[:, j] for j, name in enumerate(self.maps)}

    def _pool_image(self, a: np.ndarray) -> np.ndarray:
        """(..., n_scales, window) -> (..., out_scales, out_time) by the spec's pooling (or resize),
        without the phase-major buffers."""
        spec = self.spec
        if not self.block:
            return _resize(a, spec.out_scales, spec.out_time, spec.pooling)
        return self._pool_scales(_pool_cells(a, self.t_edges, axis=-1, how=spec.pooling))

    def _pool_scales(self, res: np.ndarray) -> np.ndarray:
        """Block pooling's cells of consecutive scales, where out_scales < n_scales."""
        if len(self.spec.scales) == self.spec.out_scales:
            return res
        return _pool_cells(res, self.s_edges, axis=-2, how=self.spec.pooling)
