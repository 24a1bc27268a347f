"""Environment faults, each on the real component: a bus that fails and comes back, the bus server
killed mid-run, a log cut mid-line, a full disk, a bad model file, a DBC without a signal.

What every case must give: the fault reported (naming the bus, file, line or signal), the monitor
going on where it can (every complete frame used, the bus reopened), or one clear error line and
exit status 1; never a traceback and never silence.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from can.interfaces.virtual import VirtualBus

from canmon.bus.codec import DEFAULT_DBC, Codec, load_dbc
from canmon.bus.live import run_live
from canmon.bus.logs import open_writer, read_log
from canmon.classifier import DEFAULT_MODEL, Classifier, card_path_for
from canmon.cli import main
from canmon.errors import DbcError
from canmon.health import Health
from canmon.hil import RemoteServer, open_remote_bus
from canmon.monitor import Monitor
from canmon.sim.emulator import Emulator
from canmon.sim.emulator import run as run_emulator
from canmon.sim.scenario import parse_scenario

CRUISE = {"seed": 4, "flight": {"altitude_m": 2000, "mach": 0.2}, "manoeuvre": {"kind": "hold", "start": "cruise"}}
HEALTH_ID = 0x180
ROOT = Path(__file__).resolve().parent.parent
HAS_DEV_FULL = Path("/dev/full").exists()


@pytest.fixture(scope="module")
def classifier() -> Iterator[Classifier]:
    with Classifier.load() as c:
        yield c


def cruise_frames(seconds: float, start: float = 100.0) -> list[can.Message]:
    return Emulator(parse_scenario(CRUISE), start_time=start).step(round(seconds * 100))


def write_log(path: Path, seconds: float = 4.0) -> list[can.Message]:
    frames = cruise_frames(seconds)
    with open_writer(path) as w:
        w.write_messages(frames)
    return frames


# --- the bus fails and comes back ------------------------------------------------------------------


class BrittleBus(VirtualBus):
    """A real virtual bus whose device goes away after ``frames`` received frames, and whose
    shutdown then fails as python-can-remote's does once its server died (the channel is released)."""

    def __init__(self, channel: str, frames: int, **kwargs: object) -> None:
        super().__init__(channel=channel, **kwargs)
        self.left = frames

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.left <= 0:
            raise can.CanOperationError("device went away")
        msg, filtered = super()._recv_internal(timeout)
        if msg is not None:
            self.left -= 1
        return msg, filtered

    def shutdown(self) -> None:
        super().shutdown()
        raise OSError(107, "Transport endpoint is not connected")


def test_live_runner_reports_a_failing_bus_backs_off_and_resumes(classifier: Classifier, channel_name: str) -> None:
    kw = {"channel": channel_name, "preserve_timestamps": True}
    stop = threading.Event()
    opened: list[can.BusABC] = []

    def open_bus() -> can.BusABC:
        """1: a virtual bus (shut down under the runner); 2, 3: no bus; 4: brittle; then virtual."""
        k = len(opened) + 1
        opened.append(can.Bus(interface="virtual", **kw) if k not in (2, 3, 4) else
                      BrittleBus(frames=300, **kw) if k == 4 else None)  # type: ignore[arg-type]
        if opened[-1] is None:
            raise can.CanInitializationError(f"no such device (attempt {k})")
        return opened[-1]

    monitor = Monitor(classifier)
    heard: list[can.Message] = []
    with can.Bus(interface="virtual", **kw) as ecu, can.Bus(interface="virtual", **kw) as rig:
        rig_reader = can.Notifier(rig, [heard.append])
        emulator = Emulator(parse_scenario(CRUISE), start_time=2000.0)
        sender = threading.Thread(target=run_emulator, args=(emulator, ecu),
                                  kwargs={"duration_s": 12.0, "realtime": True, "speed": 3.0})
        reopened_at: list[float] = []

        def pull_the_plug() -> None:
            while not opened:
                time.sleep(0.01)
            time.sleep(0.8)
            opened[0].shutdown()  # the device disappears under the Notifier
            sender.join()
            stop.wait(0.3)
            stop.set()

        def note(event: str) -> None:
            if event == "bus reopened":
                reopened_at.append(max((m.timestamp for m in heard), default=0.0))

        sender.start()
        threading.Thread(target=pull_the_plug).start()
        stats = run_live(monitor, open_bus, stop=stop, backoff_s=(0.1, 0.3), on_event=note)
        rig_reader.stop()
    events = stats.events
    assert [re.sub(r": .*;", ":;", e) for e in events] == [
        "bus failed:; retrying in 0.1 s",
        "cannot open bus:; retrying in 0.2 s",
        "cannot open bus:; retrying in 0.3 s",
        "bus reopened",
        "bus failed:; retrying in 0.1 s",
        "closing the bus failed: OSError: [Errno 107] Transport endpoint is not connected",
        "bus reopened",
    ], events
    assert "CanOperationError: Cannot operate on a closed bus" in events[0]
    assert "CanInitializationError: no such device (attempt 2)" in events[1]
    assert "device went away" in events[4]
    assert (stats.bus_failures, stats.reconnects) == (4, 2) and not monitor.bus_error
    assert len(opened) == 5 and all(b is None or b._is_shutdown for b in opened)
    # every frame that reached the monitor was taken, and it went on deciding after each reopening
    assert monitor.counters.frames == monitor.counters.sensor_frames == stats.frames_in > 1500
    codec = Codec()
    flags = [(m.timestamp, health_of(codec, m)) for m in heard if m.arbitration_id == HEALTH_ID]
    assert all(set(states) <= {Health.normal, Health.not_available, Health.signal_lost} for _, states in flags)
    assert any(t > reopened_at[-1] and states == [Health.normal] * 9 for t, states in flags)
    assert monitor.detections == []


def health_of(codec: Codec, frame: can.Message) -> list[Health]:
    _, sig = codec.decode(frame)
    return [Health(int(v)) for k, v in sig.items() if k.endswith("_Health")]


# --- the bus server is killed mid-run -----------------------------------------------------------------


class Sender(threading.Thread):
    """The ECU side: emulator frames at 300 frames/s on a python-can-remote client that reconnects."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.stop, self.sent, self.errors = url, threading.Event(), 0, 0

    def run(self) -> None:
        emu = Emulator(parse_scenario(CRUISE), start_time=time.time())
        bus: can.BusABC | None = None
        t0 = time.monotonic()
        while not self.stop.is_set():
            try:
                if bus is None:
                    bus = open_remote_bus(self.url)
                for f in emu.step(1):
                    f.timestamp = time.time()
                    bus.send(f)
                self.sent += 1
            except Exception:
                self.errors += 1
                _close_quietly(bus)
                bus, emu = None, Emulator(parse_scenario(CRUISE))  # a restarted ECU counts from 0
                time.sleep(0.1)
            time.sleep(max(0.0, t0 + self.sent * 0.01 - time.monotonic()))
        _close_quietly(bus)


def _close_quietly(bus: can.BusABC | None) -> None:
    if bus is not None:
        with contextlib.suppress(Exception):
            bus.shutdown()
        can.BusABC.shutdown(bus)  # RemoteBus.shutdown raises when its server died: mark it closed


def _kill(server: RemoteServer) -> None:
    assert server.child is not None and server.child.proc is not None
    server.child.proc.kill()  # SIGKILL: no goodbye to the clients
    server.child.wait(5.0)


def test_live_runner_reconnects_when_the_remote_bus_server_is_killed_and_restarted(
        classifier: Classifier, tmp_path: Path) -> None:
    server = RemoteServer(tmp_path, name="server1").start(timeout=20)
    sender = Sender(server.url)
    stop = threading.Event()
    monitor = Monitor(classifier)
    restarted: list[RemoteServer] = []

    def chaos() -> None:
        time.sleep(1.5)
        _kill(server)
        time.sleep(1.0)
        restarted.append(RemoteServer(tmp_path, port=server.port, name="server2").start(timeout=20))
        time.sleep(2.5)
        stop.set()

    try:
        sender.start()
        threading.Thread(target=chaos, daemon=True).start()
        stats = run_live(monitor, lambda: open_remote_bus(server.url), stop=stop, backoff_s=(0.2, 0.4))
    finally:
        sender.stop.set()
        sender.join(5.0)
        server.stop()
        for s in restarted:
            s.stop()
    # the server's death reaches the runner as a closed websocket on receive or a broken pipe on
    # send, whichever comes first (CI saw both): either way it is reported, named, and retried
    assert re.match(r"bus failed: (WebsocketClosed|BrokenPipeError|ConnectionResetError)\b", stats.events[0]), \
        stats.events
    assert any(e.startswith("cannot open bus: ConnectionRefusedError") for e in stats.events), stats.events
    assert stats.events[-1] == "bus reopened" and stats.reconnects == 1 and not monitor.bus_error
    assert monitor.counters.sensor_frames > 300 and monitor.counters.frames == monitor.counters.intake


@pytest.mark.slow
def test_monitor_cli_survives_the_remote_bus_server_being_killed(tmp_path: Path) -> None:
    server = RemoteServer(tmp_path, name="server1").start(timeout=20)
    sender = Sender(server.url)
    report, log = tmp_path / "report.json", tmp_path / "monitor.log"
    argv = [sys.executable, "-m", "canmon", "monitor", "-i", "remote", "-c", server.url,
            "--bus-kwargs", "preserve_timestamps=True", "--no-table", "--duration", "7",
            "--report", str(report), "--log", str(log)]
    restarted = None
    try:
        sender.start()
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        assert proc.stdout is not None
        proc.stdout.readline()  # its first health line: connected and running
        time.sleep(1.0)
        _kill(server)
        killed_at = time.time()
        time.sleep(1.0)
        restarted = RemoteServer(tmp_path, port=server.port, name="server2").start(timeout=20)
        out, err = proc.communicate(timeout=30)
    finally:
        sender.stop.set()
        sender.join(5.0)
        server.stop()
        if restarted is not None:
            restarted.stop()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert re.search(r"^bus failed: WebsocketClosed: .*; retrying in 0\.5 s$", err, re.M), err
    assert re.search(rf"^cannot open bus interface='remote' channel='{re.escape(server.url)}': .*refused", err,
                     re.M | re.I), err
    assert "bus reopened" in err
    live = json.loads(report.read_text())["live"]
    assert live["reconnects"] == 1 and live["bus_failures"] >= 2
    frames = read_log(log).frames
    assert (frames.timestamp > killed_at + 1.0).sum() > 100  # frames again after the restart


def test_monitor_cli_without_its_bus_server_is_one_clear_error(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"ws://127.0.0.1:{port}/"
    assert main(["monitor", "-i", "remote", "-c", url, "--duration", "1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"canmon monitor: error: cannot open bus interface='remote' channel='{url}'"), err
    assert "refused" in err.lower() and len(err.splitlines()) == 1


# --- a log file cut mid-line ----------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_replay_of_a_log_cut_mid_record_uses_every_complete_frame_and_names_the_cut(
        tmp_path: Path, suffix: str, capsys: pytest.CaptureFixture[str]) -> None:
    full = tmp_path / f"full{suffix}"
    write_log(full)
    raw = full.read_bytes()
    cut = tmp_path / f"cut{suffix}"
    if suffix == ".blf":
        cut.write_bytes(raw[: len(raw) * 2 // 3])
    else:  # in the middle of a sensor frame's data, an even number of hex digits in: it would parse
        at = raw.index(b"\n", len(raw) * 2 // 3) + 1
        at = raw.index(b" 102#", at) + 11 if suffix == ".log" else raw.index(b" d 8 ", at) + 11
        cut.write_bytes(raw[:at])
    report = tmp_path / "r.json"
    assert main(["replay", str(cut), "--output", str(tmp_path / "flags.log"), "--report", str(report)]) == 0
    err = capsys.readouterr().err
    r = json.loads(report.read_text())
    complete = read_log(full).frames
    n = r["input"]["frames"]
    if suffix == ".blf":  # BLF compresses frames in containers: the cut loses the rest of one
        assert 0.5 * len(complete) < n < 2 / 3 * len(complete)
        assert re.search(rf"malformed: {re.escape(str(cut))} record: file has {len(raw) * 2 // 3} bytes, its BLF "
                         rf"header says {len(raw)}: truncated after {n} frames", err), err
    else:
        last = r["input"]["lines"]
        assert r["input"]["malformed_lines"] == [{"line": last, "reason": r["input"]["malformed_lines"][0]["reason"],
                                                 "text": r["input"]["malformed_lines"][0]["text"]}]
        assert re.search(rf"malformed: {re.escape(str(cut))} line {last}: .*last line has no newline: the file "
                         r"was cut here \(truncated\?\)", err), err
        lines_before = raw[:at].count(b"\n")
        assert n == (lines_before if suffix == ".log" else lines_before - r["input"]["skipped"])
    # every complete frame was taken as it was: all of them accepted, none lost or damaged
    c = r["counters"]
    assert c["sensor_frames"] == n and c["frames"] == n and c["dlc_errors"] == c["crc_errors"] == 0
    got = read_log(cut).frames
    assert got.data.tobytes() == complete.data[:n].tobytes()


# --- a full disk ----------------------------------------------------------------------------------------


@pytest.mark.skipif(not HAS_DEV_FULL, reason="needs /dev/full")
def test_emulate_and_replay_onto_a_full_disk_fail_with_a_clear_error(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    full = tmp_path / "full.log"
    full.symlink_to("/dev/full")
    assert main(["emulate", "--fast", "--duration", "2", "-q", "--log", str(full)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"canmon emulate: error: writing log '{full}' failed: No space left on device"
    src = tmp_path / "src.log"
    write_log(src, 1.0)
    assert main(["replay", str(src), "--output", str(full)]) == 1
    err = capsys.readouterr().err.strip()
    assert re.fullmatch(rf"canmon replay: error: (writing|closing) log '{re.escape(str(full))}' failed: "
                        r"No space left on device", err), err


@pytest.mark.skipif(not HAS_DEV_FULL, reason="needs /dev/full")
def test_live_monitor_logging_onto_a_full_disk_stops_with_a_clear_error(
        tmp_path: Path, channel_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A log that cannot be written is not a bus failure: no retrying, one error line, status 1."""
    full = tmp_path / "full.log"
    full.symlink_to("/dev/full")
    stop = threading.Event()
    with can.Bus(interface="virtual", channel=channel_name) as ecu:
        sender = threading.Thread(target=run_emulator, args=(Emulator(parse_scenario(CRUISE)), ecu),
                                  kwargs={"duration_s": None, "realtime": True, "stop": stop})
        sender.start()
        try:
            t0 = time.monotonic()
            rc = main(["monitor", "-c", channel_name, "--duration", "10", "--no-table", "--log", str(full)])
        finally:
            stop.set()
            sender.join()
    assert rc == 1 and time.monotonic() - t0 < 5
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == f"canmon monitor: error: writing log '{full}' failed: No space left on device", err
    assert not any("bus failed" in line for line in err), err


# --- the model file -------------------------------------------------------------------------------------


@pytest.fixture
def model_copy(tmp_path: Path) -> Path:
    dst = tmp_path / "model.onnx"
    shutil.copyfile(DEFAULT_MODEL, dst)
    shutil.copyfile(card_path_for(DEFAULT_MODEL), dst.with_suffix(".json"))
    return dst


def _break_model(model: Path, how: str) -> str:
    """Break the copy one way; returns what the error must say."""
    card = model.with_suffix(".json")
    if how == "missing":
        model.unlink()
        return rf"model file {re.escape(str(model))}: not found"
    if how == "no card":
        card.unlink()
        return rf"model card {re.escape(str(card))} \(for model\.onnx\): not found"
    if how == "corrupt":
        model.write_bytes(model.read_bytes()[:1000])
        return rf"model file {re.escape(str(model))}: "  # the card's sha256 or onnxruntime: either names it
    c = json.loads(card.read_text())
    own = c["window"]
    c["window"] = 2 * own  # a model card for another window length than its own feature recipe
    card.write_text(json.dumps(c))
    return rf"model card {re.escape(str(card))}: window {2 * own} differs from its feature spec's {own}"


@pytest.mark.parametrize("how", ["missing", "no card", "corrupt", "window"])
@pytest.mark.parametrize("command", ["replay", "monitor"])
def test_a_bad_model_fails_at_start_naming_the_file_and_the_problem(
        tmp_path: Path, model_copy: Path, how: str, command: str, channel_name: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    expect = _break_model(model_copy, how)
    src = tmp_path / "src.log"
    write_log(src, 0.5)
    argv = ["replay", str(src)] if command == "replay" else ["monitor", "-c", channel_name, "--duration", "1"]
    assert main([*argv, "--model", str(model_copy)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.match(rf"canmon {command}: error: {expect}", err), err


def test_the_cli_shows_no_traceback_for_a_corrupt_model(tmp_path: Path, model_copy: Path) -> None:
    _break_model(model_copy, "corrupt")
    src = tmp_path / "src.log"
    write_log(src, 0.5)
    done = subprocess.run([sys.executable, "-m", "canmon", "replay", str(src), "--model", str(model_copy)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert done.stderr.startswith(f"canmon replay: error: model file {model_copy}"), done.stderr


# --- a DBC without a signal -----------------------------------------------------------------------------


def test_a_dbc_lacking_a_sensor_signal_is_refused_naming_the_file_and_the_signal(
        tmp_path: Path, channel_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    dbc = tmp_path / "engine.dbc"
    text = DEFAULT_DBC.read_text()
    dbc.write_text("".join(line for line in text.splitlines(keepends=True) if not line.startswith(" SG_ P3 :")))
    with pytest.raises(DbcError, match=rf"DBC {re.escape(str(dbc))}: message EngineSensors2 lacks signal P3"):
        Codec(load_dbc(dbc))
    src = tmp_path / "src.log"
    write_log(src, 0.5)
    for argv in (["replay", str(src)], ["monitor", "-c", channel_name, "--duration", "1"]):
        assert main([*argv, "--dbc", str(dbc)]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(dbc) in err and "lacks signal P3" in err, err
    assert main(["replay", str(src), "--dbc", str(tmp_path / "nowhere.dbc")]) == 1
    assert "nowhere.dbc does not exist" in capsys.readouterr().err
