"""The data model of a read log: `FrameBatch` (one chunk of frames as arrays), `BadLine`, `LogStats`."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final

import can
import numpy as np
import numpy.typing as npt

__all__ = [
    "CLASSIC_MAX_LEN",
    "CUT_LINE",
    "DEFAULT_CHUNK_LINES",
    "TEXT_LIMIT",
    "BadLine",
    "BoolArray",
    "Float64Array",
    "FrameBatch",
    "LogStats",
]

CLASSIC_MAX_LEN: Final = 8  # data bytes of a classic frame: the narrowest a batch's ``data`` is
DEFAULT_CHUNK_LINES: Final = 65536  # lines (or frames, where there are no lines) per batch
TEXT_LIMIT: Final = 80  # characters of a bad line kept in its record
CUT_LINE: Final = "last line has no newline: the file was cut here (truncated?)"  # the reason, for every format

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


@dataclass(eq=False)
class FrameBatch:
    """Frames of one chunk as arrays, one row per frame; ``dlc`` is the number of data bytes.

    ``data`` is (n, width), zero-padded, width = max(8, longest frame). ``dlc`` of a remote frame is
    the requested length (its data row is zeros). ``line_number`` is 1-based (0: no lines, e.g. BLF).
    ``malformed``, ``skipped`` and ``lines`` account for the chunk's lines that gave no frame;
    ``first_skipped`` is the first skipped line that is not blank, where the reader keeps it.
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
    first_skipped: BadLine | None = None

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
            first_skipped=next((b.first_skipped for b in batches if b.first_skipped is not None), None),
        )

    def _take(self, order: npt.NDArray[np.intp]) -> FrameBatch:
        """Rows in ``order`` (accounting kept)."""
        rows = {name: getattr(self, name)[order] for name in ("timestamp", "arbitration_id", *self._FLAGS)}
        return FrameBatch(
            **rows,
            dlc=self.dlc[order], data=self.data[order], channel=self.channel[order],
            line_number=self.line_number[order], malformed=self.malformed, skipped=self.skipped,
            lines=self.lines, first_skipped=self.first_skipped,
        )  # fmt: skip


@dataclass
class LogStats:
    """Counts of one log read so far. ``malformed`` keeps the first ``max_records`` bad lines,
    ``first_skipped`` the first skipped line that is not blank (where the reader keeps it)."""

    path: str
    format: str
    lines: int = 0
    frames: int = 0
    skipped: int = 0
    malformed_count: int = 0
    malformed: list[BadLine] = field(default_factory=list)
    max_records: int = 10_000
    first_skipped: BadLine | None = None

    def add(self, batch: FrameBatch) -> None:
        """Count one batch."""
        self.lines += batch.lines
        self.frames += len(batch)
        self.skipped += batch.skipped
        if self.first_skipped is None:
            self.first_skipped = batch.first_skipped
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
