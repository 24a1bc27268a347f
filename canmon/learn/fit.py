"""``canmon learn``: fit a model bundle to an engine from its own healthy recordings.

    recordings (any log format) -> aligned 100 Hz segments, screened (canmon.learn.recordings, screening)
      -> split: train / calibration / validation, whole recordings where there are 6 or more, else
         5 min blocks by time (no window crosses two)
      -> the residual model, each channel from the others (canmon.train.residual), its card's tails
         on the calibration blocks
      -> the CNN, fine-tuned from the shipped one on windows cut from the train blocks, the six
         faults injected at the fault table's ranges (canmon.learn.windows, canmon.train.finetune),
         INT8 with its card
      -> the thresholds: the calibration blocks, fault-free, replayed through the bundle's monitor;
         the residual tails raised until they raise no alarm there
      -> the validation report: the validation blocks through the bundle's monitor, fault-free and
         with faults injected (canmon.learn.campaign)
      -> DIR/bundle.json and the parts, with what they were fit on

No canmon simulator runs in the fit: the recordings are the engine; canmon's fault models inject
the faults. The lever has no model of its own in a learned bundle (PLA is predicted from the other
channels like any channel, and its bias or drift decided out of engine transients): a model of how
this engine answers its lever is not fit yet (docs/commissioning.md).
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from canmon.bundle import MANIFEST, sha256_of, write_manifest
from canmon.channels import NAMES
from canmon.confidence import assess
from canmon.confidence import lines as confidence_lines
from canmon.errors import CanmonError
from canmon.learn.recordings import Recordings, read_recordings
from canmon.learn.screening import Screened, screen
from canmon.redundancy.kinds import RESIDUAL_LEVER
from canmon.redundancy.nuisance import BLOCK_SAMPLES, Nuisance
from canmon.redundancy.residual import HISTORY
from canmon.redundancy.stats import noise_sigma

__all__ = ["LearnConfig", "LearnError", "LearnResult", "learn"]

CNN_NAME = "cnn"  # the learned CNN's files: cnn-int8.onnx (+ .json) and cnn-fp32.onnx (+ .json)
BLOCK_S = 300.0  # the recordings are split by time in blocks of this length (a window never spans two)
SPLIT_BY_FILE_MIN = 6  # recordings from which whole recordings, not time blocks, are held out
MIN_BLOCK_S = 60.0  # a segment's last piece shorter than this joins its neighbour, or goes where it is


class LearnError(CanmonError):
    """The recordings cannot make a bundle: the message says what was there and what is needed."""


@dataclass
class LearnConfig:
    """What the user may set; the rest is measured from the recordings."""

    min_hours: float = 0.5  # refuse with fewer usable hours than this
    recommended_hours: float = 2.0  # warn below this
    calibration_share: float = 0.15  # of the usable time: the thresholds are set on it
    validation_share: float = 0.15  # of the usable time: the report is made on it, never fit on
    false_alarms_per_hour: float = 0.1  # the target the thresholds are set for
    validation_faults: int = 120  # faults injected into the validation blocks (the classes in turn)
    residual_rows: int = 1_200_000
    residual_epochs: int = 24
    residual_hidden: int = 160
    cnn_per_class: int = 4000  # training windows per class
    cnn_epochs: int = 10
    cnn_lr: float = 1e-3
    cnn_mining_windows: int = 12000  # normal windows the first net is tried on (its false calls: a second round)
    cnn_mining_epochs: int = 4
    seed: int = 0
    workers: int = 2
    progress: bool = True


@dataclass
class LearnResult:
    bundle: Path
    validation: dict[str, Any]
    seconds: float
    stages: dict[str, float] = field(default_factory=dict)


def _blocks(screened: Screened, rng: np.random.Generator) -> list[tuple[int, int, int]]:
    """The usable time cut into blocks of about BLOCK_S: (segment, start, end) sample indices."""
    n_block = int(BLOCK_S * 100)
    out = []
    for i, seg in enumerate(screened.segments):
        n = seg.n
        edges = list(range(0, n, n_block)) + [n]
        if len(edges) > 2 and edges[-1] - edges[-2] < MIN_BLOCK_S * 100:
            edges.pop(-2)  # a short last piece joins the one before
        out += [(i, a, b) for a, b in zip(edges[:-1], edges[1:]) if b - a >= HISTORY + 512]
    order = rng.permutation(len(out))
    return [out[k] for k in order]


def _split(blocks: list[tuple[int, int, int]], cal: float, val: float,
           source: Sequence[str] | None = None) -> tuple[list, list, list]:
    """Blocks to train / calibration / validation by their share of the time (each at least one block).
    Given each block's recording (``source``) and at least SPLIT_BY_FILE_MIN recordings, whole
    recordings are shared out instead: the calibration and the validation then judge flights the fit
    never saw (their flight conditions, their days), as the bundle meets them in service; blocks of the
    same flight in the fit and the calibration would make the calibration too kind."""
    units: list[list[tuple[int, int, int]]] = [[b] for b in blocks]
    if source is not None and len(set(source)) >= SPLIT_BY_FILE_MIN:
        by_file: dict[str, list[tuple[int, int, int]]] = {}
        for blk, src in zip(blocks, source):
            by_file.setdefault(src, []).append(blk)
        units = list(by_file.values())  # in the order the (shuffled) blocks first name each file
    total = sum(b - a for u in units for _, a, b in u)
    parts: list[list[tuple[int, int, int]]] = [[], [], []]
    want = [total * (1 - cal - val), total * cal, total * val]
    have = [0.0, 0.0, 0.0]
    for i, unit in enumerate(units):
        # the validation and the calibration get a unit each first, then each unit goes where the most is missing
        k = (2, 1)[i] if i < 2 else int(np.argmax([w - h for w, h in zip(want, have)]))
        parts[k] += unit
        have[k] += sum(b - a for _, a, b in unit)
    return parts[0], parts[1], parts[2]


def split_blocks(screened: Screened, cfg: LearnConfig
                 ) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]], list[tuple[int, int, int]], bool]:
    """The usable time as learn shares it out (shuffled by ``cfg.seed``): (train, calibration, validation
    blocks, whether whole recordings were shared out rather than time blocks)."""
    blocks = _blocks(screened, np.random.default_rng(cfg.seed))
    source = [screened.segments[i].source for i, _, _ in blocks]
    train_b, cal_b, val_b = _split(blocks, cfg.calibration_share, cfg.validation_share, source)
    return train_b, cal_b, val_b, len(set(source)) >= SPLIT_BY_FILE_MIN


def block_arrays(screened: Screened, blocks: list[tuple[int, int, int]]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The blocks' readings (n, 9) and noise sigmas (9,) each."""
    segs = [np.asarray(screened.segments[i].values[a:b], np.float64) for i, a, b in blocks]
    with np.errstate(invalid="ignore"):
        sigmas = [np.nan_to_num(noise_sigma(s, axis=0), nan=0.0) for s in segs]
    floor = np.nanmedian(np.stack(sigmas), axis=0) * 0.1 if sigmas else np.zeros(len(NAMES))
    return segs, [np.maximum(s, floor) for s in sigmas]


def _hours(segs: Sequence[np.ndarray]) -> float:
    return sum(len(s) for s in segs) / 360_000


def learn(paths: Sequence[str | Path], out: str | Path, config: LearnConfig | None = None,
          say: Callable[[str], None] = print) -> LearnResult:
    """Fit a bundle to the engine the recordings ``paths`` hold; write it to the folder ``out``."""
    cfg = config or LearnConfig()
    t0 = time.perf_counter()
    stages: dict[str, float] = {}
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise LearnError(f"{out}: a folder that is not empty and holds no bundle: name a new folder, or an old bundle")

    def stage(name: str, since: float) -> float:
        stages[name] = round(time.perf_counter() - since, 1)
        return time.perf_counter()

    # -- the recordings
    t = time.perf_counter()
    say(f"reading {len(paths)} recording{'s' if len(paths) != 1 else ''}")
    recordings: Recordings = read_recordings(paths)
    say(recordings.summary())
    screened = screen(recordings)
    say(screened.report())
    t = stage("read and screen", t)
    present = np.asarray(screened.present, bool)
    if not present.any():
        raise LearnError("no channel of the DBC's nine is in the recordings")
    hours = screened.hours
    if hours < cfg.min_hours:
        raise LearnError(f"{hours:.2f} h of usable healthy data in {len(paths)} recording(s) "
                         f"({recordings.hours:.2f} h read, {screened.excluded_hours:.2f} h left out by the screening): "
                         f"canmon learn needs at least {cfg.min_hours:g} h, and fits best from "
                         f"{cfg.recommended_hours:g} h or more of the engine's normal operation")
    if hours < cfg.recommended_hours:
        say(f"warning: {hours:.2f} h of usable data; {cfg.recommended_hours:g} h or more fit better")
    absent = ~present
    if absent.any():
        say(f"not in the recordings: {', '.join(n for n, a in zip(NAMES, absent) if a)}: "
            "not available in the bundle, the others fit without them")
    train_b, cal_b, val_b, by_file = split_blocks(screened, cfg)
    if not train_b or not cal_b or not val_b:
        raise LearnError(f"the usable data ({hours:.2f} h) splits into too few {BLOCK_S:g} s blocks for a fit, a "
                         "calibration and a validation: record longer stretches without gaps")
    train, train_sig = block_arrays(screened, train_b)
    cal, cal_sig = block_arrays(screened, cal_b)
    val, val_sig = block_arrays(screened, val_b)
    how = "recording" if by_file else "time"
    say(f"split by {how}: fit {_hours(train):.2f} h, calibration {_hours(cal):.2f} h, "
        f"validation {_hours(val):.2f} h")
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)

    # -- the residual model
    from canmon.train.residual import fit_residual_model

    say("fitting the residual model (each channel from the others)")
    model = fit_residual_model(train, train_sig, cal, cal_sig, out_dir=tmp, rows=cfg.residual_rows,
                               epochs=cfg.residual_epochs, hidden=cfg.residual_hidden, seed=cfg.seed + 1,
                               absent=absent, progress=cfg.progress, threads=1)
    residual_file = tmp / "canmon-residual.npz"
    model = _fit_nuisance(model, train, absent, residual_file, say)
    t = stage("residual model", t)

    # -- the CNN
    cnn = _fit_cnn(cfg, train, train_sig, cal, cal_sig, model, residual_file, absent, tmp, say)
    t = stage("cnn", t)

    # -- the bundle, then its thresholds on the calibration blocks
    channels = {n: ("not_available" if a else "monitored") for n, a in zip(NAMES, absent)}
    inputs = [{"file": str(r.path), "sha256": r.sha256, "hours": round(r.hours, 4)} for r in recordings.reports]
    fit = {"by": "canmon learn", "on": "the engine's own healthy recordings", "inputs": inputs,
           "hours": {"read": round(recordings.hours, 4), "usable": round(hours, 4),
                     "left_out": round(screened.excluded_hours, 4), "fit": round(_hours(train), 4),
                     "calibration": round(_hours(cal), 4), "validation": round(_hours(val), 4)},
           "findings": [str(f) for f in screened.findings], "config": asdict(cfg)}
    (tmp / "channels.json").write_text(json.dumps(screened.stats_dict(), indent=2) + "\n")
    parts: dict[str, dict[str, Any]] = {
        "cnn": {"file": cnn.name, "card": cnn.with_suffix(".json").name},
        "residual": {"file": residual_file.name, "card": residual_file.with_suffix(".json").name},
        "lever": {"kind": RESIDUAL_LEVER},
        "thresholds": {"file": "thresholds.json"},
    }
    say("setting the thresholds on the calibration blocks")
    thresholds = _calibrate(cfg, tmp, parts, channels, fit, cal, cal_sig, say)
    t = stage("thresholds", t)

    # -- validation
    from canmon.hil.campaign import summarise
    from canmon.learn.campaign import fly_recorded, recorded_cases

    say(f"validating on {_hours(val):.2f} h held out: fault-free, and {cfg.validation_faults} faults injected")
    chans = tuple(n for n, a in zip(NAMES, absent) if not a)
    cases = recorded_cases([len(s) for s in val], cfg.validation_faults, None, cfg.seed + 3, channels=chans)
    records = fly_recorded(cases, val, val_sig, tmp, workers=cfg.workers, seed=cfg.seed + 3, progress=cfg.progress)
    summary = summarise(records)
    validation = {"engine": "the recordings' own", "held_out_hours": round(_hours(val), 4),
                  "thresholds": thresholds, "campaign": summary,
                  "bounds": assess(summary, cfg.false_alarms_per_hour),
                  "model_mismatch_in_validation": int(sum(bool(r.get("mismatch")) for r in records)),
                  "residual_tails": model.card.get("validation", {}).get("tails")}
    (tmp / "validation.json").write_text(json.dumps(validation, indent=2, default=float) + "\n")
    parts["validation"] = {"file": "validation.json"}
    _write(tmp, parts, channels, fit)
    t = stage("validation", t)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    seconds = round(time.perf_counter() - t0, 1)
    for line in report_lines(validation, stages, seconds):
        say(line)
    say(f"wrote the bundle {out} ({seconds / 60:.1f} min): canmon replay LOG --model {out}")
    return LearnResult(out, validation, seconds, stages)


def residual_block_means(model: Any, segments: Sequence[np.ndarray], block: int = BLOCK_SAMPLES) -> np.ndarray:
    """The residual model's mean residual (units of R) over each ``block`` samples of each segment that has
    the history for them: (n, 9)."""
    out = []
    for seg in segments:
        for a in range(HISTORY - 1, len(seg) - block + 1, block):
            r = model.residuals(np.asarray(seg[a - HISTORY + 1 : a + block], np.float64)[None], block)[0]
            out.append(r.mean(axis=0))
    return np.array(out).reshape(-1, len(NAMES))


def fit_nuisance(model: Any, train: Sequence[np.ndarray], absent: np.ndarray) -> Nuisance:
    """The shared directions of ``model``'s residuals on the fit segments ``train``, over the channels
    present (``absent`` (9,) bool), the lever aside."""
    used = ~np.asarray(absent, bool)
    used[NAMES.index("PLA")] = False  # the lever leads the engine: its residual in a move is its own
    return Nuisance.fit(residual_block_means(model, train), model.tail_r[0], used)


def _fit_nuisance(model: Any, train: list[np.ndarray], absent: np.ndarray, residual_file: Path,
                  say: Callable[[str], None]) -> Any:
    """The directions the fit's residuals move in together (:class:`~canmon.redundancy.nuisance.Nuisance`:
    an input no channel measures, such as the flight condition), written into the residual card;
    -> the model loaded again with them."""
    from canmon.redundancy.residual import ResidualModel

    nui = fit_nuisance(model, train, absent)
    if nui.energy:
        shares = ", ".join(f"{e:.0%}" for e in nui.energy)
        main = " ".join(f"{n} {v:+.2f}" for n, v in zip(NAMES, nui.directions[0]) if abs(v) >= 0.1)
        say(f"  residuals moving together in the fit's healthy data: {len(nui.energy)} direction(s), {shares} of "
            f"their energy ({main}); taken out of each channel's evidence")
    else:
        say("  no direction the fit's healthy residuals move in together")
    card_path = residual_file.with_suffix(".json")
    card = json.loads(card_path.read_text())
    card["nuisance"] = nui.to_card()
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return ResidualModel.load(residual_file)


def _write(folder: Path, parts: dict[str, dict[str, Any]], channels: dict[str, str], fit: dict[str, Any]) -> None:
    write_manifest(folder, name=folder.name.removesuffix(".partial"), engine="learned from recordings",
                   parts=parts, channels=channels, fit=fit)


def _fit_cnn(cfg: LearnConfig, train: list[np.ndarray], train_sig: list[np.ndarray], cal: list[np.ndarray],
             cal_sig: list[np.ndarray], model: Any, residual_file: Path, absent: np.ndarray, folder: Path,
             say: Callable[[str], None]) -> Path:
    """The shipped CNN fine-tuned on windows of the train blocks; -> its INT8 file in ``folder``."""
    from canmon.classifier import DEFAULT_MODEL, read_card
    from canmon.features import FeatureSpec
    from canmon.health import FaultClass
    from canmon.learn.windows import recorded_windows
    from canmon.redundancy.planes import channel_window_residuals
    from canmon.sim.dataset import Dataset
    from canmon.train.data import features
    from canmon.train.finetune import export_bundle_cnn, finetune, shipped_net
    from canmon.train.fit import predict_logits

    card = read_card(DEFAULT_MODEL)
    spec = FeatureSpec.from_dict(card["feature_spec"])
    W = int(card["window"])

    def channel_fn(history: np.ndarray, channel: np.ndarray) -> np.ndarray:
        missing = ~np.isfinite(history[0, 0]) | absent
        return channel_window_residuals(model, history, W, channel, missing, lever=None)

    rng = np.random.default_rng(cfg.seed + 2)
    say(f"cutting {cfg.cnn_per_class} training windows a class from the recordings, faults injected")
    tr = recorded_windows(train, train_sig, cfg.cnn_per_class, W, rng, None, channel_residual_fn=channel_fn)
    va = recorded_windows(cal, cal_sig, max(100, cfg.cnn_per_class // 5), W, rng, None,
                          channel_residual_fn=channel_fn)
    say(f"fine-tuning the CNN from the shipped one ({cfg.cnn_epochs} epochs)")
    net, _ = finetune(shipped_net(), tr, va, spec, epochs=cfg.cnn_epochs, lr=cfg.cnn_lr, seed=cfg.seed,
                      progress=cfg.progress, threads=1)
    # hard normals: the fine-tuned net on many more of the engine's normal windows; those it calls a
    # fault are what would start a false streak in service, and join the normal class for a second round
    pool = recorded_windows(train, train_sig, cfg.cnn_mining_windows, W, rng, None, channel_residual_fn=channel_fn,
                            classes=(FaultClass.normal,))
    logits = predict_logits(net, features(pool, spec))
    hard = np.flatnonzero(logits.argmax(axis=1) != int(FaultClass.normal))
    say(f"  {len(hard)} of {len(pool)} more normal windows called faults: a second round with them")
    if len(hard):
        more = pool.subset(np.repeat(hard, max(1, cfg.cnn_per_class // (4 * len(hard)))))
        net, _ = finetune(net, Dataset.concatenate(tr, more), va, spec, epochs=cfg.cnn_mining_epochs,
                          lr=cfg.cnn_lr / 3, seed=cfg.seed + 1, progress=cfg.progress, threads=1)
    res_card = json.loads(residual_file.with_suffix(".json").read_text())
    return export_bundle_cnn(net, spec, tr.subset(np.arange(min(len(tr), 1024))), folder, name=CNN_NAME,
                             residual_card={**res_card, "sha256": sha256_of(residual_file)},
                             residual_file=residual_file.name, lever_kind=RESIDUAL_LEVER, val=va)


def _calibrate(cfg: LearnConfig, folder: Path, parts: dict[str, dict[str, Any]], channels: dict[str, str],
               fit: dict[str, Any], cal: list[np.ndarray], cal_sig: list[np.ndarray],
               say: Callable[[str], None]) -> dict[str, Any]:
    """Per channel, the multiplier of the residual model's own error that puts the evidence's need where
    the calibration blocks' fault-free evidence crosses it at the false-alarm target's rate
    (:func:`canmon.learn.calibrate.tail_scales`); then the calibration blocks replayed with it, and the
    multipliers raised where they still raise alarms; -> what was chosen and measured."""
    from canmon.learn.calibrate import tail_scales
    from canmon.learn.campaign import fly_recorded, recorded_cases

    hours = _hours(cal)
    allowed = int(np.floor(cfg.false_alarms_per_hour * hours))
    cases = recorded_cases([len(s) for s in cal], 0, None, cfg.seed + 4)
    monitored = np.array([channels[n] == "monitored" for n in NAMES])

    def replay(settings: dict[str, Any], traces: bool = False) -> list[dict[str, Any]]:
        (folder / "thresholds.json").write_text(json.dumps(settings, indent=2) + "\n")
        _write(folder, parts, channels, fit)
        return fly_recorded(cases, cal, cal_sig, folder, workers=cfg.workers, seed=cfg.seed + 4, traces=traces)

    records = replay({}, traces=True)
    measured = tail_scales([r["traces"] for r in records], hours, cfg.false_alarms_per_hour, monitored=monitored)
    scale = np.array(measured["tail_scale"])
    say("  the model's error, calibrated per channel for " f"{cfg.false_alarms_per_hour:g} false alarms an hour: "
        + ", ".join(f"{n} x{v:.2f}" for n, v, m in zip(NAMES, scale, monitored) if m))
    rounds = []
    for _ in range(3):
        records = replay({"tail_scale": [round(float(v), 4) for v in scale]})
        alarms = [(d[1], d[2]) for r in records for d in r["detections"]]
        mismatch = sum(bool(r.get("mismatch")) for r in records)
        rounds.append({"tail_scale": scale.round(4).tolist(), "false_alarms": len(alarms), "mismatch": mismatch})
        say(f"  {len(alarms)} false alarms, {mismatch} model-mismatch flights in {hours:.2f} h of calibration "
            f"data (allowed {allowed})" + (f": {', '.join(f'{c} {k}' for c, k in alarms)}" if alarms else ""))
        residual_alarms = {c for c, k in alarms if k in ("bias", "drift")}
        if len(alarms) <= allowed or not residual_alarms:
            break  # within the target, or the alarms are not the residual evidence's to raise
        for c in residual_alarms:
            scale[NAMES.index(c)] *= 1.25
    settings = {"tail_scale": [round(float(v), 4) for v in scale]}
    (folder / "thresholds.json").write_text(json.dumps(settings, indent=2) + "\n")
    _write(folder, parts, channels, fit)
    return {"settings": settings, "calibration_hours": round(hours, 4),
            "allowed": allowed, "target_per_hour": cfg.false_alarms_per_hour, "measured": measured,
            "rounds": rounds}


def report_lines(validation: dict[str, Any], stages: dict[str, float], seconds: float) -> list[str]:
    """The validation report for the terminal."""
    s = validation["campaign"]
    lines = ["", "validation on held-out recordings (never fit on):",
             f"  fault-free: {s['false_alarms_fault_free']} false alarms in {s['fault_free_hours']:.2f} h",
             f"  injected faults: {s['detected']}/{s['faults']} detected ({100 * s['detection_rate']:.1f} %), "
             f"isolation {100 * s['isolation_accuracy']:.1f} %, {s['false_alarms_in_fault_flights']} alarms on "
             "another channel",
             f"  {'class':22s} {'detected':>9s} {'class right':>12s} {'delay p50':>10s} {'p95':>6s}"]
    for c, v in s["per_class"].items():
        lines.append(f"  {c:22s} {v['detected']:>4d}/{v['faults']:<4d} {100 * v['isolation']:>11.1f}% "
                     f"{v['delay_p50']:>9.2f}s {v['delay_p95']:>5.2f}s")
    if "bounds" in validation:
        lines += confidence_lines(validation["bounds"], s["fault_free_hours"])
    lines.append("  time: " + ", ".join(f"{k} {v:.0f} s" for k, v in stages.items()) + f"; total {seconds:.0f} s")
    return lines

