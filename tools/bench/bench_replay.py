"""Replay speed and memory: ``canmon replay`` of a one-hour nine-channel log, whole CLI, one core.

    .venv/bin/python tools/bench/bench_replay.py [--seconds 3600] [--ref REV] [--rounds 2]
    .venv/bin/python tools/bench/bench_replay.py --seconds 3600 --repeat 10    # a 10 h log: peak RSS

Simulates a nine-channel 100 Hz flight (default one hour), writes it as a candump log, then times
``canmon replay LOG`` (start-up, log parsing, decoding, windows, features, INT8 inference, decisions,
the flags written) in its own process pinned to one core, with its peak RSS. With ``--ref`` the
same log is replayed by another commit's CLI too (checked out into ``build/bench-against/<ref>``),
the two taking turns ``--rounds`` times so that load from other processes hits them alike, and the
SensorHealth frames both wrote are compared. Prints a markdown table: medians over the rounds, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):  # one thread, as the CLI runs are given
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from canmon.paths import ROOT  # noqa: E402
from canmon.perf import worktree  # noqa: E402

# run from each tree's root in a fresh interpreter (``-c`` puts that tree's canmon first on the path):
# the CLI as a user runs it, then this process's own peak RSS
_RUN = r"""
import resource, sys
from canmon.cli import main
try:
    code = main(sys.argv[1:])
finally:
    print("maxrss_kib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
raise SystemExit(code)
"""


def write_log(path: Path, seconds: float) -> int:
    from canmon.bus.logs import open_writer
    from canmon.sim.emulator import Emulator
    from canmon.sim.scenario import parse_scenario

    em = Emulator(parse_scenario({"seed": 4, "manoeuvre": {"kind": "random"}}), start_time=1e6)
    n = 0
    with open_writer(path) as w:
        for _ in range(int(seconds / 10)):
            frames = em.step(1000)
            w.write_messages(frames)
            n += len(frames)
    return n


def repeat_log(path: Path, seconds: float, times: int) -> None:
    """The candump log at ``path`` written ``times`` over, each copy ``seconds`` later than the one before:
    a long log for the memory bound without simulating it all (the copies join with a jump, which the
    monitor flags; its memory is what is measured)."""
    lines = path.read_text().splitlines(keepends=True)
    with path.open("w") as f:
        for i in range(times):
            shift = i * seconds
            for line in lines:
                stamp, rest = line.split(")", 1)
                f.write(f"({float(stamp[1:]) + shift:.6f}){rest}")


def replay_once(tree: Path, log: Path, out: Path) -> dict[str, float]:
    """One ``canmon replay`` in ``tree``, pinned to one core: the process's wall time (start-up included),
    the replay's own (its report's), the peak RSS, the frames read."""
    report = out.with_suffix(".json")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    pin = ["taskset", "-c", "0"] if _has_taskset() else []
    t0 = time.perf_counter()
    done = subprocess.run([*pin, sys.executable, "-c", _RUN, "replay", str(log), "--output", str(out),
                           "--report", str(report)], cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"replay in {tree} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    rss = next(int(line.split()[1]) for line in done.stderr.splitlines() if line.startswith("maxrss_kib"))
    r = json.loads(report.read_text())
    return {"wall_s": wall, "replay_s": float(r["wall_s"]), "rss_mib": rss / 1024,
            "frames": float(r["input"]["frames"])}


def cnn_share(log: Path) -> tuple[float, float, int]:
    """This checkout's replay of ``log`` in this process with the classifier's calls timed: (CPU seconds of
    the whole replay, of them in ``Classifier.classify`` (features + INT8 ONNX), windows classified). The
    classify share bounds the replay's speed while every window of every hop is classified."""
    from canmon.bus.replay import replay
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor

    spent = [0.0]
    with Classifier.load(threads=1) as clf:
        inner = clf.classify

        def timed(*args: object, **kw: object) -> object:
            t = time.process_time()
            try:
                return inner(*args, **kw)  # type: ignore[arg-type]
            finally:
                spent[0] += time.process_time() - t

        clf.classify = timed  # type: ignore[method-assign]
        mon = Monitor(clf)
        t0 = time.process_time()
        replay(mon, log)
        total = time.process_time() - t0
    return total, spent[0], mon.counters.windows_classified


def _health_lines(path: Path) -> list[str]:
    from canmon.bus.codec import Codec

    tag = f" {Codec().frame_ids['SensorHealth']:03X}#"
    return [line for line in path.read_text().splitlines() if tag in line]


def _has_taskset() -> bool:
    from shutil import which

    return which("taskset") is not None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3600.0, help="flight length (default 3600)")
    p.add_argument("--ref", help="another commit to replay the same log with, in turns (any git revision)")
    p.add_argument("--rounds", type=int, default=2, help="turns of each side (default 2)")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="the simulated log written N times over, end to end (--seconds 3600 --repeat 10: a 10 h log "
                        "for the memory bound)")
    a = p.parse_args(argv)
    trees = {"this checkout": ROOT}
    if a.ref:
        trees[a.ref] = worktree(a.ref)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    same = True
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "flight.log"
        write_log(log, a.seconds)
        if a.repeat > 1:
            repeat_log(log, a.seconds, a.repeat)
            a.seconds *= a.repeat
        for _ in range(a.rounds if a.ref else 1):
            for i, (name, tree) in enumerate(trees.items()):
                runs[name].append(replay_once(tree, log, Path(d) / f"flags{i}.log"))
        if a.ref:  # the flags: every SensorHealth frame (a newer commit may send other frames beside them)
            same = _health_lines(Path(d) / "flags0.log") == _health_lines(Path(d) / "flags1.log")
        share = cnn_share(log) if a.repeat == 1 else None  # a memory run: the speed is the shorter log's
    mine = runs["this checkout"]
    frames = int(mine[0]["frames"])
    cores = "one core (taskset -c 0)" if _has_taskset() else "unpinned"
    print(f"`canmon replay` of a {a.seconds:.0f} s nine-channel 100 Hz candump log ({frames:,} frames), whole CLI, "
          f"{cores}; medians of {len(mine)} turn(s)\n")
    print("| code | wall, whole CLI (s) | x real time | of it the replay (s) | peak RSS (MiB) |")
    print("|---|---:|---:|---:|---:|")

    def row(name: str, rs: list[dict[str, float]]) -> tuple[float, float]:
        wall, rss = float(np.median([r["wall_s"] for r in rs])), float(np.median([r["rss_mib"] for r in rs]))
        own = float(np.median([r["replay_s"] for r in rs]))
        print(f"| {name} | {wall:.2f} | {a.seconds / wall:.0f}x | {own:.2f} | {rss:.0f} |")
        return wall, rss

    w_new, r_new = row("this checkout", mine)
    if a.ref:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", a.ref],
                             check=True, capture_output=True, text=True).stdout.strip()
        w_old, r_old = row(f"{a.ref} ({rev})", runs[a.ref])
        print(f"\nthis checkout against {rev}: **{w_old / w_new:.2f}x** the speed, {r_new / r_old:.2f}x the peak RSS; "
              f"SensorHealth frames identical: **{same}**")
    if share is None:
        return 0 if same else 1
    total_cpu, cnn_cpu, windows = share
    print(f"\nwhere the time goes (this checkout, in-process, CPU): {total_cpu:.2f} s, of it "
          f"{cnn_cpu:.2f} s ({100 * cnn_cpu / total_cpu:.0f} %) in features + INT8 ONNX for {windows:,} windows "
          f"({1e6 * cnn_cpu / max(windows, 1):.0f} us each): with every window of every hop classified, the replay "
          f"cannot pass {a.seconds / cnn_cpu:.0f}x real time on this core")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
