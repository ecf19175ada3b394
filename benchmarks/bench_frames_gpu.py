"""Benchmark of the animated preview on the GPU (issue 20); prints Markdown tables (``--json``: one
JSON object).

- **interpolation kernel**: 100k children x 16 points from 200 guides (the sample groom, every mode
  on), ``cuda_geometry.interpolate_kernel``, CUDA events, median of ``--repeat``: points/s;
- **tessellation kernel**: 100k curves x 16 control points (uniform B-splines), 4 samples per span,
  with rotation-minimizing frames (and without), ``cuda_geometry.tessellate_kernel`` (``tessellate_points_kernel``): vertices/s;
- **head turn**: the sample's head-turn animation (``--frames`` frames at 24 fps), baked with
  ``--children`` children, ``preview --frames`` at ``--size``^2 with the key light's shadow map, on
  the GPU (the children interpolated and tessellated on the device): frames/s of the frame loop
  without the image encoding (``fps.render``: hair + render per frame, from the report's per-frame
  times) and end to end with PNG encoding in the background pool (``fps.end_to_end``); plus the
  first frames on the CPU renderer for the ratio (``--cpu-frames``; 0: none);
- **where a frame's wall time goes** on the GPU (``breakdown_ms``, medians over the frames after the
  first): the hair (the guides' shapes on the CPU, their upload, the kernels queued, the wait for
  the box), the render's host set-up (views, lights, triangles, uploads), its launches, its GPU time
  (CUDA events, first to last pass) and the GPU's PNG encoding and read-back, the wait for the GPU
  and the copy out of the page-locked buffer, and the whole loop per frame (``loop``: read + hair +
  render + queueing the write; the read-back of frame N overlaps the reading and the hair of N + 1).

    python benchmarks/bench_frames_gpu.py                       # every row (needs a CUDA GPU)
    python benchmarks/bench_frames_gpu.py --frames 48 --cpu-frames 2
    NUMBA_ENABLE_CUDASIM=1 python benchmarks/bench_frames_gpu.py --only head --frames 3 --children 12 \
        --guides 20 --size 16 --samples 1 --shadow-resolution 16 --cpu-frames 1 --hide-meshes
                                                   # the simulator (about a minute): runs, no timings
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]


def _event(cuda):
    try:
        return cuda.event(timing=True)
    except TypeError:  # numba's CUDA simulator
        return cuda.event()


def _events_ms(cuda, launch, repeat: int) -> float:
    launch()  # compile / load, warm
    cuda.synchronize()
    times = []
    for _ in range(repeat):
        a, b = _event(cuda), _event(cuda)
        a.record()
        launch()
        b.record()
        b.synchronize()
        times.append(a.elapsed_time(b))
    return max(statistics.median(times), 1e-6)  # the simulator says 0


def interpolation_row(repeat: int, children: int) -> dict:
    from _common import sample_module

    from hairtool.bake import bake
    from hairtool.interpolate import Interpolator
    from hairtool.kernels import cuda_geometry as K
    from hairtool.recipe import load_recipe, recipe_to_dict

    cuda = K.cuda
    groom = sample_module().build_sample_groom(num_guides=200)
    recipe = load_recipe(None, {"children.count": children})
    b = bake(groom, recipe)
    interp = Interpolator(b, groom.guides, recipe_to_dict(recipe), groom.meters_per_unit)
    args, _ = interp.kernel_inputs(None, num_samples=16)
    dev = [cuda.to_device(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a for a in args]
    n = b.num_children
    out_p = cuda.device_array((n, 16, 3), np.float32)
    out_w = cuda.device_array((n, 16), np.float32)
    threads = 256

    def launch():
        K.interpolate_kernel[-(-n * 16 // threads), threads](*dev, out_p, out_w)

    ms = _events_ms(cuda, launch, repeat)
    want, _ = interp(None, num_samples=16)
    err = float(np.abs(out_p.copy_to_host() - want).max() / np.ptp(want))
    return {"name": f"interpolation: {n} children x 16 points, 200 guides", "ms": ms, "points": n * 16,
            "G_points_per_s": n * 16 / ms / 1e6, "max_diff_vs_cpu_over_size": err}  # fmt: skip


def tessellation_rows(repeat: int, curves: int) -> list[dict]:
    from hairtool import geometry
    from hairtool.curves import Basis, Curves
    from hairtool.kernels import cuda_geometry as K
    from hairtool.kernels import tessellate as T

    cuda = K.cuda
    rng = np.random.default_rng(1)
    c, p, k = curves, 16, 4
    steps = rng.normal(size=(c, p, 3)).astype(np.float32) * 0.2
    steps[:, :, 1] -= 1.0
    pts = np.cumsum(steps, axis=1).reshape(-1, 3) + np.repeat(
        rng.normal(size=(c, 3)).astype(np.float32), p, axis=0
    )
    counts = np.full(c, p, np.int64)
    offsets = np.arange(c + 1, dtype=np.int64) * p
    basis = np.full(c, Basis.BSPLINE, np.int8)
    out_counts = np.empty(c, np.int64)
    T.sample_counts_kernel(counts, basis, True, False, k, out_counts)
    out_offsets = np.zeros(c + 1, np.int64)
    np.cumsum(out_counts, out=out_offsets[1:])
    total = int(out_offsets[-1])
    dt = np.dtype(np.float32)
    w, dw = geometry.basis_tables(k, dt)
    zeros = cuda.to_device(np.zeros((c, 3), dt))
    fallback = cuda.to_device(np.tile(np.asarray(geometry.DEFAULT_FALLBACK_TANGENT, dt), (c, 1)))
    common = [cuda.to_device(pts), cuda.to_device(offsets), cuda.to_device(basis), cuda.to_device(out_offsets),
              cuda.to_device(np.ascontiguousarray(w)), cuda.to_device(np.ascontiguousarray(dw)), k, True, False,
              fallback, zeros, zeros, cuda.to_device(geometry._consts(dt))]  # fmt: skip
    outs = [cuda.device_array((total, 3), dt) for _ in range(4)]
    cpu = geometry.tessellate(Curves(points=pts, counts=counts.astype(np.int32), basis=basis), k, frames=True)
    rows = []
    for frames in (True, False):

        def launch(frames=frames, threads=128):
            kernel = K.tessellate_kernel if frames else K.tessellate_points_kernel
            kernel[-(-c // threads), threads](*common, *(outs if frames else outs[:2]))

        ms = _events_ms(cuda, launch, repeat)
        got = outs[0].copy_to_host()
        rows.append({"name": f"tessellation: {c} curves x 16 control points, 4 samples per span, "
                             f"{'with' if frames else 'without'} frames", "ms": ms, "vertices": total,
                     "G_vertices_per_s": total / ms / 1e6,
                     "max_diff_vs_cpu": float(np.abs(got - cpu.points).max())})  # fmt: skip
    return rows


def breakdown(frames: list[dict]) -> dict:
    """Medians (ms) of where each frame's wall time went on the GPU path, from the report's per-frame
    ``seconds`` and ``gpu`` entries (``preview_frames``; docs/preview.md)."""

    def med(get) -> float:
        return round(statistics.median(get(f) for f in frames), 4)

    def host(f, name):
        return f["gpu"]["render"]["host_ms"].get(name, 0.0)

    passes = lambda f: sum(f["gpu"]["render"]["passes_ms"].values())  # noqa: E731
    launches = lambda f: sum(host(f, n) for n in f["gpu"]["render"]["passes_ms"])  # noqa: E731
    return {
        "read": med(lambda f: 1000 * f["seconds"]["read"]),
        "hair.pose_cpu": med(lambda f: f["gpu"]["hair_ms"]["pose_cpu"]),
        "hair.wait_previous": med(lambda f: f["gpu"]["hair_ms"]["wait_previous"]),
        "hair.upload": med(lambda f: f["gpu"]["hair_ms"]["upload"]),
        "hair.launch": med(lambda f: f["gpu"]["hair_ms"]["launch"]),
        "hair.wait": med(lambda f: f["gpu"]["hair_ms"]["wait"]),
        "hair": med(lambda f: 1000 * (f["seconds"]["interpolate"] + f["seconds"]["tessellate"])),
        "render.setup": med(lambda f: host(f, "setup") + host(f, "upload_hair")),
        "render.launch": med(launches),
        "render.readback_queue": med(lambda f: host(f, "readback_queue") - host(f, "finish_previous")),
        "render.finish_previous": med(lambda f: host(f, "finish_previous")),
        "render.gpu": med(lambda f: f["gpu"]["render"]["gpu_ms"]),
        "render.gpu_passes_sum": med(passes),
        "render.png_gpu": med(lambda f: f["gpu"]["render"]["detail_ms"].get("png", 0.0)),
        "render.readback_gpu": med(lambda f: f["gpu"]["render"]["detail_ms"].get("readback", 0.0)),
        "render.wait": med(lambda f: host(f, "wait")),
        "render.copy_out": med(lambda f: host(f, "readback")),
        "render": med(lambda f: 1000 * f["seconds"]["render"]),
        "queue_write": med(lambda f: 1000 * f["seconds"]["queue_write"]),
        "loop": med(lambda f: 1000 * sum(f["seconds"].values())),
    }


def head_turn_rows(args) -> dict:
    from hairtool import api

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        from _common import meshes_hidden, sample_module

        make = sample_module()
        make.main(
            ["-o", str(tmp / "rest.usda"), "--animated", str(tmp / "turn.usda"), "--frames", str(args.frames),
             "--guides", str(args.guides)]
        )  # fmt: skip
        t = time.perf_counter()
        api.bake(tmp / "rest.usda", tmp / "baked.usdc", overrides={"children.count": args.children})
        out["bake_s"] = time.perf_counter() - t
        scene, posed = tmp / "baked.usdc", tmp / "turn.usda"
        if args.hide_meshes:  # (the simulator runs a Python thread per sample of every triangle)
            scene, posed = (
                meshes_hidden(scene, tmp / "scene.usda"),
                meshes_hidden(posed, tmp / "posed.usda"),
            )
        settings = {"resolution": (args.size, args.size)}
        if args.shadow_resolution:
            settings["shadow_resolution"] = args.shadow_resolution
        if args.samples:
            settings["samples"] = args.samples
        frames = list(range(1, args.frames + 1))
        runs = [("cuda", frames)]
        if args.cpu_frames:
            runs.append(("cpu", frames[: args.cpu_frames]))
        for device, wanted in runs:
            t = time.perf_counter()
            report = api.preview_frames(scene, tmp / f"{device}.####.png", wanted, guides=posed,
                                        settings=settings, device=device)  # fmt: skip
            wall = time.perf_counter() - t
            per = report["frames"]
            steady = per[1:] if len(per) > 1 else per
            loop = [
                f["seconds"]["interpolate"] + f["seconds"]["tessellate"] + f["seconds"]["render"]
                for f in steady
            ]
            out[device] = {
                "frames": len(per),
                "device": report["device"],
                "first_frame_s": sum(per[0]["seconds"].values()),
                "hair_and_render_ms_median": 1000 * statistics.median(loop),
                "fps_hair_and_render": 1.0 / statistics.median(loop),
                "render_ms_median": 1000 * statistics.median(f["seconds"]["render"] for f in steady),
                "hair_ms_median": 1000 * statistics.median(f["seconds"]["interpolate"] + f["seconds"]["tessellate"] for f in steady),
                "fps_report": report["fps"],
                "wall_s": wall,
                "strands": per[-1]["counts"].get("strands"),
                "segments": per[-1]["counts"].get("segments"),
                "loop_ms_median": 1000 * statistics.median(sum(f["seconds"].values()) for f in steady),
            }  # fmt: skip
            out[device]["fps_loop"] = 1000.0 / out[device]["loop_ms_median"]
            if all("gpu" in f for f in steady):
                out[device]["breakdown_ms"] = breakdown(steady)
        if args.cpu_frames:
            from hairtool.image import read_image

            diffs = []
            for f in range(1, args.cpu_frames + 1):
                a = read_image(tmp / f"cpu.{f:04d}.png").astype(np.float64)
                b = read_image(tmp / f"cuda.{f:04d}.png").astype(np.float64)
                diffs.append({"frame": f, "mean_abs_255": float(np.abs(a - b).mean() * 255),
                              "within_1_255": float((np.abs(a - b) <= 1.5 / 255).mean())})  # fmt: skip
            out["agreement_png"] = diffs
        if args.keep:  # the first and last frames, to compare with a CPU run elsewhere
            import shutil

            keep = Path(args.keep)
            keep.mkdir(parents=True, exist_ok=True)
            for device, wanted in runs:
                for f in {wanted[0], wanted[-1]}:
                    shutil.copy(tmp / f"{device}.{f:04d}.png", keep / f"{device}.{f:04d}.png")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--frames", type=int, default=240)
    parser.add_argument("--children", type=int, default=100_000)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--curves", type=int, default=100_000, help="curves of the tessellation rows")
    parser.add_argument("--cpu-frames", type=int, default=2)
    parser.add_argument("--guides", type=int, default=300, help="guides of the sample groom (head turn)")
    parser.add_argument("--hide-meshes", action="store_true", help="head turn without its meshes (simulator)")
    parser.add_argument("--shadow-resolution", type=int, default=0, help="head turn (0: the default)")
    parser.add_argument("--samples", type=int, default=0, help="head turn, per pixel side (0: the default)")
    parser.add_argument("--only", default="", help="interpolation, tessellation, head")
    parser.add_argument("--keep", default="", help="copy the first and last frames of each run here")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from hairtool.preview.gpu import cuda_status

    ok, device = cuda_status()
    if not ok:
        sys.exit(f"bench_frames_gpu: {device}")
    report = {"started": time.strftime("%Y-%m-%d %H:%M"), "device": device, "host": f"{os.cpu_count()} CPUs"}
    want = [w.strip() for w in args.only.split(",") if w.strip()] or ["interpolation", "tessellation", "head"]
    if "interpolation" in want:
        report["interpolation"] = interpolation_row(args.repeat, args.children)
        print(json.dumps(report["interpolation"]), flush=True)
    if "tessellation" in want:
        report["tessellation"] = tessellation_rows(args.repeat, args.curves)
        print(json.dumps(report["tessellation"]), flush=True)
    if "head" in want:
        report["head_turn"] = head_turn_rows(args)
        print(json.dumps(report["head_turn"]), flush=True)
    if args.json:
        print(json.dumps(report))
        return
    print(f"\nStarted {report['started']} on {device}\n")
    if "interpolation" in report:
        r = report["interpolation"]
        print(
            f"- {r['name']}: {r['ms']:.3f} ms, {r['G_points_per_s']:.2f} G points/s (max diff vs CPU {r['max_diff_vs_cpu_over_size']:.1e} of the size)"
        )
    for r in report.get("tessellation", []):
        print(
            f"- {r['name']}: {r['ms']:.3f} ms, {r['G_vertices_per_s']:.2f} G vertices/s (max diff vs CPU {r['max_diff_vs_cpu']:.1e})"
        )
    for dev, r in report.get("head_turn", {}).items():
        if isinstance(r, dict):
            print(f"- head turn on {dev}: {r}")
    r = report.get("head_turn", {}).get("cuda", {})
    if "breakdown_ms" in r:
        print("\nWhere a frame's wall time goes (head turn on the GPU, median ms over frames 2..N):\n")
        print("| step | ms |\n|---|---|")
        for name, ms in r["breakdown_ms"].items():
            print(f"| {name} | {ms:.3f} |")


if __name__ == "__main__":
    main()
