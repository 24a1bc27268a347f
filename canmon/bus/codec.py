"""Encode and decode the engine CAN frames against ``dbc/engine.dbc``, with AUTOSAR E2E profile 2.

The sensor and health messages carry the E2E profile 2 header: byte 0 is a CRC-8H2F over bytes
1..7 plus the data id ``frame_id & 0xFF``, the low nibble of byte 1 a counter that goes up by one
(mod 16) with every transmission of that message. :class:`Codec` encodes every message of the
layout through cantools; :meth:`Codec.decode_sensor_batch` decodes the three sensor messages with
numpy, CRC included, ~40x faster than cantools' ``decode_message`` without one
(``tools/bench/bench_codec.py``); it is the monitor's hot path.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import can
import cantools
import numpy as np
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage

from canmon.channels import CHANNELS, INDEX, messages
from canmon.errors import CanmonError, DbcError, InputError
from canmon.health import FAULTS, FaultClass, Health
from canmon.paths import DBC_DIR

__all__ = [
    "ALL_CHANNELS",
    "DEFAULT_DBC",
    "E2E_MESSAGES",
    "FAULT_CLEAR",
    "FAULT_INJECT",
    "HEALTH_MESSAGE",
    "LOAD_COUNTS",
    "LOAD_MESSAGE",
    "MONITOR_RESET",
    "SENSOR_MESSAGES",
    "STATUS_MESSAGE",
    "Codec",
    "FaultCommand",
    "FrameError",
    "MonitorState",
    "SensorBatch",
    "check_database",
    "counter_signal",
    "crc_signal",
    "crc8h2f_table",
    "e2e_crc",
    "frames_to_arrays",
    "health_signal",
    "load_dbc",
    "optional_signals",
    "required_signals",
]

DEFAULT_DBC = DBC_DIR / "engine.dbc"

SENSOR_MESSAGES: tuple[str, ...] = tuple(messages())
HEALTH_MESSAGE = "SensorHealth"
STATUS_MESSAGE = "MonitorStatus"
LOAD_MESSAGE = "MonitorLoad"  # optional: a DBC written before it was added has none, and gets none sent
FAULT_INJECT = "FaultInject"
FAULT_CLEAR = "FaultClear"
MONITOR_RESET = "MonitorReset"
E2E_MESSAGES: tuple[str, ...] = (*SENSOR_MESSAGES, HEALTH_MESSAGE)

ALL_CHANNELS = 255  # FaultClear / MonitorReset: every channel

STATUS_COUNTS: tuple[str, ...] = ("FramesReceived", "CrcErrors", "CounterErrors", "Timeouts")
# MonitorStatus counts that roll over (a running frame count: receivers take differences modulo the
# field's width, hil.soak checks it); the error counts saturate at their signal's maximum in the DBC
# instead, so that a receiver never reads 3,336 timeouts as 8 (3,336 mod 256)
STATUS_ROLLING: tuple[str, ...] = ("FramesReceived",)
# MonitorLoad counts (saturating, as the error counts): hops whose classification the live runner had the
# monitor skip to keep up, frames its bounded intake queue had to drop
LOAD_COUNTS: tuple[str, ...] = ("HopsSkipped", "FramesDropped")
FAULT_FIELDS: dict[str, str] = {  # FaultCommand field -> FaultInject signal
    "channel": "FaultInject_Channel",
    "fault": "FaultInject_Class",
    "magnitude": "FaultInject_Magnitude",
    "rate": "FaultInject_Rate",
    "frequency": "FaultInject_Frequency",
    "start_delay": "FaultInject_StartDelay",
    "duration": "FaultInject_Duration",
}


class MonitorState(IntEnum):
    """The monitor's own state, sent in ``MonitorStatus_State``."""

    starting = 0
    running = 1
    degraded = 2
    bus_error = 3
    stopped = 4
    model_mismatch = 5  # the bundle's models do not fit the engine heard: run canmon learn
    dbc_mismatch = 6  # one signal's values mostly beyond the DBC's range: the DBC is not the ECU's


class FrameError(CanmonError):
    """A frame cannot be decoded: unknown id, too short for its message, or a value out of its table."""


def crc_signal(message: str) -> str:
    return f"{message}_CRC"


def counter_signal(message: str) -> str:
    return f"{message}_Counter"


def health_signal(channel: str) -> str:
    return f"{channel}_Health"


def required_signals() -> dict[str, tuple[str, ...]]:
    """Message name -> the signals the codec needs in it (the layout contract)."""
    out: dict[str, tuple[str, ...]] = {}
    for name, chans in messages().items():
        out[name] = (crc_signal(name), counter_signal(name), *(c.name for c in chans))
    out[HEALTH_MESSAGE] = (
        crc_signal(HEALTH_MESSAGE),
        counter_signal(HEALTH_MESSAGE),
        *(health_signal(c.name) for c in CHANNELS),
    )
    out[STATUS_MESSAGE] = (f"{STATUS_MESSAGE}_State", counter_signal(STATUS_MESSAGE), *STATUS_COUNTS)
    out[FAULT_INJECT] = tuple(FAULT_FIELDS.values())
    out[FAULT_CLEAR] = (f"{FAULT_CLEAR}_Channel",)
    out[MONITOR_RESET] = (f"{MONITOR_RESET}_Channel",)
    return out


def optional_signals() -> dict[str, tuple[str, ...]]:
    """Message name -> the signals it needs where a DBC has it (a DBC without it stays usable: the
    monitor sends no such frame)."""
    return {LOAD_MESSAGE: (counter_signal(LOAD_MESSAGE), *LOAD_COUNTS)}


# --- E2E profile 2 -------------------------------------------------------------------------------


def e2e_crc(payload: bytes | bytearray, frame_id: int) -> int:
    """AUTOSAR E2E profile 2 CRC of a payload: CRC-8H2F over bytes 1.. and the data id (byte 0 ignored)."""
    crc = compute_profile2_crc(bytes(payload), frame_id & 0xFF)
    if crc is None:
        raise FrameError(
            f"payload of {len(payload)} bytes is too short for an E2E profile 2 CRC (needs >= 2)"
        )
    return crc


def crc8h2f_table() -> np.ndarray:
    """The 256-entry lookup table of CRC-8H2F (polynomial 0x2F, not reflected)."""
    table = np.zeros(256, dtype=np.uint8)
    for i in range(256):
        c = i
        for _ in range(8):
            c = ((c << 1) ^ 0x2F) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table[i] = c
    return table


_CRC_TABLE = crc8h2f_table()


def _crc_bytes(payload: bytes | bytearray, frame_id: int) -> int:
    """Profile 2 CRC of one payload with the lookup table (same result as :func:`e2e_crc`)."""
    crc = 0xFF
    for b in payload[1:]:
        crc = int(_CRC_TABLE[crc ^ b])
    return int(_CRC_TABLE[crc ^ (frame_id & 0xFF)]) ^ 0xFF


def _crc_batch(data: np.ndarray, data_id: np.ndarray, length: int) -> np.ndarray:
    """Profile 2 CRC of each row of ``data`` (n, >= length) uint8 over bytes 1..length-1 + data id."""
    crc = np.full(data.shape[0], 0xFF, dtype=np.uint8)
    tmp = np.empty_like(crc)
    for b in (*range(1, length), None):  # in place: no temporaries, faster than crc = table[crc ^ byte]
        np.bitwise_xor(crc, data_id if b is None else data[:, b], out=tmp)
        np.take(_CRC_TABLE, tmp, out=crc)
    crc ^= np.uint8(0xFF)
    return crc


# --- loading and checking ------------------------------------------------------------------------


def load_dbc(path: str | os.PathLike[str] = DEFAULT_DBC) -> Database:
    """Load the DBC strictly and check it against the channel table; DbcError names what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"DBC file {path} does not exist (or is not a file)")
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except (cantools.database.Error, ValueError, OSError) as e:
        raise DbcError(f"DBC file {path} cannot be loaded: {e}") from e
    if not isinstance(db, Database):
        raise DbcError(f"DBC file {path} is not a CAN database")
    check_database(db, str(path))
    return db


def _close(a: float | None, b: float) -> bool:
    return a is not None and math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


def check_database(db: Database, source: str = "<database>") -> None:
    """Raise DbcError unless ``db`` has every message and signal of the layout, matching the channels."""
    problems: list[str] = []
    by_name = {m.name: m for m in db.messages}
    for name, signals in required_signals().items():
        msg = by_name.get(name)
        if msg is None:
            problems.append(f"message {name} is missing")
            continue
        have = {s.name for s in msg.signals}
        problems += [f"message {name} lacks signal {s}" for s in signals if s not in have]
    for name, signals in optional_signals().items():
        if name in by_name:
            have = {s.name for s in by_name[name].signals}
            problems += [f"message {name} lacks signal {s}" for s in signals if s not in have]
    for name in E2E_MESSAGES:
        msg = by_name.get(name)
        if msg is None:
            continue
        if msg.length != 8:
            problems.append(f"message {name} has length {msg.length}, E2E messages must have 8 bytes")
        for sig_name, start, length in ((crc_signal(name), 0, 8), (counter_signal(name), 8, 4)):
            if sig_name in {s.name for s in msg.signals}:
                s = msg.get_signal_by_name(sig_name)
                if (s.start, s.length, s.byte_order, s.is_signed) != (start, length, "little_endian", False):
                    problems.append(
                        f"signal {name}.{sig_name} must be unsigned little-endian {length} bits at bit"
                        f" {start} (E2E profile 2), not {s.length} bits at {s.start}"
                    )
    for ch in CHANNELS:
        msg = by_name.get(ch.message)
        if msg is None or ch.name not in {s.name for s in msg.signals}:
            continue
        s = msg.get_signal_by_name(ch.name)
        where = f"signal {ch.message}.{ch.name}"
        if (s.unit or "") != ch.unit:
            problems.append(f"{where} has unit {s.unit!r}, the channel table says {ch.unit!r}")
        if not (_close(s.minimum, ch.lo) and _close(s.maximum, ch.hi)):
            problems.append(
                f"{where} has range [{s.minimum}, {s.maximum}], the channel table says [{ch.lo}, {ch.hi}]"
            )
        if not _close(float(s.offset), ch.lo):
            problems.append(f"{where} has offset {s.offset}, must equal the channel's lo {ch.lo}")
        if (s.length, s.byte_order, s.is_signed, s.is_float) != (16, "little_endian", False, False):
            problems.append(f"{where} must be a 16-bit unsigned little-endian integer signal")
        elif s.start % 16:
            problems.append(f"{where} starts at bit {s.start}, must start on a 16-bit word boundary")
        elif float(s.offset) + 0xFFFF * float(s.scale) < ch.hi - 1e-9 * ch.range:
            problems.append(f"{where}: 16 bits of factor {s.scale} do not reach the channel's hi {ch.hi}")
    if problems:
        raise DbcError(f"DBC {source}: " + "; ".join(problems))


# --- data types ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FaultCommand:
    """One ``FaultInject`` command; sizes are fractions of the channel range R = hi - lo."""

    channel: int  # index into CHANNELS
    fault: FaultClass
    magnitude: float = 0.0  # signed, R; short/open circuit: the level's offset from the rail
    rate: float = 0.0  # R per second (drift)
    frequency: float = 0.0  # Hz (periodic disturbance); spike: the number of pulses
    start_delay: float = 0.0  # s
    duration: float = 0.0  # s, 0 = until cleared


@dataclass(frozen=True)
class SensorBatch:
    """Per-frame result of :meth:`Codec.decode_sensor_batch`; ``n`` frames in, ``n`` rows out.

    ``index`` is the position in ``Codec.sensor_names`` (-1: not a sensor frame). ``counter`` is
    the raw E2E counter, meaningful only where ``dlc_ok``. ``values`` (n, 3) are the physical
    values in signal order (``Codec.channel_index`` maps them to channels), NaN where the frame is
    unknown or too short; a frame with a bad CRC is still decoded. ``range_ok``: every value lies
    within its signal's [minimum, maximum] (16 bits reach past the maximum: such a frame is invalid);
    ``in_range`` says it per value (the monitor tells a DBC that does not fit one signal by it).
    """

    index: np.ndarray  # (n,) int8
    counter: np.ndarray  # (n,) uint8
    crc_ok: np.ndarray  # (n,) bool
    dlc_ok: np.ndarray  # (n,) bool
    values: np.ndarray  # (n, 3) float64
    range_ok: np.ndarray  # (n,) bool
    in_range: np.ndarray  # (n, 3) bool, per value in signal order; only meaningful where ``dlc_ok``

    @property
    def ok(self) -> np.ndarray:
        """Frames that are sensor frames of the right length with a good CRC and values in range."""
        return self.crc_ok & self.dlc_ok & self.range_ok & (self.index >= 0)


def frames_to_arrays(frames: Iterable[can.Message]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``can.Message``s -> (ids (n,) int64, data (n, 8) uint8 zero-padded, dlc (n,) int64).

    Extended, remote and error frames get id -1, so the batch decoder never takes them for sensor frames.
    """
    frames = list(frames)
    n = len(frames)
    ids = np.array(
        [
            -1 if m.is_extended_id or m.is_remote_frame or m.is_error_frame else m.arbitration_id
            for m in frames
        ]
    )
    ids = ids.astype(np.int64).reshape(n)
    dlc = np.array([m.dlc for m in frames], dtype=np.int64).reshape(n)
    raw = b"".join([m.data if len(m.data) == 8 else bytes(m.data[:8]).ljust(8, b"\0") for m in frames])
    data = np.frombuffer(raw, dtype=np.uint8).reshape(n, 8).copy()
    return ids, data, dlc


# --- the codec -----------------------------------------------------------------------------------


class Codec:
    """Encoder and decoder for the engine network, built from a checked cantools Database.

    Counters: every ``encode_*`` of an E2E message takes ``counter``; ``None`` uses and advances the
    codec's own counter of that message (0, 1, ..., 15, 0, ...), so one Codec per sender.
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db = load_dbc() if db is None else db
        if db is not None:
            check_database(db)
        self._by_name: dict[str, DbcMessage] = {m.name: m for m in self.db.messages}
        self._by_id: dict[int, DbcMessage] = {
            m.frame_id: m for m in self.db.messages if not m.is_extended_frame
        }
        self._counters: dict[str, int] = dict.fromkeys((*E2E_MESSAGES, STATUS_MESSAGE, LOAD_MESSAGE), 0)
        self._health_cache: dict[tuple[int, ...], bytes] = {}
        self.sensor_names: tuple[str, ...] = SENSOR_MESSAGES
        sensor = [self._by_name[n] for n in SENSOR_MESSAGES]
        self.frame_ids: dict[str, int] = {m.name: m.frame_id for m in self.db.messages}
        chans = messages()
        # per sensor message (rows) and slot (columns): channel index, factor, offset, clip range
        self.channel_index = np.array([[INDEX[c.name] for c in chans[n]] for n in SENSOR_MESSAGES])
        sigs = [[m.get_signal_by_name(c.name) for c in chans[m.name]] for m in sensor]
        self._factor = np.array([[float(s.scale) for s in row] for row in sigs] + [[np.nan] * 3])
        self._offset = np.array([[float(s.offset) for s in row] for row in sigs] + [[np.nan] * 3])
        self._lo = np.array([[float(s.minimum) for s in row] for row in sigs])  # type: ignore[arg-type]
        self._hi = np.array([[float(s.maximum) for s in row] for row in sigs])  # type: ignore[arg-type]
        # raw 16-bit bounds of each signal's [minimum, maximum] (the encoder's rounding); row -1: no sensor
        raw_lo = np.rint((self._lo - self._offset[:-1]) / self._factor[:-1])
        raw_hi = np.rint((self._hi - self._offset[:-1]) / self._factor[:-1])
        self._raw_lo = np.vstack([raw_lo, np.zeros(3)]).astype(np.int64)
        self._raw_hi = np.vstack([raw_hi, np.full(3, 0xFFFF)]).astype(np.int64)
        words = {tuple(s.start // 16 for s in row) for row in sigs}
        if len(words) != 1:
            raise DbcError(
                f"sensor messages {', '.join(SENSOR_MESSAGES)} must put their signals at the same bits"
            )
        self._words = np.array(words.pop())
        self._id_table = np.full(2049, -1, dtype=np.int8)  # 11-bit id -> sensor index; 2048: out of range
        for i, m in enumerate(sensor):
            self._id_table[m.frame_id] = i

    # counters and CRC

    def _counter(self, name: str, counter: int | None) -> int:
        if counter is None:
            counter = self._counters[name]
            self._counters[name] = (counter + 1) % 16
        elif not 0 <= counter <= 15:
            raise InputError(f"{name}: counter {counter} is outside 0..15")
        return counter

    def _e2e(
        self, name: str, signals: dict[str, float | int], counter: int | None, timestamp: float
    ) -> can.Message:
        msg = self._by_name[name]
        signals[crc_signal(name)] = 0
        signals[counter_signal(name)] = self._counter(name, counter)
        data = bytearray(msg.encode(signals, strict=False))
        data[0] = e2e_crc(data, msg.frame_id)  # last: over the finished payload
        return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False, timestamp=timestamp)

    def crc_ok(self, frame: can.Message) -> bool:
        """Whether byte 0 of an E2E-protected frame is the profile 2 CRC of the rest."""
        msg = self._message_of(frame)
        if msg.name not in E2E_MESSAGES:
            raise FrameError(f"message {msg.name} (0x{msg.frame_id:X}) is not E2E protected")
        if len(frame.data) != msg.length:
            return False
        return frame.data[0] == e2e_crc(bytes(frame.data), msg.frame_id)

    # encoders

    def encode_sensors(
        self,
        values: Sequence[float] | np.ndarray,
        counters: int | Mapping[str, int] | None = None,
        *,
        timestamp: float = 0.0,
    ) -> list[can.Message]:
        """Nine physical values (channel order) -> the three sensor frames, clipped to each signal's range.

        ``counters``: None (the codec's own), one int for all three, or message name -> counter.
        """
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (len(CHANNELS),):
            raise InputError(f"sensor values have shape {v.shape}, expected ({len(CHANNELS)},)")
        if not np.isfinite(v).all():
            bad = [CHANNELS[i].name for i in np.flatnonzero(~np.isfinite(v))]
            raise InputError(f"sensor values of {', '.join(bad)} are not finite")
        v = np.clip(v[self.channel_index], self._lo, self._hi)
        out = []
        for i, name in enumerate(SENSOR_MESSAGES):
            c = counters.get(name) if isinstance(counters, Mapping) else counters
            sig: dict[str, float | int] = {
                CHANNELS[k].name: float(v[i, j]) for j, k in enumerate(self.channel_index[i])
            }
            out.append(self._e2e(name, sig, c, timestamp))
        return out

    def encode_sensor_batch(
        self, values: np.ndarray, counters: int | np.ndarray = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(n, 9) physical samples -> (ids (3n,), data (3n, 8) uint8): per sample the three frames in order.

        Same bytes as :meth:`encode_sensors`; ``counters`` is the first sample's counter (then +1
        per sample, mod 16) or an (n,) array. NaN is not allowed.
        """
        v = np.asarray(values, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != len(CHANNELS):
            raise InputError(f"sensor samples have shape {v.shape}, expected (n, {len(CHANNELS)})")
        if not np.isfinite(v).all():
            raise InputError(f"sensor samples have {int((~np.isfinite(v)).sum())} values that are not finite")
        n = v.shape[0]
        if isinstance(counters, (int, np.integer)):
            cnt = (np.arange(n) + int(counters)) % 16
        else:
            cnt = np.asarray(counters, dtype=np.int64) % 16
            if cnt.shape != (n,):
                raise InputError(f"counters have shape {cnt.shape}, expected ({n},)")
        m = len(SENSOR_MESSAGES)
        x = np.clip(v[:, self.channel_index], self._lo, self._hi)  # (n, m, 3)
        raw = np.rint((x - self._offset[:m]) / self._factor[:m]).astype("<u2")
        words = np.zeros((n, m, 4), dtype="<u2")
        words[:, :, self._words] = raw
        data = words.view(np.uint8).reshape(n * m, 8)
        data[:, 1] = np.repeat(cnt, m).astype(np.uint8)
        ids = np.tile([self.frame_ids[s] for s in SENSOR_MESSAGES], n)
        data[:, 0] = _crc_batch(data, (ids & 0xFF).astype(np.uint8), 8)
        return ids, data

    def encode_health(
        self, states: Sequence[int], counter: int | None = None, *, timestamp: float = 0.0
    ) -> can.Message:
        """Nine Health codes (channel order) -> one ``SensorHealth`` frame.

        The monitor sends one every 100 ms with states that rarely change: the payload of each
        state vector is encoded through cantools once and cached; counter and CRC are then set
        directly (far faster than a cantools encode per frame).
        """
        key = tuple(int(x) for x in states)
        base = self._health_cache.get(key)
        if base is None:
            base = bytes(self._encode_health_cantools(key, 0, 0.0).data)
            self._health_cache[key] = base
        data = bytearray(base)
        data[1] = (data[1] & 0xF0) | self._counter(HEALTH_MESSAGE, counter)
        data[0] = _crc_bytes(data, self.frame_ids[HEALTH_MESSAGE])
        return can.Message(arbitration_id=self.frame_ids[HEALTH_MESSAGE], data=data, is_extended_id=False,
                           timestamp=timestamp)

    def _encode_health_cantools(self, states: Sequence[int], counter: int | None, timestamp: float) -> can.Message:
        if len(states) != len(CHANNELS):
            raise InputError(f"{HEALTH_MESSAGE}: {len(states)} states given, expected {len(CHANNELS)}")
        valid = {int(h) for h in Health}
        sig: dict[str, float | int] = {}
        for ch, s in zip(CHANNELS, states, strict=True):
            if int(s) not in valid:
                raise InputError(
                    f"{HEALTH_MESSAGE}: {health_signal(ch.name)} = {int(s)} is not a Health value "
                    f"({', '.join(f'{h.value} {h.name}' for h in Health)})"
                )
            sig[health_signal(ch.name)] = int(s)
        return self._e2e(HEALTH_MESSAGE, sig, counter, timestamp)

    def encode_status(
        self,
        state: MonitorState | int,
        frames_received: int = 0,
        crc_errors: int = 0,
        counter_errors: int = 0,
        timeouts: int = 0,
        counter: int | None = None,
        *,
        timestamp: float = 0.0,
    ) -> can.Message:
        """One ``MonitorStatus`` frame; the counts are running totals: ``FramesReceived`` sent modulo its
        width, the error counts held at their signal's maximum once they reach it (:meth:`status_limit`)."""
        state = MonitorState(state)
        msg = self._by_name[STATUS_MESSAGE]
        counts = dict(
            zip(STATUS_COUNTS, (frames_received, crc_errors, counter_errors, timeouts), strict=True)
        )
        sig: dict[str, float | int] = {f"{STATUS_MESSAGE}_State": int(state)}
        for name, value in counts.items():
            if value < 0:
                raise InputError(f"{STATUS_MESSAGE}: {name} = {value} is negative")
            limit = self.status_limit(name)
            sig[name] = int(value) % (1 << msg.get_signal_by_name(name).length) if limit is None \
                else min(int(value), limit)
        sig[counter_signal(STATUS_MESSAGE)] = self._counter(STATUS_MESSAGE, counter)
        return self._encode_strict(STATUS_MESSAGE, sig, timestamp)

    def status_limit(self, name: str) -> int | None:
        """The most a ``MonitorStatus`` error count (or a ``MonitorLoad`` count) can carry: its signal's
        maximum in the DBC (the field's width where the DBC gives no range); None for a count that rolls
        over, or one of a ``MonitorLoad`` this DBC does not have."""
        if name in STATUS_ROLLING:
            return None
        if name in LOAD_COUNTS:
            if not self.has_load:
                return None
            sig = self._by_name[LOAD_MESSAGE].get_signal_by_name(name)
        else:
            sig = self._by_name[STATUS_MESSAGE].get_signal_by_name(name)
        width = (1 << sig.length) - 1
        return width if sig.maximum is None else min(int(sig.maximum), width)

    @property
    def has_load(self) -> bool:
        """Whether this DBC has ``MonitorLoad`` (one written before it was added does not)."""
        return LOAD_MESSAGE in self._by_name

    def encode_load(self, hops_skipped: int = 0, frames_dropped: int = 0, counter: int | None = None, *,
                    timestamp: float = 0.0) -> can.Message:
        """One ``MonitorLoad`` frame: the running totals of hops skipped and frames dropped, each held at
        its signal's maximum once it reaches it. FrameError if the DBC has no ``MonitorLoad``."""
        if not self.has_load:
            raise FrameError(f"the DBC has no {LOAD_MESSAGE} message")
        sig: dict[str, float | int] = {}
        for name, value in zip(LOAD_COUNTS, (hops_skipped, frames_dropped), strict=True):
            if value < 0:
                raise InputError(f"{LOAD_MESSAGE}: {name} = {value} is negative")
            limit = self.status_limit(name)
            assert limit is not None
            sig[name] = min(int(value), limit)
        sig[counter_signal(LOAD_MESSAGE)] = self._counter(LOAD_MESSAGE, counter)
        return self._encode_strict(LOAD_MESSAGE, sig, timestamp)

    def carries_state(self, state: MonitorState) -> bool:
        """Whether this DBC's ``MonitorStatus_State`` reaches ``state`` (a DBC written before the state was
        added does not)."""
        sig = self._by_name[STATUS_MESSAGE].get_signal_by_name(f"{STATUS_MESSAGE}_State")
        top = (1 << sig.length) - 1 if sig.maximum is None else int(sig.maximum)
        return int(state) <= top

    def encode_fault_inject(self, cmd: FaultCommand, *, timestamp: float = 0.0) -> can.Message:
        """A FaultCommand -> one ``FaultInject`` frame (values quantised to the signal factors)."""
        if int(cmd.fault) not in {int(f) for f in FAULTS}:
            raise InputError(
                f"{FAULT_INJECT}: class {int(cmd.fault)} is not a fault class (1..{len(FAULTS)})"
            )
        sig = {
            FAULT_FIELDS[k]: (int(v) if k in ("channel", "fault") else float(v)) for k, v in vars(cmd).items()
        }
        return self._encode_strict(FAULT_INJECT, sig, timestamp)

    def decode_fault_inject(self, frame: can.Message) -> FaultCommand:
        """A ``FaultInject`` frame -> FaultCommand; FrameError for another frame or a bad channel/class."""
        name, sig = self.decode(frame)
        if name != FAULT_INJECT:
            raise FrameError(f"frame 0x{frame.arbitration_id:X} is {name}, not {FAULT_INJECT}")
        fields = {k: sig[s] for k, s in FAULT_FIELDS.items()}
        if not 0 <= int(fields["channel"]) < len(CHANNELS):
            raise FrameError(f"{FAULT_INJECT}: channel {fields['channel']} is outside 0..{len(CHANNELS) - 1}")
        if int(fields["fault"]) not in {int(f) for f in FAULTS}:
            raise FrameError(
                f"{FAULT_INJECT}: class {fields['fault']} is not a fault class (1..{len(FAULTS)})"
            )
        fields["channel"] = int(fields["channel"])
        fields["fault"] = FaultClass(int(fields["fault"]))
        return FaultCommand(**fields)  # type: ignore[arg-type]

    def encode_fault_clear(self, channel: int = ALL_CHANNELS, *, timestamp: float = 0.0) -> can.Message:
        """``FaultClear``: stop the injected fault on one channel index, or on all (255)."""
        return self._encode_channel(FAULT_CLEAR, channel, timestamp)

    def encode_monitor_reset(self, channel: int = ALL_CHANNELS, *, timestamp: float = 0.0) -> can.Message:
        """``MonitorReset``: clear the monitor's latched flags of one channel index, or of all (255)."""
        return self._encode_channel(MONITOR_RESET, channel, timestamp)

    def _encode_channel(self, name: str, channel: int, timestamp: float) -> can.Message:
        if not (0 <= channel < len(CHANNELS) or channel == ALL_CHANNELS):
            raise InputError(
                f"{name}: channel {channel} is neither 0..{len(CHANNELS) - 1} nor {ALL_CHANNELS} (all)"
            )
        return self._encode_strict(name, {f"{name}_Channel": int(channel)}, timestamp)

    def _encode_strict(self, name: str, sig: Mapping[str, float | int], timestamp: float) -> can.Message:
        msg = self._by_name[name]
        try:
            data = msg.encode(dict(sig), strict=True)
        except cantools.database.EncodeError as e:
            raise InputError(f"{name}: {e}") from e
        return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False, timestamp=timestamp)

    # decoders

    def _message_of(self, frame: can.Message) -> DbcMessage:
        msg = None if frame.is_extended_id else self._by_id.get(frame.arbitration_id)
        if msg is None:
            kind = "extended" if frame.is_extended_id else "standard"
            raise FrameError(f"{kind} frame id 0x{frame.arbitration_id:X} is not in the DBC")
        return msg

    def decode(
        self, frame: can.Message, *, choices: bool = False
    ) -> tuple[str, dict[str, float | int | str]]:
        """Any frame of the layout -> (message name, signal values); ``choices`` gives value names."""
        msg = self._message_of(frame)
        if len(frame.data) < msg.length:
            raise FrameError(f"{msg.name} frame has {len(frame.data)} data bytes, the DBC says {msg.length}")
        sig = msg.decode(bytes(frame.data), decode_choices=choices)
        assert isinstance(sig, dict)  # not a container message
        return msg.name, {k: v if isinstance(v, (int, float)) else str(v) for k, v in sig.items()}

    def decode_sensor_batch(
        self, ids: np.ndarray, data: np.ndarray, dlc: np.ndarray, is_extended: np.ndarray | None = None
    ) -> SensorBatch:
        """Decode many frames at once: ids (n,), data (n, >= 8) uint8, dlc (n,) -> SensorBatch.

        Frames that are not sensor frames (other ids, negative ids, extended frames when
        ``is_extended`` is given) get index -1. Only DLC 8 is ``dlc_ok``; a raw value beyond its
        signal's range is not ``range_ok`` (and so not ``ok``).
        """
        ids = np.asarray(ids)
        data = np.asarray(data)
        dlc = np.asarray(dlc)
        n = ids.shape[0]
        if data.dtype != np.uint8 or data.ndim != 2 or data.shape[0] != n or data.shape[1] < 8:
            raise InputError(
                f"frame data has shape {data.shape} and dtype {data.dtype}, expected ({n}, >= 8) uint8"
            )
        if dlc.shape != (n,):
            raise InputError(f"dlc has shape {dlc.shape}, expected ({n},)")
        d8 = np.ascontiguousarray(data[:, :8])
        lookup = np.where((ids >= 0) & (ids < 2048), ids, 2048)
        if is_extended is not None:
            lookup = np.where(np.asarray(is_extended, dtype=bool), 2048, lookup)
        index = self._id_table[lookup]
        known = index >= 0
        dlc_ok = known & (dlc == 8)
        counter = d8[:, 1] & np.uint8(0x0F)
        crc = _crc_batch(d8, (ids & 0xFF).astype(np.uint8), 8)
        crc_ok = dlc_ok & (crc == d8[:, 0])
        rows = index.astype(np.intp)
        raw = d8.view("<u2")[:, self._words]
        in_range = (raw >= np.take(self._raw_lo, rows, axis=0)) & (raw <= np.take(self._raw_hi, rows, axis=0))
        range_ok = dlc_ok & in_range.all(axis=1)
        values = raw.astype(np.float64)
        values *= np.take(self._factor, rows, axis=0)  # row -1: NaN
        values += np.take(self._offset, rows, axis=0)
        values[~dlc_ok] = np.nan
        return SensorBatch(index=index, counter=counter, crc_ok=crc_ok, dlc_ok=dlc_ok, values=values,
                           range_ok=range_ok, in_range=in_range & dlc_ok[:, None])
