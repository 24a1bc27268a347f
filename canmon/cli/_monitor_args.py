"""Flags shared by the commands that run the monitor core (monitor, replay, demo)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canmon.cli._defaults import CONFIRM, HOP_S
from canmon.cli._model import add_model_argument, resolve_model
from canmon.cli._times import flight_s
from canmon.cli._types import positive_float, positive_int

if TYPE_CHECKING:
    from canmon.monitor import Monitor


def add_monitor_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("monitor")
    g.add_argument("--dbc", type=Path, help="DBC file (default: the packaged dbc/engine.dbc)")
    add_model_argument(g)
    g.add_argument("--residual", type=Path,
                   help="analytical-redundancy model, .npz with its .json card (default: the bundle's)")
    g.add_argument("--no-residual", action="store_true",
                   help="decide bias/drift without the residual model (the engine-transient gate only)")
    g.add_argument("--hop", type=positive_float,
                   help=f"seconds between classifications, a multiple of 0.05 (default: {HOP_S})")
    g.add_argument("--confirm", type=positive_int,
                   help=f"consecutive faulty hops that confirm a fault (default: {CONFIRM})")


def build_monitor(args: argparse.Namespace) -> Monitor:
    """Load DBC, bundle and models (clear errors naming the file or the part) and build the core: the
    bundle's thresholds first, then the user's flags."""
    from canmon.bus.codec import Codec, load_dbc
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor, MonitorConfig
    from canmon.redundancy.residual import ResidualModel

    codec = Codec(load_dbc(args.dbc)) if args.dbc else Codec()
    choice = resolve_model(args.model)
    classifier = Classifier.load(choice.cnn)
    no_residual = getattr(args, "no_residual", False)
    residual = None if no_residual else ResidualModel.load(getattr(args, "residual", None) or choice.residual)
    settings: dict[str, Any] = choice.bundle.config_overrides() if choice.bundle is not None else {}
    if args.hop is not None:
        settings["hop_s"] = args.hop
    if args.confirm is not None:
        settings["confirm"] = args.confirm
    settings["residual"] = not no_residual
    from canmon.redundancy.lever import CONTROL_LAW

    lever = choice.bundle.lever_model() if choice.bundle is not None else CONTROL_LAW
    try:
        return Monitor(classifier, codec, MonitorConfig.of(**settings), residual, lever=lever)
    except ValueError as e:
        from canmon.errors import CanmonError

        raise CanmonError(str(e)) from None


MONITOR_FLAGS = ("dbc", "model", "residual", "no_residual", "hop", "confirm")  # what build_monitor reads


def monitor_builder(args: argparse.Namespace) -> Callable[[], Monitor]:
    """`build_monitor` bound to the monitor flags of ``args`` alone: a picklable callable that builds the
    same monitor in another process or on another machine (`canmon.fleet`)."""
    import functools

    flags = argparse.Namespace(**{k: getattr(args, k, None) for k in MONITOR_FLAGS})
    return functools.partial(build_monitor, flags)


def mismatch_line(monitor: Monitor) -> str:
    """What the terminal says once the monitor found its models do not fit the engine it hears."""
    from canmon.channels import NAMES
    from canmon.monitor.status import MISMATCH_ADVICE

    assert monitor.decider.mismatch is not None
    t, chans = monitor.decider.mismatch
    return (f"warning: {MISMATCH_ADVICE} (at t={flight_s(monitor, t):.2f} s, {len(chans)} channels off what the "
            f"bundle predicts: {', '.join(NAMES[c] for c in chans)}); from then on bias and drift are decided by "
            "the windows alone")


def dbc_lines(monitor: Monitor, dbc: Path | None, said: int = 0) -> list[str]:
    """What the terminal says of each channel found mostly beyond the DBC's range, from the ``said``-th
    on (those not said yet), naming the DBC; its flags on that channel may be the DBC's, not the sensor's."""
    from canmon.monitor.status import dbc_line

    name = f"--dbc {dbc}" if dbc is not None else "the packaged dbc/engine.dbc"
    start = monitor.intake.start or 0.0
    return [f"{dbc_line(f, start)} (decoded with {name}; its flags may be the DBC's, not the sensor's)"
            for f in monitor.intake.dbc_fit.found[said:]]
