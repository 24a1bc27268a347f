"""``canmon figure``: one channel under each of the seven conditions (like the paper's Figure 3)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from canmon.cli._common import define_arguments, output_path
from canmon.cli._types import nonnegative_int
from canmon.errors import CanmonError

if TYPE_CHECKING:
    import numpy as np


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("figure", help="plot one channel under each of the seven conditions (PNG)")
    p.set_defaults(func=_do_figure)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("output", type=Path, nargs="?", default=Path("conditions.png"),
                   help="the PNG to write (default: conditions.png in the current folder; the one in the docs "
                        "is made with docs/figures/conditions.png)")
    p.add_argument("--channel", default="T45", help="channel to show (default: T45)")
    p.add_argument("--seed", type=nonnegative_int, default=3)


def conditions(channel: str, seed: int, duration_s: float = 6.0, onset_s: float = 2.0) -> dict[str, np.ndarray]:
    """The same healthy flight, then each fault class from ``onset_s`` on: name -> readings."""
    import numpy as np

    from canmon.channels import INDEX
    from canmon.health import FaultClass
    from canmon.sim.faults import random_fault
    from canmon.sim.scenario import Scenario
    from canmon.sim.simulation import Simulator

    out = {}
    rng = np.random.default_rng(seed)
    faults = {k: random_fault(k, channel, onset_s, rng) for k in FaultClass if k is not FaultClass.normal}
    for kind in FaultClass:
        sc = Scenario(duration_s=duration_s, seed=seed, manoeuvre={"kind": "ramps", "start": 40.0,
                                                                  "hold_s": (1.5, 2.0), "ramp_s": (3.0, 4.0)},
                      faults=[faults[kind]] if kind in faults else [])
        out[kind.name] = Simulator(sc).advance(int(duration_s * 100)).reading[:, INDEX[channel]]
    return out


def _do_figure(args: argparse.Namespace) -> int:
    import numpy as np

    from canmon.channels import channel

    ch = channel(args.channel)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise CanmonError("canmon figure needs matplotlib: pip install 'canmon[train]'") from None
    output_path(args.output, "output")
    data = conditions(ch.name, args.seed)
    fig, axes = plt.subplots(len(data), 1, figsize=(8, 12), sharex=True)
    for ax, (name, y) in zip(axes, data.items()):
        t = np.arange(len(y)) / 100.0
        ax.plot(t, y, lw=0.8)
        ax.axvline(2.0, color="r", ls=":", lw=0.8)
        ax.set_ylabel(f"{ch.name} ({ch.unit})")
        ax.set_title(name.replace("_", " "), fontsize=9, loc="left")
    axes[-1].set_xlabel("time (s); fault onset at the dotted line")
    fig.tight_layout()
    try:
        fig.savefig(args.output, dpi=110)
    except OSError as e:
        raise CanmonError(f"writing output '{args.output}' failed: {e.strerror or e}") from None
    print(f"wrote {args.output.resolve()}")
    return 0
