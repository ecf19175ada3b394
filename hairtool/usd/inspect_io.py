"""Read everything ``hairtool inspect`` shows from one USD file, as plain arrays.

A baked file (``hairtool bake``) composes over its groom: the guides, the scalp with its per-triangle
density (``primvars:hairtool:density``, uniform), the bake data (``HairtoolBakeAPI``) and the final
hair, found through the bake's ``hairtool:bake:hair`` (``<hairtool prim>/hair/lod{i}``, BasisCurves
with uniform ``hairtool:guide``/``clumpId``/``childId``, or an Xform of chunk prims for large grooms,
read as one level: :mod:`hairtool.usd.hair_io`). An un-baked groom holds guides and a scalp only;
:func:`read_inspect_data` reads whatever is there.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom

from hairtool.bake import Bake
from hairtool.curves import Curves, Scalp
from hairtool.errors import InputError, location
from hairtool.usd import schemas
from hairtool.usd.hair_io import find_hair_roots, level_curve_prims, lod_levels
from hairtool.usd.read import _stage_frame, normalize_curves, open_stage, read_groom, read_raw_curves

#: The per-triangle density primvar the bake authors on the scalp (hairs per scene unit²).
DENSITY_PRIMVAR = "hairtool:density"


@dataclass(frozen=True, eq=False)
class InspectData:
    """What one file holds for inspection. F scalp triangles, L LOD levels.

    Attributes:
        source: the file read.
        guides: the guide curves (the bake's guide prims in a baked file).
        scalp: the scalp, or None where the file has none.
        density: (F,) float32 hairs per scene unit² per scalp triangle, or None (not baked).
        hair: final hair per LOD level (level i read from ``hair_paths[i]``); its uniform
            primvars ``hairtool:guide``, ``hairtool:clumpId``, ``hairtool:childId`` are carried.
        hair_paths: prim path of each level.
        bake: the bake data (``density`` filled from the scalp primvar), or None (not baked).
        up_axis: "Y" or "Z".
        meters_per_unit: the stage's units.
        findings: validation findings (warnings, infos) of the guides and scalp.
    """

    source: str
    guides: Curves
    scalp: Scalp | None
    density: np.ndarray | None = None
    hair: tuple[Curves, ...] = ()
    hair_paths: tuple[str, ...] = ()
    bake: Bake | None = None
    up_axis: str = "Y"
    meters_per_unit: float = 0.01
    findings: list = field(default_factory=list)


def read_face_density(stage: Usd.Stage, file: str, scalp: Scalp) -> np.ndarray | None:
    """(F,) float32 ``primvars:hairtool:density`` per scalp triangle, or None where no mesh has it.

    A uniform primvar (what the bake writes) has one value per source polygon and is spread to
    that polygon's triangles; any other interpolation is averaged over each triangle's corners.
    """
    out = np.zeros(scalp.num_triangles, np.float32)
    found = False
    for k, name in enumerate(scalp.mesh_names):
        sel = np.flatnonzero(scalp.mesh_ids == k)
        pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(name)).GetPrimvar(DENSITY_PRIMVAR)
        if not pv or not pv.HasAuthoredValue():
            continue
        found = True
        if pv.GetInterpolation() == UsdGeom.Tokens.uniform:
            values = np.asarray(pv.ComputeFlattened(), np.float32).reshape(-1)
            faces = scalp.face_ids[sel]
            if len(faces) and faces.max() >= len(values):
                raise InputError(
                    f"{location(file, name, 'primvars:' + DENSITY_PRIMVAR)}: has {len(values)} values but "
                    f"the mesh has {int(faces.max()) + 1} faces (a uniform primvar needs one per face)"
                )
            out[sel] = values[faces]
        elif DENSITY_PRIMVAR in scalp.primvars:
            out[sel] = (
                np.asarray(scalp.primvars[DENSITY_PRIMVAR][sel], np.float32).reshape(len(sel), -1).mean(1)
            )
    return out if found else None


def _hair_prims(stage: Usd.Stage) -> list[Usd.Prim]:
    """The final hair's levels in order: the bake's ``hairtool:bake:hair`` target, else the first
    prim whose children are ``lod{i}`` levels (empty where there is no final hair)."""
    bake = next((p for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API)), None)
    roots = find_hair_roots(stage, bake)
    return lod_levels(roots[0]) if roots else []


def read_hair_levels(
    stage: Usd.Stage, time: float | None = None
) -> tuple[tuple[Curves, ...], tuple[str, ...]]:
    """Final hair per LOD level (:func:`_hair_prims`), normalized like guides, and the paths.

    Read without re-validating (the bake wrote it); world transforms and the stage's frame applied.
    """
    prims = _hair_prims(stage)
    cache = UsdGeom.XformCache(Usd.TimeCode.EarliestTime() if time is None else Usd.TimeCode(time))
    frame = _stage_frame(str(UsdGeom.GetStageUpAxis(stage)), None, 1.0)
    levels = tuple(
        normalize_curves([read_raw_curves(c, time, cache) for c in level_curve_prims(p)], frame)
        for p in prims
    )
    return levels, tuple(str(p.GetPath()) for p in prims)


def _guides_besides_hair(stage: Usd.Stage) -> list[str]:
    """Default guides of a file holding final hair but no bake (``hairtool interpolate`` output).

    Every BasisCurves prim except the final hair's levels; empty (``read_groom``'s
    own default) where the file has no final hair.
    """
    hair = {str(c.GetPath()) for p in _hair_prims(stage) for c in level_curve_prims(p)}
    if not hair:
        return []
    return [
        str(p.GetPath())
        for p in stage.Traverse()
        if p.IsA(UsdGeom.BasisCurves) and str(p.GetPath()) not in hair
    ]


def read_inspect_data(
    path: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    time: float | None = None,
) -> InspectData:
    """Guides, scalp, density, final hair and bake of a file, whichever it holds.

    Args:
        path: a baked file (guides and scalp default to the bake's) or an un-baked groom.
        guides, scalp: prim paths as for ``read_groom`` (empty: the bake's, else the defaults,
            leaving out final hair levels).
        time: time code to read (None: the default time, or the first sample).
    Raises:
        InputError: unreadable file, invalid guides/scalp, broken bake data.
        UsageError: ambiguous default prims in an un-baked groom.
    """
    from hairtool.usd.bake_io import read_bake

    file = os.fspath(path)
    stage = open_stage(file)
    schemas.register()
    baked = None
    if any(p.HasAPI(schemas.BAKE_API) for p in stage.Traverse()):
        baked, bake_guides, bake_scalp = read_bake(stage, file)
        guides = list(guides) or bake_guides
        scalp = list(scalp) or bake_scalp
    elif not guides:
        guides = _guides_besides_hair(stage)
    groom, findings = read_groom(file, guides, scalp, time=time)
    if baked is not None and groom.guides.num_curves != len(baked.guide_valid):
        raise InputError(
            f"{file}: the bake was made for {len(baked.guide_valid)} guides ({', '.join(bake_guides)}) "
            f"but the guides chosen have {groom.guides.num_curves} curves ({', '.join(guides)})"
        )
    density = read_face_density(stage, file, groom.scalp) if groom.scalp is not None else None
    if baked is not None and density is not None:
        baked = dataclasses.replace(baked, density=density)
    hair, hair_paths = read_hair_levels(stage, time)
    return InspectData(
        source=file,
        guides=groom.guides,
        scalp=groom.scalp,
        density=density,
        hair=hair,
        hair_paths=hair_paths,
        bake=baked,
        up_axis=groom.up_axis,
        meters_per_unit=groom.meters_per_unit,
        findings=findings,
    )
