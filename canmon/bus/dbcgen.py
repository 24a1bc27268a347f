"""Generate ``dbc/engine.dbc`` from the channel table and the health enums (one source of truth).

``build_dbc()`` is the file's text; ``main(argv)`` is the command ``tools/build/make_dbc.py`` runs:

    python tools/build/make_dbc.py                 # (re)write dbc/engine.dbc
    python tools/build/make_dbc.py --output X.dbc  # write elsewhere
    python tools/build/make_dbc.py --check         # exit 1 if dbc/engine.dbc is not what this writes

The output is deterministic: ``tests/test_dbc.py`` regenerates it and compares byte for byte.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path

from canmon.bus.codec import (
    ALL_CHANNELS,
    FAULT_CLEAR,
    FAULT_INJECT,
    HEALTH_MESSAGE,
    LOAD_MESSAGE,
    MONITOR_RESET,
    STATUS_MESSAGE,
    MonitorState,
    counter_signal,
    crc_signal,
    health_signal,
)
from canmon.channels import CHANNELS, messages
from canmon.health import FAULTS, Health
from canmon.paths import DBC_DIR

__all__ = ["DBC_VERSION", "DEFAULT_OUTPUT", "GENERATOR", "build_dbc", "layout", "main"]

DBC_VERSION = "canmon-engine 1.0"
DEFAULT_OUTPUT = DBC_DIR / "engine.dbc"
GENERATOR = "tools/build/make_dbc.py"  # the script the DBC's header names: it runs main()

SENSOR_IDS = (0x100, 0x101, 0x102)
HEALTH_ID, STATUS_ID, LOAD_ID = 0x180, 0x181, 0x182
FAULT_INJECT_ID, FAULT_CLEAR_ID, MONITOR_RESET_ID = 0x1F0, 0x1F1, 0x1F2
SENSOR_CYCLE_MS, HEALTH_CYCLE_MS, STATUS_CYCLE_MS = 10, 100, 1000  # MonitorLoad goes with MonitorStatus

NODES = {
    "EEC": "engine electronic control: sends the sensor frames (the emulator on the bench)",
    "MON": "the sensor-fault monitor (canmon monitor): sends health flags and its status",
    "HIL": "hardware-in-the-loop rig: injects and clears sensor faults, resets the monitor",
}

CRC_COMMENT = "AUTOSAR E2E profile 2 CRC-8H2F over bytes 1..7 and the data id (frame id & 0xFF)"
COUNTER_COMMENT = "AUTOSAR E2E profile 2 counter: +1 mod 16 with every transmission of this message"
ROLLING = "rolls over by design: receivers take differences modulo 2^{bits}"
SATURATING = "the count so far, saturating: held at {hi} (read: at least {hi}) once it gets there"


@dataclass
class Sig:
    name: str
    start: int
    length: int
    receivers: str
    comment: str
    factor: Decimal = Decimal(1)
    offset: Decimal = Decimal(0)
    lo: Decimal | None = None  # None: the raw range
    hi: Decimal | None = None
    unit: str = ""
    signed: bool = False
    choices: dict[int, str] = field(default_factory=dict)

    def line(self) -> str:
        raw_lo = -(1 << (self.length - 1)) if self.signed else 0
        raw_hi = (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1
        lo = self.lo if self.lo is not None else self.offset + raw_lo * self.factor
        hi = self.hi if self.hi is not None else self.offset + raw_hi * self.factor
        sign = "-" if self.signed else "+"
        return (
            f" SG_ {self.name} : {self.start}|{self.length}@1{sign} ({_num(self.factor)},{_num(self.offset)})"
            f' [{_num(lo)}|{_num(hi)}] "{self.unit}" {self.receivers}'
        )


@dataclass
class Msg:
    frame_id: int
    name: str
    sender: str
    comment: str
    signals: list[Sig]
    cycle_ms: int = 0  # 0: sent on event
    dlc: int = 8


def _dec(x: float | int) -> Decimal:
    return Decimal(repr(x)) if isinstance(x, float) else Decimal(x)


def _num(x: Decimal) -> str:
    s = format(x.normalize(), "f")
    return "0" if s == "-0" else s


def nice_factor(span: Decimal, bits: int = 16) -> Decimal:
    """The smallest 1, 2 or 5 x 10^k with span / factor <= 2^bits - 1."""
    limit = (1 << bits) - 1
    for k in range(-12, 13):
        for m in (1, 2, 5):
            f = Decimal(m).scaleb(k)
            if span / f <= limit:
                return f
    raise ValueError(f"span {span} does not fit {bits} bits with a factor up to 5e12")


def e2e_header(message: str, receivers: str) -> list[Sig]:
    return [
        Sig(crc_signal(message), 0, 8, receivers, CRC_COMMENT),
        Sig(counter_signal(message), 8, 4, receivers, COUNTER_COMMENT, hi=Decimal(15)),
    ]


def channel_choices() -> dict[int, str]:
    return {i: c.name for i, c in enumerate(CHANNELS)}


def layout() -> list[Msg]:
    """Every message of the engine network, in frame id order."""
    out = []
    for frame_id, (name, chans) in zip(SENSOR_IDS, messages().items(), strict=True):
        sigs = e2e_header(name, "MON")
        for i, c in enumerate(chans):
            lo, hi = _dec(c.lo), _dec(c.hi)
            sigs.append(
                Sig(c.name, 16 * (i + 1), 16, "MON", c.description, nice_factor(hi - lo), lo, lo, hi, c.unit)
            )
        names = ", ".join(c.name for c in chans)
        out.append(Msg(frame_id, name, "EEC", f"engine sensors {names}", sigs, SENSOR_CYCLE_MS))

    health = {h.value: h.name for h in Health}
    sigs = e2e_header(HEALTH_MESSAGE, "EEC,HIL")
    for i, c in enumerate(CHANNELS):
        comment = f"monitor's verdict on {c.name} ({c.description})"
        sigs.append(Sig(health_signal(c.name), 12 + 4 * i, 4, "EEC,HIL", comment, choices=health))
    out.append(Msg(HEALTH_ID, HEALTH_MESSAGE, "MON", "per-channel sensor health", sigs, HEALTH_CYCLE_MS))

    states = {s.value: s.name for s in MonitorState}
    sigs = [
        Sig(f"{STATUS_MESSAGE}_State", 0, 4, "HIL", "monitor state", hi=Decimal(max(states)), choices=states),
        Sig(counter_signal(STATUS_MESSAGE), 4, 4, "HIL", "+1 mod 16 with every transmission", hi=Decimal(15)),
        Sig("FramesReceived", 8, 16, "HIL", "sensor frames received, " + ROLLING.format(bits=16)),
        Sig("CrcErrors", 24, 16, "HIL", "sensor frames with a bad E2E CRC, " + SATURATING.format(hi=65535)),
        Sig(
            "CounterErrors",
            40,
            16,
            "HIL",
            "E2E counter jumps (lost or repeated frames), " + SATURATING.format(hi=65535),
        ),
        Sig("Timeouts", 56, 8, "HIL", "sensor message timeouts, " + SATURATING.format(hi=255)),
    ]
    out.append(Msg(STATUS_ID, STATUS_MESSAGE, "MON", "monitor state and error counts", sigs, STATUS_CYCLE_MS))

    sigs = [
        Sig(counter_signal(LOAD_MESSAGE), 0, 4, "HIL", "+1 mod 16 with every transmission", hi=Decimal(15)),
        Sig("HopsSkipped", 8, 16, "HIL",
            "hops not classified so that the monitor kept up with the bus (MonitorStatus_State degraded while "
            "it skips), " + SATURATING.format(hi=65535)),
        Sig("FramesDropped", 24, 16, "HIL",
            "frames the monitor's full intake queue dropped, the oldest first, " + SATURATING.format(hi=65535)),
    ]
    out.append(Msg(LOAD_ID, LOAD_MESSAGE, "MON", "monitor load: what it skipped to keep up", sigs, STATUS_CYCLE_MS,
                   dlc=5))

    faults = {f.value: f.name for f in FAULTS}
    n_ch = Decimal(len(CHANNELS) - 1)
    p = f"{FAULT_INJECT}_"
    sigs = [
        Sig(p + "Channel", 0, 4, "EEC", "channel index", hi=n_ch, choices=channel_choices()),
        Sig(
            p + "Class",
            4,
            4,
            "EEC",
            "fault class",
            lo=Decimal(min(faults)),
            hi=Decimal(max(faults)),
            choices=faults,
        ),
        Sig(
            p + "Magnitude",
            8,
            16,
            "EEC",
            "fault size as a signed fraction of the channel range R; short/open circuit: the level's offset"
            " from the rail",
            Decimal("0.0001"),
            unit="R",
            signed=True,
        ),
        Sig(
            p + "Rate",
            24,
            16,
            "EEC",
            "drift rate, fraction of R per second",
            Decimal("0.0001"),
            unit="R/s",
            signed=True,
        ),
        Sig(
            p + "Frequency",
            40,
            8,
            "EEC",
            "periodic disturbance frequency; spike: the number of pulses",
            Decimal("0.25"),
            unit="Hz",
        ),
        Sig(p + "StartDelay", 48, 8, "EEC", "delay from reception to onset", Decimal("0.1"), unit="s"),
        Sig(p + "Duration", 56, 8, "EEC", "fault duration, 0 = until cleared", Decimal("0.5"), unit="s"),
    ]
    out.append(Msg(FAULT_INJECT_ID, FAULT_INJECT, "HIL", "inject a sensor fault into one channel", sigs))

    targets = {**channel_choices(), ALL_CHANNELS: "all"}
    out.append(
        Msg(
            FAULT_CLEAR_ID,
            FAULT_CLEAR,
            "HIL",
            "stop injected faults",
            [
                Sig(
                    f"{FAULT_CLEAR}_Channel",
                    0,
                    8,
                    "EEC",
                    f"channel index, {ALL_CHANNELS} = all",
                    choices=targets,
                ),
            ],
            dlc=1,
        )
    )
    out.append(
        Msg(
            MONITOR_RESET_ID,
            MONITOR_RESET,
            "HIL",
            "clear the monitor's latched fault flags",
            [
                Sig(
                    f"{MONITOR_RESET}_Channel",
                    0,
                    8,
                    "MON",
                    f"channel index, {ALL_CHANNELS} = all",
                    choices=targets,
                ),
            ],
            dlc=1,
        )
    )
    return out


NS = (
    "NS_DESC_ CM_ BA_DEF_ BA_ VAL_ CAT_DEF_ CAT_ FILTER BA_DEF_DEF_ EV_DATA_ ENVVAR_DATA_ SGTYPE_ SGTYPE_VAL_"
    " BA_DEF_SGTYPE_ BA_SGTYPE_ SIG_TYPE_REF_ VAL_TABLE_ SIG_GROUP_ SIG_VALTYPE_ SIGTYPE_VALTYPE_ BO_TX_BU_"
    " BA_DEF_REL_ BA_REL_ BA_DEF_DEF_REL_ BU_SG_REL_ BU_EV_REL_ BU_BO_REL_ SG_MUL_VAL_"
).split()


def _q(s: str) -> str:
    if '"' in s or not s.isascii():
        raise ValueError(f"DBC string {s!r} must be ASCII without double quotes")
    return f'"{s}"'


def build_dbc() -> str:
    """The DBC text (LF line endings, ASCII)."""
    msgs = layout()
    lines = [
        f"// engine.dbc: GENERATED by {GENERATOR} from canmon/channels.py and canmon/health.py.",
        f"// Do not edit: change those tables and run `python {GENERATOR}`.",
        f"VERSION {_q(DBC_VERSION)}",
        "",
        "NS_ :",
        *(f"\t{n}" for n in NS),
        "",
        "BS_:",
        "",
        "BU_: " + " ".join(NODES),
        "",
    ]
    for m in msgs:
        lines.append(f"BO_ {m.frame_id} {m.name}: {m.dlc} {m.sender}")
        lines += [s.line() for s in m.signals]
        lines.append("")
    lines.append(f"CM_ {_q(f'canmon engine network {DBC_VERSION}; generated by {GENERATOR}')};")
    lines += [f"CM_ BU_ {n} {_q(c)};" for n, c in NODES.items()]
    for m in msgs:
        lines.append(f"CM_ BO_ {m.frame_id} {_q(m.comment)};")
        lines += [f"CM_ SG_ {m.frame_id} {s.name} {_q(s.comment)};" for s in m.signals]
    lines += [
        'BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ BO_ "GenMsgSendType" ENUM "Cyclic","Event";',
        'BA_DEF_DEF_ "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_ "GenMsgSendType" "Event";',
    ]
    for m in msgs:
        if m.cycle_ms:
            lines.append(f'BA_ "GenMsgCycleTime" BO_ {m.frame_id} {m.cycle_ms};')
            lines.append(f'BA_ "GenMsgSendType" BO_ {m.frame_id} 0;')
    for m in msgs:
        for s in m.signals:
            if s.choices:
                pairs = " ".join(f"{k} {_q(v)}" for k, v in sorted(s.choices.items()))
                lines.append(f"VAL_ {m.frame_id} {s.name} {pairs} ;")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--output", type=Path, default=DEFAULT_OUTPUT, help="where to write (default: %(default)s)"
    )
    parser.add_argument(
        "--check", action="store_true", help="do not write; exit 1 if the output file differs"
    )
    args = parser.parse_args(argv)
    text = build_dbc().encode("ascii")
    if args.check:
        same = args.output.is_file() and args.output.read_bytes() == text
        print(f"{args.output}: {'up to date' if same else f'differs from {GENERATOR}; regenerate it'}")
        return 0 if same else 1
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_bytes(text)
    print(f"wrote {args.output} ({len(text)} bytes)")
    return 0

