"""Time canmon's quick commands from a cold interpreter: --version, --help, <cmd> --help, info.

Each command runs ``--runs`` times as a fresh process (``python -m canmon ...``, output discarded), in
turns with ``python -c pass`` and ``python -c 'import can'``, the baselines measured in the same run, so
that a change of machine load hits them alike; prints the medians and minima as a markdown table.
``--against DIR`` times another checkout's canmon in the same turns (e.g. ``git archive`` of main, unpacked;
``--label`` names it);
``--write docs/benchmarks.md`` puts the table in that file's ``startup`` section (``make bench`` keeps it).

    python tools/bench/bench_startup.py [--runs 15] [--against ../main] [--write docs/benchmarks.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from canmon.cli import COMMANDS
from canmon.paths import ROOT
from canmon.perf import machine
from canmon.report import write_section

BASELINES = {"`python -c pass`": ["-c", "pass"], "`python -c 'import can'`": ["-c", "import can"]}
QUICK = {"`canmon --version`": ["--version"], "`canmon --help`": ["--help"], "`canmon info`": ["info"],
         "`canmon info --json`": ["info", "--json"], "`canmon replay --help`": ["replay", "--help"],
         "`canmon monitor --help` (python-can's bus flags)": ["monitor", "--help"]}
EVERY_HELP = "`canmon <cmd> --help`, the slowest of the {n} commands"


def run_once(argv: list[str], tree: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *argv], cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=True)
    return time.perf_counter() - t0


def timings(trees: list[Path], labels: list[str], runs: int) -> dict[str, list[dict[str, float]]]:
    """Median and minimum seconds of every case, per tree, the cases in turns ``runs`` times."""
    cases = {**BASELINES, **{k: ["-m", "canmon", *v] for k, v in QUICK.items()},
             **{f"help {c}": ["-m", "canmon", c, "--help"] for c in COMMANDS}}
    seen: dict[tuple[str, int], list[float]] = {}
    for _ in range(runs):
        for name, argv in cases.items():
            for i, tree in enumerate(trees):
                if name in BASELINES and i:
                    continue  # the interpreter's own start: one tree's is every tree's
                seen.setdefault((name, i), []).append(run_once(argv, tree))
    out: dict[str, list[dict[str, float]]] = {}
    for (name, _tree), ts in seen.items():  # trees in order: seen filled tree by tree
        out.setdefault(name, []).append({"median": statistics.median(ts), "min": min(ts)})
    helps = [k for k in out if k.startswith("help ")]
    slowest = [max((out[k][i] for k in helps), key=lambda r: r["median"]) for i in range(len(trees))]
    names = [max(helps, key=lambda k: out[k][i]["median"]).removeprefix("help ") for i in range(len(trees))]
    for k in helps:
        del out[k]
    which = names[0] if len(set(names)) == 1 else "; ".join(f"{lab}: {n}" for lab, n in zip(labels, names))
    out[EVERY_HELP.format(n=len(helps)) + f" ({which})"] = slowest
    return out


def table(results: dict[str, list[dict[str, float]]], labels: list[str]) -> str:
    base = results["`python -c pass`"][0]["median"]
    head = "| command | " + " | ".join(f"{lab}: median s | min s | over `python -c pass`" for lab in labels) + " |"
    rule = "|---|" + "---:|---:|---:|" * len(labels)
    rows = []
    for name, per_tree in results.items():
        cells = []
        for r in per_tree:
            cells += [f"{r['median']:.3f}", f"{r['min']:.3f}", f"{r['median'] - base:+.3f}"]
        if len(per_tree) < len(labels):  # a baseline: the same for every tree
            cells *= len(labels)
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *rows])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=15, help="runs of every command (default 15); medians reported")
    p.add_argument("--against", type=Path, metavar="DIR", help="another checkout of canmon, timed in the same turns")
    p.add_argument("--label", help="what the table calls the --against checkout (default: its path)")
    p.add_argument("--write", type=Path, metavar="MD", help="put the table in this file's 'startup' section")
    a = p.parse_args(argv)
    trees = [ROOT] + ([a.against.resolve()] if a.against else [])
    labels = ["this checkout"] + ([a.label or str(a.against)] if a.against else [])
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    results = timings(trees, labels, a.runs)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    head = (f"{machine()}, Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}; load average (1 min) "
            f"{load0:.2f} at the start, {load1:.2f} at the end, niceness {os.nice(0)}; {a.runs} runs of each, in turns "
            f"({wall:.0f} s)" + (f"; {labels[1]} is the checkout in {a.against}" if a.against else "") + ".")
    text = f"{head}\n\n{table(results, labels)}"
    print(text)
    if a.write:
        cmd = " ".join(["python tools/bench/bench_startup.py", f"--runs {a.runs}",
                        *([f"--against {a.against}"] if a.against else []),
                        *([f"--label '{a.label}'"] if a.label else [])])
        write_section(a.write, "startup", f"## Startup: canmon's quick commands from a cold interpreter\n\n"
                                          f"Written by `{cmd} --write {a.write}`; kept by `make bench`.\n\n{text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
