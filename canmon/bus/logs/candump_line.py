"""One ``candump -L`` line, parsed the way can-utils' ``parse_canframe`` (lib.c) reads it.

A frame line is ``(sec.usec) iface ID#DATA`` with an optional ``R`` or ``T`` (received, sent): 3 hex
digits of ID are a standard frame, 8 an extended one, and an extended ID with 0x20000000 set an error
frame. ``ID#R``, ``ID#R5``, ``ID#R8_X`` are remote frames, ``ID##<flags><data>`` CAN FD (flags nibble:
BRS=1, ESI=2), ``ID#<8 bytes>_X`` a classic frame with a raw DLC. Data bytes may be separated by
``.``. Blank lines, and lines not starting with ``(`` that hold nothing frame-like (comments,
``DROPCOUNT``), are skipped.

candump's screen output (without ``-L``) is read too, when it has timestamps: ``(sec.usec)  iface
ID   [len]  AA BB ...`` from ``candump -ta`` (absolute), ``-tz`` (from zero) or ``-td`` (delta to the
line before), with ``-x``'s ``RX B E`` columns and ``-a``'s ASCII or an ``ERRORFRAME`` tail ignored;
such a line is rewritten to its ``-L`` form and parsed as one. Its `Frame` says ``relative`` where
the seconds have fewer than 10 digits (``-tz``, ``-td``; ``-ta`` prints 10): the reader decides
which of the two the file holds (`canmon.bus.logs.candump`). A screen line without a timestamp
(plain ``candump can0``) is malformed: the monitor needs each frame's time, and the line order alone
would hide the very gaps (lost frames, silent sensors) it is there to see. Record with ``candump -L``
(or ``-l``) or ``candump -ta`` instead.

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
    "NO_TIMESTAMP",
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
# candump's screen line: "(ts)  iface  [RX|TX B|- E|-]  ID  [len] or [nn] or {X}  data  ['ascii'|ERRORFRAME]"
_SCREEN: Final = re.compile(
    r"(?:\((?P<ts>[^()]*)\)[ \t]+)?(?P<iface>[^\s(]\S*)[ \t]+"
    r"(?:(?P<dir>[RT]X)[ \t]+(?P<brs>[B-])[ \t]+(?P<esi>[E-])[ \t]+)?"
    r"(?P<id>\S+)[ \t]+(?:\[(?P<len>[^\]]*)\]|\{(?P<raw>[^}]*)\})(?P<rest>.*)"
)
_SCREEN_ID: Final = re.compile(r"[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8}")
_SCREEN_LEN: Final = re.compile(r"[0-9]{1,2}")
_BYTE: Final = re.compile(r"[0-9A-Fa-f]{2}")
_DATE_TIMESTAMP: Final = re.compile(r"[0-9]{4}-[0-9]{2}-[0-9]{2} [0-9:]+\.[0-9]+")
#: Why a screen line without a timestamp is not read, and what to record instead.
NO_TIMESTAMP: Final = (
    "candump output without timestamps: the monitor needs each frame's time; "
    "record with 'candump -L can0 > flight.log' (or 'candump -l can0') or 'candump -ta can0 > flight.log'"
)
_ABSOLUTE_DIGITS: Final = 10  # candump -ta prints the seconds as %010lu; -td and -tz as %03lu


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
    relative: bool = False  # candump -td or -tz: the reader places it in time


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
    if ("[" in t or "{" in t) and not t.startswith(_COMMENT_STARTS):
        screen = _parse_screen_line(t, line)
        if screen is not None:
            return screen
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


def _parse_screen_line(t: str, line: int) -> Frame | None:
    """A line of candump's screen output (see the module's docstring); None where it is not one."""
    m = _SCREEN.fullmatch(t)
    if m is None:
        return None
    ts, can_id, length, raw = m.group("ts"), m.group("id"), m.group("len"), m.group("raw")
    if ts is None:
        if _SCREEN_ID.fullmatch(can_id) and (length is None or _SCREEN_LEN.fullmatch(length)):
            raise MalformedLine(NO_TIMESTAMP)
        return None  # free text with brackets: a comment to canplayer
    if _DATE_TIMESTAMP.fullmatch(ts):
        raise MalformedLine(f"timestamp ({ts[:30]}) is candump -tA's local date; record with -ta "
                            "(seconds since the epoch), -tz or -L")
    seconds = ts.partition(".")[0]
    if _SCREEN_ID.fullmatch(can_id) is None:
        raise MalformedLine(f"ID {can_id[:12]!r} must have 3 (standard) or 8 (extended) hex digits")
    fd = False
    if raw is not None:  # candump -8: {X}, the raw DLC of a classic frame
        if len(raw) != 1 or raw not in _HEX_DIGITS:
            raise MalformedLine(f"raw DLC {{{raw[:4]}}} is not one hex digit")
        n_bytes = min(int(raw, 16), CLASSIC_MAX_LEN)
    else:
        if _SCREEN_LEN.fullmatch(length) is None:
            raise MalformedLine(f"length [{length[:4]}] is not 1 (classic) or 2 (CAN FD) decimal digits")
        fd, n_bytes = len(length) == 2, int(length)
    tokens = m.group("rest").split()
    if tokens == ["remote", "request"]:
        if fd:
            raise MalformedLine("a CAN FD frame cannot be a remote request")
        frame = f"{can_id}#R{n_bytes}"
    else:
        data = tokens[:n_bytes]
        if len(data) < n_bytes or not all(_BYTE.fullmatch(b) for b in data):
            raise MalformedLine(f"length {n_bytes} needs {n_bytes} data bytes as hex pairs, got "
                                f"{' '.join(tokens[:n_bytes])[:30]!r}")
        tail = tokens[n_bytes:]
        if tail and not (tail[0][0] in "'`" or tail == ["ERRORFRAME"]):
            raise MalformedLine(f"unexpected text {' '.join(tail)[:20]!r} after the data")
        if fd:
            flags = (CANFD_BRS if m.group("brs") == "B" else 0) | (CANFD_ESI if m.group("esi") == "E" else 0)
            frame = f"{can_id}##{flags:X}{''.join(data)}"
        else:
            frame = f"{can_id}#{''.join(data)}"
            if raw is not None and int(raw, 16) > CLASSIC_MAX_LEN:
                frame += f"_{raw}"
    direction = {"RX": " R", "TX": " T", None: ""}[m.group("dir")]
    parsed = parse_line(f"({ts}) {m.group('iface')} {frame}{direction}", line)
    assert parsed is not None  # a '(' line with a frame is a frame or malformed
    return parsed._replace(relative=len(seconds) < _ABSOLUTE_DIGITS)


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
