"""Curve geometry against plain-numpy twins, scipy, and the invariants of each operation.

Every kernel has a straightforward twin here (loops over curves and samples, textbook formulas:
the seed's basis matrices, mirrors written out, Rodrigues rotation for the minimal rotation),
compared on small seeded inputs that include the hard cases.  Tolerances: float64 twins agree to
1e-12 of the curve's extent in position, 1e-9 in tangents and 1e-7 in frames; the float32 kernel
agrees with float64 to 1e-6 of the extent (plus 1 ulp of the coordinates) in position and 1e-4 rad in
direction, except where a direction is ill-defined.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit
from scipy.interpolate import BSpline

from hairtool import geometry as geo
from hairtool.curves import Basis, Curves
from hairtool.kernels import tessellate as _tess

# ------------------------------------------------------------------------------------------
# twins


def _extent(points: np.ndarray) -> float:
    if len(points) < 2:
        return 0.0
    return float(np.abs(points[1:] - points[0]).max())


def _expanded(points: np.ndarray, basis: int, pin_ends: bool, linear_as_bspline: bool):
    """(basis used, Q, spans, vstep) by the documented rules, with the repetition written out."""
    n = len(points)
    b = Basis.BSPLINE if (basis == Basis.LINEAR and linear_as_bspline) else Basis(basis)
    if b == Basis.BSPLINE and pin_ends:
        q = np.concatenate([points[:1], points[:1], points, points[-1:], points[-1:]])
        return b, q, n + 1, 1
    if b == Basis.CATMULL_ROM and pin_ends:
        q = np.concatenate([points[:1], points, points[-1:]])
        return b, q, n - 1, 1
    if b in (Basis.BSPLINE, Basis.CATMULL_ROM) and n >= 4:
        return b, points, n - 3, 1
    if b == Basis.BEZIER and n >= 4:
        return b, points, (n - 1) // 3, 3
    return Basis.LINEAR, points, n - 1, 1


_BSPLINE_M = np.array([[-1, 3, -3, 1], [3, -6, 0, 4], [-3, 3, 3, 1], [1, 0, 0, 0]]) / 6.0  # the seed's matrix
_CR_M = np.array([[-1, 2, -1, 0], [3, -5, 0, 2], [-3, 4, 1, 0], [1, -1, 0, 0]]) / 2.0
_BEZIER_M = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 3, 0, 0], [1, 0, 0, 0]], dtype=float)


def _eval_span(b, q4: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Point and derivative of one span: [P0..P3] M [t^3 t^2 t 1] (linear: the first two points)."""
    if b == Basis.LINEAR:
        return q4[0] + t * (q4[1] - q4[0]), q4[1] - q4[0]
    m = {Basis.BSPLINE: _BSPLINE_M, Basis.CATMULL_ROM: _CR_M, Basis.BEZIER: _BEZIER_M}[b]
    powers = np.array([t**3, t**2, t, 1.0])
    dpowers = np.array([3 * t**2, 2 * t, 1.0, 0.0])
    return q4.T @ (m @ powers), q4.T @ (m @ dpowers)


def _fix_tangent(x: np.ndarray, i: int, tol: float, fallback: np.ndarray) -> np.ndarray:
    for j in range(i + 1, len(x)):
        d = x[j] - x[i]
        if np.linalg.norm(d) > tol:
            return d / np.linalg.norm(d)
    for j in range(i - 1, -1, -1):
        d = x[i] - x[j]
        if np.linalg.norm(d) > tol:
            return d / np.linalg.norm(d)
    return fallback


def twin_evaluate(points, basis, k, pin_ends=True, linear_as_bspline=True, fallback=(0, 1, 0)):
    """Samples and unit tangents of one curve (float64)."""
    points = np.asarray(points, dtype=np.float64)
    fallback = np.asarray(fallback, dtype=np.float64) / np.linalg.norm(fallback)
    n = len(points)
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if n == 1:
        return points.copy(), fallback[None].copy()
    origin = points[0]
    b, q, spans, vstep = _expanded(points - origin, basis, pin_ends, linear_as_bspline)  # root-relative
    q = np.concatenate([q, np.repeat(q[-1:], 4, axis=0)])  # linear spans read past the end (weight 0)
    eps = np.finfo(np.float64).eps
    ext = _extent(points)
    xs, ds = [], []
    for s in range(spans):
        for j in range(k + 1 if s == spans - 1 else k):
            x, d = _eval_span(b, q[s * vstep : s * vstep + 4], j / k)
            xs.append(x)
            ds.append(d)
    x = np.array(xs)
    if pin_ends and b == Basis.BSPLINE:
        x[-1] = points[-1] - origin
    tan = np.zeros_like(x)
    for i, d in enumerate(ds):
        if np.linalg.norm(d) > geo.DERIV_TOL_EPS * eps * ext:
            tan[i] = d / np.linalg.norm(d)
    for i in range(len(x)):
        if not tan[i].any():
            tan[i] = _fix_tangent(x, i, geo.POS_TOL_EPS * eps * ext, fallback)
    return x + origin, tan


def _rodrigues(r: np.ndarray, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The minimal rotation taking unit t to unit u, applied to r (r kept where u = -t to rounding)."""
    axis = np.cross(t, u)
    s = np.linalg.norm(axis)
    c = float(np.dot(t, u))
    if s == 0 or np.sum((t + u) ** 2) <= (geo.UNIT_TOL_EPS * np.finfo(np.float64).eps) ** 2:
        return r.copy()
    a = axis / s
    return r * c + np.cross(a, r) * s + a * np.dot(a, r) * (1 - c)


def _seed(t, ref, nrm):
    for cand in (ref, nrm):
        cand = np.asarray(cand, dtype=np.float64)
        if np.linalg.norm(cand) > 0:
            p = cand - np.dot(cand, t) * t
            if np.linalg.norm(p) > geo.SEED_TOL * np.linalg.norm(cand):
                return p / np.linalg.norm(p)
    e = np.zeros(3)
    e[int(np.argmin(np.abs(t)))] = 1.0
    p = e - np.dot(e, t) * t
    return p / np.linalg.norm(p)


def twin_frames(x, tan, pos_tol, ref=(0, 0, 0), nrm=(0, 0, 0)):
    """Double reflection where the chord is not short, the turn is <= 45 degrees, the chord lies within
    60 degrees of T + U and the twist (vs the minimal rotation) is <= the turning angle; else the
    minimal rotation.  Written with explicit mirrors, Rodrigues and angles (float64)."""
    x = np.asarray(x, dtype=np.float64)
    tan = np.asarray(tan, dtype=np.float64)
    nn = np.zeros_like(x)
    if len(x) == 0:
        return nn, nn.copy()
    r = _seed(tan[0], ref, nrm)
    nn[0] = r
    cos_max = math.cos(math.radians(geo.MAX_DR_TURN_DEG))
    for i in range(1, len(x)):
        t, u = tan[i - 1], tan[i]
        v = x[i] - x[i - 1]
        c1 = float(v @ v)
        rm = _rodrigues(r, t, u)
        chosen = rm
        if c1 > pos_tol**2 and t @ u >= cos_max and (v @ (t + u)) ** 2 >= c1 / 4:
            rl = r - 2 * (v @ r) / c1 * v
            tl = t - 2 * (v @ t) / c1 * v
            q = u - tl
            c2 = float(q @ q)
            if c2 > (geo.UNIT_TOL_EPS * np.finfo(np.float64).eps) ** 2:
                dr = rl - 2 * (q @ rl) / c2 * q
                turn = math.acos(min(1.0, max(-1.0, float(t @ u))))
                twist = math.acos(min(1.0, max(-1.0, float(dr @ rm))))
                if twist <= turn + 1e-9:
                    chosen = dr
        p = chosen - (chosen @ u) * u
        r = p / np.linalg.norm(p)
        nn[i] = r
    return nn, np.cross(tan, nn)


def twin_polyline_tangents(x, fallback=(0, 1, 0)):
    x = np.asarray(x, dtype=np.float64)
    fallback = np.asarray(fallback, float) / np.linalg.norm(fallback)
    tol = geo.POS_TOL_EPS * np.finfo(np.float64).eps * _extent(x)
    tan = np.zeros_like(x)
    for i in range(len(x)):
        d = x[min(len(x) - 1, i + 1)] - x[max(0, i - 1)]
        if np.linalg.norm(d) > tol:
            tan[i] = d / np.linalg.norm(d)
    for i in range(len(x)):
        if not tan[i].any():
            tan[i] = _fix_tangent(x, i, tol, fallback)
    return tan


def twin_resample(x, s):
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0:
        return np.full((s, 3), np.nan)
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] == 0 or s == 1:
        return np.repeat(x[:1], s, axis=0)
    target = np.linspace(0, cum[-1], s)
    out = np.stack([np.interp(target, cum, x[:, a]) for a in range(3)], axis=1)
    out[-1] = x[-1]
    return out


def _point_segment_distance(p, a, b):
    ab = b - a
    d2 = ab @ ab
    u = 0.0 if d2 == 0 else min(1.0, max(0.0, float((p - a) @ ab) / d2))
    return float(np.linalg.norm(p - (a + u * ab)))


def twin_decimate(x, max_distance, max_angle_deg):
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    keep = np.zeros(n, dtype=bool)
    if n == 0:
        return keep
    keep[0] = keep[-1] = True
    cos_max = math.cos(math.radians(max_angle_deg))

    def ok(a, j):
        v = x[j] - x[a]
        for i in range(a, j):
            d = x[i + 1] - x[i]
            if not d.any():
                continue
            if not v.any() or d @ v < cos_max * math.sqrt((d @ d) * (v @ v)):
                return False
        limit = math.sqrt(max_distance**2 + (geo.DECIMATE_SLACK * np.linalg.norm(v)) ** 2)
        return all(_point_segment_distance(x[i], x[a], x[j]) <= limit for i in range(a + 1, j))

    a = 0
    while a < n - 1:
        best = a + 1
        while best + 1 < n and ok(a, best + 1):
            best += 1
        keep[best] = True
        a = best
    return keep


# ------------------------------------------------------------------------------------------
# inputs


def _curves(curve_list, basis) -> Curves:
    basis = np.broadcast_to(np.asarray(basis, dtype=np.int8), (len(curve_list),)).copy()
    pts = (
        np.concatenate([np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in curve_list])
        if curve_list
        else (np.zeros((0, 3)))
    )
    return Curves(pts, np.array([len(c) for c in curve_list], dtype=np.int32), basis)


def _hard_curves(rng: np.random.Generator) -> list[np.ndarray]:
    """The hard cases, each a curve of control points."""
    t = np.linspace(0, 4 * np.pi, 24)
    line = np.stack([np.zeros(6), np.linspace(0, 5, 6), np.zeros(6)], 1)
    return [
        np.zeros((0, 3)),  # no point
        np.array([[1.0, 2, 3]]),  # one point
        np.array([[0.0, 0, 0], [0, 1, 0]]),  # two points
        np.array([[0.0, 0, 0], [0, 1, 0], [1, 1, 0]]),  # three points
        np.repeat([[0.5, 0.5, 0.5]], 5, axis=0),  # zero length
        np.array(
            [[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [1, 2, 0], [1, 2, 0], [2, 2, 0]], float
        ),  # duplicates
        line,  # collinear, tangent along +Y (the default reference axis)
        np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 0], [0, 0, 0]], float),  # exact 180-degree hairpin
        np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1e-3, 0], [0, 1e-3, 0]], float),  # near hairpin
        np.stack([1e-3 * np.cos(t), t / 4, 1e-3 * np.sin(t)], 1),  # helix of tiny radius
        np.stack([50 * np.cos(t / 8), t / 40, 50 * np.sin(t / 8)], 1),  # helix of huge radius
        np.stack([np.cos(3 * t), t / 8, np.sin(3 * t)], 1),  # under-sampled curl (3 turns per 2 pi)
        np.cumsum(rng.normal(size=(9, 3)), axis=0),  # random walk
    ]


# ------------------------------------------------------------------------------------------
# tessellation


def _assert_matches_twin(tess, curves, basis, pin_ends, linear_as, fallback, far=False):
    """Each curve of a float64 tessellation at k = 3 is the numpy twin's: points (to 1e-12 of the
    curve's extent, or with ``far`` of its coordinates' size too), tangents and frames."""
    for c, pts in enumerate(curves):
        x, tan = twin_evaluate(pts, basis, 3, pin_ends, linear_as == "bspline", fallback)
        sl = slice(tess.offsets[c], tess.offsets[c + 1])
        scale = max(1.0, _extent(pts), float(np.abs(pts).max(initial=0.0)) if far else 0.0)
        np.testing.assert_allclose(tess.points[sl], x, atol=1e-12 * scale, err_msg=f"curve {c}")
        np.testing.assert_allclose(tess.tangents[sl], tan, atol=1e-9, err_msg=f"curve {c}")
        pos_tol = geo.POS_TOL_EPS * np.finfo(np.float64).eps * _extent(pts)
        nn, bb = twin_frames(x, tan, pos_tol)
        np.testing.assert_allclose(tess.normals[sl], nn, atol=1e-7, err_msg=f"curve {c}")
        np.testing.assert_allclose(tess.binormals[sl], bb, atol=1e-7, err_msg=f"curve {c}")


@pytest.mark.parametrize("basis", list(Basis))
@pytest.mark.parametrize("pin_ends", [True, False])
@pytest.mark.parametrize("linear_as", ["bspline", "linear"])
def test_tessellate_matches_twin(basis, pin_ends, linear_as):
    rng = np.random.default_rng(int(basis) * 10 + pin_ends)
    curves = _hard_curves(rng) + [np.cumsum(rng.normal(size=(n, 3)), axis=0) for n in (4, 5, 7, 10)]
    fallback = np.array([0.3, 0.4, 0.5])
    tess = geo.tessellate(
        _curves(curves, basis),
        3,
        pin_ends=pin_ends,
        linear_as=linear_as,
        fallback_tangent=fallback,
        dtype=np.float64,
    )
    _assert_matches_twin(tess, curves, basis, pin_ends, linear_as, fallback)


@pytest.mark.parametrize("basis", list(Basis))
@pytest.mark.parametrize("pin_ends", [True, False])
@pytest.mark.parametrize("linear_as", ["bspline", "linear"])
def test_tessellate_in_lane_batches_matches_twin(basis, pin_ends, linear_as):
    """Every hard case LANES times in a row (the first copy as it is, the others moved and turned),
    so that the lane path gets each one as a whole batch of one layout: it takes it or hands it over,
    and either way the result is the twin's, with frames or without."""
    rng = np.random.default_rng(int(basis) * 10 + pin_ends + 5)
    hard = _hard_curves(rng)
    curves = []
    for pts in hard:
        curves.append(pts)
        for _ in range(_tess.LANES - 1):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            curves.append(pts @ q + rng.normal(scale=10, size=3))
    fallback = np.array([0.3, 0.4, 0.5])
    cv = _curves(curves, basis)
    # the smooth ones (two points, three, the helices, the random walk) are taken whole
    done = _lane_batches(cv, 3, np.float64, pin_ends, linear_as)
    assert (done[[2, 3, 9, 10, 12]] == _tess.LANE_DONE).all(), done
    kw = dict(pin_ends=pin_ends, linear_as=linear_as, fallback_tangent=fallback, dtype=np.float64)
    tess = geo.tessellate(cv, 3, **kw)
    plain = geo.tessellate(cv, 3, frames=False, **kw)
    np.testing.assert_array_equal(plain.points, tess.points)
    np.testing.assert_array_equal(plain.tangents, tess.tangents)
    _assert_matches_twin(tess, curves, basis, pin_ends, linear_as, fallback, far=True)


@pytest.mark.parametrize("pin_ends", [True, False])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_bspline_matches_scipy(pin_ends, dtype):
    """The tessellated B-spline is scipy's BSpline on uniform knots over the (expanded) control points."""
    rng = np.random.default_rng(3)
    for n in (2, 3, 4, 6, 11):
        p = np.cumsum(rng.normal(size=(n, 3)), axis=0)
        tess = geo.tessellate(_curves([p], Basis.BSPLINE), 5, pin_ends=pin_ends, dtype=dtype)
        q = np.concatenate([p[:1], p[:1], p, p[-1:], p[-1:]]) if pin_ends else p
        if len(q) < 4:
            continue  # unpinned curves too short for a B-spline are polylines (tested elsewhere)
        spline = BSpline(np.arange(len(q) + 4, dtype=float), q, 3)
        u = 3 + np.arange(tess.counts[0]) / 5
        tol = 1e-5 * _extent(p) if dtype == np.float32 else 1e-12 * _extent(p)
        np.testing.assert_allclose(tess.points, spline(u), atol=tol)
        d = spline.derivative()(u)
        good = np.linalg.norm(d, axis=1) > 1e-6 * _extent(p)
        d = d[good] / np.linalg.norm(d[good], axis=1, keepdims=True)
        np.testing.assert_allclose(tess.tangents[good], d, atol=1e-5 if dtype == np.float32 else 1e-10)


def test_bezier_and_catmull_rom_interpolate_their_knots():
    rng = np.random.default_rng(4)
    p = np.cumsum(rng.normal(size=(7, 3)), axis=0)  # 2 Bezier spans
    tess = geo.tessellate(_curves([p], Basis.BEZIER), 4, dtype=np.float64)
    assert tess.counts[0] == 9
    np.testing.assert_allclose(tess.points[[0, 4, 8]], p[[0, 3, 6]], atol=1e-12)
    cr = geo.tessellate(_curves([p], Basis.CATMULL_ROM), 4, dtype=np.float64)
    assert cr.counts[0] == 6 * 4 + 1  # pinned: passes through all 7 points
    np.testing.assert_allclose(cr.points[::4], p, atol=1e-12)
    cr_usd = geo.tessellate(_curves([p], Basis.CATMULL_ROM), 4, pin_ends=False, dtype=np.float64)
    np.testing.assert_allclose(cr_usd.points[::4], p[1:-1], atol=1e-12)  # USD: through P1..Pn-2


def test_sample_count_rules():
    cases = {  # (basis, n, pin_ends, linear_as) -> samples at k = 4
        (Basis.BSPLINE, 0, True, "bspline"): 0,
        (Basis.BSPLINE, 1, True, "bspline"): 1,
        (Basis.BSPLINE, 2, True, "bspline"): 3 * 4 + 1,
        (Basis.BSPLINE, 3, True, "bspline"): 4 * 4 + 1,
        (Basis.BSPLINE, 16, True, "bspline"): 17 * 4 + 1,
        (Basis.BSPLINE, 3, False, "bspline"): 2 * 4 + 1,  # too short: a polyline
        (Basis.BSPLINE, 6, False, "bspline"): 3 * 4 + 1,
        (Basis.LINEAR, 5, True, "bspline"): 6 * 4 + 1,
        (Basis.LINEAR, 5, True, "linear"): 4 * 4 + 1,
        (Basis.BEZIER, 7, True, "bspline"): 2 * 4 + 1,
        (Basis.BEZIER, 3, True, "bspline"): 2 * 4 + 1,  # too short: a polyline
        (Basis.CATMULL_ROM, 5, True, "bspline"): 4 * 4 + 1,
        (Basis.CATMULL_ROM, 5, False, "bspline"): 2 * 4 + 1,
        (Basis.CATMULL_ROM, 2, True, "bspline"): 1 * 4 + 1,
    }
    for (basis, n, pin, lin), expected in cases.items():
        cv = _curves([np.arange(3 * n, dtype=float).reshape(n, 3) ** 1.5], basis)
        assert geo.sample_counts(cv, 4, pin_ends=pin, linear_as=lin)[0] == expected, (basis, n, pin, lin)
        tess = geo.tessellate(cv, 4, pin_ends=pin, linear_as=lin)
        assert tess.counts[0] == expected and len(tess.points) == expected


def test_roots_and_tips_are_reproduced():
    rng = np.random.default_rng(5)
    curves = [np.cumsum(rng.normal(size=(n, 3)), axis=0) + 1e3 for n in (2, 3, 4, 9, 10)]
    for basis in (Basis.LINEAR, Basis.BSPLINE, Basis.CATMULL_ROM):
        for dtype in (np.float32, np.float64):
            cv = _curves(curves, basis)
            tess = geo.tessellate(cv, 4, dtype=dtype)
            roots = tess.points[tess.offsets[:-1]]
            tips = tess.points[tess.offsets[1:] - 1]
            np.testing.assert_array_equal(roots, cv.points[cv.offsets[:-1]].astype(dtype))
            np.testing.assert_array_equal(tips, cv.points[cv.offsets[1:] - 1].astype(dtype))


def test_linear_kept_as_polyline():
    p = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [1, 2, 3]], float)
    tess = geo.tessellate(_curves([p], Basis.LINEAR), 4, linear_as="linear", dtype=np.float64)
    np.testing.assert_allclose(tess.points[::4], p, atol=1e-15)
    seg = np.repeat(np.diff(p, axis=0), 4, axis=0)
    seg = seg / np.linalg.norm(seg, axis=1, keepdims=True)
    np.testing.assert_allclose(tess.tangents[:-1], seg, atol=1e-15)  # each segment's direction
    np.testing.assert_allclose(tess.tangents[-1], [0, 0, 1], atol=1e-15)


def test_pinned_root_tangent_is_the_first_chord():
    """With tripled end points the derivative at the root is exactly 0; the tangent is the chord."""
    p = np.array([[0, 0, 0], [3, 4, 0], [3, 8, 0], [3, 9, 1]], float)
    tess = geo.tessellate(_curves([p], Basis.BSPLINE), 4, dtype=np.float64)
    np.testing.assert_allclose(tess.tangents[0], [0.6, 0.8, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(tess.tangents, axis=1), 1, atol=1e-12)


def test_fallback_tangent_for_directionless_curves():
    cv = _curves([np.array([[1.0, 2, 3]]), np.repeat([[4.0, 5, 6]], 4, axis=0)], Basis.BSPLINE)
    tess = geo.tessellate(cv, 4, fallback_tangent=[[0, 0, 2], [3, 0, 0]])
    np.testing.assert_array_equal(tess.tangents[0], [0, 0, 1])
    assert tess.counts[1] == 5 * 4 + 1
    np.testing.assert_array_equal(tess.tangents[1:], np.tile([1.0, 0, 0], (tess.counts[1], 1)))
    np.testing.assert_array_equal(tess.points[1:], np.tile([4.0, 5, 6], (tess.counts[1], 1)))
    default = geo.tessellate(cv, 4)
    np.testing.assert_array_equal(default.tangents[0], [0, 1, 0])


def test_frame_seeding_order():
    """N0 is the reference Gram-Schmidt'ed against T0; else the scalp normal; else an axis."""
    p = np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]], float)  # T0 = +Y
    cv = _curves([p, p, p, p], Basis.LINEAR)
    ref = np.array([[1, 1, 0], [0, 5, 0], [0, 1, 0], [0, 0, 0]], float)
    nrm = np.array([[0, 0, 1], [0, 1, 1], [0, 1, 0], [0, 0, 0]], float)
    tess = geo.tessellate(cv, 2, root_reference=ref, root_normals=nrm, dtype=np.float64)
    roots = tess.offsets[:-1]
    np.testing.assert_allclose(tess.normals[roots[0]], [1, 0, 0], atol=1e-12)  # reference, projected
    np.testing.assert_allclose(
        tess.normals[roots[1]], [0, 0, 1], atol=1e-12
    )  # ref parallel: normal, projected
    n2 = tess.normals[roots[2]]  # both parallel: the axis least aligned with +Y (x)
    np.testing.assert_allclose(n2, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(tess.normals[roots[3]], [1, 0, 0], atol=1e-12)  # none given: same axis
    # a straight strand keeps its normal all the way
    for c in range(4):
        sl = slice(tess.offsets[c], tess.offsets[c + 1])
        np.testing.assert_allclose(
            tess.normals[sl], np.repeat(tess.normals[roots[c]][None], tess.counts[c], 0)
        )


def test_evaluate_has_no_frames_and_same_points():
    rng = np.random.default_rng(6)
    cv = _curves([np.cumsum(rng.normal(size=(8, 3)), axis=0)], Basis.LINEAR)
    a = geo.evaluate(cv, 4)
    b = geo.tessellate(cv, 4)
    assert a.normals is None and a.binormals is None
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.tangents, b.tangents)
    assert isinstance(a.as_curves(), Curves) and a.as_curves().num_curves == 1


def test_out_reuses_buffers():
    rng = np.random.default_rng(12)
    cv = _curves([np.cumsum(rng.normal(size=(n, 3)), axis=0) for n in (3, 8)], Basis.LINEAR)
    first = geo.tessellate(cv, 4)
    moved = Curves(cv.points + 1, cv.counts, cv.basis)
    again = geo.tessellate(moved, 4, out=first)
    assert again is first
    np.testing.assert_array_equal(again.points, geo.tessellate(moved, 4).points)
    with pytest.raises(ValueError, match="samples_per_span"):
        geo.tessellate(cv, 3, out=first)
    with pytest.raises(ValueError, match="float64"):
        geo.tessellate(cv, 4, dtype=np.float64, out=first)
    with pytest.raises(ValueError, match="no normals"):
        geo.tessellate(cv, 4, out=geo.evaluate(cv, 4))


def test_float32_agrees_with_float64():
    """Positions to 1e-6 of the curve's extent (plus 1 ulp of the coordinates), directions to 1e-4 rad."""
    rng = np.random.default_rng(7)
    curves = [c for c in _hard_curves(rng) if len(c) >= 2]
    for offset in (0.0, 1e5):
        cv = _curves([c + offset for c in curves], Basis.LINEAR)
        cv32 = Curves(cv.points.astype(np.float32), cv.counts, cv.basis)
        t64 = geo.tessellate(cv32, 4, dtype=np.float64)
        t32 = geo.tessellate(cv32, 4, dtype=np.float32)
        for c, pts in enumerate(curves):
            sl = slice(t64.offsets[c], t64.offsets[c + 1])
            tol = 1e-6 * _extent(pts) + np.spacing(np.float32(abs(offset) + _extent(pts)))
            np.testing.assert_allclose(t32.points[sl], t64.points[sl], atol=tol, rtol=0)
            if _extent(pts) == 0:
                continue
            # interior samples (the pinned ends' tangents are chords over a short last step: 3e-4 rad here)
            a, b = t32.tangents[sl][1:-1].astype(np.float64), t64.tangents[sl][1:-1]
            angle = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))
            assert angle.max() <= 1e-4, (offset, c)


def test_input_errors():
    cv = _curves([np.zeros((3, 3))], Basis.LINEAR)
    with pytest.raises(ValueError, match="samples_per_span"):
        geo.tessellate(cv, 0)
    with pytest.raises(ValueError, match="linear_as"):
        geo.tessellate(cv, 2, linear_as="cubic")
    with pytest.raises(ValueError, match="dtype"):
        geo.tessellate(cv, 2, dtype=np.int32)
    with pytest.raises(ValueError, match="fallback_tangent"):
        geo.tessellate(cv, 2, fallback_tangent=[0, 0, 0])
    with pytest.raises(ValueError, match="root_reference"):
        geo.tessellate(cv, 2, root_reference=np.zeros((2, 3)))
    bad = Curves(np.zeros((3, 3)), np.array([4], np.int32), np.array([1], np.int8))
    with pytest.raises(ValueError, match="sums to 4 but points has 3"):
        geo.tessellate(bad, 2)
    bad_basis = Curves(np.zeros((3, 3)), np.array([3], np.int32), np.array([7], np.int8))
    with pytest.raises(ValueError, match="Basis code"):
        geo.tessellate(bad_basis, 2)


def test_basis_tables_are_the_seed_matrices():
    w, d = geo.basis_tables(4)
    t = 0.25
    np.testing.assert_allclose(w[Basis.BSPLINE, 1], _BSPLINE_M @ [t**3, t**2, t, 1])
    seed_tangent = np.array([[0.5, -1, 0.5], [-1, 1, 0.5], [0.5, 0, 0]])  # the seed's quadratic form
    np.testing.assert_allclose(d[Basis.BSPLINE, 1], seed_tangent @ [t**2, t, 1])
    np.testing.assert_allclose(w.sum(axis=2), 1.0, atol=1e-15)  # partitions of unity


def test_empty_input():
    cv = Curves(np.zeros((0, 3), np.float32), np.zeros(0, np.int32), np.zeros(0, np.int8))
    tess = geo.tessellate(cv, 4)
    assert tess.points.shape == (0, 3) and tess.counts.shape == (0,) and tess.offsets.tolist() == [0]
    assert geo.resample(cv.points, cv.counts, 5).shape == (0, 5, 3)


# ------------------------------------------------------------------------------------------
# polyline tangents and frames


def test_polyline_tangents_and_frames_match_twins():
    rng = np.random.default_rng(8)
    curves = [c for c in _hard_curves(rng) if len(c)] + [np.cumsum(rng.normal(size=(12, 3)), axis=0)]
    pts = np.concatenate(curves)
    counts = np.array([len(c) for c in curves])
    ref = rng.normal(size=(len(curves), 3))
    tan = geo.polyline_tangents(pts, counts, dtype=np.float64)
    nn, bb = geo.rotation_minimizing_frames(pts, tan, counts, root_reference=ref, dtype=np.float64)
    off = np.concatenate([[0], np.cumsum(counts)])
    for c, x in enumerate(curves):
        sl = slice(off[c], off[c + 1])
        tw = twin_polyline_tangents(x)
        np.testing.assert_allclose(tan[sl], tw, atol=1e-12, err_msg=f"curve {c}")
        tn, tb = twin_frames(x, tw, geo.POS_TOL_EPS * np.finfo(np.float64).eps * _extent(x), ref=ref[c])
        np.testing.assert_allclose(nn[sl], tn, atol=1e-7, err_msg=f"curve {c}")
        np.testing.assert_allclose(bb[sl], tb, atol=1e-7, err_msg=f"curve {c}")


def test_frames_reject_zero_tangents():
    with pytest.raises(ValueError, match="not a direction"):
        geo.rotation_minimizing_frames(np.zeros((2, 3)), np.zeros((2, 3)), [2])


def test_parallel_transport_is_exact_on_a_circle():
    """On a planar circle the rotation-minimizing normal stays the plane's normal."""
    a = np.linspace(0, 1.5 * np.pi, 40)
    x = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    tan = np.stack([-np.sin(a), np.cos(a), np.zeros_like(a)], 1)
    nn, _ = geo.rotation_minimizing_frames(x, tan, [40], root_reference=[0, 0, 1], dtype=np.float64)
    np.testing.assert_allclose(nn, np.tile([0, 0, 1.0], (40, 1)), atol=1e-12)


def test_rotation_minimizing_on_a_helix_against_the_exact_frame():
    """Helix of radius a, pitch 2 pi b: the exact RMF rotates against Frenet by the torsion integral."""
    a_r, b_p = 1.0, 0.3
    s = np.linspace(0, 4 * np.pi, 400)
    x = np.stack([a_r * np.cos(s), a_r * np.sin(s), b_p * s], 1)
    tan = np.stack([-a_r * np.sin(s), a_r * np.cos(s), np.full_like(s, b_p)], 1) / math.hypot(a_r, b_p)
    frenet_n = np.stack([-np.cos(s), -np.sin(s), np.zeros_like(s)], 1)
    frenet_b = np.cross(tan, frenet_n)
    nn, _ = geo.rotation_minimizing_frames(x, tan, [len(s)], root_reference=frenet_n[0], dtype=np.float64)
    tau = b_p / (a_r**2 + b_p**2)
    angle = (
        -tau * math.hypot(a_r, b_p) * s
    )  # RMF normal = cos(angle) N + sin(angle) B ... (sign: right-handed)
    exact = np.cos(angle)[:, None] * frenet_n - np.sin(angle)[:, None] * frenet_b
    exact2 = np.cos(angle)[:, None] * frenet_n + np.sin(angle)[:, None] * frenet_b
    err = min(np.abs(nn - exact).max(), np.abs(nn - exact2).max())
    assert err < 1e-5


# ------------------------------------------------------------------------------------------
# resampling and decimation


def test_resample_matches_twin():
    rng = np.random.default_rng(9)
    curves = _hard_curves(rng)
    pts = np.concatenate(curves)
    counts = np.array([len(c) for c in curves])
    off = np.concatenate([[0], np.cumsum(counts)])
    for s in (1, 2, 7, 32):
        out = geo.resample(pts, counts, s, dtype=np.float64)
        assert out.shape == (len(curves), s, 3)
        for c in range(len(curves)):
            np.testing.assert_allclose(out[c], twin_resample(pts[off[c] : off[c + 1]], s), atol=1e-12)


def test_resample_is_equally_spaced_and_keeps_ends():
    rng = np.random.default_rng(10)
    p = np.cumsum(rng.normal(size=(20, 3)), axis=0)
    fine = geo.tessellate(_curves([p], Basis.LINEAR), 16, dtype=np.float64)
    out = geo.resample(fine.points, fine.counts, 50, dtype=np.float64)[0]
    np.testing.assert_array_equal(out[0], p[0])
    np.testing.assert_array_equal(out[-1], p[-1])
    # equal arc length between samples, measured along the input polyline
    lengths = geo.polyline_lengths(fine.points, fine.counts)
    assert lengths.shape == (1,)
    step = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert step.max() <= lengths[0] / 49 * (1 + 1e-9)
    zero = geo.resample(np.repeat([[1.0, 2, 3]], 4, 0), [4], 5)
    np.testing.assert_array_equal(zero[0], np.tile([1.0, 2, 3], (5, 1)))


def test_decimate_matches_twin_and_tolerances():
    rng = np.random.default_rng(11)
    curves = _hard_curves(rng) + [np.cumsum(rng.normal(size=(40, 3)) * [1, 3, 1], axis=0)]
    pts = np.concatenate(curves)
    counts = np.array([len(c) for c in curves])
    off = np.concatenate([[0], np.cumsum(counts)])
    for max_distance, max_angle in ((0.0, 0.0), (0.05, 10.0), (0.5, 45.0), (10.0, 180.0)):
        dec = geo.decimate(pts, counts, max_distance=max_distance, max_angle_deg=max_angle)
        assert dec.points.shape == (int(dec.keep.sum()), 3)
        for c, x in enumerate(curves):
            keep = dec.keep[off[c] : off[c + 1]]
            np.testing.assert_array_equal(
                keep, twin_decimate(x, max_distance, max_angle), err_msg=f"curve {c}"
            )
            assert dec.counts[c] == keep.sum()
            if len(x):
                assert keep[0] and keep[-1]
            # every dropped vertex is within the distance of the decimated polyline
            kept_idx = np.flatnonzero(keep)
            for i in np.flatnonzero(~keep):
                j = np.searchsorted(kept_idx, i)
                a, b = x[kept_idx[j - 1]], x[kept_idx[j]]
                assert _point_segment_distance(x[i], a, b) <= max_distance + 1e-12 * np.linalg.norm(b - a)
    straight = geo.decimate(
        np.stack([np.zeros(9), np.arange(9.0), np.zeros(9)], 1), [9], max_distance=0, max_angle_deg=0
    )
    assert straight.counts.tolist() == [2]


def test_decimate_rejects_bad_tolerances():
    with pytest.raises(ValueError, match="max_distance"):
        geo.decimate(np.zeros((2, 3)), [2], max_distance=-1, max_angle_deg=1)
    with pytest.raises(ValueError, match="max_angle_deg"):
        geo.decimate(np.zeros((2, 3)), [2], max_distance=1, max_angle_deg=200)


# ------------------------------------------------------------------------------------------
# the tessellation kernel's two paths


@njit
def _fast_path_taken(points, offsets, basis, out_offsets, weights, dweights, k, pin_ends, consts, scratch):
    """Which curves the vectorized path of the tessellation kernel accepts (it writes nothing else)."""
    num = len(offsets) - 1
    zero = np.zeros((num, 3), points.dtype)
    out = np.zeros((out_offsets[-1], 3), points.dtype)
    taken = np.zeros(num, np.bool_)
    for c in range(num):
        p0 = offsets[c]
        n = offsets[c + 1] - p0
        eb, lead, spans, vstep = _tess.curve_layout(n, basis[c], pin_ends, True)
        if spans > 0:
            _, pos_tol2, deriv_tol2 = _tess.curve_tolerances(points, p0, n, consts)
            taken[c] = _tess._fast_curve(
                c, points, p0, n, out_offsets[c], out_offsets[c + 1], eb, lead, spans, vstep, weights,
                dweights, k, zero, zero, consts, pos_tol2, deriv_tol2, True, scratch[0], out, out, out, out,
            )  # fmt: skip
    return taken


def _smooth_curves(rng: np.random.Generator, num: int) -> list[np.ndarray]:
    """Gently bending strands of 4 to 20 control points (every step passes double reflection)."""
    out = []
    for _ in range(num):
        n = int(rng.integers(4, 21))
        steps = np.cumsum(rng.normal(scale=0.15, size=(n, 3)), axis=0) + [0, 1, 0]
        out.append(
            np.cumsum(steps / np.linalg.norm(steps, axis=1, keepdims=True), axis=0) + rng.normal(size=3)
        )
    return out


@pytest.mark.parametrize("k", [1, 4, 16])
def test_fast_path_takes_smooth_curves_and_leaves_the_hard_ones(k):
    rng = np.random.default_rng(7)
    smooth = _smooth_curves(rng, 20)
    hard = _hard_curves(rng)
    for basis, expect_smooth in ((Basis.BSPLINE, True), (Basis.CATMULL_ROM, True), (Basis.LINEAR, True),
                                 (Basis.BEZIER, False)):  # fmt: skip
        curves = _curves(smooth + hard, basis)
        points, _, offsets, b = geo._check_curves(curves, np.dtype(np.float32))
        out_offsets = geo.offsets_from_counts(geo.sample_counts(curves, k))
        w, d = geo.basis_tables(k, np.float32)
        taken = _fast_path_taken(
            points, offsets, b, out_offsets, w, d, k, True, geo._consts(np.dtype(np.float32)),
            _tess.make_scratch(np.float32),
        )  # fmt: skip
        assert taken[: len(smooth)].all() == expect_smooth, basis
        if basis == Basis.BSPLINE:
            # no point, one point and the zero-length curve have no spans; interior duplicates make
            # derivatives vanish inside the curve: these take the general path
            names = ["none", "one", "two", "three", "zero length", "duplicates"]
            assert not taken[len(smooth) : len(smooth) + len(names)][[0, 1, 4, 5]].any()
            assert taken[len(smooth) + 2 : len(smooth) + 4].all()  # two and three points are smooth


#: Largest normal/binormal difference between the two paths (measured: 8.9e-7 and 1.2e-15).
FRAME_TOL = {"float32": 2e-6, "float64": 1e-13}


def _assert_matches_general_path(monkeypatch, fast, curves, k, dtype, ref):
    """``fast`` (the kernel with its fast paths) is the general path's tessellation to rounding: the
    same samples, and frames from the same double reflections carried as N + D N."""
    monkeypatch.setattr(geo, "_FAST_PATH", False)
    general = geo.tessellate(curves, k, dtype=dtype, root_reference=ref)
    eps = float(np.finfo(dtype).eps)
    scale = max(1.0, float(np.abs(curves.points).max()))
    np.testing.assert_allclose(fast.points, general.points, rtol=0, atol=64 * eps * scale)
    np.testing.assert_allclose(fast.tangents, general.tangents, rtol=0, atol=64 * eps)
    tol = FRAME_TOL[np.dtype(dtype).name]
    np.testing.assert_allclose(fast.normals, general.normals, rtol=0, atol=tol)
    np.testing.assert_allclose(fast.binormals, general.binormals, rtol=0, atol=tol)


@njit
def _lane_batches_kernel(
    points, offsets, basis, out_offsets, weights, dweights, k, pin_ends, lin, consts, scratch
):
    num = (len(offsets) - 1) // _tess.LANES
    zero = np.zeros((len(offsets) - 1, 3), points.dtype)
    out = np.zeros((out_offsets[-1], 3), points.dtype)
    done = np.zeros(num, np.int64)
    for b in range(num):
        done[b] = _tess._lane_batch(
            b * _tess.LANES, points, offsets, basis, out_offsets, weights, dweights, k, pin_ends, lin,
            zero, zero, consts, True, scratch[0], out, out, out, out,
        )  # fmt: skip
    return done


def _lane_batches(curves, k, dtype, pin_ends=True, linear_as="bspline"):
    """What the lane path does with each whole batch of LANES curves (it writes into throwaway arrays)."""
    dt = np.dtype(dtype)
    points, _, offsets, b = geo._check_curves(curves, dt)
    counts = geo.sample_counts(curves, k, pin_ends=pin_ends, linear_as=linear_as)
    w, d = geo.basis_tables(k, dt)
    return _lane_batches_kernel(
        points, offsets, b, geo.offsets_from_counts(counts), w, d, k, pin_ends, linear_as == "bspline",
        geo._consts(dt), _tess.make_scratch(dt),
    )  # fmt: skip


def _kinked(rng, n):
    """A smooth strand of n control points with one 100-degree corner in the middle: no derivative
    vanishes, but at k = 1 the corner's step turns too far for the double reflection."""
    a = np.cumsum(np.tile([0.0, 1.0, 0.0], (n // 2, 1)), axis=0)
    b = a[-1] + np.cumsum(
        np.tile([np.sin(np.radians(100)), np.cos(np.radians(100)), 0.0], (n - n // 2, 1)), axis=0
    )
    return np.concatenate([a, b]) + rng.normal(scale=0.01, size=(n, 3))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("basis", list(Basis))
@pytest.mark.parametrize("k", [1, 4])
def test_lane_batches_match_the_general_path(monkeypatch, dtype, basis, k):
    """Batches of LANES curves of one layout go through the lane path: a smooth batch is taken, one
    with a curve whose derivative vanishes inside is handed over whole, one with a corner (which the
    double reflection refuses at k = 1) is taken with that lane carried by carry_normal, and curves
    in a different layout or left over after the last whole batch go one by one. All agree with the
    general path."""
    lanes = _tess.LANES
    rng = np.random.default_rng(int(basis) * 10 + k + 100)
    n = 10
    smooth = [c[:n] for c in _smooth_curves(rng, 200) if len(c) >= n]
    assert len(smooth) >= 4 * lanes
    dup = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    dup[4:7] = dup[4]  # three equal control points: a B-spline's derivative vanishes there
    batches = [
        smooth[:lanes],
        smooth[lanes : 2 * lanes - 1] + [dup],
        smooth[2 * lanes : 3 * lanes - 1] + [_kinked(rng, n)],
        smooth[3 * lanes : 4 * lanes - 1] + [smooth[0][:7]],  # one curve of another count
    ]
    curves = [c for b in batches for c in b] + smooth[4 * lanes : 4 * lanes + 5]
    curves = _curves(curves, basis)
    done = _lane_batches(curves, k, dtype)
    assert done[0] == _tess.LANE_DONE and done[2] == _tess.LANE_DONE and done[3] == _tess.LANE_NO, done
    if basis in (Basis.BSPLINE, Basis.LINEAR):  # (linear curves are B-spline control polygons here)
        assert done[1] == _tess.LANE_HANDED_OVER
    ref = np.array([0.0, 0.0, 1.0])
    fast = geo.tessellate(curves, k, dtype=dtype, root_reference=ref)
    if k == 1:  # the corner's step turns past the double reflection's limit (45 degrees)
        kink = fast.tangents[fast.offsets[3 * lanes - 1] : fast.offsets[3 * lanes]].astype(np.float64)
        turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", kink[1:], kink[:-1]), -1, 1)))
        assert turn.max() > 46, turn.max()
    _assert_matches_general_path(monkeypatch, fast, curves, k, dtype, ref)


def test_parallel_blocks_keep_lane_batches_whole():
    many = geo._blocks(geo.offsets_from_counts(np.full(10_000, 69)))
    assert many[0] == 0 and many[-1] == 10_000 and (np.diff(many) > 0).all() and len(many) > 3
    assert (many[1:-1] % _tess.LANES == 0).all(), many
    # long curves, few per block: every block kept (parallelism first; they are too long for lanes)
    few = geo._blocks(geo.offsets_from_counts(np.full(40, 5000)))
    assert len(few) - 1 == -(-40 * 5000 // geo._BLOCK_SAMPLES), few


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("basis", list(Basis))
@pytest.mark.parametrize("k", [1, 3, 4, 16])
def test_fast_path_matches_general_path(monkeypatch, dtype, basis, k):
    """The vectorized path gives the general path's samples and frames to rounding, on smooth curves
    (which it takes) and hard ones (where it hands over or handles steps by carry_normal)."""
    rng = np.random.default_rng(int(basis) * 10 + k)
    curves = _curves(_smooth_curves(rng, 30) + _hard_curves(rng), basis)
    ref = np.array([0.0, 0.0, 1.0])
    fast = geo.tessellate(curves, k, dtype=dtype, root_reference=ref)
    _assert_matches_general_path(monkeypatch, fast, curves, k, dtype, ref)
