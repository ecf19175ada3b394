"""Read what ``hairtool preview`` renders from a USD stage: camera, lights, hair curves, meshes.

Which prims (docs/preview.md, "What is read"):

- **Camera**: ``--camera PRIM``; else the camera of the stage's ``UsdRender.Settings`` (the stage's
  ``renderSettingsPrimPath``, or the only Settings prim); else the only ``UsdGeom.Camera``; else the
  automatic framing of :func:`hairtool.preview.scene.auto_camera`. Several cameras and none chosen
  is a usage error. Focal length, apertures and their offsets, clipping range, projection and the
  world transform are honoured (its scale is removed, so view depth is in scene units).
- **Lights**: every visible ``UsdLux.DistantLight`` and ``SphereLight`` (intensity x 2^exposure,
  colour, radius, ``treatAsPoint``, ``inputs:shadow:enable``); other light types are skipped with a
  note. None: the default key light (added by the render).
- **Hair**: ``--hair PRIM`` names a BasisCurves prim (rendered as it is), a final-hair LOD root (a
  prim whose children ``lod0``, ``lod1``... are BasisCurves), or a parent of curves (all rendered).
  Without it: every final-hair LOD root on the stage, else every visible BasisCurves prim. An LOD
  root renders one level, chosen by camera distance (below).
- **Meshes**: every visible Mesh (opaque, ``displayColor`` or the default mesh colour).
- **Resolution**: the argument, else ``UsdRender.Settings.resolution``, else the settings'.

LOD: the distance from the camera to the centre of lod0's world bounding box (or the LOD
heuristic's authored ``center``, in the LOD root's space) picks level i, the number of
``/Groom/hairLodDistance`` thresholds at or below that distance (so level 0 below the first
threshold). ``PreviewSettings.lod >= 0`` forces a level (clamped to the chain).

Prims of purpose ``guide`` or ``proxy`` and invisible prims are never rendered.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdLod, UsdLux, UsdRender

from hairtool import validate
from hairtool.curves import Curves
from hairtool.errors import InputError, UsageError, location
from hairtool.preview.scene import (
    Camera,
    Light,
    Mesh,
    PreviewScene,
    PreviewSettings,
    auto_camera,
    empty_hair,
    empty_mesh,
)
from hairtool.usd.read import (
    normalize_curves,
    normalize_scalp,
    open_stage,
    read_raw_curves,
    read_raw_mesh,
)

_LOD_NAME = re.compile(r"lod(\d+)$")
_SKIPPED_PURPOSES = ("guide", "proxy")


@dataclass
class HairChoice:
    """The curves prims of one hair source: a plain prim list, or an LOD chain."""

    prims: list[Usd.Prim]
    lod_root: Usd.Prim | None = None
    thresholds: tuple[float, ...] = ()


def _time() -> Usd.TimeCode:
    return Usd.TimeCode.EarliestTime()


def _rendered(prim: Usd.Prim) -> bool:
    img = UsdGeom.Imageable(prim)
    if not img:
        return True
    if img.ComputeVisibility(_time()) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() not in _SKIPPED_PURPOSES


def _column(m) -> np.ndarray:
    """USD row-vector matrix -> (4, 4) float64 column-vector matrix."""
    return np.array(m, dtype=np.float64).reshape(4, 4).T


def _prim_at(stage: Usd.Stage, file: str, path: str, flag: str) -> Usd.Prim:
    prim = stage.GetPrimAtPath(path) if Sdf.Path.IsValidPathString(path) else None
    if prim is None or not prim.IsValid():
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


def read_camera(prim: Usd.Prim, file: str) -> Camera:
    """A :class:`Camera` from a ``UsdGeom.Camera`` prim at the default time."""
    if not prim.IsA(UsdGeom.Camera):
        raise InputError(
            f"{location(file, str(prim.GetPath()))}: is a {prim.GetTypeName() or 'typeless prim'}, "
            "not a Camera"
        )
    gf = UsdGeom.Camera(prim).GetCamera(_time())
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


def read_lights(stage: Usd.Stage) -> tuple[list[Light], list[str]]:
    """(lights, notes): every rendered distant and sphere light; notes name skipped light types."""
    lights, notes = [], []
    cache = UsdGeom.XformCache(_time())
    for prim in stage.Traverse():
        if (
            not prim.HasAPI(UsdLux.LightAPI)
            and not prim.IsA(UsdLux.BoundableLightBase)
            and not prim.IsA(UsdLux.NonboundableLightBase)
        ):
            continue
        if not _rendered(prim):
            continue
        m = _column(cache.GetLocalToWorldTransform(prim))
        api = UsdLux.LightAPI(prim)
        intensity = float(api.GetIntensityAttr().Get(_time()) or 0.0)
        exposure = float(api.GetExposureAttr().Get(_time()) or 0.0)
        color = tuple(float(c) for c in (api.GetColorAttr().Get(_time()) or (1.0, 1.0, 1.0)))
        shadow_attr = prim.GetAttribute("inputs:shadow:enable")
        shadow = bool(shadow_attr.Get(_time())) if shadow_attr and shadow_attr.HasValue() else True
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
            sphere = UsdLux.SphereLight(prim)
            radius = float(sphere.GetRadiusAttr().Get(_time()) or 0.0)
            if bool(sphere.GetTreatAsPointAttr().Get(_time())):
                radius = 0.0
            radius *= float(np.cbrt(abs(np.linalg.det(m[:3, :3]))))
            position = tuple(float(v) for v in m[:3, 3])
            lights.append(Light(kind="sphere", position=position, radius=radius, **common))
        else:
            notes.append(f"{prim.GetPath()}: {prim.GetTypeName()} is not supported by the preview (skipped)")
    return lights, notes


# ----------------------------------------------------------------------------------------------------
# hair and meshes


def _lod_levels(prim: Usd.Prim) -> list[Usd.Prim]:
    """Children lod0, lod1, ... (BasisCurves) in index order, or [] when prim is no LOD root."""
    levels = {}
    for child in prim.GetChildren():
        match = _LOD_NAME.match(child.GetName())
        if match and child.IsA(UsdGeom.BasisCurves):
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


def _choose_hair(stage: Usd.Stage, file: str, hair: str | None) -> list[HairChoice]:
    if hair:
        prim = _prim_at(stage, file, hair, "--hair")
        if prim.IsA(UsdGeom.BasisCurves):
            return [HairChoice([prim])]
        levels = _lod_levels(prim)
        if levels:
            return [HairChoice(levels, prim)]
        below = [p for p in Usd.PrimRange(prim) if p.IsA(UsdGeom.BasisCurves) and _rendered(p)]
        if not below:
            raise InputError(f"{location(file, hair)}: holds no BasisCurves prim (--hair {hair})")
        return [HairChoice(below)]
    roots = []
    for prim in stage.Traverse():
        levels = _lod_levels(prim)
        if levels and _rendered(prim):
            roots.append(HairChoice(levels, prim))
    if roots:
        return roots
    plain = [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves) and _rendered(p)]
    return [HairChoice(plain)] if plain else []


def _world_box(prims: Sequence[Usd.Prim]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    if not prims:
        return lo, hi
    cache = UsdGeom.BBoxCache(_time(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render], useExtentsHint=True)
    for prim in prims:
        box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        if box.IsEmpty():
            continue
        lo = np.minimum(lo, np.array(box.GetMin(), dtype=np.float64))
        hi = np.maximum(hi, np.array(box.GetMax(), dtype=np.float64))
    return lo, hi


def choose_level(thresholds: Sequence[float], distance: float, num_levels: int, forced: int = -1) -> int:
    """The LOD level for a camera distance: how many thresholds are <= distance (clamped)."""
    if forced >= 0:
        return min(int(forced), num_levels - 1)
    level = int(np.searchsorted(np.asarray(thresholds, dtype=np.float64), distance, side="right"))
    return min(level, num_levels - 1)


def _read_curves(prims: Sequence[Usd.Prim], file: str) -> list[Curves]:
    cache = UsdGeom.XformCache(_time())
    raws = [read_raw_curves(p, None, cache) for p in prims]
    findings = validate.check_raw(file, raws, [])
    validate.raise_on_errors(file, findings)
    return [normalize_curves([raw], np.eye(4)) for raw in raws]


def read_meshes(stage: Usd.Stage, file: str, default_color) -> Mesh:
    """Every rendered Mesh, triangulated, as one opaque :class:`Mesh`."""
    prims = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and _rendered(p)]
    if not prims:
        return empty_mesh()
    cache = UsdGeom.XformCache(_time())
    raws = [read_raw_mesh(p, None, cache) for p in prims]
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


def read_scene(
    path: str | os.PathLike,
    *,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    settings: PreviewSettings | None = None,
) -> tuple[PreviewScene, list[Curves], dict]:
    """Read a preview scene.

    Returns (scene, curves, info): the scene with its camera, lights (possibly none), meshes and
    resolution but *empty* hair; the hair as one :class:`~hairtool.curves.Curves` per prim (world
    space, normalized, not yet tessellated); info ``{"hair_prims", "lod", "lod_info"}``.
    Raises InputError (unreadable stage, bad prims) or UsageError (ambiguous camera).
    """
    settings = settings or PreviewSettings()
    file = os.fspath(path)
    stage = open_stage(file)
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    rs = _render_settings(stage)
    notes: list[str] = []
    if resolution is None and rs is not None:
        res_attr = rs.GetResolutionAttr()
        if res_attr.HasAuthoredValue():
            value = res_attr.Get()
            resolution = (int(value[0]), int(value[1]))
    resolution = tuple(int(v) for v in (resolution or settings.resolution))
    if resolution[0] < 1 or resolution[1] < 1:
        raise UsageError(f"{file}: resolution {resolution[0]}x{resolution[1]} must be at least 1x1")

    choices = _choose_hair(stage, file, hair)
    meshes = read_meshes(stage, file, settings.mesh_color)
    # bounds for framing and LOD distances: level 0 of each LOD chain, all plain prims
    frame_prims = []
    for choice in choices:
        frame_prims += [choice.prims[0]] if choice.lod_root is not None else choice.prims
    h_lo, h_hi = _world_box(frame_prims)
    m_lo, m_hi = meshes.bounds()
    lo, hi = np.minimum(h_lo, m_lo), np.maximum(h_hi, m_hi)

    cam_prim = _choose_camera_prim(stage, file, camera, rs)
    if cam_prim is not None:
        cam = read_camera(cam_prim, file)
    else:
        cam = auto_camera(lo, hi, up_axis, resolution[0], resolution[1])
        notes.append("no camera: automatic framing")
    lights, light_notes = read_lights(stage)
    notes += light_notes

    chosen: list[Usd.Prim] = []
    lod_info = {}
    level_used = -1
    for choice in choices:
        if choice.lod_root is None:
            chosen += choice.prims
            continue
        thresholds, centre = _thresholds(choice.lod_root)
        if centre is not None:
            m = _column(UsdGeom.XformCache(_time()).GetLocalToWorldTransform(choice.lod_root))
            target = (m @ np.append(centre, 1.0))[:3]
        else:
            b_lo, b_hi = _world_box([choice.prims[0]])
            target = 0.5 * (b_lo + b_hi) if (b_hi >= b_lo).all() else np.zeros(3)
        distance = float(np.linalg.norm(target - cam.position))
        level = choose_level(thresholds, distance, len(choice.prims), settings.lod)
        level_used = max(level_used, level)
        chosen.append(choice.prims[level])
        lod_info[str(choice.lod_root.GetPath())] = {
            "levels": len(choice.prims),
            "thresholds": list(thresholds),
            "distance": round(distance, 6),
            "level": level,
        }
    curves = _read_curves(chosen, file) if chosen else []
    scene = PreviewScene(
        camera=cam,
        lights=tuple(lights),
        hair=empty_hair(),
        mesh=meshes,
        resolution=(int(resolution[0]), int(resolution[1])),
        up_axis=up_axis,
        meters_per_unit=meters_per_unit,
        notes=tuple(notes),
    )
    info = {"hair_prims": tuple(str(p.GetPath()) for p in chosen), "lod": level_used, "lod_info": lod_info}
    return scene, curves, info
