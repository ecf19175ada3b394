"""Mesh colliders through their tree (issue 21): ``hairtool/kernels/sim_mesh.py`` (build, refit) and
:func:`hairtool.kernels.sim.mesh_bvh_distance`, against the brute-force
:func:`hairtool.kernels.sim.mesh_distance` (every triangle) and the numpy twin of
``tests/test_sim_solver.py`` (the nearest point over all triangles, the sign by a ray's crossings).

Tolerances: the tree's query visits a subset of the triangles with the same per-triangle arithmetic,
so its distance equals the brute force's to 1e-12 relative (in fact bit for bit but for ties); a
different triangle is accepted only where it is a tie (its distance within the 1e-9 tie tolerance
of the brute force's), and then the sign must still agree. The boxes are float32 rounded outward: they
hold the float64 bounds and exceed them by at most two float32 steps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from hairtool import sim as hs
from hairtool.kernels import sim as ks
from hairtool.kernels import sim_mesh as km
from hairtool.sim import Collider, Effects, Material, pack_colliders, pack_mesh_bvh
from tests.test_sim_solver import G, box_mesh, line, run, twin_closest_on_triangle, twin_mesh_distance

STACK = np.zeros((1, km.DEPTH), np.int64)


# ---------------------------------------------------------------------------------------------------
# meshes and points
# ---------------------------------------------------------------------------------------------------


def icosphere(subdivisions=3, radius=1.0, centre=(0.0, 0.0, 0.0)):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, float) + np.asarray(centre, float), np.asarray(m.faces, np.int64)


def cube_mesh(subdivisions=2, half=(1.0, 0.7, 0.5), centre=(0.1, 0.2, -0.1)):
    """A box of coplanar triangles (many exact ties), subdivided ``subdivisions`` times."""
    pts, tris = box_mesh(centre, half)
    for _ in range(subdivisions):
        pts, tris = trimesh.remesh.subdivide(pts, tris)
    return np.asarray(pts, float), np.asarray(tris, np.int64)


def deforming(pts, frames, seed=0):
    """(F, V, 3): the mesh turning, moving and wobbling (a smooth per-vertex deformation) per frame."""
    rng = np.random.default_rng(seed)
    out = np.empty((frames, *pts.shape))
    c = pts.mean(axis=0)
    for f in range(frames):
        a = 0.3 * f
        rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
        wobble = 1.0 + 0.08 * f * np.sin(3.0 * pts[:, [1]] + f) + 0.01 * rng.normal(size=(len(pts), 1))
        out[f] = ((pts - c) * wobble) @ rot.T + c + np.array([0.2, -0.1, 0.05]) * f
    return out


def tree(mesh_pts, tris, ranges=None):
    """The tree of every range of ``tris`` (one mesh collider each), built whatever its size."""
    ranges = np.array([[0, len(tris)]]) if ranges is None else np.asarray(ranges)
    kinds = np.full(len(ranges), ks.MESH)
    return pack_mesh_bvh(kinds, ranges, np.ascontiguousarray(mesh_pts), tris, brute_force_triangles=0)


def sample_points(pts, tris, rng, n=400):
    """Points near the surface (both sides, 1e-7 .. 1e-1 of the size), exactly on it (faces, edges,
    vertices), far outside, deep inside, and anywhere in the bounding box."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    size = float(np.linalg.norm(hi - lo))
    centre = 0.5 * (lo + hi)
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    nrm = np.cross(b - a, c - a)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    t = rng.integers(0, len(tris), n)
    w = rng.dirichlet([1.0, 1.0, 1.0], n)
    on = w[:, [0]] * a[t] + w[:, [1]] * b[t] + w[:, [2]] * c[t]
    off = size * 10.0 ** rng.uniform(-7, -1, (n, 1)) * rng.choice([-1.0, 1.0], (n, 1))
    near = on + off * nrm[t]
    edge_w = rng.uniform(size=(n, 1))
    edges = edge_w * a[t] + (1 - edge_w) * b[t]
    vertices = pts[tris[rng.integers(0, len(tris), n // 4), rng.integers(0, 3, n // 4)]]
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    far = centre + direction * size * rng.uniform(0.6, 20.0, (n, 1))
    deep = centre + direction * size * rng.uniform(0.0, 0.15, (n, 1))
    anywhere = rng.uniform(lo - 0.1 * size, hi + 0.1 * size, (n, 3))
    return {
        "near": near,
        "on faces": on,
        "on edges": edges,
        "on vertices": vertices,
        "far": far,
        "deep inside": deep,
        "anywhere": anywhere,
    }


def blended(mesh_pts, f0, s):
    return (1.0 - s) * mesh_pts[f0] + s * mesh_pts[min(f0 + 1, len(mesh_pts) - 1)]


def assert_same(got, want, p, pts_s, tris, where):
    """The tree's result ``got`` against the brute force's ``want`` (module docstring)."""
    assert got[0] == pytest.approx(want[0], rel=1e-12, abs=1e-300), (where, p, got, want)
    assert (got[0] >= 0.0) == (want[0] >= 0.0), (where, p, got, want)
    if got[4] == want[4]:
        assert got == want, (where, p, got, want)
        return
    # a tie: the two triangles are as close to p (the tie tolerance), both on the same side
    dg = np.linalg.norm(p - twin_closest_on_triangle(p, *pts_s[tris[got[4]]]))
    dw = np.linalg.norm(p - twin_closest_on_triangle(p, *pts_s[tris[want[4]]]))
    assert dg == pytest.approx(dw, rel=1e-8, abs=1e-14), (where, p, got, want)


def compare(mesh_pts, tris, rng, n=400, frames=None, fractions=(0.0, 0.37, 1.0)):
    """Tree against brute force at every interval and blend of ``mesh_pts`` (F, V, 3); returns how many
    results were bit-identical and how many were compared."""
    col_bvh, bvh_tris, bvh_node, bvh_box = tree(mesh_pts, tris)
    F = mesh_pts.shape[0]
    same = total = 0
    for f0 in range(F - 1) if frames is None else frames:
        for s in fractions:
            pts_s = blended(mesh_pts, f0, s)
            for where, points in sample_points(pts_s, tris, rng, n).items():
                for p in points:
                    want = ks.mesh_distance(mesh_pts, tris, 0, len(tris), f0, f0 + 1, s, *p)
                    got = ks.mesh_bvh_distance(
                        mesh_pts, tris, bvh_tris, bvh_node, bvh_box, col_bvh[0], f0, f0 + 1, s, *p, STACK, 0
                    )
                    assert_same(got, want, p, pts_s, tris, where)
                    same += got == want
                    total += 1
    return same, total


# ---------------------------------------------------------------------------------------------------
# the tree: topology and boxes against numpy
# ---------------------------------------------------------------------------------------------------


def twin_subtree_triangles(bvh_tris, bvh_node, n):
    if bvh_node[n, 2] > 0:
        return list(bvh_tris[bvh_node[n, 1] : bvh_node[n, 1] + bvh_node[n, 2]])
    return twin_subtree_triangles(bvh_tris, bvh_node, n + 1) + twin_subtree_triangles(
        bvh_tris, bvh_node, bvh_node[n, 0]
    )


@pytest.mark.parametrize("mesh", ["icosphere", "cube", "coincident"])
def test_tree_topology_and_boxes_twin(mesh):
    """Every triangle in exactly one leaf of at most LEAF triangles, children after their parent
    (preorder), the depth of a median split, and every node's box per interval the bounds of its
    triangles' vertices at both frames (numpy), rounded outward to float32."""
    if mesh == "icosphere":
        pts, tris = icosphere(3)
    elif mesh == "cube":
        pts, tris = cube_mesh(2)
    else:
        # 40 copies of one triangle (every centroid equal) and 3 of one point
        pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 0.5]])
        tris = np.array([[0, 1, 2]] * 40 + [[3, 3, 3]] * 3, np.int64)
    mesh_pts = deforming(pts, 3, seed=2)
    col_bvh, bvh_tris, bvh_node, bvh_box = tree(mesh_pts, tris)
    N = len(bvh_node)
    assert col_bvh[0] == 0 and bvh_box.shape == (2, N, 6) and bvh_box.dtype == np.float32
    leaves = bvh_node[:, 2] > 0
    assert np.all(bvh_node[leaves, 2] <= km.LEAF)
    assert sorted(bvh_tris.tolist()) == list(range(len(tris)))
    covered = np.concatenate([bvh_tris[a : a + c] for _, a, c in bvh_node[leaves]])
    assert sorted(covered.tolist()) == list(range(len(tris)))
    internal = np.flatnonzero(~leaves)
    assert np.all(bvh_node[internal, 0] > internal + 1) and np.all(bvh_node[internal, 0] < N)
    # depth: ceil(log2(leaves)) + 1 levels
    depth = np.zeros(N, np.int64)
    for n in internal:
        depth[n + 1] = depth[bvh_node[n, 0]] = depth[n] + 1
    assert depth.max() <= math.ceil(math.log2(max(1, leaves.sum()))) + 1
    for i in range(2):
        for n in range(N):
            verts = tris[twin_subtree_triangles(bvh_tris, bvh_node, n)].reshape(-1)
            both = np.concatenate([mesh_pts[i, verts], mesh_pts[i + 1, verts]])
            lo, hi = both.min(axis=0), both.max(axis=0)
            blo, bhi = bvh_box[i, n, :3].astype(float), bvh_box[i, n, 3:].astype(float)
            assert np.all(blo <= lo) and np.all(bhi >= hi), (i, n)
            step = 2.0 * np.spacing(np.abs(np.concatenate([lo, hi])).astype(np.float32)).astype(float)
            assert np.all(lo - blo <= step[:3]) and np.all(bhi - hi <= step[3:]), (i, n)
    # deterministic
    again = tree(mesh_pts, tris)
    for x, y in zip(again, (col_bvh, bvh_tris, bvh_node, bvh_box), strict=True):
        assert np.array_equal(x, y)


def test_pack_several_meshes_and_small_ones():
    """Two meshes and a sphere in one scene: each mesh gets its own root over its own triangles; a mesh
    of at most BRUTE_FORCE_TRIANGLES triangles, and a non-mesh collider, get none (-1)."""
    F = 3
    ico_pts, ico_tris = icosphere(2, 0.5, (3.0, 0.0, 0.0))
    cube_pts, cube_tris = cube_mesh(1)
    box_pts, box_tris = box_mesh((0.0, 3.0, 0.0), (0.5, 0.5, 0.5))
    colliders = (
        Collider("mesh", "/box", {"points": box_pts, "triangles": box_tris}),
        Collider("sphere", "/s", {"center": np.array([0.0, 0.0, 5.0]), "radius": np.full(F, 1.0)}),
        Collider("mesh", "/ico", {"points": deforming(ico_pts, F), "triangles": ico_tris}),
        Collider("mesh", "/cube", {"points": cube_pts, "triangles": cube_tris}),
    )
    kinds, _, tri_range, mesh_pts, mesh_tris = pack_colliders(colliders, F, 1.0, 0.01)
    col_bvh, bvh_tris, bvh_node, bvh_box = pack_mesh_bvh(kinds, tri_range, mesh_pts, mesh_tris)
    assert len(box_tris) <= hs.BRUTE_FORCE_TRIANGLES
    assert col_bvh[0] == -1 and col_bvh[1] == -1 and col_bvh[2] == 0 and col_bvh[3] > 0
    rng = np.random.default_rng(3)
    for k in (2, 3):
        t0, t1 = tri_range[k]
        assert set(twin_subtree_triangles(bvh_tris, bvh_node, col_bvh[k])) == set(range(t0, t1))
        for f0 in range(F - 1):
            pts_s = blended(mesh_pts, f0, 0.5)
            for p in rng.uniform(pts_s.min(axis=0) - 1, pts_s.max(axis=0) + 1, (300, 3)):
                want = ks.mesh_distance(mesh_pts, mesh_tris, t0, t1, f0, f0 + 1, 0.5, *p)
                got = ks.mesh_bvh_distance(
                    mesh_pts,
                    mesh_tris,
                    bvh_tris,
                    bvh_node,
                    bvh_box,
                    col_bvh[k],
                    f0,
                    f0 + 1,
                    0.5,
                    *p,
                    STACK,
                    0,
                )
                assert_same(got, want, p, pts_s, mesh_tris, f"collider {k}")


# ---------------------------------------------------------------------------------------------------
# the query against brute force and the numpy twin
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mesh", ["icosphere", "cube", "box12"])
def test_query_equals_brute_force_closed_static(mesh):
    """A closed static mesh: the tree's query gives the brute force's distance, sign, triangle and
    normal at points near the surface, on faces, edges and vertices, far outside and deep inside."""
    rng = np.random.default_rng(4)
    if mesh == "icosphere":
        pts, tris = icosphere(3, 1.3, (0.4, -0.2, 2.0))
    elif mesh == "cube":
        pts, tris = cube_mesh(2)
    else:
        pts, tris = box_mesh((0.1, 0.2, -0.1), (1.0, 0.7, 0.5))
    mesh_pts = np.stack([pts, pts])
    same, total = compare(mesh_pts, tris, rng, n=300, fractions=(0.0,))
    assert same >= 0.99 * total, (same, total)


def test_query_equals_brute_force_deforming():
    """A turning, moving, wobbling icosphere over 4 frames, queried at blends 0, 0.37 and 1 of every
    interval: the swept boxes hold the blended triangles, so the query equals the brute force."""
    rng = np.random.default_rng(5)
    pts, tris = icosphere(3)
    same, total = compare(deforming(pts, 4, seed=6), tris, rng, n=120)
    assert same >= 0.99 * total, (same, total)


def test_query_against_numpy_twin():
    """Distances and signs of the tree's query against the numpy twin (nearest point over all triangles,
    inside by the parity of a ray's crossings): a closed icosphere and a closed subdivided cube, off the
    surface."""
    rng = np.random.default_rng(8)
    for pts, tris in (icosphere(2, 1.0, (0.2, 0.1, -0.3)), cube_mesh(1)):
        mesh_pts = np.stack([pts, pts])
        col_bvh, bvh_tris, bvh_node, bvh_box = tree(mesh_pts, tris)
        groups = sample_points(pts, tris, rng, 12)
        for where in ("near", "far", "deep inside", "anywhere"):
            for p in groups[where]:
                d, *_ = ks.mesh_bvh_distance(
                    mesh_pts, tris, bvh_tris, bvh_node, bvh_box, col_bvh[0], 0, 1, 0.0, *p, STACK, 0
                )
                want = twin_mesh_distance(pts, tris, p)
                if abs(want) < 1e-9:
                    continue  # on the surface: the ray's parity is undefined
                assert d == pytest.approx(want, rel=1e-12, abs=1e-12), (where, p)


def test_query_hard_cases():
    """Zero-area triangles (collinear, one point three times, two coincident corners), coincident
    vertices under different indices, duplicated and oppositely wound duplicate triangles, and an open
    mesh (a cap cut off): the tree's query still equals the brute force."""
    rng = np.random.default_rng(9)
    pts, tris = icosphere(2)
    V = len(pts)
    # coincident vertices: copies of the first 30 points, used by every other triangle instead
    pts = np.concatenate([pts, pts[:30]])
    tris = tris.copy()
    for t in range(0, len(tris), 2):
        for c in range(3):
            if tris[t, c] < 30:
                tris[t, c] += V
    extra = [
        [0, 1, 1],  # two coincident corners
        [5, 5, 5],  # one point three times
        [V + 30 - 1, V + 30 - 1, 7],
    ]
    # collinear: a midpoint of an edge as a new vertex
    a, b = tris[3, 0], tris[3, 1]
    pts = np.concatenate([pts, [0.5 * (pts[a] + pts[b])]])
    extra.append([a, len(pts) - 1, b])
    duplicates = tris[rng.integers(0, len(tris), 20)]
    tris = np.concatenate([tris, np.array(extra, np.int64), duplicates, duplicates[:, ::-1]])
    rng.shuffle(tris)
    mesh_pts = np.stack([pts, pts * 1.05])
    same, total = compare(mesh_pts, tris, rng, n=150, fractions=(0.0, 0.5))
    assert same >= 0.98 * total, (same, total)
    # open: the triangles above z = 0.6 removed
    pts, tris = icosphere(3)
    keep = pts[tris].mean(axis=1)[:, 2] < 0.6
    same, total = compare(np.stack([pts, pts]), tris[keep], rng, n=150, fractions=(0.0,))
    assert same >= 0.99 * total, (same, total)


# ---------------------------------------------------------------------------------------------------
# end to end
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("moving", [False, True])
def test_strands_on_a_large_mesh_collider(monkeypatch, moving):
    """Strands falling on an icosphere mesh collider of 1280 triangles (searched through its tree), the
    sphere static or rising into them: at every output frame no free point is inside by more than 1e-3
    of its radius, and the result is the same, bit for bit, as with the brute-force search."""
    F = 25
    radius = 1.5
    pts, tris = icosphere(3, radius, (0.3, 0.0, -3.0))
    mesh = pts if not moving else pts[None] + np.linspace(0, 1.0, F)[:, None, None] * np.array([0, 0, 1.0])
    col = Collider("mesh", "/ico", {"points": mesh, "triangles": tris})
    strands = [line(8, 6.0, (0.2 * i, 0.1, -1.0), (0.3 * i - 0.6, 0.0, 0.0)) for i in range(5)]
    rest = np.concatenate(strands)
    counts = [8] * 5
    mat = Material(substeps=8, iterations=2, clamp_root=False, damping=1.0)
    res = run(rest, counts, F, 24.0, mat, Effects(gravity=G, colliders=(col,)))
    assert np.all(np.isfinite(res.points))
    assert res.stats["max_penetration"] <= 1e-3 * radius, res.stats["max_penetration"]
    assert res.stats["evaluations"]["collider_queries"] > 0
    # the strands reach the sphere (otherwise the test shows nothing)
    centre = np.array([0.3, 0.0, -3.0]) + (np.linspace(0, 1.0, F)[:, None] * [0, 0, 1.0] if moving else 0)
    gap = np.linalg.norm(res.points - np.reshape(centre, (-1, 1, 3)), axis=2) - radius
    assert gap.min() < 0.05 * radius
    monkeypatch.setattr(hs, "BRUTE_FORCE_TRIANGLES", 10**9)
    brute = run(rest, counts, F, 24.0, mat, Effects(gravity=G, colliders=(col,)))
    assert brute.points.tobytes() == res.points.tobytes()
    assert brute.stats["max_penetration"] == res.stats["max_penetration"]
