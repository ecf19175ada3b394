"""Read guides (BasisCurves) and a scalp (Mesh) from a USD stage into hairtool types.

Raw attribute values are read into :class:`RawCurvesPrim` / :class:`RawMeshPrim` first, so
that validation sees exactly what was authored; :func:`read_groom` then validates them,
normalizes them (:mod:`hairtool.normalize`) and applies world transforms, units and up axis.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from hairtool.curves import Curves, Groom, Primvar, Scalp
from hairtool.errors import InputError, UsageError, location
from hairtool.normalize import (
    basis_code,
    expansion_index,
    normalize_primvar,
    to_vertex,
    triangulate,
    unit,
    varying_counts,
    varying_params,
    vertex_normals,
)

#: Primvars that are read into their own fields, not carried through as primvars.
_OWN_PRIMVARS = {"widths", "normals", "st"}


@dataclass
class RawCurvesPrim:
    """One BasisCurves prim's authored values (world transform not yet applied)."""

    path: str
    points: np.ndarray  # (P, 3) float32
    counts: np.ndarray  # (C,) int64
    curve_type: str
    basis: str
    wrap: str
    widths: np.ndarray | None
    widths_interpolation: str
    primvars: dict[str, Primvar]
    world_from_local: np.ndarray  # (4, 4) float64, row-vector convention (p' = p @ M)
    time_codes: tuple[float, ...]


@dataclass
class RawMeshPrim:
    """One Mesh prim's authored values (world transform not yet applied)."""

    path: str
    points: np.ndarray  # (V, 3)
    face_counts: np.ndarray
    face_indices: np.ndarray
    holes: np.ndarray
    orientation: str
    st: np.ndarray | None
    st_interpolation: str | None
    normals: np.ndarray | None
    normals_interpolation: str | None
    world_from_local: np.ndarray
    primvars: dict[str, Primvar] = field(default_factory=dict)


@dataclass
class GroomSelection:
    """Which prims of a stage form the groom (prim paths)."""

    guides: list[str] = field(default_factory=list)
    scalp: list[str] = field(default_factory=list)


def open_stage(path: str | os.PathLike) -> Usd.Stage:
    """Open a stage, turning every failure into an :class:`InputError` naming the file."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(path, Usd.Stage.LoadAll)
    except Exception as exc:  # pxr raises Tf.ErrorException with a multi-line message
        text = str(exc).strip()
        reason = text.rsplit(" : ", 1)[-1].strip("'\" ") if text else type(exc).__name__
        raise InputError(f"{path}: not a readable USD stage ({reason})") from None
    if stage is None:
        raise InputError(f"{path}: not a readable USD stage")
    from hairtool.usd.compose import check_composition

    check_composition(stage, path)
    return stage


def _prims_of_type(stage: Usd.Stage, schema) -> list[Usd.Prim]:
    return [p for p in stage.Traverse() if p.IsA(schema)]


def scan_stage(stage: Usd.Stage) -> dict[str, list[str]]:
    """Prim paths of every BasisCurves and Mesh prim on the stage."""
    return {
        "curves": [str(p.GetPath()) for p in _prims_of_type(stage, UsdGeom.BasisCurves)],
        "meshes": [str(p.GetPath()) for p in _prims_of_type(stage, UsdGeom.Mesh)],
    }


def _resolve(stage: Usd.Stage, file: str, requested: Sequence[str], schema, what: str, flag: str) -> list:
    """Prims named on the command line; a named parent stands for every prim of the type below it.

    A path that is not a valid absolute prim path, names no prim, or names a prim that neither is nor
    holds a ``what`` is a :class:`UsageError` (exit 2) naming it, with the stage's near matches.
    """
    found = []
    for path in requested:
        problem = _not_a_prim_path(path)
        if problem:  # not a place on the stage: no file:/prim prefix
            raise UsageError(f"{file}: {flag} {path!r} {problem}; {_suggest(stage, path, schema, what)}")
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsValid():
            problem = "no such prim"
        elif prim.IsA(schema):
            found.append(prim)
            continue
        else:
            below = [p for p in Usd.PrimRange(prim) if p.IsA(schema)]
            if below:
                found.extend(below)
                continue
            kind = str(prim.GetTypeName()) or "typeless prim"
            article = "an" if kind[0].lower() in "aeioux" else "a"  # an Xform
            problem = f"is {article} {kind}, not a {what}, and holds none"
        raise UsageError(
            f"{location(file, path)}: {problem} ({flag} {path}); {_suggest(stage, path, schema, what)}"
        )
    return found


def _not_a_prim_path(path: str) -> str:
    """What keeps ``path`` from being an absolute prim path ("" where it is one)."""
    valid = Sdf.Path.IsValidPathString(path)  # True, or (False, reason)
    if not (valid[0] if isinstance(valid, tuple) else valid):
        return "is not a valid prim path"
    sdf_path = Sdf.Path(path)
    if not sdf_path.IsAbsolutePath():
        return "is not an absolute prim path (one that starts with /)"
    if sdf_path.IsPropertyPath():
        return "names a property, not a prim"
    if not (sdf_path.IsPrimPath() or sdf_path == Sdf.Path.absoluteRootPath):
        return "is not a prim path"
    return ""


def _suggest(stage: Usd.Stage, path: str, schema, what: str) -> str:
    """``did you mean /Groom/guides?``: the nearest of the stage's prims of the type and their parents
    (difflib; not the named path's own parents unless of the type), else the prims of the type."""
    import difflib

    typed = [str(p.GetPath()) for p in _prims_of_type(stage, schema)]
    if not typed:
        return f"the stage has no {what} prim"
    target = path if path.startswith("/") else "/" + path
    target = target.split(".", 1)[0].split("{", 1)[0]
    of_type = set(typed)
    candidates = [
        c
        for c in dict.fromkeys(str(a) for t in typed for a in Sdf.Path(t).GetPrefixes())
        if c != path and (c in of_type or not target.startswith(c + "/"))
    ]
    close = difflib.get_close_matches(target, candidates, n=1, cutoff=0.6)
    if close:
        return f"did you mean {close[0]}?"
    shown = ", ".join(typed[:5]) + (f" and {len(typed) - 5} more" if len(typed) > 5 else "")
    return f"{what} prims here: {shown}"


def _default_guides(stage: Usd.Stage, file: str) -> list[Usd.Prim]:
    """The only BasisCurves prim, or all of them when they are the only children of one prim."""
    curves = _prims_of_type(stage, UsdGeom.BasisCurves)
    if not curves:
        raise InputError(f"{file}: holds no BasisCurves prim (the guides)")
    if len(curves) == 1:
        return curves
    parents = {p.GetParent().GetPath() for p in curves}
    if len(parents) == 1:
        parent = stage.GetPrimAtPath(parents.pop())
        if all(c.IsA(UsdGeom.BasisCurves) for c in parent.GetChildren()):
            return curves
    listing = "\n  ".join(str(p.GetPath()) for p in curves)
    raise UsageError(
        f"{file}: holds {len(curves)} BasisCurves prims; say which are the guides with --guides PRIM "
        f"(repeatable; a parent prim selects every curve below it):\n  {listing}"
    )


def _named_scalp(stage: Usd.Stage, file: str, guide_prims: Sequence[Usd.Prim]) -> list[Usd.Prim] | None:
    """The meshes a ``hairtool:scalp`` relationship names, on the first guide prim or the nearest
    prim above it that has one (the sample's guides name their scalp so), or None."""
    from hairtool.usd.write import SCALP_RELATIONSHIP

    if not guide_prims:
        return None
    prim = guide_prims[0]
    while prim and not prim.IsPseudoRoot():
        rel = prim.GetRelationship(SCALP_RELATIONSHIP)
        if rel and rel.GetTargets():
            where = f"{prim.GetPath()}.{SCALP_RELATIONSHIP}"
            return _resolve(stage, file, [str(t) for t in rel.GetTargets()], UsdGeom.Mesh, "Mesh", where)
        prim = prim.GetParent()
    return None


def _bake_scalp(stage: Usd.Stage, file: str) -> list[Usd.Prim] | None:
    """The scalp meshes of the stage's bake (its ``hairtool:bake:scalp``), or None without one."""
    for prim in stage.Traverse():
        if prim.HasAPI("HairtoolBakeAPI"):
            targets = prim.GetRelationship("hairtool:bake:scalp").GetTargets()
            where = f"{prim.GetPath()}.hairtool:bake:scalp"
            return _resolve(stage, file, [str(t) for t in targets], UsdGeom.Mesh, "Mesh", where) or None
    return None


def _default_scalp(stage: Usd.Stage, file: str, guide_prims: Sequence[Usd.Prim] = ()) -> list[Usd.Prim]:
    """The only Mesh; else the meshes the guides name (:func:`_named_scalp`); else a usage error."""
    meshes = _prims_of_type(stage, UsdGeom.Mesh)
    if len(meshes) <= 1:
        return meshes
    named = _named_scalp(stage, file, guide_prims)
    if named is not None:
        return named
    listing = "\n  ".join(str(p.GetPath()) for p in meshes)
    raise UsageError(
        f"{file}: holds {len(meshes)} Mesh prims; say which is the scalp with --scalp PRIM "
        f"(repeatable):\n  {listing}"
    )


def select_prims(
    stage: Usd.Stage,
    file: str,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    all_prims: bool = False,
) -> tuple[list[Usd.Prim], list[Usd.Prim]]:
    """The guide and scalp prims: those named, or the defaults (see README, "Which prims").

    ``all_prims`` (used by ``validate``) takes every BasisCurves and every Mesh when none are named.
    """
    if guides:
        guide_prims = _resolve(stage, file, guides, UsdGeom.BasisCurves, "BasisCurves", "--guides")
    elif all_prims:
        guide_prims = _prims_of_type(stage, UsdGeom.BasisCurves)
        if not guide_prims:
            raise InputError(f"{file}: holds no BasisCurves prim (the guides)")
    else:
        guide_prims = _default_guides(stage, file)
    if scalp:
        scalp_prims = _resolve(stage, file, scalp, UsdGeom.Mesh, "Mesh", "--scalp")
    elif all_prims:  # the scalp a bake or the guides name, else every mesh
        scalp_prims = _bake_scalp(stage, file) or _named_scalp(stage, file, guide_prims)
        if scalp_prims is None:
            scalp_prims = _prims_of_type(stage, UsdGeom.Mesh)
    else:
        scalp_prims = _default_scalp(stage, file, guide_prims)
    return guide_prims, scalp_prims


def _array(value, dtype, shape_tail=()) -> np.ndarray:
    if value is None:
        return np.zeros((0,) + shape_tail, dtype=dtype)
    arr = np.asarray(value, dtype=dtype)
    if shape_tail and arr.ndim == 1 and arr.size == 0:
        arr = arr.reshape((0,) + shape_tail)
    return arr


def _matrix(cache: UsdGeom.XformCache, prim: Usd.Prim) -> np.ndarray:
    return np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)


def _time(time: float | None) -> Usd.TimeCode:
    # Default time falls back to the earliest sample where only time samples are authored.
    return Usd.TimeCode.EarliestTime() if time is None else Usd.TimeCode(time)


class AttributeTypeError(Exception):
    """An attribute authored with a type other than its schema's (raised as InputError by the readers)."""

    def __init__(self, prim: str, attribute: str, found: str, expected: str) -> None:
        super().__init__(f"{prim}.{attribute}: has type {found} but the schema needs {expected}")
        self.prim, self.attribute = prim, attribute


_VEC3 = (
    "point3f[]",
    "float3[]",
    "vector3f[]",
    "normal3f[]",
    "point3d[]",
    "double3[]",
    "vector3d[]",
    "normal3d[]",
)
_EXPECTED_TYPES = {
    "points": _VEC3,
    "normals": _VEC3,
    "curveVertexCounts": ("int[]",),
    "faceVertexCounts": ("int[]",),
    "faceVertexIndices": ("int[]",),
    "holeIndices": ("int[]",),
    "widths": ("float[]", "double[]", "half[]"),
    "primvars:st": ("texCoord2f[]", "float2[]", "texCoord2d[]", "double2[]", "texCoord2h[]", "half2[]"),
    "primvars:widths": ("float[]", "double[]", "half[]"),
    "primvars:normals": _VEC3,
}


def _check_types(prim: Usd.Prim) -> None:
    """Raise AttributeTypeError for a key attribute authored with the wrong type."""
    for name, expected in _EXPECTED_TYPES.items():
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            # the authored spec's type (the attribute itself reports the schema's type)
            stack = attr.GetPropertyStack(Usd.TimeCode.Default())
            found = str(stack[0].typeName) if stack else str(attr.GetTypeName())
            if found not in expected:
                raise AttributeTypeError(str(prim.GetPath()), name, found, " or ".join(expected))


def read_raw_curves(prim: Usd.Prim, time: float | None, cache: UsdGeom.XformCache) -> RawCurvesPrim:
    """The authored values of one BasisCurves prim at ``time``."""
    _check_types(prim)
    tc = _time(time)
    curves = UsdGeom.BasisCurves(prim)
    points_attr = curves.GetPointsAttr()
    points = _array(points_attr.Get(tc), np.float32, (3,))
    counts = _array(curves.GetCurveVertexCountsAttr().Get(tc), np.int64)
    widths_attr = curves.GetWidthsAttr()
    widths = widths_attr.Get(tc) if widths_attr.HasAuthoredValue() else None
    widths_interp = curves.GetWidthsInterpolation()
    api = UsdGeom.PrimvarsAPI(prim)
    if widths is None:
        pv = api.GetPrimvar("widths")
        if pv and pv.HasAuthoredValue():
            widths, widths_interp = pv.ComputeFlattened(tc), pv.GetInterpolation()
    primvars = {}
    for pv in api.GetPrimvarsWithAuthoredValues():
        name = pv.GetPrimvarName()
        if name in _OWN_PRIMVARS:
            continue
        value = pv.ComputeFlattened(tc)
        try:
            values = np.asarray(value)
        except Exception:  # non-numeric (string/token) primvars are not carried
            continue
        if values.dtype.kind not in "biuf":
            continue
        if not pv.GetTypeName().isArray:  # a scalar (constant) value: one row
            values = values[None]
        primvars[str(name)] = Primvar(values, str(pv.GetInterpolation()), str(pv.GetTypeName()))
    return RawCurvesPrim(
        path=str(prim.GetPath()),
        points=points,
        counts=counts,
        curve_type=str(curves.GetTypeAttr().Get()),
        basis=str(curves.GetBasisAttr().Get()),
        wrap=str(curves.GetWrapAttr().Get()),
        widths=None if widths is None else np.asarray(widths, dtype=np.float32),
        widths_interpolation=str(widths_interp),
        primvars=primvars,
        world_from_local=_matrix(cache, prim),
        time_codes=tuple(points_attr.GetTimeSamples()),
    )


def read_raw_mesh(prim: Usd.Prim, time: float | None, cache: UsdGeom.XformCache) -> RawMeshPrim:
    """The authored values of one Mesh prim at ``time``."""
    _check_types(prim)
    tc = _time(time)
    mesh = UsdGeom.Mesh(prim)
    api = UsdGeom.PrimvarsAPI(prim)
    st = st_interp = None
    st_pv = api.GetPrimvar("st")
    if st_pv and st_pv.HasAuthoredValue():
        st, st_interp = _array(st_pv.ComputeFlattened(tc), np.float32, (2,)), str(st_pv.GetInterpolation())
    normals = normals_interp = None
    n_pv = api.GetPrimvar("normals")
    if n_pv and n_pv.HasAuthoredValue():
        normals, normals_interp = (
            _array(n_pv.ComputeFlattened(tc), np.float32, (3,)),
            str(n_pv.GetInterpolation()),
        )
    elif mesh.GetNormalsAttr().HasAuthoredValue():
        normals = _array(mesh.GetNormalsAttr().Get(tc), np.float32, (3,))
        normals_interp = str(mesh.GetNormalsInterpolation())
    primvars = {}
    for pv in api.GetPrimvarsWithAuthoredValues():
        name = str(pv.GetPrimvarName())
        if name in _OWN_PRIMVARS:
            continue
        try:
            values = np.asarray(pv.ComputeFlattened(tc))
        except Exception:
            continue
        if values.dtype.kind not in "biuf":
            continue
        if not pv.GetTypeName().isArray:
            values = values[None]
        primvars[name] = Primvar(values.astype(np.float32), str(pv.GetInterpolation()), str(pv.GetTypeName()))
    return RawMeshPrim(
        primvars=primvars,
        path=str(prim.GetPath()),
        points=_array(mesh.GetPointsAttr().Get(tc), np.float32, (3,)),
        face_counts=_array(mesh.GetFaceVertexCountsAttr().Get(tc), np.int64),
        face_indices=_array(mesh.GetFaceVertexIndicesAttr().Get(tc), np.int64),
        holes=_array(mesh.GetHoleIndicesAttr().Get(tc), np.int64),
        orientation=str(mesh.GetOrientationAttr().Get()),
        st=st,
        st_interpolation=st_interp,
        normals=normals,
        normals_interpolation=normals_interp,
        world_from_local=_matrix(cache, prim),
    )


# ---------------------------------------------------------------------------- normalization


def _stage_frame(up_axis: str, target_up: str | None, scale: float) -> np.ndarray:
    """(4, 4) row-vector matrix taking stage world space to the requested units and up axis."""
    m = np.eye(4) * scale
    m[3, 3] = 1.0
    if target_up and target_up != up_axis:
        r = np.eye(4)
        if up_axis == "Z" and target_up == "Y":  # (x, y, z) -> (x, z, -y)
            r[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
        else:  # Y -> Z: (x, y, z) -> (x, -z, y)
            r[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
        m = m @ r
    return m


def _apply(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    if np.array_equal(m, np.eye(4)):
        return points.astype(np.float32, copy=False)
    return (points.astype(np.float64) @ m[:3, :3] + m[3, :3]).astype(np.float32)


def _width_scale(m: np.ndarray) -> float:
    return float(abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0))


def normalize_curves(raws: Sequence[RawCurvesPrim], frame: np.ndarray) -> Curves:
    """Concatenate validated raw prims into one :class:`Curves`, one group per prim."""
    parts_points, parts_counts, parts_basis, parts_widths, parts_groups = [], [], [], [], []
    primvar_parts: dict[str, list] = {}
    any_widths = any(r.widths is not None for r in raws)
    for g, raw in enumerate(raws):
        code = basis_code(raw.curve_type, raw.basis)
        vcounts = varying_counts(raw.counts, raw.curve_type, raw.basis, raw.wrap)
        params = varying_params(raw.counts, raw.curve_type, raw.basis)
        index, new_counts = expansion_index(raw.counts, raw.wrap, code)
        m = raw.world_from_local @ frame
        parts_points.append(_apply(raw.points, m)[index])
        parts_counts.append(new_counts)
        parts_basis.append(np.full(len(new_counts), code, dtype=np.int8))
        parts_groups.append(np.full(len(new_counts), g, dtype=np.int32))
        if any_widths:
            if raw.widths is None:
                w = np.zeros(len(index), dtype=np.float32)
            else:
                w = to_vertex(raw.widths, raw.widths_interpolation, raw.counts, vcounts, params)[index]
                w = (w * _width_scale(m)).astype(np.float32)
            parts_widths.append(w)
        for name, pv in raw.primvars.items():
            primvar_parts.setdefault(name, [None] * len(raws))[g] = normalize_primvar(
                pv, raw.counts, vcounts, params, index
            )
    counts = np.concatenate(parts_counts).astype(np.int32)
    primvars = {}
    for name, pvs in primvar_parts.items():
        merged = _merge_primvar(pvs, parts_counts)
        if merged is not None:
            primvars[name] = merged
    return Curves(
        points=np.concatenate(parts_points).reshape(-1, 3),
        counts=counts,
        basis=np.concatenate(parts_basis),
        widths=np.concatenate(parts_widths) if any_widths else None,
        group_ids=np.concatenate(parts_groups),
        group_names=tuple(r.path for r in raws),
        primvars=primvars,
    )


def _merge_primvar(pvs: list, parts_counts: list[np.ndarray]) -> Primvar | None:
    """One primvar over all groups; groups that lack it get zeros (None if types disagree).

    All-uniform stays uniform, all-constant-and-equal stays constant, anything else becomes vertex.
    """
    present = [pv for pv in pvs if pv is not None]
    if len(pvs) == 1:
        return present[0]
    first = present[0]
    if any(pv.type_name != first.type_name for pv in present):
        return None
    tail = first.values.shape[1:]
    interps = {pv.interpolation for pv in present}
    if len(present) == len(pvs) and interps == {"constant"}:
        if all(np.array_equal(pv.values, first.values) for pv in present):
            return first
    target = "uniform" if interps <= {"uniform", "constant"} else "vertex"
    chunks = []
    for pv, counts in zip(pvs, parts_counts, strict=True):
        n = len(counts) if target == "uniform" else int(counts.sum())
        if pv is None:
            chunks.append(np.zeros((n,) + tail, dtype=first.values.dtype))
        elif pv.interpolation == "constant":
            chunks.append(np.broadcast_to(pv.values[:1], (n,) + tail))
        elif pv.interpolation == "uniform" and target == "vertex":
            chunks.append(np.repeat(pv.values, counts, axis=0))
        else:
            chunks.append(pv.values)
    return Primvar(np.concatenate(chunks).astype(first.values.dtype), target, first.type_name)


def normalize_scalp(raws: Sequence[RawMeshPrim], frame: np.ndarray) -> Scalp | None:
    """Triangulate and merge validated raw meshes into one :class:`Scalp`."""
    if not raws:
        return None
    verts, tris, uvs, normals, face_ids, mesh_ids = [], [], [], [], [], []
    # primvars present on every mesh, per corner
    names = set.intersection(*(set(r.primvars) for r in raws))
    corner_primvars: dict[str, list] = {name: [] for name in sorted(names)}
    base = 0
    have_uvs = all(r.st is not None for r in raws)
    for k, raw in enumerate(raws):
        m = raw.world_from_local @ frame
        corner_fv, fids = triangulate(raw.face_counts, raw.face_indices, raw.holes)
        # counter-clockwise seen from outside in world space: a leftHanded mesh, or a mirroring
        # transform (negative determinant), reverses the winding; both together cancel
        if (raw.orientation == "leftHanded") != (np.linalg.det(m[:3, :3]) < 0):
            corner_fv = corner_fv[:, [0, 2, 1]]
        corner_v = raw.face_indices[corner_fv]
        v = _apply(raw.points, m)
        if have_uvs:
            uvs.append(
                _per_corner(raw.st, raw.st_interpolation, corner_v, corner_fv, fids).astype(np.float32)
            )
        if raw.normals is not None:
            n = _per_corner(raw.normals, raw.normals_interpolation, corner_v, corner_fv, fids)
            normal_m = np.linalg.pinv(m[:3, :3]).T  # inverse transpose (pinv: never fails on a zero scale)
            n = unit(n.reshape(-1, 3).astype(np.float64) @ normal_m).reshape(-1, 3, 3)
        else:
            n = vertex_normals(v, corner_v)[corner_v]
        for name in corner_primvars:
            pv = raw.primvars[name]
            corner_primvars[name].append(_per_corner(pv.values, pv.interpolation, corner_v, corner_fv, fids))
        verts.append(v)
        tris.append(corner_v + base)
        normals.append(n.astype(np.float32))
        face_ids.append(fids)
        mesh_ids.append(np.full(len(fids), k, dtype=np.int32))
        base += len(v)
    return Scalp(
        vertices=np.concatenate(verts).reshape(-1, 3),
        triangles=np.concatenate(tris).astype(np.int32).reshape(-1, 3),
        uvs=np.concatenate(uvs).reshape(-1, 3, 2) if have_uvs else None,
        normals=np.concatenate(normals).reshape(-1, 3, 3),
        face_ids=np.concatenate(face_ids),
        mesh_ids=np.concatenate(mesh_ids),
        mesh_names=tuple(r.path for r in raws),
        primvars={name: np.concatenate(parts).astype(np.float32) for name, parts in corner_primvars.items()},
    )


def _per_corner(values, interpolation, corner_v, corner_fv, face_ids) -> np.ndarray:
    """(F, 3, ...) values per triangle corner, for any mesh primvar interpolation."""
    values = np.asarray(values)
    if interpolation in ("vertex", "varying"):
        return values[corner_v]
    if interpolation == "faceVarying":
        return values[corner_fv]
    if interpolation == "uniform":
        return np.repeat(values[face_ids][:, None], 3, axis=1)
    return np.broadcast_to(values[:1][None], (len(face_ids), 3) + values.shape[1:]).copy()


def read_groom(
    path: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    time: float | None = None,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    strict: bool = False,
    all_prims: bool = False,
) -> tuple[Groom, list]:
    """Read, validate and normalize a groom.

    Args:
        path: a ``.usd``/``.usda``/``.usdc``/``.usdz`` file.
        guides: BasisCurves prim paths (a parent selects all curves below it); empty: default.
        scalp: Mesh prim paths; empty: the only Mesh (or none).
        time: time code to read (None: the default time, falling back to the first sample).
        meters_per_unit: convert to these units (None: keep the stage's).
        up_axis: "Y" or "Z" to convert to (None: keep the stage's).
        strict: warnings are errors.
        all_prims: with no prims named, take every BasisCurves and Mesh (``validate``).
    Returns:
        (groom, findings) where findings are :class:`hairtool.validate.Finding` warnings/infos.
    Raises:
        InputError: unreadable file or any validation error (the message lists them).
        UsageError: ambiguous default prim choice.
    """
    from hairtool import validate  # late: validate imports this module's raw types

    file = os.fspath(path)
    stage = open_stage(file)
    guide_prims, scalp_prims = select_prims(stage, file, guides, scalp, all_prims=all_prims)
    cache = UsdGeom.XformCache(_time(time))
    try:
        raw_curves = [read_raw_curves(p, time, cache) for p in guide_prims]
        raw_meshes = [read_raw_mesh(p, time, cache) for p in scalp_prims]
    except AttributeTypeError as exc:
        raise InputError(f"{file}:{exc}") from None
    findings = validate.check_raw(file, raw_curves, raw_meshes)
    validate.raise_on_errors(file, findings, strict=False)
    stage_up = str(UsdGeom.GetStageUpAxis(stage))
    stage_mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    scale = 1.0 if meters_per_unit is None else stage_mpu / meters_per_unit
    frame = _stage_frame(stage_up, up_axis, scale)
    curves = normalize_curves(raw_curves, frame)
    scalp_mesh = normalize_scalp(raw_meshes, frame)
    time_codes = sorted({t for r in raw_curves for t in r.time_codes})
    groom = Groom(
        guides=curves,
        scalp=scalp_mesh,
        up_axis=up_axis or stage_up,
        meters_per_unit=meters_per_unit or stage_mpu,
        source=file,
        time_codes=tuple(time_codes),
        time=time,
    )
    findings += validate.check_groom(file, groom, {r.path: r.st is not None for r in raw_meshes})
    validate.raise_on_errors(file, findings, strict=strict)
    return groom, findings


def read_guide_points(
    path: str | os.PathLike,
    guides: Sequence[str],
    times: Sequence[float],
    *,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
) -> list[np.ndarray]:
    """Normalized guide points (P, 3) at each time code, for animated guides.

    The counts (and so the normalization) must not change over time; the result rows line up
    with ``read_groom(path, guides).guides.points``.
    """
    file = os.fspath(path)
    stage = open_stage(file)
    prims = _resolve(stage, file, guides, UsdGeom.BasisCurves, "BasisCurves", "--guides")
    stage_mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    scale = 1.0 if meters_per_unit is None else stage_mpu / meters_per_unit
    frame = _stage_frame(str(UsdGeom.GetStageUpAxis(stage)), up_axis, scale)
    out = []
    first_counts = None
    for t in times:
        cache = UsdGeom.XformCache(Usd.TimeCode(t))
        raws = [read_raw_curves(p, t, cache) for p in prims]
        counts = np.concatenate([r.counts for r in raws])
        if first_counts is None:
            first_counts = counts
        elif not np.array_equal(counts, first_counts):
            raise InputError(f"{location(file, raws[0].path, 'curveVertexCounts')}: changes at time {t}")
        parts = []
        for raw in raws:
            code = basis_code(raw.curve_type, raw.basis)
            index, _ = expansion_index(raw.counts, raw.wrap, code)
            parts.append(_apply(raw.points, raw.world_from_local @ frame)[index])
        out.append(np.concatenate(parts))
    return out
