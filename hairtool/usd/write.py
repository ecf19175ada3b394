"""Write curves (and a scalp) to USD, never leaving a half-written file.

Every file is written to a temporary file in the destination folder and renamed over the
destination only once complete (``os.replace`` is atomic on one file system).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from hairtool.curves import Basis, Curves, Groom, Primvar, Scalp

_TYPE_BASIS = {
    Basis.LINEAR: ("linear", None),
    Basis.BSPLINE: ("cubic", "bspline"),
    Basis.BEZIER: ("cubic", "bezier"),
    Basis.CATMULL_ROM: ("cubic", "catmullRom"),
}
_FORMATS = (".usd", ".usda", ".usdc")
#: A relationship on the guides (or a prim above them) naming the scalp meshes: the readers'
#: default scalp where a stage holds several meshes (the sample: a scalp cap and a head).
SCALP_RELATIONSHIP = "hairtool:scalp"


@contextlib.contextmanager
def atomic_stage(path: str | os.PathLike) -> Iterator[Usd.Stage]:
    """A new stage that lands at ``path`` only if the block completes."""
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))
    stem, ext = os.path.splitext(name)
    if ext not in _FORMATS:
        raise ValueError(f"{path}: output must end in {', '.join(_FORMATS)}")
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{ext}", dir=folder)
    os.close(fd)
    os.unlink(tmp)  # Sdf wants to create the file itself
    try:
        layer = Sdf.Layer.CreateNew(tmp)
        stage = Usd.Stage.Open(layer)
        yield stage
        layer.Save()
        del stage, layer
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _define_parents(stage: Usd.Stage, path: str) -> None:
    parent = Sdf.Path(path).GetParentPath()
    chain = []
    while parent != Sdf.Path.absoluteRootPath and not stage.GetPrimAtPath(parent):
        chain.append(parent)
        parent = parent.GetParentPath()
    for p in reversed(chain):
        UsdGeom.Xform.Define(stage, p)


def _extent(points: np.ndarray, widths: np.ndarray | None) -> Vt.Vec3fArray:
    if len(points) == 0:
        return Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(0, 0, 0)])
    from hairtool.kernels.reduce import finite_bounds

    pad = 0.0 if widths is None or len(widths) == 0 else float(widths.max()) * 0.5
    lo, hi, _ = finite_bounds(np.ascontiguousarray(points))
    lo, hi = lo - pad, hi + pad
    return Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32))


def _vec3f(a: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3))


def _set_primvar(api: UsdGeom.PrimvarsAPI, name: str, pv: Primvar) -> None:
    type_name = Sdf.ValueTypeNames.Find(pv.type_name)
    if not type_name:
        return
    primvar = api.CreatePrimvar(name, type_name, pv.interpolation)
    values = np.ascontiguousarray(pv.values)
    if not type_name.isArray:  # a scalar constant, stored as one row
        row = values[0]
        primvar.Set(row.item() if row.ndim == 0 else tuple(row.tolist()))
        return
    vt_type = type_name.type.pythonClass
    try:
        value = vt_type.FromNumpy(values)
    except (AttributeError, TypeError, ValueError):
        value = vt_type(values.tolist())
    primvar.Set(value)


def write_curves(
    stage: Usd.Stage,
    prim_path: str,
    curves: Curves,
    *,
    points_by_time: Mapping[float, np.ndarray] | None = None,
    wrap: str = "nonperiodic",
) -> UsdGeom.BasisCurves:
    """Author ``curves`` (all of one basis) as one BasisCurves prim.

    Args:
        stage: the stage to author on.
        prim_path: where.
        curves: the curves; ``widths`` (diameters) are written with vertex interpolation.
        points_by_time: optional {time code: (P, 3) points}; then points and extent are
            time-sampled and ``curves.points`` is not written.
        wrap: "nonperiodic", or "pinned" for B-splines that must start and end on their end points.
    """
    codes = np.unique(curves.basis)
    if len(codes) > 1:
        raise ValueError(
            f"{prim_path}: one BasisCurves prim cannot mix bases {sorted(Basis(c).name for c in codes)}"
        )
    code = Basis(int(codes[0])) if len(codes) else Basis.LINEAR
    curve_type, basis = _TYPE_BASIS[code]
    _define_parents(stage, prim_path)
    prim = UsdGeom.BasisCurves.Define(stage, prim_path)
    prim.CreateTypeAttr(curve_type)
    if basis:
        prim.CreateBasisAttr(basis)
    prim.CreateWrapAttr(wrap)
    prim.CreateCurveVertexCountsAttr(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(curves.counts, dtype=np.int32))
    )
    widths = None
    if curves.widths is not None:
        widths = np.ascontiguousarray(curves.widths, dtype=np.float32)
        prim.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths))
        prim.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    points_attr = prim.CreatePointsAttr()
    extent_attr = prim.CreateExtentAttr()
    if points_by_time:
        for t, pts in sorted(points_by_time.items()):
            points_attr.Set(_vec3f(pts), Usd.TimeCode(t))
            extent_attr.Set(_extent(np.asarray(pts), widths), Usd.TimeCode(t))
    else:
        points_attr.Set(_vec3f(curves.points))
        extent_attr.Set(_extent(curves.points, widths))
    api = UsdGeom.PrimvarsAPI(prim)
    for name, pv in curves.primvars.items():
        _set_primvar(api, name, pv)
    return prim


def write_scalp(
    stage: Usd.Stage,
    scalp: Scalp,
    vertices_by_time: Mapping[float, np.ndarray] | None = None,
    face_primvars: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Author the scalp as one triangle Mesh per source mesh (faceVarying ``st`` and normals).

    ``vertices_by_time`` ({time code: (V, 3)}) time-samples the points (a moving head);
    ``face_primvars`` ({name: (F,) float}) become uniform float primvars (one per triangle).
    """
    for k, name in enumerate(scalp.mesh_names):
        sel = scalp.mesh_ids == k
        tris = scalp.triangles[sel]
        used, local = np.unique(tris, return_inverse=True)
        _define_parents(stage, name)
        mesh = UsdGeom.Mesh.Define(stage, name)
        points = scalp.vertices[used]
        points_attr = mesh.CreatePointsAttr()
        if vertices_by_time:
            for t, v in sorted(vertices_by_time.items()):
                points_attr.Set(_vec3f(np.asarray(v)[used]), Usd.TimeCode(t))
        else:
            points_attr.Set(_vec3f(points))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, dtype=np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(local.reshape(-1).astype(np.int32)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr(_extent(points, None))
        mesh.CreateNormalsAttr(_vec3f(scalp.normals[sel].reshape(-1, 3)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
        if scalp.uvs is not None:
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
            )
            st.Set(
                Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(scalp.uvs[sel].reshape(-1, 2), dtype=np.float32))
            )
        api = UsdGeom.PrimvarsAPI(mesh)
        for pv_name, corner_values in scalp.primvars.items():
            values = np.ascontiguousarray(corner_values[sel], dtype=np.float32)
            if values.ndim == 2:  # scalars per corner
                pv = api.CreatePrimvar(pv_name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.faceVarying)
                pv.Set(Vt.FloatArray.FromNumpy(values.reshape(-1)))
        for pv_name, face_values in (face_primvars or {}).items():
            pv = api.CreatePrimvar(pv_name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform)
            pv.Set(
                Vt.FloatArray.FromNumpy(np.ascontiguousarray(np.asarray(face_values)[sel], dtype=np.float32))
            )


def write_groom(
    path: str | os.PathLike,
    groom: Groom,
    *,
    points_by_time: Mapping[float, np.ndarray] | None = None,
    guides: Curves | None = None,
    scalp_vertices_by_time: Mapping[float, np.ndarray] | None = None,
    scalp_face_primvars: Mapping[str, np.ndarray] | None = None,
    extra: Callable[[Usd.Stage], list[str]] | None = None,
    meshes: Sequence[Scalp] = (),
    mesh_vertices_by_time: Sequence[Mapping[float, np.ndarray] | None] = (),
    scalp_relationship: bool = False,
) -> list[str]:
    """Write a groom: one BasisCurves prim per guide group (at the group's name) and the scalp.

    Args:
        path: ``.usda``/``.usdc``/``.usd`` destination (format by extension).
        groom: what to write; its ``up_axis`` and ``meters_per_unit`` become the stage's.
        points_by_time: optional {time code: (P, 3)} guide points for an animated groom.
        guides: write these curves instead of ``groom.guides`` (same groups).
        scalp_vertices_by_time: optional {time code: (V, 3)} scalp vertices (a moving head).
        scalp_face_primvars: optional {name: (F,)} per-triangle values authored on the scalp.
        extra: called with the stage before it is saved, to author more (returns prim paths).
        meshes: other meshes to write beside the scalp (e.g. a head), each as :func:`write_scalp`
            writes one; ``mesh_vertices_by_time`` their time-sampled vertices (one entry each).
        scalp_relationship: author ``hairtool:scalp`` (the scalp mesh prims) on the guides' parent
            prim, which the readers take as the default scalp where the stage has several meshes.
    Returns:
        The prim paths written.
    """
    curves = groom.guides if guides is None else guides
    written = []
    with atomic_stage(path) as stage:
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if groom.up_axis == "Z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, groom.meters_per_unit)
        offsets = curves.offsets
        for g, name in enumerate(curves.group_names):
            idx = np.flatnonzero(curves.group_ids == g)
            if len(idx) == 0:
                continue
            part = curves.select(idx)
            by_time = None
            if points_by_time:
                rows = np.concatenate([np.arange(offsets[i], offsets[i + 1]) for i in idx])
                by_time = {t: np.asarray(p)[rows] for t, p in points_by_time.items()}
            write_curves(stage, name, part, points_by_time=by_time)
            written.append(name)
        if groom.scalp is not None:
            write_scalp(stage, groom.scalp, scalp_vertices_by_time, scalp_face_primvars)
            written += list(groom.scalp.mesh_names)
        for k, mesh in enumerate(meshes):
            by_time = mesh_vertices_by_time[k] if k < len(mesh_vertices_by_time) else None
            write_scalp(stage, mesh, by_time)
            written += list(mesh.mesh_names)
        if scalp_relationship and groom.scalp is not None:
            parent = Sdf.Path(curves.group_names[0]).GetParentPath()
            rel = stage.GetPrimAtPath(parent).CreateRelationship(SCALP_RELATIONSHIP, custom=True)
            rel.SetTargets([Sdf.Path(p) for p in groom.scalp.mesh_names])
        if extra is not None:
            written += extra(stage)
        if points_by_time or scalp_vertices_by_time:
            times = sorted(points_by_time or scalp_vertices_by_time)
            stage.SetStartTimeCode(times[0])
            stage.SetEndTimeCode(times[-1])
        root = stage.GetPseudoRoot().GetChildren()
        if root:
            stage.SetDefaultPrim(root[0])
    return written
