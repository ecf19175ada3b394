"""Self-check of the bundled sample groom's generator (build functions only, no USD)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hairtool.curves import Basis  # noqa: E402

# The spec the generator promises (independent of the module's own constants).
CENTER = np.array([0.0, 160.0, 0.0])
RADII = np.array([8.0, 10.0, 9.5])
LENGTH_RANGE = (8.0 * 0.85, 25.0 * 1.15)


def _load():
    spec = importlib.util.spec_from_file_location(
        "make_sample_groom", ROOT / "sample_assets" / "make_sample_groom.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_sample_groom", module)
    spec.loader.exec_module(module)
    return module


msg = _load()


@pytest.fixture(scope="module")
def groom():
    return msg.build_sample_groom()


@pytest.fixture(scope="module")
def animation(groom):
    return msg.build_head_turn_animation(groom, frames=240, fps=24)


def _ellipsoid(points, offset=0.0):
    q = (np.asarray(points, np.float64) - CENTER) / (RADII + offset)
    return np.einsum("ij,ij->i", q, q)


def _arc_lengths(curves):
    return np.array(
        [
            np.linalg.norm(np.diff(curves.curve(i).astype(np.float64), axis=0), axis=1).sum()
            for i in range(curves.num_curves)
        ]
    )


def _point_triangle_distance(p, a, b, c):
    """Distance from points p (N, 3) to triangles (a, b, c) (N, 3 each), exact."""
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n2 = np.einsum("ij,ij->i", n, n)
    ap = p - a
    # Barycentric coordinates of the projection onto the plane.
    v = np.einsum("ij,ij->i", np.cross(ap, ac), n) / n2
    w = np.einsum("ij,ij->i", np.cross(ab, ap), n) / n2
    inside = (v >= 0) & (w >= 0) & (v + w <= 1)
    plane = np.abs(np.einsum("ij,ij->i", ap, n)) / np.sqrt(n2)

    def seg(p, s0, s1):
        d = s1 - s0
        t = np.clip(np.einsum("ij,ij->i", p - s0, d) / np.einsum("ij,ij->i", d, d), 0.0, 1.0)
        return np.linalg.norm(p - (s0 + t[:, None] * d), axis=1)

    edge = np.minimum(np.minimum(seg(p, a, b), seg(p, b, c)), seg(p, c, a))
    return np.where(inside, plane, edge)


def test_scalp(groom):
    s = groom.scalp
    f = s.num_triangles
    assert 1000 <= f <= 10000
    assert s.vertices.dtype == np.float32 and s.triangles.dtype == np.int32
    assert s.uvs.shape == (f, 3, 2) and s.uvs.dtype == np.float32
    assert s.normals.shape == (f, 3, 3) and s.normals.dtype == np.float32
    np.testing.assert_array_equal(s.face_ids, np.arange(f))
    np.testing.assert_array_equal(s.mesh_ids, np.zeros(f))
    assert s.mesh_names == ("/Groom/scalp",)
    # Vertices on the ellipsoid, the cap cut below the hairline and open at the face.
    np.testing.assert_allclose(_ellipsoid(s.vertices), 1.0, atol=1e-5)
    v = s.vertices.astype(np.float64)
    assert v[:, 1].max() > CENTER[1] + 9.9 and v[:, 1].min() > CENTER[1] - 5.0
    assert not np.any((v[:, 2] > 6.0) & (np.abs(v[:, 0]) < 3.0) & (v[:, 1] < CENTER[1] + 4.0))  # no face
    # Counter-clockwise seen from outside; unit normals that agree with the faces.
    centroids = s.corners.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", s.face_normals, centroids - CENTER) > 0)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=2), 1.0, atol=1e-6)
    assert np.all(np.einsum("ikj,ij->ik", s.normals, s.face_normals) > 0.9)
    # UVs in [0, 1]^2, every UV triangle positively oriented (no seam crossing, no folds).
    assert s.uvs.min() >= 0.0 and s.uvs.max() <= 1.0
    e1, e2 = s.uvs[:, 1] - s.uvs[:, 0], s.uvs[:, 2] - s.uvs[:, 0]
    assert np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] > 0)


def test_groom_metadata(groom):
    assert groom.up_axis == "Y" and groom.meters_per_unit == 0.01
    g = groom.guides
    assert g.num_curves == 300
    assert g.points.shape == (g.num_points, 3) and g.points.dtype == np.float32
    assert g.counts.dtype == np.int32 and int(g.counts.sum()) == g.num_points
    assert g.basis.dtype == np.int8 and np.all(g.basis == Basis.LINEAR)
    assert g.counts.min() >= 12 and g.counts.max() <= 24
    assert len(np.unique(g.counts)) >= 8  # variable counts
    uv = g.primvars["rootUV"]
    assert uv.interpolation == "uniform" and uv.type_name == "texCoord2f[]"
    assert uv.values.shape == (g.num_curves, 2) and uv.values.dtype == np.float32
    assert uv.values.min() >= 0.0 and uv.values.max() <= 1.0
    assert msg.build_guides(groom.scalp, num_guides=50, seed=1).num_curves == 50


def test_roots_on_scalp(groom):
    s, roots = groom.scalp, groom.guides.roots.astype(np.float64)
    corners = s.corners.astype(np.float64)
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2)
    near = cKDTree(corners.mean(axis=1)).query_ball_point(roots, r=float(edges.max()))
    pairs = np.array([(i, t) for i, ts in enumerate(near) for t in ts])
    d = _point_triangle_distance(roots[pairs[:, 0]], *(corners[pairs[:, 1], k] for k in range(3)))
    nearest = np.full(len(roots), np.inf)
    np.minimum.at(nearest, pairs[:, 0], d)
    assert nearest.max() < 1e-4


def test_strands_outside_head(groom):
    g = groom.guides
    is_root = np.zeros(g.num_points, dtype=bool)
    is_root[g.offsets[:-1]] = True
    value = _ellipsoid(g.points)
    assert value[is_root].min() > 0.99  # on the (chordal) scalp, a hair inside the ellipsoid
    assert value[~is_root].min() >= 1.0 - 1e-6


def test_lengths(groom):
    g = groom.guides
    lengths = _arc_lengths(g)
    assert lengths.min() >= LENGTH_RANGE[0] and lengths.max() <= LENGTH_RANGE[1]
    z = g.roots[:, 2]
    front, back = lengths[z > np.quantile(z, 0.8)], lengths[z < np.quantile(z, 0.2)]
    assert front.mean() < 12.0 and back.mean() > 20.0
    # Longer strands have more points.
    assert np.corrcoef(lengths, g.counts)[0, 1] > 0.9


def test_parting(groom):
    g = groom.guides
    assert g.group_names == ("/Groom/guides/left", "/Groom/guides/right")
    left, right = g.group_ids == 0, g.group_ids == 1
    assert left.sum() > 50 and right.sum() > 50 and left.sum() + right.sum() == g.num_curves
    roots = g.roots
    assert np.all(roots[left, 0] > 0.0) and np.all(roots[right, 0] < 0.0)
    tips = g.points[g.offsets[1:] - 1]
    top = roots[:, 1] > CENTER[1] + 7.0  # along the parting, strands fall to their own side
    assert np.all(tips[top & left, 0] > roots[top & left, 0])
    assert np.all(tips[top & right, 0] < roots[top & right, 0])
    for grp in (0, 1):  # the groups select cleanly
        sub = g.group(grp)
        assert sub.num_curves == int((g.group_ids == grp).sum())


def test_widths(groom):
    g = groom.guides
    w = g.widths
    assert w.shape == (g.num_points,) and w.dtype == np.float32
    assert np.all(w > 0)
    np.testing.assert_allclose(w[g.offsets[:-1]], 0.008, rtol=1e-5)
    np.testing.assert_allclose(w[g.offsets[1:] - 1], 0.002, rtol=1e-5)
    step = np.diff(w)
    inside = np.ones(len(step), dtype=bool)
    inside[g.offsets[1:-1] - 1] = False  # across a curve boundary
    assert np.all(step[inside] < 0)


def test_curl_and_droop(groom):
    g = groom.guides
    tips = g.points[g.offsets[1:] - 1].astype(np.float64)
    roots = g.roots.astype(np.float64)
    assert np.mean(tips[:, 1] < roots[:, 1]) > 0.95  # gravity
    # Curl: mean turning angle between segments over the last third of each strand; the
    # helix grows toward the tip and is strong on about a third of the strands.
    turning = []
    for i in range(g.num_curves):
        d = np.diff(g.curve(i).astype(np.float64), axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        angles = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", d[1:], d[:-1]), -1.0, 1.0)))
        turning.append(angles[2 * len(angles) // 3 :].mean())
    turning = np.array(turning)
    assert 0.2 < np.mean(turning > 25.0) < 0.5
    assert np.mean(turning < 15.0) > 0.4


def test_deterministic(groom):
    a, b = groom.guides, msg.build_sample_groom().guides
    for name in ("points", "counts", "basis", "widths", "group_ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.primvars["rootUV"].values, b.primvars["rootUV"].values)
    other = msg.build_sample_groom(seed=8).guides
    assert other.num_points != a.num_points or not np.array_equal(other.points, a.points)


def test_animation(groom, animation):
    g = groom.guides
    assert sorted(animation) == [float(f) for f in range(1, 241)]
    for pts in animation.values():
        assert pts.shape == g.points.shape and pts.dtype == g.points.dtype
    np.testing.assert_array_equal(animation[1.0], g.points)
    is_root = np.zeros(g.num_points, dtype=bool)
    is_root[g.offsets[:-1]] = True
    inner = np.ones(g.num_points - 1, dtype=bool)
    inner[g.offsets[1:-1] - 1] = False
    rest_seg = np.linalg.norm(np.diff(g.points.astype(np.float64), axis=0), axis=1)[inner]
    tip = g.offsets[1:] - 1
    for frame in (30.0, 61.0, 121.0, 181.0, 240.0):
        pts = animation[frame].astype(np.float64)
        head = float(msg.head_turn_angle(frame))
        # Into the head's frame: roots are back at rest (on the scalp), no point is inside.
        local = msg._rotate_y(pts, -head)
        np.testing.assert_allclose(local[is_root], g.points[is_root], atol=1e-3)
        assert _ellipsoid(local[~is_root]).min() >= 1.0 - 1e-6
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)[inner]
        assert np.all(np.abs(seg / rest_seg - 1.0) < 0.1)
    assert abs(np.degrees(msg.head_turn_angle(61.0)) - 35.0) < 1e-9
    # The tips lag behind the head while it turns.
    local30 = msg._rotate_y(animation[30.0].astype(np.float64), -float(msg.head_turn_angle(30.0)))
    moved = np.linalg.norm(local30[tip] - g.points[tip], axis=1)
    assert np.median(moved) > 0.5


def test_the_sample_has_a_head_and_names_its_scalp(tmp_path):
    """A head around the scalp (the first picture reads as hair on a head); the guides name their
    scalp (``hairtool:scalp``), so two meshes need no --scalp; without that name they are ambiguous."""
    from pxr import Usd, UsdGeom

    from hairtool.errors import UsageError
    from hairtool.usd import read_groom

    sample = ROOT / "sample_assets" / "sample_groom.usda"
    stage = Usd.Stage.Open(str(sample))
    assert stage.GetPrimAtPath("/Groom/head").IsA(UsdGeom.Mesh)
    groom, _ = read_groom(sample)
    assert groom.scalp.mesh_names == ("/Groom/scalp",)
    plain = tmp_path / "plain.usda"  # a copy without the relationship (the sample's layer untouched)
    stage.Export(str(plain))
    copy = Usd.Stage.Open(str(plain))
    copy.GetPrimAtPath("/Groom/guides").RemoveProperty("hairtool:scalp")
    copy.Save()
    with pytest.raises(UsageError, match="2 Mesh prims"):
        read_groom(plain)
    assert read_groom(plain, scalp=["/Groom/scalp"])[0].scalp.mesh_names == ("/Groom/scalp",)
