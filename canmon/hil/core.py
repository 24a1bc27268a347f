"""A hardware-in-the-loop rig in software: emulator, monitor and harness as three processes on one bus.

The bus is python-can-remote's server (``python -m can_remote``) serving one ``virtual`` channel,
bound to 127.0.0.1 only; every process is a ``remote`` client of it (``ws://127.0.0.1:PORT/``).
Every client opens its bus with ``preserve_timestamps=True``: the server then keeps the sender's
timestamp (its wire format carries a float64) instead of stamping each frame with its own clock
when it relays it, so the monitor runs on the emulator's sample grid, as it would on a log.

For one scenario file (:func:`load_hil_scenario`) :func:`run_scenario`

1. starts the server, connects the harness's own client (an :class:`Observer` listens);
2. starts ``canmon monitor --no-table`` and waits until its live loop runs;
3. starts ``canmon emulate`` with the scenario's flight and manoeuvre (no scheduled faults);
4. sends a ``FaultInject`` frame for every ``[[inject]]`` at its time, as a rig's fault-insertion
   unit would, and optionally extra frames of an unknown id (``load_fps``) to load the bus;
5. waits for the flight to end and the monitor to have drained the bus, stops everything;
6. checks the ``SensorHealth`` frames it heard against the ``[[expect]]`` tables
   (:func:`evaluate`) and counts the frames sent and received.

Times in results are seconds of flight: sample k of the emulator is at k * 10 ms. The onset of an
injected fault is where the emulator put it (it obeys commands at its 0.1 s block boundaries and
says so on stderr); a detection delay is the frame time of the first ``SensorHealth`` frame that
shows the expected class minus that onset. The file format is documented in ``docs/hil.md``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can

from canmon.bus.codec import HEALTH_MESSAGE, SENSOR_MESSAGES, STATUS_MESSAGE, Codec, FaultCommand, health_signal
from canmon.channels import DT, INDEX, NAMES
from canmon.errors import CanmonError, ScenarioError
from canmon.health import FAULTS, FaultClass, Health
from canmon.sim.scenario import read_toml

__all__ = [
    "LOAD_ID",
    "LOOPBACK_HOSTS",
    "Child",
    "Expectation",
    "ExpectationResult",
    "Flag",
    "HealthSample",
    "HilError",
    "HilScenario",
    "Injection",
    "Observer",
    "RemoteServer",
    "ScenarioResult",
    "evaluate",
    "find_scenarios",
    "format_table",
    "load_hil_scenario",
    "parse_hil_scenario",
    "results_document",
    "run_scenario",
]

BLOCK_S = 0.1  # the emulator obeys bus commands between blocks of 0.1 s (canmon.sim.emulator.BLOCK)
SEND_LEAD_S = 0.08  # a FaultInject is sent this long before the block boundary where it should act
LOAD_ID = 0x7F0  # the id of the harness's load frames: not in the DBC, the monitor counts them as unknown
LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")
FLAGS_OK = (Health.normal, Health.not_available)  # every other health state is a flag
_INJECT_LINE = re.compile(r"t=(?P<t>[\d.]+)s inject (?P<cls>\w+) on (?P<ch>\w+) at (?P<at>[\d.]+)s")
_SENT_LINE = re.compile(r"sent (?P<n>\d+) frames")


class HilError(CanmonError):
    """The rig itself failed: a process did not start, exited early, or the bus did not come up."""


# --- scenario files ------------------------------------------------------------------------------

_TOP_KEYS = {"name", "description", "duration_s", "seed", "no_other_flags", "flight", "manoeuvre", "noise",
             "bus", "inject", "expect"}
_INJECT_KEYS = {"at_s", "channel", "class", "level", "magnitude", "rate", "frequency", "pulses", "duration_s"}
_PARAMS: dict[FaultClass, set[str]] = {  # which size keys apply to which class
    FaultClass.short_circuit: {"level"},
    FaultClass.open_circuit: {"level"},
    FaultClass.spike: {"magnitude", "pulses"},
    FaultClass.bias: {"magnitude"},
    FaultClass.drift: {"rate"},
    FaultClass.periodic_disturbance: {"magnitude", "frequency"},
}
_FAULT_NAMES = tuple(f.name for f in FAULTS)


@dataclass(frozen=True)
class Injection:
    """One ``[[inject]]``: a FaultInject frame sent at ``at_s`` seconds of flight."""

    at_s: float
    channel: str
    fault: FaultClass
    level: float = 0.0  # short/open circuit: distance from the rail, fraction of R
    magnitude: float = 0.0  # bias offset (signed), periodic amplitude, spike amplitude (signed), fraction of R
    rate: float = 0.0  # drift, R per second (signed)
    frequency: float = 0.0  # periodic disturbance, Hz
    pulses: int = 0  # spike: number of pulses
    duration_s: float = 0.0  # 0: until the end of the flight

    @property
    def acts_at_s(self) -> float:
        """The emulator block boundary where the fault should start: ``at_s`` rounded up to 0.1 s."""
        return math.ceil(self.at_s / BLOCK_S - 1e-6) * BLOCK_S

    def command(self) -> FaultCommand:
        """The FaultInject command (zero sizes are drawn by the emulator from the fault table)."""
        k = self.fault
        magnitude = self.level if k in (FaultClass.short_circuit, FaultClass.open_circuit) else self.magnitude
        frequency = float(self.pulses) if k is FaultClass.spike else self.frequency
        return FaultCommand(channel=INDEX[self.channel], fault=k, magnitude=magnitude, rate=self.rate,
                            frequency=frequency, start_delay=0.0, duration=self.duration_s)

    def describe(self) -> str:
        k = self.fault
        size = {FaultClass.short_circuit: f"level {self.level:g} R", FaultClass.open_circuit: f"level {self.level:g} R",
                FaultClass.spike: f"{self.pulses or '?'} x {self.magnitude:+g} R",
                FaultClass.bias: f"{self.magnitude:+g} R", FaultClass.drift: f"{self.rate:+g} R/s",
                FaultClass.periodic_disturbance: f"{self.magnitude:g} R at {self.frequency:g} Hz"}[k]
        return f"{self.channel} {k.name} ({size})"


@dataclass(frozen=True)
class Expectation:
    """One ``[[expect]]``: ``channel`` shows ``fault`` within ``within_s`` of its injection's onset."""

    channel: str
    fault: FaultClass
    within_s: float


@dataclass
class HilScenario:
    name: str
    source: str
    duration_s: float
    seed: int
    emulator: dict[str, Any]  # the emulator's scenario (name, duration_s, seed, flight, manoeuvre, noise)
    injections: list[Injection] = field(default_factory=list)
    expectations: list[Expectation] = field(default_factory=list)
    no_other_flags: bool = True
    load_fps: float = 0.0
    description: str = ""

    def injection_for(self, e: Expectation) -> int:
        """Index of the injection an expectation refers to (the one on its channel)."""
        return next(i for i, inj in enumerate(self.injections) if inj.channel == e.channel)

    def emulator_toml(self) -> str:
        """The emulator's scenario file: everything but the injections, which come over the bus."""
        return _toml(self.emulator)


def _fail(src: str, key: str, problem: str) -> ScenarioError:
    return ScenarioError(f"{src}: key '{key}': {problem}")


def _num(src: str, key: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(src, key, f"expected a number, got {value!r}")
    if not lo <= value <= hi:
        raise _fail(src, key, f"{value!r} is outside [{lo:g}, {hi:g}]")
    return float(value)


def _keys(src: str, prefix: str, table: Any, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise _fail(src, prefix.rstrip("."), "expected a table")
    for k in table:
        if k not in allowed:
            raise _fail(src, prefix + k, f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return table


def _channel(src: str, key: str, value: Any) -> str:
    if value not in NAMES:
        raise _fail(src, key, f"unknown channel {value!r}: expected one of {', '.join(NAMES)}")
    return str(value)


def _fault_class(src: str, key: str, value: Any) -> FaultClass:
    if value not in _FAULT_NAMES:
        raise _fail(src, key, f"unknown fault class {value!r}: expected one of {', '.join(_FAULT_NAMES)}")
    return FaultClass[value]


def _injection(src: str, i: int, t: Any, duration: float) -> Injection:
    key = f"inject[{i}]"
    t = _keys(src, key + ".", t, _INJECT_KEYS)
    for required in ("at_s", "channel", "class"):
        if required not in t:
            raise _fail(src, f"{key}.{required}", "missing")
    at = _num(src, f"{key}.at_s", t["at_s"], 0.0, duration)
    ch = _channel(src, f"{key}.channel", t["channel"])
    k = _fault_class(src, f"{key}.class", t["class"])
    for p in ("level", "magnitude", "rate", "frequency", "pulses"):
        if p in t and p not in _PARAMS[k]:
            raise _fail(src, f"{key}.{p}", f"does not apply to {k.name} (it takes: {', '.join(sorted(_PARAMS[k]))})")
    kw: dict[str, Any] = {}
    limits = {"level": (0.0, 0.5), "magnitude": (-1.0, 1.0), "rate": (-3.0, 3.0), "frequency": (0.25, 49.75),
              "duration_s": (0.0, 127.5)}  # FaultInject's signal ranges, frequency below Nyquist
    for p, (lo, hi) in limits.items():
        if p in t:
            kw[p] = _num(src, f"{key}.{p}", t[p], lo, hi)
    if "pulses" in t:
        if isinstance(t["pulses"], bool) or not isinstance(t["pulses"], int) or not 1 <= t["pulses"] <= 63:
            raise _fail(src, f"{key}.pulses", f"expected an integer in [1, 63], got {t['pulses']!r}")
        kw["pulses"] = t["pulses"]
    if k is FaultClass.periodic_disturbance and "magnitude" in kw and kw["magnitude"] < 0:
        raise _fail(src, f"{key}.magnitude", "a periodic amplitude must not be negative")
    return Injection(at_s=at, channel=ch, fault=k, **kw)


def parse_hil_scenario(data: dict[str, Any], source: str = "<string>") -> HilScenario:
    """A parsed TOML document -> HilScenario; every mistake is a ScenarioError naming file and key."""
    from canmon.sim.scenario import parse_scenario

    _keys(source, "", data, _TOP_KEYS)
    for required in ("duration_s",):
        if required not in data:
            raise _fail(source, required, "missing")
    duration = _num(source, "duration_s", data["duration_s"], 1.0, 600.0)
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(source, "seed", f"expected a non-negative integer, got {seed!r}")
    name = str(data.get("name", Path(source).stem))
    emu: dict[str, Any] = {"name": name, "duration_s": duration, "seed": seed}
    for k in ("flight", "manoeuvre", "noise"):
        if k in data:
            emu[k] = data[k]
    parse_scenario(emu, source)  # the emulator's own checks, with this file's name, now rather than later
    no_other = data.get("no_other_flags", True)
    if not isinstance(no_other, bool):
        raise _fail(source, "no_other_flags", f"expected true or false, got {no_other!r}")
    load = 0.0
    if "bus" in data:
        bus = _keys(source, "bus.", data["bus"], {"load_fps"})
        load = _num(source, "bus.load_fps", bus.get("load_fps", 0.0), 0.0, 5000.0)
    inj_raw, exp_raw = data.get("inject", []), data.get("expect", [])
    for k, v in (("inject", inj_raw), ("expect", exp_raw)):
        if not isinstance(v, list):
            raise _fail(source, k, f"expected an array of tables ([[{k}]])")
    injections = [_injection(source, i, t, duration) for i, t in enumerate(inj_raw)]
    expectations: list[Expectation] = []
    for i, t in enumerate(exp_raw):
        key = f"expect[{i}]"
        t = _keys(source, key + ".", t, {"channel", "class", "within_s"})
        for required in ("channel", "class", "within_s"):
            if required not in t:
                raise _fail(source, f"{key}.{required}", "missing")
        e = Expectation(_channel(source, f"{key}.channel", t["channel"]),
                        _fault_class(source, f"{key}.class", t["class"]),
                        _num(source, f"{key}.within_s", t["within_s"], 0.05, 60.0))
        on_channel = [inj for inj in injections if inj.channel == e.channel]
        if len(on_channel) != 1:
            raise _fail(source, f"{key}.channel", f"{len(on_channel)} injections on {e.channel}: an expectation "
                                                  "needs exactly one [[inject]] on its channel")
        if on_channel[0].acts_at_s + e.within_s > duration + 1e-9:
            raise _fail(source, f"{key}.within_s", f"the flight ends at {duration:g} s, before the onset "
                                                   f"{on_channel[0].acts_at_s:g} s + {e.within_s:g} s")
        if any(x.channel == e.channel for x in expectations):
            raise _fail(source, f"{key}.channel", f"a second expectation on {e.channel}")
        expectations.append(e)
    return HilScenario(name=name, source=source, duration_s=duration, seed=seed, emulator=emu,
                       injections=injections, expectations=expectations, no_other_flags=no_other,
                       load_fps=load, description=str(data.get("description", "")))


def load_hil_scenario(path: str | os.PathLike[str]) -> HilScenario:
    return parse_hil_scenario(read_toml(Path(path)), str(path))


def find_scenarios(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Files as given, folders as their ``*.toml`` files (sorted); a missing path is a ScenarioError."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.toml"))
            if not found:
                raise ScenarioError(f"{p}: folder has no *.toml scenario files")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise ScenarioError(f"{p}: no such scenario file or folder")
    return out


def _toml(d: dict[str, Any]) -> str:
    """A TOML document of scalars, lists and one level of tables (what emulator scenarios use)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")

    lines = [f"{k} = {value(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


# --- evaluation (pure) ---------------------------------------------------------------------------


@dataclass(frozen=True)
class HealthSample:
    """One SensorHealth frame as heard by the harness: its flight time, its arrival on the wall clock
    (seconds after the wall-clock time of sample 0), and the nine states."""

    t: float
    wall: float
    states: tuple[Health, ...]


@dataclass(frozen=True)
class Flag:
    """A stretch of time in which one channel showed a fault or signal_lost that no expectation explains."""

    channel: str
    state: str
    t: float


@dataclass
class ExpectationResult:
    channel: str
    expected: str
    within_s: float
    injected: str
    at_s: float
    onset_s: float | None  # where the emulator put it; None: it never obeyed the command
    seen: str | None  # the first flag on the channel at or after the onset
    seen_s: float | None
    delay_s: float | None  # first frame showing the expected class - onset
    latency_s: float | None  # the same on the harness's wall clock (arrival of that frame)
    passed: bool
    reason: str


def evaluate(scenario: HilScenario, onsets: Sequence[float | None], health: Sequence[HealthSample],
             end_s: float) -> tuple[list[ExpectationResult], list[Flag], list[str]]:
    """Check the SensorHealth frames of one flight (``t`` <= ``end_s``) against the expectations.

    ``onsets[i]`` is the flight time at which injection i started (None: never). Returns the
    expectation results, the unexplained flags, and channels that never reported ``normal``
    (a monitor that never classified anything would pass a fault-free flight otherwise).
    """
    health = [h for h in health if h.t <= end_s + 1e-9]
    results: list[ExpectationResult] = []
    explained: dict[int, tuple[Health, float]] = {}  # channel -> (class, from time)
    for e in scenario.expectations:
        i = scenario.injection_for(e)
        inj, onset = scenario.injections[i], onsets[i]
        ch = INDEX[e.channel]
        seen = seen_s = delay = latency = None
        if onset is None:
            reason = "the emulator never obeyed the FaultInject"
        else:
            explained[ch] = (Health(int(e.fault)), onset)
            after = [h for h in health if h.t >= onset - 1e-9]
            first_flag = next((h for h in after if h.states[ch] not in FLAGS_OK), None)
            if first_flag is not None:
                seen, seen_s = first_flag.states[ch].name, first_flag.t - onset
            hit = next((h for h in after if h.states[ch] == Health(int(e.fault))), None)
            if hit is not None:
                delay = hit.t - onset
                latency = hit.wall - onset if math.isfinite(hit.wall) else None
            before = [h for h in health if h.t < onset - 1e-9]
            if before and before[-1].states[ch] not in FLAGS_OK:
                reason = f"already {before[-1].states[ch].name} before the onset"
            elif hit is None:
                reason = f"{e.fault.name} never shown" + (f"; {seen} after {seen_s:.2f} s" if seen else "")
            elif seen != e.fault.name:
                reason = f"{seen} shown first, after {seen_s:.2f} s"
            elif delay is not None and delay > e.within_s + 1e-9:
                reason = f"late: {delay:.2f} s > {e.within_s:g} s"
            else:
                reason = ""
        results.append(ExpectationResult(
            channel=e.channel, expected=e.fault.name, within_s=e.within_s, injected=inj.describe(), at_s=inj.at_s,
            onset_s=onset, seen=seen, seen_s=seen_s, delay_s=delay, latency_s=latency, passed=not reason,
            reason=reason))
    flags: list[Flag] = []
    prev: list[Health | None] = [None] * len(NAMES)
    for h in health:
        for ch, s in enumerate(h.states):
            if s not in FLAGS_OK and s != prev[ch]:
                ok = ch in explained and s == explained[ch][0] and h.t >= explained[ch][1] - 1e-9
                if not ok:
                    flags.append(Flag(NAMES[ch], s.name, h.t))
            prev[ch] = s
    first_onset = min((o for o in onsets if o is not None), default=end_s)
    ever_normal = {ch for h in health if h.t <= first_onset + 1e-9 for ch, s in enumerate(h.states)
                   if s == Health.normal}
    never = [NAMES[ch] for ch in range(len(NAMES)) if ch not in ever_normal]
    return results, flags, never


# --- processes -----------------------------------------------------------------------------------


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Linux: the child gets SIGTERM when the process (thread) that started it dies."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


class Child:
    """One process of the rig: stdout and stderr go to files in ``workdir``; ``stop()`` is idempotent.

    Children run in their own session (a Ctrl-C reaches the harness only, which stops them in
    order) and, on Linux, are sent SIGTERM if the harness dies.
    """

    def __init__(self, name: str, argv: Sequence[str], workdir: Path, env: dict[str, str] | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.stdout_path = workdir / f"{name}.out"
        self.stderr_path = workdir / f"{name}.err"
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc: subprocess.Popen[bytes] | None = None
        self.returncode: int | None = None
        self.stopped_by_us = False

    def start(self) -> Child:
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            pdeath = sys.platform.startswith("linux") and threading.current_thread() is threading.main_thread()
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=self.env,
                                         start_new_session=True, preexec_fn=_die_with_parent if pdeath else None)
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def poll(self) -> int | None:
        if self.proc is not None and self.returncode is None:
            self.returncode = self.proc.poll()
        return self.returncode

    def alive(self) -> bool:
        return self.proc is not None and self.poll() is None

    def wait(self, timeout: float) -> int | None:
        if self.proc is None:
            return None
        try:
            self.returncode = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        return self.returncode

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; returns the exit status."""
        if self.proc is None or self.poll() is not None:
            return self.returncode
        self.stopped_by_us = True
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGTERM)
        if self.wait(timeout) is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.wait(5.0)
        return self.returncode

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace") if self.stdout_path.exists() else ""

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def tail(self, n: int = 5) -> str:
        lines = (self.stderr() + self.stdout()).strip().splitlines()
        return " | ".join(lines[-n:]) if lines else "(no output)"

    def wait_for_output(self, pattern: str, timeout: float, *, stream: str = "stdout") -> re.Match[str]:
        """Poll the output file until ``pattern`` matches; HilError if the process exits or time runs out."""
        rx = re.compile(pattern, re.M)
        deadline = time.monotonic() + timeout
        while True:
            m = rx.search(self.stdout() if stream == "stdout" else self.stderr())
            if m:
                return m
            if not self.alive():
                raise HilError(f"{self.name} exited with status {self.returncode} before it was ready: {self.tail()}")
            if time.monotonic() > deadline:
                raise HilError(f"{self.name} was not ready within {timeout:g} s: {self.tail()}")
            time.sleep(0.02)

    def __enter__(self) -> Child:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RemoteServer:
    """python-can-remote's server on a loopback address, serving one ``virtual`` channel.

    Its default host is 0.0.0.0 (every interface): this class passes ``-H`` always and refuses
    any address that is not loopback. ``port=None`` picks a free port (and retries if it was
    taken in between). A context manager; ``stop()`` is idempotent.
    """

    def __init__(self, workdir: Path, *, host: str = "127.0.0.1", port: int | None = None,
                 python: str = sys.executable, name: str = "server") -> None:
        if host not in LOOPBACK_HOSTS:
            raise HilError(f"remote CAN server host {host!r} is not a loopback address ({', '.join(LOOPBACK_HOSTS)})")
        self.workdir, self.host, self.port, self.python, self.name = workdir, host, port, python, name
        self.child: Child | None = None

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{h}:{self.port}/"

    def start(self, timeout: float = 15.0) -> RemoteServer:
        fixed = self.port is not None
        for _attempt in range(1 if fixed else 5):
            port = self.port if fixed else _free_port(self.host)
            assert port is not None
            argv = [self.python, "-m", "can_remote", "-i", "virtual", "-c", "0", "-H", self.host, "-p", str(port)]
            child = Child(self.name, argv, self.workdir).start()
            deadline = time.monotonic() + timeout
            while child.alive() and time.monotonic() < deadline:
                try:
                    socket.create_connection((self.host, port), timeout=0.5).close()
                except OSError:
                    time.sleep(0.05)
                    continue
                self.child, self.port = child, port
                return self
            child.stop()
        raise HilError(f"remote CAN server did not come up on {self.host}:{self.port or '<free port>'}: "
                       f"{child.tail()}")

    def stop(self) -> None:
        if self.child is not None:
            self.child.stop(5.0)

    def __enter__(self) -> RemoteServer:
        return self.start() if self.child is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def open_remote_bus(url: str, **kwargs: Any) -> can.BusABC:
    """A python-can ``remote`` client that keeps its frames' timestamps across the server."""
    return can.Bus(interface="remote", channel=url, preserve_timestamps=True, **kwargs)


def _close_bus(bus: can.BusABC, timeout: float = 5.0) -> None:
    """``RemoteBus.shutdown`` waits for the server's close handshake: never let that hang the harness."""
    t = threading.Thread(target=bus.shutdown, daemon=True)
    t.start()
    t.join(timeout)


# --- the harness's ear on the bus ----------------------------------------------------------------


class Observer(can.Listener):
    """Listens to everything on the bus: counts sensor frames, keeps SensorHealth and MonitorStatus."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._sensor_ids = {codec.frame_ids[n] for n in SENSOR_MESSAGES}
        self._health_id = codec.frame_ids[HEALTH_MESSAGE]
        self._status_id = codec.frame_ids[STATUS_MESSAGE]
        self.lock = threading.Lock()
        self.sensor_frames = 0
        self.counter_gaps = 0  # E2E counter steps other than +1 (frames lost before the harness)
        self.start_ts: float | None = None  # timestamp of the emulator's sample 0
        self.first_counter: int | None = None
        self.latest_ts: float | None = None
        self.latest_wall = 0.0
        self.health: list[tuple[float, float, tuple[Health, ...]]] = []  # (ts, wall, states)
        self.status: list[tuple[float, int, int]] = []  # (ts, FramesReceived, state)
        self.other_frames = 0
        self.error: Exception | None = None
        self._counters: dict[int, int] = {}

    def on_message_received(self, msg: can.Message) -> None:
        i = msg.arbitration_id
        if msg.is_extended_id:
            self.other_frames += 1
        elif i in self._sensor_ids:
            c = msg.data[1] & 0x0F if len(msg.data) > 1 else -1
            with self.lock:
                self.sensor_frames += 1
                if self.start_ts is None:
                    self.start_ts, self.first_counter = msg.timestamp, c
                if i in self._counters and (c - self._counters[i]) % 16 != 1:
                    self.counter_gaps += 1
                self._counters[i] = c
                if self.latest_ts is None or msg.timestamp > self.latest_ts:
                    self.latest_ts = msg.timestamp
                self.latest_wall = time.time()
        elif i == self._health_id:
            _, sig = self.codec.decode(msg)
            states = tuple(Health(int(sig[health_signal(n)])) for n in NAMES)
            with self.lock:
                self.health.append((msg.timestamp, time.time(), states))
        elif i == self._status_id:
            _, sig = self.codec.decode(msg)
            with self.lock:
                self.status.append((msg.timestamp, int(sig["FramesReceived"]), int(sig[f"{STATUS_MESSAGE}_State"])))
        else:
            self.other_frames += 1

    def on_error(self, exc: Exception) -> None:
        self.error = exc

    def flight_time(self) -> float | None:
        """Flight time of the latest sensor frame heard (None before the first)."""
        with self.lock:
            if self.start_ts is None or self.latest_ts is None:
                return None
            return self.latest_ts - self.start_ts


# --- one scenario --------------------------------------------------------------------------------


@dataclass
class ScenarioResult:
    name: str
    source: str
    passed: bool
    duration_s: float
    wall_s: float = 0.0
    error: str | None = None  # the rig failed (not the monitor)
    expectations: list[ExpectationResult] = field(default_factory=list)
    unexpected_flags: list[Flag] = field(default_factory=list)
    never_normal: list[str] = field(default_factory=list)
    no_other_flags: bool = True
    frames: dict[str, Any] = field(default_factory=dict)
    monitor: dict[str, Any] = field(default_factory=dict)
    emulator: dict[str, Any] = field(default_factory=dict)
    injections: list[dict[str, Any]] = field(default_factory=list)
    workdir: str = ""
    pids: dict[str, int] = field(default_factory=dict)  # of the processes it started (all stopped at the end)
    replay: dict[str, Any] = field(default_factory=dict)  # the monitor's --log replayed: same flags as live?
    code_sha256: str = ""  # canmon's sources when the scenario started (see code_fingerprint)

    def checks(self) -> list[tuple[str, bool, str]]:
        """(check, passed, detail) for the table."""
        out: list[tuple[str, bool, str]] = []
        if self.error:
            out.append(("rig", False, self.error))
            return out
        if self.no_other_flags:
            detail = ", ".join(f"{f.channel} {f.state} at {f.t:.2f} s" for f in self.unexpected_flags[:4])
            more = len(self.unexpected_flags) - 4
            out.append(("no other flags", not self.unexpected_flags,
                        (detail + (f" (+{more} more)" if more > 0 else "")) or "none"))
        out.append(("every channel normal first", not self.never_normal,
                    ", ".join(self.never_normal) + " never normal" if self.never_normal else "yes"))
        f = self.frames
        out.append(("no frames lost", bool(f.get("ok")), f.get("detail", "")))
        r = self.replay
        out.append(("replay of its log = live", bool(r.get("identical")), r.get("detail", "not run")))
        return out


def _parse_onsets(emulator_stderr: str, injections: Sequence[Injection]) -> list[float | None]:
    """Onset of each injection, from the emulator's 'inject ... at X s' lines, in the order sent."""
    lines = [m.groupdict() for m in _INJECT_LINE.finditer(emulator_stderr)]
    onsets: list[float | None] = []
    for inj in injections:
        j = next((k for k, g in enumerate(lines) if g["ch"] == inj.channel and g["cls"] == inj.fault.name), None)
        onsets.append(None if j is None else float(lines.pop(j)["at"]))
    return onsets


def _load_sender(bus: can.BusABC, obs: Observer, fps: float, stop: threading.Event, sent: list[int]) -> None:
    """Frames of LOAD_ID at ``fps``, paced drift-free, stamped with the latest sensor frame's time."""
    t0 = time.monotonic()
    k = 0
    while not stop.is_set():
        due = t0 + k / fps
        wait = due - time.monotonic()
        if wait > 0 and stop.wait(wait):
            break
        ts = obs.latest_ts or 0.0
        bus.send(can.Message(timestamp=ts, arbitration_id=LOAD_ID, is_extended_id=False,
                             data=(k & 0xFFFFFFFF).to_bytes(4, "little") + b"LOAD"))
        sent[0] += 1
        k += 1


def run_scenario(scenario: HilScenario, workdir: Path, *, python: str = sys.executable,
                 monitor_args: Sequence[str] = (), load_fps: float | None = None,
                 ready_timeout_s: float = 90.0, on_event: Callable[[str], None] | None = None) -> ScenarioResult:
    """Run one scenario in real time with three processes on a fresh bus server; never raises for a
    rig failure (it is the result's ``error``), only for KeyboardInterrupt."""
    say = on_event or (lambda s: None)
    workdir.mkdir(parents=True, exist_ok=True)
    result = ScenarioResult(scenario.name, scenario.source, passed=False, duration_s=scenario.duration_s,
                            no_other_flags=scenario.no_other_flags, workdir=str(workdir))
    fps = scenario.load_fps if load_fps is None else load_fps
    result.code_sha256 = code_fingerprint()
    codec = Codec()
    obs = Observer(codec)
    t_wall0 = time.monotonic()
    emu_file = workdir / "emulator.toml"
    emu_file.write_text(scenario.emulator_toml())
    sent_at: list[tuple[float | None, float]] = []  # per injection: (flight time when sent, wall)
    load_sent = [0]
    monitor = emulator = None
    try:
        with contextlib.ExitStack() as stack:
            server = stack.enter_context(RemoteServer(workdir, python=python))
            if server.child is not None and server.child.pid is not None:
                result.pids["server"] = server.child.pid
            say(f"{scenario.name}: bus server on {server.url}")
            bus = open_remote_bus(server.url)
            stack.callback(_close_bus, bus)
            notifier = can.Notifier(bus, [obs], timeout=0.1)
            stack.callback(notifier.stop)
            bus_args = ["-i", "remote", "-c", server.url, "--bus-kwargs", "preserve_timestamps=True"]
            monitor = Child("monitor", [python, "-m", "canmon", "monitor", *bus_args, "--no-table",
                                        "--log", str(workdir / "monitor.log"),
                                        "--report", str(workdir / "monitor.json"),
                                        "--duration", f"{scenario.duration_s + ready_timeout_s + 60:g}",
                                        *monitor_args], workdir)
            stack.enter_context(monitor)
            result.pids["monitor"] = monitor.pid or 0
            monitor.wait_for_output(r"^t=", ready_timeout_s)  # its first status line: the live loop runs
            emulator = Child("emulator", [python, "-m", "canmon", "emulate", *bus_args, "--scenario", str(emu_file),
                                          "--log", str(workdir / "emulator.log")], workdir)
            stack.enter_context(emulator)
            result.pids["emulator"] = emulator.pid or 0
            deadline = time.monotonic() + ready_timeout_s
            while obs.flight_time() is None:
                if not emulator.alive():
                    raise HilError(f"emulator exited with status {emulator.returncode} before sending: "
                                   f"{emulator.tail()}")
                if time.monotonic() > deadline:
                    raise HilError(f"no sensor frame within {ready_timeout_s:g} s of starting the emulator")
                time.sleep(0.01)
            say(f"{scenario.name}: flying {scenario.duration_s:g} s")
            stop_load = threading.Event()
            if fps > 0:
                loader = threading.Thread(target=_load_sender, args=(bus, obs, fps, stop_load, load_sent), daemon=True)
                loader.start()
                stack.callback(loader.join, 2.0)
                stack.callback(stop_load.set)
            pending = sorted(range(len(scenario.injections)), key=lambda i: scenario.injections[i].acts_at_s)
            sent_at = [(None, math.nan)] * len(scenario.injections)
            end = time.monotonic() + scenario.duration_s + ready_timeout_s
            while emulator.alive():
                now = obs.flight_time() or 0.0
                while pending and now >= scenario.injections[pending[0]].acts_at_s - SEND_LEAD_S:
                    i = pending.pop(0)
                    inj = scenario.injections[i]
                    bus.send(codec.encode_fault_inject(inj.command(), timestamp=obs.latest_ts or 0.0))
                    sent_at[i] = (now, time.time())
                    say(f"{scenario.name}: t={now:.2f} s FaultInject {inj.describe()}")
                if obs.error is not None:
                    raise HilError(f"the harness's bus failed: {type(obs.error).__name__}: {obs.error}")
                if time.monotonic() > end:
                    raise HilError(f"emulator still running {ready_timeout_s:g} s after the flight should have ended")
                time.sleep(0.005)
            stop_load.set()
            if emulator.returncode != 0:
                raise HilError(f"emulator exited with status {emulator.returncode}: {emulator.tail()}")
            # The flight is over. The monitor lets time run on by the wall clock after 0.2 s of silence;
            # a SensorHealth frame beyond the last sample shows it has drained and fed every frame.
            last_ts = obs.latest_ts or 0.0
            drain_deadline = time.monotonic() + 10.0
            while time.monotonic() < drain_deadline and monitor.alive():
                with obs.lock:
                    if obs.health and obs.health[-1][0] > last_ts + 0.1:
                        break
                time.sleep(0.02)
            monitor.stop(30.0)
            if monitor.returncode != 0:
                raise HilError(f"monitor exited with status {monitor.returncode}: {monitor.tail()}")
    except HilError as e:
        result.error = str(e)
    result.wall_s = time.monotonic() - t_wall0
    if result.error is None:
        result.replay = replay_check(workdir / "monitor.log", monitor_args,
                                     until=obs.latest_ts if obs.latest_ts is not None else math.inf, python=python)
    _collect(result, scenario, obs, emulator, monitor, workdir, sent_at, load_sent[0], fps)
    return result


def replay_check(log: Path, monitor_args: Sequence[str], until: float, *,
                 python: str = sys.executable) -> dict[str, Any]:
    """Replay the live monitor's --log with ``canmon replay`` and the same monitor arguments, and compare
    the SensorHealth frames up to frame time ``until`` (the last sensor frame): the core is a pure
    function of its frames, so any difference means the live run was disturbed (or the code changed)."""
    from canmon.bus.logs import read_log

    health_id = Codec().frame_ids[HEALTH_MESSAGE]
    flags = log.with_name(log.stem + ".replayed.log")
    proc = subprocess.run([python, "-m", "canmon", "replay", str(log), *monitor_args, "--output", str(flags)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        return {"identical": False, "detail": f"replay failed (status {proc.returncode}): "
                                              f"{proc.stderr.strip()[-400:]}"}
    try:
        frames = read_log(log).frames
        out = read_log(flags).frames
    except (CanmonError, OSError) as e:
        return {"identical": False, "detail": f"replay failed: {e}"}
    live = [(round(float(t), 6), bytes(d[:8])) for t, i, d in zip(frames.timestamp, frames.arbitration_id, frames.data)
            if int(i) == health_id and t <= until + 1e-9]
    rep = [(round(float(t), 6), bytes(d[:8])) for t, i, d in zip(out.timestamp, out.arbitration_id, out.data)
           if int(i) == health_id and t <= until + 1e-9]
    if live == rep:
        return {"identical": True, "frames": len(live), "detail": f"{len(live)} SensorHealth frames identical"}
    i = next((k for k, (a, b) in enumerate(zip(live, rep)) if a != b), min(len(live), len(rep)))
    return {"identical": False, "frames": len(live), "first_difference": i,
            "detail": f"SensorHealth #{i} differs (live {len(live)}, replay {len(rep)} frames)"}


def code_fingerprint() -> str:
    """sha256 over canmon's own sources: the harness notes it, so a tree edited during a run shows."""
    import hashlib

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


def model_card(monitor_args: Sequence[str]) -> dict[str, Any]:
    """Which model the monitor ran: path, sha256 and creation time from its card."""
    from canmon.classifier import DEFAULT_MODEL, card_path_for

    args = list(monitor_args)
    path = Path(args[args.index("--model") + 1]) if "--model" in args else DEFAULT_MODEL
    try:
        card = json.loads(card_path_for(path).read_text())
        return {"path": str(path), "sha256": card["onnx"]["sha256"], "created_utc": card.get("created_utc")}
    except (OSError, ValueError, KeyError) as e:
        return {"path": str(path), "error": str(e)}


def _collect(result: ScenarioResult, scenario: HilScenario, obs: Observer, emulator: Child | None,
             monitor: Child | None, workdir: Path, sent_at: Sequence[tuple[float | None, float]], load_sent: int,
             fps: float) -> None:
    emu_err = emulator.stderr() if emulator else ""
    m = _SENT_LINE.search(emu_err)
    emu_sent = int(m.group("n")) if m else None
    result.emulator = {"frames_sent": emu_sent, "stderr_tail": emu_err.strip().splitlines()[-3:]}
    report: dict[str, Any] = {}
    with contextlib.suppress(OSError, ValueError):
        report = json.loads((workdir / "monitor.json").read_text())
    counters = report.get("counters", {})
    live = report.get("live", {})
    result.monitor = {"counters": counters, "live": {k: live.get(k) for k in ("frames_in", "frames_out", "send_errors",
                                                                             "bus_failures", "cpu_s", "wall_s")},
                      "cpu_percent": 100 * live["cpu_s"] / live["wall_s"] if live.get("wall_s") else None,
                      "detections": report.get("detections", [])}
    start = obs.start_ts
    onsets = _parse_onsets(emu_err, scenario.injections)
    result.injections = [{"at_s": inj.at_s, "acts_at_s": round(inj.acts_at_s, 6), "sent_at_s": s[0],
                          "onset_s": o, "what": inj.describe()}
                         for inj, s, o in zip(scenario.injections, sent_at, onsets)]
    end_s = (obs.latest_ts - start) if start is not None and obs.latest_ts is not None else 0.0
    status = [s for s in obs.status if start is not None and s[0] - start <= end_s + 1e-9]
    accepted = counters.get("sensor_frames")
    lost = None if emu_sent is None or accepted is None else emu_sent - int(accepted)
    seq = int(counters.get("counter_errors", 0)) + int(counters.get("duplicates", 0)) if counters else None
    load_recv = counters.get("unknown_ids")
    flight = max(end_s + DT, 1e-9)
    f: dict[str, Any] = {
        "emulator_sent": emu_sent, "harness_received": obs.sensor_frames, "harness_counter_gaps": obs.counter_gaps,
        "first_counter": obs.first_counter, "monitor_accepted": accepted, "monitor_sequence_errors": seq,
        "monitor_crc_errors": counters.get("crc_errors"), "monitor_frames_in": live.get("frames_in"),
        "monitor_status_frames_received": status[-1][1] if status else None,
        "load_fps": fps, "load_sent": load_sent, "load_received": load_recv if fps > 0 else None,
        "lost": lost, "flight_s": round(flight, 3),
        "emulator_fps": None if emu_sent is None else emu_sent / flight,
        "monitor_input_fps": None if accepted is None else (int(accepted) + (int(load_recv or 0) if fps > 0 else 0))
        / flight,
    }
    ok = (emu_sent is not None and lost == 0 and seq == 0 and obs.sensor_frames == emu_sent
          and obs.counter_gaps == 0 and obs.first_counter == 0 and (fps <= 0 or load_recv == load_sent))
    detail = (f"{emu_sent} sent, {accepted} accepted by the monitor, {obs.sensor_frames} heard by the harness"
              + (f", {seq} sequence errors" if seq else "")
              + (f"; load {load_recv}/{load_sent}" if fps > 0 else "")
              + (f"; {f['monitor_input_fps']:.0f} frames/s into the monitor" if f["monitor_input_fps"] else ""))
    f["ok"], f["detail"] = ok, detail
    result.frames = f
    if result.error is None:
        # the emulator stamps sample k with its wall clock at start + k * 10 ms: arrival - start is
        # how long after the onset sample was due the harness heard the flag
        samples = [HealthSample(ts - start, wall - start, states) for ts, wall, states in obs.health] \
            if start is not None else []
        exp, flags, never = evaluate(scenario, onsets, samples, end_s)
        result.expectations, result.unexpected_flags, result.never_normal = exp, flags, never
    result.passed = (result.error is None and all(r.passed for r in result.expectations)
                     and (not scenario.no_other_flags or not result.unexpected_flags)
                     and not result.never_normal and bool(result.frames.get("ok"))
                     and bool(result.replay.get("identical")))


# --- reporting -----------------------------------------------------------------------------------


def _s(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f} s"


def format_table(results: Sequence[ScenarioResult]) -> str:
    """The pass/fail table: a row per expectation and per check; the last column says why."""
    w = max([len("scenario")] + [len(r.name) for r in results])
    head = (f"{'scenario':{w}s}  {'check':30s} {'result':6s} {'onset':>7s} {'seen':>20s} {'delay':>7s} "
            f"{'limit':>7s} {'wall':>7s}  note")
    lines = [head, "-" * (len(head) + 20)]
    for r in results:
        name = r.name
        for e in r.expectations:
            lines.append(f"{name:{w}s}  {e.channel + ' ' + e.expected:30s} {'PASS' if e.passed else 'FAIL':6s} "
                         f"{_s(e.onset_s):>7s} {e.seen or 'nothing':>20s} {_s(e.delay_s):>7s} {_s(e.within_s):>7s} "
                         f"{_s(e.latency_s):>7s}  {e.reason or e.injected}")
            name = ""
        for check, ok, detail in r.checks():
            lines.append(f"{name:{w}s}  {check:30s} {'PASS' if ok else 'FAIL':6s} {'':>7s} {'':>20s} {'':>7s} "
                         f"{'':>7s} {'':>7s}  {detail}")
            name = ""
    n_ok = sum(r.passed for r in results)
    lines.append(f"{n_ok}/{len(results)} scenarios passed" + ("" if n_ok == len(results) else
                 "; FAILED: " + ", ".join(r.name for r in results if not r.passed)))
    return "\n".join(lines)


def _percentile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return math.nan
    k = (len(s) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def results_document(results: Sequence[ScenarioResult], *, bus: dict[str, Any]) -> dict[str, Any]:
    """The JSON result: every scenario in full, and detection delays per class."""
    from canmon import __version__

    delays: dict[str, list[float]] = {}
    for r in results:
        for e in r.expectations:
            if e.delay_s is not None:
                delays.setdefault(e.expected, []).append(round(e.delay_s, 4))
    return {
        "format": "canmon-hil-result", "format_version": 1, "canmon_version": __version__,
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "passed": bool(results) and all(r.passed for r in results),
        "scenarios_passed": sum(r.passed for r in results), "scenarios": len(results),
        "bus": bus,
        "delays_s": {k: {"n": len(v), "max": max(v), "p95": round(_percentile(v, 0.95), 4), "all": v}
                     for k, v in sorted(delays.items())},
        "results": [{**asdict(r), "checks": [{"check": c, "passed": ok, "detail": d} for c, ok, d in r.checks()]}
                    for r in results],
    }

