"""The labelled windows: a dataset restricted to some channels."""

from __future__ import annotations

import numpy as np
import pytest

from canmon.channels import INDEX, NAMES
from canmon.health import FaultClass
from canmon.sim.dataset import Dataset, simulate_windows


def test_windows_of_chosen_channels_only() -> None:
    pla = INDEX["PLA"]
    ds = simulate_windows(25, seed=41, classes=(FaultClass.normal, FaultClass.drift), channels=(pla,))
    assert np.bincount(ds.label, minlength=7).tolist() == [25, 0, 0, 0, 0, 25, 0]
    assert set(ds.channel.tolist()) == {pla}
    assert len(np.unique(ds.run)) == len(ds)  # a drift run on the lever has no healthy lever window
    drift = ds.label == FaultClass.drift
    assert (ds.snr[drift] > 0).all() and (ds.onset[drift] >= 0).all()
    two = simulate_windows(10, seed=42, channels=(INDEX["T1"], INDEX["P3"]))
    assert set(two.channel.tolist()) == {INDEX["T1"], INDEX["P3"]}
    assert np.bincount(two.label, minlength=7).tolist() == [10] * 7


def test_all_nine_channels_named_are_the_default_windows() -> None:
    a = simulate_windows(6, seed=43)
    b = simulate_windows(6, seed=43, channels=tuple(range(len(NAMES))))
    assert np.array_equal(a.x, b.x) and np.array_equal(a.label, b.label) and np.array_equal(a.channel, b.channel)


@pytest.mark.parametrize("bad", [(), (9,), (-1,), (0, 0)])
def test_bad_channel_choice_is_refused(bad: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="channels"):
        simulate_windows(2, seed=1, channels=bad)


def test_fault_onsets_lie_where_asked_and_joined_sets_keep_runs_apart() -> None:
    default = simulate_windows(20, seed=44)
    fault = default.label != FaultClass.normal
    assert default.onset[fault].min() >= 0.10 * 256 and default.onset[fault].max() <= 0.75 * 256
    assert (default.onset[~fault] == -1).all()
    late = simulate_windows(20, seed=45, classes=(FaultClass.bias, FaultClass.spike), onset_range=(0.75, 0.95))
    assert np.bincount(late.label, minlength=7).tolist() == [0, 0, 0, 20, 20, 0, 0]
    assert late.onset.min() >= 192 and late.onset.max() <= 243 and late.onset.max() > 0.75 * 256 + 10
    both = Dataset.concatenate(default, late)
    assert len(both) == len(default) + len(late) and both.window == 256
    assert np.array_equal(both.x[len(default):], late.x) and np.array_equal(both.label[: len(default)], default.label)
    assert not set(both.run[: len(default)].tolist()) & set(both.run[len(default):].tolist())
    with pytest.raises(ValueError, match="onset_range"):
        simulate_windows(2, seed=1, onset_range=(0.8, 0.5))
    with pytest.raises(ValueError, match="512 samples cannot be joined"):
        Dataset.concatenate(default, simulate_windows(1, window=512, seed=1))


def test_the_late_onsets_are_every_fault_class_but_drift() -> None:
    from canmon.train.data import LATE_CLASSES, production_splits

    assert FaultClass.drift not in LATE_CLASSES and FaultClass.normal not in LATE_CLASSES and len(LATE_CLASSES) == 5
    s = production_splits(per_class=2, val_per_class=1, late_per_class=3)
    late = s.train.subset(np.arange(14, len(s.train)))  # after the 2 a class of the dataset's own onsets
    assert np.bincount(late.label, minlength=7).tolist() == [0, 3, 3, 3, 3, 0, 3]
    assert late.onset.min() >= 0.75 * 256 and s.train.onset[:14].max() <= 0.75 * 256


def test_the_lever_windows_and_a_later_end_of_the_late_onsets() -> None:
    from canmon.train.data import LEVER_CLASSES, production_splits

    s = production_splits(per_class=2, val_per_class=1, late_per_class=3, lever_per_class=4,
                          late_onsets=(0.9, 0.98))
    late = s.train.subset(np.arange(14, 14 + 15))
    assert late.onset.min() >= int(0.9 * 256) and late.onset.max() <= 0.98 * 256 and late.onset.max() > 0.95 * 256
    lever = s.train.subset(np.arange(14 + 15, len(s.train)))
    assert len(lever) == 4 * len(LEVER_CLASSES) and (lever.channel == NAMES.index("PLA")).all()
    assert np.bincount(lever.label, minlength=7).tolist() == [4, 0, 0, 0, 4, 4, 0]
