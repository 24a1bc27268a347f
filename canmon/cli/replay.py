"""``canmon replay``: run the monitor over a recorded log, or over many (a fleet: `canmon.fleet`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.cli._common import define_arguments, output_path, write_output
from canmon.cli._monitor_args import (
    add_monitor_arguments,
    build_monitor,
    dbc_lines,
    mismatch_line,
    monitor_builder,
)
from canmon.cli._summary import summary_lines
from canmon.cli._times import flight_s, start_header
from canmon.cli._types import positive_int
from canmon.errors import CanmonError

if TYPE_CHECKING:
    from canmon.bus.logs import LogFile
    from canmon.monitor import Monitor
    from canmon.timeline import Timeline

FLEET_EPILOG = (
    "A fleet: with several logs (or any of --jobs, --cluster, --fleet-out, --healthy) each log is replayed by a "
    "fresh monitor, the same as alone, and is one row: frames, errors, each channel's first flag (class and time), "
    "false alarms where the log has a scenario sidecar (written by 'canmon emulate --log'), wall time, ok or "
    "failed with the error. A log that fails is a failed row, never a failed fleet. No per-log files are "
    "written (--output, --report, --plot and --realtime are for one log replayed alone). Exit status: 0 when at least "
    "one log was replayed, 1 when every log failed (or the monitor, the cluster or --fleet-out cannot be set up).")


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="run the monitor over recorded logs (.log .asc .blf .trc .csv .mf4, .gz)",
                       epilog=FLEET_EPILOG)
    p.set_defaults(func=_do_replay)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, nargs="+", metavar="LOG",
                   help="the log to replay (.log: 'candump -L', or candump's screen output with -ta, -tz or -td "
                        "timestamps); several logs: a fleet (see below)")
    add_monitor_arguments(p)
    p.add_argument("--output", type=Path, help="write the monitor's frames here (default: INPUT stem + "
                                               "'.flags.log', candump format; the suffix picks the format)")
    p.add_argument("--report", type=Path, help="write a JSON report")
    p.add_argument("--realtime", action="store_true", help="pace the frames by their timestamps")
    p.add_argument("--plot", type=Path, metavar="PNG",
                   help="draw the replay: each channel's readings, its flag periods shaded, each confirmed fault "
                        "marked (.png, .svg or .pdf; needs matplotlib: pip install 'canmon[plot]')")
    g = p.add_argument_group("fleet (several logs)")
    where = g.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=positive_int, metavar="N",
                       help="replay the logs in N local processes (default: 1, in this process)")
    where.add_argument("--cluster", metavar="ADDRESS",
                       help="replay the logs on the workers of a running Dask scheduler (tcp://HOST:PORT); its "
                            "workers must read the logs at the paths given; needs Dask, the optional extra: "
                            "pip install 'canmon[fleet]'")
    g.add_argument("--healthy", action="store_true",
                   help="the logs are healthy recordings of the engine: every flag is a false alarm (a log with a "
                        "scenario sidecar keeps its own), and the summary bounds the false-alarm rate at 95 %% "
                        "confidence: how a bundle from canmon learn is checked on more of its engine's flights")
    g.add_argument("--fleet-out", type=Path, metavar="PATH.csv",
                   help="write one CSV row per log here, and the fleet's JSON summary beside it (PATH.json)")


def _is_fleet(args: argparse.Namespace) -> bool:
    return (len(args.input) > 1 or args.jobs is not None or args.cluster is not None or args.fleet_out is not None
            or args.healthy)


def _do_replay(args: argparse.Namespace) -> int:
    if _is_fleet(args):
        return _do_fleet(args)
    args.input = args.input[0]
    return _replay_alone(args)


def _replay_alone(args: argparse.Namespace) -> int:
    from canmon.bus.logs import open_log, open_writer
    from canmon.bus.replay import no_sensor_frame, replay, unused_input

    monitor = build_monitor(args)
    # the folders of the paths given are made now, not after the run (the default goes beside the input)
    output = output_path(args.output, "--output") if args.output else \
        args.input.with_name(args.input.name.split(".")[0] + ".flags.log")
    if args.report:
        output_path(args.report, "--report")
    picture = _timeline(args.plot, monitor) if args.plot else None
    with contextlib.ExitStack() as stack:
        log = stack.enter_context(open_log(args.input))  # a log that cannot be opened leaves no empty output
        writer = stack.enter_context(open_writer(output))
        result = replay(monitor, log, writer=writer, realtime=args.realtime,
                        on_progress=_progress_bar(stack, log, monitor),
                        on_input=picture.add_input if picture else None,
                        on_output=picture.add_output if picture else None)
    s = result.stats
    if args.report:  # before anything is printed: a closed stdout must not lose it
        write_output(args.report, json.dumps(result.report(), indent=2, default=str), "--report")
    unusable = no_sensor_frame(result, monitor)
    if unusable is not None:
        raise CanmonError(unusable)
    if picture is not None:  # before anything is printed, as the report
        _draw(picture, args.plot, monitor, args.input)
    print(f"{s.path}: {s.frames} frames in {s.lines} lines ({s.skipped} skipped, {s.malformed_count} malformed); "
          f"{result.span_s:.1f} s of traffic in {result.wall_s:.2f} s = {result.speed:,.0f}x real time")
    if monitor.intake.start is not None:
        print(start_header(monitor.intake.start))
    for bad in s.malformed[:10]:
        print(f"  malformed: {s.path} {bad}", file=sys.stderr)
    if s.malformed_count > 10:
        print(f"  ... {s.malformed_count - 10} more malformed lines (see --report)", file=sys.stderr)
    warning = unused_input(result, monitor)
    if warning is not None:
        print(f"canmon replay: warning: {warning}", file=sys.stderr)
    for line in summary_lines(monitor, result.ids_seen):
        print(line)
    if monitor.decider.mismatch is not None:
        print(mismatch_line(monitor))
    for line in dbc_lines(monitor, args.dbc):  # the exit stays 0: the replay ran; its flags may not hold
        print(f"canmon replay: warning: {line}", file=sys.stderr)
    print(f"wrote {result.output_frames} frames to {output}")
    if args.report:
        print(f"wrote {args.report}")
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


PLOT_SUFFIXES = (".png", ".svg", ".pdf")


def _timeline(path: Path, monitor: Monitor) -> Timeline:
    """What --plot draws, gathered during the replay; the path, and matplotlib, checked before it."""
    import importlib.util

    from canmon.timeline import Timeline

    if path.suffix.lower() not in PLOT_SUFFIXES:
        raise CanmonError(f"--plot '{path}' must end in {', '.join(PLOT_SUFFIXES)} (the suffix picks the format)")
    output_path(path, "--plot")
    if importlib.util.find_spec("matplotlib") is None:
        raise CanmonError("--plot needs matplotlib: pip install 'canmon[plot]'")
    return Timeline(monitor.codec)


def _draw(picture: Timeline, path: Path, monitor: Monitor, log: Path) -> None:
    assert monitor.intake.start is not None  # the log held sensor frames (no_sensor_frame)
    try:
        picture.draw(path, monitor.intake.start, detections=monitor.detections,
                     title=f"canmon replay {log.name}: readings, flags and confirmed faults")
    except OSError as e:
        raise CanmonError(f"writing --plot '{path}' failed: {e.strerror or e}") from None


def _progress_bar(stack: contextlib.ExitStack, log: LogFile, monitor: Monitor) -> Callable[[int], None]:
    """A bar of the log's bytes read (of those of frames fed, with --realtime) and the flight time reached,
    on a terminal (canmon.cli._progress); gone before the summary is printed."""
    import math

    from canmon.cli._progress import Progress

    size = log.bytes_read()
    bar = stack.enter_context(Progress(f"replaying {log.path.name}", None if size is None else size[1]))

    def progress(fed: int) -> None:
        if not bar.due():
            return
        read = log.bytes_read()
        done = 0.0 if read is None else read[0] * fed / max(log.stats.frames, 1)
        clock = monitor.clock
        bar.update(done, f"t={flight_s(monitor, clock):.0f} s" if math.isfinite(clock) else "")

    return progress


def _do_fleet(args: argparse.Namespace) -> int:
    import time

    from canmon.fleet import as_healthy, csv_text, run_fleet, summary

    alone = [flag for flag, given in (("--output", args.output), ("--report", args.report),
                                      ("--realtime", args.realtime), ("--plot", args.plot)) if given]
    if alone:
        raise CanmonError(f"{', '.join(alone)} {'is' if len(alone) == 1 else 'are'} for one log replayed alone; "
                          f"with several logs (or --jobs, --cluster, --fleet-out) use --fleet-out PATH.csv for "
                          "one row per log, or replay each log by itself")
    out = args.fleet_out
    if out is not None:
        if out.suffix.lower() != ".csv":
            raise CanmonError(f"--fleet-out '{out}' must end in .csv (its JSON summary goes beside it)")
        output_path(out, "--fleet-out")
    make_monitor = monitor_builder(args)
    make_monitor()  # a bad --model, --dbc ... is one error now, not a failed row per log
    jobs = args.jobs or 1
    where = f"on the Dask cluster at {args.cluster}" if args.cluster else f"in {jobs} process{'es' * (jobs > 1)}"
    print(f"replaying {len(args.input)} log{'s' * (len(args.input) > 1)} {where}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    rows = run_fleet(args.input, make_monitor, jobs=jobs, cluster=args.cluster,
                     on_row=lambda r: print(f"  {r.status}: {r.log} ({r.wall_s:.1f} s)", file=sys.stderr, flush=True))
    wall = time.perf_counter() - t0
    if args.healthy:
        as_healthy(rows)
    doc = summary(rows, jobs=jobs, cluster=args.cluster, wall_s=wall)
    if out is not None:  # before anything is printed: a closed stdout must not lose them
        write_output(out, csv_text(rows), "--fleet-out")
        write_output(out.with_suffix(".json"), json.dumps(doc, indent=2) + "\n", "--fleet-out")
    width = max(len(r.log) for r in rows)
    print(f"{'log':{width}s}  {'status':6s} {'frames':>9s} {'errors':>6s} {'false alarms':>12s} {'wall s':>7s}  "
          "first flags")
    for r in rows:
        flags = ", ".join(f"{ch} {cls} {t:.2f}" for ch, (cls, t) in r.first_flags.items()) or "-"
        fa = "-" if r.false_alarms is None else str(r.false_alarms)
        frames, errors = ("-", "-") if not r.ok else (f"{r.frames:,}", str(r.errors))
        print(f"{r.log:{width}s}  {r.status:6s} {frames:>9s} {errors:>6s} {fa:>12s} {r.wall_s:7.2f}  "
              f"{flags if r.ok else r.error}")
    failed = doc["failed"]
    print(f"{len(rows)} logs: {doc['ok']} ok, {failed} failed; {wall:.1f} s wall {where}")
    if doc["false_alarms_per_hour_upper"] is not None:
        print(f"false alarms: {doc['false_alarms']} in {doc['false_alarm_hours']:.2f} h of {doc['logs_with_scenario']} "
              f"log{'s' * (doc['logs_with_scenario'] != 1)} whose faults are known: at most "
              f"{doc['false_alarms_per_hour_upper']:.2g} an hour at 95 % confidence")
    if out is not None:
        print(f"wrote {out} and {out.with_suffix('.json')}")
    if failed == len(rows):
        raise CanmonError(f"every log failed ({failed} of {len(rows)})")
    return 0
