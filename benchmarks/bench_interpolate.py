"""Interpolation benchmark: throughput, accuracy vs points per child, float32/64, LOD, end-to-end bake.

Run: ``python benchmarks/bench_interpolate.py [--million]``. Prints Markdown tables; the accuracy
sweeps come from :mod:`hairtool.bench` (``hairtool bench``).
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

from _common import REPO, fresh_process_seconds, machine, median_time, sample_module, table

from hairtool.bake import bake
from hairtool.interpolate import Interpolator
from hairtool.recipe import load_recipe, recipe_to_dict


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
    print(
        "## Throughput: 100k children x 16 points from 200 guides (multi-strand + clump 0.5 + deviations + widths)\n"
    )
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

        print(
            "## `hairtool bake` end to end, 100k children (read, validate, bake, interpolate, write .usdc)\n"
        )
        rows = []
        for run in ("first", "second"):
            out = os.path.join(tmp, f"b_{run}.usdc")
            t0 = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-m", "hairtool", "bake", path, "-o", out, "--children", "100000", "--json"],
                check=True,
                capture_output=True,
                text=True,
                cwd=REPO,
            )
            wall = time.perf_counter() - t0
            import json

            timings = json.loads(proc.stdout)["timings"]
            inside = sum(v for k, v in timings.items() if "." not in k)
            rows.append([run, round(wall, 2), round(inside, 2), os.path.getsize(out) // 2**20])
        print(table(["CLI run", "wall s (with Python start-up)", "s inside the command", "file MB"], rows))

    print("\n## Accuracy against time (points per child, float32/64, LOD levels, ...)\n")
    from hairtool.bench import interpolation_knobs

    for r in interpolation_knobs(groom, 20_000, 3):
        print(f"- {r.knob} {r.setting}: {r.seconds:.4f} s, {r.error:.3g} {r.error_unit} {r.extra}")
    print("\n(the full sweep of every knob: `hairtool bench`)")

    if args.million:
        print("\n## 1M children x 32 points: `hairtool bake`, peak memory\n")
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "s.usda")
            write_groom(path, groom)
            out = os.path.join(tmp, "million.usdc")
            t0 = time.perf_counter()
            proc = subprocess.run(
                [
                    "/usr/bin/time",
                    "-v",
                    sys.executable,
                    "-m",
                    "hairtool",
                    "bake",
                    path,
                    "-o",
                    out,
                    "--children",
                    "1000000",
                    "--set",
                    "output.points_per_child=32",
                    "--set",
                    "lod=[{fraction=1.0, points=32, width_scale=1.0, distance=0.0}]",
                ],
                check=True,
                capture_output=True,
                text=True,
                cwd=REPO,
            )
            wall = time.perf_counter() - t0
            peak = (
                int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1)) / 2**20
            )
            print(
                table(
                    ["children", "points", "wall s", "peak RSS GiB", "file MB"],
                    [[1_000_000, 32_000_000, round(wall, 1), round(peak, 2), os.path.getsize(out) // 2**20]],
                )
            )


if __name__ == "__main__":
    main()
