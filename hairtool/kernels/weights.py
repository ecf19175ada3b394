"""Multi-strand interpolation weights (numba kernels); orchestration in :mod:`hairtool.weights`.

The guide mesh of one group's roots (does not depend on the children):

* :func:`circumballs_kernel` (per candidate triangle): circumcentre, circumradius, unit normal and
  flatness.
* :func:`empty_circle_kernel` (per candidate triangle / edge): does the triangle's
  circumcircle, measured in its plane, hold another root (the Gabriel ball, for an edge)? For roots
  on a plane this is the Delaunay test, for roots on a sphere the spherical one (the circle's
  cylinder meets the sphere in the circumcircle's cap). Cocircular ties are broken by index
  (symbolic perturbation), so exactly one diagonal of a cocircular quad passes.
* :func:`manifold_kernel` (sequential, greedy): the passing triangles, best margin first, without
  two on one side of an edge; then nearly-empty ones closing holes.

These three run serially: a group's few thousand candidates take well under a millisecond, less
than a parallel launch costs on a loaded two-core machine.

Per child, :func:`multistrand_kernel` (parallel over children): the nearest root (grid shells),
then among the triangles around it the first (by circumradius) that contains the child projected
along its scalp normal; barycentrics are ratios of triple products with the normal, so no tangent
basis is built and nothing divides by a normal's components (a normal along an axis is like any
other). Outside every triangle: the closest point, in that projection, on the edges around
(clamped linear weights). The mesh does not depend on the child, so neighbouring children agree on
their triangle: C0 across shared edges, and between a triangle and the edge fallback, whose edges
include every triangle's.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hairtool.kernels.threads import parallel_range


@njit(cache=True, error_model="numpy")
def circumballs_kernel(pos, tris, out_center, out_r2, out_normal, out_flatness):
    """Diametral ball, unit normal and flatness of each triangle.

    pos (G, 3) float64 guide roots; tris (T, 3) int64. Writes out_center (T, 3) float64 (the
    circumcentre, in the triangle's plane), out_r2 (T,) float64 (squared circumradius), out_normal
    (T, 3) float64 (unit normal, zero when degenerate) and out_flatness (T,) float64 (twice the
    area over the squared longest edge: 0 for collinear or coincident corners).
    """
    for t in range(tris.shape[0]):
        a = tris[t, 0]
        b = tris[t, 1]
        c = tris[t, 2]
        # edges from corner a, in coordinates relative to a
        ux = pos[b, 0] - pos[a, 0]
        uy = pos[b, 1] - pos[a, 1]
        uz = pos[b, 2] - pos[a, 2]
        vx = pos[c, 0] - pos[a, 0]
        vy = pos[c, 1] - pos[a, 1]
        vz = pos[c, 2] - pos[a, 2]
        wx = uy * vz - uz * vy
        wy = uz * vx - ux * vz
        wz = ux * vy - uy * vx
        uu = ux * ux + uy * uy + uz * uz
        vv = vx * vx + vy * vy + vz * vz
        ww = wx * wx + wy * wy + wz * wz
        dx = vx - ux
        dy = vy - uy
        dz = vz - uz
        longest = max(uu, vv, dx * dx + dy * dy + dz * dz)
        area2 = np.sqrt(ww)
        out_flatness[t] = area2 / longest if longest > 0.0 else 0.0
        if ww <= 0.0:
            out_center[t, 0] = pos[a, 0]
            out_center[t, 1] = pos[a, 1]
            out_center[t, 2] = pos[a, 2]
            out_r2[t] = np.inf
            out_normal[t, 0] = 0.0
            out_normal[t, 1] = 0.0
            out_normal[t, 2] = 0.0
            continue
        # circumcentre - a = (|u|^2 (v x w) + |v|^2 (w x u)) / (2 |w|^2)
        vwx = vy * wz - vz * wy
        vwy = vz * wx - vx * wz
        vwz = vx * wy - vy * wx
        wux = wy * uz - wz * uy
        wuy = wz * ux - wx * uz
        wuz = wx * uy - wy * ux
        s = 0.5 / ww
        ox = (uu * vwx + vv * wux) * s
        oy = (uu * vwy + vv * wuy) * s
        oz = (uu * vwz + vv * wuz) * s
        out_center[t, 0] = pos[a, 0] + ox
        out_center[t, 1] = pos[a, 1] + oy
        out_center[t, 2] = pos[a, 2] + oz
        out_r2[t] = ox * ox + oy * oy + oz * oz
        out_normal[t, 0] = wx / area2
        out_normal[t, 1] = wy / area2
        out_normal[t, 2] = wz / area2


@njit(cache=True)
def _opposite_vertex(pos, a, b, c, nx, ny, nz, x):
    """The corner of triangle abc (unit normal n) opposite the edge that point x lies beyond.

    x is projected onto the triangle's plane; the corner with the smallest barycentric is the one
    whose opposite edge separates x from the triangle (for x on the circumcircle, exactly one is < 0).
    """
    px = pos[x, 0] - pos[a, 0]
    py = pos[x, 1] - pos[a, 1]
    pz = pos[x, 2] - pos[a, 2]
    ux = pos[b, 0] - pos[a, 0]
    uy = pos[b, 1] - pos[a, 1]
    uz = pos[b, 2] - pos[a, 2]
    vx = pos[c, 0] - pos[a, 0]
    vy = pos[c, 1] - pos[a, 1]
    vz = pos[c, 2] - pos[a, 2]
    # signed double areas n . (u x p) etc. (projection onto the plane is implicit)
    lb = nx * (py * vz - pz * vy) + ny * (pz * vx - px * vz) + nz * (px * vy - py * vx)
    lc = nx * (uy * pz - uz * py) + ny * (uz * px - ux * pz) + nz * (ux * py - uy * px)
    total = nx * (uy * vz - uz * vy) + ny * (uz * vx - ux * vz) + nz * (ux * vy - uy * vx)
    la = total - lb - lc
    if la <= lb and la <= lc:
        return a
    if lb <= lc:
        return b
    return c


@njit(cache=True, error_model="numpy")
def empty_circle_kernel(pos, simplices, centers, r2, normals, near, tie_rel, out_empty, out_margin):
    """Whether each triangle's circumcircle (each edge's diametral ball) holds no other guide root.

    pos (G, 3) float64; simplices (T, 3) int64, triangles, or edges with -1 as third corner;
    centers (T, 3) float64 circumcentres (edge midpoints) and r2 (T,) float64 squared radii;
    normals (T, 3) float64 unit triangle normals (unused for edges); near (T, M) int64 the roots
    that may count (-1 pads).

    For a triangle a root x counts by its distance to the centre *in the triangle's plane*, d2, if
    it lies within sqrt(r2) of that plane (the circumcircle's cylinder: on a sphere or a plane this
    is exactly the Delaunay test, and on a bumpy scalp it does not favour roots that stand off the
    surface); for an edge, by its 3D distance (Gabriel test). A root strictly inside
    (d2 < r2 (1 - tie_rel)) fails the simplex. A root on the circle (within tie_rel) is a tie: an
    edge keeps it; a triangle fails iff the smallest index of its corners and x lies off the edge x
    is beyond (the symbolic perturbation that moves the lowest-index root inward: every cocircular
    polygon becomes a fan from its lowest-index root). Writes out_empty (T,) bool and out_margin (T,)
    float64, min (d2 / r2 - 1) over the listed roots that count (1.0 where none does).
    """
    for t in range(simplices.shape[0]):
        a = simplices[t, 0]
        b = simplices[t, 1]
        c = simplices[t, 2]
        empty = True
        margin = 1.0
        nx = normals[t, 0]
        ny = normals[t, 1]
        nz = normals[t, 2]
        # centre relative to corner a, so that the differences below cancel nothing large
        ox = centers[t, 0] - pos[a, 0]
        oy = centers[t, 1] - pos[a, 1]
        oz = centers[t, 2] - pos[a, 2]
        inner = r2[t] * (1.0 - tie_rel)
        outer = r2[t] * (1.0 + tie_rel)
        for m in range(near.shape[1]):
            x = near[t, m]
            if x < 0:
                break
            if x == a or x == b or x == c:
                continue
            dx = pos[x, 0] - pos[a, 0] - ox
            dy = pos[x, 1] - pos[a, 1] - oy
            dz = pos[x, 2] - pos[a, 2] - oz
            d2 = dx * dx + dy * dy + dz * dz
            if c >= 0:
                # in-plane distance, for roots within the cylinder's reach
                h = dx * nx + dy * ny + dz * nz
                if h * h > r2[t]:
                    continue
                d2 -= h * h
            margin = min(margin, d2 / r2[t] - 1.0)
            # strictly inside: not empty
            if d2 < inner:
                empty = False
                continue
            if d2 > outer or c < 0:
                continue
            # a tie on a triangle: keep the diagonal through the lowest index
            v = _opposite_vertex(pos, a, b, c, nx, ny, nz, x)
            lowest = min(min(a, b), min(c, x))
            if lowest == v or lowest == x:
                empty = False
        out_empty[t] = empty
        out_margin[t] = margin


@njit(cache=True)
def _folds(pos, tris, t, j, o):
    """Whether triangle t and triangle o, which share t's edge opposite corner j, lie on the same side."""
    # the corners off the shared edge (u, v), as offsets perpendicular to it
    u = tris[t, 1] if j == 0 else tris[t, 0]
    v = tris[t, 1] if j == 2 else tris[t, 2]
    w = tris[t, j]
    w_o = tris[o, 0] + tris[o, 1] + tris[o, 2] - u - v
    ex = pos[v, 0] - pos[u, 0]
    ey = pos[v, 1] - pos[u, 1]
    ez = pos[v, 2] - pos[u, 2]
    ee = ex * ex + ey * ey + ez * ez
    ax = pos[w, 0] - pos[u, 0]
    ay = pos[w, 1] - pos[u, 1]
    az = pos[w, 2] - pos[u, 2]
    bx = pos[w_o, 0] - pos[u, 0]
    by = pos[w_o, 1] - pos[u, 1]
    bz = pos[w_o, 2] - pos[u, 2]
    fa = (ax * ex + ay * ey + az * ez) / ee
    fb = (bx * ex + by * ey + bz * ez) / ee
    ax -= fa * ex
    ay -= fa * ey
    az -= fa * ez
    bx -= fb * ex
    by -= fb * ey
    bz -= fb * ez
    side = ax * bx + ay * by + az * bz
    return side > 0.0


@njit(cache=True, error_model="numpy")
def manifold_kernel(pos, tris, tri_edges, order, fill_order, num_edges, out_keep):
    """Greedy selection of non-overlapping triangles, best first, then hole filling.

    pos (G, 3) float64; tris (T, 3) int64; tri_edges (T, 3) int64 ids of the edges (b, c), (a, c),
    (a, b) opposite each corner; order (M,) int64 the empty-circle triangles, best first; fill_order
    (F,) int64 the others, best first. A triangle of ``order`` is kept unless one of its edges
    already carries two kept triangles, or one kept triangle that lies on the same side of the edge
    (the two would overlap: a fold). Then, in passes until none is added, a triangle of
    ``fill_order`` is kept under the same rules if at least two of its edges are border edges (one
    kept triangle each): it closes a hole the empty-circle test left where the roots are not on
    one smooth surface. Sequential (each decision depends on the earlier ones). Writes out_keep (T,).
    """
    first = np.full(num_edges, -1, dtype=np.int64)
    second = np.full(num_edges, -1, dtype=np.int64)
    out_keep[:] = False
    for phase in range(2):
        todo = order if phase == 0 else fill_order
        added = True
        while added:
            added = False
            for i in range(todo.shape[0]):
                t = todo[i]
                if out_keep[t]:
                    continue
                ok = True
                border = 0
                for j in range(3):
                    e = tri_edges[t, j]
                    if second[e] >= 0:
                        ok = False
                        break
                    if first[e] >= 0:
                        border += 1
                        if _folds(pos, tris, t, j, first[e]):
                            ok = False
                            break
                if not ok or (phase == 1 and border < 2):
                    continue
                out_keep[t] = True
                added = phase == 1
                for j in range(3):
                    e = tri_edges[t, j]
                    if first[e] < 0:
                        first[e] = t
                    else:
                        second[e] = t


@njit(cache=True)
def _nearest_guide(px, py, pz, pos, origin, cell, dims, cell_start, cell_items):
    """(index, squared distance) of the guide root nearest to p: shells of grid cells around p's cell.

    Stops once every cell not yet visited lies farther than the best root found (ties: lowest index).
    """
    inv = 1.0 / cell
    cx = min(max(int(np.floor((px - origin[0]) * inv)), 0), dims[0] - 1)
    cy = min(max(int(np.floor((py - origin[1]) * inv)), 0), dims[1] - 1)
    cz = min(max(int(np.floor((pz - origin[2]) * inv)), 0), dims[2] - 1)
    best = -1
    best_d2 = np.inf
    r = 0
    while True:
        # the shell of cells at Chebyshev distance r
        for ix in range(max(cx - r, 0), min(cx + r, dims[0] - 1) + 1):
            on_x = ix == cx - r or ix == cx + r
            for iy in range(max(cy - r, 0), min(cy + r, dims[1] - 1) + 1):
                on_xy = on_x or iy == cy - r or iy == cy + r
                for iz in range(max(cz - r, 0), min(cz + r, dims[2] - 1) + 1):
                    if not (on_xy or iz == cz - r or iz == cz + r):
                        continue
                    c = (ix * dims[1] + iy) * dims[2] + iz
                    for s in range(cell_start[c], cell_start[c + 1]):
                        g = cell_items[s]
                        dx = pos[g, 0] - px
                        dy = pos[g, 1] - py
                        dz = pos[g, 2] - pz
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < best_d2 or (d2 == best_d2 and g < best):
                            best_d2 = d2
                            best = g
        # distance from p to the cells beyond the visited block
        beyond = np.inf
        if cx - r > 0:
            beyond = min(beyond, px - (origin[0] + (cx - r) * cell))
        if cx + r < dims[0] - 1:
            beyond = min(beyond, origin[0] + (cx + r + 1) * cell - px)
        if cy - r > 0:
            beyond = min(beyond, py - (origin[1] + (cy - r) * cell))
        if cy + r < dims[1] - 1:
            beyond = min(beyond, origin[1] + (cy + r + 1) * cell - py)
        if cz - r > 0:
            beyond = min(beyond, pz - (origin[2] + (cz - r) * cell))
        if cz + r < dims[2] - 1:
            beyond = min(beyond, origin[2] + (cz + r + 1) * cell - pz)
        if beyond == np.inf or (best >= 0 and best_d2 < beyond * beyond):
            return best, best_d2
        r += 1


@njit(cache=True, nogil=True, error_model="numpy")
def _multistrand_kernel_part(
    start,
    stop,
    worker,
    points,
    normals,
    pos,
    origin,
    cell,
    dims,
    cell_start,
    cell_items,
    tris,
    tri_balls,
    cand_tri_offsets,
    cand_tri_ids,
    edges,
    cand_edge_offsets,
    cand_edge_ids,
    snap2,
    guides,
    near_rel,
    bary_eps,
    out_idx,
    out_w,
):
    """Serial part of :func:`multistrand_kernel`: its items (q) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for q in range(start, stop):
        px = points[q, 0]
        py = points[q, 1]
        pz = points[q, 2]
        nx = normals[q, 0]
        ny = normals[q, 1]
        nz = normals[q, 2]
        g0, d2 = _nearest_guide(px, py, pz, pos, origin, cell, dims, cell_start, cell_items)
        # snap: a child at a guide root takes that guide alone
        if d2 <= snap2[g0]:
            out_idx[q, 0] = guides[g0]
            out_idx[q, 1] = guides[g0]
            out_idx[q, 2] = guides[g0]
            out_w[q, 0] = 1.0
            out_w[q, 1] = 0.0
            out_w[q, 2] = 0.0
            continue

        reach = np.sqrt(d2)
        # containing triangle: projected barycentrics n.(b x c), n.(c x a), n.(a x b) about the child;
        # candidates come by increasing circumradius (then id): the first that contains the child wins
        best_t = -1
        w0 = 1.0
        w1 = 0.0
        w2 = 0.0
        for s in range(cand_tri_offsets[g0], cand_tri_offsets[g0 + 1]):
            t = cand_tri_ids[s]
            # quick reject: the projected triangle lies in the projected diametral ball
            ox = px - tri_balls[t, 0]
            oy = py - tri_balls[t, 1]
            oz = pz - tri_balls[t, 2]
            h = ox * nx + oy * ny + oz * nz
            if ox * ox + oy * oy + oz * oz - h * h > tri_balls[t, 3]:
                continue
            a = tris[t, 0]
            b = tris[t, 1]
            c = tris[t, 2]
            ax = pos[a, 0] - px
            ay = pos[a, 1] - py
            az = pos[a, 2] - pz
            bx = pos[b, 0] - px
            by = pos[b, 1] - py
            bz = pos[b, 2] - pz
            cx = pos[c, 0] - px
            cy = pos[c, 1] - py
            cz = pos[c, 2] - pz
            la = nx * (by * cz - bz * cy) + ny * (bz * cx - bx * cz) + nz * (bx * cy - by * cx)
            lb = nx * (cy * az - cz * ay) + ny * (cz * ax - cx * az) + nz * (cx * ay - cy * ax)
            lc = nx * (ay * bz - az * by) + ny * (az * bx - ax * bz) + nz * (ax * by - ay * bx)
            den = la + lb + lc
            if den < 0.0:
                la = -la
                lb = -lb
                lc = -lc
                den = -den
            if den <= 0.0:
                continue
            slack = -bary_eps * den
            if la >= slack and lb >= slack and lc >= slack:
                # the point below / above the child must be near it: not a layer across the head
                h = (la * (ax * nx + ay * ny + az * nz) + lb * (bx * nx + by * ny + bz * nz)) / den
                h += lc * (cx * nx + cy * ny + cz * nz) / den
                if abs(h) > reach + near_rel * np.sqrt(tri_balls[t, 3]):
                    continue
                best_t = t
                w0 = la / den
                w1 = lb / den
                w2 = lc / den
                break
        if best_t >= 0:
            i0 = tris[best_t, 0]
            i1 = tris[best_t, 1]
            i2 = tris[best_t, 2]
        else:
            # outside every triangle: closest point, in the tangent-plane projection, on the edges
            best_e = -1
            best_d2 = np.inf
            best_f = 0.0
            for s in range(cand_edge_offsets[g0], cand_edge_offsets[g0 + 1]):
                e = cand_edge_ids[s]
                a = edges[e, 0]
                b = edges[e, 1]
                # ends relative to the child, projected onto its tangent plane
                ax = pos[a, 0] - px
                ay = pos[a, 1] - py
                az = pos[a, 2] - pz
                ha = ax * nx + ay * ny + az * nz
                bx = pos[b, 0] - px
                by = pos[b, 1] - py
                bz = pos[b, 2] - pz
                hb = bx * nx + by * ny + bz * nz
                ex = bx - ax
                ey = by - ay
                ez = bz - az
                length2 = ex * ex + ey * ey + ez * ez
                ax -= ha * nx
                ay -= ha * ny
                az -= ha * nz
                ex -= (hb - ha) * nx
                ey -= (hb - ha) * ny
                ez -= (hb - ha) * nz
                ee = ex * ex + ey * ey + ez * ez
                # parameter of the closest point to the child (the origin), clamped to the edge
                f = 0.0
                if ee > 0.0:
                    f = min(max(-(ax * ex + ay * ey + az * ez) / ee, 0.0), 1.0)
                x = ax + f * ex
                y = ay + f * ey
                z = az + f * ez
                e2 = x * x + y * y + z * z
                # the clamped point must be near the child: not an edge across the head
                h = abs(ha + f * (hb - ha))
                if h > reach + near_rel * np.sqrt(length2):
                    continue
                if e2 < best_d2 or (e2 == best_d2 and e < best_e):
                    best_d2 = e2
                    best_e = e
                    best_f = f
            if best_e >= 0:
                i0 = edges[best_e, 0]
                i1 = edges[best_e, 1]
                i2 = i0
                w0 = 1.0 - best_f
                w1 = best_f
                w2 = 0.0
            else:
                # a lone guide
                i0 = g0
                i1 = g0
                i2 = g0
                w0 = 1.0
                w1 = 0.0
                w2 = 0.0
        # clean: weights below the slack are 0, the rest renormalized
        if w0 < bary_eps:
            w0 = 0.0
        if w1 < bary_eps:
            w1 = 0.0
        if w2 < bary_eps:
            w2 = 0.0
        total = w0 + w1 + w2
        w0 /= total
        w1 /= total
        w2 /= total
        out_idx[q, 0] = guides[i0]
        out_idx[q, 1] = guides[i1]
        out_idx[q, 2] = guides[i2]
        # float32, the largest as 1 minus the others
        f0 = np.float32(w0)
        f1 = np.float32(w1)
        f2 = np.float32(w2)
        one = np.float32(1.0)
        if w0 >= w1 and w0 >= w2:
            f0 = one - (f1 + f2)
        elif w1 >= w2:
            f1 = one - (f0 + f2)
        else:
            f2 = one - (f0 + f1)
        out_w[q, 0] = f0
        out_w[q, 1] = f1
        out_w[q, 2] = f2


def multistrand_kernel(
    points,
    normals,
    pos,
    origin,
    cell,
    dims,
    cell_start,
    cell_items,
    tris,
    tri_balls,
    cand_tri_offsets,
    cand_tri_ids,
    edges,
    cand_edge_offsets,
    cand_edge_ids,
    snap2,
    guides,
    near_rel,
    bary_eps,
    out_idx,
    out_w,
):
    """Three guides and barycentric weights per child.

    points (N, 3) float64 child roots; normals (N, 3) float64 unit scalp normals. pos (G, 3) float64
    guide roots, binned in a grid of cubes of side ``cell`` from ``origin`` (3,), ``dims`` (3,) int64
    cells, cell_start (C + 1,) int64 / cell_items the roots in each cell (x-major). The guide mesh:
    tris (T, 3) int64, tri_balls (T, 4) float64 circumcentres and squared circumradii (slightly
    enlarged), edges (E, 2) int64. cand_tri_offsets (G + 1,) / cand_tri_ids and cand_edge_offsets
    (G + 1,) / cand_edge_ids: the triangles (by increasing circumradius, then id) and edges (by id)
    a child tries, by its nearest guide. snap2 (G,) float64: a child within sqrt(snap2[g]) of its
    nearest guide g takes it alone. guides (G,) int64: the index each root is written as. near_rel:
    the point a triangle (edge) gives the child lies, along the child's normal, no farther from it
    than its nearest guide plus near_rel times the circumradius (edge length), else the triangle
    (edge) is on another layer of the scalp (the far side of the head) and skipped. bary_eps:
    containment slack (relative to the projected area); weights below it become 0.

    Writes out_idx (N, 3) int32 and out_w (N, 3) float32: weights computed in float64, >= 0, the
    largest written as 1 minus the other two in float32 so that they sum to 1 there too; unused
    slots repeat a guide with weight 0.
    """
    parallel_range(
        _multistrand_kernel_part,
        points.shape[0],
        points,
        normals,
        pos,
        origin,
        cell,
        dims,
        cell_start,
        cell_items,
        tris,
        tri_balls,
        cand_tri_offsets,
        cand_tri_ids,
        edges,
        cand_edge_offsets,
        cand_edge_ids,
        snap2,
        guides,
        near_rel,
        bary_eps,
        out_idx,
        out_w,
        grain=64,
    )
