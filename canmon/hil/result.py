"""The result of one scenario run: what the rig measured, and the checks it passes or fails."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from canmon.hil.evaluation import ExpectationResult, Flag

__all__ = ["ScenarioResult"]


@dataclass
class ScenarioResult:
    """One scenario run: its expectations, unexplained flags, frame counts and replay check."""

    name: str
    source: str
    passed: bool
    duration_s: float
    wall_s: float = 0.0
    error: str | None = None  # the rig failed (not the monitor)
    expectations: list[ExpectationResult] = field(default_factory=list)
    unexpected_flags: list[Flag] = field(default_factory=list)
    never_normal: list[str] = field(default_factory=list)
    no_other_flags: bool = True
    frames: dict[str, Any] = field(default_factory=dict)
    monitor: dict[str, Any] = field(default_factory=dict)
    emulator: dict[str, Any] = field(default_factory=dict)
    injections: list[dict[str, Any]] = field(default_factory=list)
    workdir: str = ""
    pids: dict[str, int] = field(default_factory=dict)  # of the processes it started (all stopped at the end)
    replay: dict[str, Any] = field(default_factory=dict)  # the monitor's --log replayed: same flags as live?
    code_sha256: str = ""  # canmon's sources when the scenario started (see code_fingerprint)

    def checks(self) -> list[tuple[str, bool, str]]:
        """(check, passed, detail) for the table."""
        out: list[tuple[str, bool, str]] = []
        if self.error:
            out.append(("rig", False, self.error))
            return out
        if self.no_other_flags:
            detail = ", ".join(f"{f.channel} {f.state} at {f.t:.2f} s" for f in self.unexpected_flags[:4])
            more = len(self.unexpected_flags) - 4
            out.append(("no other flags", not self.unexpected_flags,
                        (detail + (f" (+{more} more)" if more > 0 else "")) or "none"))
        out.append(("every channel normal first", not self.never_normal,
                    ", ".join(self.never_normal) + " never normal" if self.never_normal else "yes"))
        f = self.frames
        out.append(("no frames lost", bool(f.get("ok")), f.get("detail", "")))
        r = self.replay
        out.append(("replay of its log = live", bool(r.get("identical")), r.get("detail", "not run")))
        return out
