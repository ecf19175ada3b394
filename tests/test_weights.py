"""Multi-strand interpolation weights: the numba kernels against a plain numpy/loop twin, invariants,
hard cases (duplicates, collinear roots, 1-3 guides, invalid guides, children at roots, on edges,
outside the hull), continuity, groups."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hairtool import weights as W
from hairtool.weights import child_groups_from_guides, multistrand_weights

# --------------------------------------------------------------------------------------------------
# The twin: the same rules as hairtool.weights + hairtool.kernels.weights, in straightforward loops.
# --------------------------------------------------------------------------------------------------


def _circle(pa, pb, pc):
    """(centre, r2, unit normal, flatness) of triangle abc, as the kernel defines them."""
    u, v = pb - pa, pc - pa
    w = np.cross(u, v)
    ww = w @ w
    longest = max(u @ u, v @ v, (v - u) @ (v - u))
    flat = np.sqrt(ww) / longest if longest > 0 else 0.0
    if ww <= 0:
        return pa, np.inf, np.zeros(3), flat
    o = (u @ u * np.cross(v, w) + v @ v * np.cross(w, u)) / (2 * ww)
    return pa + o, o @ o, w / np.sqrt(ww), flat


def _opposite(pos, a, b, c, n, x):
    """The corner of abc opposite the edge that x lies beyond (smallest barycentric of x in the plane)."""
    lam = []
    for j, k in ((b, c), (c, a), (a, b)):
        lam.append(n @ np.cross(pos[j] - pos[x], pos[k] - pos[x]))
    return (a, b, c)[int(np.argmin(lam))]


def twin_mesh(pos, neighbours=12, candidates=None):
    """Brute-force guide mesh of distinct roots pos (M, 3): a dict of triangles, r2, centres, edges..."""
    m = len(pos)
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    order = np.array([[j for j in np.argsort(dist[i], kind="stable") if j != i] for i in range(m)]).reshape(
        m, -1
    )
    k = min(max(8, neighbours, 6), m - 1)
    nn = order[:, :k]
    if k >= 1:
        snap2 = (W.SNAP_REL * dist[np.arange(m), nn[:, 0]]) ** 2
        reach = dist[np.arange(m), nn[:, min(5, k - 1)]]
    else:
        snap2, reach = np.full(m, np.inf), np.full(m, np.inf)
    if candidates is None:
        candidates = list(itertools.combinations(range(m), 3))
    rows = []
    for a, b, c in candidates:
        o, r2, n, flat = _circle(pos[a], pos[b], pos[c])
        if flat < W.MIN_FLATNESS or r2 > (W.MAX_CIRCUMRADIUS_REL * max(reach[a], reach[b], reach[c])) ** 2:
            continue
        # the empty-circle test: roots within the cylinder's reach, by in-plane distance, with the tie rule
        bound = np.sqrt(r2) * np.sqrt(2.0) * (1 + W.TIE_REL) * (1 + 1e-12)
        x = pos - o
        counts = np.linalg.norm(x, axis=1) <= bound
        counts[[a, b, c]] = False
        h = x @ n
        counts &= h * h <= r2
        d2 = np.sum(x * x, axis=1) - h * h
        margin = min(1.0, float(np.min(d2[counts] / r2 - 1, initial=np.inf)))
        empty = not np.any(counts & (d2 < r2 * (1 - W.TIE_REL)))
        for t in np.flatnonzero(counts & (d2 >= r2 * (1 - W.TIE_REL)) & (d2 <= r2 * (1 + W.TIE_REL))):
            if min(a, b, c, t) in (_opposite(pos, a, b, c, n, t), t):
                empty = False
        rows.append((a, b, c, o, r2, n, empty, margin))
    # greedy: empty circles by (-margin, r2, id), then hole fillers
    rows.sort(key=lambda r: (-r[7], r[4], r[:3]))
    tri_count: dict = {}
    kept = []

    def fits(r, phase):
        border = 0
        for e, w in (((r[1], r[2]), r[0]), ((r[0], r[2]), r[1]), ((r[0], r[1]), r[2])):
            on = tri_count.get(e, [])
            if len(on) >= 2:
                return False
            if on:
                border += 1
                other = next(x for x in on[0][:3] if x not in e)
                u, v = pos[e[0]], pos[e[1]]
                d = v - u
                pa, pb = pos[w] - u, pos[other] - u
                pa, pb = pa - (pa @ d) / (d @ d) * d, pb - (pb @ d) / (d @ d) * d
                if pa @ pb > 0:
                    return False
        return phase == 0 or border >= 2

    for phase, todo in (
        (0, [r for r in rows if r[6]]),
        (1, [r for r in rows if not r[6] and r[7] >= -W.FILL_MARGIN]),
    ):
        added = True
        while added:
            added = False
            for r in todo:
                if any(r is q for q in kept) or not fits(r, phase):
                    continue
                kept.append(r)
                added = phase == 1
                for e in ((r[1], r[2]), (r[0], r[2]), (r[0], r[1])):
                    tri_count.setdefault(e, []).append(r)
    kept.sort(key=lambda r: r[:3])
    tris = [r[:3] for r in kept]
    # Gabriel edges among the 8 nearest, plus the triangles' edges
    edges = set()
    for i in range(m):
        for j in nn[i, : min(8, k)]:
            a, b = min(i, j), max(i, j)
            mid, half2 = 0.5 * (pos[a] + pos[b]), 0.25 * (pos[b] - pos[a]) @ (pos[b] - pos[a])
            if all(
                (pos[x] - mid) @ (pos[x] - mid) >= half2 * (1 - W.TIE_REL)
                for x in range(m)
                if x not in (a, b)
            ):
                edges.add((a, b))
    for a, b, c in tris:
        edges |= {(a, b), (b, c), (a, c)}
    return {
        "tris": tris,
        "r2": [r[4] for r in kept],
        "centres": [r[3] for r in kept],
        "normals": [r[5] for r in kept],
        "edges": sorted(edges),
        "nn": nn,
        "snap2": snap2,
    }


def twin_child(mesh, pos, p, n, neighbours=12):
    """(local indices (3,), float64 weights (3,)) of one child in a twin mesh."""
    n = n / np.linalg.norm(n)
    d2 = np.sum((pos - p) ** 2, axis=1)
    g0 = int(np.argmin(d2))
    if d2[g0] <= mesh["snap2"][g0]:
        return [g0, g0, g0], [1.0, 0.0, 0.0]
    m = len(pos)
    cand = {g0} | set(mesh["nn"][g0, : min(neighbours, m) - 1].tolist())
    cand |= {b for a, b in mesh["edges"] if a == g0} | {a for a, b in mesh["edges"] if b == g0}
    tris = [t for t in range(len(mesh["tris"])) if set(mesh["tris"][t]) & cand]
    tris.sort(key=lambda t: (mesh["r2"][t], t))
    for t in tris:
        q = p - mesh["centres"][t]
        if q @ q - (q @ n) ** 2 > mesh["r2"][t] * (1 + 1e-9):
            continue
        a, b, c = (pos[i] - p for i in mesh["tris"][t])
        lam = np.array([n @ np.cross(b, c), n @ np.cross(c, a), n @ np.cross(a, b)])
        den = lam.sum()
        if den < 0:
            lam, den = -lam, -den
        if den > 0 and np.all(lam >= -W.BARY_EPS * den):
            h = (lam / den) @ [(pos[i] - p) @ n for i in mesh["tris"][t]]
            if abs(h) > np.sqrt(d2[g0]) + W.NEAR_REL * np.sqrt(mesh["r2"][t] * (1 + 1e-9)):
                continue
            return list(mesh["tris"][t]), list(lam / den)
    best = None
    for a, b in mesh["edges"]:
        if a not in cand and b not in cand:
            continue
        pa, pb = pos[a] - p, pos[b] - p
        ha, hb = pa @ n, pb @ n
        length = np.linalg.norm(pb - pa)
        pa, pb = pa - ha * n, pb - hb * n
        d = pb - pa
        f = 0.0 if d @ d <= 0 else float(np.clip(-(pa @ d) / (d @ d), 0, 1))
        x = pa + f * d
        if abs(ha + f * (hb - ha)) > np.sqrt(d2[g0]) + W.NEAR_REL * length:
            continue
        if best is None or x @ x < best[0]:
            best = (x @ x, a, b, f)
    if best is None:
        return [g0, g0, g0], [1.0, 0.0, 0.0]
    return [best[1], best[2], best[1]], [1 - best[3], best[3], 0.0]


def twin_weights(points, normals, groups, roots, guide_groups, neighbours=12, valid=None, candidates=None):
    """The twin of multistrand_weights: (N, 3) indices, (N, 3) float32 weights.

    ``candidates(pos)`` gives the candidate triangles of a group's roots (default: the ones the
    wrapper gives the kernels, 3D Delaunay faces and nearest-root triples; every triple gives the
    same mesh for roots on a plane or a sphere, except where a hole filler is needed).
    """
    points, normals, roots = (np.asarray(a, np.float64) for a in (points, normals, roots))
    valid = np.ones(len(roots), bool) if valid is None else np.asarray(valid, bool)
    span = roots[valid].max(0) - roots[valid].min(0)
    tol = W.COINCIDENT_ROOT_REL * np.linalg.norm(span)
    out_i = np.zeros((len(points), 3), np.int64)
    out_w = np.zeros((len(points), 3), np.float32)
    for group in np.unique(groups):
        members = [i for i in range(len(roots)) if valid[i] and (group == -1 or guide_groups[i] == group)]
        # coincident roots: clusters of roots within tol, the lowest index stands for its cluster
        label = list(range(len(members)))
        for i, j in itertools.combinations(range(len(members)), 2):
            if np.linalg.norm(roots[members[i]] - roots[members[j]]) <= tol:
                li, lj = label[i], label[j]
                label = [min(li, lj) if x in (li, lj) else x for x in label]
        members = [members[i] for i in range(len(members)) if label[i] == i]
        pos = roots[members]
        mesh = twin_mesh(pos, neighbours, (candidates or kernel_candidates)(pos))
        for q in np.flatnonzero(groups == group):
            idx, w = twin_child(mesh, pos, points[q], normals[q], neighbours)
            w = np.where(np.array(w) < W.BARY_EPS, 0.0, w)
            w = w / w.sum()
            f = w.astype(np.float32)
            big = int(np.argmax(w))
            f[big] = np.float32(1) - (f[(big + 1) % 3] + f[(big + 2) % 3] if big != 1 else f[0] + f[2])
            out_i[q] = [members[i] for i in idx]
            out_w[q] = f
    return out_i, out_w


def kernel_candidates(pos):
    """The candidate triangles the wrapper gives the kernels (3D Delaunay faces, nearest triples)."""
    m = len(pos)
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    nn = np.argsort(dist, axis=1, kind="stable")[:, 1 : 1 + min(W.TRIANGLE_NEIGHBOURS, m - 1)]
    return [tuple(t) for t in W._candidate_triangles(pos, nn)]


# --------------------------------------------------------------------------------------------------
# Helpers: dense per-guide weights, invariants, layouts.
# --------------------------------------------------------------------------------------------------


def dense(idx, w, g):
    """(N, G) float64 weight of every guide for every child."""
    out = np.zeros((len(idx), g))
    np.add.at(out, (np.repeat(np.arange(len(idx)), 3), idx.ravel()), w.ravel().astype(np.float64))
    return out


def check_invariants(
    idx, w, points, roots, child_groups, guide_groups, valid=None, normals=None, interior=None
):
    """Weights >= 0 summing to 1, valid indices of the child's group, and no far snap: a child's
    blended root, seen along its normal, is no farther from it than its nearest guide (it is the
    child itself inside the mesh, the clamped point on the mesh border outside, which on a sparse
    rim may be the middle of a long border edge); children flagged ``interior`` (N,) bool, away from
    the border of an even layout, blend guides among their 12 nearest. (Near the border, a skinny
    Delaunay triangle on the hull may add a little of a farther corner; uniform random layouts have
    voids, spanned by big Delaunay triangles whose corners may rank anywhere.)"""
    g = len(roots)
    valid = np.ones(g, bool) if valid is None else valid
    normals = np.tile([0.0, 0, 1], (len(points), 1)) if normals is None else normals
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    assert idx.dtype == np.int32 and w.dtype == np.float32
    assert idx.shape == w.shape == (len(points), 3)
    assert np.all(np.isfinite(w))
    assert np.all(w >= 0)
    assert np.abs(w.astype(np.float64).sum(axis=1) - 1).max() <= 1e-6
    assert np.all((idx >= 0) & (idx < g))
    assert np.all(valid[idx])
    own = (child_groups[:, None] == -1) | (guide_groups[idx] == child_groups[:, None])
    assert np.all(own)
    safe = np.where(valid[:, None], roots, 0.0)
    for q in range(len(points)):
        members = np.flatnonzero(valid & ((guide_groups == child_groups[q]) | (child_groups[q] == -1)))
        dist = np.linalg.norm(safe[members] - points[q], axis=1)
        if interior is not None and interior[q]:
            rank = np.argsort(dist, kind="stable")
            assert set(idx[q][w[q] > 0].tolist()) <= set(members[rank[:12]].tolist()), (q, idx[q], w[q])
        blend = w[q].astype(np.float64) @ safe[idx[q]] - points[q]
        blend -= (blend @ normals[q]) * normals[q]
        assert np.linalg.norm(blend) <= dist.min() * (1 + 1e-5) + 1e-9, (q, idx[q], w[q])


def cap_points(n, rng, max_angle=1.2, radius=1.0):
    """n points uniform (by area) on a spherical cap around +z, and their radial normals."""
    z = rng.uniform(np.cos(max_angle), 1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    r = np.sqrt(1 - z * z)
    p = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    return radius * p, p


def even_points(n, rng, sampler, **kw):
    """n guide roots no closer than ~0.7 of the spacing n uniform ones would have (dart throwing)."""
    pts, nrm = sampler(40 * n, rng, **kw)
    area = np.pi * 4 * kw.get("half", 1.0) ** 2 / np.pi if sampler is plane_points else 2 * np.pi
    r_min = 0.7 * np.sqrt(area / n)
    keep = []
    for i in range(len(pts)):
        if all(np.linalg.norm(pts[i] - pts[j]) >= r_min for j in keep):
            keep.append(i)
        if len(keep) == n:
            break
    return pts[keep], nrm[keep]


def plane_points(n, rng, half=1.0):
    p = np.column_stack([rng.uniform(-half, half, (n, 2)), np.zeros(n)])
    return p, np.tile([0.0, 0.0, 1.0], (n, 1))


def run_both(
    points, normals, roots, child_groups=None, guide_groups=None, neighbours=12, valid=None, cand=None
):
    n, g = len(points), len(roots)
    cg = np.zeros(n, np.int32) if child_groups is None else child_groups
    gg = np.zeros(g, np.int32) if guide_groups is None else guide_groups
    idx, w = multistrand_weights(points, normals, cg, roots, gg, neighbours, valid)
    ti, tw = twin_weights(points, normals, cg, roots, gg, neighbours, valid, cand)
    np.testing.assert_allclose(dense(idx, w, g), dense(ti, tw, g), atol=1e-6)
    return idx, w


# --------------------------------------------------------------------------------------------------
# Kernel against twin
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_twin_sphere_cap(seed):
    rng = np.random.default_rng(seed)
    roots, _ = even_points(30, rng, cap_points) if seed else cap_points(30, rng)
    pts, nrm = cap_points(300, rng, max_angle=1.35)  # some children outside the guides' hull
    idx, w = run_both(pts, nrm, roots)
    check_invariants(
        idx,
        w,
        pts,
        roots,
        np.zeros(len(pts), int),
        np.zeros(len(roots), int),
        normals=nrm,
        interior=(pts[:, 2] > np.cos(0.8)) if seed else None,
    )


@pytest.mark.parametrize("seed", range(3))
def test_twin_plane(seed):
    rng = np.random.default_rng(10 + seed)
    roots, _ = even_points(25, rng, plane_points) if seed else plane_points(25, rng)
    pts, nrm = plane_points(300, rng, half=1.3)
    idx, w = run_both(pts, nrm, roots)
    check_invariants(
        idx,
        w,
        pts,
        roots,
        np.zeros(len(pts), int),
        np.zeros(len(roots), int),
        interior=(np.abs(pts).max(axis=1) < 0.6) if seed else None,
    )


@pytest.mark.parametrize("seed", range(2))
def test_twin_bumpy_roots_off_the_surface(seed):
    """Roots standing off a sphere by up to 30 % of their spacing (as real grooms do)."""
    rng = np.random.default_rng(20 + seed)
    roots, rn = cap_points(40, rng)
    roots = roots + rn * rng.uniform(0, 0.08, (40, 1))
    pts, nrm = cap_points(300, rng, max_angle=1.3)
    idx, w = run_both(pts, nrm, roots)
    check_invariants(idx, w, pts, roots, np.zeros(len(pts), int), np.zeros(len(roots), int), normals=nrm)


@settings(deadline=None, max_examples=25)
@given(
    seed=st.integers(0, 2**32 - 1),
    g=st.integers(1, 18),
    on_sphere=st.booleans(),
    neighbours=st.sampled_from([1, 3, 12]),
    dup=st.integers(0, 3),
)
def test_twin_random_clouds(seed, g, on_sphere, neighbours, dup):
    rng = np.random.default_rng(seed)
    roots, _ = cap_points(g, rng) if on_sphere else plane_points(g, rng)
    roots = np.vstack([roots, roots[rng.integers(0, g, dup)]])  # duplicates
    rng.shuffle(roots)
    pts, nrm = cap_points(60, rng, max_angle=1.4) if on_sphere else plane_points(60, rng, half=1.3)
    pts = np.vstack([pts, roots[:2]])  # children exactly at roots
    nrm = np.vstack([nrm, roots[:2] if on_sphere else np.tile([0.0, 0, 1], (len(roots[:2]), 1))])
    idx, w = run_both(pts, nrm, roots, neighbours=neighbours)
    check_invariants(idx, w, pts, roots, np.zeros(len(pts), int), np.zeros(len(roots), int), normals=nrm)
    # the children at roots take that root's cluster representative alone
    for q in range(len(pts) - len(roots[:2]), len(pts)):
        assert w[q, 0] == 1 and np.all(w[q, 1:] == 0)
        assert np.allclose(roots[idx[q, 0]], pts[q])


# --------------------------------------------------------------------------------------------------
# The mesh
# --------------------------------------------------------------------------------------------------


def test_mesh_on_sphere_is_the_spherical_delaunay():
    """Roots on a sphere: the mesh is the convex hull's faces (the spherical Delaunay triangulation)."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(3)
    roots, _ = cap_points(228, rng, max_angle=np.pi)  # the whole sphere: the hull has no lid
    mesh = W.build_guide_mesh(roots, np.arange(len(roots)), 2.0)
    hull = np.sort(ConvexHull(roots).simplices, axis=1)
    assert {tuple(t) for t in mesh.triangles} == {tuple(t) for t in hull}


def test_mesh_on_cocircular_grid_is_one_triangulation():
    """A square grid (every cell cocircular): exactly one diagonal per cell, no overlap, no hole."""
    x, y = np.meshgrid(np.arange(6.0), np.arange(5.0))
    roots = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    mesh = W.build_guide_mesh(roots, np.arange(len(roots)), 7.0)
    assert len(mesh.triangles) == 2 * 5 * 4
    area = sum(0.5 * np.linalg.norm(np.cross(*(roots[t[1:]] - roots[t[0]]))) for t in mesh.triangles)
    assert area == pytest.approx(20.0)


# --------------------------------------------------------------------------------------------------
# Hard cases
# --------------------------------------------------------------------------------------------------


def _single(points, roots, normals=None, **kw):
    normals = np.tile([0.0, 0, 1], (len(points), 1)) if normals is None else normals
    return multistrand_weights(
        np.asarray(points, float),
        normals,
        np.zeros(len(points), np.int32),
        np.asarray(roots, float),
        np.zeros(len(roots), np.int32),
        **kw,
    )


def test_one_guide():
    idx, w = _single([[0.3, 0.2, 0], [5, 5, 0]], [[0, 0, 0]])
    assert np.all(idx == 0) and np.all(w == [1, 0, 0])


def test_two_guides_clamped_segment():
    roots = [[0, 0, 0], [1, 0, 0]]
    pts = [[0.25, 0.3, 0], [-1, 0, 0], [2, 1, 0], [0.5, 0, 0]]
    idx, w = _single(pts, roots)
    d = dense(idx, w, 2)
    np.testing.assert_allclose(d, [[0.75, 0.25], [1, 0], [0, 1], [0.5, 0.5]], atol=1e-7)
    check_invariants(idx, w, np.array(pts, float), np.array(roots, float), np.zeros(4, int), np.zeros(2, int))


def test_three_guides_inside_and_outside():
    roots = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    pts = np.array([[0.2, 0.3, 0], [0.5, 0.5, 0], [0.5, -1, 0], [-1, -1, 0], [2, 2, 0]], float)
    idx, w = _single(pts, roots)
    d = dense(idx, w, 3)
    np.testing.assert_allclose(d[0], [0.5, 0.2, 0.3], atol=1e-7)
    np.testing.assert_allclose(d[1], [0, 0.5, 0.5], atol=1e-7)  # on the edge: one zero
    np.testing.assert_allclose(d[2], [0.5, 0.5, 0], atol=1e-7)  # clamped onto the edge below
    np.testing.assert_allclose(d[3], [1, 0, 0], atol=1e-7)  # clamped onto the corner
    np.testing.assert_allclose(d[4], [0, 0.5, 0.5], atol=1e-7)


def test_collinear_roots_blend_along_the_line():
    roots = np.column_stack([np.linspace(0, 4, 5), np.zeros(5), np.zeros(5)])
    pts = np.array([[1.25, 0.5, 0], [3.5, -2, 0], [-1, 0, 0], [6, 1, 0]])
    idx, w = _single(pts, roots)
    d = dense(idx, w, 5)
    np.testing.assert_allclose(d[0], [0, 0.75, 0.25, 0, 0], atol=1e-7)
    np.testing.assert_allclose(d[1], [0, 0, 0, 0.5, 0.5], atol=1e-7)
    np.testing.assert_allclose(d[2], [1, 0, 0, 0, 0], atol=1e-7)
    np.testing.assert_allclose(d[3], [0, 0, 0, 0, 1], atol=1e-7)


def test_coincident_roots_no_nan_and_lowest_index():
    roots = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 0], [1, 0, 0], [1, 1, 0]], float)
    pts = np.array([[1, 0, 0], [0.5, 0.2, 0], [0.9, 0.9, 0], [2, 0, 0]], float)
    idx, w = run_both(pts, np.tile([0.0, 0, 1], (4, 1)), roots)
    assert idx[0, 0] == 1 and w[0, 0] == 1
    assert not np.isin(idx[w > 0], [3, 4]).any()
    check_invariants(idx, w, pts, roots, np.zeros(4, int), np.zeros(6, int))


def test_invalid_guide_never_used():
    rng = np.random.default_rng(5)
    roots, _ = plane_points(20, rng)
    valid = np.ones(20, bool)
    valid[[3, 7]] = False
    roots[7] = np.nan  # a zero-length guide may have anything as root
    pts = np.vstack([roots[3], plane_points(100, rng)[0]])
    idx, w = run_both(pts, np.tile([0.0, 0, 1], (101, 1)), roots, valid=valid)
    assert not np.isin(idx, [3, 7]).any()
    check_invariants(idx, w, pts, roots, np.zeros(101, int), np.zeros(20, int), valid)


def test_child_at_root_exactly_one():
    rng = np.random.default_rng(6)
    roots, rn = cap_points(50, rng)
    idx, w = multistrand_weights(roots, rn, np.zeros(50, np.int32), roots, np.zeros(50, np.int32))
    assert np.all(idx[:, 0] == np.arange(50))
    assert np.all(w[:, 0] == 1) and np.all(w[:, 1:] == 0)
    # float32 inputs too
    idx, w = multistrand_weights(
        roots.astype(np.float32),
        rn.astype(np.float32),
        np.zeros(50, np.int32),
        roots.astype(np.float32),
        np.zeros(50, np.int32),
    )
    assert np.all(idx[:, 0] == np.arange(50)) and np.all(w[:, 0] == 1)


def test_child_on_edge_has_one_zero():
    rng = np.random.default_rng(7)
    roots, _ = plane_points(30, rng)
    mesh = W.build_guide_mesh(roots, np.arange(30), 3.0)
    t = mesh.triangles[np.argmax(mesh.r2 < np.median(mesh.r2))]
    a, b = roots[t[0]], roots[t[1]]
    pts = np.array([a + f * (b - a) for f in (0.1, 0.37, 0.5, 0.9)])
    idx, w = _single(pts, roots)
    d = dense(idx, w, 30)
    np.testing.assert_allclose(d[:, t[0]] + d[:, t[1]], 1, atol=1e-6)
    np.testing.assert_allclose(d[:, t[1]], [0.1, 0.37, 0.5, 0.9], atol=1e-6)


@pytest.mark.parametrize("axis", range(3))
def test_normal_along_an_axis(axis):
    """Roots on a coordinate plane, normals exactly along an axis (and flipped): no NaN."""
    rng = np.random.default_rng(axis)
    p2 = rng.uniform(-1, 1, (20, 2))
    roots = np.insert(p2, axis, 0.0, axis=1)
    pts = np.insert(rng.uniform(-1.2, 1.2, (200, 2)), axis, 0.0, axis=1)
    n = np.zeros((200, 3))
    n[:, axis] = np.where(np.arange(200) % 2, 1.0, -1.0)
    idx, w = run_both(pts, n, roots)
    check_invariants(idx, w, pts, roots, np.zeros(200, int), np.zeros(20, int), normals=n)


def test_outside_hull_clamped_and_continuous():
    rng = np.random.default_rng(8)
    roots, _ = plane_points(30, rng, half=0.5)
    far = np.array([[2.0, 0.3, 0], [-1.5, -1.7, 0], [0.1, 3.0, 0]])
    step = 1e-6
    pts = np.vstack([far, far + [step, 0, 0], far + [0, step, 0]])
    idx, w = _single(pts, roots)
    d = dense(idx, w, 30)
    assert np.all((w > 0).sum(axis=1) <= 2)  # clamped to the border
    assert np.abs(d[:3] - d[3:6]).max() < 1e-4 and np.abs(d[:3] - d[6:]).max() < 1e-4


def test_never_through_the_head():
    """40 guides over a sphere but a hole at the bottom: children in the hole, looking along their
    normals, see the mesh at the top through the head (with 40 neighbours every triangle is a
    candidate); they clamp to the hole's rim (the lowest ring of guides reaches z = -0.27)."""
    rng = np.random.default_rng(13)
    roots, _ = even_points(40, rng, cap_points, max_angle=np.radians(150))
    pts, nrm = cap_points(400, rng, max_angle=np.pi)
    pts, nrm = pts[pts[:, 2] < -0.9], nrm[pts[:, 2] < -0.9]  # within the hole
    for k in (1, 12, 40):
        idx, w = multistrand_weights(pts, nrm, np.zeros(len(pts), np.int32), roots, np.zeros(40, np.int32), k)
        assert np.all(roots[idx[w > 0], 2] < 0), k
        check_invariants(idx, w, pts, roots, np.zeros(len(pts), int), np.zeros(40, int), normals=nrm)


# --------------------------------------------------------------------------------------------------
# Continuity
# --------------------------------------------------------------------------------------------------


def _max_jump(points, normals, roots, **kw):
    idx, w = multistrand_weights(
        points, normals, np.zeros(len(points), np.int32), roots, np.zeros(len(roots), np.int32), **kw
    )
    d = dense(idx, w, len(roots))
    return np.abs(np.diff(d, axis=0)).max()


def _spacing(roots):
    dist = np.linalg.norm(roots[:, None] - roots[None], axis=2)
    np.fill_diagonal(dist, np.inf)
    return np.median(dist.min(axis=1))


@pytest.mark.parametrize("seed", range(3))
def test_continuity_along_a_line_plane(seed):
    rng = np.random.default_rng(30 + seed)
    roots, _ = plane_points(60, rng)
    t = np.linspace(-1.4, 1.4, 20001)[:, None]
    a, b = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    dirn = (b - a) / np.linalg.norm(b - a)
    pts = np.column_stack([a + t * dirn, np.zeros(len(t))])
    step = t[1, 0] - t[0, 0]
    # barycentrics change by at most step / (smallest mesh altitude); 50 spacings' worth is loose
    assert _max_jump(pts, np.tile([0.0, 0, 1], (len(pts), 1)), roots) < 50 * step / _spacing(roots)


@pytest.mark.parametrize("grid", [False, True])
def test_continuity_along_a_meridian_sphere(grid):
    """On a sphere, including a lat-long grid (every cell an isosceles trapezoid: cocircular), where a
    per-child tangent-plane Delaunay choice flips inside cells."""
    rng = np.random.default_rng(40)
    if grid:
        th, ph = np.meshgrid(np.linspace(0.15, 1.2, 8), np.linspace(0, 2 * np.pi, 24, endpoint=False))
        th, ph = th.ravel(), ph.ravel()
        roots = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    else:
        roots, _ = cap_points(120, rng)
    s = np.linspace(-1.35, 1.35, 20001)
    az = 0.3
    pts = np.column_stack([np.sin(s) * np.cos(az), np.sin(s) * np.sin(az), np.cos(s)])
    pts = pts @ np.array([[1, 0, 0], [0, np.cos(0.2), -np.sin(0.2)], [0, np.sin(0.2), np.cos(0.2)]])
    step = s[1] - s[0]
    assert _max_jump(pts, pts, roots) < 50 * step / _spacing(roots)


# --------------------------------------------------------------------------------------------------
# Groups
# --------------------------------------------------------------------------------------------------


def test_groups_parting_line():
    rng = np.random.default_rng(9)
    roots, _ = plane_points(80, rng)
    guide_groups = (roots[:, 0] > 0.1 * np.sin(3 * roots[:, 1])).astype(np.int32)  # a wavy parting
    pts, nrm = plane_points(2000, rng, half=1.1)
    child_groups = child_groups_from_guides(pts, roots, guide_groups)
    assert child_groups.dtype == np.int32
    # the nearest root's group
    nearest = np.argmin(np.linalg.norm(pts[:, None] - roots[None], axis=2), axis=1)
    assert np.all(child_groups == guide_groups[nearest])
    idx, w = multistrand_weights(pts, nrm, child_groups, roots, guide_groups)
    assert np.all(guide_groups[idx] == child_groups[:, None])  # no child blends across the parting
    check_invariants(idx, w, pts, roots, child_groups, guide_groups)
    sub = slice(0, 200)
    ti, tw = twin_weights(pts[sub], nrm[sub], child_groups[sub], roots, guide_groups)
    np.testing.assert_allclose(dense(idx[sub], w[sub], 80), dense(ti, tw, 80), atol=1e-6)


def test_any_group_children():
    rng = np.random.default_rng(11)
    roots, _ = plane_points(30, rng)
    guide_groups = (np.arange(30) % 3).astype(np.int32)
    pts, nrm = plane_points(100, rng)
    child_groups = np.where(np.arange(100) % 2, -1, 1).astype(np.int32)
    idx, w = multistrand_weights(pts, nrm, child_groups, roots, guide_groups)
    check_invariants(idx, w, pts, roots, child_groups, guide_groups)
    ti, tw = twin_weights(pts, nrm, child_groups, roots, guide_groups)
    np.testing.assert_allclose(dense(idx, w, 30), dense(ti, tw, 30), atol=1e-6)


def test_child_groups_skip_invalid():
    roots = np.array([[0, 0, 0], [1, 0, 0]], float)
    groups = child_groups_from_guides(
        np.array([[0.1, 0, 0]]), roots, np.array([5, 6]), np.array([False, True])
    )
    assert groups.tolist() == [6]


# --------------------------------------------------------------------------------------------------
# Determinism and input rules
# --------------------------------------------------------------------------------------------------


def test_order_of_children_does_not_matter():
    rng = np.random.default_rng(12)
    roots, _ = cap_points(60, rng)
    pts, nrm = cap_points(500, rng)
    perm = rng.permutation(500)
    i1, w1 = multistrand_weights(pts, nrm, np.zeros(500, np.int32), roots, np.zeros(60, np.int32))
    i2, w2 = multistrand_weights(pts[perm], nrm[perm], np.zeros(500, np.int32), roots, np.zeros(60, np.int32))
    assert np.array_equal(i1[perm], i2) and np.array_equal(w1[perm], w2)


def test_input_errors():
    roots = np.zeros((3, 3))
    roots[:, 0] = [0, 1, 2]
    ok = dict(
        child_points=np.zeros((1, 3)),
        child_normals=[[0, 0, 1.0]],
        child_groups=np.zeros(1, np.int32),
        guide_roots=roots,
        guide_groups=np.zeros(3, np.int32),
    )
    with pytest.raises(ValueError, match="child_normals"):
        multistrand_weights(**{**ok, "child_normals": [[0, 0, 0.0]]})
    with pytest.raises(ValueError, match="child_points"):
        multistrand_weights(**{**ok, "child_points": [[np.nan, 0, 0]]})
    with pytest.raises(ValueError, match="no valid guide has that group"):
        multistrand_weights(**{**ok, "child_groups": np.array([4], np.int32)})
    with pytest.raises(ValueError, match="neighbours"):
        multistrand_weights(**ok, neighbours=0)
    idx, w = multistrand_weights(
        **{
            **ok,
            "child_points": np.zeros((0, 3)),
            "child_normals": np.zeros((0, 3)),
            "child_groups": np.zeros(0, np.int32),
        }
    )
    assert idx.shape == (0, 3) and w.shape == (0, 3)
