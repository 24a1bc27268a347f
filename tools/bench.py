"""`make bench`: run the project's benchmarks and write their tables to docs/benchmarks.md.

Each benchmark reports its figures as ratios to a baseline measured in the same run (python-can's
reader, cantools' decoder, pywt's CWT, the fp32 model). Benchmarks are not tests: they assert
nothing, they report. Single-threaded numpy/onnxruntime unless a script says otherwise.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BENCHES = [
    ("Log parsing (candump) vs can.LogReader", ["tools/bench_logs.py"]),
    ("Frame decoding vs cantools decode_message", ["tools/bench_codec.py"]),
    ("Morlet CWT and features vs pywt.cwt", ["tools/bench_features.py"]),
    ("Emulator timing", ["tools/measure_emulator.py", "--seconds", "20"]),
    ("Replay: monitor core over a simulated log", ["tools/bench_replay.py"]),
    ("Live: CPU share at 400 frames/s, peak RSS", ["tools/measure_live.py", "--seconds", "30"]),
]


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def main() -> int:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    parts = ["# Benchmarks", "", f"Written by `make bench` (tools/bench.py) on {time.strftime('%Y-%m-%d')}: "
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
    (ROOT / "docs" / "benchmarks.md").write_text("\n".join(parts) + "\n")
    print("wrote docs/benchmarks.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
