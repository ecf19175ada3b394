"""USD reading and writing: every basis/wrap/widths interpolation, transforms, units, up axis, time."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from hairtool.curves import Basis
from hairtool.errors import InputError, UsageError
from hairtool.normalize import varying_counts
from hairtool.usd import read_groom, read_guide_points, write_groom

RNG = np.random.default_rng(3)


def _stage(path, mpu=0.01, up="Y"):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    root = UsdGeom.Xform.Define(stage, "/Groom")
    stage.SetDefaultPrim(root.GetPrim())
    return stage


def _curves(
    stage, path, counts, points, curve_type="linear", basis=None, wrap=None, widths=None, winterp=None
):
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreateTypeAttr(curve_type)
    if basis:
        c.CreateBasisAttr(basis)
    if wrap:
        c.CreateWrapAttr(wrap)
    c.CreateCurveVertexCountsAttr(Vt.IntArray([int(n) for n in counts]))
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    if widths is not None:
        c.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.asarray(widths, np.float32)))
        c.SetWidthsInterpolation(winterp)
    return c


def _quad_scalp(stage, path="/Groom/scalp", st_interp="faceVarying", indexed=False):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([(-5, 0, -5), (-5, 0, 5), (5, 0, 5), (5, 0, -5), (0, 0, -9)])
    m.CreateFaceVertexCountsAttr([4, 3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 0, 3, 4])
    if st_interp:
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, st_interp)
        n = 7 if st_interp == "faceVarying" else 5
        values = [(i / 10.0, 1 - i / 10.0) for i in range(n)]
        if indexed:
            pv.Set(values[:3])
            pv.SetIndices(Vt.IntArray([i % 3 for i in range(n)]))
        else:
            pv.Set(values)
    return m


COMBOS = [
    ("linear", None, "nonperiodic"),
    ("linear", None, "periodic"),
    ("linear", None, "pinned"),
    ("cubic", "bspline", "nonperiodic"),
    ("cubic", "bspline", "pinned"),
    ("cubic", "bspline", "periodic"),
    ("cubic", "catmullRom", "nonperiodic"),
    ("cubic", "catmullRom", "pinned"),
    ("cubic", "catmullRom", "periodic"),
    ("cubic", "bezier", "nonperiodic"),
    ("cubic", "bezier", "periodic"),
]
WIDTH_INTERPS = ["constant", "uniform", "varying", "vertex"]


def _counts_for(basis, wrap):
    if basis == "bezier":
        return [4, 7, 10] if wrap != "periodic" else [3, 6, 9]
    return [4, 6, 8]


@pytest.mark.parametrize(("curve_type", "basis", "wrap"), COMBOS)
@pytest.mark.parametrize("winterp", WIDTH_INTERPS)
def test_round_trip_every_basis_wrap_and_widths(tmp_path, curve_type, basis, wrap, winterp):
    counts = np.array(_counts_for(basis, wrap))
    points = RNG.normal(size=(counts.sum(), 3)).astype(np.float32) + np.array([0, 5, 0], np.float32)
    n_widths = {
        "constant": 1,
        "uniform": len(counts),
        "vertex": int(counts.sum()),
        "varying": int(varying_counts(counts, curve_type, basis or "bspline", wrap).sum()),
    }[winterp]
    widths = RNG.uniform(0.01, 0.1, n_widths)
    stage = _stage(tmp_path / "in.usda")
    curves = _curves(stage, "/Groom/guides", counts, points, curve_type, basis, wrap, widths, winterp)
    # USD's own size for the interpolation agrees with ours where USD is self-consistent
    if not (wrap == "pinned" and winterp == "varying"):
        usd_size = {
            "constant": 1,
            "uniform": curves.ComputeUniformDataSize(Usd.TimeCode.Default()),
            "varying": curves.ComputeVaryingDataSize(Usd.TimeCode.Default()),
            "vertex": curves.ComputeVertexDataSize(Usd.TimeCode.Default()),
        }[winterp]
        assert usd_size == n_widths
    stage.Save()
    groom, _ = read_groom(tmp_path / "in.usda")
    g = groom.guides
    assert g.widths is not None and len(g.widths) == g.num_points
    assert np.isfinite(g.widths).all() and (g.widths > 0).all()
    code = {
        None: Basis.LINEAR,
        "bspline": Basis.BSPLINE,
        "catmullRom": Basis.CATMULL_ROM,
        "bezier": Basis.BEZIER,
    }[basis if curve_type == "cubic" else None]
    assert (g.basis == code).all()
    # wrap normalized: point counts grow exactly as documented, original points kept in order
    extra = {
        ("pinned", Basis.BSPLINE): 4,
        ("pinned", Basis.CATMULL_ROM): 2,
        ("periodic", Basis.BSPLINE): 3,
        ("periodic", Basis.CATMULL_ROM): 3,
        ("periodic", Basis.BEZIER): 1,
        ("periodic", Basis.LINEAR): 1,
    }.get((wrap, code), 0)
    np.testing.assert_array_equal(g.counts, counts + extra)
    for i in range(len(counts)):
        authored = points[counts[:i].sum() : counts[: i + 1].sum()]
        got = g.curve(i)
        pre = {
            ("pinned", Basis.BSPLINE): 2,
            ("pinned", Basis.CATMULL_ROM): 1,
            ("periodic", Basis.CATMULL_ROM): 1,
        }
        p = pre.get((wrap, code), 0)
        np.testing.assert_allclose(got[p : p + len(authored)], authored, rtol=0, atol=1e-6)
        if wrap == "pinned" and extra:
            np.testing.assert_allclose(got[0], authored[0])
            np.testing.assert_allclose(got[-1], authored[-1])
        if wrap == "periodic":
            np.testing.assert_allclose(got[p + len(authored)], authored[0], atol=1e-6)
    # constant/uniform/vertex widths keep their values exactly per point
    if winterp == "constant":
        np.testing.assert_allclose(g.widths, widths[0], rtol=1e-6)
    # write -> read gives the same normalized groom
    write_groom(tmp_path / "out.usdc", groom)
    again, _ = read_groom(tmp_path / "out.usdc")
    np.testing.assert_array_equal(again.guides.counts, g.counts)
    np.testing.assert_array_equal(again.guides.basis, g.basis)
    np.testing.assert_allclose(again.guides.points, g.points, atol=1e-6)
    np.testing.assert_allclose(again.guides.widths, g.widths, rtol=1e-6)
    assert again.meters_per_unit == groom.meters_per_unit and again.up_axis == groom.up_axis


@pytest.mark.parametrize(("curve_type", "basis", "wrap"), COMBOS)
def test_end_points_the_wrap_repeats_are_no_zero_length_segments(tmp_path, curve_type, basis, wrap):
    """Normalization repeats a pinned curve's end points (and wraps a periodic one): not in the data,
    so not findings; a point the data repeats is, once, wherever it is (middle or end)."""
    counts = np.array(_counts_for(basis, wrap))
    points = RNG.normal(size=(counts.sum(), 3)).astype(np.float32)
    stage = _stage(tmp_path / "clean.usda")
    _curves(stage, "/Groom/guides", counts, points, curve_type, basis, wrap)
    stage.Save()
    _, findings = read_groom(tmp_path / "clean.usda")
    assert not [f for f in findings if f.rule == "segment-length"]
    # the second curve repeats a middle point, the third its last one: one segment each
    repeated = points.copy()
    second, third = counts[0], counts[0] + counts[1]
    repeated[second + 4] = repeated[second + 3]
    repeated[third + counts[2] - 1] = repeated[third + counts[2] - 2]
    stage = _stage(tmp_path / "repeated.usda")
    _curves(stage, "/Groom/guides", counts, repeated, curve_type, basis, wrap)
    stage.Save()
    _, findings = read_groom(tmp_path / "repeated.usda")
    seg = [f for f in findings if f.rule == "segment-length"]
    assert len(seg) == 1 and seg[0].examples == [1, 2] and seg[0].count == 2, seg
    assert seg[0].message == "2 zero-length segments (repeated points) in 2 strands"


def test_primvars_carried_through(tmp_path):
    stage = _stage(tmp_path / "in.usda")
    counts = [3, 4]
    c = _curves(stage, "/Groom/guides", counts, RNG.normal(size=(7, 3)))
    api = UsdGeom.PrimvarsAPI(c)
    api.CreatePrimvar("rootUV", Sdf.ValueTypeNames.TexCoord2fArray, "uniform").Set([(0.1, 0.2), (0.3, 0.4)])
    api.CreatePrimvar("mass", Sdf.ValueTypeNames.FloatArray, "vertex").Set(list(np.arange(7.0)))
    api.CreatePrimvar("tone", Sdf.ValueTypeNames.Float, "constant").Set(0.5)
    pv = api.CreatePrimvar("clump", Sdf.ValueTypeNames.IntArray, "uniform")
    pv.Set([7, 9])
    pv.SetIndices(Vt.IntArray([1, 0]))
    stage.Save()
    groom, _ = read_groom(tmp_path / "in.usda")
    pvs = groom.guides.primvars
    np.testing.assert_allclose(pvs["rootUV"].values, [[0.1, 0.2], [0.3, 0.4]], atol=1e-7)
    np.testing.assert_array_equal(pvs["clump"].values, [9, 7])  # indices flattened
    np.testing.assert_allclose(pvs["mass"].values, np.arange(7.0))
    assert pvs["tone"].interpolation == "constant"
    write_groom(tmp_path / "out.usda", groom)
    again, _ = read_groom(tmp_path / "out.usda")
    for name in ("rootUV", "clump", "mass"):
        np.testing.assert_allclose(again.guides.primvars[name].values, pvs[name].values, atol=1e-7)
        assert again.guides.primvars[name].interpolation == pvs[name].interpolation


def test_world_transform_applied_and_widths_scaled(tmp_path):
    stage = _stage(tmp_path / "in.usda")
    xf = UsdGeom.Xform.Define(stage, "/Groom/rig")
    m = Gf.Matrix4d().SetScale(2.0) * Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 1, 0), 90))
    m = m * Gf.Matrix4d().SetTranslate(Gf.Vec3d(10, 20, 30))
    xf.AddTransformOp().Set(m)
    pts = np.array([[1, 0, 0], [1, 1, 0], [1, 2, 0]], np.float32)
    _curves(stage, "/Groom/rig/guides", [3], pts, widths=[0.1], winterp="constant")
    stage.Save()
    groom, _ = read_groom(tmp_path / "in.usda")
    mat = np.array(m).reshape(4, 4)
    expected = pts @ mat[:3, :3] + mat[3, :3]
    np.testing.assert_allclose(groom.guides.points, expected, atol=1e-5)
    np.testing.assert_allclose(groom.guides.widths, 0.2, rtol=1e-6)


def test_units_and_up_axis_conversion(tmp_path):
    pts = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2]], np.float32)  # straight up in a Z-up stage
    stage = _stage(tmp_path / "z.usda", mpu=1.0, up="Z")
    _curves(stage, "/Groom/guides", [3], pts, widths=[0.001], winterp="constant")
    stage.Save()
    kept, _ = read_groom(tmp_path / "z.usda")
    assert kept.up_axis == "Z" and kept.meters_per_unit == 1.0
    np.testing.assert_allclose(kept.guides.points, pts)
    cm_y, _ = read_groom(tmp_path / "z.usda", meters_per_unit=0.01, up_axis="Y")
    assert cm_y.up_axis == "Y" and cm_y.meters_per_unit == 0.01
    np.testing.assert_allclose(cm_y.guides.points, [[0, 0, 0], [0, 100, 0], [0, 200, 0]], atol=1e-4)
    np.testing.assert_allclose(cm_y.guides.widths, 0.1, rtol=1e-5)
    # writing keeps the (converted) stage metadata
    write_groom(tmp_path / "y.usda", cm_y)
    out = Usd.Stage.Open(str(tmp_path / "y.usda"))
    assert UsdGeom.GetStageUpAxis(out) == "Y" and UsdGeom.GetStageMetersPerUnit(out) == 0.01


def test_time_samples_read_and_written(tmp_path):
    stage = _stage(tmp_path / "anim.usda")
    c = _curves(stage, "/Groom/guides", [3], np.zeros((3, 3)))
    c.GetPointsAttr().Clear()
    frames = {}
    for t in (1.0, 2.0, 3.0):
        p = np.array([[t, 0, 0], [t, 1, 0], [t, 2, 0]], np.float32)
        c.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
        frames[t] = p
    stage.Save()
    groom, _ = read_groom(tmp_path / "anim.usda")
    assert groom.time_codes == (1.0, 2.0, 3.0)
    np.testing.assert_allclose(groom.guides.points, frames[1.0])  # default time: earliest sample
    series = read_guide_points(tmp_path / "anim.usda", ["/Groom/guides"], [1.0, 2.0, 3.0])
    for t, got in zip((1.0, 2.0, 3.0), series):
        np.testing.assert_allclose(got, frames[t])
    write_groom(tmp_path / "out.usdc", groom, points_by_time=dict(zip(groom.time_codes, series)))
    again = Usd.Stage.Open(str(tmp_path / "out.usdc"))
    attr = UsdGeom.BasisCurves(again.GetPrimAtPath("/Groom/guides")).GetPointsAttr()
    assert list(attr.GetTimeSamples()) == [1.0, 2.0, 3.0]
    np.testing.assert_allclose(np.asarray(attr.Get(2.0)), frames[2.0])


@pytest.mark.parametrize(
    ("st_interp", "indexed"),
    [("faceVarying", False), ("faceVarying", True), ("vertex", False), (None, False)],
)
def test_scalp_triangulated_with_uvs(tmp_path, st_interp, indexed):
    stage = _stage(tmp_path / "in.usda")
    _quad_scalp(stage, st_interp=st_interp, indexed=indexed)
    _curves(stage, "/Groom/guides", [2], [[0, 0, 0], [0, 1, 0]])
    stage.Save()
    groom, findings = read_groom(tmp_path / "in.usda")
    s = groom.scalp
    assert s.num_triangles == 3  # quad -> 2, triangle -> 1
    np.testing.assert_array_equal(s.face_ids, [0, 0, 1])
    assert np.allclose(s.face_normals, [0, 1, 0])  # counter-clockwise seen from +Y
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=2), 1.0, atol=1e-6)
    if st_interp is None:
        assert s.uvs is None
        assert any(f.rule == "scalp-uvs" for f in findings)
    else:
        assert s.uvs.shape == (3, 3, 2)
        if st_interp == "faceVarying" and not indexed:
            # corners of the second triangle of the quad are face-vertices 0, 2, 3
            np.testing.assert_allclose(s.uvs[1], [[0.0, 1.0], [0.2, 0.8], [0.3, 0.7]], atol=1e-6)


def test_left_handed_mesh_is_rewound(tmp_path):
    stage = _stage(tmp_path / "in.usda")
    m = _quad_scalp(stage, st_interp=None)
    m.CreateOrientationAttr("leftHanded")
    _curves(stage, "/Groom/guides", [2], [[0, 0, 0], [0, 1, 0]])
    stage.Save()
    groom, _ = read_groom(tmp_path / "in.usda")
    assert np.allclose(groom.scalp.face_normals, [0, -1, 0])  # leftHanded: the outside is -Y


def test_prim_selection_rules(tmp_path):
    stage = _stage(tmp_path / "two.usda")
    _curves(stage, "/Groom/a", [2], [[0, 0, 0], [0, 1, 0]])
    _curves(stage, "/Groom/b", [2], [[1, 0, 0], [1, 1, 0]])
    _quad_scalp(stage)
    stage.Save()
    with pytest.raises(UsageError, match=r"(?s)2 BasisCurves prims.*/Groom/a.*/Groom/b"):
        read_groom(tmp_path / "two.usda")
    groom, _ = read_groom(tmp_path / "two.usda", guides=["/Groom/b", "/Groom/a"])
    assert groom.guides.group_names == ("/Groom/b", "/Groom/a")
    np.testing.assert_array_equal(groom.guides.group_ids, [0, 1])
    # named prims that are not usable: a usage error (exit 2) with the nearest prim of the type
    with pytest.raises(UsageError, match=r"/Groom/nope: no such prim \(--guides /Groom/nope\)"):
        read_groom(tmp_path / "two.usda", guides=["/Groom/nope"])
    with pytest.raises(UsageError, match=r"is a Mesh, not a BasisCurves, and holds none"):
        read_groom(tmp_path / "two.usda", guides=["/Groom/scalp"])
    with pytest.raises(UsageError, match=r"did you mean /Groom/scalp\?"):
        read_groom(tmp_path / "two.usda", guides=["/Groom/a"], scalp=["/Groom/scalpp"])
    with pytest.raises(UsageError, match=r"not an absolute prim path.*did you mean /Groom/b\?"):
        read_groom(tmp_path / "two.usda", guides=["Groom/b"])
    with pytest.raises(UsageError, match=r"names a property, not a prim.*did you mean /Groom/a\?"):
        read_groom(tmp_path / "two.usda", guides=["/Groom/a.points"])
    with pytest.raises(
        UsageError, match=r"not a valid prim path.*BasisCurves prims here: /Groom/a, /Groom/b"
    ):
        read_groom(tmp_path / "two.usda", guides=["/x y z"])
    with pytest.raises(UsageError, match=r"/Groom/a/x: no such prim.*did you mean /Groom/a\?"):
        read_guide_points(tmp_path / "two.usda", ["/Groom/a/x"], [0.0])
    # a stage without curves is invalid input (exit 3), not a usage error
    _stage(tmp_path / "empty.usda").Save()
    with pytest.raises(InputError, match="holds no BasisCurves prim"):
        read_groom(tmp_path / "empty.usda")
    # siblings under a curves-only parent are one groom's groups
    stage = _stage(tmp_path / "groups.usda")
    UsdGeom.Scope.Define(stage, "/Groom/hair")
    _curves(stage, "/Groom/hair/front", [2], [[0, 0, 0], [0, 1, 0]])
    _curves(stage, "/Groom/hair/back", [2], [[1, 0, 0], [1, 1, 0]])
    _quad_scalp(stage)
    stage.Save()
    groom, _ = read_groom(tmp_path / "groups.usda")
    assert groom.guides.group_names == ("/Groom/hair/front", "/Groom/hair/back")
    # several meshes: ambiguous, unless named
    _quad_scalp(stage, "/Groom/band")
    stage.Save()
    with pytest.raises(UsageError, match="--scalp"):
        read_groom(tmp_path / "groups.usda")
    groom, _ = read_groom(tmp_path / "groups.usda", scalp=["/Groom/scalp", "/Groom/band"])
    assert groom.scalp.mesh_names == ("/Groom/scalp", "/Groom/band")
    assert groom.scalp.num_triangles == 6


def test_write_is_atomic_on_failure(tmp_path, monkeypatch):
    stage = _stage(tmp_path / "in.usda")
    _curves(stage, "/Groom/guides", [2], [[0, 0, 0], [0, 1, 0]])
    stage.Save()
    groom, _ = read_groom(tmp_path / "in.usda")
    import hairtool.usd.write as w

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(w, "write_scalp", boom)
    groom_with_scalp = type(groom)(guides=groom.guides, scalp=object())  # forces write_scalp
    with pytest.raises(RuntimeError):
        write_groom(tmp_path / "out.usdc", groom_with_scalp)
    assert list(tmp_path.iterdir()) == [tmp_path / "in.usda"]  # no output, no temporary left


def test_large_round_trip_counts(tmp_path):
    c, s = 2000, 32
    pts = RNG.normal(size=(c * s, 3)).astype(np.float32)
    stage = _stage(tmp_path / "big.usdc")
    _curves(stage, "/Groom/guides", [s] * c, pts, widths=np.full(c * s, 0.01), winterp="vertex")
    stage.Save()
    groom, _ = read_groom(tmp_path / "big.usdc")
    write_groom(tmp_path / "big_out.usdc", groom)
    again, _ = read_groom(tmp_path / "big_out.usdc")
    np.testing.assert_array_equal(again.guides.points, pts)
