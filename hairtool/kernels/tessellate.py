"""Tessellation of guide curves: points, tangents and rotation-minimizing frames in one kernel.

Per curve (in parallel over curves, blocks balanced by output samples) and while its samples
are in L1: (A) points and derivatives span by span, (B) the chord fallback where a derivative
vanishes, (C) the frames, moving the points back to world space on the way.  Three paths compute
this: :func:`_lane_batch` for LANES consecutive curves of one layout at once (every loop across the
curves), :func:`_fast_curve` for one smooth curve (loops across its spans), and the general path,
sample by sample, for whatever the other two hand over.

What a call compiles follows from what it passes (numba drops switched-off code before typing):
without frames (out_normals None) neither the frames nor :func:`_fast_curve` (within about 15 % of
the general path there) are compiled; without scratch (None: float64 work, and the tests' general
path) only the general path is. The commands tessellate without frames, so their first run compiles
a fraction of the full kernel.

Every basis is evaluated the same way: span s of a curve reads four consecutive entries
``Q[s*vstep : s*vstep + 4]`` of its (virtually) expanded control points and takes weighted sums
with precomputed tables (``weights[basis, j]`` for the point at t = j/k, ``dweights[basis, j]``
for the derivative, applied to the three differences Q[i+1] - Q[i] as in the seed's quadratic
form).  Repeated end points (``lead``) are realised by clamping the control point index, so
nothing per curve is allocated.  All arithmetic happens on coordinates relative to the curve's
first control point, so a groom far from the origin keeps its precision in float32.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hairtool.kernels.frames import (
    COS_MAX_TURN,
    DERIV_TOL,
    FASTMATH,
    ONE,
    POS_TOL,
    RENORM_EVERY,
    SEED_TOL,
    TINY2,
    UNIT_TOL2,
    _unit_normal,
    carry_normal,
    curve_extent,
    double_reflection_guard,
    fix_tangents,
    seed_normal,
    transport_curve,
)
from hairtool.kernels.scratch import thread_rows
from hairtool.kernels.threads import parallel_range

#: Basis codes as in :class:`hairtool.curves.Basis` (kernels cannot import the enum).
LINEAR = 0
BSPLINE = 1
BEZIER = 2
CATMULL_ROM = 3


@njit(cache=True, _nrt=False)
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


@njit(cache=True, _nrt=False)
def num_samples(n, basis, pin_ends, linear_as_bspline, k):
    """Samples of a curve: 0 for no point, 1 for one, else spans * k + 1."""
    if n <= 0:
        return 0
    if n == 1:
        return 1
    spans = curve_layout(n, basis, pin_ends, linear_as_bspline)[2]
    return spans * k + 1


@njit(cache=True, _nrt=False)
def sample_counts_kernel(counts, basis, pin_ends, linear_as_bspline, k, out_counts):
    """Samples per curve (C,) for the layout rules of :func:`curve_layout` (serial: a few
    nanoseconds per curve)."""
    for c in range(len(counts)):
        out_counts[c] = num_samples(counts[c], basis[c], pin_ends, linear_as_bspline, k)


@njit(cache=True, _nrt=False, inline="always")
def _exact_tip(points, p0, last, o_last, eb, lead, spans, out_points):
    """Bases that interpolate their last control point end on it bit for bit ((P - O) + O may round)."""
    if spans > 0 and (lead > 0 or eb == LINEAR or (eb == BEZIER and spans * 3 == last)):
        out_points[o_last, 0] = points[p0 + last, 0]
        out_points[o_last, 1] = points[p0 + last, 1]
        out_points[o_last, 2] = points[p0 + last, 2]


#: Layout of the fast path's per-thread scratch (:func:`make_scratch`): rows of ROW entries each,
#: control points Q (3 rows), points P (3), tangents T (3), each step's D = M - I (9, M the matrix
#: that carries the normal: see :func:`_dr_step`) and a flag F
#: (nonzero where a step needs the general carry).  ROW is a compile-time constant, so LLVM sees
#: every access of a loop as one pointer plus constant offsets and needs few runtime alias checks
#: to vectorize it; 1040 = 16 * 65 puts the rows on different cache sets.
_Q = 0
_P = 3
_T = 6
_M = 9
_F = 18
SCRATCH_ROWS = 19
ROW = 1040

#: Row offsets as unsigned integers, for the serial pass (no wraparound code on its indices).
U_F = np.uint64(_F * ROW)
U_M = np.uint64(_M * ROW)
U_M_1 = np.uint64((_M + 1) * ROW)
U_M_2 = np.uint64((_M + 2) * ROW)
U_M_3 = np.uint64((_M + 3) * ROW)
U_M_4 = np.uint64((_M + 4) * ROW)
U_M_5 = np.uint64((_M + 5) * ROW)
U_M_6 = np.uint64((_M + 6) * ROW)
U_M_7 = np.uint64((_M + 7) * ROW)
U_M_8 = np.uint64((_M + 8) * ROW)
U_P = np.uint64(_P * ROW)
U_P_1 = np.uint64((_P + 1) * ROW)
U_P_2 = np.uint64((_P + 2) * ROW)
U_T = np.uint64(_T * ROW)
U_T_1 = np.uint64((_T + 1) * ROW)
U_T_2 = np.uint64((_T + 2) * ROW)


#: Curves in one batch of the lane path (:func:`_lane_batch`): each quantity of one sample is a run
#: of LANES values, one per curve, so that its loops run across curves (one 64-byte line of float32).
LANES = 16
#: Samples (and expanded control points) of a lane batch's curves at most.
LANE_SAMPLES = 1040
#: The lane scratch, after the per-curve rows: sample i's quantity r (points 0-2, tangents 3-5,
#: normals 6-8) of lane l at (i * _NR + r) * LANES + l, so that one loop's accesses are one pointer
#: plus constants (LLVM then proves them apart and vectorizes without alias checks); then the
#: expanded control points, point q's axis a at (3 q + a) * LANES + l; then one row each of the
#: lanes' squared position and derivative tolerances and of their flags.
_NR = 9
_LP = 0
_LT = 3
_LN = 6
LANE0 = SCRATCH_ROWS * ROW + 16  # lane region start, a whole number of 64-byte lines in
_LQ = _NR * LANE_SAMPLES * LANES
_LTOL = _LQ + 3 * LANE_SAMPLES * LANES
LANE_SIZE = _LTOL + 3 * LANES


def make_scratch(dtype) -> np.ndarray:
    """Per-thread scratch of :func:`_fast_curve` and :func:`_lane_batch`: (threads, size) in the compute
    dtype, each row starting on a 64-byte line (so that every lane run fills one or two lines) and
    a whole number of lines long (no line shared between threads)."""
    dt = np.dtype(dtype)
    line = 64 // dt.itemsize
    size = -(-(LANE0 + LANE_SIZE) // line) * line
    rows = thread_rows()
    buf = np.empty(rows * size + line, dt)
    skip = (-buf.ctypes.data % 64) // dt.itemsize
    return buf[skip : skip + rows * size].reshape(rows, size)


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _eval_span(q, o, i, s, w0, w1, w2, w3, g0, g1, g2, one, deriv_tol2):
    """Point and unit tangent from Q columns i:i+4 of ``q`` into column s of ``o``; returns whether
    the derivative vanished (the tangent is then zero)."""
    ax = q[_Q * ROW + i]
    bx = q[_Q * ROW + i + 1]
    cx = q[_Q * ROW + i + 2]
    dx = q[_Q * ROW + i + 3]
    ay = q[(_Q + 1) * ROW + i]
    by = q[(_Q + 1) * ROW + i + 1]
    cy = q[(_Q + 1) * ROW + i + 2]
    dy = q[(_Q + 1) * ROW + i + 3]
    az = q[(_Q + 2) * ROW + i]
    bz = q[(_Q + 2) * ROW + i + 1]
    cz = q[(_Q + 2) * ROW + i + 2]
    dz = q[(_Q + 2) * ROW + i + 3]
    o[_P * ROW + s] = w0 * ax + w1 * bx + w2 * cx + w3 * dx
    o[(_P + 1) * ROW + s] = w0 * ay + w1 * by + w2 * cy + w3 * dy
    o[(_P + 2) * ROW + s] = w0 * az + w1 * bz + w2 * cz + w3 * dz
    ex = g0 * (bx - ax) + g1 * (cx - bx) + g2 * (dx - cx)
    ey = g0 * (by - ay) + g1 * (cy - by) + g2 * (dy - cy)
    ez = g0 * (bz - az) + g1 * (cz - bz) + g2 * (dz - cz)
    t2 = ex * ex + ey * ey + ez * ez
    ok = t2 > deriv_tol2
    inv = one / math.sqrt(t2)
    zero = one - one
    o[_T * ROW + s] = ex * inv if ok else zero
    o[(_T + 1) * ROW + s] = ey * inv if ok else zero
    o[(_T + 2) * ROW + s] = ez * inv if ok else zero
    return not ok


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _eval_row(sc, col0, q0, count, lo, hi, weights, dweights, eb, j, one, deriv_tol2):
    """Points and unit tangents at t = j / k of ``count`` spans, span s reading Q from column
    q0 + s and writing column col0 + s.  Returns whether a derivative vanished at some s in lo:hi.
    (Rows are sliced so that every index is a loop counter plus a constant: LLVM vectorizes a loop
    only where it can bound its indices.  The flag is an "or", not a count: an integer count is
    int64 in numba, which halves the vector width.)"""
    w0 = weights[eb, j, 0]
    w1 = weights[eb, j, 1]
    w2 = weights[eb, j, 2]
    w3 = weights[eb, j, 3]
    g0 = dweights[eb, j, 0]
    g1 = dweights[eb, j, 1]
    g2 = dweights[eb, j, 2]
    q = sc[q0:]
    o = sc[col0:]
    vanish = False
    for s in range(count):
        v = _eval_span(q, o, s, s, w0, w1, w2, w3, g0, g1, g2, one, deriv_tol2)
        vanish |= v & (s >= lo) & (s < hi)
    return vanish


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _chord_tangent(sc, end, k, ns, num, pos_tol2):
    """The root's (end 0) or tip's (end num - 1) tangent from the chord to the nearest sample at
    least pos_tol away, forward from the root and backward from the tip, as fix_tangents does
    (a pinned B-spline starts as t^3, so at large k the first samples are closer than that).
    Returns False if there is none."""
    dst = 0 if end == 0 else (end % k) * ns + end // k
    step = 1 if end == 0 else -1
    i = end + step
    while 0 <= i < num:
        col = (i % k) * ns + i // k
        a = dst if end == 0 else col
        b = col if end == 0 else dst
        dx = sc[_P * ROW + b] - sc[_P * ROW + a]
        dy = sc[(_P + 1) * ROW + b] - sc[(_P + 1) * ROW + a]
        dz = sc[(_P + 2) * ROW + b] - sc[(_P + 2) * ROW + a]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > pos_tol2:
            inv = math.sqrt(d2) ** -1
            sc[_T * ROW + dst] = dx * inv
            sc[(_T + 1) * ROW + dst] = dy * inv
            sc[(_T + 2) * ROW + dst] = dz * inv
            return True
        i += step
    return False


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _dr_step(a, b, s, pos_tol2, one, half, cos_max_turn):
    """:func:`_dr_matrix` of the step from column s of ``a`` to column s of ``b``."""
    return _dr_matrix(
        a[_T * ROW + s],
        a[(_T + 1) * ROW + s],
        a[(_T + 2) * ROW + s],
        b[_T * ROW + s],
        b[(_T + 1) * ROW + s],
        b[(_T + 2) * ROW + s],
        b[_P * ROW + s] - a[_P * ROW + s],
        b[(_P + 1) * ROW + s] - a[(_P + 1) * ROW + s],
        b[(_P + 2) * ROW + s] - a[(_P + 2) * ROW + s],
        pos_tol2,
        one,
        half,
        cos_max_turn,
    )


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _dr_matrix(tx, ty, tz, ux, uy, uz, vx, vy, vz, pos_tol2, one, half, cos_max_turn):
    """Flag (1 where the guards refuse) and the matrix D (row-major) of the double reflection from
    unit tangent T to unit tangent U over chord v: :func:`hairtool.kernels.frames.carry_normal`
    written as N' = N + D N, D = -(a v^T + w z^T)."""
    two = one + one
    four = two + two
    zero = one - one
    ok, c1, vt, vu, _ = double_reflection_guard(
        tx, ty, tz, ux, uy, uz, vx, vy, vz, pos_tol2, one, half, cos_max_turn
    )
    # D = M - I = -(a v^T + w z^T) of carry_normal, expanded so that no two large terms cancel: with
    # e = U - T and h = 1 - T.U = e.e / 2, D = -(4 h v v^T + 2 c1 e e^T - 4 vu e v^T + 4 vt v e^T) / dd.
    # Every term is as small as the step's rotation, so a nearly straight step rounds to a nearly
    # exact identity (M's diagonal, 1 - 2 v_i^2 / c1 + ..., would carry an eps-sized twist per step)
    ex = ux - tx
    ey = uy - ty
    ez = uz - tz
    h = half * (ex * ex + ey * ey + ez * ez)
    inv = one / (two * c1 * h + four * vt * vu)
    cv = four * h * inv
    ce = two * c1 * inv
    cu = four * vu * inv
    ct4 = four * vt * inv
    # -D_ij = cv v_i v_j + ce e_i e_j - cu e_i v_j + ct4 v_i e_j
    px = cv * vx - cu * ex  # coefficient of v_j in row i, then of e_j: p_i v_j + q_i e_j
    py = cv * vy - cu * ey
    pz = cv * vz - cu * ez
    qx = ce * ex + ct4 * vx
    qy = ce * ey + ct4 * vy
    qz = ce * ez + ct4 * vz
    return (
        zero if ok else one,
        -(px * vx + qx * ex),
        -(px * vy + qx * ey),
        -(px * vz + qx * ez),
        -(py * vx + qy * ex),
        -(py * vy + qy * ey),
        -(py * vz + qy * ez),
        -(pz * vx + qz * ex),
        -(pz * vy + qz * ey),
        -(pz * vz + qz * ez),
    )


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _step_matrices(sc, shift, count, pos_tol2, one, half, cos_max_turn):
    """The carry maps of the steps from column m to m + shift (m < count), stored at m + shift, with
    F = 1 where the double reflection's guards refuse (the serial pass then carries that step by
    carry_normal, i.e. by the minimal rotation).  Vectorized over steps, in two loops of five
    stored rows each: with more, LLVM gives up on its alias checks and vectorizes neither."""
    b = sc[shift:]
    for m in range(count):
        f, m00, m01, m02, m10, m11, m12, m20, m21, m22 = _dr_step(sc, b, m, pos_tol2, one, half, cos_max_turn)
        b[_F * ROW + m] = f
        b[_M * ROW + m] = m00
        b[(_M + 1) * ROW + m] = m01
        b[(_M + 2) * ROW + m] = m02
        b[(_M + 3) * ROW + m] = m10
    for m in range(count):
        f, m00, m01, m02, m10, m11, m12, m20, m21, m22 = _dr_step(sc, b, m, pos_tol2, one, half, cos_max_turn)
        b[(_M + 4) * ROW + m] = m11
        b[(_M + 5) * ROW + m] = m12
        b[(_M + 6) * ROW + m] = m20
        b[(_M + 7) * ROW + m] = m21
        b[(_M + 8) * ROW + m] = m22


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _emit(op, ot, i, sc, col, ox, oy, oz, tx, ty, tz):
    """Write sample i: the point from scratch column col moved back to world space, tangent T."""
    op[i, 0] = sc[U_P + col] + ox
    op[i, 1] = sc[U_P_1 + col] + oy
    op[i, 2] = sc[U_P_2 + col] + oz
    ot[i, 0] = tx
    ot[i, 1] = ty
    ot[i, 2] = tz


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _emit_frame(on, ob, i, tx, ty, tz, nx, ny, nz):
    """Write sample i's normal N and binormal T x N."""
    on[i, 0] = nx
    on[i, 1] = ny
    on[i, 2] = nz
    ob[i, 0] = ty * nz - tz * ny
    ob[i, 1] = tz * nx - tx * nz
    ob[i, 2] = tx * ny - ty * nx


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", forceinline=True)
def _fast_curve(
    c,
    points,
    p0,
    n,
    o0,
    o1,
    eb,
    lead,
    spans,
    vstep,
    weights,
    dweights,
    k,
    reference,
    root_normals,
    consts,
    pos_tol2,
    deriv_tol2,
    want_frames,
    sc,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Curve c by the vectorized path, or False (nothing written) where it needs the general one.

    The general path (:func:`_tessellate_curve`) goes sample by sample.  This one computes the same
    quantities with loops that LLVM vectorizes, in this thread's scratch ``sc``.  Its columns form
    k + 1 blocks of ns = spans + 1: column j ns + s holds t = j / k of span s (block k repeats block
    0 one span on, i.e. t = 1 of span s; the tip, t = 1 of the last span, is block 0's last column).
    So the points and derivatives at one t are one loop over spans, and the double reflections of
    all steps are one loop over columns (from m to m + ns).  Only the carrying of the normal is
    serial (N + D N per sample, D = M - I the step's matrix minus the identity, or
    :func:`carry_normal` at a step its guards refuse), and it writes the outputs.  Columns s = spans
    of blocks 1..k are padding (finite, never output).

    It applies to every basis but Bezier when the curve's only vanishing derivatives are at its root
    and tip (as every pinned B-spline's), each with a distinct sample to take the chord to, and its
    samples fit a scratch row ((k + 1) (spans + 1) <= ROW: 519 samples at k = 1, 829 at k = 4);
    otherwise it returns False before writing anything.  (Bezier would need a second copy of the span
    loop with stride 3, which LLVM merges back into one loop it cannot vectorize.)  Points and
    tangents are the general path's arithmetic, and so are the frames up to the order of rounding.
    """
    one = consts[ONE]
    zero = one - one
    half = one / (one + one)
    ns = spans + 1
    last = n - 1
    nq = spans + 4  # Q columns read, the padding span's included
    if vstep != 1 or nq > ROW or (k + 1) * ns > ROW:
        return False  # Bezier (spans 3 points apart), or longer than a scratch row
    ox = points[p0, 0]
    oy = points[p0, 1]
    oz = points[p0, 2]
    # the expanded control points Q (repeated ends by clamping), relative to the root
    for q in range(nq):
        i = p0 + min(max(q - lead, 0), last)
        sc[_Q * ROW + q] = out_points.dtype.type(points[i, 0] - ox)
        sc[(_Q + 1) * ROW + q] = out_points.dtype.type(points[i, 1] - oy)
        sc[(_Q + 2) * ROW + q] = out_points.dtype.type(points[i, 2] - oz)
    # points and unit tangents, one block (t = j / k) at a time, padding column included
    vanish = False  # at an interior sample (the root's and tip's are handled below)
    for j in range(k):
        lo = 1 if j == 0 else 0
        vanish |= _eval_row(sc, j * ns, 0, ns, lo, spans, weights, dweights, eb, j, one, deriv_tol2)
    if vanish:
        return False
    # the tip: t = 1 of the last span, in block 0's last column
    _eval_row(sc, spans, spans - 1, 1, 0, 0, weights, dweights, eb, k, one, deriv_tol2)
    if lead == 2:
        sc[_P * ROW + spans] = points[p0 + last, 0] - ox
        sc[(_P + 1) * ROW + spans] = points[p0 + last, 1] - oy
        sc[(_P + 2) * ROW + spans] = points[p0 + last, 2] - oz
    # a vanishing derivative at the root or tip takes the chord to the nearest distinct sample (as
    # fix_tangents); without one the general path takes over
    root_vanishes = sc[_T * ROW] == 0 and sc[(_T + 1) * ROW] == 0 and sc[(_T + 2) * ROW] == 0
    tip_vanishes = (
        sc[_T * ROW + spans] == 0 and sc[(_T + 1) * ROW + spans] == 0 and sc[(_T + 2) * ROW + spans] == 0
    )
    num = spans * k + 1
    if root_vanishes and not _chord_tangent(sc, 0, k, ns, num, pos_tol2):
        return False
    if tip_vanishes and not _chord_tangent(sc, num - 1, k, ns, num, pos_tol2):
        return False
    # block k: block 0 one span on (t = 1 of span s is t = 0 of span s + 1)
    blk = sc[k * ns :]
    nxt = sc[1:]
    for r in range(_P, _T + 3):
        for s in range(ns):
            blk[r * ROW + s] = nxt[r * ROW + s]
    cos_max_turn = consts[COS_MAX_TURN]
    # (every frame block below sits under "out_normals is not None": numba drops them before typing
    # where the wrapper passes None, i.e. without frames)
    if out_normals is not None:
        if want_frames:
            _step_matrices(sc, ns, k * ns, pos_tol2, one, half, cos_max_turn)
    # serial pass in sample order (sample i = s k + j at column j ns + s), writing every output
    seed_tol = consts[SEED_TOL]
    unit_tol2 = consts[UNIT_TOL2]
    op = out_points[o0:o1]
    ot = out_tangents[o0:o1]
    if out_normals is not None:
        on = out_normals[o0:o1]
        ob = out_binormals[o0:o1]
    tx = sc[_T * ROW]
    ty = sc[(_T + 1) * ROW]
    tz = sc[(_T + 2) * ROW]
    nx = zero
    ny = zero
    nz = zero
    if out_normals is not None and want_frames:
        nx, ny, nz = seed_normal(
            tx,
            ty,
            tz,
            reference[c, 0],
            reference[c, 1],
            reference[c, 2],
            root_normals[c, 0],
            root_normals[c, 1],
            root_normals[c, 2],
            one,
            seed_tol,
        )
    # indices as unsigned integers (U_* are the rows' offsets): numba then adds no negative-index
    # wraparound to each access
    u_ns = np.uint64(ns)
    u_k = np.uint64(k)
    _emit(op, ot, np.uint64(0), sc, np.uint64(0), ox, oy, oz, tx, ty, tz)
    if out_normals is not None:
        if want_frames:
            _emit_frame(on, ob, np.uint64(0), tx, ty, tz, nx, ny, nz)
    for s in range(spans):
        us = np.uint64(s)
        for j in range(1, k + 1):
            uj = np.uint64(j)
            col = uj * u_ns + us  # sample s k + j (block k: the next span's t = 0)
            ux = sc[U_T + col]
            uy = sc[U_T_1 + col]
            uz = sc[U_T_2 + col]
            if out_normals is not None and want_frames:
                if sc[U_F + col] == 0:
                    # N + D N, accumulated onto N (three multiply-adds deep)
                    mx = sc[U_M + col] * nx + (sc[U_M_1 + col] * ny + (sc[U_M_2 + col] * nz + nx))
                    my = sc[U_M_3 + col] * nx + (sc[U_M_4 + col] * ny + (sc[U_M_5 + col] * nz + ny))
                    mz = sc[U_M_6 + col] * nx + (sc[U_M_7 + col] * ny + (sc[U_M_8 + col] * nz + nz))
                    nx = mx
                    ny = my
                    nz = mz
                else:
                    # a step the double reflection does not handle: as the general path
                    frm = col - u_ns
                    nx, ny, nz = carry_normal(
                        tx,
                        ty,
                        tz,
                        ux,
                        uy,
                        uz,
                        sc[U_P + col] - sc[U_P + frm],
                        sc[U_P_1 + col] - sc[U_P_1 + frm],
                        sc[U_P_2 + col] - sc[U_P_2 + frm],
                        nx,
                        ny,
                        nz,
                        pos_tol2,
                        one,
                        half,
                        unit_tol2,
                        cos_max_turn,
                        seed_tol,
                    )
                i = s * k + j
                if i % RENORM_EVERY == 0 or i == num - 1:
                    nx, ny, nz = _unit_normal(ux, uy, uz, nx, ny, nz, one, seed_tol)
            _emit(op, ot, us * u_k + uj, sc, col, ox, oy, oz, ux, uy, uz)
            if out_normals is not None:
                if want_frames:
                    _emit_frame(on, ob, us * u_k + uj, ux, uy, uz, nx, ny, nz)
            tx = ux
            ty = uy
            tz = uz
    return True


#: What :func:`_lane_batch` did: nothing (the curves differ in layout, or are too long), all of them,
#: or nothing after all (a curve needs a per-curve path: the next LANES curves take them).
LANE_NO = 0
LANE_DONE = 1
LANE_HANDED_OVER = 2


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def _lane_chord(sc, lane, end, num, pos_tol2):
    """:func:`_chord_tangent` of lane ``lane`` in the lane scratch (sample-major, see LANES)."""
    step = 1 if end == 0 else -1
    i = end + step
    while 0 <= i < num:
        a = end if end == 0 else i
        b = i if end == 0 else end
        dx = sc[(b * _NR + _LP) * LANES + lane] - sc[(a * _NR + _LP) * LANES + lane]
        dy = sc[(b * _NR + _LP + 1) * LANES + lane] - sc[(a * _NR + _LP + 1) * LANES + lane]
        dz = sc[(b * _NR + _LP + 2) * LANES + lane] - sc[(a * _NR + _LP + 2) * LANES + lane]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > pos_tol2:
            inv = math.sqrt(d2) ** -1
            sc[(end * _NR + _LT) * LANES + lane] = dx * inv
            sc[(end * _NR + _LT + 1) * LANES + lane] = dy * inv
            sc[(end * _NR + _LT + 2) * LANES + lane] = dz * inv
            return True
        i += step
    return False


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", forceinline=True)
def _lane_batch(
    c0,
    points,
    offsets,
    basis,
    out_offsets,
    weights,
    dweights,
    k,
    pin_ends,
    linear_as_bspline,
    reference,
    root_normals,
    consts,
    want_frames,
    scratch,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Curves c0 .. c0 + LANES - 1 together, one per SIMD lane, where they share their layout (the
    same control point count and basis); returns LANE_NO, LANE_DONE or LANE_HANDED_OVER.

    It computes what :func:`_fast_curve` computes, with the same arithmetic per curve, but every loop
    runs across the batch's curves: the points and derivatives of one sample, and, above all, the
    serial carrying of the normal, whose latency one curve at a time cannot hide.  A step the
    double reflection's guards refuse, and the re-orthonormalization every RENORM_EVERY samples,
    are done per lane.  It hands the batch over, before writing anything, where a curve's
    derivative vanishes inside it or at an end with no distinct sample to take the chord to.
    """
    n = offsets[c0 + 1] - offsets[c0]
    b0 = basis[c0]
    for lane in range(1, LANES):
        if offsets[c0 + lane + 1] - offsets[c0 + lane] != n or basis[c0 + lane] != b0:
            return LANE_NO
    if n < 2:
        return LANE_NO
    eb, lead, spans, vstep = curve_layout(n, b0, pin_ends, linear_as_bspline)
    num = spans * k + 1
    nq = (spans - 1) * vstep + 4  # expanded control points read
    if spans <= 0 or num > LANE_SAMPLES or nq > LANE_SAMPLES:
        return LANE_NO
    one = consts[ONE]
    zero = one - one
    half = one / (one + one)
    last = n - 1
    sc = scratch[LANE0:]
    qs = sc[_LQ:]
    tol = sc[_LTOL:]
    # tolerances and expanded control points (repeated ends by clamping), relative to each root
    for lane in range(LANES):
        p0 = offsets[c0 + lane]
        _, tol[lane], tol[LANES + lane] = curve_tolerances(points, p0, n, consts)
        ox = points[p0, 0]
        oy = points[p0, 1]
        oz = points[p0, 2]
        ql = qs[lane:]
        for q in range(nq):
            i = p0 + min(max(q - lead, 0), last)
            ql[(3 * q) * LANES] = out_points.dtype.type(points[i, 0] - ox)
            ql[(3 * q + 1) * LANES] = out_points.dtype.type(points[i, 1] - oy)
            ql[(3 * q + 2) * LANES] = out_points.dtype.type(points[i, 2] - oz)
    # points and unit tangents, sample by sample (the tip is t = 1 of the last span)
    vanish = False  # at an interior sample
    for s in range(spans):
        q = qs[s * vstep * 3 * LANES :]
        for j in range(k + 1 if s == spans - 1 else k):
            w0 = weights[eb, j, 0]
            w1 = weights[eb, j, 1]
            w2 = weights[eb, j, 2]
            w3 = weights[eb, j, 3]
            g0 = dweights[eb, j, 0]
            g1 = dweights[eb, j, 1]
            g2 = dweights[eb, j, 2]
            i = s * k + j
            o = sc[i * _NR * LANES :]
            interior = (i > 0) & (i < num - 1)
            for lane in range(LANES):
                ax = q[lane]
                ay = q[LANES + lane]
                az = q[2 * LANES + lane]
                bx = q[3 * LANES + lane]
                by = q[4 * LANES + lane]
                bz = q[5 * LANES + lane]
                cx = q[6 * LANES + lane]
                cy = q[7 * LANES + lane]
                cz = q[8 * LANES + lane]
                dx = q[9 * LANES + lane]
                dy = q[10 * LANES + lane]
                dz = q[11 * LANES + lane]
                o[_LP * LANES + lane] = w0 * ax + w1 * bx + w2 * cx + w3 * dx
                o[(_LP + 1) * LANES + lane] = w0 * ay + w1 * by + w2 * cy + w3 * dy
                o[(_LP + 2) * LANES + lane] = w0 * az + w1 * bz + w2 * cz + w3 * dz
                ex = g0 * (bx - ax) + g1 * (cx - bx) + g2 * (dx - cx)
                ey = g0 * (by - ay) + g1 * (cy - by) + g2 * (dy - cy)
                ez = g0 * (bz - az) + g1 * (cz - bz) + g2 * (dz - cz)
                t2 = ex * ex + ey * ey + ez * ez
                ok = t2 > tol[LANES + lane]
                inv = one / math.sqrt(t2)
                o[_LT * LANES + lane] = ex * inv if ok else zero
                o[(_LT + 1) * LANES + lane] = ey * inv if ok else zero
                o[(_LT + 2) * LANES + lane] = ez * inv if ok else zero
                vanish |= (not ok) & interior
    if vanish:
        return LANE_HANDED_OVER
    tip = (num - 1) * _NR * LANES
    for lane in range(LANES):
        p0 = offsets[c0 + lane]
        if lead == 2:
            # a pinned B-spline ends on its last control point
            sc[tip + _LP * LANES + lane] = points[p0 + last, 0] - points[p0, 0]
            sc[tip + (_LP + 1) * LANES + lane] = points[p0 + last, 1] - points[p0, 1]
            sc[tip + (_LP + 2) * LANES + lane] = points[p0 + last, 2] - points[p0, 2]
        # a vanishing derivative at the root or tip takes the chord to the nearest distinct sample
        for end in (0, num - 1):
            e = end * _NR * LANES + lane
            if sc[e + _LT * LANES] == 0 and sc[e + (_LT + 1) * LANES] == 0 and sc[e + (_LT + 2) * LANES] == 0:
                if not _lane_chord(sc, lane, end, num, tol[lane]):
                    return LANE_HANDED_OVER
    if out_normals is not None and want_frames:  # (dropped before typing without frames: None)
        seed_tol = consts[SEED_TOL]
        unit_tol2 = consts[UNIT_TOL2]
        cos_max_turn = consts[COS_MAX_TURN]
        flag = tol[2 * LANES :]
        for lane in range(LANES):
            c = c0 + lane
            nx, ny, nz = seed_normal(
                sc[_LT * LANES + lane],
                sc[(_LT + 1) * LANES + lane],
                sc[(_LT + 2) * LANES + lane],
                reference[c, 0],
                reference[c, 1],
                reference[c, 2],
                root_normals[c, 0],
                root_normals[c, 1],
                root_normals[c, 2],
                one,
                seed_tol,
            )
            sc[_LN * LANES + lane] = nx
            sc[(_LN + 1) * LANES + lane] = ny
            sc[(_LN + 2) * LANES + lane] = nz
        # the serial chain, across lanes: sample i's normal from sample i - 1's (row a to row b)
        for i in range(1, num):
            a = sc[(i - 1) * _NR * LANES :]
            refused = False
            for lane in range(LANES):
                f, d00, d01, d02, d10, d11, d12, d20, d21, d22 = _dr_matrix(
                    a[_LT * LANES + lane],
                    a[(_LT + 1) * LANES + lane],
                    a[(_LT + 2) * LANES + lane],
                    a[(_NR + _LT) * LANES + lane],
                    a[(_NR + _LT + 1) * LANES + lane],
                    a[(_NR + _LT + 2) * LANES + lane],
                    a[(_NR + _LP) * LANES + lane] - a[_LP * LANES + lane],
                    a[(_NR + _LP + 1) * LANES + lane] - a[(_LP + 1) * LANES + lane],
                    a[(_NR + _LP + 2) * LANES + lane] - a[(_LP + 2) * LANES + lane],
                    tol[lane],
                    one,
                    half,
                    cos_max_turn,
                )
                nx = a[_LN * LANES + lane]
                ny = a[(_LN + 1) * LANES + lane]
                nz = a[(_LN + 2) * LANES + lane]
                # N + D N, accumulated onto N (three multiply-adds deep), as _fast_curve
                a[(_NR + _LN) * LANES + lane] = d00 * nx + (d01 * ny + (d02 * nz + nx))
                a[(_NR + _LN + 1) * LANES + lane] = d10 * nx + (d11 * ny + (d12 * nz + ny))
                a[(_NR + _LN + 2) * LANES + lane] = d20 * nx + (d21 * ny + (d22 * nz + nz))
                flag[lane] = f
                refused |= f != 0
            renorm = i % RENORM_EVERY == 0 or i == num - 1
            if refused or renorm:
                for lane in range(LANES):
                    ux = a[(_NR + _LT) * LANES + lane]
                    uy = a[(_NR + _LT + 1) * LANES + lane]
                    uz = a[(_NR + _LT + 2) * LANES + lane]
                    if flag[lane] != 0:
                        # a step the double reflection does not handle: as the general path
                        nx, ny, nz = carry_normal(
                            a[_LT * LANES + lane],
                            a[(_LT + 1) * LANES + lane],
                            a[(_LT + 2) * LANES + lane],
                            ux,
                            uy,
                            uz,
                            a[(_NR + _LP) * LANES + lane] - a[_LP * LANES + lane],
                            a[(_NR + _LP + 1) * LANES + lane] - a[(_LP + 1) * LANES + lane],
                            a[(_NR + _LP + 2) * LANES + lane] - a[(_LP + 2) * LANES + lane],
                            a[_LN * LANES + lane],
                            a[(_LN + 1) * LANES + lane],
                            a[(_LN + 2) * LANES + lane],
                            tol[lane],
                            one,
                            half,
                            unit_tol2,
                            cos_max_turn,
                            seed_tol,
                        )
                    else:
                        nx = a[(_NR + _LN) * LANES + lane]
                        ny = a[(_NR + _LN + 1) * LANES + lane]
                        nz = a[(_NR + _LN + 2) * LANES + lane]
                    if renorm:
                        nx, ny, nz = _unit_normal(ux, uy, uz, nx, ny, nz, one, seed_tol)
                    a[(_NR + _LN) * LANES + lane] = nx
                    a[(_NR + _LN + 1) * LANES + lane] = ny
                    a[(_NR + _LN + 2) * LANES + lane] = nz
    # the outputs, curve by curve, points moved back to world space
    for lane in range(LANES):
        c = c0 + lane
        p0 = offsets[c]
        ox = points[p0, 0]
        oy = points[p0, 1]
        oz = points[p0, 2]
        o0 = out_offsets[c]
        op = out_points[o0 : o0 + num]
        ot = out_tangents[o0 : o0 + num]
        if out_normals is not None:
            on = out_normals[o0 : o0 + num]
            ob = out_binormals[o0 : o0 + num]
        for i in range(num):
            r = sc[i * _NR * LANES + lane :]
            op[i, 0] = r[_LP * LANES] + ox
            op[i, 1] = r[(_LP + 1) * LANES] + oy
            op[i, 2] = r[(_LP + 2) * LANES] + oz
            tx = r[_LT * LANES]
            ty = r[(_LT + 1) * LANES]
            tz = r[(_LT + 2) * LANES]
            ot[i, 0] = tx
            ot[i, 1] = ty
            ot[i, 2] = tz
            if out_normals is not None and want_frames:
                nx = r[_LN * LANES]
                ny = r[(_LN + 1) * LANES]
                nz = r[(_LN + 2) * LANES]
                on[i, 0] = nx
                on[i, 1] = ny
                on[i, 2] = nz
                ob[i, 0] = ty * nz - tz * ny
                ob[i, 1] = tz * nx - tx * nz
                ob[i, 2] = tx * ny - ty * nx
        _exact_tip(points, p0, last, o0 + num - 1, eb, lead, spans, out_points)
    return LANE_DONE


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", inline="always")
def curve_tolerances(points, p0, n, consts):
    """(pos_tol, pos_tol^2, deriv_tol^2) of the curve of n control points from p0, in the compute
    dtype of ``consts``: relative tolerances scale with the control points' extent (the largest
    coordinate difference from the root, rounded to the compute dtype; floored at TINY2 when
    squared)."""
    ext = consts.dtype.type(curve_extent(points, p0, p0 + n))
    pos_tol = consts[POS_TOL] * ext
    deriv_tol = consts[DERIV_TOL] * ext
    return pos_tol, max(pos_tol * pos_tol, consts[TINY2]), max(deriv_tol * deriv_tol, consts[TINY2])


@njit(cache=True, _nrt=False, fastmath=FASTMATH, error_model="numpy", forceinline=True)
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
    scratch,
    worker,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Tessellate curve c (arguments as :func:`tessellate_kernel`, ``worker`` the scratch row): by
    :func:`_fast_curve` where it applies (and ``scratch`` is not None), else sample by sample."""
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
    pos_tol, pos_tol2, deriv_tol2 = curve_tolerances(points, p0, n, consts)
    # (without frames the general path is within about 15 % of the vectorized one: it is not compiled)
    if scratch is not None and out_normals is not None and spans > 0:
        if _fast_curve(
            c,
            points,
            p0,
            n,
            o0,
            o1,
            eb,
            lead,
            spans,
            vstep,
            weights,
            dweights,
            k,
            reference,
            root_normals,
            consts,
            pos_tol2,
            deriv_tol2,
            True,
            scratch[worker],
            out_points,
            out_tangents,
            out_normals,
            out_binormals,
        ):
            _exact_tip(points, p0, n - 1, o1 - 1, eb, lead, spans, out_points)
            return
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
                inv = one / math.sqrt(t2)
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
    if deg_lo < deg_hi:
        fix_tangents(out_points, out_tangents, o0, o1, deg_lo, deg_hi, fx, fy, fz, pos_tol2)
    if tip_vanishes:
        fix_tangents(out_points, out_tangents, o0, o1, o1 - 1, o1, fx, fy, fz, pos_tol2)
    # pass C: rotation-minimizing frames, moving the points back to world space on the way
    if out_normals is not None:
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
    _exact_tip(points, p0, last, o1 - 1, eb, lead, spans, out_points)


@njit(cache=True, nogil=True, _nrt=False, fastmath=FASTMATH, error_model="numpy")
def _tessellate_kernel_part(
    start,
    stop,
    worker,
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
    scratch,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Serial part of :func:`tessellate_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for blk in range(start, stop):
        c = block_starts[blk]
        stop = block_starts[blk + 1]
        alone = c  # curves before this one go one at a time
        while c < stop:
            if scratch is not None and c >= alone and c + LANES <= stop:
                done = _lane_batch(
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
                    reference,
                    root_normals,
                    consts,
                    True,
                    scratch[worker],
                    out_points,
                    out_tangents,
                    out_normals,
                    out_binormals,
                )
                if done == LANE_DONE:
                    c += LANES
                    continue
                if done == LANE_HANDED_OVER:
                    alone = c + LANES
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
                scratch,
                worker,
                out_points,
                out_tangents,
                out_normals,
                out_binormals,
            )
            c += 1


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
    scratch,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Tessellate C curves into S_total samples with tangents, and frames unless out_normals is None.

    points (P,3) float32/float64; offsets (C+1,) int64; basis (C,) int8; out_offsets (C+1,) int64
    from :func:`sample_counts_kernel`; block_starts (B+1,) curve index of each parallel block;
    weights (4, k+1, 4) and dweights (4, k+1, 3) in the compute dtype; fallback, reference and
    root_normals (C,3) (zero rows of reference/root_normals: absent); consts (NUM_CONSTS,);
    scratch from :func:`make_scratch` (a row per thread, compute dtype) for the vectorized paths
    (:func:`_lane_batch`, :func:`_fast_curve`), or None: every curve sample by sample (the general
    path); out_* (S_total,3) in the compute dtype, out_normals and out_binormals None without frames.

    Each None is its own compiled variant, and numba drops the code it switches off before typing
    (the ``is not None`` tests): a caller without frames, or without the fast paths, compiles
    neither (a fraction of the full kernel's compile time).
    """
    parallel_range(
        _tessellate_kernel_part,
        len(block_starts) - 1,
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
        scratch,
        out_points,
        out_tangents,
        out_normals,
        out_binormals,
    )
