"""How much of a learned residual model's per-flight error is one shared input, and what taking it out does.

Given a bundle ``canmon learn`` wrote and the logs it was fit on, this (1) rebuilds the learn's split
(the same seed), (2) finds the shared directions in the fit's 30 s residual means
(``canmon.redundancy.nuisance.Nuisance.fit``) and prints them, (3) flies fault-free campaign flights
of the bundle's engine and prints, per channel, the largest 30 s mean residual (units of the model's
own error) before and after the directions are taken out, and the share of those flights' residual
energy they hold, and (4) with ``--campaign-hours`` replays the same fault-free flights through the
monitor with the bundle as learned and with its residual card's nuisance removed, and counts the
false alarms of each.

    python tools/studies/nuisance_study.py build/learn-turboshaft/bundle build/learn-turboshaft/logs \\
        --engine turboshaft --seed 2026 --campaign-hours 1
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from canmon.channels import NAMES
from canmon.hil.campaign import batches, flights, make_cases, run_batch
from canmon.learn.fit import LearnConfig, block_arrays, fit_nuisance, residual_block_means, split_blocks
from canmon.learn.recordings import read_recordings
from canmon.learn.screening import screen
from canmon.redundancy.residual import ResidualModel


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bundle", type=Path)
    p.add_argument("logs", type=Path, help="the folder of the logs the bundle was fit on (*.log)")
    p.add_argument("--engine", choices=("turboshaft", "turbofan"), default="turboshaft")
    p.add_argument("--seed", type=int, default=2026, help="the campaign seed of the fault-free flights (a tuning seed)")
    p.add_argument("--hours", type=float, default=1.0, help="fault-free hours for the residual figures")
    p.add_argument("--campaign-hours", type=float, default=0.0, help="also replay this many hours through the monitor")
    p.add_argument("--learn-seed", type=int, default=0, help="the seed the bundle was learned with")
    args = p.parse_args()

    model = ResidualModel.load(args.bundle / "canmon-residual.npz")
    scale = model.tail_r[0]
    scr = screen(read_recordings(sorted(args.logs.glob("*.log"))))
    cfg = LearnConfig(seed=args.learn_seed)
    train_b, _, _, _ = split_blocks(scr, cfg)
    train, _ = block_arrays(scr, train_b)
    nui = fit_nuisance(model, train, model.absent)
    used = ~model.absent  # the channels of the tables below: the lever aside, as the fit leaves it
    used[NAMES.index("PLA")] = False
    print(f"fit: directions kept: {len(nui.energy)}, energy shares {nui.energy}")
    for d in nui.directions:
        print("  " + " ".join(f"{n} {v:+.2f}" for n, v in zip(NAMES, d)))

    cases = make_cases(0, args.hours, args.seed)
    means = []
    for i, b in enumerate(batches(cases)):
        readings, _ = flights(b, args.seed * 1000 + i, args.engine)
        means.append(residual_block_means(model, list(readings)))
    m = np.vstack(means)
    z, zc = m / scale, nui.remove(m) / scale
    keep = used
    energy = 1 - float((zc[:, keep] ** 2).sum() / (z[:, keep] ** 2).sum())
    print(f"\nfault-free flights of seed {args.seed} ({len(m)} blocks): largest |30 s mean| / model error")
    print("| channel | " + " | ".join(n for n, k in zip(NAMES, keep) if k) + " |")
    print("|---|" + "---:|" * int(keep.sum()))
    print("| as learned | " + " | ".join(f"{v:.2f}" for v in np.abs(z[:, keep]).max(axis=0)) + " |")
    print("| shared input out | " + " | ".join(f"{v:.2f}" for v in np.abs(zc[:, keep]).max(axis=0)) + " |")
    print(f"share of the residual energy in the kept directions: {energy:.1%}")

    if args.campaign_hours > 0:
        with tempfile.TemporaryDirectory() as tmp:
            plain = Path(tmp) / "bundle"
            shutil.copytree(args.bundle, plain)
            card_path = plain / "canmon-residual.json"
            card = json.loads(card_path.read_text())
            card.pop("nuisance", None)
            card_path.write_text(json.dumps(card))
            cases = make_cases(0, args.campaign_hours, args.seed)
            for name, bundle in (("as learned", args.bundle), ("without the nuisance", plain)):
                alarms = []
                for i, b in enumerate(batches(cases)):
                    recs = run_batch((b, args.seed * 1000 + i, str(bundle), 0.25, 2, {"engine": args.engine}))
                    alarms += [(r["flight"], *d) for r in recs for d in r["detections"]]
                print(f"{name}: {len(alarms)} false alarms in {args.campaign_hours:g} fault-free h "
                      f"({', '.join(f'{c} {h}' for _, _, c, h in alarms[:12])})")


if __name__ == "__main__":
    main()
