"""CAN logs for replay: a fast candump reader, one reader for every python-can format, log writers.

Reading yields `FrameBatch`es, numpy arrays over one chunk of frames that convert to and from
`can.Message`:

* ``.log`` / ``.log.gz`` (``candump -L``): our reader. Whole chunks of lines are parsed with numpy
  when they share a fixed-width layout (the common classic and CAN FD lines); every other line goes
  through a per-line parser that follows can-utils' ``parse_canframe`` (lib.c).
* ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4``, ``.db`` (and ``.gz`` of ``.asc``, ``.trc``,
  ``.csv``, ``.blf``): python-can's readers, batched. When such a reader raises mid-file the frames
  read so far are kept and the error recorded; text readers are restarted after the bad line.

Bad input never raises out of iteration: every line is a frame, skipped (blank, comment, ``DROPCOUNT``)
or malformed (a `BadLine` with its 1-based line number, the reason and the text). A file cut mid-line
(its last line has no newline) or a BLF file shorter than its header says is reported as such; a
frame on a cut line is not used, whatever it parses to.

Timestamps of candump lines are parsed as integers (seconds and fraction digits) and divided once, so
each is the float64 nearest to the logged decimal, identical to ``float("sec.usec")``. float64 resolves
about 0.24 us at Unix times (~1.7e9 s), so the microsecond digits survive; ``np.round(ts * 1e6)``
gives the exact integer microseconds back.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import zlib
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, BinaryIO, Final, NamedTuple, cast

import can
import numpy as np
import numpy.typing as npt
from can.io.generic import MessageReader, MessageWriter, TextIOMessageReader

from canmon.errors import CanmonError, LogFormatError

__all__ = [
    "DEFAULT_CHUNK_LINES",
    "READ_SUFFIXES",
    "WRITE_SUFFIXES",
    "BadLine",
    "FrameBatch",
    "LogFile",
    "LogReadResult",
    "LogStats",
    "LogWriter",
    "iter_candump_batches",
    "open_log",
    "open_writer",
    "read_log",
]

CAN_SFF_MASK: Final = 0x7FF
CAN_EFF_MASK: Final = 0x1FFFFFFF
CAN_ERR_FLAG: Final = 0x20000000
CANFD_BRS: Final = 0x01
CANFD_ESI: Final = 0x02
CLASSIC_MAX_LEN: Final = 8
FD_MAX_LEN: Final = 64
DEFAULT_CHUNK_LINES: Final = 65536
TEXT_LIMIT: Final = 80  # characters of a bad line kept in its record
CUT_LINE: Final = "last line has no newline: the file was cut here (truncated?)"

_PYCAN_READERS: Final[dict[str, type[MessageReader]]] = {
    ".asc": can.ASCReader,
    ".blf": can.BLFReader,
    ".csv": can.CSVReader,
    ".db": can.SqliteReader,
    ".mf4": can.MF4Reader,
    ".trc": can.TRCReader,
}
#: Suffixes `open_log` reads: ``.log`` with our candump reader, the rest with python-can's readers.
READ_SUFFIXES: Final = (
    ".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db",
    ".log.gz", ".asc.gz", ".blf.gz", ".trc.gz", ".csv.gz",
)  # fmt: skip
#: Suffixes `open_writer` writes (python-can's `can.Logger`; gzip only for text formats).
WRITE_SUFFIXES: Final = (
    ".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db", ".log.gz", ".asc.gz", ".trc.gz", ".csv.gz",
)  # fmt: skip

Float64Array = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class BadLine:
    """A line (or record) that could not be read. ``line_number`` is 1-based; 0 where there are no lines."""

    line_number: int
    reason: str
    text: str = ""

    def __str__(self) -> str:
        where = f"line {self.line_number}" if self.line_number else "record"
        return f"{where}: {self.reason}" + (f": {self.text!r}" if self.text else "")


# ---------------------------------------------------------------------------------------------------
# FrameBatch


@dataclass(eq=False)
class FrameBatch:
    """Frames of one chunk as arrays, one row per frame; ``dlc`` is the number of data bytes.

    ``data`` is (n, width), zero-padded, width = max(8, longest frame). ``dlc`` of a remote frame is
    the requested length (its data row is zeros). ``line_number`` is 1-based (0: no lines, e.g. BLF).
    ``malformed``, ``skipped`` and ``lines`` account for the chunk's lines that gave no frame.
    """

    timestamp: Float64Array
    arbitration_id: npt.NDArray[np.uint32]
    is_extended: BoolArray
    is_remote: BoolArray
    is_error: BoolArray
    is_fd: BoolArray
    bitrate_switch: BoolArray
    error_state_indicator: BoolArray
    is_rx: BoolArray
    dlc: npt.NDArray[np.uint8]
    data: npt.NDArray[np.uint8]
    channel: npt.NDArray[np.object_]
    line_number: npt.NDArray[np.int64]
    malformed: list[BadLine] = field(default_factory=list)
    skipped: int = 0
    lines: int = 0

    _FLAGS = (
        "is_extended", "is_remote", "is_error", "is_fd", "bitrate_switch", "error_state_indicator", "is_rx",
    )  # fmt: skip

    def __len__(self) -> int:
        return len(self.timestamp)

    @property
    def width(self) -> int:
        """Columns of ``data``."""
        return int(self.data.shape[1])

    @classmethod
    def empty(cls, width: int = CLASSIC_MAX_LEN) -> FrameBatch:
        """A batch without frames."""
        no = np.zeros(0, dtype=bool)
        return cls(
            timestamp=np.zeros(0, dtype=np.float64),
            arbitration_id=np.zeros(0, dtype=np.uint32),
            is_extended=no, is_remote=no, is_error=no, is_fd=no, bitrate_switch=no,
            error_state_indicator=no, is_rx=no,
            dlc=np.zeros(0, dtype=np.uint8),
            data=np.zeros((0, width), dtype=np.uint8),
            channel=np.zeros(0, dtype=object),
            line_number=np.zeros(0, dtype=np.int64),
        )  # fmt: skip

    @classmethod
    def from_messages(
        cls, msgs: Iterable[can.Message], line_number: Sequence[int] | None = None
    ) -> FrameBatch:
        """Pack `can.Message`s; ``line_number`` defaults to 0 (unknown)."""
        msgs = list(msgs)
        n = len(msgs)
        lens = [0 if m.is_remote_frame else len(m.data) for m in msgs]
        data = np.zeros((n, max([CLASSIC_MAX_LEN, *lens])), dtype=np.uint8)
        for i, (m, k) in enumerate(zip(msgs, lens, strict=True)):
            if k:
                data[i, :k] = np.frombuffer(bytes(m.data), dtype=np.uint8)
        channel = np.empty(n, dtype=object)
        channel[:] = [m.channel for m in msgs]
        numbers = np.zeros(n, dtype=np.int64) if line_number is None else np.asarray(line_number, np.int64)
        return cls(
            timestamp=np.array([m.timestamp for m in msgs], dtype=np.float64),
            arbitration_id=np.array([m.arbitration_id for m in msgs], dtype=np.uint32),
            is_extended=np.array([m.is_extended_id for m in msgs], dtype=bool),
            is_remote=np.array([m.is_remote_frame for m in msgs], dtype=bool),
            is_error=np.array([m.is_error_frame for m in msgs], dtype=bool),
            is_fd=np.array([m.is_fd for m in msgs], dtype=bool),
            bitrate_switch=np.array([m.bitrate_switch for m in msgs], dtype=bool),
            error_state_indicator=np.array([m.error_state_indicator for m in msgs], dtype=bool),
            is_rx=np.array([m.is_rx for m in msgs], dtype=bool),
            dlc=np.array(
                [min(m.dlc, 255) if m.is_remote_frame else k for m, k in zip(msgs, lens, strict=True)],
                np.uint8,
            ),
            data=data,
            channel=channel,
            line_number=numbers,
        )

    def to_messages(self) -> list[can.Message]:
        """One `can.Message` per row."""
        cols = [getattr(self, name).tolist() for name in self._FLAGS]
        ts, ids, dlcs = self.timestamp.tolist(), self.arbitration_id.tolist(), self.dlc.tolist()
        raw, w = self.data.tobytes(), self.width
        out = []
        for i, (ext, rem, err, fd, brs, esi, rx) in enumerate(zip(*cols, strict=True)):
            k = dlcs[i]
            out.append(
                can.Message(
                    timestamp=ts[i], arbitration_id=ids[i], is_extended_id=ext, is_remote_frame=rem,
                    is_error_frame=err, is_fd=fd, bitrate_switch=brs, error_state_indicator=esi, is_rx=rx,
                    dlc=k, data=None if rem else raw[i * w : i * w + k], channel=self.channel[i],
                )
            )  # fmt: skip
        return out

    @classmethod
    def concatenate(cls, batches: Sequence[FrameBatch]) -> FrameBatch:
        """Join batches in order (data padded to the widest); their accounting is summed."""
        if not batches:
            return cls.empty()
        width = max(b.width for b in batches)
        data = np.zeros((sum(len(b) for b in batches), width), dtype=np.uint8)
        row = 0
        for b in batches:
            data[row : row + len(b), : b.width] = b.data
            row += len(b)
        cat = {
            name: np.concatenate([getattr(b, name) for b in batches])
            for name in ("timestamp", "arbitration_id", *cls._FLAGS, "dlc", "channel", "line_number")
        }
        return cls(
            **cat,
            data=data,
            malformed=[bad for b in batches for bad in b.malformed],
            skipped=sum(b.skipped for b in batches),
            lines=sum(b.lines for b in batches),
        )

    def _take(self, order: npt.NDArray[np.intp]) -> FrameBatch:
        """Rows in ``order`` (accounting kept)."""
        rows = {name: getattr(self, name)[order] for name in ("timestamp", "arbitration_id", *self._FLAGS)}
        return FrameBatch(
            **rows,
            dlc=self.dlc[order], data=self.data[order], channel=self.channel[order],
            line_number=self.line_number[order], malformed=self.malformed, skipped=self.skipped,
            lines=self.lines,
        )  # fmt: skip


@dataclass
class LogStats:
    """Counts of one log read so far. ``malformed`` keeps the first ``max_records`` bad lines."""

    path: str
    format: str
    lines: int = 0
    frames: int = 0
    skipped: int = 0
    malformed_count: int = 0
    malformed: list[BadLine] = field(default_factory=list)
    max_records: int = 10_000

    def add(self, batch: FrameBatch) -> None:
        """Count one batch."""
        self.lines += batch.lines
        self.frames += len(batch)
        self.skipped += batch.skipped
        self.malformed_count += len(batch.malformed)
        room = self.max_records - len(self.malformed)
        if room > 0:
            self.malformed.extend(batch.malformed[:room])

    def summary(self) -> str:
        """One line: counts and the first bad line."""
        text = (
            f"{self.path}: {self.frames} frames, {self.lines} lines, {self.skipped} skipped, "
            f"{self.malformed_count} malformed"
        )
        return text + (f" (first: {self.malformed[0]})" if self.malformed else "")


# ---------------------------------------------------------------------------------------------------
# candump -L reader

_DIR_LUT = np.zeros(256, dtype=bool)
_DIR_LUT[list(b"RTrt")] = True

_FAST_LINE: Final = re.compile(
    rb"\(([0-9]{1,10})\.([0-9]{6})\) ([\x21-\x7e]{1,64}) ([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#(#[0-9A-Fa-f])?"
    rb"((?:[0-9A-Fa-f]{2}){0,64})( [RTrt])?"
)
_USEC_WEIGHTS: Final = np.int64(10) ** np.arange(5, -1, -1, dtype=np.int64)
_MIN_FAST_GROUP = 16  # lines of one length parsed with numpy; fewer go line by line
_MAX_LAYOUTS = 4  # layouts tried per line length before the rest go line by line
_MIN_FAST_LEN = 17  # shortest fixed-width line: "(0.000000) a 123#"

_SPACES: Final = re.compile(r"[ \t]+")
_CONTROL: Final = re.compile(r"[\x00-\x08\x0a-\x1f\x7f\ufffd]")
_TIMESTAMP: Final = re.compile(r"\(([0-9]{1,20})\.([0-9]{1,20})\)")
_HEX_ID: Final = re.compile(r"[0-9A-Fa-f]+")
_DATA: Final = re.compile(r"(?:\.?[0-9A-Fa-f]{2})*\.?")
_HEX_CHARS: Final = re.compile(r"[0-9A-Fa-f.]*")
_FRAME_TOKEN: Final = re.compile(r"(?:^|[\s)])[0-9A-Fa-f]{3}(?:[0-9A-Fa-f]{5})?#")
_COMMENT_STARTS: Final = ("#", ";", "//")
_REMOTE: Final = re.compile(r"[Rr](?:([0-8])(?:(?<=8)_[0-9A-Fa-f])?)?")
_HEX_DIGITS: Final = frozenset("0123456789abcdefABCDEF")


class _Malformed(Exception):
    """A candump line broke the grammar: the message is the reason."""


class _Frame(NamedTuple):
    line: int
    timestamp: float
    can_id: int
    extended: bool
    remote: bool
    error: bool
    fd: bool
    brs: bool
    esi: bool
    rx: bool
    dlc: int
    data: bytes
    channel: str


def _parse_timestamp(text: str) -> float:
    m = _TIMESTAMP.fullmatch(text)
    if m is None:
        raise _Malformed(f"timestamp {text[:30]!r} is not '(seconds.fraction)' in decimal digits")
    sec, frac = m.groups()
    return int(sec + frac) / 10 ** len(frac)  # exact integers, one correctly rounded division


def _parse_data(text: str, max_len: int, kind: str) -> bytes:
    if _DATA.fullmatch(text) is None:
        if _HEX_CHARS.fullmatch(text) is None:
            raise _Malformed(f"bad hex digit in data {text[:20]!r}")
        digits = len(text.replace(".", ""))
        if digits % 2:
            raise _Malformed(f"odd number of hex digits ({digits}) in data")
        raise _Malformed("misplaced '.' separator in data (allowed before a byte and at the end)")
    data = bytes.fromhex(text.replace(".", ""))
    if len(data) > max_len:
        raise _Malformed(f"{kind} frame has {len(data)} data bytes (max {max_len})")
    return data


def _parse_frame_line(text: str, line: int) -> _Frame | None:
    """One candump line (0-based index ``line``): a `_Frame`, or None if skipped; raises `_Malformed`."""
    if _CONTROL.search(text):
        raise _Malformed("control character or binary data in line")
    t = text.strip(" \t")
    if not t:
        return None
    if t[0] != "(":
        if t.startswith(_COMMENT_STARTS) or _FRAME_TOKEN.search(t) is None:
            return None  # comment to canplayer (DROPCOUNT, free text)
        raise _Malformed("frame-like line does not start with '(' (timestamp lost?)")
    fields = _SPACES.split(t)
    if len(fields) not in (3, 4):
        raise _Malformed(f"{len(fields)} fields, expected '(sec.usec) iface ID#DATA' and an optional R/T")
    rx = True
    if len(fields) == 4:
        if fields[3] not in ("R", "T", "r", "t"):
            raise _Malformed(f"unexpected text {fields[3][:20]!r} after the frame (only R or T)")
        rx = fields[3] in ("R", "r")
    timestamp = _parse_timestamp(fields[0])
    frame = fields[2]
    hash_at = frame.find("#")
    if hash_at < 0:
        raise _Malformed(f"no '#' between ID and data in {frame[:30]!r}")
    id_text, rest = frame[:hash_at], frame[hash_at + 1 :]
    if len(id_text) not in (3, 8):
        raise _Malformed(f"ID {id_text[:12]!r} must have 3 (standard) or 8 (extended) hex digits")
    if _HEX_ID.fullmatch(id_text) is None:
        raise _Malformed(f"bad hex digit in ID {id_text!r}")
    can_id = int(id_text, 16)
    extended = len(id_text) == 8
    error = extended and bool(can_id & CAN_ERR_FLAG)
    if error:
        extended, can_id = False, can_id & CAN_EFF_MASK
    elif extended and can_id > CAN_EFF_MASK:
        raise _Malformed(f"extended ID 0x{can_id:08X} has more than 29 bits")
    elif not extended and can_id > CAN_SFF_MASK:
        raise _Malformed(f"standard ID 0x{can_id:03X} has more than 11 bits")
    fd = brs = esi = remote = False
    if rest[:1] in ("R", "r"):
        if error:
            raise _Malformed("an error frame (ID with 0x20000000) cannot be a remote frame")
        m = _REMOTE.fullmatch(rest)
        if m is None:
            raise _Malformed(f"bad remote frame length {rest[:8]!r}: expected R, R0..R8 or R8_X")
        remote, data, dlc = True, b"", int(m.group(1) or "0")
    elif rest[:1] == "#":
        if error:
            raise _Malformed("an error frame (ID with 0x20000000) cannot be a CAN FD frame")
        if len(rest) < 2 or rest[1] not in _HEX_DIGITS:
            raise _Malformed("CAN FD flags nibble after '##' missing or not hex")
        flags = int(rest[1], 16)
        fd, brs, esi = True, bool(flags & CANFD_BRS), bool(flags & CANFD_ESI)
        data = _parse_data(rest[2:], FD_MAX_LEN, "CAN FD")
        dlc = len(data)
    else:
        raw_dlc = len(rest) >= 2 and rest[-2] == "_"
        data = _parse_data(rest[:-2] if raw_dlc else rest, CLASSIC_MAX_LEN, "classic")
        if raw_dlc and (len(data) != CLASSIC_MAX_LEN or _HEX_ID.fullmatch(rest[-1]) is None):
            raise _Malformed(f"raw DLC suffix {rest[-2:]!r} needs 8 data bytes and one hex digit")
        dlc = len(data)
    return _Frame(line, timestamp, can_id, extended, remote, error, fd, brs, esi, rx, dlc, data, fields[1])


def _frames_to_batch(frames: list[_Frame]) -> FrameBatch:
    n = len(frames)
    width = max([CLASSIC_MAX_LEN, *(len(f.data) for f in frames)])
    data = np.zeros((n, width), dtype=np.uint8)
    for i, f in enumerate(frames):
        if f.data:
            data[i, : len(f.data)] = np.frombuffer(f.data, dtype=np.uint8)
    channel = np.empty(n, dtype=object)
    channel[:] = [f.channel for f in frames]
    cols = list(zip(*frames, strict=True)) if frames else [()] * len(_Frame._fields)
    return FrameBatch(
        line_number=np.array(cols[0], dtype=np.int64),
        timestamp=np.array(cols[1], dtype=np.float64),
        arbitration_id=np.array(cols[2], dtype=np.uint32),
        is_extended=np.array(cols[3], dtype=bool),
        is_remote=np.array(cols[4], dtype=bool),
        is_error=np.array(cols[5], dtype=bool),
        is_fd=np.array(cols[6], dtype=bool),
        bitrate_switch=np.array(cols[7], dtype=bool),
        error_state_indicator=np.array(cols[8], dtype=bool),
        is_rx=np.array(cols[9], dtype=bool),
        dlc=np.array(cols[10], dtype=np.uint8),
        data=data,
        channel=channel,
    )


@dataclass(frozen=True)
class _Layout:
    """Column positions of one fixed-width candump line shape."""

    dot: int
    close: int
    iface_end: int
    hash: int
    fd: bool
    data_start: int
    nbytes: int
    direction: bool

    @classmethod
    def of(cls, line: bytes) -> _Layout | None:
        m = _FAST_LINE.fullmatch(line)
        if m is None:
            return None
        fd, nbytes = m.group(5) is not None, len(m.group(6)) // 2
        if nbytes > (FD_MAX_LEN if fd else CLASSIC_MAX_LEN):
            return None
        return cls(m.end(1), m.end(2), m.end(3), m.end(4), fd, m.start(6), nbytes, m.group(7) is not None)


def _hex_values(block: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.uint8], BoolArray]:
    """Nibble values of ASCII hex digits and which bytes are hex digits (arithmetic, no lookup)."""
    block = np.ascontiguousarray(block)  # flat loops over contiguous bytes are several times faster
    digit = block - np.uint8(0x30)
    letter = (block | np.uint8(0x20)) - np.uint8(0x61)  # 'A'-'F' and 'a'-'f' -> 0..5
    is_digit = digit < 10
    return np.where(is_digit, digit, letter + np.uint8(10)), is_digit | (letter < 6)


def _object_column(
    values: Sequence[str], codes: npt.NDArray[np.intp] | None, n: int
) -> npt.NDArray[np.object_]:
    """An object array of ``n`` names: ``values[codes]``, or ``values[0]`` everywhere when codes is None."""
    if codes is None:
        column = np.empty(n, dtype=object)
        column.fill(values[0])
        return column
    names = np.empty(len(values), dtype=object)
    names[:] = list(values)
    return names[codes]


def _parse_fixed(rows: npt.NDArray[np.uint8], lay: _Layout) -> tuple[BoolArray, FrameBatch]:
    """Parse rows of one layout at once: which rows fit it, and the frames of those that do."""
    n_id = lay.hash - lay.iface_end - 1
    sec = np.ascontiguousarray(rows[:, 1 : lay.dot]) - np.uint8(0x30)
    usec = np.ascontiguousarray(rows[:, lay.dot + 1 : lay.close]) - np.uint8(0x30)
    iface = rows[:, lay.close + 2 : lay.iface_end]
    id_nib, id_ok = _hex_values(rows[:, lay.iface_end + 1 : lay.hash])
    nib, nib_ok = _hex_values(rows[:, lay.data_start : lay.data_start + 2 * lay.nbytes])
    flags, flags_ok = _hex_values(rows[:, lay.hash + 2]) if lay.fd else (np.zeros(len(rows), np.uint8), None)
    # Per-element checks (blocks) and per-row checks: the whole group is tested first, rows only if needed.
    blocks = [sec < 10, usec < 10, (iface > 0x20) & (iface < 0x7F), id_ok, nib_ok]
    checks = [
        rows[:, 0] == 0x28,
        rows[:, lay.dot] == 0x2E,
        rows[:, lay.close] == 0x29,
        rows[:, lay.close + 1] == 0x20,
        rows[:, lay.iface_end] == 0x20,
        rows[:, lay.hash] == 0x23,
    ]
    if lay.fd:
        checks += [rows[:, lay.hash + 1] == 0x23, cast(BoolArray, flags_ok)]
    if lay.direction:
        checks += [rows[:, -2] == 0x20, _DIR_LUT[rows[:, -1]]]
    id_weights = np.uint32(16) ** np.arange(n_id - 1, -1, -1, dtype=np.uint32)
    can_id: npt.NDArray[Any] = id_nib.astype(np.uint32) @ id_weights
    if n_id == 3:
        error = np.zeros(len(rows), dtype=bool)
        checks.append(can_id <= CAN_SFF_MASK)
    else:
        error = (can_id & CAN_ERR_FLAG) != 0
        checks.append((can_id <= CAN_EFF_MASK) | (error & (not lay.fd)))
    sec_weights = np.int64(10) ** np.arange(sec.shape[1] - 1, -1, -1, dtype=np.int64)
    micros = sec.astype(np.int64) @ (sec_weights * 1_000_000) + usec.astype(np.int64) @ _USEC_WEIGHTS
    checks.append(micros < 2**53)  # exact in float64
    if all(b.all() for b in blocks) and all(c.all() for c in checks):
        ok = np.ones(len(rows), dtype=bool)
    else:
        ok = np.logical_and.reduce([*(b.all(axis=1) for b in blocks), *checks])
        keep = np.flatnonzero(ok)
        rows, iface, nib, flags = rows[keep], iface[keep], nib[keep], flags[keep]
        can_id, error, micros = can_id[keep], error[keep], micros[keep]
    n = len(rows)
    data = np.zeros((n, max(CLASSIC_MAX_LEN, lay.nbytes)), dtype=np.uint8)
    data[:, : lay.nbytes] = (nib[:, 0::2] << np.uint8(4)) | nib[:, 1::2]
    if n == 0 or (iface == iface[0]).all():
        channel = _object_column([iface[0].tobytes().decode("ascii") if n else ""], None, n)
    else:
        keys = np.ascontiguousarray(iface).view(f"S{iface.shape[1]}").ravel()
        names, codes = np.unique(keys, return_inverse=True)
        channel = _object_column([name.decode("ascii") for name in names], codes.ravel(), n)
    batch = FrameBatch(
        timestamp=micros / 1e6,
        arbitration_id=(can_id & CAN_EFF_MASK).astype(np.uint32),
        is_extended=~error if n_id == 8 else np.zeros(n, dtype=bool),
        is_remote=np.zeros(n, dtype=bool),
        is_error=error,
        is_fd=np.full(n, lay.fd),
        bitrate_switch=(flags & CANFD_BRS) != 0,
        error_state_indicator=(flags & CANFD_ESI) != 0,
        is_rx=np.isin(rows[:, -1], (ord("R"), ord("r"))) if lay.direction else np.ones(n, dtype=bool),
        dlc=np.full(n, lay.nbytes, dtype=np.uint8),
        data=data,
        channel=channel,
        line_number=np.zeros(n, dtype=np.int64),
    )
    return ok, batch


def _gather(arr: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], length: int) -> npt.NDArray[np.uint8]:
    """Rows of ``length`` bytes from ``starts``: a strided view when the lines are evenly spaced."""
    if len(starts) > 1:
        step = int(starts[1] - starts[0])
        if step >= length and (np.diff(starts) == step).all():
            return np.lib.stride_tricks.as_strided(
                arr[int(starts[0]) :], shape=(len(starts), length), strides=(step, 1), writeable=False
            )
    return arr[starts[:, None] + np.arange(length)]


def _parse_chunk(
    buf: bytes, newlines: npt.NDArray[np.intp], first_line: int, at_eof: bool, fast: bool = True
) -> FrameBatch:
    """Parse whole lines in ``buf`` (``newlines``: positions of b"\\n"); a last line may lack one at EOF.

    ``fast=False`` parses every line with the per-line parser (the reference for the numpy path).
    """
    arr = np.frombuffer(buf, dtype=np.uint8)
    starts = np.concatenate(([0], newlines + 1)).astype(np.int64)
    ends = np.concatenate((newlines, [len(buf)])).astype(np.int64)
    unterminated = at_eof and len(buf) > 0 and not buf.endswith(b"\n")
    if not unterminated:
        starts, ends = starts[:-1], ends[:-1]
    n_lines = len(starts)
    if n_lines == 0:
        return FrameBatch.empty()
    nonempty = ends > starts
    ends[nonempty] -= arr[ends[nonempty] - 1] == 0x0D  # CRLF
    lengths = ends - starts
    candidate = (lengths >= _MIN_FAST_LEN) & (arr[np.minimum(starts, len(arr) - 1)] == 0x28) & fast
    if unterminated:
        candidate[-1] = False  # a cut line: the per-line parser reports it

    parts: list[FrameBatch] = []
    slow: list[npt.NDArray[np.intp]] = [np.flatnonzero(~candidate)]
    cand = np.flatnonzero(candidate)
    cand_lengths = lengths[cand]
    if len(cand) == 0 or cand_lengths.min() == cand_lengths.max():
        groups = [cand]
    else:
        by_length = cand[np.argsort(cand_lengths, kind="stable")]
        groups = np.split(by_length, np.flatnonzero(np.diff(lengths[by_length])) + 1)
    for group in groups:
        if len(group) < _MIN_FAST_GROUP:
            slow.append(group)
            continue
        rows = _gather(arr, starts[group], int(lengths[group[0]]))
        remaining = np.arange(len(group))
        for _ in range(_MAX_LAYOUTS):
            if len(remaining) < _MIN_FAST_GROUP:
                break
            lay = _Layout.of(rows[remaining[0]].tobytes())
            if lay is None:
                slow.append(group[remaining[:1]])
                remaining = remaining[1:]
                continue
            ok, part = _parse_fixed(rows[remaining] if len(remaining) < len(group) else rows, lay)
            part.line_number = group[remaining[ok]].astype(np.int64)
            parts.append(part)
            if not ok[0]:  # the template line itself broke a range rule: it goes line by line
                slow.append(group[remaining[:1]])
                ok[0] = True
            remaining = remaining[~ok]
        slow.append(group[remaining])

    frames: list[_Frame] = []
    malformed: list[BadLine] = []
    skipped = 0
    for i in np.sort(np.concatenate(slow)).tolist():
        raw = buf[starts[i] : ends[i]]
        text = raw.decode("utf-8", errors="replace")
        try:
            frame = _parse_frame_line(text, i)
        except _Malformed as exc:
            reason = str(exc)
            if unterminated and i == n_lines - 1:
                reason += f" ({CUT_LINE})"
            malformed.append(BadLine(first_line + i, reason, text[:TEXT_LIMIT]))
            continue
        if frame is not None and unterminated and i == n_lines - 1:  # its last bytes may be missing
            malformed.append(BadLine(first_line + i, f"{CUT_LINE}; its frame is not used", text[:TEXT_LIMIT]))
            continue
        if frame is None:
            skipped += 1
        else:
            frames.append(frame)
    if frames:
        parts.append(_frames_to_batch(frames))
    batch = parts[0] if len(parts) == 1 else FrameBatch.concatenate(parts)
    if len(parts) > 1:
        batch = batch._take(np.argsort(batch.line_number, kind="stable"))
    batch.line_number = batch.line_number + first_line
    batch.malformed, batch.skipped, batch.lines = malformed, skipped, n_lines
    return batch


def _iter_chunks(stream: IO[bytes], chunk_lines: int, fast: bool = True) -> Iterator[FrameBatch]:
    """Read ``stream`` in chunks of ``chunk_lines`` lines and parse each."""
    block = max(4096, min(chunk_lines * 64, 1 << 22))
    pending: list[bytes] = []
    pending_newlines: list[npt.NDArray[np.intp]] = []
    size = count = 0
    first_line, eof = 1, False
    read_error: str | None = None
    while True:
        while count < chunk_lines and not eof:
            try:
                data = stream.read(block)
            except (OSError, EOFError, zlib.error) as exc:
                data = b""
                read_error = f"read error, rest of file lost: {type(exc).__name__}: {exc}"
            if not data:
                eof = True
                break
            newlines = np.flatnonzero(np.frombuffer(data, dtype=np.uint8) == 0x0A) + size
            pending.append(data)
            pending_newlines.append(newlines)
            size += len(data)
            count += len(newlines)
        buf = b"".join(pending)
        newlines = np.concatenate(pending_newlines) if pending_newlines else np.zeros(0, dtype=np.intp)
        if count >= chunk_lines:
            cut = int(newlines[chunk_lines - 1]) + 1
            pending, pending_newlines = [buf[cut:]], [newlines[chunk_lines:] - cut]
            buf, newlines = buf[:cut], newlines[:chunk_lines]
            size, count = len(pending[0]), len(pending_newlines[0])
        else:
            pending, pending_newlines, size, count = [], [], 0, 0
        at_eof = eof and size == 0
        if not buf and read_error is None:
            return
        batch = _parse_chunk(buf, newlines, first_line, at_eof, fast)
        first_line += batch.lines
        if at_eof and read_error is not None:
            batch.malformed.append(BadLine(first_line, read_error))
        yield batch
        if at_eof:
            return


class _Gunzip(io.RawIOBase):
    """Decompresses a gzip file as it is read. A truncated file gives every byte before the cut, then
    raises EOFError (`gzip.GzipFile` loses the data of the read that meets the cut)."""

    def __init__(self, raw: BinaryIO) -> None:
        self._raw = raw
        self._z = zlib.decompressobj(wbits=31)
        self._out = memoryview(b"")
        self._eof = False

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        while not self._out and not self._eof:
            data = self._raw.read(1 << 16)
            if not data:
                self._eof = True
                if not self._z.eof:
                    raise EOFError("compressed file ended before the end-of-stream marker (truncated file?)")
                break
            out = self._z.decompress(data)
            while self._z.eof and self._z.unused_data:  # the next member of a multi-member file
                rest, self._z = self._z.unused_data, zlib.decompressobj(wbits=31)
                out += self._z.decompress(rest)
            self._out = memoryview(out)
        n = min(len(b), len(self._out))
        b[:n] = self._out[:n]
        self._out = self._out[n:]
        return n

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_binary(path: Path, buffered: bool = True) -> IO[bytes]:
    """Open a log for reading, gunzipped by suffix; `LogFormatError` naming the path if it cannot be.

    ``buffered=False`` gives short reads but never loses data before a truncation error.
    """
    try:
        if path.suffix.lower() != ".gz":
            return path.open("rb")
        raw = path.open("rb")
        if raw.read(2) != b"\x1f\x8b":
            raw.close()
            raise LogFormatError(f"log '{path}' ends in .gz but is not gzip-compressed")
        raw.seek(0)
        gunzip = _Gunzip(raw)
        return cast(IO[bytes], io.BufferedReader(gunzip) if buffered else gunzip)
    except OSError as exc:
        raise LogFormatError(f"cannot open log '{path}': {exc.strerror or exc}") from None


def iter_candump_batches(
    source: str | os.PathLike[str] | BinaryIO, chunk_lines: int = DEFAULT_CHUNK_LINES
) -> Iterator[FrameBatch]:
    """Read a ``candump -L`` log (path, ``.gz`` by suffix, or binary stream) in batches of lines.

    Raises `LogFormatError` at once for a file that cannot be opened; bad lines are recorded in the
    batches, never raised.
    """
    if chunk_lines < 1:
        raise CanmonError(f"chunk_lines must be at least 1, got {chunk_lines}")
    if isinstance(source, (str, os.PathLike)):
        return _closing(_open_binary(Path(source), buffered=False), chunk_lines)
    return _iter_chunks(source, chunk_lines)


def _closing(stream: IO[bytes], chunk_lines: int) -> Iterator[FrameBatch]:
    with stream:
        yield from _iter_chunks(stream, chunk_lines)


# ---------------------------------------------------------------------------------------------------
# python-can readers


class _CountingLines:
    """A text stream as python-can's readers use it (``for line in file``), counting lines.

    Lines read before the first frame (the header) are kept so that a restarted reader re-reads them.
    """

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._replay: deque[str] = deque()
        self.line_number = 0
        self.last = ""
        self.header: list[str] | None = []
        self.read_error: BaseException | None = None

    def __iter__(self) -> _CountingLines:
        return self

    def __next__(self) -> str:
        if self._replay:
            return self._replay.popleft()
        try:
            line = next(self._stream)
        except (OSError, EOFError, zlib.error) as exc:
            self.read_error = exc
            raise StopIteration from None
        self.line_number += 1
        self.last = line
        if self.header is not None:
            self.header.append(line)
        return line

    def replay(self, lines: Iterable[str]) -> None:
        """Serve ``lines`` before the rest of the stream (not counted again)."""
        self._replay.extend(lines)

    def close(self) -> None:
        """python-can's reader calls this at its end; the stream's owner closes it."""


_MAX_CONSECUTIVE_ERRORS = 1000
_BLF_OPEN_HEADER_SIZE: Final = 144  # python-can's BLFWriter puts this file size in the header until it closes


class _TextFrames:
    """(message, line number) pairs of a python-can text reader, restarted after each bad line.

    The restarted reader first re-reads the header (the lines before the first frame), then goes on
    after the bad line; it stops when it fails without reading further, or after too many errors.
    """

    def __init__(
        self, reader_cls: type[MessageReader], lines: _CountingLines, kwargs: dict[str, Any]
    ) -> None:
        self._cls, self._lines, self._kwargs = reader_cls, lines, kwargs
        self._reader = reader_cls(lines, **kwargs)  # type: ignore[call-arg, arg-type]
        self.bad: list[BadLine] = []

    def line_count(self) -> int:
        return self._lines.line_number

    def __iter__(self) -> Iterator[tuple[can.Message, int]]:
        lines, reader, header = self._lines, self._reader, []
        failures, last_failed_at = 0, -1
        while True:
            try:
                for msg in reader:
                    if lines.header is not None:
                        header, lines.header = lines.header[:-1], None
                    failures = 0
                    if not lines.last.endswith("\n"):  # a cut last line: its frame may lack bytes
                        text = lines.last.strip()[:TEXT_LIMIT]
                        self.bad.append(BadLine(lines.line_number, f"{CUT_LINE}; its frame is not used", text))
                        continue
                    yield msg, lines.line_number
                break
            except Exception as exc:  # a bad line or a reader bug: keep what was read, go on after it
                at = lines.line_number
                cut = "" if lines.last.endswith("\n") else f" ({CUT_LINE})"
                self.bad.append(BadLine(at, f"{type(exc).__name__}: {exc}{cut}", lines.last.strip()[:TEXT_LIMIT]))
                failures += 1
                if at == last_failed_at or failures >= _MAX_CONSECUTIVE_ERRORS:
                    self.bad.append(
                        BadLine(at, f"python-can reader gave up after {failures} errors; rest lost")
                    )
                    break
                last_failed_at = at
                if lines.header is not None:
                    lines.header = header = lines.header[:-1]
                lines.replay(header)
                reader = self._cls(lines, **self._kwargs)  # type: ignore[call-arg, arg-type]
        if lines.read_error is not None:
            err = lines.read_error
            reason = f"read error, rest of file lost: {type(err).__name__}: {err}"
            self.bad.append(BadLine(lines.line_number + 1, reason))


class _BinaryFrames:
    """(message, 0) pairs of a python-can binary reader; an error ends the file but keeps what was read."""

    def __init__(self, reader: MessageReader, size: int | None = None) -> None:
        self._reader = reader
        self._size = size  # of the file on disk, where known
        self.bad: list[BadLine] = []

    def line_count(self) -> int:
        return 0

    def __iter__(self) -> Iterator[tuple[can.Message, int]]:
        count, it = 0, iter(self._reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as exc:  # a truncated or corrupt file: keep the frames before it
                self.bad.append(
                    BadLine(
                        0, f"{type(exc).__name__}: {exc} (after {count} frames{self._where()}); rest lost"
                    )
                )
                break
            count += 1
            yield msg, 0
        self._check_size(count)

    def _check_size(self, count: int) -> None:
        """A closed BLF file's header holds its size: a shorter file was cut (python-can stops silently)."""
        promised = getattr(self._reader, "file_size", 0) if isinstance(self._reader, can.BLFReader) else 0
        actual = self._size
        if actual is not None and promised > _BLF_OPEN_HEADER_SIZE and actual < promised:
            self.bad.append(BadLine(0, f"file has {actual} bytes, its BLF header says {promised}: truncated "
                                       f"after {count} frames; the rest is lost"))

    def _where(self) -> str:
        try:
            return f", near byte {self._reader.file.tell()}"  # type: ignore[attr-defined]
        except (AttributeError, OSError, ValueError):
            return ""


def _batches_of(source: _TextFrames | _BinaryFrames, chunk: int) -> Iterator[FrameBatch]:
    """Group messages into batches of ``chunk``; each takes the bad lines recorded while it filled."""
    msgs: list[can.Message] = []
    numbers: list[int] = []
    seen_lines = 0

    def flush() -> FrameBatch:
        nonlocal seen_lines
        batch = FrameBatch.from_messages(msgs, numbers)
        batch.malformed = source.bad[:]
        source.bad.clear()
        batch.lines = source.line_count() - seen_lines
        seen_lines += batch.lines
        on_lines = sum(1 for bad in batch.malformed if bad.line_number)
        batch.skipped = max(0, batch.lines - len(batch) - on_lines)
        msgs.clear()
        numbers.clear()
        return batch

    for msg, number in source:
        msgs.append(msg)
        numbers.append(number)
        if len(msgs) >= chunk:
            yield flush()
    if msgs or source.bad or source.line_count() > seen_lines:
        yield flush()


# ---------------------------------------------------------------------------------------------------
# open_log / read_log


def _format_of(path: Path, accepted: Sequence[str], action: str) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    key = suffixes[-1] if suffixes else ""
    if key == ".gz" and len(suffixes) >= 2:
        key = suffixes[-2] + key
    if key not in accepted:
        shown = f"'{key}'" if key else "no suffix"
        raise LogFormatError(
            f"cannot {action} log '{path}': unknown format {shown}; accepted: {', '.join(accepted)}"
        )
    return key


class LogFile:
    """An open log (see `open_log`): iterate once for `FrameBatch`es; ``stats`` counts as it goes."""

    def __init__(self, path: str | os.PathLike[str], chunk_lines: int, **reader_kwargs: Any) -> None:
        self.path = Path(path)
        self.format = _format_of(self.path, READ_SUFFIXES, "read")
        if chunk_lines < 1:
            raise CanmonError(f"chunk_lines must be at least 1, got {chunk_lines}")
        self.stats = LogStats(str(self.path), self.format)
        self._chunk_lines = chunk_lines
        self._started = False
        self._closed = False
        self._stream: IO[Any] | None = None
        self._reader: MessageReader | None = None
        self._batches: Iterator[FrameBatch] = iter(())
        self._batches = self._open(reader_kwargs)

    def _open(self, kwargs: dict[str, Any]) -> Iterator[FrameBatch]:
        if self.format in (".log", ".log.gz"):
            self._stream = _open_binary(self.path, buffered=False)
            return _iter_chunks(self._stream, self._chunk_lines)
        reader_cls = _PYCAN_READERS[self.format.removesuffix(".gz")]
        source: _TextFrames | _BinaryFrames
        try:
            if issubclass(reader_cls, TextIOMessageReader):
                self._stream = io.TextIOWrapper(_open_binary(self.path), encoding="utf-8", errors="replace")
                source = _TextFrames(reader_cls, _CountingLines(self._stream), kwargs)
            elif reader_cls is can.SqliteReader or reader_cls is can.MF4Reader:
                if not self.path.is_file():
                    raise LogFormatError(f"cannot open log '{self.path}': no such file")
                self._reader = reader_cls(self.path, **kwargs)  # type: ignore[call-arg, arg-type]
                source = _BinaryFrames(self._reader)
            else:
                self._stream = _open_binary(self.path)
                self._reader = reader_cls(self._stream, **kwargs)  # type: ignore[call-arg, arg-type]
                size = None if self.format.endswith(".gz") else self.path.stat().st_size
                source = _BinaryFrames(self._reader, size)
        except LogFormatError:
            self.close()
            raise
        except Exception as exc:  # python-can's constructors and header parsers raise many types
            self.close()
            raise LogFormatError(
                f"cannot read log '{self.path}' as {self.format}: {type(exc).__name__}: {exc}"
            ) from None
        return _batches_of(source, self._chunk_lines)

    def __iter__(self) -> Iterator[FrameBatch]:
        if self._started:
            raise CanmonError(f"log '{self.path}' was already read; open it again to re-read it")
        self._started = True
        for batch in self._batches:
            self.stats.add(batch)
            yield batch
        self.close()

    def messages(self) -> Iterator[can.Message]:
        """The frames as `can.Message`s, batch by batch."""
        for batch in self:
            yield from batch.to_messages()

    def close(self) -> None:
        """Close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        close = getattr(self._batches, "close", None)
        if close is not None:
            close()
        if self._reader is not None:
            self._reader.stop()
        if self._stream is not None:
            self._stream.close()

    def __enter__(self) -> LogFile:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def open_log(
    path: str | os.PathLike[str], *, chunk_lines: int = DEFAULT_CHUNK_LINES, **reader_kwargs: Any
) -> LogFile:
    """Open a CAN log of any `READ_SUFFIXES` format for reading in batches of ``chunk_lines``.

    ``reader_kwargs`` go to python-can's reader (e.g. ``relative_timestamp=False`` for ASC). Raises
    `LogFormatError` for an unknown suffix, a file that cannot be opened, or a broken binary header.
    """
    return LogFile(path, chunk_lines, **reader_kwargs)


@dataclass(frozen=True)
class LogReadResult:
    """A whole log: all frames in one batch and the counts."""

    frames: FrameBatch
    stats: LogStats


def read_log(
    path: str | os.PathLike[str], *, chunk_lines: int = DEFAULT_CHUNK_LINES, **reader_kwargs: Any
) -> LogReadResult:
    """Read a whole log into memory (see `open_log`)."""
    with open_log(path, chunk_lines=chunk_lines, **reader_kwargs) as log:
        batches = list(log)
    return LogReadResult(FrameBatch.concatenate(batches), log.stats)


# ---------------------------------------------------------------------------------------------------
# writing


class LogWriter:
    """A python-can log writer (`can.Logger`) whose I/O errors surface as `CanmonError` naming the file."""

    def __init__(self, path: str | os.PathLike[str], **writer_kwargs: Any) -> None:
        self.path = Path(path)
        self.format = _format_of(self.path, WRITE_SUFFIXES, "write")
        self._failed = False
        self._closed = False
        try:
            self._writer: MessageWriter = can.Logger(self.path, **writer_kwargs)
        except NotImplementedError as exc:
            raise LogFormatError(f"cannot write log '{self.path}': {exc}") from None
        except (OSError, ValueError) as exc:
            detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise CanmonError(f"cannot create log '{self.path}': {detail}") from None

    @property
    def closed(self) -> bool:
        """True after `close`."""
        return self._closed

    def _fail(self, exc: OSError | ValueError, action: str) -> CanmonError:
        self._failed = True
        detail = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return CanmonError(f"{action} log '{self.path}' failed: {detail}")

    def write(self, msg: can.Message) -> None:
        """Write one frame."""
        if self._closed:
            raise CanmonError(f"log writer for '{self.path}' is closed")
        try:
            self._writer.on_message_received(msg)
        except (OSError, ValueError) as exc:
            raise self._fail(exc, "writing") from exc

    def write_messages(self, msgs: Iterable[can.Message]) -> int:
        """Write frames; returns how many."""
        count = 0
        for msg in msgs:
            self.write(msg)
            count += 1
        return count

    def write_batch(self, batch: FrameBatch) -> int:
        """Write a batch's frames; returns how many."""
        return self.write_messages(batch.to_messages())

    def close(self) -> None:
        """Flush and close (idempotent). A flush error raises, unless a write error was raised before."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.stop()
        except (OSError, ValueError) as exc:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                self._writer.file.close()  # type: ignore[attr-defined]
            if not self._failed:
                raise self._fail(exc, "closing") from exc

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except CanmonError as close_error:  # the body's error wins; keep this one as a note
            if hasattr(exc, "add_note"):
                exc.add_note(str(close_error))


def open_writer(path: str | os.PathLike[str], **writer_kwargs: Any) -> LogWriter:
    """Open a log for writing, format by suffix (`WRITE_SUFFIXES`); ``writer_kwargs`` go to python-can."""
    return LogWriter(path, **writer_kwargs)
