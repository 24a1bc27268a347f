"""Reporting a run of scenarios: the pass/fail table and the JSON result document."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from canmon import __version__
from canmon.hil.result import ScenarioResult

__all__ = ["format_table", "results_document"]


def _s(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f} s"


def format_table(results: Sequence[ScenarioResult]) -> str:
    """The pass/fail table: a row per expectation and per check; the last column says why."""
    w = max([len("scenario")] + [len(r.name) for r in results])
    head = (f"{'scenario':{w}s}  {'check':30s} {'result':6s} {'onset':>7s} {'seen':>20s} {'delay':>7s} "
            f"{'limit':>7s} {'wall':>7s}  note")
    lines = [head, "-" * (len(head) + 20)]
    for r in results:
        name = r.name
        for e in r.expectations:
            lines.append(f"{name:{w}s}  {e.channel + ' ' + e.expected:30s} {'PASS' if e.passed else 'FAIL':6s} "
                         f"{_s(e.onset_s):>7s} {e.seen or 'nothing':>20s} {_s(e.delay_s):>7s} {_s(e.within_s):>7s} "
                         f"{_s(e.latency_s):>7s}  {e.reason or e.injected}")
            name = ""
        for check, ok, detail in r.checks():
            lines.append(f"{name:{w}s}  {check:30s} {'PASS' if ok else 'FAIL':6s} {'':>7s} {'':>20s} {'':>7s} "
                         f"{'':>7s} {'':>7s}  {detail}")
            name = ""
    n_ok = sum(r.passed for r in results)
    lines.append(f"{n_ok}/{len(results)} scenarios passed" + ("" if n_ok == len(results) else
                 "; FAILED: " + ", ".join(r.name for r in results if not r.passed)))
    return "\n".join(lines)


def _percentile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return math.nan
    k = (len(s) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def results_document(results: Sequence[ScenarioResult], *, bus: dict[str, Any]) -> dict[str, Any]:
    """The JSON result: every scenario in full, and detection delays per class."""
    delays: dict[str, list[float]] = {}
    for r in results:
        for e in r.expectations:
            if e.delay_s is not None:
                delays.setdefault(e.expected, []).append(round(e.delay_s, 4))
    return {
        "format": "canmon-hil-result", "format_version": 1, "canmon_version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "passed": bool(results) and all(r.passed for r in results),
        "scenarios_passed": sum(r.passed for r in results), "scenarios": len(results),
        "bus": bus,
        "delays_s": {k: {"n": len(v), "max": max(v), "p95": round(_percentile(v, 0.95), 4), "all": v}
                     for k, v in sorted(delays.items())},
        "results": [{**asdict(r), "checks": [{"check": c, "passed": ok, "detail": d} for c, ok, d in r.checks()]}
                    for r in results],
    }

