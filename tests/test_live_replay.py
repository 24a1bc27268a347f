"""Live on a real python-can virtual bus, replay of what it recorded, and the CLI around them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from canmon.bus.codec import Codec
from canmon.bus.live import run_live
from canmon.bus.logs import open_writer, read_log
from canmon.bus.replay import replay
from canmon.classifier import Classifier
from canmon.cli import main
from canmon.monitor import Monitor
from canmon.sim.emulator import Emulator
from canmon.sim.emulator import run as run_emulator
from canmon.sim.scenario import parse_scenario

SCENARIO = {"seed": 8, "manoeuvre": {"kind": "steps"},
            "faults": [{"channel": "T5", "class": "open_circuit", "start_s": 4.0}]}
OUTPUT_IDS = (0x180, 0x181)


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    with Classifier.load() as c:
        yield c


def _flags(frames: list[can.Message]) -> list[tuple[float, int, bytes]]:
    return [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in frames
            if m.arbitration_id in OUTPUT_IDS]


def test_live_on_a_virtual_bus_then_replay_gives_the_same_flags(classifier: Classifier, tmp_path: Path,
                                                                channel_name: str) -> None:
    log_path = tmp_path / "live.log"
    kw = {"interface": "virtual", "channel": channel_name, "preserve_timestamps": True}
    stop = threading.Event()
    emulator = Emulator(parse_scenario(SCENARIO), start_time=5000.0)
    heard: list[can.Message] = []
    monitor = Monitor(classifier)
    with can.Bus(**kw) as ecu, can.Bus(**kw) as rig, open_writer(log_path) as writer:
        rig_reader = can.Notifier(rig, [heard.append])
        ecu_thread = threading.Thread(target=run_emulator, args=(emulator, ecu),
                                      kwargs={"duration_s": 8.0, "realtime": True, "speed": 8.0})

        def finish() -> None:
            ecu_thread.join()
            stop.wait(0.3)
            stop.set()

        monitor_bus = can.Bus(**kw)  # open before the ECU starts sending, as a monitor on a real bus would be
        ecu_thread.start()
        threading.Thread(target=finish).start()
        stats = run_live(monitor, lambda: monitor_bus, stop=stop, log=writer.write)
        rig_reader.stop()
    assert stats.frames_in == 2400 and stats.bus_failures == 0
    assert [d.channel for d in monitor.detections] == ["T5"] and monitor.detections[0].health.name == "open_circuit"
    live_flags = _flags(heard)
    recorded = read_log(log_path).frames
    assert live_flags and live_flags == _flags(recorded.to_messages())
    # in time order: the monitor's frames (stamped with their tick's time) go before the frames heard after it
    assert (np.diff(recorded.timestamp) >= 0).all()
    # the replay of the recorded log gives the same output, bit for bit, the live runner's silence
    # at the end included (its own frames in the log carry the times the wall clock gave it)
    out: list[can.Message] = []
    result = replay(Monitor(classifier), log_path, on_output=out.extend)
    assert _flags(out) == live_flags
    assert len(_flags(out)) > 80
    assert result.stats.malformed_count == 0 and result.summary["counters"]["unknown_ids"] == 0


def _write_flight_log(path: Path, seconds: float = 12.0) -> None:
    frames = Emulator(parse_scenario(SCENARIO), start_time=100.0).step(int(seconds * 100))
    with open_writer(path) as w:
        w.write_messages(frames)


def test_replay_cli_reports_malformed_lines_and_keeps_good_frames(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    clean, dirty = tmp_path / "clean.log", tmp_path / "dirty.log"
    _write_flight_log(clean)
    lines = clean.read_text().splitlines(keepends=True)
    lines.insert(10, "this is not a frame\n")  # line 11 (not starting with "(": skipped, like canplayer)
    lines.insert(20, "(100.0500) vcan0 100#ZZ\n")  # line 21: malformed
    lines.insert(30, "(100.090000) vcan0 7FF#0011223344556677\n")  # an unknown id
    lines.insert(40, "DROPCOUNT: 3\n")
    dirty.write_text("".join(lines))
    report = tmp_path / "r.json"
    assert main(["replay", str(dirty), "--output", str(tmp_path / "flags.log"), "--report", str(report)]) == 0
    r = json.loads(report.read_text())
    assert r["input"]["malformed"] == 1 and r["input"]["malformed_lines"][0]["line"] == 21
    assert r["input"]["skipped"] == 2 and r["counters"]["unknown_ids"] == 1
    assert r["first_fault"]["T5"]["class"] == "open_circuit"
    printed = capsys.readouterr()
    assert "line 21" in printed.err and "T5" in printed.out
    # the same health flags as the clean log: nothing good was lost
    assert main(["replay", str(clean), "--output", str(tmp_path / "clean_flags.log")]) == 0

    def health(p: Path) -> list[str]:
        return [line for line in p.read_text().splitlines() if " 180#" in line]

    assert health(tmp_path / "flags.log") == health(tmp_path / "clean_flags.log") != []


def test_missing_model_and_broken_dbc_fail_at_start_naming_the_file(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "f.log"
    _write_flight_log(log, 1.0)
    assert main(["replay", str(log), "--model", str(tmp_path / "nope.onnx")]) == 1
    assert "nope" in capsys.readouterr().err
    from canmon.bus.codec import DEFAULT_DBC

    broken = tmp_path / "engine.dbc"
    broken.write_text(DEFAULT_DBC.read_text().replace(" SG_ T45 :", " SG_ T99 :"))
    assert main(["replay", str(log), "--dbc", str(broken)]) == 1
    err = capsys.readouterr().err
    assert str(broken) in err and "T45" in err


STOP_INSIDE_WAIT = """
import signal
from canmon.cli._common import stop_on_signals
with stop_on_signals() as stop:
    with stop._cond:  # what each stop.wait() holds for a moment (CPython's threading.Event)
        signal.raise_signal(signal.SIGTERM)  # its handler runs here, on this thread
    print(stop.wait(5.0))
"""


def test_a_signal_inside_stop_wait_still_stops() -> None:
    # A SIGTERM that lands while the main thread holds the stop event's lock: Event.set() straight
    # from the handler waited on that lock for good (the emulator hung, and SIGTERM could not end it)
    proc = subprocess.Popen([sys.executable, "-c", STOP_INSIDE_WAIT], stdout=subprocess.PIPE, text=True)
    try:
        out, _ = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        pytest.fail("the stop event was never set: the signal handler waits on a lock its own thread holds")
    assert proc.returncode == 0 and out.strip() == "True"


def test_emulate_cli_sigterm_flushes_the_log(tmp_path: Path) -> None:
    log = tmp_path / "rt.log"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "canmon", "emulate", "--log", str(log)],
                            stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    proc.stderr.readline()  # "emulating ..." once it runs
    threading.Event().wait(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    frames = read_log(log).frames
    assert len(frames) >= 150 and read_log(log).stats.malformed_count == 0
    codec = Codec()
    assert codec.decode_sensor_batch(frames.arbitration_id, frames.data, frames.dlc).ok.all()
