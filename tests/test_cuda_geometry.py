"""CUDA kernels of the animated preview (issue 20) against the CPU kernels, under numba's CUDA
simulator (``HAIRTOOL_TEST_GPU=1``: on a real GPU).

Tolerances: the device functions are the CPU kernels' own Python functions; on the simulator they run
in Python (the CPU kernels with fastmath reassociation), on a GPU with FMA contraction: the
interpolation within 1e-5 of the groom's size; the tessellation's points within 2e-6 of the size and
its unit vectors within 2e-4 of both CPU paths, the general one (its twin) and the default float32
one (vectorized lane batches: the same values in another loop order): float32 rounding, amplified
where a derivative is short.
"""

from __future__ import annotations

import os
import sys
import warnings

import numpy as np
import pytest

REAL_GPU = os.environ.get("HAIRTOOL_TEST_GPU") == "1"
if not REAL_GPU and "numba.cuda" not in sys.modules:
    from numba.core import config

    config.ENABLE_CUDASIM = 1  # this process only

from hairtool.preview import gpu as G  # noqa: E402

USABLE, WHY = G.cuda_status()
pytestmark = pytest.mark.skipif(not USABLE, reason=f"CUDA not usable here: {WHY}")


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "overflow encountered", RuntimeWarning)
        warnings.filterwarnings("ignore", category=Warning, module="numba")
        yield


def _launch(kernel, n, *args, threads=32):
    kernel[max(1, -(-n // threads)), threads](*args)


def test_interpolation_kernel_matches_the_cpu_kernel():
    """Every child and sample of a small bake of the sample (all modes on: multi-strand, clumps,
    deviations, widths), in a new pose, against ``Interpolator`` (the CPU kernel)."""
    from hairtool.bake import bake
    from hairtool.interpolate import Interpolator
    from hairtool.kernels import cuda_geometry as K
    from hairtool.recipe import load_recipe, recipe_to_dict
    from hairtool.usd import read_groom
    from tests.conftest import SAMPLE

    groom, _ = read_groom(SAMPLE)
    recipe = load_recipe(None, {"children.count": 60})
    b = bake(groom, recipe)
    interp = Interpolator(b, groom.guides, recipe_to_dict(recipe), groom.meters_per_unit)
    rng = np.random.default_rng(7)
    pose = groom.guides.points + rng.normal(scale=0.3, size=groom.guides.points.shape).astype(np.float32)
    children = np.arange(0, b.num_children, 2)
    want_p, want_w = interp(pose, num_samples=8, children=children, width_multiplier=1.5)
    args, _ = interp.kernel_inputs(pose, num_samples=8, children=children, width_multiplier=1.5)
    cuda = K.cuda
    dev = [cuda.to_device(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a for a in args]
    out_p = cuda.device_array(want_p.shape, np.float32)
    out_w = cuda.device_array(want_w.shape, np.float32)
    _launch(K.interpolate_kernel, want_p.shape[0] * want_p.shape[1], *dev, out_p, out_w)
    size = float(np.ptp(want_p))
    np.testing.assert_allclose(out_p.copy_to_host(), want_p, rtol=0, atol=1e-5 * size)
    np.testing.assert_allclose(out_w.copy_to_host(), want_w, rtol=1e-6)


def _hard_curves():
    """B-spline curves of the stability suite's hard families: smooth, zero-length segments and
    coincident points, an exact hairpin, a straight line, 2 and 3 control points, 1 point."""
    from hairtool.curves import Basis, Curves

    rng = np.random.default_rng(11)
    curves = []
    for _ in range(6):
        curves.append(np.cumsum(rng.normal(size=(9, 3)), axis=0))
    c = np.cumsum(rng.normal(size=(8, 3)), axis=0)
    c[3] = c[4] = c[5]  # coincident points
    curves.append(c)
    curves.append(np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 1, 0], [0, 0, 0]], float))  # hairpin
    curves.append(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float))  # straight
    curves.append(np.array([[0, 0, 0], [1, 1, 0]], float))
    curves.append(np.array([[0, 0, 0], [1, 1, 0], [2, 0, 1]], float))
    curves.append(np.array([[1, 2, 3]], float))
    counts = np.array([len(c) for c in curves], np.int32)
    return Curves(
        points=np.concatenate(curves).astype(np.float32),
        counts=counts,
        basis=np.full(len(counts), Basis.BSPLINE, np.int8),
    )


@pytest.mark.parametrize("frames", [False, True])
@pytest.mark.parametrize("pin_ends", [False, True])
def test_tessellation_kernel_matches_the_cpu_kernel(frames, pin_ends, monkeypatch):
    """Points, tangents and (with frames) the rotation-minimizing normals and binormals of the hard
    families, against ``geometry.tessellate``; all finite, unit tangents and frames."""
    from hairtool import geometry
    from hairtool.kernels import cuda_geometry as K
    from hairtool.kernels import tessellate as T

    curves = _hard_curves()
    fast = geometry.tessellate(curves, 4, pin_ends=pin_ends, frames=frames, linear_as="linear")
    monkeypatch.setattr(geometry, "_FAST_PATH", False)  # the CPU's general path: the GPU kernel's twin
    want = geometry.tessellate(curves, 4, pin_ends=pin_ends, frames=frames, linear_as="linear")
    dt = np.dtype(np.float32)
    weights, dweights = geometry.basis_tables(4, dt)
    n = curves.num_curves
    zeros = np.zeros((n, 3), dt)
    fallback = np.tile(np.array(geometry.DEFAULT_FALLBACK_TANGENT, dt), (n, 1))
    cuda = K.cuda
    total = int(want.offsets[-1])
    out = [cuda.device_array((total, 3), dt) for _ in range(4 if frames else 2)]
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(curves.counts, out=offsets[1:])
    _launch(
        K.tessellate_kernel if frames else K.tessellate_points_kernel,
        n,
        cuda.to_device(curves.points),
        cuda.to_device(offsets),
        cuda.to_device(np.asarray(curves.basis, np.int8)),
        cuda.to_device(want.offsets.astype(np.int64)),
        cuda.to_device(np.ascontiguousarray(weights)),
        cuda.to_device(np.ascontiguousarray(dweights)),
        4,
        pin_ends,
        False,
        cuda.to_device(fallback),
        cuda.to_device(zeros),
        cuda.to_device(zeros),
        cuda.to_device(geometry._consts(dt)),
        *out,
    )
    got = [o.copy_to_host() for o in out]
    names = ["points", "tangents"] + (["normals", "binormals"] if frames else [])
    for name, g in zip(names, got, strict=True):
        w = getattr(want, name)
        assert np.isfinite(g).all(), name
        scale = max(1.0, float(np.abs(w).max()))
        # points: float32 rounding; directions: float32 rounding amplified where the derivative is
        # short (the random walks' near-cusps: up to 9e-5 seen, on the simulator as on the CPU paths)
        tol = 2e-6 if name == "points" else 2e-4
        np.testing.assert_allclose(g, w, rtol=0, atol=tol * scale, err_msg=name)
        # the CPU's default float32 path (vectorized lane batches): the same values in another order
        np.testing.assert_allclose(g, getattr(fast, name), rtol=0, atol=tol * scale, err_msg=name)
    assert T.LANES > 1


def test_bounds_kernel_matches_finite_bounds():
    from hairtool.kernels import cuda_geometry as K
    from hairtool.kernels.reduce import finite_bounds

    rng = np.random.default_rng(5)
    pts = rng.normal(size=(700, 3)).astype(np.float32)
    pts[5, 1] = np.nan
    pts[9, 0] = np.inf
    pts[11] = 100.0  # finite: counts
    pts[12, 2] = -np.inf
    cuda = K.cuda
    out = cuda.to_device(np.array([np.inf] * 3 + [-np.inf] * 3, np.float32))
    K.bounds_kernel[-(-len(pts) // 64), 64](cuda.to_device(pts), out)
    lo, hi, _ = finite_bounds(pts)
    np.testing.assert_array_equal(out.copy_to_host(), np.concatenate([lo, hi]).astype(np.float32))


def test_frames_on_the_gpu_match_the_cpu_frames(tmp_path):
    """``preview --frames --device cuda`` (children interpolated and tessellated on the device,
    :mod:`hairtool.preview.gpu_frames`) against the CPU's frames of a small head turn: the same
    images within the GPU preview's tolerance, and the device path really ran."""
    from hairtool import api
    from hairtool.image import read_image
    from tests.conftest import sample_module

    make_sample = sample_module()
    make_sample.main(
        [
            "-o",
            str(tmp_path / "rest.usda"),
            "--guides",
            "40",
            "--animated",
            str(tmp_path / "turn.usda"),
            "--frames",
            "12",
        ]
    )
    small = {"children.count": 12, "output.points_per_child": 5}
    api.bake(tmp_path / "rest.usda", tmp_path / "baked.usdc", overrides=small)
    # the meshes hidden: the simulator runs one Python thread per sample of thousands of triangles
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))
    from _common import meshes_hidden

    scene = meshes_hidden(tmp_path / "baked.usdc", tmp_path / "scene.usda")
    posed = meshes_hidden(tmp_path / "turn.usda", tmp_path / "posed.usda")
    settings = {"resolution": (20, 16), "samples": 1, "shadow_resolution": 16, "samples_per_span": 2}
    images = {}
    for device in ("cpu", "cuda"):
        report = api.preview_frames(
            scene, tmp_path / f"{device}.##.exr", [1, 12], guides=posed, settings=settings, device=device
        )
        assert report["device"]["ran"] == device
        images[device] = [read_image(p) for p in report["output"]]
        if device == "cuda":
            assert report["frames"][1]["counts"]["strands"] == 12
    for cpu, gpu in zip(images["cpu"], images["cuda"], strict=True):
        assert np.isfinite(gpu).all()
        d = np.abs(cpu.astype(np.float64) - gpu)
        assert d.mean() <= 0.5 / 255 and (d[..., 3] <= 1 / 255).mean() >= 0.99, (d.mean(), d.max())
    # PNG frames: the 8-bit codes made on the GPU are the host's encoding of the GPU's float image
    from hairtool.image import png_codes
    from hairtool.preview.scene import PreviewSettings

    report = api.preview_frames(
        scene, tmp_path / "cuda.##.png", [1, 12], guides=posed, settings=settings, device="cuda"
    )
    assert report["device"]["ran"] == "cuda" and "png" in report["frames"][0]["gpu"]["render"]["detail_ms"]
    background = np.asarray(PreviewSettings().background, np.float32)
    for path, exr in zip(report["output"], images["cuda"], strict=True):
        want = png_codes(exr[..., :3] + (1.0 - exr[..., 3:4]) * background)
        got = np.rint(read_image(path) * 255).astype(int)
        assert np.abs(got - want).max() <= (1 if REAL_GPU else 0)


def test_frame_widths_on_the_gpu_are_the_cpu_widths(tmp_path):
    """Widths do not depend on the pose: a whole LOD level's on the GPU are the CPU's (``hair_prims``)
    bit for bit, uploaded once; a frame between two levels (continuous LOD) scales the level's
    unit-multiplier widths per strand, within float32 rounding of the CPU's."""
    from dataclasses import replace

    from hairtool import api
    from hairtool.preview.gpu_frames import GpuFrames
    from hairtool.preview.render import hair_prims, interpolated_curves, make_interpolator
    from hairtool.preview.scene import PreviewSettings
    from hairtool.usd.scene_io import read_scene
    from tests.conftest import sample_module

    sample_module().main(["-o", str(tmp_path / "rest.usda"), "--guides", "30"])
    levels = [{"fraction": 1.0, "distance": 0.0}, {"fraction": 0.5, "distance": 50.0}]
    overrides = {"children.count": 24, "output.points_per_child": 5, "lod": levels}
    api.bake(tmp_path / "rest.usda", tmp_path / "baked.usdc", overrides=overrides)
    _, _, info = read_scene(tmp_path / "baked.usdc", hair="/Groom/hairtool/bake")
    (b,) = info["baked"]
    interp = make_interpolator(b)
    settings = PreviewSettings(samples_per_span=2)
    frames = GpuFrames(G.GpuRenderer())
    wants = {}
    for level in (0.0, 0.6, 1.0):
        made = frames.hair(b, interp, level, b.guide_points, settings)
        cpu = hair_prims(
            [interpolated_curves(replace(b, level=level), interp)], settings, spatial_order=False
        )
        n = cpu.num_strands
        assert made.num_strands == n and (n == 24 if level < 1 else n < 24)
        got = made.widths.copy_to_host().reshape(n, -1)[np.argsort(made.strand_ids)]
        want = cpu.widths.reshape(n, -1)[np.argsort(cpu.strand_ids)]
        assert want.max() > 0 and got.shape == want.shape
        if level == int(level):
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=0)
        wants[level] = want
    assert not np.allclose(wants[0.6], wants[0.0])  # (the blend's widths are its own)


def test_frame_strand_order_does_not_depend_on_the_first_pose(tmp_path):
    """The animation's strands are ordered by their roots on the scalp, not by the pose of the frame a
    process starts at: fragments at exactly the same depth go to the smaller segment id, so an order
    taken from the first frame made a farm chunk's frames differ from one run's (one pixel by 1/255)."""
    from hairtool import api
    from hairtool.preview.gpu_frames import GpuFrames
    from hairtool.preview.render import make_interpolator, morton_order
    from hairtool.preview.scene import PreviewSettings
    from hairtool.usd.scene_io import read_scene
    from tests.conftest import sample_module

    sample_module().main(["-o", str(tmp_path / "rest.usda"), "--guides", "30"])
    api.bake(
        tmp_path / "rest.usda",
        tmp_path / "baked.usdc",
        overrides={"children.count": 40, "output.points_per_child": 5},
    )
    _, _, info = read_scene(tmp_path / "baked.usdc", hair="/Groom/hairtool/bake")
    (b,) = info["baked"]
    interp = make_interpolator(b)
    settings = PreviewSettings(samples_per_span=2)
    rng = np.random.default_rng(3)
    rest = b.rest_guides.points
    bent = rest + rng.normal(scale=2.0, size=rest.shape).astype(np.float32)
    ids = []
    for pose in (rest, bent):
        made = GpuFrames(G.GpuRenderer()).hair(b, interp, 0.0, pose, settings)
        ids.append(np.asarray(made.strand_ids))
    np.testing.assert_array_equal(ids[0], ids[1])
    # level 0 keeps every child: the strands are the children in the Morton order of their roots
    order = morton_order(b.bake.root_position)
    assert len(ids[0]) == b.bake.num_children and not np.array_equal(order, np.arange(len(order)))
    np.testing.assert_array_equal(ids[0], np.arange(b.bake.num_children)[order])
