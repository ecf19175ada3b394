"""The USD edge of ``hairtool simulate`` (issue 21): what the scene declares, sampled per frame, and
the animated guides written back as a layer over the input.

Every effect comes from the scene only (docs/simulate.md):

* gravity from a ``UsdPhysics.Scene`` (``gravityDirection`` zero: minus the stage's up axis;
  ``gravityMagnitude`` negative: 9.81 m/s^2 in stage units, by ``metersPerUnit``);
* colliders from prims that apply ``UsdPhysics.CollisionAPI`` with ``collisionEnabled`` true:
  Sphere, Capsule, Cube, Plane and Mesh (``UsdPhysics.MeshCollisionAPI`` approximations
  ``convexHull``, ``boundingSphere`` and ``boundingCube`` honoured; the others use the mesh as
  authored), each with its world transform at every output frame;
* wind from prims that apply hairtool's ``HairtoolWindAPI``;
* the strand material from ``HairtoolStrandMaterialAPI`` on (or above) the guides prims.

Each reader also returns plan entries (``{"effect", "prim", "ran", "why"}``): what it found and
what it left out, and why. Matrices are row-vector 4 x 4 (``p' = p @ M``), USD's convention.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt

from hairtool.errors import InputError, location
from hairtool.sim import Collider, Wind

WIND_API = "HairtoolWindAPI"
MATERIAL_API = "HairtoolStrandMaterialAPI"
#: Earth's gravity, m/s^2: what a negative ``gravityMagnitude`` stands for (UsdPhysics' documentation).
EARTH_GRAVITY = 9.81
#: A transform is a similarity (uniform scale, no shear) where M M^T = s^2 I within this, relative.
_UNIFORM_TOL = 1e-6
_AXES = {"X": 0, "Y": 1, "Z": 2}

#: Material attributes of HairtoolStrandMaterialAPI, by :class:`hairtool.sim.Material` field.
MATERIAL_ATTRIBUTES = {
    "radius": "hairtool:strand:radius",
    "density": "hairtool:strand:density",
    "young_modulus": "hairtool:strand:youngModulus",
    "stretch_compliance": "hairtool:strand:stretchCompliance",
    "bend_compliance_scale": "hairtool:strand:bendComplianceScale",
    "shape_stiffness": "hairtool:strand:shapeStiffness",
    "damping": "hairtool:strand:damping",
    "friction": "hairtool:strand:friction",
    "substeps": "hairtool:strand:substeps",
    "iterations": "hairtool:strand:iterations",
    "clamp_root": "hairtool:strand:clampRoot",
    "rate": "hairtool:strand:rate",
}


def _entry(effect: str, prim: str | None, used: bool, why: str, **more) -> dict:
    return {"effect": effect, "prim": prim, "ran": used, "why": why, **more}


def _matrix(cache: UsdGeom.XformCache, prim: Usd.Prim) -> np.ndarray:
    return np.array(cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)


def _matrices(stage: Usd.Stage, prim: Usd.Prim, frames: Sequence[float]) -> np.ndarray:
    """(F, 4, 4) local-to-world at each frame."""
    cache = UsdGeom.XformCache()
    out = np.empty((len(frames), 4, 4))
    for i, t in enumerate(frames):
        cache.SetTime(Usd.TimeCode(t))
        out[i] = _matrix(cache, prim)
    return out


def _apply(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return np.asarray(points, np.float64) @ m[:3, :3] + m[3, :3]


def _values(attr: Usd.Attribute, frames: Sequence[float], default) -> np.ndarray:
    """The attribute's value at each frame (its fallback where unauthored), as float64."""
    out = []
    for t in frames:
        value = attr.Get(Usd.TimeCode(t)) if attr else None
        out.append(default if value is None else value)
    return np.asarray(out, np.float64)


def _similarity(m: np.ndarray) -> float | None:
    """The uniform scale of the 3 x 3 part, or None where it scales unevenly or shears."""
    a = m[:3, :3]
    gram = a @ a.T
    s2 = float(np.trace(gram) / 3.0)
    if s2 <= 0 or not np.allclose(gram, s2 * np.eye(3), rtol=0.0, atol=_UNIFORM_TOL * s2):
        return None
    return math.sqrt(s2)


def _finite(file: str, prim: str, attr: str, values: np.ndarray, rule: str = "values-finite") -> None:
    if not np.all(np.isfinite(values)):
        bad = np.asarray(values).reshape(len(values), -1)
        first = int(np.flatnonzero(~np.all(np.isfinite(bad), axis=1))[0])
        raise InputError(f"{location(file, prim, attr)}: {bad[first].tolist()} is not finite [{rule}]")


# ------------------------------------------------------------------------------------- time


def time_info(stage: Usd.Stage) -> tuple[float, tuple[float, float] | None]:
    """(time codes per second, (start, end) where the root layer authors a range, else None)."""
    tcps = float(stage.GetTimeCodesPerSecond())
    span = None
    if stage.HasAuthoredTimeCodeRange():
        span = float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    return tcps, span


def bake_prims(stage: Usd.Stage) -> tuple[list[str], list[str]] | None:
    """(guide prims, scalp prims) a bake output names (``hairtool:bake:guides``/``scalp``), or None."""
    for prim in stage.Traverse():
        if prim.HasAPI("HairtoolBakeAPI"):
            guides = [str(p) for p in prim.GetRelationship("hairtool:bake:guides").GetTargets()]
            scalp = [str(p) for p in prim.GetRelationship("hairtool:bake:scalp").GetTargets()]
            return guides, scalp
    return None


def check_layers(stage: Usd.Stage, output: str) -> None:
    """Exit 2 where ``output`` is one of the layers the input composes (it would replace it)."""
    import os

    from hairtool.errors import UsageError

    for layer in stage.GetUsedLayers():
        real = layer.realPath
        if real and os.path.abspath(real) == output:
            raise UsageError(f"-o {output}: is a layer the input composes ({layer.identifier}); name another")


# ------------------------------------------------------------------------------------- guides


class GuidePrims:
    """The guide prims' authored points at the rest frame in world space, and what writing back needs.

    ``points`` (P, 3) float64 world, ``counts`` (S,) int64 (the authored control points, not the
    reader's normalized ones: the solver steps the control polygon), ``prims`` the paths, ``slices``
    each prim's rows, ``widths`` each prim's authored widths (local) or None, ``matrices`` each
    prim's (F, 4, 4) local-to-world at the output frames.
    """

    def __init__(self, stage: Usd.Stage, file: str, paths: Sequence[str], frames: Sequence[float]) -> None:
        rest = Usd.TimeCode(frames[0])
        cache = UsdGeom.XformCache(rest)
        self.prims = list(paths)
        parts, counts, self.slices, self.widths, self.matrices, self.wraps = [], [], [], [], [], []
        start = 0
        for path in paths:
            prim = stage.GetPrimAtPath(path)
            curves = UsdGeom.BasisCurves(prim)
            pts = np.asarray(curves.GetPointsAttr().Get(rest) or [], np.float64).reshape(-1, 3)
            cnt = np.asarray(curves.GetCurveVertexCountsAttr().Get(rest) or [], np.int64)
            short = np.flatnonzero(cnt < 2)
            if len(short):
                raise InputError(
                    f"{location(file, path, 'curveVertexCounts')}: curve {int(short[0])} has "
                    f"{int(cnt[short[0]])} point(s); a simulated strand needs at least 2 [strand-points]"
                )
            parts.append(_apply(pts, _matrix(cache, prim)))
            counts.append(cnt)
            self.slices.append(slice(start, start + len(pts)))
            start += len(pts)
            w = curves.GetWidthsAttr().Get(rest)
            self.widths.append(None if w is None or len(w) == 0 else np.asarray(w, np.float64))
            self.matrices.append(_matrices(stage, prim, frames))
            self.wraps.append(str(curves.GetWrapAttr().Get()))
        self.points = np.concatenate(parts) if parts else np.zeros((0, 3))
        self.counts = np.concatenate(counts) if counts else np.zeros(0, np.int64)
        self.curve_slices = []
        c = 0
        for cnt in counts:
            self.curve_slices.append(slice(c, c + len(cnt)))
            c += len(cnt)


def write_guides(
    stage: Usd.Stage,
    guides: GuidePrims,
    frames: Sequence[float],
    points: np.ndarray,
    velocities: np.ndarray,
) -> list[str]:
    """``over`` s of the guide prims holding time samples of ``points``, ``velocities`` and
    ``extent`` at ``frames`` (``points``/``velocities`` (F, P, 3) world space, written in each prim's
    local space). Returns the prims written."""
    for k, path in enumerate(guides.prims):
        rows = guides.slices[k]
        curves = UsdGeom.BasisCurves(stage.OverridePrim(path))
        points_attr = curves.CreatePointsAttr()
        velocity_attr = curves.CreateVelocitiesAttr()
        extent_attr = curves.CreateExtentAttr()
        w = guides.widths[k]
        pad = 0.0 if w is None else 0.5 * float(np.max(w))
        for i, t in enumerate(frames):
            m = guides.matrices[k][i]
            inverse = np.linalg.inv(m[:3, :3])
            local = (points[i, rows] - m[3, :3]) @ inverse
            v_local = velocities[i, rows] @ inverse
            tc = Usd.TimeCode(float(t))
            points_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(local, np.float32)), tc)
            velocity_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(v_local, np.float32)), tc)
            lo = local.min(axis=0) - pad if len(local) else np.zeros(3)
            hi = local.max(axis=0) + pad if len(local) else np.zeros(3)
            extent_attr.Set(Vt.Vec3fArray([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())]), tc)
    return list(guides.prims)


# ------------------------------------------------------------------------------------- scalp


def scalp_vertices(
    stage: Usd.Stage, file: str, meshes: Sequence[str], frames: Sequence[float], expected: int
) -> np.ndarray:
    """(F, V, 3) float64 world-space scalp vertices at each frame, in the reader's order (every
    mesh's authored points, concatenated): skinned (points time samples) and rigid (transform time
    samples) motion alike. The topology must not change (the point count at every frame)."""
    out = np.empty((len(frames), expected, 3))
    cache = UsdGeom.XformCache()
    for i, t in enumerate(frames):
        tc = Usd.TimeCode(t)
        cache.SetTime(tc)
        parts = []
        for path in meshes:
            prim = stage.GetPrimAtPath(path)
            pts = np.asarray(UsdGeom.Mesh(prim).GetPointsAttr().Get(tc) or [], np.float64).reshape(-1, 3)
            parts.append(_apply(pts, _matrix(cache, prim)))
        v = np.concatenate(parts) if parts else np.zeros((0, 3))
        if len(v) != expected:
            raise InputError(
                f"{location(file, meshes[0], 'points')}: the scalp has {len(v)} points at time {t:g} but "
                f"{expected} at the rest frame {frames[0]:g}; its topology must not change [scalp-topology]"
            )
        out[i] = v
    _finite(file, meshes[0], "points", out.reshape(len(frames), -1))
    return out


def animated_times(stage: Usd.Stage, paths: Sequence[str]) -> list[float]:
    """Every time sample of the points and transforms of ``paths`` and their ancestors."""
    times: set[float] = set()
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        if prim and prim.IsA(UsdGeom.PointBased):
            times.update(UsdGeom.PointBased(prim).GetPointsAttr().GetTimeSamples())
        while prim and not prim.IsPseudoRoot():
            if prim.IsA(UsdGeom.Xformable):
                for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
                    times.update(op.GetAttr().GetTimeSamples())
            prim = prim.GetParent()
    return sorted(times)


# ------------------------------------------------------------------------------------- gravity


def read_gravity(stage: Usd.Stage, file: str) -> tuple[np.ndarray | None, list[dict]]:
    """Gravity (3,) in stage units/s^2 from the stage's ``UsdPhysics.Scene``, or None, with the plan."""
    scenes = [p for p in stage.Traverse() if p.IsA(UsdPhysics.Scene)]
    if not scenes:
        return None, [_entry("gravity", None, False, "no UsdPhysics.Scene prim on the stage")]
    scene = UsdPhysics.Scene(scenes[0])
    path = str(scenes[0].GetPath())
    direction = np.asarray(scene.GetGravityDirectionAttr().Get() or (0.0, 0.0, 0.0), np.float64)
    magnitude = scene.GetGravityMagnitudeAttr().Get()
    magnitude = -math.inf if magnitude is None else float(magnitude)
    _finite(file, path, "physics:gravityDirection", direction[None])
    if math.isnan(magnitude) or magnitude == math.inf:
        raise InputError(
            f"{location(file, path, 'physics:gravityMagnitude')}: {magnitude} is not a magnitude "
            "(negative: Earth's gravity in stage units; else stage units/s^2) [gravity-magnitude]"
        )
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    notes = []
    length = float(np.linalg.norm(direction))
    if length == 0.0:
        up = str(UsdGeom.GetStageUpAxis(stage))
        direction = np.zeros(3)
        direction[_AXES[up]] = -1.0
        notes.append(f"gravityDirection (0, 0, 0): minus the stage's up axis {up}")
    else:
        direction = direction / length
        notes.append(f"gravityDirection {tuple(round(float(v), 6) for v in direction)}")
    if magnitude < 0:
        magnitude = EARTH_GRAVITY / mpu
        notes.append(
            f"gravityMagnitude negative: 9.81 m/s^2 = {magnitude:g} stage units/s^2 (metersPerUnit {mpu:g})"
        )
    else:
        notes.append(f"gravityMagnitude {magnitude:g} stage units/s^2")
    entries = [
        _entry("gravity", str(p.GetPath()), False, f"another UsdPhysics.Scene ({path}) is used")
        for p in scenes[1:]
    ]
    if magnitude == 0.0:
        return None, [_entry("gravity", path, False, "gravityMagnitude is 0: no gravity"), *entries]
    gravity = direction * magnitude
    why = "UsdPhysics.Scene: " + "; ".join(notes)
    return gravity, [_entry("gravity", path, True, why, vector=gravity.tolist()), *entries]


# ------------------------------------------------------------------------------------- colliders


def _round_mesh(radius: float, half: float, axis: int, rings: int = 8, segments: int = 24):
    """A closed triangle mesh of a capsule (a sphere where ``half`` is 0) about ``axis``, outward
    wound: (V, 3) points and (T, 3) triangles, in its local space."""
    u, v = (axis + 1) % 3, (axis + 2) % 3
    thetas = np.linspace(0.0, np.pi / 2, rings + 1)[1:]
    ring_specs = [(th, half) for th in thetas] + [(np.pi - th, -half) for th in thetas[::-1]]
    if half == 0.0:
        ring_specs.pop(rings)  # one equator for a sphere
    phi = 2.0 * np.pi * np.arange(segments) / segments
    top = np.zeros(3)
    top[axis] = radius + half
    bottom = -top
    points = [top]
    for th, shift in ring_specs:
        ring = np.zeros((segments, 3))
        ring[:, u] = radius * np.sin(th) * np.cos(phi)
        ring[:, v] = radius * np.sin(th) * np.sin(phi)
        ring[:, axis] = radius * np.cos(th) + shift
        points.append(ring)
    points.append(bottom)
    points = np.vstack([np.atleast_2d(p) for p in points])
    k = np.arange(segments)
    nxt = (k + 1) % segments

    def ring_index(j):
        return 1 + j * segments

    tris = [np.stack([np.zeros_like(k), ring_index(0) + k, ring_index(0) + nxt], 1)]
    for j in range(len(ring_specs) - 1):
        a, b = ring_index(j), ring_index(j + 1)
        tris.append(np.stack([a + k, b + k, b + nxt], 1))
        tris.append(np.stack([a + k, b + nxt, a + nxt], 1))
    last = ring_index(len(ring_specs) - 1)
    tris.append(np.stack([last + k, np.full_like(k, len(points) - 1), last + nxt], 1))
    triangles = np.concatenate(tris).astype(np.int64)
    return points, _outward(points, triangles)


def _outward(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangles wound so the enclosed volume is positive (a closed mesh seen from outside)."""
    c = points[triangles]
    volume = np.einsum("ij,ij->i", c[:, 0], np.cross(c[:, 1], c[:, 2])).sum()
    return triangles[:, ::-1].copy() if volume < 0 else triangles


def _open_edges(triangles: np.ndarray) -> int:
    """Directed edges without their opposite: 0 for a closed, consistently wound mesh."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    forward = {(int(a), int(b)) for a, b in e}
    return sum(1 for a, b in forward if (b, a) not in forward)


def _mesh_collider(path: str, local_points: np.ndarray, triangles: np.ndarray, mats: np.ndarray) -> Collider:
    """A mesh collider from local points ((V, 3) fixed, or (F, V, 3)) and per-frame transforms."""
    lp = (
        local_points
        if local_points.ndim == 3
        else np.broadcast_to(local_points, (len(mats), *local_points.shape))
    )
    pts = np.einsum("fvk,fkj->fvj", lp, mats[:, :3, :3]) + mats[:, None, 3, :3]
    return Collider(
        "mesh", path, {"points": np.ascontiguousarray(pts), "triangles": triangles.astype(np.int64)}
    )


def _sphere(stage, file, prim, path, frames, mats):
    radius = _values(UsdGeom.Sphere(prim).GetRadiusAttr(), frames, 1.0)
    _check_radius(file, path, "radius", radius)
    scales = [_similarity(m) for m in mats]
    if all(s is not None for s in scales):
        arrays = {"center": np.ascontiguousarray(mats[:, 3, :3]), "radius": radius * np.asarray(scales)}
        return Collider("sphere", path, arrays), "Sphere"
    pts = np.stack([_round_mesh(float(r), 0.0, 1)[0] for r in radius])
    tris = _round_mesh(1.0, 0.0, 1)[1]
    return _mesh_collider(path, pts, tris, mats), "Sphere under a non-uniform scale: a tessellated mesh"


def _capsule(stage, file, prim, path, frames, mats):
    capsule = UsdGeom.Capsule(prim)
    radius = _values(capsule.GetRadiusAttr(), frames, 0.5)
    height = _values(capsule.GetHeightAttr(), frames, 1.0)
    _check_radius(file, path, "radius", radius)
    _check_radius(file, path, "height", height)
    axis = _AXES[str(capsule.GetAxisAttr().Get() or "Z")]
    scales = [_similarity(m) for m in mats]
    if all(s is not None for s in scales):
        local0 = np.zeros((len(frames), 3))
        local1 = np.zeros((len(frames), 3))
        local0[:, axis], local1[:, axis] = -0.5 * height, 0.5 * height
        p0 = np.einsum("fk,fkj->fj", local0, mats[:, :3, :3]) + mats[:, 3, :3]
        p1 = np.einsum("fk,fkj->fj", local1, mats[:, :3, :3]) + mats[:, 3, :3]
        return Collider(
            "capsule", path, {"p0": p0, "p1": p1, "radius": radius * np.asarray(scales)}
        ), "Capsule"
    pts = np.stack(
        [_round_mesh(float(r), 0.5 * float(h), axis)[0] for r, h in zip(radius, height, strict=True)]
    )
    tris = _round_mesh(1.0, 0.5, axis)[1]
    return _mesh_collider(path, pts, tris, mats), "Capsule under a non-uniform scale: a tessellated mesh"


def _cube(stage, file, prim, path, frames, mats):
    size = _values(UsdGeom.Cube(prim).GetSizeAttr(), frames, 2.0)
    _check_radius(file, path, "size", size)
    half = np.repeat(0.5 * size[:, None], 3, axis=1)
    return Collider("cube", path, {"matrix": np.ascontiguousarray(mats), "half": half}), "Cube"


def _plane(stage, file, prim, path, frames, mats):
    axis = _AXES[str(UsdGeom.Plane(prim).GetAxisAttr().Get() or "Z")]
    normal = np.zeros(3)
    normal[axis] = 1.0
    normals = np.stack([normal @ np.linalg.inv(m[:3, :3]).T for m in mats])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    arrays = {"point": np.ascontiguousarray(mats[:, 3, :3]), "normal": normals}
    return Collider(
        "plane", path, arrays
    ), "Plane (infinite: width and length are not used; solid behind +axis)"


def _mesh(stage, file, prim, path, frames, mats):
    from hairtool.normalize import triangulate

    mesh = UsdGeom.Mesh(prim)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    holes = np.asarray(mesh.GetHoleIndicesAttr().Get() or [], np.int64)
    local = []
    for t in frames:
        local.append(np.asarray(mesh.GetPointsAttr().Get(Usd.TimeCode(t)) or [], np.float64).reshape(-1, 3))
    if any(len(p) != len(local[0]) for p in local):
        raise InputError(
            f"{location(file, path, 'points')}: the point count changes over time [collider-topology]"
        )
    local = np.stack(local)
    _finite(file, path, "points", local.reshape(len(frames), -1))
    if counts.sum() != len(indices) or (
        len(indices) and (indices.min() < 0 or indices.max() >= local.shape[1])
    ):
        raise InputError(
            f"{location(file, path, 'faceVertexIndices')}: do not match faceVertexCounts and points "
            "[indices-in-range]"
        )
    corner_fv, _ = triangulate(counts, indices, holes)
    triangles = indices[corner_fv]
    if (str(mesh.GetOrientationAttr().Get()) == "leftHanded") != (np.linalg.det(mats[0, :3, :3]) < 0):
        triangles = triangles[:, ::-1].copy()
    approximation = "none"
    if prim.HasAPI(UsdPhysics.MeshCollisionAPI):
        approximation = str(UsdPhysics.MeshCollisionAPI(prim).GetApproximationAttr().Get() or "none")
    if approximation == "convexHull":
        from scipy.spatial import ConvexHull

        hull = ConvexHull(local[0])
        tris = _outward(local[0], hull.simplices.astype(np.int64))
        return _mesh_collider(path, local, tris, mats), (
            "Mesh, MeshCollisionAPI convexHull: the hull of its rest-frame points, following them"
        )
    if approximation == "boundingSphere":
        world = np.einsum("fvk,fkj->fvj", local, mats[:, :3, :3]) + mats[:, None, 3, :3]
        center = 0.5 * (world.min(axis=1) + world.max(axis=1))
        radius = np.linalg.norm(world - center[:, None], axis=2).max(axis=1)
        return Collider("sphere", path, {"center": center, "radius": radius}), (
            "Mesh, MeshCollisionAPI boundingSphere: a sphere around its points at every frame"
        )
    if approximation == "boundingCube":
        lo, hi = local.min(axis=1), local.max(axis=1)
        shift = np.repeat(np.eye(4)[None], len(frames), axis=0)
        shift[:, 3, :3] = 0.5 * (lo + hi)
        matrix = np.einsum("fij,fjk->fik", shift, mats)
        return Collider("cube", path, {"matrix": matrix, "half": 0.5 * (hi - lo)}), (
            "Mesh, MeshCollisionAPI boundingCube: its local bounding box at every frame"
        )
    why = "Mesh: its triangles (exact closest point)"
    if approximation != "none":
        why = f"Mesh, MeshCollisionAPI {approximation}: not approximated, its triangles used as authored"
    open_edges = _open_edges(triangles)
    if open_edges:
        why += (
            f"; warning: the mesh is open ({open_edges} edges without a neighbour), its inside is ill-defined"
        )
    return _mesh_collider(path, local, triangles, mats), why


def _check_radius(file: str, path: str, attr: str, values: np.ndarray) -> None:
    _finite(file, path, attr, values[:, None])
    if np.any(values < 0):
        raise InputError(
            f"{location(file, path, attr)}: {float(values.min())} is negative [{attr}-non-negative]"
        )


_SHAPES = (
    (UsdGeom.Sphere, _sphere),
    (UsdGeom.Capsule, _capsule),
    (UsdGeom.Cube, _cube),
    (UsdGeom.Plane, _plane),
    (UsdGeom.Mesh, _mesh),
)


def read_colliders(stage: Usd.Stage, file: str, frames: Sequence[float]) -> tuple[list[Collider], list[dict]]:
    """Every enabled collider (prims applying ``UsdPhysics.CollisionAPI``) sampled at ``frames``."""
    colliders, plan = [], []
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdPhysics.CollisionAPI):
            continue
        path = str(prim.GetPath())
        enabled = UsdPhysics.CollisionAPI(prim).GetCollisionEnabledAttr().Get()
        if enabled is False:
            plan.append(_entry("collider", path, False, "CollisionAPI with physics:collisionEnabled = false"))
            continue
        reader = next((read for schema, read in _SHAPES if prim.IsA(schema)), None)
        if reader is None:
            kind = str(prim.GetTypeName()) or "typeless prim"
            plan.append(
                _entry(
                    "collider",
                    path,
                    False,
                    f"{kind} is not a supported collider (Sphere, Capsule, Cube, Plane, Mesh)",
                )
            )
            continue
        mats = _matrices(stage, prim, frames)
        _finite(file, path, "xformOp", mats.reshape(len(frames), -1))
        collider, why = reader(stage, file, prim, path, frames, mats)
        animated = bool(animated_times(stage, [path])) or _attr_animated(prim)
        colliders.append(collider)
        plan.append(
            _entry("collider", path, True, f"CollisionAPI: {why}", kind=collider.kind, animated=animated)
        )
    return colliders, plan


def _attr_animated(prim: Usd.Prim) -> bool:
    return any(a.GetNumTimeSamples() > 1 for a in prim.GetAttributes())


# ------------------------------------------------------------------------------------- wind


def read_wind(stage: Usd.Stage, file: str, frames: Sequence[float]) -> tuple[Wind | None, list[dict]]:
    """The wind of every prim applying ``HairtoolWindAPI`` (velocities summed), or None."""
    prims = [p for p in stage.Traverse() if p.HasAPI(WIND_API)]
    if not prims:
        return None, [_entry("wind", None, False, f"no prim applies {WIND_API}")]
    plan, used = [], []
    velocity = np.zeros((len(frames), 3))
    turbulence = np.zeros(len(frames))
    drag, seed = None, 0
    for prim in prims:
        path = str(prim.GetPath())
        if prim.GetAttribute("hairtool:wind:enabled").Get() is False:
            plan.append(_entry("wind", path, False, "hairtool:wind:enabled = false"))
            continue
        direction = _values(prim.GetAttribute("hairtool:wind:direction"), frames, (1.0, 0.0, 0.0))
        speed = _values(prim.GetAttribute("hairtool:wind:speed"), frames, 0.0)
        gust = _values(prim.GetAttribute("hairtool:wind:turbulence"), frames, 0.0)
        d = prim.GetAttribute("hairtool:wind:drag").Get()
        d = 1.0 if d is None else float(d)
        for name, values in (("direction", direction), ("speed", speed), ("turbulence", gust)):
            _finite(file, path, f"hairtool:wind:{name}", values.reshape(len(frames), -1))
        if np.any(speed < 0):
            i = int(np.argmin(speed))
            raise InputError(
                f"{location(file, path, 'hairtool:wind:speed')}: {speed[i]:g} at time {frames[i]:g} "
                "is negative [wind-speed]"
            )
        if np.any((gust < 0) | (gust > 1)):
            i = int(np.argmax(np.abs(gust - 0.5)))
            raise InputError(
                f"{location(file, path, 'hairtool:wind:turbulence')}: {gust[i]:g} at time "
                f"{frames[i]:g} is not in 0..1 [wind-turbulence]"
            )
        if not math.isfinite(d) or d < 0:
            raise InputError(f"{location(file, path, 'hairtool:wind:drag')}: {d:g} must be >= 0 [wind-drag]")
        mats = _matrices(stage, prim, frames)
        world = np.einsum("fk,fkj->fj", direction, mats[:, :3, :3])
        length = np.linalg.norm(world, axis=1)
        zero = (length == 0) & (speed > 0)
        if zero.any():
            i = int(np.flatnonzero(zero)[0])
            raise InputError(
                f"{location(file, path, 'hairtool:wind:direction')}: (0, 0, 0) at time {frames[i]:g} with "
                f"speed {speed[i]:g}: a wind needs a direction [wind-direction]"
            )
        unit = world / np.where(length > 0, length, 1.0)[:, None]
        if not np.any(speed > 0):
            plan.append(
                _entry("wind", path, False, f"{WIND_API} with speed 0 at every frame: nothing to blow")
            )
            continue
        velocity += unit * speed[:, None]
        turbulence = np.maximum(turbulence, gust)
        if drag is None:
            drag = d
            s = prim.GetAttribute("hairtool:wind:seed").Get()
            seed = 0 if s is None else int(s)
        used.append(path)
        animated = _attr_animated(prim) or bool(animated_times(stage, [path]))
        plan.append(
            _entry(
                "wind",
                path,
                True,
                f"{WIND_API}: speed {speed.min():g}..{speed.max():g} stage units/s, "
                f"turbulence up to {gust.max():g}",
                animated=animated,
            )
        )
    if not used:
        return None, plan
    return Wind(", ".join(used), velocity, turbulence, drag=float(drag), seed=seed), plan


# ------------------------------------------------------------------------------------- material


def read_materials(stage: Usd.Stage, file: str, guide_paths: Sequence[str]) -> list[tuple[str | None, dict]]:
    """Per guide prim: (the prim applying ``HairtoolStrandMaterialAPI``, the guide prim itself or the
    nearest above it, or None; {Material field: authored value})."""
    out = []
    for path in guide_paths:
        prim = stage.GetPrimAtPath(path)
        while prim and not prim.IsPseudoRoot() and not prim.HasAPI(MATERIAL_API):
            prim = prim.GetParent()
        if not prim or prim.IsPseudoRoot():
            out.append((None, {}))
            continue
        values = {}
        for field, name in MATERIAL_ATTRIBUTES.items():
            attr = prim.GetAttribute(name)
            if attr and attr.HasAuthoredValue():
                values[field] = attr.Get()
        out.append((str(prim.GetPath()), values))
    return out


def unused_schema_prims(stage: Usd.Stage, guide_paths: Sequence[str]) -> list[str]:
    """Prims applying the material schema that no guide prim takes its material from."""
    covered = {str(p) for path in guide_paths for p in Sdf.Path(path).GetPrefixes()}
    return [
        str(p.GetPath())
        for p in stage.Traverse()
        if p.HasAPI(MATERIAL_API) and str(p.GetPath()) not in covered
    ]
