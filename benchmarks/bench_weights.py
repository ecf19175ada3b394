"""Multi-strand interpolation weights: time for 100k children, and exact vs approximate candidates.

Run: ``python benchmarks/bench_weights.py [--children 100000] [--repeat 7]``.

Prints Markdown tables:

* warm time of :func:`hairtool.weights.multistrand_weights` (median and min of ``--repeat`` runs
  after one warm-up; the guide mesh is rebuilt every call, as a bake does), split into the guide
  mesh and the per-child kernel, for 228 guides on a spherical cap of head size and, where
  ``../shared/assets/sintel_lite/sintel_lite.usdc`` exists, for the Sintel guides with children
  sampled on the scalp triangles near the roots;
* the first call in a fresh process, with the numba cache and with an empty one (JIT compile);
* ``neighbours`` = 1, 6, 8, 12, 16, 24, 32 against 32: time (timed in turn), the fraction of children
  whose guides or weights differ (by more than 1e-6), and the largest weight difference.

The machine may be shared: the load average is printed, medians are what to compare, and the CPU
seconds (all threads) hardly depend on the load.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from hairtool import weights as W
from hairtool.weights import multistrand_weights

SINTEL = Path(__file__).resolve().parents[1].parent / "shared" / "assets" / "sintel_lite" / "sintel_lite.usdc"


def cap_case(children: int, rng: np.random.Generator):
    """228 guide roots uniform on a cap (radius 9 cm, 70 degrees), children on a 75-degree cap."""

    def cap(n, max_angle):
        z = rng.uniform(np.cos(max_angle), 1, n)
        phi = rng.uniform(0, 2 * np.pi, n)
        r = np.sqrt(1 - z * z)
        return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])

    roots = 0.09 * cap(228, np.radians(70))
    normals = cap(children, np.radians(75))
    return 0.09 * normals, normals, roots


def sintel_case(children: int, rng: np.random.Generator):
    """The Sintel guides; children by area on the scalp triangles within 2 cm of a root."""
    from scipy.spatial import cKDTree

    from hairtool.usd import read_groom

    groom, _ = read_groom(SINTEL, ["/Groom/guides"], ["/Groom/body"])
    roots = groom.guides.roots.astype(np.float64)
    scalp = groom.scalp
    corners = scalp.corners.astype(np.float64)
    d, _ = cKDTree(roots).query(corners.mean(axis=1))
    near = np.flatnonzero(d < 0.02)
    area = scalp.areas[near]
    face = near[rng.choice(len(near), children, p=area / area.sum())]
    u, v = rng.random((2, children))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.column_stack([1 - u - v, u, v])
    points = np.einsum("nk,nkd->nd", bary, corners[face])
    normals = np.einsum("nk,nkd->nd", bary, scalp.normals[face].astype(np.float64))
    return points, normals, roots


def _timed(fn, repeat: int):
    """(median wall, min wall, median CPU of all threads) seconds of fn after a warm-up."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), min(wall), statistics.median(cpu)


def _round_robin(fns: dict, repeat: int) -> dict:
    """{key: median wall seconds}, timing the functions in turn so that load changes hit them alike."""
    for fn in fns.values():
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def _split(points, normals, roots, repeat):
    """(mesh median, kernel median): the guide mesh and the per-child kernel alone."""
    members = np.arange(len(roots))
    scale = float(np.linalg.norm(roots.max(axis=0) - roots.min(axis=0)))
    mesh_t = _timed(lambda: W.build_guide_mesh(roots, members, scale), repeat)[0]
    mesh = W.build_guide_mesh(roots, members, scale)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    nrm = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    idx = np.empty((len(pts), 3), np.int32)
    w = np.empty((len(pts), 3), np.float32)
    kernel_t = _timed(lambda: W._weights_in_mesh(mesh, pts, nrm, idx, w), repeat)[0]
    return mesh_t, kernel_t


FIRST_RUN = """
import time, numpy as np
t0 = time.perf_counter()
from hairtool.weights import multistrand_weights
t1 = time.perf_counter()
rng = np.random.default_rng(0)
roots = rng.normal(size=(228, 3)); roots /= np.linalg.norm(roots, axis=1, keepdims=True)
pts = rng.normal(size=(100000, 3)); pts /= np.linalg.norm(pts, axis=1, keepdims=True)
multistrand_weights(pts, pts, np.zeros(len(pts), np.int32), roots, np.zeros(228, np.int32))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def first_run(cold: bool) -> tuple[float, float]:
    """(import seconds, first call seconds) in a fresh interpreter: numba cache load, or (``cold``,
    with an empty cache directory) JIT compilation."""
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as cache:
        if cold:
            env["NUMBA_CACHE_DIR"] = cache
        out = subprocess.run(
            [sys.executable, "-c", FIRST_RUN], capture_output=True, text=True, check=True, env=env
        )
    a, b = out.stdout.split()
    return float(a), float(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--children", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    cases = [("sphere cap, 228 guides", *cap_case(args.children, rng))]
    if SINTEL.exists():
        cases.append(("Sintel, 228 guides", *sintel_case(args.children, rng)))
    load = os.getloadavg()[0]
    print(
        f"multistrand_weights, {args.children} children; {os.cpu_count()} cores, numba threads "
        f"{numba.get_num_threads()}, {platform.processor() or platform.machine()}; load average {load:.1f}; "
        f"median (min) of {args.repeat} after a warm-up"
    )
    print()
    print(
        "| case | total (s) | CPU (s) | guide mesh (s) | per-child kernel (s) | M children/s | 3 / 2 / 1 guides |"
    )
    print("|---|---|---|---|---|---|---|")
    results = {}
    for name, points, normals, roots in cases:
        g = np.zeros(len(roots), np.int32)
        c = np.zeros(len(points), np.int32)
        med, best, cpu = _timed(
            lambda p=points, n=normals, r=roots, g=g, c=c: multistrand_weights(p, n, c, r, g), args.repeat
        )
        mesh_t, kernel_t = _split(points, normals, roots, args.repeat)
        _, w = multistrand_weights(points, normals, c, roots, g)
        used = np.bincount((w > 0).sum(axis=1), minlength=4)[1:] / len(w)
        results[name] = (points, normals, roots)
        rate = len(points) / med / 1e6
        print(
            f"| {name} | {med:.3f} ({best:.3f}) | {cpu:.3f} | {mesh_t:.3f} | {kernel_t:.3f} | {rate:.2f} ",
            end="",
        )
        print(f"| {used[2]:.3f} / {used[1]:.3f} / {used[0]:.3f} |")
    print()
    for cold, what in ((False, "numba cache loaded"), (True, "empty numba cache: JIT compile")):
        imp, first = first_run(cold)
        print(f"First call in a fresh process ({what}): import {imp:.2f} s, first call {first:.2f} s.")
    print()
    print("Exact vs approximate: `neighbours` against 32 (children whose weights differ by > 1e-6)")
    print()
    print("| case | neighbours | time (s) | differ | differ (3 guides at 32) | max weight diff |")
    print("|---|---|---|---|---|---|")
    for name, (points, normals, roots) in results.items():
        g = np.zeros(len(roots), np.int32)
        c = np.zeros(len(points), np.int32)

        def dense(k, p=points, n=normals, r=roots, g=g, c=c):
            idx, w = multistrand_weights(p, n, c, r, g, neighbours=k)
            d = np.zeros((len(p), len(r)))
            np.add.at(d, (np.repeat(np.arange(len(p)), 3), idx.ravel()), w.ravel())
            return d

        ref = dense(32)
        inside = np.count_nonzero(ref, axis=1) == 3
        ks = (1, 6, 8, 12, 16, 24, 32)
        fns = {
            k: (lambda k=k, p=points, n=normals, r=roots, g=g, c=c: multistrand_weights(p, n, c, r, g, k))
            for k in ks
        }
        times = _round_robin(fns, args.repeat)
        for k in ks:
            diff = np.abs(dense(k) - ref).max(axis=1)
            print(
                f"| {name} | {k} | {times[k]:.3f} | {np.mean(diff > 1e-6):.5f} | {np.mean(diff[inside] > 1e-6):.5f} "
                f"| {diff.max():.2e} |"
            )


if __name__ == "__main__":
    main()
