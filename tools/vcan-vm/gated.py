"""Start a canmon subcommand in two steps: import now, run when told (inside the slow VM).

usage: python gated.py GATE_DIR NAME -- canmon-args...

Imports what the subcommand needs (under TCG, importing numpy/scipy/onnxruntime takes 30-60 s),
creates GATE_DIR/NAME.ready, waits for GATE_DIR/NAME.go, then runs ``canmon <canmon-args>``. So
inside.sh can let the emulator and the replay import while the monitor loads, and start the
flight only once all three are ready.
"""

from __future__ import annotations

import importlib
import sys
import time
from pathlib import Path

HEAVY = {
    "emulate": ("canmon.sim.emulator", "canmon.sim.scenario", "canmon.bus.logs", "can.interfaces.socketcan"),
    "replay": ("canmon.bus.replay", "canmon.classifier", "canmon.monitor", "canmon.bus.logs", "canmon.features"),
}


def main() -> int:
    gate, name, sep, *args = sys.argv[1:]
    if sep != "--" or not args:
        sys.exit(__doc__)
    for mod in HEAVY.get(args[0], ()):
        importlib.import_module(mod)
    from canmon.cli import main as canmon_main

    d = Path(gate)
    (d / f"{name}.ready").touch()
    while not (d / f"{name}.go").exists():
        time.sleep(0.05)
    return canmon_main(args)


if __name__ == "__main__":
    sys.exit(main())
