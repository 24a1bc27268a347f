"""What ``canmon``'s quick commands import: ``--version``, ``--help``, ``<cmd> --help`` and ``info`` must
start without the heavy libraries (issue 28: under half a second).

A test of imports, not of timing: each command runs in a fresh interpreter under ``python -X importtime``,
and the modules it lists are checked. ``tools/bench/bench_startup.py`` measures the time.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest

from canmon.cli import COMMANDS

ROOT = Path(__file__).resolve().parent.parent
# never needed to print help or describe a bundle
HEAVY = ("scipy", "onnxruntime", "torch", "matplotlib", "pywt", "cantools", "rich")
# python-can: needed by `emulate --help` and `monitor --help` alone (python-can's own bus flags list its
# interfaces); the rest never import it
BUS_COMMANDS = ("emulate", "monitor")


def imported(*argv: str, python: tuple[str, ...] = ("-m", "canmon")) -> set[str]:
    """The top-level packages ``python PYTHON ARGV`` (default ``python -m canmon ARGV``) imports, from
    ``-X importtime``'s list."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-X", "importtime", *python, *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    names = {line.rpartition("|")[2].strip() for line in done.stderr.splitlines() if line.startswith("import time:")}
    assert "canmon.errors" in names  # the list was read
    return {n.split(".")[0] for n in names}


@pytest.mark.parametrize("argv", [("--version",), ("--help",)], ids=lambda a: " ".join(a))
def test_version_and_help_import_no_heavy_library_no_python_can_and_no_numpy(argv: tuple[str, ...]) -> None:
    assert sorted(imported(*argv) & {*HEAVY, "can", "numpy"}) == []


@pytest.mark.parametrize("argv", [("info",), ("info", "--json")], ids=lambda a: " ".join(a))
def test_info_imports_no_heavy_library_and_no_python_can(argv: tuple[str, ...]) -> None:
    # it checks the bundle (JSON, sha256, the ONNX file's graph) with numpy's help, not onnxruntime's
    assert sorted(imported(*argv) & {*HEAVY, "can"}) == []


@pytest.mark.parametrize("command", COMMANDS)
def test_a_commands_help_imports_no_heavy_library_and_no_numpy(command: str) -> None:
    mods = imported(command, "--help")
    assert sorted(mods & {*HEAVY, "numpy"}) == []
    if command not in BUS_COMMANDS:
        assert "can" not in mods


def test_the_monitors_modules_import_scipy_only_when_they_filter() -> None:
    # the lever's model and the sensors import scipy.signal (~1 s) in the functions that use it
    assert "scipy" not in imported(python=("-c", "import canmon.monitor.core, canmon.sim.simulation"))
    assert "scipy" in imported(python=("-c", "import canmon.redundancy.lever as m; m._filters()"))


def test_the_parsers_defaults_are_the_librarys() -> None:
    # the command line shows these defaults without importing the modules they come from
    from canmon.bus import live
    from canmon.cli import _defaults as d
    from canmon.learn.fit import LearnConfig
    from canmon.monitor import MonitorConfig
    from canmon.sim.scenario import ENGINES

    assert (d.HOP_S, d.CONFIRM) == (MonitorConfig.hop_s, MonitorConfig.confirm)
    assert d.MAX_LAG_S == live.MAX_LAG_S
    learn = LearnConfig()
    assert d.LEARN == {k: getattr(learn, k) for k in d.LEARN}
    assert set(d.LEARN) <= {f.name for f in dataclasses.fields(LearnConfig)}
    assert d.ENGINES == ENGINES


def test_a_prepared_monitor_has_loaded_what_its_first_hop_would() -> None:
    # the lever model's filters import scipy.signal (1-3 s) at the first full window: a live monitor pays it
    # before it listens (Monitor.prepare, from run_live), not behind the bus
    code = ("import sys; from canmon.monitor import Monitor; from canmon.classifier import Classifier; "
            "m = Monitor(Classifier.load()); assert 'scipy' not in sys.modules; m.prepare()")
    assert "scipy" in imported(python=("-c", code))
