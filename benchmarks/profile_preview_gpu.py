"""One warm GPU render of a preview scene, for a profiler; prints each CUDA kernel's registers and
local memory per thread (the first things that limit occupancy).

    python benchmarks/profile_preview_gpu.py                       # reference opaque
    python benchmarks/profile_preview_gpu.py --opacity 0.6          # reference translucent
    python benchmarks/profile_preview_gpu.py --hair-kernel segment  # the one-thread-per-segment kernel
    ncu --kernel-name-base mangled --kernel-name regex:hair_kernel --launch-skip 1 --launch-count 1 ... --renders 2 \\
        --section SpeedOfLight --section Occupancy --section WarpStateStats \\
        python benchmarks/profile_preview_gpu.py --hair-kernel segment
    (the load-balanced kernel, the default: --kernel-name regex:hair_balanced_kernel)

(The first render compiles or loads the kernels; the profiler's --launch-skip 1 skips its launches.)
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--hairs", type=int, default=100_000)
    parser.add_argument("--segments", type=int, default=50)
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--opacity", type=float, default=None)
    parser.add_argument("--renders", type=int, default=11)
    parser.add_argument(
        "--hair-kernel",
        choices=("balanced", "segment"),
        default=None,
        help="cuda_raster.HAIR_KERNEL (default: its default, balanced)",
    )
    parser.add_argument("--blending", default=None, help="PreviewSettings.blending (default: analytic)")
    args = parser.parse_args()

    from bench_preview import build_scene

    from hairtool.kernels import cuda_raster
    from hairtool.preview.gpu import GpuRenderer
    from hairtool.preview.scene import PreviewSettings

    if args.hair_kernel:
        cuda_raster.HAIR_KERNEL = args.hair_kernel
    scene = build_scene(args.hairs, args.segments, args.size, args.size, opacity=args.opacity)
    settings = PreviewSettings(resolution=(args.size, args.size))
    if args.blending:
        settings = replace(settings, blending=args.blending)
    gpu = GpuRenderer()
    gpu.render(scene, settings)  # compile or load, upload
    frames, passes = [], []
    for _ in range(max(1, args.renders - 1)):
        gpu.render(scene, settings)
        frames.append(gpu.last.gpu_ms)
        passes.append(dict(gpu.last.passes) | dict(gpu.last.detail))
    med = {key: statistics.median(p[key] for p in passes) for key in passes[0]}
    print(
        f"GPU ms {statistics.median(frames):.3f} (median of {len(frames)}): "
        + ", ".join(f"{k} {v:.3f}" for k, v in med.items())
    )
    k = gpu.k
    for name in sorted(dir(k)):
        kern = getattr(k, name)
        if not name.endswith("_kernel") or not hasattr(kern, "overloads"):
            continue
        for over in kern.overloads.values():
            print(
                f"{name}: {over.regs_per_thread} registers, {over.local_mem_per_thread} B local, "
                f"{over.shared_mem_per_block} B shared, max {over.max_threads_per_block} threads/block"
            )


if __name__ == "__main__":
    main()
