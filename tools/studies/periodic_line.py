"""The spectral line a periodic disturbance makes, against noise and against the CNN's periodic calls.

    python tools/studies/periodic_line.py                      # white noise and sinusoids (a minute)
    python tools/studies/periodic_line.py --campaign-seed 11   # + the campaign's flights (~10 min on 2 cores)

``canmon.monitor.line_ratio`` is the periodogram peak of a window's last 0.5 s or 1 s, less a
quadratic trend, over the periodogram's median. The monitor confirms a periodic disturbance in
``confirm`` hops where it is at least ``periodic_line_ratio``, else in ``confirm_periodic_unlined``.
This prints what that threshold passes: white-noise windows, sinusoids of the fault table's smallest
size (2 noise sigmas) over the last 0.5 s and 1 s; with ``--campaign-seed``, the campaign's fault-free
flights (every hop the CNN is at least 0.9 sure of a periodic disturbance, the longest run of hops it
calls one) and its periodic disturbances (the ratio at the hop the monitor confirms them).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from canmon.channels import DT, NAMES  # noqa: E402
from canmon.health import FaultClass  # noqa: E402
from canmon.hil import campaign  # noqa: E402
from canmon.monitor import HopTrace, MonitorConfig, line_ratio  # noqa: E402

PERIODIC = int(FaultClass.periodic_disturbance)


def synthetic(threshold: float, n_noise: int = 400_000, seed: int = 1) -> None:
    rng = np.random.default_rng(seed)
    r = np.concatenate([line_ratio(rng.standard_normal((50_000, 256)).astype(np.float32))
                        for _ in range(n_noise // 50_000)])
    print(f"white noise, {len(r):,} windows: {np.count_nonzero(r >= threshold)} at {threshold:g} or more, "
          f"largest {r.max():.1f}, p99.99 {np.percentile(r, 99.99):.1f}")
    print("sinusoid of 2 noise sigmas, random phase, 2,000 windows each: min / p1 / share under the threshold")
    for span in (50, 100):
        t = np.arange(span) * DT
        cells = []
        for f in (1.0, 1.5, 2.0, 3.0, 10.0, 25.0, 45.0):
            x = rng.standard_normal((2000, 256))
            x[:, -span:] += 2.0 * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi, (2000, 1)))
            v = line_ratio(x.astype(np.float32))
            cells.append(f"{f:g} Hz {v.min():.0f}/{np.percentile(v, 1):.0f}/{100 * np.mean(v < threshold):.1f} %")
        print(f"  for the last {span * DT:g} s: " + ", ".join(cells))


def _periodic_calls(args: tuple[list[campaign.Case], int, bool]) -> list[dict]:
    """Per flight: the hops where the CNN called a periodic disturbance, and the monitor's detections."""
    from canmon.bus.codec import Codec
    from canmon.classifier import Classifier
    from canmon.monitor import Monitor
    from canmon.redundancy.residual import ResidualModel

    cases, batch_seed, periodic_only = args
    codec = Codec()
    readings, _ = campaign.flights(cases, batch_seed)
    residual = ResidualModel.load()
    out = []
    with Classifier.load() as clf:
        for case, reading in zip(cases, readings):
            f = case.fault
            if periodic_only and (f is None or f.kind is not FaultClass.periodic_disturbance):
                continue
            ids, data = codec.encode_sensor_batch(reading)
            ts = campaign.START + np.repeat(np.arange(reading.shape[0]), 3) * DT
            hops: list[tuple[float, int, float, float]] = []  # time, channel, p(periodic), line ratio

            def on_hop(trace: HopTrace, hops: list = hops, reading: np.ndarray = reading) -> None:
                votes = {ch: v for ch, v in trace.view.votes.items() if v[0] == PERIODIC}
                if votes:
                    b = trace.time
                    k0 = int(np.ceil((b - campaign.START) / DT - 1e-9))
                    chans = sorted(votes)
                    ratio = line_ratio(reading[k0 - 256 : k0, chans].T)
                    hops += [(b - campaign.START, ch, float(votes[ch][1][PERIODIC]), float(r))
                             for ch, r in zip(chans, ratio)]

            mon = Monitor(clf, codec, MonitorConfig(), residual, on_hop=on_hop)
            z = np.zeros(len(ids), bool)
            mon.feed_arrays(ts, ids, data, np.full(len(ids), 8), z, z)
            out.append({"fault": f, "hops": hops,
                        "detections": [(d.time - campaign.START, d.channel, d.health) for d in mon.detections]})
    return out


def from_campaign(seed: int, threshold: float, workers: int) -> None:
    cases = campaign.make_cases(1008, 10.0, seed)
    jobs = [(g, seed * 1000 + i, g[0].fault is not None) for i, g in enumerate(campaign.batches(cases))]
    flights = []
    with ProcessPoolExecutor(workers) as pool:
        for res in pool.map(_periodic_calls, jobs):
            flights += res
    clean = [f for f in flights if f["fault"] is None]
    sure = [(h, f) for f in clean for h in f["hops"] if h[2] >= 0.9]
    runs: dict[tuple[int, int], list[int]] = defaultdict(list)
    for i, f in enumerate(clean):
        last: dict[int, float] = {}
        for t, ch, _, _ in f["hops"]:
            n = runs[(i, ch)]
            if ch in last and abs(t - last[ch] - 0.25) < 1e-6:
                n[-1] += 1
            else:
                n.append(1)
            last[ch] = t
    longest = max((max(v) for v in runs.values()), default=0)
    ratios = [h[3] for h, _ in sure]
    lined = sum(r >= threshold for r in ratios)
    print(f"campaign seed {seed}, {len(clean)} fault-free flights: {len(sure)} hops the CNN is >= 0.9 sure of a "
          f"periodic disturbance, line ratio at most {max(ratios, default=0):.1f} ({lined} "
          f"at {threshold:g} or more); longest run of periodic calls {longest} hops; periodic detections "
          f"{sum(d[2] is FaultClass.periodic_disturbance for f in clean for d in f['detections'])}")
    at_confirm = []
    for f in flights:
        fault = f["fault"]
        if fault is None:
            continue
        ch = NAMES.index(fault.channel)
        det = [d for d in f["detections"] if d[1] == fault.channel and d[0] >= fault.start_s]
        if det and det[0][2] is FaultClass.periodic_disturbance:
            at = [h[3] for h in f["hops"] if h[1] == ch and abs(h[0] - det[0][0]) < 1e-6]
            at_confirm += at
    if at_confirm:
        print(f"{len(at_confirm)} periodic disturbances confirmed: line ratio at the confirming hop min "
              f"{min(at_confirm):.1f}, p5 {np.percentile(at_confirm, 5):.1f}, "
              f"{sum(r < threshold for r in at_confirm)} under {threshold:g}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--campaign-seed", type=int, help="also run that campaign seed's flights")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    a = p.parse_args(argv)
    threshold = MonitorConfig().thresholds.periodic_line_ratio
    synthetic(threshold)
    if a.campaign_seed is not None:
        from_campaign(a.campaign_seed, threshold, a.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
