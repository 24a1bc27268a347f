"""Train the analytical-redundancy model (canmon/redundancy/residual.py) and write models/canmon-residual.{npz,json}.

Fault-free random flights (``canmon.sim.simulation.random_flights``: 0-6 km, Mach 0-0.6, aggressive lever
steps and ramps, noise 0.2-1 % of range) from seeds the campaign never uses; a torch MLP learns each
channel's reading from the other channels' binned history; a share of the training rows has one
other input channel corrupted (offset, rail or ramp) so that one faulty sensor barely moves the
other channels' predictions. Needs the train extra (torch); the monitor reads the npz with numpy.

    python tools/build/build_residual.py  # the shipped model (make residual): ~17 + ~10 min validation, 2 busy cores
    python tools/build/build_residual.py --flights 60 --epochs 3 --out build/res   # a quick look
    python tools/build/build_residual.py --revalidate   # only the card's validation, on 100 flights (~10 min)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from canmon.bundle import refresh_manifest
from canmon.channels import LO, NAMES, RANGE
from canmon.paths import ROOT
from canmon.redundancy.residual import EDGES, HISTORY, ResidualModel, bin_features
from canmon.sim.simulation import random_flights

N_CH = len(NAMES)
NB = len(EDGES) - 1
SEED_BASE = 7_000_000  # flight seeds of this model's data; the campaign draws its own from its --seed


def flights(n: int, seed: int, duration_s: float = 120.0, batch: int = 100) -> tuple[np.ndarray, np.ndarray]:
    rs, ss = [], []
    for a in range(0, n, batch):
        k = min(batch, n - a)
        r, s = random_flights([SEED_BASE + seed * 100_000 + a + i for i in range(k)], duration_s, seed * 1000 + a)
        rs.append(r.astype(np.float32))
        ss.append(s.astype(np.float32))
    return np.concatenate(rs), np.concatenate(ss)


def rows(reading: np.ndarray, sigma: np.ndarray, per_flight: int, corrupt: float, missing: float,
         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Training rows: (features (m, 90), target (m,), channel (m,), noise sigma in units of R (m,))."""
    X, Y, C, S = [], [], [], []
    mid = (np.array(EDGES[:-1]) + np.array(EDGES[1:])) / 2
    for f in range(reading.shape[0]):
        u = (reading[f].astype(np.float64) - LO) / RANGE
        t = rng.integers(HISTORY - 1, u.shape[0], per_flight)
        F = bin_features(u[None], 0, at=t)[0]  # (m, 9, bins)
        c = rng.integers(0, N_CH, per_flight)
        m = np.arange(per_flight)
        bad = rng.random(per_flight) < corrupt
        k = (c + rng.integers(1, N_CH, per_flight)) % N_CH
        kind = rng.integers(0, 3, per_flight)  # offset, rail, ramp
        d = rng.choice([-1.0, 1.0], per_flight) * np.exp(rng.uniform(np.log(0.01), np.log(0.5), per_flight))
        onset = rng.uniform(1.0, HISTORY, per_flight)
        ramp = np.clip(1.0 - mid[None, :] / onset[:, None], 0.0, None) * (onset[:, None] / HISTORY)
        off = np.where(kind[:, None] == 0, d[:, None], 0.0) + np.where(kind[:, None] == 2, 2 * d[:, None] * ramp, 0.0)
        F[m[bad], k[bad]] += off[bad]
        rail = bad & (kind == 1)
        F[m[rail], k[rail]] = rng.choice([0.03, 0.98], int(rail.sum()))[:, None]
        F[m, c] = 0.0
        # a channel the monitor knows is faulty is left out: zero bins, missing flag
        gone = rng.random(per_flight) < missing
        j = (c + rng.integers(1, N_CH, per_flight)) % N_CH
        F[m[gone], j[gone]] = 0.0
        flags = np.zeros((per_flight, N_CH))
        flags[m[gone], j[gone]] = 1.0
        X.append(np.concatenate([F.reshape(per_flight, -1), np.eye(N_CH)[c], flags], axis=1))
        Y.append(u[t, c])
        C.append(c)
        S.append(sigma[f, c] / RANGE[c])
    return (np.concatenate(X).astype(np.float32), np.concatenate(Y).astype(np.float32), np.concatenate(C),
            np.concatenate(S))


def train(X: np.ndarray, Y: np.ndarray, hidden: int, epochs: int, seed: int) -> dict[str, np.ndarray]:
    import torch
    from tqdm import tqdm

    torch.manual_seed(seed)
    torch.set_num_threads(2)
    net = torch.nn.Sequential(torch.nn.Linear(X.shape[1], hidden), torch.nn.GELU(approximate="tanh"),
                              torch.nn.Linear(hidden, hidden), torch.nn.GELU(approximate="tanh"),
                              torch.nn.Linear(hidden, 1))
    xt, yt = torch.from_numpy(X), torch.from_numpy(Y)
    bs = 1024
    steps = epochs * ((len(X) + bs - 1) // bs)
    opt = torch.optim.Adam(net.parameters(), 2e-3)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, 3e-3, total_steps=steps)
    gen = torch.Generator().manual_seed(seed)
    with tqdm(total=steps, desc="residual model", unit="step", mininterval=2.0) as bar:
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
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    out = {}
    for j, layer in enumerate(lin, 1):
        out[f"w{j}"] = layer.weight.detach().numpy().T.copy()
        out[f"b{j}"] = layer.bias.detach().numpy().copy()
    return out


def _mean_1s(r: np.ndarray) -> np.ndarray:
    """(T, 9) per-sample residuals -> (T - 100, 9) their 1 s (100-sample) running mean."""
    cs = np.cumsum(r, axis=0)
    return (cs[100:] - cs[:-100]) / 100


def validation(model: ResidualModel, reading: np.ndarray, sigma: np.ndarray) -> dict[str, object]:
    """The card's validation, every residual computed once per flight and left-out channel:

    - ``per_channel_sigmas``: per channel, in noise sigmas, with every channel in: rms of the residual
      per sample, and the std, p99.9 and max of its 1 s mean;
    - ``tails``: p99.9 of the |1 s mean residual| in units of R (the model's own error, whatever the
      noise), per target channel, with no channel left out and with each one left out in turn (as the
      monitor does once a channel is latched faulty): rows "none", PLA, ..., P5; None for the
      left-out channel itself.
    """
    configs: list[str | None] = [None, *NAMES]
    means: list[list[np.ndarray]] = [[] for _ in configs]
    per_s, per_m = [], []
    for f in range(reading.shape[0]):
        h = reading[f][None].astype(np.float64)
        for k, name in enumerate(configs):
            missing = np.zeros(N_CH, bool)
            if name is not None:
                missing[NAMES.index(name)] = True
            r = model.residuals(h, h.shape[1] - HISTORY + 1, missing if name is not None else None)[0]
            if name is None:
                z = r / (sigma[f] / RANGE)
                per_s.append(z)
                per_m.append(_mean_1s(z))
            m = np.abs(_mean_1s(r))
            m[:, missing] = np.nan
            means[k].append(m)
    z, m = np.concatenate(per_s), np.abs(np.concatenate(per_m))
    sigmas = {n: {"rms": round(float(np.sqrt(np.mean(z[:, c] ** 2))), 3),
                  "mean1s_std": round(float(m[:, c].std()), 3),
                  "mean1s_p999": round(float(np.percentile(m[:, c], 99.9)), 3),
                  "mean1s_max": round(float(m[:, c].max()), 3)} for c, n in enumerate(NAMES)}
    with np.errstate(invalid="ignore"):
        p = [np.percentile(np.concatenate(mc), 99.9, axis=0) for mc in means]  # NaN: the left-out channel
    tails = {"left_out": ["none", *NAMES],
             "mean1s_p999_R": [[None if not np.isfinite(v) else round(float(v), 6) for v in row] for row in p]}
    return {"per_channel_sigmas": sigmas, "tails": tails}


def revalidate(out: Path, val_flights: int, seed: int, argv: list[str] | None) -> int:
    """Recompute the card's validation of an existing model (the npz is untouched) on more flights."""
    t0 = time.time()
    npz = out / "canmon-residual.npz"
    model = ResidualModel.load(npz)
    card = json.loads(npz.with_suffix(".json").read_text())
    vr, vs = flights(val_flights, seed + 50)
    card["validation"] = {"flights": val_flights, **validation(model, vr, vs)}
    card["revalidated"] = {"utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                           "command": "python tools/build/build_residual.py " + " ".join(argv if argv is not None
                                                                                  else sys.argv[1:]),
                           "seconds": round(time.time() - t0, 1)}
    npz.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    print(json.dumps(card["validation"], indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=500, help="training flights of 120 s (default 500)")
    ap.add_argument("--val-flights", type=int, default=100)
    ap.add_argument("--rows", type=int, default=3000, help="training rows per flight")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--hidden", type=int, default=160)
    ap.add_argument("--corrupt", type=float, default=0.15, help="share of rows with one other input corrupted")
    ap.add_argument("--missing", type=float, default=0.3, help="share of rows with one other channel left out")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "models", help="folder for canmon-residual.npz/.json")
    ap.add_argument("--revalidate", action="store_true",
                    help="only recompute the validation (tails) of the model in --out on --val-flights flights")
    a = ap.parse_args(argv)
    if a.revalidate:
        return revalidate(a.out, a.val_flights, a.seed, argv)
    t0 = time.time()
    rng = np.random.default_rng(a.seed)
    reading, sigma = flights(a.flights, a.seed)
    X, Y, _, _ = rows(reading, sigma, a.rows, a.corrupt, a.missing, rng)
    print(f"{len(X):,} rows from {a.flights} flights in {time.time() - t0:.0f} s", flush=True)
    weights = train(X, Y, a.hidden, a.epochs, a.seed)
    a.out.mkdir(parents=True, exist_ok=True)
    npz = a.out / "canmon-residual.npz"
    np.savez(npz, **weights)
    sha = hashlib.sha256(npz.read_bytes()).hexdigest()
    card = {"format": "canmon-residual-card", "format_version": 1, "channels": list(NAMES), "edges": list(EDGES),
            "hidden": [a.hidden, a.hidden], "activation": "gelu_tanh", "sha256": sha}
    vr, vs = flights(a.val_flights, a.seed + 50)
    model = ResidualModel(weights, card, npz)
    card.update(created_utc=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                training={"flights": a.flights, "flight_s": 120, "rows": len(X), "epochs": a.epochs,
                          "corrupt": a.corrupt, "missing": a.missing, "seed": a.seed, "seed_base": SEED_BASE},
                validation={"flights": a.val_flights, **validation(model, vr, vs)},
                command="python tools/build/build_residual.py " + " ".join(argv if argv is not None else sys.argv[1:]),
                build_s=round(time.time() - t0, 1))
    npz.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    print(json.dumps(card["validation"], indent=1))
    print(f"wrote {npz} ({npz.stat().st_size / 1024:.0f} KB) in {time.time() - t0:.0f} s")
    if refresh_manifest(a.out):  # the bundle the model went into (models/: the shipped one)
        print(f"updated {a.out / 'bundle.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
