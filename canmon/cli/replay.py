"""``canmon replay``: run the monitor over a recorded log."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.cli._common import define_arguments, output_path, write_output
from canmon.cli._monitor_args import add_monitor_arguments, build_monitor, mismatch_line
from canmon.errors import CanmonError

if TYPE_CHECKING:
    from canmon.bus.replay import ReplayResult
    from canmon.monitor import Monitor

_IDS_SHOWN = 8  # most frequent IDs named in a message about the input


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
    from canmon.bus.replay import replay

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
    unusable = _no_sensor_frame(result, monitor)
    if unusable is not None:
        raise CanmonError(unusable)
    print(f"{s.path}: {s.frames} frames in {s.lines} lines ({s.skipped} skipped, {s.malformed_count} malformed); "
          f"{result.span_s:.1f} s of traffic in {result.wall_s:.2f} s = {result.speed:,.0f}x real time")
    for bad in s.malformed[:10]:
        print(f"  malformed: {s.path} {bad}", file=sys.stderr)
    if s.malformed_count > 10:
        print(f"  ... {s.malformed_count - 10} more malformed lines (see --report)", file=sys.stderr)
    c = monitor.counters
    warning = _unused_input(result, monitor)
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


def _id_text(can_id: int) -> str:
    return f"0x{can_id:03X}" if can_id <= 0x7FF else f"0x{can_id:08X}"


def _ids_seen(ids: dict[int, int], names: dict[int, str]) -> str:
    """The most frequent IDs with their counts, canmon's by name: '0x180 SensorHealth x200, 0x1A0 x20
    (and 4 more)'."""
    top = sorted(ids.items(), key=lambda kv: (-kv[1], kv[0]))
    text = ", ".join(f"{_id_text(i)}{' ' + names[i] if i in names else ''} x{n}" for i, n in top[:_IDS_SHOWN])
    return text + (f" (and {len(top) - _IDS_SHOWN} more)" if len(top) > _IDS_SHOWN else "")


def _sensor_ids(monitor: Monitor) -> dict[int, str]:
    from canmon.bus.codec import SENSOR_MESSAGES

    return {monitor.codec.frame_ids[name]: name for name in SENSOR_MESSAGES}


def _canmon_ids(monitor: Monitor) -> dict[int, str]:
    return {i: name for name, i in monitor.codec.frame_ids.items()}


def _no_sensor_frame(result: ReplayResult, monitor: Monitor) -> str | None:
    """What the log held, when the monitor accepted none of its frames as a sensor frame; else None."""
    c, s = monitor.counters, result.stats
    if c.sensor_frames:
        return None
    sensors = _sensor_ids(monitor)
    wanted = ", ".join(f"{name} {_id_text(i)}" for i, name in sorted(sensors.items()))
    text = (f"log '{s.path}' holds no usable canmon sensor frame ({wanted}): {s.lines} lines read, "
            f"{s.frames} frames ({s.skipped} lines skipped, {s.malformed_count} malformed)")
    if s.lines == 0 and s.frames == 0:
        return text + "; the file is empty"
    unread = [b for b in (s.malformed[0] if s.malformed else None, s.first_skipped) if b is not None]
    if unread:
        first = min(unread, key=lambda b: b.line_number)
        text += f"; first line not read as a frame: {first}"
    if not result.ids_seen:
        return text + "; no frame read"
    text += f"; IDs seen: {_ids_seen(result.ids_seen, _canmon_ids(monitor))}"
    with_sensor_id = sum(n for i, n in result.ids_seen.items() if i in sensors)
    if with_sensor_id:
        rejected = {"crc errors": c.crc_errors, "dlc errors": c.dlc_errors, "range errors": c.range_errors,
                    "duplicates": c.duplicates, "bad timestamps": c.bad_timestamps,
                    "extended, remote, error or FD frames": c.ignored}
        why = ", ".join(f"{k} {v}" for k, v in rejected.items() if v)
        text += f"; {with_sensor_id} frames carry a sensor ID, none accepted ({why or 'none counted'})"
    return text


def _unused_input(result: ReplayResult, monitor: Monitor) -> str | None:
    """A line of counts when the log held sensor frames and also malformed lines or frames that are not
    canmon's. Skipped lines alone say nothing (an ASC header, a comment): they are only counted."""
    c, s = monitor.counters, result.stats
    foreign = c.unknown_ids + c.ignored
    if not (s.malformed_count or foreign):
        return None
    text = (f"{s.path}: {c.sensor_frames} of {s.frames} frames in {s.lines} lines used as sensor frames; "
            f"not used: {s.skipped} lines skipped, {s.malformed_count} malformed")
    if foreign:
        known = _canmon_ids(monitor)
        others = {i: n for i, n in result.ids_seen.items() if i not in known}
        text += f", {foreign} frames not canmon's sensor frames (IDs: {_ids_seen(others, known)})"
    return text
