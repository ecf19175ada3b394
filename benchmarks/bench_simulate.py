"""Guide dynamics benchmark (issue 21): ``hairtool.sim.simulate_strands`` on a head-turn scene.

Run: ``python benchmarks/bench_simulate.py [--sizes 166,10000] [--substeps 1] [--iterations 1]``.
Prints one Markdown table. Each size runs in a fresh Python process with an empty ``NUMBA_CACHE_DIR``
(so "first" includes compiling the kernels), then again in the same process ("warm", median of
``--repeat``). The scene: G guides x 32 points, 8 cm long, rooted on the upper half of a 9 cm head
sphere that turns 90 degrees about the vertical and back over 240 frames at 24 fps; gravity
(981 cm/s^2), the head sphere and a neck capsule as colliders; centimetres (meters_per_unit 0.01).
Vertex-iterations = points x frames x substeps x iterations.
Targets (issue 21, 2-core machine): 166 guides <= 2 s warm, 10k guides <= 60 s warm. The default is the
recipe's, 4 substeps x 1 iteration per 24 fps frame (each iteration solves a strand's bending and stretch
rows together, see ``hairtool/kernels/sim.py``; ``Material()`` has the same default).
Accuracy against time: ``benchmarks/bench_simulate_accuracy.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def build_scene(num_guides: int, points: int = 32, frames: int = 240, fps: float = 24.0):
    """rest (P, 3), counts (G,), root_points (F, G, 3), root_frames (F, G, 3, 3), Effects."""
    from hairtool.sim import Collider, Effects

    head_r = 9.0
    rng = np.random.default_rng(0)
    # roots: a Fibonacci spiral over the upper half of the head
    i = np.arange(num_guides) + 0.5
    polar0 = np.arccos(1.0 - i / num_guides)  # roots on a Fibonacci spiral over the upper half
    azimuth = i * math.pi * (3.0 - math.sqrt(5.0))
    length = 8.0 * (0.9 + 0.2 * rng.random(num_guides))
    s = np.linspace(0.0, 1.0, points)
    # rest pose: each strand lies along its meridian, off the scalp by up to 0.6 cm (no contact at rest)
    radius = head_r + 0.6 * s[None, :] ** 0.5
    polar = polar0[:, None] + s[None, :] * length[:, None] / (head_r + 0.3)
    rest = np.stack(
        [
            radius * np.sin(polar) * np.cos(azimuth)[:, None],
            radius * np.sin(polar) * np.sin(azimuth)[:, None],
            radius * np.cos(polar),
        ],
        axis=2,
    )
    root = rest[:, 0].copy()
    rest = rest.reshape(-1, 3)
    counts = np.full(num_guides, points)
    t = np.arange(frames) / fps
    angle = 0.5 * math.pi * np.sin(math.pi * t / t[-1]) ** 2  # 0 -> 90 degrees -> 0
    c, sn = np.cos(angle), np.sin(angle)
    rot = np.zeros((frames, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -sn, sn, c, 1.0
    root_points = np.einsum("fij,gj->fgi", rot, root)
    root_frames = np.ascontiguousarray(np.broadcast_to(rot[:, None], (frames, num_guides, 3, 3)))
    head = Collider("sphere", "/Scene/head", {"center": np.zeros(3), "radius": np.full(frames, head_r)})
    neck = Collider(
        "capsule",
        "/Scene/neck",
        {"p0": np.array([0.0, 0.0, -20.0]), "p1": np.array([0.0, 0.0, -6.0]), "radius": np.full(frames, 4.5)},
    )
    effects = Effects(gravity=np.array([0.0, 0.0, -981.0]), colliders=(head, neck))
    return rest, counts, root_points, root_frames, effects


def child(num_guides: int, substeps: int, iterations: int, repeat: int) -> None:
    """Runs in the fresh process: first call (compiles), then warm calls; prints one JSON line."""
    t_import = time.perf_counter()
    from hairtool.sim import Material, simulate_strands

    rest, counts, roots, frames, effects = build_scene(num_guides)
    material = Material(substeps=substeps, iterations=iterations)
    t = time.perf_counter()
    res = simulate_strands(rest, counts, roots, frames, 24.0, material, effects, meters_per_unit=0.01)
    first = time.perf_counter() - t
    warm = []
    for _ in range(repeat):
        t = time.perf_counter()
        again = simulate_strands(rest, counts, roots, frames, 24.0, material, effects, meters_per_unit=0.01)
        warm.append(time.perf_counter() - t)
    same = again.points.tobytes() == res.points.tobytes()
    print(
        json.dumps(
            {
                "first": first,
                "warm": float(np.median(warm)),
                "import_and_build": t - t_import - first - sum(warm),
                "vertex_iterations": res.stats["vertex_iterations"],
                "max_penetration_cm": res.stats["max_penetration"],
                "finite": bool(np.isfinite(res.points).all()),
                "deterministic": bool(same),
            }
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="166,10000")
    ap.add_argument("--substeps", type=int, default=4, help="default: the recipe's default")
    ap.add_argument("--iterations", type=int, default=1, help="default: the recipe's default")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.substeps, args.iterations, args.repeat)
        return
    sys.path.insert(0, HERE)
    from _common import load_average, machine, table

    print(f"Machine: {machine()}\n")
    print(
        f"## `simulate_strands`: G guides x 32 points x 240 frames at 24 fps, gravity + head sphere + neck capsule, "
        f"{args.substeps} substeps x {args.iterations} iteration(s) per frame\n"
    )
    rows = []
    for g in (int(v) for v in args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as cache:
            t = time.perf_counter()
            out = subprocess.run(
                [
                    sys.executable,
                    os.path.abspath(__file__),
                    "--child",
                    str(g),
                    "--substeps",
                    str(args.substeps),
                    "--iterations",
                    str(args.iterations),
                    "--repeat",
                    str(args.repeat),
                ],
                check=True,
                capture_output=True,
                text=True,
                env={**os.environ, "NUMBA_CACHE_DIR": cache},
            )
            process = time.perf_counter() - t
        r = json.loads(out.stdout.strip().splitlines()[-1])
        vi = r["vertex_iterations"]
        rows.append(
            [
                f"{g} x 32 x 240",
                round(r["first"], 2),
                round(process, 2),
                round(r["warm"], 3),
                f"{vi / 1e6:.1f} M",
                f"{vi / r['warm'] / 1e6:.1f} M",
                f"{r['max_penetration_cm']:.1e}",
                "yes" if r["deterministic"] and r["finite"] else "NO",
            ]
        )
    print(
        table(
            [
                "guides x points x frames",
                "first call s (empty cache, compiles)",
                "fresh process s",
                "warm s",
                "vertex-iterations",
                "vertex-iterations / s (warm)",
                "max penetration cm",
                "finite, same bytes",
            ],
            rows,
        )
    )
    la = load_average()
    print(f"\n1-minute load average after the runs: {la:.2f}" if la is not None else "")


if __name__ == "__main__":
    main()
