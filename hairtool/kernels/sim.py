"""Guide dynamics kernels (issue 21): XPBD strands, parallel by strand.

Every kernel is serial over a range of strands, ``kernel(start, stop, worker, *args)``, run by
:func:`hairtool.kernels.threads.parallel_range`; a strand reads only the shared inputs and writes only
its own rows of the outputs, so the result does not depend on the split (same input, same bytes).

The dynamics kernel works in SI units (metres, seconds, kilograms): the wrapper in
:mod:`hairtool.sim` converts lengths with ``meters_per_unit`` on the way in, and the kernel divides by
it when it writes the output frames. One substep (``dt`` seconds, fixed in time):

1. kinematic points: the root (and with ``clamp`` the second point) at the substep's time, the root
   placement and rotation linearly interpolated within the output frame (the rotation re-orthonormalized);
2. prediction of the free points: ``v = v exp(-damping dt) + dt (g + wind drag)`` (each term only where
   the scene declares it), ``x += dt v``; optional global shape pull toward the rest pose carried
   by the root frame;
3. ``iterations`` times: all of the strand's stretch and bending constraints solved together, one
   XPBD Gauss-Newton step on the whole chain: the system (J W J^T + alpha~) dlambda = -C - alpha~ lambda
   is banded for a chain (rows of segment k touch points k - 1 .. k + 1), so a banded Cholesky solves
   it exactly in O(n): the bending rows by a 2x2 block Cholesky of block half-bandwidth 2, then the
   stretch rows (tridiagonal) by Newton steps. Stiffness then does not depend on the iteration count:
   one iteration is already the linearized implicit step, more only remove the linearization error.
   Then collision projection (margin = strand radius);
4. Coulomb friction against each collider's own motion, a last projection, and ``v = (x - x_prev) / dt``.

Bending (a discrete rod without a twist degree of freedom): point i has two rows
``C_a = L_i q_a . t_i``, t_i the unit direction of segment i and q_a (a = 1, 2) the two normals of the
rest child direction, expressed in the frame F_{i-1} of the parent segment (parallel-transported from
the root frame along the current strand). They vanish at the rest shape and are rotation-invariant (a
turning head carries the frames); with ``alpha_i = L_i^2 D_i / EI`` (D_i the Voronoi length
``(L_{i-1} + L_i) / 2``) their energy ``|C|^2 / (2 alpha_i)`` is the rod's ``EI phi^2 / (2 D)`` for a
small turning angle phi, which gives the cantilever's q L^4 / (8 EI). The gradient includes the turn of
F_{i-1} with the parent segment (the twist reference is held), so the reaction torque reaches the
parent.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hairtool.kernels.threads import parallel_range

#: Collider kinds in ``col_kind``.
SPHERE = 0
CAPSULE = 1
PLANE = 2
CUBE = 3
MESH = 4
#: Floats per collider per frame in ``col_prm`` (sphere: centre, radius; capsule: p0, p1, radius;
#: plane: point, unit normal; cube: 3x3 linear part row-major (rows = local axes in stage, row vectors),
#: translation, half extents; mesh: bounding sphere centre, radius).
PRM = 16

#: Indices of the float settings in ``fparams``.
F_DT = 0  # substep, seconds
F_DAMP = 1  # exp(-damping dt)
F_STRETCH = 2  # stretch compliance alpha (m/N) per segment
F_BEND = 3  # bend_compliance_scale / EI (1 / (N m^2)); < 0: no bending
F_SHAPE = 4  # global shape pull per substep, 0..1
F_FRICTION = 5  # Coulomb coefficient
F_MARGIN = 6  # collision margin, metres
F_INV_U = 7  # 1 / meters_per_unit (output in stage units)
F_FPS = 8  # output frames per second
F_DRAG = 9  # wind drag, 1/s
NUM_F = 10

#: Indices of the integer settings in ``iparams``.
I_SUB = 0  # substeps per output frame
I_ITER = 1  # iterations per substep
I_CLAMP = 2  # 1: the second point follows the root frame
I_GRAVITY = 3  # 1: gravity declared
I_WIND = 4  # 1: wind declared
I_SEED = 5  # wind gust seed
NUM_I = 6

#: Counters per strand in ``evals``.
E_GRAVITY = 0  # point-substeps that added gravity
E_WIND = 1  # point-substeps that evaluated the wind
E_COLLIDE = 2  # point-collider distance queries
E_NEWTON = 3  # Newton steps of the stretch rows (chain_iteration)
E_FTL = 4  # iterations that ended in the follow-the-leader length fix
NUM_E = 5

#: Lengths below this (metres) count as zero when normalizing (every divisor stays a normal float).
TINY = 1e-15

#: fastmath flags that keep IEEE semantics for NaN/inf and comparisons (no 'nnan', 'ninf', 'afn').
FASTMATH = {"contract", "arcp", "nsz"}


@njit(cache=True, nogil=True, inline="always")
def norm3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def unit_or(x, y, z, fx, fy, fz):
    """(x, y, z) normalized, or the fallback (fx, fy, fz) where it is shorter than TINY."""
    n = math.sqrt(x * x + y * y + z * z)
    if n > TINY:
        return x / n, y / n, z / n, n
    return fx, fy, fz, n


@njit(cache=True, nogil=True)
def perpendicular(ux, uy, uz):
    """A unit vector normal to the unit vector u (deterministic: crosses the least aligned axis)."""
    ax, ay, az = abs(ux), abs(uy), abs(uz)
    if ax <= ay and ax <= az:
        px, py, pz = 0.0, -uz, uy
    elif ay <= az:
        px, py, pz = uz, 0.0, -ux
    else:
        px, py, pz = -uy, ux, 0.0
    n = math.sqrt(px * px + py * py + pz * pz)
    if n <= TINY:
        return 1.0, 0.0, 0.0
    return px / n, py / n, pz / n


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def transport(tx, ty, tz, nx, ny, nz, ux, uy, uz):
    """The normal n of a frame with tangent t carried by the minimal rotation onto the tangent u (unit
    vectors); an exactly reversed tangent keeps n. Returns a unit normal orthogonal to u."""
    c = tx * ux + ty * uy + tz * uz
    if c > -1.0 + 1e-12:
        vx = ty * uz - tz * uy
        vy = tz * ux - tx * uz
        vz = tx * uy - ty * ux
        k = (vx * nx + vy * ny + vz * nz) / (1.0 + c)
        mx = nx * c + (vy * nz - vz * ny) + vx * k
        my = ny * c + (vz * nx - vx * nz) + vy * k
        mz = nz * c + (vx * ny - vy * nx) + vz * k
    else:
        mx, my, mz = nx, ny, nz
    d = mx * ux + my * uy + mz * uz
    mx -= d * ux
    my -= d * uy
    mz -= d * uz
    m = math.sqrt(mx * mx + my * my + mz * mz)
    if m <= 1e-9:
        return perpendicular(ux, uy, uz)
    return mx / m, my / m, mz / m


@njit(cache=True, nogil=True)
def lerp_rotation(rot, f, strand, s, out):
    """out (3, 3) = the rotation between rot[f - 1, strand] and rot[f, strand] at s in [0, 1]: the
    linear blend, Gram-Schmidt re-orthonormalized over its columns (identity where it degenerates)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = (1.0 - s) * rot[f - 1, strand, i, j] + s * rot[f, strand, i, j]
    ax, ay, az, _ = unit_or(out[0, 0], out[1, 0], out[2, 0], 1.0, 0.0, 0.0)
    d = out[0, 1] * ax + out[1, 1] * ay + out[2, 1] * az
    bx, by, bz = out[0, 1] - d * ax, out[1, 1] - d * ay, out[2, 1] - d * az
    px, py, pz = perpendicular(ax, ay, az)
    bx, by, bz, _ = unit_or(bx, by, bz, px, py, pz)
    out[0, 0], out[1, 0], out[2, 0] = ax, ay, az
    out[0, 1], out[1, 1], out[2, 1] = bx, by, bz
    out[0, 2] = ay * bz - az * by
    out[1, 2] = az * bx - ax * bz
    out[2, 2] = ax * by - ay * bx


@njit(cache=True, nogil=True)
def closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Closest point to p on triangle abc (Ericson, Real-Time Collision Detection 5.1.5) as barycentric
    weights (wa, wb, wc), which sum to 1 and are >= 0; degenerate triangles give a vertex or an edge."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        den = d1 - d3
        v = d1 / den if den > 0.0 else 0.0
        return 1.0 - v, v, 0.0
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        den = d2 - d6
        w = d2 / den if den > 0.0 else 0.0
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den > 0.0 else 0.0
        return 0.0, 1.0 - w, w
    den = va + vb + vc
    if not (den > 0.0):
        # a degenerate triangle that fell through: its first vertex
        return 1.0, 0.0, 0.0
    v = vb / den
    w = vc / den
    return 1.0 - v - w, v, w


@njit(cache=True, nogil=True)
def analytic_distance(kind, prm, k, px, py, pz):
    """Signed distance of p to an analytic collider (negative inside) and the outward unit normal, with
    the parameter of the closest feature (capsule: position along the axis). prm[k]: the collider's
    parameters (indexed in place: no array view per query)."""
    if kind == SPHERE:
        dx, dy, dz = px - prm[k, 0], py - prm[k, 1], pz - prm[k, 2]
        nx, ny, nz, d = unit_or(dx, dy, dz, 0.0, 0.0, 1.0)
        return d - prm[k, 3], nx, ny, nz, 0.0
    if kind == CAPSULE:
        ax, ay, az = prm[k, 3] - prm[k, 0], prm[k, 4] - prm[k, 1], prm[k, 5] - prm[k, 2]
        aa = ax * ax + ay * ay + az * az
        u = 0.0
        if aa > TINY * TINY:
            u = ((px - prm[k, 0]) * ax + (py - prm[k, 1]) * ay + (pz - prm[k, 2]) * az) / aa
            u = min(1.0, max(0.0, u))
        dx = px - (prm[k, 0] + u * ax)
        dy = py - (prm[k, 1] + u * ay)
        dz = pz - (prm[k, 2] + u * az)
        ux, uy, uz, _ = unit_or(ax, ay, az, 0.0, 0.0, 1.0)
        fx, fy, fz = perpendicular(ux, uy, uz)
        nx, ny, nz, d = unit_or(dx, dy, dz, fx, fy, fz)
        return d - prm[k, 6], nx, ny, nz, u
    if kind == PLANE:
        d = (px - prm[k, 0]) * prm[k, 3] + (py - prm[k, 1]) * prm[k, 4] + (pz - prm[k, 2]) * prm[k, 5]
        return d, prm[k, 3], prm[k, 4], prm[k, 5], 0.0
    # CUBE: p = l M + t (row vectors); local l = (p - t) M^-1
    m00, m01, m02 = prm[k, 0], prm[k, 1], prm[k, 2]
    m10, m11, m12 = prm[k, 3], prm[k, 4], prm[k, 5]
    m20, m21, m22 = prm[k, 6], prm[k, 7], prm[k, 8]
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    if abs(det) <= 1e-300:
        return 1e300, 0.0, 0.0, 1.0, 0.0
    qx, qy, qz = px - prm[k, 9], py - prm[k, 10], pz - prm[k, 11]
    # l = q M^-1: solve l M = q, i.e. M^T l^T = q^T (Cramer with the columns of M^T = rows of M)
    lx = (qx * (m11 * m22 - m12 * m21) - qy * (m10 * m22 - m12 * m20) + qz * (m10 * m21 - m11 * m20)) / det
    ly = -(qx * (m01 * m22 - m02 * m21) - qy * (m00 * m22 - m02 * m20) + qz * (m00 * m21 - m01 * m20)) / det
    lz = (qx * (m01 * m12 - m02 * m11) - qy * (m00 * m12 - m02 * m10) + qz * (m00 * m11 - m01 * m10)) / det
    # the stage length of each local axis (distances in local units scale by it)
    s0 = norm3(m00, m01, m02)
    s1 = norm3(m10, m11, m12)
    s2 = norm3(m20, m21, m22)
    hx, hy, hz = prm[k, 12], prm[k, 13], prm[k, 14]
    ox, oy, oz = abs(lx) - hx, abs(ly) - hy, abs(lz) - hz
    if ox > 0.0 or oy > 0.0 or oz > 0.0:
        # outside: the closest point of the box, back in stage units
        cx = min(max(lx, -hx), hx)
        cy = min(max(ly, -hy), hy)
        cz = min(max(lz, -hz), hz)
        wx = px - (cx * m00 + cy * m10 + cz * m20 + prm[k, 9])
        wy = py - (cx * m01 + cy * m11 + cz * m21 + prm[k, 10])
        wz = pz - (cx * m02 + cy * m12 + cz * m22 + prm[k, 11])
        nx, ny, nz, d = unit_or(wx, wy, wz, 0.0, 0.0, 1.0)
        return d, nx, ny, nz, 0.0
    # inside: the nearest face in stage distance
    dx, dy, dz = -ox * s0, -oy * s1, -oz * s2
    if dx <= dy and dx <= dz:
        sg = 1.0 if lx >= 0.0 else -1.0
        return -dx, sg * m00 / max(s0, TINY), sg * m01 / max(s0, TINY), sg * m02 / max(s0, TINY), 0.0
    if dy <= dz:
        sg = 1.0 if ly >= 0.0 else -1.0
        return -dy, sg * m10 / max(s1, TINY), sg * m11 / max(s1, TINY), sg * m12 / max(s1, TINY), 0.0
    sg = 1.0 if lz >= 0.0 else -1.0
    return -dz, sg * m20 / max(s2, TINY), sg * m21 / max(s2, TINY), sg * m22 / max(s2, TINY), 0.0


@njit(cache=True, nogil=True, inline="always")
def mesh_candidate(mesh_pts, mesh_tris, t, f0, f1, s, px, py, pz, state):
    """Triangle t (vertices blended between frames f0 and f1 at s) against the closest so far, ``state``
    = (d2, align, triangle, wa, wb, wc, nx, ny, nz, sign): the new state. A triangle farther than the
    best (beyond 1e-9 relative) is skipped; among ties the larger |cos| between p - c and the face normal
    wins (a pseudo-normal for edges and vertices), then the lower triangle index (so the result does not
    depend on the order the triangles are visited in)."""
    best, best_align, bt = state[0], state[1], state[2]
    r = 1.0 - s
    ia, ib, ic = mesh_tris[t, 0], mesh_tris[t, 1], mesh_tris[t, 2]
    ax = r * mesh_pts[f0, ia, 0] + s * mesh_pts[f1, ia, 0]
    ay = r * mesh_pts[f0, ia, 1] + s * mesh_pts[f1, ia, 1]
    az = r * mesh_pts[f0, ia, 2] + s * mesh_pts[f1, ia, 2]
    bx = r * mesh_pts[f0, ib, 0] + s * mesh_pts[f1, ib, 0]
    by = r * mesh_pts[f0, ib, 1] + s * mesh_pts[f1, ib, 1]
    bz = r * mesh_pts[f0, ib, 2] + s * mesh_pts[f1, ib, 2]
    cx = r * mesh_pts[f0, ic, 0] + s * mesh_pts[f1, ic, 0]
    cy = r * mesh_pts[f0, ic, 1] + s * mesh_pts[f1, ic, 1]
    cz = r * mesh_pts[f0, ic, 2] + s * mesh_pts[f1, ic, 2]
    wa, wb, wc = closest_on_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    qx = px - (wa * ax + wb * bx + wc * cx)
    qy = py - (wa * ay + wb * by + wc * cy)
    qz = pz - (wa * az + wb * bz + wc * cz)
    d2 = qx * qx + qy * qy + qz * qz
    if d2 > best * (1.0 + 1e-9) + 1e-30:
        return state
    # face normal (counter-clockwise winding is outward)
    fx = (by - ay) * (cz - az) - (bz - az) * (cy - ay)
    fy = (bz - az) * (cx - ax) - (bx - ax) * (cz - az)
    fz = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    fx, fy, fz, _ = unit_or(fx, fy, fz, 0.0, 0.0, 0.0)
    q = math.sqrt(d2)
    align = abs(qx * fx + qy * fy + qz * fz) / q if q > TINY else 1.0
    if d2 < best * (1.0 - 1e-9) - 1e-30 or align > best_align or (align == best_align and t < bt):
        if q > TINY:
            sg = 1.0 if qx * fx + qy * fy + qz * fz >= 0.0 else -1.0
            return (d2, align, t, wa, wb, wc, sg * qx / q, sg * qy / q, sg * qz / q, sg)
        return (d2, align, t, wa, wb, wc, fx, fy, fz, 1.0)
    return state


@njit(cache=True, nogil=True, inline="always")
def mesh_result(state):
    """(d, nx, ny, nz, triangle, wa, wb, wc) of a closest-triangle state; no triangle: far (1e300)."""
    if state[2] < 0:
        return 1e300, 0.0, 0.0, 1.0, -1, 1.0, 0.0, 0.0
    d = state[9] * math.sqrt(state[0])
    return d, state[6], state[7], state[8], state[2], state[3], state[4], state[5]


@njit(cache=True, nogil=True)
def mesh_distance(mesh_pts, mesh_tris, t0, t1, f0, f1, s, px, py, pz):
    """Signed distance of p to the mesh triangles t0:t1 (vertices blended between frames f0 and f1 at s)
    and the outward normal; the sign is the side of the closest triangle's plane, the closest triangle
    chosen among ties by :func:`mesh_candidate`'s rule. Returns (d, nx, ny, nz, triangle, wa, wb, wc).
    O(triangles) per query: the reference of :func:`mesh_bvh_distance`, and the query of small meshes."""
    state = (1e300, -1.0, -1, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)
    for t in range(t0, t1):
        state = mesh_candidate(mesh_pts, mesh_tris, t, f0, f1, s, px, py, pz, state)
    return mesh_result(state)


@njit(cache=True, nogil=True, inline="always")
def box_d2(bvh_box, i, n, px, py, pz):
    """Squared distance of p to node n's box of interval i (0 inside)."""
    dx = max(bvh_box[i, n, 0] - px, 0.0, px - bvh_box[i, n, 3])
    dy = max(bvh_box[i, n, 1] - py, 0.0, py - bvh_box[i, n, 4])
    dz = max(bvh_box[i, n, 2] - pz, 0.0, pz - bvh_box[i, n, 5])
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, nogil=True)
def mesh_bvh_distance(
    mesh_pts, mesh_tris, bvh_tris, bvh_node, bvh_box, root, f0, f1, s, px, py, pz, stack, worker
):
    """:func:`mesh_distance` over the triangles of the tree rooted at node ``root``
    (:mod:`hairtool.kernels.sim_mesh`; ``bvh_box[f0]`` bounds them over frames f0 .. f1 = f0 + 1): the
    same closest triangle, sign and normal (ties broken by the same rule, which does not depend on the
    visiting order). Depth first, the nearer child first, a node skipped when its box is farther than
    the best triangle so far (with the tie tolerance): O(log T) boxes and a few triangles per query,
    wherever p lies (near the surface, deep inside, far outside, an open mesh alike). ``stack``
    (workers, DEPTH) int64: ``stack[worker]`` is this thread's scratch."""
    state = (1e300, -1.0, -1, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0)
    sp = 0
    n = root
    while n >= 0:
        cnt = bvh_node[n, 2]
        nxt = -1
        if cnt > 0:
            # leaf: its triangles
            first = bvh_node[n, 1]
            for j in range(first, first + cnt):
                state = mesh_candidate(mesh_pts, mesh_tris, bvh_tris[j], f0, f1, s, px, py, pz, state)
        else:
            # internal: the children whose boxes may hold a triangle as close as the best, nearer first
            lim = state[0] * (1.0 + 1e-9) + 1e-30
            lc = n + 1
            rc = bvh_node[n, 0]
            dl = box_d2(bvh_box, f0, lc, px, py, pz)
            dr = box_d2(bvh_box, f0, rc, px, py, pz)
            if dl <= lim and dr <= lim:
                if dl <= dr:
                    stack[worker, sp] = rc
                    nxt = lc
                else:
                    stack[worker, sp] = lc
                    nxt = rc
                sp += 1
            elif dl <= lim:
                nxt = lc
            elif dr <= lim:
                nxt = rc
        # nothing below: the deferred nodes still within reach of the best
        while nxt < 0 and sp > 0:
            sp -= 1
            c = stack[worker, sp]
            if box_d2(bvh_box, f0, c, px, py, pz) <= state[0] * (1.0 + 1e-9) + 1e-30:
                nxt = c
        n = nxt
    return mesh_result(state)


@njit(cache=True, nogil=True)
def collider_prm(col_prm, f0, f1, s, out):
    """out (K, PRM) = the analytic colliders' parameters blended between frames f0 and f1 at s (plane
    normals re-normalized)."""
    for k in range(out.shape[0]):
        for j in range(PRM):
            out[k, j] = (1.0 - s) * col_prm[f0, k, j] + s * col_prm[f1, k, j]


@njit(cache=True, nogil=True, inline="always")
def sphere_distance(prm, k, px, py, pz):
    """Signed distance of p to sphere k of prm and the outward normal (the fast path of
    :func:`analytic_distance`)."""
    dx, dy, dz = px - prm[k, 0], py - prm[k, 1], pz - prm[k, 2]
    dd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dd > TINY:
        inv = 1.0 / dd
        return dd - prm[k, 3], dx * inv, dy * inv, dz * inv
    return dd - prm[k, 3], 0.0, 0.0, 1.0


@njit(cache=True, nogil=True, inline="always")
def capsule_distance(prm, k, px, py, pz):
    """Signed distance of p to capsule k of prm, the outward normal and the axis parameter (the fast
    path of :func:`analytic_distance`; a point on the axis takes the same fallback normal)."""
    ax, ay, az = prm[k, 3] - prm[k, 0], prm[k, 4] - prm[k, 1], prm[k, 5] - prm[k, 2]
    aa = ax * ax + ay * ay + az * az
    u = 0.0
    if aa > TINY * TINY:
        u = ((px - prm[k, 0]) * ax + (py - prm[k, 1]) * ay + (pz - prm[k, 2]) * az) / aa
        u = min(1.0, max(0.0, u))
    dx = px - (prm[k, 0] + u * ax)
    dy = py - (prm[k, 1] + u * ay)
    dz = pz - (prm[k, 2] + u * az)
    dd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dd > TINY:
        inv = 1.0 / dd
        return dd - prm[k, 6], dx * inv, dy * inv, dz * inv, u
    ux, uy, uz, _ = unit_or(ax, ay, az, 0.0, 0.0, 1.0)
    fx, fy, fz = perpendicular(ux, uy, uz)
    return dd - prm[k, 6], fx, fy, fz, u


@njit(cache=True, nogil=True, inline="always")
def analytic_contact(kind, cur, k, px, py, pz):
    """(d, nx, ny, nz, aux) of analytic collider k (not a mesh) at the current substep: the sphere and
    capsule fast paths, else :func:`analytic_distance`. It reads only the thread's own ``cur``: the
    kernels call it, not :func:`contact_distance`, for analytic colliders, since every shared array
    an inlined call takes costs an atomic reference count on each query, contended between threads."""
    if kind == SPHERE:
        d, nx, ny, nz = sphere_distance(cur, k, px, py, pz)
        return d, nx, ny, nz, 0.0
    if kind == CAPSULE:
        return capsule_distance(cur, k, px, py, pz)
    return analytic_distance(kind, cur, k, px, py, pz)


@njit(cache=True, nogil=True, inline="always")
def contact_distance(
    kind,
    k,
    cur,
    mesh_pts,
    mesh_tris,
    col_tris,
    col_bvh,
    bvh_tris,
    bvh_node,
    bvh_box,
    stack,
    worker,
    f0,
    f1,
    s,
    px,
    py,
    pz,
):
    """(d, nx, ny, nz, aux, tri, wa, wb, wc) of collider k at the current substep (f0 = f1 - 1). A mesh
    collider with a tree (``col_bvh[k]`` its root node, :mod:`hairtool.kernels.sim_mesh`) is searched
    through it, one without (-1: a few triangles) triangle by triangle; both give the same result."""
    if kind == SPHERE:
        d, nx, ny, nz = sphere_distance(cur, k, px, py, pz)
        return d, nx, ny, nz, 0.0, -1, 1.0, 0.0, 0.0
    if kind == CAPSULE:
        d, nx, ny, nz, u = capsule_distance(cur, k, px, py, pz)
        return d, nx, ny, nz, u, -1, 1.0, 0.0, 0.0
    if kind == MESH:
        bx, by, bz = px - cur[k, 0], py - cur[k, 1], pz - cur[k, 2]
        if bx * bx + by * by + bz * bz > cur[k, 3] * cur[k, 3]:
            # outside the bounding sphere (its radius already holds the margin): far
            return 1e300, 0.0, 0.0, 1.0, 0.0, -1, 1.0, 0.0, 0.0
        if col_bvh[k] >= 0:
            d, nx, ny, nz, t, wa, wb, wc = mesh_bvh_distance(
                mesh_pts,
                mesh_tris,
                bvh_tris,
                bvh_node,
                bvh_box,
                col_bvh[k],
                f0,
                f1,
                s,
                px,
                py,
                pz,
                stack,
                worker,
            )
        else:
            d, nx, ny, nz, t, wa, wb, wc = mesh_distance(
                mesh_pts, mesh_tris, col_tris[k, 0], col_tris[k, 1], f0, f1, s, px, py, pz
            )
        return d, nx, ny, nz, 0.0, t, wa, wb, wc
    d, nx, ny, nz, aux = analytic_distance(kind, cur, k, px, py, pz)
    return d, nx, ny, nz, aux, -1, 1.0, 0.0, 0.0


@njit(cache=True, nogil=True, inline="always")
def mesh_motion(mesh_pts, mesh_tris, f0, f1, s, s_prev, t, wa, wb, wc):
    """Displacement over the substep of the mesh surface point (triangle t, barycentrics wa, wb, wc)
    under a point in contact (its kinematic motion, for friction); (0, 0, 0) where t < 0."""
    if t < 0:
        return 0.0, 0.0, 0.0
    dx = 0.0
    dy = 0.0
    dz = 0.0
    ds = s - s_prev
    for j in range(3):
        wj = wa if j == 0 else (wb if j == 1 else wc)
        iv = mesh_tris[t, j]
        dx += wj * ds * (mesh_pts[f1, iv, 0] - mesh_pts[f0, iv, 0])
        dy += wj * ds * (mesh_pts[f1, iv, 1] - mesh_pts[f0, iv, 1])
        dz += wj * ds * (mesh_pts[f1, iv, 2] - mesh_pts[f0, iv, 2])
    return dx, dy, dz


@njit(cache=True, nogil=True, inline="always")
def collider_motion(kind, k, cur, prv, px, py, pz, aux):
    """Displacement over the substep of analytic collider k's surface point under p (its kinematic
    motion, for friction; :func:`mesh_motion` for meshes)."""
    if kind == SPHERE or kind == PLANE:
        return cur[k, 0] - prv[k, 0], cur[k, 1] - prv[k, 1], cur[k, 2] - prv[k, 2]
    if kind == CAPSULE:
        r = 1.0 - aux
        return (
            r * (cur[k, 0] - prv[k, 0]) + aux * (cur[k, 3] - prv[k, 3]),
            r * (cur[k, 1] - prv[k, 1]) + aux * (cur[k, 4] - prv[k, 4]),
            r * (cur[k, 2] - prv[k, 2]) + aux * (cur[k, 5] - prv[k, 5]),
        )
    # CUBE: local coordinates of p in the current pose, placed by the previous pose
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = (
        cur[k, 0],
        cur[k, 1],
        cur[k, 2],
        cur[k, 3],
        cur[k, 4],
        cur[k, 5],
        cur[k, 6],
        cur[k, 7],
        cur[k, 8],
    )
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    if abs(det) <= 1e-300:
        return 0.0, 0.0, 0.0
    qx, qy, qz = px - cur[k, 9], py - cur[k, 10], pz - cur[k, 11]
    lx = (qx * (m11 * m22 - m12 * m21) - qy * (m10 * m22 - m12 * m20) + qz * (m10 * m21 - m11 * m20)) / det
    ly = -(qx * (m01 * m22 - m02 * m21) - qy * (m00 * m22 - m02 * m20) + qz * (m00 * m21 - m01 * m20)) / det
    lz = (qx * (m01 * m12 - m02 * m11) - qy * (m00 * m12 - m02 * m10) + qz * (m00 * m11 - m01 * m10)) / det
    ox = lx * prv[k, 0] + ly * prv[k, 3] + lz * prv[k, 6] + prv[k, 9]
    oy = lx * prv[k, 1] + ly * prv[k, 4] + lz * prv[k, 7] + prv[k, 10]
    oz = lx * prv[k, 2] + ly * prv[k, 5] + lz * prv[k, 8] + prv[k, 11]
    return px - ox, py - oy, pz - oz


@njit(cache=True, nogil=True)
def gust(t, phase0, phase1, phase2):
    """Relative gust in [-1, 1] at time t: three incommensurate sines (0.5, 1.3, 2.9 Hz)."""
    tau = 2.0 * math.pi
    return (
        0.5 * math.sin(tau * 0.5 * t + phase0)
        + 0.3 * math.sin(tau * 1.3 * t + phase1)
        + 0.2 * math.sin(tau * 2.9 * t + phase2)
    )


@njit(cache=True, nogil=True)
def gust_phase(seed, strand, j):
    """A deterministic phase in [0, 2 pi) from the seed, the strand and the sine's index (the fractional
    part of a large multiple of a sine: a float64 hash, the same on every platform with IEEE sin)."""
    h = math.sin(seed * 12.9898 + strand * 78.233 + (j + 1) * 37.719) * 43758.5453
    return 2.0 * math.pi * (h - math.floor(h))


@njit(cache=True, nogil=True)
def strand_rest(rest, a, n, density_area, out_len, out_mass, out_ploc, out_frame0):
    """Rest data of one strand (points rest[a : a + n], metres): segment lengths (n - 1), point masses
    (n) in kg (half of each adjacent segment's; floored so no mass is zero), for each interior point
    i = 1 .. n - 2 two unit normals of its rest child direction expressed in the rest parent frame
    (out_ploc[i, 0], out_ploc[i, 1]: (t, n, b) components) and the rest frame of segment 0 (rows t, n,
    b)."""
    total = 0.0
    for k in range(n - 1):
        dx = rest[a + k + 1, 0] - rest[a + k, 0]
        dy = rest[a + k + 1, 1] - rest[a + k, 1]
        dz = rest[a + k + 1, 2] - rest[a + k, 2]
        out_len[k] = norm3(dx, dy, dz)
        total += out_len[k]
    floor = density_area * (1e-6 * total + 1e-9)
    for i in range(n):
        m = 0.0
        if i > 0:
            m += 0.5 * density_area * out_len[i - 1]
        if i < n - 1:
            m += 0.5 * density_area * out_len[i]
        out_mass[i] = max(m, floor)
    # the first segment's direction: the first non-degenerate one (else +z)
    tx, ty, tz = 0.0, 0.0, 1.0
    for k in range(n - 1):
        if out_len[k] > TINY:
            tx = (rest[a + k + 1, 0] - rest[a + k, 0]) / out_len[k]
            ty = (rest[a + k + 1, 1] - rest[a + k, 1]) / out_len[k]
            tz = (rest[a + k + 1, 2] - rest[a + k, 2]) / out_len[k]
            break
    nx, ny, nz = perpendicular(tx, ty, tz)
    out_frame0[0, 0], out_frame0[0, 1], out_frame0[0, 2] = tx, ty, tz
    out_frame0[1, 0], out_frame0[1, 1], out_frame0[1, 2] = nx, ny, nz
    out_frame0[2, 0] = ty * nz - tz * ny
    out_frame0[2, 1] = tz * nx - tx * nz
    out_frame0[2, 2] = tx * ny - ty * nx
    for i in range(n):
        for a2 in range(2):
            for c in range(3):
                out_ploc[i, a2, c] = 0.0
    for i in range(1, n - 1):
        k = i
        ux, uy, uz, _ = unit_or(
            rest[a + k + 1, 0] - rest[a + k, 0],
            rest[a + k + 1, 1] - rest[a + k, 1],
            rest[a + k + 1, 2] - rest[a + k, 2],
            tx,
            ty,
            tz,
        )
        bx, by, bz = ty * nz - tz * ny, tz * nx - tx * nz, tx * ny - ty * nx
        st = ux * tx + uy * ty + uz * tz
        sn = ux * nx + uy * ny + uz * nz
        sb = ux * bx + uy * by + uz * bz
        p1t, p1n, p1b = perpendicular(st, sn, sb)
        out_ploc[i, 0, 0], out_ploc[i, 0, 1], out_ploc[i, 0, 2] = p1t, p1n, p1b
        out_ploc[i, 1, 0] = sn * p1b - sb * p1n
        out_ploc[i, 1, 1] = sb * p1t - st * p1b
        out_ploc[i, 1, 2] = st * p1n - sn * p1t
        # carry the rest frame onto segment i
        nx, ny, nz = transport(tx, ty, tz, nx, ny, nz, ux, uy, uz)
        tx, ty, tz = ux, uy, uz


#: Floats per group of two bending rows in the block-banded factor of :func:`bend_solve` (the
#: diagonal block's 3, and the 2x2 couplings to the next two groups); :func:`stretch_solve` uses 2.
BLK = 11


#: Largest turn (radians, as |dx_k+1 - dx_k| / L_k) of a segment in one iteration (the trust region).
MAX_TURN = 0.5


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def chain_rows(x, w, n, rest_len, ploc, alpha_s_t, abend_t, lam, t0x, t0y, t0z, n0x, n0y, n0z, J, C, at):
    """The chain's constraints at the current positions x (n, 3): for every segment k (0 .. n - 2) the
    rows 3k (stretch: |x_k+1 - x_k| - L_k) and 3k + 1, 3k + 2 (bending at point k: L_k q_a . t_k, with
    q_a = F_k-1 ploc[k, a] the rest child direction's two normals in the parent segment's current frame
    F_k-1; absent for k = 0 and where abend_t[k] < 0). J (N, 9): each row's gradient with respect to
    points k - 1, k, k + 1; C (N,) the values; at (N,) the compliances / dt^2, -1 for an absent row.
    (t0, n0): segment 0's frame (carried by the root) before it is turned onto segment 0's direction."""
    ftx, fty, ftz = t0x, t0y, t0z
    fnx, fny, fnz = n0x, n0y, n0z
    l0 = 0.0
    for k in range(n - 1):
        r = 3 * k
        ex = x[k + 1, 0] - x[k, 0]
        ey = x[k + 1, 1] - x[k, 1]
        ez = x[k + 1, 2] - x[k, 2]
        t1x, t1y, t1z, l1 = unit_or(ex, ey, ez, ftx, fty, ftz)
        # stretch row of segment k
        for j in range(9):
            J[r, j] = 0.0
        J[r, 3], J[r, 4], J[r, 5] = -t1x, -t1y, -t1z
        J[r, 6], J[r, 7], J[r, 8] = t1x, t1y, t1z
        C[r] = l1 - rest_len[k]
        at[r] = alpha_s_t if w[k] + w[k + 1] > 0.0 else -1.0
        # bending rows of point k (the parent frame is segment k - 1's)
        for a in range(2):
            ra = r + 1 + a
            for j in range(9):
                J[ra, j] = 0.0
            C[ra] = 0.0
            at[ra] = -1.0
        if k >= 1 and abend_t[k] >= 0.0 and l0 > TINY and l1 > TINY:
            fbx = fty * fnz - ftz * fny
            fby = ftz * fnx - ftx * fnz
            fbz = ftx * fny - fty * fnx
            c = ftx * t1x + fty * t1y + ftz * t1z
            L = rest_len[k]
            for a in range(2):
                ra = r + 1 + a
                pt, pn, pb = ploc[k, a, 0], ploc[k, a, 1], ploc[k, a, 2]
                wx = pn * fnx + pb * fbx
                wy = pn * fny + pb * fby
                wz = pn * fnz + pb * fbz
                qx = pt * ftx + wx
                qy = pt * fty + wy
                qz = pt * ftz + wz
                qt = qx * t1x + qy * t1y + qz * t1z
                C[ra] = L * qt
                # d/dx_k+1: (L / l1) (I - t1 t1^T) q
                g = L / l1
                gx, gy, gz = g * (qx - qt * t1x), g * (qy - qt * t1y), g * (qz - qt * t1z)
                # d/de_k-1 through the frame: (L / l0) (pt (I - t0 t0^T) t1 - (t0 . t1) w)
                h = L / l0
                hx = h * (pt * (t1x - c * ftx) - c * wx)
                hy = h * (pt * (t1y - c * fty) - c * wy)
                hz = h * (pt * (t1z - c * ftz) - c * wz)
                J[ra, 0], J[ra, 1], J[ra, 2] = -hx, -hy, -hz
                J[ra, 3], J[ra, 4], J[ra, 5] = hx - gx, hy - gy, hz - gz
                J[ra, 6], J[ra, 7], J[ra, 8] = gx, gy, gz
                at[ra] = abend_t[k]
        # segment k's frame: the parent's carried onto t1
        fnx, fny, fnz = transport(ftx, fty, ftz, fnx, fny, fnz, t1x, t1y, t1z)
        ftx, fty, ftz = t1x, t1y, t1z
        l0 = l1


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def stretch_rows(x, w, n, rest_len, alpha_s_t, t0x, t0y, t0z, J, C, at, lam):
    """Only the stretch rows of :func:`chain_rows` (rows 3k), the same values: after the bending solve
    the bending rows are not needed again in the iteration. Returns the rows' largest XPBD residual
    |C + alpha~ lambda| relative to the segment (the Newton steps' stopping test)."""
    px, py, pz = t0x, t0y, t0z
    worst = 0.0
    for k in range(n - 1):
        r = 3 * k
        t1x, t1y, t1z, l1 = unit_or(
            x[k + 1, 0] - x[k, 0], x[k + 1, 1] - x[k, 1], x[k + 1, 2] - x[k, 2], px, py, pz
        )
        J[r, 3], J[r, 4], J[r, 5] = -t1x, -t1y, -t1z
        J[r, 6], J[r, 7], J[r, 8] = t1x, t1y, t1z
        c = l1 - rest_len[k]
        C[r] = c
        if w[k] + w[k + 1] > 0.0:
            at[r] = alpha_s_t
            e = abs(c + alpha_s_t * lam[r]) / max(rest_len[k], TINY)
            if e > worst:
                worst = e
        else:
            at[r] = -1.0
        px, py, pz = t1x, t1y, t1z
    return worst


@njit(cache=True, nogil=True, inline="always", fastmath=FASTMATH)
def _row_dot(wj, q, first, J, r, m):
    """sum_j wj[q, first + j] J[r, j], j < m: a weighted row's points from ``first`` (a slot's 3) on
    against row r's first m entries (the points two rows share), in order."""
    acc = 0.0
    for j in range(m):
        acc += wj[q, first + j] * J[r, j]
    return acc


@njit(cache=True, nogil=True, inline="always")
def _pivot(sq, d0):
    if not (sq > 1e-12 * d0):
        sq = 1e-12 * d0 if d0 > 0.0 else 1.0
    return 1.0 / math.sqrt(sq)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def bend_solve(x, w, n, rest_len, J, C, at, lam, blk, rhs, dx, wj, max_turn):
    """One XPBD iteration over all of the chain's bending rows at once: rows r = 3 k + 1 + a (a = 0, 1)
    of the points k = 1 .. n - 2, in groups g = k - 1 of two. Their system (J W J^T + alpha~) dlambda =
    -C - alpha~ lambda is block banded (a row of point k touches points k - 1 .. k + 1, so groups more
    than 2 apart share no point) and solved by a 2x2 block Cholesky, unrolled: blk[g] (G, BLK) holds
    the diagonal block D (00, 01, 11), the coupling E to group g + 1 and F to group g + 2 (00, 01, 10,
    11), as assembled, then as factored (D: 1 / u00, u01, 1 / u11; E, F: the U blocks). Then lambda
    += dlambda, x += W J^T dlambda, the step scaled so no segment turns by more than ``max_turn`` (a
    trust region: a linearized step of a large rotation lengthens the segments and overshoots).
    Absent rows (at < 0) and rows whose points are all fixed are identity rows with a zero
    right-hand side; a pivot that rounding makes non-positive is floored at 1e-12 of its diagonal (a
    singular configuration stays finite)."""
    G = n - 2
    for g in range(G):
        k = g + 1
        w0, w1, w2 = w[k - 1], w[k], w[k + 1]
        for a in range(2):
            q = 2 * g + a
            r = 3 * k + 1 + a
            wj[q, 0], wj[q, 1], wj[q, 2] = w0 * J[r, 0], w0 * J[r, 1], w0 * J[r, 2]
            wj[q, 3], wj[q, 4], wj[q, 5] = w1 * J[r, 3], w1 * J[r, 4], w1 * J[r, 5]
            wj[q, 6], wj[q, 7], wj[q, 8] = w2 * J[r, 6], w2 * J[r, 7], w2 * J[r, 8]
    for g in range(G):
        k = g + 1
        q0 = 2 * g
        q1 = q0 + 1
        r0 = 3 * k + 1
        r1 = r0 + 1
        # D, and E: rows of g against rows of g + 1 (shared points k, k + 1), F: against g + 2 (k + 1)
        blk[g, 0] = _row_dot(wj, q0, 0, J, r0, 9)
        blk[g, 1] = _row_dot(wj, q0, 0, J, r1, 9)
        blk[g, 2] = _row_dot(wj, q1, 0, J, r1, 9)
        for a in range(2):
            q = q0 + a
            if g + 1 < G:
                blk[g, 3 + 2 * a] = _row_dot(wj, q, 3, J, r0 + 3, 6)
                blk[g, 4 + 2 * a] = _row_dot(wj, q, 3, J, r0 + 4, 6)
            else:
                blk[g, 3 + 2 * a], blk[g, 4 + 2 * a] = 0.0, 0.0
            if g + 2 < G:
                blk[g, 7 + 2 * a] = _row_dot(wj, q, 6, J, r0 + 6, 3)
                blk[g, 8 + 2 * a] = _row_dot(wj, q, 6, J, r0 + 7, 3)
            else:
                blk[g, 7 + 2 * a], blk[g, 8 + 2 * a] = 0.0, 0.0
        # absent rows and rows of fixed points: identity rows, zero right-hand side
        for a in range(2):
            r = r0 + a
            di = 2 * a  # blk index of the row's diagonal: 0 or 2
            if at[r] < 0.0 or not (blk[g, di] > 1e-300):
                if at[r] >= 0.0:
                    at[r] = -1.0
                blk[g, di] = 1.0
                blk[g, 1] = 0.0
                blk[g, 3 + 2 * a], blk[g, 4 + 2 * a] = 0.0, 0.0
                blk[g, 7 + 2 * a], blk[g, 8 + 2 * a] = 0.0, 0.0
                rhs[q0 + a] = 0.0
            else:
                blk[g, di] += at[r]
                rhs[q0 + a] = -C[r] - at[r] * lam[r]
    # block Cholesky A = U^T U (block half-bandwidth 2), in place; forward substitution alongside
    for g in range(G):
        s00, s01, s11 = blk[g, 0], blk[g, 1], blk[g, 2]
        d00, d11 = s00, s11
        m00, m01, m10, m11 = blk[g, 3], blk[g, 4], blk[g, 5], blk[g, 6]
        y0, y1 = rhs[2 * g], rhs[2 * g + 1]
        if g >= 1:
            # E' of g - 1 (U_{g-1,g}) and F' of g - 1 (U_{g-1,g+1})
            a00, a01, a10, a11 = blk[g - 1, 3], blk[g - 1, 4], blk[g - 1, 5], blk[g - 1, 6]
            s00 -= a00 * a00 + a10 * a10
            s01 -= a00 * a01 + a10 * a11
            s11 -= a01 * a01 + a11 * a11
            b00, b01, b10, b11 = blk[g - 1, 7], blk[g - 1, 8], blk[g - 1, 9], blk[g - 1, 10]
            m00 -= a00 * b00 + a10 * b10
            m01 -= a00 * b01 + a10 * b11
            m10 -= a01 * b00 + a11 * b10
            m11 -= a01 * b01 + a11 * b11
            z0, z1 = rhs[2 * g - 2], rhs[2 * g - 1]
            y0 -= a00 * z0 + a10 * z1
            y1 -= a01 * z0 + a11 * z1
        if g >= 2:
            c00, c01, c10, c11 = blk[g - 2, 7], blk[g - 2, 8], blk[g - 2, 9], blk[g - 2, 10]
            s00 -= c00 * c00 + c10 * c10
            s01 -= c00 * c01 + c10 * c11
            s11 -= c01 * c01 + c11 * c11
            z0, z1 = rhs[2 * g - 4], rhs[2 * g - 3]
            y0 -= c00 * z0 + c10 * z1
            y1 -= c01 * z0 + c11 * z1
        i00 = _pivot(s00, d00)
        u01 = s01 * i00
        i11 = _pivot(s11 - u01 * u01, d11)
        blk[g, 0], blk[g, 1], blk[g, 2] = i00, u01, i11
        # U_{g,g+1} = U_gg^-T M, U_{g,g+2} = U_gg^-T F
        e00 = m00 * i00
        e01 = m01 * i00
        blk[g, 3], blk[g, 4] = e00, e01
        blk[g, 5], blk[g, 6] = (m10 - u01 * e00) * i11, (m11 - u01 * e01) * i11
        f00 = blk[g, 7] * i00
        f01 = blk[g, 8] * i00
        blk[g, 7], blk[g, 8] = f00, f01
        blk[g, 9], blk[g, 10] = (blk[g, 9] - u01 * f00) * i11, (blk[g, 10] - u01 * f01) * i11
        y0 *= i00
        rhs[2 * g] = y0
        rhs[2 * g + 1] = (y1 - u01 * y0) * i11
    # back substitution U z = y
    for g in range(G - 1, -1, -1):
        y0, y1 = rhs[2 * g], rhs[2 * g + 1]
        if g + 1 < G:
            z0, z1 = rhs[2 * g + 2], rhs[2 * g + 3]
            y0 -= blk[g, 3] * z0 + blk[g, 4] * z1
            y1 -= blk[g, 5] * z0 + blk[g, 6] * z1
        if g + 2 < G:
            z0, z1 = rhs[2 * g + 4], rhs[2 * g + 5]
            y0 -= blk[g, 7] * z0 + blk[g, 8] * z1
            y1 -= blk[g, 9] * z0 + blk[g, 10] * z1
        z1 = y1 * blk[g, 2]
        rhs[2 * g + 1] = z1
        rhs[2 * g] = (y0 - blk[g, 1] * z1) * blk[g, 0]
    # dx = W J^T dlambda
    for v in range(n):
        dx[v, 0] = 0.0
        dx[v, 1] = 0.0
        dx[v, 2] = 0.0
    for g in range(G):
        for a in range(2):
            q = 2 * g + a
            dl = rhs[q]
            dx[g, 0] += dl * wj[q, 0]
            dx[g, 1] += dl * wj[q, 1]
            dx[g, 2] += dl * wj[q, 2]
            dx[g + 1, 0] += dl * wj[q, 3]
            dx[g + 1, 1] += dl * wj[q, 4]
            dx[g + 1, 2] += dl * wj[q, 5]
            dx[g + 2, 0] += dl * wj[q, 6]
            dx[g + 2, 1] += dl * wj[q, 7]
            dx[g + 2, 2] += dl * wj[q, 8]
    scale = 1.0
    for k in range(n - 1):
        ddx = dx[k + 1, 0] - dx[k, 0]
        ddy = dx[k + 1, 1] - dx[k, 1]
        ddz = dx[k + 1, 2] - dx[k, 2]
        move = math.sqrt(ddx * ddx + ddy * ddy + ddz * ddz)
        lim = max_turn * rest_len[k]
        if move * scale > lim and lim > 0.0:
            scale = lim / move
    for g in range(G):
        for a in range(2):
            r = 3 * (g + 1) + 1 + a
            if at[r] >= 0.0:
                lam[r] += scale * rhs[2 * g + a]
    for v in range(n):
        x[v, 0] += scale * dx[v, 0]
        x[v, 1] += scale * dx[v, 1]
        x[v, 2] += scale * dx[v, 2]


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def stretch_solve(x, w, n, J, C, at, lam, band, rhs):
    """One XPBD Newton step over all of the chain's stretch rows r = 3 k (segments k = 0 .. n - 2) at
    once, from their rows as :func:`stretch_rows` left them (J[r, 6:9] = the unit direction t_k). The
    system is tridiagonal (segments k and k + 1 share point k + 1): A_kk = (w_k + w_k+1) |t_k|^2 +
    alpha~, A_k,k+1 = -w_k+1 t_k . t_k+1; Cholesky in band[:, 0] (1 / U_kk) and band[:, 1] (U_k,k+1).
    Absent rows and rows of two fixed points are identity rows, pivots floored as in
    :func:`bend_solve`. Then lambda += dlambda and x += W J^T dlambda (no trust region: the linearized
    step of a distance is a projection)."""
    M = n - 1
    for k in range(M):
        r = 3 * k
        band[k, 1] = 0.0
        if at[r] < 0.0:
            band[k, 0] = 1.0
            rhs[k] = 0.0
            continue
        tx, ty, tz = J[r, 6], J[r, 7], J[r, 8]
        dd = (w[k] + w[k + 1]) * (tx * tx + ty * ty + tz * tz)
        if not (dd > 1e-300):
            band[k, 0] = 1.0
            rhs[k] = 0.0
            at[r] = -1.0
            continue
        band[k, 0] = dd + at[r]
        rhs[k] = -C[r] - at[r] * lam[r]
    for k in range(M - 1):
        r = 3 * k
        r2 = r + 3
        if at[r] >= 0.0 and at[r2] >= 0.0:
            band[k, 1] = -w[k + 1] * (J[r, 6] * J[r2, 6] + J[r, 7] * J[r2, 7] + J[r, 8] * J[r2, 8])
    # Cholesky and the forward substitution together, then the back substitution
    prev = 0.0
    y = 0.0
    for k in range(M):
        inv = _pivot(band[k, 0] - prev * prev, band[k, 0])
        band[k, 0] = inv
        y = (rhs[k] - prev * y) * inv
        rhs[k] = y
        if k < M - 1:
            prev = band[k, 1] * inv
            band[k, 1] = prev
    z = 0.0
    for k in range(M - 1, -1, -1):
        z = (rhs[k] - band[k, 1] * z) * band[k, 0]
        rhs[k] = z
    for k in range(M):
        r = 3 * k
        if at[r] < 0.0:
            continue
        dl = rhs[k]
        lam[r] += dl
        a = w[k] * dl
        b = w[k + 1] * dl
        x[k, 0] -= a * J[r, 6]
        x[k, 1] -= a * J[r, 7]
        x[k, 2] -= a * J[r, 8]
        x[k + 1, 0] += b * J[r, 6]
        x[k + 1, 1] += b * J[r, 7]
        x[k + 1, 2] += b * J[r, 8]


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def stretch_sweep(x, w, n, rest_len, lam, alpha_s_t, t0x, t0y, t0z):
    """One Gauss-Seidel sweep, root to tip, of the stretch constraints, each solved exactly on its own
    (the XPBD update of one distance: dlambda = (-C - alpha~ lambda) / (w_k + w_k+1 + alpha~) along the
    segment). Robust from far (a substep's fall longer than a segment), where the Newton step of the
    whole chain would overshoot; the Newton steps that follow (one for an inextensible strand, then
    follow-the-leader where its lengths are still off) start from nearer the solution."""
    px, py, pz = t0x, t0y, t0z
    for k in range(n - 1):
        ws = w[k] + w[k + 1]
        ux, uy, uz, ln = unit_or(
            x[k + 1, 0] - x[k, 0], x[k + 1, 1] - x[k, 1], x[k + 1, 2] - x[k, 2], px, py, pz
        )
        px, py, pz = ux, uy, uz
        if ws <= 0.0:
            continue
        r = 3 * k
        dl = (-(ln - rest_len[k]) - alpha_s_t * lam[r]) / (ws + alpha_s_t)
        lam[r] += dl
        a = w[k] * dl
        b = w[k + 1] * dl
        x[k, 0] -= a * ux
        x[k, 1] -= a * uy
        x[k, 2] -= a * uz
        x[k + 1, 0] += b * ux
        x[k + 1, 1] += b * uy
        x[k + 1, 2] += b * uz


#: Gauss-Seidel sweeps of the stretch constraints before the Newton steps in every iteration (0: a
#: sweep runs only where a Newton step is rejected).
STRETCH_SWEEPS = 1
#: Newton steps of the stretch rows per iteration at most, and the relative residual that ends them:
#: the stretch of a compliant strand is solved to this precision every iteration (a linearized step of
#: a large move, a substep's fall longer than a segment, leaves a length error the next step removes).
STRETCH_NEWTON = 3
#: The same for an inextensible strand, which ends in follow-the-leader where one step leaves more than
#: FTL_TOL. One step, not three: at the default 4 substeps per 24 fps frame the steps after the first
#: almost never reached FTL_TOL (99.7 % of iterations ended in follow-the-leader all the same), and with
#: one the head turn's tips are closer to a 128 x 4 run (RMS 0.097 of the length against 0.117; max
#: 0.32 against 0.34) for 17 % less time; at 128 x 4 both give the same tips, at 32 x 8 both are within
#: 0.007 RMS of them.
INEXT_NEWTON = 1
STRETCH_TOL = 1e-7
#: Relative length error left after the Newton steps above which an inextensible strand is put
#: back to its lengths by follow-the-leader.
FTL_TOL = 1e-4


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def chain_iteration(
    x, w, n, rest_len, ploc, alpha_s_t, abend_t, lam, frame, J, C, at, band, rhs, dx, wj, xs, ls
):
    """One iteration of a chain: its bending rows solved together (block banded, :func:`bend_solve`),
    then its stretch rows solved together (tridiagonal, :func:`stretch_solve`) by Newton steps at the
    new positions until their XPBD residual |C + alpha~ lambda| is below STRETCH_TOL of the segment
    (at most STRETCH_NEWTON, INEXT_NEWTON for an inextensible strand); a compliant strand then ends on
    its balance, an inextensible one whose residual is still above FTL_TOL gets its lengths back by
    follow-the-leader (the Newton steps converge
    from small moves; from a substep's move of a large fraction of a segment, as at the default 4
    substeps per 24 fps frame, most iterations end in follow-the-leader: ``stats["length_fallbacks"]``
    counts them). frame (6,): segment 0's tangent and normal carried by the root. Stretch and bending
    are coupled through this alternation (their rows are nearly orthogonal). Returns the Newton steps
    taken, plus 1000 where the follow-the-leader fix ran."""
    t0x, t0y, t0z, n0x, n0y, n0z = frame[0], frame[1], frame[2], frame[3], frame[4], frame[5]
    chain_rows(x, w, n, rest_len, ploc, alpha_s_t, abend_t, lam, t0x, t0y, t0z, n0x, n0y, n0z, J, C, at)
    if n > 2:
        bend_solve(x, w, n, rest_len, J, C, at, lam, band, rhs, dx, wj, MAX_TURN)
    for _ in range(STRETCH_SWEEPS):
        stretch_sweep(x, w, n, rest_len, lam, alpha_s_t, t0x, t0y, t0z)
    res = stretch_rows(x, w, n, rest_len, alpha_s_t, t0x, t0y, t0z, J, C, at, lam)
    steps = 0
    for _ in range(STRETCH_NEWTON if alpha_s_t > 0.0 else INEXT_NEWTON):
        if res <= STRETCH_TOL:
            break
        # a Newton step of the whole chain, kept only where it lowers the residual (else a sweep)
        for v in range(n):
            xs[v, 0], xs[v, 1], xs[v, 2] = x[v, 0], x[v, 1], x[v, 2]
        for r in range(3 * (n - 1)):
            ls[r] = lam[r]
        stretch_solve(x, w, n, J, C, at, lam, band, rhs)
        steps += 1
        new = stretch_rows(x, w, n, rest_len, alpha_s_t, t0x, t0y, t0z, J, C, at, lam)
        if not (new < res):
            for v in range(n):
                x[v, 0], x[v, 1], x[v, 2] = xs[v, 0], xs[v, 1], xs[v, 2]
            for r in range(3 * (n - 1)):
                lam[r] = ls[r]
            stretch_sweep(x, w, n, rest_len, lam, alpha_s_t, t0x, t0y, t0z)
            new = stretch_rows(x, w, n, rest_len, alpha_s_t, t0x, t0y, t0z, J, C, at, lam)
        res = new
    if res > FTL_TOL and alpha_s_t == 0.0:
        # last resort (a step far beyond the linearization, e.g. one substep at 24 fps under a fall longer
        # than a segment): follow-the-leader from the root, each free point put at its rest length
        # along its segment; exact lengths, at the price of momentum in that substep
        for k in range(n - 1):
            if w[k + 1] == 0.0:
                continue
            ux, uy, uz, _ = unit_or(
                x[k + 1, 0] - x[k, 0], x[k + 1, 1] - x[k, 1], x[k + 1, 2] - x[k, 2], t0x, t0y, t0z
            )
            x[k + 1, 0] = x[k, 0] + rest_len[k] * ux
            x[k + 1, 1] = x[k, 1] + rest_len[k] * uy
            x[k + 1, 2] = x[k, 2] + rest_len[k] * uz
        steps += 1000
    return steps


@njit(cache=True, nogil=True)
def simulate_part(
    start,
    stop,
    worker,
    rest,
    offsets,
    root_pos,
    root_rot,
    fparams,
    iparams,
    density_area,
    gravity,
    wind_vel,
    wind_turb,
    col_kind,
    col_prm,
    col_tris,
    mesh_pts,
    mesh_tris,
    col_bvh,
    bvh_tris,
    bvh_node,
    bvh_box,
    mesh_stack,
    out_points,
    out_vel,
    evals,
    max_pen,
):
    """Serial part of :func:`simulate_kernel` over the strands ``start:stop``."""
    F = root_pos.shape[0]
    K = col_kind.shape[0]
    dt = fparams[F_DT]
    damp = fparams[F_DAMP]
    alpha_s = fparams[F_STRETCH] / (dt * dt)
    bend_scale = fparams[F_BEND]
    shape = fparams[F_SHAPE]
    mu = fparams[F_FRICTION]
    margin = fparams[F_MARGIN]
    inv_u = fparams[F_INV_U]
    fps = fparams[F_FPS]
    drag = fparams[F_DRAG]
    n_sub = iparams[I_SUB]
    n_iter = iparams[I_ITER]
    clamp = iparams[I_CLAMP] != 0
    has_g = iparams[I_GRAVITY] != 0
    has_w = iparams[I_WIND] != 0
    seed = iparams[I_SEED]
    gx, gy, gz = gravity[0], gravity[1], gravity[2]
    cur = np.zeros((max(K, 1), PRM))
    prv = np.zeros((max(K, 1), PRM))
    rot = np.empty((3, 3))
    frame0 = np.empty((3, 3))
    frame = np.empty(6)
    for s in range(start, stop):
        a = offsets[s]
        n = offsets[s + 1] - a
        # rest data
        rest_len = np.empty(n)
        mass = np.empty(n)
        ploc = np.empty((n, 2, 3))
        strand_rest(rest, a, n, density_area, rest_len, mass, ploc, frame0)
        rel = np.empty((n, 3))
        for i in range(n):
            for c in range(3):
                rel[i, c] = rest[a + i, c] - rest[a, c]
        abend_t = np.full(n, -1.0)
        if bend_scale >= 0.0:
            for i in range(1, n - 1):
                if rest_len[i - 1] > TINY and rest_len[i] > TINY:
                    dvor = 0.5 * (rest_len[i - 1] + rest_len[i])
                    if clamp and i == 1:
                        # the clamped first segment is rigid: point 1's Voronoi length is its free half
                        dvor = 0.5 * rest_len[i]
                    abend_t[i] = bend_scale * rest_len[i] * rest_len[i] * dvor / (dt * dt)
        n_fixed = 2 if clamp else 1
        w = np.empty(n)
        for i in range(n):
            w[i] = 0.0 if i < n_fixed else 1.0 / mass[i]
        x = np.empty((n, 3))
        xp = np.empty((n, 3))
        v = np.zeros((n, 3))
        N = 3 * (n - 1)
        lam = np.zeros(N)
        Jr = np.zeros((N, 9))
        Cr = np.zeros(N)
        atr = np.zeros(N)
        band = np.zeros((N, BLK))
        rhs = np.zeros(N)
        dxs = np.zeros((n, 3))
        wj = np.zeros((N, 9))
        xsave = np.zeros((n, 3))
        lsave = np.zeros(N)
        pen = np.zeros(n)
        contact = np.full(n, -1)
        cnorm = np.zeros((n, 3))
        caux = np.zeros(n)
        ctri = np.full(n, -1)
        cbary = np.zeros((n, 3))
        ph0 = gust_phase(seed, s, 0)
        ph1 = gust_phase(seed, s, 1)
        ph2 = gust_phase(seed, s, 2)
        # frame 0: the rest pose carried by the root
        for i in range(n):
            for c in range(3):
                x[i, c] = root_pos[0, s, c] + (
                    root_rot[0, s, c, 0] * rel[i, 0]
                    + root_rot[0, s, c, 1] * rel[i, 1]
                    + root_rot[0, s, c, 2] * rel[i, 2]
                )
                out_points[0, a + i, c] = x[i, c] * inv_u
                out_vel[0, a + i, c] = 0.0
        pmax = 0.0
        n_grav = 0
        n_wind = 0
        n_col = 0
        n_newton = 0
        n_ftl = 0
        for f in range(1, F):
            for sub in range(n_sub):
                sf = (sub + 1.0) / n_sub
                sp = sub / n_sub
                t_now = (f - 1 + sf) / fps
                lerp_rotation(root_rot, f, s, sf, rot)
                if K > 0:
                    collider_prm(col_prm, f - 1, f, sf, cur)
                    collider_prm(col_prm, f - 1, f, sp, prv)
                for i in range(n):
                    for c in range(3):
                        xp[i, c] = x[i, c]
                # kinematic points
                for i in range(n_fixed):
                    for c in range(3):
                        r0 = (1.0 - sf) * root_pos[f - 1, s, c] + sf * root_pos[f, s, c]
                        x[i, c] = r0 + (rot[c, 0] * rel[i, 0] + rot[c, 1] * rel[i, 1] + rot[c, 2] * rel[i, 2])
                # prediction of the free points
                wvx, wvy, wvz = 0.0, 0.0, 0.0
                if has_w:
                    turb = (1.0 - sf) * wind_turb[f - 1] + sf * wind_turb[f]
                    gst = 1.0 + turb * gust(t_now, ph0, ph1, ph2)
                    wvx = ((1.0 - sf) * wind_vel[f - 1, 0] + sf * wind_vel[f, 0]) * gst
                    wvy = ((1.0 - sf) * wind_vel[f - 1, 1] + sf * wind_vel[f, 1]) * gst
                    wvz = ((1.0 - sf) * wind_vel[f - 1, 2] + sf * wind_vel[f, 2]) * gst
                for i in range(n_fixed, n):
                    ax, ay, az = 0.0, 0.0, 0.0
                    if has_g:
                        ax += gx
                        ay += gy
                        az += gz
                        n_grav += 1
                    if has_w:
                        # drag on the relative wind normal to the strand
                        tx, ty, tz, _ = unit_or(
                            xp[i, 0] - xp[i - 1, 0],
                            xp[i, 1] - xp[i - 1, 1],
                            xp[i, 2] - xp[i - 1, 2],
                            0.0,
                            0.0,
                            0.0,
                        )
                        rx, ry, rz = wvx - v[i, 0], wvy - v[i, 1], wvz - v[i, 2]
                        d = rx * tx + ry * ty + rz * tz
                        ax += drag * (rx - d * tx)
                        ay += drag * (ry - d * ty)
                        az += drag * (rz - d * tz)
                        n_wind += 1
                    # damping acts on the velocity carried over, not on this substep's forces (a
                    # damped strand at rest then holds its static equilibrium exactly)
                    v[i, 0] = v[i, 0] * damp + dt * ax
                    v[i, 1] = v[i, 1] * damp + dt * ay
                    v[i, 2] = v[i, 2] * damp + dt * az
                    x[i, 0] += dt * v[i, 0]
                    x[i, 1] += dt * v[i, 1]
                    x[i, 2] += dt * v[i, 2]
                # global shape: a pull toward the rest pose carried by the root frame
                if shape > 0.0:
                    for i in range(n_fixed, n):
                        for c in range(3):
                            r0 = (1.0 - sf) * root_pos[f - 1, s, c] + sf * root_pos[f, s, c]
                            tgt = r0 + (rot[c, 0] * rel[i, 0] + rot[c, 1] * rel[i, 1] + rot[c, 2] * rel[i, 2])
                            x[i, c] += shape * (tgt - x[i, c])
                # the frame of segment 0 (rest frame carried by the root)
                t0x = rot[0, 0] * frame0[0, 0] + rot[0, 1] * frame0[0, 1] + rot[0, 2] * frame0[0, 2]
                t0y = rot[1, 0] * frame0[0, 0] + rot[1, 1] * frame0[0, 1] + rot[1, 2] * frame0[0, 2]
                t0z = rot[2, 0] * frame0[0, 0] + rot[2, 1] * frame0[0, 1] + rot[2, 2] * frame0[0, 2]
                n0x = rot[0, 0] * frame0[1, 0] + rot[0, 1] * frame0[1, 1] + rot[0, 2] * frame0[1, 2]
                n0y = rot[1, 0] * frame0[1, 0] + rot[1, 1] * frame0[1, 1] + rot[1, 2] * frame0[1, 2]
                n0z = rot[2, 0] * frame0[1, 0] + rot[2, 1] * frame0[1, 1] + rot[2, 2] * frame0[1, 2]
                frame[0], frame[1], frame[2] = t0x, t0y, t0z
                frame[3], frame[4], frame[5] = n0x, n0y, n0z
                for r in range(N):
                    lam[r] = 0.0
                for i in range(n):
                    pen[i] = 0.0
                    contact[i] = -1
                for _ in range(n_iter):
                    # bending of the whole strand solved together, then its stretch (exact lengths)
                    steps = chain_iteration(
                        x,
                        w,
                        n,
                        rest_len,
                        ploc,
                        alpha_s,
                        abend_t,
                        lam,
                        frame,
                        Jr,
                        Cr,
                        atr,
                        band,
                        rhs,
                        dxs,
                        wj,
                        xsave,
                        lsave,
                    )
                    n_newton += steps % 1000
                    n_ftl += steps // 1000
                    # collisions: project the free points out of every declared collider
                    for k in range(K):
                        kind = col_kind[k]
                        for i in range(n_fixed, n):
                            if kind == MESH:
                                d, nx, ny, nz, aux, tri, wa, wb, wc = contact_distance(
                                    kind,
                                    k,
                                    cur,
                                    mesh_pts,
                                    mesh_tris,
                                    col_tris,
                                    col_bvh,
                                    bvh_tris,
                                    bvh_node,
                                    bvh_box,
                                    mesh_stack,
                                    worker,
                                    f - 1,
                                    f,
                                    sf,
                                    x[i, 0],
                                    x[i, 1],
                                    x[i, 2],
                                )
                            else:
                                d, nx, ny, nz, aux = analytic_contact(kind, cur, k, x[i, 0], x[i, 1], x[i, 2])
                                tri, wa, wb, wc = -1, 1.0, 0.0, 0.0
                            n_col += 1
                            if d < margin:
                                depth = margin - d
                                x[i, 0] += depth * nx
                                x[i, 1] += depth * ny
                                x[i, 2] += depth * nz
                                pen[i] += depth
                                contact[i] = k
                                cnorm[i, 0], cnorm[i, 1], cnorm[i, 2] = nx, ny, nz
                                caux[i] = aux
                                ctri[i] = tri
                                cbary[i, 0], cbary[i, 1], cbary[i, 2] = wa, wb, wc
                # friction against the collider's own motion, then a last projection of the points in
                # contact (a point that never touched a collider in this substep was tested at its
                # present position by every collider and not moved: the projection would not move it)
                if K > 0:
                    for i in range(n_fixed, n):
                        k = contact[i]
                        if k < 0:
                            continue
                        if col_kind[k] == MESH:
                            mx, my, mz = mesh_motion(
                                mesh_pts,
                                mesh_tris,
                                f - 1,
                                f,
                                sf,
                                sp,
                                ctri[i],
                                cbary[i, 0],
                                cbary[i, 1],
                                cbary[i, 2],
                            )
                        else:
                            mx, my, mz = collider_motion(
                                col_kind[k], k, cur, prv, x[i, 0], x[i, 1], x[i, 2], caux[i]
                            )
                        rx = (x[i, 0] - xp[i, 0]) - mx
                        ry = (x[i, 1] - xp[i, 1]) - my
                        rz = (x[i, 2] - xp[i, 2]) - mz
                        nx, ny, nz = cnorm[i, 0], cnorm[i, 1], cnorm[i, 2]
                        d = rx * nx + ry * ny + rz * nz
                        rx -= d * nx
                        ry -= d * ny
                        rz -= d * nz
                        lt = norm3(rx, ry, rz)
                        lim = mu * pen[i]
                        g = 1.0 if lt <= lim else (lim / lt if lt > TINY else 0.0)
                        x[i, 0] -= g * rx
                        x[i, 1] -= g * ry
                        x[i, 2] -= g * rz
                    for k in range(K):
                        kind = col_kind[k]
                        for i in range(n_fixed, n):
                            if contact[i] < 0:
                                continue
                            if kind == MESH:
                                d, nx, ny, nz, aux, tri, wa, wb, wc = contact_distance(
                                    kind,
                                    k,
                                    cur,
                                    mesh_pts,
                                    mesh_tris,
                                    col_tris,
                                    col_bvh,
                                    bvh_tris,
                                    bvh_node,
                                    bvh_box,
                                    mesh_stack,
                                    worker,
                                    f - 1,
                                    f,
                                    sf,
                                    x[i, 0],
                                    x[i, 1],
                                    x[i, 2],
                                )
                            else:
                                d, nx, ny, nz, aux = analytic_contact(kind, cur, k, x[i, 0], x[i, 1], x[i, 2])
                                tri, wa, wb, wc = -1, 1.0, 0.0, 0.0
                            n_col += 1
                            if d < margin:
                                x[i, 0] += (margin - d) * nx
                                x[i, 1] += (margin - d) * ny
                                x[i, 2] += (margin - d) * nz
                # velocities from the positions
                inv_dt = 1.0 / dt
                for i in range(n):
                    for c in range(3):
                        v[i, c] = (x[i, c] - xp[i, c]) * inv_dt
            # output frame f, and the deepest penetration left at it
            for k in range(K):
                kind = col_kind[k]
                for i in range(n_fixed, n):
                    if kind == MESH:
                        d, nx, ny, nz, aux, tri, wa, wb, wc = contact_distance(
                            kind,
                            k,
                            cur,
                            mesh_pts,
                            mesh_tris,
                            col_tris,
                            col_bvh,
                            bvh_tris,
                            bvh_node,
                            bvh_box,
                            mesh_stack,
                            worker,
                            f - 1,
                            f,
                            1.0,
                            x[i, 0],
                            x[i, 1],
                            x[i, 2],
                        )
                    else:
                        d, nx, ny, nz, aux = analytic_contact(kind, cur, k, x[i, 0], x[i, 1], x[i, 2])
                        tri, wa, wb, wc = -1, 1.0, 0.0, 0.0
                    if margin - d > pmax:
                        pmax = margin - d
            for i in range(n):
                for c in range(3):
                    out_points[f, a + i, c] = x[i, c] * inv_u
                    out_vel[f, a + i, c] = v[i, c] * inv_u
        max_pen[s] = pmax * inv_u
        evals[s, E_GRAVITY] = n_grav
        evals[s, E_WIND] = n_wind
        evals[s, E_COLLIDE] = n_col
        evals[s, E_NEWTON] = n_newton
        evals[s, E_FTL] = n_ftl


def simulate_kernel(
    rest,
    offsets,
    root_pos,
    root_rot,
    fparams,
    iparams,
    density_area,
    gravity,
    wind_vel,
    wind_turb,
    col_kind,
    col_prm,
    col_tris,
    mesh_pts,
    mesh_tris,
    col_bvh,
    bvh_tris,
    bvh_node,
    bvh_box,
    mesh_stack,
    out_points,
    out_vel,
    evals,
    max_pen,
):
    """Step every strand through the output frames (parallel over strands).

    rest (P, 3) metres; offsets (S + 1,) int64; root_pos (F, S, 3) metres; root_rot (F, S, 3, 3) column
    vectors; fparams (NUM_F,), iparams (NUM_I,) (the ``F_*`` and ``I_*`` indices); density_area: kg per
    metre of strand; gravity (3,) m/s^2; wind_vel (F, 3) m/s, wind_turb (F,); col_kind (K,) int64,
    col_prm (F, K, PRM) metres, col_tris (K, 2) int64 triangle ranges of mesh colliders, mesh_pts
    (F, V, 3) metres, mesh_tris (T, 3) int64; col_bvh (K,) int64 root node of each mesh collider's tree
    (-1: none), bvh_tris, bvh_node, bvh_box its arrays (:mod:`hairtool.kernels.sim_mesh`), mesh_stack
    (workers, DEPTH) int64 scratch. Outputs: out_points, out_vel (F, P, 3) stage units,
    evals (S, NUM_E) int64 (zeroed by the caller), max_pen (S,) stage units."""
    parallel_range(
        simulate_part,
        offsets.shape[0] - 1,
        rest,
        offsets,
        root_pos,
        root_rot,
        fparams,
        iparams,
        density_area,
        gravity,
        wind_vel,
        wind_turb,
        col_kind,
        col_prm,
        col_tris,
        mesh_pts,
        mesh_tris,
        col_bvh,
        bvh_tris,
        bvh_node,
        bvh_box,
        mesh_stack,
        out_points,
        out_vel,
        evals,
        max_pen,
    )


@njit(cache=True, nogil=True)
def carry_part(start, stop, worker, rest, offsets, root_pos, root_rot, fps, out_points, out_vel):
    """Serial part of :func:`carry_kernel`."""
    F = root_pos.shape[0]
    for s in range(start, stop):
        a = offsets[s]
        b = offsets[s + 1]
        for f in range(F):
            for p in range(a, b):
                rx = rest[p, 0] - rest[a, 0]
                ry = rest[p, 1] - rest[a, 1]
                rz = rest[p, 2] - rest[a, 2]
                for c in range(3):
                    out_points[f, p, c] = root_pos[f, s, c] + (
                        root_rot[f, s, c, 0] * rx + root_rot[f, s, c, 1] * ry + root_rot[f, s, c, 2] * rz
                    )
                    out_vel[f, p, c] = (
                        0.0 if f == 0 else (out_points[f, p, c] - out_points[f - 1, p, c]) * fps
                    )


def carry_kernel(rest, offsets, root_pos, root_rot, fps, out_points, out_vel):
    """No dynamics declared: every strand is its rest pose carried by its root, root_pos + R (p - root),
    at every output frame (stage units); velocities are the backward differences (0 at frame 0)."""
    parallel_range(
        carry_part, offsets.shape[0] - 1, rest, offsets, root_pos, root_rot, fps, out_points, out_vel
    )
