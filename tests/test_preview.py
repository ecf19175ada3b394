"""Preview renderer: shading invariants, PCF, coverage, a plain-numpy twin of the rasterizer, the pass
plan, USD scene reading, hard cases, determinism and golden images.

Tolerances: the kernels compute in float64 from float32 inputs, as the twins do, so shading terms agree
to 1e-12 and twin images to 2e-5 (float32 framebuffer; a sample exactly on an ownership boundary could
differ, none does in these scenes). Coverage: analytic (k-buffer) coverage is within 1.5 % of a ribbon's
area at every sample count; alpha to coverage converges to it (within 3 % at 8 x 8 samples). Golden
images (96 x 96 linear RGBA, ``tests/golden/preview_*.npz``) are compared within atol 2e-3; regenerate
them with ``python -m pytest tests/test_preview.py --regen-golden`` and look at the images.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from hairtool.curves import Basis, Curves, Primvar
from hairtool.kernels import shade as shade_kernels
from hairtool.kernels import shadow as shadow_kernels
from hairtool.preview import render as R
from hairtool.preview.plan import plan_render
from hairtool.preview.scene import (
    APERTURE_UNIT,
    Camera,
    Light,
    Mesh,
    PreviewScene,
    PreviewSettings,
    SettingsLayer,
    auto_camera,
    empty_hair,
    empty_mesh,
    look_at,
)
from tests.conftest import SAMPLE, asset_path
from tests.golden import assert_golden

# ------------------------------------------------------------------------------------------
# scene helpers

QUIET = PreviewSettings(jitter_strand=0.0, jitter_pixel=0.0, hair_opacity=1.0)


def make_hair(strands, widths=0.5, colors=None, opacity=1.0, settings=QUIET):
    """HairPrims of linear strands (list of (n, 3) arrays); widths scalar, per strand, or per vertex."""
    counts = np.array([len(s) for s in strands], dtype=np.int32)
    points = np.concatenate([np.asarray(s, dtype=np.float64) for s in strands]).astype(np.float32)
    if np.ndim(widths) == 0:
        w = np.full(len(points), widths, np.float32)
    elif len(widths) == len(strands):
        w = np.repeat(np.asarray(widths, np.float32), counts)
    else:
        w = np.asarray(widths, np.float32)
    primvars = {}
    if colors is not None:
        primvars["displayColor"] = Primvar(
            np.asarray(colors, np.float32).reshape(-1, 3), "uniform", "color3f[]"
        )
    op = np.broadcast_to(np.asarray(opacity, np.float32), (len(strands),)).copy()
    primvars["displayOpacity"] = Primvar(op, "uniform", "float[]")
    curves = Curves(
        points=points,
        counts=counts,
        basis=np.full(len(counts), Basis.LINEAR, np.int8),
        widths=w,
        primvars=primvars,
    )
    return R.hair_prims([curves], settings, spatial_order=False)


def ortho_camera(half_width, half_height=None, eye_z=10.0, near=1.0, far=100.0):
    half_height = half_width if half_height is None else half_height
    return Camera(
        world_from_camera=look_at((0, 0, eye_z), (0, 0, 0), (0, 1, 0)),
        horizontal_aperture=2 * half_width / APERTURE_UNIT,
        vertical_aperture=2 * half_height / APERTURE_UNIT,
        near=near,
        far=far,
        projection="orthographic",
    )


def persp_camera(eye=(0, 0, 10), target=(0, 0, 0), near=0.5, far=100.0):
    return Camera(world_from_camera=look_at(eye, target, (0, 1, 0)), near=near, far=far)


def quad(z=0.0, half=10.0, color=(0.5, 0.5, 0.5)):
    """Two triangles of the square |x|, |y| <= half at height z, facing +z."""
    c = np.array(
        [
            [[-half, -half, z], [half, -half, z], [half, half, z]],
            [[-half, -half, z], [half, half, z], [-half, half, z]],
        ],
        np.float32,
    )
    n = np.zeros_like(c)
    n[..., 2] = 1
    return Mesh(corners=c, normals=n, colors=np.broadcast_to(np.asarray(color, np.float32), c.shape).copy())


def scene_of(hair=None, mesh=None, camera=None, lights=(), resolution=(24, 20)):
    return PreviewScene(
        camera=camera or ortho_camera(12, 10),
        lights=tuple(lights),
        hair=hair if hair is not None else empty_hair(),
        mesh=mesh if mesh is not None else empty_mesh(),
        resolution=resolution,
    )


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ------------------------------------------------------------------------------------------
# twins: shading, PCF, hashing


def np_terms(t, lv, v, b1, b2, p1, p2):
    """Kajiya-Kay diffuse and the two shifted highlights, written out (rows of T, L, V)."""
    si = np.clip((t * lv).sum(-1), -1, 1)
    sr = np.clip((t * v).sum(-1), -1, 1)
    ci, cr = np.sqrt(np.maximum(0, 1 - si**2)), np.sqrt(np.maximum(0, 1 - sr**2))
    cos_sum, sin_sum = ci * cr - si * sr, si * cr + ci * sr
    x1 = cos_sum * np.cos(2 * b1) + sin_sum * np.sin(2 * b1)
    x2 = cos_sum * np.cos(2 * b2) + sin_sum * np.sin(2 * b2)
    with np.errstate(invalid="ignore"):
        s1 = np.where(x1 > 0, np.minimum(x1, 1) ** p1, 0.0)
        s2 = np.where(x2 > 0, np.minimum(x2, 1) ** p2, 0.0)
    return np.stack([ci, s1, s2], axis=-1)


def np_pcf(smap, clip, depth_row, params, taps, p):
    res = smap.shape[0]
    h = clip @ np.append(p, 1.0)
    if h[3] <= 0:
        return 1.0
    depth = -(depth_row[:3] @ p + depth_row[3])
    u, v = (h[0] / h[3] + 1) * 0.5 * res, (1 - h[1] / h[3]) * 0.5 * res
    limit = depth - (params[shadow_kernels.P_BIAS0] + params[shadow_kernels.P_BIAS1] * depth)
    sigma, occluded = params[shadow_kernels.P_SIGMA], 0.0
    for ox, oy in taps:
        fu, fv = u + ox, v + oy
        if fu < 0 or fv < 0 or fu >= res or fv >= res:
            continue
        d = limit - smap[int(fv), int(fu)]
        if d > 0:
            occluded += 1.0 if sigma <= 0 else 1 - math.exp(-min(sigma * d, shadow_kernels.ABSORBED))
    return 1 - occluded / len(taps)


def np_strip_coverage(d, width, nx, ny, steps=800):
    """Area of the unit box at distance d inside the strip, by midpoint integration over the box."""
    a = (np.arange(steps) + 0.5) / steps - 0.5
    offsets = a[:, None] * nx + a[None, :] * ny
    return float((np.abs(d + offsets) < 0.5 * width).mean())


def test_strip_coverage_is_the_exact_box_area():
    from hairtool.kernels.raster_hair import strip_coverage

    for angle in (0.0, 10.0, 30.0, 45.0, 90.0):
        nx, ny = math.cos(math.radians(angle)), math.sin(math.radians(angle))
        for width in (1.0, 1.7, 3.0):
            for d in (-2.0, -0.9, 0.0, 0.25, 1.3):
                assert strip_coverage(d, width, nx, ny) == pytest.approx(
                    np_strip_coverage(d, width, nx, ny), abs=3e-3
                )


M64 = (1 << 64) - 1


def np_mix64(x):
    x &= M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & M64
    return x ^ (x >> 31)


# ------------------------------------------------------------------------------------------
# shading invariants


@pytest.fixture(scope="module")
def directions():
    rng = np.random.default_rng(7)
    t, lv, v = (unit(rng.normal(size=(4000, 3))) for _ in range(3))
    # hard cases: light and view along the tangent, slightly over unit length (|T.L| > 1 by rounding)
    t[:4] = [[0, 1, 0]] * 4
    lv[0], lv[1] = [0, 1 + 1e-7, 0], [0, -1 - 1e-7, 0]
    v[2], v[3] = [0, 1 + 1e-7, 0], [0, -1, 0]
    return t, lv, v


def test_shading_terms_lie_in_unit_interval_and_match_twin(directions):
    t, lv, v = directions
    out = R.shading_terms(t, lv, v, primary_shift=5, secondary_shift=10, p1=80, p2=20)
    assert np.isfinite(out).all()
    assert out.min() >= 0 and out.max() <= 1
    want = np_terms(t, lv, v, math.radians(5), -math.radians(10), 80, 20)
    np.testing.assert_allclose(out, want, atol=1e-12)
    # light along the tangent: no diffuse, and no NaN anywhere
    assert out[0, 0] == 0 and out[1, 0] == 0


def test_swapping_light_and_view_changes_nothing(directions):
    t, lv, v = directions
    a = R.shading_terms(t, lv, v, primary_shift=4, secondary_shift=8)
    b = R.shading_terms(t, v, lv, primary_shift=4, secondary_shift=8)
    np.testing.assert_allclose(a[:, 1:], b[:, 1:], atol=1e-12)
    # the diffuse term is sin(T, L): it reads the light only
    np.testing.assert_allclose(a[:, 0], np.sqrt(np.maximum(0, 1 - np.clip((t * lv).sum(-1), -1, 1) ** 2)))


def test_flipping_the_tangent_changes_nothing(directions):
    t, lv, v = directions
    np.testing.assert_allclose(R.shading_terms(-t, lv, v), R.shading_terms(t, lv, v), atol=1e-12)
    # with shifted highlights, flipping root and tip mirrors the shifts
    a = R.shading_terms(-t, lv, v, primary_shift=4, secondary_shift=8)
    b = R.shading_terms(t, lv, v, primary_shift=-4, secondary_shift=-8)
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_highlight_peaks_on_the_mirror_cone():
    t = np.array([0.0, 1.0, 0.0])
    lv = unit([1.0, 0.6, 0.3])
    # the mirror cone: every V with T.V = -T.L; L mirrored through the plane normal to T is on it
    mirror = lv - 2 * (t @ lv) * t
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    axis_a, axis_b = unit(np.cross(t, [0, 0, 1.0])), np.array([0, 0, 1.0])
    s_r = -(t @ lv)
    cone = s_r * t + math.sqrt(1 - s_r**2) * (
        np.outer(np.cos(angles), axis_a) + np.outer(np.sin(angles), axis_b)
    )
    on_cone = R.shading_terms(np.tile(t, (65, 1)), np.tile(lv, (65, 1)), np.vstack([mirror, cone]), p1=50)
    np.testing.assert_allclose(on_cone[:, 1], 1.0, atol=1e-12)
    # and everywhere off the cone it is lower: the peak over a dense sphere of views is on the cone
    rng = np.random.default_rng(3)
    views = unit(rng.normal(size=(200_000, 3)))
    spec = R.shading_terms(np.tile(t, (len(views), 1)), np.tile(lv, (len(views), 1)), views, p1=50)[:, 1]
    best = views[np.argmax(spec)]
    assert abs(best @ t + lv @ t) < 0.01


@pytest.mark.parametrize("theta_i", [-30.0, 0.0, 20.0])
def test_highlights_move_toward_tip_and_root_by_the_shifts(theta_i):
    """T = +Y points to the tip; the primary peaks at half-angle +shift1, the secondary at -shift2."""
    shift1, shift2 = 6.0, 11.0
    theta_r = np.radians(np.linspace(-89, 89, 35601))  # 0.005 degree steps
    ti = math.radians(theta_i)
    lv = np.tile([math.cos(ti), math.sin(ti), 0.0], (len(theta_r), 1))
    v = np.stack([np.cos(theta_r), np.sin(theta_r), np.zeros_like(theta_r)], axis=1)
    t = np.tile([0.0, 1.0, 0.0], (len(theta_r), 1))
    out = R.shading_terms(t, lv, v, primary_shift=shift1, secondary_shift=shift2, p1=40, p2=40)
    half1 = (theta_i + math.degrees(theta_r[np.argmax(out[:, 1])])) / 2
    half2 = (theta_i + math.degrees(theta_r[np.argmax(out[:, 2])])) / 2
    assert half1 == pytest.approx(shift1, abs=0.01)  # toward the tip
    assert half2 == pytest.approx(-shift2, abs=0.01)  # toward the root
    unshifted = R.shading_terms(t, lv, v, p1=40)
    assert (theta_i + math.degrees(theta_r[np.argmax(unshifted[:, 1])])) / 2 == pytest.approx(0.0, abs=0.01)


# ------------------------------------------------------------------------------------------
# PCF


def _plane_shadow(taps, sigma=0.0, resolution=256):
    light = Light(kind="distant", direction=(0.0, 0.0, -1.0))
    mesh = quad(0.0, 10.0)
    lo, hi = np.array([-10.0, -10.0, -3.0]), np.array([10.0, 10.0, 3.0])
    view = R.make_view(R.light_camera(light, lo, hi), resolution, resolution)
    smap = R.render_shadow_map(empty_hair(), mesh, view, 64)
    settings = PreviewSettings(shadow_taps=taps)
    params = R.shadow_params(view, settings, sigma)
    offsets = shadow_kernels.pcf_taps(taps) * params[shadow_kernels.P_RADIUS]
    return smap, view, params, offsets


def _pcf(points, smap, view, params, offsets):
    out = np.empty(len(points))
    pts = np.ascontiguousarray(points, dtype=np.float32)
    shadow_kernels.points_visibility_kernel(pts, smap, view.clip, view.depth_row, params, offsets, out)
    return out


@pytest.mark.parametrize("taps", [1, 4, 16, 36])
def test_pcf_of_an_unoccluded_plane_is_one_and_of_an_occluded_point_zero(taps):
    smap, view, params, offsets = _plane_shadow(taps)
    rng = np.random.default_rng(taps)
    xy = rng.uniform(-8, 8, size=(500, 2))
    on_plane = np.column_stack([xy, np.zeros(500)])
    above = np.column_stack([xy, np.full(500, 2.0)])
    below = np.column_stack([xy, np.full(500, -1.0)])
    assert (_pcf(on_plane, smap, view, params, offsets) == 1.0).all()
    assert (_pcf(above, smap, view, params, offsets) == 1.0).all()
    assert (_pcf(below, smap, view, params, offsets) == 0.0).all()


def test_absorption_weighted_pcf_weighs_by_depth_behind_the_first_occluder():
    sigma = 0.7
    smap, view, params, offsets = _plane_shadow(16, sigma)
    bias = params[shadow_kernels.P_BIAS0]
    for d in (0.25, 1.0, 2.5):
        vis = _pcf(np.array([[1.0, -2.0, -d]]), smap, view, params, offsets)[0]
        assert vis == pytest.approx(math.exp(-sigma * (d - bias)), rel=3e-6)


def test_pcf_matches_twin_and_taps_are_a_disk():
    rng = np.random.default_rng(5)
    smap = rng.uniform(5, 15, size=(64, 64)).astype(np.float32)
    smap[rng.random((64, 64)) < 0.2] = np.inf
    view = R.make_view(ortho_camera(8, 8, eye_z=20.0, near=1, far=40), 64, 64)
    for sigma in (0.0, 0.4):
        params = np.array([0.0, 0.05, 0.0, 2.0, sigma])
        offsets = shadow_kernels.pcf_taps(9) * 2.0
        pts = np.column_stack([rng.uniform(-9, 9, (300, 2)), rng.uniform(-5, 10, 300)])
        got = _pcf(pts, smap, view, params, offsets)
        want = [
            np_pcf(smap, view.clip, view.depth_row, params, offsets, p.astype(np.float32).astype(np.float64))
            for p in pts
        ]
        np.testing.assert_allclose(got, want, atol=1e-12 if sigma == 0 else 3e-6)  # exp_neg: rel. 3e-6
    x = np.linspace(0, shadow_kernels.ABSORBED, 20001)
    approx = np.array([shadow_kernels.exp_neg(v) for v in x[::50]])
    np.testing.assert_allclose(approx, np.exp(-x[::50]), rtol=4e-6)
    for n in (1, 7, 36):
        taps = shadow_kernels.pcf_taps(n)
        assert taps.shape == (n, 2) and (taps[0] == 0).all()
        assert np.linalg.norm(taps, axis=1).max() <= 1 + 1e-12
        np.testing.assert_array_equal(taps, shadow_kernels.pcf_taps(n))
    with pytest.raises(ValueError):
        shadow_kernels.pcf_taps(37)


# ------------------------------------------------------------------------------------------
# coverage


def _ribbon(width_px, angle_deg, length_px=80.0, segments=7):
    """A straight strand through the centre (1 scene unit = 1 pixel), at y offset 0.3."""
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a), 0.0])
    s = np.linspace(-0.5, 0.5, segments + 1)[:, None] * length_px
    pts = s * d + np.array([0.2, 0.3, 0.0])
    return scene_of(make_hair([pts], widths=width_px), camera=ortho_camera(50), resolution=(100, 100))


@pytest.mark.parametrize("width_px", [0.3, 2.5])
@pytest.mark.parametrize("angle", [0.0, 30.0, 45.0, 80.0])
def test_analytic_coverage_equals_the_ribbon_area_at_every_sample_count(width_px, angle):
    scene = _ribbon(width_px, angle)
    area = width_px * 80.0
    for n in (1, 2, 3):
        fb = R.render(scene, replace(QUIET, samples=n, blending="kbuffer"))
        assert fb.rgba[..., 3].sum() == pytest.approx(area, rel=0.01)


@pytest.mark.parametrize("width_px", [0.3, 2.5])
def test_alpha_to_coverage_converges_to_the_ribbon_area(width_px):
    area = width_px * 80.0
    errors = []
    for n in (1, 2, 4, 8):
        err = []
        for angle in (0.0, 17.0, 30.0, 45.0, 80.0):
            fb = R.render(_ribbon(width_px, angle), replace(QUIET, samples=n, blending="alpha_to_coverage"))
            err.append(abs(fb.rgba[..., 3].sum() - area) / area)
        errors.append(float(np.mean(err)))
    assert errors[-1] < 0.03
    assert errors[-1] < errors[0]


def test_subpixel_strands_keep_their_coverage_as_alpha():
    """A 0.2 px strand: every pixel it crosses gets alpha ~0.2 (not 0 or 1)."""
    fb = R.render(_ribbon(0.2, 0.0), replace(QUIET, samples=1, blending="kbuffer"))
    alpha = fb.rgba[..., 3]
    column = alpha[:, 50]
    assert column.max() < 0.21 and column.sum() == pytest.approx(0.2, rel=1e-3)


# ------------------------------------------------------------------------------------------
# the rasterizer against a naive per-sample twin


def np_segment_screen(a, screen, points, widths, view, clip, depth_row):
    near, far = view[2], view[3]
    za, zb = float(screen[a, 2]), float(screen[a + 1, 2])
    x0, y0, w0 = (float(v) for v in screen[a, [0, 1, 3]])
    x1, y1, w1 = (float(v) for v in screen[a + 1, [0, 1, 3]])
    if not ((za >= near or zb >= near) and (za <= far or zb <= far) and (w0 > 0 or w1 > 0)):
        return None
    if not np.isfinite([x0, y0, x1, y1, w0, w1]).all():
        return None
    ta, tb = 0.0, 1.0
    if za < near or zb < near:
        f = (near - za) / (zb - za)
        p = points[a].astype(np.float64) + f * (points[a + 1].astype(np.float64) - points[a])
        h = clip @ np.append(p, 1.0)
        inv = 1.0 / h[3] if h[3] > 0 else 0.0
        sx, sy = (h[0] * inv + 1) * 0.5 * view[0], (1 - h[1] * inv) * 0.5 * view[1]
        depth = max(-(depth_row[:3] @ p + depth_row[3]), near)
        wc = (float(widths[a]) + f * (float(widths[a + 1]) - float(widths[a]))) * view[5] * inv
        if za < near:
            x0, y0, za, w0, ta = sx, sy, depth, wc, f
        else:
            x1, y1, zb, w1, tb = sx, sy, depth, wc, f
    return x0, y0, za, w0, x1, y1, zb, w1, ta, tb


def np_fragments(hair, screen, view, clip, depth_row, kbuffer, w_s, h_s):
    """Every (sample index, depth, alpha, segment, u) in segment order, by the documented rules
    (strip_coverage, the exact box area, is checked against integration on its own)."""
    from hairtool.kernels.raster_hair import strip_coverage

    out = []
    persp = view[4] > 0
    for k in range(hair.num_segments):
        a = int(hair.segment_start[k])
        seg = np_segment_screen(a, screen, hair.points, hair.widths, view, clip, depth_row)
        if seg is None:
            continue
        x0, y0, z0, w0, x1, y1, z1, w1, ta, tb = seg
        dx, dy = x1 - x0, y1 - y0
        if dx * dx + dy * dy < 1e-12:
            continue
        x_major = abs(dx) >= abs(dy)
        uu0, vv0, du, dv = (x0, y0, dx, dy) if x_major else (y0, x0, dy, dx)
        stretch = math.sqrt(dx * dx + dy * dy) / abs(du)
        cands = []
        last = bool(hair.segment_last[k])
        if max(w0, w1) * stretch <= 1.0:  # thin: one (box) or two (tent) samples per column, owned by t
            for ix in range(w_s):
                for iy in range(h_s):
                    iu, iv = (ix, iy) if x_major else (iy, ix)
                    vc = vv0 + (iu + 0.5 - uu0) * (dv / du)
                    if kbuffer:
                        r0 = math.floor(vc - 0.5)
                        f = vc - 0.5 - r0
                        weight = 1 - f if iv == r0 else (f if iv == r0 + 1 else 0.0)
                    else:
                        weight = 1.0 if iv == math.floor(vc) else 0.0
                    t = ((ix + 0.5 - x0) * dx + (iy + 0.5 - y0) * dy) / (dx * dx + dy * dy)
                    if weight > 0 and 0 <= t <= 1 and (t < 1 or last):
                        cands.append(((ix, iy), (w0 + t * (w1 - w0)) * stretch * weight, t))
        else:  # wide: every sample, perpendicular ownership and distance
            nx, ny = -dy / math.hypot(dx, dy), dx / math.hypot(dx, dy)
            for iy in range(h_s):
                for ix in range(w_s):
                    qx, qy = ix + 0.5 - x0, iy + 0.5 - y0
                    t = (qx * dx + qy * dy) / (dx * dx + dy * dy)
                    if t < 0 or t > 1 or (t == 1 and not last):
                        continue
                    d, w = qx * nx + qy * ny, w0 + t * (w1 - w0)
                    cov = strip_coverage(d, max(w, 1.0), nx, ny)
                    if cov > 0:
                        cands.append(((ix, iy), min(w, 1.0) * cov, t))
        c = int(hair.segment_curve[k])
        for (ix, iy), alpha, tt in cands:
            if not (0 <= ix < w_s and 0 <= iy < h_s) or alpha <= 0:
                continue
            if persp:
                z = 1.0 / (1 / z0 + tt * (1 / z1 - 1 / z0))
                tw = tt * (1 / z1) * z
            else:
                z, tw = z0 + tt * (z1 - z0), tt
            out.append((iy * w_s + ix, z, alpha * float(hair.opacity[c]), k, ta + tw * (tb - ta)))
    return out


def np_shade_hair(hair, k, u, eye, persp, lights, settings):
    a, c = int(hair.segment_start[k]), int(hair.segment_curve[k])
    p = hair.points[a] + u * (hair.points[a + 1].astype(np.float64) - hair.points[a])
    t = unit(hair.tangents[a] + u * (hair.tangents[a + 1].astype(np.float64) - hair.tangents[a]))
    v = unit(eye - p) if persp else eye
    base = hair.colors[c].astype(np.float64)
    rgb = settings.ambient * base
    for light in lights:
        lv = -unit(light.direction)
        d, s1, s2 = np_terms(
            t,
            lv,
            v,
            math.radians(settings.primary_shift),
            -math.radians(settings.secondary_shift),
            settings.primary_exponent,
            settings.secondary_exponent,
        )
        e = np.asarray(light.color) * light.intensity
        rgb = rgb + e * (
            settings.diffuse * d * base
            + settings.primary_strength * s1 * np.asarray(settings.primary_color)
            + settings.secondary_strength * s2 * np.asarray(settings.secondary_tint) * base
        )
    return rgb


def np_render(scene, settings):
    """The whole picture by brute force: fragments per sample, sorted or dithered, shaded, box-filtered."""
    plan = plan_render(scene, settings)
    n, (w, h) = plan.samples, scene.resolution
    kbuffer = plan.blending == "kbuffer"
    view = R.make_view(scene.camera, w * n, h * n)
    screen = R.project_hair(scene.hair, view)
    persp, eye = view.persp, view.eye()
    hair = scene.hair
    # opaque triangles
    mesh_z = np.full(w * n * h * n, np.inf)
    tri_screen, corners, normals, colors = R.clip_triangles(scene.mesh, view)
    mesh_rgb = np.zeros((len(mesh_z), 3))
    for f in range(len(tri_screen)):
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = tri_screen[f]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        for iy in range(h * n):
            for ix in range(w * n):
                px, py = ix + 0.5, iy + 0.5
                wa = ((bx - px) * (cy - py) - (by - py) * (cx - px)) / area
                wb = ((cx - px) * (ay - py) - (cy - py) * (ax - px)) / area
                wc = 1 - wa - wb
                if min(wa, wb, wc) < 0:
                    continue
                s_ = wa / az + wb / bz + wc / cz if persp else None
                z = 1 / s_ if persp else wa * az + wb * bz + wc * cz
                bary = np.array([wa / az, wb / bz, wc / cz]) / s_ if persp else np.array([wa, wb, wc])
                s = iy * w * n + ix
                if z < mesh_z[s]:
                    mesh_z[s] = z
                    p, nrm = bary @ corners[f], unit(bary @ normals[f])
                    v = unit(eye - p) if persp else eye
                    nrm = -nrm if nrm @ v < 0 else nrm
                    rgb = settings.ambient * (bary @ colors[f])
                    for light in scene.lights:
                        rgb = rgb + np.asarray(light.color) * light.intensity * max(
                            0.0, nrm @ -unit(light.direction)
                        ) * (bary @ colors[f])
                    mesh_rgb[s] = rgb
    # hair fragments per sample, in segment order
    per_sample = {}
    for s, z, alpha, k, u in np_fragments(
        hair, screen, view.params, view.clip, view.depth_row, kbuffer, w * n, h * n
    ):
        if z >= mesh_z[s] or z < view.params[2] or z > view.params[3] or alpha < 1 / 1024:
            continue
        per_sample.setdefault(s, []).append((z, alpha, k, u))
    vertex_rgb = np.array(
        [np_shade_hair(hair, k, 0.0, eye, persp, scene.lights, settings) for k in range(hair.num_segments)]
    )
    vertex_rgb_end = np.array(
        [np_shade_hair(hair, k, 1.0, eye, persp, scene.lights, settings) for k in range(hair.num_segments)]
    )
    sample_rgba = np.zeros((len(mesh_z), 4))
    for s in range(len(mesh_z)):
        frags = per_sample.get(s, [])
        rgb, trans = np.zeros(3), 1.0
        if not kbuffer:
            ix, iy = s % (w * n), s // (w * n)
            best = None
            for z, alpha, k, u in frags:
                sid = int(hair.strand_ids[hair.segment_curve[k]])
                pixel = (iy // n) * w + ix // n
                hsh = np_mix64((sid * 0x9E3779B97F4A7C15 + settings.seed + pixel * 0xD1B54A32D192ED03) & M64)
                thr = ((iy % n) * n + ix % n) + float(hsh >> 11) * (n * n / 9007199254740992.0)
                thr = thr - n * n if thr >= n * n else thr
                if alpha * n * n > thr and (best is None or z < best[0]):
                    best = (z, k, u)
            if plan.blending == "analytic" and frags:
                # every fragment covers 1 - alpha of what is left; the colour the passing one's, else
                # the nearest's (saturated below 1/256: covered)
                trans = float(np.prod([1.0 - min(f[1], 1.0) for f in frags]))
                trans = 0.0 if trans < 1 / 256 else trans
                z, k, u = best if best is not None else min((f[0], f[2], f[3]) for f in frags)
                rgb = (1 - trans) * np_shade_hair(hair, k, u, eye, persp, scene.lights, settings)
            elif best is not None:
                rgb, trans = np_shade_hair(hair, best[1], best[2], eye, persp, scene.lights, settings), 0.0
        else:
            order = sorted(range(len(frags)), key=lambda i: (frags[i][0], i))
            front, tail = order[: settings.kbuffer_size], order[settings.kbuffer_size :]
            for i in front:
                z, alpha, k, u = frags[i]
                rgb = rgb + trans * alpha * np_shade_hair(hair, k, u, eye, persp, scene.lights, settings)
                trans *= 1 - alpha
            if tail:
                alphas = np.array([frags[i][1] for i in tail])
                cols = np.array(
                    [
                        vertex_rgb[frags[i][2]]
                        + frags[i][3] * (vertex_rgb_end[frags[i][2]] - vertex_rgb[frags[i][2]])
                        for i in tail
                    ]
                )
                tail_alpha = 1 - np.prod(1 - alphas)
                rgb = rgb + trans * tail_alpha * (alphas @ cols) / alphas.sum()
                trans *= 1 - tail_alpha
        if trans > 0 and np.isfinite(mesh_z[s]):
            rgb, trans = rgb + trans * mesh_rgb[s], 0.0
        sample_rgba[s] = [*rgb, 1 - trans]
    img = sample_rgba.reshape(h, n, w, n, 4).mean(axis=(1, 3))
    return img


def _twin_scene(perspective: bool, opacity: float):
    rng = np.random.default_rng(11)
    strands = []
    for _ in range(5):  # thin strands across the picture, a few vertices each
        start = rng.uniform([-10, -8, -2], [-4, 8, 2])
        strands.append(start + np.cumsum(rng.uniform([2, -2, -1], [5, 2, 1], size=(4, 3)), axis=0))
    strands.append(np.array([[-6.0, -6.0, 1.0], [0.0, -1.0, 0.5], [6.0, 5.0, -0.5]]))  # wide strand
    strands.append(np.array([[-8.0, 6.0, 0.0], [8.0, 6.5, 0.0]]))  # zero width
    widths = [0.3, 0.45, 0.2, 0.6, 0.35, 3.0, 0.0]
    colors = rng.uniform(0.2, 0.9, size=(7, 3))
    hair = make_hair(strands, widths=widths, colors=colors, opacity=opacity)
    tri = Mesh(
        corners=np.array([[[-2, -9, -1.5], [9, -9, -1.5], [9, 2, -1.5]]], np.float32),
        normals=np.tile(np.array([0, 0, 1], np.float32), (1, 3, 1)),
        colors=np.full((1, 3, 3), 0.6, np.float32),
    )
    camera = persp_camera(eye=(0, 0, 30), near=5.0) if perspective else ortho_camera(12, 10)
    light = Light(kind="distant", direction=tuple(-unit([0.3, 0.8, 0.6])), shadow=False, intensity=0.9)
    return scene_of(hair, tri, camera, (light,), resolution=(24, 20))


@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize(
    ("blending", "opacity", "samples"),
    [
        ("alpha_to_coverage", 1.0, 1),
        ("alpha_to_coverage", 0.8, 2),
        ("analytic", 1.0, 1),
        ("analytic", 0.8, 2),
        ("kbuffer", 0.7, 1),
        ("kbuffer", 1.0, 2),
    ],
)
def test_rasterizer_matches_naive_twin(perspective, blending, opacity, samples):
    scene = _twin_scene(perspective, opacity)
    settings = replace(QUIET, samples=samples, blending=blending, kbuffer_size=2)
    fb = R.render(scene, settings)
    want = np_render(scene, settings)
    assert fb.rgba[..., 3].max() > 0.5  # something was drawn
    np.testing.assert_allclose(fb.rgba, want, atol=2e-5)


def test_front_to_back_is_a_stable_bucket_sort_of_the_tile_list():
    from hairtool.kernels.raster_hair import front_to_back

    rng = np.random.default_rng(4)
    key = rng.uniform(5.0, 50.0, 400).astype(np.float32)
    key[[3, 77]] = np.nan
    key[[5, 6, 7]] = key[8]  # equal keys keep their list order
    items = rng.permutation(400).astype(np.int32)
    first, count, nb = 20, 300, 16
    buckets = np.zeros(nb + 1, np.int64)
    order = np.full(count, -1, np.int32)
    front_to_back(items, first, count, key, buckets, order)
    mine = items[first : first + count]
    k = key[mine]
    finite = np.isfinite(k)
    lo, hi = k[finite].min(), k[finite].max()
    scaled = np.nan_to_num(k - lo) * ((nb - 1) / (hi - lo))
    bucket = np.where(finite, np.clip(scaled.astype(np.int64), 0, nb - 1), nb - 1)
    np.testing.assert_array_equal(order, mine[np.argsort(bucket, kind="stable")])
    ordered = key[order]
    assert (np.diff(ordered[np.isfinite(ordered)]) > -(hi - lo) / (nb - 1)).all()  # nearest first, per bucket


@pytest.mark.parametrize("perspective", [False, True])
def test_front_to_back_order_changes_no_pixel(perspective, monkeypatch):
    """Alpha to coverage keeps the nearest fragment that passes its threshold, whatever the order the
    tile's runs come in: taking them front to back (to fail most depth tests early) gives the same image."""
    rng = np.random.default_rng(8)
    strands = [s0 + np.cumsum(rng.normal(0, 1.0, (12, 3)), axis=0) for s0 in rng.uniform(-6, 6, (300, 3))]
    hair = make_hair(strands, widths=0.05, colors=rng.uniform(0.2, 0.9, (300, 3)))
    camera = persp_camera(eye=(0, 0, 30), near=5.0) if perspective else ortho_camera(12, 10)
    light = Light(kind="distant", direction=(0.0, -0.6, -0.8), shadow=True, intensity=1.0)
    scene = scene_of(hair, None, camera, (light,), resolution=(96, 80))
    settings = replace(QUIET, samples=2, tile_size=16)
    sorted_fb = R.render(scene, settings)
    monkeypatch.setattr(R, "FRONT_TO_BACK", False)
    plain_fb = R.render(scene, settings)
    assert sorted_fb.rgba[..., 3].mean() > 0.2
    np.testing.assert_array_equal(sorted_fb.rgba, plain_fb.rgba)
    np.testing.assert_array_equal(sorted_fb.depth, plain_fb.depth)


# ------------------------------------------------------------------------------------------
# hard cases


def test_clip_triangles_without_a_cut_keeps_the_mesh_arrays():
    """A view that cuts no triangle returns the mesh's own corner arrays (made once per mesh: the same
    objects for every view) and the projection of the general path, bit for bit (the general path
    keeps the uncut triangles first, in order, when another triangle is cut)."""
    rng = np.random.default_rng(12)
    corners = rng.uniform(-3, 3, (40, 3, 3)).astype(np.float32)
    normals = rng.normal(size=(40, 3, 3)).astype(np.float32) * 2.0  # (not unit: normalized)
    colors = rng.uniform(0, 1, (40, 3, 3)).astype(np.float32)
    mesh = Mesh(corners=corners, normals=normals, colors=colors)
    view = R.make_view(persp_camera(eye=(0, 0, 12), near=1.0), 32, 24)
    other = R.make_view(persp_camera(eye=(2, 1, 14), near=1.0), 16, 16)
    fast = R.clip_triangles(mesh, view)
    assert fast[1] is R.mesh_attributes(mesh)[0] and R.clip_triangles(mesh, other)[2] is fast[2]
    behind = np.array([[[0, 0, 11.5], [1, 0, 10], [0, 1, 10]]], np.float32)  # across the near plane
    cut = Mesh(
        corners=np.concatenate([corners, behind]),
        normals=np.concatenate([normals, behind]),
        colors=np.concatenate([colors, behind]),
    )
    general = R.clip_triangles(cut, view)
    assert len(general[0]) > 40
    for a, b in zip(fast, general, strict=True):
        np.testing.assert_array_equal(a, b[:40])
        assert a.dtype == b.dtype and a.flags.c_contiguous


def test_hard_cases_render_finite_and_clip_at_the_near_plane():
    eye = np.array([0.0, 0.0, 10.0])
    strands = [
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, 0.0, 4.0]]),  # end-on: along the view axis
        np.array([[-3.0, 1.0, 20.0], [-3.0, 1.0, 14.0]]),  # wholly behind the camera
        np.array([[2.0, -1.0, 30.0], [2.0, -1.0, 0.0]]),  # from behind the camera across the near plane
        np.array([[-4.0, -4.0, 0.0], [4.0, -4.0, 0.0]]),  # zero width
        np.array([[np.nan, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, np.inf]]),  # not finite
        np.array([[-2.0, 3.0, 0.0], [2.0, 3.0, 0.0]]),  # lit along its tangent
    ]
    hair = make_hair(strands, widths=[0.05, 0.05, 0.05, 0.0, 0.05, 0.05])
    light = Light(kind="distant", direction=(1.0, 0.0, 0.0), shadow=True)
    scene = scene_of(hair, quad(-3.0), persp_camera(eye=tuple(eye), near=1.0), (light,), resolution=(48, 40))
    for settings in (
        replace(QUIET, samples=2),
        replace(QUIET, samples=1, blending="kbuffer", shadow_eval="pixel"),
    ):
        fb = R.render(scene, settings)
        assert np.isfinite(fb.rgba).all()
        assert fb.rgba[..., 3].min() >= 0 and fb.rgba[..., 3].max() <= 1 + 1e-6
    # the crossing strand draws exactly what the strand cut at the near plane draws
    near = 1.0
    cut = np.array([[2.0, -1.0, eye[2] - near], [2.0, -1.0, 0.0]])
    alone = R.render(
        scene_of(make_hair([strands[2]], widths=0.05), None, persp_camera(near=near), resolution=(48, 40)),
        replace(QUIET, samples=2),
    )
    truncated = R.render(
        scene_of(make_hair([cut], widths=0.05), None, persp_camera(near=near), resolution=(48, 40)),
        replace(QUIET, samples=2),
    )
    assert alone.rgba[..., 3].sum() > 0.1
    np.testing.assert_allclose(alone.rgba, truncated.rgba, atol=1e-5)


def test_strands_behind_the_camera_zero_width_and_end_on_draw_nothing():
    behind = make_hair([np.array([[-3.0, 1.0, 20.0], [3.0, 1.0, 14.0]])], widths=0.2)
    zero = make_hair([np.array([[-4.0, -4.0, 0.0], [4.0, -4.0, 0.0]])], widths=0.0)
    end_on = make_hair([np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 3.0]])], widths=0.05)
    for hair in (behind, zero, end_on):
        fb = R.render(scene_of(hair, None, persp_camera(), resolution=(32, 32)), QUIET)
        assert fb.rgba[..., 3].sum() < 1e-3
    # zero-width hair casts no shadow either
    light = Light(kind="distant", direction=(0.0, 0.0, -1.0))
    lview = R.make_view(R.light_camera(light, np.full(3, -5.0), np.full(3, 5.0)), 64, 64)
    assert np.isinf(R.render_shadow_map(zero, empty_mesh(), lview, 64)).all()


def test_empty_scene_renders_the_background_with_only_the_raster_pass():
    light = Light(kind="distant", direction=(0.0, -1.0, 0.0), shadow=True)
    scene = scene_of(lights=(light,))
    plan = plan_render(scene, QUIET)
    assert plan.names == ["raster"]
    fb = R.render(scene, QUIET)
    assert (fb.rgba == 0).all() and np.isinf(fb.depth).all()
    np.testing.assert_allclose(fb.over((0.1, 0.2, 0.3))[0, 0], (0.1, 0.2, 0.3), rtol=1e-6)


def test_bad_settings_are_usage_errors_naming_the_setting():
    from hairtool.errors import UsageError

    for bad, name in (({"shadow_taps": 40}, "shadow_taps"), ({"samples": 0}, "samples"),
                      ({"hair_opacity": float("nan")}, "hair_opacity"), ({"blending": "magic"}, "blending")):  # fmt: skip
        with pytest.raises(UsageError, match=name):
            R.render(_plan_scene(), replace(QUIET, **bad))


# ------------------------------------------------------------------------------------------
# the plan


def _plan_scene(opacity=1.0, lights=None, mesh=True):
    hair = make_hair([np.array([[-5.0, 0.0, 0.0], [5.0, 1.0, 0.0]])], widths=0.3, opacity=opacity)
    if lights is None:
        lights = (Light(kind="distant", direction=(0.0, -1.0, 0.0), shadow=True),)
    return scene_of(hair, quad(-1.0) if mesh else None, lights=lights)


def test_plan_shadow_maps_only_for_shadow_casting_lights():
    shadowed = Light(kind="distant", direction=(0.0, -1.0, 0.0), shadow=True)
    unshadowed = Light(kind="sphere", position=(0.0, 5.0, 5.0), radius=0.5, shadow=False)
    plan = plan_render(_plan_scene(lights=(unshadowed,)), QUIET)
    assert not plan.has("shadow_map") and not plan.has("shadow_vertices") and "shadows" not in plan.effects
    plan = plan_render(_plan_scene(lights=(unshadowed, shadowed)), QUIET)
    assert [p.name for p in plan.passes if p.name.startswith("shadow")] == [
        "shadow_map:1",
        "shadow_vertices:1",
    ]
    assert plan_render(_plan_scene(lights=()), QUIET).names == ["project_hair", "bin", "raster"]
    per_pixel = plan_render(_plan_scene(), replace(QUIET, shadow_eval="pixel"))
    assert per_pixel.has("shadow_map") and not per_pixel.has("shadow_vertices")
    assert "per_pixel_shadows" in per_pixel.effects
    # nothing to cast a shadow: no map even for a shadowed light
    assert not plan_render(scene_of(lights=(shadowed,)), QUIET).has("shadow_map")


def test_plan_sorts_and_absorbs_only_translucent_hair():
    opaque = plan_render(_plan_scene(1.0), QUIET)
    assert opaque.blending == "analytic" and opaque.absorption == 0.0 and not opaque.translucent
    assert "sorting" not in opaque.effects and "absorption" not in opaque.effects
    assert not opaque.has("vertex_shading")
    translucent = plan_render(_plan_scene(0.5), QUIET)
    assert translucent.blending == "kbuffer" and translucent.absorption > 0 and translucent.translucent
    assert {"sorting", "absorption"} <= translucent.effects and translucent.has("vertex_shading")
    # a forced mode wins over the rule; absorption still follows the material
    forced = plan_render(_plan_scene(0.5), replace(QUIET, blending="alpha_to_coverage"))
    assert forced.blending == "alpha_to_coverage" and "absorption" in forced.effects


def test_plan_supersamples_and_jitters_only_when_asked():
    scene = _plan_scene()
    assert "supersample" not in plan_render(scene, replace(QUIET, samples=1)).effects
    assert "supersample" in plan_render(scene, replace(QUIET, samples=2)).effects
    quiet = plan_render(scene, QUIET)
    assert not quiet.has("strand_jitter") and "pixel_noise" not in quiet.effects
    noisy = plan_render(scene, replace(QUIET, jitter_strand=2.0, jitter_pixel=1.0))
    assert noisy.has("strand_jitter") and "pixel_noise" in noisy.effects


def test_render_runs_exactly_the_planned_passes():
    for settings in (QUIET, replace(QUIET, jitter_strand=1.0), replace(QUIET, shadow_eval="pixel")):
        for opacity in (1.0, 0.4):
            scene = _plan_scene(opacity)
            fb = R.render(scene, settings)
            assert [name for name, _ in fb.timings] == plan_render(scene, settings).names
            assert all(seconds >= 0 for _, seconds in fb.timings)


# ------------------------------------------------------------------------------------------
# camera conventions


def test_projection_follows_the_usd_camera():
    cam = Camera(
        world_from_camera=look_at((0, 0, 10), (0, 0, 0), (0, 1, 0)),
        focal_length=50,
        horizontal_aperture=36,
        vertical_aperture=36,
        horizontal_aperture_offset=3.6,
        near=1,
        far=50,
    )
    view = R.make_view(cam, 100, 100)
    hair = make_hair([np.array([[0.0, 0.0, 0.0], [1.8, 1.8, 0.0]])], widths=0.1)
    screen = R.project_hair(hair, view)
    # the film shift of 3.6 (a tenth of the aperture) moves the centre 10 % of the width to the left
    np.testing.assert_allclose(screen[0, :3], [40.0, 50.0, 10.0], atol=1e-4)
    # x_image = f x / z = 50 * 1.8 / 10 = 9 of 18 (half aperture) -> half way to the edge
    np.testing.assert_allclose(screen[1, :2], [40.0 + 25.0, 25.0], atol=1e-4)
    np.testing.assert_allclose(screen[0, 3], 0.1 * 50 / 18 * 50 / 10, rtol=1e-5)  # width in pixels
    # automatic framing keeps the whole box in view
    lo, hi = np.array([-3.0, 10.0, -1.0]), np.array([5.0, 30.0, 2.0])
    auto = R.make_view(auto_camera(lo, hi, "Y", 64, 48), 64, 48)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    s = R.project_hair(make_hair([corners], widths=0.1), auto)
    assert (s[:, 0] > 0).all() and (s[:, 0] < 64).all() and (s[:, 1] > 0).all() and (s[:, 1] < 48).all()


# ------------------------------------------------------------------------------------------
# USD scenes


def _author_scene(path, *, cameras=1, lod=False, render_settings=True):
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdRender

    from hairtool.usd.hair_io import HairLevel, write_hair

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.Xform.Define(stage, "/Groom")
    rng = np.random.default_rng(2)
    n, s = 60, 5
    roots = np.column_stack([rng.uniform(-3, 3, n), np.zeros(n), rng.uniform(-3, 3, n)])
    points = roots[:, None] + np.linspace(0, 4, s)[None, :, None] * np.array([0.0, 1.0, 0.1])
    widths = np.full((n, s), 0.05, np.float32)
    levels = [HairLevel(points=points.astype(np.float32), widths=widths, distance=0.0)]
    if lod:
        levels.append(
            HairLevel(points=points[::3].astype(np.float32), widths=widths[::3] * 1.7, distance=60.0)
        )
    write_hair(stage, "/Groom", levels, curve_type="bspline")
    mesh = UsdGeom.Mesh.Define(stage, "/Groom/scalp")
    mesh.CreatePointsAttr([(-4, 0, -4), (4, 0, -4), (4, 0, 4), (-4, 0, 4)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    for i in range(cameras):
        cam = UsdGeom.Camera.Define(stage, f"/Cam{i}")
        cam.CreateFocalLengthAttr(35.0)
        cam.CreateHorizontalApertureAttr(24.0)
        cam.CreateVerticalApertureAttr(18.0)
        cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500.0))
        UsdGeom.Xformable(cam).AddTranslateOp().Set(Gf.Vec3d(0, 2, 25 + 100 * i))
    sun = UsdLux.DistantLight.Define(stage, "/Sun")
    sun.CreateIntensityAttr(2.0)
    sun.CreateExposureAttr(1.0)
    sun.CreateColorAttr(Gf.Vec3f(1.0, 0.9, 0.8))
    UsdGeom.Xformable(sun).AddRotateXOp().Set(-90.0)  # -Z rotated to -Y: shining straight down
    fill = UsdLux.SphereLight.Define(stage, "/Fill")
    fill.CreateRadiusAttr(0.5)
    UsdLux.ShadowAPI.Apply(fill.GetPrim()).CreateShadowEnableAttr(False)
    UsdGeom.Xformable(fill).AddTranslateOp().Set(Gf.Vec3d(5, 5, 5))
    if render_settings:
        rs = UsdRender.Settings.Define(stage, "/Render/Settings")
        rs.CreateResolutionAttr(Gf.Vec2i(40, 30))
        rs.CreateCameraRel().SetTargets(["/Cam0"])
    stage.GetRootLayer().Save()
    return path


def test_read_scene_honours_camera_lights_and_render_settings(tmp_path):
    from hairtool.usd.scene_io import read_scene

    path = _author_scene(tmp_path / "scene.usda")
    scene, curves, info = read_scene(path)
    assert scene.resolution == (40, 30)
    cam = scene.camera
    assert cam.path == "/Cam0" and cam.focal_length == pytest.approx(35.0)
    assert (cam.horizontal_aperture, cam.vertical_aperture) == pytest.approx((24.0, 18.0))
    assert (cam.near, cam.far) == pytest.approx((0.5, 500.0))
    np.testing.assert_allclose(cam.position, [0, 2, 25], atol=1e-9)
    np.testing.assert_allclose(cam.forward, [0, 0, -1], atol=1e-9)
    sun, fill = sorted(scene.lights, key=lambda light: light.kind)
    assert sun.kind == "distant" and sun.intensity == pytest.approx(4.0) and sun.shadow
    np.testing.assert_allclose(sun.direction, [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(sun.color, [1.0, 0.9, 0.8], atol=1e-6)
    assert fill.kind == "sphere" and not fill.shadow and fill.radius == pytest.approx(0.5)
    np.testing.assert_allclose(fill.position, [5, 5, 5])
    assert info["hair_prims"] == ("/Groom/hair/lod0",) and len(curves) == 1
    assert curves[0].num_curves == 60
    assert scene.mesh.num_triangles == 2
    # flags win over the stage
    scene, _, _ = read_scene(path, resolution=(16, 8), camera="/Cam0")
    assert scene.resolution == (16, 8)


def test_lod_level_follows_camera_distance(tmp_path):
    from hairtool.errors import UsageError
    from hairtool.usd.scene_io import choose_level, read_scene

    path = _author_scene(tmp_path / "lod.usda", cameras=2, lod=True, render_settings=False)
    _near_scene, _, near_info = read_scene(path, camera="/Cam0")
    _far_scene, far_curves, far_info = read_scene(path, camera="/Cam1")
    assert near_info["hair_prims"] == ("/Groom/hair/lod0",) and near_info["lod"] == 0
    assert far_info["hair_prims"] == ("/Groom/hair/lod1",) and far_info["lod"] == 1
    assert far_curves[0].num_curves == 20
    forced = read_scene(path, camera="/Cam1", settings=replace(PreviewSettings(), lod=0))[2]
    assert forced["lod"] == 0
    assert [choose_level([10.0, 20.0], d, 3) for d in (0.0, 10.0, 15.0, 25.0)] == [0, 1, 1, 2]
    with pytest.raises(UsageError, match="2 cameras"):
        read_scene(path)
    with pytest.raises(UsageError, match="no such prim"):  # a flag naming no prim: exit 2
        read_scene(path, camera="/Nope")
    plain = read_scene(path, camera="/Cam0", hair="/Groom/hair/lod1")[2]
    assert plain["hair_prims"] == ("/Groom/hair/lod1",) and plain["lod"] == -1


# ------------------------------------------------------------------------------------------
# the command: sample bake, files, determinism, goldens


@pytest.fixture(scope="module")
def sample_bake(tmp_path_factory):
    from hairtool.api import bake

    out = tmp_path_factory.mktemp("preview") / "baked.usdc"
    bake(SAMPLE, out, overrides={"children.count": 1500})
    return out


GOLDEN_SETTINGS = PreviewSettings(resolution=(96, 96), samples=2, shadow_resolution=256)  # opaque hair
#: The translucent goldens' hair opacity where displayOpacity is absent (the default before issue 15).
TRANSLUCENT = replace(GOLDEN_SETTINGS, hair_opacity=0.7)


def test_preview_writes_png_and_exr_and_reports_its_passes(sample_bake, tmp_path):
    from hairtool.image import read_image

    settings = replace(GOLDEN_SETTINGS, depth_output=True)
    report = R.preview(sample_bake, tmp_path / "hair.exr", settings=settings)
    json.dumps(report)
    assert report["output"] == [str(tmp_path / "hair.exr"), str(tmp_path / "hair_depth.exr")]
    assert [p["name"] for p in report["passes"]] == [p["name"] for p in report["plan"]["passes"]]
    assert all(p["seconds"] >= 0 for p in report["passes"])
    assert (
        report["camera"]["path"] == "(automatic framing)"
        and report["lights"][0]["path"] == "(default key light)"
    )
    # the bake's hair goes below hairtool's prim (recipe output.prim; README "Output")
    assert report["hair"]["prims"] == ["/Groom/hairtool/hair/lod0"] and report["counts"]["strands"] == 1500
    rgba = read_image(tmp_path / "hair.exr")
    depth = read_image(tmp_path / "hair_depth.exr")
    assert rgba.shape == (96, 96, 4) and depth.shape == (96, 96, 1)
    covered = rgba[..., 3] > 0
    assert (
        covered.mean() > 0.05 and np.isfinite(depth[covered, 0]).all() and np.isinf(depth[~covered, 0]).all()
    )
    png = R.preview(sample_bake, tmp_path / "hair.png", settings=settings)
    assert png["output"] == [str(tmp_path / "hair.png")]
    assert read_image(tmp_path / "hair.png").shape == (96, 96, 3)


def test_same_input_same_bytes_whatever_the_thread_count(sample_bake, tmp_path):
    settings = replace(GOLDEN_SETTINGS, hair_opacity=1.0)
    R.preview(sample_bake, tmp_path / "a.png", settings=settings)
    R.preview(sample_bake, tmp_path / "b.png", settings=settings)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    threads = numba.get_num_threads()
    try:
        images = []
        for count in sorted({1, threads}):
            numba.set_num_threads(count)
            R.preview(sample_bake, tmp_path / f"t{count}.exr", settings=TRANSLUCENT)
            images.append((tmp_path / f"t{count}.exr").read_bytes())
        assert all(image == images[0] for image in images)
    finally:
        numba.set_num_threads(threads)


@pytest.mark.parametrize(
    ("name", "settings"),
    [
        ("preview_sample_translucent", TRANSLUCENT),  # k-buffer, absorption, 2 x 2
        ("preview_sample_opaque", replace(GOLDEN_SETTINGS, shadow_taps=36)),  # alpha to coverage
        ("preview_sample_per_pixel", replace(TRANSLUCENT, samples=1, shadow_eval="pixel", shadow_taps=4)),
    ],
)
def test_golden_images_of_the_sample_bake(sample_bake, tmp_path, regen_golden, name, settings):
    from hairtool.image import read_image

    R.preview(sample_bake, tmp_path / "g.exr", settings=settings)
    assert_golden(name, {"rgba": read_image(tmp_path / "g.exr")}, rtol=0, atol=2e-3, regen=regen_golden)


def test_golden_image_of_a_real_asset(tmp_path, regen_golden):
    from hairtool.image import read_image

    path = asset_path("sintel_lite")
    settings = replace(GOLDEN_SETTINGS, shadow_resolution=512)
    report = R.preview(path, tmp_path / "sintel.exr", hair="/Groom/reference_hair", settings=settings)
    assert report["counts"]["strands"] == 11400 and report["counts"]["triangles"] == 5952
    # no displayOpacity on the asset: opaque hair (USD's 1), alpha to coverage, no translucent pass
    assert not report["plan"]["translucent"] and report["plan"]["blending"] == "analytic"
    assert "vertex_shading" not in [p["name"] for p in report["passes"]]
    assert_golden(
        "preview_real_asset_bust",
        {"rgba": read_image(tmp_path / "sintel.exr")},
        rtol=0,
        atol=2e-3,
        regen=regen_golden,
    )


def test_jitter_rotation_matches_libm_and_the_direct_shift():
    """The shifted half-angles are rotations of precomputed cos/sin by the jitter: cos_sin (a
    polynomial below SMALL_ANGLE) agrees with libm, and the rotated terms with the direct ones."""
    xs = np.concatenate([np.linspace(-0.3, 0.3, 2001), [0.0, shade_kernels.SMALL_ANGLE * (1 - 1e-12)]])
    got = np.array([shade_kernels.cos_sin(x) for x in xs])
    np.testing.assert_allclose(got[:, 0], np.cos(xs), rtol=0, atol=3e-13)
    np.testing.assert_allclose(got[:, 1], np.sin(xs), rtol=0, atol=3e-13)
    m = R.pack_material(PreviewSettings(primary_shift=5.0, secondary_shift=9.0))
    rng = np.random.default_rng(3)
    for _ in range(200):
        t, light, v = (x / np.linalg.norm(x) for x in rng.normal(size=(3, 3)))
        jitter = rng.uniform(-0.2, 0.2)
        b1 = m[shade_kernels.M_SHIFT1] + jitter
        b2 = -m[shade_kernels.M_SHIFT2] + jitter
        want = shade_kernels.kajiya_kay_terms(*t, *light, *v, b1, b2, 80.0, 20.0)
        cj, sj = np.cos(2 * jitter), np.sin(2 * jitter)
        c1 = m[shade_kernels.M_COS1] * cj - m[shade_kernels.M_SIN1] * sj
        s1 = m[shade_kernels.M_SIN1] * cj + m[shade_kernels.M_COS1] * sj
        c2 = m[shade_kernels.M_COS2] * cj - m[shade_kernels.M_SIN2] * sj
        s2 = m[shade_kernels.M_SIN2] * cj + m[shade_kernels.M_COS2] * sj
        got = shade_kernels.kajiya_kay_rotated(*t, *light, *v, c1, s1, c2, s2, 80.0, 20.0)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


def test_triangles_sharing_an_edge_leave_no_crack():
    """Rectangles split on their diagonal at coordinates that are not exact in binary (a projected
    grid): every sample centre inside the rectangle is covered (the diagonal's centres were once
    missed by both triangles, each edge function rounding to a tiny negative)."""
    from hairtool.kernels.raster_hair import raster_triangles_in_tile

    rng = np.random.default_rng(2)
    n = 48
    for _ in range(200):
        x0, y0 = rng.integers(0, 10) / 3, rng.integers(0, 10) / 3
        w = rng.integers(6, 30)
        h = w * rng.choice([1, 2]) // rng.choice([1, 2])
        step = rng.choice([1 / 3, 2 / 3, 1 / 7, 0.1]) * 3
        x1, y1 = x0 + w * step, y0 + h * step
        tris = np.ones((2, 3, 3))
        tris[0, :, :2] = [(x0, y0), (x1, y0), (x1, y1)]
        tris[1, :, :2] = [(x0, y0), (x1, y1), (x0, y1)]
        if rng.random() < 0.5:  # the other winding
            tris = tris[:, ::-1].copy()
        z = np.full(n * n, np.inf)
        tid = np.full(n * n, -1, np.int64)
        b1, b2 = np.zeros(n * n), np.zeros(n * n)
        raster_triangles_in_tile(0, 2, np.arange(2), tris, False, 0, 0, n, n, n, z, tid, b1, b2)
        centres = np.arange(n) + 0.5
        inside = ((centres > x0) & (centres < x1))[None, :] & ((centres > y0) & (centres < y1))[:, None]
        assert (tid.reshape(n, n)[inside] >= 0).all()
        covered = tid >= 0
        assert np.isfinite(z[covered]).all() and (b1[covered] >= 0).all() and (b2[covered] >= 0).all()
        assert (b1[covered] + b2[covered] <= 1 + 1e-12).all()


# ------------------------------------------------------------------------------------------
# settings checks, facing direction and views (issue 16)


def test_every_default_passes_its_own_check_and_the_rules_cover_every_setting():
    from hairtool.preview.scene import SETTING_NAMES, check_setting

    defaults = PreviewSettings()
    for name in SETTING_NAMES:
        assert check_setting(name, getattr(defaults, name)) == getattr(defaults, name), name
    assert defaults.validated() is defaults
    # TOML's lists and ints become the dataclass's tuples and floats
    s = PreviewSettings.from_layers(SettingsLayer({"hair_color": [1, 0, 0], "exposure": 1, "aovs": "depth"}))
    assert s.hair_color == (1.0, 0.0, 0.0) and isinstance(s.exposure, float) and s.aovs == ("depth",)


def _sphere_mesh(n=24):
    """A unit UV sphere (triangles, outward normals)."""
    theta = np.linspace(0, np.pi, n + 1)
    phi = np.linspace(0, 2 * np.pi, 2 * n + 1)
    p = np.stack(np.meshgrid(theta, phi, indexing="ij"), -1)
    xyz = np.stack(
        [np.sin(p[..., 0]) * np.cos(p[..., 1]), np.cos(p[..., 0]), np.sin(p[..., 0]) * np.sin(p[..., 1])], -1
    )
    tris = []
    for i in range(n):
        for j in range(2 * n):
            a, b, c, d = xyz[i, j], xyz[i + 1, j], xyz[i + 1, j + 1], xyz[i, j + 1]
            tris += [[a, b, c], [a, c, d]]
    corners = np.asarray(tris, np.float32)
    normals = corners / np.linalg.norm(corners, axis=2, keepdims=True)
    return Mesh(corners=corners, normals=normals.astype(np.float32), colors=np.ones_like(corners))


def test_a_head_with_hair_on_its_top_and_back_faces_the_bare_side():
    from hairtool.preview.scene import facing_direction

    head = _sphere_mesh()
    rng = np.random.default_rng(1)
    d = unit(rng.normal(size=(4000, 3)))
    back = d[(d[:, 1] > -0.2) & (d[:, 2] < 0.3)]  # hair over the top and the back (-Z): the face is +Z
    facing = facing_direction(back, back, head, "Y")
    assert facing.direction == (0.0, 0.0, 1.0) and facing.snapped and "scalp normals" in facing.source
    # turned 120 degrees about +Y: the estimate turns with it (not snapped there)
    c, s = math.cos(math.radians(120)), math.sin(math.radians(120))
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    turned = facing_direction(
        back @ turn.T,
        back @ turn.T,
        replace(
            head,
            corners=(head.corners @ turn.T).astype(np.float32),
            normals=(head.normals @ turn.T).astype(np.float32),
        ),
        "Y",
    )
    assert np.dot(turned.direction, turn @ [0, 0, 1]) > math.cos(math.radians(5)) and not turned.snapped
    # hair all around (a sphere): no facing, the convention's front
    assert facing_direction(d, d, head, "Y").source == "default"
    # no mesh: the root directions alone; a Z-up stage's default front is -Y
    assert facing_direction(back, back, empty_mesh(), "Y").source == "root directions"
    assert facing_direction(d, d, empty_mesh(), "Z").direction == (0.0, -1.0, 0.0)


def test_views_are_relative_to_the_facing_direction_and_the_up_axis():
    from hairtool.preview.scene import view_axes, view_cameras

    f = (1.0, 0.0, 0.0)  # faces +X, Y up: its left is u x f = -Z
    want = {"front": (1, 0, 0), "back": (-1, 0, 0), "left": (0, 0, -1), "right": (0, 0, 1), "top": (0, 1, 0)}
    for view, back in want.items():
        assert np.allclose(view_axes(view, f, "Y")[0], back), view
    assert np.allclose(view_axes("top", f, "Y")[1], (-1, 0, 0))  # the face toward the image's bottom
    back, _ = view_axes("three-quarter", f, "Y")
    assert np.isclose(np.linalg.norm(back), 1) and back[0] > 0 and back[2] < 0 and back[1] > 0
    shots = view_cameras(np.full(3, -1.0), np.full(3, 1.0), "Y", 64, 48, f, "front", turntable=8)
    assert [a for a, _ in shots] == [45.0 * k for k in range(8)]
    distances = {round(float(np.linalg.norm(cam.position)), 9) for _, cam in shots}
    assert len(distances) == 1  # one distance for the whole orbit
    assert np.allclose(shots[2][1].forward, -np.asarray(want["left"]), atol=1e-12)
