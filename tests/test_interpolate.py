"""Interpolation of final hair: kernel twin, guide reproduction, invariants, LOD, animation, USD output."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from conftest import SAMPLE, sample_module, usd_validation_errors
from golden import assert_golden

from hairtool.bake import bake
from hairtool.interpolate import Interpolator, guide_shapes
from hairtool.kernels.interpolate import interpolate_kernel, make_scratch, rest_offsets_kernel, to_soa
from hairtool.lod import plan_levels
from hairtool.recipe import load_recipe, recipe_to_dict
from hairtool.spatial import ScalpLocator
from hairtool.usd import read_groom


@pytest.fixture(scope="module")
def sample():
    groom, _ = read_groom(SAMPLE)
    return groom


def _setup(groom, **overrides):
    recipe = load_recipe(None, {"children.count": 2000, **overrides})
    b = bake(groom, recipe)
    return b, Interpolator(b, groom.guides, recipe_to_dict(recipe), groom.meters_per_unit)


def kernel_twin(
    gp,
    gt,
    gn,
    gb,
    cp,
    cn,
    cb,
    idx,
    w,
    off,
    clump,
    uv,
    dloc,
    frame0,
    profile,
    comb,
    dev,
    env,
    modes,
    glen,
    wroot,
    wscale,
    wprof,
):
    """Plain numpy twin of interpolate_kernel (same formula, vectorized over children and samples)."""
    n, s = len(idx), gp.shape[1]
    multi = np.zeros((n, s, 3))
    nb = np.zeros((n, s, 3))
    bb = np.zeros((n, s, 3))
    for j in range(3):
        g = idx[:, j]
        o = off[:, j]
        term = gp[g] + o[:, None, 0:1] * gt[g] + o[:, None, 1:2] * gn[g] + o[:, None, 2:3] * gb[g]
        multi += w[:, j, None, None] * term
        nb += w[:, j, None, None] * gn[g]
        bb += w[:, j, None, None] * gb[g]
    delta = np.einsum("na,nad->nd", dloc, frame0[clump])
    clumped = cp[clump] + profile[None, :, None] * (
        uv[:, None, 0:1] * cn[clump] + uv[:, None, 1:2] * cb[clump]
    )
    clumped += delta[:, None, :]
    pts = multi + comb[:, None, None] * (clumped - multi)
    du = np.einsum("nm,ms->ns", dev[:, :, 0], modes)
    dv = np.einsum("nm,ms->ns", dev[:, :, 1], modes)
    length = np.einsum("nj,nj->n", w, glen[idx])
    e = env[None, :] * length[:, None]
    pts += (e * du)[..., None] * nb + (e * dv)[..., None] * bb
    widths = wroot * wscale[:, None] * wprof[None, :]
    return pts, widths


def test_kernel_matches_numpy_twin():
    rng = np.random.default_rng(0)
    g, k, n, s, m = 7, 4, 50, 9, 3
    arrays = dict(
        gp=rng.normal(size=(g, s, 3)),
        gt=rng.normal(size=(g, s, 3)),
        gn=rng.normal(size=(g, s, 3)),
        gb=rng.normal(size=(g, s, 3)),
        cp=rng.normal(size=(k, s, 3)),
        cn=rng.normal(size=(k, s, 3)),
        cb=rng.normal(size=(k, s, 3)),
    )
    idx = rng.integers(0, g, (n, 3)).astype(np.int32)
    w = rng.random((n, 3))
    w[::5, 1:] = 0.0  # some children on one guide
    w /= w.sum(1, keepdims=True)
    args = (
        *arrays.values(),
        idx,
        w,
        rng.normal(size=(n, 3, 3)),
        rng.integers(0, k, n).astype(np.int32),
        rng.normal(size=(n, 2)),
        rng.normal(size=(n, 3)),
        rng.normal(size=(k, 3, 3)),
        rng.random(s),
        rng.random(n),
        rng.normal(size=(n, m, 2)),
        rng.random(s),
        rng.normal(size=(m, s)),
        rng.random(g) * 10,
        0.01,
        rng.random(n) + 0.5,
        rng.random(s),
    )
    out_p = np.empty((n, s, 3))
    out_w = np.empty((n, s))
    padded = [to_soa(a) for a in args[:7]]
    interpolate_kernel(*padded, *args[7:], make_scratch(s), out_p, out_w)
    want_p, want_w = kernel_twin(*args)
    np.testing.assert_allclose(out_p, want_p, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out_w, want_w, rtol=1e-12)
    # the types the Interpolator passes: float64 shapes and tables, float32 per-child data and outputs
    per_child = {8, 9, 11, 12, 15, 16, 21}
    mixed = [a.astype(np.float32) if i in per_child else a for i, a in enumerate(args)]
    out_p32 = np.empty((n, s, 3), np.float32)
    out_w32 = np.empty((n, s), np.float32)
    interpolate_kernel(*padded, *mixed[7:], make_scratch(s), out_p32, out_w32)
    want_p, want_w = kernel_twin(
        *(a.astype(np.float64) if i in per_child else a for i, a in enumerate(mixed))
    )
    np.testing.assert_allclose(out_p32, want_p, rtol=1e-6, atol=1e-5 * np.abs(want_p).max())
    np.testing.assert_allclose(out_w32, want_w, rtol=1e-6)


def _rest_offsets_numpy(
    root, guide_idx, guide_root, guide_frame, clump_id, clump_uv, centre_root, centre_frame
):
    """Plain-numpy twin of rest_offsets_kernel (the gathers and einsum it replaced)."""
    root = root.astype(np.float64)
    d = root[:, None, :] - guide_root[guide_idx]  # (N, 3 guides, 3)
    offsets = np.einsum("njd,njad->nja", d, guide_frame[guide_idx])
    k = clump_id
    u, v = clump_uv[:, 0:1].astype(np.float64), clump_uv[:, 1:2].astype(np.float64)
    at = centre_root[k] + u * centre_frame[k, 1] + v * centre_frame[k, 2]
    delta = np.einsum("nd,nad->na", root - at, centre_frame[k])
    return offsets, delta


def test_rest_offsets_kernel_matches_numpy_twin(sample):
    """The rest pose's per-child tables (offsets in the guides' root frames, the clump root
    correction) against the numpy twin, on the sample's bake and on random frames."""
    b, interp = _setup(sample)
    interp()
    rng = np.random.default_rng(3)
    g, k, n = 40, 9, 500
    frames = np.linalg.qr(rng.normal(size=(g + k, 3, 3)))[0]
    args = (
        rng.normal(size=(n, 3)).astype(np.float32),
        rng.integers(0, g, size=(n, 3)).astype(np.int32),
        rng.normal(size=(g, 3)),
        frames[:g],
        rng.integers(0, k, size=n).astype(np.int32),
        rng.normal(size=(n, 2)).astype(np.float32),
        rng.normal(size=(k, 3)),
        frames[g:],
    )
    for got, want in zip(rest_offsets_kernel(*args), _rest_offsets_numpy(*args), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the interpolator's tables are the kernel's: a child's root is its guides' roots plus the offsets
    offsets, _, delta = interp._rest_data(16)
    shapes = guide_shapes(sample.guides, 16, b.guide_root_normal, b.guide_root_tangent, dtype=np.float64)
    frame = np.stack([shapes.tangents[:, 0], shapes.normals[:, 0], shapes.binormals[:, 0]], axis=1)
    back = shapes.points[b.guide_indices, 0] + np.einsum("nja,njad->njd", offsets, frame[b.guide_indices])
    np.testing.assert_allclose(
        back, np.repeat(b.root_position[:, None].astype(np.float64), 3, axis=1), atol=1e-4
    )
    assert np.isfinite(delta).all()


def test_child_with_weights_100_and_no_offset_reproduces_its_guide(sample):
    b, _ = _setup(sample)
    g = np.flatnonzero(b.guide_valid)[:25]
    roots = sample.guides.roots[g]
    n = len(g)
    one = lambda a, v: np.repeat(np.asarray(v, a.dtype)[None], n, axis=0)  # noqa: E731
    fake = dataclasses.replace(
        b,
        **{
            name: getattr(b, name)[:n]
            for name in (
                "root_face",
                "root_bary",
                "root_normal",
                "root_tangent",
                "group",
                "clump_id",
                "width_scale",
                "stray",
                "lod_rank",
            )
        },
        root_uv=None,
        root_position=roots.astype(np.float32),
        guide_indices=np.repeat(g[:, None], 3, axis=1).astype(np.int32),
        guide_weights=one(b.guide_weights, [1.0, 0.0, 0.0]),
        clump_offset=np.zeros((n, 2), np.float32),
        combination=np.zeros(n, np.float32),
        deviation=np.zeros((n,) + b.deviation.shape[1:], np.float32),
    )
    recipe = recipe_to_dict(load_recipe(None, {"children.count": 2000}))
    for dtype_flag, tol in ((False, 1e-4), (True, 1e-9)):
        recipe["output"]["float64"] = dtype_flag
        points, _ = Interpolator(fake, sample.guides, recipe, sample.meters_per_unit)()
        want = guide_shapes(
            sample.guides, 16, b.guide_root_normal, b.guide_root_tangent, dtype=np.float64
        ).points[g]
        np.testing.assert_allclose(points, want, atol=tol * sample.size)


def test_invariants_on_the_sample(sample):
    b, interp = _setup(
        sample,
        **{"deviations.amplitude": 0.0, "deviations.stray_fraction": 0.0, "interpolation.combination": 0.0},
    )
    pts, widths = interp()
    assert np.isfinite(pts).all() and (widths > 0).all()
    # every child root on the scalp, within float32 rounding of the groom's coordinates
    hit = ScalpLocator(sample.scalp).query(pts[:, 0])
    assert hit.distance.max() < 1e-5 * sample.size
    # multi-strand: child length lies within its guides' shortest and longest, give or take the
    # frame-carried offset's effect on curly guides (measured 0.89..1.13 on the sample; bound 15 %)
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=2).sum(1)
    shapes = guide_shapes(sample.guides, 16, b.guide_root_normal, b.guide_root_tangent)
    lens = shapes.lengths[b.guide_indices]
    used = b.guide_weights > 0
    lo = np.where(used, lens, np.inf).min(1)
    hi = np.where(used, lens, -np.inf).max(1)
    assert (seg >= 0.85 * lo).all() and (seg <= 1.15 * hi).all()
    # float32 vs float64 within 1e-5 of the groom size
    recipe64 = dict(interp.recipe, output=dict(interp.recipe["output"], float64=True))
    pts64, _ = Interpolator(b, sample.guides, recipe64, sample.meters_per_unit)()
    assert np.abs(pts64 - pts).max() < 1e-5 * sample.size


def test_deviations_grow_toward_the_tip_and_strays_deviate_more(sample):
    _, i0 = _setup(sample, **{"deviations.amplitude": 0.0, "deviations.stray_fraction": 0.0})
    b1, i1 = _setup(sample, **{"deviations.amplitude": 0.05, "deviations.stray_fraction": 0.05})
    p0, _ = i0()
    p1, _ = i1()
    d = np.linalg.norm(p1 - p0, axis=2)  # same seed: same roots and weights, only deviations differ
    assert d[:, 0].max() < 1e-4 * sample.size  # roots stay
    assert d[:, -1].mean() > d[:, 8].mean() > d[:, 2].mean()
    assert d[b1.stray, -1].mean() > 3 * d[~b1.stray, -1].mean()


def test_lod_levels_fewer_thicker_strands_fewer_points(sample):
    recipe = load_recipe(None, {"children.count": 4000})
    d = recipe_to_dict(recipe)
    d["lod"] = [
        {
            "fraction": 1.0,
            "points": 16,
            "width_scale": 1.0,
            "distance": 0.0,
            "density_image": "",
            "width_image": "",
        },
        {
            "fraction": 0.5,
            "points": 8,
            "width_scale": 0.0,
            "distance": 200.0,
            "density_image": "",
            "width_image": "",
        },
        {
            "fraction": 0.1,
            "points": 4,
            "width_scale": 0.0,
            "distance": 800.0,
            "density_image": "",
            "width_image": "",
        },
    ]
    b = bake(sample, recipe)
    plans = plan_levels(b, d)
    assert [len(p.children) for p in plans] == [4000, 2000, 400]  # exact: ranks are a permutation
    assert set(plans[2].children) <= set(plans[1].children) <= set(plans[0].children)
    np.testing.assert_allclose(plans[1].width_multiplier, 1 / 0.5)
    # projected area (width x length summed): keeping a fraction f of the strands, each 1/f thicker,
    # keeps all of it, but for fewer points shortening the polyline (chords of curls): the
    # coverage of strands thinner than a pixel holds. Measured 0.97 and 0.89 (levels of 8 and 4
    # points against 16), so the bound is 15 %
    interp = Interpolator(b, sample.guides, d, sample.meters_per_unit)
    areas = []
    for plan in plans:
        pts, widths = interp(
            num_samples=plan.points, children=plan.children, width_multiplier=plan.width_multiplier
        )
        seg = np.linalg.norm(np.diff(pts, axis=1), axis=2)
        areas.append(float((0.5 * (widths[:, 1:] + widths[:, :-1]) * seg).sum()))
    ratios = np.array(areas) / areas[0]
    np.testing.assert_allclose(ratios, 1.0, rtol=0.15)


def test_bake_command_writes_hair_that_usd_validates_and_golden(cli, tmp_path, regen_golden):
    out = tmp_path / "groom.usda"
    r = cli("bake", SAMPLE, "-o", out, "--children", "300", "--seed", "11", "--json")
    assert r.exit_code == 0, r.stderr
    payload = json.loads(r.stdout)
    assert "/Groom/hairtool/hair/lod0" in payload["prims"]["written"]
    assert {"read", "bake", "interpolate", "write"} <= set(payload["timings"])
    assert usd_validation_errors(out) == []
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(out))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hairtool/hair/lod0"))
    assert curves.GetTypeAttr().Get() == "cubic" and curves.GetBasisAttr().Get() == "bspline"
    assert curves.GetWrapAttr().Get() == "pinned" and curves.GetWidthsInterpolation() == "vertex"
    points = np.asarray(curves.GetPointsAttr().Get())
    widths = np.asarray(curves.GetWidthsAttr().Get())
    assert len(points) == 300 * 16 and len(widths) == 300 * 16
    assert_golden(
        "sample_bake_300", {"points": points, "widths": widths}, rtol=0, atol=2e-4, regen=regen_golden
    )


def test_interpolate_animated_guides(cli, tmp_path, sample):
    from pxr import Usd, UsdGeom

    from hairtool.usd import write_groom

    make = sample_module()
    frames = make.build_head_turn_animation(sample, frames=4)
    posed = tmp_path / "posed.usdc"
    write_groom(posed, sample, points_by_time=frames)
    baked = tmp_path / "baked.usdc"
    assert cli("bake", SAMPLE, "-o", baked, "--children", "500").exit_code == 0
    out = tmp_path / "anim.usdc"
    r = cli("interpolate", baked, "--guides", posed, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["counts"]["frames"] == 4
    stage = Usd.Stage.Open(str(out))
    attr = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hairtool/hair/lod0")).GetPointsAttr()
    assert list(attr.GetTimeSamples()) == [1.0, 2.0, 3.0, 4.0]
    first = np.asarray(attr.Get(1.0))
    last = np.asarray(attr.Get(4.0))
    assert first.shape == last.shape == (500 * 16, 3)
    # frame 1 is the rest pose: the same as the bake's own hair; later frames move
    baked_stage = Usd.Stage.Open(str(baked))
    rest = np.asarray(
        UsdGeom.BasisCurves(baked_stage.GetPrimAtPath("/Groom/hairtool/hair/lod0")).GetPointsAttr().Get()
    )
    np.testing.assert_allclose(first, rest, atol=1e-4)
    assert np.abs(last - first).max() > 0.5
    assert usd_validation_errors(out) == []


def test_interpolate_rejects_mismatched_pose(cli, tmp_path):
    baked = tmp_path / "baked.usdc"
    assert cli("bake", SAMPLE, "-o", baked, "--children", "200").exit_code == 0
    other = tmp_path / "other.usda"
    make = sample_module()
    write_groom = __import__("hairtool.usd", fromlist=["write_groom"]).write_groom
    write_groom(other, make.build_sample_groom(num_guides=120))
    out = tmp_path / "o.usdc"
    r = cli("interpolate", baked, "--guides", other, "-o", out)
    assert r.exit_code == 3 and "vertex counts differ" in r.stderr and not out.exists()


def test_degenerate_guides_interpolate_without_nan():
    """Zero-length, hairpin, along-the-normal and coincident guides: finite output, roots kept."""
    from hairtool.curves import Basis, Curves, Groom, Scalp

    s = 10.0
    verts = np.array([[-s, 0, -s], [-s, 0, s], [s, 0, s], [s, 0, -s], [0, 0, 0]], np.float32)
    tris = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int32)
    normals = np.zeros((4, 3, 3), np.float32)
    normals[..., 1] = 1
    scalp = Scalp(verts, tris, None, normals, np.arange(4, dtype=np.int32), np.zeros(4, np.int32), ("/s",))
    guides = [
        [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]],  # straight up, along the normal (reference axis)
        [[2, 0, 0], [2, 0, 0], [2, 0, 0], [2, 0, 0]],  # zero length
        [[-2, 0, 0], [-2, 2, 0], [-2, 4, 0], [-2, 2, 0.0]],  # 180-degree hairpin
        [[0, 0, 2], [0, 1, 2], [0, 2, 2], [0, 3, 2]],
        [[0, 0, 2], [0, 1, 2], [0, 2, 2], [0, 3, 2]],  # coincident with the previous
        [[1, 0, -2], [1, 0.5, -2], [1, 0.5, -2], [1, 1, -2]],  # duplicated point
    ]
    pts = np.array(guides, np.float32).reshape(-1, 3)
    curves = Curves(pts, np.full(len(guides), 4, np.int32), np.full(len(guides), Basis.LINEAR, np.int8))
    groom = Groom(guides=curves, scalp=scalp, source="hard")
    recipe = load_recipe(None, {"children.count": 800, "density.region": "everywhere"})
    b = bake(groom, recipe)
    assert not b.guide_valid[1]
    interp = Interpolator(b, curves, recipe_to_dict(recipe), 0.01)
    for dtype in (False, True):
        interp.recipe["output"]["float64"] = dtype
        interp._prepared.clear()
        out, widths = Interpolator(b, curves, interp.recipe, 0.01)()
        assert np.isfinite(out).all() and np.isfinite(widths).all() and (widths > 0).all()
        np.testing.assert_allclose(out[:, 0], b.root_position, atol=1e-4)


def test_continuous_lod_blends_levels_without_pops(sample):
    """blend_plan: level i at s = 0, level i + 1's strands and widths as s -> 1, and between them the
    dropped strands fade out one after another while the kept ones widen: the drawn width (sum of
    multipliers, the coverage of thin strands) holds all the way, moving in small steps, never a
    jump; choose_lod blends only in the band before each threshold."""
    from hairtool.lod import FADE_SHARE, blend_plan
    from hairtool.usd.scene_io import choose_lod

    recipe = load_recipe(None, {"children.count": 3000})
    d = recipe_to_dict(recipe)
    level = {"points": 16, "width_scale": 0.0, "density_image": "", "width_image": ""}
    d["lod"] = [
        {**level, "fraction": 1.0, "width_scale": 1.0, "distance": 0.0},
        {**level, "fraction": 0.4, "points": 8, "distance": 200.0},
        {**level, "fraction": 0.1, "points": 4, "distance": 600.0},
    ]
    b = bake(sample, recipe)
    plans = plan_levels(b, d)
    at0 = blend_plan(b, d, 1.0)
    np.testing.assert_array_equal(at0.children, plans[1].children)
    np.testing.assert_array_equal(at0.width_multiplier, plans[1].width_multiplier)
    near1 = blend_plan(b, d, 1.0 + 1 - 1e-9)
    drawn = near1.children[near1.width_multiplier > 0]
    np.testing.assert_array_equal(drawn, plans[2].children)
    np.testing.assert_allclose(near1.width_multiplier[near1.width_multiplier > 0], plans[2].width_multiplier)
    # level 0 (width_scale 1: explicit) into level 1 (automatic): the drawn width holds too
    for s in np.linspace(0.0, 1.0, 51):
        p = blend_plan(b, d, min(s, 1 - 1e-9))
        np.testing.assert_allclose(p.width_multiplier.sum(), 3000.0, rtol=1e-6)
    totals = []
    for s in np.linspace(0.0, 1.0, 201):
        p = blend_plan(b, d, 1.0 + min(s, 1 - 1e-9))
        assert np.isfinite(p.width_multiplier).all() and (p.width_multiplier >= 0).all()
        totals.append(p.width_multiplier.sum())
    totals = np.array(totals)
    steps = np.abs(np.diff(totals))
    # fewer, thicker strands (1/fraction): the total drawn width is the full groom's at both ends
    # (3000 children: 1200 x 1/0.4 and 300 x 1/0.1), and between them too: the kept strands widen
    # by 1 / the fraction the staggered fades leave drawn (measured 6e-16 off)
    np.testing.assert_allclose(totals, 3000.0, rtol=1e-6)
    # each step of s = 1/200 moves at most a few strands' fades (900 dropped strands, each over
    # FADE_SHARE of s) and the widening: under 1 % of the total (a discrete switch from 1200 strands
    # of 1/0.4 to 300 of 1/0.1 would move each strand's width by 4x at once)
    assert steps.max() < 0.01 * 3000.0, steps.max()
    assert FADE_SHARE < 1
    # the choice: whole levels outside the band, a fraction inside it
    th = (200.0, 600.0)
    assert [choose_lod(th, x, 3) for x in (0.0, 149.0, 199.9, 200.0, 500.0, 700.0)][::3] == [0.0, 1.0]
    assert choose_lod(th, 149.0, 3) == 0.0 and 0.0 < choose_lod(th, 175.0, 3) < 1.0
    assert choose_lod(th, 199.99, 3) < 1.0 and choose_lod(th, 200.0, 3) == 1.0
    assert choose_lod(th, 550.0, 3) == 1.5 and choose_lod(th, 900.0, 3) == 2.0
    assert choose_lod(th, 175.0, 3, blend=False) == 0.0 and choose_lod(th, 175.0, 3, forced=2) == 2.0
