"""``canmon evaluate``: every model on the same splits, tables and figures into docs/.

The paper's setting (500 windows per class, 70/30 split by run) and a large test set from its
own seed (2,000 windows per class, enough to resolve 0.5 %) are scored for: the paper's LeNet,
the RBF network, our production CNN (fp32 and the shipped INT8 ONNX, plus the same architecture
trained on the paper's small split), and MiniRocket (aeon, run in its own environment by
``tools/build/eval_minirocket.py``). ``docs/results.md`` is written here, never by hand.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from canmon import paths
from canmon.channels import HI, LO, NAMES
from canmon.classifier import DEFAULT_MODEL, MODELS_DIR, Classifier, read_card
from canmon.features import FeatureSpec
from canmon.health import CLASS_NAMES
from canmon.perf import machine, median_ms
from canmon.report import with_sections_of
from canmon.sim.dataset import Dataset
from canmon.train import plots
from canmon.train.data import PAPER_SEED, SPLIT_SEED, TEST_SEED, VAL_SEED, Splits, large_test, paper_splits
from canmon.train.fit import TrainConfig, dataset_digest, dataset_info, fit, load_checkpoint, save_checkpoint
from canmon.train.metrics import SNR_LABELS, Scores
from canmon.train.nets import n_params

ROOT = paths.ROOT
PAPER_TABLE4 = "97.0-99.6 % per class (the paper's Table 4 range); RBF network 91.45 % overall"


@dataclass
class EvalConfig:
    models_dir: Path = ROOT / "build" / "models"  # checkpoints; a missing one is trained
    production: Path = DEFAULT_MODEL
    production_fp32: Path = MODELS_DIR / "canmon-production-fp32.onnx"
    results: Path = ROOT / "docs" / "results.md"
    figures: Path = ROOT / "docs" / "figures"
    window: int | None = None  # None: the production model's own window (its card's)
    test_per_class: int = 2000
    paper_per_class: int = 500  # the paper's 500 windows per class (smaller only for smoke runs)
    minirocket_python: Path | None = ROOT / "build" / "aeon-venv" / "bin" / "python"
    epochs: dict[str, int] = field(default_factory=dict)  # per-model overrides
    reps: int = 100
    progress: bool = True


@dataclass
class Entry:
    """One model's scores on both test sets and its latency."""

    name: str
    small: Scores
    large: Scores
    latency: dict[str, float]  # "b1", "b9": ms per call, features included, one thread
    params: int | None = None
    size_bytes: int | None = None
    note: str = ""


# -- predictions


def torch_probs(net: torch.nn.Module, spec: FeatureSpec, ds: Dataset, chunk: int = 512) -> np.ndarray:
    lo, hi = ds.lo_hi()
    out = []
    with torch.no_grad():
        for i in range(0, len(ds), chunk):
            res = ds.residual[i : i + chunk] if spec.needs_residual and ds.residual is not None else None
            f = spec.transform(ds.x[i : i + chunk], lo[i : i + chunk], hi[i : i + chunk], residual=res)
            out.append(torch.softmax(net(torch.from_numpy(f)), 1).numpy())
    return np.concatenate(out)


def torch_latency(net: torch.nn.Module, spec: FeatureSpec, ds: Dataset, reps: int) -> dict[str, float]:
    lo, hi = ds.lo_hi()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:

        def call(b: int) -> None:
            with torch.no_grad():
                res = ds.residual[:b] if spec.needs_residual and ds.residual is not None else None
                net(torch.from_numpy(spec.transform(ds.x[:b], lo[:b], hi[:b], residual=res)))

        return {f"b{b}": median_ms(lambda b=b: call(b), reps=reps, warmup=5) for b in (1, 9)}
    finally:
        torch.set_num_threads(threads)


def residual_of(clf: Classifier, ds: Dataset, idx: slice = slice(None)) -> np.ndarray | None:
    """The windows' residuals, where the classifier takes them."""
    return ds.residual[idx] if clf.needs_residual and ds.residual is not None else None


def classifier_latency(clf: Classifier, ds: Dataset, reps: int) -> dict[str, float]:
    out = {
        f"b{b}": median_ms(lambda b=b: clf.classify(ds.x[:b], ds.channel[:b], residual=residual_of(clf, ds, slice(b))),
                           reps=reps)
        for b in (1, 9)
    }
    f9 = clf.features(ds.x[:9], ds.channel[:9], residual=residual_of(clf, ds, slice(9)))
    out["b9_features"] = median_ms(
        lambda: clf.features(ds.x[:9], ds.channel[:9], residual=residual_of(clf, ds, slice(9))), reps=reps)
    out["b9_onnx"] = median_ms(lambda: clf.predict_features(f9), reps=reps)
    return out


def scores(name: str, ds: Dataset, prob_or_pred: np.ndarray) -> Scores:
    pred = prob_or_pred.argmax(1) if prob_or_pred.ndim == 2 else prob_or_pred
    return Scores(name, ds.label.astype(int), pred.astype(int), ds.snr)


# -- the torch models: trained here when their checkpoint is missing or was trained on other windows


def trained(model: str, cfg: EvalConfig, splits: Splits, tag: str | None = None) -> Path:
    tag = tag or model
    path = cfg.models_dir / f"{tag}.pt"
    if path.exists():
        had = torch.load(path, map_location="cpu", weights_only=False).get("data", {}).get("train", {})
        if had.get("digest") == dataset_digest(splits.train):
            return path
        print(f"{path}: trained on other windows than this split's (simulator or fault table changed): "
              "training it again", flush=True)
    cfg.models_dir.mkdir(parents=True, exist_ok=True)
    overrides: dict[str, Any] = {"window": splits.train.window, "progress": cfg.progress}
    if tag in cfg.epochs:
        overrides["epochs"] = cfg.epochs[tag]
    tcfg = TrainConfig.preset(model, **overrides)
    print(f"training {tag} ({model}) on {len(splits.train)} windows ...", flush=True)
    result = fit(tcfg, splits)
    data = {
        "train": dataset_info(splits.train),
        "val": dataset_info(splits.val),
        "note": f"paper split: seed {PAPER_SEED}, 70/30 by run (split seed {SPLIT_SEED}); "
        f"val seed {VAL_SEED}",
    }
    save_checkpoint(path, result, tcfg, data)
    return path


# -- MiniRocket, in its own environment (aeon pins numpy < 2.4: it cannot share .venv)


def minirocket(cfg: EvalConfig, splits: Splits, large: Dataset) -> tuple[dict[str, np.ndarray] | None, str]:
    py = cfg.minirocket_python
    if py is None or not Path(py).exists():
        return None, (
            f"not run: no Python with aeon at {py} (make one: python3 -m venv build/aeon-venv && "
            "build/aeon-venv/bin/pip install aeon==1.6.0; aeon 1.6 pins numba < 0.64, which needs "
            "numpy < 2.4, so it cannot go into .venv without downgrading numpy)"
        )
    work = cfg.models_dir / "minirocket"
    work.mkdir(parents=True, exist_ok=True)

    def rn(ds: Dataset) -> np.ndarray:
        lo, hi = ds.lo_hi()
        return ((ds.x - lo[:, None]) / (hi - lo)[:, None]).astype(np.float32)

    np.savez(
        work / "in.npz",
        train_x=rn(splits.train),
        train_y=splits.train.label,
        small_x=rn(splits.test),
        large_x=rn(large),
    )
    t = time.perf_counter()
    script = ROOT / "tools" / "build" / "eval_minirocket.py"
    env = {**os.environ, "NUMBA_NUM_THREADS": "2"}
    r = subprocess.run(
        [str(py), str(script), str(work / "in.npz"), str(work / "out.npz")],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if r.returncode != 0:
        return None, f"failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}"
    with np.load(work / "out.npz", allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    return out, f"aeon {out['aeon_version']}, {time.perf_counter() - t:.0f} s (fit + transform)"


# -- the report


def _pct(v: float) -> str:
    return "-" if np.isnan(v) else f"{v * 100:.1f}"


def _pct2(v: float) -> str:
    return "-" if np.isnan(v) else f"{v * 100:.2f}"


def table4(entries: list[Entry], which: str, mask_snr: bool = False) -> list[str]:
    head = "| class | " + " | ".join(e.name for e in entries) + " |"
    lines = [head, "|---|" + "---:|" * len(entries)]
    cols = []
    for e in entries:
        s = getattr(e, which)
        cols.append(s.per_class(s.high_snr_mask() if mask_snr else None))
    n = getattr(entries[0], which).counts(getattr(entries[0], which).high_snr_mask() if mask_snr else None)
    for c, name in enumerate(CLASS_NAMES):
        lines.append(f"| {name} (n={n[c]}) | " + " | ".join(_pct2(col[c]) for col in cols) + " |")
    overall = []
    for e in entries:
        s = getattr(e, which)
        m = s.high_snr_mask() if mask_snr else np.ones(len(s.y), bool)
        overall.append(float((s.pred[m] == s.y[m]).mean()))
    lines.append("| **overall** | " + " | ".join(f"**{v * 100:.2f}**" for v in overall) + " |")
    lines.append(
        "| worst class | "
        + " | ".join(f"{CLASS_NAMES[int(np.nanargmin(col))]} {np.nanmin(col) * 100:.2f}" for col in cols)
        + " |"
    )
    return lines


def write_report(
    cfg: EvalConfig, entries: list[Entry], splits: Splits, large: Dataset, extra: dict[str, Any]
) -> str:
    card = extra.get("card", {})
    prod = next(e for e in entries if e.name == "production INT8")
    worst_all = np.nanmin(prod.large.per_class())
    worst_hi = np.nanmin(prod.large.per_class(prod.large.high_snr_mask()))
    size = prod.size_bytes or 0
    L: list[str] = []
    L += [
        "# Results",
        "",
        "Written by `canmon evaluate` (canmon/train/evaluate.py); do not edit by hand.",
        "",
        f"Measured on: {machine()} (`lscpu` model name); Python {platform.python_version()}, "
        f"torch {torch.__version__}; "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        "",
        "Data (every split its own simulator seed, so no run is in two splits):",
        "",
        f"- paper split: {len(splits.train) + len(splits.test)} windows ({cfg.paper_per_class} per class, "
        f"seed {PAPER_SEED}), "
        f"70/30 by run: {len(splits.train)} train / {len(splits.test)} test ('small test');",
        f"- validation (early stopping): {len(splits.val)} windows, seed {VAL_SEED};",
        f"- large test: {len(large)} windows ({cfg.test_per_class} per class), seed {TEST_SEED};",
        f"- production training set: {extra.get('production_train', '?')}.",
        "",
        f"Paper's own figures: {PAPER_TABLE4}. The paper's per-class numbers are not reproduced here "
        "beyond that range.",
        "",
    ]
    L += [
        "## Targets (production INT8, large test)",
        "",
        "| target | measured | met |",
        "|---|---|---|",
        f"| every class >= 99.5 % on windows with SNR >= 5 (normal: all) | worst {worst_hi * 100:.2f} % | "
        f"{'yes' if worst_hi >= 0.995 else 'no'} |",
        f"| every class >= 97 % over all windows | worst {worst_all * 100:.2f} % | "
        f"{'yes' if worst_all >= 0.97 else 'no'} |",
        f"| batch of 9, features included, <= 1 ms on one core | {prod.latency['b9']:.3f} ms | "
        f"{'yes' if prod.latency['b9'] <= 1.0 else 'no'} |",
        f"| model file <= 500 KB | {size / 1024:.0f} KB | {'yes' if size <= 500 * 1024 else 'no'} |",
        "",
    ]
    L += (
        [
            "## Per-class accuracy (%), the paper's Table 4 layout",
            "",
            f"### Large test ({len(large)} windows)",
            "",
        ]
        + table4(entries, "large")
        + [""]
    )
    L += (
        [f"### Small test (the paper's 30 %, {len(splits.test)} windows)", ""]
        + table4(entries, "small")
        + [""]
    )
    L += ["### Large test, fault windows with SNR >= 5 (and all normal windows)", ""]
    L += table4(entries, "large", mask_snr=True) + [""]
    L += [
        "Models: `paper` = Table 3 LeNet on the 3x224x224 jet scalogram of the z-scored window, Adam "
        "lr 4e-5, trained on the paper split; `rbf` = Gaussian RBF network (k-means centres per class "
        "on the paper image average-pooled to 3x16x16, ridge least-squares read-out), paper split; "
        "`production (paper data)` = our architecture trained on the paper split only; `production "
        "fp32` / `production INT8` = the shipped model (large simulated training set), given each "
        "window's residual against the other eight channels (`canmon.redundancy.residual`, as the monitor "
        "computes it); `production INT8, no residual` = the same file given the window alone (what "
        "`canmon classify` does without a `residual` array); `MiniRocket` = "
        "aeon MiniRocketClassifier on the range-normalised window, paper split. The paper, rbf and "
        "MiniRocket models see the window alone.",
        "",
    ]
    if extra.get("minirocket_note"):
        L += [f"MiniRocket: {extra['minirocket_note']}.", ""]
    L += [
        "## Accuracy (%) against SNR, large test",
        "",
        "SNR = fault size / noise sigma of the channel (`canmon.sim.dataset`). Counts per bin are those of "
        "the large test set.",
        "",
    ]
    counts = entries[0].large.snr_counts()
    for e in entries:
        t = e.large.snr_table()
        L += [
            f"**{e.name}**",
            "",
            "| class | " + " | ".join(SNR_LABELS) + " |",
            "|---|" + "---:|" * len(SNR_LABELS),
        ]
        for c in range(1, len(CLASS_NAMES)):
            L.append(
                f"| {CLASS_NAMES[c]} | "
                + " | ".join(f"{_pct(t[c, j])} ({counts[c, j]})" for j in range(len(SNR_LABELS)))
                + " |"
            )
        L.append("")
    L += ["![accuracy against SNR](figures/snr.png)", ""]
    L += [
        "## Precision, recall, F1 (large test)",
        "",
        "| model | class | precision | recall | F1 |",
        "|---|---|---:|---:|---:|",
    ]
    for e in entries:
        p, r, f = e.large.prf()
        for c, name in enumerate(CLASS_NAMES):
            L.append(f"| {e.name} | {name} | {p[c]:.4f} | {r[c]:.4f} | {f[c]:.4f} |")
        L.append(f"| {e.name} | **macro** | {p.mean():.4f} | {r.mean():.4f} | {f.mean():.4f} |")
    L += ["", "## Confusion matrices (large test)", ""]
    for e in entries:
        L.append(f"![{e.name}](figures/confusion-{_slug(e.name)}.png)")
    L += [
        "",
        "## Latency on one core",
        "",
        "Median ms per call, features included (onnxruntime `intra_op_num_threads=1`, "
        "`torch.set_num_threads(1)`, MiniRocket `NUMBA_NUM_THREADS=1`).",
        "",
        "| model | params (+ buffers) | file | batch 1 | batch 9 | per window in a batch of 9 |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for e in entries:
        size_s = f"{e.size_bytes / 1024:.0f} KB" if e.size_bytes else "-"
        par = f"{e.params:,}" if e.params else "-"
        b1, b9 = e.latency.get("b1", np.nan), e.latency.get("b9", np.nan)
        L.append(f"| {e.name} | {par} | {size_s} | {b1:.3f} | {b9:.3f} | {b9 / 9:.3f} |")
    if "b9_features" in prod.latency:
        L += [
            "",
            f"Production INT8, batch of 9: features {prod.latency['b9_features']:.3f} ms + ONNX "
            f"{prod.latency['b9_onnx']:.3f} ms.",
        ]
    q = card.get("quantization", {})
    if q.get("candidates"):
        L += [
            "",
            "## INT8 quantization choices (tools/build/build_model.py)",
            "",
            "Every candidate quantizes all Conv, Gemm and MatMul nodes: per-channel symmetric int8 weights, "
            "activations calibrated min-max on training feature tensors. ONNX-only latency, one thread, median ms, "
            "the candidates timed in turns; agreement = same class as fp32 on the large test. Rule: "
            f"{q.get('rule', '?')}.",
            "",
            "| variant | format | activations | file | batch 1 | batch 9 | batch 9 / fp32 | agreement with fp32 "
            "| accuracy |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for c in q["candidates"]:
            mark = " (chosen)" if c.get("variant") == q.get("variant") else ""
            act = c.get("activations", "?") + (", 7-bit weights" if c.get("reduce_range") else "")
            L.append(
                f"| {c.get('variant', '?')}{mark} | {c.get('format', '?')} | {act} | {c['bytes'] / 1024:.0f} KB | "
                f"{c['b1_ms']:.3f} | {c['b9_ms']:.3f} | {c.get('b9_vs_fp32', float('nan')):.2f}x | "
                f"{c['agreement'] * 100:.2f} % | {c['accuracy'] * 100:.2f} % |"
            )
    build = card.get("build", {})
    if build:
        L += [
            "",
            "## `make model`",
            "",
            f"`tools/build/build_model.py` took {build.get('seconds', 0) / 60:.1f} min wall time on "
            f"{build.get('machine', '?')} (budget 30 min)"
            + (f", {build['cpu_seconds'] / 60:.1f} min of CPU time" if "cpu_seconds" in build else "")
            + (
                f", load average {build['load_average']} at the end (other work sharing the cores)"
                if "load_average" in build
                else ""
            )
            + "; model "
            f"{card.get('onnx', {}).get('bytes', 0) / 1024:.0f} KB, "
            f"sha256 `{card.get('onnx', {}).get('sha256', '')[:16]}...`.",
        ]
    ws = extra.get("window_study")
    if ws:
        L += [
            "",
            "## Window length W",
            "",
            ws.get("note", "") + (f" Features: {ws['features']}." if ws.get("features") else ""),
            "",
            "| W | overall | worst class | per class | batch 9 features + ONNX (ms) | train s |",
            "|---:|---:|---|---|---:|---:|",
        ]
        for r in ws["rows"]:
            pc = " / ".join(f"{v * 100:.1f}" for v in r["per_class"])
            L.append(
                f"| {r['window']} | {r['overall'] * 100:.2f} | {r['worst']} | {pc} | {r['b9_ms']:.3f} | "
                f"{r['seconds']:.0f} |"
            )
        L += ["", f"Chosen by this study, for the first release: W = {ws.get('chosen')}. {ws.get('why', '')}"]
        shipped = card.get("window")
        if shipped and shipped != ws.get("chosen"):
            tail = card.get("feature_spec", {}).get("tail")
            L += ["", f"The shipped model reads W = {shipped}"
                  + (f", its CWT planes of the last {tail} samples" if tail else "")
                  + ": in 2.56 s the engine has not yet answered about one lever drift in nine "
                  "([decisions/window.md](decisions/window.md))."]
    L += ["", "## Figures", "", "![scalograms per class (paper Figure 4)](figures/scalograms.png)", ""]
    for tag in ("paper", "production-paperdata", "production"):
        if (cfg.figures / f"training-{tag}.png").exists():
            L.append(f"![training curves {tag} (paper Figures 7 and 8)](figures/training-{tag}.png)")
    L += ["", "## Notes", ""] + [f"- {n}" for n in extra.get("notes", [])]
    text = with_sections_of("\n".join(L) + "\n", cfg.results)  # the campaign's and others' sections stay
    cfg.results.write_text(text)
    return text


def _slug(name: str) -> str:
    return name.lower().replace(",", "").replace(" ", "-").replace("(", "").replace(")", "")


def run(cfg: EvalConfig) -> list[Entry]:
    torch.set_num_threads(2)
    if cfg.window is None:  # every model on the windows the shipped one reads
        cfg = replace(cfg, window=int(read_card(cfg.production)["window"]))
    cfg.figures.mkdir(parents=True, exist_ok=True)
    splits = paper_splits(
        cfg.window, per_class=cfg.paper_per_class, val_per_class=100 if cfg.paper_per_class >= 100 else 5
    )
    large = large_test(cfg.window, cfg.test_per_class)
    entries: list[Entry] = []

    for model, tag, label in (
        ("paper", "paper", "paper"),
        ("rbf", "rbf", "rbf"),
        ("production", "production-paperdata", "production (paper data)"),
    ):
        net, spec, ck = load_checkpoint(trained(model, cfg, splits, tag))
        if model != "rbf":
            plots.training_curves(ck["history"], label, cfg.figures / f"training-{tag}.png")
        print(f"scoring {label} ...", flush=True)
        entries.append(
            Entry(
                label,
                scores(label, splits.test, torch_probs(net, spec, splits.test)),
                scores(label, large, torch_probs(net, spec, large)),
                torch_latency(net, spec, large, reps=max(10, cfg.reps // 5)),
                params=n_params(net) + sum(b.numel() for b in net.buffers()),
            )
        )

    card: dict[str, Any] = {}
    for label, path in (("production fp32", cfg.production_fp32), ("production INT8", cfg.production)):
        print(f"scoring {label} ...", flush=True)
        with Classifier.load(path, expected_window=cfg.window) as clf:
            card = clf.card
            entries.append(
                Entry(
                    label,
                    scores(label, splits.test,
                           clf.classify(splits.test.x, splits.test.channel, residual=residual_of(clf, splits.test))[1]),
                    scores(label, large, clf.classify(large.x, large.channel, residual=residual_of(clf, large))[1]),
                    classifier_latency(clf, large, cfg.reps),
                    size_bytes=path.stat().st_size,
                    params=card.get("training", {}).get("params"),
                )
            )
            if clf.needs_residual and path == cfg.production:  # what `canmon classify` gives a window alone
                alone = f"{label}, no residual"
                entries.append(
                    Entry(
                        alone,
                        scores(alone, splits.test, clf.classify(splits.test.x, splits.test.channel)[1]),
                        scores(alone, large, clf.classify(large.x, large.channel)[1]),
                        classifier_latency(clf, replace(large.subset(np.arange(9)), residual=None), cfg.reps),
                        size_bytes=path.stat().st_size,
                        params=card.get("training", {}).get("params"),
                    )
                )

    print("MiniRocket ...", flush=True)
    mr, note = minirocket(cfg, splits, large)
    if mr is not None:
        entries.append(
            Entry(
                "MiniRocket",
                scores("MiniRocket", splits.test, mr["small_pred"]),
                scores("MiniRocket", large, mr["large_pred"]),
                {"b1": float(mr["b1_ms"]), "b9": float(mr["b9_ms"])},
                params=None,
            )
        )

    for e in entries:
        plots.confusion(e.large, cfg.figures / f"confusion-{_slug(e.name)}.png")
    plots.snr_curves([e.large for e in entries], cfg.figures / "snr.png")
    spec = FeatureSpec.from_dict(card["feature_spec"]) if card else None
    plots.scalograms(large, cfg.figures / "scalograms.png", compact=spec)
    ws_path = cfg.figures / "window_study.json"
    prod_train = card.get("data", {}).get("train", {})
    extra = {
        "card": card,
        "minirocket_note": note,
        "window_study": json.loads(ws_path.read_text()) if ws_path.exists() else None,
        "production_train": f"{prod_train.get('windows', '?')} windows, seed {prod_train.get('seed', '?')}",
        "notes": notes(entries) + ([] if "digest" in prod_train else [
            "The shipped model's card records no digest of its training windows: it was trained on the "
            "dataset before `faults.clear_of_rails` (which gives 3.4 % of the production set's biases the "
            "other sign, those that would have ended within 10 % of R of a rail); `make model` retrains it "
            "on today's."]),
    }
    write_report(cfg, entries, splits, large, extra)
    summary = {
        e.name: {
            "large_per_class": e.large.per_class().tolist(),
            "small_per_class": e.small.per_class().tolist(),
            "large_overall": e.large.overall,
            "latency_ms": e.latency,
        }
        for e in entries
    }
    (cfg.figures / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    return entries


def _largest_confusions(entry: Entry, k: int) -> str:
    """'true -> predicted n; ...' of the entry's k largest off-diagonal counts on the large test."""
    cm = entry.large.confusion()
    pairs = sorted(((cm[i, j], i, j) for i in range(7) for j in range(7) if i != j), reverse=True)[:k]
    return "; ".join(f"{CLASS_NAMES[i]} -> {CLASS_NAMES[j]} {n}" for n, i, j in pairs if n)


def notes(entries: list[Entry]) -> list[str]:
    out = []
    prod = next(e for e in entries if e.name == "production INT8")
    out.append(
        f"Largest confusions of production INT8 (true -> predicted, large test): {_largest_confusions(prod, 4)}."
    )
    paper = next((e for e in entries if e.name == "paper"), None)
    if paper is not None:
        out.append(
            "Why the paper's LeNet stays below its Table 4 here (largest confusions, large test: "
            + _largest_confusions(paper, 3)
            + "): its image is the CWT of the z-scored window alone. The z-score takes away a step's size, so a "
            "bias's step and a step onto a rail (a short or open circuit) look alike; and with no other channel, "
            "an engine ramp (the normal windows here include the lever's steps and ramps) looks like a drift. "
            "Our CNN on the same split, given the window's level, its range-normalised CWT and its residual "
            "against the other channels as well (`production (paper data)`), tells them apart."
        )
    out.append(
        "One channel alone cannot always tell a sensor drift from an engine ramp (the nine channels move "
        "together through the engine, a sensor fault moves one): the residual planes give the CNN what "
        "the other channels predict; compare the normal and drift rows of `production INT8` and "
        "`production INT8, no residual`."
    )
    out.append(
        f"Channels: {', '.join(NAMES)}; range normalisation uses each channel's [lo, hi] "
        f"({LO.tolist()} .. {HI.tolist()})."
    )
    return out


if __name__ == "__main__":  # pragma: no cover
    run(EvalConfig())
    sys.exit(0)
