"""``canmon campaign``: the detection campaign (``canmon.hil.campaign``) -> its section of docs/results.md.

Many simulated flights with random faults and fault-free flight hours through the monitor core, on
all cores; prints the section (detection, isolation, delays, false alarms, SNR bins) and, unless
``--no-write``, writes it and ``--json``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from canmon.cli._common import define_arguments
from canmon.cli._types import nonnegative_float, nonnegative_int, positive_float, positive_int
from canmon.paths import ROOT

RESULTS = ROOT / "docs" / "results.md"
CAMPAIGN_JSON = ROOT / "docs" / "campaign.json"
# the flags that make the figures, in --help order: the command written into the section
_FIGURE_FLAGS = ("engine", "healthy", "faults", "hours", "seed", "workers", "model", "residual", "hop", "confirm",
                 "batch", "set", "json", "no_write")


def _add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--engine", choices=("turboshaft", "turbofan"), default="turboshaft",
                   help="the simulated engine the flights are flown on (default: turboshaft, canmon's own)")
    p.add_argument("--healthy", type=Path, nargs="+", metavar="LOG",
                   help="inject the faults into these healthy recordings of an engine instead of simulated flights, "
                        "and take their whole length as the fault-free hours (--hours caps them)")
    p.add_argument("--faults", type=nonnegative_int, default=1008)
    p.add_argument("--hours", type=nonnegative_float, default=10.0)
    p.add_argument("--seed", type=nonnegative_int, default=2026)
    p.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1)
    p.add_argument("--model", help="model bundle folder, or an ONNX file (default: the shipped bundle)")
    p.add_argument("--residual", help="residual model file (default: the shipped one; --set residual=0: none)")
    p.add_argument("--hop", type=positive_float, default=0.25)
    p.add_argument("--confirm", type=positive_int, default=2)
    p.add_argument("--batch", type=positive_int, default=48, help="flights simulated together")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="another monitor setting (a field of MonitorConfig or its Thresholds), e.g. "
                        "--set transient_channels=3 (repeatable)")
    p.add_argument("--json", type=Path, help="write the summary here (default: docs/campaign.json, unless --no-write)")
    p.add_argument("--no-write", action="store_true", help="print only; do not touch docs/")
    p.add_argument("--records", type=Path, help="also write each flight's record (fault, SNR, detections), JSON lines")
    p.add_argument("--render", action="store_true", help="rewrite the docs/results.md section from --json only")
    return p


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "campaign",
        help="detection campaign: random faults and fault-free hours through the monitor -> docs/results.md",
        description="Detection campaign: many simulated flights with random faults, and fault-free flight hours.",
    )
    p.set_defaults(func=_do_campaign)
    define_arguments(p, _add_arguments)


def command_line(args: argparse.Namespace) -> str:
    """``canmon campaign`` with the figure-making flags that differ from their defaults (--records, a
    side output, and --render left out)."""
    defaults = vars(_add_arguments(argparse.ArgumentParser()).parse_args([]))
    words = ["canmon", "campaign"]
    for dest in _FIGURE_FLAGS:
        value: Any = getattr(args, dest)
        if value == defaults[dest]:
            continue
        flag = "--" + dest.replace("_", "-")
        if dest == "set":
            for pair in value:
                words += [flag, pair]
        elif value is True:
            words.append(flag)
        elif isinstance(value, list):
            words += [flag, *(str(v) for v in value)]
        else:
            words += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
    return " ".join(words)


def _do_campaign(args: argparse.Namespace) -> int:
    import json
    import time

    # the worker processes fill the cores: one OpenMP thread each in the libraries they load
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from canmon.hil import campaign
    from canmon.perf import machine
    from canmon.report import write_section

    if args.render:
        saved = json.loads((args.json or CAMPAIGN_JSON).read_text())
        write_section(RESULTS, campaign.SECTION, campaign.markdown(saved["summary"], saved["meta"]))
        return 0
    extra: dict[str, Any] = dict(campaign.config_overrides(args.set))
    if args.residual:
        extra["residual_model"] = args.residual
    t0 = time.perf_counter()
    flights: str | None
    if args.healthy:
        records, flights = _on_recordings(args)
    else:
        cases = campaign.make_cases(args.faults, args.hours, args.seed)
        records = campaign.fly(cases, args.seed, workers=args.workers, model=args.model, hop_s=args.hop,
                               confirm=args.confirm, batch=args.batch, extra={**extra, "engine": args.engine},
                               progress=True)
        flights = None if args.engine == "turboshaft" else (
            "the turbofan (canmon/sim/turbofan.py): random flight condition 0-8 km within its envelope, its own "
            "sensors' noise, aggressive lever steps and ramps")
    wall = time.perf_counter() - t0
    s = campaign.summarise(records)
    if args.records:
        args.records.write_text("".join(json.dumps(r) + "\n" for r in records))
    config = f"hop {args.hop} s, confirm {args.confirm} hops" + "".join(f", {k} {v}" for k, v in extra.items())
    meta = {"machine": machine(), "workers": args.workers, "wall_s": wall, "command": command_line(args),
            "config": config, **({"flights": flights} if flights else {})}
    mismatched = sum(bool(r.get("mismatch")) for r in records)
    if mismatched:
        print(f"warning: the model did not fit the engine in {mismatched} of {len(records)} flights "
              "(model_mismatch): run canmon learn on its healthy recordings")
    text = campaign.markdown(s, meta)
    print(text)
    if args.json is not None or not args.no_write:
        (args.json or CAMPAIGN_JSON).write_text(json.dumps({"summary": s, "meta": meta}, indent=1, default=str))
    if not args.no_write:
        write_section(RESULTS, campaign.SECTION, text)
    return 0


def _on_recordings(args: argparse.Namespace) -> tuple[list[dict[str, Any]], str]:
    """The campaign on healthy recordings: faults injected into them, the bundle's monitor over them."""
    from canmon.errors import CanmonError
    from canmon.learn.campaign import fly_recorded, recorded_cases
    from canmon.learn.recordings import read_recordings
    from canmon.learn.screening import screen
    from canmon.redundancy.stats import noise_sigma

    if args.set or args.residual or args.hop != 0.25 or args.confirm != 2:
        raise CanmonError("--healthy runs the bundle's monitor as canmon replay runs it: use --model DIR, "
                          "without --set, --residual, --hop or --confirm")
    screened = screen(read_recordings(args.healthy))
    print(screened.report())
    segs = [s.values for s in screened.segments]
    sigmas = [noise_sigma(v, axis=0) for v in segs]
    chans = tuple(n for n, p in zip(_names(), screened.present) if p)
    cases = recorded_cases([len(v) for v in segs], args.faults, args.hours, args.seed, channels=chans)
    if not cases:
        raise CanmonError(f"{', '.join(map(str, args.healthy))}: no stretch of 20 s without a gap to inject into")
    model = Path(args.model) if args.model else None
    from canmon.bundle import DEFAULT_BUNDLE

    records = fly_recorded(cases, segs, sigmas, model or DEFAULT_BUNDLE, workers=args.workers, seed=args.seed,
                           progress=True)
    files = ", ".join(p.name for p in args.healthy)
    return records, f"injected into the healthy recordings {files} ({screened.hours:.2f} h usable)"


def _names() -> tuple[str, ...]:
    from canmon.channels import NAMES

    return NAMES
