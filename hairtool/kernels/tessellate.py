"""Tessellation of guide curves: points, tangents and rotation-minimizing frames in one kernel.

Per curve (in parallel over curves, blocks balanced by output samples) and while its samples
are in L1: (A) points and derivatives span by span, (B) the chord fallback where a derivative
vanishes, (C) the frames, moving the points back to world space on the way.

Every basis is evaluated the same way: span s of a curve reads four consecutive entries
``Q[s*vstep : s*vstep + 4]`` of its (virtually) expanded control points and takes weighted sums
with precomputed tables (``weights[basis, j]`` for the point at t = j/k, ``dweights[basis, j]``
for the derivative, applied to the three differences Q[i+1] - Q[i] as in the seed's quadratic
form).  Repeated end points (``lead``) are realised by clamping the control point index, so
nothing per curve is allocated.  All arithmetic happens on coordinates relative to the curve's
first control point, so a groom far from the origin keeps its precision in float32.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from hairtool.kernels.frames import DERIV_TOL, FASTMATH, ONE, POS_TOL, TINY2, fix_tangents, transport_curve

#: Basis codes as in :class:`hairtool.curves.Basis` (kernels cannot import the enum).
LINEAR = 0
BSPLINE = 1
BEZIER = 2
CATMULL_ROM = 3


@njit(cache=True)
def curve_layout(n, basis, pin_ends, linear_as_bspline):
    """How a curve of n control points is evaluated: (basis used, lead, spans, vstep).

    ``lead`` is how many extra copies of each end point the expanded sequence Q carries
    (2 for a pinned B-spline: P0 P0 P0 P1 ... ; 1 for a pinned Catmull-Rom).  A curve too short
    for its basis is evaluated as a polyline.
    """
    if n < 2:
        return LINEAR, 0, 0, 1
    b = basis
    if b == LINEAR and linear_as_bspline:
        b = BSPLINE
    if b == BSPLINE:
        if pin_ends:
            return BSPLINE, 2, n + 1, 1
        if n >= 4:
            return BSPLINE, 0, n - 3, 1
    elif b == CATMULL_ROM:
        if pin_ends:
            return CATMULL_ROM, 1, n - 1, 1
        if n >= 4:
            return CATMULL_ROM, 0, n - 3, 1
    elif b == BEZIER:
        if n >= 4:
            return BEZIER, 0, (n - 1) // 3, 3
    return LINEAR, 0, n - 1, 1


@njit(cache=True)
def num_samples(n, basis, pin_ends, linear_as_bspline, k):
    """Samples of a curve: 0 for no point, 1 for one, else spans * k + 1."""
    if n <= 0:
        return 0
    if n == 1:
        return 1
    spans = curve_layout(n, basis, pin_ends, linear_as_bspline)[2]
    return spans * k + 1


@njit(cache=True, parallel=True)
def sample_counts_kernel(counts, basis, pin_ends, linear_as_bspline, k, out_counts):
    """Samples per curve (C,) for the layout rules of :func:`curve_layout`."""
    for c in prange(len(counts)):
        out_counts[c] = num_samples(counts[c], basis[c], pin_ends, linear_as_bspline, k)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _tessellate_curve(
    c,
    points,
    offsets,
    basis,
    out_offsets,
    weights,
    dweights,
    k,
    pin_ends,
    linear_as_bspline,
    fallback,
    reference,
    root_normals,
    consts,
    want_frames,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Tessellate curve c (arguments as :func:`tessellate_kernel`)."""
    one = consts[ONE]
    p0 = offsets[c]
    n = offsets[c + 1] - p0
    o0 = out_offsets[c]
    o1 = out_offsets[c + 1]
    if n <= 0:
        return
    ox = points[p0, 0]
    oy = points[p0, 1]
    oz = points[p0, 2]
    fx = fallback[c, 0]
    fy = fallback[c, 1]
    fz = fallback[c, 2]
    eb, lead, spans, vstep = curve_layout(n, basis[c], pin_ends, linear_as_bspline)
    # extent of the control points (relative tolerances scale with it)
    ext = one - one
    for i in range(1, n):
        for a in range(3):
            d = abs(out_points.dtype.type(points[p0 + i, a] - points[p0, a]))
            if d > ext:
                ext = d
    pos_tol = consts[POS_TOL] * ext
    deriv_tol = consts[DERIV_TOL] * ext
    deriv_tol2 = max(deriv_tol * deriv_tol, consts[TINY2])
    # a single point: one sample, the fallback tangent
    if n == 1:
        out_tangents[o0, 0] = fx
        out_tangents[o0, 1] = fy
        out_tangents[o0, 2] = fz
        out_points[o0, 0] = 0
        out_points[o0, 1] = 0
        out_points[o0, 2] = 0
    # pass A: points (relative to the root) and raw unit tangents, span by span
    last = n - 1
    deg_lo = o1  # range of samples before the tip whose derivative vanished
    deg_hi = o0
    tip_vanishes = False  # (a pinned B-spline's root and tip always do: kept apart, no scan between)
    for s in range(spans):
        q = s * vstep - lead
        i0 = p0 + min(max(q, 0), last)
        i1 = p0 + min(max(q + 1, 0), last)
        i2 = p0 + min(max(q + 2, 0), last)
        i3 = p0 + min(max(q + 3, 0), last)
        # the four control points of the span, relative to the root, in the compute dtype
        ax = out_points.dtype.type(points[i0, 0] - ox)
        ay = out_points.dtype.type(points[i0, 1] - oy)
        az = out_points.dtype.type(points[i0, 2] - oz)
        bx = out_points.dtype.type(points[i1, 0] - ox)
        by = out_points.dtype.type(points[i1, 1] - oy)
        bz = out_points.dtype.type(points[i1, 2] - oz)
        cx = out_points.dtype.type(points[i2, 0] - ox)
        cy = out_points.dtype.type(points[i2, 1] - oy)
        cz = out_points.dtype.type(points[i2, 2] - oz)
        dx = out_points.dtype.type(points[i3, 0] - ox)
        dy = out_points.dtype.type(points[i3, 1] - oy)
        dz = out_points.dtype.type(points[i3, 2] - oz)
        # differences for the derivative (quadratic form of the seed)
        e0x = bx - ax
        e0y = by - ay
        e0z = bz - az
        e1x = cx - bx
        e1y = cy - by
        e1z = cz - bz
        e2x = dx - cx
        e2y = dy - cy
        e2z = dz - cz
        jstop = k + 1 if s == spans - 1 else k
        base = o0 + s * k
        for j in range(jstop):
            w0 = weights[eb, j, 0]
            w1 = weights[eb, j, 1]
            w2 = weights[eb, j, 2]
            w3 = weights[eb, j, 3]
            g0 = dweights[eb, j, 0]
            g1 = dweights[eb, j, 1]
            g2 = dweights[eb, j, 2]
            idx = base + j
            out_points[idx, 0] = w0 * ax + w1 * bx + w2 * cx + w3 * dx
            out_points[idx, 1] = w0 * ay + w1 * by + w2 * cy + w3 * dy
            out_points[idx, 2] = w0 * az + w1 * bz + w2 * cz + w3 * dz
            tx = g0 * e0x + g1 * e1x + g2 * e2x
            ty = g0 * e0y + g1 * e1y + g2 * e2y
            tz = g0 * e0z + g1 * e1z + g2 * e2z
            t2 = tx * tx + ty * ty + tz * tz
            if t2 > deriv_tol2:
                inv = one / np.sqrt(t2)
                out_tangents[idx, 0] = tx * inv
                out_tangents[idx, 1] = ty * inv
                out_tangents[idx, 2] = tz * inv
            else:
                out_tangents[idx, 0] = 0
                out_tangents[idx, 1] = 0
                out_tangents[idx, 2] = 0
                if idx == o1 - 1:
                    tip_vanishes = True
                else:
                    deg_lo = min(deg_lo, idx)
                    deg_hi = max(deg_hi, idx + 1)
    # a pinned B-spline ends on its last control point (its weights sum to 1 only to rounding)
    if spans > 0 and lead == 2:
        out_points[o1 - 1, 0] = points[p0 + last, 0] - ox
        out_points[o1 - 1, 1] = points[p0 + last, 1] - oy
        out_points[o1 - 1, 2] = points[p0 + last, 2] - oz
    # pass B: vanishing derivatives take the chord to the nearest distinct sample
    pos_tol2 = max(pos_tol * pos_tol, consts[TINY2])
    if deg_lo < deg_hi:
        fix_tangents(out_points, out_tangents, o0, o1, deg_lo, deg_hi, fx, fy, fz, pos_tol2)
    if tip_vanishes:
        fix_tangents(out_points, out_tangents, o0, o1, o1 - 1, o1, fx, fy, fz, pos_tol2)
    # pass C: rotation-minimizing frames, moving the points back to world space on the way
    if want_frames:
        transport_curve(
            out_points,
            out_tangents,
            o0,
            o1,
            reference[c, 0],
            reference[c, 1],
            reference[c, 2],
            root_normals[c, 0],
            root_normals[c, 1],
            root_normals[c, 2],
            consts,
            pos_tol,
            True,
            ox,
            oy,
            oz,
            out_normals,
            out_binormals,
        )
    else:
        for i in range(o0, o1):
            out_points[i, 0] = out_points[i, 0] + ox
            out_points[i, 1] = out_points[i, 1] + oy
            out_points[i, 2] = out_points[i, 2] + oz
    # bases that interpolate their last control point end on it bit for bit ((P - O) + O may round)
    if spans > 0 and (lead > 0 or eb == LINEAR or (eb == BEZIER and spans * 3 == last)):
        out_points[o1 - 1, 0] = points[p0 + last, 0]
        out_points[o1 - 1, 1] = points[p0 + last, 1]
        out_points[o1 - 1, 2] = points[p0 + last, 2]


@njit(cache=True, parallel=True, fastmath=FASTMATH, error_model="numpy")
def tessellate_kernel(
    points,
    offsets,
    basis,
    out_offsets,
    block_starts,
    weights,
    dweights,
    k,
    pin_ends,
    linear_as_bspline,
    fallback,
    reference,
    root_normals,
    consts,
    want_frames,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Tessellate C curves into S_total samples with tangents (and frames if ``want_frames``).

    points (P,3) float32/float64; offsets (C+1,) int64; basis (C,) int8; out_offsets (C+1,) int64
    from :func:`sample_counts_kernel`; block_starts (B+1,) curve index of each parallel block;
    weights (4, k+1, 4) and dweights (4, k+1, 3) in the compute dtype; fallback, reference and
    root_normals (C,3) (zero rows of reference/root_normals: absent); consts (NUM_CONSTS,);
    out_* (S_total,3) in the compute dtype (normals/binormals may be (0,3) without frames).
    """
    for blk in prange(len(block_starts) - 1):
        for c in range(block_starts[blk], block_starts[blk + 1]):
            _tessellate_curve(
                c,
                points,
                offsets,
                basis,
                out_offsets,
                weights,
                dweights,
                k,
                pin_ends,
                linear_as_bspline,
                fallback,
                reference,
                root_normals,
                consts,
                want_frames,
                out_points,
                out_tangents,
                out_normals,
                out_binormals,
            )
