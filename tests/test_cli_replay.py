"""``canmon replay`` through canmon.cli.main on logs it cannot (fully) use: real log files written
here, the real DBC and model."""

from __future__ import annotations

import re
from pathlib import Path

import can
import pytest
from conftest import candump_screen_lines

from canmon.bus.logs import open_writer
from canmon.cli import main
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario

SCENARIO = {"seed": 8, "manoeuvre": {"kind": "steps"},
            "faults": [{"channel": "T5", "class": "open_circuit", "start_s": 4.0}]}


def flight_frames(seconds: float = 6.0) -> list[can.Message]:
    return Emulator(parse_scenario(SCENARIO), start_time=100.0).step(int(seconds * 100))


def write_log(path: Path, frames: list[can.Message]) -> Path:
    with open_writer(path) as w:
        w.write_messages(frames)
    return path


def car_frames(n: int = 600) -> list[can.Message]:
    """A car's traffic: none of canmon's IDs."""
    ids = (0x1A0, 0x2B0, 0x3C5)
    return [can.Message(timestamp=100.0 + i * 0.01, arbitration_id=ids[i % 3], is_extended_id=False,
                        data=bytes([i % 256] * 8), channel="can0") for i in range(n)]


def replay(tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    rc = main(["replay", str(log), "--output", str(tmp_path / "flags.log")])
    out, err = capsys.readouterr()
    return rc, out, err


def test_an_empty_log_is_an_error_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "empty.log"
    log.write_bytes(b"")
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1
    assert err.strip() == (f"canmon replay: error: log '{log}' holds no usable canmon sensor frame "
                           "(EngineSensors1 0x100, EngineSensors2 0x101, EngineSensors3 0x102): 0 lines read, "
                           "0 frames (0 lines skipped, 0 malformed); the file is empty")


def test_binary_garbage_is_an_error_quoting_the_first_line(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "garbage.log"
    log.write_bytes(bytes(range(256)) * 40)
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1 and len(err.strip().splitlines()) == 1, err
    assert re.search(rf"log '{re.escape(str(log))}' holds no usable canmon sensor frame .*: 41 lines read, "
                     r"0 frames \(0 lines skipped, 41 malformed\); first line not read as a frame: line 1: "
                     r"control character or binary data in line", err), err


def test_a_car_log_without_canmon_ids_is_an_error_naming_the_ids_seen(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "car.log", car_frames())
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1, err
    assert "600 lines read, 600 frames (0 lines skipped, 0 malformed)" in err
    assert err.strip().endswith("; IDs seen: 0x1A0 x200, 0x2B0 x200, 0x3C5 x200"), err


def test_sensor_ids_with_nothing_valid_are_an_error_saying_why(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    frames = [can.Message(timestamp=100.0 + i * 0.01, arbitration_id=0x101, is_extended_id=False,
                          data=bytes(range(1, 9)), channel="can0") for i in range(300)]
    log = write_log(tmp_path / "bad-crc.log", frames)
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1, err
    assert err.strip().endswith("IDs seen: 0x101 EngineSensors2 x300; 300 frames carry a sensor ID, none accepted "
                                "(crc errors 300)"), err


def test_a_log_with_some_sensor_frames_warns_with_the_counts(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    clean = write_log(tmp_path / "clean.log", flight_frames())
    mixed = write_log(tmp_path / "mixed.log", sorted(flight_frames() + car_frames(), key=lambda m: m.timestamp))
    with mixed.open("a") as f:
        f.write("a line of notes\n(101.0) can0 100#ZZ\n")
    rc, out, err = replay(tmp_path, clean, capsys)
    assert rc == 0 and "warning" not in err, err
    clean_flags = (tmp_path / "flags.log").read_text()
    with_comments = tmp_path / "comments.log"
    with_comments.write_text("# recorded on the test bench\n" + clean.read_text() + "\n")
    rc, out, err = replay(tmp_path, with_comments, capsys)
    assert rc == 0 and "warning" not in err and "(2 skipped, 0 malformed)" in out, err  # comments are no loss
    rc, out, err = replay(tmp_path, write_log(tmp_path / "clean.asc", flight_frames()), capsys)
    assert rc == 0 and "warning" not in err and "skipped, 0 malformed" in out, err  # nor is an ASC header
    rc, out, err = replay(tmp_path, mixed, capsys)
    assert rc == 0, err
    assert ("canmon replay: warning: " + f"{mixed}: 1800 of 2400 frames in 2402 lines used as sensor frames; "
            "not used: 1 lines skipped, 1 malformed, 600 frames not canmon's sensor frames "
            "(IDs: 0x1A0 x200, 0x2B0 x200, 0x3C5 x200)") in err, err
    # the good frames gave the same flags as without the car's traffic

    def health(text: str) -> list[str]:
        return [line for line in text.splitlines() if " 180#" in line]

    assert health((tmp_path / "flags.log").read_text()) == health(clean_flags) != []


def health_payloads(flags: Path) -> list[str]:
    return [line.split()[-1] for line in flags.read_text().splitlines() if " 180#" in line]


@pytest.mark.parametrize("timing", ["a", "z", "d"])
def test_a_flight_recorded_with_candump_t_gives_the_flags_of_its_minus_l_log(
        tmp_path: Path, timing: str, capsys: pytest.CaptureFixture[str]) -> None:
    frames = flight_frames()
    rc, _, err = replay(tmp_path, write_log(tmp_path / "minus-l.log", frames), capsys)
    assert rc == 0, err
    expected = (tmp_path / "flags.log").read_text()
    expected_health = health_payloads(tmp_path / "flags.log")
    screen = tmp_path / f"t{timing}.log"
    screen.write_text("\n".join(candump_screen_lines(frames, timing)) + "\n")
    rc, out, err = replay(tmp_path, screen, capsys)
    assert rc == 0 and "warning" not in err, err
    assert f"{screen}: 1800 frames in 1800 lines (0 skipped, 0 malformed)" in out
    if timing == "a":
        assert (tmp_path / "flags.log").read_text() == expected
    else:  # times from 0 instead of 100 s: the same flags
        assert health_payloads(tmp_path / "flags.log") == expected_health != []


def test_plain_candump_output_is_refused_saying_what_to_record(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "plain.log"
    log.write_text("  can0  101   [8]  01 02 03 04 05 06 07 08\n" * 3000)
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1, err
    assert ("3000 lines read, 0 frames (0 lines skipped, 3000 malformed); first line not read as a frame: "
            "line 1: candump output without timestamps: the monitor needs each frame's time; record with "
            "'candump -L can0 > flight.log' (or 'candump -l can0') or 'candump -ta can0 > flight.log': "
            "'  can0  101   [8]  01 02 03 04 05 06 07 08'") in err, err


def test_candump_ta_lines_of_foreign_data_are_read_and_refused_as_such(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "ta.log"
    log.write_text("".join(f"(1700000000.{i * 10000:06d})  can0  101   [8]  01 02 03 04 05 06 07 08\n"
                           for i in range(100)))
    rc, _, err = replay(tmp_path, log, capsys)
    assert rc == 1, err
    assert ("100 lines read, 100 frames (0 lines skipped, 0 malformed); IDs seen: 0x101 EngineSensors2 x100; "
            "100 frames carry a sensor ID, none accepted (crc errors 100)") in err, err


def test_a_log_of_only_canmon_output_frames_is_an_error_naming_them(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = replay(tmp_path, write_log(tmp_path / "flight.log", flight_frames()), capsys)
    assert rc == 0, err
    flags = tmp_path / "only-flags.log"
    (tmp_path / "flags.log").rename(flags)
    rc, _, err = replay(tmp_path, flags, capsys)
    own = r"IDs seen: 0x180 SensorHealth x\d+, 0x181 MonitorStatus x\d+, 0x182 MonitorLoad x\d+$"
    assert rc == 1 and re.search(own, err.strip()), err


@pytest.mark.parametrize("name", ["missing.log", "notes.txt"])
def test_a_log_that_cannot_be_opened_fails_leaving_no_empty_output(tmp_path: Path, name: str,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / name
    if name.endswith(".txt"):
        log.write_text("not a log\n")
    assert main(["replay", str(log)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("canmon replay: error: cannot ") and str(log) in err, err
    assert not list(tmp_path.glob("*.flags.log"))


# --- a DBC that is not the ECU's -----------------------------------------------------------------------------

ROOT = Path(__file__).resolve().parent.parent
DBC_WARNING = re.compile(r"T45: (\d+) of (\d+) frames out of the DBC's range since t=(\d+\.\d\d) s: "
                         r"is the DBC the one the ECU uses\?")


def wrong_dbc(tmp_path: Path) -> Path:
    """The real DBC with T45's scale 2.5x what the ECU (the emulator) encodes with."""
    text = (ROOT / "dbc" / "engine.dbc").read_text()
    line = ' SG_ T45 : 16|16@1+ (0.02,300) [300|1500] "K" MON'
    assert line in text
    path = tmp_path / "wrong.dbc"
    path.write_text(text.replace(line, line.replace("(0.02,300)", "(0.05,300)")))
    return path


@pytest.fixture(scope="module")
def emulated_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("emulated") / "flight.log"
    assert main(["emulate", "--fast", "--duration", "15", "--seed", "0", "--log", str(log), "-q"]) == 0
    return log


def monitor_states(flags: Path, dbc: Path) -> list[tuple[float, str]]:
    """(time, state) of every MonitorStatus frame in a replay's output, decoded with ``dbc``."""
    import cantools

    from canmon.bus.codec import STATUS_MESSAGE, Codec
    from canmon.bus.logs import read_log

    codec = Codec(cantools.database.load_file(str(dbc)))
    status_id = codec.frame_ids[STATUS_MESSAGE]
    return [(m.timestamp, str(codec.decode(m, choices=True)[1][f"{STATUS_MESSAGE}_State"]))
            for m in read_log(flags).frames.to_messages() if m.arbitration_id == status_id]


def test_a_dbc_with_another_scale_is_said_on_the_terminal_the_report_and_monitor_status(
        tmp_path: Path, emulated_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    dbc = wrong_dbc(tmp_path)
    flags, report = tmp_path / "flags.log", tmp_path / "report.json"
    rc = main(["replay", str(emulated_log), "--dbc", str(dbc), "--output", str(flags), "--report", str(report)])
    out, err = capsys.readouterr()
    assert rc == 0  # the replay ran; it warns
    found = [m for m in DBC_WARNING.finditer(err)]
    assert len(found) == 1, err
    n, of = int(found[0].group(1)), int(found[0].group(2))
    assert n > of / 2 and f"--dbc {dbc}" in err
    assert err.startswith("canmon replay: warning: T45: ")
    misfit = json.loads(report.read_text())["dbc_mismatch"]
    assert [m["channel"] for m in misfit] == ["T45"]
    assert (misfit[0]["out_of_range"], misfit[0]["frames"]) == (n, of)
    assert f"{misfit[0]['since']:.2f}" == found[0].group(3)
    states = monitor_states(flags, dbc)
    after = [s for t, s in states if t > misfit[0]["time"]]
    assert after and set(after) == {"dbc_mismatch"}
    assert "dbc_mismatch" not in {s for t, s in states if t <= misfit[0]["time"]}


def test_the_right_dbc_raises_no_dbc_warning(tmp_path: Path, emulated_log: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    import json

    flags, report = tmp_path / "flags.log", tmp_path / "report.json"
    assert main(["replay", str(emulated_log), "--output", str(flags), "--report", str(report)]) == 0
    _, err = capsys.readouterr()
    assert "DBC" not in err
    assert json.loads(report.read_text())["dbc_mismatch"] is None
    assert "dbc_mismatch" not in {s for _, s in monitor_states(flags, ROOT / "dbc" / "engine.dbc")}



# --- times on the terminal ------------------------------------------------------------------------------------


def test_the_terminal_gives_flight_time_and_the_first_frames_date_the_report_absolute_times(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    frames = Emulator(parse_scenario(SCENARIO), start_time=1800000000.0).step(600)  # a T5 open circuit at 4 s
    log = write_log(tmp_path / "epoch.log", frames)
    report = tmp_path / "report.json"
    assert main(["replay", str(log), "--output", str(tmp_path / "flags.log"), "--report", str(report)]) == 0
    out, err = capsys.readouterr()
    assert "t=0 is the first sensor frame, 2027-01-15 08:00:00.000 UTC" in out
    assert "1800000" not in out + err  # was 'T5 open_circuit 1800000004.25'
    row = next(line.split() for line in out.splitlines() if line.startswith("T5 "))
    assert row[1] == "open_circuit" and 4.0 < float(row[2]) < 6.0
    first = json.loads(report.read_text())["first_fault"]["T5"]
    assert first["class"] == "open_circuit" and f"{first['time'] - 1800000000.0:.2f}" == row[2]


# --- the summary on the terminal: what the report knows ------------------------------------------------------


def test_the_summary_shows_signal_lost_errors_other_frames_and_the_clock_as_the_report_does(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    frames = flight_frames(12.0)  # from t=100 s; a T5 open circuit at 4 s
    # EngineSensors1 (PLA T1 NL) silent from 102 to 105 s; nothing at all from 108 to 111 s
    kept = [m for m in frames if not (m.arbitration_id == 0x100 and 102.0 <= m.timestamp < 105.0)
            and not 108.0 <= m.timestamp < 111.0]
    bad = kept[30]
    kept[30] = can.Message(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id, is_extended_id=False,
                           data=bytes([bad.data[0] ^ 0xFF]) + bytes(bad.data[1:]))  # a bad CRC
    kept[60:60] = [can.Message(timestamp=kept[60].timestamp, arbitration_id=0x3C5, is_extended_id=False,
                               data=b"\x01", channel="can0")] * 2  # a car's frames
    kept[90:90] = [can.Message(timestamp=kept[90].timestamp - 0.5, arbitration_id=0x7FF, is_extended_id=False,
                               data=b"", channel="can0")]  # half a second back in time
    log = write_log(tmp_path / "rough.log", kept)
    report = tmp_path / "report.json"
    assert main(["replay", str(log), "--output", str(tmp_path / "flags.log"), "--report", str(report)]) == 0
    out = capsys.readouterr().out
    r = json.loads(report.read_text())
    c = r["counters"]
    assert (c["crc_errors"], c["unknown_ids"], c["timestamps_backwards"], c["gaps_skipped"]) == (1, 3, 1, 1)
    lines = out.splitlines()
    assert f"sensor frames accepted: {c['sensor_frames']:,} of {c['frames']:,}; errors: crc 1, counter 1" in lines
    assert "other frames: 3 with unknown IDs (0x3C5 x2, 0x7FF x1)" in lines
    assert ("time: 1 timestamp backwards (each taken at the time before it); 1 silence of over 2 s without any "
            "frame (skipped over)") in lines
    # every signal lost of the report, the channels lost together on one line, in flight time
    lost = r["signal_lost"]
    assert [s["channel"] for s in lost] == ["PLA", "T1", "NL"] + ["PLA", "T1", "NL", "NH", "T25", "P3", "T45", "T5",
                                                                  "P5"]
    first, gap = lost[0], lost[3]
    assert 102.0 < first["start"] < 102.2 and 105.0 < first["end"] < 105.1
    shown = [ln for ln in lines if ln.startswith("signal lost: ")]
    assert shown == [f"signal lost: PLA T1 NL t={first['start'] - 100:.2f}-{first['end'] - 100:.2f} s "
                     f"({first['end'] - first['start']:.2f} s)",
                     f"signal lost: {' '.join(s['channel'] for s in lost[3:])} t={gap['start'] - 100:.2f}-"
                     f"{gap['end'] - 100:.2f} s ({gap['end'] - gap['start']:.2f} s)"], out
    # a confirmed fault: its class and its flight time, as the report's detection
    (det,) = r["detections"]
    assert det["channel"] == "T5" and f"T5       {det['class']:24s} {det['time'] - 100:12.2f}  " in out, out
    assert "probability" not in out


def test_a_clean_log_says_errors_none_and_nothing_more(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = replay(tmp_path, write_log(tmp_path / "clean.log", flight_frames()), capsys)
    assert rc == 0
    assert "sensor frames accepted: 1,800 of 1,800; errors: none" in out.splitlines()
    assert not re.search(r"^(other frames|time|signal lost|confirmed later): ", out, re.M), out


# --- --plot: a picture of the replay -------------------------------------------------------------------------


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's header (its IHDR chunk)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", head
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_plot_draws_the_replay_and_changes_no_flag(tmp_path: Path, emulated_log: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("matplotlib")
    plain, drawn, png = tmp_path / "plain.flags.log", tmp_path / "drawn.flags.log", tmp_path / "pictures" / "r.png"
    assert main(["replay", str(emulated_log), "--output", str(plain)]) == 0
    capsys.readouterr()
    assert main(["replay", str(emulated_log), "--output", str(drawn), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith(f"wrote {png}")
    width, height = png_size(png)
    assert (width, height) == (1100, 1395) and png.stat().st_size > 50_000  # nine rows of readings
    assert drawn.read_text() == plain.read_text()


def test_plot_with_several_logs_or_a_format_it_cannot_write_is_refused_before_the_run(
        tmp_path: Path, emulated_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "fleet.png"
    assert main(["replay", str(emulated_log), str(emulated_log), "--plot", str(png)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("canmon replay: error: --plot is for one log replayed alone; with several logs"), err
    flags = tmp_path / "flags.log"
    (tmp_path / "folder.png").mkdir()
    for bad, rule in ((tmp_path / "r.jpg", "must end in .png, .svg, .pdf"), (tmp_path / "folder.png", "is a folder")):
        assert main(["replay", str(emulated_log), "--output", str(flags), "--plot", str(bad)]) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"canmon replay: error: --plot '{bad}' ") and rule in err, err
    assert not png.exists() and not flags.exists()
