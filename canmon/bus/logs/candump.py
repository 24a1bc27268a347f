"""The ``candump -L`` reader (``.log``, ``.log.gz``): whole chunks of lines parsed with numpy.

candump's screen output with timestamps (``candump -ta``, ``-tz``, ``-td``) is read line by line
(`canmon.bus.logs.candump_line`); `_RelativeTimes` tells ``-tz`` from ``-td``.

canmon parses candump itself because python-can's reader is about 35x slower per line
(tools/bench/bench_logs.py) and rejects lines can-utils accepts (dotted data, raw DLC, ``DROPCOUNT``).

A chunk of lines is grouped by line length. A group of at least `_MIN_FAST_GROUP` lines is parsed
at once as rows of bytes against the fixed-width layout of its first line (the common classic and
CAN FD lines), trying up to `_MAX_LAYOUTS` layouts; every other line, and every row that breaks its
layout, goes through the per-line parser (`canmon.bus.logs.candump_line`). The frames are put back
in line order.

Timestamps are parsed as integers (seconds and fraction digits) and divided once, so each is the
float64 nearest to the logged decimal, identical to ``float("sec.usec")``. float64 resolves about
0.24 us at Unix times (~1.7e9 s), so the microsecond digits survive; ``np.round(ts * 1e6)`` gives
the exact integer microseconds back.
"""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Final, cast

import numpy as np
import numpy.typing as npt

from canmon.bus.logs.batch import (
    CLASSIC_MAX_LEN,
    CUT_LINE,
    DEFAULT_CHUNK_LINES,
    TEXT_LIMIT,
    BadLine,
    BoolArray,
    FrameBatch,
)
from canmon.bus.logs.candump_line import (
    CAN_EFF_MASK,
    CAN_ERR_FLAG,
    CAN_SFF_MASK,
    CANFD_BRS,
    CANFD_ESI,
    FD_MAX_LEN,
    Frame,
    MalformedLine,
    frames_to_batch,
    parse_line,
)
from canmon.bus.logs.compressed import open_binary
from canmon.errors import CanmonError

__all__ = ["iter_candump_batches"]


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


class _RelativeTimes:
    """Places candump ``-tz`` and ``-td`` screen lines in time, once per file.

    Both print the first frame as 0 and the seconds as ``%03lu``; ``-tz`` counts from the first
    frame, ``-td`` from the line before. The first chunk with such lines decides: times that go
    backwards, or that all repeat one gap after the first, are ``-td``'s deltas (summed in whole
    microseconds); times that never go back are ``-tz``'s, used as they are. A first chunk of
    only two or three such lines may be too few to tell (the default chunk is 65,536 lines).
    """

    def __init__(self) -> None:
        self.delta: bool | None = None
        self._micros = 0

    def place(self, frames: list[Frame]) -> list[Frame]:
        relative = [round(f.timestamp * 1e6) for f in frames if f.relative]
        if not relative:
            return frames
        if self.delta is None:
            steps = relative[1:]
            backwards = any(b < a for a, b in zip(relative, steps))
            self.delta = backwards or (len(steps) >= 2 and len(set(steps)) == 1)
        if not self.delta:
            return frames
        out = []
        for f in frames:
            if f.relative:
                self._micros += round(f.timestamp * 1e6)
                f = f._replace(timestamp=self._micros / 1e6)
            out.append(f)
        return out


def _parse_chunk(
    buf: bytes, newlines: npt.NDArray[np.intp], first_line: int, at_eof: bool, fast: bool = True,
    times: _RelativeTimes | None = None,
) -> FrameBatch:
    """Parse whole lines in ``buf`` (``newlines``: positions of b"\\n"); a last line may lack one at EOF.

    ``fast=False`` parses every line with the per-line parser (the reference for the numpy path);
    ``times`` places candump ``-td`` / ``-tz`` lines (a new one per call where None).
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

    frames: list[Frame] = []
    malformed: list[BadLine] = []
    skipped = 0
    first_skipped: BadLine | None = None
    for i in np.sort(np.concatenate(slow)).tolist():
        raw = buf[starts[i] : ends[i]]
        text = raw.decode("utf-8", errors="replace")
        try:
            frame = parse_line(text, i)
        except MalformedLine as exc:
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
            if first_skipped is None and text.strip():
                first_skipped = BadLine(first_line + i, "skipped", text[:TEXT_LIMIT])
        else:
            frames.append(frame)
    if frames:
        parts.append(frames_to_batch((times or _RelativeTimes()).place(frames)))
    batch = parts[0] if len(parts) == 1 else FrameBatch.concatenate(parts)
    if len(parts) > 1:
        batch = batch._take(np.argsort(batch.line_number, kind="stable"))
    batch.line_number = batch.line_number + first_line
    batch.malformed, batch.skipped, batch.lines = malformed, skipped, n_lines
    batch.first_skipped = first_skipped
    return batch


def _iter_chunks(stream: IO[bytes], chunk_lines: int, fast: bool = True) -> Iterator[FrameBatch]:
    """Read ``stream`` in chunks of ``chunk_lines`` lines and parse each."""
    block = max(4096, min(chunk_lines * 64, 1 << 22))
    pending: list[bytes] = []
    pending_newlines: list[npt.NDArray[np.intp]] = []
    size = count = 0
    first_line, eof = 1, False
    read_error: str | None = None
    times = _RelativeTimes()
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
        batch = _parse_chunk(buf, newlines, first_line, at_eof, fast, times)
        first_line += batch.lines
        if at_eof and read_error is not None:
            batch.malformed.append(BadLine(first_line, read_error))
        yield batch
        if at_eof:
            return


def iter_candump_batches(
    source: str | os.PathLike[str] | IO[bytes], chunk_lines: int = DEFAULT_CHUNK_LINES
) -> Iterator[FrameBatch]:
    """Read a ``candump -L`` log (path, ``.gz`` by suffix, or binary stream) in batches of lines.

    Raises `LogFormatError` at once for a file that cannot be opened; bad lines are recorded in the
    batches, never raised.
    """
    if chunk_lines < 1:
        raise CanmonError(f"chunk_lines must be at least 1, got {chunk_lines}")
    if isinstance(source, (str, os.PathLike)):
        return _closing(open_binary(Path(source), buffered=False), chunk_lines)
    return _iter_chunks(source, chunk_lines)


def _closing(stream: IO[bytes], chunk_lines: int) -> Iterator[FrameBatch]:
    with stream:
        yield from _iter_chunks(stream, chunk_lines)
