"""canmon.features against PyWavelets and against naive re-implementations of the pooling."""

from __future__ import annotations

import copy
import dataclasses
import json
import pickle
import subprocess
import sys
import threading

import numpy as np
import pytest
import pywt

from canmon.errors import CanmonError, InputError
from canmon.features import (
    COMPACT_SCALES,
    PRESETS,
    FeatureSpec,
    MorletBank,
    feature_spec,
    jet,
    paper_image,
    paper_images,
    range_normalise,
    zscore,
)

SCALE_SETS = {
    "1..100": np.arange(1, 101),
    "geom32": np.geomspace(1.0, 100.0, 32),
    "odd": np.array([0.5, 3.3, 17.25, 150.0]),
}


def pywt_cwt(x: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """pywt reference moved to (rows, n_scales, n)."""
    return np.moveaxis(pywt.cwt(x, scales, "morl", method="fft")[0], 0, -2)


def naive_pool(a: np.ndarray, n_out: int, axis: int, how: str) -> np.ndarray:
    """Pool by a Python loop over cells: the largest-|value| element, or the mean."""
    a = np.moveaxis(a, axis, -1)
    edges = np.round(np.linspace(0, a.shape[-1], n_out + 1)).astype(int)
    cells = []
    for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
        blk = a[..., i0:i1]
        if how == "mean":
            cells.append(blk.mean(-1))
        else:
            cells.append(np.take_along_axis(blk, np.abs(blk).argmax(-1)[..., None], -1)[..., 0])
    return np.moveaxis(np.stack(cells, -1), -1, axis)


def naive_transform(spec: FeatureSpec, x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Pooled CWT planes from pywt and the definitions, plane by plane."""
    scales = np.array(spec.scales)
    rn = (x - lo[:, None]) / (hi - lo)[:, None]
    maps = {
        "cwt_range": spec.range_gain * pywt_cwt(rn, scales),
        "cwt_z": pywt_cwt(zscore(x), scales),
        "abs_cwt_z": np.abs(pywt_cwt(zscore(x), scales)),
        "level": np.repeat(rn[:, None, :], spec.out_scales, axis=1),
    }
    planes = []
    for p in spec.planes:
        how = "mean" if p == "level" else spec.pooling
        m = naive_pool(maps[p], spec.out_time, -1, how)
        if m.shape[-2] != spec.out_scales:
            m = naive_pool(m, spec.out_scales, -2, how)
        planes.append(m)
    return np.stack(planes, 1)


def sensor_windows(n: int, w: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n windows in physical units around mid-range with ramps, tones and noise; lo/hi per row."""
    rng = np.random.default_rng(seed)
    t = np.arange(w)
    lo = rng.uniform(0.0, 300.0, n)
    hi = lo + rng.uniform(100.0, 2000.0, n)
    span = hi - lo
    x = lo[:, None] + span[:, None] * (
        0.5
        + 0.1 * np.sin(2 * np.pi * rng.uniform(0.005, 0.3, (n, 1)) * t)
        + 0.05 * (t / w)
        + 0.01 * rng.standard_normal((n, w))
    )
    return x, lo, hi


def test_import_pulls_in_numpy_only() -> None:
    code = "import sys, canmon.features; print(sorted({m.split('.')[0] for m in sys.modules}))"
    mods = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    for heavy in ("pywt", "scipy", "torch", "matplotlib", "onnxruntime"):
        assert f"'{heavy}'" not in mods


# ---- MorletBank vs pywt


@pytest.mark.parametrize("scales", SCALE_SETS.values(), ids=SCALE_SETS.keys())
@pytest.mark.parametrize("n", [128, 256, 257, 1000])
def test_bank_matches_pywt(n: int, scales: np.ndarray) -> None:
    x = np.random.default_rng(n).standard_normal((2, n)) * 3.0 + 1.0
    ref = pywt_cwt(x, scales)
    got = MorletBank(n, scales, np.float64)(x)
    assert got.shape == (2, scales.size, n) and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10)

    x32 = x.astype(np.float32)
    ref32 = pywt_cwt(x32, scales)
    got32 = MorletBank(n, scales)(x32)
    assert got32.dtype == np.float32
    assert np.abs(got32 - ref32).max() <= 1e-5 * np.abs(ref32).max()


def test_bank_shapes_defaults_and_errors() -> None:
    bank = MorletBank(64)
    assert bank.n_scales == 100 and bank.dtype == np.float32 and bank.nfft >= 127
    x = np.random.default_rng(1).standard_normal((2, 3, 64))
    y = bank(x)
    assert y.shape == (2, 3, 100, 64)
    np.testing.assert_allclose(y[1, 2], bank(x[1, 2]), atol=1e-6)
    np.testing.assert_allclose(bank.ones_response, pywt.cwt(np.ones(64), bank.scales, "morl")[0], atol=1e-6)
    with pytest.raises(InputError, match="n=64"):
        bank(np.zeros(65))
    with pytest.raises(CanmonError):
        MorletBank(64, [1.0, -2.0])
    with pytest.raises(CanmonError):
        MorletBank(64, dtype=np.int32)


# ---- normalisation


def test_zscore_properties() -> None:
    rng = np.random.default_rng(2)
    x = rng.standard_normal((4, 256)) * 7 + 3
    z = zscore(x)
    np.testing.assert_allclose(z.mean(-1), 0, atol=1e-12)
    np.testing.assert_allclose(z.std(-1), 1, atol=1e-12)
    np.testing.assert_allclose(zscore(2.5 * x - 40.0), z, atol=1e-12)
    np.testing.assert_allclose(zscore(x.T, axis=0), z.T, atol=1e-12)
    const = zscore(np.full((2, 256), 0.1))
    assert np.all(const == 0) and not np.isnan(const).any()
    assert zscore(np.arange(8)).dtype == np.float64
    assert zscore(x.astype(np.float32)).dtype == np.float32


def test_range_normalise_per_row() -> None:
    x = np.array([[0.0, 5.0, 10.0], [200.0, 275.0, 350.0]])
    got = range_normalise(x, np.array([0.0, 200.0]), np.array([10.0, 350.0]))
    np.testing.assert_allclose(got, [[0, 0.5, 1], [0, 0.5, 1]])
    np.testing.assert_allclose(range_normalise(x[0], 0.0, 10.0), [0, 0.5, 1])
    with pytest.raises(InputError, match="row 1"):
        range_normalise(x, np.array([0.0, 5.0]), np.array([10.0, 5.0]))


# ---- compact features


def test_compact_shape_dtype_finite() -> None:
    spec = feature_spec("compact")
    x, lo, hi = sensor_windows(9, 256)
    got = spec.transform(x, lo, hi)
    assert spec.shape == (3, 32, 64) and got.shape == (9, 3, 32, 64) and got.dtype == np.float32
    assert np.isfinite(got).all()
    assert np.abs(got).max() < 20  # O(1) values, also for the range plane (range_gain)
    np.testing.assert_allclose(spec.transform(x.astype(np.float32), lo, hi), got, atol=1e-4)
    const = spec.transform(np.full((1, 256), 123.0), 0.0, 1000.0)
    assert np.isfinite(const).all() and np.all(const[:, 1] == 0)


@pytest.mark.parametrize(
    "spec",
    [
        feature_spec("compact"),
        feature_spec("zabs"),
        feature_spec("compact", 1000),  # time cells of 15 or 16 samples
        dataclasses.replace(feature_spec("compact"), scales=tuple(range(1, 101))),  # pool 100 -> 32 scales
        dataclasses.replace(feature_spec("compact"), pooling="mean"),
        dataclasses.replace(feature_spec("zabs", 1000), pooling="mean", scales=tuple(range(1, 41))),
        # all three maps, not in map order: each one read back from its own block of the buffer
        dataclasses.replace(feature_spec("compact"), planes=("abs_cwt_z", "level", "cwt_z", "cwt_range")),
    ],
    ids=["compact", "zabs", "compact-1000", "compact-pool100", "compact-mean", "zabs-1000-mean-pool40",
         "three-maps-reordered"],
)
def test_transform_matches_naive_reference(spec: FeatureSpec) -> None:
    x, lo, hi = sensor_windows(3, spec.window, seed=5)
    got = spec.transform(x, lo, hi)
    ref = naive_transform(spec, x, lo, hi)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * np.abs(ref).max())


@pytest.mark.parametrize("pooling", ["nearest", "bilinear"])
def test_resize_pooling(pooling: str) -> None:
    spec = dataclasses.replace(feature_spec("compact"), planes=("cwt_z",), pooling=pooling)
    x, lo, hi = sensor_windows(2, 256, seed=7)
    c = pywt_cwt(zscore(x), np.array(spec.scales))
    # 256 -> 64 columns with half-pixel centres: column j sits at sample 4j + 1.5
    ref = c[..., 2::4] if pooling == "nearest" else (c[..., 1::4] + c[..., 2::4]) / 2
    np.testing.assert_allclose(spec.transform(x, lo, hi)[:, 0], ref, atol=2e-5 * np.abs(ref).max())


def test_sign_survives() -> None:
    t = np.arange(256)
    up = np.where(t < 100, 40.0, 60.0)
    down = np.where(t < 100, 60.0, 40.0)
    spec = feature_spec("compact")
    a, b = spec.transform(np.stack([up, down]), 0.0, 100.0)
    assert np.corrcoef(a[1].ravel(), b[1].ravel())[0, 1] < -0.99  # z plane: exactly negated
    assert np.abs(a[0] - b[0]).max() > 0.5 * np.abs(a[0]).max()  # range plane differs too
    # the pitfall the signed planes avoid: |CWT| of the z-scored window cannot tell them apart
    za, zb = feature_spec("zabs").transform(np.stack([up, down]), 0.0, 100.0)
    np.testing.assert_allclose(za, zb, atol=1e-4)


@pytest.mark.parametrize("window", [256, 512, 1000])
def test_range_plane_from_the_pooled_z_plane(window: int) -> None:
    """cwt_range_pooled is range_gain * (std / R * the cwt_z plane + (mean - lo) / R * the pooled CWT
    of ones), from pywt and naive pooling; the other planes are those of the cwt_range spec."""
    full = dataclasses.replace(feature_spec("compact", window), planes=("cwt_range", "cwt_z", "level"))
    spec = dataclasses.replace(full, planes=("cwt_range_pooled", "cwt_z", "level"))
    x, lo, hi = sensor_windows(3, window, seed=8)
    got, ref = spec.transform(x, lo, hi), full.transform(x, lo, hi)
    np.testing.assert_array_equal(got[:, 1:], ref[:, 1:])
    scales = np.array(spec.scales)
    ones = naive_pool(naive_pool(pywt_cwt(np.ones((1, window)), scales), spec.out_time, -1, "maxabs"),
                      spec.out_scales, -2, "maxabs")
    r = hi - lo
    want = spec.range_gain * ((x.std(axis=1) / r)[:, None, None] * ref[:, 1]
                              + ((x.mean(axis=1) - lo) / r)[:, None, None] * ones)
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=2e-5 * np.abs(want).max())
    assert not np.allclose(got[:, 0], ref[:, 0], atol=2e-5 * np.abs(want).max())  # cwt_range pools the sum


def test_level_plane_carries_the_bias() -> None:
    x, lo, hi = sensor_windows(1, 256, seed=3)
    spec = feature_spec("compact")
    a = spec.transform(x, lo, hi)
    b = spec.transform(x + 0.2 * (hi - lo)[:, None], lo, hi)  # a bias covering the whole window
    np.testing.assert_allclose(b[:, 1], a[:, 1], atol=1e-4)  # invisible after z-scoring
    np.testing.assert_allclose(b[:, 2] - a[:, 2], 0.2, atol=1e-5)  # the level plane shows it


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_narrow_spike_stays_visible(seed: int) -> None:
    rng = np.random.default_rng(seed)
    clean = 60.0 + rng.standard_normal(256)  # noise sigma = 1
    spiked = clean.copy()
    spiked[130] += 5.0  # a one-sample 5-sigma spike in time cell 130 // 4 = 32
    x = np.stack([clean, spiked])
    spec = feature_spec("compact")
    d = np.abs(np.diff(spec.transform(x, 0.0, 120.0), axis=0)[0, 1, :12])  # z plane, scales <= ~4
    dm = np.abs(np.diff(dataclasses.replace(spec, pooling="mean").transform(x, 0.0, 120.0), axis=0)[0, 1, :12])
    full = np.abs(np.diff(MorletBank(256, spec.scales)(zscore(x)), axis=0)[0, :12]).max()
    assert abs(int(d.max(axis=0).argmax()) - 32) <= 1  # the change is where the spike is
    assert d[:, 31:34].max() >= 0.8 * full  # max-magnitude pooling keeps the spike's peak
    assert d[:, 31:34].max() >= 3.0 * dm[:, 31:34].max()  # an average would erase most of it


def test_chunks_threads_and_out() -> None:
    spec = feature_spec("compact")
    x, lo, hi = sensor_windows(40, 256, seed=4)  # several chunks, the last one short
    whole = spec.transform(x, lo, hi)
    rows = np.concatenate([spec.transform(x[i], lo[i], hi[i]) for i in range(40)])
    np.testing.assert_array_equal(whole, rows)
    results: list[np.ndarray] = []
    threads = [threading.Thread(target=lambda: results.append(spec.transform(x, lo, hi))) for _ in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for r in results:
        np.testing.assert_array_equal(r, whole)
    out = np.empty_like(whole)
    assert spec.transform(x, lo, hi, out=out) is out
    np.testing.assert_array_equal(out, whole)
    assert spec.transform(np.empty((0, 256)), 0.0, 1.0).shape == (0, 3, 32, 64)


# ---- specs


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_spec_dict_round_trip(name: str) -> None:
    spec = feature_spec(name)
    back = FeatureSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert back == spec and back.to_dict() == spec.to_dict()
    x, lo, hi = sensor_windows(2, 256, seed=6)
    ctx = x[::-1] if spec.needs_context else None
    np.testing.assert_array_equal(back.transform(x, lo, hi, context=ctx), spec.transform(x, lo, hi, context=ctx))


def test_engine_context_sees_the_engine_not_one_sensor() -> None:
    from canmon.features import engine_context

    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 256)
    ramp = np.clip((t - 0.3) * 4, 0, 1)  # an engine transient: every engine channel rises
    engine = 50 + 10 * ramp[None, None] + rng.normal(0, 0.1, (1, 9, 256))
    engine[:, 1] = 288 + rng.normal(0, 0.1, 256)  # T1 follows the flight, not the engine
    ctx = engine_context(engine)
    assert np.corrcoef(ctx[0, 4], ramp)[0, 1] > 0.95  # T25's context shows the transient
    steady = 50 + rng.normal(0, 0.1, (1, 9, 256))
    steady[0, 6] += 10 * ramp  # a drift-like fault on T45 alone
    ctx = engine_context(steady)
    assert abs(np.corrcoef(ctx[0, 6], ramp)[0, 1]) < 0.3  # its context does not follow it
    assert abs(np.corrcoef(ctx[0, 4], ramp)[0, 1]) < 0.5  # one faulty channel barely moves the median
    missing = engine.copy()
    missing[0, 2:5] = np.nan  # lost channels are skipped
    assert np.isfinite(engine_context(missing)).all()
    # one channel of each group (what the dataset keeps): the same values as all nine's
    groups = np.concatenate([engine, steady, missing, engine[:, ::-1]])
    ch = np.array([4, 6, 3, 1])
    np.testing.assert_array_equal(engine_context(groups, channels=ch), engine_context(groups)[np.arange(4), ch])
    with pytest.raises(InputError, match="channels of shape"):
        engine_context(groups, channels=ch[:2])


def test_context_plane_needs_the_context() -> None:
    spec = feature_spec("context")
    x, lo, hi = sensor_windows(3, 256, seed=2)
    with pytest.raises(InputError, match="engine context"):
        spec.transform(x, lo, hi)
    out = spec.transform(x, lo, hi, context=x[::-1])
    assert out.shape == (3, 4, 32, 64)
    np.testing.assert_allclose(out[:, :3], feature_spec("compact").transform(x, lo, hi), atol=1e-6)


def test_residual_planes_carry_the_offset_and_where_it_is_known() -> None:
    spec = feature_spec("residual")
    assert spec.needs_residual and not feature_spec("compact").needs_residual
    x, lo, hi = sensor_windows(3, 256, seed=5)
    x = lo[:, None] + (hi - lo)[:, None] * (0.5 + 0.005 * np.random.default_rng(5).standard_normal((3, 256)))
    alone = spec.transform(x, lo, hi)  # no residual: the window's planes, nothing known
    assert alone.shape == (3, 5, 32, 64)
    np.testing.assert_allclose(alone[:, :3], feature_spec("compact").transform(x, lo, hi), atol=1e-6)
    assert not alone[:, 3:].any()
    r = np.zeros((3, 256))
    r[0, 128:] = 0.05  # an offset of 5 % of the range (10 noise sigmas) from mid-window
    r[1] = -0.05
    r[2, :100] = np.nan  # the first second not known (after a gap)
    out = spec.transform(x, lo, hi, residual=r)
    assert (out[0, 3, :, 32:] > 1.0).all() and not out[0, 3, :, :32].any()
    assert (out[1, 3] < -1.0).all()
    assert (out[:2, 4] == 1.0).all()
    known = out[2, 4]
    assert (known == known[0]).all()  # repeated over the scales
    assert not known[0, :25].any() and known[0, 25:].all()  # cells of 4 samples: 0..99 not known
    np.testing.assert_array_equal(out[:, :3], alone[:, :3])  # the window's own planes do not change
    with pytest.raises(InputError, match=r"residual has shape \(3, 100\)"):
        spec.transform(x, lo, hi, residual=r[:, :100])
    # a spec written before the residual planes (no residual_floor) still reads
    old = feature_spec("compact").to_dict()
    del old["residual_floor"]
    assert FeatureSpec.from_dict(old) == feature_spec("compact")


def test_residual_planes_match_their_definition_in_any_plane_order() -> None:
    """The residual plane is arcsinh(cell mean / noise scale / 2) where every sample of the cell is
    known; the planes land where the spec puts them, the window's own planes first or not."""
    spec = feature_spec("residual")
    x, lo, hi = sensor_windows(4, 256, seed=9)
    rng = np.random.default_rng(9)
    r = 0.02 * rng.standard_normal((4, 256))
    r[1, :37] = np.nan  # cells 0..9 not wholly known
    r[2] = np.nan
    r[3, 50], r[3, 51] = np.inf, -np.inf  # cell 12: not known
    out = spec.transform(x, lo, hi, residual=r)
    cells = r.reshape(4, 64, 4)
    known = np.isfinite(cells).all(axis=2)
    sigma = np.median(np.abs(np.diff(x, axis=1)), axis=1) / 0.6745 / np.sqrt(2.0) / (hi - lo)
    scale = np.sqrt(sigma**2 + spec.residual_floor**2)
    with np.errstate(invalid="ignore"):
        want = np.where(known, np.arcsinh(cells.mean(axis=2) / scale[:, None] / 2.0), 0.0)  # NaN cells: 0
    np.testing.assert_allclose(out[:, 3], np.repeat(want[:, None], 32, axis=1), rtol=1e-6, atol=1e-7)
    assert np.array_equal(out[:, 4, 0], known.astype(np.float32)) and not out[2, 3:].any() and not known[3, 12]
    order = ("residual", "cwt_z", "residual_known", "cwt_range", "level")
    mixed = dataclasses.replace(spec, name="mixed", planes=order).transform(x, lo, hi, residual=r)
    for i, p in enumerate(order):
        assert np.array_equal(mixed[:, i], out[:, spec.planes.index(p)]), p


def test_decimated_spec_is_the_short_spec_of_the_pair_means_with_a_full_rate_residual() -> None:
    """decimate=2 over 512 samples: the window's own planes are those of the 256-sample spec of the
    pair means, bit for bit; the residual planes still come from every sample (cells of 8 readings,
    the noise sigma from the full-rate first differences)."""
    short = feature_spec("residual")
    spec = dataclasses.replace(short, window=512, decimate=2)
    assert spec.cwt_window == 256 and spec.shape == short.shape
    x, lo, hi = sensor_windows(5, 512, seed=12)
    r = 0.01 * np.random.default_rng(12).standard_normal((5, 512))
    r[2, :40] = np.nan
    out = spec.transform(x, lo, hi, residual=r)
    pairs = x.reshape(5, 256, 2).mean(axis=2)
    np.testing.assert_array_equal(out[:, :3], short.transform(pairs, lo, hi)[:, :3])
    full_rate = dataclasses.replace(short, window=512, name="full-rate")
    np.testing.assert_array_equal(out[:, 3:], full_rate.transform(x, lo, hi, residual=r)[:, 3:])
    assert not out[2, 4, 0, :5].any() and out[2, 4, 0, 5:].all()  # 40 unknown samples: cells 0..4 of 8
    d = spec.to_dict()
    assert d["decimate"] == 2 and "decimate" not in short.to_dict()  # cards of undecimated models unchanged
    assert FeatureSpec.from_dict(json.loads(json.dumps(d))) == spec
    with pytest.raises(CanmonError, match="decimate 3 must divide the window"):
        dataclasses.replace(short, decimate=3)
    with pytest.raises(CanmonError, match="out_time <= window / decimate"):
        dataclasses.replace(short, window=64, decimate=2)
    with pytest.raises(InputError, match="window row 0 has 256 samples: expected 512"):
        spec.transform(pairs, lo, hi)


def test_tail_spec_takes_its_cwt_from_the_last_samples_and_the_rest_from_the_whole_window() -> None:
    """tail=256 over 512 samples: the CWT planes are those of the 256-sample spec of the window's
    last 256 samples, bit for bit; the level and residual planes are the 512-sample spec's (cells
    of 8 readings)."""
    short = feature_spec("residual")
    spec = dataclasses.replace(short, window=512, tail=256)
    assert spec.cwt_window == 256 and spec.shape == short.shape
    x, lo, hi = sensor_windows(5, 512, seed=13)
    x[1, :200] += 0.2 * (hi[1] - lo[1])  # a step before the tail: only the level and residual planes see it
    r = 0.01 * np.random.default_rng(13).standard_normal((5, 512))
    r[2, :40] = np.nan
    out = spec.transform(x, lo, hi, residual=r)
    np.testing.assert_array_equal(out[:, :2], short.transform(x[:, -256:], lo, hi)[:, :2])
    whole = dataclasses.replace(short, window=512, name="whole")
    np.testing.assert_array_equal(out[:, 2:], whole.transform(x, lo, hi, residual=r)[:, 2:])
    assert out[1, 2, 0, :24].mean() > out[1, 2, 0, 26:].mean() + 0.15  # the step, in the level plane
    d = spec.to_dict()
    assert d["tail"] == 256 and "tail" not in short.to_dict()
    assert FeatureSpec.from_dict(json.loads(json.dumps(d))) == spec
    with pytest.raises(CanmonError, match="tail 600 must be 0 or 1..window"):
        dataclasses.replace(spec, tail=600)
    with pytest.raises(CanmonError, match="without decimate"):
        dataclasses.replace(spec, decimate=2)


def test_pulse_before_tail_is_the_pulse_plane_of_the_samples_before_the_cwt() -> None:
    """pulse_before_tail: the 'pulse' plane's cells before the tail, bit for bit (a pulse on the
    last sample before the tail, whose deviation reads two samples of the tail, included), 0 in the
    tail's cells, where the CWT sees the pulses; the other planes as they were."""
    base = dataclasses.replace(feature_spec("residual"), window=512, tail=256,
                               planes=("cwt_range", "cwt_z", "level", "pulse", "residual", "residual_known"))
    spec = dataclasses.replace(base, planes=tuple("pulse_before_tail" if p == "pulse" else p for p in base.planes))
    rng = np.random.default_rng(21)
    x, lo, hi = 50.0 + 0.4 * rng.standard_normal((4, 512)), np.zeros(4), np.full(4, 100.0)
    for row, at in ((1, 100), (2, 255), (3, 400)):
        x[row, at] += 4.0  # 10 noise sigmas
    r = 0.01 * rng.standard_normal((4, 512))
    a, b = base.transform(x, lo, hi, residual=r), spec.transform(x, lo, hi, residual=r)
    k, cells = base.planes.index("pulse"), (512 - 256) // (512 // base.out_time)
    np.testing.assert_array_equal(b[:, k, :, :cells], a[:, k, :, :cells])
    assert not b[:, k, :, cells:].any() and a[3, k, 0, 50] > 1.0  # the tail's pulse: in 'pulse' only
    assert b[1, k, 0, 12] > 1.0 and b[2, k, 0, cells - 1] > 1.0
    np.testing.assert_array_equal(np.delete(b, k, axis=1), np.delete(a, k, axis=1))
    assert FeatureSpec.from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    with pytest.raises(CanmonError, match="pulse_before_tail needs a tail"):
        dataclasses.replace(spec, tail=0)
    with pytest.raises(CanmonError, match="pulse_before_tail needs a tail"):
        dataclasses.replace(spec, tail=250)  # 262 samples before it: no whole cells of 8


@pytest.mark.parametrize("window", [512, 500])
def test_pulse_plane_matches_its_definition_and_keeps_a_pulse_of_any_width(window: int) -> None:
    """pulse = arcsinh(maxabs over the cell of x[t] - (x[t-2] + x[t+2]) / 2, over twice the noise
    scale); a pulse of 1, 2 or 3 samples of 10 noise sigmas keeps its height in it."""
    spec = dataclasses.replace(feature_spec("residual"), window=window, decimate=2 if window == 512 else 1,
                               out_scales=16, scales=COMPACT_SCALES[::2],
                               planes=("cwt_range", "cwt_z", "level", "pulse", "residual", "residual_known"))
    rng = np.random.default_rng(4)
    sigma = 0.4
    x = 50.0 + sigma * rng.standard_normal((4, window))
    for row, width in ((1, 1), (2, 2), (3, 3)):
        x[row, 301 : 301 + width] += 10 * sigma
    out = spec.transform(x, 0.0, 100.0)
    dev = np.zeros_like(x)
    dev[:, 2:-2] = x[:, 2:-2] - (x[:, :-4] + x[:, 4:]) / 2
    noise = np.median(np.abs(np.diff(x, axis=1)), axis=1) / 0.6745 / np.sqrt(2.0) / 100.0
    scale = np.sqrt(noise**2 + spec.residual_floor**2)
    want = np.arcsinh(naive_pool(dev, 64, -1, "maxabs") / 100.0 / scale[:, None] / 2)
    np.testing.assert_allclose(out[:, 3], np.repeat(want[:, None], 16, axis=1), rtol=1e-6, atol=1e-6)
    height = 2 * np.sinh(np.abs(out[:, 3, 0]).max(axis=1)) * scale * 100.0 / sigma  # in noise sigmas
    assert height[0] < 5 and (np.abs(height[1:] - 10) < 2.5).all()
    without = dataclasses.replace(spec, planes=tuple(p for p in spec.planes if p != "pulse"))
    np.testing.assert_array_equal(np.delete(out, 3, axis=1), without.transform(x, 0.0, 100.0))


def test_spec_pickles_and_copies_after_use() -> None:
    spec = feature_spec("compact")
    x, lo, hi = sensor_windows(2, 256, seed=9)
    ref = spec.transform(x, lo, hi)  # builds the engine and its per-thread buffers
    for other in (pickle.loads(pickle.dumps(spec)), copy.deepcopy(spec), dataclasses.replace(spec)):
        assert other == spec and hash(other) == hash(spec)
        np.testing.assert_array_equal(other.transform(x, lo, hi), ref)
    assert dataclasses.asdict(spec)["scales"] == spec.scales


def test_spec_errors() -> None:
    d = feature_spec("compact").to_dict()
    with pytest.raises(CanmonError, match="missing keys \\['eps'\\]"):
        FeatureSpec.from_dict({k: v for k, v in d.items() if k != "eps"})
    with pytest.raises(CanmonError, match="unknown keys \\['colour'\\]"):
        FeatureSpec.from_dict({**d, "colour": 1})
    with pytest.raises(CanmonError, match="version 99"):
        FeatureSpec.from_dict({**d, "version": 99})
    with pytest.raises(CanmonError, match="'polar'"):
        FeatureSpec("x", planes=("polar",))
    with pytest.raises(CanmonError, match="'median'"):
        FeatureSpec("x", pooling="median")
    with pytest.raises(CanmonError, match="out_time <= window"):
        FeatureSpec("x", window=32)
    with pytest.raises(CanmonError, match="unknown feature preset 'big'"):
        feature_spec("big")
    assert feature_spec("compact").scales == COMPACT_SCALES


def test_bad_windows_name_the_row() -> None:
    spec = feature_spec("compact")
    x, lo, hi = sensor_windows(5, 256)
    with pytest.raises(InputError, match="row 0 has 255 samples: expected 256"):
        spec.transform(x[:, :255], lo, hi)
    bad = x.copy()
    bad[3, 17] = np.nan
    with pytest.raises(InputError, match="row 3 contains NaN"):
        spec.transform(bad, lo, hi)
    bad[3, 17] = np.inf
    with pytest.raises(InputError, match="row 3"):
        spec.transform(bad, lo, hi)
    bad[3, 17] = -np.inf
    bad[4, 3] = np.inf  # +inf and -inf: a NaN sum, still the first bad row
    with pytest.raises(InputError, match="row 3"):
        spec.transform(bad, lo, hi)
    ragged = [x[0], x[1], x[2, :100], x[3]]
    with pytest.raises(InputError, match="row 2 has shape \\(100,\\)"):
        spec.transform(ragged, 0.0, 1.0)
    with pytest.raises(InputError, match="row 4"):
        spec.transform(x, lo, np.r_[hi[:4], lo[4]])
    with pytest.raises(InputError, match="expected"):
        spec.transform(x, lo[:3], hi[:3])


# ---- the paper's image


def test_paper_image() -> None:
    x, _, _ = sensor_windows(3, 256, seed=8)
    img = paper_image(x[0])
    assert img.shape == (3, 224, 224) and img.dtype == np.float32
    assert img.min() >= 0.0 and img.max() <= 1.0 and img.max() > img.min()
    batch = paper_images(x)
    assert batch.shape == (3, 3, 224, 224)
    np.testing.assert_array_equal(batch[0], img)
    flat = paper_image(np.full(256, 5.0))  # zero scalogram -> the colour of 0.5 everywhere
    np.testing.assert_allclose(flat, jet(np.full((224, 224), 0.5)))
    with pytest.raises(InputError):
        paper_image(x)


def test_jet_matches_matplotlib() -> None:
    cm = pytest.importorskip("matplotlib").colormaps["jet"]
    v = np.linspace(0.0, 1.0, 1001)
    np.testing.assert_allclose(jet(v).T, cm(v)[:, :3], atol=1e-6)
