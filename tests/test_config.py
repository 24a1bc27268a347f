"""The monitor's settings: the user's (MonitorConfig) and the bundle's (Thresholds), built from flat ones."""

from __future__ import annotations

from dataclasses import fields

import pytest

from canmon.monitor import MonitorConfig, Thresholds


def test_a_user_sets_a_handful_the_rest_are_the_bundles() -> None:
    own = {f.name for f in fields(MonitorConfig)}
    assert len(own) <= 12 and "thresholds" in own
    assert not own & {f.name for f in fields(Thresholds)}
    assert MonitorConfig().thresholds == Thresholds()


def test_flat_settings_go_where_they_belong() -> None:
    cfg = MonitorConfig.of(hop_s=0.5, confirm=3, residual_sigmas=3.5, tail_scale=(1.0,) * 9, not_available=("P5",))
    assert (cfg.hop_s, cfg.confirm, cfg.not_available) == (0.5, 3, ("P5",))
    assert cfg.thresholds == Thresholds(residual_sigmas=3.5, tail_scale=(1.0,) * 9)
    assert MonitorConfig.of() == MonitorConfig()


def test_an_unknown_setting_is_named() -> None:
    with pytest.raises(ValueError, match="unknown monitor settings confirm_everything, thresholds"):
        MonitorConfig.of(confirm_everything=1, thresholds=Thresholds())
