"""Log formats by file name: the suffixes canmon reads and writes, and the one that names a file."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Final

from canmon.errors import LogFormatError

__all__ = ["READ_SUFFIXES", "WRITE_SUFFIXES", "format_of"]

#: Suffixes `open_log` reads: ``.log`` with canmon's candump reader, the rest with python-can's readers.
READ_SUFFIXES: Final = (
    ".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db",
    ".log.gz", ".asc.gz", ".blf.gz", ".trc.gz", ".csv.gz",
)  # fmt: skip
#: Suffixes `open_writer` writes (python-can's `can.Logger`; gzip only for text formats).
WRITE_SUFFIXES: Final = (
    ".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".db", ".log.gz", ".asc.gz", ".trc.gz", ".csv.gz",
)  # fmt: skip


def format_of(path: Path, accepted: Sequence[str], action: str) -> str:
    """The format of ``path``: its last suffix in lower case, the last two for ``.gz``.

    Raises `LogFormatError` quoting it and the ``accepted`` ones when it is not one of them; ``action``
    ("read", "write") says what was tried.
    """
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
