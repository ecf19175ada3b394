"""Compile every GPU kernel (the preview's and the animated preview's) for a real GPU, with no GPU present.

numba's CUDA simulator (what CI runs) executes the kernels as Python: it never types them, so a
kernel that numba-cuda cannot compile passes every simulator test. This check closes that gap on
any machine with numba-cuda and NVVM (``pip install 'numba-cuda[cu13]'``, or a CUDA toolkit with
``CUDA_HOME`` set), no GPU or driver needed:

1. a child process renders small scenes through every path (opaque and translucent, 1 to 3
   samples, AOVs, 1 and 16 PCF taps, and an animation's frames made on the device) under the
   simulator and records the argument types of every kernel launch;
2. this process compiles each kernel with those types to PTX for compute capability 9.0 (H100,
   H200) with the real numba-cuda: typing, lowering and NVVM's optimisation, as on a GPU (only
   ptxas, run by the driver when a kernel loads, is left).

    python tests/check_cuda_compile.py            # a line per kernel; exit 1 if any fails
    python tests/check_cuda_compile.py --cc 8.0

``tests/test_preview_gpu.py::test_every_kernel_compiles_for_a_real_gpu`` runs it where numba-cuda
and NVVM are installed (it skips elsewhere, CI included).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pickle
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def record(path: str) -> None:
    """Under the simulator: run every render path on tiny scenes, pickle {(module, kernel): {types}}."""
    warnings.filterwarnings("ignore")
    from numba.core import config

    config.ENABLE_CUDASIM = 1
    sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT)]
    import numba
    from numba.cuda.simulator import kernel as fake

    seen: dict[tuple[str, str], set] = {}
    launch = fake.FakeCUDAKernel.__call__

    def recording(self, *args):
        if not self._device:  # device functions are compiled as part of their kernels
            types = tuple(numba.typeof(a.copy_to_host() if hasattr(a, "copy_to_host") else a) for a in args)
            seen.setdefault((self.fn.__module__, self.fn.__name__), set()).add(types)
        return launch(self, *args)

    fake.FakeCUDAKernel.__call__ = recording
    import bench_preview

    from hairtool.preview.gpu import GpuRenderer
    from hairtool.preview.scene import PreviewSettings

    gpu = GpuRenderer()
    opaque = bench_preview.build_scene(10, 3, 16, 12)
    translucent = bench_preview.build_scene(10, 3, 16, 12, opacity=0.5)
    small = {"resolution": (16, 12), "shadow_resolution": 16}
    for scene, settings in (
        (opaque, PreviewSettings(**small, samples=2)),
        (translucent, PreviewSettings(**small, samples=1)),
        (opaque, PreviewSettings(**small, samples=1, aovs=("depth", "shadow"))),
        (translucent, PreviewSettings(**small, samples=3, aovs=("depth", "shadow"), shadow_taps=1)),
    ):
        gpu.render(scene, settings)
    from hairtool.kernels import cuda_raster

    cuda_raster.HAIR_KERNEL = "segment"  # the one-thread-per-segment hair kernel too (kept to compare)
    gpu.render(translucent, PreviewSettings(**small, samples=1))
    cuda_raster.HAIR_KERNEL = "balanced"
    frames_on_the_gpu()
    with open(path, "wb") as f:
        pickle.dump(seen, f)


def frames_on_the_gpu() -> None:
    """An animation's frames with the children made on the device (hairtool.preview.gpu_frames):
    a small head turn's bake, two frames, its meshes hidden (the simulator is slow on them)."""
    from _common import meshes_hidden  # (benchmarks/ is on sys.path)

    from hairtool import api
    from tests.conftest import sample_module

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_sample = sample_module()
        make_sample.main(
            [
                "-o",
                str(tmp / "rest.usda"),
                "--guides",
                "20",
                "--animated",
                str(tmp / "turn.usda"),
                "--frames",
                "4",
            ]
        )
        levels = [{"fraction": 1.0, "distance": 0.0}, {"fraction": 0.5, "distance": 1e6}]
        api.bake(
            tmp / "rest.usda",
            tmp / "baked.usdc",
            overrides={"children.count": 12, "output.points_per_child": 5, "lod": levels},
        )
        scene = meshes_hidden(tmp / "baked.usdc", tmp / "scene.usda")
        posed = meshes_hidden(tmp / "turn.usda", tmp / "posed.usda")
        settings = {"resolution": (16, 12), "samples": 1, "shadow_resolution": 16, "samples_per_span": 2}
        api.preview_frames(scene, tmp / "f.#.png", [1, 2], guides=posed, settings=settings, device="cuda")
        # a frame between two LOD levels (continuous LOD: the level's widths scaled per strand)
        from hairtool.preview.gpu import default_renderer
        from hairtool.preview.gpu_frames import GpuFrames
        from hairtool.preview.render import make_interpolator
        from hairtool.preview.scene import PreviewSettings
        from hairtool.usd.scene_io import read_scene

        (b,) = read_scene(tmp / "baked.usdc", hair="/Groom/hairtool/bake")[2]["baked"]
        GpuFrames(default_renderer()).hair(
            b, make_interpolator(b), 0.5, b.guide_points, PreviewSettings(samples_per_span=2)
        )


def compile_all(path: str, cc: tuple[int, int]) -> int:
    """Compile every recorded kernel signature to PTX for ``cc``; print a line each; the failures."""
    sys.path.insert(0, str(ROOT))
    from hairtool.kernels.cuda_shared import import_cuda

    cuda = import_cuda()
    import numba.cuda.dispatcher as dispatcher

    class _Device:  # device functions ask the current device for its compute capability
        compute_capability = cc

    dispatcher.get_current_device = lambda: _Device()
    with open(path, "rb") as f:
        seen = pickle.load(f)
    failures = 0
    for (module, name), signatures in sorted(seen.items()):
        kernel = getattr(importlib.import_module(module), name)
        for types in signatures:
            start = time.perf_counter()
            try:
                ptx, _ = cuda.compile_ptx(kernel.py_func, types, cc=cc)
            except Exception as exc:
                failures += 1
                print(f"FAIL {name}: {type(exc).__name__}: {exc}")
                continue
            print(f"ok   {name}: {time.perf_counter() - start:.1f} s, {len(ptx) // 1024} KiB of PTX")
    print(f"{sum(map(len, seen.values()))} kernel signatures, {failures} failed (compute capability {cc})")
    return failures


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cc", default="9.0", help="compute capability (default 9.0: H100, H200)")
    parser.add_argument("--record", help=argparse.SUPPRESS)  # the child's step 1
    args = parser.parse_args()
    if args.record:
        record(args.record)
        return
    cc = tuple(int(v) for v in args.cc.split("."))
    with tempfile.TemporaryDirectory() as tmp:
        sigs = os.path.join(tmp, "signatures.pkl")
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
        subprocess.run([sys.executable, __file__, "--record", sigs], check=True, env=env, cwd=ROOT)
        sys.exit(1 if compile_all(sigs, cc) else 0)


if __name__ == "__main__":
    main()
