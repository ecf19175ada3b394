"""Stability of tessellation, tangents and frames on generated families of hard curves (hypothesis).

Families: random walks, helices of tiny and huge radius, 180-degree hairpins (exact and nearly),
duplicated consecutive points, collinear points that double back, strands along the reference
axis, and curves of 0..3 control points; each optionally moved by 1e5 and scaled by 1e-4, with every
basis and both ``pin_ends``; half the lists repeat each curve LANES times (all but the first copy
turned), so that the tessellation kernel's lane path sees whole batches of every family.
Asserted bounds (float32; float64 is far tighter):

* no NaN or inf anywhere;
* T, N, B unit and orthogonal to 1e-5, B = T x N;
* between consecutive samples the normal's twist about the tangent, measured against the minimal
  rotation from T_i to T_i+1, is at most the tangent's turning angle (+2e-5 rad float32, 1e-10 float64;
  the largest excess seen over 1500 examples was 5e-7 and 1e-15);
  so N_i . N_i+1 >= 0 wherever T_i . T_i+1 >= 0 (no flip except where the tangent reverses);
* root and tip are the first and last control points exactly, for bases that pass through them;
* float32 and float64 agree: positions to 1e-6 of the curve's extent plus 1 ulp (float32) of the
  coordinate magnitude; tangents to 1e-4 rad where the derivative is well defined (largest seen
  over 1500 examples: 0.5 ulp + 1.2e-7 extent, and 9e-6 rad).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hairtool import geometry as geo
from hairtool.curves import Basis, Curves
from hairtool.kernels import tessellate as _tess

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def hard_curve(draw) -> np.ndarray:
    """Control points of one curve from one of the hard families."""
    family = draw(st.sampled_from(["walk", "helix", "hairpin", "duplicates", "collinear", "axis", "short"]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(4, 14))
    if family == "walk":
        pts = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    elif family == "helix":
        radius = 10.0 ** draw(st.floats(-6, 3))
        turns = draw(st.floats(0.2, 3.0))
        a = np.linspace(0, 2 * np.pi * turns, n)
        pts = np.stack([radius * np.cos(a), np.linspace(0, 1, n), radius * np.sin(a)], 1)
    elif family == "hairpin":
        lateral = draw(st.sampled_from([0.0, 1e-9, 1e-4, 1e-2]))
        half = n // 2 + 1
        out = np.stack([np.linspace(0, 1, half), np.zeros(half), np.zeros(half)], 1)
        back = out[::-1][1:] + [0, lateral, 0]
        pts = np.concatenate([out, back])
    elif family == "duplicates":
        base = np.cumsum(rng.normal(size=(n, 3)), axis=0)
        pts = np.repeat(base, rng.integers(1, 4, size=n), axis=0)
    elif family == "collinear":
        direction = rng.normal(size=3)
        pts = np.cumsum(rng.choice([-1.0, 0.0, 1.0, 2.0], size=n))[:, None] * direction
    elif family == "axis":
        pts = np.stack([np.zeros(n), np.linspace(0, 2, n), np.zeros(n)], 1)  # along +Y, the reference
    else:
        pts = rng.normal(size=(draw(st.integers(0, 3)), 3))
    if draw(st.booleans()):
        pts = pts * 1e-4
    if draw(st.booleans()):
        pts = pts + 1e5
    return pts


@st.composite
def hard_curves(draw) -> tuple[Curves, list[np.ndarray]]:
    curves = draw(st.lists(hard_curve(), min_size=1, max_size=4))
    basis = draw(st.lists(st.sampled_from(list(Basis)), min_size=len(curves), max_size=len(curves)))
    if draw(st.booleans()):
        # each curve LANES times in a row, turned differently each time: the tessellation kernel's
        # lane path then gets whole batches of one layout
        rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
        copies = []
        for pts in curves:
            copies.append(pts.reshape(-1, 3))  # as it is: the "axis" family stays along the reference
            for _ in range(_tess.LANES - 1):
                q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
                copies.append(pts.reshape(-1, 3) @ q)
        curves = copies
        basis = np.repeat(basis, _tess.LANES).tolist()
    pts = np.concatenate([c.reshape(-1, 3) for c in curves]).astype(np.float32)
    cv = Curves(pts, np.array([len(c) for c in curves], np.int32), np.array(basis, np.int8))
    return cv, curves


def _extent(points: np.ndarray) -> float:
    return float(np.abs(points[1:] - points[0]).max()) if len(points) > 1 else 0.0


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows of unit vectors, robust near 0 and pi."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("ij,ij->i", a, b))


def _minimal_rotation(r: np.ndarray, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Rows of r rotated by the minimal rotation taking rows of t to rows of u (Rodrigues)."""
    axis = np.cross(t, u)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    c = np.einsum("ij,ij->i", t, u)[:, None]
    a = np.where(s > 0, axis / np.where(s > 0, s, 1), 0)
    return r * c + np.cross(a, r) * s + a * np.einsum("ij,ij->i", a, r)[:, None] * (1 - c)


def _check_frames(tess: geo.Tessellation, tol: float, twist_slack: float) -> None:
    t = tess.tangents.astype(np.float64)
    n = tess.normals.astype(np.float64)
    b = tess.binormals.astype(np.float64)
    for name, arr in (("points", tess.points), ("tangents", t), ("normals", n), ("binormals", b)):
        assert np.isfinite(arr).all(), name
    for name, arr in (("tangents", t), ("normals", n), ("binormals", b)):
        assert np.abs(np.linalg.norm(arr, axis=1) - 1).max(initial=0) <= tol, name
    assert np.abs(np.einsum("ij,ij->i", t, n)).max(initial=0) <= tol
    assert np.abs(np.cross(t, n) - b).max(initial=0) <= tol
    for c in range(tess.num_curves):
        lo, hi = tess.offsets[c], tess.offsets[c + 1]
        if hi - lo < 2:
            continue
        t0, t1, n0, n1 = t[lo : hi - 1], t[lo + 1 : hi], n[lo : hi - 1], n[lo + 1 : hi]
        turn = _angle(t0, t1)
        ok = turn < math.radians(170)  # the minimal rotation is ill-defined at a reversal
        carried = _minimal_rotation(n0[ok], t0[ok], t1[ok])
        twist = _angle(carried, n1[ok])
        assert (twist <= turn[ok] + twist_slack).all(), (c, float((twist - turn[ok]).max()))
        forward = np.einsum("ij,ij->i", t0, t1) >= 0
        assert (np.einsum("ij,ij->i", n0, n1)[forward] >= -tol).all(), c


@SETTINGS
@given(hard_curves(), st.booleans(), st.sampled_from([1, 2, 4, 7]))
def test_frames_are_stable(data, pin_ends, k):
    cv, _ = data
    for dtype, tol, slack in ((np.float32, 1e-5, 2e-5), (np.float64, 1e-12, 1e-10)):
        tess = geo.tessellate(cv, k, pin_ends=pin_ends, dtype=dtype)
        _check_frames(tess, tol, slack)
        # the same frames through the polyline path (central-chord tangents)
        tan = geo.polyline_tangents(tess.points, tess.counts, dtype=dtype)
        nn, bb = geo.rotation_minimizing_frames(tess.points, tan, tess.counts, dtype=dtype)
        poly = geo.Tessellation(tess.points, tan, nn, bb, tess.counts, tess.offsets, k)
        _check_frames(poly, tol, slack)


@SETTINGS
@given(hard_curves(), st.booleans())
def test_roots_and_tips_are_exact(data, pin_ends):
    cv, curves = data
    tess = geo.tessellate(cv, 3, pin_ends=pin_ends)
    for c, pts in enumerate(curves):
        if len(pts) == 0:
            assert tess.counts[c] == 0
            continue
        pts32 = pts.astype(np.float32)
        curve = tess.curve(c)
        basis = Basis(int(cv.basis[c]))
        # unpinned B-splines (linear guides too, as linear_as="bspline") and Catmull-Roms of 4+ points
        # start and end off their end points, as USD draws them
        through_ends = pin_ends or basis == Basis.BEZIER or len(pts) < 4
        if through_ends:
            np.testing.assert_array_equal(curve[0], pts32[0])
        if through_ends and not (basis == Basis.BEZIER and len(pts) >= 4 and (len(pts) - 1) % 3):
            np.testing.assert_array_equal(curve[-1], pts32[-1])


@SETTINGS
@given(hard_curves(), st.booleans())
def test_float32_agrees_with_float64(data, pin_ends):
    cv, curves = data
    t32 = geo.tessellate(cv, 4, pin_ends=pin_ends, dtype=np.float32)
    t64 = geo.tessellate(cv, 4, pin_ends=pin_ends, dtype=np.float64)
    for c, pts in enumerate(curves):
        sl = slice(t64.offsets[c], t64.offsets[c + 1])
        ext = _extent(pts.astype(np.float32))
        mag = float(np.abs(pts).max(initial=0)) + ext
        tol = 1e-6 * ext + float(np.spacing(np.float32(mag)))
        np.testing.assert_allclose(t32.points[sl], t64.points[sl], atol=tol, rtol=0)
        if ext == 0 or t64.counts[c] < 2:
            continue
        # tangents where the derivative is well defined: the float64 samples are at least 1e-3 extent apart
        x = t64.points[sl] - t64.points[sl][0]
        step = np.linalg.norm(np.diff(x, axis=0), axis=1)
        good = np.concatenate([[False], (step[1:] > 1e-3 * ext) & (step[:-1] > 1e-3 * ext), [False]])
        turn = np.concatenate([[0.0], _angle(t64.tangents[sl][:-1], t64.tangents[sl][1:])])
        good &= (turn < 0.5) & (np.roll(turn, -1) < 0.5)  # not at a cusp
        err = _angle(t32.tangents[sl][good].astype(np.float64), t64.tangents[sl][good])
        assert (err <= 1e-4).all(), (c, float(err.max(initial=0)))


DTYPES = st.sampled_from([np.float32, np.float64])


@SETTINGS
@given(hard_curves(), st.booleans(), st.sampled_from([1, 3, 4, 16]), DTYPES)
def test_fast_path_agrees_with_general_path(data, pin_ends, k, dtype):
    """The tessellation kernel's vectorized path (smooth curves; steps its double reflection refuses
    carried by carry_normal) against the per-sample general path, on the hard families."""
    cv, _ = data
    fast = geo.tessellate(cv, k, pin_ends=pin_ends, dtype=dtype)
    try:
        geo._FAST_PATH = False
        general = geo.tessellate(cv, k, pin_ends=pin_ends, dtype=dtype)
    finally:
        geo._FAST_PATH = True
    eps = float(np.finfo(dtype).eps)
    mag = float(np.abs(cv.points).max(initial=0)) + 1.0
    np.testing.assert_allclose(fast.points, general.points, atol=64 * eps * mag, rtol=0)
    np.testing.assert_allclose(fast.tangents, general.tangents, atol=64 * eps, rtol=0)
    tol = 2e-6 if dtype == np.float32 else 1e-13
    np.testing.assert_allclose(fast.normals, general.normals, atol=tol, rtol=0)
    np.testing.assert_allclose(fast.binormals, general.binormals, atol=tol, rtol=0)


@SETTINGS
@given(hard_curves(), st.integers(1, 40))
def test_resample_is_finite_and_keeps_ends(data, num):
    cv, curves = data
    tess = geo.tessellate(cv, 4)
    out = geo.resample(tess.points, tess.counts, num)
    assert out.shape == (cv.num_curves, num, 3)
    for c in range(len(curves)):
        if tess.counts[c] == 0:
            assert np.isnan(out[c]).all()
            continue
        assert np.isfinite(out[c]).all()
        np.testing.assert_array_equal(out[c, 0], tess.curve(c)[0])
        if num > 1 and _extent(tess.curve(c)) > 0:
            np.testing.assert_array_equal(out[c, -1], tess.curve(c)[-1])


@SETTINGS
@given(hard_curves(), st.floats(0, 0.1), st.floats(0, 90))
def test_decimate_keeps_ends_and_tolerance(data, rel_distance, angle):
    cv, _ = data
    tess = geo.tessellate(cv, 4, dtype=np.float64)
    size = float(np.ptp(tess.points, axis=0).max()) if len(tess.points) else 1.0
    dec = geo.decimate(tess.points, tess.counts, max_distance=rel_distance * size, max_angle_deg=angle)
    for c in range(cv.num_curves):
        keep = dec.keep[tess.offsets[c] : tess.offsets[c + 1]]
        if len(keep):
            assert keep[0] and keep[-1]
        assert dec.counts[c] == keep.sum()
