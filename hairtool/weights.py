"""Multi-strand interpolation weights: three guides and barycentric weights per child.

The seed: "each strand is defined by 3D weights which we use to combine the 3 guide strands".
Here the three guides are the corners of a triangle of guide roots around the child's root on the
scalp, and the weights are the child's barycentric coordinates in it, in 3D (no UVs: scalps without
UVs and UV seams are no different from anywhere else).

Method, per group of guides (children blend only guides of their own group):

1. The group's valid guide roots, coincident roots merged into the lowest index.
2. A guide mesh that does not depend on the children (:func:`build_guide_mesh`): candidate
   triangles (3D Delaunay faces, and each root with pairs of its nearest roots) kept where their
   circumcircle holds no other root, measured in the triangle's plane
   (:func:`hairtool.kernels.weights.empty_circle_kernel`). For roots on a plane that is the
   Delaunay triangulation, for roots on a sphere the spherical one; cocircular ties are broken by
   index, so one diagonal of each cocircular quad (a lat-long grid cell) is kept. Where the roots
   do not lie on one smooth surface the kept triangles are made to not overlap, greedily, and
   nearly-empty triangles close the small holes this leaves
   (:func:`hairtool.kernels.weights.manifold_kernel`). Gabriel edges (empty diametral ball) join the
   mesh edges for the clamped fallback (collinear roots, two guides).
3. Per child (:func:`hairtool.kernels.weights.multistrand_kernel`, parallel over children): its
   nearest root g (grid search), then among the triangles incident to g's ``neighbours`` nearest
   roots and g's mesh neighbours, by increasing circumradius, the first that contains the child
   projected along the child's scalp normal; outside the mesh, the closest point in that projection
   on the candidate edges, with its clamped linear weights (w, 1 - w, 0). A triangle or edge far
   from the child along its normal (another layer of the scalp, seen through the head) is skipped.

Because the mesh is shared, neighbouring children agree on their triangle: the weights are C0
over the mesh, across shared edges and between a triangle and the clamped fallback (whose edges
include every triangle's). A per-child choice (the Delaunay triangle of the child's candidates
projected onto its tangent plane) is not: the projected in-circle test changes with the child's
normal, so the triangulation of a near-cocircular quad flips inside the quad and the weights jump.
Left: the clamped fallback jumps where the mesh border is concave (across the notch's bisector),
and where roots stand off a bumpy scalp two mesh triangles may still overlap seen along a normal
(the smaller circumradius wins there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, QhullError, cKDTree

from hairtool.kernels.weights import (
    circumballs_kernel,
    empty_circle_kernel,
    manifold_kernel,
    multistrand_kernel,
)
from hairtool.tolerances import DUPLICATE_REL

#: Guide roots closer than this fraction of the guides' bounding-box diagonal are one root (merged
#: into the lowest index): the same rule as duplicate guides, so a duplicate never makes a
#: zero-area triangle.
COINCIDENT_ROOT_REL = DUPLICATE_REL

#: Candidate mesh triangles are the faces of the roots' 3D Delaunay tetrahedralization (for roots
#: on a plane or a sphere in general position, every empty-circle triangle is one) plus the
#: triangles joining each root to pairs of its this-many nearest roots: both diagonals of every
#: small cocircular quad, which the tie rule decides between (Qhull decides ties its own way), and
#: the local triangles of roots off any sphere, whose empty-circle triangles need not be 3D faces.
TRIANGLE_NEIGHBOURS = 8

#: A triangle whose twice-area over squared longest edge (~ its smallest height over its longest
#: edge) is below this is flat: it is left out of the mesh (its edges carry the weights), and the
#: circumcentres of the triangles kept are accurate to ~1e-12 relative in float64.
MIN_FLATNESS = 1e-4

#: A triangle whose circumradius exceeds this many times the largest of its corners' distances to
#: their 6th nearest root is left out: a sliver on the hull of a planar layout, a triangle across
#: the open rim of a cap or across a wide bald patch (children there take clamped edge weights).
#: On a regular grid the ratio is at most 0.5; on the Sintel guides at most 2.5 (3 of 444 above 2).
MAX_CIRCUMRADIUS_REL = 3.0

#: Where the roots are not on one smooth surface (roots standing off a bumpy scalp), the empty-circle
#: triangles can leave small holes; a triangle whose circumcircle holds no root closer to its centre
#: than sqrt(1 - FILL_MARGIN) of the radius may close one (one whose border edges it shares, see
#: :func:`hairtool.kernels.weights.manifold_kernel`). Triangles across a real opening of the guides
#: (the face) hold many roots deep inside and stay out.
FILL_MARGIN = 0.25

#: Two squared distances to a circumcentre within this fraction of the squared circumradius are a
#: tie (cocircular roots), broken by index. Rounding in float64 is ~1e-12 for triangles no flatter
#: than :data:`MIN_FLATNESS`; genuine off-circle offsets of real data (float32 roots) are ~1e-6 and up.
TIE_REL = 1e-9

#: A child within this fraction of the local guide spacing (its nearest guide's distance to the
#: next root) of a guide root takes that guide alone, with weight exactly 1.
SNAP_REL = 1e-6

#: The point of the guide mesh a child takes lies, along the child's normal, no farther from it
#: than its nearest guide root plus this many circumradii of the triangle (lengths of the edge):
#: roots stand off the scalp by about as much as the nearest root is away, and a triangle bulges
#: by less than its radius. A triangle or edge farther along the normal is another layer of the
#: scalp (seen through the head, or across an opening) and is never used.
NEAR_REL = 1.0

#: Containment slack, relative to the projected triangle area: a child on an edge (up to rounding)
#: is inside, and weights below it are exactly 0.
BARY_EPS = 1e-12

#: Cell side of the nearest-root grid, in median nearest-root distances (measured fastest of 1, 2,
#: 3 on a 228-guide cap), and the most cells it may have (the side doubles until it fits).
GRID_CELL_SPACINGS = 2.0
GRID_MAX_CELLS = 1 << 21


@dataclass(frozen=True)
class GuideMesh:
    """The triangles and edges of one group's guide roots, and what children look them up by.

    Attributes:
        guides: (G,) int64 global index of each (merged) root.
        pos: (G, 3) float64 roots.
        triangles: (T, 3) int64 local indices, rows sorted, in lexicographic order.
        r2: (T,) float64 squared circumradii.
        balls: (T, 4) float64 circumcentres and squared circumradii (enlarged by 1e-9 relative).
        normals: (T, 3) float64 unit triangle normals.
        edges: (E, 2) int64 local indices (the triangles' edges and the Gabriel edges).
        cand_tri_offsets: (G + 1,) int64, cand_tri_ids: the triangles a child tries, by its nearest
            guide g: those incident to g's ``neighbours`` nearest roots or to g's mesh neighbours.
        cand_edge_offsets: (G + 1,) int64, cand_edge_ids: likewise for the edges.
        snap2: (G,) float64 squared snap radius per guide.
        origin: (3,) float64, cell: float, dims: (3,) int64, cell_start: (C + 1,) int64,
            cell_items: (G,) int64: the roots binned in a grid of cubes, x-major.
    """

    guides: np.ndarray
    pos: np.ndarray
    triangles: np.ndarray
    r2: np.ndarray
    balls: np.ndarray
    normals: np.ndarray
    edges: np.ndarray
    cand_tri_offsets: np.ndarray
    cand_tri_ids: np.ndarray
    cand_edge_offsets: np.ndarray
    cand_edge_ids: np.ndarray
    snap2: np.ndarray
    origin: np.ndarray
    cell: float
    dims: np.ndarray
    cell_start: np.ndarray
    cell_items: np.ndarray


def multistrand_weights(
    child_points: np.ndarray,
    child_normals: np.ndarray,
    child_groups: np.ndarray,
    guide_roots: np.ndarray,
    guide_groups: np.ndarray,
    neighbours: int = 12,
    valid_guides: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Three guides and barycentric weights for each of N children from G guides.

    Args:
        child_points: (N, 3) child roots on the scalp surface.
        child_normals: (N, 3) scalp normals at the child roots (normalized here; non-zero).
        child_groups: (N,) int group of each child; -1 blends any valid guide.
        guide_roots: (G, 3) guide root positions (on or near the scalp).
        guide_groups: (G,) int group of each guide.
        neighbours: candidate guides per child: the mesh triangles and edges incident to the
            ``neighbours`` roots nearest the child's nearest root (itself included), or to that
            root's mesh neighbours, are tried. More is closer to exact (see bench_weights.py).
        valid_guides: (G,) bool; False guides are never used (e.g. zero-length guides). None: all.
    Returns:
        (indices (N, 3) int32, weights (N, 3) float32): weights >= 0 summing to 1 (within float32
        rounding: the largest is 1 minus the others), indices of valid guides of the child's group;
        an unused slot repeats a used guide with weight 0.
    Raises:
        ValueError: wrong shapes, non-finite points or roots, a zero normal, neighbours < 1, or a
            child group with no valid guide.
    """
    points = _rows3(child_points, "child_points")
    normals = _rows3(child_normals, "child_normals")
    roots = _rows3(guide_roots, "guide_roots", finite=False)
    n, g = len(points), len(roots)
    if len(normals) != n:
        raise ValueError(f"child_normals has {len(normals)} rows but child_points has {n}")
    c_groups = _groups(child_groups, n, "child_groups")
    g_groups = _groups(guide_groups, g, "guide_groups")
    valid = _valid(valid_guides, roots)
    _check_finite(roots[valid], np.flatnonzero(valid), "guide_roots")
    if neighbours < 1:
        raise ValueError(f"neighbours is {neighbours}; the rule: at least 1")
    length2 = np.einsum("ij,ij->i", normals, normals)
    if not np.all(length2 > 0):
        bad = int(np.flatnonzero(~(length2 > 0))[0])
        raise ValueError(f"child_normals[{bad}] is {normals[bad].tolist()}; the rule: a non-zero normal")
    normals = normals / np.sqrt(length2)[:, None]

    out_idx = np.zeros((n, 3), dtype=np.int32)
    out_w = np.zeros((n, 3), dtype=np.float32)
    if n == 0:
        return out_idx, out_w
    scale = _diagonal(roots[valid])
    one_group = c_groups[0] == c_groups.min() == c_groups.max()
    for group in c_groups[:1] if one_group else np.unique(c_groups):
        children = np.arange(n) if one_group else np.flatnonzero(c_groups == group)
        members = np.flatnonzero(valid if group == -1 else valid & (g_groups == group))
        if len(members) == 0:
            raise ValueError(
                f"child_groups[{int(children[0])}] is {int(group)} but no valid guide has that group; "
                "the rule: every child group has a valid guide (or is -1)"
            )
        mesh = build_guide_mesh(roots, members, scale, neighbours)
        if len(children) == n:
            _weights_in_mesh(mesh, points, normals, out_idx, out_w)
        else:
            idx = np.empty((len(children), 3), dtype=np.int32)
            w = np.empty((len(children), 3), dtype=np.float32)
            _weights_in_mesh(mesh, points[children], normals[children], idx, w)
            out_idx[children] = idx
            out_w[children] = w
    return out_idx, out_w


def child_groups_from_guides(
    child_points: np.ndarray,
    guide_roots: np.ndarray,
    guide_groups: np.ndarray,
    valid_guides: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) int32 group of the nearest valid guide root of each of N children.

    Parting boundaries are then the Voronoi boundaries between groups of guide roots.

    Args:
        child_points: (N, 3) child roots.
        guide_roots: (G, 3) guide roots.
        guide_groups: (G,) int group of each guide.
        valid_guides: (G,) bool; False guides are ignored. None: all.
    """
    points = _rows3(child_points, "child_points")
    roots = _rows3(guide_roots, "guide_roots", finite=False)
    g_groups = _groups(guide_groups, len(roots), "guide_groups")
    valid = _valid(valid_guides, roots)
    members = np.flatnonzero(valid)
    _check_finite(roots[members], members, "guide_roots")
    if len(members) == 0:
        if len(points) == 0:
            return np.zeros(0, dtype=np.int32)
        raise ValueError("no valid guide; the rule: children need at least one valid guide")
    _, nearest = cKDTree(roots[members]).query(points, k=1, workers=-1)
    return g_groups[members[np.asarray(nearest, dtype=np.int64)]].astype(np.int32)


def build_guide_mesh(roots: np.ndarray, members: np.ndarray, scale: float, neighbours: int = 12) -> GuideMesh:
    """The guide mesh of the roots ``roots[members]`` (G', 3 float64); ``scale``: the size tolerances use."""
    guides, pos = _merge_coincident(roots, members, COINCIDENT_ROOT_REL * scale)
    m = len(guides)
    tree = cKDTree(pos)
    k = min(max(TRIANGLE_NEIGHBOURS, neighbours, 6), m - 1)
    if k >= 1:
        dist, nn = tree.query(pos, k=k + 1)
        dist, nn = dist.reshape(m, k + 1)[:, 1:], np.asarray(nn, np.int64).reshape(m, k + 1)
        # each root itself comes first (the roots are distinct after merging): drop it
        nn = nn[:, 1:]
        snap2 = (SNAP_REL * dist[:, 0]) ** 2
        reach = dist[:, min(5, k - 1)]
    else:
        nn = np.zeros((m, 0), np.int64)
        snap2 = np.full(m, np.inf)
        reach = np.full(m, np.inf)
    cand = _candidate_triangles(pos, nn[:, :TRIANGLE_NEIGHBOURS])
    tris, centers, r2, tri_normals = _triangles(tree, pos, cand, reach)
    # Gabriel edges among the nearest, plus every mesh triangle's edges
    kt = min(TRIANGLE_NEIGHBOURS, nn.shape[1])
    edges = _unique_rows(
        np.sort(np.column_stack([np.repeat(np.arange(m), kt), nn[:, :kt].ravel()]), axis=1), m
    )
    if len(edges):
        ends = np.column_stack([edges, np.full(len(edges), -1, np.int64)])
        mid = 0.5 * (pos[edges[:, 0]] + pos[edges[:, 1]])
        half2 = 0.25 * np.sum((pos[edges[:, 1]] - pos[edges[:, 0]]) ** 2, axis=1)
        edges = edges[_empty_circles(tree, pos, ends, mid, half2, np.zeros((len(edges), 3)))[0]]
    edges = _unique_rows(np.vstack([edges, tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [0, 2]]]), m)
    # what a child tries, by its nearest guide: around its nearest roots and its mesh neighbours
    kc = min(neighbours, m) - 1
    near = np.column_stack(
        [np.repeat(np.arange(m), kc + 1), np.column_stack([np.arange(m), nn[:, :kc]]).ravel()]
    )
    near = _unique_rows(np.vstack([near, edges, edges[:, ::-1]]), m)
    # by increasing circumradius (then id), so that the first containing triangle is the one chosen
    rank = np.empty(len(tris), dtype=np.int64)
    rank[np.lexsort((np.arange(len(tris)), r2))] = np.arange(len(tris))
    cand_tri_offsets, cand_tri_ids = _around(near, tris, m, rank)
    cand_edge_offsets, cand_edge_ids = _around(near, edges, m)
    origin, cell, dims, cell_start, cell_items = _grid(pos, np.median(dist[:, 0]) if k >= 1 else 1.0)
    return GuideMesh(
        guides,
        pos,
        np.ascontiguousarray(tris),
        np.ascontiguousarray(r2),
        np.ascontiguousarray(np.column_stack([centers, r2 * (1 + 1e-9)])),
        np.ascontiguousarray(tri_normals),
        np.ascontiguousarray(edges),
        cand_tri_offsets,
        cand_tri_ids,
        cand_edge_offsets,
        cand_edge_ids,
        snap2,
        origin,
        cell,
        dims,
        cell_start,
        cell_items,
    )


def _weights_in_mesh(mesh: GuideMesh, points: np.ndarray, normals: np.ndarray, out_idx, out_w) -> None:
    """Write the guide indices (N, 3) int32 and weights (N, 3) float32 of N children of one group's mesh."""
    multistrand_kernel(
        points,
        normals,
        mesh.pos,
        mesh.origin,
        mesh.cell,
        mesh.dims,
        mesh.cell_start,
        mesh.cell_items,
        mesh.triangles,
        mesh.balls,
        mesh.cand_tri_offsets,
        mesh.cand_tri_ids,
        mesh.edges,
        mesh.cand_edge_offsets,
        mesh.cand_edge_ids,
        mesh.snap2,
        mesh.guides,
        NEAR_REL,
        BARY_EPS,
        out_idx,
        out_w,
    )


def _merge_coincident(roots: np.ndarray, members: np.ndarray, tol: float):
    """(global indices (G',) int64, positions (G', 3) float64): roots within tol merged into the lowest."""
    pos = roots[members]
    if len(members) > 1 and tol > 0:
        pairs = cKDTree(pos).query_pairs(tol, output_type="ndarray")
        if len(pairs):
            m = len(members)
            graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
            _, label = connected_components(graph, directed=False)
            first = np.full(label.max() + 1, m, dtype=np.int64)
            np.minimum.at(first, label, np.arange(m))
            keep = np.unique(first)
            members, pos = members[keep], pos[keep]
    return members.astype(np.int64), np.ascontiguousarray(pos, dtype=np.float64)


def _candidate_triangles(pos: np.ndarray, nn: np.ndarray) -> np.ndarray:
    """(T, 3) int64 candidate triangles (rows sorted, lexicographic) of roots pos (G, 3), nearest nn (G, K).

    Each root with every pair of its K nearest, and the faces of the 3D Delaunay tetrahedralization.
    """
    m, k = nn.shape
    cand = [np.zeros((0, 3), np.int64)]
    if k >= 2:
        first, second = np.triu_indices(k, 1)
        cand.append(
            np.column_stack(
                [np.repeat(np.arange(m), len(first)), nn[:, first].ravel(), nn[:, second].ravel()]
            )
        )
    if m > k + 1:
        cand.append(_delaunay_faces(pos))
    return _unique_rows(np.sort(np.vstack(cand), axis=1), m)


def _triangles(tree: cKDTree, pos: np.ndarray, tris: np.ndarray, reach: np.ndarray):
    """Mesh triangles (T, 3) int64 (rows sorted, lexicographic), centres (T, 3), r2 (T,), normals (T, 3).

    From the candidates ``tris``: not flat, circumradius within :data:`MAX_CIRCUMRADIUS_REL` of the
    corners' ``reach`` (G,) (distance to the 6th nearest root), then no two overlapping (see
    :func:`hairtool.kernels.weights.manifold_kernel`).
    """
    m = len(pos)
    t = len(tris)
    centers = np.empty((t, 3))
    r2 = np.empty(t)
    normals = np.empty((t, 3))
    flatness = np.empty(t)
    if t:
        circumballs_kernel(pos, tris, centers, r2, normals, flatness)
        # not flat, not huge for the local spacing
        keep = (flatness >= MIN_FLATNESS) & (r2 <= (MAX_CIRCUMRADIUS_REL * reach[tris].max(axis=1)) ** 2)
        tris, centers, r2, normals = tris[keep], centers[keep], r2[keep], normals[keep]
        empty, margin = _empty_circles(tree, pos, tris, centers, r2, normals)
        # no two overlapping: empty circles greedily by margin (then circumradius, id), then the
        # nearly empty ones where they close a hole
        t = len(tris)
        edges = np.vstack([tris[:, [1, 2]], tris[:, [0, 2]], tris[:, [0, 1]]])
        unique, edge_id = _sorted_unique(edges[:, 0] * m + edges[:, 1], inverse=True)
        ids = np.arange(t)
        order = np.lexsort((ids, r2, -margin))
        fill = order[~empty[order] & (margin[order] >= -FILL_MARGIN)]
        keep = np.zeros(t, dtype=bool)
        manifold_kernel(
            pos,
            tris,
            np.ascontiguousarray(edge_id.reshape(3, t).T, dtype=np.int64),
            order[empty[order]].astype(np.int64),
            fill.astype(np.int64),
            len(unique),
            keep,
        )
        tris, centers, r2, normals = tris[keep], centers[keep], r2[keep], normals[keep]
    return tris, centers, r2, normals


def _delaunay_faces(pos: np.ndarray) -> np.ndarray:
    """(F, 3) int64 faces of the roots' 3D Delaunay tetrahedralization, joggled ('QJ').

    Joggling keeps Qhull fast on cospherical and coplanar roots (its default 'Qz' takes seconds for
    2000 roots on a sphere); the joggle (~1e-11 relative) only changes near-ties, whose triangles
    the nearest-root triples supply.
    """
    try:
        simplices = Delaunay(pos, qhull_options="QJ").simplices.astype(np.int64)
    except (QhullError, ValueError):
        return np.zeros((0, 3), np.int64)
    return np.vstack(
        [simplices[:, [0, 1, 2]], simplices[:, [0, 1, 3]], simplices[:, [0, 2, 3]], simplices[:, [1, 2, 3]]]
    )


def _sorted_unique(key: np.ndarray, inverse: bool = False):
    """Sorted unique values of an int64 array (and the inverse map): by sorting, which for large
    arrays is many times faster than numpy's hash-based np.unique."""
    order = np.argsort(key, kind="stable") if inverse else None
    ordered = key[order] if inverse else np.sort(key)
    first = np.ones(len(ordered), dtype=bool)
    first[1:] = ordered[1:] != ordered[:-1]
    unique = ordered[first]
    if not inverse:
        return unique
    inv = np.empty(len(key), dtype=np.int64)
    inv[order] = np.cumsum(first) - 1
    return unique, inv


def _unique_rows(rows: np.ndarray, m: int) -> np.ndarray:
    """Unique rows (lexicographic) of an int64 array of values in [0, m), up to 3 columns."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) == 0:
        return rows.reshape(0, rows.shape[1])
    key = np.zeros(len(rows), dtype=np.int64)
    for c in range(rows.shape[1]):
        key = key * m + rows[:, c]
    key = _sorted_unique(key)
    out = np.empty((len(key), rows.shape[1]), dtype=np.int64)
    for c in range(rows.shape[1] - 1, -1, -1):
        out[:, c] = key % m
        key = key // m
    return out


def _around(near: np.ndarray, simplices: np.ndarray, m: int, rank: np.ndarray | None = None):
    """CSR (offsets (m + 1,), ids) of the simplices incident to any root ``near[:, 1]`` of ``near[:, 0]``.

    Each root's list is in increasing ``rank`` (T,) of the simplices (None: by id).
    """
    t = max(len(simplices), 1)
    vertex = simplices.ravel()
    owner = np.repeat(np.arange(len(simplices), dtype=np.int64), simplices.shape[1])
    order = np.argsort(vertex, kind="stable")
    inc_offsets = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(vertex, minlength=m), out=inc_offsets[1:])
    inc_ids = owner[order]
    # expand each (g, c) into (g, a simplex incident to c), deduplicated and ordered by rank
    counts = inc_offsets[near[:, 1] + 1] - inc_offsets[near[:, 1]]
    g = np.repeat(near[:, 0], counts)
    start = np.repeat(inc_offsets[near[:, 1]] - np.cumsum(counts) + counts, counts)
    ids = inc_ids[start + np.arange(len(g))] if len(g) else np.zeros(0, np.int64)
    if rank is not None:
        ids = rank[ids]
    key = _sorted_unique(g * t + ids)
    g, ids = key // t, key % t
    if rank is not None:
        ids = np.argsort(rank)[ids]
    offsets = np.zeros(m + 1, dtype=np.int64)
    np.cumsum(np.bincount(g, minlength=m), out=offsets[1:])
    return offsets, np.ascontiguousarray(ids)


def _grid(pos: np.ndarray, spacing: float):
    """The roots binned: (origin (3,), cell, dims (3,) int64, cell_start (C + 1,), cell_items (G,))."""
    lo = pos.min(axis=0)
    extent = pos.max(axis=0) - lo
    cell = GRID_CELL_SPACINGS * spacing
    if not cell > 0:
        cell = max(float(extent.max()), 1.0)
    while np.prod(np.floor(extent / cell) + 1) > GRID_MAX_CELLS:
        cell *= 2.0
    dims = (np.floor(extent / cell) + 1).astype(np.int64)
    ijk = np.minimum(np.floor((pos - lo) / cell).astype(np.int64), dims - 1)
    cid = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    cell_items = np.argsort(cid, kind="stable").astype(np.int64)
    cell_start = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(cid, minlength=int(np.prod(dims))), out=cell_start[1:])
    return np.ascontiguousarray(lo, dtype=np.float64), float(cell), dims, cell_start, cell_items


def _empty_circles(tree, pos, simplices, centers, r2, normals):
    """(empty (T,) bool, margin (T,) float64) of each triangle's circumcircle / edge's diametral ball.

    See :func:`hairtool.kernels.weights.empty_circle_kernel`. The roots nearest each centre are
    fetched 4 at a time, then 16, ...: a simplex is decided once a root lies strictly inside, or once
    the fetched list reaches beyond the roots that can count (sqrt(2) r for a triangle: the
    cylinder's reach; r for an edge).
    """
    t = len(simplices)
    empty = np.zeros(t, dtype=bool)
    margin = np.zeros(t, dtype=np.float64)
    if t == 0:
        return empty, margin
    simplices = np.ascontiguousarray(simplices, dtype=np.int64)
    reach = np.where(simplices[:, 2] >= 0, np.sqrt(2.0), 1.0)
    bound = np.sqrt(r2) * reach * (1.0 + TIE_REL) * (1.0 + 1e-12)
    todo = np.arange(t)
    k = min(4, len(pos))
    while len(todo):
        dist, idx = tree.query(centers[todo], k=k)
        dist = np.asarray(dist).reshape(len(todo), k)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(todo), k)
        complete = (dist[:, -1] > bound[todo]) | (k >= len(pos))
        idx[dist > bound[todo, None]] = -1
        e = np.zeros(len(todo), dtype=bool)
        mg = np.zeros(len(todo), dtype=np.float64)
        empty_circle_kernel(
            pos,
            simplices[todo],
            np.ascontiguousarray(centers[todo]),
            np.ascontiguousarray(r2[todo]),
            np.ascontiguousarray(normals[todo]),
            np.ascontiguousarray(idx),
            TIE_REL,
            e,
            mg,
        )
        empty[todo], margin[todo] = e, mg
        # undecided: empty or nearly so (a hole filler) so far, but the list may not reach far enough
        todo = todo[(e | (mg >= -FILL_MARGIN)) & ~complete]
        k = min(4 * k, len(pos))
    return empty, margin


def _diagonal(points: np.ndarray) -> float:
    if len(points) == 0:
        return 0.0
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def _rows3(a: np.ndarray, name: str, finite: bool = True) -> np.ndarray:
    """``a`` as a contiguous (N, 3) float64 array, checked."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} has shape {a.shape}; the rule: (N, 3)")
    if finite:
        _check_finite(a, np.arange(len(a)), name)
    return np.ascontiguousarray(a)


def _check_finite(a: np.ndarray, rows: np.ndarray, name: str) -> None:
    """Raise naming the first row of ``a`` (row ``rows[i]`` of ``name``) with a non-finite coordinate."""
    if np.isfinite(a.sum()):
        return
    finite = np.isfinite(a).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise ValueError(f"{name}[{int(rows[bad])}] is {a[bad].tolist()}; the rule: finite coordinates")


def _groups(a: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != (n,):
        raise ValueError(f"{name} has shape {a.shape}; the rule: ({n},)")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} has dtype {a.dtype}; the rule: integer groups")
    return a.astype(np.int64)


def _valid(valid_guides: np.ndarray | None, roots: np.ndarray) -> np.ndarray:
    if valid_guides is None:
        return np.ones(len(roots), dtype=bool)
    v = np.asarray(valid_guides)
    if v.shape != (len(roots),):
        raise ValueError(f"valid_guides has shape {v.shape}; the rule: ({len(roots)},)")
    return v.astype(bool)
