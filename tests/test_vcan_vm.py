"""Real SocketCAN: emulator, monitor and candump on vcan0 inside a throw-away qemu VM (tools/vcan-vm).

This machine's kernel has no CAN; the VM boots Debian's stock kernel, which has vcan. Under TCG
(no usable KVM here) Python runs 25-40x slower, so the in-VM flight is 6 s and the whole test
takes minutes (tools/vcan-vm/README.md has the measured times). Marked slow (``make test-vcan``
runs this file alone); skipped, with the reason, when qemu or the other host tools are missing or
when the VM cannot boot; a run that does not finish fails with the stage it reached. The test never
installs packages (``VCANVM_NO_INSTALL=1``); ``tools/vcan-vm/hil-vcan.sh`` run by hand does.

The unmarked tests check that stage report (``check.py``'s ``stage_report``) on the partial output
a run leaves, and the rig script's wiring with a stand-in for the VM: no VM needed.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from canmon.classifier import DEFAULT_MODEL

RIG = Path(__file__).resolve().parent.parent / "tools" / "vcan-vm"
HOST_TOOLS = ("qemu-system-x86_64", "candump", "cangen", "depmod", "stdbuf")


VM_TIMEOUT_S = 600  # the rig's VCANVM_TIMEOUT; the monitor is ready 46-200 s into the VM (README there)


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
    try:
        boot = subprocess.run([str(RIG / "run-in-vm.sh"), "ip link show vcan0"], capture_output=True, text=True,
                              timeout=400, env={**_env(tmp_path), "VCANVM_TIMEOUT": "120"})
    except subprocess.TimeoutExpired:
        pytest.skip("the vcan VM's set-up and boot probe took more than 400 s")
    if boot.returncode != 0 or "vcan0" not in boot.stdout:
        console = (tmp_path / "console.log").read_text(errors="replace")[-800:] \
            if (tmp_path / "console.log").exists() else ""
        pytest.skip(f"the vcan VM cannot boot here (status {boot.returncode}): {boot.stderr.strip()[-400:]} "
                    f"{console}")
    out = tmp_path / "rig"
    check = _check_module()
    t0 = time.monotonic()
    try:
        proc = subprocess.run([str(RIG / "hil-vcan.sh"), str(out)], capture_output=True, text=True,
                              timeout=VM_TIMEOUT_S + 240,
                              env={**_env(tmp_path), "HOST_REPLAY": "1", "VCANVM_TIMEOUT": str(VM_TIMEOUT_S)})
    except subprocess.TimeoutExpired:  # the rig itself hung past the VM's limit
        pytest.fail(check.stage_report(out, tmp_path / "console.log", VM_TIMEOUT_S + 240, 124))
    wall = time.monotonic() - t0
    print(proc.stdout[-4000:], proc.stderr[-2000:], f"\nrig wall time {wall:.0f} s", sep="\n")
    result = out / "vcan-result.json"
    if proc.returncode == 125:
        pytest.skip(f"the vcan VM died without a result: "
                    f"{check.stage_report(out, tmp_path / 'console.log', VM_TIMEOUT_S, 125)}")
    if not result.exists():
        pytest.fail(f"hil-vcan.sh exited {proc.returncode} without {result.name}: "
                    f"{check.stage_report(out, tmp_path / 'console.log', VM_TIMEOUT_S, proc.returncode)}")
    res = json.loads(result.read_text())
    assert proc.returncode == 0, "; ".join(res["problems"])
    h, f = res["health_frames"], res["frames"]
    assert h["identical"] and h["reached_bus"] and h["compared"] > 0
    assert f["lost_on_bus"] == 0 and f["lost_by_monitor"] == 0 and f["counter_errors"] == 0


# --- what a run that did not finish reached (no VM needed) ----------------------------------------


def _check_module() -> Any:
    spec = importlib.util.spec_from_file_location("vcan_vm_check", RIG / "check.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _partial_run(tmp_path: Path, steps: list[str], logs: dict[str, str], console: str) -> tuple[Path, Path]:
    out = tmp_path / "rig"
    out.mkdir()
    (out / "steps.txt").write_text("".join(f"{10.0 + i:.2f} {s}\n" for i, s in enumerate(steps)))
    for name, text in logs.items():
        (out / name).write_text(text)
    (tmp_path / "console.log").write_text(console)
    return out, tmp_path / "console.log"


BOOTED = ("[    0.000000] Linux version 6.1.0-58-amd64\nvcanvm-init: stage1 up at 3.1s\n"
          "vcanvm-init: running command at 8.2s\n")


@pytest.mark.parametrize(("steps", "logs", "console", "words"), [
    ([], {}, "[    0.000000] Linux version 6.1.0-58-amd64\n[    2.5] virtio_pci probe\n",
     ["the VM did not boot (no command started) after 600 s", "virtio_pci probe"]),
    (["start", "python ok", "rmem_default 8388608"],
     {"monitor.err": "loading the model\nimporting onnxruntime\n", "monitor.out": ""}, BOOTED,
     ["VM booted, monitor not ready after 600 s", "last step: rmem_default 8388608", "monitor.err",
      "importing onnxruntime"]),
    (["start", "python ok", "rmem_default 8388608", "monitor ready: not within 300 s"],
     {"monitor.err": "Traceback\nMemoryError\n"}, BOOTED,
     ["VM booted, monitor not ready after 600 s", "monitor ready: not within 300 s", "MemoryError"]),
    (["start", "python ok", "rmem_default 8388608", "monitor ready", "emulator and replay imported", "flight start",
      "first sensor frame"], {"emulator.err": "emulating 'vcan-vm' ...\n"}, BOOTED,
     ["phase A flying (the emulator runs), not done after 600 s", "emulating 'vcan-vm'"]),
    (["start", "python ok", "rmem_default 8388608", "monitor ready", "emulator and replay imported", "flight start",
      "first sensor frame", "flight done, emulator rc=0", "phase A: last sensor frame at 1797.5"],
     {"monitor.out": "t=5.00 PLA=normal\nt=5.25 PLA=normal\n"}, BOOTED,
     ["phase A flown, monitor not drained after 600 s", "t=5.25 PLA=normal"]),
])
def test_a_run_that_did_not_finish_names_the_stage_it_reached(
        tmp_path: Path, steps: list[str], logs: dict[str, str], console: str, words: list[str]) -> None:
    out, log = _partial_run(tmp_path, steps, logs, console)
    msg = _check_module().stage_report(out, log, timeout_s=600, vm_rc=124)
    for w in words:
        assert w in msg, (w, msg)


def test_a_vm_that_ended_without_a_result_says_so_and_the_stage(tmp_path: Path) -> None:
    out, log = _partial_run(tmp_path, ["start", "python ok", "rmem_default 8388608", "monitor ready"],
                            {"emulator.err": "Killed\n"}, BOOTED + "Out of memory: Killed process 312 (python)\n")
    msg = _check_module().stage_report(out, log, timeout_s=600, vm_rc=125)
    assert msg.startswith("monitor ready, emulator and replay not imported; then the VM ended without a result")
    assert "Killed" in msg and "Out of memory" in msg


def test_check_writes_the_stage_into_the_result_when_the_vm_timed_out(tmp_path: Path) -> None:
    out, log = _partial_run(tmp_path, ["start", "python ok"], {"monitor.err": "importing numpy\n"}, BOOTED)
    check = _check_module()
    assert check.main([str(out), "--vm-rc", "124", "--timeout", "600", "--console", str(log)]) == 1
    res = json.loads((out / "vcan-result.json").read_text())
    assert res["passed"] is False and res["stage"].startswith("VM booted, monitor not ready after 600 s")
    assert any("VM booted, monitor not ready" in p for p in res["problems"])


def test_the_rig_reports_the_stage_when_the_vm_times_out(tmp_path: Path) -> None:
    """hil-vcan.sh with a stand-in for run-in-vm.sh that leaves what a VM timing out after the
    monitor's start leaves: the script still writes vcan-result.json, naming the stage."""
    rig = tmp_path / "vcan-vm"
    rig.mkdir()
    for name in ("hil-vcan.sh", "check.py", "inside.sh", "flight.toml"):
        shutil.copy2(RIG / name, rig / name)
    (rig / "run-in-vm.sh").write_text(
        "#!/bin/bash\n"
        "printf '12.31 start\\n40.10 python ok\\n40.30 rmem_default 8388608\\n' > \"$VCANVM_RW/steps.txt\"\n"
        "echo 'importing onnxruntime' > \"$VCANVM_RW/monitor.err\"\n"
        "echo 'vcanvm-init: running command at 8.2s' > \"$VCANVM_LOG\"\n"
        "echo \"vcanvm: timeout after ${VCANVM_TIMEOUT}s\" >&2; exit 124\n")
    (rig / "run-in-vm.sh").chmod(0o755)
    out = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if not k.startswith("VCANVM_")}
    proc = subprocess.run([str(rig / "hil-vcan.sh"), str(out)], capture_output=True, text=True, timeout=120,
                          env={**env, "PYTHON": sys.executable, "PHASE_B": "0", "VCANVM_TIMEOUT": "600"})
    assert proc.returncode == 124, proc.stderr
    res = json.loads((out / "vcan-result.json").read_text())
    assert res["stage"].startswith("VM booted, monitor not ready after 600 s; last step: rmem_default"), res
    assert "importing onnxruntime" in res["stage"] and "FAIL VM booted, monitor not ready" in proc.stdout


def test_every_step_inside_the_vm_is_a_stage_check_knows() -> None:
    """inside.sh's `say` lines (up to their first shell variable) are check.py's stages or notes;
    the phases' drain steps are said as "$1: ..." with $1 = "phase A" / "phase B"."""
    text = (RIG / "inside.sh").read_text()
    said = [s.split("$", 1)[0] for s in re.findall(r'\bsay "([^"]+)"', text)]
    said = [s for s in said if s] + [f"{ph}: {s}" for ph in re.findall(r'^\s*drain "([^"]+)"', text, flags=re.M)
                                    for s in ("last sensor frame at", "monitor drained")]
    assert len(said) >= 15
    check = _check_module()
    prefixes = [prefix for prefix, _, _ in check.STAGES]
    for s in said:
        assert any(s.startswith(p) for p in prefixes) or s.startswith(check.NOTES), s
    assert all(any(s.startswith(p) for s in said) for p in prefixes)  # and no stage inside.sh never says
