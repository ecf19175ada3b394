"""Closest point on a set of triangles (numba kernel, parallel over query points)."""

from __future__ import annotations

import numba as nb
import numpy as np

from hairtool.kernels.threads import parallel_range


@nb.njit(cache=True)
def _closest_on_triangle(px, py, pz, a, b, c):
    """Closest point to p on triangle abc as barycentric (u, v, w) (Ericson, RTCD 5.1.5).

    Degenerate triangles fall through to an edge or vertex region, never dividing by zero.
    """
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = px - a[0], py - a[1], pz - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    # vertex region a
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - b[0], py - b[1], pz - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    # vertex region b
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    # edge region ab
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        den = d1 - d3
        v = d1 / den if den > 0.0 else 0.0
        return 1.0 - v, v, 0.0
    cpx, cpy, cpz = px - c[0], py - c[1], pz - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    # vertex region c
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    # edge region ac
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        den = d2 - d6
        w = d2 / den if den > 0.0 else 0.0
        return 1.0 - w, 0.0, w
    # edge region bc
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        den = (d4 - d3) + (d5 - d6)
        w = (d4 - d3) / den if den > 0.0 else 0.0
        return 0.0, 1.0 - w, w
    # face region
    den = va + vb + vc
    if den <= 0.0:  # degenerate triangle seen as a face: take vertex a
        return 1.0, 0.0, 0.0
    v = vb / den
    w = vc / den
    return 1.0 - v - w, v, w


@nb.njit(cache=True, nogil=True)
def _closest_points_kernel_part(
    start, stop, worker, queries, corners, cand_offsets, cand_faces, out_face, out_bary, out_dist2
):
    """Serial part of :func:`closest_points_kernel`: its items (q) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for q in range(start, stop):
        px, py, pz = queries[q, 0], queries[q, 1], queries[q, 2]
        best = np.inf
        best_f = -1
        bu = 1.0
        bv = 0.0
        bw = 0.0
        for k in range(cand_offsets[q], cand_offsets[q + 1]):
            f = cand_faces[k]
            a = corners[f, 0]
            b = corners[f, 1]
            c = corners[f, 2]
            u, v, w = _closest_on_triangle(px, py, pz, a, b, c)
            # distance to the candidate point
            x = u * a[0] + v * b[0] + w * c[0] - px
            y = u * a[1] + v * b[1] + w * c[1] - py
            z = u * a[2] + v * b[2] + w * c[2] - pz
            d2 = x * x + y * y + z * z
            if d2 < best:
                best = d2
                best_f = f
                bu, bv, bw = u, v, w
        out_face[q] = best_f
        out_bary[q, 0] = bu
        out_bary[q, 1] = bv
        out_bary[q, 2] = bw
        out_dist2[q] = best


def closest_points_kernel(queries, corners, cand_offsets, cand_faces, out_face, out_bary, out_dist2):
    """For each query, the closest point over its candidate triangles.

    queries (Q,3) float64; corners (F,3,3) float64; cand_offsets (Q+1,) int64 and cand_faces
    (K,) int64 list each query's candidates. Writes out_face (Q,) int64 (-1: no candidate),
    out_bary (Q,3) float64, out_dist2 (Q,) float64. Parallel over queries: each writes its row.
    """
    parallel_range(
        _closest_points_kernel_part,
        queries.shape[0],
        queries,
        corners,
        cand_offsets,
        cand_faces,
        out_face,
        out_bary,
        out_dist2,
        grain=64,
    )
