"""What the preview renders, as pure data: camera, lights, hair primitives, meshes, settings.

Conventions (docs/preview.md has the pictures):

- Matrices are numpy (4, 4) float64 acting on **column** vectors, named ``a_from_b``:
  ``p_a = a_from_b @ p_b``, so products read right to left
  (``clip_from_world = clip_from_camera @ camera_from_world``). USD's row-vector matrices are
  transposed once, in :mod:`hairtool.usd.scene_io`.
- Camera space is USD's: the camera looks down -Z, +Y is up, +X right. ``depth`` is the view
  depth ``-z_camera`` (perspective) or the distance along -Z from the camera plane (orthographic).
- Clip space is OpenGL's: NDC x, y in [-1, 1] (y up), z in [-1, 1] between near and far.
- Screen space: pixel (row, col) has its centre at (col + 0.5, row + 0.5); x right, y down, row 0
  the top row of the image. With n x n supersampling the same holds in sample units (× n).

Shape letters: C curves (strands), S tessellated hair vertices, M hair segments, F triangles,
H×W pixels, L lights.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

#: USD's apertures and focal length are in tenths of a scene unit (``GfCamera::APERTURE_UNIT``);
#: only their ratios matter for a perspective camera, the scale matters for an orthographic one.
APERTURE_UNIT = 0.1

Projection = Literal["perspective", "orthographic"]
Blending = Literal["auto", "kbuffer", "alpha_to_coverage", "analytic"]
ShadowEval = Literal["vertex", "pixel"]

#: Extra EXR channels (``PreviewSettings.aovs``): name -> EXR channel name.
AOV_CHANNELS = {"depth": "Z", "shadow": "shadow"}


# ----------------------------------------------------------------------------------------------------
# camera


@dataclass(frozen=True, eq=False)
class Camera:
    """A USD-style camera.

    Attributes:
        world_from_camera: (4, 4) float64, column-vector convention.
        focal_length: in tenths of a scene unit (USD ``focalLength``; mm by convention).
        horizontal_aperture, vertical_aperture: film back, same units as focal_length.
        horizontal_aperture_offset, vertical_aperture_offset: film back shift, same units.
        near, far: clipping range, scene units along the view axis.
        projection: "perspective" or "orthographic".
        path: the USD prim it came from ("" for the automatic camera).
    """

    world_from_camera: np.ndarray
    focal_length: float = 50.0
    horizontal_aperture: float = 36.0
    vertical_aperture: float = 24.0
    horizontal_aperture_offset: float = 0.0
    vertical_aperture_offset: float = 0.0
    near: float = 0.1
    far: float = 1.0e6
    projection: Projection = "perspective"
    path: str = ""

    @property
    def camera_from_world(self) -> np.ndarray:
        """(4, 4) inverse of :attr:`world_from_camera`."""
        return np.linalg.inv(np.asarray(self.world_from_camera, dtype=np.float64))

    @property
    def position(self) -> np.ndarray:
        """(3,) the camera's origin in world space."""
        return np.asarray(self.world_from_camera, dtype=np.float64)[:3, 3].copy()

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit view direction in world space (the camera's -Z axis)."""
        m = np.asarray(self.world_from_camera, dtype=np.float64)
        f = -m[:3, 2]
        return f / max(float(np.linalg.norm(f)), 1e-300)

    def conformed(self, width: int, height: int) -> Camera:
        """The camera with its aperture expanded to the image aspect (USD ``expandAperture``).

        The aperture grows along one axis until aperture aspect equals ``width / height``; square
        pixels. Nothing the camera saw is cropped.
        """
        aspect = width / height
        ha, va = self.horizontal_aperture, self.vertical_aperture
        if ha / va < aspect:
            ha = va * aspect
        else:
            va = ha / aspect
        return replace(self, horizontal_aperture=ha, vertical_aperture=va)

    def clip_from_camera(self) -> np.ndarray:
        """(4, 4) OpenGL projection for this camera's aperture (conform it to the image first)."""
        ha, va = self.horizontal_aperture, self.vertical_aperture
        ho, vo = self.horizontal_aperture_offset, self.vertical_aperture_offset
        n, f = float(self.near), float(self.far)
        m = np.zeros((4, 4))
        if self.projection == "orthographic":
            hw, hh = 0.5 * ha * APERTURE_UNIT, 0.5 * va * APERTURE_UNIT
            m[0, 0], m[0, 3] = 1.0 / hw, -ho * APERTURE_UNIT / hw
            m[1, 1], m[1, 3] = 1.0 / hh, -vo * APERTURE_UNIT / hh
            m[2, 2], m[2, 3] = -2.0 / (f - n), -(f + n) / (f - n)
            m[3, 3] = 1.0
        else:
            fl = self.focal_length
            # x_ndc = (f x / -z - ho) / (ha / 2): the offset term rides on w = -z
            m[0, 0], m[0, 2] = 2.0 * fl / ha, 2.0 * ho / ha
            m[1, 1], m[1, 2] = 2.0 * fl / va, 2.0 * vo / va
            m[2, 2], m[2, 3] = -(f + n) / (f - n), -2.0 * f * n / (f - n)
            m[3, 2] = -1.0
        return m

    def clip_from_world(self) -> np.ndarray:
        return self.clip_from_camera() @ self.camera_from_world

    def to_json(self) -> dict:
        return {
            "path": self.path or "(automatic framing)",
            "projection": self.projection,
            "position": [round(float(v), 6) for v in self.position],
            "forward": [round(float(v), 6) for v in self.forward],
            "focal_length": self.focal_length,
            "horizontal_aperture": self.horizontal_aperture,
            "vertical_aperture": self.vertical_aperture,
            "clipping_range": [self.near, self.far],
        }


def look_at(eye, target, up) -> np.ndarray:
    """(4, 4) world_from_camera of a camera at ``eye`` looking at ``target`` (-Z toward it), +Y near up."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= max(np.linalg.norm(back), 1e-300)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:  # looking along up: any perpendicular will do
        right = np.cross(np.array([1.0, 0.0, 0.0]) if abs(back[0]) < 0.9 else np.array([0, 1.0, 0]), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, back, eye
    return m


#: Automatic framing: a 50 mm lens on 24 mm (vertical) film, expanded to the image aspect.
AUTO_FOCAL_LENGTH = 50.0
AUTO_VERTICAL_APERTURE = 24.0
#: The framed box fills this fraction of the image along its tighter axis.
AUTO_FILL = 0.9


def up_vector(up_axis: str) -> np.ndarray:
    """(3,) the stage's up axis: +Z for a Z-up stage, else +Y."""
    return np.array([0.0, 0.0, 1.0]) if up_axis == "Z" else np.array([0.0, 1.0, 0.0])


def default_facing(up_axis: str) -> np.ndarray:
    """(3,) the facing direction where the groom shows none: +Z (Y-up stages), -Y (Z-up stages), the
    direction characters face by convention (the camera then looks along -Z, or along +Y)."""
    return np.array([0.0, -1.0, 0.0]) if up_axis == "Z" else np.array([0.0, 0.0, 1.0])


def auto_camera(
    lo: np.ndarray,
    hi: np.ndarray,
    up_axis: str,
    width: int,
    height: int,
    back: np.ndarray | None = None,
    up: np.ndarray | None = None,
    distance: float | None = None,
) -> Camera:
    """The documented automatic framing of a scene's bounding box ``lo``..``hi``.

    A perspective camera with a 50 mm lens (24 mm vertical film back, expanded to the image aspect)
    looks at the box centre from the side ``back`` (a unit vector from the centre toward the eye;
    default :func:`default_facing`: along -Z for a Y-up stage, along +Y for a Z-up stage), with
    ``up`` (default the stage's up axis) toward the top of the image. It stands back just far
    enough that all eight box corners project inside ``AUTO_FILL`` of the image (x and y
    separately), or at ``distance`` where given (a turntable's common distance); the clipping range
    hugs the box's bounding sphere. An empty or non-finite box frames the unit cube at the origin.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6 * max(1.0, float(np.abs(centre).max())), 1e-9)
    va = AUTO_VERTICAL_APERTURE
    ha = va * width / height
    up = up_vector(up_axis) if up is None else np.asarray(up, dtype=np.float64)
    back = default_facing(up_axis) if back is None else np.asarray(back, dtype=np.float64)
    if distance is None:
        distance = auto_distance(lo, hi, width, height, back, up)
    eye = centre + back * distance
    return Camera(
        world_from_camera=look_at(eye, centre, up),
        focal_length=AUTO_FOCAL_LENGTH,
        horizontal_aperture=ha,
        vertical_aperture=va,
        near=max(distance - 1.5 * radius, 1e-3 * distance),
        far=distance + 1.5 * radius,
        projection="perspective",
        path="",
    )


def auto_distance(lo, hi, width: int, height: int, back: np.ndarray, up: np.ndarray) -> float:
    """How far from the centre of the box ``lo``..``hi`` the automatic camera stands, looking from
    ``back`` with ``up`` toward the top of the image (see :func:`auto_camera`)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6 * max(1.0, float(np.abs(centre).max())), 1e-9)
    va = AUTO_VERTICAL_APERTURE
    ha = va * width / height
    tan_x = 0.5 * ha / AUTO_FOCAL_LENGTH * AUTO_FILL
    tan_y = 0.5 * va / AUTO_FOCAL_LENGTH * AUTO_FILL
    m = look_at(np.asarray(back, dtype=np.float64), np.zeros(3), up)  # the camera's axes
    right, up = m[:3, 0], m[:3, 1]
    back = m[:3, 2]
    corners = (
        np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    )
    # a corner at lateral offsets (x, y) and depth offset d toward the camera needs distance >= d + |x| / tan
    toward = corners @ back
    return max(
        float(np.max(toward + np.abs(corners @ right) / tan_x)),
        float(np.max(toward + np.abs(corners @ up) / tan_y)),
        1e-3 * radius,
    )


# ----------------------------------------------------------------------------------------------------
# facing direction, views and turntables

#: A facing direction within this angle of one of the four horizontal axes is that axis (grooms are
#: modelled along them; the estimate from hair, which is rarely symmetric, is a few degrees off).
FACING_SNAP_DEGREES = 20.0
#: Below this strength (the horizontal mean's length, :func:`facing_direction`) the hair shows no facing.
FACING_MIN_STRENGTH = 0.1
#: At most this many roots are sampled (evenly) to find the facing direction.
FACING_ROOTS = 4096
#: The three-quarter view: 45 degrees from the front toward the groom's left, this much above it.
THREE_QUARTER_ELEVATION_DEGREES = 20.0


@dataclass(frozen=True)
class Facing:
    """The direction a groom faces (unit, perpendicular to the up axis) and how it was found.

    ``source``: what it was found from, "scalp normals + root directions" (or one of them), or
    "default" (no clear direction: :func:`default_facing`); ``roots``: how many roots were sampled;
    ``strength``: the length of the horizontal mean (0..2; under ``FACING_MIN_STRENGTH``: default).
    """

    direction: tuple[float, float, float]
    source: str = "default"
    roots: int = 0
    strength: float = 0.0
    snapped: bool = False

    def to_json(self) -> dict:
        return {
            "direction": [round(float(v), 6) for v in self.direction],
            "source": self.source,
            "roots": self.roots,
            "strength": round(float(self.strength), 4),
            "snapped": self.snapped,
        }


def facing_direction(roots: np.ndarray, directions: np.ndarray | None, mesh: Mesh, up_axis: str) -> Facing:
    """The side a groom faces, from its roots (R, 3), root directions (R, 3) (each strand's first
    step from its root) and the meshes.

    Hair grows on the top and the back of a head and leaves the face bare, and it grows and is
    combed away from the face (fur lies from head to tail), so the groom faces *away* from its
    roots' mean: the facing direction is minus the horizontal part (perpendicular to the up axis)
    of the mean over the roots of the unit normal of the mesh triangle under the root (the one
    whose centroid is nearest; none for a root far from every mesh) plus the unit root direction.
    Either term alone fails on a real asset (the normals cancel under a bear's all-over fur; a
    swept fringe turns the directions sideways); their sum finds every bundled asset's front. A
    result within ``FACING_SNAP_DEGREES`` of a horizontal axis is that axis; a result weaker than
    ``FACING_MIN_STRENGTH`` (hair all around, as on a sphere) gives :func:`default_facing`.
    """
    up = up_vector(up_axis)
    fallback = Facing(tuple(float(v) for v in default_facing(up_axis)))
    roots = np.asarray(roots, dtype=np.float64).reshape(-1, 3)
    keep = np.isfinite(roots).all(axis=1)
    if directions is not None:
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        keep &= np.isfinite(directions).all(axis=1)
        directions = directions[keep]
    roots = roots[keep]
    if not len(roots):
        return fallback
    total = np.zeros(3)
    sources = []
    if mesh.num_triangles:
        from scipy.spatial import cKDTree

        corners = mesh.corners.astype(np.float64)
        ok = np.isfinite(corners).all(axis=(1, 2))
        corners, normals = corners[ok], mesh.normals[ok].astype(np.float64).mean(axis=1)
        if len(corners):
            centroids = corners.mean(axis=1)
            reach = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)
            lo = np.minimum(roots.min(axis=0), centroids.min(axis=0))
            hi = np.maximum(roots.max(axis=0), centroids.max(axis=0))
            distance, face = cKDTree(centroids).query(roots)
            near = distance <= 2.0 * reach[face] + 0.01 * float(np.linalg.norm(hi - lo))
            n = normals[face[near]]
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            if near.any():
                total += n.sum(axis=0) / len(roots)
                sources.append("scalp normals")
    if directions is not None and len(directions):
        length = np.linalg.norm(directions, axis=1, keepdims=True)
        moved = length[:, 0] > 0
        if moved.any():
            total += (directions[moved] / length[moved]).sum(axis=0) / len(roots)
            sources.append("root directions")
    if not sources:
        return fallback
    toward = -(total - (total @ up) * up)
    strength = float(np.linalg.norm(toward))
    if strength < FACING_MIN_STRENGTH:
        return replace(fallback, roots=len(roots), strength=strength)
    toward /= strength
    snapped = False
    axes = [a for a in np.vstack([np.eye(3), -np.eye(3)]) if abs(a @ up) < 0.5]
    best = max(axes, key=lambda a: float(a @ toward))
    if float(best @ toward) >= math.cos(math.radians(FACING_SNAP_DEGREES)):
        toward, snapped = best.copy(), True
    return Facing(tuple(float(v) for v in toward), " + ".join(sources), len(roots), strength, snapped)


def _rotated(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``v`` rotated by ``angle`` radians about the unit ``axis`` (right-handed; Rodrigues)."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * float(axis @ v) * (1.0 - c)


def view_axes(view: str, facing, up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """(back, image up) of the automatic camera for a ``--view`` name: ``back`` the unit direction
    from the groom toward the eye, relative to the groom's ``facing`` direction f and the up axis u.

    front: from f; back: from -f; left: from the groom's left, u x f; right: from -(u x f); top: from
    u, the face toward the bottom of the image; three-quarter: 45 degrees from the front toward the
    groom's left, ``THREE_QUARTER_ELEVATION_DEGREES`` above it. "" is the front.
    """
    u = up_vector(up_axis)
    f = np.asarray(facing, dtype=np.float64)
    f = f - (f @ u) * u
    f = f / np.linalg.norm(f) if np.linalg.norm(f) > 1e-9 else default_facing(up_axis)
    left = np.cross(u, f)
    if view in ("", "front"):
        return f, u
    if view == "back":
        return -f, u
    if view == "left":
        return left, u
    if view == "right":
        return -left, u
    if view == "top":
        return u, -f
    if view == "three-quarter":
        e = math.radians(THREE_QUARTER_ELEVATION_DEGREES)
        side = (f + left) / math.sqrt(2.0)
        return math.cos(e) * side + math.sin(e) * u, u
    raise ValueError(f"unknown view {view!r}; known: {', '.join(VIEWS)}")


def view_cameras(
    lo, hi, up_axis: str, width: int, height: int, facing, view: str = "", turntable: int = 0
) -> list[tuple[float, Camera]]:
    """(azimuth degrees, camera) of each image: one for a view, ``turntable`` for an orbit.

    The orbit turns the view's camera about the up axis through the box centre, counter-clockwise
    seen from above (the front, then the groom's left, its back, its right), frame k at
    ``360 k / turntable`` degrees, every frame at the same distance (the farthest any frame needs).
    """
    back, image_up = view_axes(view, facing, up_axis)
    u = up_vector(up_axis)
    angles = [360.0 * k / turntable for k in range(turntable)] if turntable > 0 else [0.0]
    axes = [(_rotated(back, u, math.radians(a)), _rotated(image_up, u, math.radians(a))) for a in angles]
    if turntable <= 0:
        return [(0.0, auto_camera(lo, hi, up_axis, width, height, back, image_up))]
    distance = max(auto_distance(lo, hi, width, height, b, v) for b, v in axes)
    return [
        (a, auto_camera(lo, hi, up_axis, width, height, b, v, distance)) for a, (b, v) in zip(angles, axes)
    ]


# ----------------------------------------------------------------------------------------------------
# lights


LightKind = Literal["distant", "sphere", "dome", "rect"]

#: Light kinds that can cast shadows (a dome light is a uniform sky: never a shadow map).
SHADOW_KINDS = ("distant", "sphere", "rect")


@dataclass(frozen=True, eq=False)
class Light:
    """A light, world space.

    Attributes:
        kind: "distant", "sphere", "dome" or "rect".
        color: (3,) linear RGB.
        intensity: scalar, ``inputs:intensity * 2 ** inputs:exposure``.
        direction: (3,) unit direction the light *travels* (distant: the light's -Z axis; rect: its
            emission axis, the light's -Z axis).
        position: (3,) centre (sphere, rect).
        radius: sphere radius (scene units); irradiance at distance d is intensity * pi r² / d²
            (intensity / d² for r = 0).
        width, height: rect size (scene units, the transform's scale applied); irradiance at distance
            d is intensity * area * max(0, cos) / d², cos between the emission axis and the direction
            from the centre to the point (area 1 with ``normalize``).
        normalize: rect ``inputs:normalize`` (the power does not grow with the size).
        shadow: whether it casts shadows (``inputs:shadow:enable``; always False for a dome).
        path: the USD prim ("" for the default key light).

    A dome light has no direction: it adds intensity × color × diffuse × base colour to hair and
    intensity × color × base colour to meshes (a uniform sky, unshadowed).
    """

    kind: LightKind
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    width: float = 1.0
    height: float = 1.0
    normalize: bool = False
    shadow: bool = True
    path: str = ""

    @property
    def casts_shadows(self) -> bool:
        """Whether the plan gives this light a shadow map (shadows on, and not a dome)."""
        return bool(self.shadow) and self.kind in SHADOW_KINDS

    @property
    def area(self) -> float:
        """The rect's emitting-area factor: width × height, or 1 when normalized."""
        return 1.0 if self.normalize else float(self.width) * float(self.height)

    @property
    def half_diagonal(self) -> float:
        """Half the rect's diagonal (its size for widening the PCF kernel); 0 for other kinds."""
        return 0.5 * float(np.hypot(self.width, self.height)) if self.kind == "rect" else 0.0

    def to_json(self) -> dict:
        out = {
            "path": self.path or "(default key light)",
            "kind": self.kind,
            "intensity": self.intensity,
            "color": list(self.color),
            "shadow": self.casts_shadows,
        }
        if self.kind == "distant":
            out["direction"] = [round(float(v), 6) for v in self.direction]
        elif self.kind == "sphere":
            out["position"] = [round(float(v), 6) for v in self.position]
            out["radius"] = self.radius
        elif self.kind == "rect":
            out["position"] = [round(float(v), 6) for v in self.position]
            out["direction"] = [round(float(v), 6) for v in self.direction]
            out["width"], out["height"], out["normalize"] = self.width, self.height, self.normalize
        return out


#: The default key light (used when the stage has no light): distant, from above, to the left of
#: and in front of the camera: toward-light = normalize(-0.5 right + 1.0 up + 0.8 back), camera space.
DEFAULT_KEY_CAMERA_SPACE = (-0.5, 1.0, 0.8)


def default_key_light(camera: Camera) -> Light:
    """The documented default key light: a shadowed distant light, fixed relative to the camera."""
    m = np.asarray(camera.world_from_camera, dtype=np.float64)
    toward = m[:3, :3] @ np.asarray(DEFAULT_KEY_CAMERA_SPACE)
    toward /= np.linalg.norm(toward)
    return Light(kind="distant", intensity=1.0, direction=tuple(float(v) for v in -toward), shadow=True)


# ----------------------------------------------------------------------------------------------------
# geometry


@dataclass(frozen=True, eq=False)
class HairPrims:
    """Tessellated hair as flat arrays: vertices, and segments with an index back to their curve.

    Attributes:
        points: (S, 3) float32 world-space vertices, strand after strand, root first.
        tangents: (S, 3) float32 unit tangents (root to tip), smooth along the strand.
        widths: (S,) float32 diameters (scene units); 0 renders nothing.
        offsets: (C+1,) int64 first vertex of each strand, plus S.
        colors: (C, 3) or (S, 3) float32 linear base colour (per strand or per vertex).
        opacity: (C,) or (S,) float32 in [0, 1].
        strand_ids: (C,) int64 stable id of each strand (``hairtool:childId`` where authored), the
            seed of its jitter.
        segment_start: (M,) int64 first vertex of each segment (its second is ``segment_start + 1``).
        segment_curve: (M,) int32 the strand each segment belongs to.
        segment_last: (M,) uint8 1 for the last segment of its strand (owns its end point).
        source: prim paths the hair came from.
        lod: the LOD level used (-1: no LOD chain).
    """

    points: np.ndarray
    tangents: np.ndarray
    widths: np.ndarray
    offsets: np.ndarray
    colors: np.ndarray
    opacity: np.ndarray
    strand_ids: np.ndarray
    segment_start: np.ndarray
    segment_curve: np.ndarray
    segment_last: np.ndarray
    source: tuple[str, ...] = ()
    lod: int = -1

    @property
    def num_strands(self) -> int:
        return int(len(self.offsets) - 1)

    @property
    def num_vertices(self) -> int:
        return int(len(self.points))

    @property
    def num_segments(self) -> int:
        return int(len(self.segment_start))

    @property
    def translucent(self) -> bool:
        """Whether any strand has opacity < 1 (the plan sorts fragments and weighs shadows then)."""
        return bool(len(self.opacity) and float(np.min(self.opacity)) < 1.0)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,), (3,) world bounding box of the finite vertices (lo > hi when there are none)."""
        return _finite_bounds(self.points)


def _finite_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not len(points):
        return np.full(3, np.inf), np.full(3, -np.inf)
    from hairtool.kernels.reduce import finite_bounds  # numba; numpy's axis-0 min of (P, 3) is slow

    lo, hi, _ = finite_bounds(np.ascontiguousarray(points))
    return lo, hi


def segments_of(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(segment_start (M,) int64, segment_curve (M,) int32, segment_last (M,) uint8) of strands.

    A strand of n vertices has n - 1 segments; strands of 0 or 1 vertex have none.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    counts = np.diff(offsets)
    nseg = np.maximum(counts - 1, 0)
    total = int(nseg.sum())
    curve = np.repeat(np.arange(len(counts), dtype=np.int32), nseg)
    seg_offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(nseg, out=seg_offsets[1:])
    local = np.arange(total, dtype=np.int64) - seg_offsets[curve]
    start = offsets[:-1][curve] + local
    last = (local == nseg[curve] - 1).astype(np.uint8)
    return start, curve, last


def empty_hair() -> HairPrims:
    z3 = np.zeros((0, 3), np.float32)
    start, curve, last = segments_of(np.zeros(1, np.int64))
    return HairPrims(
        points=z3,
        tangents=z3,
        widths=np.zeros(0, np.float32),
        offsets=np.zeros(1, np.int64),
        colors=np.zeros((0, 3), np.float32),
        opacity=np.zeros(0, np.float32),
        strand_ids=np.zeros(0, np.int64),
        segment_start=start,
        segment_curve=curve,
        segment_last=last,
    )


@dataclass(frozen=True, eq=False)
class Mesh:
    """Opaque triangles, world space.

    Attributes:
        corners: (F, 3, 3) float32 triangle corner positions.
        normals: (F, 3, 3) float32 unit normal per corner.
        colors: (F, 3, 3) float32 linear base colour per corner.
        source: prim paths.
    """

    corners: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    source: tuple[str, ...] = ()

    @property
    def num_triangles(self) -> int:
        return int(len(self.corners))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,), (3,) world bounding box of the finite corners (lo > hi when there are none)."""
        return _finite_bounds(self.corners.reshape(-1, 3))


def empty_mesh() -> Mesh:
    z = np.zeros((0, 3, 3), np.float32)
    return Mesh(corners=z, normals=z.copy(), colors=z.copy())


# ----------------------------------------------------------------------------------------------------
# settings

#: Image sizes, as the recipe's ``[preview].resolution`` caps them (schemas/recipe.schema.json).
MAX_RESOLUTION = 16384
#: ``--view`` names: the automatic camera's side, relative to the groom's facing direction and the up axis.
VIEWS = ("front", "back", "left", "right", "top", "three-quarter")
#: The most frames of a ``--turntable``.
MAX_TURNTABLE = 3600


@dataclass(frozen=True)
class PreviewSettings:
    """Every setting of the preview render, with units and defaults.

    Where they come from (docs/preview.md, "Settings"): flags and ``--set`` over the recipe recorded in
    the bake that is rendered (its ``[preview]`` section: ``resolution``, ``samples``) over these
    defaults; ``--resolution`` over the stage's ``UsdRender.Settings`` over the recipe. Every value,
    wherever it comes from, passes the same checks (:func:`check_setting`). Angles are degrees;
    colours linear RGB.
    """

    # image
    resolution: tuple[int, int] = (960, 540)  # pixels (width, height), 1..16384 each
    samples: int = 2  # n: n x n supersamples per pixel (box filter over the pixel); 1 = off
    background: tuple[float, float, float] = (0.18, 0.18, 0.2)  # PNG only; EXR keeps alpha
    exposure: float = 0.0  # stops, applied to every light
    depth_output: bool = False  # EXR: also write view depth (a separate <stem>_depth.exr)
    aovs: tuple[str, ...] = ()  # EXR channels next to RGBA: "depth" (Z), "shadow" (see docs/preview.md)
    # automatic camera: "" = the stage's camera, else the front; a VIEWS name = the automatic camera
    # from that side even where the stage has a camera
    view: str = ""
    turntable: int = 0  # N > 0: N images of an orbit around the up axis (IMAGE_0000.png, ...)
    # hair geometry
    samples_per_span: int = 3  # tessellation of cubic curves (segments per span); linear kept as is
    default_width: float = 0.0  # diameter where none is authored, scene units; 0: 0.08 mm in stage units
    lod: int = -1  # LOD level to force; -1: chosen from the camera distance
    lod_blend: bool = True  # an interpolated bake blends levels continuously near each switch
    # hair material
    hair_color: tuple[float, float, float] = (0.30, 0.19, 0.11)  # where displayColor is not authored
    # where displayOpacity is not authored: 1, as USD renders an unauthored displayOpacity (opaque hair,
    # alpha to coverage); < 1 makes that hair translucent (k-buffer, absorption-weighted shadows)
    hair_opacity: float = 1.0
    diffuse: float = 0.8  # Kajiya-Kay diffuse weight
    ambient: float = 0.12  # ambient term × base colour (unshadowed)
    primary_shift: float = 4.0  # degrees, toward the tip
    primary_exponent: float = 80.0
    primary_strength: float = 0.35
    primary_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    secondary_shift: float = 8.0  # degrees, toward the root
    secondary_exponent: float = 25.0
    secondary_strength: float = 0.45
    secondary_tint: tuple[float, float, float] = (1.0, 0.9, 0.75)  # × base colour
    jitter_strand: float = 2.0  # degrees: per-strand tangent bias toward or away from the root
    jitter_pixel: float = 1.0  # degrees: per-pixel tangent noise
    seed: int = 1
    # meshes
    mesh_color: tuple[float, float, float] = (0.55, 0.42, 0.36)  # where displayColor is not authored
    # shadows
    shadow_resolution: int = 1024  # texels per side of each shadow map
    shadow_taps: int = 16  # PCF taps, 1..36
    shadow_radius: float = 1.5  # PCF kernel radius, texels
    shadow_bias: float = 1.5  # depth bias, shadow-map texels (world size of one texel)
    shadow_eval: ShadowEval = "vertex"  # "vertex": per hair vertex, interpolated; "pixel"
    absorption: float = 0.0  # sigma_a per scene unit for translucent hair; 0: automatic
    # antialiasing / transparency
    blending: Blending = "auto"  # auto: k-buffer for translucent hair, alpha to coverage for opaque
    kbuffer_size: int = 4  # K nearest fragments per sample kept in depth order
    tile_size: int = 64  # pixels per screen tile side (and shadow-map texels)

    def validated(self) -> PreviewSettings:
        """Self with every value checked and normalized (:func:`check_setting`: floats, tuples);
        raises UsageError (exit 2) naming the setting and the rule."""
        from hairtool.errors import UsageError

        values = {}
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                values[f.name] = check_setting(f.name, value)
            except ValueError as exc:
                raise UsageError(f"preview setting {f.name}: {exc}") from None
        changed = {k: v for k, v in values.items() if not _same(v, getattr(self, k))}
        return replace(self, **changed) if changed else self

    @classmethod
    def from_layers(cls, *layers: SettingsLayer, base: PreviewSettings | None = None) -> PreviewSettings:
        """``base`` (default: the defaults) with each layer's values over it, later layers winning.

        Every value passes :func:`check_setting`; an unknown name or a bad value raises the layer's
        error (UsageError, exit 2, for flags and arguments; InputError, exit 3, for a file's values)
        naming the value's label (``--set 'samples=9'``) and the rule, with "did you mean" for names.
        """
        out = {}
        for layer in layers:
            for name, value in layer.values.items():
                label = layer.label(name, value)
                if name not in SETTING_NAMES:
                    raise layer.error(f"{label}: {unknown_setting_message(name)}")
                try:
                    out[name] = check_setting(name, value)
                except ValueError as exc:
                    raise layer.error(f"{label}: {name} {exc}") from None
        return replace(base or cls(), **out).validated()


def _same(a, b) -> bool:
    return type(a) is type(b) and a == b


@dataclass(frozen=True)
class SettingsLayer:
    """Values of preview settings from one place (flags, ``--set``, a recipe, a Python call).

    Attributes:
        values: setting name -> value (TOML/JSON types, tuples or numpy scalars).
        labels: setting name -> what an error names it by (``--resolution 100000x100000``); default
            ``{source} {name}={value!r}``.
        source: where the values come from, for the report and the default labels.
        file: True for values read from a file (a bake's recipe): errors are InputError (exit 3).
    """

    values: Mapping[str, Any]
    labels: Mapping[str, str] = field(default_factory=dict)
    source: str = "settings"
    file: bool = False

    def label(self, name: str, value: Any) -> str:
        return self.labels.get(name) or f"{self.source} {name}={value!r}"

    @property
    def error(self) -> type:
        from hairtool.errors import InputError, UsageError

        return InputError if self.file else UsageError


def unknown_setting_message(name: str) -> str:
    """``unknown preview setting 'hair_colr' (did you mean 'hair_color'?)``, with a hint for recipe keys."""
    import difflib

    hint = difflib.get_close_matches(name, SETTING_NAMES, n=1, cutoff=0.6)
    text = f"unknown preview setting {name!r}"
    if hint:
        return text + f" (did you mean {hint[0]!r}?)"
    section, _, key = name.partition(".")
    if key and section == "preview":
        return text + f" (the recipe's [preview].{key} is the preview setting {key!r} here)"
    if key:
        return text + f" ({name} looks like a recipe key: set it when baking, hairtool bake --set {name}=...)"
    return text + f"; known: {', '.join(SETTING_NAMES)}"


def _number(value: Any, integer: bool) -> float | int:
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"must be {'an integer' if integer else 'a number'}, not {value!r}")
    if integer:
        if not isinstance(value, numbers.Integral):
            raise ValueError(f"must be an integer, not {value!r}")
        return int(value)
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, not {value!r}")
    return value


def _in_range(value, lo, hi, lo_open: bool = False) -> None:
    text = lambda v: f"{v:g}" if isinstance(v, float) else str(v)  # noqa: E731
    if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        if lo is not None and hi is not None:
            raise ValueError(f"{value!r} is outside {'(' if lo_open else '['}{text(lo)}, {text(hi)}]")
        if lo is not None:
            raise ValueError(f"{value!r} must be {'>' if lo_open else '>='} {text(lo)}")
        raise ValueError(f"{value!r} must be <= {text(hi)}")


def _sequence(value: Any, length: int | None, what: str) -> tuple:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"must be {what}, not {value!r}")
    items = tuple(value.tolist() if isinstance(value, np.ndarray) else value)
    if length is not None and len(items) != length:
        raise ValueError(f"must be {what}, not {len(items)} value{'s' if len(items) != 1 else ''} {value!r}")
    return items


#: The rule of every setting: (kind, lower bound, upper bound, lower bound excluded) for numbers,
#: ("color",) linear RGB >= 0, ("choice", options), ("bool",), ("size",), ("aovs",).
_RULES: dict[str, tuple] = {
    "resolution": ("size",),
    "samples": ("int", 1, 8),
    "background": ("color",),
    "exposure": ("float", -64.0, 64.0),
    "depth_output": ("bool",),
    "aovs": ("aovs",),
    "view": ("choice", ("", *VIEWS)),
    "turntable": ("int", 0, MAX_TURNTABLE),
    "samples_per_span": ("int", 1, 32),
    "default_width": ("float", 0.0, None),
    "lod": ("int", -1, None),
    "lod_blend": ("bool",),
    "hair_color": ("color",),
    "hair_opacity": ("float", 0.0, 1.0),
    "diffuse": ("float", 0.0, None),
    "ambient": ("float", 0.0, None),
    "primary_shift": ("float", -90.0, 90.0),
    "primary_exponent": ("float", 0.0, None, True),
    "primary_strength": ("float", 0.0, None),
    "primary_color": ("color",),
    "secondary_shift": ("float", -90.0, 90.0),
    "secondary_exponent": ("float", 0.0, None, True),
    "secondary_strength": ("float", 0.0, None),
    "secondary_tint": ("color",),
    "jitter_strand": ("float", 0.0, 90.0),
    "jitter_pixel": ("float", 0.0, 90.0),
    "seed": ("int", 0, 2**31 - 1),
    "mesh_color": ("color",),
    "shadow_resolution": ("int", 16, MAX_RESOLUTION),
    "shadow_taps": ("int", 1, 36),
    "shadow_radius": ("float", 0.0, None),
    "shadow_bias": ("float", 0.0, None),
    "shadow_eval": ("choice", ("vertex", "pixel")),
    "absorption": ("float", 0.0, None),
    "blending": ("choice", ("auto", "kbuffer", "alpha_to_coverage", "analytic")),
    "kbuffer_size": ("int", 1, 16),
    "tile_size": ("int", 4, 256),
}


def check_setting(name: str, value: Any) -> Any:
    """``value`` as setting ``name`` holds it (float, int, bool, str, tuple), after its type and range
    check; raises ValueError with the rule (``must be 3 numbers >= 0 (linear RGB), not 'red'``).

    The one check of every preview setting: flags, ``--set``, a bake's recipe and Python arguments.
    """
    rule = _RULES[name]
    kind = rule[0]
    if kind in ("int", "float"):
        number = _number(value, kind == "int")
        _in_range(number, rule[1], rule[2], len(rule) > 3 and rule[3])
        return number
    if kind == "bool":
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"must be true or false, not {value!r}")
        return bool(value)
    if kind == "choice":
        if not isinstance(value, str) or value not in rule[1]:
            named = [o for o in rule[1] if o]
            raise ValueError(f"must be one of {', '.join(named)}, not {value!r}")
        return value
    if kind == "color":
        what = "3 numbers >= 0 (linear RGB, e.g. [0.3, 0.2, 0.1])"
        items = _sequence(value, 3, what)
        try:
            rgb = tuple(_number(v, False) for v in items)
        except ValueError:
            raise ValueError(f"must be {what}, not {value!r}") from None
        if min(rgb) < 0:
            raise ValueError(f"must be {what}, not {value!r}")
        return rgb
    if kind == "size":
        what = f"[width, height] in pixels, each 1..{MAX_RESOLUTION}"
        items = _sequence(value, 2, what)
        try:
            size = tuple(_number(v, True) for v in items)
        except ValueError:
            raise ValueError(f"must be {what}, not {value!r}") from None
        if min(size) < 1 or max(size) > MAX_RESOLUTION:
            raise ValueError(f"{size[0]}x{size[1]} is outside 1x1..{MAX_RESOLUTION}x{MAX_RESOLUTION} pixels")
        return size
    if kind == "aovs":
        names = (value,) if isinstance(value, str) else _sequence(value, None, "a list of AOV names")
        bad = [a for a in names if a not in AOV_CHANNELS]
        if bad:
            raise ValueError(f"unknown AOV {', '.join(map(repr, bad))}; known: {', '.join(AOV_CHANNELS)}")
        return tuple(dict.fromkeys(names))
    raise AssertionError(kind)  # a rule this function does not know: a programming error


def parse_set_option(text: str) -> tuple[str, Any]:
    """``--set KEY=VALUE`` of the preview -> (key, value), VALUE parsed as TOML (``samples=3``,
    ``'hair_color=[0.6, 0.4, 0.2]'``); a value that is not TOML and does not start like a TOML string,
    array or table is a bare word (``blending=kbuffer``). Raises UsageError (exit 2) on a malformed
    option; the key and value are checked with the settings (:meth:`PreviewSettings.from_layers`)."""
    import tomllib

    from hairtool.errors import UsageError

    example = "expected KEY=VALUE, e.g. --set shadow_taps=36 (the value in TOML syntax)"
    if "=" not in text:
        raise UsageError(f"--set {text!r}: no '=': {example}")
    key, raw = (part.strip() for part in text.split("=", 1))
    if not key:
        raise UsageError(f"--set {text!r}: no key before '=': {example}")
    try:
        return key, tomllib.loads(f"value = {raw}")["value"]
    except tomllib.TOMLDecodeError as exc:
        if raw[:1] in ("[", "{", '"', "'"):
            raise UsageError(f"--set {text!r}: the value {raw!r} is not a TOML value ({exc})") from None
        return key, raw


#: Every preview setting's name, in the dataclass's order.
SETTING_NAMES = tuple(f.name for f in fields(PreviewSettings))
assert set(SETTING_NAMES) == set(_RULES), "every preview setting needs a rule in _RULES"


@dataclass(frozen=True, eq=False)
class PreviewScene:
    """Everything one render needs."""

    camera: Camera
    lights: tuple[Light, ...]
    hair: HairPrims
    mesh: Mesh
    resolution: tuple[int, int]
    up_axis: str = "Y"
    meters_per_unit: float = 0.01
    notes: tuple[str, ...] = field(default_factory=tuple)
    time: float | None = None  # the USD time code rendered (None: the default / earliest time)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        a_lo, a_hi = self.hair.bounds()
        b_lo, b_hi = self.mesh.bounds()
        return np.minimum(a_lo, b_lo), np.maximum(a_hi, b_hi)
