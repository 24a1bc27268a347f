"""python-can's readers (ASC, BLF, TRC, CSV, MF4, SQLite) as sources of batches that never raise.

A text reader reads through `CountingLines`, so each frame and each error has its line number. When
a reader raises mid-file the frames read so far are kept and the error recorded; a text reader is
restarted after the bad line, a binary one ends the file there.
"""

from __future__ import annotations

import zlib
from collections import deque
from collections.abc import Iterable, Iterator
from typing import IO, Any, Final

import can
from can.io.generic import MessageReader

from canmon.bus.logs.batch import CUT_LINE, TEXT_LIMIT, BadLine, FrameBatch

__all__ = ["PYCAN_READERS", "BinaryFrames", "CountingLines", "TextFrames", "batches_of"]

#: python-can's reader for each suffix (a ``.gz`` is read through the one for the suffix before it).
PYCAN_READERS: Final[dict[str, type[MessageReader]]] = {
    ".asc": can.ASCReader,
    ".blf": can.BLFReader,
    ".csv": can.CSVReader,
    ".db": can.SqliteReader,
    ".mf4": can.MF4Reader,
    ".trc": can.TRCReader,
}


class CountingLines:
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

    def __iter__(self) -> CountingLines:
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


_MAX_CONSECUTIVE_ERRORS = 1000  # errors without a frame between them before a text reader is given up
_BLF_OPEN_HEADER_SIZE: Final = 144  # python-can's BLFWriter puts this file size in the header until it closes


class TextFrames:
    """(message, line number) pairs of a python-can text reader, restarted after each bad line.

    The restarted reader first re-reads the header (the lines before the first frame), then goes on
    after the bad line; it stops when it fails without reading further, or after too many errors.
    """

    def __init__(
        self, reader_cls: type[MessageReader], lines: CountingLines, kwargs: dict[str, Any]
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


class BinaryFrames:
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


def batches_of(source: TextFrames | BinaryFrames, chunk: int) -> Iterator[FrameBatch]:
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
