"""The bounds a validation's counts show (canmon.confidence), against their textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from canmon.confidence import assess, hours_to_show, lines, proportion_lower, rate_upper


def test_no_false_alarm_in_t_hours_bounds_the_rate_at_three_over_t() -> None:
    assert rate_upper(0, 0.27) == pytest.approx(-math.log(0.05) / 0.27, rel=1e-9)  # the "rule of three"
    assert rate_upper(0, 0.0) == math.inf
    assert hours_to_show(0.1) == pytest.approx(29.957, abs=1e-3)


def test_the_poisson_bound_covers_the_true_rate_at_least_95_percent_of_the_time() -> None:
    rng = np.random.default_rng(5)
    for rate, hours in [(4.0, 0.27), (0.5, 10.0), (2.0, 3.0)]:
        counts = rng.poisson(rate * hours, 4000)
        covered = np.mean([rate_upper(int(k), hours) >= rate for k in counts])
        assert covered >= 0.95  # exact, hence conservative (a short time: every count bounds above the rate)


def test_the_detection_bound_is_clopper_pearsons() -> None:
    assert proportion_lower(120, 120) == pytest.approx(0.05 ** (1 / 120), rel=1e-9)  # all detected: alpha^(1/n)
    assert proportion_lower(0, 120) == 0.0
    assert 0.94 < proportion_lower(119, 120) < 0.99
    rng = np.random.default_rng(6)
    p, n = 0.97, 200
    covered = np.mean([proportion_lower(int(k), n) <= p for k in rng.binomial(n, p, 3000)])
    assert covered >= 0.95


def test_a_validation_that_cannot_show_the_target_says_so_and_one_that_can_does_not() -> None:
    short = {"fault_free_hours": 0.27, "false_alarms_fault_free": 0, "detected": 119, "faults": 120}
    b = assess(short, 0.1)
    assert b["shows_target"] is False and b["false_alarms_per_hour_upper"] == pytest.approx(11.095, abs=1e-3)
    text = "\n".join(lines(b, 0.27))
    assert "at most 11 an hour" in text and "cannot show the target of 0.1" in text and "30 healthy hours" in text
    long = {**short, "fault_free_hours": 40.0}
    b = assess(long, 0.1)
    assert b["shows_target"] is True and "cannot show" not in "\n".join(lines(b, 40.0))
