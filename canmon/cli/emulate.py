"""``canmon emulate``: run a scenario and send the engine's sensor frames on a CAN bus."""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

from canmon.cli._common import (
    add_bus_arguments,
    bus_choice,
    define_arguments,
    open_bus,
    output_path,
    stop_on_signals,
)
from canmon.cli._defaults import ENGINES
from canmon.cli._types import nonnegative_int, positive_float


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="run the engine-ECU emulator on a CAN bus",
                       description="Simulate the engine and its nine sensors and send EngineSensors1..3 "
                                   "every 10 ms. Obeys FaultInject / FaultClear frames from the bus.")
    p.set_defaults(func=_do_emulate)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_bus_arguments(p)
    p.add_argument("--scenario", type=Path, help="scenario TOML (flight, manoeuvre, faults; the format canmon hil "
                                                 "reads too: docs/scenarios.md)")
    p.add_argument("--engine", choices=ENGINES,
                   help="engine model, overriding the scenario's 'engine' (default: the scenario's, else turboshaft)")
    p.add_argument("--duration", type=positive_float,
                   help="seconds to run (default: the scenario's duration_s; forever without --scenario)")
    p.add_argument("--seed", type=nonnegative_int, help="random seed (default: the scenario's)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="realtime", action="store_true", default=True,
                      help="pace to the wall clock, drift-free (default)")
    pace.add_argument("--fast", dest="realtime", action="store_false",
                      help="as fast as possible; timestamps from simulated time")
    p.add_argument("--log", type=Path, help="write every frame to this log (.log candump, .asc, .blf, ...), and "
                                            "the scenario and its faults beside it in LOG.scenario.json (so a "
                                            "replay of several logs counts false alarms)")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress output (with --fast and a duration, a progress bar where stderr is a terminal)")


def _do_emulate(args: argparse.Namespace) -> int:
    from canmon.bus.logs import open_writer
    from canmon.channels import DT
    from canmon.cli._progress import Progress
    from canmon.sim.emulator import Emulator, EmulatorStats, run
    from canmon.sim.groundtruth import write_sidecar
    from canmon.sim.scenario import Scenario, load_scenario

    if args.scenario:
        scenario = load_scenario(args.scenario, engine=args.engine)
    else:
        scenario = Scenario(duration_s=None, engine=args.engine or "turboshaft")
    duration = args.duration if args.duration is not None else scenario.duration_s
    if args.duration is None and args.scenario is None:
        duration = None  # the built-in scenario runs until stopped
    if args.log:
        output_path(args.log, "--log")  # its folder made now (out/flight.log in a fresh folder)
    emulator = Emulator(scenario, seed=args.seed)
    say = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr))
    choice = bus_choice(args)
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        writer = stack.enter_context(open_writer(args.log)) if args.log else None
        bus = stack.enter_context(open_bus(choice))
        stop = stack.enter_context(stop_on_signals())
        say(f"emulating '{scenario.name}' ({scenario.engine}, seed {emulator.sim.seed}) on {choice.name} "
            f"({choice.where()}), "
            f"{'realtime' if args.realtime else 'fast'}, "
            f"{'until stopped' if duration is None else f'{duration:g} s'}")
        if scenario.harness_keys:  # the file is also a HIL scenario: say what of it this run leaves out
            keys = ", ".join({"expect": "[[expect]]", "bus": "[bus]"}.get(k, k) for k in scenario.harness_keys)
            say(f"{scenario.source}: {keys}: for canmon hil, which checks the monitor against them; "
                "emulate flies the flight and its faults")
        # --fast runs ahead of the clock: a bar shows how far, on a terminal (canmon.cli._progress)
        bar = stack.enter_context(Progress("emulating", duration, force_terminal=None if (
            duration is not None and not args.realtime and not args.quiet) else False))

        def progress(st: EmulatorStats) -> None:
            if bar.due():
                bar.update(st.samples * DT, f"{st.samples * DT:.0f} of {duration:g} s simulated")

        stats = run(emulator, bus, duration_s=duration, realtime=args.realtime,
                    log=writer.write if writer else None, stop=stop, on_event=say, on_progress=progress)
    wall = time.perf_counter() - t0
    if args.log:  # the faults the run put on the channels: the scenario's and those obeyed from the bus
        write_sidecar(args.log, scenario=scenario.name, engine=scenario.engine, seed=emulator.sim.seed,
                      start_time=emulator.start_time, faults=emulator.sim.faults)
    say(f"sent {stats.frames_sent} frames ({stats.samples / 100:.2f} s simulated) in {wall:.2f} s"
        f" = {stats.frames_sent / max(wall, 1e-9):,.0f} frames/s; commands obeyed {stats.commands}"
        + (f", rejected {len(stats.rejected_commands)}" if stats.rejected_commands else "")
        + (f", send errors {stats.send_errors}" if stats.send_errors else ""))
    for r in stats.rejected_commands:
        say(f"  rejected: {r}")
    return 0
