"""Train the analytical-redundancy model (canmon/redundancy/residual.py) and write models/canmon-residual.{npz,json}.

Fault-free random flights (``canmon.sim.simulation.random_flights``: 0-6 km, Mach 0-0.6, aggressive lever
steps and ramps, noise 0.2-1 % of range) from seeds the campaign never uses; a torch MLP
(``canmon.train.residual``, which ``canmon learn`` fits to a user's recordings too) learns each
channel's reading from the other channels' binned history; a share of the training rows has one
other input channel corrupted (offset, rail or ramp) so that one faulty sensor barely moves the
other channels' predictions. Needs the train extra (torch); the monitor reads the npz with numpy.

    python tools/build/build_residual.py  # the shipped model (make residual): ~17 + ~10 min validation, 2 busy cores
    python tools/build/build_residual.py --flights 60 --epochs 3 --out build/res   # a quick look
    python tools/build/build_residual.py --revalidate   # only the card's validation, on 100 flights (~10 min)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from canmon.bundle import refresh_manifest
from canmon.paths import ROOT
from canmon.redundancy.residual import ResidualModel
from canmon.sim.simulation import random_flights
from canmon.train.residual import residual_card, train_mlp, training_rows, validation

SEED_BASE = 7_000_000  # flight seeds of this model's data; the campaign draws its own from its --seed


def flights(n: int, seed: int, duration_s: float = 120.0, batch: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """n fault-free random flights of this model's seeds: readings (n, T, 9) and noise sigmas (n, 9), float32."""
    rs, ss = [], []
    for a in range(0, n, batch):
        k = min(batch, n - a)
        r, s = random_flights([SEED_BASE + seed * 100_000 + a + i for i in range(k)], duration_s, seed * 1000 + a)
        rs.append(r.astype(np.float32))
        ss.append(s.astype(np.float32))
    return np.concatenate(rs), np.concatenate(ss)


def revalidate(out: Path, val_flights: int, seed: int, argv: list[str] | None) -> int:
    """Recompute the card's validation of an existing model (the npz is untouched) on more flights."""
    t0 = time.time()
    npz = out / "canmon-residual.npz"
    model = ResidualModel.load(npz)
    card = json.loads(npz.with_suffix(".json").read_text())
    vr, vs = flights(val_flights, seed + 50)
    card["validation"] = {"flights": val_flights, **validation(model, list(vr), vs)}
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
    X, Y, _, _ = training_rows(list(reading), sigma, a.rows * a.flights, a.corrupt, a.missing, rng)
    print(f"{len(X):,} rows from {a.flights} flights in {time.time() - t0:.0f} s", flush=True)
    weights = train_mlp(X, Y, a.hidden, a.epochs, a.seed)
    a.out.mkdir(parents=True, exist_ok=True)
    npz = a.out / "canmon-residual.npz"
    np.savez(npz, **weights)
    vr, vs = flights(a.val_flights, a.seed + 50)
    val = {"flights": a.val_flights, **validation(ResidualModel(weights, {}, npz), list(vr), vs)}
    training = {"flights": a.flights, "flight_s": 120, "rows": len(X), "epochs": a.epochs, "corrupt": a.corrupt,
                "missing": a.missing, "seed": a.seed, "seed_base": SEED_BASE}
    command = "python tools/build/build_residual.py " + " ".join(argv if argv is not None else sys.argv[1:])
    card = residual_card(weights, npz, training, val, command=command, build_s=time.time() - t0)
    npz.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    print(json.dumps(card["validation"], indent=1))
    print(f"wrote {npz} ({npz.stat().st_size / 1024:.0f} KB) in {time.time() - t0:.0f} s")
    if refresh_manifest(a.out):  # the bundle the model went into (models/: the shipped one)
        print(f"updated {a.out / 'bundle.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
