"""A detection campaign on recorded healthy data: faults injected into the recordings, the monitor run
over them, the campaign's table (:mod:`canmon.hil.campaign`'s ``summarise`` and ``markdown``).

The recordings are an engine's own healthy signals (``canmon learn``'s held-out part, or the logs
``canmon campaign --healthy`` is given). Each fault case is a 20 s slice of a recording with one fault
from the fault table (``canmon.sim.faults.random_fault``: the same classes, sizes, slopes and
frequencies as canmon's own campaign, onset 6-10 s, on a channel drawn at random) applied to the
recorded reading with that channel's noise sigma; each fault-free case a 120 s slice as it was
recorded. The slices are encoded to frames (``Codec.encode_sensor_batch``) and fed to a monitor
built from a bundle, as ``canmon replay`` builds it.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import DT, HI, LO, NAMES
from canmon.health import FAULTS
from canmon.hil.campaign import CLEAN_FLIGHT_S, FAULT_FLIGHT_S, START, snr_of
from canmon.sim.faults import Fault, clear_of_rails, random_fault

__all__ = ["RecordedCase", "classes_found", "fly_recorded", "recorded_cases", "run_recorded"]


@dataclass(frozen=True)
class RecordedCase:
    """One slice of a recording: which segment, from which sample, how long, with which fault."""

    flight: int
    segment: int
    start: int  # first sample of the slice in its segment
    duration_s: float
    fault: Fault | None


def recorded_cases(lengths: list[int], n_faults: int, hours: float | None, seed: int,
                   channels: tuple[str, ...] = NAMES) -> list[RecordedCase]:
    """``n_faults`` fault slices of 20 s (the classes in turn, channels drawn from ``channels``) at random
    places of the segments (``lengths``: samples each), and fault-free slices of 120 s laid end to end
    over them (``hours`` of them at most; None: all there are)."""
    rng = np.random.default_rng(seed)
    n_fault = int(round(FAULT_FLIGHT_S / DT))
    room = [max(0, n - n_fault) for n in lengths]
    if n_faults and not any(room):
        raise ValueError(f"no segment is {FAULT_FLIGHT_S:g} s long: nothing to inject faults into")
    weights = np.array(room, float) / max(1, sum(room))
    cases = []
    for i in range(n_faults):
        seg = int(rng.choice(len(lengths), p=weights))
        start = int(rng.integers(0, room[seg] + 1))
        kind = FAULTS[i % len(FAULTS)]
        ch = channels[int(rng.integers(len(channels)))]
        onset = float(np.round(rng.uniform(6.0, 10.0), 2))
        cases.append(RecordedCase(i, seg, start, FAULT_FLIGHT_S, random_fault(kind, ch, onset, rng)))
    n_clean = int(round(CLEAN_FLIGHT_S / DT))
    budget = None if hours is None else int(np.ceil(hours * 3600 / CLEAN_FLIGHT_S))
    k = 0
    for seg, n in enumerate(lengths):
        for start in range(0, n - n_clean + 1, n_clean):
            if budget is not None and k >= budget:
                break
            cases.append(RecordedCase(n_faults + k, seg, start, CLEAN_FLIGHT_S, None))
            k += 1
    return cases


def _slice(case: RecordedCase, segments: list[np.ndarray], sigmas: list[np.ndarray],
           rng: np.random.Generator) -> tuple[np.ndarray, Fault | None]:
    """The case's readings (T, 9), its fault applied to the recorded reading (kept clear of the rails)."""
    n = int(round(case.duration_s / DT))
    reading = np.array(segments[case.segment][case.start : case.start + n], np.float64)
    f = case.fault
    if f is None:
        return reading, None
    ch = NAMES.index(f.channel)
    t = np.arange(n) * DT
    f = clear_of_rails(f, t, reading[:, ch])
    reading[:, ch] = np.clip(f.apply(t, reading[:, ch], float(sigmas[case.segment][ch]), rng), LO[ch], HI[ch])
    return reading, f


def run_recorded(args: tuple[list[RecordedCase], list[np.ndarray], list[np.ndarray], str, int, bool]
                 ) -> list[dict[str, Any]]:
    """Cases through a monitor built from a bundle: (cases, segments, sigmas, bundle folder, seed, traces)
    -> a record per case, as :func:`canmon.hil.campaign.run_batch` makes them; with ``traces``, each
    record also holds every hop's evidence and the model's own error (noise sigmas), ``(hops, 2, 9)``."""
    cases, segments, sigmas, bundle, seed, traces = args
    from canmon.bus.codec import Codec

    codec = Codec()
    rng = np.random.default_rng(seed)
    out = []
    with _MonitorFactory(Path(bundle)) as make:
        for case in cases:
            reading, fault = _slice(case, segments, sigmas, rng)
            mask = np.isfinite(reading).all(axis=0)
            reading = np.where(mask[None, :], reading, LO[None, :])  # absent channels: any value, never read
            ids, data = codec.encode_sensor_batch(reading)
            ts = START + np.repeat(np.arange(len(reading)), 3) * DT
            zeros = np.zeros(len(ids), bool)
            dlc = np.full(len(ids), 8)
            hops: list[np.ndarray] = []

            def keep(trace: Any, hops: list[np.ndarray] = hops) -> None:
                hops.append(np.stack([trace.evidence, trace.model_error]))

            mon = make(keep if traces else None)
            t0 = time.perf_counter()
            for a in range(0, len(ids), 3000):  # 10 s at a time
                sl = slice(a, a + 3000)
                mon.feed_arrays(ts[sl], ids[sl], data[sl], dlc[sl], zeros[sl], zeros[sl])
            rec: dict[str, Any] = {"flight": case.flight, "duration_s": case.duration_s,
                                   "detections": [(d.time - START, d.channel, d.health.name) for d in mon.detections],
                                   "monitor_s": time.perf_counter() - t0,
                                   "mismatch": mon.decider.mismatch is not None}
            if fault is not None:
                rec.update(channel=fault.channel, fault=fault.kind.name, onset_s=fault.start_s,
                           snr=snr_of(fault, reading, sigmas[case.segment]))
            if traces:
                rec["traces"] = np.stack(hops) if hops else np.zeros((0, 2, len(NAMES)))
            out.append(rec)
    return out


class _MonitorFactory:
    """Monitors built from a bundle as ``canmon replay`` builds them (its thresholds, residual and lever
    models), one per case, sharing one classifier session."""

    def __init__(self, bundle: Path) -> None:
        from canmon.bundle import load_bundle

        self.bundle = load_bundle(bundle)

    def __enter__(self) -> Any:
        from canmon.bus.codec import Codec
        from canmon.classifier import Classifier
        from canmon.monitor import Monitor, MonitorConfig
        from canmon.redundancy.residual import ResidualModel

        b = self.bundle
        self.classifier = Classifier.load(b.cnn)
        residual = ResidualModel.load(b.residual) if b.residual is not None else None
        config = MonitorConfig.of(**{**b.config_overrides(), "residual": residual is not None})
        lever = b.lever_model()
        codec = Codec()
        return lambda on_hop=None: Monitor(self.classifier, codec, config, residual, lever=lever, on_hop=on_hop)

    def __exit__(self, *exc: object) -> None:
        self.classifier.close()


def fly_recorded(cases: list[RecordedCase], segments: list[np.ndarray], sigmas: list[np.ndarray], bundle: Path,
                 *, workers: int = 1, seed: int = 0, chunk: int = 24, progress: bool = False,
                 traces: bool = False) -> list[dict[str, Any]]:
    """Every case through the bundle's monitor on ``workers`` processes (``chunk`` cases a job, job i
    seeded ``[seed, i]`` for its faults' random parts); the records in case order (``traces``: with
    each hop's evidence and model error, see :func:`run_recorded`)."""
    jobs = [(cases[a : a + chunk], segments, sigmas, str(bundle), seed * 1000 + i, traces)
            for i, a in enumerate(range(0, len(cases), chunk))]
    records: list[dict[str, Any]] = []
    if workers <= 1:
        results = map(run_recorded, jobs)
        for i, res in enumerate(results):
            records += res
            _progress(progress, i, len(jobs))
    else:
        with ProcessPoolExecutor(workers) as pool:
            for i, res in enumerate(pool.map(run_recorded, jobs)):
                records += res
                _progress(progress, i, len(jobs))
    if progress:
        print(file=sys.stderr)
    return records


def _progress(on: bool, i: int, n: int) -> None:
    if on:
        print(f"\r  campaign: {i + 1}/{n} jobs", end="", file=sys.stderr, flush=True)


def classes_found(records: list[dict[str, Any]]) -> dict[str, int]:
    """How many fault cases of each class the records hold (a report's denominators)."""
    out = {c.name: 0 for c in FAULTS}
    for r in records:
        if "fault" in r:
            out[r["fault"]] += 1
    return out

