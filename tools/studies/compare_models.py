"""Compare model files on more windows than the large test holds: 40,000 normal windows (fault-free
runs), 40,000 normal windows cut from fault-free flights as the campaign flies them (a lever move
every 1-8 s: ``dataset.flight_windows``) and 6,000 of each fault class, on seeds no split uses.

The large test's 2,000 normal windows resolve about 0.4 % (95 %); a monitor looks at 1.3 million
windows in the campaign's 10 fault-free hours, so a model's rate of errors on normal windows, and
how sure it is when it errs, decide its false alarms. Used to choose whether a rebuilt model
(``make model``) replaces the shipped one.

    python tools/studies/compare_models.py models/canmon-production-int8.onnx build/quick/canmon-production-int8.onnx

Each model is given windows of its own length (its card's ``window``), from the same seeds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canmon.classifier import Classifier
from canmon.health import CLASS_NAMES, FaultClass
from canmon.redundancy.residual import ResidualModel
from canmon.sim.dataset import Dataset, flight_windows, simulate_windows
from canmon.studies import predict

NORMAL_SEED, FAULT_SEED, FLIGHT_CHECK_SEED = 7777, 8888, 9999


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", type=Path)
    p.add_argument("--normal", type=int, default=40000, help="normal windows")
    p.add_argument("--flight-normal", type=int, default=40000, help="normal windows of flights")
    p.add_argument("--per-class", type=int, default=6000, help="windows of each fault class")
    a = p.parse_args(argv)
    residual = ResidualModel.load()
    sets: dict[int, tuple[Dataset, Dataset, Dataset]] = {}
    print(f"{a.normal} normal windows (seed {NORMAL_SEED}); {a.flight_normal} of fault-free flights (seed "
          f"{FLIGHT_CHECK_SEED}, 20 a flight); {a.per_class} windows of each fault class (seed {FAULT_SEED}), "
          "accuracy at SNR >= 5; each model on windows of its own length")
    print("| model | W | normal errors | of them as | periodic >= 0.9 sure | flight windows' errors | of them as | "
          + " | ".join(CLASS_NAMES[1:]) + " |")
    print("|---|---:|---:|---|---:|---:|---|" + "---:|" * 6)
    for m in a.models:
        with Classifier.load(m) as clf:
            w = clf.window
        if w not in sets:
            sets[w] = (simulate_windows(a.normal, window=w, seed=NORMAL_SEED, classes=(FaultClass.normal,),
                                        residual_model=residual),
                       simulate_windows(a.per_class, window=w, seed=FAULT_SEED, classes=tuple(FaultClass)[1:],
                                        residual_model=residual),
                       flight_windows(a.flight_normal, window=w, seed=FLIGHT_CHECK_SEED, residual_model=residual,
                                      per_flight=20))
        normal, faults, flights = sets[w]
        seen = faults.snr >= 5
        pn = predict(normal, m)[1]
        top = pn.argmax(axis=1)
        wrong = {CLASS_NAMES[c]: int((top == c).sum()) for c in range(1, 7) if (top == c).any()}
        top_f = predict(flights, m)[0]
        wrong_f = {CLASS_NAMES[c]: int((top_f == c).sum()) for c in range(1, 7) if (top_f == c).any()}
        pf = predict(faults, m)[0]
        acc = [100 * float((pf[seen & (faults.label == c)] == c).mean()) for c in range(1, 7)]
        print(f"| {m} | {w} | {100 * float((top != 0).mean()):.2f} % | "
              + ", ".join(f"{k} {v}" for k, v in wrong.items())
              + f" | {int((pn[:, FaultClass.periodic_disturbance] >= 0.9).sum())} | "
              + f"{100 * float((top_f != 0).mean()):.3f} % | "
              + ", ".join(f"{k} {v}" for k, v in wrong_f.items()) + " | "
              + " | ".join(f"{x:.2f}" for x in acc) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
