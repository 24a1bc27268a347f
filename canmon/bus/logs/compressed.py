"""Opening a log's bytes: plain, or gunzipped as they are read when the name ends in ``.gz``."""

from __future__ import annotations

import io
import zlib
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

from canmon.errors import LogFormatError

__all__ = ["disk_position", "open_binary"]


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


def open_binary(path: Path, buffered: bool = True) -> IO[bytes]:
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


def disk_position(stream: IO[Any]) -> int | None:
    """How far reading ``stream`` (from `open_binary`, or a text wrapper of it) has got into the file on
    disk, in bytes, read-ahead included (of a ``.gz``: its compressed bytes); None once it is closed."""
    f: Any = getattr(stream, "buffer", stream)  # a text wrapper's bytes
    f = getattr(f, "raw", f)  # a buffered reader's file
    if isinstance(f, _Gunzip):
        f = f._raw
    try:
        return int(f.tell())
    except (ValueError, OSError):  # closed
        return None
