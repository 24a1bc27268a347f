"""Hardware-in-the-loop style tests: three processes on one loopback CAN bus, run from scenario files.

The modules, in the order they build on each other:

- :mod:`~canmon.hil.scenario`: the harness's reading of a scenario file (faults as FaultInject frames,
  expectations), finding files;
- :mod:`~canmon.hil.evaluation`: SensorHealth frames checked against the expectations (pure);
- :mod:`~canmon.hil.processes`: child processes, the python-can-remote bus server, remote buses;
- :mod:`~canmon.hil.observer`: the harness's listener on the bus;
- :mod:`~canmon.hil.result`: one scenario's result and its checks;
- :mod:`~canmon.hil.provenance`: which sources and which model a run used;
- :mod:`~canmon.hil.report`: the pass/fail table and the JSON result document;
- :mod:`~canmon.hil.rig`: running one scenario, and the replay check of its log;
- :mod:`~canmon.hil.demo`: the one-process demo flight (``canmon demo``).
"""

from canmon.hil.evaluation import FLAGS_OK, ExpectationResult, Flag, HealthSample, evaluate
from canmon.hil.observer import Observer
from canmon.hil.processes import LOOPBACK_HOSTS, Child, HilError, RemoteServer, open_remote_bus
from canmon.hil.provenance import code_fingerprint, model_card
from canmon.hil.report import format_table, results_document
from canmon.hil.result import ScenarioResult
from canmon.hil.rig import LOAD_ID, SEND_LEAD_S, replay_check, run_scenario
from canmon.hil.scenario import (
    BLOCK_S,
    Expectation,
    HilScenario,
    Injection,
    find_scenarios,
    load_hil_scenario,
    parse_hil_scenario,
)

__all__ = [
    "BLOCK_S",
    "Child",
    "Expectation",
    "ExpectationResult",
    "FLAGS_OK",
    "Flag",
    "HealthSample",
    "HilError",
    "HilScenario",
    "Injection",
    "LOAD_ID",
    "LOOPBACK_HOSTS",
    "Observer",
    "RemoteServer",
    "SEND_LEAD_S",
    "ScenarioResult",
    "code_fingerprint",
    "evaluate",
    "find_scenarios",
    "format_table",
    "load_hil_scenario",
    "model_card",
    "open_remote_bus",
    "parse_hil_scenario",
    "replay_check",
    "results_document",
    "run_scenario",
]
