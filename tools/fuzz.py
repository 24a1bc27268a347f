"""Fuzz the frame intake at length: the properties of tests/test_fuzz.py with many more examples.

Prints, per target, how many inputs were tried and how the frames in them were accounted for
(accepted, or rejected and why); exits 1 if a property failed (hypothesis prints the smallest
failing input it found).

    python tools/fuzz.py --examples 20000            # decoder, intake, arrays: 20000 each
    python tools/fuzz.py --target healthy --slow-examples 500

``healthy`` (a 5 s flight through the classifier) and ``ticks`` (every case fed twice) are ~50x
and ~10x as costly as the others: they get ``--slow-examples`` (default: examples / 50).
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, seed, settings

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import test_fuzz  # noqa: E402

SLOW = ("healthy", "ticks")


def run_target(name: str, examples: int, rng_seed: int) -> tuple[bool, float]:
    strategy, check = test_fuzz.TARGETS[name]

    @seed(rng_seed)
    @settings(max_examples=examples, deadline=None, database=None, print_blob=True,
              phases=[Phase.explicit, Phase.generate, Phase.shrink],
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def prop(case: object) -> None:
        check(case)

    t0 = time.perf_counter()
    try:
        prop()
    except Exception:
        traceback.print_exc()
        return False, time.perf_counter() - t0
    return True, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", type=int, default=20000, help="examples per target (default: 20000)")
    p.add_argument("--slow-examples", type=int, help="examples of the healthy and ticks targets "
                                                      "(default: examples / 50)")
    p.add_argument("--target", action="append", choices=list(test_fuzz.TARGETS),
                   help="run only this target (repeatable; default: all)")
    p.add_argument("--seed", type=int, default=0, help="hypothesis seed (default: 0)")
    a = p.parse_args(argv)
    slow = a.slow_examples if a.slow_examples is not None else max(1, a.examples // 50)
    failed = []
    for name in a.target or list(test_fuzz.TARGETS):
        n = slow if name in SLOW else a.examples
        ok, wall = run_target(name, n, a.seed)
        if not ok:
            failed.append(name)
        t = test_fuzz.TALLY[name]
        print(f"{name}: {'ok' if ok else 'FAILED'}, {t['inputs']} inputs tried (max_examples {n}) in {wall:.0f} s",
              flush=True)
        reasons = test_fuzz.DECODER_REASONS if name == "decoder" else test_fuzz.REASONS
        print(f"  {'frames' if name == 'decoder' else 'frames fed':24s} {t['frames']:>12,d}")
        for title, keys in (("each frame is one of" + ("" if name == "decoder" else " (echoes aside)"), reasons),
                            ("also counted", test_fuzz.NOTES if name != "decoder" else ())):
            if keys:
                print(f"  {title}:")
            for key in keys:
                print(f"    {key:22s} {t[key]:>12,d}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
