"""Saturated bus: the emulator's frames plus cangen-style random traffic at the 1 Mbit/s frame rate.

    .venv/bin/python tools/bench/saturated_bus.py [--seconds 30] [--fps 8000] [--dlc random|0..8] [--log OUT.log]

Three nodes on one python-can virtual bus (the ECU emulator, a random-traffic generator, the live
monitor); prints what each sent and the monitor received, its CPU share and lag, its flags and
whether a replay of its recording agrees (``canmon.hil.saturated``). ``--check``: exit 1 unless no
sensor frame was lost, the flags are the injected faults' and the replay is identical.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from canmon.hil.saturated import report, run


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="run length (default 30)")
    p.add_argument("--fps", type=float, default=8000.0, help="total frames/s on the bus (default 8000)")
    p.add_argument("--dlc", default="random", help="random-traffic DLC: 'random' (0..8, default) or 0..8")
    p.add_argument("--extended-share", type=float, default=0.1, help="share of extended IDs (default 0.1)")
    p.add_argument("--log", type=Path, help="keep the monitor's recording here (.log)")
    p.add_argument("--check", action="store_true", help="exit 1 unless no frame was lost and the flags are right")
    a = p.parse_args(argv)
    dlc = None if a.dlc == "random" else int(a.dlc)
    try:
        res = run(a.seconds, fps=a.fps, dlc=dlc, extended_share=a.extended_share, log_path=a.log)
    except KeyboardInterrupt:
        return 130
    print(report(res))
    ok = res.no_sensor_frame_lost and res.flags_correct and res.replay_identical
    return 1 if a.check and not ok else 0


if __name__ == "__main__":
    raise SystemExit(main())
