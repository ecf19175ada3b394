"""Bake benchmark: 100k children from the Sintel guides (target < 1 s warm), and root placement quality.

Run: ``python benchmarks/bench_bake.py``. Prints Markdown tables.
"""

from __future__ import annotations

import sys

import numpy as np
from _common import ASSETS, machine, median_time, table
from scipy.spatial import cKDTree

from hairtool.bake import bake
from hairtool.recipe import load_recipe
from hairtool.usd import read_groom

SINTEL = ASSETS / "sintel_lite" / "sintel_lite.usdc"


def main() -> None:
    print(f"Machine: {machine()}\n")
    if not SINTEL.exists():
        print(f"{SINTEL} missing: skipped")
        return
    groom, _ = read_groom(SINTEL, ["/Groom/guides"], ["/Groom/body"])
    recipe = load_recipe(None, {"children.count": 100_000})
    t = median_time(lambda: bake(groom, recipe), repeat=5)
    stages = bake(groom, recipe).timings
    from _common import fresh_process_seconds

    first = fresh_process_seconds(
        "from hairtool.usd import read_groom; from hairtool.bake import bake; from hairtool.recipe import load_recipe;"
        f"g,_=read_groom('{SINTEL}',['/Groom/guides'],['/Groom/body']);"
        "import time; t=time.perf_counter(); bake(g, load_recipe(None, {'children.count': 100000}));"
        "print(f'first bake in a fresh process: {time.perf_counter()-t:.3f} s')"
    )
    print("## Bake of 100k children from the Sintel guides (228 guides, 5,952 body triangles)\n")
    rows = [[name, round(v, 4)] for name, v in stages.items()] + [["total (median of 5, warm)", round(t, 4)]]
    print(table(["stage", "seconds"], rows))
    print(f"\nwhole fresh process incl. imports, read and first bake: {first:.2f} s\n")

    print("## Root placement: white noise vs stratified (100k children, Sintel)\n")
    rows = []
    for placement in ("random", "stratified"):
        r = load_recipe(None, {"children.count": 100_000, "children.placement": placement})
        tt = median_time(lambda r=r: bake(groom, r), repeat=3)
        b = bake(groom, r)
        d, _ = cKDTree(b.root_position).query(b.root_position, k=2)
        nn = d[:, 1]
        rows.append(
            [
                placement,
                round(tt, 4),
                round(float(nn.std() / nn.mean()), 3),
                round(float(np.percentile(nn, 1) / nn.mean()), 3),
                int((nn < 0.1 * nn.mean()).sum()),
            ]
        )
    print(
        table(
            [
                "placement",
                "bake s",
                "NN distance CV (lower = more even)",
                "1st pct NN / mean",
                "children closer than 0.1 x mean NN",
            ],
            rows,
        )
    )


if __name__ == "__main__":
    sys.exit(main())
