"""``canmon monitor`` on the terminal: its state lines, the counts it prints, the bus it finds."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from canmon.bus.codec import Codec
from canmon.bus.config import DEFAULT_ORIGIN, BusChoice
from canmon.classifier import Classifier
from canmon.cli import build_parser, main
from canmon.cli._common import bus_choice, open_bus
from canmon.cli.monitor import state_line
from canmon.monitor import Monitor
from canmon.monitor.intake import Counters
from canmon.monitor.status import status_counts
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    with Classifier.load() as c:
        yield c


def test_state_line_has_no_time_before_the_first_frame_then_the_frame_time(classifier: Classifier) -> None:
    monitor = Monitor(classifier)
    first = state_line(monitor)
    assert "inf" not in first and not first.startswith("t=")  # was 't=-inf PLA=not_available ...'
    assert first.split()[0] == "PLA=not_available" and len(first.split()) == 9
    frames = Emulator(parse_scenario({"seed": 3}), start_time=1800000000.0).step(100)
    monitor.feed(frames)
    # seconds since the first sensor frame, not the epoch time (was 't=1800000000.99 PLA=...')
    assert state_line(monitor).startswith("t=0.99 PLA=")
    assert 1800000000.0 <= monitor.clock < 1800000001.0
    from canmon.cli.display import table

    assert str(table(monitor).title).startswith("canmon  t=0.99s (t=0 is the first sensor frame, 2027-01-15 "
                                                "08:00:00.000 UTC)  ")


def test_the_state_line_and_the_table_say_how_many_hops_were_skipped_while_degraded(classifier: Classifier) -> None:
    from canmon.bus.live import LiveStats
    from canmon.cli.display import table
    from canmon.cli.monitor import load_line

    frames = Emulator(parse_scenario({"seed": 3}), start_time=100.0).step(1200)
    monitor = Monitor(classifier)
    monitor.feed(frames[:2400])
    monitor.feed(frames[2400:2700], shed_before=frames[2699].timestamp + 1e-3)  # 1 s: four hops skipped
    assert state_line(monitor).endswith(" P5=normal (degraded: 4 hops skipped)")
    assert str(table(monitor).title).endswith("  degraded: 4 hops skipped")
    assert "hops skipped 4  dropped 0" in str(table(monitor).caption)
    for a in range(2700, 3600, 75):  # nine hops classified: caught up
        monitor.feed(frames[a : a + 75])
    assert state_line(monitor).endswith(" P5=normal") and str(table(monitor).title).endswith("  running")
    stats = LiveStats(frames_dropped=2, queue_high_water=31, lag_max_s=1.234, behind_s=1.0)
    assert load_line(monitor, stats) == ("hops skipped 4 of 47 (behind 1.0 s), frames dropped 2, queue high water "
                                         "31 frames, longest wait 1.23 s")


def test_the_header_says_what_t0_is_once_as_a_date_or_as_the_logs_own_clock() -> None:
    from canmon.cli._times import start_header

    assert start_header(1800000000.0) == ("t=0 is the first sensor frame, 2027-01-15 08:00:00.000 UTC; times are "
                                          "seconds since it")
    assert start_header(24.7).startswith("t=0 is the first sensor frame, at 24.700 s of the log's own clock (not a")


def test_status_counts_are_the_true_counts_and_say_where_the_bus_held_them() -> None:
    c = Counters(frames=70_000, crc_errors=2, dlc_errors=1, counter_errors=4, duplicates=1, timeouts=3336)
    line = status_counts(Codec(), c)
    # the terminal gives 3,336 (the bus got 255, the signal's maximum; FramesReceived rolls over)
    assert line == ("frames received 70000, rejected (crc, dlc, range) 3, counter errors 5, "
                    "timeouts 3336 (MonitorStatus: 255, its maximum)")
    assert "maximum" not in status_counts(Codec(), Counters(timeouts=255))


# --- which bus: python-can's own config resolution -------------------------------------------------------

CAN_VARIABLES = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture
def home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A HOME of its own, no python-can variable set: ~/.canrc is what the test writes there."""
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf on this machine names a bus")
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in CAN_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    return tmp_path


def _canrc(home: Path, channel: str) -> None:
    (home / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = {channel}\n")


def _send_to_monitor(channel: str, frames: list[can.Message], listen_s: float = 0.0) -> list[can.Message]:
    """On the virtual bus ``channel``, once the monitor's bus is open (it opens and closes it once first),
    send ``frames``; then listen ``listen_s`` and return what was heard (for a thread beside ``main``)."""
    import time

    from can.interfaces import virtual

    heard: list[can.Message] = []
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as bus:
        deadline = time.monotonic() + 20
        while len(virtual.channels.get(channel, [])) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        for m in frames:
            bus.send(m)
        end = time.monotonic() + listen_s
        while time.monotonic() < end:
            m = bus.recv(0.1)
            if m is not None:
                heard.append(m)
    return heard


def _choice(*argv: str) -> BusChoice:  # the bus `canmon emulate ARGV` would open
    return bus_choice(build_parser().parse_args(["emulate", *argv]))


def test_the_bus_is_found_as_python_can_finds_it(home: Path, monkeypatch: pytest.MonkeyPatch,
                                                  channel_name: str) -> None:
    c = _choice()
    assert (c.name, c.where()) == ("virtual:canmon", f"from {DEFAULT_ORIGIN}")  # nothing names a bus
    assert _choice("-i", "socketcan").name == "socketcan:vcan0"
    _canrc(home, channel_name)
    c = _choice()
    assert (c.name, c.where()) == (f"virtual:{channel_name}", "from ~/.canrc")
    # it is the bus ~/.canrc names: a plain python-can client of that channel hears what is sent on it
    with open_bus(c) as bus, can.Bus(interface="virtual", channel=channel_name) as other:
        bus.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        heard = other.recv(2.0)
    assert heard is not None and heard.arbitration_id == 0x123
    # python-can's order: its variables before its files, the command line before both
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    c = _choice()
    assert (c.name, c.where()) == ("virtual:from-env", "interface from ~/.canrc, channel from CAN_CHANNEL")
    c = _choice("-c", "from-flag")
    assert (c.name, c.where()) == ("virtual:from-flag", "interface from ~/.canrc, channel from -c/--channel")
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    assert _choice().where() == "interface from CAN_INTERFACE, channel from CAN_CHANNEL"


def test_emulate_opens_the_canrc_bus_and_says_so(home: Path, channel_name: str,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    _canrc(home, channel_name)
    assert main(["emulate", "--duration", "0.05", "--fast"]) == 0
    assert f"on virtual:{channel_name} (from ~/.canrc)" in capsys.readouterr().err  # was "Virtual bus channel canmon"


def test_a_monitor_that_hears_nothing_says_so_once(home: Path, channel_name: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from canmon.bus.live import NO_FRAMES_S

    _canrc(home, channel_name)
    assert main(["monitor", "--duration", str(NO_FRAMES_S + 1.5), "--no-table"]) == 0
    out, err = capsys.readouterr()
    assert f"monitoring virtual:{channel_name} (from ~/.canrc)" in err
    warning = f"no frames on virtual:{channel_name} in {NO_FRAMES_S:g} s; is the emulator on the same bus?"
    assert err.count(warning) == 1, err
    assert "virtual bus is in-process only" in err and "docs/hil.md" in err
    assert "frames in 0, out 0" in err and "inf" not in out


def test_a_live_monitor_with_a_dbc_that_is_not_the_ecus_says_so_once(home: Path, channel_name: str, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """The emulator's frames of 15 s on a real (virtual) bus, the monitor given the DBC with T45's scale 2.5x
    the ECU's: one warning on the terminal, MonitorStatus dbc_mismatch."""
    import threading

    from canmon.bus.codec import STATUS_MESSAGE

    text = (Path(__file__).resolve().parent.parent / "dbc" / "engine.dbc").read_text()
    line = ' SG_ T45 : 16|16@1+ (0.02,300) [300|1500] "K" MON'
    assert line in text
    dbc = tmp_path / "wrong.dbc"
    dbc.write_text(text.replace(line, line.replace("(0.02,300)", "(0.05,300)")))
    from canmon.bus.logs import read_log

    log = tmp_path / "flight.log"
    assert main(["emulate", "--fast", "--duration", "15", "--seed", "0", "--log", str(log), "-q"]) == 0
    frames = read_log(log).frames.to_messages()
    _canrc(home, channel_name)
    heard: list[can.Message] = []
    sender = threading.Thread(target=lambda: heard.extend(_send_to_monitor(channel_name, frames, listen_s=4)))
    sender.start()
    try:
        assert main(["monitor", "--dbc", str(dbc), "--duration", "5", "--no-table"]) == 0
    finally:
        sender.join()
    out, err = capsys.readouterr()
    assert out.count("t=0 is the first sensor frame, at 0.000 s of the log's own clock") == 1, out  # the header
    warnings = [ln for ln in err.splitlines() if "out of the DBC's range" in ln]
    assert len(warnings) == 1, err
    assert warnings[0].startswith("warning: T45: ") and "is the DBC the one the ECU uses?" in warnings[0]
    codec = Codec()
    states = {codec.decode(m, choices=True)[1][f"{STATUS_MESSAGE}_State"] for m in heard
              if m.arbitration_id == codec.frame_ids[STATUS_MESSAGE]}
    assert "dbc_mismatch" in {str(s) for s in states}


def test_the_monitors_summary_at_the_end_shows_signal_lost_errors_and_faults_in_flight_time(
        home: Path, channel_name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A flight's frames on a real (virtual) bus, EngineSensors3 silent for half a second and one frame with a bad
    CRC: the summary after the run says what its report says."""
    import json
    import threading


    scenario = {"seed": 8, "manoeuvre": {"kind": "steps"},
                "faults": [{"channel": "T5", "class": "open_circuit", "start_s": 4.0}]}
    frames = [m for m in Emulator(parse_scenario(scenario), start_time=100.0).step(1000)
              if not (m.arbitration_id == 0x102 and 101.0 <= m.timestamp < 101.5)]
    bad = frames[30]
    frames[30] = can.Message(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id, is_extended_id=False,
                             data=bytes([bad.data[0] ^ 0xFF]) + bytes(bad.data[1:]))
    _canrc(home, channel_name)
    sender = threading.Thread(target=_send_to_monitor, args=(channel_name, frames))
    sender.start()
    report = tmp_path / "live.json"
    try:
        assert main(["monitor", "--duration", "5", "--no-table", "--report", str(report)]) == 0
    finally:
        sender.join()
    out = capsys.readouterr().out
    r = json.loads(report.read_text())
    lines = out.splitlines()
    assert f"sensor frames accepted: {len(frames) - 1:,} of {len(frames):,}; errors: crc 1, counter 1" in lines, out
    lost = next(s for s in r["signal_lost"] if s["channel"] == "T45")
    assert 101.0 < lost["start"] < 101.2 and 101.5 < lost["end"] < 101.6
    assert (f"signal lost: T45 T5 P5 t={lost['start'] - 100:.2f}-{lost['end'] - 100:.2f} s "
            f"({lost['end'] - lost['start']:.2f} s)") in lines, out
    det = next(d for d in r["detections"] if d["channel"] == "T5")
    assert f"T5       {det['class']:24s} {det['time'] - 100:12.2f}  " in out, out
