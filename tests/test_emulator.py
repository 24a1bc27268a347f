"""The emulator on a real python-can virtual bus, decoded with cantools against the real DBC."""

from __future__ import annotations

import threading

import can
import cantools
import numpy as np
import pytest
from conftest import virtual_bus

from canmon.bus.codec import DEFAULT_DBC, Codec, FaultCommand, e2e_crc
from canmon.channels import BY_NAME, INDEX, NAMES
from canmon.health import FaultClass
from canmon.sim.emulator import Emulator, run
from canmon.sim.scenario import parse_scenario
from canmon.sim.simulation import run_scenario

SCENARIO = {"duration_s": 3, "seed": 5, "manoeuvre": {"kind": "ramps"}}


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append(m)
    return out


def test_frames_decode_to_the_simulated_readings(channel_name: str) -> None:
    sc = parse_scenario(SCENARIO)
    with virtual_bus(channel_name) as tx, virtual_bus(channel_name) as rx:
        stats = run(Emulator(sc), tx, duration_s=3.0, realtime=False)
        frames = _drain(rx)
    assert stats.frames_sent == len(frames) == 900
    db = cantools.database.load_file(DEFAULT_DBC, strict=True)
    expected = run_scenario(sc, duration_s=3.0).reading
    got = np.zeros_like(expected)
    counters: dict[int, list[int]] = {}
    for k, m in enumerate(frames):
        msg = db.get_message_by_frame_id(m.arbitration_id)
        sig = msg.decode(m.data)
        assert m.data[0] == e2e_crc(bytes(m.data), m.arbitration_id)
        counters.setdefault(m.arbitration_id, []).append(int(sig[f"{msg.name}_Counter"]))
        for name, value in sig.items():
            if name in INDEX:
                got[k // 3, INDEX[name]] = value
    for cs in counters.values():
        assert cs == [i % 16 for i in range(300)]
    step = np.array([db.get_message_by_name(BY_NAME[n].message).get_signal_by_name(n).scale for n in NAMES])
    assert np.all(np.abs(got - expected) <= step / 2 + 1e-9)


def test_timestamps_are_10ms_apart_in_fast_mode() -> None:
    frames = Emulator(parse_scenario(SCENARIO), start_time=100.0).step(50)
    ts = np.array([m.timestamp for m in frames]).reshape(50, 3)
    assert ts[0, 0] == 100.0
    np.testing.assert_allclose(np.diff(ts[:, 0]), 0.01, atol=1e-9)
    assert [m.arbitration_id for m in frames[:3]] == [0x100, 0x101, 0x102]


def test_fault_inject_over_the_bus_takes_effect(channel_name: str) -> None:
    codec = Codec()
    sc = parse_scenario({"seed": 1, "manoeuvre": {"kind": "hold", "start": "cruise"}})
    emulator = Emulator(sc)
    stop = threading.Event()
    with virtual_bus(channel_name) as tx, virtual_bus(channel_name) as rig:
        worker = threading.Thread(target=run, args=(emulator, tx),
                                  kwargs={"duration_s": None, "realtime": False, "stop": stop})
        worker.start()
        try:
            cmd = FaultCommand(channel=INDEX["P3"], fault=FaultClass.open_circuit, magnitude=0.01)
            rig.send(codec.encode_fault_inject(cmd))
            deadline = 0
            while not emulator.sim.faults and deadline < 500:
                stop.wait(0.01)
                deadline += 1
        finally:
            stop.set()
            worker.join(5)
        _drain(rig)
    (fault,) = emulator.sim.faults
    assert fault.channel == "P3" and fault.kind is FaultClass.open_circuit and fault.level == pytest.approx(0.01)
    later = emulator.sim.advance(10).reading[:, INDEX["P3"]]
    assert np.all(later > BY_NAME["P3"].hi - 0.05 * BY_NAME["P3"].range)


def test_fault_clear_and_bad_commands() -> None:
    codec = Codec()
    emulator = Emulator(parse_scenario({"seed": 2}))
    emulator.step(100)
    emulator.handle(codec.encode_fault_inject(FaultCommand(INDEX["T5"], FaultClass.bias, magnitude=0.1)))
    emulator.handle(codec.encode_fault_inject(FaultCommand(INDEX["NL"], FaultClass.drift, rate=0.05,
                                                           start_delay=0.5, duration=2.0)))
    assert [f.channel for f in emulator.sim.faults] == ["T5", "NL"]
    nl = emulator.sim.faults[1]
    assert nl.start_s == pytest.approx(1.5) and nl.end_s == pytest.approx(3.5) and nl.rate == pytest.approx(0.05)
    emulator.step(100)
    emulator.handle(codec.encode_fault_clear(INDEX["T5"]))
    assert emulator.sim.faults[0].end_s == pytest.approx(2.0)
    emulator.handle(codec.encode_fault_clear())
    emulator.step(100)
    assert all(f.end_s <= emulator.time_s for f in emulator.sim.faults)
    assert emulator.handle(can.Message(arbitration_id=0x7FF, data=b"")) is None
    bad = can.Message(arbitration_id=0x1F1, data=bytes([42]), is_extended_id=False)
    with pytest.raises(Exception, match="channel 42"):
        emulator.handle(bad)
