"""Write final hair to USD: one BasisCurves prim per LOD level, under a UsdLod LOD root.

Layout (documented in README, "Output"): ``/Groom/hair`` (Xform, ``LODRootAPI``) holds
``lod0`` (the full groom), ``lod1``, ... in order, each a BasisCurves prim with *all* its
children (one prim in all, not one per guide group: the ``hairtool:group`` primvar keeps the
group); ``/Groom/hairLodDistance`` is the ``LODDistanceHeuristic`` whose thresholds are the
recipe's level distances.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom, UsdLod, Vt

from hairtool.curves import Basis, Curves, Primvar
from hairtool.usd.write import write_curves


@dataclass
class HairLevel:
    """One LOD level: points (N, S, 3) or {time: (N, S, 3)}, widths (N, S), uniform primvars."""

    points: np.ndarray | Mapping[float, np.ndarray]
    widths: np.ndarray
    distance: float = 0.0
    primvars: dict[str, Primvar] = field(default_factory=dict)


def write_hair(
    stage: Usd.Stage, root: str, levels: Sequence[HairLevel], curve_type: str = "bspline"
) -> list[str]:
    """Author the levels; returns the prim paths written."""
    hair_path = f"{root.rstrip('/')}/hair"
    hair = UsdGeom.Xform.Define(stage, hair_path)
    basis = Basis.BSPLINE if curve_type == "bspline" else Basis.LINEAR
    written = []
    for i, level in enumerate(levels):
        by_time = dict(level.points) if isinstance(level.points, Mapping) else None
        first = next(iter(by_time.values())) if by_time else level.points
        n, s = first.shape[:2]
        curves = Curves(
            points=np.ascontiguousarray(first.reshape(-1, 3)),
            counts=np.full(n, s, np.int32),
            basis=np.full(n, basis, np.int8),
            widths=np.ascontiguousarray(level.widths.reshape(-1), np.float32),
            primvars=level.primvars,
        )
        flat_by_time = {t: np.asarray(p).reshape(-1, 3) for t, p in by_time.items()} if by_time else None
        path = f"{hair_path}/lod{i}"
        write_curves(
            stage,
            path,
            curves,
            points_by_time=flat_by_time,
            wrap="pinned" if basis == Basis.BSPLINE else "nonperiodic",
        )
        written.append(path)
    if len(levels) > 1:
        UsdLod.RootAPI.Apply(hair.GetPrim())
        heuristic = UsdLod.DistanceHeuristic.Define(stage, f"{root.rstrip('/')}/hairLodDistance")
        heuristic.CreateThresholdsAttr(Vt.FloatArray([float(lv.distance) for lv in levels[1:]]))
        UsdLod.RootAPI(hair.GetPrim()).CreateLodHeuristicsRel().SetTargets([heuristic.GetPath()])
        written.append(str(heuristic.GetPath()))
    return written


def uniform_primvar(values: np.ndarray, type_name: str) -> Primvar:
    return Primvar(np.ascontiguousarray(values), "uniform", type_name)
