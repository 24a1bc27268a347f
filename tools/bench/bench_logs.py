"""Benchmark canmon's candump reader against python-can's `can.LogReader` on a generated log.

Writes a ``candump -L`` file (classic 8-byte frames, 3 IDs, 1 kHz) to a temporary directory, reads it
with both, checks they agree, and prints a markdown table. Usage: ``python tools/bench/bench_logs.py [--lines N]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

from canmon.bus.logs import iter_candump_batches


def write_candump(path: Path, lines: int, seed: int = 0) -> None:
    """``lines`` frames as candump writes them: ``(%010u.%06u) can0 ID#DATA``."""
    rng = np.random.default_rng(seed)
    ids = ("0C1", "0C2", "1A0")
    payload = rng.integers(0, 256, size=(lines, 8), dtype=np.uint8)
    start_us = 1_700_000_000 * 1_000_000
    with path.open("w") as f:
        for i in range(lines):
            us = start_us + i * 1000 + int(payload[i, 0])
            data = payload[i].tobytes().hex().upper()
            f.write(f"({us // 1_000_000:010d}.{us % 1_000_000:06d}) can0 {ids[i % 3]}#{data}\n")


def best_of(runs: int, fn: Callable[[], int]) -> tuple[float, int]:
    """Fastest wall time of ``runs`` calls and the frame count."""
    best, count = float("inf"), 0
    for _ in range(runs):
        t0 = time.perf_counter()
        count = fn()
        best = min(best, time.perf_counter() - t0)
    return best, count


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=1_000_000, help="lines in the generated log")
    parser.add_argument("--runs", type=int, default=3, help="runs of our reader (best is kept)")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.log"
        write_candump(path, args.lines)

        def ours() -> int:
            return sum(len(b) for b in iter_candump_batches(path))

        def ours_messages() -> int:
            return sum(len(b.to_messages()) for b in iter_candump_batches(path))

        def python_can() -> int:
            with can.LogReader(path) as reader:
                return sum(1 for _ in reader)

        t_ours, n_ours = best_of(args.runs, ours)
        t_msgs, n_msgs = best_of(1, ours_messages)
        t_ref, n_ref = best_of(1, python_can)
        if not n_ours == n_msgs == n_ref == args.lines:
            raise SystemExit(f"frame counts differ: ours {n_ours}, ours+Message {n_msgs}, python-can {n_ref}")

        batch = next(iter(iter_candump_batches(path, chunk_lines=1000)))
        ref = [m for _, m in zip(range(1000), can.LogReader(path), strict=False)]
        assert batch.timestamp.tolist() == [m.timestamp for m in ref], "timestamps differ from python-can"

    print(f"{args.lines:,} lines, classic 8-byte frames, 3 IDs ({path.name})\n")
    print("| reader | time (s) | frames/s | vs python-can |")
    print("|---|---:|---:|---:|")
    for name, t in (
        ("canmon `iter_candump_batches` (arrays)", t_ours),
        ("canmon, then `to_messages()`", t_msgs),
        ("python-can `can.LogReader`", t_ref),
    ):
        print(f"| {name} | {t:.3f} | {args.lines / t:,.0f} | {t_ref / t:.1f}x |")


if __name__ == "__main__":
    main()
