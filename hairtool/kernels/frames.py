"""Rotation-minimizing frames along polylines (numba kernels).

Double reflection (Wang, Juettler, Zheng, Liu 2008, "Computation of rotation minimizing frames"):
mirror 1 is normal to the chord v = x_i+1 - x_i, mirror 2 maps the mirrored tangent onto T_i+1.
It is used for a step only where it is safe; every other step takes the *minimal rotation* from
T_i to T_i+1 (one mirror normal to T_i + T_i+1, which for an N normal to T_i is that rotation), and
a step whose tangent reverses exactly keeps N.  Double reflection needs all of:

* a chord longer than the position tolerance (zero-length steps carry the frame instead);
* a turning angle theta <= 45 degrees (a sharper step is an undersampled curl or a cusp);
* a chord within 60 degrees of T_i + T_i+1, (v.(T_i + T_i+1))^2 >= |v|^2 / 4, which keeps the
  second mirror well conditioned (|T_i+1 - H1 T_i|^2 >= 1/4);
* a twist psi about the tangent, relative to the minimal rotation, of at most theta.  The twist is
  known without N: both maps take T_i to T_i+1, so they differ by a rotation about T_i of angle psi
  with cos(phi/2) = cos(theta/2) cos(psi/2), and the double reflection's own angle phi satisfies
  cos(phi/2) = |v.w| / (|v||w|) (w the second mirror's normal).  Hence psi <= theta exactly when
  (v.w)^2 >= |v|^2 |w|^2 ((1 + cos theta) / 2)^2.  Its two sides differ by a relative theta^2 / 4
  only, below float32's epsilon for theta < ~5e-4, so it is evaluated in the equivalent form
  (v.s)^2 |n|^2 >= 4 (v.n)^2 ((1 + cos theta) / 2)^2, with s = T_i + T_i+1 and n = T_i x T_i+1:
  writing v = a s/|s| + b e/|e| + c n/|n| (e = T_i+1 - T_i), the first form reduces to
  2|a| >= |c||s|, and so does this one, whose terms are all as small as they are and cancel nowhere.
  (Found by the hypothesis families: a float32 strand near 1e5 whose nearly straight step had a
  chord 60 degrees off s was carried with a twist of 2.8e-4 rad against a turn of 1.5e-4.)

So between consecutive samples the normal turns by at most twice the tangent's turning angle
(once where the minimal rotation is used), and never reverses where the tangent does not.  On a
smooth curve every step passes and the result is Wang's fourth-order accurate frame.

Kernels take typed constants from the caller (``consts``) so that float32 work stays float32 (a
Python float literal would promote it to float64).  The kernels that inline these helpers from
other modules are compiled afresh after an edit here: their cache key covers the modules they
import (:mod:`hairtool.cache`).
"""

from __future__ import annotations

import math

from numba import njit

from hairtool.kernels.threads import parallel_range

#: fastmath flags that keep IEEE semantics for NaN/inf and comparisons (no 'nnan', 'ninf', 'afn').
FASTMATH = {"contract", "arcp", "nsz"}

#: Index of each typed constant in the ``consts`` array the wrappers pass.
ONE = 0
POS_TOL = 1  # relative to the curve's extent: a chord shorter than this is "no step"
DERIV_TOL = 2  # relative to the curve's extent: a derivative shorter than this is "vanishing"
SEED_TOL = 3  # sine of the angle below which a seed direction counts as parallel to T
UNIT_TOL2 = 4  # squared length below which a difference of unit vectors counts as zero
COS_MAX_TURN = 5  # cosine of the largest turning angle per step that double reflection handles
TINY2 = 6  # floor of squared-length tolerances: keeps every divisor a normal float (no inf, no NaN)
NUM_CONSTS = 7

#: Curves per parallel block in the frame kernels.
BLOCK = 64

#: Steps after which the carried normal is replaced by its re-orthonormalized copy (rounding drift
#: of the mirrors is ~1e-7 per step in float32, so 16 steps keep it far below the 1e-5 budget).
RENORM_EVERY = 16


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def seed_normal(tx, ty, tz, rx, ry, rz, sx, sy, sz, one, seed_tol):
    """A unit vector normal to unit T: the reference r Gram-Schmidt'ed against T, else the scalp
    normal s, else the coordinate axis least aligned with T."""
    zero = one - one
    # reference direction, projected
    d = rx * tx + ry * ty + rz * tz
    px = rx - d * tx
    py = ry - d * ty
    pz = rz - d * tz
    p2 = px * px + py * py + pz * pz
    r2 = rx * rx + ry * ry + rz * rz
    if r2 > zero and p2 > seed_tol * seed_tol * r2:
        inv = one / math.sqrt(p2)
        return px * inv, py * inv, pz * inv
    # scalp normal, projected
    d = sx * tx + sy * ty + sz * tz
    px = sx - d * tx
    py = sy - d * ty
    pz = sz - d * tz
    p2 = px * px + py * py + pz * pz
    s2 = sx * sx + sy * sy + sz * sz
    if s2 > zero and p2 > seed_tol * seed_tol * s2:
        inv = one / math.sqrt(p2)
        return px * inv, py * inv, pz * inv
    # fixed axis least aligned with T (|T.e| <= 1/sqrt(3), so the projection has length >= 0.81)
    ax = abs(tx)
    ay = abs(ty)
    az = abs(tz)
    if ax <= ay and ax <= az:
        px = one - tx * tx
        py = -tx * ty
        pz = -tx * tz
    elif ay <= az:
        px = -ty * tx
        py = one - ty * ty
        pz = -ty * tz
    else:
        px = -tz * tx
        py = -tz * ty
        pz = one - tz * tz
    inv = one / math.sqrt(px * px + py * py + pz * pz)
    return px * inv, py * inv, pz * inv


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def _unit_normal(ux, uy, uz, nx, ny, nz, one, seed_tol):
    """N made unit and normal to unit U (Gram-Schmidt); an axis seed if N is (nearly) along U."""
    d = nx * ux + ny * uy + nz * uz
    px = nx - d * ux
    py = ny - d * uy
    pz = nz - d * uz
    p2 = px * px + py * py + pz * pz
    if p2 > (one + one) ** -2:
        inv = one / math.sqrt(p2)
        return px * inv, py * inv, pz * inv
    zero = one - one
    return seed_normal(ux, uy, uz, nx, ny, nz, zero, zero, zero, one, seed_tol)


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def double_reflection_guard(tx, ty, tz, ux, uy, uz, vx, vy, vz, pos_tol2, one, half, cos_max_turn):
    """(ok, c1, vt, vu, dd) of the step from unit T to unit U with chord v: whether double reflection
    is safe there (the guards of the module doc), and the products its mirrors are built from
    (c1 = v.v, vt = v.T, vu = v.U, dd = |U - H1 T|^2 c1).  Branch-free, so that the tessellation
    kernel's vectorized step loop takes the same decision as :func:`carry_normal`."""
    two = one + one
    four = two + two
    quarter = half * half
    c1 = vx * vx + vy * vy + vz * vz
    ct = tx * ux + ty * uy + tz * uz
    vt = vx * tx + vy * ty + vz * tz
    vu = vx * ux + vy * uy + vz * uz
    dd = two * c1 * (one - ct) + four * vt * vu
    vw = vt + vu
    lim = half * (one + ct)
    # the twist test without cancellation (module doc): n = T x U
    nx = ty * uz - tz * uy
    ny = tz * ux - tx * uz
    nz = tx * uy - ty * ux
    vn = vx * nx + vy * ny + vz * nz
    n2 = nx * nx + ny * ny + nz * nz
    ok = (
        (c1 > pos_tol2)
        & (ct >= cos_max_turn)
        & (vw * vw >= quarter * c1)
        & (vw * vw * n2 >= four * vn * vn * lim * lim)
    )
    return ok, c1, vt, vu, dd


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def carry_normal(
    tx, ty, tz, ux, uy, uz, vx, vy, vz, nx, ny, nz, pos_tol2, one, half, unit_tol2, cos_max_turn, seed_tol
):
    """The normal N (normal to unit T) carried over one step with chord v to unit tangent U.

    Double reflection where it is safe, else the minimal rotation (see the module doc).  The map is
    N' = N - a (v.N) - w (z.N): the two mirrors as a rank-2 update whose vectors depend only on v, T
    and U, so the serial chain from one normal to the next is two dot products and two multiply-adds.
    With c1 = v.v, vt = v.T, vu = v.U, ct = T.U the mirrored tangent gives
    |U - H1 T|^2 c1 = 2 c1 (1 - ct) + 4 vt vu and v.(U - H1 T) = vt + vu, so one division serves the
    guard and both mirrors.  The constants come as arguments (``one``, ``half`` and the tolerances of
    ``consts``), read once per curve: read here, they would be reloaded at every step.
    """
    two = one + one
    four = two + two
    ok, c1, vt, vu, dd = double_reflection_guard(
        tx, ty, tz, ux, uy, uz, vx, vy, vz, pos_tol2, one, half, cos_max_turn
    )
    if ok:
        # double reflection where the chord lies along T + U (then |U - H1 T|^2 >= 1/4: well
        # conditioned) and its twist about T is within the turning angle (see module doc)
        r = one / (c1 * dd)
        k1 = two * dd * r
        k2 = two * c1 * c1 * r
        g = four * vu * c1 * r
        f = k1 * vt
        ax = k1 * vx
        ay = k1 * vy
        az = k1 * vz
        wx = ux - tx + f * vx
        wy = uy - ty + f * vy
        wz = uz - tz + f * vz
        zx = k2 * (ux - tx) - g * vx
        zy = k2 * (uy - ty) - g * vy
        zz = k2 * (uz - tz) - g * vz
        # carry the normal (the serial chain)
        dv = vx * nx + vy * ny + vz * nz
        dz = zx * nx + zy * ny + zz * nz
        nx = nx - ax * dv - wx * dz
        ny = ny - ay * dv - wy * dz
        nz = nz - az * dv - wz * dz
    else:
        # minimal rotation T -> U: one mirror normal to T + U (N is normal to T); N kept if U = -T.
        # Rare (no chord, sharp turn, reversal), so the result is re-orthonormalized at once: near a
        # reversal T + U is tiny and the mirror maps T onto -U only to rounding / |T + U|.
        wx = tx + ux
        wy = ty + uy
        wz = tz + uz
        c2 = wx * wx + wy * wy + wz * wz
        if c2 > unit_tol2:
            g = two / c2 * (wx * nx + wy * ny + wz * nz)
            nx = nx - g * wx
            ny = ny - g * wy
            nz = nz - g * wz
        nx, ny, nz = _unit_normal(ux, uy, uz, nx, ny, nz, one, seed_tol)
    return nx, ny, nz


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def transport_curve(
    pts, tan, start, stop, rx, ry, rz, sx, sy, sz, consts, pos_tol, shift, ox, oy, oz, out_n, out_b
):
    """Frames along samples ``start:stop`` of ``pts``/``tan`` (unit tangents) into out_n, out_b.

    The root normal is seeded from reference (rx, ry, rz), else scalp normal (sx, sy, sz), else an
    axis; later normals are carried by guarded double reflection.  ``pos_tol`` is an absolute length.
    With ``shift``, (ox, oy, oz) is added to each point once its last chord has been taken (the
    tessellation computes points relative to the root and moves them back to world space here).

    Each step is :func:`carry_normal`.  Mirrors are orthogonal, so the carried normal
    stays unit and normal to U up to rounding; it is re-orthonormalized (and written so) every
    ``RENORM_EVERY`` steps and after every minimal-rotation step, which keeps the drift of the
    others below ~1e-6 in float32.
    """
    one = consts[ONE]
    half = one / (one + one)
    seed_tol = consts[SEED_TOL]
    unit_tol2 = consts[UNIT_TOL2]
    cos_max_turn = consts[COS_MAX_TURN]
    pos_tol2 = max(pos_tol * pos_tol, consts[TINY2])
    if stop <= start:
        return
    # root frame
    tx = tan[start, 0]
    ty = tan[start, 1]
    tz = tan[start, 2]
    nx, ny, nz = seed_normal(tx, ty, tz, rx, ry, rz, sx, sy, sz, one, seed_tol)
    out_n[start, 0] = nx
    out_n[start, 1] = ny
    out_n[start, 2] = nz
    out_b[start, 0] = ty * nz - tz * ny
    out_b[start, 1] = tz * nx - tx * nz
    out_b[start, 2] = tx * ny - ty * nx
    x0 = pts[start, 0]
    y0 = pts[start, 1]
    z0 = pts[start, 2]
    chunk = start + 1
    while chunk < stop:
        chunk_stop = min(stop, chunk + RENORM_EVERY)
        for i in range(chunk, chunk_stop):
            # tangent U and chord v of this step
            ux = tan[i, 0]
            uy = tan[i, 1]
            uz = tan[i, 2]
            x1 = pts[i, 0]
            y1 = pts[i, 1]
            z1 = pts[i, 2]
            vx = x1 - x0
            vy = y1 - y0
            vz = z1 - z0
            if shift:
                pts[i - 1, 0] = x0 + ox
                pts[i - 1, 1] = y0 + oy
                pts[i - 1, 2] = z0 + oz
            x0 = x1
            y0 = y1
            z0 = z1
            # carry the normal over this step
            nx, ny, nz = carry_normal(
                tx,
                ty,
                tz,
                ux,
                uy,
                uz,
                vx,
                vy,
                vz,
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
            out_n[i, 0] = nx
            out_n[i, 1] = ny
            out_n[i, 2] = nz
            out_b[i, 0] = uy * nz - uz * ny
            out_b[i, 1] = uz * nx - ux * nz
            out_b[i, 2] = ux * ny - uy * nx
            tx = ux
            ty = uy
            tz = uz
        # re-orthonormalize the carried normal, rewrite this step's frame with it
        nx, ny, nz = _unit_normal(tx, ty, tz, nx, ny, nz, one, seed_tol)
        i = chunk_stop - 1
        out_n[i, 0] = nx
        out_n[i, 1] = ny
        out_n[i, 2] = nz
        out_b[i, 0] = ty * nz - tz * ny
        out_b[i, 1] = tz * nx - tx * nz
        out_b[i, 2] = tx * ny - ty * nx
        chunk = chunk_stop
    if shift:
        pts[stop - 1, 0] = x0 + ox
        pts[stop - 1, 1] = y0 + oy
        pts[stop - 1, 2] = z0 + oz


@njit(cache=True, fastmath=FASTMATH, error_model="numpy", inline="always")
def curve_extent(pts, start, stop):
    """Largest coordinate difference from the first sample (the scale relative tolerances use)."""
    ext = pts[start, 0] - pts[start, 0]
    for i in range(start + 1, stop):
        for a in range(3):
            d = abs(pts[i, a] - pts[start, a])
            if d > ext:
                ext = d
    return ext


@njit(cache=True, fastmath=FASTMATH, error_model="numpy")
def fix_tangents(pts, tan, start, stop, lo, hi, fx, fy, fz, pos_tol2):
    """Replace zero tangents in ``lo:hi`` (within the curve ``start:stop``) by the chord to the nearest
    distinct sample forward, else backward, else the fallback direction (fx, fy, fz).
    ``pos_tol2``: squared distance below which two samples coincide."""
    for i in range(lo, hi):
        if tan[i, 0] != 0 or tan[i, 1] != 0 or tan[i, 2] != 0:
            continue
        found = False
        # chord forward
        for j in range(i + 1, stop):
            dx = pts[j, 0] - pts[i, 0]
            dy = pts[j, 1] - pts[i, 1]
            dz = pts[j, 2] - pts[i, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > pos_tol2:
                inv = math.sqrt(d2) ** -1
                tan[i, 0] = dx * inv
                tan[i, 1] = dy * inv
                tan[i, 2] = dz * inv
                found = True
                break
        if found:
            continue
        # chord backward
        for j in range(i - 1, start - 1, -1):
            dx = pts[i, 0] - pts[j, 0]
            dy = pts[i, 1] - pts[j, 1]
            dz = pts[i, 2] - pts[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > pos_tol2:
                inv = math.sqrt(d2) ** -1
                tan[i, 0] = dx * inv
                tan[i, 1] = dy * inv
                tan[i, 2] = dz * inv
                found = True
                break
        if not found:
            tan[i, 0] = fx
            tan[i, 1] = fy
            tan[i, 2] = fz


@njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")
def _polyline_tangents_kernel_part(start, stop, worker, points, offsets, fallback, consts, out_tan):
    """Serial part of :func:`polyline_tangents_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_curves = len(offsets) - 1
    one = consts[ONE]
    for blk in range(start, stop):
        for c in range(blk * BLOCK, min(num_curves, (blk + 1) * BLOCK)):
            start = offsets[c]
            stop = offsets[c + 1]
            if stop <= start:
                continue
            ext = curve_extent(points, start, stop)
            pos_tol = consts[POS_TOL] * ext
            pos_tol2 = max(pos_tol * pos_tol, consts[TINY2])
            # central chords
            for i in range(start, stop):
                lo = max(start, i - 1)
                hi = min(stop - 1, i + 1)
                dx = points[hi, 0] - points[lo, 0]
                dy = points[hi, 1] - points[lo, 1]
                dz = points[hi, 2] - points[lo, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 > pos_tol2:
                    inv = one / math.sqrt(d2)
                    out_tan[i, 0] = dx * inv
                    out_tan[i, 1] = dy * inv
                    out_tan[i, 2] = dz * inv
                else:
                    out_tan[i, 0] = 0
                    out_tan[i, 1] = 0
                    out_tan[i, 2] = 0
            # vanishing chords: nearest distinct sample
            fix_tangents(
                points,
                out_tan,
                start,
                stop,
                start,
                stop,
                fallback[c, 0],
                fallback[c, 1],
                fallback[c, 2],
                pos_tol2,
            )


def polyline_tangents_kernel(points, offsets, fallback, consts, out_tan):
    """Unit tangents of polylines: central chord (one-sided at the ends), with the chord fallback.

    points (P,3), offsets (C+1,), fallback (C,3) unit, out_tan (P,3) in the compute dtype.
    """
    parallel_range(
        _polyline_tangents_kernel_part,
        -(-(len(offsets) - 1) // BLOCK),
        points,
        offsets,
        fallback,
        consts,
        out_tan,
    )


@njit(cache=True, nogil=True, fastmath=FASTMATH, error_model="numpy")
def _frames_kernel_part(
    start, stop, worker, points, tangents, offsets, reference, root_normals, consts, out_n, out_b
):
    """Serial part of :func:`frames_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_curves = len(offsets) - 1
    for blk in range(start, stop):
        for c in range(blk * BLOCK, min(num_curves, (blk + 1) * BLOCK)):
            start = offsets[c]
            stop = offsets[c + 1]
            if stop <= start:
                continue
            pos_tol = consts[POS_TOL] * curve_extent(points, start, stop)
            transport_curve(
                points,
                tangents,
                start,
                stop,
                reference[c, 0],
                reference[c, 1],
                reference[c, 2],
                root_normals[c, 0],
                root_normals[c, 1],
                root_normals[c, 2],
                consts,
                pos_tol,
                False,
                points[start, 0],
                points[start, 1],
                points[start, 2],
                out_n,
                out_b,
            )


def frames_kernel(points, tangents, offsets, reference, root_normals, consts, out_n, out_b):
    """Rotation-minimizing frames of polylines with given unit tangents.

    points, tangents (P,3), offsets (C+1,), reference and root_normals (C,3) (zero rows: absent),
    out_n, out_b (P,3) in the compute dtype.
    """
    parallel_range(
        _frames_kernel_part,
        -(-(len(offsets) - 1) // BLOCK),
        points,
        tangents,
        offsets,
        reference,
        root_normals,
        consts,
        out_n,
        out_b,
    )
