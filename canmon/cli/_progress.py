"""A progress bar for long work (``canmon replay`` of a log, ``canmon emulate --fast``), drawn on stderr
only where stderr is a terminal: a pipe, a file or a test's capture sees nothing of it.

rich (a runtime dependency, as the live table's) draws it, imported only where a bar is drawn. A caller
asks :meth:`Progress.due` as often as it likes (a clock read) and computes what it passes to
:meth:`Progress.update` only then: the bar changes at most four times a second, whatever the work's pace.
The bar goes when the work ends (transient), so the summary printed after it stands alone.
"""

from __future__ import annotations

import sys
import time
from types import TracebackType
from typing import IO, Any

__all__ = ["Progress"]

INTERVAL_S = 0.25  # between two updates of the bar


class Progress:
    """A bar of ``description``, ``done`` of ``total`` (None: not known, the bar pulses), a note beside it
    ('t=1834 s'), the time taken and the time left; a context manager, its close idempotent.

    ``force_terminal``: draw it (True) or not (False) whatever ``stream`` (default: ``sys.stderr``) is."""

    def __init__(self, description: str, total: float | None, *, stream: IO[str] | None = None,
                 force_terminal: bool | None = None) -> None:
        self.description = description
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.shown = _is_terminal(self.stream) if force_terminal is None else force_terminal
        self._bar: Any = None  # rich.progress.Progress while drawn
        self._task: Any = None
        self._next = 0.0  # monotonic time of the next update
        self._closed = False

    def __enter__(self) -> Progress:
        if self.shown and self._bar is None and not self._closed:
            from rich.console import Console
            from rich.progress import BarColumn, TaskProgressColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
            from rich.progress import Progress as Bar

            console = Console(file=self.stream, force_terminal=True)
            self._bar = Bar(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                            TextColumn("{task.fields[note]}"), TimeElapsedColumn(), TextColumn("elapsed,"),
                            TimeRemainingColumn(), TextColumn("left"), console=console, transient=True,
                            refresh_per_second=4,
                            # what is printed on stderr meanwhile goes above the bar; stdout is left
                            # alone (piped to a file, it must not land on the terminal)
                            redirect_stdout=False, redirect_stderr=True)
            self._task = self._bar.add_task(self.description, total=self.total, note="")
            self._bar.start()
            self._next = time.monotonic() + INTERVAL_S
        return self

    def due(self) -> bool:
        """Whether an :meth:`update` now would change the bar (never where no bar is drawn)."""
        return self._bar is not None and time.monotonic() >= self._next

    def update(self, done: float, note: str = "") -> None:
        """Show ``done`` (of ``total``) and ``note``."""
        if self._bar is None:
            return
        self._bar.update(self._task, completed=done, note=note)
        self._next = time.monotonic() + INTERVAL_S

    def close(self) -> None:
        """Take the bar off the terminal (idempotent)."""
        self._closed = True
        bar, self._bar = self._bar, None
        if bar is not None:
            bar.stop()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _is_terminal(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or closed
        return False
