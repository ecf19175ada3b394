"""Read what ``hairtool preview`` renders from a USD stage: camera, lights, hair curves, meshes.

Which prims (docs/preview.md, "What is read"):

- **Camera**: ``--camera PRIM``; else the camera of the stage's ``UsdRender.Settings`` (the stage's
  ``renderSettingsPrimPath``, or the only Settings prim); else the only ``UsdGeom.Camera``; else the
  automatic framing of :func:`hairtool.preview.scene.auto_camera`. Several cameras and none chosen
  is a usage error. Focal length, apertures and their offsets, clipping range, projection and the
  world transform are honoured (its scale is removed, so view depth is in scene units). The automatic
  camera looks from the side the groom faces (:func:`hairtool.preview.scene.facing_direction`, from
  the roots read here), or from the settings' ``view`` (always automatic, even with a stage camera),
  or orbits (``turntable``).
- **Lights**: every visible ``UsdLux.DistantLight``, ``SphereLight``, ``RectLight`` and
  ``DomeLight`` (intensity x 2^exposure, colour, ``inputs:shadow:enable``; sphere radius and
  ``treatAsPoint``; rect width, height and ``normalize``; a dome never casts shadows, and textures
  are ignored with a warning note); other light types are skipped with a note. None: the default
  key light (added by the render).
- **Hair**, in this order of preference: final hair (every final-hair LOD root: a prim whose
  children ``lod0``, ``lod1``... are BasisCurves), else guides + bake data (every prim with
  ``HairtoolBakeAPI``: the final hair is interpolated in memory by the render, see
  :class:`BakedHair`), else every visible BasisCurves prim as it is. ``--hair PRIM`` picks: a
  BasisCurves prim (rendered as it is), an LOD root, a bake prim, or any other prim (the same order
  of preference applied below it). An LOD chain renders one level, chosen by camera distance
  (below); so does a bake, with the levels of its recipe.
- **Time**: everything (points, transforms, camera, lights, visibility) is read at ``time`` (a USD
  time code); None reads the default time, falling back to the earliest time sample, as every
  hairtool reader does. On a stage with time samples, a time outside them is a usage error
  (:func:`hairtool.errors.check_in_range`).
- **Meshes**: every visible Mesh (opaque, ``displayColor`` or the default mesh colour).
- **Resolution**: the argument (or a settings layer's), else the ``UsdRender.Settings`` prim's
  ``resolution`` (its schema fallback, 2048 x 1080, where a Settings prim is chosen but no resolution
  is authored), else the settings' (the bake's recorded recipe, else the default).
- **Settings**: the ``[preview]`` section of the recipe recorded by the bake whose hair is rendered
  (``hairtool:bake:recipe``) under the caller's layers (flags, ``--set``), all through
  :meth:`hairtool.preview.scene.PreviewSettings.from_layers`.

LOD: the distance from the camera to the centre of lod0's world bounding box (or the LOD
heuristic's authored ``center``, in the LOD root's space) picks level i, the number of
``/Groom/hairLodDistance`` thresholds at or below that distance (so level 0 below the first
threshold). ``PreviewSettings.lod >= 0`` forces a level (clamped to the chain).

Purpose: what is found by search (no ``--hair``, or below a named ``--hair`` prim) renders only as
USD renders by default: invisible prims never, and prims of purpose ``default`` or ``render`` (a
bake output's guides have purpose ``guide``; ``proxy`` stands in for render geometry). A named
``--hair`` prim is rendered whatever its purpose, and below one the ``guide`` purpose is searched
too (``--hair /Groom/guides`` shows a bake's guides); ``proxy`` never. A bake prim is data, not
geometry: it is interpolated whatever its purpose (only its visibility counts).

Fallbacks: every attribute that is not authored reads as the USD schema's fallback (``Get()``, or
the prim definition's fallback; docs/preview.md lists each with the preview's value).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLod, UsdLux, UsdRender

from hairtool import validate
from hairtool.bake import Bake
from hairtool.curves import Curves
from hairtool.errors import InputError, UsageError, check_in_range, location
from hairtool.preview.scene import (
    FACING_ROOTS,
    Camera,
    Facing,
    Light,
    Mesh,
    PreviewScene,
    PreviewSettings,
    SettingsLayer,
    check_setting,
    empty_hair,
    empty_mesh,
    facing_direction,
    view_cameras,
)
from hairtool.usd import schemas
from hairtool.usd.hair_io import level_curve_prims
from hairtool.usd.read import (
    normalize_curves,
    normalize_scalp,
    open_stage,
    read_groom,
    read_guide_points,
    read_raw_curves,
    read_raw_mesh,
)

_LOD_NAME = re.compile(r"lod(\d+)$")
#: The purposes USD renders by default (``UsdGeomImageable``: "default" and "render"; not "proxy",
#: not "guide").
RENDER_PURPOSES = (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)
#: Below a prim named with ``--hair``: guides too (never proxies, which stand in for render prims).
PICKED_PURPOSES = (*RENDER_PURPOSES, UsdGeom.Tokens.guide)


@dataclass
class HairChoice:
    """The curves prims of one hair source: a plain prim list, an LOD chain, or a bake."""

    prims: list[Usd.Prim]
    lod_root: Usd.Prim | None = None
    thresholds: tuple[float, ...] = ()
    bake: Usd.Prim | None = None


@dataclass(frozen=True, eq=False)
class BakedHair:
    """Guides + bake data of a stage without final hair: what the render interpolates in memory.

    Attributes:
        path: the bake prim (``HairtoolBakeAPI``).
        bake: the bake data (:func:`hairtool.usd.bake_io.read_bake`).
        rest_guides: the guides the bake is applied to as its rest pose: the baked guide prims read
            at the default time (the earliest sample where they are animated), as
            ``hairtool interpolate`` reads them.
        guide_points: (P, 3) the guides' points at the rendered time, or None (the rest pose).
        meters_per_unit: the stage's units (the recipe's widths are millimetres).
        level: the LOD level of the recipe to interpolate; a fraction between two levels blends
            them (continuous LOD, :func:`hairtool.lod.blend_plan`).
        guide_paths: the baked guide prims (``hairtool:bake:guides``), whose points a posed file
            (``preview --guides``) gives anew.
    """

    path: str
    bake: Bake
    rest_guides: Curves
    guide_points: np.ndarray | None
    meters_per_unit: float
    level: float = 0
    guide_paths: tuple[str, ...] = ()


def _time(time: float | None = None) -> Usd.TimeCode:
    # the default time falls back to the earliest sample where only time samples are authored
    return Usd.TimeCode.EarliestTime() if time is None else Usd.TimeCode(time)


def _rendered(
    prim: Usd.Prim, time: float | None = None, purposes: Sequence[str] | None = RENDER_PURPOSES
) -> bool:
    """Whether ``prim`` is visible at ``time`` and of one of ``purposes`` (None: any purpose).

    Visibility (fallback ``inherited``) and purpose (fallback ``default``) are computed as USD does,
    through the ancestors.
    """
    img = UsdGeom.Imageable(prim)
    if not img:
        return True
    if img.ComputeVisibility(_time(time)) == UsdGeom.Tokens.invisible:
        return False
    return purposes is None or img.ComputePurpose() in purposes


def schema_fallback(prim: Usd.Prim, name: str):
    """USD's fallback value of attribute ``name`` on ``prim``: its prim definition's (type and applied
    API schemas), else the ``LightAPI``'s or ``ShadowAPI``'s (lights that do not apply them), else None."""
    value = prim.GetPrimDefinition().GetAttributeFallbackValue(name)
    if value is None:
        registry = Usd.SchemaRegistry()
        for api in ("LightAPI", "ShadowAPI"):
            definition = registry.FindAppliedAPIPrimDefinition(api)
            value = definition.GetAttributeFallbackValue(name) if definition else None
            if value is not None:
                break
    return value


def _value(prim: Usd.Prim, name: str, tc: Usd.TimeCode):
    """The value of ``name`` at ``tc``: authored, else the schema fallback (None where neither)."""
    attr = prim.GetAttribute(name)
    value = attr.Get(tc) if attr else None
    return schema_fallback(prim, name) if value is None else value


def _column(m) -> np.ndarray:
    """USD row-vector matrix -> (4, 4) float64 column-vector matrix."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


def _prim_at(stage: Usd.Stage, file: str, path: str, flag: str) -> Usd.Prim:
    """The prim at ``path``: a flag's (``--camera``, ``--hair``) that names none is a usage error
    (exit 2) with near matches, a relationship's is invalid input (exit 3)."""
    valid = Sdf.Path.IsValidPathString(path) and Sdf.Path(path).IsAbsolutePath()
    prim = stage.GetPrimAtPath(path) if valid else None
    if prim is None or not prim.IsValid():
        if flag.startswith("--"):
            from hairtool.usd.read import _suggest

            schema = UsdGeom.Camera if flag == "--camera" else Usd.Typed
            hint = _suggest(stage, path, schema, "Camera" if flag == "--camera" else "typed")
            raise UsageError(f"{location(file, path)}: no such prim ({flag} {path}); {hint}")
        raise InputError(f"{location(file, path)}: no such prim ({flag} {path})")
    return prim


# ----------------------------------------------------------------------------------------------------
# render settings, camera


def _render_settings(stage: Usd.Stage) -> UsdRender.Settings | None:
    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if settings:
        return settings
    found = [p for p in stage.Traverse() if p.IsA(UsdRender.Settings)]
    return UsdRender.Settings(found[0]) if len(found) == 1 else None


def read_camera(prim: Usd.Prim, file: str, time: float | None = None) -> Camera:
    """A :class:`Camera` from a ``UsdGeom.Camera`` prim at ``time`` (None: the default time)."""
    if not prim.IsA(UsdGeom.Camera):
        raise InputError(
            f"{location(file, str(prim.GetPath()))}: is a {prim.GetTypeName() or 'typeless prim'}, "
            "not a Camera"
        )
    gf = UsdGeom.Camera(prim).GetCamera(_time(time))
    m = _column(gf.transform)
    scale = np.linalg.norm(m[:3, :3], axis=0)
    if not (scale > 0).all() or not np.isfinite(m).all():
        raise InputError(
            f"{location(file, str(prim.GetPath()), 'xformOp')}: the camera transform is singular"
        )
    m[:3, :3] /= scale
    near, far = float(gf.clippingRange.min), float(gf.clippingRange.max)
    where = location(file, str(prim.GetPath()))
    if not (0 < near < far):
        raise InputError(f"{where}.clippingRange: ({near}, {far}) must satisfy 0 < near < far")
    ha, va, fl = float(gf.horizontalAperture), float(gf.verticalAperture), float(gf.focalLength)
    if not (ha > 0 and va > 0 and fl > 0):
        raise InputError(f"{where}: focal length {fl} and apertures ({ha}, {va}) must be > 0")
    return Camera(
        world_from_camera=m,
        focal_length=fl,
        horizontal_aperture=ha,
        vertical_aperture=va,
        horizontal_aperture_offset=float(gf.horizontalApertureOffset),
        vertical_aperture_offset=float(gf.verticalApertureOffset),
        near=near,
        far=far,
        projection="orthographic" if gf.projection == gf.Orthographic else "perspective",
        path=str(prim.GetPath()),
    )


def _choose_camera_prim(stage: Usd.Stage, file: str, camera: str | None, rs) -> Usd.Prim | None:
    if camera:
        return _prim_at(stage, file, camera, "--camera")
    if rs is not None:
        targets = rs.GetCameraRel().GetTargets()
        if targets:
            return _prim_at(stage, file, str(targets[0]), "UsdRender.Settings camera")
    cameras = [p for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
    if len(cameras) > 1:
        listing = "\n  ".join(str(p.GetPath()) for p in cameras)
        raise UsageError(f"{file}: holds {len(cameras)} cameras; say which with --camera PRIM:\n  {listing}")
    return cameras[0] if cameras else None


# ----------------------------------------------------------------------------------------------------
# lights


def _is_dome(prim: Usd.Prim) -> bool:
    dome_1 = getattr(UsdLux, "DomeLight_1", None)
    return prim.IsA(UsdLux.DomeLight) or (dome_1 is not None and prim.IsA(dome_1))


def _texture_note(prim: Usd.Prim, time: float | None) -> str | None:
    attr = prim.GetAttribute("inputs:texture:file")
    if not attr or not attr.HasAuthoredValue():
        return None
    value = attr.Get(_time(time))
    path = getattr(value, "path", "") if value is not None else ""
    if not path:
        return None
    return (
        f"warning: {prim.GetPath()}.inputs:texture:file ({path}) is ignored: the preview lights with the "
        f"{prim.GetTypeName()}'s colour x intensity only"
    )


def _finite_size(file: str, prim: Usd.Prim, name: str, time: float | None) -> float:
    value = float(_value(prim, f"inputs:{name}", _time(time)))  # RectLight fallback 1
    if not (np.isfinite(value) and value >= 0.0):
        where = location(file, str(prim.GetPath()), "inputs:" + name)
        raise InputError(f"{where}: {value} must be finite and >= 0")
    return value


def read_lights(stage: Usd.Stage, time: float | None = None, file: str = "") -> tuple[list[Light], list[str]]:
    """(lights, notes): every rendered distant, sphere, rect and dome light at ``time``.

    Notes name skipped light types and ignored textures. Raises InputError for a rect light of
    negative or non-finite size.
    """
    file = file or stage.GetRootLayer().identifier
    lights, notes = [], []
    tc = _time(time)
    cache = UsdGeom.XformCache(tc)
    for prim in stage.Traverse():
        if (
            not prim.HasAPI(UsdLux.LightAPI)
            and not prim.IsA(UsdLux.BoundableLightBase)
            and not prim.IsA(UsdLux.NonboundableLightBase)
        ):
            continue
        if not _rendered(prim, time):
            continue
        m = _column(cache.GetLocalToWorldTransform(prim))
        # unauthored: the schema's fallbacks (intensity 1, 50000 for a DistantLight; exposure 0;
        # colour white; shadows on, ShadowAPI's fallback, whether or not it is applied)
        intensity = float(_value(prim, "inputs:intensity", tc))
        exposure = float(_value(prim, "inputs:exposure", tc))
        color = tuple(float(c) for c in _value(prim, "inputs:color", tc))
        shadow = bool(_value(prim, "inputs:shadow:enable", tc))
        if bool(_value(prim, "inputs:enableColorTemperature", tc)):
            notes.append(
                f"warning: {prim.GetPath()}.inputs:colorTemperature is ignored: the preview lights with "
                "inputs:color only"
            )
        common = {
            "color": color,
            "intensity": intensity * 2.0**exposure,
            "shadow": shadow,
            "path": str(prim.GetPath()),
        }
        if prim.IsA(UsdLux.DistantLight):
            d = m[:3, :3] @ np.array([0.0, 0.0, -1.0])
            norm = np.linalg.norm(d)
            if not norm > 0:
                notes.append(f"{prim.GetPath()}: singular transform, light skipped")
                continue
            lights.append(Light(kind="distant", direction=tuple(float(v) for v in d / norm), **common))
        elif prim.IsA(UsdLux.SphereLight):
            radius = float(_value(prim, "inputs:radius", tc))  # fallback 0.5
            if bool(_value(prim, "treatAsPoint", tc)):
                radius = 0.0
            radius *= float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
            position = tuple(float(v) for v in m[:3, 3])
            lights.append(Light(kind="sphere", position=position, radius=radius, **common))
        elif prim.IsA(UsdLux.RectLight):
            # light from the centre along the frame's -Z; the transform's scale sizes the rectangle
            width = _finite_size(file, prim, "width", time) * float(np.linalg.norm(m[:3, 0]))
            height = _finite_size(file, prim, "height", time) * float(np.linalg.norm(m[:3, 1]))
            d = -m[:3, 2]
            norm = np.linalg.norm(d)
            if not norm > 0 or not np.isfinite(m).all():
                notes.append(f"{prim.GetPath()}: singular transform, light skipped")
                continue
            normalize = bool(_value(prim, "inputs:normalize", tc))
            if not normalize and width * height <= 0.0:
                notes.append(f"{prim.GetPath()}: a RectLight of zero area emits nothing (skipped)")
                continue
            note = _texture_note(prim, time)
            if note:
                notes.append(note)
            lights.append(
                Light(
                    kind="rect",
                    position=tuple(float(v) for v in m[:3, 3]),
                    direction=tuple(float(v) for v in d / norm),
                    width=width,
                    height=height,
                    normalize=normalize,
                    **common,
                )
            )
        elif _is_dome(prim):
            note = _texture_note(prim, time)
            if note:
                notes.append(note)
            lights.append(Light(kind="dome", **{**common, "shadow": False}))
        else:
            notes.append(f"{prim.GetPath()}: {prim.GetTypeName()} is not supported by the preview (skipped)")
    return lights, notes


# ----------------------------------------------------------------------------------------------------
# hair and meshes


def _lod_levels(prim: Usd.Prim) -> list[Usd.Prim]:
    """Children lod0, lod1, ... (BasisCurves, or chunked levels) in index order, or [] when prim is
    no LOD root."""
    levels = {}
    for child in prim.GetChildren():
        match = _LOD_NAME.match(child.GetName())
        if match and level_curve_prims(child):  # one BasisCurves, or an Xform of chunk prims
            levels[int(match.group(1))] = child
    if 0 not in levels:
        return []
    out = []
    for i in range(len(levels)):
        if i not in levels:
            break
        out.append(levels[i])
    return out


def _thresholds(root: Usd.Prim) -> tuple[tuple[float, ...], np.ndarray | None]:
    """(distance thresholds, centre (3,) in the root's space or None) of an LOD root."""
    if not root.HasAPI(UsdLod.RootAPI):
        return (), None
    for target in UsdLod.RootAPI(root).GetLodHeuristicsRel().GetTargets():
        heuristic = UsdLod.DistanceHeuristic(root.GetStage().GetPrimAtPath(target))
        if heuristic:
            values = heuristic.GetThresholdsAttr().Get() or []
            centre_attr = heuristic.GetCenterAttr()
            centre = np.array(centre_attr.Get(), dtype=np.float64) if centre_attr.HasAuthoredValue() else None
            return tuple(float(v) for v in values), centre
    return (), None


def _auto_hair(
    stage: Usd.Stage, top: Usd.Prim | None, time: float | None, purposes: Sequence[str] = RENDER_PURPOSES
) -> list[HairChoice]:
    """Final hair (LOD roots), else bakes, else plain visible curves of ``purposes``, below ``top``
    (None: the stage). A bake prim counts whatever its purpose (it is data; its hair is rendered)."""
    prims = list(Usd.PrimRange(top)) if top is not None else list(stage.Traverse())
    roots = []
    for prim in prims:
        levels = _lod_levels(prim)
        if levels and _rendered(prim, time, purposes):
            roots.append(HairChoice(levels, prim))
    if roots:
        return roots
    bakes = [HairChoice([], bake=p) for p in prims if p.HasAPI(schemas.BAKE_API) and _rendered(p, time, None)]
    if bakes:
        return bakes
    plain = [p for p in prims if p.IsA(UsdGeom.BasisCurves) and _rendered(p, time, purposes)]
    return [HairChoice(plain)] if plain else []


def bake_prim_paths(path: str | os.PathLike) -> list[str]:
    """The prims of a stage that carry bake data (``HairtoolBakeAPI``), in stage order."""
    stage = open_stage(os.fspath(path))
    return [str(p.GetPath()) for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API)]


def _choose_hair(
    stage: Usd.Stage, file: str, hair: str | None, time: float | None = None
) -> list[HairChoice]:
    if not hair:
        return _auto_hair(stage, None, time)
    prim = _prim_at(stage, file, hair, "--hair")
    if prim.IsA(UsdGeom.BasisCurves):
        return [HairChoice([prim])]
    levels = _lod_levels(prim)
    if levels:
        return [HairChoice(levels, prim)]
    if prim.HasAPI(schemas.BAKE_API):
        return [HairChoice([], bake=prim)]
    below = _auto_hair(stage, prim, time, PICKED_PURPOSES)
    if not below:
        raise InputError(
            f"{location(file, hair)}: holds no final hair, bake or BasisCurves prim (--hair {hair})"
        )
    return below


def _bake_levels(bake: Bake) -> tuple[tuple[float, ...], int]:
    """(distance thresholds, number of levels) of the recipe recorded in a bake."""
    levels = bake.recipe.get("lod") or [{"distance": 0.0}]
    return tuple(float(lv.get("distance", 0.0)) for lv in levels[1:]), len(levels)


def _read_baked(
    stage: Usd.Stage, file: str, prim: Usd.Prim, time: float | None
) -> tuple[Bake, Curves, np.ndarray | None, list[Usd.Prim]]:
    """(bake, rest guides, guide points at ``time`` or None, guide prims) of one bake prim."""
    from hairtool.usd.bake_io import read_bake

    where = location(file, str(prim.GetPath()))
    try:
        bake, guide_paths, scalp_paths = read_bake(stage, file, str(prim.GetPath()))
    except (IndexError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"{where}: incomplete bake data ({type(exc).__name__}: {exc})") from None
    if not guide_paths:
        raise InputError(f"{location(file, str(prim.GetPath()), 'hairtool:bake:guides')}: targets no guides")
    guide_prims = [_prim_at(stage, file, g, "hairtool:bake:guides") for g in guide_paths]
    for g in scalp_paths:
        _prim_at(stage, file, g, "hairtool:bake:scalp")
    rest, _ = read_groom(file, guide_paths, scalp_paths)
    if len(rest.guides.counts) != len(bake.guide_root_normal):
        raise InputError(
            f"{location(file, guide_paths[0])}: the bake has {len(bake.guide_root_normal)} guides but its "
            f"guide prims hold {rest.guides.num_curves} curves"
        )
    points = None
    if time is not None and rest.time_codes:
        points = read_guide_points(file, guide_paths, [float(time)])[0]
    return bake, rest.guides, points, guide_prims


def _world_box(prims: Sequence[Usd.Prim], time: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    if not prims:
        return lo, hi
    # guide prims count too (a bake's hair is framed by its guides)
    purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render, UsdGeom.Tokens.guide]
    cache = UsdGeom.BBoxCache(_time(time), purposes, useExtentsHint=True)
    for prim in prims:
        box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        if box.IsEmpty():
            continue
        lo = np.minimum(lo, np.array(box.GetMin(), dtype=np.float64))
        hi = np.maximum(hi, np.array(box.GetMax(), dtype=np.float64))
    return lo, hi


def choose_lod(
    thresholds: Sequence[float], distance: float, num_levels: int, forced: int = -1, blend: bool = True
) -> float:
    """:func:`choose_level`, continuous: in the last :data:`hairtool.lod.BLEND_BAND` of a level's
    distance interval the level blends toward the next, reaching it at the next threshold (a
    fraction between the two; :func:`hairtool.lod.blend_plan`). Whole with ``blend`` off, a forced
    level, or at the last level."""
    from hairtool.lod import BLEND_BAND

    level = choose_level(thresholds, distance, num_levels, forced)
    if forced >= 0 or not blend or level >= num_levels - 1:
        return float(level)
    lo = float(thresholds[level - 1]) if level > 0 else 0.0
    hi = float(thresholds[level])
    start = hi - BLEND_BAND * (hi - lo)
    if not distance > start or hi <= start:
        return float(level)
    return level + min((distance - start) / (hi - start), 1.0)


def choose_level(thresholds: Sequence[float], distance: float, num_levels: int, forced: int = -1) -> int:
    """The LOD level for a camera distance: how many thresholds are <= distance (clamped). A forced
    level (``--set lod=N``) the hair does not have is exit 2 (the one rule, ``check_in_range``)."""
    if forced >= 0:
        from hairtool.errors import check_in_range

        check_in_range("--set lod", int(forced), 0, num_levels - 1, "the hair has LOD levels")
        return int(forced)
    level = int(np.searchsorted(np.asarray(thresholds, dtype=np.float64), distance, side="right"))
    return min(level, num_levels - 1)


def _read_curves(prims: Sequence[Usd.Prim], file: str, time: float | None = None) -> list[Curves]:
    cache = UsdGeom.XformCache(_time(time))
    raws = [read_raw_curves(p, time, cache) for p in prims]
    findings = validate.check_raw(file, raws, [])
    validate.raise_on_errors(file, findings)
    return [normalize_curves([raw], np.eye(4)) for raw in raws]


def read_meshes(stage: Usd.Stage, file: str, default_color, time: float | None = None) -> Mesh:
    """Every rendered Mesh at ``time``, triangulated, as one opaque :class:`Mesh`."""
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and _rendered(p, time)]
    if not prims:
        return empty_mesh()
    cache = UsdGeom.XformCache(_time(time))
    raws = [read_raw_mesh(p, time, cache) for p in prims]
    findings = validate.check_raw(file, [], raws)
    validate.raise_on_errors(file, findings)
    corners, normals, colors = [], [], []
    for raw in raws:
        scalp = normalize_scalp([raw], np.eye(4))
        if scalp is None or scalp.num_triangles == 0:
            continue
        corners.append(scalp.corners.astype(np.float32))
        normals.append(scalp.normals.astype(np.float32))
        colour = scalp.primvars.get("displayColor")
        if colour is not None and colour.ndim == 3 and colour.shape[2] >= 3:
            colors.append(np.ascontiguousarray(colour[:, :, :3], dtype=np.float32))
        else:
            colors.append(np.broadcast_to(np.asarray(default_color, np.float32), scalp.corners.shape).copy())
    if not corners:
        return empty_mesh()
    return Mesh(
        corners=np.ascontiguousarray(np.concatenate(corners)),
        normals=np.ascontiguousarray(np.concatenate(normals)),
        colors=np.ascontiguousarray(np.concatenate(colors)),
        source=tuple(str(p.GetPath()) for p in prims),
    )


# ----------------------------------------------------------------------------------------------------
# the scene


def time_sample_range(stage: Usd.Stage) -> tuple[float, float] | None:
    """(first, last) time sample of every attribute of the stage (value clips included), or None on
    a static stage (no attribute has time samples)."""
    first, last = np.inf, -np.inf
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            if not attr.ValueMightBeTimeVarying():
                continue
            times = attr.GetTimeSamples()
            if times:
                first, last = min(first, times[0]), max(last, times[-1])
    return (float(first), float(last)) if first <= last else None


def _recorded_recipe(stage: Usd.Stage, file: str, choices: Sequence[HairChoice]) -> tuple[dict, str] | None:
    """(recipe, bake prim path) recorded by the bake whose hair is rendered: a chosen bake prim, or the
    bake whose ``hairtool:bake:hair`` targets a chosen LOD root; None for hair no bake made."""
    bakes = [c.bake for c in choices if c.bake is not None]
    roots = {c.lod_root.GetPath() for c in choices if c.lod_root is not None}
    if roots:
        for prim in stage.Traverse():
            if prim.HasAPI(schemas.BAKE_API):
                rel = prim.GetRelationship("hairtool:bake:hair")
                if rel and roots.intersection(rel.GetTargets()):
                    bakes.append(prim)
    for prim in bakes:
        attr = prim.GetAttribute("hairtool:bake:recipe")
        text = attr.Get() if attr else None
        if not text:
            continue
        where = location(file, str(prim.GetPath()), "hairtool:bake:recipe")
        try:
            recipe = json.loads(text)
        except ValueError as exc:
            raise InputError(f"{where}: the recorded recipe is not JSON ({exc})") from None
        if not isinstance(recipe, dict):
            raise InputError(f"{where}: the recorded recipe is not a JSON object")
        return recipe, str(prim.GetPath())
    return None


def recipe_layer(recipe: dict, file: str, bake_path: str) -> SettingsLayer | None:
    """The ``[preview]`` section of a bake's recorded recipe as a settings layer (its errors exit 3,
    naming the bake prim's recipe attribute and the key)."""
    section = recipe.get("preview")
    if not section:
        return None
    where = location(file, bake_path, "hairtool:bake:recipe")
    if not isinstance(section, dict):
        raise InputError(f"{where}: [preview] is {section!r}, not a table")
    return SettingsLayer(
        dict(section),
        labels={k: f"{where}: [preview].{k} = {v!r}" for k, v in section.items()},
        source=f"recipe of {bake_path}",
        file=True,
    )


def _root_sample(prims: Sequence[Usd.Prim], time: float | None, limit: int = FACING_ROOTS):
    """(roots (R, 3), directions (R, 3)) of at most ``limit`` strands of curve prims, evenly spread,
    world space: each strand's first point and the step to its first point that differs."""
    cache = UsdGeom.XformCache(_time(time))
    raw = []
    for prim in prims:
        curves = UsdGeom.BasisCurves(prim)
        points = curves.GetPointsAttr().Get(_time(time))
        counts = curves.GetCurveVertexCountsAttr().Get(_time(time))
        if points is None or counts is None or not len(counts):
            continue
        raw.append((prim, np.asarray(points, np.float64).reshape(-1, 3), np.asarray(counts, np.int64)))
    total = sum(len(c) for _, _, c in raw)
    stride = max(1, -(-total // limit))
    roots, dirs = [], []
    for prim, points, counts in raw:
        offsets = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        if offsets[-1] != len(points):
            continue  # a malformed prim: the reader reports it where it is rendered
        m = _column(cache.GetLocalToWorldTransform(prim))
        world = points @ m[:3, :3].T + m[:3, 3]
        pick = np.arange(0, len(counts), stride)
        pick = pick[counts[pick] >= 2]
        r, d = _roots_of(world, offsets[pick], counts[pick])
        roots.append(r)
        dirs.append(d)
    if not roots:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(roots), np.concatenate(dirs)


def _roots_of(points: np.ndarray, first: np.ndarray, counts: np.ndarray):
    """(roots, directions) of strands starting at ``first`` with ``counts`` points: the root and the
    step to its first following point that differs (pinned curves repeat their end points)."""
    roots = points[first]
    dirs = np.zeros_like(roots)
    for k in (3, 2, 1):  # the nearest differing point wins: written last
        step = points[first + np.minimum(k, counts - 1)] - roots
        moved = np.linalg.norm(step, axis=1) > 0
        dirs[moved] = step[moved]
    return roots, dirs


def posed_facing(guides: Sequence[tuple[Curves, np.ndarray]], meshes: Mesh, up_axis: str) -> Facing:
    """The facing direction of bakes' guides in a new pose: (rest guides, posed points) pairs (the
    roots sampled as :func:`_facing` samples a bake's)."""
    roots, dirs = [], []
    for rest, points in guides:
        counts = np.asarray(rest.counts, np.int64)
        pick = np.arange(0, len(counts), max(1, -(-len(counts) // FACING_ROOTS)))
        pick = pick[counts[pick] >= 2]
        r, d = _roots_of(np.asarray(points, np.float64), rest.offsets[:-1][pick], counts[pick])
        roots.append(r)
        dirs.append(d)
    return facing_direction(np.concatenate(roots), np.concatenate(dirs), meshes, up_axis)


def _facing(
    choices: Sequence[HairChoice], baked_inputs: dict, meshes: Mesh, up_axis: str, time: float | None
) -> Facing:
    """The facing direction of the hair to render (:func:`~hairtool.preview.scene.facing_direction`):
    from the roots of a bake's guides, of the coarsest level of an LOD chain, or of plain curves."""
    prims, roots, dirs = [], [], []
    for choice in choices:
        if choice.bake is not None:
            rest = baked_inputs[str(choice.bake.GetPath())][1]
            counts = np.asarray(rest.counts, np.int64)
            pick = np.arange(0, len(counts), max(1, -(-len(counts) // FACING_ROOTS)))
            pick = pick[counts[pick] >= 2]
            r, d = _roots_of(np.asarray(rest.points, np.float64), rest.offsets[:-1][pick], counts[pick])
            roots.append(r)
            dirs.append(d)
        elif choice.lod_root is not None:
            prims += level_curve_prims(choice.prims[-1])  # the fewest strands, spread as level 0's
        else:
            prims += choice.prims
    r, d = _root_sample(prims, time)
    roots.append(r)
    dirs.append(d)
    return facing_direction(np.concatenate(roots), np.concatenate(dirs), meshes, up_axis)


def read_scene(
    path: str | os.PathLike,
    *,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    settings: PreviewSettings | None = None,
    time: float | None = None,
    layers: Sequence[SettingsLayer] = (),
) -> tuple[PreviewScene, list[Curves], dict]:
    """Read a preview scene at USD time code ``time`` (None: the default / earliest time).

    Settings (docs/preview.md, "Settings"): ``layers`` (flags, ``--set``, in that order of rising
    precedence) over ``settings`` where given (a complete :class:`PreviewSettings`), else over the
    ``[preview]`` section of the recipe recorded by the bake whose hair is rendered, over the
    defaults; ``resolution`` (a flag) over everything, then the stage's ``UsdRender.Settings``.

    Returns (scene, curves, info): the scene with its camera, lights (possibly none), meshes and
    resolution but *empty* hair; the hair as one :class:`~hairtool.curves.Curves` per prim (world
    space, normalized, not yet tessellated); info ``{"hair_prims", "lod", "lod_info", "baked",
    "settings", "settings_from", "recipe", "facing", "cameras"}``, ``baked`` a list of
    :class:`BakedHair` to interpolate (bakes on a stage without final hair), ``settings`` the
    resolved settings, ``recipe`` the recorded recipe (or None), ``facing`` the groom's
    :class:`~hairtool.preview.scene.Facing` and ``cameras`` the automatic cameras (azimuth, camera)
    of a view or turntable (both None with a stage camera).
    Raises InputError (unreadable stage, bad prims) or UsageError (ambiguous camera, bad time).
    """
    file = os.fspath(path)
    layers = list(layers)
    if resolution is not None:
        layers.append(SettingsLayer({"resolution": resolution}, source="resolution"))
    stage = open_stage(file)
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    notes: list[str] = []

    if time is not None:
        if not np.isfinite(float(time)):
            raise UsageError(f"{file}: --frame {time} must be a finite time code")
        time = float(time)
        span = time_sample_range(stage)  # a static stage renders at any frame
        if span is not None:
            check_in_range("--frame", time, span[0], span[1], f"{file} has time samples from frame")
    choices = _choose_hair(stage, file, hair, time)

    # settings: flags over the recorded recipe (or the caller's complete settings) over the defaults
    recorded = _recorded_recipe(stage, file, choices)
    if settings is None:
        base = [recipe_layer(recorded[0], file, recorded[1]) or SettingsLayer({})] if recorded else []
        settings = PreviewSettings.from_layers(*base, *layers)
        layers = base + layers
    else:
        settings = PreviewSettings.from_layers(*layers, base=settings)
    # where each setting came from (the report's settings.from): a flag's label, or the recipe's bake
    settings_from = {
        name: layer.source if layer.file else layer.labels.get(name, layer.source)
        for layer in layers
        for name in layer.values
    }
    if camera and (settings.view or settings.turntable):
        raise UsageError(
            f"--camera {camera} and --{'view' if settings.view else 'turntable'}: a view or turntable moves "
            "the automatic camera; give --camera or --view/--turntable, not both"
        )
    resolution = settings.resolution
    rs = _render_settings(stage)
    if rs is not None:
        if "resolution" not in settings_from:
            value = rs.GetResolutionAttr().Get()  # unauthored: the schema's fallback, 2048 x 1080
            try:
                resolution = check_setting("resolution", tuple(value))
            except ValueError as exc:
                raise InputError(f"{location(file, str(rs.GetPath()), 'resolution')}: {exc}") from None
            settings = replace(settings, resolution=resolution)
            settings_from["resolution"] = str(rs.GetPath())
        aspect = rs.GetPixelAspectRatioAttr().Get()
        if aspect is not None and float(aspect) != 1.0:
            notes.append(
                f"warning: {rs.GetPath()}.pixelAspectRatio {float(aspect):g} is ignored (square pixels)"
            )
        policy = rs.GetAspectRatioConformPolicyAttr().Get()
        if policy and policy != UsdRender.Tokens.expandAperture:
            notes.append(
                f"warning: {rs.GetPath()}.aspectRatioConformPolicy {policy} is ignored (expandAperture)"
            )

    meshes = read_meshes(stage, file, settings.mesh_color, time)
    # bakes: the bake data, rest guides and posed guide points (the render interpolates them)
    baked_inputs = {}
    for choice in choices:
        if choice.bake is not None:
            baked_inputs[str(choice.bake.GetPath())] = _read_baked(stage, file, choice.bake, time)
    # bounds for framing and LOD distances: level 0 of each LOD chain, a bake's guides, all plain prims
    frame_prims = []
    for choice in choices:
        if choice.bake is not None:
            frame_prims += baked_inputs[str(choice.bake.GetPath())][3]
        else:
            frame_prims += [choice.prims[0]] if choice.lod_root is not None else choice.prims
    h_lo, h_hi = _world_box(frame_prims, time)
    m_lo, m_hi = meshes.bounds()
    lo, hi = np.minimum(h_lo, m_lo), np.maximum(h_hi, m_hi)

    automatic = bool(settings.view or settings.turntable)
    cam_prim = None if automatic else _choose_camera_prim(stage, file, camera, rs)
    facing, cameras = None, None
    if cam_prim is not None:
        cam = read_camera(cam_prim, file, time)
    else:
        facing = _facing(choices, baked_inputs, meshes, up_axis, time)
        w, h = resolution
        cameras = view_cameras(lo, hi, up_axis, w, h, facing.direction, settings.view, settings.turntable)
        cam = cameras[0][1]
        view = settings.view or "front"
        notes.append(f"automatic framing: {view} view" if automatic else "no camera: automatic framing")
    lights, light_notes = read_lights(stage, time, file)
    notes += light_notes

    chosen: list[Usd.Prim] = []
    lod_info = {}
    level_used = -1
    baked: list[BakedHair] = []
    for choice in choices:
        if choice.bake is not None:
            # interpolated on the fly: the recipe's LOD levels, chosen by the guides' distance
            path_b = str(choice.bake.GetPath())
            bake, rest, points, guide_prims = baked_inputs[path_b]
            thresholds, num_levels = _bake_levels(bake)
            b_lo, b_hi = _world_box(guide_prims, time)
            target = 0.5 * (b_lo + b_hi) if (b_hi >= b_lo).all() else np.zeros(3)
            distance = float(np.linalg.norm(target - cam.position))
            level = choose_lod(thresholds, distance, num_levels, settings.lod, settings.lod_blend)
            level_used = max(level_used, int(np.ceil(level)))
            baked.append(
                BakedHair(
                    path_b,
                    bake,
                    rest,
                    points,
                    meters_per_unit,
                    level,
                    tuple(str(p.GetPath()) for p in guide_prims),
                )
            )
            lod_info[path_b] = {
                "interpolated": True,
                "levels": num_levels,
                "thresholds": list(thresholds),
                "distance": round(distance, 6),
                "level": level,
            }
            continue
        if choice.lod_root is None:
            chosen += choice.prims
            continue
        thresholds, centre = _thresholds(choice.lod_root)
        if centre is not None:
            m = _column(UsdGeom.XformCache(_time(time)).GetLocalToWorldTransform(choice.lod_root))
            target = (m @ np.append(centre, 1.0))[:3]
        else:
            b_lo, b_hi = _world_box([choice.prims[0]], time)
            target = 0.5 * (b_lo + b_hi) if (b_hi >= b_lo).all() else np.zeros(3)
        distance = float(np.linalg.norm(target - cam.position))
        level = choose_level(thresholds, distance, len(choice.prims), settings.lod)
        level_used = max(level_used, level)
        chosen += level_curve_prims(choice.prims[level])
        lod_info[str(choice.lod_root.GetPath())] = {
            "levels": len(choice.prims),
            "thresholds": list(thresholds),
            "distance": round(distance, 6),
            "level": level,
        }
    curves = _read_curves(chosen, file, time) if chosen else []
    scene = PreviewScene(
        camera=cam,
        lights=tuple(lights),
        hair=empty_hair(),
        mesh=meshes,
        resolution=(int(resolution[0]), int(resolution[1])),
        up_axis=up_axis,
        meters_per_unit=meters_per_unit,
        notes=tuple(notes),
        time=time,
    )
    info = {
        "hair_prims": tuple(str(p.GetPath()) for p in chosen) + tuple(b.path for b in baked),
        "lod": level_used,
        "lod_info": lod_info,
        "baked": baked,
        "settings": settings,
        "settings_from": settings_from,
        "recipe": recorded,
        "facing": facing,
        "cameras": cameras,
    }
    return scene, curves, info
