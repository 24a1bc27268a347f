"""Real SocketCAN: emulator, monitor and candump on vcan0 inside a throw-away qemu VM (tools/vcan-vm).

This machine's kernel has no CAN; the VM boots Debian's stock kernel, which has vcan. Under TCG
(no usable KVM here) Python runs 25-40x slower, so the in-VM flight is 6 s and the whole test
takes minutes (docs/hil.md has the measured wall time). Marked slow; skipped, with the reason,
when qemu or the other host tools are missing or when the VM cannot boot. The test never installs
packages (``VCANVM_NO_INSTALL=1``); ``tools/vcan-vm/hil-vcan.sh`` run by hand does.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from canmon.classifier import DEFAULT_MODEL

RIG = Path(__file__).resolve().parent.parent / "tools" / "vcan-vm"
HOST_TOOLS = ("qemu-system-x86_64", "candump", "cangen", "depmod", "stdbuf")


def _env(tmp_path: Path) -> dict[str, str]:
    return {**os.environ, "VCANVM_NO_INSTALL": "1", "VCANVM_LOG": str(tmp_path / "console.log")}


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_live_flags_on_vcan0_equal_the_replay_of_candumps_log(tmp_path: Path) -> None:
    missing = [t for t in HOST_TOOLS if shutil.which(t) is None]
    if missing:
        pytest.skip(f"host lacks {', '.join(missing)} (apt-get install --no-install-recommends qemu-system-x86 "
                    "busybox-static kmod can-utils)")
    assert DEFAULT_MODEL.exists(), f"the shipped model {DEFAULT_MODEL} is missing"
    # can the VM boot at all? (its kernel is downloaded and cached on the first run)
    boot = subprocess.run([str(RIG / "run-in-vm.sh"), "ip link show vcan0"], capture_output=True, text=True,
                          timeout=400, env={**_env(tmp_path), "VCANVM_TIMEOUT": "120"})
    if boot.returncode != 0 or "vcan0" not in boot.stdout:
        console = (tmp_path / "console.log").read_text(errors="replace")[-800:] \
            if (tmp_path / "console.log").exists() else ""
        pytest.skip(f"the vcan VM cannot boot here (status {boot.returncode}): {boot.stderr.strip()[-400:]} "
                    f"{console}")
    out = tmp_path / "rig"
    t0 = time.monotonic()
    proc = subprocess.run([str(RIG / "hil-vcan.sh"), str(out)], capture_output=True, text=True, timeout=840,
                          env={**_env(tmp_path), "HOST_REPLAY": "1"})
    wall = time.monotonic() - t0
    print(proc.stdout[-4000:], proc.stderr[-2000:], f"\nrig wall time {wall:.0f} s", sep="\n")
    if proc.returncode == 125:
        pytest.skip(f"the vcan VM died without a result: {proc.stderr.strip()[-400:]}")
    res = json.loads((out / "vcan-result.json").read_text())
    assert proc.returncode == 0, res["problems"]
    h, f = res["health_frames"], res["frames"]
    assert h["identical"] and h["reached_bus"] and h["compared"] > 0
    assert f["lost_on_bus"] == 0 and f["lost_by_monitor"] == 0 and f["counter_errors"] == 0
