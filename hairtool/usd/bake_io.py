"""Store bake data in USD (under hairtool's codeless API schemas) and load it back.

Layout, below hairtool's prim in the output (``/Groom/hairtool`` by default, README "Output"):

- ``bake`` (Scope, ``HairtoolBakeAPI``): relationships to the guide and scalp prims, the recipe
  (JSON), per-guide root frames and validity;
- ``bake/children`` (Points, ``HairtoolChildrenAPI``): one point per child root, normals, and
  the per-child data as vertex primvars ``primvars:hairtool:*`` (see ``schemas/schema.usda``);
- ``bake/clumps`` (Points, ``HairtoolClumpsAPI``): the clump centre roots.
"""

from __future__ import annotations

import json

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from hairtool.bake import Bake
from hairtool.errors import InputError, location
from hairtool.usd import schemas

_CHILD_PRIMVARS = {
    # attribute: (Bake field, Sdf type, element size or 0 for "the trailing dimension")
    "rootFace": ("root_face", Sdf.ValueTypeNames.IntArray, 1),
    "rootBary": ("root_bary", Sdf.ValueTypeNames.Float3Array, 1),
    "rootTangent": ("root_tangent", Sdf.ValueTypeNames.Vector3fArray, 1),
    "group": ("group", Sdf.ValueTypeNames.IntArray, 1),
    "guideIndices": ("guide_indices", Sdf.ValueTypeNames.IntArray, 3),
    "guideWeights": ("guide_weights", Sdf.ValueTypeNames.FloatArray, 3),
    "clumpId": ("clump_id", Sdf.ValueTypeNames.IntArray, 1),
    "clumpOffset": ("clump_offset", Sdf.ValueTypeNames.Float2Array, 1),
    "combination": ("combination", Sdf.ValueTypeNames.FloatArray, 1),
    "deviation": ("deviation", Sdf.ValueTypeNames.FloatArray, 0),
    "widthScale": ("width_scale", Sdf.ValueTypeNames.FloatArray, 1),
    "stray": ("stray", Sdf.ValueTypeNames.IntArray, 1),
    "lodRank": ("lod_rank", Sdf.ValueTypeNames.FloatArray, 1),
    "lodDensity": ("lod_density", Sdf.ValueTypeNames.FloatArray, 0),
    "lodWidth": ("lod_width", Sdf.ValueTypeNames.FloatArray, 0),
}
_CLUMP_PRIMVARS = {
    "guideIndices": ("clump_guide_indices", Sdf.ValueTypeNames.IntArray, 3),
    "guideWeights": ("clump_guide_weights", Sdf.ValueTypeNames.FloatArray, 3),
    "rootTangent": ("clump_tangent", Sdf.ValueTypeNames.Vector3fArray, 1),
}


def _vt(type_name, values: np.ndarray):
    cls = type_name.type.pythonClass
    arr = np.ascontiguousarray(values)
    if arr.dtype == bool:
        arr = arr.astype(np.int32)
    if type_name in (Sdf.ValueTypeNames.IntArray,):
        arr = arr.astype(np.int32).reshape(-1)
    elif type_name == Sdf.ValueTypeNames.FloatArray:
        arr = arr.astype(np.float32).reshape(-1)
    else:
        arr = arr.astype(np.float32)
    return cls.FromNumpy(arr)


def _author_primvars(prim, table: dict, bake: Bake) -> None:
    api = UsdGeom.PrimvarsAPI(prim)
    for name, (attr, type_name, element) in table.items():
        values = getattr(bake, attr)
        if values is None:
            continue
        values = np.asarray(values)
        size = element or int(np.prod(values.shape[1:]))
        pv = api.CreatePrimvar(
            f"hairtool:{name}",
            type_name,
            UsdGeom.Tokens.vertex,
            size
            if size > 1 and type_name in (Sdf.ValueTypeNames.IntArray, Sdf.ValueTypeNames.FloatArray)
            else -1,
        )
        pv.Set(_vt(type_name, values))


def write_bake(
    stage: Usd.Stage,
    root: str,
    bake: Bake,
    guide_prims: list[str],
    scalp_prims: list[str],
    hair_root: str | None = None,
) -> str:
    """Author ``bake`` as ``root/bake`` (``root`` e.g. ``/Groom/hairtool``); returns its path.

    The relationships target the guide and scalp prims at their authored paths and, where given,
    the final hair's root ``hair_root``. The maps (``hairtool:bake:densityMap``,
    ``combinationMap``) are asset paths the caller authors once they are known.
    """
    schemas.register()
    path = f"{root.rstrip('/')}/bake"
    scope = UsdGeom.Scope.Define(stage, path).GetPrim()
    scope.ApplyAPI(schemas.BAKE_API)
    scope.GetAttribute("hairtool:bake:recipe").Set(json.dumps(bake.recipe, sort_keys=True))
    scope.GetRelationship("hairtool:bake:guides").SetTargets([Sdf.Path(p) for p in guide_prims])
    scope.GetRelationship("hairtool:bake:scalp").SetTargets([Sdf.Path(p) for p in scalp_prims])
    scope.GetRelationship("hairtool:bake:children").SetTargets([Sdf.Path(f"{path}/children")])
    scope.GetRelationship("hairtool:bake:clumps").SetTargets([Sdf.Path(f"{path}/clumps")])
    if hair_root:
        scope.GetRelationship("hairtool:bake:hair").SetTargets([Sdf.Path(hair_root)])
    scope.GetAttribute("hairtool:bake:guideRootNormals").Set(
        Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(bake.guide_root_normal, np.float32))
    )
    scope.GetAttribute("hairtool:bake:guideRootTangents").Set(
        Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(bake.guide_root_tangent, np.float32))
    )
    scope.GetAttribute("hairtool:bake:guideValid").Set(
        Vt.IntArray.FromNumpy(bake.guide_valid.astype(np.int32))
    )

    for sub, api_name, table, pts, normals in (
        ("children", schemas.CHILDREN_API, _CHILD_PRIMVARS, bake.root_position, bake.root_normal),
        ("clumps", schemas.CLUMPS_API, _CLUMP_PRIMVARS, bake.clump_position, bake.clump_normal),
    ):
        points = UsdGeom.Points.Define(stage, f"{path}/{sub}")
        points.GetPrim().ApplyAPI(api_name)
        points.CreatePurposeAttr(UsdGeom.Tokens.guide)  # data, not geometry to render
        points.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(pts, np.float32)))
        points.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, np.float32)))
        points.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        lo, hi = pts.min(axis=0) if len(pts) else np.zeros(3), pts.max(axis=0) if len(pts) else np.zeros(3)
        points.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
        if sub == "children" and bake.root_uv is not None:
            st = UsdGeom.PrimvarsAPI(points).CreatePrimvar(
                "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
            )
            st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(bake.root_uv, np.float32)))
        _author_primvars(points.GetPrim(), table, bake)
    return path


def _read_primvars(prim, table: dict, file: str) -> dict:
    api = UsdGeom.PrimvarsAPI(prim)
    out = {}
    n = len(UsdGeom.Points(prim).GetPointsAttr().Get() or [])
    for name, (attr, type_name, _) in table.items():
        pv = api.GetPrimvar(f"hairtool:{name}")
        if not pv or not pv.HasAuthoredValue():
            out[attr] = None
            continue
        values = np.asarray(pv.Get())
        size = pv.GetElementSize()
        if type_name in (Sdf.ValueTypeNames.IntArray, Sdf.ValueTypeNames.FloatArray) and size > 1:
            values = values.reshape(-1, size)
        if len(values) != n:
            raise InputError(
                f"{location(file, str(prim.GetPath()), 'primvars:hairtool:' + name)}: has "
                f"{len(values)} elements but the prim has {n} points"
            )
        out[attr] = values
    return out


def find_bake(stage: Usd.Stage, file: str) -> Usd.Prim:
    """The only prim with ``HairtoolBakeAPI`` (InputError where there is none, or several)."""
    schemas.register()
    found = [p for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API)]
    if not found:
        raise InputError(
            f"{file}: holds no bake data (no prim with {schemas.BAKE_API}); run `hairtool bake` first"
        )
    if len(found) > 1:
        raise InputError(f"{file}: holds {len(found)} bakes: {', '.join(str(p.GetPath()) for p in found)}")
    return found[0]


def hairtool_prim_of(stage: Usd.Stage, file: str) -> str:
    """hairtool's prim of a bake output (the parent of the bake's hair, or of the bake itself)."""
    scope = find_bake(stage, file)
    rel = scope.GetRelationship("hairtool:bake:hair")
    targets = rel.GetTargets() if rel else []
    anchor = targets[0] if targets else scope.GetPath()
    return str(anchor.GetParentPath())


def read_bake(stage: Usd.Stage, file: str, bake_path: str | None = None) -> tuple[Bake, list[str], list[str]]:
    """Load the bake data of a stage written by :func:`write_bake`.

    Returns (bake, guide prim paths, scalp prim paths). Without ``bake_path`` the only prim
    with ``HairtoolBakeAPI`` is used.
    """
    schemas.register()
    if bake_path is None:
        scope = find_bake(stage, file)
    else:
        scope = stage.GetPrimAtPath(bake_path)
        if not scope or not scope.HasAPI(schemas.BAKE_API):
            raise InputError(f"{location(file, bake_path)}: is not a bake prim ({schemas.BAKE_API})")
    guides = [str(p) for p in scope.GetRelationship("hairtool:bake:guides").GetTargets()]
    scalp = [str(p) for p in scope.GetRelationship("hairtool:bake:scalp").GetTargets()]
    children = stage.GetPrimAtPath(scope.GetRelationship("hairtool:bake:children").GetTargets()[0])
    clumps = stage.GetPrimAtPath(scope.GetRelationship("hairtool:bake:clumps").GetTargets()[0])
    c = _read_primvars(children, _CHILD_PRIMVARS, file)
    k = _read_primvars(clumps, _CLUMP_PRIMVARS, file)
    pts = np.asarray(UsdGeom.Points(children).GetPointsAttr().Get(), np.float32).reshape(-1, 3)
    nrm = np.asarray(UsdGeom.Points(children).GetNormalsAttr().Get(), np.float32).reshape(-1, 3)
    st = UsdGeom.PrimvarsAPI(children).GetPrimvar("st")
    recipe = json.loads(scope.GetAttribute("hairtool:bake:recipe").Get() or "{}")
    modes = recipe.get("deviations", {}).get(
        "modes", c["deviation"].shape[1] // 2 if c["deviation"].ndim > 1 else 1
    )
    bake = Bake(
        root_face=c["root_face"].astype(np.int32),
        root_bary=c["root_bary"].astype(np.float32),
        root_uv=np.asarray(st.Get(), np.float32) if st and st.HasAuthoredValue() else None,
        root_position=pts,
        root_normal=nrm,
        root_tangent=c["root_tangent"].astype(np.float32),
        group=c["group"].astype(np.int32),
        guide_indices=c["guide_indices"].astype(np.int32),
        guide_weights=c["guide_weights"].astype(np.float32),
        clump_id=c["clump_id"].astype(np.int32),
        clump_offset=c["clump_offset"].astype(np.float32),
        combination=c["combination"].astype(np.float32),
        deviation=c["deviation"].astype(np.float32).reshape(len(pts), modes, 2),
        width_scale=c["width_scale"].astype(np.float32),
        stray=c["stray"].astype(bool),
        lod_rank=c["lod_rank"].astype(np.float32),
        clump_guide_indices=k["clump_guide_indices"].astype(np.int32),
        clump_guide_weights=k["clump_guide_weights"].astype(np.float32),
        clump_position=np.asarray(UsdGeom.Points(clumps).GetPointsAttr().Get(), np.float32).reshape(-1, 3),
        clump_normal=np.asarray(UsdGeom.Points(clumps).GetNormalsAttr().Get(), np.float32).reshape(-1, 3),
        clump_tangent=k["clump_tangent"].astype(np.float32),
        guide_root_normal=np.asarray(scope.GetAttribute("hairtool:bake:guideRootNormals").Get(), np.float32),
        guide_root_tangent=np.asarray(
            scope.GetAttribute("hairtool:bake:guideRootTangents").Get(), np.float32
        ),
        guide_valid=np.asarray(scope.GetAttribute("hairtool:bake:guideValid").Get()).astype(bool),
        density=np.zeros(0, np.float32),
        combination_face=np.zeros(0, np.float32),
        lod_density=c["lod_density"],
        lod_width=c["lod_width"],
        recipe=recipe,
    )
    return bake, guides, scalp
