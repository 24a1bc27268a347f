"""canmon.bus.logs: the candump reader against python-can, round trips of every format, bad input, writers."""

from __future__ import annotations

import gzip
import io
import random
import shutil
from pathlib import Path

import can
import numpy as np
import pytest
from conftest import candump_screen_lines
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from canmon.bus import logs
from canmon.bus.logs import BadLine, FrameBatch, iter_candump_batches, open_log, open_writer, read_log
from canmon.bus.logs.candump import _iter_chunks
from canmon.errors import CanmonError, LogFormatError

FILES = Path(__file__).parent / "files" / "logs"
T0 = 1_700_000_000.0


def random_messages(n: int, seed: int = 0, fd: bool = True, remote: bool = True) -> list[can.Message]:
    """Frames of every kind python-can's candump writer can express, timestamps on whole microseconds."""
    rng = random.Random(seed)
    msgs = []
    for i in range(n):
        ext = rng.random() < 0.3
        kw = dict(
            timestamp=round(T0 + i * 0.001 + rng.randrange(1000) * 1e-6, 6),
            arbitration_id=rng.randrange(1 << 29) if ext else rng.randrange(1 << 11),
            is_extended_id=ext,
            channel=rng.choice(["can0", "vcan1"]),
            is_rx=rng.random() < 0.7,
        )
        kind = rng.random()
        if remote and kind < 0.05:
            msgs.append(can.Message(is_remote_frame=True, **kw))
        elif fd and kind < 0.15:
            n_bytes = rng.choice([0, 1, 8, 12, 16, 24, 48, 64])
            msgs.append(
                can.Message(
                    is_fd=True, bitrate_switch=rng.random() < 0.5, error_state_indicator=rng.random() < 0.5,
                    data=rng.randbytes(n_bytes), **kw,
                )
            )  # fmt: skip
        else:
            msgs.append(can.Message(data=rng.randbytes(rng.randrange(9)), **kw))
    return msgs


def uniform_messages(n: int) -> list[can.Message]:
    """Same-layout classic frames: the numpy path's common case."""
    return [
        can.Message(
            timestamp=T0 + i * 0.01, arbitration_id=0x0C1 + i % 3, is_extended_id=False, channel="can0",
            data=bytes([i % 256, (i >> 8) % 256, 1, 2, 3, 4, 5, 6]),
        )
        for i in range(n)
    ]  # fmt: skip


def write(path: Path, msgs: list[can.Message]) -> Path:
    with can.Logger(path) as writer:
        for msg in msgs:
            writer.on_message_received(msg)
    return path


def payloads(batch: FrameBatch) -> list[bytes]:
    return [bytes(row[:k]) for row, k in zip(batch.data, batch.dlc, strict=True)]


def same_batches(a: FrameBatch, b: FrameBatch, accounting: bool = True) -> None:
    for name in ("timestamp", "arbitration_id", *FrameBatch._FLAGS, "dlc", "line_number"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert payloads(a) == payloads(b)
    assert a.channel.tolist() == b.channel.tolist()
    if accounting:
        assert a.malformed == b.malformed
        assert (a.skipped, a.lines) == (b.skipped, b.lines)


# --- candump reader vs python-can -----------------------------------------------------------------------


def test_candump_agrees_with_python_can(tmp_path: Path) -> None:
    msgs = random_messages(1500) + uniform_messages(1500)
    msgs += [can.Message(timestamp=T0 + 10, is_error_frame=True, channel="can0")]
    path = write(tmp_path / "frames.log", msgs)
    result = read_log(path, chunk_lines=1000)
    assert result.stats.frames == len(msgs) and result.stats.malformed_count == 0
    ours = result.frames.to_messages()
    theirs = list(can.LogReader(path))
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs, strict=True):
        assert a.timestamp == b.timestamp  # the same float64, not just within 1 us
        assert a.is_error_frame == b.is_error_frame
        if a.is_error_frame:
            continue  # python-can drops an error frame's class bits, data and channel
        assert a.equals(b, timestamp_delta=0), (a, b)
    # and exact to the microsecond of the text
    text_us = [int(line[1:].split(")")[0].replace(".", "")) for line in path.read_text().splitlines()]
    assert np.round(result.frames.timestamp * 1e6).astype(np.int64).tolist() == text_us


def test_numpy_path_matches_line_parser(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.log", random_messages(800, seed=3) + uniform_messages(800))
    data = path.read_bytes() + (FILES / "quirks.log").read_bytes() + (FILES / "garbage.log").read_bytes()
    fast = FrameBatch.concatenate(list(_iter_chunks(io.BytesIO(data), 500)))
    slow = FrameBatch.concatenate(list(_iter_chunks(io.BytesIO(data), 500, fast=False)))
    same_batches(fast, slow)


def test_reads_a_binary_stream_too() -> None:
    data = (FILES / "quirks.log").read_bytes()
    batches = list(iter_candump_batches(io.BytesIO(data), chunk_lines=4))
    assert [b.lines for b in batches] == [4, 4, 4, 3]
    same_batches(FrameBatch.concatenate(batches), read_log(FILES / "quirks.log").frames)
    with pytest.raises(CanmonError, match="chunk_lines"):
        iter_candump_batches(io.BytesIO(data), chunk_lines=0)


def test_crlf_lines(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.log", uniform_messages(50))
    crlf = tmp_path / "crlf.log"
    crlf.write_bytes(path.read_bytes().replace(b"\n", b"\r\n"))
    same_batches(read_log(crlf).frames, read_log(path).frames)


# --- every format --------------------------------------------------------------------------------------

FORMATS = [".log", ".log.gz", ".asc", ".asc.gz", ".blf", ".csv", ".csv.gz", ".trc", ".trc.gz", ".db"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip_every_format(tmp_path: Path, suffix: str) -> None:
    msgs = random_messages(300, seed=1, fd=suffix in (".log", ".log.gz", ".asc", ".asc.gz", ".blf"))
    if suffix.startswith(".asc"):  # python-can's ASC reader takes an empty CAN FD frame for a remote one
        msgs = [m for m in msgs if not (m.is_fd and not m.data)]
    if suffix.startswith(".trc"):  # python-can's TRC writer drops remote frames
        msgs = [m for m in msgs if not m.is_remote_frame]
    path = write(tmp_path / f"frames{suffix}", msgs)
    with open_log(path, chunk_lines=128) as log:
        batches = list(log)
    frames = FrameBatch.concatenate(batches)
    assert len(batches) == 3 and log.stats.frames == len(msgs) and log.stats.malformed_count == 0
    assert frames.arbitration_id.tolist() == [m.arbitration_id for m in msgs]
    assert frames.is_extended.tolist() == [m.is_extended_id for m in msgs]
    assert frames.is_remote.tolist() == [m.is_remote_frame for m in msgs]
    assert payloads(frames) == [b"" if m.is_remote_frame else bytes(m.data) for m in msgs]
    want = np.array([m.timestamp for m in msgs])
    got = frames.timestamp
    if suffix.startswith(".asc"):  # ASC stores times relative to the first frame
        want, got = want - want[0], got - got[0]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)


def test_blf_gz_is_read(tmp_path: Path) -> None:
    msgs = random_messages(50, seed=2)
    path = write(tmp_path / "frames.blf", msgs)
    with path.open("rb") as src, gzip.open(tmp_path / "frames.blf.gz", "wb") as dst:
        shutil.copyfileobj(src, dst)
    same_batches(read_log(tmp_path / "frames.blf.gz").frames, read_log(path).frames)


def test_from_messages_to_messages_round_trip() -> None:
    msgs = random_messages(200, seed=4)
    back = FrameBatch.from_messages(msgs).to_messages()
    assert all(a.equals(b, timestamp_delta=0) for a, b in zip(back, msgs, strict=True))


# --- candump quirks and bad lines ------------------------------------------------------------------------


def test_candump_quirks_can_utils_accepts() -> None:
    result = read_log(FILES / "quirks.log")
    f, stats = result.frames, result.stats
    assert (stats.lines, stats.frames, stats.skipped, stats.malformed_count) == (15, 11, 4, 0)
    assert f.line_number.tolist() == [2, 3, 5, 6, 7, 8, 9, 10, 11, 12, 15]
    assert f.arbitration_id.tolist() == [
        0x123, 0x123, 0x12345678, 0x12345678, 0x123, 0x321, 0x321, 0x1ABCDEF0, 0x004, 0x123, 0x7FF,
    ]  # fmt: skip
    assert payloads(f)[:3] == [b"\x11\x22\x33", bytes.fromhex("1122334455667788"), b"\xaa\xbb"]
    assert f.is_fd.tolist() == [False, False, True, True, True, False, False, False, False, False, False]
    assert f.bitrate_switch[2:5].tolist() == [True, False, True]
    assert f.error_state_indicator[2:5].tolist() == [False, True, True]
    assert payloads(f)[4] == bytes.fromhex("112233445566778899AABBCC") and f.width == 12
    assert f.is_remote.tolist() == [False] * 5 + [True, True, True] + [False] * 3
    assert f.dlc[5:8].tolist() == [0, 5, 0]
    assert f.is_error.tolist() == [False] * 8 + [True, False, False]
    assert f.is_extended.tolist() == [False, False, True, True, False, False, False, True, False, True, False]
    assert payloads(f)[9] == b"" and f.is_rx.tolist() == [True] * 10 + [False]
    assert f.channel.tolist() == ["can0"] * 10 + ["vcan1"]
    assert f.timestamp.tolist() == [float(f"1700000000.{k:06d}") for k in range(1, 12)]


def test_garbage_between_good_lines() -> None:
    result = read_log(FILES / "garbage.log")
    assert result.frames.line_number.tolist() == [1, 3, 5, 11, 13, 17]
    assert payloads(result.frames) == [b"\x01", b"\x02", b"\x03\x03", b"\x07", b"\x08", b"\x09"]
    bad = {b.line_number: b.reason for b in result.stats.malformed}
    assert sorted(bad) == [2, 4, 6, 7, 8, 9, 10, 12, 14, 15, 16, 18]
    assert "bad hex digit" in bad[2] and "odd number of hex digits" in bad[4]
    assert "9 data bytes (max 8)" in bad[6] and "65 data bytes (max 64)" in bad[7]
    assert "does not start with '('" in bad[8] and "timestamp" in bad[9]
    assert "0x800" in bad[10] and "3 (standard) or 8 (extended)" in bad[12]
    assert "truncated" in bad[18]
    assert result.stats.lines == 18 and result.stats.skipped == 0
    assert all(len(b.text) <= logs.TEXT_LIMIT for b in result.stats.malformed)


def test_binary_junk_and_long_lines_are_malformed(tmp_path: Path) -> None:
    good = b"(1700000000.000001) can0 100#01\n"
    path = tmp_path / "junk.log"
    path.write_bytes(good + b"\x00\xff\xfe junk\n" + b"(" + b"9" * 5000 + b"\n" + good)
    result = read_log(path)
    assert result.frames.line_number.tolist() == [1, 4]
    assert [b.line_number for b in result.stats.malformed] == [2, 3]
    assert len(result.stats.malformed[1].text) == logs.TEXT_LIMIT


def test_truncated_gzip_keeps_frames_before_the_cut(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.log.gz", uniform_messages(20000))
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    result = read_log(cut)
    assert 5000 < result.stats.frames < 20000
    assert "truncated" in result.stats.malformed[-1].reason
    same_batches(result.frames, read_log(path).frames._take(np.arange(result.stats.frames)), accounting=False)


@pytest.mark.parametrize("chunk_lines", [1, 2, 3, 7, 64])
def test_chunk_boundaries_change_nothing(tmp_path: Path, chunk_lines: int) -> None:
    path = tmp_path / "mixed.log"
    body = write(tmp_path / "frames.log", uniform_messages(100)).read_bytes()
    path.write_bytes(body + (FILES / "quirks.log").read_bytes() + body + (FILES / "garbage.log").read_bytes())
    whole = list(iter_candump_batches(path, chunk_lines=10_000))
    assert len(whole) == 1
    parts = list(iter_candump_batches(path, chunk_lines=chunk_lines))
    assert all(b.lines == chunk_lines for b in parts[:-1])
    same_batches(FrameBatch.concatenate(parts), whole[0])


# --- python-can readers that raise ---------------------------------------------------------------------


def test_asc_reader_goes_on_after_bad_lines() -> None:
    path = FILES / "bad_lines.asc"
    with can.ASCReader(path) as reader, pytest.raises(ValueError):
        list(reader)  # python-can stops at the first bad line
    result = read_log(path)
    assert result.frames.line_number.tolist() == [7, 9, 12]
    assert result.frames.arbitration_id.tolist() == [0x123, 0x124, 0x18EBFF00]
    assert [b.line_number for b in result.stats.malformed] == [8, 10, 11]
    assert "1G3" in result.stats.malformed[0].text
    assert result.stats.lines == 13


def test_csv_reader_bad_line(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.csv", uniform_messages(10))
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(4, "not,a,frame\n")
    path.write_text("".join(lines))
    result = read_log(path)
    assert result.stats.frames == 10
    assert [b.line_number for b in result.stats.malformed] == [5]


def test_truncated_blf_keeps_frames(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.blf", uniform_messages(5000))
    cut = tmp_path / "cut.blf"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    result = read_log(cut)
    assert 1000 < result.stats.frames < 5000
    np.testing.assert_array_equal(
        result.frames.arbitration_id, read_log(path).frames.arbitration_id[: result.stats.frames]
    )


# --- errors ---------------------------------------------------------------------------------------------


def test_unknown_suffix_is_one_line_naming_it(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match=r"'\.txt'.*\.log, \.asc") as info:
        open_log(tmp_path / "frames.txt")
    assert "\n" not in str(info.value)
    with pytest.raises(LogFormatError, match="no suffix"):
        open_log(tmp_path / "frames")
    with pytest.raises(LogFormatError, match=r"'\.txt'"):
        open_writer(tmp_path / "frames.txt")


@pytest.mark.parametrize(
    "name", ["missing.log", "missing.asc", "missing.blf", "missing.log.gz", "missing.db"]
)
def test_missing_file_names_the_path(tmp_path: Path, name: str) -> None:
    with pytest.raises(LogFormatError, match=name):
        open_log(tmp_path / name)
    assert not (tmp_path / name).exists()


def test_unreadable_files(tmp_path: Path) -> None:
    (tmp_path / "dir.log").mkdir()
    with pytest.raises(LogFormatError, match="dir.log"):
        open_log(tmp_path / "dir.log")
    (tmp_path / "plain.log.gz").write_text("(1.000000) can0 123#11\n")
    with pytest.raises(LogFormatError, match="not gzip"):
        open_log(tmp_path / "plain.log.gz")
    (tmp_path / "bad.blf").write_bytes(b"NOTALOGG" * 40)
    with pytest.raises(LogFormatError, match="bad.blf"):
        open_log(tmp_path / "bad.blf")


def test_log_is_read_once_and_closes(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.log", uniform_messages(10))
    log = open_log(path)
    assert len(list(log.messages())) == 10
    with pytest.raises(CanmonError, match="already read"):
        list(log)
    log.close()
    log.close()


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".blf", ".trc"])
def test_bytes_read_go_up_to_the_files_size_on_disk(tmp_path: Path, suffix: str) -> None:
    # what the progress bar of a replay shows (canmon replay on a terminal)
    path = write(tmp_path / f"frames{suffix}", uniform_messages(20500))  # the last batch ends at the end
    size = path.stat().st_size
    with open_log(path, chunk_lines=2000) as log:
        done, total = log.bytes_read()
        assert total == size and 0 <= done < size  # a header may be read already
        seen = []
        for _ in log:
            done, total = log.bytes_read()
            assert total == size
            seen.append(done)
    assert seen == sorted(seen) and seen[0] < size and seen[-1] == size, seen
    assert log.bytes_read() == (size, size)  # closed: the last read


def test_bytes_read_are_not_known_where_python_can_opens_the_file(tmp_path: Path) -> None:
    path = write(tmp_path / "frames.db", uniform_messages(100))
    with open_log(path) as log:
        assert log.bytes_read() is None


# --- writers --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".asc", ".blf", ".csv", ".trc"])
def test_open_writer_round_trip(tmp_path: Path, suffix: str) -> None:
    batch = FrameBatch.from_messages(uniform_messages(40))
    path = tmp_path / f"out{suffix}"
    with open_writer(path) as writer:
        assert writer.write_batch(batch) == 40
    assert writer.closed
    writer.close()  # idempotent
    with pytest.raises(CanmonError, match="closed"):
        writer.write(can.Message())
    back = read_log(path).frames
    assert back.arbitration_id.tolist() == batch.arbitration_id.tolist()
    assert payloads(back) == payloads(batch)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("count", [3, 5000])
def test_disk_full_is_a_canmon_error(tmp_path: Path, count: int) -> None:
    path = tmp_path / "full.log"
    path.symlink_to("/dev/full")
    with pytest.raises(CanmonError, match=r"full\.log.*No space left"):
        with open_writer(path) as writer:
            writer.write_messages(uniform_messages(count))


def test_writer_in_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(CanmonError, match="nowhere"):
        open_writer(tmp_path / "nowhere" / "out.log")


# --- property: nothing raises, every line is accounted for ----------------------------------------------

GOOD_LINES = [
    "(1700000000.000001) can0 123#1122334455667788",
    "(1700000000.000002) can0 12345678#11.22",
    "(1700000000.000003) vcan1 123##1AABB",
    "(1700000000.000004) can0 321#R5",
    "(1700000000.000005) can0 20000080#0000000000000000",
    "(1700000000.000006) can0 123#1122334455667788_E",
]
NOISE = ["", "   ", "# comment", "DROPCOUNT: dropped 1 CAN frame on 'can0' socket (total drops 1)"]


@st.composite
def candump_lines(draw: st.DrawFn) -> tuple[str, bool]:
    """A line and whether it is known to be a good frame."""
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return draw(st.sampled_from(GOOD_LINES)), True
    if kind == 1:
        return draw(st.sampled_from(NOISE)), False
    if kind == 2:
        return draw(st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=60)), False
    line = list(draw(st.sampled_from(GOOD_LINES)))
    for _ in range(draw(st.integers(1, 3))):
        pos = draw(st.integers(0, len(line)))
        char = draw(st.sampled_from("0123456789ABCDEFabcdefgxyzR#._() \t\r\x00é"))
        action = draw(st.integers(0, 2))
        if action == 0:
            line.insert(pos, char)
        elif pos < len(line):
            if action == 1:
                line[pos] = char
            else:
                del line[pos]
    return "".join(line), False


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(candump_lines(), max_size=40),
    st.integers(1, 40),
    st.integers(0, 40),
    st.booleans(),
)
def test_random_lines_never_raise_and_are_accounted_for(
    lines: list[tuple[str, bool]], chunk_lines: int, repeat: int, final_newline: bool
) -> None:
    # a block of one repeated good line, some mutated in place, exercises the numpy path's checks
    base = GOOD_LINES[repeat % len(GOOD_LINES)]
    block = [(base, True)] * repeat + [(base.replace("1", "G", 1), False)] * (repeat // 8)
    all_lines = block + lines
    text = "\n".join(line for line, _ in all_lines) + ("\n" if final_newline and all_lines else "")
    data = text.encode("utf-8")
    n_lines = data.count(b"\n") + (1 if data and not data.endswith(b"\n") else 0)

    batches = list(_iter_chunks(io.BytesIO(data), chunk_lines))
    frames = FrameBatch.concatenate(batches)
    bad: list[BadLine] = frames.malformed
    assert sum(b.lines for b in batches) == n_lines
    assert len(frames) + frames.skipped + len(bad) == n_lines
    numbers = frames.line_number.tolist() + [b.line_number for b in bad]
    assert len(set(numbers)) == len(numbers) and all(1 <= k <= n_lines for k in numbers)
    good_at = {i + 1 for i, (_, good) in enumerate(all_lines) if good}
    if not final_newline:  # the file was cut in its last line: reported, its frame not used
        good_at.discard(len(all_lines))
    assert good_at <= set(frames.line_number.tolist())
    slow = FrameBatch.concatenate(list(_iter_chunks(io.BytesIO(data), chunk_lines, fast=False)))
    same_batches(frames, slow)


# --- candump's screen output (-ta, -tz, -td; none) -------------------------------------------------------


@pytest.mark.parametrize(("timing", "chunk_lines"), [("a", 3), ("a", 65536), ("z", 3), ("z", 65536),
                                                     ("d", 100), ("d", 65536)])
def test_candump_screen_output_with_timestamps_reads_as_its_minus_l_log(
        tmp_path: Path, timing: str, chunk_lines: int) -> None:
    """-td's deltas are summed across chunks; -tz is told from -td on the first chunk (a few lines do)."""
    msgs = random_messages(300, seed=5, remote=True) + uniform_messages(50)
    msgs.sort(key=lambda m: m.timestamp)
    minus_l = read_log(write(tmp_path / "frames.log", msgs), chunk_lines=chunk_lines)
    screen = tmp_path / f"screen-t{timing}.log"
    screen.write_text("\n".join(candump_screen_lines(msgs, timing)) + "\n")
    got = read_log(screen, chunk_lines=chunk_lines)
    assert (got.stats.lines, got.stats.frames, got.stats.malformed_count) == (350, 350, 0), got.stats.summary()
    if timing == "a":
        same_batches(got.frames, minus_l.frames)
    else:  # the same frames, their times counted from the first frame
        shifted = minus_l.frames._take(np.arange(350))
        shifted.timestamp = np.round((shifted.timestamp - shifted.timestamp[0]) * 1e6) / 1e6
        same_batches(got.frames, shifted)
    assert got.frames.channel.tolist() == minus_l.frames.channel.tolist()


def test_candump_screen_output_of_a_steady_bus_with_td_is_summed(tmp_path: Path) -> None:
    """-td lines of one frame every 10 ms never go back: the repeated gap says they are deltas."""
    msgs = uniform_messages(40)
    path = tmp_path / "steady.log"
    path.write_text("\n".join(candump_screen_lines(msgs, "d")) + "\n")
    got = read_log(path).frames
    assert np.allclose(got.timestamp, np.arange(40) * 0.01, atol=1e-9, rtol=0)


def test_candump_screen_output_without_timestamps_is_malformed_saying_what_to_record(tmp_path: Path) -> None:
    path = tmp_path / "plain.log"
    lines = [line.split(")", 1)[1] for line in candump_screen_lines(uniform_messages(20), "a")]
    path.write_text("# recorded with candump can0\n" + "\n".join(lines) + "\n")
    result = read_log(path)
    assert (result.stats.frames, result.stats.skipped, result.stats.malformed_count) == (0, 1, 20)
    assert {b.reason for b in result.stats.malformed} == {logs.candump_line.NO_TIMESTAMP}
    assert "candump -L" in logs.candump_line.NO_TIMESTAMP and "candump -ta" in logs.candump_line.NO_TIMESTAMP


@pytest.mark.parametrize(("line", "reason"), [
    ("(2023-11-14 22:13:20.000000)  can0  101   [8]  01 02 03 04 05 06 07 08", "candump -tA's local date"),
    ("(1700000000.000000)  can0  101   [8]  01 02 03", "length 8 needs 8 data bytes"),
    ("(1700000000.000000)  can0  1011  [2]  01 02", "3 (standard) or 8 (extended) hex digits"),
    ("(1700000000.000000)  can0  101   [9]  01 02 03 04 05 06 07 08 09", "9 data bytes (max 8)"),
    ("(1700000000.000000)  can0  101   [2]  01 02 03", "unexpected text '03' after the data"),
    ("(1700000000.000000)  can0  101   [2]  0G 02", "needs 2 data bytes as hex pairs"),
])
def test_bad_candump_screen_lines_are_malformed_with_the_reason(tmp_path: Path, line: str, reason: str) -> None:
    path = tmp_path / "bad.log"
    path.write_text(f"{line}\n(1700000000.000001)  can0  102   [1]  05\n")
    result = read_log(path)
    assert result.frames.line_number.tolist() == [2] and payloads(result.frames) == [b"\x05"]
    assert [b.line_number for b in result.stats.malformed] == [1] and reason in result.stats.malformed[0].reason
