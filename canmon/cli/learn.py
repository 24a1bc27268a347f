"""``canmon learn``: fit a model bundle to an engine from its own healthy recordings."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canmon.cli._common import define_arguments
from canmon.cli._defaults import LEARN
from canmon.cli._types import nonnegative_float, nonnegative_int, positive_float, positive_int


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "learn", help="fit a model bundle to your engine from its healthy recordings (needs the train extra)",
        description="Read healthy recordings of an engine (any log format canmon replay reads), screen out "
                    "what is not normal, fit the residual model and the CNN to them, set the thresholds on a "
                    "held-out part, validate on another (fault-free, and with faults injected), and write a model "
                    "bundle: canmon replay/monitor --model DIR. Needs torch: pip install 'canmon[train]'. "
                    "docs/commissioning.md tells what is learned and from how much data.")
    p.set_defaults(func=_do_learn)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    d = LEARN  # canmon.learn.fit.LearnConfig's defaults
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="healthy recordings of the engine")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the bundle folder to write")
    p.add_argument("--seed", type=nonnegative_int, default=d["seed"],
                   help=f"seed of the split, the fits and the injected faults (default {d['seed']})")
    p.add_argument("--workers", type=positive_int, default=d["workers"],
                   help=f"processes and threads (default {d['workers']})")
    p.add_argument("--false-alarms-per-hour", type=positive_float, default=d["false_alarms_per_hour"],
                   help=f"the false-alarm rate the thresholds are set for (default {d['false_alarms_per_hour']})")
    p.add_argument("--validation-faults", type=positive_int, default=d["validation_faults"],
                   help=f"faults injected into the held-out recordings for the report "
                        f"(default {d['validation_faults']})")
    p.add_argument("--min-hours", type=nonnegative_float, default=d["min_hours"],
                   help=f"refuse with fewer usable hours than this (default {d['min_hours']})")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def _do_learn(args: argparse.Namespace) -> int:
    from importlib.util import find_spec

    from canmon.errors import CanmonError

    if find_spec("torch") is None:  # asked, not imported: torch is imported under canmon.train alone
        raise CanmonError("canmon learn needs the train extra (torch): pip install 'canmon[train]'")
    from canmon.learn.fit import LearnConfig, learn

    cfg = LearnConfig(seed=args.seed, workers=args.workers, false_alarms_per_hour=args.false_alarms_per_hour,
                      validation_faults=args.validation_faults, min_hours=args.min_hours,
                      progress=not args.quiet and sys.stderr.isatty())
    learn(args.logs, args.out, cfg, say=lambda s: print(s, flush=True))
    return 0
