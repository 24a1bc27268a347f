"""``canmon demo``: emulator + monitor on a virtual bus, a 60 s flight with six faults, a report."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._monitor_args import add_monitor_arguments, build_monitor
from canmon.cli._types import positive_float


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="a 60 s scripted flight with six injected faults, monitored live")
    p.set_defaults(func=_do_demo)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_monitor_arguments(p)
    p.add_argument("--out", type=Path, default=Path("out"), help="folder for the log, report and timeline")
    p.add_argument("--speed", type=positive_float, default=20.0, help="x real time (default: 20)")
    p.add_argument("--realtime", action="store_true", help="run at real time (60 s)")
    p.add_argument("--no-table", action="store_true", help="no live table")


def _do_demo(args: argparse.Namespace) -> int:
    from canmon.hil.demo import run_demo

    monitor = build_monitor(args)
    with contextlib.ExitStack() as stack:
        update = None
        if not args.no_table and sys.stdout.isatty():
            from rich.live import Live

            from canmon.cli.display import table

            view = stack.enter_context(Live(table(monitor, "canmon demo"), refresh_per_second=8))
            update = lambda: view.update(table(monitor, "canmon demo"))  # noqa: E731
        report = run_demo(monitor, args.out, speed=args.speed, realtime=args.realtime, on_update=update)
    print(f"\ncanmon demo ({report['speed']}): injected faults and what the monitor found")
    print(f"{'channel':8s} {'injected':22s} {'onset':>7s} {'detected':>9s} {'latency':>8s}  class found")
    for f in report["faults"]:
        det = "-" if f["detection_s"] is None else f"{f['detection_s']:.2f}"
        lat = "-" if f["latency_s"] is None else f"{f['latency_s']:.2f}"
        mark = "ok" if f["correct"] else "WRONG" if f["detected"] else "MISSED"
        print(f"{f['channel']:8s} {f['injected']:22s} {f['onset_s']:7.2f} {det:>9s} {lat:>8s}  "
              f"{f['class_found'] or '-'} [{mark}]")
    fa = report["false_alarms"]
    print(f"false alarms: {len(fa)}" + "".join(f"\n  {a['channel']} {a['class']} at {a['time_s']:.2f} s" for a in fa))
    live = report["live"]
    print(f"frames in {live['frames_in']}, out {live['frames_out']}, {live['wall_s']:.1f} s wall")
    print(f"files: {args.out / 'demo.log'}, {args.out / 'demo-report.json'}"
          + (f", {report['timeline']}" if report.get("timeline") else " (no timeline: pip install 'canmon[plot]')"))
    ok = sum(f["correct"] for f in report["faults"])
    print(f"RESULT: {ok}/{len(report['faults'])} injected faults found with the right class, "
          f"{len(fa)} false alarm{'s' if len(fa) != 1 else ''}")
    return 0
