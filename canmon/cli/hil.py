"""``canmon hil``: run scenario files on a rig of three processes sharing one loopback CAN bus."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._model import add_model_argument
from canmon.cli._types import nonnegative_float, positive_float


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "hil", help="hardware-in-the-loop scenarios: emulator, monitor and fault insertion on a shared bus",
        description="For every scenario: start a python-can-remote server on 127.0.0.1 (virtual bus), "
                    "'canmon monitor --no-table' and 'canmon emulate' as its clients, send FaultInject frames "
                    "at the scenario's times, and check the monitor's SensorHealth frames against the "
                    "scenario's expectations. Real time. Exit status 0 only if every scenario passes. "
                    "File format (the one canmon emulate reads): docs/scenarios.md.")
    p.set_defaults(func=_do_hil)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenarios", nargs="+", type=Path, help="scenario TOML files, or folders of them")
    p.add_argument("--out", type=Path, default=Path("out/hil"),
                   help="folder for each scenario's logs and the result (default: out/hil)")
    p.add_argument("--json", type=Path, help="write the JSON result here (default: OUT/result.json)")
    add_model_argument(p)
    p.add_argument("--dbc", type=Path, help="DBC file for the monitor (default: the packaged one)")
    p.add_argument("--monitor-arg", action="append", default=[], metavar="ARG",
                   help="pass ARG on to 'canmon monitor' (repeatable), e.g. --monitor-arg=--confirm=3")
    p.add_argument("--load-fps", type=nonnegative_float,
                   help="extra frames/s of an unknown id (0x7F0) from the harness, to load the bus "
                        "(default: the scenario's [bus] load_fps, else 0)")
    p.add_argument("--ready-timeout", type=positive_float, default=90.0,
                   help="seconds to wait for a process to come up (default: 90)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines, only the table")


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM stops the rig in order, as Ctrl-C does


def _do_hil(args: argparse.Namespace) -> int:
    if threading.current_thread() is not threading.main_thread():
        return _run(args)
    old = signal.signal(signal.SIGTERM, _interrupt)
    try:
        return _run(args)
    finally:
        signal.signal(signal.SIGTERM, old)


def _run(args: argparse.Namespace) -> int:
    from canmon.hil import (
        code_fingerprint,
        find_scenarios,
        format_table,
        load_hil_scenario,
        model_card,
        results_document,
        run_scenario,
    )

    files = find_scenarios(args.scenarios)
    scenarios = [load_hil_scenario(f) for f in files]  # every file is checked before anything runs
    monitor_args: list[str] = []
    if args.model:
        monitor_args += ["--model", str(args.model.resolve())]
    if args.dbc:
        monitor_args += ["--dbc", str(args.dbc.resolve())]
    monitor_args += args.monitor_arg
    say = (lambda s: None) if args.quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    results = []
    for f, sc in zip(files, scenarios):
        r = run_scenario(sc, args.out / f.stem, python=sys.executable, monitor_args=monitor_args,
                         load_fps=args.load_fps, ready_timeout_s=args.ready_timeout, on_event=say)
        verdict = "PASS" if r.passed else "FAIL"
        say(f"{sc.name}: {verdict} ({r.wall_s:.1f} s wall)" + (f": {r.error}" if r.error else ""))
        results.append(r)
    print(format_table(results))
    doc = results_document(results, bus={"interface": "remote", "server": "python -m can_remote -i virtual -c 0 "
                                         "-H 127.0.0.1", "preserve_timestamps": True})
    doc["monitor_args"] = monitor_args
    doc["model"] = model_card(monitor_args)
    doc["code_sha256"] = code_fingerprint()
    changed = sorted({r.name for r in results if r.code_sha256 != doc["code_sha256"]})
    doc["code_changed_during_run"] = changed
    if changed:
        print(f"warning: canmon's sources changed during the run (scenarios {', '.join(changed)} ran older code)")
    out = args.json or args.out / "result.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2, default=str))
    print(f"wrote {out}")
    return 0 if doc["passed"] else 1
