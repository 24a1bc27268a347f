"""Write the flight that canplayer plays on vcan0 in the VM's second phase, exactly paced.

usage: python player_log.py SCENARIO OUT.log [LOAD_FPS]     (hil-vcan.sh: LOAD_FPS 0, cangen loads the bus)

The emulator's frames of SCENARIO (its whole duration, simulated time from 0) plus LOAD_FPS frames/s
of id 0x7F0, in candump -L format on interface vcan0. In the VM, Python cannot generate 300 frames/s
in real time (the emulator reaches ~150-300 frames/s under TCG), so this phase separates the
monitor's capacity from the emulator's: canplayer (C) sends at the log's own times.
"""

from __future__ import annotations

import sys

import can

from canmon.bus.logs import open_writer
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import load_scenario

LOAD_ID = 0x7F0


def main() -> int:
    scenario, out = sys.argv[1], sys.argv[2]
    load = float(sys.argv[3]) if len(sys.argv) > 3 else 100.0
    sc = load_scenario(scenario)
    n = int(round((sc.duration_s or 6.0) * 100))
    frames = Emulator(sc).step(n)
    if load > 0:
        k = int(n / 100 * load)
        frames += [can.Message(timestamp=(i + 0.5) / load, arbitration_id=LOAD_ID, is_extended_id=False,
                               data=i.to_bytes(4, "little") + b"LOAD") for i in range(k)]
    frames.sort(key=lambda m: m.timestamp)
    with open_writer(out, channel="vcan0") as w:
        w.write_messages(frames)
    print(f"{out}: {len(frames)} frames over {n / 100:g} s = {len(frames) / (n / 100):.0f} frames/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
