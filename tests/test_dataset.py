"""The labelled windows: a dataset restricted to some channels."""

from __future__ import annotations

import numpy as np
import pytest

from canmon.channels import INDEX, NAMES
from canmon.dataset import simulate_windows
from canmon.health import FaultClass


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
