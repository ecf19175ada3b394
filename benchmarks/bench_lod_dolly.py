"""Continuous LOD along a dolly-out (issue 20): coverage and time against full detail; prints a
Markdown table (``--json``: one JSON object).

The sample groom baked with ``sample_assets/example_recipe.toml``'s three LOD levels (fraction 1, 0.4,
0.1 from 0, 200 and 600 cm; ``--children`` children), its hair alone (no meshes) rendered at
``--size``^2 by the CPU renderer from the automatic front camera moved back along its axis to each
distance of the dolly, three ways: **full** detail (level 0 everywhere), **discrete** levels
(``lod_blend = false``: the level switches at each threshold) and **continuous** (the default: the
last quarter of each interval blends into the next level, :func:`hairtool.lod.blend_plan`). For each
distance: the LOD used, the hair's coverage (sum of alpha) relative to full detail's, and the time of
interpolation + tessellation + render (median of ``--repeat``). The summary gives each way's largest
change of that relative coverage between neighbouring distances (a pop) and its mean time against
full detail's.

    python benchmarks/bench_lod_dolly.py
    python benchmarks/bench_lod_dolly.py --children 20000 --steps 40 --json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE.parent)]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--children", type=int, default=20_000)
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--near", type=float, default=120.0)
    parser.add_argument("--far", type=float, default=900.0)
    parser.add_argument("--steps", type=int, default=27)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    from hairtool import api
    from hairtool.preview.render import (
        _framed,
        _with_defaults,
        hair_prims,
        interpolated_curves,
        make_interpolator,
        render,
    )
    from hairtool.preview.scene import PreviewSettings, empty_mesh
    from hairtool.usd.scene_io import _bake_levels, choose_lod, read_scene

    sample = HERE.parent / "sample_assets"
    with tempfile.TemporaryDirectory() as tmp:
        baked_path = os.path.join(tmp, "baked.usdc")
        api.bake(
            sample / "sample_groom.usda",
            baked_path,
            recipe_path=sample / "example_recipe.toml",
            overrides={"children.count": args.children},
        )
        settings = PreviewSettings(resolution=(args.size, args.size), samples=2)
        # the bake's guides + bake data, interpolated in memory (the final hair the bake wrote is
        # left aside: it holds discrete levels only)
        from hairtool.usd.scene_io import bake_prim_paths

        scene, _, info = read_scene(baked_path, settings=settings, hair=bake_prim_paths(baked_path)[0])
        baked = info["baked"][0]
        interp = make_interpolator(baked)
        thresholds, num_levels = _bake_levels(baked.bake)
        scene = replace(scene, mesh=empty_mesh())
        cam0 = _framed(
            scene, [interpolated_curves(replace(baked, level=0), interp)], info["facing"], settings
        )[0][1]
        pts = baked.rest_guides.points
        centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        axis = cam0.position - centre
        axis /= np.linalg.norm(axis)
        rows = []
        for d in np.linspace(args.near, args.far, args.steps):
            m = np.array(cam0.world_from_camera, dtype=np.float64)
            m[:3, 3] = centre + axis * d
            cam = replace(cam0, world_from_camera=m, far=max(cam0.far, 4 * d))
            row = {"distance": round(float(d), 2)}
            for way, level in (
                ("full", 0.0),
                ("discrete", choose_lod(thresholds, d, num_levels, blend=False)),
                ("continuous", choose_lod(thresholds, d, num_levels)),
            ):
                times, alpha = [], None
                for _ in range(args.repeat + 1):
                    t = time.perf_counter()
                    c = interpolated_curves(replace(baked, level=level), interp)
                    hair = hair_prims([c], settings, meters_per_unit=scene.meters_per_unit)
                    shot = _with_defaults(replace(scene, camera=cam, hair=hair))
                    fb = render(shot, settings)
                    times.append(time.perf_counter() - t)
                    alpha = float(fb.rgba[..., 3].sum())
                row[way] = {
                    "level": round(float(level), 3),
                    "coverage": alpha,
                    "seconds": statistics.median(times[1:]),
                }
            for way in ("discrete", "continuous"):
                row[way]["coverage_vs_full"] = row[way]["coverage"] / max(row["full"]["coverage"], 1e-12)
            rows.append(row)
        summary = {}
        for way in ("discrete", "continuous"):
            ratio = np.array([r[way]["coverage_vs_full"] for r in rows])
            jumps = np.abs(np.diff(ratio))
            i = int(np.argmax(jumps))
            summary[way] = {
                "max_step_jump": float(jumps[i]),
                "between": [rows[i]["distance"], rows[i + 1]["distance"]],
                "time_vs_full": float(np.mean([r[way]["seconds"] / r["full"]["seconds"] for r in rows])),
            }
        report = {"started": time.strftime("%Y-%m-%d %H:%M"), "host": f"{os.cpu_count()} CPUs", "rows": rows, "summary": summary,
                  "children": args.children, "size": args.size}  # fmt: skip
    if args.json:
        print(json.dumps(report))
        return
    print(
        f"\n{args.children} children, {args.size}^2, 2x2 samples, hair alone; step {rows[1]['distance'] - rows[0]['distance']:.1f}\n"
    )
    print(
        "| distance | discrete level | coverage vs full | time vs full | continuous level | coverage vs full | time vs full |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        f = r["full"]["seconds"]
        print(
            f"| {r['distance']:.0f} | {r['discrete']['level']:g} | {r['discrete']['coverage_vs_full']:.3f} | "
            f"{r['discrete']['seconds'] / f:.2f} | {r['continuous']['level']:.2f} | "
            f"{r['continuous']['coverage_vs_full']:.3f} | {r['continuous']['seconds'] / f:.2f} |"
        )
    print()
    for way, s in summary.items():
        print(
            f"- {way}: largest change of the coverage (relative to full detail's) between neighbouring "
            f"distances {s['max_step_jump']:.3f} (between {s['between'][0]:.0f} and {s['between'][1]:.0f}); "
            f"time {s['time_vs_full']:.2f} of full detail's on average"
        )


if __name__ == "__main__":
    main()
