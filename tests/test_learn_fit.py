"""canmon learn end to end on real logs of canmon's second engine (the turbofan): a bundle the monitor
loads, its validation report; too little data, a channel absent from the logs and a stuck sensor in
them each said plainly. Sizes are tiny (minutes of logs, small fits): the figures are make bench's."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from canmon.bundle import load_bundle
from canmon.bus.codec import SENSOR_MESSAGES, Codec
from canmon.bus.logs import open_writer
from canmon.channels import DT, INDEX
from canmon.cli import main
from canmon.learn.fit import LearnConfig, LearnError, learn
from canmon.sim.simulation import random_flights

TINY = dict(min_hours=0.05, recommended_hours=0.05, residual_rows=20_000, residual_epochs=1, residual_hidden=32,
            cnn_per_class=40, cnn_epochs=1, cnn_mining_windows=100, cnn_mining_epochs=1, validation_faults=6,
            workers=1, progress=False)


def write_logs(folder: Path, n: int, seconds: float, seed: int, *, drop_message: int | None = None,
               stuck: str | None = None) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    codec = Codec()
    readings, _ = random_flights([seed + i for i in range(n)], seconds, seed, engine="turbofan")
    skip = codec.frame_ids[SENSOR_MESSAGES[drop_message]] if drop_message is not None else None
    paths = []
    for i, r in enumerate(readings):
        if stuck is not None and i == 0:
            c = INDEX[stuck]
            r[len(r) // 3 : len(r) // 3 + 3000, c] = r[len(r) // 3, c]  # 30 s frozen
        ids, data = codec.encode_sensor_batch(r)
        ts = 1000.0 + 5000.0 * i + np.repeat(np.arange(len(r)), 3) * DT
        path = folder / f"f{i}.log"
        with open_writer(path) as w:
            w.write_messages(can.Message(timestamp=float(t), arbitration_id=int(a), data=bytes(d), is_extended_id=False)
                             for t, a, d in zip(ts, ids, data) if int(a) != skip)
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def learned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path], list[str]]:
    root = tmp_path_factory.mktemp("learn")
    logs = write_logs(root / "logs", 4, 240.0, seed=70, stuck="T45")
    said: list[str] = []
    learn(logs, root / "bundle", LearnConfig(**TINY), say=said.append)
    return root / "bundle", logs, said


def test_learn_writes_a_bundle_the_monitor_loads_and_replays_with(learned, tmp_path: Path) -> None:
    bundle, logs, said = learned
    b = load_bundle(bundle)  # every part there, unchanged, fitting each other
    assert b.lever == {"kind": "residual"} and b.not_available == ()
    assert {p["file"] for p in b.fit["inputs"]} == {str(p) for p in logs}
    assert b.fit["hours"]["validation"] > 0 and b.fit["hours"]["fit"] > b.fit["hours"]["validation"]
    v = b.validation
    assert v is not None and v["campaign"]["faults"] == TINY["validation_faults"]
    assert set(b.thresholds) == {"tail_scale"} and len(b.thresholds["tail_scale"]) == 9
    assert min(b.thresholds["tail_scale"]) >= 1.0  # the card's own tails are the floor
    card = json.loads(b.cnn_card.read_text())
    assert card["residual"]["lever"] == "residual" and card["window"] == 512
    assert any("validation on held-out recordings" in s for s in said)
    # minutes held out cannot show 0.1 false alarms an hour (that takes 30 h without one): it says so
    bounds = v["bounds"]
    assert bounds["shows_target"] is False and bounds["hours_to_show_target"] == pytest.approx(30.0, abs=0.1)
    assert bounds["false_alarms_per_hour_upper"] > 3.0 / v["campaign"]["fault_free_hours"] - 1e-6
    assert any("cannot show the target of 0.1 false alarms an hour" in s for s in said)
    rcard = json.loads(b.residual.with_suffix(".json").read_text())
    assert set(rcard["nuisance"]) >= {"directions", "scale", "energy"}  # found or not, said in the card
    assert any("move in together" in s or "moving together" in s for s in said)
    out = tmp_path / "flags.log"
    assert main(["replay", str(logs[1]), "--model", str(bundle), "--output", str(out)]) == 0
    assert out.stat().st_size > 0
    assert main(["info", "--model", str(bundle)]) == 0


def test_a_stuck_sensor_in_the_logs_is_found_reported_and_left_out(learned) -> None:
    bundle, _, said = learned
    findings = load_bundle(bundle).fit["findings"]
    assert any("T45" in f and "stuck" in f for f in findings), findings
    assert load_bundle(bundle).fit["hours"]["left_out"] > 0


def test_too_little_data_is_refused_saying_how_much_is_needed(tmp_path: Path) -> None:
    logs = write_logs(tmp_path / "logs", 1, 60.0, seed=80)
    with pytest.raises(LearnError, match=r"0\.02 h of usable healthy data .* needs at least 0\.5 h"):
        learn(logs, tmp_path / "bundle", LearnConfig(progress=False))
    assert not (tmp_path / "bundle").exists()


def test_a_channel_absent_from_the_logs_is_not_available_in_the_bundle(tmp_path: Path) -> None:
    logs = write_logs(tmp_path / "logs", 3, 240.0, seed=90, drop_message=2)  # EngineSensors3: T45, T5, P5
    said: list[str] = []
    learn(logs, tmp_path / "bundle", LearnConfig(**TINY), say=said.append)
    b = load_bundle(tmp_path / "bundle")
    assert b.not_available == ("T45", "T5", "P5")
    assert any("not in the recordings: T45, T5, P5" in s for s in said)
    out = tmp_path / "flags.log"
    assert main(["replay", str(logs[0]), "--model", str(tmp_path / "bundle"), "--output", str(out)]) == 0


def test_learn_will_not_overwrite_a_folder_that_is_no_bundle(tmp_path: Path) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(LearnError, match="not empty and holds no bundle"):
        learn([tmp_path / "x.log"], tmp_path / "mine", LearnConfig(progress=False))
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"


def test_from_six_recordings_whole_recordings_are_held_out() -> None:
    from canmon.learn.fit import SPLIT_BY_FILE_MIN, _split

    # 8 recordings of 3 blocks each, shuffled as _blocks shuffles them
    rng = np.random.default_rng(0)
    blocks = [(f, k * 100, (k + 1) * 100) for f in range(8) for k in range(3)]
    order = rng.permutation(len(blocks))
    blocks = [blocks[i] for i in order]
    source = [f"flight{b[0]}.log" for b in blocks]
    assert len(set(source)) >= SPLIT_BY_FILE_MIN
    parts = _split(blocks, 0.15, 0.15, source)
    files = [{b[0] for b in part} for part in parts]
    assert all(files) and not (files[0] & files[1] or files[0] & files[2] or files[1] & files[2])
    assert sum(len(p) for p in parts) == len(blocks)  # nothing lost
    # fewer recordings: time blocks, a recording's blocks shared out
    few = [(b[0] % 2, b[1], b[2]) for b in blocks]
    parts = _split(few, 0.15, 0.15, [f"flight{b[0]}.log" for b in few])
    assert all(parts) and sum(len(p) for p in parts) == len(few)
    assert {b[0] for b in parts[1]} & {b[0] for b in parts[0]}
