"""Interpolation benchmark: throughput, accuracy vs points per child, float32/64, LOD, end-to-end bake.

Run: ``python benchmarks/bench_interpolate.py [--million]``. Prints Markdown tables.
Targets (issue 5): >= 50 M output points/s for 100k children x 16 points from the 200-guide
sample, all modes on; ``hairtool bake`` of 100k children end to end (USD write included) < 3 s.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np
from _common import REPO, fresh_process_seconds, machine, median_time, sample_module, table

from hairtool.bake import bake
from hairtool.geometry import resample
from hairtool.interpolate import Interpolator
from hairtool.lod import plan_levels
from hairtool.recipe import load_recipe, recipe_to_dict


def _polyline_error(points: np.ndarray, reference: np.ndarray, lengths: np.ndarray) -> tuple[float, float]:
    """Mean and max distance between the curves, both resampled by their own arc length to 256 points, / length."""
    n = len(points)
    ours = resample(points.reshape(-1, 3), np.full(n, points.shape[1], np.int32), 256, dtype=np.float64)
    ref = resample(reference.reshape(-1, 3), np.full(n, reference.shape[1], np.int32), 256, dtype=np.float64)
    d = np.linalg.norm(ours - ref, axis=2) / np.maximum(lengths[:, None], 1e-12)
    return float(d.mean()), float(d.max())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--million", action="store_true", help="also bake 1M children and report peak memory")
    args = ap.parse_args()
    print(f"Machine: {machine()}\n")
    make = sample_module()
    groom = make.build_sample_groom(num_guides=200)
    recipe = load_recipe(None, {"children.count": 100_000})
    d = recipe_to_dict(recipe)
    b = bake(groom, recipe)
    interp = Interpolator(b, groom.guides, d, groom.meters_per_unit)
    interp()
    t = median_time(interp, repeat=7)
    n_points = b.num_children * d["output"]["points_per_child"]
    print("## Throughput: 100k children x 16 points from 200 guides (multi-strand + clump 0.5 + deviations + widths)\n")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "s.usda")
        from hairtool.usd import write_groom

        write_groom(path, groom)
        first = fresh_process_seconds(
            "import time; from hairtool.usd import read_groom; from hairtool.bake import bake;"
            "from hairtool.recipe import load_recipe, recipe_to_dict; from hairtool.interpolate import Interpolator;"
            f"g,_=read_groom({path!r}); r=load_recipe(None, {{'children.count': 100000}}); b=bake(g, r);"
            "i=Interpolator(b, g.guides, recipe_to_dict(r), g.meters_per_unit); t=time.perf_counter(); i();"
            "print(f'first interpolation in a fresh process: {time.perf_counter()-t:.3f} s')"
        )
        rows = [["warm (median of 7)", round(t, 4), round(n_points / t / 1e6, 1)]]
        print(table(["run", "seconds", "M points/s"], rows))
        print(f"\nfresh process incl. imports, read, bake and first interpolation: {first:.2f} s\n")

        print("## `hairtool bake` end to end, 100k children (read, validate, bake, interpolate, write .usdc)\n")
        rows = []
        for run in ("first", "second"):
            out = os.path.join(tmp, f"b_{run}.usdc")
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "hairtool", "bake", path, "-o", out, "--children", "100000",
                                   "--json"], check=True, capture_output=True, text=True, cwd=REPO)
            wall = time.perf_counter() - t0
            import json

            timings = json.loads(proc.stdout)["timings"]
            inside = sum(v for k, v in timings.items() if "." not in k)
            rows.append([run, round(wall, 2), round(inside, 2), os.path.getsize(out) // 2**20])
        print(table(["CLI run", "wall s (with Python start-up)", "s inside the command", "file MB"], rows))

    print("\n## Points per child: distance to a 256-point reference and time (100k children)\n")
    d_dense = dict(d, output=dict(d["output"], float64=True))
    ref_interp = Interpolator(b, groom.guides, d_dense, groom.meters_per_unit)
    reference, _ = ref_interp(num_samples=256)
    lengths = np.linalg.norm(np.diff(reference, axis=1), axis=2).sum(1)
    rows = []
    for s in (4, 8, 16, 32, 64):
        tt = median_time(lambda s=s: interp(num_samples=s), repeat=3)
        pts, _ = interp(num_samples=s)
        mean, worst = _polyline_error(pts, reference, lengths)
        rows.append([s, round(tt, 4), f"{mean:.2e}", f"{worst:.2e}", "default" if s == 16 else ""])
    print(table(["points/child", "seconds", "mean dist / length", "max dist / length", ""], rows))

    print("\n## float32 vs float64 (100k x 16)\n")
    i64 = Interpolator(b, groom.guides, d_dense, groom.meters_per_unit)
    i64()
    t64 = median_time(i64, repeat=3)
    p32, _ = interp()
    p64, _ = i64()
    diff = np.abs(p32 - p64).max() / groom.size
    print(table(["dtype", "seconds", "max |f32 - f64| / groom size"],
                [["float32", round(t, 4), f"{diff:.1e}"], ["float64", round(t64, 4), "0"]]))

    print("\n## LOD levels (fraction, points, width x 1/sqrt(fraction))\n")
    d_lod = dict(d)
    d_lod["lod"] = [
        {"fraction": f, "points": p, "width_scale": 0.0 if f < 1 else 1.0, "distance": dist, "density_image": "",
         "width_image": ""}
        for f, p, dist in ((1.0, 16, 0.0), (0.5, 8, 300.0), (0.25, 6, 600.0), (0.1, 4, 1200.0))
    ]
    rows = []
    full_area = None
    for lv, plan in enumerate(plan_levels(b, d_lod)):
        def run(plan=plan):
            return interp(num_samples=plan.points, children=plan.children, width_multiplier=plan.width_multiplier)

        tt = median_time(run, repeat=3)
        pts, widths = run()
        seg = np.linalg.norm(np.diff(pts, axis=1), axis=2)
        area = float((0.5 * (widths[:, 1:] + widths[:, :-1]) * seg).sum())
        full_area = full_area or area
        rows.append([lv, len(plan.children), len(plan.children) * (plan.points - 1), round(tt, 4),
                     round(area / full_area, 3)])
    print(table(["level", "strands", "segments", "seconds", "projected area / level 0"], rows))

    if args.million:
        print("\n## 1M children x 32 points: `hairtool bake`, peak memory\n")
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "s.usda")
            write_groom(path, groom)
            out = os.path.join(tmp, "million.usdc")
            t0 = time.perf_counter()
            proc = subprocess.run(["/usr/bin/time", "-v", sys.executable, "-m", "hairtool", "bake", path, "-o", out,
                                   "--children", "1000000", "--set", "output.points_per_child=32",
                                   "--set", "lod=[{fraction=1.0, points=32, width_scale=1.0, distance=0.0}]"],
                                  check=True, capture_output=True, text=True, cwd=REPO)
            wall = time.perf_counter() - t0
            peak = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1)) / 2**20
            print(table(["children", "points", "wall s", "peak RSS GiB", "file MB"],
                        [[1_000_000, 32_000_000, round(wall, 1), round(peak, 2), os.path.getsize(out) // 2**20]]))


if __name__ == "__main__":
    main()
