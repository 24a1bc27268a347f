"""What a validation's counts can show: exact one-sided bounds on the false-alarm rate and the detection
rate, and how many healthy hours it would take to show the target false-alarm rate.

A validation of a quarter of an hour with no false alarm does not show a rate of 0.1 an hour: a
monitor raising 4 an hour passes it one time in three. The report says what the counts bound
(Poisson for alarms in hours, Clopper-Pearson for detections out of faults), so that a user reads
"0 false alarms in 0.27 h" as "at most 11 an hour", and knows what more recordings would buy.
"""

from __future__ import annotations

import math
from typing import Any

CONFIDENCE = 0.95


def rate_upper(events: int, hours: float, confidence: float = CONFIDENCE) -> float:
    """The exact upper bound on an hourly rate of which ``events`` were seen in ``hours`` (Poisson)."""
    from scipy.stats import chi2

    if hours <= 0:
        return math.inf
    return float(chi2.ppf(confidence, 2 * (events + 1)) / 2 / hours)


def proportion_lower(successes: int, trials: int, confidence: float = CONFIDENCE) -> float:
    """The exact lower bound on a proportion of which ``successes`` of ``trials`` were seen (Clopper-Pearson)."""
    from scipy.stats import beta

    if trials <= 0 or successes <= 0:
        return 0.0
    return float(beta.ppf(1 - confidence, successes, trials - successes + 1))


def hours_to_show(rate: float, confidence: float = CONFIDENCE) -> float:
    """Healthy hours without a false alarm that show a rate below ``rate`` at ``confidence``."""
    return -math.log(1 - confidence) / rate if rate > 0 else math.inf


def assess(campaign: dict[str, Any], target_per_hour: float, confidence: float = CONFIDENCE) -> dict[str, Any]:
    """The bounds a validation campaign's summary (``canmon.hil.campaign.summarise``) shows, against the
    false-alarm target the thresholds were set for."""
    hours = float(campaign["fault_free_hours"])
    upper = rate_upper(int(campaign["false_alarms_fault_free"]), hours, confidence)
    return {
        "confidence": confidence,
        "false_alarms_per_hour_upper": round(upper, 4),
        "detection_rate_lower": round(proportion_lower(int(campaign["detected"]), int(campaign["faults"]),
                                                       confidence), 4),
        "target_false_alarms_per_hour": target_per_hour,
        "shows_target": bool(upper <= target_per_hour),
        "hours_to_show_target": round(hours_to_show(target_per_hour, confidence), 1),
    }


def lines(bounds: dict[str, Any], hours: float) -> list[str]:
    """The report's lines of what the validation shows (and, where it cannot show the target, why)."""
    pc = f"{100 * bounds['confidence']:.0f} %"
    out = [f"  at {pc} confidence: false alarms at most {bounds['false_alarms_per_hour_upper']:.2g} an hour, "
           f"detection at least {100 * bounds['detection_rate_lower']:.1f} %"]
    if not bounds["shows_target"]:
        out.append(f"  the {hours:.2f} h held out cannot show the target of {bounds['target_false_alarms_per_hour']:g} "
                   f"false alarms an hour: that takes {bounds['hours_to_show_target']:.0f} healthy hours held out "
                   "without one; replay more recordings of the engine with this bundle "
                   "(canmon replay LOG ... --model DIR --healthy: every flag a false alarm, the rate bounded) "
                   "before trusting that rate")
    return out
