"""Flags shared by the commands that run the monitor core (monitor, replay, demo)."""

from __future__ import annotations

import argparse
from pathlib import Path

from canmon.monitor import Monitor, MonitorConfig


def add_monitor_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("monitor")
    g.add_argument("--dbc", type=Path, help="DBC file (default: the packaged dbc/engine.dbc)")
    g.add_argument("--model", type=Path, help="ONNX model; its card is the .json beside it (default: shipped)")
    g.add_argument("--residual", type=Path,
                   help="analytical-redundancy model, .npz with its .json card (default: shipped)")
    g.add_argument("--no-residual", action="store_true",
                   help="decide bias/drift without the residual model (the engine-transient gate only)")
    g.add_argument("--hop", type=float, default=MonitorConfig.hop_s,
                   help=f"seconds between classifications, a multiple of 0.05 (default: {MonitorConfig.hop_s})")
    g.add_argument("--confirm", type=int, default=MonitorConfig.confirm,
                   help=f"consecutive faulty hops that confirm a fault (default: {MonitorConfig.confirm})")


def build_monitor(args: argparse.Namespace) -> Monitor:
    """Load DBC and model (clear errors naming the file) and build the core."""
    from canmon.bus.codec import Codec, load_dbc
    from canmon.classifier import Classifier
    from canmon.redundancy.residual import ResidualModel

    codec = Codec(load_dbc(args.dbc)) if args.dbc else Codec()
    classifier = Classifier.load(args.model)
    no_residual = getattr(args, "no_residual", False)
    residual = None if no_residual else ResidualModel.load(getattr(args, "residual", None))
    try:
        config = MonitorConfig(hop_s=args.hop, confirm=args.confirm, residual=not no_residual)
        return Monitor(classifier, codec, config, residual)
    except ValueError as e:
        from canmon.errors import CanmonError

        raise CanmonError(str(e)) from None
