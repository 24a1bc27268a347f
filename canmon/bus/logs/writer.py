"""Writing a log: `open_writer` gives a `LogWriter` over python-can's writer for the file's suffix."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

import can
from can.io.generic import MessageWriter

from canmon.bus.logs.batch import FrameBatch
from canmon.bus.logs.formats import WRITE_SUFFIXES, format_of
from canmon.errors import CanmonError, LogFormatError

__all__ = ["LogWriter", "open_writer"]


class LogWriter:
    """A python-can log writer (`can.Logger`) whose I/O errors surface as `CanmonError` naming the file."""

    def __init__(self, path: str | os.PathLike[str], **writer_kwargs: Any) -> None:
        self.path = Path(path)
        self.format = format_of(self.path, WRITE_SUFFIXES, "write")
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
