"""canmon.learn.recordings and canmon.learn.screening on real logs made with canmon's emulator.

Every log here is written with canmon's own writers from frames of canmon's emulator (or of its
simulator's flights, encoded by the codec as the emulator encodes them), then damaged the way real
logs are: frames dropped, duplicated or corrupted, unknown IDs, malformed lines, jittered or jumping
timestamps, a message missing, garbage files; or carrying the fault table's faults.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from canmon.bus.codec import DEFAULT_DBC, Codec, e2e_crc
from canmon.bus.logs import open_writer
from canmon.channels import DT, INDEX, NAMES
from canmon.errors import CanmonError, LogFormatError
from canmon.learn.recordings import Recordings, RecordingsError, read_recordings
from canmon.learn.screening import MARGIN_S, MIN_SEGMENT_S, Screened, screen
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario
from canmon.sim.simulation import random_flights, turbofan_flights

START = 100.0  # the emulator's time of sample 0 (jitter never makes a time negative)
N = 6000  # samples of the 60 s runs
ES1, ES2, ES3 = 0x100, 0x101, 0x102
CLEAN = {"seed": 11, "engine": "turbofan", "manoeuvre": {"kind": "steps", "hold_s": [2, 6]}}

Frames = tuple[can.Message, ...]


def _copy(m: can.Message, **change: object) -> can.Message:
    fields: dict[str, object] = {"timestamp": m.timestamp, "arbitration_id": m.arbitration_id, "data": m.data,
                                 "is_extended_id": m.is_extended_id, "is_remote_frame": m.is_remote_frame,
                                 "is_fd": m.is_fd, "channel": m.channel}
    fields.update(change)
    return can.Message(**fields)  # type: ignore[arg-type]


def _write(path: Path, frames: Iterable[can.Message]) -> Path:
    with open_writer(path) as w:
        w.write_messages(frames)
    return path


def _sample(i: int) -> int:
    return i // 3  # the emulator sends EngineSensors1..3 per sample, in this order


def _edit(frames: Frames, keep: Callable[[int, can.Message], can.Message | None]) -> list[can.Message]:
    out = []
    for i, m in enumerate(frames):
        e = keep(i, m)
        if e is not None:
            out.append(e)
    return out


def _with_value(m: can.Message, word: int, raw: bytes) -> can.Message:
    """The frame with one 16-bit signal word replaced, its E2E CRC made good again."""
    data = bytearray(m.data)
    data[2 * word : 2 * word + 2] = raw
    data[0] = e2e_crc(data, m.arbitration_id)
    return _copy(m, data=bytes(data))


def _decode_all(frames: Sequence[can.Message]) -> np.ndarray:
    """The emulator's samples (n, 9) as cantools decodes its frames (the cross-check of the codec)."""
    db = cantools.database.load_file(DEFAULT_DBC)
    out = np.full((len(frames) // 3, len(NAMES)), np.nan)
    for i, m in enumerate(frames):
        for name, v in db.decode_message(m.arbitration_id, bytes(m.data)).items():
            if name in INDEX:
                out[_sample(i), INDEX[name]] = v
    return out


@pytest.fixture(scope="module")
def clean() -> tuple[Frames, np.ndarray, np.ndarray]:
    """60 s of the turbofan's frames from the emulator, the samples they carry, its noise sigmas."""
    emulator = Emulator(parse_scenario(CLEAN), start_time=START)
    frames = tuple(emulator.step(N))
    return frames, _decode_all(frames), emulator.sim.sigma[0].copy()


@pytest.fixture(scope="module")
def clean_log(clean: tuple[Frames, np.ndarray, np.ndarray], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("clean") / "clean.log", clean[0])


def _one(rec: Recordings) -> np.ndarray:
    assert len(rec.segments) == 1, rec.summary()
    return rec.segments[0].values


# --- reading ---------------------------------------------------------------------------------------


def test_a_clean_log_is_one_segment_of_what_the_emulator_sent(clean, clean_log) -> None:
    frames, sent, _ = clean
    rec = read_recordings([clean_log])
    seg = rec.segments[0]
    assert [s.n for s in rec.segments] == [N]
    np.testing.assert_allclose(seg.values, sent, rtol=0, atol=1e-9)
    assert seg.start_time == pytest.approx(START, abs=1e-9)
    assert seg.source == str(clean_log)
    assert rec.present.all() and rec.absent_names == ()
    r = rec.reports[0]
    assert (r.frames, r.accepted, r.lines, r.accounted()) == (3 * N, 3 * N, 3 * N, 3 * N)
    assert r.accepted_by_message == {"EngineSensors1": N, "EngineSensors2": N, "EngineSensors3": N}
    assert (r.crc_errors, r.duplicates, r.counter_gaps, r.unknown_ids, r.malformed) == (0, 0, 0, 0, 0)
    assert (r.segments, r.samples) == (1, N)
    assert r.hours == pytest.approx(N / 360000) and rec.hours == pytest.approx(N / 360000)
    assert r.span_s == pytest.approx((N - 1) * DT)
    assert len(r.sha256) == 64 and r.size_bytes == clean_log.stat().st_size
    text = rec.summary()
    assert "1 segment " in text and str(clean_log) in text and "absent" not in text


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_asc_and_blf_copies_give_the_same_segments(clean, clean_log, tmp_path, suffix) -> None:
    copy = _write(tmp_path / f"clean{suffix}", clean[0])
    a, b = read_recordings([clean_log]), read_recordings([copy])
    np.testing.assert_array_equal(_one(b), _one(a))
    # python-can's ASC and BLF readers give times since the first frame: the same start relative to it
    ra, rb = a.reports[0], b.reports[0]
    assert rb.first_time is not None and ra.first_time is not None
    assert b.segments[0].start_time - rb.first_time == pytest.approx(a.segments[0].start_time - ra.first_time, abs=1e-6)
    assert (rb.format, rb.accepted, rb.accounted()) == (suffix, 3 * N, 3 * N)


def test_lost_frames_split_the_log_and_are_counted(clean, tmp_path) -> None:
    frames, sent, _ = clean
    es2 = [i for i, m in enumerate(frames) if m.arbitration_id == ES2]
    es3 = [i for i, m in enumerate(frames) if m.arbitration_id == ES3]
    dropped = set(es2[3000:3020]) | set(es3[4500:4502])  # 20 frames of one message, 2 of another
    bad = es2[5000]  # and one frame that arrives corrupted: its sample is lost too
    log = _write(tmp_path / "lost.log", _edit(frames, lambda i, m: None if i in dropped else
                                              _copy(m, data=bytes([m.data[0] ^ 1]) + bytes(m.data[1:]))
                                              if i == bad else m))
    rec = read_recordings([log])
    assert [(s.n, round(s.start_time - START, 6)) for s in rec.segments] == [
        (3000, 0.0), (1480, 30.2), (498, 45.02), (999, 50.01)]
    for s in rec.segments:
        first = round((s.start_time - START) / DT)
        np.testing.assert_array_equal(s.values, sent[first : first + s.n])
    r = rec.reports[0]
    assert (r.counter_gaps, r.lost_samples, r.crc_errors) == (3, 23, 1)
    assert r.accepted == 3 * N - 23 and r.accounted() == r.frames
    assert "3 counter gaps (23 samples lost)" in r.describe()


def test_duplicates_bad_crc_unknown_ids_and_malformed_lines_lose_no_good_sample(clean, tmp_path) -> None:
    frames, sent, _ = clean
    out = []
    for i, m in enumerate(frames):
        out.append(m)
        if i % 97 == 0:
            out.append(m)  # sent twice
        if i % 101 == 0:
            out.append(_copy(m, data=bytes(m.data[:3]) + bytes([m.data[3] ^ 0x10]) + bytes(m.data[4:])))
        if i % 500 == 0:
            out.append(_copy(m, arbitration_id=0x555, data=b"\x01\x02\x03\x04\x05\x06\x07\x08"))
        if i == 7000:
            out.append(_copy(m, arbitration_id=0x18FEF100, is_extended_id=True))
            out.append(_copy(m, data=bytes(m.data[:6])))  # too short
    log = _write(tmp_path / "noisy.log", out)
    lines = log.read_text().splitlines()
    lines[100:100] = ["(100.5) can0 10Z#00"]
    lines[5000:5000] = ["(100.6) can0 101#zz"]
    log.write_text("\n".join(lines) + "\n")
    rec = read_recordings([log])
    np.testing.assert_array_equal(_one(rec), sent)
    r = rec.reports[0]
    dup, crc, unknown = len(range(0, 3 * N, 97)), len(range(0, 3 * N, 101)), len(range(0, 3 * N, 500))
    assert (r.duplicates, r.crc_errors, r.unknown_ids, r.dlc_errors, r.other_frames) == (dup, crc, unknown, 1, 1)
    assert r.unknown_id_set == {0x555}
    assert r.malformed == 2 and [b.line_number for b in r.malformed_lines] == [101, 5001]
    assert r.accepted == 3 * N and r.frames == len(out) and r.accounted() == r.frames
    assert r.counter_gaps == 0
    text = r.describe()
    assert f"{dup} duplicates" in text and f"{crc} with a bad CRC" in text and "0x555" in text
    assert "2 malformed lines" in text and "1 with a wrong DLC" in text
    d = json.loads(json.dumps(r.to_dict()))
    assert d["unknown_id_set"] == [0x555] and d["malformed_lines"][0]["line"] == 101 and d["frames"] == len(out)


def test_jittered_timestamps_still_align(clean, tmp_path) -> None:
    frames, sent, _ = clean
    rng = np.random.default_rng(5)
    jitter = rng.uniform(-0.003, 0.003, len(frames))
    log = _write(tmp_path / "jitter.log", [_copy(m, timestamp=m.timestamp + j) for m, j in zip(frames, jitter)])
    rec = read_recordings([log])
    np.testing.assert_array_equal(_one(rec), sent)
    assert rec.segments[0].start_time == pytest.approx(START, abs=1e-3)
    r = rec.reports[0]
    assert r.timestamps_backwards > 0  # the cycle's three frames out of order: counted, harmless
    assert (r.counter_gaps, r.duplicates, r.counter_restarts, r.clock_jumps) == (0, 0, 0, 0)


def test_staggered_messages_and_a_drifting_logger_clock_still_align(clean, tmp_path) -> None:
    frames, sent, _ = clean
    # an ECU that spreads its frames over the cycle (EngineSensors2 3.3 ms, EngineSensors3 6.6 ms after
    # EngineSensors1), a logger clock 300 ppm fast with +-2 ms of jitter, EngineSensors1 only from 5 s on
    lead = {ES1: 0.0, ES2: 0.0033, ES3: 0.0066}
    rng = np.random.default_rng(8)
    out = [_copy(m, timestamp=START + (m.timestamp - START + lead[m.arbitration_id]) * (1 + 300e-6)
                 + rng.uniform(-0.002, 0.002)) for i, m in enumerate(frames)
           if m.arbitration_id != ES1 or _sample(i) >= 500]
    out.sort(key=lambda m: m.timestamp)
    rec = read_recordings([_write(tmp_path / "staggered.log", out)])
    np.testing.assert_array_equal(_one(rec), sent[500:])
    assert rec.segments[0].start_time == pytest.approx(START + 5.0 * (1 + 300e-6), abs=1e-3)
    assert rec.reports[0].counter_gaps == 0


def test_a_message_never_sent_makes_its_channels_absent(clean, tmp_path) -> None:
    frames, sent, _ = clean
    log = _write(tmp_path / "no3.log", [m for m in frames if m.arbitration_id != ES3])
    rec = read_recordings([log])
    values = _one(rec)
    assert rec.absent_names == ("T45", "T5", "P5")
    assert rec.present.tolist() == [True] * 6 + [False] * 3
    np.testing.assert_array_equal(values[:, :6], sent[:, :6])
    assert np.isnan(values[:, 6:]).all()
    assert "absent: T45 T5 P5" in rec.summary()


def test_a_signal_that_never_decodes_is_absent(clean, tmp_path) -> None:
    frames, sent, _ = clean
    # P5 sent as 0xFFFF ("not available", beyond its range) in every frame, the CRC good
    log = _write(tmp_path / "sna.log", [_with_value(m, 3, b"\xff\xff") if m.arbitration_id == ES3 else m
                                         for m in frames])
    rec = read_recordings([log])
    assert rec.absent_names == ("P5",)
    np.testing.assert_array_equal(_one(rec)[:, :8], sent[:, :8])
    r = rec.reports[0]
    assert r.range_errors == N and r.out_of_range["P5"] == N and r.accepted == 3 * N


def test_a_file_missing_a_message_others_have_gives_nothing_and_says_so(clean, clean_log, tmp_path) -> None:
    log = _write(tmp_path / "no3.log", [m for m in clean[0] if m.arbitration_id != ES3])
    rec = read_recordings([clean_log, log])
    assert rec.present.all() and len(rec.segments) == 1
    r = rec.reports[1]
    assert r.missing == ("T45", "T5", "P5") and r.samples == 0
    assert "never has T45, T5, P5" in r.describe()


def test_clock_jumps_and_counter_restarts_end_segments(clean, tmp_path) -> None:
    frames, sent, _ = clean
    # the logger's clock steps back 10 s at sample 3000
    back = _write(tmp_path / "back.log", [_copy(m, timestamp=m.timestamp - 10.0) if _sample(i) >= 3000 else m
                                          for i, m in enumerate(frames)])
    rec = read_recordings([back])
    assert [(s.n, round(s.start_time - START, 6)) for s in rec.segments] == [(3000, 0.0), (3000, 20.0)]
    np.testing.assert_array_equal(rec.segments[1].values, sent[3000:])
    assert rec.reports[0].clock_jumps == 1
    # the ECU restarts: silent for 0.5 s, then its counters start again from 0
    def restart(i: int, m: can.Message) -> can.Message | None:
        k = _sample(i)
        if k < 3000:
            return m
        if k < 3050:
            return None
        data = bytearray(m.data)
        data[1] = (data[1] & 0xF0) | ((k - 3050) % 16)
        data[0] = e2e_crc(data, m.arbitration_id)
        return _copy(m, data=bytes(data))
    rec = read_recordings([_write(tmp_path / "restart.log", _edit(frames, restart))])
    assert [(s.n, round(s.start_time - START, 6)) for s in rec.segments] == [(3000, 0.0), (2950, 30.5)]
    np.testing.assert_array_equal(rec.segments[1].values, sent[3050:])
    assert rec.reports[0].counter_restarts == 3  # one per message


def test_a_garbage_file_beside_a_good_one_is_reported(clean, clean_log, tmp_path) -> None:
    text = tmp_path / "notes.log"
    text.write_text("this is not a CAN log\n" * 50 + "(1.0) can0 12#zz\n")
    blf = tmp_path / "broken.blf"
    blf.write_bytes(b"\x00\x01garbage" * 100)
    rec = read_recordings([text, clean_log, blf])
    np.testing.assert_array_equal(_one(rec), clean[1])
    r_text, _, r_blf = rec.reports
    assert (r_text.lines, r_text.frames, r_text.malformed, r_text.samples) == (51, 0, 1, 0)
    assert r_blf.error is not None and "broken.blf" in r_blf.error and r_blf.samples == 0
    summary = rec.summary()
    assert f"{text}: nothing usable" in summary and f"{blf}: nothing usable" in summary


def test_only_garbage_is_an_error_naming_each_file(tmp_path) -> None:
    text = tmp_path / "notes.log"
    text.write_text("hello\n(1.0) can0 12#zz\n")
    other = _write(tmp_path / "other.log", [can.Message(timestamp=1.0 + i * DT, arbitration_id=0x321,
                                                        data=bytes(8), is_extended_id=False) for i in range(20)])
    with pytest.raises(RecordingsError) as e:
        read_recordings([text, other])
    msg = str(e.value)
    assert isinstance(e.value, CanmonError)
    assert str(text) in msg and "2 lines" in msg and "ID '12'" in msg
    assert str(other) in msg and "20 unknown IDs" in msg and "0x321" in msg


def test_bad_paths_fail_before_anything_is_read(clean_log, tmp_path) -> None:
    with pytest.raises(LogFormatError, match="nowhere.log"):
        read_recordings([clean_log, tmp_path / "nowhere.log"])
    with pytest.raises(LogFormatError, match="unknown format '.txt'"):
        read_recordings([tmp_path / "a.txt"])
    with pytest.raises(RecordingsError, match="no recordings"):
        read_recordings([])


def test_the_same_file_twice_is_read_once(clean_log, tmp_path) -> None:
    twin = tmp_path / "twin.log"
    twin.write_bytes(clean_log.read_bytes())
    calls: list[tuple[str, int]] = []
    rec = read_recordings([clean_log, twin], codec=Codec(), progress=lambda p, n: calls.append((p, n)))
    assert len(rec.segments) == 1 and rec.reports[1].duplicate_of == str(clean_log)
    assert calls and calls[-1] == (str(clean_log), 3 * N)
    assert "the same file as" in rec.reports[1].describe()


# --- screening -------------------------------------------------------------------------------------

FAULTY = {**CLEAN, "seed": 5, "faults": [
    {"channel": "NL", "class": "spike", "start_s": 24.0, "pulses": [[0.0, 2, 0.2], [0.2, 1, -0.15], [0.4, 3, 0.25]]},
    {"channel": "T45", "class": "bias", "start_s": 32.0, "duration_s": 10.0, "magnitude": 0.1},
    {"channel": "T25", "class": "short_circuit", "start_s": 52.0, "duration_s": 4.0, "level": 0.02},
]}
FROZEN = (8.0, 16.0)  # P3 written with one value in this stretch
# (channel, kind, start, end) of each fault, seconds of the run
EXPECTED = [("P3", "stuck", *FROZEN), ("NL", "spike", 24.0, 24.43), ("T45", "step", 32.0, 42.0),
            ("T25", "rail", 52.0, 56.0)]


@pytest.fixture(scope="module")
def faulty(tmp_path_factory: pytest.TempPathFactory) -> tuple[Recordings, Screened]:
    frames = Emulator(parse_scenario(FAULTY), start_time=START).step(N)
    a, b = (round(t / DT) for t in FROZEN)
    frozen = next(m for i, m in enumerate(frames) if m.arbitration_id == ES2 and _sample(i) == a)
    frames = _edit(tuple(frames), lambda i, m: _with_value(m, 3, bytes(frozen.data[6:8]))
                   if m.arbitration_id == ES2 and a <= _sample(i) < b else m)
    rec = read_recordings([_write(tmp_path_factory.mktemp("faulty") / "faulty.log", frames)])
    return rec, screen(rec)


def test_screening_finds_each_fault_on_its_channel_and_time(faulty) -> None:
    _, sc = faulty
    found = sorted((f.channel, f.kind, f.start_time - START, f.end_time - START) for f in sc.findings)
    assert [(c, k) for c, k, _, _ in found] == sorted((c, k) for c, k, _, _ in EXPECTED), sc.report()
    for (c, k, a, b), (_, _, a2, b2) in zip(found, sorted(EXPECTED), strict=True):
        assert abs(a - a2) < 1.0 and abs(b - b2) < 1.0, (c, k, a, b)
    why = {f.channel: f.why for f in sc.findings}
    assert re.match(r"P3 (unchanged|within \S+ kPa) for 8\.0 s where its noise elsewhere is \S+ kPa$", why["P3"])
    assert "3 pulses" in why["NL"] and "stepped back after 10.00 s" in why["T45"]
    assert "low rail" in why["T25"] and "short circuit" in why["T25"]


def test_screening_cuts_the_faults_out_and_keeps_the_rest(faulty) -> None:
    rec, sc = faulty
    t = START + np.arange(N) * DT
    bad = np.zeros(N, bool)
    for _, _, a, b in EXPECTED:
        bad |= (t >= START + a) & (t < START + b)
    kept = np.zeros(N, bool)
    for s in sc.segments:
        i = round((s.start_time - START) / DT)
        np.testing.assert_array_equal(s.values, rec.segments[0].values[i : i + s.n])
        assert s.duration_s >= MIN_SEGMENT_S
        kept[i : i + s.n] = True
    assert not (kept & bad).any()
    # everything further than the margin (and a second for the detectors' edges) from a fault is kept
    near = np.zeros(N, bool)
    for _, _, a, b in EXPECTED:
        near |= (t >= START + a - MARGIN_S - 1.0) & (t < START + b + MARGIN_S + 1.0)
    assert kept[~near].all()
    assert sc.hours + sc.excluded_hours == pytest.approx(rec.hours)
    assert {e.reason for e in sc.excluded} >= {"P3 stuck", "NL spike", "T45 step", "T25 rail"}
    assert "4 findings" in sc.report()


def test_a_sensor_stuck_for_most_of_a_file_is_one_finding(clean, tmp_path) -> None:
    frames = clean[0]
    frozen = next(m for i, m in enumerate(frames) if m.arbitration_id == ES2 and _sample(i) == 500)
    log = _write(tmp_path / "stuck.log", _edit(frames, lambda i, m: _with_value(m, 3, bytes(frozen.data[6:8]))
                                               if m.arbitration_id == ES2 and 500 <= _sample(i) < 5500 else m))
    sc = screen(read_recordings([log]))
    assert [(f.channel, f.kind) for f in sc.findings] == [("P3", "stuck")], sc.report()
    assert sc.findings[0].start_time - START == pytest.approx(5.0, abs=0.05)
    assert sc.findings[0].end_time - START == pytest.approx(55.0, abs=0.05)
    # its noise, for the rules, is that of the 10 s it lives, not pulled down by the 50 s it is stuck
    assert sc.noise_sigma[INDEX["P3"]] == pytest.approx(clean[2][INDEX["P3"]], rel=0.2)


def test_a_lever_step_the_engine_answers_is_no_finding_and_a_lever_offset_is(tmp_path) -> None:
    # the turboshaft, holding its lever 16-20 s between steps; its PLA written as a resolver that
    # follows the pilot's lever at once (the lever's own steps, within 10 ms, and noise)
    scenario = parse_scenario({"seed": 4, "manoeuvre": {"kind": "steps", "hold_s": [16, 20]}})
    emulator = Emulator(scenario, start_time=START)
    frames = emulator.step(N)
    lever = scenario.make_manoeuvre(scenario.seed).pla(np.arange(N) * DT)
    pla = lever + np.random.default_rng(3).standard_normal(N) * emulator.sim.sigma[0, INDEX["PLA"]]
    # ... then with an offset of 20 deg for 4 s, from 10 s into a hold (the engine settled, the pilot
    # still: no answer of the engine's within LEVER_ANSWER_S of either step)
    moves = np.flatnonzero(np.diff(lever))
    start = int(moves[np.diff(moves, append=N) > 1600][0]) + 1  # the first hold of 16 s or more
    on, off = start + 1000, start + 1400
    biased = pla.copy()
    biased[on:off] += 20.0 if lever[on] < 60.0 else -20.0
    for values, expect in ((pla, []), (biased, [("PLA", "step", on * DT, off * DT)])):
        raw = np.rint(values / 0.002).astype("<u2")
        log = _write(tmp_path / "lever.log", [_with_value(m, 1, raw[_sample(i)].tobytes()) if m.arbitration_id == ES1
                                              else m for i, m in enumerate(frames)])
        sc = screen(read_recordings([log]))
        found = [(f.channel, f.kind, f.start_time - START, f.end_time - START) for f in sc.findings]
        assert [f[:2] for f in found] == [e[:2] for e in expect], sc.report()
        for f, e in zip(found, expect, strict=True):
            assert f[2] == pytest.approx(e[2], abs=0.02) and f[3] == pytest.approx(e[3], abs=0.02)


def test_a_clean_log_has_no_finding_and_its_noise_is_the_emulators(clean, clean_log) -> None:
    sc = screen(read_recordings([clean_log]))
    assert sc.findings == [] and sc.excluded == [] and sc.notes == []
    assert sc.hours == pytest.approx(N / 360000)
    sigma = clean[2]
    got = np.array([s.noise_sigma for s in sc.stats])
    assert np.all(np.abs(got / sigma - 1) < 0.2), got / sigma
    for st, x in zip(sc.stats, clean[1].T):
        assert st.present and st.samples == N
        assert st.noise_sigma_per_segment == [pytest.approx(st.noise_sigma)]
        assert st.minimum == x.min() and st.maximum == x.max() and st.p001 <= st.p50 <= st.p999
        assert st.rate_10ms == pytest.approx(np.percentile(np.abs(np.diff(x)), 99.9))
        assert st.rate_1s == pytest.approx(np.percentile(np.abs(x[100:] - x[:-100]), 99.9))
    d = json.loads(json.dumps(sc.stats_dict()))
    assert set(d) == set(NAMES) and d["P3"]["unit"] == "kPa" and d["P3"]["resolution"] == 0.05


def test_stats_of_an_absent_channel_are_none_in_json(clean, tmp_path) -> None:
    log = _write(tmp_path / "no3.log", [m for m in clean[0] if m.arbitration_id != ES3])
    sc = screen(read_recordings([log]))
    d = sc.stats_dict()
    assert d["T5"]["present"] is False and d["T5"]["noise_sigma"] is None and d["T5"]["samples"] == 0
    json.dumps(d, allow_nan=False)


def test_a_channel_that_never_changes_is_noted(clean, tmp_path) -> None:
    log = _write(tmp_path / "const.log", [_with_value(m, 3, b"\x10\x27") if m.arbitration_id == ES3 else m
                                          for m in clean[0]])  # P5 = 20 + 10000 * 0.005 = 70 kPa always
    sc = screen(read_recordings([log]))
    assert sc.findings == [] and sc.stats[INDEX["P5"]].noise_sigma == 0.0
    assert sc.notes == ["P5 is 70.0 kPa in every sample of every recording: a sensor not fitted, or stuck "
                        "throughout; nothing can be learnt of it"]


def _flight_log(path: Path, reading: np.ndarray, codec: Codec) -> Path:
    """A flight's readings as the emulator sends them (the codec's frames, 10 ms apart)."""
    ids, data = codec.encode_sensor_batch(reading, 0)
    ts = START + np.repeat(np.arange(len(reading)), 3) * DT
    return _write(path, (can.Message(timestamp=t, arbitration_id=i, data=bytes(d), is_extended_id=False)
                         for t, i, d in zip(ts.tolist(), ids.tolist(), data)))


@pytest.mark.parametrize("engine", ["turbofan", "turboshaft"])
def test_no_false_finding_in_ten_minutes_of_aggressive_flight(engine, tmp_path) -> None:
    # 10 minutes of each engine: four flights of 150 s (altitude, Mach, noise and a lever of steps,
    # ramps or random levels drawn per flight, holds of 1-8 s), as four recordings screened together
    flights = turbofan_flights if engine == "turbofan" else random_flights
    readings, sigma = flights([21, 22, 23, 24], 150.0, 3)
    codec = Codec()
    paths = [_flight_log(tmp_path / f"{engine}{k}.log", r, codec) for k, r in enumerate(readings)]
    sc = screen(read_recordings(paths, codec=codec))
    assert sc.findings == [], sc.report()
    assert sc.hours == pytest.approx(600.0 / 3600.0) and len(sc.segments) == 4
    for k, (path, s) in enumerate(zip(paths, sigma)):
        got = np.array([st.noise_sigma_per_segment[k] for st in sc.stats])
        assert np.all(np.abs(got / s - 1) < 0.2), got / s
        assert np.all(np.abs(sc.rule_sigma[str(path)] / s - 1) < 0.2), sc.rule_sigma[str(path)] / s
