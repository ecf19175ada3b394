"""Bounding-volume hierarchy of the mesh colliders (issue 21): built once, refit per frame interval.

A mesh collider's closest-triangle query (:func:`hairtool.kernels.sim.mesh_bvh_distance`) walks a
binary tree of axis-aligned boxes instead of every triangle. The tree's *topology* is built once from
the triangles' centroids at the first frame (:func:`bvh_build`, a median split along the longest axis,
cut at a multiple of the leaf size so every leaf but one is full); its *boxes* are computed per frame
interval (f - 1, f) (:func:`bvh_refit_part`, parallel over intervals): a leaf's box bounds its
triangles' vertices at both frames, so it bounds every blend ``(1 - s) x_{f-1} + s x_f`` the solver's
substeps make, and a node's box is the union of its children's. The boxes are float32, rounded outward
(one float32 step beyond the float64 bound), so they stay conservative.

Layout (every array contiguous, nodes of all mesh colliders concatenated):

- ``bvh_tris (T,) int64``: global triangle indices (rows of ``mesh_tris``) in leaf order;
- ``bvh_node (N, 3) int64``: ``[right, first, count]``: a leaf has ``count >= 1`` and holds
  ``bvh_tris[first:first + count]``; an internal node has ``count == 0``, its left child is the next
  node and its right child ``right`` (depth-first preorder: a node's children come after it);
- ``bvh_box (F - 1, N, 6) float32``: per interval ``[lo x, lo y, lo z, hi x, hi y, hi z]`` metres.

Memory: N is about T / 2 (leaves of 4), so 24 bytes per node per interval: 17k triangles over 240
frames take about 50 MB of boxes, the topology 0.3 MB.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hairtool.kernels.threads import parallel_range

#: Triangles per leaf (at most).
LEAF = 4
#: Rows of the traversal stack per worker: a median-split tree of T triangles is ceil(log2(T / LEAF))
#: deep, and the stack holds at most one node per level.
DEPTH = 64


@njit(cache=True, nogil=True)
def bvh_build(centroid, leaf):
    """Topology of a BVH over T >= 1 triangles from their centroids (T, 3) float64: (order (T,) int64,
    the local triangle indices in leaf order; node (N, 3) int64 as ``bvh_node``, with ``first`` into
    ``order``). Deterministic: stable sorts, the same split for the same input."""
    T = centroid.shape[0]
    order = np.arange(T)
    node = np.zeros((max(1, 2 * T), 3), np.int64)
    # pending subtrees (start, end, parent whose right child it is, or -1)
    tasks = np.empty((2 * DEPTH + 2, 3), np.int64)
    tasks[0, 0], tasks[0, 1], tasks[0, 2] = 0, T, -1
    nt = 1
    nn = 0
    while nt > 0:
        nt -= 1
        a, b, parent = tasks[nt, 0], tasks[nt, 1], tasks[nt, 2]
        i = nn
        nn += 1
        if parent >= 0:
            node[parent, 0] = i
        if b - a <= leaf:
            node[i, 0], node[i, 1], node[i, 2] = -1, a, b - a
            continue
        # the longest axis of the centroids' bounds
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for j in range(a, b):
            for c in range(3):
                v = centroid[order[j], c]
                lo[c] = min(lo[c], v)
                hi[c] = max(hi[c], v)
        axis = 0
        if hi[1] - lo[1] > hi[axis] - lo[axis]:
            axis = 1
        if hi[2] - lo[2] > hi[axis] - lo[axis]:
            axis = 2
        # sort the range along it (stable), cut at half its leaves
        keys = np.empty(b - a)
        for j in range(a, b):
            keys[j - a] = centroid[order[j], axis]
        srt = np.argsort(keys, kind="mergesort")
        part = order[a:b].copy()
        for j in range(b - a):
            order[a + j] = part[srt[j]]
        blocks = (b - a + leaf - 1) // leaf
        mid = a + ((blocks + 1) // 2) * leaf
        node[i, 0], node[i, 1], node[i, 2] = -1, a, 0
        # the right subtree waits; the left one is the next node
        tasks[nt, 0], tasks[nt, 1], tasks[nt, 2] = mid, b, i
        nt += 1
        tasks[nt, 0], tasks[nt, 1], tasks[nt, 2] = a, mid, -1
        nt += 1
    return order, node[:nn].copy()


@njit(cache=True, nogil=True, inline="always")
def _down(v):
    """The float32 just below float64 v (a conservative lower bound)."""
    return np.nextafter(np.float32(v), np.float32(-np.inf))


@njit(cache=True, nogil=True, inline="always")
def _up(v):
    return np.nextafter(np.float32(v), np.float32(np.inf))


@njit(cache=True, nogil=True)
def bvh_refit_part(start, stop, worker, mesh_pts, mesh_tris, bvh_tris, bvh_node, out_box):
    """Intervals ``start:stop`` of :func:`bvh_refit`: out_box[i] = every node's box over frames i and
    i + 1, children before parents (reverse preorder)."""
    N = bvh_node.shape[0]
    for i in range(start, stop):
        for n in range(N - 1, -1, -1):
            cnt = bvh_node[n, 2]
            if cnt > 0:
                # leaf: its triangles' vertices at both frames
                lx, ly, lz = np.inf, np.inf, np.inf
                hx, hy, hz = -np.inf, -np.inf, -np.inf
                first = bvh_node[n, 1]
                for j in range(first, first + cnt):
                    t = bvh_tris[j]
                    for c in range(3):
                        v = mesh_tris[t, c]
                        for f in range(i, i + 2):
                            x, y, z = mesh_pts[f, v, 0], mesh_pts[f, v, 1], mesh_pts[f, v, 2]
                            lx, ly, lz = min(lx, x), min(ly, y), min(lz, z)
                            hx, hy, hz = max(hx, x), max(hy, y), max(hz, z)
                out_box[i, n, 0], out_box[i, n, 1], out_box[i, n, 2] = _down(lx), _down(ly), _down(lz)
                out_box[i, n, 3], out_box[i, n, 4], out_box[i, n, 5] = _up(hx), _up(hy), _up(hz)
            else:
                # internal: the union of its children (already exact float32 bounds)
                lc = n + 1
                rc = bvh_node[n, 0]
                for c in range(3):
                    out_box[i, n, c] = min(out_box[i, lc, c], out_box[i, rc, c])
                    out_box[i, n, 3 + c] = max(out_box[i, lc, 3 + c], out_box[i, rc, 3 + c])


def bvh_refit(mesh_pts, mesh_tris, bvh_tris, bvh_node, out_box):
    """out_box (F - 1, N, 6) float32 = the boxes of every node per frame interval (parallel over the
    intervals): mesh_pts (F, V, 3) float64, mesh_tris (T, 3) int64, bvh_tris (T',) int64, bvh_node
    (N, 3) int64 (module docstring)."""
    if bvh_node.shape[0] == 0:
        return
    parallel_range(bvh_refit_part, out_box.shape[0], mesh_pts, mesh_tris, bvh_tris, bvh_node, out_box)
