"""``canmon replay``: run the monitor over a recorded log."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from canmon.cli._common import define_arguments, output_path, write_output
from canmon.cli._monitor_args import add_monitor_arguments, build_monitor, mismatch_line
from canmon.errors import CanmonError


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="run the monitor over a recorded log (.log .asc .blf .trc .csv .mf4, .gz)")
    p.set_defaults(func=_do_replay)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, help="the log to replay (.log: 'candump -L', or candump's screen output "
                                            "with -ta, -tz or -td timestamps)")
    add_monitor_arguments(p)
    p.add_argument("--output", type=Path, help="write the monitor's frames here (default: INPUT stem + "
                                               "'.flags.log', candump format; the suffix picks the format)")
    p.add_argument("--report", type=Path, help="write a JSON report")
    p.add_argument("--realtime", action="store_true", help="pace the frames by their timestamps")


def _do_replay(args: argparse.Namespace) -> int:
    from canmon.bus.logs import open_log, open_writer
    from canmon.bus.replay import no_sensor_frame, replay, unused_input

    monitor = build_monitor(args)
    # the folders of the paths given are made now, not after the run (the default goes beside the input)
    output = output_path(args.output, "--output") if args.output else \
        args.input.with_name(args.input.name.split(".")[0] + ".flags.log")
    if args.report:
        output_path(args.report, "--report")
    with contextlib.ExitStack() as stack:
        log = stack.enter_context(open_log(args.input))  # a log that cannot be opened leaves no empty output
        writer = stack.enter_context(open_writer(output))
        result = replay(monitor, log, writer=writer, realtime=args.realtime)
    s = result.stats
    if args.report:  # before anything is printed: a closed stdout must not lose it
        write_output(args.report, json.dumps(result.report(), indent=2, default=str), "--report")
    unusable = no_sensor_frame(result, monitor)
    if unusable is not None:
        raise CanmonError(unusable)
    print(f"{s.path}: {s.frames} frames in {s.lines} lines ({s.skipped} skipped, {s.malformed_count} malformed); "
          f"{result.span_s:.1f} s of traffic in {result.wall_s:.2f} s = {result.speed:,.0f}x real time")
    for bad in s.malformed[:10]:
        print(f"  malformed: {s.path} {bad}", file=sys.stderr)
    if s.malformed_count > 10:
        print(f"  ... {s.malformed_count - 10} more malformed lines (see --report)", file=sys.stderr)
    c = monitor.counters
    warning = unused_input(result, monitor)
    if warning is not None:
        print(f"canmon replay: warning: {warning}", file=sys.stderr)
    print(f"frames accepted {c.sensor_frames}, crc errors {c.crc_errors}, dlc errors {c.dlc_errors}, "
          f"counter errors {c.counter_errors}, duplicates {c.duplicates}, unknown ids {c.unknown_ids}, "
          f"timeouts {c.timeouts}")
    first = monitor.summary()["first_fault"]
    assert isinstance(first, dict)
    print(f"{'channel':8s} {'first confirmed fault':24s} {'time':>12s}  final health")
    for i, (ch, f) in enumerate(first.items()):
        what, when = ("-", "") if f is None else (f["class"], f"{f['time']:.2f}")
        print(f"{ch:8s} {what:24s} {when:>12s}  {monitor.health[i].name}")
    if monitor.decider.mismatch is not None:
        print(mismatch_line(monitor))
    print(f"wrote {result.output_frames} frames to {output}")
    if args.report:
        print(f"wrote {args.report}")
    return 0
