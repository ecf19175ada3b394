"""Write final hair to USD: the LOD levels under a UsdLod LOD root, whole or in chunk layers.

Layout (documented in README, "Output"): ``/Groom/hair`` (Xform, ``LODRootAPI``) holds
``lod0`` (the full groom), ``lod1``, ... in order; ``/Groom/hairLodDistance`` is the
``LODDistanceHeuristic`` whose thresholds are the recipe's level distances. A level is either

- **whole**: ``lod{i}`` is one BasisCurves prim with *all* its children in the output layer (one
  prim in all, not one per guide group: the ``hairtool:group`` primvar keeps the group); or
- **chunked** (a level of more than ``[output].chunk_children`` children, written from a
  :class:`LevelSource`): ``lod{i}`` is an Xform whose children ``chunk0000``, ``chunk0001``, ...
  are BasisCurves prims of ``chunk_children`` strands each, in child order. Each chunk's data lives
  in its own layer ``OUT_hair/lod{i}_chunk{k:04d}.usdc`` (beside ``OUT.usdc``), brought in by a
  payload; the output layer keeps only the prim, its type and its ``extent``. Every chunk layer is
  saved and closed as soon as it is written, so memory holds one chunk at a time, not the level:
  an Sdf layer keeps every authored array until it is saved, so one layer for all the hair would
  hold the whole groom.

:class:`HairFiles` makes the chunk layers part of the output's atomic write: they are written into
a temporary folder that replaces ``OUT_hair/`` only when the output layer is about to be renamed
in place, and a failure before that rename leaves the previous output (file and folder) untouched.
(Two renames are not one: a process killed between them leaves the new chunk layers beside the
previous output layer.)
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLod, Vt

from hairtool.curves import Basis, Curves, Primvar
from hairtool.errors import UsageError
from hairtool.usd.write import write_curves

#: File names of chunk layers inside ``OUT_hair/`` (anything else there is not hairtool's).
CHUNK_LAYER = re.compile(r"lod\d+_chunk\d{4,}\.usdc$")
_CHUNK_PRIM = re.compile(r"chunk\d{4,}$")


@dataclass
class HairLevel:
    """One LOD level: points (N, S, 3) or {time: (N, S, 3)}, widths (N, S), uniform primvars."""

    points: np.ndarray | Mapping[float, np.ndarray]
    widths: np.ndarray
    distance: float = 0.0
    primvars: dict[str, Primvar] = field(default_factory=dict)


@dataclass
class LevelSource:
    """One LOD level made on demand: ``make(start, stop)`` is the :class:`HairLevel` of its
    children ``start:stop`` (in the level's order), so a writer can hold one chunk at a time."""

    num_children: int
    distance: float
    make: Callable[[int, int], HairLevel]


class HairFiles:
    """The chunk layers of the output ``OUT.usd*``: ``OUT_hair/lod{i}_chunk{k:04d}.usdc``.

    Use as a context manager around the output's own atomic write; call :meth:`commit` last
    thing before the output layer is saved. Layers go to a temporary folder beside the output;
    ``commit`` moves the previous ``OUT_hair/`` aside and the new one in place; leaving the block
    normally deletes the previous one, leaving it by an exception restores it and deletes the
    new layers. A previous ``OUT_hair/`` holding anything but chunk layers is never touched
    (writing chunks then is a usage error).
    """

    def __init__(self, output: str | os.PathLike) -> None:
        path = os.path.abspath(os.fspath(output))
        self.folder, file = os.path.split(path)
        self.name = f"{os.path.splitext(file)[0]}_hair"
        self.final = os.path.join(self.folder, self.name)
        self.layers: list[str] = []  # file names written, in order
        self._tmp: str | None = None
        self._backup: str | None = None  # the previous OUT_hair/, moved aside by commit
        self._moved_in = False  # the new layers are at OUT_hair/

    def __enter__(self) -> HairFiles:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            if self._backup:
                shutil.rmtree(self._backup, ignore_errors=True)
            return
        # roll back: the output layer did not land, so neither do its chunks
        if self._moved_in:
            shutil.rmtree(self.final, ignore_errors=True)
        if self._backup:
            os.rename(self._backup, self.final)
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def _previous_is_ours(self) -> bool:
        if not os.path.lexists(self.final):
            return False
        if not os.path.isdir(self.final) or os.path.islink(self.final):
            return False
        return all(CHUNK_LAYER.match(n) for n in os.listdir(self.final))

    def new_layer(self, file_name: str) -> tuple[str, str]:
        """(where to write the layer now, the asset path the output layer refers to it by)."""
        if self._tmp is None:
            if os.path.lexists(self.final) and not self._previous_is_ours():
                raise UsageError(
                    f"{self.final}: exists and holds files hairtool did not write; the chunked hair "
                    "layers go there (remove it or choose another output name)"
                )
            os.makedirs(self.folder, exist_ok=True)
            self._tmp = tempfile.mkdtemp(prefix=f".{self.name}.", suffix=".tmp", dir=self.folder)
            os.chmod(self._tmp, 0o777 & ~_umask())  # mkdtemp's 0700 -> what a plain mkdir gives
        self.layers.append(file_name)
        return os.path.join(self._tmp, file_name), f"./{self.name}/{file_name}"

    def commit(self) -> None:
        """Put the new chunk layers in place (a stale ``OUT_hair/`` of ours goes aside either way)."""
        if self._previous_is_ours():
            aside = tempfile.mkdtemp(prefix=f".{self.name}.", suffix=".old", dir=self.folder)
            os.rmdir(aside)
            os.rename(self.final, aside)
            self._backup = aside
        if self._tmp:
            os.rename(self._tmp, self.final)
            self._tmp, self._moved_in = None, True


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_hair(
    stage: Usd.Stage,
    root: str,
    levels: Sequence[HairLevel | LevelSource],
    curve_type: str = "bspline",
    *,
    chunk_children: int | None = None,
    files: HairFiles | None = None,
) -> list[str]:
    """Author the levels; returns the prim paths written.

    A :class:`LevelSource` of more than ``chunk_children`` children is written chunked (module
    docstring) into ``files``; any other level whole.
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
    files: HairFiles,
) -> list[str]:
    """Level ``index`` as an Xform of chunk prims, each a payload of its own (saved, closed) layer."""
    # the payloads point at the final OUT_hair/ (a previous output's, or nothing, until commit):
    # the stage being authored must not load them
    stage.SetLoadRules(Usd.StageLoadRules.LoadNone())
    UsdGeom.Xform.Define(stage, path)
    written = [path]
    up_axis, meters_per_unit = UsdGeom.GetStageUpAxis(stage), UsdGeom.GetStageMetersPerUnit(stage)
    for k, start in enumerate(range(0, level.num_children, chunk_children)):
        stop = min(start + chunk_children, level.num_children)
        file_path, asset = files.new_layer(f"lod{index}_chunk{k:04d}.usdc")
        extents = _write_chunk_layer(file_path, level.make(start, stop), basis, up_axis, meters_per_unit)
        prim = UsdGeom.BasisCurves.Define(stage, f"{path}/chunk{k:04d}")
        prim.GetPrim().GetPayloads().AddPayload(Sdf.Payload(asset))
        extent = prim.CreateExtentAttr()  # bounds without loading the payload
        for time, value in extents:
            extent.Set(value, time)
        written.append(str(prim.GetPath()))
    return written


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


def uniform_primvar(values: np.ndarray, type_name: str) -> Primvar:
    return Primvar(np.ascontiguousarray(values), "uniform", type_name)
