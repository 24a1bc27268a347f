"""Fuzzing the frame intake: the batch decoder and the monitor core take any frame without raising,
reject what is invalid, and account for every frame fed exactly once in ``Monitor.counters``.

Inputs are real frames from the emulator (a healthy cruise), mutated: bit flips, wrong DLCs, random
IDs, extended / remote / error / FD flags, CRC-valid random payloads, duplicates, timestamps going
backwards, NaN / inf / absurd timestamps, gaps of hours to centuries. Each property is a plain
``check_*`` function over one drawn case; ``TALLY`` counts what they saw (inputs per target, frames per
rejection reason). ``make fuzz`` runs the same properties with many more examples
(``CANMON_FUZZ_EXAMPLES``, see ``examples``) and prints the tally at the end.
"""

from __future__ import annotations

import functools
import math
import os
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, fields
from typing import Any
from unittest import mock

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import canmon.monitor.clock as monitor_module
from canmon.bus.codec import (
    FAULT_CLEAR,
    FAULT_INJECT,
    HEALTH_MESSAGE,
    LOAD_MESSAGE,
    MONITOR_RESET,
    SENSOR_MESSAGES,
    STATUS_MESSAGE,
    Codec,
    e2e_crc,
)
from canmon.bus.logs import FrameBatch
from canmon.channels import CHANNELS, HI, LO, RANGE
from canmon.classifier import Classifier
from canmon.errors import InputError
from canmon.health import Health
from canmon.monitor import MAX_TIME_S, Counters, Monitor
from canmon.sim.emulator import Emulator
from canmon.sim.scenario import parse_scenario

SLOW_TARGETS = ("healthy", "ticks")  # ~50x (a 5 s flight through the classifier) and ~10x (fed twice) as costly


def examples() -> dict[str, int]:
    """Examples per target: these in the unmarked run (~20 s in all on one core); with
    ``CANMON_FUZZ_EXAMPLES=N`` (``make fuzz``), N for each of the others and N / 50 for the slow
    targets, or ``CANMON_FUZZ_SLOW_EXAMPLES``."""
    counts = {"decoder": 300, "intake": 150, "arrays": 150, "healthy": 30, "ticks": 40}
    n = os.environ.get("CANMON_FUZZ_EXAMPLES")
    if n:
        slow = int(os.environ.get("CANMON_FUZZ_SLOW_EXAMPLES") or max(1, int(n) // 50))
        counts = {k: slow if k in SLOW_TARGETS else int(n) for k in counts}
    return counts


EXAMPLES = examples()
START = 1000.0
CRUISE = {"seed": 5, "flight": {"altitude_m": 3000, "mach": 0.3}, "manoeuvre": {"kind": "hold", "start": "cruise"}}
REASONS = ("sensor_frames", "duplicates", "crc_errors", "dlc_errors", "range_errors", "unknown_ids", "commands",
           "reset_frames", "ignored", "bad_timestamps")  # the partition Counters.intake sums
DECODER_REASONS = ("ok", "not a sensor frame", "dlc_errors", "crc_errors", "range_errors")
NOTES = ("echoes", "counter_errors", "timestamps_backwards", "gaps_skipped", "timeouts", "windows_classified")
ALLOWED_WHEN_HEALTHY = {Health.normal, Health.not_available, Health.signal_lost}

TALLY: defaultdict[str, Counter[str]] = defaultdict(Counter)


def fuzz_settings(target: str) -> settings:
    return settings(max_examples=EXAMPLES[target], deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@functools.cache
def codec() -> Codec:
    return Codec()


@functools.cache
def classifier() -> Classifier:
    return Classifier.load()  # the shipped INT8 model: real ONNX, loads in milliseconds


@functools.cache
def cruise(seconds: float) -> tuple[can.Message, ...]:
    """A healthy cruise from the real emulator: every frame valid, 3 per 10 ms."""
    return tuple(Emulator(parse_scenario(CRUISE), start_time=START).step(round(seconds * 100)))


@functools.cache
def layout_ids() -> tuple[int, ...]:
    ids = codec().frame_ids
    return tuple(ids[n] for n in (*SENSOR_MESSAGES, HEALTH_MESSAGE, STATUS_MESSAGE, FAULT_INJECT, FAULT_CLEAR,
                                  MONITOR_RESET, LOAD_MESSAGE))


@functools.cache
def raw_max() -> np.ndarray:
    """(3 messages, 3 slots) the largest raw value in each sensor signal's range, from the DBC itself."""
    db = codec().db
    rows = []
    for name in SENSOR_MESSAGES:
        sigs = [s for s in db.get_message_by_name(name).signals if s.length == 16]
        rows.append([round((float(s.maximum) - float(s.offset)) / float(s.scale)) for s in sigs])
    return np.array(rows)


def frame(ts: float, can_id: int, data: bytes = b"", **flags: bool) -> can.Message:
    return can.Message(timestamp=ts, arbitration_id=can_id, data=data, is_extended_id=flags.pop("ext", False),
                       check=False, **flags)


def with_crc(can_id: int, data: bytearray) -> bytes:
    data[0] = e2e_crc(data, can_id)
    return bytes(data)


# --- strategies ----------------------------------------------------------------------------------

ODD_TIMES = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, MAX_TIME_S * 1.5, 1e19])
ANY_ID = st.one_of(st.sampled_from([0x100, 0x101, 0x102, 0x180, 0x181, 0x1F0, 0x1F1, 0x1F2]),
                   st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF), st.integers(0, 0xFFFFFFFF))


@st.composite
def timestamp_near(draw: st.DrawFn, t: float, ahead_s: float) -> float:
    """A timestamp for an inserted frame: the same, a little or a lot earlier, up to ``ahead_s``
    later, or no time at all. (A frame of any kind moves the monitor's clock: one far ahead holds
    the valid frames' time until it is reached, so the healthy target keeps ``ahead_s`` short.)"""
    kind = draw(st.sampled_from(["same", "same", "same", "jitter", "jitter", "back", "ahead", "odd"]))
    if kind == "same":
        return t
    if kind == "jitter":
        return t + draw(st.floats(-0.02, 0.02))
    if kind == "back":
        return t - draw(st.floats(0.0, 1e5))
    if kind == "ahead":
        return t + draw(st.floats(0.0, ahead_s))
    return draw(ODD_TIMES)


@st.composite
def junk(draw: st.DrawFn, near: can.Message, rejectable: bool) -> can.Message:
    """A frame beside the valid ``near``. ``rejectable``: one the monitor must reject or ignore (so a
    healthy flight stays healthy); otherwise anything, CRC-valid random sensor payloads included."""
    kinds = ["flip", "dlc", "wrong_crc", "other_id", "flags", "odd_time", "echo", "command", "reset"]
    if not rejectable:
        kinds += ["random", "crc_valid", "near_rail"]
    kind = draw(st.sampled_from(kinds))
    ts = draw(timestamp_near(near.timestamp, 0.05 if rejectable else 1e9))
    sensor_id = draw(st.sampled_from(layout_ids()[:3]))
    if kind == "flip":  # 1..3 flipped bits: CRC-8H2F has Hamming distance 4 over these 64 bits
        data = bytearray(near.data)
        for bit in draw(st.sets(st.integers(0, 63), min_size=1, max_size=3)):
            data[bit // 8] ^= 1 << (bit % 8)
        return frame(ts, near.arbitration_id, bytes(data))
    if kind == "dlc":
        data = bytes(near.data)
        n = draw(st.sampled_from([0, 1, 7, 9, 12, 64]))
        return frame(ts, near.arbitration_id, data[:n] if n < 8 else data + bytes(n - 8))
    if kind == "wrong_crc":
        data = bytearray(draw(st.binary(min_size=8, max_size=8)))
        data[0] = e2e_crc(data, sensor_id) ^ draw(st.integers(1, 255))
        return frame(ts, sensor_id, bytes(data))
    if kind == "other_id":
        can_id = draw(st.integers(0, 0x7FF).filter(lambda i: i not in layout_ids()))
        return frame(ts, can_id, draw(st.binary(max_size=8)))
    if kind == "flags":  # a valid frame's bytes, but not a classic standard data frame
        flag = draw(st.sampled_from(["ext", "is_remote_frame", "is_error_frame", "is_fd"]))
        data = b"" if flag == "is_remote_frame" else bytes(near.data)
        return frame(ts, near.arbitration_id, data, **{flag: True})
    if kind == "odd_time":  # a valid frame's bytes at a time that cannot be placed
        return frame(draw(ODD_TIMES), near.arbitration_id, bytes(near.data))
    if kind == "echo":  # our own output read back (a log of a live run)
        can_id = draw(st.sampled_from(layout_ids()[3:5]))
        return frame(ts, can_id, draw(st.binary(max_size=8)), **draw(st.sampled_from([{}, {"is_remote_frame": True}])))
    if kind == "command":
        return frame(ts, draw(st.sampled_from(layout_ids()[5:7])), draw(st.binary(max_size=8)))
    if kind == "reset":  # MonitorReset: a channel, all (255), or too short
        return frame(ts, layout_ids()[7], draw(st.sampled_from([b"", b"\xff", bytes([draw(st.integers(0, 255))])])))
    if kind == "random":
        return frame(ts, draw(ANY_ID), draw(st.binary(max_size=64)),
                     **draw(st.fixed_dictionaries({}, optional={"ext": st.booleans(), "is_fd": st.booleans(),
                                                                "is_remote_frame": st.booleans(),
                                                                "is_error_frame": st.booleans()})))
    data = bytearray(draw(st.binary(min_size=8, max_size=8)))
    if kind == "near_rail":  # one signal at its last raw value in range, or just beyond
        slot = draw(st.integers(0, 2))
        raw = int(raw_max()[layout_ids().index(sensor_id), slot]) + draw(st.integers(-1, 1))
        data[2 + 2 * slot : 4 + 2 * slot] = raw.to_bytes(2, "little")
    return frame(ts, sensor_id, with_crc(sensor_id, data))


@dataclass
class Case:
    frames: list[can.Message]  # in feeding order
    valid: int  # of them the emulator's, each once
    resent: int  # exact re-sends of a valid frame right after it
    path: str  # "messages", "batch" (FrameBatch, the replay path) or "one_by_one"
    chunk: int


@st.composite
def flights(draw: st.DrawFn, seconds: float, rejectable: bool, max_ops: int = 40, max_gaps: int = 4) -> Case:
    """A slice of a healthy cruise with junk inserted, re-sends, jitter and gaps (shifting what follows)."""
    base = cruise(seconds)
    if rejectable:
        lo, hi = 0, len(base)
    else:
        lo = draw(st.integers(0, len(base) - 1))
        hi = draw(st.integers(lo + 1, len(base)))
    ops: dict[int, list[str]] = defaultdict(list)
    for _ in range(draw(st.integers(0, max_ops))):
        pos = draw(st.integers(lo, hi - 1))
        ops[pos].append(draw(st.sampled_from(["junk", "junk", "junk", "resend", "jitter"])))
    for _ in range(draw(st.integers(0, max_gaps))):
        ops[draw(st.integers(lo, hi - 1))].append("gap")
    out: list[can.Message] = []
    shift = 0.0
    resent = 0
    for i in range(lo, hi):
        f = base[i]
        todo = ops.get(i, [])
        if "gap" in todo:  # everything from here on comes later: seconds to a century (within MAX_TIME_S)
            shift = min(shift + draw(st.sampled_from([3.0, 60.0, 3600.0, 86400.0 * 365, 3e9])), 6e9)
        ts = f.timestamp + shift
        if "jitter" in todo:  # a little early, as a receive-side timestamp can be
            ts -= draw(st.floats(0.0, 0.009))
        valid = frame(ts, f.arbitration_id, bytes(f.data))
        out.append(valid)
        for op in todo:
            if op == "resend":
                out.append(frame(ts, f.arbitration_id, bytes(f.data)))
                resent += 1
            elif op == "junk":
                out.append(draw(junk(valid, rejectable)))
    path = draw(st.sampled_from(["messages", "batch", "one_by_one"]))
    chunk = 1 if path == "one_by_one" else draw(st.sampled_from([1, 7, 64, 500, 10**6]))
    return Case(out, hi - lo, resent, path, chunk)


# --- checks --------------------------------------------------------------------------------------


def feed(m: Monitor, case: Case) -> list[can.Message]:
    out: list[can.Message] = []
    for a in range(0, len(case.frames), case.chunk):
        part = case.frames[a : a + case.chunk]
        out += m.feed_batch(FrameBatch.from_messages(part)) if case.path == "batch" else m.feed(part)
    return out


def check_outputs(m: Monitor, out: list[can.Message]) -> None:
    """What the monitor sends is well-formed, in time order, and its state is sane."""
    c = codec()
    health_id, status_id, load_id = (c.frame_ids[n] for n in (HEALTH_MESSAGE, STATUS_MESSAGE, LOAD_MESSAGE))
    stamps = [f.timestamp for f in out]
    assert all(abs(t) <= MAX_TIME_S for t in stamps) and stamps == sorted(stamps)
    for f in out:
        assert f.arbitration_id in (health_id, status_id, load_id) and not f.is_extended_id
        if f.arbitration_id == health_id:
            assert c.crc_ok(f)
        c.decode(f)
    assert m.clock == -math.inf or abs(m.clock) <= MAX_TIME_S
    seen = np.flatnonzero(np.isfinite(m.last_value))
    assert in_range(m.last_value[seen], seen).all(), m.last_value


def in_range(values: np.ndarray, chans: np.ndarray) -> np.ndarray:
    return (values >= LO[chans] - 1e-9 * RANGE[chans]) & (values <= HI[chans] + 1e-9 * RANGE[chans])


def tally(target: str, fed: int, counters: Counters) -> None:
    t = TALLY[target]
    t["inputs"] += 1
    t["frames"] += fed
    for name in (*REASONS, *NOTES):
        t[name] += getattr(counters, name)


def check_accounted(m: Monitor, fed: int) -> None:
    c = m.counters
    assert c.frames + c.echoes == fed, (c, fed)
    assert c.intake == c.frames, c
    assert {f.name for f in fields(Counters)} >= set(REASONS) | set(NOTES)


def check_decoder(case: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]) -> None:
    """decode_sensor_batch on any arrays of the documented shapes never raises; the rows it calls ok
    are exactly the sensor frames of 8 bytes with a good CRC and every value in its signal's range."""
    ids, data, dlc, ext = case
    t = TALLY["decoder"]
    t["inputs"] += 1
    t["frames"] += len(ids)
    c = codec()
    b = c.decode_sensor_batch(ids, data, dlc, ext)
    n = len(ids)
    assert b.index.shape == b.counter.shape == b.crc_ok.shape == b.dlc_ok.shape == b.range_ok.shape == (n,)
    assert b.values.shape == (n, 3)
    sensor_ids = np.array(layout_ids()[:3])
    is_sensor = np.isin(ids, sensor_ids) & (True if ext is None else ~ext)
    assert ((b.index >= 0) == is_sensor).all()
    assert (b.dlc_ok == (is_sensor & (dlc == 8))).all()
    assert np.isnan(b.values[~b.dlc_ok]).all() and np.isfinite(b.values[b.dlc_ok]).all()
    for k in np.flatnonzero(b.dlc_ok):
        row = bytes(data[k, :8])
        assert b.crc_ok[k] == (e2e_crc(row, int(ids[k])) == row[0])
        raw = np.frombuffer(row[2:], "<u2")
        assert b.range_ok[k] == bool((raw <= raw_max()[b.index[k]]).all())
        assert b.counter[k] == row[1] & 0x0F
    ok = b.ok
    assert (ok == (b.dlc_ok & b.crc_ok & b.range_ok)).all()
    for k in np.flatnonzero(ok):
        chans = c.channel_index[b.index[k]]
        assert in_range(b.values[k], chans).all()
        _, sig = c.decode(frame(0.0, int(ids[k]), bytes(data[k, :8])))
        np.testing.assert_allclose(b.values[k], [sig[CHANNELS[ch].name] for ch in chans], rtol=0, atol=1e-9)
    t["not a sensor frame"] += int((~is_sensor).sum())
    t["dlc_errors"] += int((is_sensor & ~b.dlc_ok).sum())
    t["crc_errors"] += int((b.dlc_ok & ~b.crc_ok).sum())
    t["range_errors"] += int((b.dlc_ok & b.crc_ok & ~b.range_ok).sum())
    t["ok"] += int(ok.sum())


def check_intake(case: Case) -> None:
    """Any mix of frames: nothing raises, every frame is counted once, the output is well-formed."""
    m = Monitor(classifier())
    out = feed(m, case)
    check_accounted(m, len(case.frames))
    check_outputs(m, out)
    tally("intake", len(case.frames), m.counters)


def check_healthy(case: Case) -> None:
    """A healthy flight among junk the monitor must reject: every valid frame is taken exactly once,
    every re-send rejected as a duplicate, and no channel ever gets a fault flag."""
    m = Monitor(classifier())
    out = feed(m, case)
    check_accounted(m, len(case.frames))
    check_outputs(m, out)
    c = m.counters
    assert c.sensor_frames == case.valid and c.duplicates == case.resent, c
    assert c.range_errors == 0 and c.counter_errors == 0, c
    assert m.detections == [], m.detections
    health_id = codec().frame_ids[HEALTH_MESSAGE]
    for f in out:
        if f.arbitration_id == health_id:
            _, sig = codec().decode(f)
            states = {Health(int(v)) for k, v in sig.items() if k.endswith("_Health")}
            assert states <= ALLOWED_WHEN_HEALTHY, (f.timestamp, states)
    tally("healthy", len(case.frames), c)


def check_arrays(case: tuple[np.ndarray, ...]) -> None:
    """``feed_arrays`` on arbitrary arrays (any int64 id, any dlc, any float time): never raises."""
    ts, ids, data, dlc, ext, other = case
    m = Monitor(classifier())
    m.feed(list(cruise(1.0))[:30])  # the clock has started: the time layer runs too
    base = m.counters.frames
    out = m.feed_arrays(ts, ids, data, dlc, ext, other)
    check_accounted(m, base + len(ts))
    check_outputs(m, out)
    tally("arrays", base + len(ts), m.counters)  # the warm-up frames are in the counters too


def check_sparse_ticks(case: Case) -> None:
    """Gaps under DENSE_TICKS built tick by tick or sparsely give the same frames and counters."""
    a = Monitor(classifier())
    dense = feed(a, case)
    with mock.patch.object(monitor_module, "DENSE_TICKS", 0):
        b = Monitor(classifier())
        sparse = feed(b, case)
    assert [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in dense] == \
           [(f.timestamp, f.arbitration_id, bytes(f.data)) for f in sparse]
    assert a.counters == b.counters
    tally("ticks", len(case.frames), a.counters)


# --- strategies for the array and tick targets -----------------------------------------------------


@st.composite
def decoder_inputs(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    n = draw(st.integers(0, 40))
    width = draw(st.sampled_from([8, 8, 9, 64]))
    ids = draw(arrays(np.int64, n, elements=st.one_of(st.sampled_from(layout_ids()),
                                                      st.integers(-(2**40), 2**40))))
    data = draw(arrays(np.uint8, (n, width)))
    dlc = draw(arrays(np.int64, n, elements=st.one_of(st.just(8), st.integers(-3, 300))))
    for k in range(n):
        if draw(st.booleans()) and ids[k] in layout_ids()[:3]:
            if draw(st.booleans()):  # a signal at the edge of its range
                slot = draw(st.integers(0, 2))
                raw = int(raw_max()[layout_ids().index(int(ids[k])), slot]) + draw(st.integers(-1, 1))
                data[k, 2 + 2 * slot : 4 + 2 * slot] = np.frombuffer(raw.to_bytes(2, "little"), np.uint8)
            data[k, 0] = e2e_crc(bytes(data[k, :8]), int(ids[k]))
    ext = draw(st.none() | arrays(bool, n))
    return ids, data, dlc, ext


@st.composite
def raw_arrays(draw: st.DrawFn) -> tuple[np.ndarray, ...]:
    n = draw(st.integers(0, 60))
    times = st.one_of(st.floats(START - 10, START + 10), st.floats(allow_nan=True, allow_infinity=True),
                      ODD_TIMES, st.floats(-MAX_TIME_S, MAX_TIME_S))
    ts = draw(arrays(np.float64, n, elements=times))
    ids = draw(arrays(np.int64, n, elements=st.one_of(st.sampled_from(layout_ids()), st.integers(-(2**63), 2**63 - 1))))
    data = draw(arrays(np.uint8, (n, draw(st.sampled_from([8, 64])))))
    dlc = draw(arrays(np.int64, n, elements=st.one_of(st.just(8), st.integers(-(2**63), 2**63 - 1))))
    return ts, ids, data, dlc, draw(arrays(bool, n)), draw(arrays(bool, n))


@st.composite
def gappy_flights(draw: st.DrawFn) -> Case:
    """Pieces of a cruise separated by silences of up to ~50 min (the dense path's range)."""
    base = cruise(1.0)
    out: list[can.Message] = []
    shift = 0.0
    for _ in range(draw(st.integers(1, 4))):
        a = draw(st.integers(0, len(base) - 1))
        b = draw(st.integers(a + 1, len(base)))
        shift += draw(st.floats(0.0, 800.0))  # four of them stay under DENSE_TICKS (~55 min)
        out += [frame(f.timestamp + shift, f.arbitration_id, bytes(f.data)) for f in base[a:b]]
        shift += base[b - 1].timestamp - base[a].timestamp
    chunk = draw(st.sampled_from([1, 50, 10**6]))
    return Case(out, len(out), 0, "messages", chunk)


# target -> (the strategy of one case, the property); the tests below run these
TARGETS: dict[str, tuple[st.SearchStrategy, Callable[[Any], None]]] = {
    "decoder": (decoder_inputs(), check_decoder),
    "intake": (flights(2.0, rejectable=False), check_intake),
    "arrays": (raw_arrays(), check_arrays),
    "healthy": (flights(5.0, rejectable=True, max_ops=60, max_gaps=1), check_healthy),
    "ticks": (gappy_flights(), check_sparse_ticks),
}


def tally_report() -> str:
    """Per target: the inputs tried, the frames in them, and how each frame was accounted for."""
    lines = []
    for name in TARGETS:
        t = TALLY[name]
        lines.append(f"{name}: {t['inputs']} inputs tried (max_examples {EXAMPLES[name]})")
        reasons = DECODER_REASONS if name == "decoder" else REASONS
        lines.append(f"  {'frames' if name == 'decoder' else 'frames fed':24s} {t['frames']:>12,d}")
        for title, keys in (("each frame is one of" + ("" if name == "decoder" else " (echoes aside)"), reasons),
                            ("also counted", NOTES if name != "decoder" else ())):
            if keys:
                lines.append(f"  {title}:")
            lines += [f"    {key:22s} {t[key]:>12,d}" for key in keys]
    return "\n".join(lines)


@pytest.fixture(scope="module", autouse=True)
def _print_tally() -> Iterator[None]:
    """``make fuzz`` (CANMON_FUZZ_EXAMPLES set): the tally of every target after the module's tests."""
    yield
    if os.environ.get("CANMON_FUZZ_EXAMPLES"):
        print("\n" + tally_report())


# --- the tests -----------------------------------------------------------------------------------


@fuzz_settings("decoder")
@given(TARGETS["decoder"][0])
def test_decoder_never_raises_and_ok_means_valid(case: tuple) -> None:
    check_decoder(case)


def test_decoder_refuses_wrong_shapes_with_an_input_error() -> None:
    c = codec()
    for ids, data, dlc in [(np.zeros(2), np.zeros((2, 7), np.uint8), np.zeros(2)),
                           (np.zeros(2), np.zeros((3, 8), np.uint8), np.zeros(2)),
                           (np.zeros(2), np.zeros((2, 8), np.int64), np.zeros(2)),
                           (np.zeros(2), np.zeros((2, 8), np.uint8), np.zeros(3))]:
        try:
            c.decode_sensor_batch(ids, data, dlc)
        except InputError as e:
            assert "expected" in str(e)
        else:
            raise AssertionError(f"no InputError for shapes {data.shape} {dlc.shape}")


@fuzz_settings("intake")
@given(TARGETS["intake"][0])
def test_any_mix_of_frames_never_raises_and_every_frame_is_counted_once(case: Case) -> None:
    check_intake(case)


@fuzz_settings("arrays")
@given(TARGETS["arrays"][0])
def test_feed_arrays_takes_any_arrays(case: tuple) -> None:
    check_arrays(case)


@fuzz_settings("healthy")
@given(TARGETS["healthy"][0])
def test_a_healthy_flight_among_junk_never_gets_a_fault_flag(case: Case) -> None:
    check_healthy(case)


@fuzz_settings("ticks")
@given(TARGETS["ticks"][0])
def test_sparse_ticks_equal_dense_ticks(case: Case) -> None:
    check_sparse_ticks(case)


def test_gaps_of_years_cost_nothing() -> None:
    """A jump from relative time to Unix time (or beyond) is skipped, not built tick by tick."""
    base = cruise(1.0)
    m = Monitor(classifier())
    m.feed(list(base))
    for jump in (3.6e5, 1.7e9, 9e9):
        later = [frame(f.timestamp + jump, f.arbitration_id, bytes(f.data)) for f in base[:30]]
        out = m.feed(later)
        assert len(out) < 100
    assert m.counters.gaps_skipped == 3 and m.counters.sensor_frames == len(base) + 90
    assert m.advance_to(1e300) == [] and m.advance_to(math.nan) == []
