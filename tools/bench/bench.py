"""`make bench`: run the project's benchmarks and write their tables to docs/benchmarks.md.

    .venv/bin/python tools/bench/bench.py        # every benchmark below; rewrites docs/benchmarks.md

Each benchmark reports its figures as ratios to a baseline measured in the same run (python-can's
reader, cantools' decoder, pywt's CWT, the fp32 model, real time, one core). Benchmarks are not
tests: they assert nothing, they report. Single-threaded numpy/onnxruntime unless a script says
otherwise. The soak (`make soak`, tools/bench/soak.py, 24 simulated hours) writes its own section; a
run of this script keeps the latest one (canmon.report: each script's marked section).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

from canmon.paths import ROOT
from canmon.perf import cpu_model
from canmon.report import with_sections_of

BENCHES = [
    ("Log parsing (candump) vs can.LogReader", ["tools/bench/bench_logs.py"]),
    ("Frame decoding vs cantools decode_message", ["tools/bench/bench_codec.py"]),
    ("Morlet CWT and features vs pywt.cwt", ["tools/bench/bench_features.py"]),
    ("Emulator timing", ["tools/bench/measure_emulator.py", "--seconds", "20"]),
    ("Inference: INT8 vs fp32, batch 1 and 9", ["tools/bench/bench_inference.py"]),
    ("Replay: x real time for a one-hour nine-channel log", ["tools/bench/bench_replay.py", "--seconds", "3600"]),
    ("Fleet: 8 one-hour logs, 2 workers vs 1 (canmon replay --jobs)",
     ["tools/bench/bench_fleet.py", "--logs", "8", "--hours", "1"]),
    ("Live: CPU share at 300 frames/s (nine channels), peak RSS", ["tools/bench/measure_live.py", "--seconds", "30"]),
    ("Scale: channels one core can monitor in real time", ["tools/bench/bench_scale.py"]),
    ("Saturated bus: 8,000 frames/s, the monitor consuming", ["tools/bench/saturated_bus.py", "--seconds", "30"]),
    ("canmon learn: 2 h of healthy turbofan logs to a bundle (budget 20 min)",
     ["tools/bench/bench_learn.py", "--engine", "turbofan", "--hours", "2", "--out", "build/bench-learn"]),
]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.parse_args(argv)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    parts = ["# Benchmarks", "", f"Written by `make bench` (tools/bench/bench.py) on {time.strftime('%Y-%m-%d')}: "
             f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}. "
             "Absolute times drift between runs; the ratios hold.", ""]
    for title, cmd in BENCHES:
        if not (ROOT / cmd[0]).exists():
            continue
        print(f"== {title}", flush=True)
        r = subprocess.run([sys.executable, *cmd], cwd=ROOT, env=env, capture_output=True, text=True)
        print(r.stdout[-3000:], r.stderr[-2000:] if r.returncode else "", flush=True)
        parts += [f"## {title}", "", f"`python {' '.join(cmd)}`", ""]
        failed = f"failed (exit {r.returncode}):\n\n    {r.stderr[-500:]}"
        parts += [r.stdout.strip() if r.returncode == 0 else failed, ""]
    out = ROOT / "docs" / "benchmarks.md"
    out.write_text(with_sections_of("\n".join(parts) + "\n", out))  # the soak's section (make soak) stays
    print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
