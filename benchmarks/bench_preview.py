"""Benchmark of the preview renderer; prints a Markdown table.

The scene: a head (a sphere of radius 10, 3968 triangles) with ``--hairs`` strands of ``--segments``
linear segments (default 100k x 50 = 5M segments), about 25 scene units long, falling over it;
1024 x 1024; one shadowed distant light. The reference configuration is the default preview of hair
that authors no ``displayOpacity`` (USD's fallback 1: opaque, alpha to coverage) with the default
settings: 16-tap PCF shadows evaluated per vertex, 2 x 2 samples per pixel. Every row after it
changes one effect; "old default" is the default before issue 15 (``hair_opacity`` 0.7 where
``displayOpacity`` is absent: translucent, k-buffer). Times are medians of ``--repeat`` warm runs (the machine is shared);
the first-run row is the first call in a fresh process (numba cache load, or compile when the cache
is cold).

    python benchmarks/bench_preview.py                 # the full table
    python benchmarks/bench_preview.py --hairs 20000   # smaller
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np


def head_mesh(radius: float = 10.0, rings: int = 32, sectors: int = 64):
    """(corners, normals) (F, 3, 3) float32 of a UV sphere at the origin."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, sectors + 1)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)], axis=-1)
    tris = []
    for i in range(rings):
        for j in range(sectors):
            a, b, c, d = n[i, j], n[i + 1, j], n[i + 1, j + 1], n[i, j + 1]
            if i > 0:
                tris.append((a, b, d))
            if i < rings - 1:
                tris.append((b, c, d))
    normals = np.asarray(tris, dtype=np.float32)
    return normals * radius, normals


def groom(hairs: int, segments: int, seed: int = 7, radius: float = 10.0):
    """(points (C*(segments+1), 3) float32, counts (C,)) linear strands falling over the head."""
    rng = np.random.default_rng(seed)
    # roots on the upper part of the sphere
    z = rng.uniform(-0.1, 1.0, hairs)
    phi = rng.uniform(0, 2 * np.pi, hairs)
    r = np.sqrt(1 - z**2)
    root_n = np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)
    length = rng.uniform(22.0, 28.0, hairs)
    s = np.linspace(0.0, 1.0, segments + 1)
    # grow along the normal, then bend down around the head (a simple analytic shape plus noise)
    down = np.array([0.0, -1.0, 0.0])
    out_dir = root_n * np.array([1.0, 0.0, 1.0])
    out_dir /= np.maximum(np.linalg.norm(out_dir, axis=1, keepdims=True), 1e-6)
    pts = np.empty((hairs, segments + 1, 3))
    for k, sk in enumerate(s):
        bend = np.clip(sk * 3.0, 0, 1)[..., None]
        direction = (1 - bend) * root_n + bend * (0.35 * out_dir + down)
        pts[:, k] = (
            root_n * radius + direction * (length[:, None] * sk) + 0.3 * (sk**2) * rng.normal(size=(hairs, 3))
        )
    # keep strands outside the head
    rad = np.linalg.norm(pts, axis=2, keepdims=True)
    pts = np.where(rad < radius, pts / np.maximum(rad, 1e-6) * radius, pts)
    return pts.reshape(-1, 3).astype(np.float32), np.full(hairs, segments + 1, np.int32)


def build_scene(hairs: int, segments: int, width: int, height: int, opacity: float | None = None):
    """The benchmark scene; ``opacity`` None: no displayOpacity (the settings' default applies)."""
    from hairtool.curves import Basis, Curves
    from hairtool.preview.render import hair_prims
    from hairtool.preview.scene import Light, Mesh, PreviewScene, PreviewSettings, auto_camera

    points, counts = groom(hairs, segments)
    taper = np.linspace(1.0, 0.3, segments + 1)
    widths = np.tile(0.008 * taper, hairs).astype(np.float32)  # 0.08 mm at the root, in cm
    curves = Curves(points=points, counts=counts, basis=np.full(hairs, Basis.LINEAR, np.int8), widths=widths)
    settings = PreviewSettings() if opacity is None else PreviewSettings(hair_opacity=opacity)
    hair = hair_prims([curves], settings, meters_per_unit=0.01)
    corners, normals = head_mesh()
    mesh = Mesh(corners=corners, normals=normals, colors=np.full_like(corners, 0.5))
    lo, hi = np.minimum(hair.bounds()[0], mesh.bounds()[0]), np.maximum(hair.bounds()[1], mesh.bounds()[1])
    camera = auto_camera(lo, hi, "Y", width, height)
    light = Light(kind="distant", direction=(0.4, -0.7, -0.6), intensity=1.2, shadow=True)
    return PreviewScene(camera=camera, lights=(light,), hair=hair, mesh=mesh, resolution=(width, height))


def _run(scene, settings):
    from hairtool.preview.render import render

    start, cpu = time.perf_counter(), time.process_time()
    fb = render(scene, settings)
    return time.perf_counter() - start, time.process_time() - cpu, fb


def first_run(args) -> float:
    """Seconds of the first render in a fresh process (tiny scene: cache load or compile)."""
    code = (
        "import time, sys; sys.path.insert(0, 'benchmarks');"
        "import bench_preview as b; from hairtool.preview.scene import PreviewSettings;"
        "s = b.build_scene(200, 10, 64, 64); t = time.perf_counter();"
        "from hairtool.preview.render import render; render(s, PreviewSettings(samples=2, shadow_taps=16));"
        "render(s, PreviewSettings(samples=1, hair_opacity=0.5, blending='kbuffer'));"
        "print(time.perf_counter() - t)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--hairs", type=int, default=100_000)
    parser.add_argument("--segments", type=int, default=50)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--only", default="", help="comma-separated row names to run")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--save", default="", help="write the reference image (PNG) here")
    args = parser.parse_args()

    from _common import StealMeter
    from numba import get_num_threads

    from hairtool.preview.plan import plan_render
    from hairtool.preview.scene import PreviewSettings

    steal = StealMeter()
    started = time.strftime("%Y-%m-%d %H:%M")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t0 = time.perf_counter()
    scene = build_scene(args.hairs, args.segments, args.size, args.size)
    build_seconds = time.perf_counter() - t0
    translucent = replace(scene, hair=replace(scene.hair, opacity=np.full_like(scene.hair.opacity, 0.6)))
    old_default = replace(scene, hair=replace(scene.hair, opacity=np.full_like(scene.hair.opacity, 0.7)))
    ref = PreviewSettings(resolution=(args.size, args.size))  # the defaults: 2 x 2 samples, 16 taps
    plan = plan_render(scene, ref)
    assert plan.blending == "alpha_to_coverage" and not plan.translucent and not plan.has("vertex_shading")
    rows = [
        ("reference = default: shadows 16 taps, 2x2 samples, alpha to coverage", scene, ref),
        (
            "no shadows (light without shadow)",
            replace(scene, lights=(replace(scene.lights[0], shadow=False),)),
            ref,
        ),
        ("shadows, 1 tap", scene, replace(ref, shadow_taps=1)),
        ("shadows, 36 taps", scene, replace(ref, shadow_taps=36)),
        ("shadows per pixel (16 taps)", scene, replace(ref, shadow_eval="pixel")),
        ("1 sample (alpha to coverage)", scene, replace(ref, samples=1)),
        ("3x3 samples", scene, replace(ref, samples=3)),
        (
            "1 sample, k-buffer k=4 (analytic coverage, sorted)",
            scene,
            replace(ref, samples=1, blending="kbuffer"),
        ),
        (
            "translucent hair (opacity 0.6): k-buffer k=4 + absorption, 1 sample",
            translucent,
            replace(ref, samples=1),
        ),
        ("translucent hair: k-buffer k=4 + absorption, 2x2 samples", translucent, ref),
        (
            "old default (hair_opacity 0.7 where displayOpacity is absent): k-buffer + absorption, 2x2",
            old_default,
            ref,
        ),
        ("no jitter (strand and pixel 0)", scene, replace(ref, jitter_strand=0.0, jitter_pixel=0.0)),
    ]
    only = {s.strip() for s in args.only.split(",") if s.strip()}
    results = []
    for name, sc, st in rows:
        if only and not any(o in name for o in only):
            continue
        _run(sc, st)  # warm-up (compile or cache load)
        times, cpus, passes = [], [], []
        for _ in range(args.repeat):
            seconds, cpu, fb = _run(sc, st)
            times.append(seconds)
            cpus.append(cpu)
            passes.append(dict(fb.timings))
        median = statistics.median(times)
        per_pass = {k: statistics.median(p[k] for p in passes) for k in passes[0]}
        results.append(
            {
                "name": name,
                "seconds": median,
                "min": min(times),
                "cpu": statistics.median(cpus),
                "passes": per_pass,
            }
        )
        if args.save and name.startswith("reference"):
            from hairtool.image import write_image

            write_image(args.save, fb.over(st.background), srgb=True)
    first = first_run(args)
    if args.json:
        print(
            json.dumps(
                {
                    "results": results,
                    "first_run": first,
                    "build": build_seconds,
                    "steal_percent": steal.percent(),
                    "started": started,
                    "load_average": load,
                    "cpus": os.cpu_count(),
                }
            )
        )
        return
    hair = scene.hair
    print(f"Started {started} on {os.cpu_count()} CPUs, load average {load:.1f} at the start")
    print(
        f"Scene: {hair.num_strands} strands, {hair.num_segments} segments, "
        f"{scene.mesh.num_triangles} triangles, "
        f"{args.size}x{args.size}; {get_num_threads()} threads; median of {args.repeat} warm runs "
        f"(scene build {build_seconds:.2f} s, not counted)\n"
    )
    print("| configuration | median s | min s | vs reference | CPU s (both threads) | slowest passes (s) |")
    print("| --- | ---: | ---: | ---: | ---: | --- |")
    base = results[0]["seconds"] if results else 1.0
    for r in results:
        top = sorted(r["passes"].items(), key=lambda kv: -kv[1])[:3]
        slow = ", ".join(f"{k} {v:.2f}" for k, v in top)
        print(
            f"| {r['name']} | {r['seconds']:.2f} | {r['min']:.2f} | {r['seconds'] - base:+.2f} | {r['cpu']:.2f} "
            f"| {slow} |"
        )
    print(f"| first run in a fresh process (64x64 scene, two configurations) | {first:.2f} | | | | |")
    print(f"\n{steal.line()}")


if __name__ == "__main__":
    main()
