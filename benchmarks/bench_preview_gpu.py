"""Benchmark of the GPU preview (numba-cuda) against the CPU renderer; prints Markdown tables.

Scenes (``benchmarks/bench_preview.py``'s head and falling strands, one shadowed distant light, the
default settings: 16-tap PCF per vertex, 2 x 2 samples):

- **reference**: 100k strands x 50 segments (5M segments) at 1024 x 1024, opaque (the default,
  analytic coverage; and alpha to coverage, ``reference a2c``) and translucent (opacity 0.6: k-buffer
  k = 4 + absorption-weighted PCF);
- **seed** (Tariq 2008's scene): 10k strands x 50 segments = 500k segments, 1M ribbon triangles, at
  1920 x 1200 with 3 x 3 = 9 samples per pixel (the seed's 8x MSAA; this renderer's samples are n x n);
- **scaling**: 10k, 100k and 1M strands (x 50 segments) at 1024 x 1024, opaque.

For each: per-pass GPU times (CUDA events, median of ``--repeat`` warm frames), the GPU time per
frame (first to last event) and its frames per second, the wall time per frame (launches and the
image's read-back included), the CPU renderer's median time on the same scene and the ratio, and
how the two images agree (mean |difference| per channel in 8-bit units, the share of pixels whose
alpha is within 1/255). ``--compile`` adds the first-call time in a fresh process with an empty
kernel cache (compile) and again with the cache it left (load).

    python benchmarks/bench_preview_gpu.py                  # every row (needs a CUDA GPU)
    python benchmarks/bench_preview_gpu.py --only reference --repeat 50 --json
    python benchmarks/bench_preview_gpu.py --only reference --no-cpu --hair-kernels segment,balanced

``--hair-kernels segment,balanced`` also renders each row with each hair raster kernel
(``cuda_raster.HAIR_KERNEL``: ``hair_kernel``, one thread per segment, and ``hair_balanced_kernel``, a
block's columns shared among its threads), in one process, the kernels taking turns frame by frame,
and reports each one's per-pass GPU times and whether the images are the same bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))


def agreement(cpu: np.ndarray, gpu: np.ndarray) -> dict:
    """How two (H, W, 4) linear premultiplied RGBA images agree (8-bit units where named so)."""
    d = np.abs(cpu.astype(np.float64) - gpu.astype(np.float64))
    return {
        "mean_abs_255": [round(float(v), 5) for v in d.reshape(-1, 4).mean(axis=0) * 255],
        "max_abs": float(d.max()),
        "alpha_within_1_255": float((d[..., 3] <= 1.0 / 255.0).mean()),
        "rgb_within_1_255": float((d[..., :3].max(axis=-1) <= 1.0 / 255.0).mean()),
    }


def save_pngs(folder: Path, stem: str, cpu_rgba, gpu_rgba, settings) -> None:
    """CPU and GPU images (sRGB over the background) and their difference x 32, as PNGs (matplotlib)."""
    from matplotlib.image import imsave

    folder.mkdir(parents=True, exist_ok=True)

    def srgb(rgba):
        bg = np.asarray(settings.background, np.float32).reshape(1, 1, 3)
        x = np.clip(rgba[..., :3] + (1.0 - rgba[..., 3:4]) * bg, 0.0, 1.0)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)

    cpu, gpu = srgb(cpu_rgba), srgb(gpu_rgba)
    imsave(folder / f"{stem}_cpu.png", cpu)
    imsave(folder / f"{stem}_gpu.png", gpu)
    imsave(folder / f"{stem}_diff32.png", np.clip(32.0 * np.abs(cpu - gpu), 0.0, 1.0))


def scenes(args):
    from bench_preview import build_scene

    from hairtool.preview.scene import PreviewSettings

    size = args.size
    ref = PreviewSettings(resolution=(size, size))
    out = []

    def want(name):
        return not args.only or any(o.strip() and o.strip() in name for o in args.only.split(","))

    reference = None
    if any(want(w) for w in ("reference opaque", "reference a2c", "reference translucent", "scaling 100k")):
        reference = build_scene(args.hairs, args.segments, size, size)
    if want("reference opaque"):
        out.append(("reference opaque (analytic coverage, 2x2, 16-tap PCF)", reference, ref))
    if want("reference a2c"):
        a2c = replace(ref, blending="alpha_to_coverage")
        out.append(("reference a2c (alpha to coverage, 2x2, 16-tap PCF)", reference, a2c))
    if want("reference translucent"):
        hair = replace(reference.hair, opacity=np.full_like(reference.hair.opacity, 0.6))
        out.append(
            ("reference translucent (k-buffer k=4 + absorption, 2x2)", replace(reference, hair=hair), ref)
        )
    if want("seed"):
        seed_scene = build_scene(10_000, 50, 1920, 1200)
        out.append(
            (
                "seed: 500k segments (1M triangles), 1920x1200, 3x3 samples",
                seed_scene,
                PreviewSettings(resolution=(1920, 1200), samples=3),
            )
        )
    for strands, label in ((10_000, "10k"), (1_000_000, "1M")):
        if want(f"scaling {label}"):
            out.append((f"scaling {label} strands x 50 segments", build_scene(strands, 50, size, size), ref))
    return out


def compile_times() -> dict:
    """First GPU render (tiny scene: both blendings, shadows) in a fresh process: with an empty cache
    (every kernel compiled) and again with the cache it left (loaded)."""
    code = (
        "import sys, time; sys.path.insert(0, 'benchmarks'); sys.path.insert(0, '.');"
        "import bench_preview as b; from hairtool.preview.scene import PreviewSettings;"
        "s = b.build_scene(200, 10, 64, 64);"
        "from hairtool.preview.gpu import GpuRenderer; t = time.perf_counter(); g = GpuRenderer();"
        "g.render(s, PreviewSettings(samples=2, shadow_taps=16));"
        "g.render(s, PreviewSettings(samples=1, hair_opacity=0.5, blending='kbuffer'));"
        "print(time.perf_counter() - t)"
    )
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("uncached", "cached"):
            run = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=HERE.parent
            )
            if run.returncode:
                out[label] = f"failed: {run.stderr.strip().splitlines()[-1:]}"
            else:
                out[label] = float(run.stdout.strip().splitlines()[-1])
    return out


def compare_hair_kernels(gpu, scene, settings, kernels: list[str], repeat: int) -> dict:
    """Each hair raster kernel's medians (GPU ms per frame, per pass, per raster step) over ``repeat``
    frames, the kernels taking turns frame by frame (so drift and clocks hit them alike), and how their
    images agree with the first kernel's (the RGBA and depth bytes of the first frame of each; and
    whether each kernel's last frame repeats its first's bytes)."""
    from hairtool.kernels import cuda_raster as K

    saved = K.HAIR_KERNEL
    images, last, stats = {}, {}, {name: {"frames": [], "passes": [], "detail": []} for name in kernels}
    try:
        for name in kernels:  # warm-up: compile or cache load; the image compared
            K.HAIR_KERNEL = name
            fb = gpu.render(scene, settings)
            images[name] = (fb.rgba.copy(), fb.depth.copy(), dict(fb.counts))
        for _ in range(repeat):
            for name in kernels:
                K.HAIR_KERNEL = name
                fb = gpu.render(scene, settings)
                last[name] = fb.rgba.tobytes() + fb.depth.tobytes()
                stats[name]["frames"].append(gpu.last.gpu_ms)
                stats[name]["passes"].append(dict(gpu.last.passes))
                stats[name]["detail"].append(dict(gpu.last.detail))
    finally:
        K.HAIR_KERNEL = saved
    out = {}
    rgba0, depth0, counts0 = images[kernels[0]]
    for name in kernels:
        got = stats[name]
        rgba, depth, counts = images[name]
        out[name] = {
            "gpu_ms": statistics.median(got["frames"]),
            "gpu_ms_min": min(got["frames"]),
            "passes_ms": {k: statistics.median(p[k] for p in got["passes"]) for k in got["passes"][0]},
            "detail_ms": {k: statistics.median(p[k] for p in got["detail"]) for k in got["detail"][0]},
            "identical_to_" + kernels[0]: bool(
                rgba.tobytes() == rgba0.tobytes()
                and depth.tobytes() == depth0.tobytes()
                and counts == counts0
            ),
            "repeats_its_first_frame": last.get(name) == rgba.tobytes() + depth.tobytes(),
            "pixels_differing": int((rgba != rgba0).any(axis=-1).sum()),
            "max_abs_rgba": float(np.abs(rgba.astype(np.float64) - rgba0).max()),
        }
    return out


def row_stem(name: str) -> str:
    return name.split(":")[0].split("(")[0].strip().replace(" ", "_")


def write_cpu_images(args) -> None:
    """The CPU renderer's image of every row, saved as <row>.npz (float16 linear RGBA), for a GPU
    machine to compare with (``--cpu-images``) without compiling the CPU kernels there."""
    from hairtool.preview.render import render

    folder = Path(args.write_cpu_images)
    folder.mkdir(parents=True, exist_ok=True)
    for name, scene, settings in scenes(args):
        t = time.perf_counter()
        fb = render(scene, settings)
        np.savez_compressed(folder / f"{row_stem(name)}.npz", rgba=fb.rgba.astype(np.float16))
        print(f"{name}: {time.perf_counter() - t:.2f} s", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--hairs", type=int, default=100_000)
    parser.add_argument("--segments", type=int, default=50)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--cpu-repeat", type=int, default=3)
    parser.add_argument(
        "--no-cpu", action="store_true", help="skip the CPU renderer (no ratio, no agreement)"
    )
    parser.add_argument("--only", default="", help="comma-separated parts of row names to run")
    parser.add_argument("--compile", action="store_true", help="also time the first call in fresh processes")
    parser.add_argument(
        "--compile-only", action="store_true", help="only time the first call in fresh processes"
    )
    parser.add_argument("--save", default="", help="folder for the CPU and GPU images (.npz, float16)")
    parser.add_argument(
        "--cpu-images",
        default="",
        help="folder of CPU images (<row>.npz, float16 'rgba') to compare with instead of rendering on the CPU",
    )
    parser.add_argument(
        "--write-cpu-images", default="", help="render the rows on the CPU only and save them here"
    )
    parser.add_argument(
        "--hair-kernels",
        default="",
        help="comma-separated hair raster kernels to time against each other on every row "
        "(segment: hair_kernel, balanced: hair_balanced_kernel), images compared byte for byte",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    hair_kernels = [k.strip() for k in args.hair_kernels.split(",") if k.strip()]
    if args.write_cpu_images:
        write_cpu_images(args)
        return
    if args.compile_only:
        print(json.dumps({"first_call_s": compile_times()}))
        return

    from numba import get_num_threads

    from hairtool.preview.gpu import GpuRenderer, cuda_status
    from hairtool.preview.render import render

    ok, device = cuda_status()
    if not ok:
        sys.exit(f"bench_preview_gpu: {device}")
    started = time.strftime("%Y-%m-%d %H:%M")
    t0 = time.perf_counter()
    rows = scenes(args)
    build = time.perf_counter() - t0
    results = []
    gpu = GpuRenderer()
    for name, scene, settings in rows:
        t = time.perf_counter()
        fb_gpu = gpu.render(scene, settings)  # warm-up: compile or cache load, uploads
        first = time.perf_counter() - t
        frames, walls, passes, detail = [], [], [], []
        for _ in range(args.repeat):
            fb_gpu = gpu.render(scene, settings)
            frames.append(gpu.last.gpu_ms)
            walls.append(gpu.last.wall)
            passes.append(dict(gpu.last.passes))
            detail.append(dict(gpu.last.detail))
        gpu_ms = statistics.median(frames)
        row = {
            "name": name,
            "segments": scene.hair.num_segments,
            "resolution": list(scene.resolution),
            "samples": settings.samples,
            "gpu_ms": gpu_ms,
            "gpu_ms_min": min(frames),
            "fps_gpu": 1000.0 / gpu_ms if gpu_ms > 0 else None,
            "wall_ms": 1000.0 * statistics.median(walls),
            "first_s": first,
            "passes_ms": {k: statistics.median(p[k] for p in passes) for k in passes[0]},
            "detail_ms": {k: statistics.median(p[k] for p in detail) for k in detail[0]},
            "counts": fb_gpu.counts,
        }
        if hair_kernels:
            row["hair_kernels"] = compare_hair_kernels(gpu, scene, settings, hair_kernels, args.repeat)
        stored = Path(args.cpu_images) / f"{row_stem(name)}.npz" if args.cpu_images else None
        if stored is not None and stored.exists():
            cpu_rgba = np.load(stored)["rgba"].astype(np.float32)
            row["agreement"] = agreement(cpu_rgba, fb_gpu.rgba.astype(np.float16).astype(np.float32))
            row["agreement"]["against"] = f"{stored.name} (the CPU renderer's image, float16, made elsewhere)"
            if args.save and name.startswith("reference opaque"):
                save_pngs(Path(args.save), "reference_opaque", cpu_rgba, fb_gpu.rgba, settings)
        elif not args.no_cpu:
            render(scene, settings)  # warm-up (numba cache load or compile)
            cpu_times = []
            for _ in range(args.cpu_repeat if scene.hair.num_segments <= 10_000_000 else 1):
                t = time.perf_counter()
                fb_cpu = render(scene, settings)
                cpu_times.append(time.perf_counter() - t)
            row["cpu_s"] = statistics.median(cpu_times)
            row["cpu_passes_s"] = dict(fb_cpu.timings)
            row["ratio_gpu_time"] = row["cpu_s"] * 1000.0 / gpu_ms if gpu_ms > 0 else None
            row["ratio_wall"] = row["cpu_s"] * 1000.0 / row["wall_ms"]
            row["agreement"] = agreement(fb_cpu.rgba, fb_gpu.rgba)
            row["depth_mask_differs"] = float((np.isfinite(fb_cpu.depth) != np.isfinite(fb_gpu.depth)).mean())
            if args.save and name.startswith("reference opaque"):
                save_pngs(Path(args.save), "reference_opaque", fb_cpu.rgba, fb_gpu.rgba, settings)
        results.append(row)
        print(json.dumps({"row": row}, default=str), flush=True)
    report = {
        "started": started,
        "device": device,
        "host": f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, {get_num_threads()} numba threads",
        "scene_build_s": build,
        "results": results,
    }
    if args.compile:
        report["first_call_s"] = compile_times()
    if args.json:
        print(json.dumps(report))
        return
    print(
        f"\nStarted {started} on {device}; host {report['host']}; GPU times are medians of {args.repeat} warm frames\n"
    )
    print(
        "| scene | segments | GPU ms/frame | GPU fps | wall ms/frame | CPU s | CPU / GPU time | mean abs diff (8-bit, RGBA) | alpha within 1/255 |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |")
    for r in results:
        agree = r.get("agreement", {})
        mean = "/".join(f"{v:.3f}" for v in agree.get("mean_abs_255", [])) or "-"
        within = f"{100 * agree['alpha_within_1_255']:.3f} %" if agree else "-"
        cpu = f"{r['cpu_s']:.2f}" if "cpu_s" in r else "-"
        ratio = f"{r['ratio_gpu_time']:.0f}x" if r.get("ratio_gpu_time") else "-"
        print(
            f"| {r['name']} | {r['segments']} | {r['gpu_ms']:.3f} | {r['fps_gpu'] or 0:.0f} | {r['wall_ms']:.2f} "
            f"| {cpu} | {ratio} | {mean} | {within} |"
        )
    print("\nPer pass (GPU ms, medians):\n")
    for r in results:
        passes = ", ".join(f"{k} {v:.3f}" for k, v in r["passes_ms"].items())
        sub = ", ".join(f"{k} {v:.3f}" for k, v in r["detail_ms"].items())
        print(f"- {r['name']}: {passes} ({sub})")
    if hair_kernels:
        print(f"\nHair raster kernels (GPU ms, medians of {args.repeat} frames each, taking turns):\n")
        print(
            "| scene | kernel | GPU ms/frame | raster | hair steps | same image as " + hair_kernels[0] + " |"
        )
        print("| --- | --- | ---: | ---: | --- | --- |")
        for r in results:
            for name, k in r["hair_kernels"].items():
                steps = ", ".join(
                    f"{s} {v:.3f}" for s, v in k["detail_ms"].items() if s.startswith("raster.hair")
                )
                same = k["identical_to_" + hair_kernels[0]]
                same = "yes" if same else f"no ({k['pixels_differing']} pixels, max {k['max_abs_rgba']:.3g})"
                same += "" if k["repeats_its_first_frame"] else " (its frames differ from one another)"
                print(
                    f"| {r['name']} | {name} | {k['gpu_ms']:.3f} | {k['passes_ms'].get('raster', float('nan')):.3f} "
                    f"| {steps} | {same} |"
                )
    if "first_call_s" in report:
        print(f"\nFirst call in a fresh process (tiny scene, both blendings): {report['first_call_s']}")


if __name__ == "__main__":
    main()
