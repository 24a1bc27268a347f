"""Reading a log of any format: `open_log` (batch by batch) and `read_log` (all at once).

The format comes from the file name: ``.log`` and ``.log.gz`` go to canmon's candump reader, the
rest to python-can's readers (`canmon.bus.logs.pycan`).
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import can
from can.io.generic import MessageReader, TextIOMessageReader

from canmon.bus.logs.batch import DEFAULT_CHUNK_LINES, FrameBatch, LogStats
from canmon.bus.logs.candump import iter_candump_batches
from canmon.bus.logs.compressed import disk_position, open_binary
from canmon.bus.logs.formats import READ_SUFFIXES, format_of
from canmon.bus.logs.pycan import PYCAN_READERS, BinaryFrames, CountingLines, TextFrames, batches_of
from canmon.errors import CanmonError, LogFormatError

__all__ = ["LogFile", "LogReadResult", "open_log", "read_log"]


class LogFile:
    """An open log (see `open_log`): iterate once for `FrameBatch`es; ``stats`` counts as it goes."""

    def __init__(self, path: str | os.PathLike[str], chunk_lines: int, **reader_kwargs: Any) -> None:
        self.path = Path(path)
        self.format = format_of(self.path, READ_SUFFIXES, "read")
        if chunk_lines < 1:
            raise CanmonError(f"chunk_lines must be at least 1, got {chunk_lines}")
        self.stats = LogStats(str(self.path), self.format)
        self._chunk_lines = chunk_lines
        self._started = False
        self._closed = False
        self._stream: IO[Any] | None = None
        self._size: int | None = None  # on disk, once asked (bytes_read)
        self._read = 0  # bytes read, when last asked
        self._reader: MessageReader | None = None
        self._batches: Iterator[FrameBatch] = iter(())
        self._batches = self._open(reader_kwargs)

    def _open(self, kwargs: dict[str, Any]) -> Iterator[FrameBatch]:
        if self.format in (".log", ".log.gz"):
            self._stream = open_binary(self.path, buffered=False)
            return iter_candump_batches(self._stream, self._chunk_lines)
        reader_cls = PYCAN_READERS[self.format.removesuffix(".gz")]
        source: TextFrames | BinaryFrames
        try:
            if issubclass(reader_cls, TextIOMessageReader):
                self._stream = io.TextIOWrapper(open_binary(self.path), encoding="utf-8", errors="replace")
                source = TextFrames(reader_cls, CountingLines(self._stream), kwargs)
            elif reader_cls is can.SqliteReader or reader_cls is can.MF4Reader:
                if not self.path.is_file():
                    raise LogFormatError(f"cannot open log '{self.path}': no such file")
                self._reader = reader_cls(self.path, **kwargs)  # type: ignore[call-arg, arg-type]
                source = BinaryFrames(self._reader)
            else:
                self._stream = open_binary(self.path)
                self._reader = reader_cls(self._stream, **kwargs)  # type: ignore[call-arg, arg-type]
                size = None if self.format.endswith(".gz") else self.path.stat().st_size
                source = BinaryFrames(self._reader, size)
        except LogFormatError:
            self.close()
            raise
        except Exception as exc:  # python-can's constructors and header parsers raise many types
            self.close()
            raise LogFormatError(
                f"cannot read log '{self.path}' as {self.format}: {type(exc).__name__}: {exc}"
            ) from None
        return batches_of(source, self._chunk_lines)

    def __iter__(self) -> Iterator[FrameBatch]:
        if self._started:
            raise CanmonError(f"log '{self.path}' was already read; open it again to re-read it")
        self._started = True
        for batch in self._batches:
            self.stats.add(batch)
            yield batch
        self.close()

    def bytes_read(self) -> tuple[int, int] | None:
        """(bytes read so far, the file's size on disk), for a progress bar: once the file is closed, the
        last read; None where python-can's reader opens the file itself (``.mf4``, ``.db``)."""
        if self._stream is None:
            return None
        if self._size is None:
            self._size = self.path.stat().st_size
        done = disk_position(self._stream) if not self._closed else None
        self._read = self._read if done is None else done
        return self._read, self._size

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
