"""Spatial queries on a scalp: exact closest point on the surface.

Candidate triangles come from scipy's cKDTree (a triangle can hold a point within distance d
of q only if its centroid lies within d + r_t of q, r_t its bounding radius about the
centroid, and d is bounded above by the distance to the nearest mesh vertex); the exact
point-triangle distance over the candidates runs in :mod:`hairtool.kernels.closest`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from hairtool.curves import Scalp
from hairtool.kernels.closest import closest_points_kernel


@dataclass(frozen=True)
class SurfacePoints:
    """Closest surface points of Q queries.

    Attributes:
        face: (Q,) int64 triangle index.
        bary: (Q, 3) float64 barycentric coordinates on that triangle.
        points: (Q, 3) float64 the closest points.
        distance: (Q,) float64 unsigned distance.
        signed_distance: (Q,) float64, negative behind the surface (against the shading normal).
        normals: (Q, 3) float64 interpolated unit normals there.
    """

    face: np.ndarray
    bary: np.ndarray
    points: np.ndarray
    distance: np.ndarray
    signed_distance: np.ndarray
    normals: np.ndarray


class ScalpLocator:
    """Closest-point queries against one scalp; build once, query many times.

    Triangles are split into classes by bounding radius (powers of two of the median), each
    with its own centroid tree, so that one huge triangle does not widen every search.
    """

    def __init__(self, scalp: Scalp) -> None:
        self.scalp = scalp
        self.corners = scalp.corners.astype(np.float64)
        centroids = self.corners.mean(axis=1)
        radius = np.linalg.norm(self.corners - centroids[:, None], axis=2).max(axis=1)
        typical = float(np.median(radius)) if len(radius) else 0.0
        level = np.zeros(len(radius), dtype=np.int64)
        if typical > 0:
            level = np.ceil(np.log2(np.maximum(radius / typical, 1.0))).astype(np.int64)
        self.classes = []  # (faces, radius_max, centroid tree)
        for lv in np.unique(level):
            faces = np.flatnonzero(level == lv)
            self.classes.append((faces, float(radius[faces].max()), cKDTree(centroids[faces])))
        self.all_faces = np.arange(len(radius), dtype=np.int64)
        self.centroid_tree = cKDTree(centroids)

    def query(self, points: np.ndarray) -> SurfacePoints:
        """Closest surface point of each row of ``points`` (Q, 3)."""
        q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        # Upper bound on each distance: the exact distance to the 8 nearest centroids' triangles.
        k0 = min(8, len(self.all_faces))
        _, idx = self.centroid_tree.query(q, k=k0, workers=-1)
        offsets = np.arange(len(q) + 1, dtype=np.int64) * k0
        face, bary, dist2 = self._exact(q, offsets, idx.reshape(-1))
        upper = np.sqrt(dist2)
        for class_faces, radius_max, tree in self.classes:
            radius = upper + radius_max + 1e-12
            n = len(class_faces)
            # Candidates: the k nearest centroids, k grown for the rows whose k-th neighbour
            # is still inside their search radius (so no triangle within reach is missed).
            todo = np.arange(len(q))
            k = min(16, n)
            while len(todo):
                d, idx = tree.query(q[todo], k=k, workers=-1)
                d, idx = d.reshape(len(todo), -1), idx.reshape(len(todo), -1)
                done = (d[:, -1] > radius[todo]) | (k >= n)
                rows = todo[done]
                offsets = np.arange(len(rows) + 1, dtype=np.int64) * k
                f, b, d2 = self._exact(q[rows], offsets, class_faces[idx[done]].reshape(-1))
                better = d2 < dist2[rows]
                face[rows[better]], bary[rows[better]], dist2[rows[better]] = f[better], b[better], d2[better]
                todo = todo[~done]
                k = min(4 * k, n)
        return self._result(q, face, bary, dist2)

    def _exact(self, q, offsets, faces):
        face = np.empty(len(q), dtype=np.int64)
        bary = np.empty((len(q), 3), dtype=np.float64)
        dist2 = np.empty(len(q), dtype=np.float64)
        closest_points_kernel(
            q, self.corners, offsets, np.ascontiguousarray(faces, dtype=np.int64), face, bary, dist2
        )
        return face, bary, dist2

    def _result(self, q, face, bary, dist2) -> SurfacePoints:
        c = self.corners[face]
        pts = np.einsum("qk,qkd->qd", bary, c)
        n = np.einsum("qk,qkd->qd", bary, self.scalp.normals[face].astype(np.float64))
        length = np.linalg.norm(n, axis=1, keepdims=True)
        geometric = self.scalp.face_normals[face]
        n = np.where(length > 1e-12, n / np.maximum(length, 1e-300), geometric)
        dist = np.sqrt(dist2)
        side = np.einsum("qd,qd->q", q - pts, n)
        return SurfacePoints(face, bary, pts, dist, np.where(side < 0, -dist, dist), n)
