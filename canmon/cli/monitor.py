"""``canmon monitor``: live on a CAN bus; fault flags back on the same bus."""

from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.cli._common import (
    EXIT_BROKEN_PIPE,
    add_bus_arguments,
    bus_choice,
    define_arguments,
    open_bus,
    output_path,
    stdout_to_devnull,
    stop_on_signals,
    write_output,
)
from canmon.cli._defaults import MAX_LAG_S
from canmon.cli._monitor_args import add_monitor_arguments, build_monitor, dbc_lines, mismatch_line
from canmon.cli._types import positive_float

if TYPE_CHECKING:
    from canmon.bus.live import LiveStats
    from canmon.monitor import Monitor


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="monitor a live CAN bus and send SensorHealth / MonitorStatus on it")
    p.set_defaults(func=_do_monitor)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    add_monitor_arguments(p)
    p.add_argument("--log", type=Path, help="record input and output frames (.log candump, .asc, .blf ...)")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds (default: until Ctrl-C)")
    p.add_argument("--report", type=Path, help="write a JSON report at the end")
    p.add_argument("--no-table", action="store_true", help="no live table, one line per state change")
    p.add_argument("--max-lag", type=positive_float, default=MAX_LAG_S, metavar="SECONDS",
                   help="once a frame has waited this long for the monitor, skip the classification of the hops "
                        "before the fresher frames to catch up (MonitorStatus degraded; default: %(default)g)")
    p.add_argument("--no-shedding", action="store_true",
                   help="never skip hops: every frame waits its turn, however late its flags")


def _do_monitor(args: argparse.Namespace) -> int:
    import json

    from canmon.bus.live import run_live, silence_warning
    from canmon.bus.logs import open_writer
    from canmon.cli._summary import summary_lines
    from canmon.cli._times import start_header
    from canmon.monitor.status import status_counts

    monitor = build_monitor(args)
    for path, flag in ((args.log, "--log"), (args.report, "--report")):
        if path is not None:
            output_path(path, flag)  # its folder made now, not after the run
    choice = bus_choice(args)
    open_bus(choice).shutdown()  # fail at start, with a clear message, if the bus cannot be opened
    print(f"monitoring {choice.name} ({choice.where()})", file=sys.stderr, flush=True)
    with contextlib.ExitStack() as stack:
        writer = stack.enter_context(open_writer(args.log)) if args.log else None
        stop = stack.enter_context(stop_on_signals())
        update = None
        headed: list[bool] = []  # what t=0 is was said (the live table's title says it)
        if not args.no_table and sys.stdout.isatty():
            from rich.live import Live

            from canmon.cli.display import table

            live_view = stack.enter_context(Live(table(monitor), refresh_per_second=4))
            update = lambda: live_view.update(table(monitor))  # noqa: E731
        else:
            last: list[object] = []

            def update() -> None:
                now = [*(h.name for h in monitor.health), monitor.shedding]
                if now != last:
                    if monitor.intake.start is not None and not headed:  # what t=0 is, once
                        print(start_header(monitor.intake.start), flush=True)
                        headed.append(True)
                    print(state_line(monitor), flush=True)
                    last[:] = now

        said: list[bool] = []
        dbc_said: list[str] = []
        shown = update
        pipe_closed: list[bool] = []

        def update_and_tell() -> None:
            try:
                shown()
            except BrokenPipeError:  # `canmon monitor | head`: stop as after Ctrl-C, the log and report kept
                stdout_to_devnull()
                pipe_closed.append(True)
                stop.set()
                return
            if monitor.decider.mismatch is not None and not said:
                print(mismatch_line(monitor), file=sys.stderr, flush=True)
                said.append(True)
            for line in dbc_lines(monitor, args.dbc, len(dbc_said)):  # each channel once
                print(f"warning: {line}", file=sys.stderr, flush=True)
                dbc_said.append(line)

        stats = run_live(monitor, lambda: open_bus(choice), stop=stop, log=writer.write if writer else None,
                         on_update=update_and_tell, on_event=lambda e: print(e, file=sys.stderr, flush=True),
                         duration_s=args.duration, silence_warning=silence_warning(choice.name, choice.interface),
                         max_lag_s=None if args.no_shedding else args.max_lag)
    if args.report:  # before anything is printed: a closed stdout must not lose it
        write_output(args.report, json.dumps({**monitor.summary(), "live": vars(stats)}, indent=2, default=str),
                     "--report")
    print(f"frames in {stats.frames_in}, out {stats.frames_out}; cpu {stats.cpu_s:.2f} s over {stats.wall_s:.2f} s "
          f"({100 * stats.cpu_s / max(stats.wall_s, 1e-9):.1f} % of a core)", file=sys.stderr)
    print(f"status counts: {status_counts(monitor.codec, monitor.counters)}", file=sys.stderr)
    print(f"load: {load_line(monitor, stats)}", file=sys.stderr)
    if monitor.counters.frames:  # nothing heard: the lines above say so
        if monitor.intake.start is not None and not headed:
            print(start_header(monitor.intake.start))
        for line in summary_lines(monitor):
            print(line)
    return EXIT_BROKEN_PIPE if pipe_closed else 0


def state_line(monitor: Monitor) -> str:
    """One line of every channel's health, after the frame time it holds at, in seconds since the first
    sensor frame ('t=12.35 PLA=normal ...'); no time before the first frame (the monitor's clock is -inf
    then); while the monitor skips hops to keep up, and a while after, ' (degraded: 14 hops skipped)'."""
    import math

    from canmon.channels import NAMES
    from canmon.cli._times import flight_s

    when = f"t={flight_s(monitor, monitor.clock):.2f} " if math.isfinite(monitor.clock) else ""
    line = when + " ".join(f"{n}={h.name}" for n, h in zip(NAMES, monitor.health))
    return line + (f" (degraded: {monitor.counters.hops_skipped} hops skipped)" if monitor.shedding else "")


def load_line(monitor: Monitor, stats: LiveStats) -> str:
    """What the run cost the intake and the classification, at the end: 'hops skipped 0 of 480, frames
    dropped 0, queue high water 31 frames, longest wait 0.06 s'."""
    c = monitor.counters
    return (f"hops skipped {c.hops_skipped} of {c.hops + c.hops_skipped} (behind {stats.behind_s:.1f} s), "
            f"frames dropped {stats.frames_dropped}, queue high water {stats.queue_high_water} frames, "
            f"longest wait {stats.lag_max_s:.2f} s")
