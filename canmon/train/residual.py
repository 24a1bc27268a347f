"""Training of the analytical-redundancy model (:mod:`canmon.redundancy.residual`), read top to bottom:
rows, the network, its validation, the card, the whole fit.

The data are segments: unbroken recordings at 100 Hz, each (n_i, 9) physical readings in the order of
:data:`canmon.channels.NAMES`, of any length from ``HISTORY`` samples on, with each segment's white-noise
sigma per channel. ``tools/build/build_residual.py`` fits the shipped model on canmon's simulated
flights (equal-length segments); ``canmon learn`` fits one to a user's engine from its healthy
recordings, where a channel may be absent: it is then never a target, always left out of the inputs,
and the card lists it, so that the model leaves it out at run time too.

    X, Y, _, _ = training_rows(segments, sigmas, 1_200_000, 0.15, 0.3, np.random.default_rng(1))
    weights = train_mlp(X, Y, hidden=160, epochs=24, seed=1)
    model = fit_residual_model(train, train_sigmas, val, val_sigmas, out_dir=Path("build/res"))  # all of it

torch is imported by :func:`train_mlp` only: rows and validation are numpy.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from canmon.channels import DT, LO, NAMES, RANGE
from canmon.redundancy.residual import EDGES, HISTORY, ResidualModel, bin_features

__all__ = ["MEAN_SAMPLES", "fit_residual_model", "residual_card", "train_mlp", "training_rows", "validation"]

N_CH = len(NAMES)
MEAN_SAMPLES = 100  # the validation's running mean: 1 s at 100 Hz
# a segment's rows are drawn in blocks of at most this many (the features of one block are held in
# float64 at once); the simulated flights' 3,000 rows each are one block
_ROW_BLOCK = 1 << 16
# a segment's validation residuals are computed in pieces of at most this many samples (the network's
# hidden layer over every sample and channel is held at once); a 120 s flight is one piece
_VAL_CHUNK = 1 << 14


def _absent_mask(absent: np.ndarray | Sequence[bool] | None) -> np.ndarray:
    """(9,) bool of the channels not in the recordings (all False for None)."""
    if absent is None:
        return np.zeros(N_CH, bool)
    a = np.asarray(absent, bool)
    if a.shape != (N_CH,):
        raise ValueError(f"absent: expected shape ({N_CH},), got {a.shape}")
    if N_CH - int(a.sum()) < 2:
        raise ValueError(f"absent: {int(a.sum())} of {N_CH} channels absent; the model needs at least 2 present")
    return a


def _check_segments(segments: Sequence[np.ndarray], sigmas: np.ndarray | Sequence[np.ndarray], what: str,
                    absent: np.ndarray) -> np.ndarray:
    """Check the segments' shapes, lengths and readings (finite, but in the ``absent`` channels);
    returns the sigmas as (n, 9) float64."""
    s = np.asarray(sigmas, np.float64)
    if len(segments) == 0:
        raise ValueError(f"{what}: no segments")
    if s.shape != (len(segments), N_CH):
        raise ValueError(f"{what}: sigmas: expected shape ({len(segments)}, {N_CH}), got {s.shape}")
    for i, seg in enumerate(segments):
        if np.ndim(seg) != 2 or np.shape(seg)[1] != N_CH:
            raise ValueError(f"{what}: segment {i}: expected shape (n, {N_CH}), got {np.shape(seg)}")
        if len(seg) < HISTORY:
            raise ValueError(f"{what}: segment {i}: {len(seg)} samples, a prediction needs at least {HISTORY}")
        bad = ~np.isfinite(np.asarray(seg)[:, ~absent]).all(axis=0)
        if bad.any():
            names = ", ".join(n for n, b in zip(np.array(NAMES)[~absent], bad) if b)
            raise ValueError(f"{what}: segment {i}: {names} not finite throughout (a segment is an unbroken "
                             "recording; a channel not recorded is absent)")
    return s


def _row_counts(lengths: Sequence[int], n_rows: int) -> np.ndarray:
    """Rows per segment, in proportion to its usable samples (``HISTORY - 1`` onwards), by largest
    remainder (ties to the earlier segment): equal segments get equal counts when they divide ``n_rows``."""
    usable = np.array([n - HISTORY + 1 for n in lengths], np.int64)
    share = n_rows * usable / usable.sum()
    counts = np.floor(share).astype(np.int64)
    extra = n_rows - int(counts.sum())
    if extra:
        counts[np.argsort(-(share - counts), kind="stable")[:extra]] += 1
    return counts


def training_rows(segments: Sequence[np.ndarray], sigmas: np.ndarray | Sequence[np.ndarray], n_rows: int,
                  corrupt: float, missing: float, rng: np.random.Generator,
                  absent: np.ndarray | Sequence[bool] | None = None,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Training rows from fault-free segments: (features (m, 90) float32, target (m,) float32, target
    channel (m,), its noise sigma in units of its range (m,)), m = ``n_rows``.

    A row is one sample t of one segment (t from ``HISTORY - 1`` on, so that its history is there) and
    one target channel c: the other channels' bin means (:func:`bin_features`, c's own zeroed), a
    one-hot of c and the left-out flags; the target is c's range-normalised reading at t. Rows are
    spread over the segments in proportion to their usable samples. A share ``corrupt`` of the rows
    has one other channel's bins corrupted (an offset, a rail or a ramp of 1-50 % of its range), so
    that one faulty sensor barely moves the other channels' predictions; a share ``missing`` has one
    other channel left out (bins zeroed, its flag set), as the monitor leaves out a channel latched
    faulty. ``absent`` (9,) bool: channels not in the recordings (their readings are not read): never
    a target, always left out, never the channel corrupted or left out by the augmentation.
    """
    gone_always = _absent_mask(absent)
    s = _check_segments(segments, sigmas, "training rows", gone_always)
    present = np.flatnonzero(~gone_always)
    P = len(present)
    counts = _row_counts([len(seg) for seg in segments], n_rows)
    X, Y, C, S = [], [], [], []
    mid = (np.array(EDGES[:-1]) + np.array(EDGES[1:])) / 2
    for f, seg in enumerate(segments):
        u = (np.asarray(seg, np.float64) - LO) / RANGE
        if gone_always.any():
            u[:, gone_always] = 0.0  # an absent channel's readings (NaN, or anything) are never read
        for a in range(0, int(counts[f]), _ROW_BLOCK):
            n = min(_ROW_BLOCK, int(counts[f]) - a)
            t = rng.integers(HISTORY - 1, u.shape[0], n)
            F = bin_features(u[None], 0, at=t)[0]  # (n, 9, bins)
            ci = rng.integers(0, P, n)  # the target, an index into the present channels
            c = present[ci]
            m = np.arange(n)
            bad = rng.random(n) < corrupt
            k = present[(ci + rng.integers(1, P, n)) % P]  # another present channel
            kind = rng.integers(0, 3, n)  # offset, rail, ramp
            d = rng.choice([-1.0, 1.0], n) * np.exp(rng.uniform(np.log(0.01), np.log(0.5), n))
            onset = rng.uniform(1.0, HISTORY, n)
            ramp = np.clip(1.0 - mid[None, :] / onset[:, None], 0.0, None) * (onset[:, None] / HISTORY)
            off = np.where(kind[:, None] == 0, d[:, None], 0.0) + np.where(kind[:, None] == 2, 2 * d[:, None] * ramp,
                                                                           0.0)
            F[m[bad], k[bad]] += off[bad]
            rail = bad & (kind == 1)
            F[m[rail], k[rail]] = rng.choice([0.03, 0.98], int(rail.sum()))[:, None]
            F[m, c] = 0.0
            # a channel the monitor knows is faulty is left out: zero bins, missing flag
            gone = rng.random(n) < missing
            j = present[(ci + rng.integers(1, P, n)) % P]
            F[m[gone], j[gone]] = 0.0
            flags = np.zeros((n, N_CH))
            flags[m[gone], j[gone]] = 1.0
            flags[:, gone_always] = 1.0  # (their bins are zero already)
            X.append(np.concatenate([F.reshape(n, -1), np.eye(N_CH)[c], flags], axis=1).astype(np.float32))
            Y.append(u[t, c].astype(np.float32))
            C.append(c)
            S.append(s[f, c] / RANGE[c])
    return np.concatenate(X), np.concatenate(Y), np.concatenate(C), np.concatenate(S)


def train_mlp(X: np.ndarray, Y: np.ndarray, hidden: int, epochs: int, seed: int, progress: bool = True,
              threads: int = 2) -> dict[str, np.ndarray]:
    """Fit the MLP (two hidden layers of ``hidden``, tanh-GELU) to rows X -> Y by mean squared error:
    Adam, a one-cycle learning rate to 3e-3, batches of 1,024, ``epochs`` passes in a seeded order.

    Returns the weights :class:`ResidualModel` takes (``w1``, ``b1``, ... as x @ w + b). ``progress``:
    a bar on stderr when it is a terminal. torch runs on ``threads`` threads for the fit (the number
    it had is restored after): the same inputs give the same weights, bit for bit, on one machine.
    """
    import torch
    from tqdm import tqdm

    before = torch.get_num_threads()
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    try:
        net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.GELU(approximate="tanh"),
                                  torch.nn.Linear(hidden, hidden), torch.nn.GELU(approximate="tanh"),
                                  torch.nn.Linear(hidden, 1))
        xt, yt = torch.from_numpy(X), torch.from_numpy(Y)
        bs = 1024
        steps = epochs * ((len(X) + bs - 1) // bs)
        opt = torch.optim.Adam(net.parameters(), 2e-3)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, 3e-3, total_steps=steps)
        gen = torch.Generator().manual_seed(seed)
        show = progress and sys.stderr.isatty()
        with tqdm(total=steps, desc="residual model", unit="step", mininterval=2.0, disable=not show) as bar:
            for _ in range(epochs):
                perm = torch.randperm(len(X), generator=gen)
                for i in range(0, len(X), bs):
                    b = perm[i : i + bs]
                    loss = torch.nn.functional.mse_loss(net(xt[b]).squeeze(1), yt[b])
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    sched.step()
                    bar.update(1)
                bar.set_postfix(loss=f"{loss.item():.2e}")
    finally:
        torch.set_num_threads(before)
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    out = {}
    for j, layer in enumerate(lin, 1):
        out[f"w{j}"] = layer.weight.detach().numpy().T.copy()
        out[f"b{j}"] = layer.bias.detach().numpy().copy()
    return out


def _mean_1s(r: np.ndarray) -> np.ndarray:
    """(T, 9) per-sample residuals -> (T - 100, 9) their 1 s (100-sample) running mean."""
    cs = np.cumsum(r, axis=0)
    return (cs[MEAN_SAMPLES:] - cs[:-MEAN_SAMPLES]) / MEAN_SAMPLES


def _segment_residuals(model: ResidualModel, seg: np.ndarray, missing: np.ndarray | None) -> np.ndarray:
    """(n, 9) readings -> (n - HISTORY + 1, 9) residuals of every sample that has its history, a long
    segment in pieces of ``_VAL_CHUNK`` samples."""
    h = np.asarray(seg, np.float64)[None]
    n = h.shape[1] - HISTORY + 1
    if n <= _VAL_CHUNK:
        return model.residuals(h, n, missing)[0]
    out = np.empty((n, N_CH))
    for a in range(0, n, _VAL_CHUNK):
        b = min(a + _VAL_CHUNK, n)
        out[a:b] = model.residuals(h[:, a : b + HISTORY - 1], b - a, missing)[0]
    return out


def validation(model: ResidualModel, segments: Sequence[np.ndarray], sigmas: np.ndarray | Sequence[np.ndarray],
               absent: np.ndarray | Sequence[bool] | None = None) -> dict[str, Any]:
    """The card's validation on fault-free segments, every residual computed once per segment and
    left-out channel, the 1 s means within each segment (never across two):

    - ``per_channel_sigmas``: per channel, in noise sigmas, with every channel in: rms of the residual
      per sample, and the std, p99.9 and max of its 1 s mean;
    - ``tails``: p99.9 of the |1 s mean residual| in units of R (the model's own error, whatever the
      noise), per target channel, with no channel left out and with each one left out in turn (as the
      monitor does once a channel is latched faulty): rows "none", PLA, ..., P5; None for the
      left-out channel itself.

    ``absent`` (9,) bool, and the model's own absent channels: left out in every row, their tails and
    sigmas None.
    """
    gone_always = _absent_mask(absent) | model.absent
    s = _check_segments(segments, sigmas, "validation", gone_always)
    if not any(len(seg) - HISTORY + 1 > MEAN_SAMPLES for seg in segments):
        raise ValueError(f"validation: no segment of more than {HISTORY - 1 + MEAN_SAMPLES} samples (a 1 s mean "
                         "of residuals)")
    configs: list[str | None] = [None, *NAMES]
    p: list[np.ndarray] = []
    per_s, per_m = [], []
    for name in configs:
        missing = gone_always.copy()
        if name is not None:
            missing[NAMES.index(name)] = True
            if gone_always[NAMES.index(name)]:
                p.append(p[0])  # an absent channel left out leaves out what "none" does
                continue
        means = []
        for f, seg in enumerate(segments):
            r = _segment_residuals(model, seg, missing if missing.any() else None)
            if name is None:
                z = r / (s[f] / RANGE)
                per_s.append(z)
                per_m.append(_mean_1s(z))
            m = np.abs(_mean_1s(r))
            m[:, missing] = np.nan
            means.append(m)
        with np.errstate(invalid="ignore"):
            p.append(np.percentile(np.concatenate(means), 99.9, axis=0))  # NaN: the channels left out
    z, m = np.concatenate(per_s), np.abs(np.concatenate(per_m))
    sigmas_out: dict[str, dict[str, float] | None] = {
        n: None if gone_always[c] else {"rms": round(float(np.sqrt(np.mean(z[:, c] ** 2))), 3),
                                        "mean1s_std": round(float(m[:, c].std()), 3),
                                        "mean1s_p999": round(float(np.percentile(m[:, c], 99.9)), 3),
                                        "mean1s_max": round(float(m[:, c].max()), 3)}
        for c, n in enumerate(NAMES)}
    tails = {"left_out": ["none", *NAMES],
             "mean1s_p999_R": [[None if not np.isfinite(v) else round(float(v), 6) for v in row] for row in p]}
    return {"per_channel_sigmas": sigmas_out, "tails": tails}


def residual_card(weights: dict[str, np.ndarray], npz_path: Path, training: dict[str, Any],
                  validation: dict[str, Any], *, absent: np.ndarray | Sequence[bool] | None = None,
                  command: str | None = None, build_s: float | None = None,
                  created_utc: str | None = None) -> dict[str, Any]:
    """The residual model's card for ``weights``, written to ``npz_path`` already (the card holds its
    sha256): format, channels, bins, layer sizes, activation, then when it was made, ``training`` and
    ``validation`` as given, the command and seconds it took (where given). ``absent`` (not None): the
    channels not in the recordings, by name, which the model leaves out at run time
    (:attr:`ResidualModel.absent`)."""
    hidden = int(weights["w1"].shape[1])
    card: dict[str, Any] = {"format": "canmon-residual-card", "format_version": 1, "channels": list(NAMES),
                            "edges": list(EDGES), "hidden": [hidden, int(weights["w2"].shape[1])],
                            "activation": "gelu_tanh", "sha256": hashlib.sha256(npz_path.read_bytes()).hexdigest()}
    if absent is not None:
        card["absent"] = [n for n, a in zip(NAMES, _absent_mask(absent)) if a]
    card["created_utc"] = created_utc or datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    card["training"] = training
    card["validation"] = validation
    if command is not None:
        card["command"] = command
    if build_s is not None:
        card["build_s"] = round(build_s, 1)
    return card


def _hours(segments: Sequence[np.ndarray]) -> float:
    return round(sum(len(seg) for seg in segments) * DT / 3600.0, 3)


def fit_residual_model(train_segments: Sequence[np.ndarray], train_sigmas: np.ndarray | Sequence[np.ndarray],
                       val_segments: Sequence[np.ndarray], val_sigmas: np.ndarray | Sequence[np.ndarray], *,
                       out_dir: Path, rows: int = 1_200_000, epochs: int = 24, hidden: int = 160,
                       corrupt: float = 0.15, missing: float = 0.3, seed: int = 1,
                       absent: np.ndarray | Sequence[bool] | None = None, progress: bool = True,
                       threads: int = 1) -> ResidualModel:
    """Fit a residual model to healthy segments and validate it on others; write
    ``canmon-residual.npz`` and its card ``canmon-residual.json`` into ``out_dir``; return the model
    as :meth:`ResidualModel.load` reads it back.

    ``rows`` training rows in all, however long the recordings: the fit's time is rows x epochs x
    hidden^2, whatever the data's size. ``absent``: channels not in the recordings, recorded on the
    card. The defaults are sized for ``canmon learn``: on 2 h of turbofan recordings and 20 min of
    held-out ones, about 5 min of one core (rows seconds, validation under a minute), 8.5 min on
    a two-core machine busy with other work; a quarter of the rows x epochs gives tails 2-3 times
    larger. Hidden 160 is the shipped model's, so the monitor's cost per hop is the same.
    ``threads``: torch's threads for the fit; one by default, because two on a machine with other
    work running spin-wait on each other and take 5-10 times as long as one.
    """
    t0 = time.time()
    gone = _absent_mask(absent)
    rng = np.random.default_rng(seed)
    X, Y, _, _ = training_rows(train_segments, train_sigmas, rows, corrupt, missing, rng, gone)
    weights = train_mlp(X, Y, hidden, epochs, seed, progress=progress, threads=threads)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    npz = out_dir / "canmon-residual.npz"
    np.savez(npz, **weights)
    training = {"segments": len(train_segments), "hours": _hours(train_segments), "rows": len(X),
                "epochs": epochs, "hidden": hidden, "corrupt": corrupt, "missing": missing, "seed": seed,
                "threads": threads}
    absent_names = [n for n, a in zip(NAMES, gone) if a]
    model = ResidualModel(weights, {"absent": absent_names}, npz)
    val = {"segments": len(val_segments), "hours": _hours(val_segments),
           **validation(model, val_segments, val_sigmas)}
    card = residual_card(weights, npz, training, val, absent=gone, build_s=time.time() - t0)
    npz.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    return ResidualModel.load(npz)
