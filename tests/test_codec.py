"""canmon.bus.codec: round trips through cantools, E2E CRC and counter, the numpy batch decoder, DBC errors."""

from __future__ import annotations

import re
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from conftest import dbc_without_load
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from canmon.bus.codec import (
    ALL_CHANNELS,
    DEFAULT_DBC,
    SENSOR_MESSAGES,
    Codec,
    FaultCommand,
    FrameError,
    MonitorState,
    crc8h2f_table,
    e2e_crc,
    frames_to_arrays,
    load_dbc,
)
from canmon.channels import CHANNELS, HI, LO, NAMES
from canmon.errors import DbcError, InputError
from canmon.health import FaultClass, Health

FAST = settings(max_examples=60, deadline=None)


SHARED = Codec(load_dbc())  # for hypothesis tests (no function fixtures); they pass counters explicitly
STEPS = np.array(
    [float(SHARED.db.get_message_by_name(c.message).get_signal_by_name(c.name).scale) for c in CHANNELS]
)


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec(load_dbc())


unit_vectors = hnp.arrays(np.float64, 9, elements=st.floats(0.0, 1.0))


def _decode_all(frames: list[can.Message]) -> dict[str, float]:
    out: dict[str, float] = {}
    for f in frames:
        out.update(SHARED.db.decode_message(f.arbitration_id, bytes(f.data)))  # type: ignore[arg-type]
    return out


# --- sensors -------------------------------------------------------------------------------------


@FAST
@given(u=unit_vectors)
def test_sensor_round_trip_within_one_step(u: np.ndarray) -> None:
    codec = SHARED
    values = LO + u * (HI - LO)
    frames = codec.encode_sensors(values, counters=3)
    assert [f.arbitration_id for f in frames] == [0x100, 0x101, 0x102]
    assert all(f.dlc == 8 and not f.is_extended_id for f in frames)
    got = _decode_all(frames)
    for i, name in enumerate(NAMES):
        assert abs(got[name] - values[i]) <= STEPS[i] / 2 + 1e-9 * (HI[i] - LO[i]), name
    assert all(got[f"{m}_Counter"] == 3 for m in SENSOR_MESSAGES)


def test_values_are_clipped_at_the_rails(codec: Codec) -> None:
    below = codec.encode_sensors(LO - 1e6 - np.abs(LO), counters=0)
    above = codec.encode_sensors(HI + 1e6, counters=0)
    lo, hi = _decode_all(below), _decode_all(above)
    for i, name in enumerate(NAMES):
        assert lo[name] == pytest.approx(LO[i], abs=1e-9) and hi[name] == pytest.approx(HI[i], abs=1e-9)


def test_bad_sensor_input_is_refused(codec: Codec) -> None:
    with pytest.raises(InputError, match=r"shape \(8,\)"):
        codec.encode_sensors(np.zeros(8))
    bad = LO.copy()
    bad[4] = np.nan
    with pytest.raises(InputError, match="T25"):
        codec.encode_sensors(bad)
    with pytest.raises(InputError, match="counter 16"):
        codec.encode_sensors(LO, counters=16)


def test_counter_wraps_15_to_0() -> None:
    codec = Codec(load_dbc())
    seen = [codec.decode(codec.encode_sensors(LO)[0])[1]["EngineSensors1_Counter"] for _ in range(18)]
    assert seen == [*range(16), 0, 1]
    health = [codec.decode(codec.encode_health([0] * 9))[1]["SensorHealth_Counter"] for _ in range(17)]
    assert health == [*range(16), 0]
    status = [codec.decode(codec.encode_status(1))[1]["MonitorStatus_Counter"] for _ in range(17)]
    assert status == [*range(16), 0]
    per_message = codec.encode_sensors(
        LO, counters={"EngineSensors1": 15, "EngineSensors2": 0, "EngineSensors3": 7}
    )
    assert [f.data[1] & 0xF for f in per_message] == [15, 0, 7]


@FAST
@given(samples=hnp.arrays(np.float64, (5, 9), elements=st.floats(-0.2, 1.2)), start=st.integers(0, 15))
def test_batch_encoder_equals_encode_sensors(samples: np.ndarray, start: int) -> None:
    codec = SHARED
    values = LO + samples * (HI - LO)
    ids, data = codec.encode_sensor_batch(values, start)
    expect = [f for k, v in enumerate(values) for f in codec.encode_sensors(v, counters=(start + k) % 16)]
    assert ids.tolist() == [f.arbitration_id for f in expect]
    assert [bytes(r) for r in data] == [bytes(f.data) for f in expect]


# --- E2E CRC -------------------------------------------------------------------------------------


@FAST
@given(
    payload=st.binary(min_size=8, max_size=8), frame_id=st.sampled_from([0x100, 0x101, 0x102, 0x180, 0x7FF])
)
def test_e2e_crc_is_cantools_profile2(payload: bytes, frame_id: int) -> None:
    assert e2e_crc(payload, frame_id) == compute_profile2_crc(payload, frame_id & 0xFF)
    flipped = bytes([payload[0] ^ 0xFF]) + payload[1:]  # byte 0 (the CRC's place) is not covered
    assert e2e_crc(flipped, frame_id) == e2e_crc(payload, frame_id)


def test_crc_table_equals_cantools_for_random_payloads(codec: Codec) -> None:
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, (500, 8), dtype=np.uint8)
    ids = rng.choice([0x100, 0x101, 0x102], 500)
    data[:, 0] = [compute_profile2_crc(bytes(r), int(i) & 0xFF) for r, i in zip(data, ids, strict=True)]
    assert codec.decode_sensor_batch(ids, data, np.full(500, 8)).crc_ok.all()
    table = crc8h2f_table()
    assert table.shape == (256,) and table[1] == 0x2F and len(set(table.tolist())) == 256


def test_every_flipped_bit_is_detected(codec: Codec) -> None:
    frames = [*codec.encode_sensors(LO + 0.3 * (HI - LO)), codec.encode_health([1, 0, 0, 0, 0, 0, 0, 7, 15])]
    for f in frames:
        assert codec.crc_ok(f)
        for bit in range(64):
            data = bytearray(f.data)
            data[bit // 8] ^= 1 << (bit % 8)
            bad = can.Message(arbitration_id=f.arbitration_id, data=data, is_extended_id=False)
            assert not codec.crc_ok(bad), (f.arbitration_id, bit)
    short = can.Message(arbitration_id=0x100, data=bytes(frames[0].data[:7]), is_extended_id=False)
    assert not codec.crc_ok(short)
    with pytest.raises(FrameError, match="MonitorStatus .* not E2E"):
        codec.crc_ok(codec.encode_status(MonitorState.running))
    with pytest.raises(FrameError, match="too short"):
        e2e_crc(b"\x00", 0x100)


# --- batch decoder -------------------------------------------------------------------------------


def test_batch_decoder_equals_cantools(codec: Codec) -> None:
    rng = np.random.default_rng(7)
    n = 3000
    ids = rng.choice([0x100, 0x101, 0x102, 0x100, 0x101, 0x102, 0x180, 0x181, 0x1F0, 0x0FF, 0x7FF, 0x500], n)
    data = rng.integers(0, 256, (n, 12), dtype=np.uint8)  # more columns than 8: only 8 are read
    dlc = np.where(rng.random(n) < 0.15, rng.integers(0, 8, n), 8)
    good_crc = rng.random(n) < 0.5
    for k in np.flatnonzero(good_crc):
        data[k, 0] = e2e_crc(bytes(data[k, :8]), int(ids[k]))
    batch = codec.decode_sensor_batch(ids, data, dlc)
    db = codec.db
    for k in range(n):
        payload = bytes(data[k, : dlc[k]])
        if ids[k] not in (0x100, 0x101, 0x102):
            assert batch.index[k] == -1 and not batch.crc_ok[k] and np.isnan(batch.values[k]).all()
            continue
        name = SENSOR_MESSAGES[batch.index[k]]
        assert db.get_message_by_name(name).frame_id == ids[k]
        if dlc[k] != 8:
            with pytest.raises(cantools.database.DecodeError):
                db.decode_message(int(ids[k]), payload)
            assert not batch.dlc_ok[k] and not batch.crc_ok[k] and np.isnan(batch.values[k]).all()
            continue
        sig = db.decode_message(int(ids[k]), payload)
        assert isinstance(sig, dict)
        assert batch.dlc_ok[k]
        assert batch.counter[k] == sig[f"{name}_Counter"]
        assert batch.crc_ok[k] == (sig[f"{name}_CRC"] == compute_profile2_crc(payload, int(ids[k]) & 0xFF))
        expect = [sig[CHANNELS[c].name] for c in codec.channel_index[batch.index[k]]]
        np.testing.assert_allclose(batch.values[k], expect, rtol=0, atol=1e-9)
        in_range = all(CHANNELS[c].lo - 1e-9 <= sig[CHANNELS[c].name] <= CHANNELS[c].hi + 1e-9
                       for c in codec.channel_index[batch.index[k]])
        assert batch.range_ok[k] == in_range
    assert batch.ok.sum() > 0.06 * n  # the mix really has good frames (expected ~9 %: CRC, DLC and range)


def test_batch_decoder_from_messages(codec: Codec) -> None:
    frames = codec.encode_sensors(LO + 0.5 * (HI - LO), counters=9)
    frames += [
        # an extended frame with a sensor id is not ours, a short one is not ok
        can.Message(arbitration_id=0x100, data=bytes(frames[0].data), is_extended_id=True),
        can.Message(arbitration_id=0x101, data=bytes(frames[1].data[:6]), is_extended_id=False),
        codec.encode_fault_clear(),
        can.Message(
            arbitration_id=0x102, data=bytes(frames[2].data), is_extended_id=False, is_error_frame=True
        ),
    ]
    ids, data, dlc = frames_to_arrays(frames)
    b = codec.decode_sensor_batch(ids, data, dlc)
    assert b.index.tolist() == [0, 1, 2, -1, 1, -1, -1]
    assert b.ok.tolist() == [True, True, True, False, False, False, False]
    assert b.counter[:3].tolist() == [9, 9, 9]
    values = np.full(9, np.nan)
    values[codec.channel_index.ravel()] = b.values[:3].ravel()
    np.testing.assert_allclose(values, LO + 0.5 * (HI - LO), atol=0.03)
    ext = codec.decode_sensor_batch(np.array([0x100]), data[:1], np.array([8]), is_extended=np.array([True]))
    assert ext.index.tolist() == [-1]
    with pytest.raises(InputError, match="expected \\(2, >= 8\\) uint8"):
        codec.decode_sensor_batch(np.zeros(2), np.zeros((2, 7), np.uint8), np.zeros(2))


# --- health, status, commands --------------------------------------------------------------------


def test_health_round_trip(codec: Codec) -> None:
    states = [Health.normal, Health.bias, Health.signal_lost, Health.not_available, 3, 0, 6, 5, 1]
    name, sig = codec.decode(codec.encode_health(states, counter=4))
    assert name == "SensorHealth" and sig["SensorHealth_Counter"] == 4
    assert [sig[f"{c}_Health"] for c in NAMES] == [int(s) for s in states]
    named = codec.decode(codec.encode_health(states), choices=True)[1]
    assert named["P5_Health"] == "short_circuit" and named["NH_Health"] == "not_available"
    with pytest.raises(InputError, match="T1_Health = 9 is not a Health value"):
        codec.encode_health([0, 9, 0, 0, 0, 0, 0, 0, 0])


def test_status_frame_count_rolls_over_and_error_counts_saturate(codec: Codec) -> None:
    frame = codec.encode_status(MonitorState.degraded, 65536 + 5, 70000, 3, 3336, counter=15)
    name, sig = codec.decode(frame)
    assert name == "MonitorStatus"
    assert sig == {
        "MonitorStatus_State": 2,
        "MonitorStatus_Counter": 15,
        "FramesReceived": 5,  # a running frame count: receivers take differences modulo 2^16
        "CrcErrors": 65535,  # held at the signal's maximum, not 70000 mod 65536
        "CounterErrors": 3,
        "Timeouts": 255,  # 3,336 timeouts: 255, not 3,336 mod 256 = 8
    }
    assert codec.decode(frame, choices=True)[1]["MonitorStatus_State"] == "degraded"
    assert codec.decode(codec.encode_status(MonitorState.running, timeouts=254))[1]["Timeouts"] == 254
    with pytest.raises(InputError, match="CrcErrors = -1 is negative"):
        codec.encode_status(MonitorState.running, crc_errors=-1)


def test_status_counts_saturate_at_the_dbc_maximum(tmp_path: Path) -> None:
    # the limit is the DBC's, read through cantools: a DBC that gives Timeouts [0|200] holds it at 200
    dbc = tmp_path / "engine.dbc"
    text = DEFAULT_DBC.read_text()
    assert ' SG_ Timeouts : 56|8@1+ (1,0) [0|255] "" HIL' in text
    dbc.write_text(text.replace(' SG_ Timeouts : 56|8@1+ (1,0) [0|255]', ' SG_ Timeouts : 56|8@1+ (1,0) [0|200]'))
    other = Codec(load_dbc(dbc))
    assert other.status_limit("Timeouts") == 200 and other.status_limit("FramesReceived") is None
    assert other.decode(other.encode_status(MonitorState.running, timeouts=3336))[1]["Timeouts"] == 200


def test_load_counts_saturate_and_a_dbc_without_monitor_load_still_loads(codec: Codec, tmp_path: Path) -> None:
    name, sig = codec.decode(codec.encode_load(70000, 3, counter=2))
    assert name == "MonitorLoad" and sig == {"MonitorLoad_Counter": 2, "HopsSkipped": 65535, "FramesDropped": 3}
    assert codec.has_load and codec.status_limit("HopsSkipped") == 65535
    with pytest.raises(InputError, match="FramesDropped = -1 is negative"):
        codec.encode_load(0, -1)
    old = tmp_path / "old.dbc"
    old.write_text(dbc_without_load(DEFAULT_DBC.read_text()))
    other = Codec(load_dbc(old))
    assert not other.has_load and "MonitorLoad" not in other.frame_ids and len(other.db.messages) == 8
    with pytest.raises(FrameError, match="no MonitorLoad"):
        other.encode_load(1, 0)
    # where a DBC has it, it must have its signals
    broken = tmp_path / "broken.dbc"
    broken.write_text(DEFAULT_DBC.read_text().replace(" SG_ HopsSkipped :", " SG_ HopsSkippd :"))
    with pytest.raises(DbcError, match="message MonitorLoad lacks signal HopsSkipped"):
        load_dbc(broken)


commands = st.builds(
    FaultCommand,
    channel=st.integers(0, 8),
    fault=st.sampled_from([f for f in FaultClass if f]),
    magnitude=st.floats(-3.2768, 3.2767),
    rate=st.floats(-3.2768, 3.2767),
    frequency=st.floats(0, 63.75),
    start_delay=st.floats(0, 25.5),
    duration=st.floats(0, 127.5),
)


@FAST
@given(cmd=commands)
def test_fault_inject_round_trip(cmd: FaultCommand) -> None:
    codec = SHARED
    frame = codec.encode_fault_inject(cmd)
    assert frame.arbitration_id == 0x1F0 and frame.dlc == 8
    back = codec.decode_fault_inject(frame)
    assert (back.channel, back.fault) == (cmd.channel, cmd.fault) and isinstance(back.fault, FaultClass)
    for field, step in (("magnitude", 1e-4), ("rate", 1e-4), ("frequency", 0.25), ("start_delay", 0.1)):
        assert abs(getattr(back, field) - getattr(cmd, field)) <= step / 2 + 1e-9, field
    assert abs(back.duration - cmd.duration) <= 0.25 + 1e-9


def test_fault_inject_refuses_bad_commands(codec: Codec) -> None:
    with pytest.raises(InputError, match="FaultInject: class 0 is not a fault class"):
        codec.encode_fault_inject(FaultCommand(0, FaultClass.normal))
    with pytest.raises(InputError, match="FaultInject.*Magnitude"):
        codec.encode_fault_inject(FaultCommand(0, FaultClass.bias, magnitude=4.0))
    with pytest.raises(FrameError, match="channel 9 is outside"):
        bad = can.Message(arbitration_id=0x1F0, data=bytes([0x19, 0, 0, 0, 0, 0, 0, 0]), is_extended_id=False)
        codec.decode_fault_inject(bad)
    with pytest.raises(FrameError, match="not FaultInject"):
        codec.decode_fault_inject(codec.encode_fault_clear(3))


@pytest.mark.parametrize("channel", [0, 4, 8, ALL_CHANNELS])
def test_fault_clear_and_monitor_reset_round_trip(codec: Codec, channel: int) -> None:
    assert codec.decode(codec.encode_fault_clear(channel)) == ("FaultClear", {"FaultClear_Channel": channel})
    assert codec.decode(codec.encode_monitor_reset(channel)) == (
        "MonitorReset",
        {"MonitorReset_Channel": channel},
    )
    target = "all" if channel == ALL_CHANNELS else NAMES[channel]
    assert (
        codec.decode(codec.encode_monitor_reset(channel), choices=True)[1]["MonitorReset_Channel"] == target
    )


def test_channel_commands_refuse_bad_channels(codec: Codec) -> None:
    with pytest.raises(InputError, match="FaultClear: channel 9 is neither 0..8 nor 255"):
        codec.encode_fault_clear(9)
    with pytest.raises(InputError, match="MonitorReset: channel -1"):
        codec.encode_monitor_reset(-1)


def test_decode_refuses_unknown_and_short_frames(codec: Codec) -> None:
    with pytest.raises(FrameError, match="standard frame id 0x123 is not in the DBC"):
        codec.decode(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
    with pytest.raises(FrameError, match="extended frame id 0x100"):
        codec.decode(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True))
    with pytest.raises(FrameError, match="EngineSensors2 frame has 5 data bytes, the DBC says 8"):
        codec.decode(can.Message(arbitration_id=0x101, data=bytes(5), is_extended_id=False))


# --- loading -------------------------------------------------------------------------------------


def _edit(tmp_path: Path, pattern: str, repl: str) -> Path:
    text = DEFAULT_DBC.read_text(encoding="ascii")
    new, n = re.subn(pattern, repl, text, flags=re.MULTILINE)
    assert n, pattern
    out = tmp_path / "edited.dbc"
    out.write_text(new, encoding="ascii")
    return out


def test_dbc_lacking_a_signal(tmp_path: Path) -> None:
    path = _edit(tmp_path, r"^(?: SG_ T25 :|CM_ SG_ 257 T25 ).*\n", "")
    with pytest.raises(DbcError, match=re.escape(str(path)) + ".*EngineSensors2 lacks signal T25"):
        load_dbc(path)


def test_dbc_with_a_wrong_range(tmp_path: Path) -> None:
    path = _edit(tmp_path, r'\[0\|120\] "deg"', '[0|100] "deg"')
    with pytest.raises(
        DbcError, match=r"edited\.dbc.*EngineSensors1\.PLA has range \[0, 100\].*\[0\.0, 120\.0\]"
    ):
        load_dbc(path)


def test_dbc_lacking_crc_and_counter(tmp_path: Path) -> None:
    path = _edit(
        tmp_path, r"^ SG_ SensorHealth_(?:CRC|Counter) :.*\n|^CM_ SG_ 384 SensorHealth_(CRC|Counter).*\n", ""
    )
    with pytest.raises(DbcError, match="SensorHealth lacks signal SensorHealth_CRC.*SensorHealth_Counter"):
        load_dbc(path)


def test_missing_and_unparsable_files(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="nope.dbc does not exist"):
        load_dbc(tmp_path / "nope.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION "x"\nBO_ 256 Broken: 8 EEC\n SG_ A : 0|8@1+ (1,0 [0|1] "" X\n', encoding="ascii")
    with pytest.raises(DbcError, match="bad.dbc cannot be loaded"):
        load_dbc(bad)


def test_default_codec_uses_the_repository_dbc() -> None:
    assert Codec().frame_ids["EngineSensors1"] == 0x100


def test_codec_checks_a_given_database() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 256 EngineSensors1: 8 A\n SG_ PLA : 16|16@1+ (0.002,0) [0|120] "deg" A\n',
        database_format="dbc",
    )
    with pytest.raises(DbcError, match="message EngineSensors2 is missing"):
        Codec(db)  # type: ignore[arg-type]
