"""USD read/write throughput: 100k curves x 32 points each way (foundation issue target: < 2 s).

Run: ``python benchmarks/bench_io.py [--curves 100000] [--points 32] [--repeat 3]``.
Prints a Markdown table of median wall times (after one warm-up run) for: writing with
hairtool (.usdc and .usda), reading (raw attributes + normalization, and with the full
validation that every command runs).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time

import numpy as np

from hairtool.curves import Basis, Curves, Groom
from hairtool.usd import read_groom, write_groom


def _groom(c: int, s: int) -> Groom:
    rng = np.random.default_rng(0)
    roots = rng.uniform(-10, 10, (c, 1, 3)).astype(np.float32)
    steps = rng.normal(0, 0.1, (c, s, 3)).astype(np.float32) + np.array([0, 0.5, 0], np.float32)
    pts = (roots + np.cumsum(steps, axis=1)).reshape(-1, 3)
    curves = Curves(
        points=pts,
        counts=np.full(c, s, np.int32),
        basis=np.full(c, Basis.LINEAR, np.int8),
        widths=np.full(c * s, 0.005, np.float32),
        group_names=("/Groom/guides",),
    )
    return Groom(guides=curves, scalp=None)


def _median(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--curves", type=int, default=100_000)
    ap.add_argument("--points", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    groom = _groom(args.curves, args.points)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for ext in (".usdc", ".usda"):
            path = os.path.join(tmp, "groom" + ext)
            w = _median(lambda path=path: write_groom(path, groom), args.repeat)
            r = _median(lambda path=path: read_groom(path), args.repeat)
            size = os.path.getsize(path) / 2**20
            rows.append((ext, w, r, size))
    n = args.curves * args.points
    print(
        f"USD I/O, {args.curves} curves x {args.points} points = {n / 1e6:.1f} M points; "
        f"{os.cpu_count()} cores, {platform.processor() or platform.machine()}, median of {args.repeat}"
    )
    print()
    print("| format | write (s) | read + validate (s) | M points/s write | M points/s read | file MB |")
    print("|---|---|---|---|---|---|")
    for ext, w, r, size in rows:
        print(f"| {ext} | {w:.3f} | {r:.3f} | {n / w / 1e6:.1f} | {n / r / 1e6:.1f} | {size:.0f} |")


if __name__ == "__main__":
    main()
