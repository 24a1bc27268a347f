"""Detection delays of a campaign's faults by when they began: before or after the monitor's full history.

The monitor's residual evidence needs ``HISTORY - 1 + W`` samples (7.67 s at W = 512, 5.11 s at
256) after a start; the campaign's faults begin 6-10 s into their flights, so a longer window meets
more of them with its evidence still short. Reads the records of ``tools/campaign.py --records``
and prints, per fault class, delay p50 / p95 of the faults found on their own channel whose onset
came before and after that time.

    python tools/campaign.py --faults 504 --hours 3 --no-write --records build/c256.jsonl
    python tools/campaign_onsets.py build/c256.jsonl --window 256
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from canmon.channels import DT  # noqa: E402
from canmon.redundancy.residual import HISTORY  # noqa: E402


def delays(path: Path) -> dict[str, list[tuple[float, float]]]:
    """Per class: (onset s, delay s) of each fault first confirmed on its own channel after its onset."""
    out: dict[str, list[tuple[float, float]]] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            r = json.loads(line)
        except json.JSONDecodeError as e:
            raise SystemExit(f"{path}:{n}: not a campaign record ({e.msg})") from None
        if "fault" not in r:
            continue
        own = [d for d in r["detections"] if d[1] == r["channel"] and d[0] >= r["onset_s"]]
        if own:
            out.setdefault(r["fault"], []).append((r["onset_s"], own[0][0] - r["onset_s"]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("records", type=Path, nargs="+")
    p.add_argument("--window", type=int, default=256, help="the model's window: the split is its full history")
    a = p.parse_args(argv)
    split = (HISTORY - 1 + a.window) * DT
    print(f"Split at {split:.2f} s after the start (HISTORY - 1 + W samples, W = {a.window}).\n")
    print(f"| records | class | onset < {split:.2f} s: n, p50 / p95 (s) | onset >= {split:.2f} s: n, p50 / p95 (s) |")
    print("|---|---|---|---|")
    for path in a.records:
        for cls, rows in delays(path).items():
            v = np.array(rows)
            cells = []
            for sel in (v[:, 0] < split, v[:, 0] >= split):
                d = v[sel, 1]
                cells.append(f"{len(d)}, {np.median(d):.2f} / {np.percentile(d, 95):.2f}" if len(d) else "0")
            print(f"| {path.name} | {cls} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
