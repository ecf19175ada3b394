"""Write final hair to USD: the LOD levels under a UsdLod LOD root, whole or in chunk layers.

Layout (documented in README, "Output"), below hairtool's prim ``ROOT`` (``/Groom/hairtool`` by
default): ``ROOT/hair`` (Xform, ``LODRootAPI``) holds ``lod0`` (the full groom), ``lod1``, ... in
order; ``ROOT/hairLodDistance`` is the ``LODDistanceHeuristic`` whose thresholds are the recipe's
level distances. A level is either

- **whole**: ``lod{i}`` is one BasisCurves prim with *all* its children in the output layer (one
  prim in all, not one per guide group: the ``hairtool:group`` primvar keeps the group); or
- **chunked** (a level of more than ``[output].chunk_children`` children, written from a
  :class:`~hairtool.lod.LevelSource`): ``lod{i}`` is an Xform whose children ``chunk0000``,
  ``chunk0001``, ... are BasisCurves prims of ``chunk_children`` strands each, in child order. Each
  chunk's data lives in its own layer ``lod{i}_chunk{k:04d}.usdc``, a companion file of the output
  (``OUT_data/<generation>/``, :mod:`hairtool.usd.output`), brought in by a payload; the output
  layer keeps only the prim, its type and its ``extent``. Every chunk layer is saved and closed as
  soon as it is written, so memory holds one chunk at a time, not the level: an Sdf layer keeps
  every authored array until it is saved, so one layer for all the hair would hold the whole groom.
  The payload list is authored explicitly, so a chunk prim of an earlier output this one composes
  over (``interpolate`` over a bake) brings this output's layer only.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLod, Vt

from hairtool.curves import Basis, Curves, Primvar
from hairtool.lod import HairLevel, LevelSource
from hairtool.usd.output import OutputSet
from hairtool.usd.write import write_curves

__all__ = ["HairLevel", "LevelSource", "level_curve_prims", "lod_levels", "write_hair"]

_CHUNK_PRIM = re.compile(r"chunk\d{4,}$")
_LOD_NAME = re.compile(r"lod(\d+)$")


def write_hair(
    stage: Usd.Stage,
    root: str,
    levels: Sequence[HairLevel | LevelSource],
    curve_type: str = "bspline",
    *,
    chunk_children: int | None = None,
    files: OutputSet | None = None,
) -> list[str]:
    """Author the levels as ``root/hair/lod{i}``; returns the prim paths written.

    A :class:`LevelSource` of more than ``chunk_children`` children is written chunked (module
    docstring) as companions of ``files``; any other level whole. The chunk prims' payloads are
    authored when ``files.finish()`` is called (their asset paths hold the generation).
    """
    hair_path = f"{root.rstrip('/')}/hair"
    hair = UsdGeom.Xform.Define(stage, hair_path)
    basis = Basis.BSPLINE if curve_type == "bspline" else Basis.LINEAR
    written = []
    for i, level in enumerate(levels):
        path = f"{hair_path}/lod{i}"
        if isinstance(level, LevelSource):
            if files is not None and chunk_children and level.num_children > chunk_children:
                written += _write_chunked(stage, path, i, level, basis, chunk_children, files)
                continue
            level = level.make(0, level.num_children)
        _write_level(stage, path, level, basis)
        written.append(path)
    if len(levels) > 1:
        UsdLod.RootAPI.Apply(hair.GetPrim())
        heuristic = UsdLod.DistanceHeuristic.Define(stage, f"{root.rstrip('/')}/hairLodDistance")
        heuristic.CreateThresholdsAttr(Vt.FloatArray([float(lv.distance) for lv in levels[1:]]))
        UsdLod.RootAPI(hair.GetPrim()).CreateLodHeuristicsRel().SetTargets([heuristic.GetPath()])
        written.append(str(heuristic.GetPath()))
    return written


def write_clip_layer(
    path: str,
    root: str,
    levels: Sequence[HairLevel],
    curve_type: str,
    up_axis: str,
    meters_per_unit: float,
) -> None:
    """One value-clip layer of the farm form: hairtool's prim ``root`` with the hair only (its
    ancestors as ``over`` s, so the layer adds to whatever it is composed with), written atomically."""
    from hairtool.usd.compose import define_root
    from hairtool.usd.write import atomic_stage

    with atomic_stage(path) as stage:
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
        for prefix in Sdf.Path(root).GetPrefixes()[:-1]:
            stage.OverridePrim(prefix)
        define_root(stage, root)
        write_hair(stage, root, levels, curve_type)
        times = sorted({t for lv in levels if isinstance(lv.points, Mapping) for t in lv.points})
        if times:  # StitchClips reads each clip's time range from these
            stage.SetStartTimeCode(times[0])
            stage.SetEndTimeCode(times[-1])


def _write_level(stage: Usd.Stage, path: str, level: HairLevel, basis: Basis) -> UsdGeom.BasisCurves:
    """One level (or chunk) as one BasisCurves prim at ``path``."""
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
    return write_curves(
        stage,
        path,
        curves,
        points_by_time=flat_by_time,
        wrap="pinned" if basis == Basis.BSPLINE else "nonperiodic",
    )


def _write_chunked(
    stage: Usd.Stage,
    path: str,
    index: int,
    level: LevelSource,
    basis: Basis,
    chunk_children: int,
    files: OutputSet,
) -> list[str]:
    """Level ``index`` as an Xform of chunk prims, each a payload of its own (saved, closed) layer."""
    # the payloads point at OUT_data/ (nothing there until the commit): the stage being
    # authored must not load them
    stage.SetLoadRules(Usd.StageLoadRules.LoadNone())
    UsdGeom.Xform.Define(stage, path)
    written = [path]
    up_axis, meters_per_unit = UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)
    for k, start in enumerate(range(0, level.num_children, chunk_children)):
        stop = min(start + chunk_children, level.num_children)
        name = f"lod{index}_chunk{k:04d}.usdc"
        extents = _write_chunk_layer(
            files.companion(name), level.make(start, stop), basis, up_axis, meters_per_unit
        )
        prim = UsdGeom.BasisCurves.Define(stage, f"{path}/chunk{k:04d}")
        files.after_finish(_payload_author(prim.GetPrim(), files, name))
        extent = prim.CreateExtentAttr()  # bounds without loading the payload
        for time, value in extents:
            extent.Set(value, time)
        written.append(str(prim.GetPath()))
    return written


def _payload_author(prim: Usd.Prim, files: OutputSet, name: str):
    """Authors ``prim``'s payload (explicit: it replaces any a weaker layer has) once known."""

    def author() -> None:
        prim.GetPayloads().SetPayloads([Sdf.Payload(files.asset(name))])

    return author


def _write_chunk_layer(
    file_path: str, level: HairLevel, basis: Basis, up_axis, meters_per_unit: float
) -> list[tuple[Usd.TimeCode, Vt.Vec3fArray]]:
    """Write one chunk's layer (default prim ``/hair``), save and release it; returns its extents."""
    layer = Sdf.Layer.CreateNew(file_path)
    chunk_stage = Usd.Stage.Open(layer)
    UsdGeom.SetStageUpAxis(chunk_stage, up_axis)
    UsdGeom.SetStageMetersPerUnit(chunk_stage, meters_per_unit)
    attr = _write_level(chunk_stage, "/hair", level, basis).GetExtentAttr()
    chunk_stage.SetDefaultPrim(chunk_stage.GetPrimAtPath("/hair"))
    samples = attr.GetTimeSamples()
    extents = (
        [(Usd.TimeCode(t), attr.Get(t)) for t in samples]
        if samples
        else [(Usd.TimeCode.Default(), attr.Get())]
    )
    layer.Save()
    del attr, chunk_stage, layer  # the layer (the chunk's only copy in USD) leaves memory here
    return extents


def level_curve_prims(prim: Usd.Prim) -> list[Usd.Prim]:
    """The BasisCurves prims of one hair level: ``[prim]`` for a whole level, the chunk prims in
    order for a chunked one (an Xform of ``chunk{k:04d}`` BasisCurves), else ``[]``."""
    if prim.IsA(UsdGeom.BasisCurves):
        return [prim]
    return [c for c in prim.GetChildren() if _CHUNK_PRIM.match(c.GetName()) and c.IsA(UsdGeom.BasisCurves)]


def lod_levels(prim: Usd.Prim) -> list[Usd.Prim]:
    """The children ``lod0``, ``lod1``, ... of a hair root (BasisCurves, or chunked levels) in
    index order; ``[]`` where ``prim`` is no hair root."""
    levels = []
    for child in prim.GetChildren():
        match = _LOD_NAME.match(child.GetName())
        if match and level_curve_prims(child):
            levels.append((int(match.group(1)), child))
    return [p for _, p in sorted(levels, key=lambda pair: pair[0])]


def find_hair_roots(stage: Usd.Stage, bake_prim: Usd.Prim | None = None) -> list[Usd.Prim]:
    """The final hair roots of a stage: the bake's ``hairtool:bake:hair`` target where a bake
    names one, else every prim whose children are ``lod{i}`` levels."""
    if bake_prim is not None:
        rel = bake_prim.GetRelationship("hairtool:bake:hair")
        targets = rel.GetTargets() if rel else []
        found = [stage.GetPrimAtPath(t) for t in targets]
        found = [p for p in found if p and lod_levels(p)]
        if found:
            return found
    return [p for p in stage.Traverse() if lod_levels(p)]


def uniform_primvar(values: np.ndarray, type_name: str) -> Primvar:
    return Primvar(np.ascontiguousarray(values), "uniform", type_name)
