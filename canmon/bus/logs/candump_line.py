"""One ``candump -L`` line, parsed the way can-utils' ``parse_canframe`` (lib.c) reads it.

A frame line is ``(sec.usec) iface ID#DATA`` with an optional ``R`` or ``T`` (received, sent): 3 hex
digits of ID are a standard frame, 8 an extended one, and an extended ID with 0x20000000 set an error
frame. ``ID#R``, ``ID#R5``, ``ID#R8_X`` are remote frames, ``ID##<flags><data>`` CAN FD (flags nibble:
BRS=1, ESI=2), ``ID#<8 bytes>_X`` a classic frame with a raw DLC. Data bytes may be separated by
``.``. Blank lines, and lines not starting with ``(`` that hold nothing frame-like (comments,
``DROPCOUNT``), are skipped.

This is the reference grammar: `canmon.bus.logs.candump` parses the common fixed-width lines with
numpy and every other line here, and its tests check that both give the same frames.
"""

from __future__ import annotations

import re
from typing import Final, NamedTuple

import numpy as np

from canmon.bus.logs.batch import CLASSIC_MAX_LEN, FrameBatch

__all__ = [
    "CANFD_BRS",
    "CANFD_ESI",
    "CAN_EFF_MASK",
    "CAN_ERR_FLAG",
    "CAN_SFF_MASK",
    "FD_MAX_LEN",
    "Frame",
    "MalformedLine",
    "frames_to_batch",
    "parse_line",
]

CAN_SFF_MASK: Final = 0x7FF
CAN_EFF_MASK: Final = 0x1FFFFFFF
CAN_ERR_FLAG: Final = 0x20000000
CANFD_BRS: Final = 0x01
CANFD_ESI: Final = 0x02
FD_MAX_LEN: Final = 64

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


class MalformedLine(Exception):
    """A candump line broke the grammar: the message is the reason."""


class Frame(NamedTuple):
    """One parsed frame; ``line`` is the 0-based index of its line in the chunk."""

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
        raise MalformedLine(f"timestamp {text[:30]!r} is not '(seconds.fraction)' in decimal digits")
    sec, frac = m.groups()
    return int(sec + frac) / 10 ** len(frac)  # exact integers, one correctly rounded division


def _parse_data(text: str, max_len: int, kind: str) -> bytes:
    if _DATA.fullmatch(text) is None:
        if _HEX_CHARS.fullmatch(text) is None:
            raise MalformedLine(f"bad hex digit in data {text[:20]!r}")
        digits = len(text.replace(".", ""))
        if digits % 2:
            raise MalformedLine(f"odd number of hex digits ({digits}) in data")
        raise MalformedLine("misplaced '.' separator in data (allowed before a byte and at the end)")
    data = bytes.fromhex(text.replace(".", ""))
    if len(data) > max_len:
        raise MalformedLine(f"{kind} frame has {len(data)} data bytes (max {max_len})")
    return data


def parse_line(text: str, line: int) -> Frame | None:
    """One candump line (0-based index ``line``): a `Frame`, or None if skipped; raises `MalformedLine`."""
    if _CONTROL.search(text):
        raise MalformedLine("control character or binary data in line")
    t = text.strip(" \t")
    if not t:
        return None
    if t[0] != "(":
        if t.startswith(_COMMENT_STARTS) or _FRAME_TOKEN.search(t) is None:
            return None  # comment to canplayer (DROPCOUNT, free text)
        raise MalformedLine("frame-like line does not start with '(' (timestamp lost?)")
    fields = _SPACES.split(t)
    if len(fields) not in (3, 4):
        raise MalformedLine(f"{len(fields)} fields, expected '(sec.usec) iface ID#DATA' and an optional R/T")
    rx = True
    if len(fields) == 4:
        if fields[3] not in ("R", "T", "r", "t"):
            raise MalformedLine(f"unexpected text {fields[3][:20]!r} after the frame (only R or T)")
        rx = fields[3] in ("R", "r")
    timestamp = _parse_timestamp(fields[0])
    frame = fields[2]
    hash_at = frame.find("#")
    if hash_at < 0:
        raise MalformedLine(f"no '#' between ID and data in {frame[:30]!r}")
    id_text, rest = frame[:hash_at], frame[hash_at + 1 :]
    if len(id_text) not in (3, 8):
        raise MalformedLine(f"ID {id_text[:12]!r} must have 3 (standard) or 8 (extended) hex digits")
    if _HEX_ID.fullmatch(id_text) is None:
        raise MalformedLine(f"bad hex digit in ID {id_text!r}")
    can_id = int(id_text, 16)
    extended = len(id_text) == 8
    error = extended and bool(can_id & CAN_ERR_FLAG)
    if error:
        extended, can_id = False, can_id & CAN_EFF_MASK
    elif extended and can_id > CAN_EFF_MASK:
        raise MalformedLine(f"extended ID 0x{can_id:08X} has more than 29 bits")
    elif not extended and can_id > CAN_SFF_MASK:
        raise MalformedLine(f"standard ID 0x{can_id:03X} has more than 11 bits")
    fd = brs = esi = remote = False
    if rest[:1] in ("R", "r"):
        if error:
            raise MalformedLine("an error frame (ID with 0x20000000) cannot be a remote frame")
        m = _REMOTE.fullmatch(rest)
        if m is None:
            raise MalformedLine(f"bad remote frame length {rest[:8]!r}: expected R, R0..R8 or R8_X")
        remote, data, dlc = True, b"", int(m.group(1) or "0")
    elif rest[:1] == "#":
        if error:
            raise MalformedLine("an error frame (ID with 0x20000000) cannot be a CAN FD frame")
        if len(rest) < 2 or rest[1] not in _HEX_DIGITS:
            raise MalformedLine("CAN FD flags nibble after '##' missing or not hex")
        flags = int(rest[1], 16)
        fd, brs, esi = True, bool(flags & CANFD_BRS), bool(flags & CANFD_ESI)
        data = _parse_data(rest[2:], FD_MAX_LEN, "CAN FD")
        dlc = len(data)
    else:
        raw_dlc = len(rest) >= 2 and rest[-2] == "_"
        data = _parse_data(rest[:-2] if raw_dlc else rest, CLASSIC_MAX_LEN, "classic")
        if raw_dlc and (len(data) != CLASSIC_MAX_LEN or _HEX_ID.fullmatch(rest[-1]) is None):
            raise MalformedLine(f"raw DLC suffix {rest[-2:]!r} needs 8 data bytes and one hex digit")
        dlc = len(data)
    return Frame(line, timestamp, can_id, extended, remote, error, fd, brs, esi, rx, dlc, data, fields[1])


def frames_to_batch(frames: list[Frame]) -> FrameBatch:
    """Pack parsed frames into a batch (line numbers as parsed: 0-based within the chunk)."""
    n = len(frames)
    width = max([CLASSIC_MAX_LEN, *(len(f.data) for f in frames)])
    data = np.zeros((n, width), dtype=np.uint8)
    for i, f in enumerate(frames):
        if f.data:
            data[i, : len(f.data)] = np.frombuffer(f.data, dtype=np.uint8)
    channel = np.empty(n, dtype=object)
    channel[:] = [f.channel for f in frames]
    cols = list(zip(*frames, strict=True)) if frames else [()] * len(Frame._fields)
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
