"""A fleet of logs: ``canmon replay`` of many logs at once, one row per log.

Each log is replayed by `replay_one`, the same pure function wherever it runs: it builds a fresh monitor
with ``make_monitor`` (a picklable callable: ``canmon replay`` passes its own builder bound to the monitor
flags, `canmon.cli._monitor_args.monitor_builder`), feeds it the log with `canmon.bus.replay.replay`, and
returns a `FleetRow`. The monitor core is a pure function of the
timestamped frames, so a row does not depend on where or beside what it was computed: `run_fleet` spreads
the logs over local processes (``jobs``) or over the workers of a running Dask scheduler (``cluster``),
and the rows equal those of a replay of each log alone.

A log that cannot be replayed (unreadable, no usable frame, an unknown format, a broken scenario sidecar)
is a failed row with the error, never a failed fleet; so is a log whose worker died.

Dask is an optional extra (``pip install 'canmon[fleet]'``); only `run_fleet` with a ``cluster`` imports it,
and the monitor never does. Local processes are started with ``spawn``: the parent may hold onnxruntime's
threads, which a forked child would inherit in an unknown state.

**A row** (`FleetRow.record`, the CSV's columns, `COLUMNS`): the log's path, ``ok``/``failed`` and the
error text, the scenario's name where the log has a sidecar (`canmon.sim.groundtruth`), frames read,
``errors`` (lines that were no frame, plus frames the monitor rejected as broken: CRC, DLC, range,
duplicate counter, bad timestamp), seconds of traffic, confirmed detections, channels flagged,
``false_alarms`` (empty when the log's scenario is unknown), wall seconds the worker spent on the log
(monitor built, log read and fed), and per channel the class and frame time of its first confirmed flag.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canmon.channels import NAMES
from canmon.errors import CanmonError

if TYPE_CHECKING:
    from canmon.monitor import Monitor

HEALTHY = "healthy (--healthy)"  # the scenario of a log said to hold no fault, that has no sidecar
FLEET_EXTRA = "fleet"  # pyproject's optional extra that brings Dask
CONNECT_TIMEOUT_S = 20.0  # to reach a Dask scheduler
TIME_DIGITS = 6  # frame times in a row are rounded to the microsecond (candump's resolution)

BASE_COLUMNS = ("log", "status", "error", "scenario", "frames", "errors", "span_s", "detections", "flags",
                "false_alarms", "wall_s")
COLUMNS = BASE_COLUMNS + tuple(c for ch in NAMES for c in (f"{ch}_class", f"{ch}_first_s"))


@dataclass
class FleetRow:
    log: str
    status: str  # "ok" or "failed"
    error: str = ""
    scenario: str = ""  # from the log's sidecar; "" when the log has none
    frames: int | None = None
    errors: int | None = None
    span_s: float | None = None
    detections: int | None = None
    false_alarms: int | None = None  # None: the log's scenario is unknown (or the log failed)
    wall_s: float = 0.0
    first_flags: dict[str, tuple[str, float]] = field(default_factory=dict)  # channel -> (class, frame time)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def record(self) -> dict[str, Any]:
        """The row as the CSV's columns (`COLUMNS`); None where a value is unknown."""
        r: dict[str, Any] = {"log": self.log, "status": self.status, "error": self.error, "scenario": self.scenario,
                             "frames": self.frames, "errors": self.errors, "span_s": self.span_s,
                             "detections": self.detections, "flags": len(self.first_flags) if self.ok else None,
                             "false_alarms": self.false_alarms, "wall_s": round(self.wall_s, 3)}
        for ch in NAMES:
            cls, t = self.first_flags.get(ch, (None, None))
            r[f"{ch}_class"], r[f"{ch}_first_s"] = cls, t
        return r


def replay_one(log: str | Path, make_monitor: Callable[[], Monitor]) -> FleetRow:
    """Replay one log with a fresh monitor from ``make_monitor()``; never raises (but KeyboardInterrupt): what
    goes wrong is the failed row's error."""
    from canmon.bus.replay import no_sensor_frame, replay
    from canmon.sim.groundtruth import load_sidecar

    t0 = time.perf_counter()
    row = FleetRow(str(log), "failed")
    try:
        truth = load_sidecar(log)
        monitor = make_monitor()
        result = replay(monitor, log)
        unusable = no_sensor_frame(result, monitor)
        if unusable is not None:
            raise CanmonError(unusable)
        c, s = monitor.counters, result.stats
        detections = result.summary["detections"]
        assert isinstance(detections, list)
        row.status = "ok"
        row.frames = s.frames
        row.errors = (s.malformed_count + c.crc_errors + c.dlc_errors + c.range_errors + c.duplicates
                      + c.bad_timestamps)
        row.span_s = round(result.span_s, TIME_DIGITS)
        row.detections = len(detections)
        for d in detections:
            row.first_flags.setdefault(d["channel"], (d["class"], round(float(d["time"]), TIME_DIGITS)))
        if truth is not None:
            row.scenario = truth.scenario
            row.false_alarms = len(truth.false_alarms(detections))
    except CanmonError as e:
        row.error = str(e)
    except OSError as e:
        row.error = f"cannot read '{log}': {e.strerror or e}"
    except Exception as e:  # a fault in one log's replay (a bug) must not cost the other logs their rows
        row.error = f"{type(e).__name__}: {e}"
    row.wall_s = time.perf_counter() - t0
    return row


def run_fleet(logs: Sequence[str | Path], make_monitor: Callable[[], Monitor], *, jobs: int = 1,
              cluster: str | None = None, on_row: Callable[[FleetRow], None] | None = None) -> list[FleetRow]:
    """One row per log, in the order of ``logs``: in this process (``jobs`` 1), in ``jobs`` local processes,
    or on the workers of the Dask scheduler at ``cluster`` (its workers must see the logs at these paths).
    ``on_row`` is called with each row as it is done."""
    paths = [str(p) for p in logs]
    say = on_row or (lambda row: None)
    if cluster is not None:
        rows = _on_dask(paths, make_monitor, cluster, say)
    elif jobs <= 1 or len(paths) <= 1:
        rows = []
        for p in paths:
            rows.append(replay_one(p, make_monitor))
            say(rows[-1])
    else:
        rows = _on_processes(paths, make_monitor, jobs, say)
    return rows


def _on_processes(paths: list[str], make_monitor: Callable[[], Monitor], jobs: int,
                  say: Callable[[FleetRow], None]) -> list[FleetRow]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    rows: list[FleetRow | None] = [None] * len(paths)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(jobs, len(paths)), mp_context=ctx) as pool:
        futures = {pool.submit(replay_one, p, make_monitor): i for i, p in enumerate(paths)}
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as e:  # the worker process died (killed, out of memory): this log's row fails
                row = FleetRow(paths[i], "failed", error=f"worker process failed: {type(e).__name__}: {e}")
            rows[i] = row
            say(row)
    return [r for r in rows if r is not None]


def _on_dask(paths: list[str], make_monitor: Callable[[], Monitor], address: str,
             say: Callable[[FleetRow], None]) -> list[FleetRow]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise CanmonError(f"--cluster needs Dask, an optional extra of canmon: pip install 'canmon[{FLEET_EXTRA}]' "
                          "(or 'dask[distributed]')") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        raise CanmonError(f"cannot connect to the Dask scheduler at '{address}': {type(e).__name__}: {e}") from None
    rows: list[FleetRow | None] = [None] * len(paths)
    try:
        # pure=False: a log replayed twice (a rerun, the same path given twice) is computed again, not reused
        futures = {client.submit(replay_one, p, make_monitor, pure=False): i for i, p in enumerate(paths)}
        for fut in as_completed(list(futures), loop=client.loop):  # this client, not a default one
            i = futures[fut]
            try:
                row = fut.result()
            except Exception as e:  # the worker died (KilledWorker) or the task could not run there
                row = FleetRow(paths[i], "failed", error=f"Dask task failed: {type(e).__name__}: {e}")
            rows[i] = row
            say(row)
    finally:
        client.close()
    return [r for r in rows if r is not None]


def as_healthy(rows: Sequence[FleetRow]) -> None:
    """Rows of healthy recordings (``canmon replay --healthy``): every confirmed flag of a log without a
    scenario sidecar is a false alarm (a log with a sidecar keeps its own ground truth)."""
    for r in rows:
        if r.ok and r.false_alarms is None:
            r.scenario, r.false_alarms = HEALTHY, r.detections


def summary(rows: Sequence[FleetRow], *, jobs: int, cluster: str | None, wall_s: float) -> dict[str, Any]:
    """The fleet's JSON summary: counts, totals, the first flags by class, failed logs, every row; over the
    logs whose ground truth is known, the false alarms, the hours and the rate's 95 % upper bound."""
    from canmon.confidence import rate_upper

    ok = [r for r in rows if r.ok]
    known = [r for r in ok if r.false_alarms is not None]
    false_alarms = sum(r.false_alarms or 0 for r in known)
    hours = sum(r.span_s or 0.0 for r in known) / 3600
    classes: Counter[str] = Counter(cls for r in ok for cls, _ in r.first_flags.values())
    return {
        "logs": len(rows), "ok": len(ok), "failed": len(rows) - len(ok),
        "jobs": None if cluster is not None else jobs, "cluster": cluster, "wall_s": round(wall_s, 3),
        "frames": sum(r.frames or 0 for r in ok), "errors": sum(r.errors or 0 for r in ok),
        "span_s": round(sum(r.span_s or 0.0 for r in ok), 3),
        "detections": sum(r.detections or 0 for r in ok),
        "flags_by_class": dict(sorted(classes.items())),
        "logs_with_scenario": len(known),
        "false_alarms": false_alarms if known else None,
        "false_alarm_hours": round(hours, 4) if known else None,
        "false_alarms_per_hour_upper": round(rate_upper(false_alarms, hours), 4) if known and hours > 0 else None,
        "failed_logs": [{"log": r.log, "error": r.error} for r in rows if not r.ok],
        "rows": [r.record() for r in rows],
    }


def csv_text(rows: Sequence[FleetRow]) -> str:
    """The rows as CSV, `COLUMNS` in order; an unknown value is an empty cell."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if v is None or (isinstance(v, float) and math.isnan(v)) else v
                    for k, v in r.record().items()})
    return buf.getvalue()
