"""The shared-input decoupling of the residual evidence (canmon.redundancy.nuisance): found in healthy
block means, taken out leave-one-out so a single channel's fault keeps its size, and read from a
learned bundle's residual card."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from canmon.channels import NAMES
from canmon.errors import ModelError
from canmon.redundancy.nuisance import MAX_DIRECTIONS, Nuisance
from canmon.redundancy.residual import DEFAULT_RESIDUAL, ResidualModel

N = len(NAMES)
SCALE = np.linspace(0.005, 0.02, N)  # the model's own error per channel, units of R
USED = np.array([False] + [True] * (N - 1))  # the lever aside, as canmon learn fits it
# a flight-condition-like input: temperatures one way, pressures the other (model-error units)
SHARED = np.array([0.0, 0.6, 0.05, 0.15, 0.35, -0.3, 0.3, 0.1, -0.55])
SHARED /= np.linalg.norm(SHARED)


def healthy_means(n: int, rng: np.random.Generator, shared: float = 1.5, own: float = 0.2) -> np.ndarray:
    """n block means in units of R: a per-block amount of the shared direction plus each channel's own error."""
    z = rng.normal(0, shared, (n, 1)) * SHARED + rng.normal(0, own, (n, N))
    return z * SCALE


def test_fit_finds_the_shared_direction_and_nothing_in_independent_errors() -> None:
    rng = np.random.default_rng(0)
    nui = Nuisance.fit(healthy_means(200, rng), SCALE, USED)
    assert nui.directions.shape == (1, N) and nui.directions[0, 0] == 0.0
    assert abs(float(nui.directions[0] @ SHARED)) > 0.99
    assert nui.energy[0] > 0.8
    none = Nuisance.fit(rng.normal(0, 0.2, (200, N)) * SCALE, SCALE, USED)
    assert none.directions.shape == (0, N)
    r = rng.normal(size=(5, N))
    assert none.remove(r) is r  # changes nothing


def test_at_most_max_directions_and_too_few_blocks_give_none() -> None:
    rng = np.random.default_rng(1)
    # four strong, well-separated shared inputs: only MAX_DIRECTIONS are ever taken out
    basis = np.linalg.qr(rng.normal(size=(N - 1, 4)))[0].T
    z = np.zeros((400, N))
    z[:, 1:] = (rng.normal(size=(400, 4)) * [8.0, 4.0, 2.0, 1.0]) @ basis
    assert len(Nuisance.fit(z * SCALE, SCALE, USED).directions) <= MAX_DIRECTIONS
    assert len(Nuisance.fit(healthy_means(N, rng), SCALE, USED).directions) == 0  # 9 blocks: too few to tell


def test_remove_takes_out_the_shared_input_and_leaves_a_sensor_fault_its_size() -> None:
    rng = np.random.default_rng(2)
    nui = Nuisance.fit(healthy_means(300, rng), SCALE, USED)
    offset = 3.0 * SHARED * SCALE  # a flight condition the fit never saw: every channel off together
    cleaned = nui.remove(offset[None])[0]
    assert np.all(np.abs(cleaned / SCALE) < 0.1 * np.abs(offset / SCALE).max())
    for ch in range(1, N):
        fault = np.zeros(N)
        fault[ch] = 5.0 * SCALE[ch]  # five of the model's own errors on one channel
        got = nui.remove((offset + fault)[None])[0] / SCALE
        assert got[ch] == pytest.approx(5.0, abs=0.3)  # leave-one-out: the fault does not hide itself
        assert np.abs(np.delete(got, ch)).max() < abs(got[ch])  # still the strongest evidence


def test_unknown_and_left_out_channels_stay_as_they_are_and_the_rest_still_decouple() -> None:
    rng = np.random.default_rng(3)
    nui = Nuisance.fit(healthy_means(300, rng), SCALE, USED)
    r = (2.0 * SHARED * SCALE)[None].repeat(2, axis=0)
    r[0, 4] = np.nan  # not known
    left = np.zeros(N, bool)
    left[8] = True
    got = nui.remove(r, left)
    assert np.isnan(got[0, 4]) and got[0, 8] == r[0, 8] and got[1, 8] == r[1, 8]
    u = nui.directions[0]
    for row, gone in ((0, [4, 8]), (1, [8])):
        others = (u**2).sum() - (u[gone] ** 2).sum() - u**2  # what the other known channels carry
        z = got[row] / SCALE
        for ch in set(range(1, N)) - set(gone):
            if others[ch] >= u[ch] ** 2:
                assert abs(z[ch]) < 0.3, (row, ch)  # decoupled by the channels still known
            else:
                assert got[row, ch] == r[row, ch], (row, ch)  # the others carry too little of it


def test_a_shared_error_that_is_mostly_one_channels_is_not_kept() -> None:
    rng = np.random.default_rng(5)
    lone = np.zeros(N)
    lone[1], lone[4], lone[8] = 0.85, 0.4, 0.35  # T1 carries 72 % of it: T1's own error, echoed
    lone /= np.linalg.norm(lone)
    z = rng.normal(0, 2.0, (300, 1)) * lone + rng.normal(0, 0.2, (300, N))
    assert len(Nuisance.fit(z * SCALE, SCALE, USED).directions) == 0
    assert len(Nuisance.fit(healthy_means(300, rng), SCALE, USED).directions) == 1  # 36 % at most: kept


def test_a_direction_that_is_mostly_one_channel_does_not_decouple_it() -> None:
    d = np.zeros((1, N))
    d[0, 3], d[0, 5] = 0.95, np.sqrt(1 - 0.95**2)
    nui = Nuisance(d, SCALE)
    r = np.zeros((1, N))
    r[0, 3] = 4 * SCALE[3]
    assert nui.remove(r)[0, 3] == r[0, 3]  # NH's own error, not a shared input: it keeps its evidence


def test_the_residual_card_carries_it_and_a_broken_one_is_refused(tmp_path: Path) -> None:
    assert ResidualModel.load().nuisance is None  # the shipped model: fit all over the envelope, none
    rng = np.random.default_rng(4)
    nui = Nuisance.fit(healthy_means(300, rng), SCALE, USED)
    npz = tmp_path / DEFAULT_RESIDUAL.name
    shutil.copyfile(DEFAULT_RESIDUAL, npz)
    card = json.loads(DEFAULT_RESIDUAL.with_suffix(".json").read_text())
    card["nuisance"] = nui.to_card()
    npz.with_suffix(".json").write_text(json.dumps(card))
    loaded = ResidualModel.load(npz).nuisance
    assert loaded is not None and np.allclose(loaded.directions, nui.directions, atol=1e-6)
    r = healthy_means(4, rng)
    assert np.allclose(loaded.remove(r), nui.remove(r), atol=1e-6)
    card["nuisance"] = {"directions": [[1.0, 2.0]], "scale": list(SCALE)}
    npz.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="nuisance"):
        ResidualModel.load(npz)
