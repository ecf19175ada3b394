"""Closest point on the scalp: numba kernel against a brute-force numpy twin."""

from __future__ import annotations

import numpy as np
import pytest

from hairtool.curves import Scalp
from hairtool.spatial import ScalpLocator


def closest_on_triangle_twin(p, a, b, c):
    """Plain numpy twin: the minimum over the face (if the projection is inside) and the 3 edges."""
    n = np.cross(b - a, c - a)
    nn = n @ n
    candidates = []
    if nn > 0:
        q = p - ((p - a) @ n) / nn * n
        # barycentric of q
        v0, v1, v2 = b - a, c - a, q - a
        d00, d01, d11, d20, d21 = v0 @ v0, v0 @ v1, v1 @ v1, v2 @ v0, v2 @ v1
        den = d00 * d11 - d01 * d01
        if den > 0:
            v = (d11 * d20 - d01 * d21) / den
            w = (d00 * d21 - d01 * d20) / den
            if v >= 0 and w >= 0 and v + w <= 1:
                candidates.append(q)
    for s, e in ((a, b), (b, c), (c, a)):
        d = e - s
        t = 0.0 if d @ d == 0 else np.clip((p - s) @ d / (d @ d), 0, 1)
        candidates.append(s + t * d)
    dist = [np.linalg.norm(p - x) for x in candidates]
    return min(dist)


def _scalp(vertices, triangles):
    v = np.asarray(vertices, np.float32)
    t = np.asarray(triangles, np.int32)
    n = np.zeros((len(t), 3, 3), np.float32)
    n[..., 1] = 1
    return Scalp(v, t, None, n, np.arange(len(t), dtype=np.int32), np.zeros(len(t), np.int32), ("/s",))


@pytest.mark.parametrize("seed", range(4))
def test_closest_point_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    # a bumpy grid with some huge and some degenerate triangles
    g = 12
    x, z = np.meshgrid(np.linspace(-1, 1, g), np.linspace(-1, 1, g))
    y = 0.2 * np.sin(3 * x) * np.cos(2 * z) + rng.normal(0, 0.02, x.shape)
    verts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    tris = []
    for i in range(g - 1):
        for j in range(g - 1):
            a, b, c, d = i * g + j, i * g + j + 1, (i + 1) * g + j, (i + 1) * g + j + 1
            tris += [(a, c, b), (b, c, d)]
    verts = np.vstack([verts, [[5, 3, 5], [-5, 3, 5], [0, 3, -5]]])
    n = len(verts)
    tris += [(n - 3, n - 2, n - 1), (0, 0, 1), (2, 2, 2)]  # a huge one, and two degenerate ones
    scalp = _scalp(verts, tris)
    queries = rng.uniform(-2, 2, (200, 3))
    queries[:5] = verts[:5]  # exactly on vertices
    hit = ScalpLocator(scalp).query(queries)
    corners = scalp.corners.astype(np.float64)
    for q, d in zip(queries, hit.distance):
        want = min(closest_on_triangle_twin(q, *corners[f]) for f in range(len(corners)))
        assert d == pytest.approx(want, abs=1e-9)
    # reported point lies on the reported triangle at the reported distance
    pts = np.einsum("qk,qkd->qd", hit.bary, corners[hit.face])
    np.testing.assert_allclose(np.linalg.norm(pts - queries, axis=1), hit.distance, atol=1e-12)
    assert (hit.bary >= -1e-12).all() and np.allclose(hit.bary.sum(1), 1)


def test_signed_distance_sign_follows_normals():
    scalp = _scalp([(-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)], [(0, 1, 2), (0, 2, 3)])
    hit = ScalpLocator(scalp).query(np.array([[0.2, 0.5, 0.1], [0.2, -0.5, 0.1]]))
    np.testing.assert_allclose(hit.signed_distance, [0.5, -0.5])
