"""Scale: how many channels one core can monitor in real time.

    .venv/bin/python tools/bench/bench_scale.py [--seconds 60] [--min-time 1.0]

The monitor core serves the nine channels of the DBC, so more channels are synthetic. The cost of
one monitor hop (every 0.25 s) with N channels is modelled from measured parts, on one thread:

1. the real core, nine channels: ``Monitor.feed`` of an emulator flight (``--seconds``) in the live
   runner's 50 ms batches of ``can.Message``s (decode, E2E checks, windows, range check, features,
   INT8 ONNX, decisions, output frames). CPU per second of flight;
2. ``Classifier.classify`` of N windows in one batch (features + ONNX), measured for each N: the
   part that batching across channels can share;
3. bookkeeping per channel = (1.'s cost per hop - classify of 9 windows) / 9, scaled by N (it is
   per-frame and per-channel work; the per-tick part does not grow with N, so this overestimates);
4. bus intake per frame: python-can virtual bus ``recv`` + ``BufferedReader`` put and get, what the
   live runner's Notifier thread and drain do per frame; N channels need 100 * N / 3 frames/s
   (three channels per 8-byte frame at 100 Hz).

CPU share of one core at N = 4 hops/s * (2. + 3.) + frames/s * 4.; one core is saturated where the
share reaches 100 % (linear interpolation between the measured N).

A check without the model: K = 1, 4 and 30 independent nine-channel monitors (the real core,
30 x 9 = 270 channels, a full bus) fed in turn on one thread, CPU measured. For scale: a 1 Mbit/s classic
CAN bus carries at most 9,009 8-byte frames/s, 270 channels in this layout.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from typing import Any  # noqa: E402

import can  # noqa: E402
import numpy as np  # noqa: E402

from canmon.channels import DT  # noqa: E402
from canmon.classifier import Classifier  # noqa: E402
from canmon.monitor import Monitor, MonitorConfig  # noqa: E402
from canmon.perf import measure  # noqa: E402
from canmon.sim.emulator import Emulator  # noqa: E402
from canmon.sim.scenario import parse_scenario  # noqa: E402
from canmon.sim.simulation import run_scenario  # noqa: E402

POLL_S = 0.05  # the live runner's batching
GRID = (9, 27, 90, 270, 900, 2700)
MONITORS = (1, 4, 30)  # independent nine-channel monitors run for real (30: 270 channels, a full bus)
BUS_MAX_FPS = 9009  # 1 Mbit/s, 8-byte frames, no stuffing
CHANNELS_PER_FRAME = 3
RATE_HZ = 1 / DT


def flight_polls(seconds: float, seed: int) -> list[list[can.Message]]:
    """An emulator flight cut into the live runner's 50 ms batches."""
    em = Emulator(parse_scenario({"seed": seed, "manoeuvre": {"kind": "random"}}), start_time=1e6 + seed)
    frames = em.step(int(round(seconds / DT)))
    per = round(POLL_S / DT) * 3
    return [frames[i : i + per] for i in range(0, len(frames), per)]


def real_core_cpu(clf: Classifier, k: int, seconds: float) -> float:
    """CPU seconds per second of flight of k independent nine-channel monitors fed in turn, 50 ms each.

    The emulators make each poll's frames just before it is fed; only ``Monitor.feed`` is timed.
    """
    emulators = [Emulator(parse_scenario({"seed": 30 + i, "manoeuvre": {"kind": "random"}}), start_time=1e6 + i)
                 for i in range(k)]
    monitors = [Monitor(clf) for _ in range(k)]
    per = round(POLL_S / DT)
    cpu = 0.0
    for _ in range(int(round(seconds / POLL_S))):
        for m, em in zip(monitors, emulators):
            frames = em.step(per)
            c0 = time.thread_time()
            m.feed(frames)
            cpu += time.thread_time() - c0
    return cpu / seconds


def intake_per_frame(n: int = 20000) -> float:
    """CPU seconds per frame: virtual-bus recv + BufferedReader put/get (the Notifier's and drain's work)."""
    kw: dict[str, Any] = {"interface": "virtual", "channel": "bench-scale-intake"}
    frames = flight_polls(n * DT / 3 + 1, seed=5)
    msgs = [m for p in frames for m in p][:n]
    with can.Bus(**kw) as tx, can.Bus(**kw) as rx:
        for m in msgs:
            tx.send(m)
        reader = can.BufferedReader()
        c0 = time.thread_time()
        while (got := rx.recv(0.0)) is not None:
            reader.on_message_received(got)
        while reader.get_message(0.0) is not None:
            pass
        return (time.thread_time() - c0) / n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="flight length for the real core (default 30)")
    p.add_argument("--min-time", type=float, default=1.0, help="seconds per classify case (default 1)")
    a = p.parse_args(argv)
    hops_per_s = 1 / MonitorConfig().hop_s
    with Classifier.load() as clf:
        real = {k: real_core_cpu(clf, k, a.seconds) for k in MONITORS}
        # N windows: the nine channels of a simulated flight at successive hops, tiled
        w = clf.window
        r = run_scenario(parse_scenario({"seed": 9, "manoeuvre": {"kind": "random"}}), 40.0).reading
        starts = np.arange(0, len(r) - w, 25)
        pool = np.stack([r[s : s + w].T for s in starts]).reshape(-1, w)  # (hops * 9, W)
        ch_pool = np.tile(np.arange(9), len(starts))
        step = MonitorConfig().batch_windows
        cases: dict[str, Callable[[], object]] = {}
        for n in GRID:
            idx = np.arange(n) % len(pool)
            x, ch = pool[idx], ch_pool[idx]

            def hop(x: np.ndarray = x, ch: np.ndarray = ch) -> None:
                for s in range(0, len(x), step):
                    clf.classify(x[s : s + step], ch[s : s + step])

            cases[f"N={n}"] = hop
        cls = {int(k[2:]): v["cpu_median_ms"] / 1e3 for k, v in measure(cases, a.min_time, rounds=3).items()}
    intake = intake_per_frame()
    per_hop_9 = real[1] / hops_per_s
    book_per_ch = max(per_hop_9 - cls[9], 0.0) / 9
    rows = []
    for n in GRID:
        fps = RATE_HZ * int(np.ceil(n / CHANNELS_PER_FRAME))
        share = hops_per_s * (cls[n] + book_per_ch * n) + fps * intake
        rows.append((n, fps, cls[n], book_per_ch * n, fps * intake, share))
    ns = np.array([r[0] for r in rows], float)
    shares = np.array([r[5] for r in rows])
    if shares[-1] >= 1.0:
        n_sat = float(np.interp(1.0, shares, ns))
    else:  # beyond the grid: extend the last segment
        n_sat = float(ns[-1] + (1.0 - shares[-1]) * (ns[-1] - ns[-2]) / (shares[-1] - shares[-2]))
    bus_channels = BUS_MAX_FPS * CHANNELS_PER_FRAME // int(RATE_HZ)
    print(f"one thread; hop {1 / hops_per_s:g} s ({hops_per_s:g} hops/s), window {w}, "
          f"{CHANNELS_PER_FRAME} channels per frame at {RATE_HZ:g} Hz; load average {os.getloadavg()[0]:.2f}\n")
    print("| channels N | frames/s | features + ONNX per hop (ms) | bookkeeping per hop (ms) "
          "| bus intake (ms per s) | CPU share of one core |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n, fps, c, b, i, s in rows:
        print(f"| {n} | {fps:,.0f} | {c * 1e3:.2f} | {b * 1e3:.2f} | {i * 1e3:.1f} | {s:.1%} |")
    print()
    print(f"Measured parts: the real nine-channel core in 50 ms batches costs {real[1]:.2%} of a core "
          f"({per_hop_9 * 1e3:.2f} ms per hop); classify of 9 windows {cls[9] * 1e3:.2f} ms, so bookkeeping "
          f"{book_per_ch * 1e6:.0f} us per channel per hop (small-array numpy calls per message stream and per "
          f"tick; the per-tick part would not grow with N, so the model overestimates); "
          f"bus intake {intake * 1e6:.1f} us per frame. "
          f"**One core saturates at N ~ {n_sat:,.0f} channels** by this model (batched hops, live path).")
    print()
    print("Without the model: K independent nine-channel monitors (the real core) fed in turn on one thread, "
          "CPU measured, plus bus intake per frame:")
    print()
    print("| monitors K | channels | frames/s | CPU share of one core | per monitor |")
    print("|---:|---:|---:|---:|---:|")
    for k, cpu in real.items():
        share = cpu + k * 300 * intake
        print(f"| {k} | {9 * k} | {300 * k:,} | {share:.1%} | {share / k:.2%} |")
    k_max = max(real)
    per_mon = (real[k_max] + k_max * 300 * intake) / k_max
    print()
    print(f"At {k_max} monitors ({9 * k_max} channels) one core is {per_mon * k_max:.0%} busy: it saturates at "
          f"~{9 / per_mon:,.0f} channels (9 / {per_mon:.2%}). A 1 Mbit/s bus carries at most {bus_channels} channels "
          f"({BUS_MAX_FPS:,} frames/s): the bus, not the CPU, is the limit.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
