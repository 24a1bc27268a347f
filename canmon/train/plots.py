"""Figures for docs/: training curves (the paper's Figures 7 and 8), confusion matrices,
accuracy against SNR, one scalogram per class (the paper's Figure 4)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from canmon.features import FeatureSpec, feature_spec  # noqa: E402
from canmon.health import CLASS_NAMES  # noqa: E402
from canmon.sim.dataset import Dataset  # noqa: E402
from canmon.train.metrics import SNR_LABELS, Scores  # noqa: E402

SHORT = ("normal", "short", "open", "spike", "bias", "drift", "periodic")


def training_curves(history: dict[str, list[float]], title: str, path: str | Path) -> None:
    """Loss (Figure 7) and accuracy (Figure 8) per epoch, training and validation."""
    ep = np.arange(1, len(history["train_loss"]) + 1)
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(ep, history["train_loss"], label="training")
    ax[0].plot(ep, history["val_loss"], label="validation")
    ax[0].set(xlabel="epoch", ylabel="cross-entropy loss", title=f"{title}: loss")
    ax[1].plot(ep, np.array(history["train_acc"]) * 100, label="training")
    ax[1].plot(ep, np.array(history["val_acc"]) * 100, label="validation")
    ax[1].set(xlabel="epoch", ylabel="accuracy (%)", title=f"{title}: accuracy")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def confusion(scores: Scores, path: str | Path) -> None:
    cm = scores.confusion()
    frac = cm / np.maximum(1, cm.sum(1, keepdims=True))
    fig, ax = plt.subplots(figsize=(5.6, 4.8))
    ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
    for i in range(cm.shape[0]):
        for j in range(cm.shape[1]):
            if cm[i, j]:
                ax.text(
                    j,
                    i,
                    str(cm[i, j]),
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if frac[i, j] > 0.5 else "black",
                )
    ax.set_xticks(range(len(SHORT)), SHORT, rotation=45, ha="right")
    ax.set_yticks(range(len(SHORT)), SHORT)
    ax.set(xlabel="predicted", ylabel="true", title=f"{scores.name} ({scores.overall * 100:.2f} %)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def snr_curves(all_scores: list[Scores], path: str | Path) -> None:
    n = len(all_scores)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.4), sharey=True, squeeze=False)
    x = np.arange(len(SNR_LABELS))
    for ax, s in zip(axes[0], all_scores):
        table = s.snr_table()
        for c in range(1, len(CLASS_NAMES)):
            ax.plot(x, table[c] * 100, marker="o", label=SHORT[c])
        ax.set_xticks(x, SNR_LABELS)
        ax.set(title=s.name, xlabel="SNR (fault size / noise sigma)")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("accuracy (%)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def scalograms(ds: Dataset, path: str | Path, compact: FeatureSpec | None = None) -> None:
    """One window per class: the reading, the paper's colour scalogram, our compact planes."""
    rng = np.random.default_rng(0)
    paper = feature_spec("paper", ds.window)
    comp = compact or feature_spec("compact", ds.window)
    lo, hi = ds.lo_hi()
    n_rows = 2 + comp.n_planes
    fig, axes = plt.subplots(n_rows, len(CLASS_NAMES), figsize=(2.3 * len(CLASS_NAMES), 1.7 * n_rows))
    for c in range(len(CLASS_NAMES)):
        cand = np.flatnonzero((ds.label == c) & ((ds.snr >= 10) | (ds.label == 0)))
        i = int(rng.choice(cand if len(cand) else np.flatnonzero(ds.label == c)))
        x = ds.x[i : i + 1]
        axes[0, c].plot(x[0], lw=0.8)
        axes[0, c].set_title(SHORT[c], fontsize=9)
        img = paper.transform(x, lo[i : i + 1], hi[i : i + 1])[0]
        axes[1, c].imshow(img.transpose(1, 2, 0), aspect="auto")
        f = comp.transform(x, lo[i : i + 1], hi[i : i + 1])[0]
        for p in range(comp.n_planes):
            m = np.abs(f[p]).max() or 1.0
            axes[2 + p, c].imshow(f[p], aspect="auto", cmap="RdBu_r", vmin=-m, vmax=m)
    labels = ["reading", "paper 3x224x224", *(f"{p} {comp.out_scales}x{comp.out_time}" for p in comp.planes)]
    for r, lab in enumerate(labels):
        axes[r, 0].set_ylabel(lab, fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
