"""Time per-frame cantools decoding against canmon's numpy batch decoder (with the E2E CRC).

    python tools/bench/bench_codec.py [--frames 100000] [--repeat 5]

Prints a markdown table: total time, time per frame and speed-up over ``decode_message``.
Single thread; the minimum over ``--repeat`` runs is reported.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Callable, Sequence

import can
import numpy as np
from cantools.autosar.end_to_end import compute_profile2_crc

from canmon.bus.codec import Codec, frames_to_arrays
from canmon.channels import HI, LO


def best(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames to decode (default: %(default)s)")
    parser.add_argument(
        "--repeat", type=int, default=5, help="runs per method, best is kept (default: %(default)s)"
    )
    args = parser.parse_args(argv)

    codec = Codec()
    db = codec.db
    rng = np.random.default_rng(0)
    samples = LO + rng.random(((args.frames + 2) // 3, 9)) * (HI - LO)
    ids, data = codec.encode_sensor_batch(samples)
    ids, data = ids[: args.frames], data[: args.frames]
    n = len(ids)
    dlc = np.full(n, 8)
    id_list = ids.tolist()
    payloads = [bytes(r) for r in data]
    frames = [
        can.Message(arbitration_id=i, data=p, is_extended_id=False)
        for i, p in zip(id_list, payloads, strict=True)
    ]

    def cantools_decode() -> None:
        for i, p in zip(id_list, payloads, strict=True):
            db.decode_message(i, p)

    def cantools_decode_crc() -> None:
        for i, p in zip(id_list, payloads, strict=True):
            db.decode_message(i, p)
            _ = compute_profile2_crc(p, i & 0xFF) == p[0]

    def batch() -> None:
        codec.decode_sensor_batch(ids, data, dlc)

    def batch_from_messages() -> None:
        codec.decode_sensor_batch(*frames_to_arrays(frames))

    # the batch decoder must agree with cantools before its time means anything
    out = codec.decode_sensor_batch(ids, data, dlc)
    assert out.ok.all()
    for k in rng.choice(n, min(n, 2000), replace=False):
        sig = db.decode_message(id_list[k], payloads[k])
        assert isinstance(sig, dict)
        names = [s.name for s in db.get_message_by_frame_id(id_list[k]).signals][2:]
        assert np.allclose(out.values[k], np.array([sig[s] for s in names], dtype=float), rtol=0, atol=1e-9)

    rows = [
        ("cantools `decode_message`, per frame", best(cantools_decode, max(1, args.repeat // 2))),
        (
            "cantools `decode_message` + `compute_profile2_crc`",
            best(cantools_decode_crc, max(1, args.repeat // 2)),
        ),
        ("canmon `decode_sensor_batch` (arrays in, CRC incl.)", best(batch, args.repeat)),
        (
            "`frames_to_arrays` + `decode_sensor_batch` (can.Message in)",
            best(batch_from_messages, args.repeat),
        ),
    ]
    base, base_crc = rows[0][1], rows[1][1]
    print(f"{n} frames, python {platform.python_version()}, numpy {np.__version__}, best of {args.repeat}\n")
    print("| method | total ms | us/frame | vs decode_message | vs decode_message + CRC |")
    print("|---|---:|---:|---:|---:|")
    for name, t in rows:
        print(f"| {name} | {t * 1e3:.1f} | {t / n * 1e6:.3f} | {base / t:.1f}x | {base_crc / t:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
