"""Soak: many simulated hours through the monitor core at full speed (``canmon.hil.soak``).

    .venv/bin/python tools/bench/soak.py [--hours 24] [--sample-h 1] [--write docs/benchmarks.md]

Prints the result table (memory, flags, counters; see ``canmon.hil.soak``) and exits 1 unless every
injected fault was confirmed with its class and no counter or FramesReceived check failed.
``--write FILE`` puts the result in FILE's marked "soak" section (replacing an older one; canmon.report);
``make soak`` writes docs/benchmarks.md, whose other sections ``make bench`` rewrites while keeping this one.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from canmon.hil.soak import SECTION, passed, report, soak  # noqa: E402
from canmon.perf import cpu_model  # noqa: E402
from canmon.report import write_section  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=24.0, help="simulated hours (default 24)")
    p.add_argument("--sample-h", type=float, default=1.0, help="RSS sample every this many simulated hours")
    p.add_argument("--faults", type=int, help="faults to inject (default: one per simulated hour, at least 2)")
    p.add_argument("--write", type=Path, metavar="FILE", help="put the result in FILE's Soak section")
    a = p.parse_args(argv)
    try:
        res = soak(a.hours, n_faults=a.faults, sample_h=a.sample_h, progress=True)
    except KeyboardInterrupt:
        return 130
    body = report(res)
    print(body)
    if a.write:
        cmd = " ".join(["python", "tools/bench/soak.py", *(argv if argv is not None else sys.argv[1:])])
        head = (f"Written by `make soak` on {time.strftime('%Y-%m-%d')}: {cpu_model()}, {os.cpu_count()} cores, "
                f"Python {platform.python_version()}; kept by `make bench`.")
        title = SECTION if a.hours == 24 else f"Soak: {a.hours:g} simulated hours through the monitor core"
        write_section(a.write, "soak", f"## {title}\n\n{head}\n\n`{cmd}`\n\n{body}")
        print(f"wrote the soak section of {a.write}")
    return 0 if passed(res) else 1


if __name__ == "__main__":
    raise SystemExit(main())
