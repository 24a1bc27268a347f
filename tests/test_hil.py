"""The HIL rig: scenario files, the pure evaluation, the loopback bus server, and real-time runs.

The unmarked run flies three representative scenarios (one fault, two faults at once, a fault-free
flight with lever slams) at 400 frames/s into the monitor (300 sensor frames/s from the emulator
plus 100 load frames/s from the harness), ~45 s. The whole suite is ``-m slow`` (~5 min).
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from canmon.bus.codec import Codec
from canmon.channels import INDEX, NAMES
from canmon.cli import main
from canmon.errors import ScenarioError
from canmon.health import FAULTS, FaultClass, Health
from canmon.hil import (
    HealthSample,
    HilError,
    RemoteServer,
    evaluate,
    find_scenarios,
    format_table,
    load_hil_scenario,
    open_remote_bus,
    parse_hil_scenario,
)
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import load_scenario, parse_scenario

SUITE = Path(__file__).parent / "scenarios" / "hil"
SUBSET = ("short_T45_cruise.toml", "two_faults_short_NL_periodic_T5.toml", "fault_free_high_envelope.toml")
TARGET_S = {FaultClass.drift: 3.0, FaultClass.bias: 1.5, FaultClass.periodic_disturbance: 1.5}  # p95, else 0.5 s
BASE = {"duration_s": 10, "seed": 1, "flight": {"altitude_m": 3000, "mach": 0.3}, "manoeuvre": {"kind": "hold"}}


# --- scenario files ------------------------------------------------------------------------------


def test_the_suite_parses_and_covers_every_class_on_several_channels_and_conditions() -> None:
    files = find_scenarios([SUITE])
    assert len(files) >= 15
    scenarios = [load_hil_scenario(f) for f in files]
    channels: dict[FaultClass, set[str]] = {}
    for s in scenarios:
        for i in s.injections:
            channels.setdefault(i.fault, set()).add(i.channel)
        # every expectation has a margin over the detection-delay target of its class
        for e in s.expectations:
            target = TARGET_S.get(e.fault, 0.5)
            assert e.within_s >= 2 * target, (s.name, e)
    assert set(channels) == set(FAULTS)
    assert all(len(chs) >= 2 for chs in channels.values()), channels
    assert sum(not s.injections and s.no_other_flags for s in scenarios) >= 3  # fault-free flights
    assert any(len({i.channel for i in s.injections}) >= 2 for s in scenarios)  # two faults at once
    assert len({(s.emulator["flight"]["altitude_m"], s.emulator["flight"]["mach"]) for s in scenarios}) >= 5
    assert len({s.emulator["manoeuvre"]["kind"] for s in scenarios}) >= 4
    for name in SUBSET:
        assert (SUITE / name).is_file()


@pytest.mark.parametrize(("change", "key"), [
    ({"bogus": 1}, "'bogus'"),
    ({"faults": [{"start_s": 5, "channel": "T99", "class": "bias"}]}, "faults[0].channel"),
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "normal"}]}, "faults[0].class"),
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "bias", "rate": 0.1}]}, "faults[0].rate"),
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "periodic_disturbance", "frequency_hz": 50}]},
     "faults[0].frequency_hz"),
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "spike", "pulses": 1.5}]}, "faults[0].pulses"),
    ({"faults": [{"start_s": 50, "channel": "T45", "class": "bias"}]}, "faults[0].start_s"),
    # what a FaultInject frame cannot carry: canmon emulate flies it, canmon hil cannot send it
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "periodic_disturbance", "phase": 1.0}]},
     "faults[0].phase"),
    ({"faults": [{"start_s": 5, "channel": "T45", "class": "spike", "pulses": [[0, 1, 0.2], [0.3, 3, -0.1]]}]},
     "faults[0].pulses"),
    ({"duration_s": 300, "faults": [{"start_s": 5, "channel": "T45", "class": "bias", "duration_s": 200}]},
     "faults[0].duration_s"),
    ({"expect": [{"channel": "T45", "class": "bias", "within_s": 1}]}, "expect[0].channel"),
    ({"faults": [{"start_s": 8, "channel": "T45", "class": "bias"}],
      "expect": [{"channel": "T45", "class": "bias", "within_s": 3}]}, "expect[0].within_s"),
    ({"manoeuvre": {"kind": "loop"}}, "manoeuvre.kind"),
    ({"flight": {"altitude_m": 20000}}, "flight.altitude_m"),
    ({"no_other_flags": "yes"}, "no_other_flags"),
    ({"duration_s": 900}, "duration_s"),
])
def test_scenario_mistakes_name_the_file_and_the_key(change: dict, key: str) -> None:
    with pytest.raises(ScenarioError, match=r"^my\.toml: key .*" + key.replace("[", r"\[").replace("]", r"\]")):
        parse_hil_scenario({**BASE, **change}, "my.toml")


def test_emulator_file_keeps_flight_and_manoeuvre_and_has_no_faults(tmp_path: Path) -> None:
    s = load_hil_scenario(SUITE / "open_NL_takeoff.toml")
    (tmp_path / "emu.toml").write_text(s.emulator_toml())
    emu = load_scenario(tmp_path / "emu.toml")
    assert emu.faults == [] and emu.duration_s == s.duration_s and emu.seed == s.seed
    assert emu.manoeuvre["points"] == ((0.0, 20.0), (2.0, 20.0), (4.0, 100.0), (10.0, 100.0))
    assert (emu.flight.altitude_m, emu.flight.mach) == (0.0, 0.0)


def test_injections_reach_the_emulator_as_the_faults_they_describe() -> None:
    codec = Codec()
    doc = {**BASE, "faults": [
        {"start_s": 4, "channel": "T45", "class": "short_circuit", "level": 0.02},
        {"start_s": 4, "channel": "NL", "class": "open_circuit", "level": 0.01, "duration_s": 2.5},
        {"start_s": 4, "channel": "P3", "class": "spike", "magnitude": -0.2, "pulses": 3},
        {"start_s": 4, "channel": "T5", "class": "bias", "magnitude": 0.08},
        {"start_s": 4, "channel": "P5", "class": "drift", "rate": -0.06},
        {"start_s": 4.05, "channel": "T1", "class": "periodic_disturbance", "magnitude": 0.07, "frequency_hz": 12.0},
    ]}
    s = parse_hil_scenario(doc)
    emu = Emulator(parse_scenario(BASE))
    faults = [emu.fault_from_command(codec.decode_fault_inject(codec.encode_fault_inject(i.command())))
              for i in s.injections]
    assert [f.kind for f in faults] == [i.fault for i in s.injections]
    assert [f.channel for f in faults] == [i.channel for i in s.injections]
    assert faults[0].level == pytest.approx(0.02) and faults[1].level == pytest.approx(0.01)
    assert faults[1].duration_s == 2.5 and faults[0].duration_s is None
    assert len(faults[2].pulses) == 3 and [p.amplitude for p in faults[2].pulses] == [pytest.approx(-0.2)] * 3
    assert faults[3].magnitude == pytest.approx(0.08) and faults[4].rate == pytest.approx(-0.06)
    assert (faults[5].magnitude, faults[5].frequency_hz) == (pytest.approx(0.07), 12.0)
    assert s.injections[5].acts_at_s == pytest.approx(4.1)  # the emulator acts at 0.1 s block boundaries
    # and they are the faults canmon emulate schedules from the same file (the sizes at FaultInject's resolution)
    scheduled = parse_scenario(doc).faults
    for f, g in zip(faults, scheduled):
        assert (f.kind, f.channel, f.duration_s) == (g.kind, g.channel, g.duration_s)
        assert (f.level, f.magnitude, f.rate, f.frequency_hz) == pytest.approx(
            (g.level, g.magnitude, g.rate, g.frequency_hz), abs=1e-4)
    assert faults[2].pulses == scheduled[2].pulses


def test_sizes_left_out_are_drawn_once_with_the_seed_and_sent_as_drawn() -> None:
    doc = {**BASE, "faults": [{"start_s": 4, "channel": "T5", "class": "bias"},
                              {"start_s": 4, "channel": "P3", "class": "spike"}]}
    bias, spike = parse_scenario(doc).faults
    sent = parse_hil_scenario(doc).injections
    assert sent[0].magnitude == bias.magnitude != 0
    assert (sent[1].pulses, sent[1].magnitude) == (len(spike.pulses), spike.pulses[0].amplitude)


# --- evaluation ----------------------------------------------------------------------------------

N, A, L = Health.normal, Health.not_available, Health.signal_lost


def _timeline(events: dict[float, dict[str, Health]], end: float = 10.0) -> list[HealthSample]:
    """SensorHealth every 0.1 s: not_available until 3 s, then normal, with the given changes (latched)."""
    state = [A] * len(NAMES)
    out = []
    for t in np.round(np.arange(0.0, end + 1e-9, 0.1), 6):
        if t >= 3.0:
            state = [N if s == A else s for s in state]
        for ch, h in events.get(float(t), {}).items():
            state[INDEX[ch]] = h
        out.append(HealthSample(float(t), float(t) + 0.01, tuple(state)))
    return out


BIAS = parse_hil_scenario({**BASE, "faults": [{"start_s": 5, "channel": "T45", "class": "bias"}],
                           "expect": [{"channel": "T45", "class": "bias", "within_s": 3}]})


def test_evaluate_a_detection_in_time_passes_and_reports_the_delay() -> None:
    res, flags, never = evaluate(BIAS, [5.0], _timeline({5.8: {"T45": Health.bias}}), 10.0)
    assert res[0].passed and res[0].delay_s == pytest.approx(0.8) and res[0].latency_s == pytest.approx(0.81)
    assert flags == [] and never == []


@pytest.mark.parametrize(("events", "onset", "reason"), [
    ({8.5: {"T45": Health.bias}}, 5.0, "late: 3.50 s > 3 s"),
    ({5.5: {"T45": Health.drift}}, 5.0, "bias never shown; drift after 0.50 s"),
    ({}, 5.0, "bias never shown"),
    ({}, None, "the emulator never obeyed the FaultInject"),
    ({5.5: {"T45": L}, 6.0: {"T45": Health.bias}}, 5.0, "signal_lost shown first, after 0.50 s"),
])
def test_evaluate_late_wrong_missing_or_never_injected_fails(events: dict, onset: float | None, reason: str) -> None:
    res, _, _ = evaluate(BIAS, [onset], _timeline(events), 10.0)
    assert not res[0].passed and res[0].reason == reason


def test_evaluate_flags_elsewhere_before_the_onset_and_signal_lost_are_unexpected() -> None:
    tl = _timeline({4.0: {"T45": Health.bias}, 6.0: {"P3": Health.spike}, 7.0: {"NL": L}, 7.5: {"NL": N}})
    res, flags, _ = evaluate(BIAS, [5.0], tl, 10.0)
    assert [(f.channel, f.state, f.t) for f in flags] == [("T45", "bias", 4.0), ("P3", "spike", 6.0),
                                                          ("NL", "signal_lost", 7.0)]
    assert not res[0].passed and res[0].reason == "already bias before the onset"
    # frames after the end of the flight (the monitor's silence timeouts) are not looked at
    _, flags, _ = evaluate(BIAS, [5.0], _timeline({9.5: {"NL": L}}), 9.0)
    assert flags == []


def test_evaluate_a_fault_no_expectation_checks_explains_its_channels_flags_from_its_onset() -> None:
    unchecked = parse_hil_scenario({**BASE, "faults": [{"start_s": 5, "channel": "T45", "class": "bias"}]})
    tl = _timeline({4.0: {"P3": Health.spike}, 5.5: {"T45": Health.drift}, 6.0: {"T45": Health.bias}})
    res, flags, never = evaluate(unchecked, [5.0], tl, 10.0)
    assert res == [] and never == [] and [(f.channel, f.state) for f in flags] == [("P3", "spike")]
    _, flags, _ = evaluate(unchecked, [5.0], _timeline({4.0: {"T45": Health.bias}}), 10.0)
    assert [(f.channel, f.t) for f in flags] == [("T45", 4.0)]  # before its onset, a flag is a flag
    _, flags, _ = evaluate(unchecked, [None], _timeline({6.0: {"T45": Health.bias}}), 10.0)
    assert [(f.channel, f.t) for f in flags] == [("T45", 6.0)]  # never injected: nothing to explain it


def test_evaluate_a_monitor_that_never_says_normal_fails() -> None:
    free = parse_hil_scenario(BASE)
    tl = [HealthSample(t, t, (A,) * len(NAMES)) for t in np.arange(0, 10, 0.1)]
    assert evaluate(free, [], tl, 10.0) == ([], [], list(NAMES))
    assert evaluate(free, [], _timeline({}), 10.0) == ([], [], [])


# --- the bus server ------------------------------------------------------------------------------


def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    out = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(f) as fh:
            for line in list(fh)[1:]:
                local, _, st = line.split()[1:4]
                addr, p = local.split(":")
                if int(p, 16) == port and st == "0A":  # LISTEN
                    out.append(addr)
    return out


@pytest.fixture
def remote_server(tmp_path: Path) -> Iterator[RemoteServer]:
    """A python-can-remote server on 127.0.0.1 and a free port, stopped even if the test fails."""
    server = RemoteServer(tmp_path).start(timeout=20)
    try:
        yield server
    finally:
        server.stop()
        assert server.child is not None and server.child.poll() is not None


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_the_server_listens_on_loopback_only(remote_server: RemoteServer) -> None:
    assert remote_server.url == f"ws://127.0.0.1:{remote_server.port}/"
    assert _listening(remote_server.port or 0) == ["0100007F"]  # 127.0.0.1, not 0.0.0.0
    with pytest.raises(HilError, match="0.0.0.0.*not a loopback"):
        RemoteServer(Path("."), host="0.0.0.0")


def test_timestamps_survive_the_remote_hop_only_with_preserve_timestamps(remote_server: RemoteServer) -> None:
    """The server's virtual bus stamps a relayed frame with its own clock unless the sender's
    client asked for ``preserve_timestamps``; the wire format then carries the float64 exactly."""
    sent = [1_797_000_000.0 + k * 0.01 for k in range(50)]
    for preserve in (False, True):
        kw = {"preserve_timestamps": True} if preserve else {}
        with can.Bus(interface="remote", channel=remote_server.url, **kw) as tx, \
                open_remote_bus(remote_server.url) as rx:
            time.sleep(0.1)
            for ts in sent:
                tx.send(can.Message(timestamp=ts, arbitration_id=0x100, data=bytes(8), is_extended_id=False))
            got = [rx.recv(5.0) for _ in sent]
        assert all(g is not None for g in got)
        stamps = [g.timestamp for g in got if g is not None]
        if preserve:
            assert stamps == sent
        else:
            assert all(abs(s - time.time()) < 60 for s in stamps)  # the server's wall clock instead


def test_the_server_is_stopped_when_the_body_fails(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), RemoteServer(tmp_path) as server:
        port = server.port
        pid = server.child.pid if server.child else None
        raise RuntimeError("test body failed")
    assert server.child is not None and server.child.returncode is not None and pid
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", port or 0), timeout=1).close()


# --- the command ---------------------------------------------------------------------------------


def test_cli_checks_every_file_before_starting_anything(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = 10\n[[faults]]\nstart_s = 5\nchannel = "T45"\nclass = "bogus"\n')
    assert main(["hil", str(SUITE / SUBSET[0]), str(bad), "--out", str(tmp_path / "out")]) == 1
    assert f"{bad}: key 'faults[0].class'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(["hil", str(tmp_path / "nope.toml")]) == 1
    assert "nope.toml: no such scenario" in capsys.readouterr().err


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_a_monitor_that_cannot_start_fails_the_scenario_and_leaves_no_process(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["hil", str(SUITE / SUBSET[0]), "--out", str(tmp_path), "--model", str(tmp_path / "nope.onnx"), "-q"])
    assert rc == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "monitor exited with status 1 before it was ready" in out and "nope" in out
    doc = json.loads((tmp_path / "result.json").read_text())
    r = doc["results"][0]
    assert doc["passed"] is False and set(r["pids"]) == {"server", "monitor"}
    assert all(_gone(p) for p in r["pids"].values())


def _run(files: list[Path], tmp_path: Path, *extra: str) -> dict:
    rc = main(["hil", *map(str, files), "--out", str(tmp_path), *extra])
    doc = json.loads((tmp_path / "result.json").read_text())
    print(_summary(doc))
    assert all(_gone(p) for r in doc["results"] for p in r["pids"].values())
    assert rc == (0 if doc["passed"] else 1)
    return doc


def _summary(doc: dict) -> str:
    lines = []
    for r in doc["results"]:
        for e in r["expectations"]:
            lines.append(f"{r['name']:34s} {e['channel']:4s} {e['expected']:22s} delay {e['delay_s']} "
                         f"wall {e['latency_s']} {'PASS' if e['passed'] else 'FAIL ' + e['reason']}")
        lines.append(f"{r['name']:34s} frames {r['frames']['detail']}; flags {r['unexpected_flags']}")
    return "\n".join(lines)


def test_hil_subset_passes_at_400_frames_per_second_without_losing_a_frame(tmp_path: Path) -> None:
    doc = _run([SUITE / f for f in SUBSET], tmp_path, "--load-fps", "100")
    for r in doc["results"]:
        f = r["frames"]
        assert f["lost"] == 0 and f["monitor_sequence_errors"] == 0 and f["load_received"] == f["load_sent"], f
        assert f["monitor_input_fps"] >= 390, f
    assert doc["passed"], _summary(doc)


EMULATE_ONLY = """
# written for canmon emulate: a flight and a scheduled fault, no name, no [[expect]]
duration_s = 8
seed = 21
[flight]
altitude_m = 3000
mach = 0.3
[manoeuvre]
kind = "hold"
start = "cruise"
[[faults]]
channel = "T45"
class = "bias"
start_s = 6.0
magnitude = 0.08
"""


def test_a_scenario_written_for_emulate_runs_on_the_rig(tmp_path: Path) -> None:
    path = tmp_path / "cruise_bias.toml"
    path.write_text(EMULATE_ONLY)
    assert main(["emulate", "--scenario", str(path), "--fast", "-q", "--log", str(tmp_path / "emu.log")]) == 0
    doc = _run([path], tmp_path / "hil")
    (r,) = doc["results"]
    assert r["name"] == "cruise_bias" and r["expectations"] == []
    assert [(i["start_s"], i["onset_s"], i["what"]) for i in r["injections"]] == [(6.0, 6.0, "T45 bias (+0.08 R)")]
    assert doc["passed"], _summary(doc)


@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_hil_full_suite(tmp_path: Path) -> None:
    doc = _run(find_scenarios([SUITE]), tmp_path)
    print(json.dumps(doc["delays_s"], indent=1))
    assert doc["passed"], _summary(doc)


def test_format_table_says_pass_or_fail_per_row() -> None:
    from canmon.hil import ScenarioResult

    ok = ScenarioResult("a", "a.toml", passed=True, duration_s=10, frames={"ok": True, "detail": "300 sent"})
    bad = ScenarioResult("b", "b.toml", passed=False, duration_s=10, error="monitor exited with status 1")
    table = format_table([ok, bad])
    assert "no frames lost" in table and "300 sent" in table and "rig" in table
    assert table.splitlines()[-1] == "1/2 scenarios passed; FAILED: b"

