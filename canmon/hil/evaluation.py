"""The pure part of the rig: SensorHealth frames of one flight, checked against a scenario's expectations.

Times are seconds of flight. A detection delay is the flight time of the first ``SensorHealth`` frame
that shows the expected class minus the onset of its injection (where the emulator put it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from canmon.channels import INDEX, NAMES
from canmon.health import Health
from canmon.hil.scenario import HilScenario

__all__ = ["FLAGS_OK", "ExpectationResult", "Flag", "HealthSample", "evaluate"]

FLAGS_OK = (Health.normal, Health.not_available)  # every other health state is a flag


@dataclass(frozen=True)
class HealthSample:
    """One SensorHealth frame as heard by the harness: its flight time, its arrival on the wall clock
    (seconds after the wall-clock time of sample 0), and the nine states."""

    t: float
    wall: float
    states: tuple[Health, ...]


@dataclass(frozen=True)
class Flag:
    """A stretch of time in which one channel showed a fault or signal_lost that no expectation explains."""

    channel: str
    state: str
    t: float


@dataclass
class ExpectationResult:
    channel: str
    expected: str
    within_s: float
    injected: str
    start_s: float
    onset_s: float | None  # where the emulator put it; None: it never obeyed the command
    seen: str | None  # the first flag on the channel at or after the onset
    seen_s: float | None
    delay_s: float | None  # first frame showing the expected class - onset
    latency_s: float | None  # the same on the harness's wall clock (arrival of that frame)
    passed: bool
    reason: str


def evaluate(scenario: HilScenario, onsets: Sequence[float | None], health: Sequence[HealthSample],
             end_s: float) -> tuple[list[ExpectationResult], list[Flag], list[str]]:
    """Check the SensorHealth frames of one flight (``t`` <= ``end_s``) against the expectations.

    ``onsets[i]`` is the flight time at which injection i started (None: never). Returns the
    expectation results, the unexplained flags, and channels that never reported ``normal``
    (a monitor that never classified anything would pass a fault-free flight otherwise). A flag on
    the channel of an injection that no expectation checks (a scenario written for ``canmon
    emulate``: faults, no ``[[expect]]``) is explained from that injection's onset on, whatever its class.
    """
    health = [h for h in health if h.t <= end_s + 1e-9]
    results: list[ExpectationResult] = []
    explained: dict[int, tuple[Health | None, float]] = {}  # channel -> (class, None: any; from time)
    checked = {e.channel for e in scenario.expectations}
    for inj, onset in zip(scenario.injections, onsets):
        ch = INDEX[inj.channel]
        if inj.channel not in checked and onset is not None and onset < explained.get(ch, (None, math.inf))[1]:
            explained[ch] = (None, onset)
    for e in scenario.expectations:
        i = scenario.injection_for(e)
        inj, onset = scenario.injections[i], onsets[i]
        ch = INDEX[e.channel]
        seen = seen_s = delay = latency = None
        if onset is None:
            reason = "the emulator never obeyed the FaultInject"
        else:
            explained[ch] = (Health(int(e.fault)), onset)
            after = [h for h in health if h.t >= onset - 1e-9]
            first_flag = next((h for h in after if h.states[ch] not in FLAGS_OK), None)
            if first_flag is not None:
                seen, seen_s = first_flag.states[ch].name, first_flag.t - onset
            hit = next((h for h in after if h.states[ch] == Health(int(e.fault))), None)
            if hit is not None:
                delay = hit.t - onset
                latency = hit.wall - onset if math.isfinite(hit.wall) else None
            before = [h for h in health if h.t < onset - 1e-9]
            if before and before[-1].states[ch] not in FLAGS_OK:
                reason = f"already {before[-1].states[ch].name} before the onset"
            elif hit is None:
                reason = f"{e.fault.name} never shown" + (f"; {seen} after {seen_s:.2f} s" if seen else "")
            elif seen != e.fault.name:
                reason = f"{seen} shown first, after {seen_s:.2f} s"
            elif delay is not None and delay > e.within_s + 1e-9:
                reason = f"late: {delay:.2f} s > {e.within_s:g} s"
            else:
                reason = ""
        results.append(ExpectationResult(
            channel=e.channel, expected=e.fault.name, within_s=e.within_s, injected=inj.describe(),
            start_s=inj.start_s,
            onset_s=onset, seen=seen, seen_s=seen_s, delay_s=delay, latency_s=latency, passed=not reason,
            reason=reason))
    flags: list[Flag] = []
    prev: list[Health | None] = [None] * len(NAMES)
    for h in health:
        for ch, s in enumerate(h.states):
            if s not in FLAGS_OK and s != prev[ch]:
                ok = ch in explained and explained[ch][0] in (None, s) and h.t >= explained[ch][1] - 1e-9
                if not ok:
                    flags.append(Flag(NAMES[ch], s.name, h.t))
            prev[ch] = s
    first_onset = min((o for o in onsets if o is not None), default=end_s)
    ever_normal = {ch for h in health if h.t <= first_onset + 1e-9 for ch, s in enumerate(h.states)
                   if s == Health.normal}
    never = [NAMES[ch] for ch in range(len(NAMES)) if ch not in ever_normal]
    return results, flags, never
