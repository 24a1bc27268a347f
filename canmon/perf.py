"""What the benchmarks share: the machine's name, two timers, one flight's monitor hops, and a slowed classifier.

``measure`` times several cases in turns (each round runs every case for a while, so a change of
machine load during the run hits them alike) and reports medians and minima, wall clock and thread
CPU; ``median_ms`` is the plain median of a fixed number of calls. ``hop_windows`` gives the windows
of a simulated flight, one group of nine per monitor hop, with their residuals: the inputs
``tools/bench/bench_inference.py``, ``bench_against.py`` and ``profile_classify.py`` time.
Torch-free: the training code's evaluation uses it too. ``SlowClassifier`` makes the monitor's
classification as slow as a slower CPU would (the tests and ``tools/bench/measure_shedding.py`` of
load shedding). ``worktree`` checks out another commit for the benchmarks that time it beside this one.
"""

from __future__ import annotations

import os
import platform
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FLIGHT", "SlowClassifier", "cpu_model", "hop_windows", "machine", "measure", "median_ms"]

# a 120 s random flight with a bias, a spike and a periodic disturbance: real emulator readings
FLIGHT: dict[str, Any] = {
    "seed": 21, "manoeuvre": {"kind": "random"},
    "faults": [{"channel": "T45", "class": "bias", "start_s": 30, "duration_s": 20},
               {"channel": "NH", "class": "spike", "start_s": 60, "duration_s": 5},
               {"channel": "P3", "class": "periodic_disturbance", "start_s": 80, "duration_s": 20}],
}


def cpu_model() -> str:
    """The CPU's model name: /proc/cpuinfo's, else lscpu's, else what the platform module says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> str:
    """``"<CPU model>, <n> cores"``."""
    return f"{cpu_model()}, {os.cpu_count()} cores"


def measure(cases: dict[str, Callable[[], object]], min_time: float, rounds: int = 5) -> dict[str, dict[str, float]]:
    """Median wall and thread-CPU milliseconds per call, the wall minimum and the number of calls, per case.

    The cases take turns for ``rounds`` rounds of ``min_time / rounds`` seconds each (at least 4 calls),
    so a change of machine load during the run affects them alike. Each case is called once first.
    """
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    for fn in cases.values():
        fn()
    for _ in range(rounds):
        for name, fn in cases.items():
            start = time.perf_counter()
            done = 0
            while done < 4 or time.perf_counter() - start < min_time / rounds:
                c0, t0 = time.thread_time(), time.perf_counter()
                fn()
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.thread_time() - c0)
                done += 1
    return {
        k: {
            "median_ms": float(np.median(wall[k])) * 1e3,
            "min_ms": float(np.min(wall[k])) * 1e3,
            "cpu_median_ms": float(np.median(cpu[k])) * 1e3,
            "runs": len(wall[k]),
        }
        for k in cases
    }


def median_ms(fn: Callable[[], object], reps: int = 200, warmup: int = 20) -> float:
    """Median wall milliseconds of ``reps`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e3)


def hop_windows(window: int, hop: int = 25, seconds: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """(hops, 9, window) readings of ``FLIGHT``, one group of nine windows per monitor hop from the
    first with the residual's whole history, and (hops, 9, window) their residuals (the shipped
    residual model's)."""
    from canmon.redundancy.planes import window_residuals
    from canmon.redundancy.residual import HISTORY, ResidualModel
    from canmon.sim.scenario import parse_scenario
    from canmon.sim.simulation import run_scenario

    reading = run_scenario(parse_scenario(FLIGHT), seconds).reading  # (n, 9)
    model = ResidualModel.load()
    ends = np.arange(HISTORY - 1 + window, len(reading) + 1, hop)
    hist = np.stack([reading[e - (HISTORY - 1 + window) : e] for e in ends])
    residual = window_residuals(model, hist, window)  # (hops, window, 9)
    return hist[:, -window:].transpose(0, 2, 1), residual.transpose(0, 2, 1)


class SlowClassifier:
    """A classifier (``canmon.classifier.Classifier``) whose every ``classify`` call takes at least
    ``per_window_s`` per window: the real call, then the rest of that time spent sleeping (``busy=False``:
    the GIL free meanwhile, a cost of a slow device) or computing in Python (``busy=True``: thread CPU time,
    holding the GIL as the interpreter's own work does, the way a CPU that many times slower would). Every
    other attribute is the wrapped classifier's."""

    def __init__(self, inner: Any, per_window_s: float, busy: bool = False) -> None:
        self.inner = inner
        self.per_window_s = per_window_s
        self.busy = busy
        self.calls = 0
        self.windows = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def classify(self, windows: np.ndarray, channel: np.ndarray, context: np.ndarray | None = None,
                 residual: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        clock = time.thread_time if self.busy else time.perf_counter
        until = clock() + self.per_window_s * len(windows)
        extra = {k: v for k, v in (("context", context), ("residual", residual)) if v is not None}
        out = self.inner.classify(windows, channel, **extra)
        self.calls += 1
        self.windows += len(windows)
        if self.busy:
            x = 0
            while clock() < until:
                for i in range(200):
                    x += i
        else:
            time.sleep(max(0.0, until - clock()))
        return out


def worktree(ref: str) -> Path:
    """build/bench-against/<ref>: that commit's tree (a git worktree of this checkout, made once, reused)."""
    from canmon.paths import ROOT

    path = ROOT / "build" / "bench-against" / ref
    if not (path / "canmon").is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--force", "--detach", str(path), ref],
                       check=True, capture_output=True)
    return path
