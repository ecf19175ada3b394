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

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

#: USD's apertures and focal length are in tenths of a scene unit (``GfCamera::APERTURE_UNIT``);
#: only their ratios matter for a perspective camera, the scale matters for an orthographic one.
APERTURE_UNIT = 0.1

Projection = Literal["perspective", "orthographic"]
Blending = Literal["auto", "kbuffer", "alpha_to_coverage"]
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


def auto_camera(lo: np.ndarray, hi: np.ndarray, up_axis: str, width: int, height: int) -> Camera:
    """The documented automatic framing of a scene's bounding box ``lo``..``hi``.

    A perspective camera with a 50 mm lens (24 mm vertical film back, expanded to the image aspect)
    looks at the box centre from the front: along -Z for a Y-up stage, along +Y (from -Y) for a
    Z-up stage. It stands back just far enough that all eight box corners project inside
    ``AUTO_FILL`` of the image (x and y separately); the clipping range hugs the box's bounding
    sphere. An empty or non-finite box frames the unit cube at the origin.
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6 * max(1.0, float(np.abs(centre).max())), 1e-9)
    va = AUTO_VERTICAL_APERTURE
    ha = va * width / height
    tan_x = 0.5 * ha / AUTO_FOCAL_LENGTH * AUTO_FILL
    tan_y = 0.5 * va / AUTO_FOCAL_LENGTH * AUTO_FILL
    if up_axis == "Z":
        up, back = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])
    else:
        up, back = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    right = np.cross(up, back)
    corners = (
        np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - centre
    )
    # a corner at lateral offsets (x, y) and depth offset d toward the camera needs distance >= d + |x| / tan
    toward = corners @ back
    distance = max(
        float(np.max(toward + np.abs(corners @ right) / tan_x)),
        float(np.max(toward + np.abs(corners @ up) / tan_y)),
        1e-3 * radius,
    )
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


@dataclass(frozen=True)
class PreviewSettings:
    """Every setting of the preview render, with units and defaults.

    Until the recipe's ``[preview]`` section carries them, only ``resolution`` and ``samples`` come
    from the recipe / CLI; everything else is these defaults. Angles are degrees; colours linear RGB.
    """

    # image
    resolution: tuple[int, int] = (960, 540)  # pixels (width, height)
    samples: int = 2  # n: n x n supersamples per pixel (box filter over the pixel); 1 = off
    background: tuple[float, float, float] = (0.18, 0.18, 0.2)  # PNG only; EXR keeps alpha
    exposure: float = 0.0  # stops, applied to every light
    depth_output: bool = False  # EXR: also write view depth (a separate <stem>_depth.exr)
    aovs: tuple[str, ...] = ()  # EXR channels next to RGBA: "depth" (Z), "shadow" (see docs/preview.md)
    # hair geometry
    samples_per_span: int = 3  # tessellation of cubic curves (segments per span); linear kept as is
    default_width: float = 0.0  # diameter where none is authored, scene units; 0: 0.08 mm in stage units
    lod: int = -1  # LOD level to force; -1: chosen from the camera distance
    # hair material
    hair_color: tuple[float, float, float] = (0.30, 0.19, 0.11)  # where displayColor is not authored
    hair_opacity: float = 0.7  # where displayOpacity is not authored; < 1 is translucent hair (sorted)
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
        """Self, after checking every value; raises UsageError (exit 2) naming the field and the rule."""
        from hairtool.errors import UsageError

        w, h = self.resolution
        checks = [
            (int(w) >= 1 and int(h) >= 1, "resolution", "must be at least 1 x 1"),
            (1 <= self.samples <= 8, "samples", "must be 1..8"),
            (1 <= self.shadow_taps <= 36, "shadow_taps", "must be 1..36"),
            (16 <= self.shadow_resolution <= 16384, "shadow_resolution", "must be 16..16384"),
            (1 <= self.kbuffer_size <= 16, "kbuffer_size", "must be 1..16"),
            (1 <= self.samples_per_span <= 32, "samples_per_span", "must be 1..32"),
            (4 <= self.tile_size <= 256, "tile_size", "must be 4..256"),
            (0.0 <= self.hair_opacity <= 1.0, "hair_opacity", "must be in [0, 1]"),
            (self.primary_exponent > 0, "primary_exponent", "must be > 0"),
            (self.secondary_exponent > 0, "secondary_exponent", "must be > 0"),
            (self.absorption >= 0, "absorption", "must be >= 0"),
            (self.shadow_radius >= 0, "shadow_radius", "must be >= 0"),
            (self.shadow_bias >= 0, "shadow_bias", "must be >= 0"),
            (self.jitter_strand >= 0, "jitter_strand", "must be >= 0 (degrees)"),
            (self.jitter_pixel >= 0, "jitter_pixel", "must be >= 0 (degrees)"),
            (self.default_width >= 0, "default_width", "must be >= 0"),
            (self.blending in ("auto", "kbuffer", "alpha_to_coverage"), "blending", "unknown mode"),
            (self.shadow_eval in ("vertex", "pixel"), "shadow_eval", "must be 'vertex' or 'pixel'"),
        ]
        aovs = (self.aovs,) if isinstance(self.aovs, str) else tuple(self.aovs)
        checks.append(
            (all(a in AOV_CHANNELS for a in aovs), "aovs", f"must name only {', '.join(AOV_CHANNELS)}")
        )
        for ok, name, rule in checks:
            if not ok:
                raise UsageError(f"preview setting {name}: {getattr(self, name, '')!r} {rule}")
        if aovs != self.aovs or len(set(aovs)) != len(aovs):
            return replace(self, aovs=tuple(dict.fromkeys(aovs)))
        return self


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
