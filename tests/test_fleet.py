"""A fleet of logs: ``canmon emulate --log``'s scenario sidecar, and ``canmon replay LOG... --jobs/--cluster``
through canmon.cli.main on real logs the emulator writes, with the real DBC and model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canmon.cli import main
from canmon.sim.groundtruth import GroundTruth, KnownFault, load_sidecar, sidecar_path

SCENARIO = Path(__file__).parent / "scenarios" / "bias_T45.toml"  # a T45 bias from 12 s


def test_emulate_log_writes_its_scenario_and_faults_beside_it(tmp_path: Path) -> None:
    log = tmp_path / "flight.log"
    assert main(["emulate", "--fast", "--duration", "15", "--scenario", str(SCENARIO), "--log", str(log), "-q"]) == 0
    assert sidecar_path(log) == tmp_path / "flight.log.scenario.json"
    doc = json.loads(sidecar_path(log).read_text())
    assert doc["scenario"] == "cruise with a T45 bias" and doc["seed"] == 7 and doc["start_time"] == 0.0
    assert [(f["channel"], f["class"], f["onset_time"]) for f in doc["faults"]] == [("T45", "bias", 12.0)]
    truth = load_sidecar(log)
    assert truth is not None and truth.faults == (KnownFault("T45", "bias", 12.0, None),)

    fault_free = tmp_path / "quiet.log"
    assert main(["emulate", "--fast", "--duration", "1", "--seed", "3", "--log", str(fault_free), "-q"]) == 0
    quiet = load_sidecar(fault_free)
    assert quiet is not None and quiet.faults == () and quiet.seed == 3


def test_a_log_without_sidecar_has_no_known_scenario_and_a_broken_one_is_an_error_naming_it(tmp_path: Path) -> None:
    log = tmp_path / "recorded.log"
    assert load_sidecar(log) is None
    sidecar_path(log).write_text("{not json")
    from canmon.errors import CanmonError

    with pytest.raises(CanmonError, match=r"scenario sidecar '.*recorded\.log\.scenario\.json' is not readable"):
        load_sidecar(log)


def test_false_alarms_are_flags_on_healthy_channels_or_before_the_channels_first_fault() -> None:
    truth = GroundTruth("s", "turboshaft", 1, 100.0, (KnownFault("T45", "bias", 112.0, None),
                                                      KnownFault("T45", "drift", 130.0, None)))
    detections = [{"time": 111.9, "channel": "T45", "class": "bias"},  # before the onset: false
                  {"time": 112.5, "channel": "T45", "class": "bias"},  # the fault's
                  {"time": 140.0, "channel": "P3", "class": "spike"}]  # a channel without fault: false
    assert [d["time"] for d in truth.false_alarms(detections)] == [111.9, 140.0]


# --- the fleet: canmon replay LOG... -------------------------------------------------------------------------

def rows_of(csv_path: Path) -> list[dict[str, str]]:
    """The CSV's rows without the wall time (the one column that depends on where a row was computed)."""
    import csv

    with csv_path.open(newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def fleet_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three 60 s flights from ``canmon emulate --fast`` (a T45 bias from 12 s, two fault-free seeds), each
    with its sidecar, and a corrupt log (binary garbage) between them."""
    d = tmp_path_factory.mktemp("fleet")
    logs = [d / "bias.log", d / "quiet.log", d / "corrupt.log", d / "steps.log"]
    emulate = ["emulate", "--fast", "--duration", "60", "-q"]
    assert main([*emulate, "--scenario", str(SCENARIO), "--log", str(logs[0])]) == 0
    assert main([*emulate, "--seed", "3", "--log", str(logs[1])]) == 0
    logs[2].write_bytes(bytes(range(256)) * 20)
    assert main([*emulate, "--seed", "11", "--log", str(logs[3])]) == 0
    return logs


@pytest.fixture(scope="module")
def one_job(fleet_logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The rows of ``--jobs 1`` (in this process): the reference the other ways of running must equal."""
    out = tmp_path_factory.mktemp("one-job") / "fleet.csv"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["replay", *map(str, fleet_logs), "--jobs", "1", "--fleet-out", str(out)]) == 0
    return out, buf.getvalue()


def test_one_job_rows_are_the_single_replays_and_a_corrupt_log_is_a_failed_row(
        fleet_logs: list[Path], one_job: tuple[Path, str], tmp_path: Path) -> None:
    from canmon.channels import NAMES

    out, terminal = one_job
    rows = rows_of(out)
    assert [r["log"] for r in rows] == [str(p) for p in fleet_logs]
    assert [r["status"] for r in rows] == ["ok", "ok", "failed", "ok"]
    corrupt = rows[2]
    assert corrupt["error"].startswith(f"log '{fleet_logs[2]}' holds no usable canmon sensor frame"), corrupt
    assert corrupt["frames"] == "" and corrupt["false_alarms"] == ""
    assert "4 logs: 3 ok, 1 failed" in terminal
    bias = rows[0]
    assert (bias["scenario"], bias["T45_class"], bias["false_alarms"]) == ("cruise with a T45 bias", "bias", "0")
    assert 12.0 < float(bias["T45_first_s"]) < 15.0
    assert rows[1]["scenario"] == "default" and rows[1]["false_alarms"] == "0"  # known fault-free: 0, not unknown
    for log, row in zip(fleet_logs, rows):
        if row["status"] != "ok":
            continue
        report = tmp_path / (log.stem + ".json")
        assert main(["replay", str(log), "--report", str(report), "--output", str(tmp_path / log.name)]) == 0
        r = json.loads(report.read_text())
        c = r["counters"]
        assert int(row["frames"]) == r["input"]["frames"] == 6000 * 3
        assert int(row["errors"]) == (r["input"]["malformed"] + c["crc_errors"] + c["dlc_errors"] + c["range_errors"]
                                      + c["duplicates"] + c["bad_timestamps"])
        assert int(row["detections"]) == len(r["detections"])
        for ch in NAMES:
            first = r["first_fault"][ch]
            want = ("", "") if first is None else (first["class"], repr(round(first["time"], 6)))
            assert (row[f"{ch}_class"], row[f"{ch}_first_s"]) == want, (log, ch)
    summary = json.loads(out.with_suffix(".json").read_text())
    assert (summary["logs"], summary["ok"], summary["failed"], summary["logs_with_scenario"]) == (4, 3, 1, 3)
    assert summary["failed_logs"] == [{"log": str(fleet_logs[2]), "error": corrupt["error"]}]


def test_healthy_logs_count_every_flag_a_false_alarm_and_bound_the_rate(
        fleet_logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from canmon.confidence import rate_upper
    from canmon.fleet import HEALTHY

    plain = tmp_path / "recorded.log"  # a user's recording: no sidecar, its faults unknown
    plain.write_bytes(fleet_logs[0].read_bytes())  # it holds a T45 bias: said healthy, its flag is a false alarm
    out = tmp_path / "healthy.csv"
    assert main(["replay", str(plain), str(fleet_logs[1]), "--healthy", "--fleet-out", str(out)]) == 0
    rows = rows_of(out)
    assert (rows[0]["scenario"], rows[0]["false_alarms"], rows[0]["T45_class"]) == (HEALTHY, rows[0]["detections"],
                                                                                    "bias")
    assert int(rows[0]["false_alarms"]) >= 1
    assert rows[1]["scenario"] == "default"  # a sidecar's ground truth is kept
    doc = json.loads(out.with_suffix(".json").read_text())
    hours = (float(rows[0]["span_s"]) + float(rows[1]["span_s"])) / 3600
    assert doc["false_alarm_hours"] == pytest.approx(hours, abs=1e-4)
    assert doc["false_alarms_per_hour_upper"] == pytest.approx(rate_upper(doc["false_alarms"], hours), rel=1e-3)
    terminal = capsys.readouterr().out
    assert f"false alarms: {doc['false_alarms']} in {hours:.2f} h of 2 logs whose faults are known: at most" in terminal
    # one log alone with --healthy is a fleet of one: the same row and bound
    assert main(["replay", str(plain), "--healthy"]) == 0
    assert "of 1 log whose faults are known: at most" in capsys.readouterr().out


def test_two_jobs_give_the_rows_of_one_job(fleet_logs: list[Path], one_job: tuple[Path, str],
                                          tmp_path: Path) -> None:
    out = tmp_path / "two.csv"
    assert main(["replay", *map(str, fleet_logs), "--jobs", "2", "--fleet-out", str(out)]) == 0
    assert rows_of(out) == rows_of(one_job[0])


def test_a_local_dask_cluster_of_two_workers_gives_the_rows_of_one_job(
        fleet_logs: list[Path], one_job: tuple[Path, str], tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="Dask is the optional extra canmon[fleet]: pip install 'canmon[fleet]'")
    from distributed import LocalCluster

    out = tmp_path / "cluster.csv"
    # loopback only, no dashboard: nothing listens beyond this machine
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        assert main(["replay", *map(str, fleet_logs), "--cluster", address, "--fleet-out", str(out)]) == 0
    assert rows_of(out) == rows_of(one_job[0])
    assert json.loads(out.with_suffix(".json").read_text())["cluster"] == address


def test_every_log_failed_is_exit_1_saying_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty, missing = tmp_path / "empty.log", tmp_path / "missing.log"
    empty.write_bytes(b"")
    assert main(["replay", str(empty), str(missing)]) == 1
    out, err = capsys.readouterr()
    assert "2 logs: 0 ok, 2 failed" in out
    assert f"cannot open log '{missing}'" in out
    assert err.strip().endswith("canmon replay: error: every log failed (2 of 2)")


def test_per_log_outputs_are_refused_with_several_logs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    for flags in (["--output", str(tmp_path / "o.log")], ["--report", str(tmp_path / "r.json")], ["--realtime"]):
        assert main(["replay", str(a), str(b), *flags]) == 1
        err = capsys.readouterr().err
        assert f"canmon replay: error: {flags[0]} is for one log replayed alone; with several logs" in err, err
    assert main(["replay", str(a), "--jobs", "2", "--report", str(tmp_path / "r.json")]) == 1
    assert "--report is for one log replayed alone" in capsys.readouterr().err
    assert main(["replay", str(a), str(b), "--fleet-out", str(tmp_path / "rows.parquet")]) == 1
    assert "canmon replay: error: --fleet-out '" in (err := capsys.readouterr().err) and "must end in .csv" in err
    assert list(tmp_path.iterdir()) == []  # nothing was run, nothing written


def test_cluster_without_dask_is_an_error_naming_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails as if not installed
    log = tmp_path / "a.log"
    assert main(["replay", str(log), "--cluster", "tcp://127.0.0.1:8786"]) == 1
    err = capsys.readouterr().err
    assert "--cluster needs Dask, an optional extra of canmon: pip install 'canmon[fleet]'" in err, err


def test_replay_help_says_the_exit_status_of_a_fleet(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for words in ("--jobs N", "--cluster ADDRESS", "--fleet-out PATH.csv", "pip install 'canmon[fleet]'",
                  "1 when every log failed"):
        assert words in text, words


def test_a_fleet_run_never_imports_dask(fleet_logs: list[Path], tmp_path: Path) -> None:
    import subprocess
    import sys

    code = ("import sys; from canmon.cli import main; "
            f"rc = main(['replay', {str(fleet_logs[0])!r}, {str(fleet_logs[1])!r}, '--jobs', '1']); "
            "print(rc, sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip().splitlines()[-1] == "0 []", proc.stdout + proc.stderr


def test_an_unreachable_scheduler_is_an_error_naming_its_address(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed", reason="Dask is the optional extra canmon[fleet]: pip install 'canmon[fleet]'")
    import socket

    import canmon.fleet

    monkeypatch.setattr(canmon.fleet, "CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["replay", str(tmp_path / "a.log"), "--cluster", f"tcp://127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert f"canmon replay: error: cannot connect to the Dask scheduler at 'tcp://127.0.0.1:{port}'" in err, err
