"""GPU preview (issue 18): the CUDA kernels against the CPU renderer.

Without a GPU (CI) these run under numba's CUDA simulator (the kernels as Python, one thread at a
time) on tiny scenes (16 x 16 to 24 x 20 pixels, tens of segments, a few triangles); with
``HAIRTOOL_TEST_GPU=1`` the same tests run on a real GPU, and the full-size comparisons (marker
``gpu``) run too: ``HAIRTOOL_TEST_GPU=1 pytest -m gpu tests/test_preview_gpu.py``.

Tolerances: the device functions are compiled from the CPU kernels' own Python functions, so on the
simulator (Python float64, the CPU's operations) the images agree to float32 rounding (atol 1e-5)
and the visibility decisions are the same (every pixel's depth is bit-equal, the shadow maps are
bit-equal, the binning lists the same tile entries). On a GPU, NVVM contracts multiply-adds into
FMAs and libdevice's pow/sqrt differ from libm in the last bit: tiny scenes agree to 1e-4; full-size
images to a mean |difference| of at most 0.5/255 per channel with alpha within 1/255 at 99.9 % of
pixels (a sample whose ownership or coverage threshold sits within rounding of a boundary can flip).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import warnings
from dataclasses import replace

import numpy as np
import pytest

REAL_GPU = os.environ.get("HAIRTOOL_TEST_GPU") == "1"
if not REAL_GPU and "numba.cuda" not in sys.modules:
    from numba.core import config

    config.ENABLE_CUDASIM = 1  # this process only (no environment variable leaks to subprocesses)

from hairtool.preview import gpu as G  # noqa: E402
from hairtool.preview import render as R  # noqa: E402
from hairtool.preview.plan import plan_render  # noqa: E402
from hairtool.preview.scene import Light, Mesh, PreviewSettings  # noqa: E402
from tests.test_preview import QUIET, _twin_scene, make_hair, ortho_camera, persp_camera, quad, scene_of  # noqa: E402

USABLE, WHY = G.cuda_status()
pytestmark = pytest.mark.skipif(not USABLE, reason=f"CUDA preview not usable here: {WHY}")

#: The simulator runs the CPU's float64 operations; a GPU contracts FMAs (see the module docstring).
ATOL = 1e-4 if REAL_GPU else 1e-5


@pytest.fixture(scope="module")
def gpu():
    return G.GpuRenderer()


@pytest.fixture(autouse=True)
def _quiet_hash_overflow():
    # the simulator runs mix64's uint64 products in numpy scalars, which warn on the (wanted) wrap
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "overflow encountered", RuntimeWarning)
        yield


def _both(gpu, scene, settings, **kw):
    return R.render(scene, settings), gpu.render(scene, settings, **kw)


def _same_visibility(cpu, gpu_fb):
    np.testing.assert_array_equal(np.isfinite(cpu.depth), np.isfinite(gpu_fb.depth))
    np.testing.assert_allclose(cpu.depth, gpu_fb.depth, rtol=0 if not REAL_GPU else 1e-6)
    assert cpu.counts["tile_run_entries"] == gpu_fb.counts["tile_run_entries"]


# ------------------------------------------------------------------------------------------
# one source


def test_device_functions_are_compiled_from_the_cpu_helpers():
    """The GPU's scalar functions are the CPU kernels' own code objects, recompiled (no copies)."""
    from hairtool.kernels import cuda_raster as K
    from hairtool.kernels import raster_hair, shade, shadow

    def code(fn):
        return (getattr(fn, "py_func", None) or fn.fn).__code__

    shared = {
        "segment_screen": raster_hair.segment_screen,
        "coverage": raster_hair.coverage,
        "coverage_passes": raster_hair._coverage_passes,
        "thin_param": raster_hair.thin_param,
        "depth_key": raster_hair.depth_key,
        "segment_bounds": raster_hair.segment_bounds,
        "run_ok": raster_hair.run_ok,
        "triangle_sample": raster_hair.triangle_sample,
        "shade_hair_fragment": raster_hair.shade_hair_fragment,
        "shade_mesh_sample": raster_hair.shade_mesh_sample,
        "pcf_visibility": shadow.pcf_visibility,
        "hash_u01": shade.hash_u01,
        "shade_strand_vertices": shade.shade_strand_vertices,  # (shade_hair and the eye vector inside it)
    }
    for name, cpu in shared.items():
        assert code(getattr(K, name)) is cpu.py_func.__code__, name


# ------------------------------------------------------------------------------------------
# images: the CPU's, within rounding


@pytest.mark.parametrize(
    ("perspective", "blending", "opacity", "samples"),
    [
        (True, "alpha_to_coverage", 0.8, 2),
        (False, "alpha_to_coverage", 1.0, 1),
        (True, "kbuffer", 0.7, 1),
        (True, "analytic", 1.0, 2),
        (False, "analytic", 0.8, 1),
    ],
)
def test_gpu_matches_cpu_on_the_twin_scene(gpu, perspective, blending, opacity, samples):
    """Thin, wide and zero-width strands over a triangle: alpha to coverage, analytic coverage and
    the k-buffer."""
    scene = _twin_scene(perspective, opacity)
    settings = replace(QUIET, samples=samples, blending=blending, kbuffer_size=2)
    cpu, got = _both(gpu, scene, settings)
    assert cpu.rgba[..., 3].max() > 0.5
    np.testing.assert_allclose(got.rgba, cpu.rgba, atol=ATOL)
    _same_visibility(cpu, got)
    assert [name for name, _ in got.timings] == plan_render(scene, settings).names


def _shadow_scene(perspective):
    rng = np.random.default_rng(8)
    strands = [s0 + np.cumsum(rng.normal(0, 1.0, (6, 3)), axis=0) for s0 in rng.uniform(-6, 6, (10, 3))]
    hair = make_hair(strands, widths=0.3, colors=rng.uniform(0.2, 0.9, (10, 3)))
    camera = persp_camera(eye=(0, 0, 30), near=5.0) if perspective else ortho_camera(12, 10)
    sun = Light(kind="distant", direction=(0.0, -0.6, -0.8), shadow=True, intensity=1.0)
    bulb = Light(kind="sphere", position=(3.0, 8.0, 12.0), radius=0.5, shadow=True, intensity=200.0)
    return scene_of(hair, quad(z=-8.0), camera, (sun, bulb), resolution=(16, 16))


@pytest.mark.parametrize(
    ("perspective", "settings"),
    [
        (True, PreviewSettings(samples=2, shadow_resolution=32, shadow_taps=8, aovs=("depth", "shadow"))),
        (
            False,
            PreviewSettings(
                samples=1, shadow_resolution=32, shadow_eval="pixel", shadow_taps=4, aovs=("depth", "shadow")
            ),
        ),
    ],
)
def test_gpu_matches_cpu_with_shadows_jitter_meshes_and_aovs(gpu, perspective, settings):
    """Two shadow-casting lights (distant and sphere), per-vertex and per-pixel PCF, strand and pixel
    jitter, a mesh under the hair, the Z and shadow AOVs: the same pixels, the same shadow maps."""
    scene = _shadow_scene(perspective)
    cpu, got = _both(gpu, scene, settings, keep_shadow_maps=True)
    np.testing.assert_allclose(got.rgba, cpu.rgba, atol=ATOL)
    _same_visibility(cpu, got)
    np.testing.assert_allclose(got.aovs["shadow"], cpu.aovs["shadow"], atol=ATOL)
    np.testing.assert_array_equal(np.isinf(got.aovs["depth"]), np.isinf(cpu.aovs["depth"]))
    assert sorted(got.shadow_maps) == sorted(cpu.shadow_maps) == [0, 1]
    for i, smap in cpu.shadow_maps.items():  # the same texels, the same nearest depths
        if REAL_GPU:
            np.testing.assert_allclose(got.shadow_maps[i], smap, rtol=1e-6)
        else:
            np.testing.assert_array_equal(got.shadow_maps[i], smap)


def test_translucent_hair_with_absorption_and_a_mesh(gpu):
    """The k-buffer (k = 2, so the tail holds most fragments) with absorption-weighted PCF."""
    scene = _shadow_scene(False)
    scene = replace(scene, hair=replace(scene.hair, opacity=np.full_like(scene.hair.opacity, 0.6)))
    settings = PreviewSettings(samples=1, shadow_resolution=32, kbuffer_size=2)
    plan = plan_render(scene, settings)
    assert plan.blending == "kbuffer" and plan.absorption > 0
    cpu, got = _both(gpu, scene, settings)
    np.testing.assert_allclose(got.rgba, cpu.rgba, atol=ATOL)
    _same_visibility(cpu, got)


def test_empty_scene_and_mesh_only(gpu):
    empty = scene_of(resolution=(8, 6))
    cpu, got = _both(gpu, empty, QUIET)
    assert not got.rgba.any() and np.isinf(got.depth).all()
    only_mesh = scene_of(
        None, quad(z=-1.0), ortho_camera(12, 10), (Light(kind="distant", direction=(0, 0, -1.0)),), (8, 6)
    )
    cpu, got = _both(gpu, only_mesh, replace(QUIET, shadow_resolution=16))
    np.testing.assert_allclose(got.rgba, cpu.rgba, atol=ATOL)


# ------------------------------------------------------------------------------------------
# the renderer object


def test_buffers_and_hair_are_kept_across_renders(gpu):
    scene = _twin_scene(True, 1.0)
    settings = replace(QUIET, samples=1)
    first = gpu.render(scene, settings)
    vbuf, points = gpu.buffer("raster.vbuf", (20, 24), np.uint64), gpu.hair_arrays(scene.hair)["points"]
    second = gpu.render(scene, settings)
    assert gpu.buffer("raster.vbuf", (20, 24), np.uint64) is vbuf
    assert gpu.hair_arrays(scene.hair)["points"] is points
    np.testing.assert_array_equal(first.rgba, second.rgba)
    assert {name for name, _ in gpu.last.passes} == set(plan_render(scene, settings).names)


def test_png_codes_made_on_the_gpu(gpu):
    """``render(png=True)``: the PNG's 8-bit codes of the image over the background, made on the GPU
    and read back alone (no float RGBA, no depth): the host's encoding of the float image
    (``png_codes(over(background))``; on a GPU a multiply-add may fuse: within one code)."""
    from hairtool.image import png_codes

    scene = _shadow_scene(True)
    settings = PreviewSettings(samples=2, shadow_resolution=32, background=(0.3, 0.1, 0.6))
    float_fb = gpu.render(scene, settings)
    got = gpu.render(scene, settings, png=True)
    assert got.rgba is None and got.depth is None and got.png.dtype == np.uint8
    want = png_codes(float_fb.over(settings.background))
    assert got.png.shape == want.shape == (16, 16, 3)
    d = np.abs(got.png.astype(int) - want)
    assert d.max() <= (1 if REAL_GPU else 0), d.max()
    assert len(np.unique(want)) > 10  # (a picture, not a flat colour)
    assert [name for name, _ in got.timings] == plan_render(scene, settings).names
    assert [name for name, _ in gpu.last.detail][-2:] == ["png", "readback"]


def test_queued_renders_keep_their_images(gpu):
    """``render(wait=False)`` returns at once; a second render (whose read-back refills the same
    page-locked buffers) first finishes the one before: both images are the ones rendered alone."""
    a, b = _shadow_scene(True), _shadow_scene(False)
    settings = PreviewSettings(samples=1, shadow_resolution=32, aovs=("depth",))
    alone = [gpu.render(a, settings), gpu.render(b, settings)]
    first = gpu.render(a, settings, wait=False)
    second = gpu.render(b, settings, wait=False)
    assert first.ready and not second.ready
    for want, got in zip(alone, (first.result(), second.result()), strict=True):
        np.testing.assert_array_equal(got.rgba, want.rgba)
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_array_equal(got.aovs["depth"], want.aovs["depth"])
        assert got.counts == want.counts
    assert second.result() is second.result() and gpu.last.host["wait"] >= 0


# ------------------------------------------------------------------------------------------
# --device


def test_choose_device(monkeypatch):
    from hairtool.errors import UsageError

    assert G.choose_device("cpu") == ("cpu", "asked for")
    monkeypatch.setattr(G, "_status", (False, "numba-cuda is not installed (pip install 'hairtool[cuda]')"))
    device, why = G.choose_device("auto")
    assert device == "cpu" and "numba-cuda is not installed" in why and "CPU" in why
    with pytest.raises(UsageError, match="--device cuda: numba-cuda is not installed") as err:
        G.choose_device("cuda")
    assert err.value.exit_code == 2
    with pytest.raises(UsageError, match="--device gpu"):
        G.choose_device("gpu")
    monkeypatch.setattr(G, "_status", (True, "numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1)"))
    if G._simulated():  # auto never takes the simulator; --device cuda does
        assert G.choose_device("auto")[0] == "cpu"
        assert G.choose_device("cuda")[0] == "cuda"


def test_cli_device_flag(cli, tmp_path, monkeypatch):
    """``--device cuda`` renders the CPU's image (the report says which ran); without a usable GPU it
    is exit 2 naming why, and ``auto`` falls back to the CPU and says so in --json."""
    import json

    from hairtool.image import read_image
    from tests.test_preview import _author_scene

    stage = _author_scene(tmp_path / "scene.usda")
    args = ["--resolution", "16x12", "--samples", "1", "--set", "shadow_resolution=32", "--json"]
    reports = {}
    for device in ("cpu", "cuda"):
        r = cli("preview", stage, "-o", tmp_path / f"{device}.exr", *args, "--device", device)
        assert r.exit_code == 0, r.output
        reports[device] = json.loads(r.stdout)
        assert reports[device]["device"]["ran"] == device
    assert [p["name"] for p in reports["cuda"]["passes"]] == [p["name"] for p in reports["cpu"]["passes"]]
    cpu, got = (read_image(tmp_path / f"{d}.exr") for d in ("cpu", "cuda"))
    assert cpu[..., 3].max() > 0
    np.testing.assert_allclose(got, cpu, atol=ATOL)

    monkeypatch.setattr(G, "_status", (False, "numba-cuda is not installed (pip install 'hairtool[cuda]')"))
    r = cli("preview", stage, "-o", tmp_path / "no.exr", *args[:-1], "--device", "cuda")
    assert r.exit_code == 2 and "--device cuda: numba-cuda is not installed" in r.stderr
    assert not (tmp_path / "no.exr").exists()
    r = cli("preview", stage, "-o", tmp_path / "auto.exr", *args, "--device", "auto")
    assert r.exit_code == 0
    device = json.loads(r.stdout)["device"]
    assert device["ran"] == "cpu" and "numba-cuda is not installed" in device["why"]


# ------------------------------------------------------------------------------------------
# the load-balanced hair kernel: hair_kernel's fragments, the same buffers


def _balance_scene(perspective):
    """Thin and wide ribbons of 1 to 13 segments (runs of 8 and fewer), x- and y-major, some leaving
    the picture, one crossing the near plane (perspective), one of zero width, over a triangle."""
    rng = np.random.default_rng(18)
    strands, widths = [], []
    for length, width, steep in [
        (13, 0.3, False),
        (9, 0.25, True),
        (6, 2.5, False),
        (4, 3.5, True),
        (2, 0.4, False),
        (2, 4.0, True),
        (5, 0.6, False),
        (3, 1.2, True),
        (8, 0.2, False),
        (11, 1.8, False),
        (2, 0.05, True),
        (7, 0.9, True),
    ]:
        step = rng.uniform([1.0, -1.5, -0.6], [2.5, 1.5, 0.6], size=(length, 3))
        if steep:
            step = step[:, [1, 0, 2]]
        start = rng.uniform([-14, -11, -2], [2, 6, 2])
        strands.append(start + np.cumsum(step, axis=0))
        widths.append(width)
    strands.append(np.array([[-3.0, 2.0, 0.0], [1.0, 4.0, 12.0], [4.0, 5.0, 27.0]]))  # past near (z 25)
    strands.append(np.array([[-9.0, -7.0, 0.0], [9.0, -6.0, 0.0]]))  # zero width
    strands.append(np.array([[2.0, -1.0, 0.5], [2.0 + 1e-4, -1.0, 0.5]]))  # shorter than a sample
    widths += [0.5, 0.0, 0.5]
    hair = make_hair(strands, widths=widths, colors=rng.uniform(0.2, 0.9, size=(len(strands), 3)))
    tri = Mesh(
        corners=np.array([[[-2, -9, -1.5], [9, -9, -1.5], [9, 2, -1.5]]], np.float32),
        normals=np.tile(np.array([0, 0, 1], np.float32), (1, 3, 1)),
        colors=np.full((1, 3, 3), 0.6, np.float32),
    )
    camera = persp_camera(eye=(0, 0, 30), near=5.0) if perspective else ortho_camera(12, 9)
    light = Light(kind="distant", direction=(-0.3, -0.8, -0.6), shadow=False, intensity=0.9)
    return scene_of(hair, tri, camera, (light,), resolution=(32, 24))


#: The raster pass's buffers (GpuRenderer._raster) of each blending.
_RASTER_BUFFERS = {
    "alpha_to_coverage": ("raster.vbuf",),
    "analytic": ("raster.vbuf", "raster.kbuf2", "raster.tail1"),
    "kbuffer": ("raster.vbuf", "raster.kbuf", "raster.frag_a", "raster.frag_u", "raster.tail"),
}


@pytest.mark.parametrize(
    ("perspective", "blending", "opacity", "per_vertex", "samples"),
    [
        (True, "alpha_to_coverage", 1.0, False, 2),
        (False, "alpha_to_coverage", 0.7, True, 1),
        (True, "analytic", 1.0, False, 2),
        (False, "analytic", 0.8, True, 1),
        (True, "kbuffer", 0.6, False, 1),
        (False, "kbuffer", 0.7, True, 2),
    ],
)
def test_balanced_hair_kernel_makes_the_segment_kernels_buffers(
    gpu, monkeypatch, perspective, blending, opacity, per_vertex, samples
):
    """hair_balanced_kernel (a block's work items, one candidate sample each, shared among its threads)
    against hair_kernel (one thread per segment): every phase (alpha to coverage, analytic coverage,
    the k-buffer's keys and tail) leaves the same bytes in every raster buffer (an analytic sample's
    -log transmittance once past saturation aside: which fragments still add there depends on thread
    order, in either kernel; its alpha is 1), so the same image; several blocks, opacity per strand
    and per vertex."""
    from hairtool.kernels import cuda_raster as K

    scene = _balance_scene(perspective)
    hair = scene.hair
    if per_vertex:  # opacity varying along each strand
        ramp = np.linspace(opacity, 1.0, hair.num_vertices, dtype=np.float32)
        hair = replace(hair, opacity=ramp[::-1].copy())
    else:
        hair = replace(hair, opacity=np.full_like(hair.opacity, opacity))
    scene = replace(scene, hair=hair)
    settings = replace(QUIET, samples=samples, blending=blending, kbuffer_size=2)
    assert plan_render(scene, settings).blending == blending
    got = {}
    for which in ("segment", "balanced"):
        monkeypatch.setattr(K, "HAIR_KERNEL", which)
        fb = gpu.render(scene, settings)
        buffers = {name: gpu._buffers[name][2] for name in _RASTER_BUFFERS[blending]}
        got[which] = (fb, {name: dev.copy_to_host() for name, dev in buffers.items()})
        for dev in buffers.values():  # the next render starts from other bytes
            dev.copy_to_device(np.full(dev.shape, 7, dev.dtype))
    (old, old_bufs), (new, new_bufs) = got["segment"], got["balanced"]
    if not REAL_GPU:  # more than two blocks (the simulator's are 32 threads, a GPU's 128)
        assert old.counts["visible_runs"] * R.RUN_SEGMENTS > 2 * gpu.threads
    assert old.rgba[..., 3].max() > 0.5
    for name in old_bufs:
        a, b = new_bufs[name], old_bufs[name]
        if name == "raster.tail1":  # past saturation which fragments add depends on order (alpha 1)
            a, b = np.minimum(a, K.SATURATED_DEPTH), np.minimum(b, K.SATURATED_DEPTH)
        if name in ("raster.frag_a", "raster.frag_u"):  # the kept fragments' (the rest is never written)
            kept = old_bufs["raster.kbuf"] != G.EMPTY
            a, b = a[kept], b[kept]
        np.testing.assert_array_equal(a, b, err_msg=name)
    np.testing.assert_array_equal(new.rgba, old.rgba)
    np.testing.assert_array_equal(new.depth, old.depth)


# ------------------------------------------------------------------------------------------
# full size, on a real GPU only

gpu_only = pytest.mark.skipif(
    not REAL_GPU, reason="full-size GPU comparisons: set HAIRTOOL_TEST_GPU=1 on a GPU"
)


def _agreement(cpu, got):
    d = np.abs(cpu.astype(np.float64) - got.astype(np.float64))
    return d.reshape(-1, 4).mean(axis=0) * 255, (d[..., 3] <= 1 / 255).mean()


@pytest.mark.gpu
@gpu_only
@pytest.mark.parametrize("opacity", [None, 0.6])
def test_reference_scene_agrees_with_the_cpu(gpu, opacity):
    """bench_preview's reference scene (100k strands x 50 segments, 1024^2, shadows, 2 x 2): opaque
    and translucent, mean |difference| <= 0.5/255 per channel, alpha within 1/255 at >= 99.9 %."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from bench_preview import build_scene

    scene = build_scene(100_000, 50, 1024, 1024, opacity=opacity)
    settings = PreviewSettings(resolution=(1024, 1024))
    cpu, got = _both(gpu, scene, settings)
    mean, alpha_ok = _agreement(cpu.rgba, got.rgba)
    print(f"opacity {opacity}: mean |d| (8-bit) {mean.round(4).tolist()}, alpha within 1/255 {alpha_ok:.5f}")
    assert (mean <= 0.5).all() and alpha_ok >= 0.999
    assert cpu.counts["tile_run_entries"] == got.counts["tile_run_entries"]


@pytest.mark.gpu
@gpu_only
def test_sample_bake_png_on_both_devices(tmp_path):
    """``hairtool preview --device cuda`` of the sample bake writes the CPU path's PNG (within 1/255
    on 99.9 % of pixels' channels)."""
    from hairtool.api import bake
    from hairtool.image import read_image
    from tests.conftest import SAMPLE

    baked = tmp_path / "baked.usdc"
    bake(SAMPLE, baked, overrides={"children.count": 5000})
    images = {}
    for device in ("cpu", "cuda"):
        out = tmp_path / f"{device}.png"
        report = R.preview(baked, out, device=device)
        assert report["device"]["ran"] == device
        images[device] = read_image(out).astype(np.float64)
    d = np.abs(images["cpu"] - images["cuda"])
    print(f"sample bake PNG: mean |d| {d.mean(axis=(0, 1)) * 255} max {d.max() * 255}")
    assert (d <= 1.5 / 255).mean() >= 0.999


def _nvvm_usable() -> bool:
    """Whether numba-cuda and NVVM are installed here (asked in a child: this process may hold the
    simulator)."""
    if importlib.util.find_spec("numba_cuda") is None:
        return False
    probe = "from numba.cuda.cudadrv.nvvm import NVVM; NVVM().get_version()"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, env=env).returncode == 0


@pytest.mark.skipif(
    not _nvvm_usable(), reason="numba-cuda with NVVM not installed (pip install 'numba-cuda[cu13]')"
)
def test_every_kernel_compiles_for_a_real_gpu():
    """The simulator never types a kernel: tests/check_cuda_compile.py records every launch's argument
    types on the simulator and compiles each kernel to PTX for compute capability 9.0 with the real
    numba-cuda and NVVM (no GPU needed)."""
    script = os.path.join(os.path.dirname(__file__), "check_cuda_compile.py")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_ENABLE_CUDASIM"}
    run = subprocess.run([sys.executable, script], capture_output=True, text=True, env=env)
    print(run.stdout)
    assert run.returncode == 0, run.stdout + run.stderr
    assert " 0 failed" in run.stdout and "ok   hair_kernel" in run.stdout
    assert "ok   hair_balanced_kernel" in run.stdout


def test_import_cuda_restores_row_stack_for_numba_cuda(monkeypatch):
    """numba-cuda 0.30 reads ``np.row_stack``, which numpy 2.5 removed: import_cuda puts it back as
    np.vstack (a literal assignment would be rewritten by ruff's NPY201 fix into np.vstack = np.vstack)."""
    from hairtool.kernels import cuda_shared

    monkeypatch.delattr(np, "row_stack", raising=False)
    cuda_shared.import_cuda()
    assert np.__dict__["row_stack"] is np.vstack
