"""Preview render orchestration: scene -> plan -> passes -> framebuffer -> image.

:func:`preview_image` is the whole command (USD in, image array and JSON-able report back, a file
written where asked; :func:`hairtool.api.preview` calls it, and :func:`preview` returns its report
only); :func:`render` is
the pure stage (a :class:`~hairtool.preview.scene.PreviewScene` in, a :class:`Framebuffer` out);
:func:`hair_prims` tessellates curves into the flat arrays the kernels read. The kernels live in
:mod:`hairtool.kernels.raster_hair`, :mod:`hairtool.kernels.shade` and
:mod:`hairtool.kernels.shadow`; see docs/preview.md.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import get_num_threads, parallel_chunksize

from hairtool.curves import Basis, Curves
from hairtool.kernels import raster_hair as _raster
from hairtool.kernels import shade as _shade
from hairtool.kernels import shadow as _shadow
from hairtool.kernels.scratch import thread_rows
from hairtool.preview.plan import Plan, plan_render
from hairtool.preview.scene import (
    AOV_CHANNELS,
    APERTURE_UNIT,
    Camera,
    HairPrims,
    Light,
    Mesh,
    PreviewScene,
    PreviewSettings,
    SettingsLayer,
    empty_hair,
    look_at,
    segments_of,
)

#: Default hair diameter where no widths are authored: 0.08 mm (a typical human hair), in metres.
DEFAULT_WIDTH_METERS = 0.08e-3

#: Chunks of segments (per thread) the binning passes split the work into.
_CHUNKS_PER_THREAD = 16


# ----------------------------------------------------------------------------------------------------
# timing


class _Timer:
    def __init__(self) -> None:
        self.records: list[tuple[str, float]] = []

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.records.append((name, time.perf_counter() - start))


# ----------------------------------------------------------------------------------------------------
# hair primitives


def hair_prims(
    parts: Sequence[Curves],
    settings: PreviewSettings = PreviewSettings(),
    *,
    meters_per_unit: float = 0.01,
    source: Sequence[str] = (),
    lod: int = -1,
    spatial_order: bool = True,
) -> HairPrims:
    """Tessellate curves into :class:`HairPrims`.

    Each part is one :class:`~hairtool.curves.Curves` (one USD prim, as the reader normalized it:
    nonperiodic, pinned ends already repeated). Linear curves are kept as they are, with central
    chord tangents; every other basis is evaluated with ``settings.samples_per_span`` segments per
    span, tangents from the derivative. Widths, ``displayColor`` and ``displayOpacity`` of vertex
    interpolation are evaluated with the curve's own basis; constant and uniform ones stay per
    strand. Missing widths are ``settings.default_width`` (0: 0.08 mm in stage units; USD's schema has no
    fallback for widths), missing colour and opacity ``settings.hair_color`` / ``settings.hair_opacity``
    (1 by default: an unauthored ``displayOpacity`` renders opaque, as in USD). ``hairtool:childId`` (where
    authored) is each strand's stable id, else its index. With ``spatial_order`` the strands are
    reordered by :func:`spatially_ordered` (faster rendering; same picture up to depth ties).
    """
    from hairtool import geometry

    default_width = settings.default_width or DEFAULT_WIDTH_METERS / meters_per_unit
    pieces = []
    first_id = 0
    for curves in parts:
        if curves.num_curves == 0:
            continue
        linear = np.asarray(curves.basis) == Basis.LINEAR
        groups = [np.flatnonzero(~linear), np.flatnonzero(linear)]
        for idx in groups:
            if not len(idx):
                continue
            sub = curves if len(idx) == curves.num_curves else curves.select(idx)
            pieces.append(_tessellate_part(sub, bool(linear[idx[0]]), settings, default_width, geometry))
            ids = _strand_ids(sub)
            pieces[-1]["strand_ids"] = (ids if ids is not None else idx.astype(np.int64)) + (
                0 if ids is not None else first_id
            )
        first_id += curves.num_curves
    if not pieces:
        return replace(empty_hair(), source=tuple(source), lod=lod)
    counts = np.concatenate([p["counts"] for p in pieces])
    offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    per_vertex_color = any(p["colors"].shape[0] != len(p["counts"]) for p in pieces)
    per_vertex_opacity = any(p["opacity"].shape[0] != len(p["counts"]) for p in pieces)

    def gather(key: str, per_vertex: bool) -> np.ndarray:
        chunks = []
        for p in pieces:
            values = p[key]
            if per_vertex and values.shape[0] == len(p["counts"]):
                values = np.repeat(values, p["counts"], axis=0)
            chunks.append(values)
        return np.ascontiguousarray(np.concatenate(chunks), dtype=np.float32)

    start, curve, last = segments_of(offsets)
    hair = HairPrims(
        points=np.ascontiguousarray(np.concatenate([p["points"] for p in pieces]), dtype=np.float32),
        tangents=np.ascontiguousarray(np.concatenate([p["tangents"] for p in pieces]), dtype=np.float32),
        widths=np.ascontiguousarray(np.concatenate([p["widths"] for p in pieces]), dtype=np.float32),
        offsets=offsets,
        colors=gather("colors", per_vertex_color),
        opacity=gather("opacity", per_vertex_opacity),
        strand_ids=np.concatenate([p["strand_ids"] for p in pieces]).astype(np.int64),
        segment_start=start,
        segment_curve=curve,
        segment_last=last,
        source=tuple(source),
        lod=lod,
    )
    return spatially_ordered(hair) if spatial_order else hair


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """10-bit integers -> their bits at every third position (for a 30-bit Morton code)."""
    v = v.astype(np.uint64) & np.uint64(0x3FF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x030000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x0300F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x030C30C3)
    return (v | (v << np.uint64(2))) & np.uint64(0x09249249)


def spatial_order(hair: HairPrims) -> np.ndarray:
    """(C,) the strands' order by the Morton code of each strand's middle vertex (stable)."""
    counts = np.diff(hair.offsets)
    if hair.num_strands < 2 or not len(hair.points):
        return np.arange(hair.num_strands)
    return morton_order(hair.points[hair.offsets[:-1] + counts // 2])


def morton_order(points: np.ndarray) -> np.ndarray:
    """(N,) the order of points (N, 3) by their Morton code in their bounding box (stable)."""
    mid = np.asarray(points, dtype=np.float64)
    if len(mid) < 2:
        return np.arange(len(mid))
    lo, hi = mid.min(axis=0), mid.max(axis=0)
    q = np.clip((mid - lo) / np.maximum(hi - lo, 1e-30) * 1023.0, 0, 1023).astype(np.uint64)
    code = (
        _spread_bits(q[:, 0])
        | (_spread_bits(q[:, 1]) << np.uint64(1))
        | (_spread_bits(q[:, 2]) << np.uint64(2))
    )
    return np.argsort(code, kind="stable")


def spatially_ordered(hair: HairPrims) -> HairPrims:
    """The same strands reordered by the Morton code of each strand's middle vertex.

    Strands that are close in space then sit close in memory, so a screen tile's segments share
    cache lines (the rasterizer is bound by memory latency otherwise). Strand ids (the jitter seeds)
    travel with their strands, so the picture does not depend on the input order beyond ties in depth.
    """
    counts = np.diff(hair.offsets)
    if hair.num_strands < 2 or not len(hair.points):
        return hair
    order = spatial_order(hair)
    if np.array_equal(order, np.arange(len(order))):
        return hair
    new_counts = counts[order]
    offsets = np.zeros(len(order) + 1, dtype=np.int64)
    np.cumsum(new_counts, out=offsets[1:])
    strand = np.repeat(np.arange(len(order)), new_counts)
    vertex = hair.offsets[order][strand] + (np.arange(int(offsets[-1])) - offsets[strand])

    def per(values: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(values[order] if len(values) == hair.num_strands else values[vertex])

    start, curve, last = segments_of(offsets)
    return replace(
        hair,
        points=np.ascontiguousarray(hair.points[vertex]),
        tangents=np.ascontiguousarray(hair.tangents[vertex]),
        widths=np.ascontiguousarray(hair.widths[vertex]),
        offsets=offsets,
        colors=per(hair.colors),
        opacity=per(hair.opacity),
        strand_ids=np.ascontiguousarray(hair.strand_ids[order]),
        segment_start=start,
        segment_curve=curve,
        segment_last=last,
    )


def _strand_ids(curves: Curves) -> np.ndarray | None:
    pv = curves.primvars.get("hairtool:childId")
    if pv is None or pv.interpolation != "uniform" or len(pv.values) != curves.num_curves:
        return None
    return np.asarray(pv.values, dtype=np.int64).reshape(-1)


def _primvar_rows(curves: Curves, name: str, width: int, default) -> tuple[np.ndarray, str]:
    """(rows, interpolation): (C, width) per strand, or (P, width) per control point."""
    pv = curves.primvars.get(name)
    if pv is not None and len(pv.values):
        values = np.asarray(pv.values, dtype=np.float32).reshape(len(pv.values), -1)
        if values.shape[1] >= width:
            values = values[:, :width]
            if pv.interpolation == "vertex" and len(values) == curves.num_points:
                return values, "vertex"
            if pv.interpolation == "uniform" and len(values) == curves.num_curves:
                return values, "uniform"
            if pv.interpolation == "constant":
                return np.repeat(values[:1], curves.num_curves, axis=0), "uniform"
    return np.tile(np.asarray(default, dtype=np.float32).reshape(1, width), (curves.num_curves, 1)), "uniform"


def _tessellate_part(curves: Curves, linear: bool, settings: PreviewSettings, default_width, geometry):
    colors, color_interp = _primvar_rows(curves, "displayColor", 3, settings.hair_color)
    opacity, opacity_interp = _primvar_rows(curves, "displayOpacity", 1, [settings.hair_opacity])
    widths = curves.widths if curves.widths is not None else np.full(curves.num_points, default_width)
    widths = np.nan_to_num(np.asarray(widths, dtype=np.float32), nan=0.0)
    points = np.asarray(curves.points, dtype=np.float32)
    if linear:
        tangents = geometry.polyline_tangents(points, curves.counts)
        out = {
            "points": points,
            "tangents": tangents,
            "counts": np.asarray(curves.counts, dtype=np.int64),
            "widths": widths,
        }
        vertex_color = colors if color_interp == "vertex" else None
        vertex_opacity = opacity[:, 0] if opacity_interp == "vertex" else None
    else:
        k = settings.samples_per_span
        tess = geometry.evaluate(curves, k, pin_ends=False, linear_as="linear")

        def along(values: np.ndarray) -> np.ndarray:
            """Evaluate per-control-point values (P, <=3) with the curves' basis."""
            packed = np.zeros((curves.num_points, 3), dtype=np.float64)
            packed[:, : values.shape[1]] = values
            sub = Curves(points=packed, counts=curves.counts, basis=curves.basis)
            return geometry.evaluate(sub, k, pin_ends=False, linear_as="linear", dtype=np.float64).points

        scalars = np.stack([widths, np.zeros_like(widths)], axis=1)
        if opacity_interp == "vertex":
            scalars[:, 1] = opacity[:, 0]
        evaluated = along(scalars)
        out = {
            "points": tess.points,
            "tangents": tess.tangents,
            "counts": tess.counts.astype(np.int64),
            "widths": np.maximum(evaluated[:, 0], 0.0).astype(np.float32),
        }
        vertex_color = along(colors).astype(np.float32) if color_interp == "vertex" else None
        vertex_opacity = evaluated[:, 1] if opacity_interp == "vertex" else None
    out["colors"] = vertex_color if vertex_color is not None else colors
    op = vertex_opacity if vertex_opacity is not None else opacity[:, 0]
    out["opacity"] = np.clip(np.nan_to_num(op, nan=1.0), 0.0, 1.0).astype(np.float32)
    return out


# ----------------------------------------------------------------------------------------------------
# views (the camera's and each light's)


@dataclass(frozen=True, eq=False)
class View:
    """A camera prepared for the kernels: sample-space projection and packed parameters."""

    camera: Camera
    width: int  # samples
    height: int  # samples
    clip: np.ndarray  # (4, 4) clip_from_world
    depth_row: np.ndarray  # (4,) row 2 of camera_from_world (depth = -row . p)
    params: np.ndarray  # (VIEW_FIELDS,) float64

    @property
    def persp(self) -> bool:
        return self.camera.projection == "perspective"

    def eye(self) -> np.ndarray:
        """(3,) the eye position (perspective) or the unit back axis (orthographic) for shading."""
        if self.persp:
            return self.camera.position
        return -self.camera.forward


def make_view(camera: Camera, width: int, height: int) -> View:
    """The view of ``camera`` conformed to a width x height sample grid."""
    cam = camera.conformed(width, height)
    clip = np.ascontiguousarray(cam.clip_from_world(), dtype=np.float64)
    depth_row = np.ascontiguousarray(cam.camera_from_world[2], dtype=np.float64)
    params = np.zeros(_raster.VIEW_FIELDS)
    params[_raster.V_WIDTH] = width
    params[_raster.V_HEIGHT] = height
    params[_raster.V_NEAR] = cam.near
    params[_raster.V_FAR] = cam.far
    params[_raster.V_PERSP] = 1.0 if cam.projection == "perspective" else 0.0
    params[_raster.V_WSCALE] = abs(cam.clip_from_camera()[0, 0]) * width / 2.0
    return View(cam, width, height, clip, depth_row, params)


def light_camera(light: Light, lo: np.ndarray, hi: np.ndarray) -> Camera:
    """The camera a light renders its shadow map with, fitted to the scene bounds lo..hi.

    Distant: orthographic along the light's direction, square, just covering the bounding sphere.
    Sphere: perspective from the light's centre toward the bounds' centre, its field of view just
    covering the bounding sphere (at most 150 degrees, where the light sits inside the bounds).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (hi < lo).any():
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    centre = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9)
    radius *= 1.01
    if light.kind == "distant":
        d = np.asarray(light.direction, dtype=np.float64)
        d /= max(np.linalg.norm(d), 1e-300)
        up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
        aperture = 2.0 * radius / APERTURE_UNIT
        return Camera(
            world_from_camera=look_at(centre - 2.0 * radius * d, centre, up),
            horizontal_aperture=aperture,
            vertical_aperture=aperture,
            near=0.5 * radius,
            far=3.5 * radius,
            projection="orthographic",
            path=light.path,
        )
    eye = np.asarray(light.position, dtype=np.float64)
    to_centre = centre - eye
    dist = float(np.linalg.norm(to_centre))
    if dist < 1e-9 * radius:
        to_centre, dist = np.array([0.0, -1.0, 0.0]), 1e-9 * radius
    half = math.asin(min(1.0, radius / dist)) if dist > radius else math.radians(75.0)
    half = min(half, math.radians(75.0))
    direction = to_centre / dist
    up = np.array([0.0, 1.0, 0.0]) if abs(direction[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    focal = 50.0
    aperture = 2.0 * focal * math.tan(half)
    near = max(dist - radius, 1e-4 * (dist + radius))
    return Camera(
        world_from_camera=look_at(eye, eye + direction, up),
        focal_length=focal,
        horizontal_aperture=aperture,
        vertical_aperture=aperture,
        near=near,
        far=dist + radius,
        projection="perspective",
        path=light.path,
    )


def texel_size(view: View) -> tuple[float, float]:
    """World size of one texel (pixel) of ``view`` at view depth d: ``t0 + t1 d`` (t0 orthographic,
    t1 perspective; the other is 0)."""
    cam = view.camera
    if cam.projection == "orthographic":
        return cam.horizontal_aperture * APERTURE_UNIT / view.width, 0.0
    return 0.0, cam.horizontal_aperture / cam.focal_length / view.width


#: The widened PCF radius of a rect light is at most this fraction of the shadow map's side.
RECT_MAX_PCF_FRACTION = 1.0 / 32.0


def pcf_radius(light: Light, view: View, settings: PreviewSettings, lo: np.ndarray, hi: np.ndarray) -> float:
    """PCF kernel radius (texels) of one light's shadow map.

    ``shadow_radius`` for every light; a rect light widens it by its half-diagonal measured in
    texels at the depth of the scene's centre (the penumbra radius behind an occluder halfway
    between the light and a receiver there), at most ``RECT_MAX_PCF_FRACTION`` of the map. A
    single tap is a plain shadow test (radius 0).
    """
    if settings.shadow_taps <= 1:
        return 0.0
    radius = float(settings.shadow_radius)
    if light.kind == "rect" and light.half_diagonal > 0:
        cam = view.camera
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre = 0.5 * (lo + hi) if (np.isfinite(lo).all() and np.isfinite(hi).all()) else np.zeros(3)
        depth = max(float(-(view.depth_row[:3] @ centre + view.depth_row[3])), cam.near)
        t0, t1 = texel_size(view)
        texel = t0 + t1 * depth
        extra = light.half_diagonal / max(texel, 1e-300)
        radius += min(extra, RECT_MAX_PCF_FRACTION * view.width)
    return radius


def shadow_params(
    view: View, settings: PreviewSettings, sigma_a: float, radius: float | None = None
) -> np.ndarray:
    """(PARAM_FIELDS,) float64 lookup parameters of one shadow map rendered with ``view``.

    ``radius`` (texels, default ``shadow_radius``) is the PCF radius; where it is wider than
    ``shadow_radius`` (a rect light, :func:`pcf_radius`) the depth bias grows by as many texels, so
    the wider disk does not shadow a receiver sloping up to 45 degrees in the light's view by itself.
    """
    params = np.zeros(_shadow.PARAM_FIELDS)
    base = settings.shadow_radius if settings.shadow_taps > 1 else 0.0
    radius = base if radius is None else float(radius)
    bias = settings.shadow_bias + max(radius - base, 0.0)
    t0, t1 = texel_size(view)
    params[_shadow.P_PERSP] = 0.0 if view.camera.projection == "orthographic" else 1.0
    params[_shadow.P_TEXEL0], params[_shadow.P_TEXEL1] = t0, t1
    params[_shadow.P_BIAS0], params[_shadow.P_BIAS1] = bias * t0, bias * t1
    params[_shadow.P_RADIUS] = radius
    params[_shadow.P_SIGMA] = sigma_a
    return params


# ----------------------------------------------------------------------------------------------------
# kernels' wrappers


def project_hair(hair: HairPrims, view: View, out: np.ndarray | None = None) -> np.ndarray:
    """(S, 4) float32 sample x, sample y, view depth, width in samples of every hair vertex."""
    if out is None or out.shape != (hair.num_vertices, 4):
        out = np.empty((hair.num_vertices, 4), dtype=np.float32)
    if hair.num_vertices:
        _raster.project_vertices_kernel(hair.points, hair.widths, view.clip, view.depth_row, view.params, out)
    return out


def _chunks(total: int) -> np.ndarray:
    nch = max(1, min(total, _CHUNKS_PER_THREAD * get_num_threads()))
    return np.linspace(0, total, nch + 1).round().astype(np.int64)


def _lists(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(tile offsets (NT+1,), cursor (NCH, NT)) from per-chunk counts (NCH, NT)."""
    totals = counts.sum(axis=0, dtype=np.int64)
    offsets = np.zeros(counts.shape[1] + 1, dtype=np.int64)
    np.cumsum(totals, out=offsets[1:])
    cursor = offsets[:-1][None, :] + (np.cumsum(counts, axis=0, dtype=np.int64) - counts)
    return offsets, np.ascontiguousarray(cursor)


#: Consecutive segments of one strand binned together (one tile-list entry per run, not per segment).
RUN_SEGMENTS = 8


def segment_runs(hair: HairPrims) -> np.ndarray:
    """(R, 3) int64 [first segment, its first vertex, segments]: each strand's segments in runs of
    ``RUN_SEGMENTS`` (the unit of binning: one tile-list entry per run)."""
    nseg = np.maximum(np.diff(hair.offsets) - 1, 0)
    runs = -(-nseg // RUN_SEGMENTS)
    strand = np.repeat(np.arange(len(nseg)), runs)
    run_offsets = np.zeros(len(nseg) + 1, dtype=np.int64)
    np.cumsum(runs, out=run_offsets[1:])
    seg_offsets = np.zeros(len(nseg) + 1, dtype=np.int64)
    np.cumsum(nseg, out=seg_offsets[1:])
    local = np.arange(int(run_offsets[-1]), dtype=np.int64) - run_offsets[strand]
    out = np.empty((len(strand), 3), dtype=np.int64)
    out[:, 0] = seg_offsets[strand] + local * RUN_SEGMENTS
    out[:, 1] = out[:, 0] + strand  # a strand's segment j starts at its vertex j
    out[:, 2] = np.minimum(RUN_SEGMENTS, seg_offsets[strand + 1] - out[:, 0])
    return out


def bin_boxes(box: np.ndarray, ntx: int, nty: int) -> tuple[np.ndarray, np.ndarray]:
    """(tile offsets (NT+1,) int64, item ids (E,) int32) from the items' tile boxes (N, 4) int32."""
    bounds = _chunks(len(box))
    counts = np.zeros((len(bounds) - 1, ntx * nty), dtype=np.int64)
    if len(box):
        _raster.bin_boxes_kernel(bounds, box, ntx, False, counts, counts, np.zeros(0, dtype=np.int32))
    offsets, cursor = _lists(counts)
    items = np.empty(int(offsets[-1]), dtype=np.int32)
    if len(items):
        _raster.bin_boxes_kernel(bounds, box, ntx, True, counts, cursor, items)
    return offsets, items


def bin_segments(hair: HairPrims, runs, screen: np.ndarray, view: View, tile_samples: int, analytic: bool):
    """(tile offsets (NT+1,) int64, run ids (E,) int32): the segment runs touching each tile."""
    ntx = -(-view.width // tile_samples)
    nty = -(-view.height // tile_samples)
    box = np.empty((len(runs), 4), dtype=np.int32)
    if len(runs):
        _raster.run_tiles_kernel(
            runs,
            screen,
            hair.points,
            hair.widths,
            view.clip,
            view.depth_row,
            view.params,
            analytic,
            tile_samples,
            ntx,
            nty,
            box,
        )
    return bin_boxes(box, ntx, nty)


def bin_triangles(tri_screen: np.ndarray, view: View, tile_samples: int):
    """(tile offsets (NT+1,) int64, triangle ids (E,) int32): the triangles touching each tile."""
    ntx = -(-view.width // tile_samples)
    nty = -(-view.height // tile_samples)
    box = np.empty((len(tri_screen), 4), dtype=np.int32)
    if len(tri_screen):
        _raster.triangle_tiles_kernel(tri_screen, view.params, tile_samples, ntx, nty, box)
    return bin_boxes(box, ntx, nty)


#: Alpha to coverage takes each tile's runs front to back (:func:`hairtool.kernels.raster_hair.front_to_back`):
#: the same image up to exact depth ties, about a fifth faster on a dense groom (tests turn it off).
FRONT_TO_BACK = True

#: Buckets of the front-to-back counting sort of each tile's runs (alpha to coverage).
DEPTH_BUCKETS = 1024


def nearest_depth(runs: np.ndarray, screen: np.ndarray) -> np.ndarray:
    """(R,) float32 view depth of each run's nearest vertex (its first, ..., up to the next run's first)."""
    if len(runs) == 0:
        return np.zeros(0, dtype=np.float32)
    return np.minimum.reduceat(screen[:, 2], runs[:, 1])


def tile_scratch(
    tile: int, n: int, k: int, kbuffer: bool, num_lights: int, most: int = 0, analytic: bool = False
) -> tuple[np.ndarray, ...]:
    """Per-thread scratch of :func:`hairtool.kernels.raster_hair.raster_tiles_kernel`, in its order
    (analytic coverage: the kept and nearest keys in "fragment alpha", the fixed-point sum of
    -log(1 - alpha) in "fragments kept")."""
    t = thread_rows()
    ns = (tile * n) ** 2
    nk = ns if kbuffer or analytic else 0
    kcap = k if kbuffer else 2 if analytic else 1  # analytic: the kept fragment and the nearest
    f32, i32 = np.float32, np.int32
    return (
        np.empty((t, ns), f32),  # mesh depth
        np.empty((t, ns), i32),  # mesh triangle
        np.empty((t, ns), f32),  # barycentric 1
        np.empty((t, ns), f32),  # barycentric 2
        np.empty((t, ns), f32),  # depth key to beat (mesh, or kept fragment)
        np.empty((t, ns * kcap), f32),  # fragment depth
        np.empty((t, nk * kcap), f32),  # fragment alpha
        np.empty((t, ns * kcap), i32),  # fragment segment
        np.empty((t, ns * kcap), f32),  # fragment parameter
        np.empty((t, nk), i32),  # fragments kept
        np.empty((t, nk, 3), f32),  # tail colour sum
        np.empty((t, nk), f32),  # tail alpha sum
        np.empty((t, nk), f32),  # tail transmittance
        np.ones((t, max(num_lights, 1))),  # visibility per light
        np.stack([np.arange(tile * n) // n, np.arange(tile * n) % n]).astype(np.int64),  # sample -> pixel
        np.empty((t, 2, _raster.COL_CHUNK)),  # thin ribbon's columns: depth key, parameter
        np.empty((t, 3, _raster.COL_CHUNK), np.int64),  # ... sample, minor index, kept columns
        np.empty((t, most), np.int32),  # a tile's runs, front to back
        np.empty((t, DEPTH_BUCKETS + 1), np.int64),  # ... the counting sort's buckets
    )


#: Tiles a thread takes at a time (dynamic scheduling: dense and empty tiles even out).
TILE_CHUNK = 2


def tile_order(num_tiles: int) -> np.ndarray:
    """The order tiles are handed out in: row-major, so neighbouring tiles (sharing segment data in
    cache) run close in time; the kernels run with ``numba.parallel_chunksize(TILE_CHUNK)``."""
    return np.arange(num_tiles, dtype=np.int64)


_mesh_attributes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def mesh_attributes(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(corners, unit normals, colors) (F, 3, 3) float32 of ``mesh``: what :func:`clip_triangles`
    returns for a view that cuts no triangle (the same bits), made once per mesh object and the same
    array objects every time (the GPU renderer uploads them once per mesh, for every view)."""
    got = _mesh_attributes.get(mesh)
    if got is None:
        normals = mesh.normals.astype(np.float64)
        length = np.linalg.norm(normals, axis=2, keepdims=True)
        normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
        got = _mesh_attributes[mesh] = (
            np.ascontiguousarray(mesh.corners, dtype=np.float32),
            np.ascontiguousarray(normals, dtype=np.float32),
            np.ascontiguousarray(mesh.colors, dtype=np.float32),
        )
    return got


def clip_triangles(mesh: Mesh, view: View) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triangles of ``mesh`` cut at the view's near plane and projected.

    Returns (tri_screen (F', 3, 3) float64 sample x, y, depth; corners, normals, colors (F', 3, 3)
    float32): a triangle with one corner behind the near plane becomes two, with two behind one,
    with three behind none; corner attributes are interpolated at the cuts. Where the view cuts no
    triangle (every corner in front of the near plane, the usual case) the corner attributes are
    :func:`mesh_attributes`' arrays (made once per mesh) and only the projection is computed.
    """
    corners = mesh.corners.astype(np.float64)
    near = view.params[_raster.V_NEAR]
    depth = -(corners @ view.depth_row[:3] + view.depth_row[3])
    inside = depth >= near
    if inside.all():  # nothing cut: the mesh's own attributes (the general path's bits)
        attrs = mesh_attributes(mesh)
        return _project_corners(corners, view, near), *attrs
    attrs = np.concatenate([corners, mesh.normals, mesh.colors], axis=2)  # (F, 3, 9)
    n_in = inside.sum(axis=1)
    keep = [attrs[n_in == 3]]
    for f in np.flatnonzero((n_in > 0) & (n_in < 3)):
        poly = []
        for i in range(3):
            j = (i + 1) % 3
            if inside[f, i]:
                poly.append(attrs[f, i])
            if inside[f, i] != inside[f, j]:
                s = (near - depth[f, i]) / (depth[f, j] - depth[f, i])
                poly.append(attrs[f, i] + s * (attrs[f, j] - attrs[f, i]))
        for k in range(1, len(poly) - 1):
            keep.append(np.stack([poly[0], poly[k], poly[k + 1]])[None])
    tris = np.concatenate(keep) if keep else np.zeros((0, 3, 9))
    normals = tris[:, :, 3:6]
    length = np.linalg.norm(normals, axis=2, keepdims=True)
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
    as32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return (
        _project_corners(tris[:, :, :3], view, near),
        as32(tris[:, :, :3]),
        as32(normals),
        as32(tris[:, :, 6:9]),
    )


def _project_corners(corners: np.ndarray, view: View, near: float) -> np.ndarray:
    """(F, 3, 3) float64 sample x, y and depth (at least ``near``) of corners (F, 3, 3) float64 in
    front of the near plane."""
    pts = corners.reshape(-1, 3)
    homo = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ view.clip.T
    w = np.where(homo[:, 3] > 0, homo[:, 3], 1e-300)
    screen = np.empty((len(pts), 3))
    screen[:, 0] = (homo[:, 0] / w + 1.0) * 0.5 * view.width
    screen[:, 1] = (1.0 - homo[:, 1] / w) * 0.5 * view.height
    screen[:, 2] = np.maximum(-(pts @ view.depth_row[:3] + view.depth_row[3]), near)
    return np.ascontiguousarray(screen.reshape(-1, 3, 3))


def pack_lights(lights: Sequence[Light], slots: dict[int, int], exposure: float) -> np.ndarray:
    """(L, LIGHT_FIELDS) float64 rows for the kernels (see :mod:`hairtool.kernels.shade`)."""
    out = np.zeros((len(lights), _shade.LIGHT_FIELDS))
    gain = 2.0**exposure
    for i, light in enumerate(lights):
        row = out[i]
        if light.kind == "distant":
            row[_shade.L_KIND] = _shade.DISTANT
            d = -np.asarray(light.direction, dtype=np.float64)
            row[_shade.L_X : _shade.L_Z + 1] = d / max(np.linalg.norm(d), 1e-300)
        elif light.kind == "dome":
            row[_shade.L_KIND] = _shade.DOME
        elif light.kind == "rect":
            row[_shade.L_KIND] = _shade.RECT
            row[_shade.L_X : _shade.L_Z + 1] = light.position
            n = np.asarray(light.direction, dtype=np.float64)
            row[_shade.L_NX : _shade.L_NZ + 1] = n / max(np.linalg.norm(n), 1e-300)
            row[_shade.L_RADIUS2] = light.area
        else:
            row[_shade.L_KIND] = _shade.SPHERE
            row[_shade.L_X : _shade.L_Z + 1] = light.position
            row[_shade.L_RADIUS2] = float(light.radius) ** 2
        row[_shade.L_R : _shade.L_B + 1] = np.asarray(light.color, dtype=np.float64) * light.intensity * gain
        row[_shade.L_SLOT] = slots.get(i, -1)
    return out


def pack_material(settings: PreviewSettings) -> np.ndarray:
    m = np.zeros(_shade.MATERIAL_FIELDS)
    m[_shade.M_DIFFUSE] = settings.diffuse
    m[_shade.M_AMBIENT] = settings.ambient
    m[_shade.M_P1] = settings.primary_exponent
    m[_shade.M_K1] = settings.primary_strength
    m[_shade.M_C1R : _shade.M_C1B + 1] = settings.primary_color
    m[_shade.M_P2] = settings.secondary_exponent
    m[_shade.M_K2] = settings.secondary_strength
    m[_shade.M_T2R : _shade.M_T2B + 1] = settings.secondary_tint
    m[_shade.M_SHIFT1] = math.radians(settings.primary_shift)
    m[_shade.M_SHIFT2] = math.radians(settings.secondary_shift)
    _shade.shift_rotations(m)
    return m


def shading_terms(tangents, to_light, to_eye, *, primary_shift=0.0, secondary_shift=0.0, p1=80.0, p2=20.0):
    """(N, 3) float64 Kajiya-Kay diffuse, primary and secondary terms of rows of unit T, L, V.

    Shifts in degrees (primary toward the tip, secondary toward the root). Inputs are used as given
    (not renormalized), so a test can feed slightly non-unit vectors.
    """
    t, lv, v = (
        np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1, 3))
        for a in (tangents, to_light, to_eye)
    )
    out = np.empty((len(t), 3))
    b1, b2 = math.radians(primary_shift), -math.radians(secondary_shift)
    _shade.terms_kernel(t, lv, v, b1, b2, float(p1), float(p2), out)
    return out


# ----------------------------------------------------------------------------------------------------
# the render


@dataclass(frozen=True, eq=False)
class Framebuffer:
    """The result of :func:`render`.

    Attributes:
        rgba: (H, W, 4) float32 linear RGB premultiplied by A; A is the coverage.
        depth: (H, W) float32 nearest view depth (scene units), +inf where nothing was drawn.
        plan: the plan that ran.
        timings: (pass name, seconds) in the order they ran.
        counts: numbers worth reporting (strands, segments, triangles, fragments binned...).
        camera: the camera used (conformed to the image).
        shadow_maps: {light index: (R, R) float32 nearest light-view depth}.
        aovs: {"depth": (H, W) float32 view depth (+inf empty), "shadow": (H, W) float32 visibility
            of the front-most sample from the first shadow-casting light (1 where empty or without
            one)}, the ones the plan asked for.
        png: (H, W, 3) uint8 the PNG's codes of :meth:`over` the settings' background
            (:func:`hairtool.image.png_codes`, sRGB), where the render was asked for them
            (``GpuRenderer.render(png=True)`` makes them on the GPU and reads back only them: rgba and
            depth are then None), else None.
    """

    rgba: np.ndarray | None
    depth: np.ndarray | None
    plan: Plan
    timings: list[tuple[str, float]] = field(default_factory=list)
    counts: dict = field(default_factory=dict)
    camera: Camera | None = None
    shadow_maps: dict = field(default_factory=dict)
    aovs: dict = field(default_factory=dict)
    png: np.ndarray | None = None

    def over(self, background) -> np.ndarray:
        """(H, W, 3) float32 colour composited over a constant linear ``background``."""
        bg = np.asarray(background, dtype=np.float32).reshape(1, 1, 3)
        return self.rgba[:, :, :3] + (1.0 - self.rgba[:, :, 3:4]) * bg


def render(
    scene: PreviewScene, settings: PreviewSettings | None = None, plan: Plan | None = None
) -> Framebuffer:
    """Render ``scene`` (pure: no files) with the passes of ``plan`` (default: :func:`plan_render`).

    The image is ``scene.resolution`` pixels; lights are used as given (the default key light is
    added by :func:`preview`, not here).
    """
    settings = (settings or PreviewSettings()).validated()
    plan = plan or plan_render(scene, settings)
    timer = _Timer()
    width, height = (int(v) for v in scene.resolution)
    n = plan.samples
    hair = scene.hair
    lights = list(scene.lights)
    lo, hi = scene.bounds()
    counts = {
        "strands": hair.num_strands,
        "vertices": hair.num_vertices,
        "segments": hair.num_segments,
        "triangles": scene.mesh.num_triangles,
        "lights": len(lights),
        "threads": get_num_threads(),
    }
    # shadow state: one slot per shadow-casting light (one dummy slot when there is none)
    unit_taps = _shadow.pcf_taps(settings.shadow_taps)
    slots = {light: slot for slot, light in enumerate(plan.shadow_lights)}
    num_slots = max(len(plan.shadow_lights), 1)
    smaps = np.full((num_slots, 1, 1), np.inf, dtype=np.float32)
    light_clip = np.zeros((num_slots, 4, 4))
    light_depth_row = np.zeros((num_slots, 4))
    light_params = np.zeros((num_slots, _shadow.PARAM_FIELDS))
    taps = np.zeros((num_slots, len(unit_taps), 2))
    vertex_vis = np.ones((hair.num_vertices if plan.shadow_eval == "vertex" else 0, num_slots), np.float32)
    shadow_maps = {}
    # shading state
    lights_packed = pack_lights(lights, slots, settings.exposure)
    material = pack_material(settings)
    bias = np.zeros(0, dtype=np.float32)
    noise = math.radians(settings.jitter_pixel) if plan.pixel_noise else 0.0
    vertex_rgb = np.zeros((0, 3), dtype=np.float32)
    color_per_vertex = hair.colors.shape[0] != hair.num_strands
    opacity_per_vertex = hair.opacity.shape[0] != hair.num_strands
    # geometry state (what the binning pass fills; empty when nothing is drawn)
    main_view = make_view(scene.camera, width * n, height * n)
    runs = segment_runs(hair)
    screen = np.zeros((hair.num_vertices, 4), dtype=np.float32)
    ntiles = (-(-width // settings.tile_size)) * (-(-height // settings.tile_size))
    hair_offsets = mesh_offsets = np.zeros(ntiles + 1, dtype=np.int64)
    hair_items = mesh_items = np.zeros(0, dtype=np.int32)
    tri_screen = np.zeros((0, 3, 3))
    tri_corners = tri_normals = tri_colors = np.zeros((0, 3, 3), dtype=np.float32)
    rgba = np.zeros((height, width, 4), dtype=np.float32)
    depth = np.full((height, width), np.inf, dtype=np.float32)
    aovs: dict[str, np.ndarray] = {}
    shadow_aov = np.ones((height, width) if "shadow" in plan.aovs else (0, 0), dtype=np.float32)

    for p in plan.passes:
        name = p.name
        with timer(name):
            if name == "project_hair":
                screen = project_hair(hair, main_view)
            elif name == "strand_jitter":
                bias = np.empty(hair.num_strands, dtype=np.float32)
                amount = math.radians(settings.jitter_strand)
                _shade.strand_bias_kernel(hair.strand_ids, settings.seed, amount, bias)
            elif name.startswith("shadow_map:"):
                i = int(name.split(":")[1])
                slot, res = slots[i], settings.shadow_resolution
                lview = make_view(light_camera(lights[i], lo, hi), res, res)
                if smaps.shape[1:] != (res, res):
                    smaps = np.full((num_slots, res, res), np.inf, dtype=np.float32)
                smaps[slot] = shadow_maps[i] = render_shadow_map(
                    hair, scene.mesh, lview, settings.tile_size, runs
                )
                light_clip[slot], light_depth_row[slot] = lview.clip, lview.depth_row
                radius = pcf_radius(lights[i], lview, settings, lo, hi)
                light_params[slot] = shadow_params(lview, settings, plan.absorption, radius)
                taps[slot] = unit_taps * light_params[slot, _shadow.P_RADIUS]
            elif name.startswith("shadow_vertices:"):
                slot = slots[int(name.split(":")[1])]
                shadow = (
                    smaps[slot],
                    light_clip[slot],
                    light_depth_row[slot],
                    light_params[slot],
                    taps[slot],
                )
                _shadow.vertex_visibility_kernel(hair.points, *shadow, slot, vertex_vis)
            elif name == "vertex_shading":
                vis = vertex_vis
                if plan.shadow_eval != "vertex":  # the tail's colours still take per-vertex shadows
                    vis = np.ones((hair.num_vertices, num_slots), dtype=np.float32)
                    for slot in range(len(plan.shadow_lights)):
                        shadow = (
                            smaps[slot],
                            light_clip[slot],
                            light_depth_row[slot],
                            light_params[slot],
                            taps[slot],
                        )
                        _shadow.vertex_visibility_kernel(hair.points, *shadow, slot, vis)
                vertex_rgb = np.empty((hair.num_vertices, 3), dtype=np.float32)
                scratch = np.ones((thread_rows(), max(len(lights), 1)))
                _shade.vertex_colors_kernel(
                    hair.points,
                    hair.tangents,
                    hair.offsets,
                    hair.colors,
                    color_per_vertex,
                    vis,
                    bias,
                    main_view.eye(),
                    main_view.persp,
                    lights_packed,
                    material,
                    scratch,
                    vertex_rgb,
                )
            elif name == "bin":
                ts = settings.tile_size * n
                hair_offsets, hair_items = bin_segments(hair, runs, screen, main_view, ts, True)
                tri_screen, tri_corners, tri_normals, tri_colors = clip_triangles(scene.mesh, main_view)
                mesh_offsets, mesh_items = bin_triangles(tri_screen, main_view, ts)
                counts["tile_run_entries"] = len(hair_items)
            elif name == "raster":
                kbuffer = plan.blending == "kbuffer"
                analytic = plan.blending == "analytic"
                mode = (
                    _raster.MODE_KBUFFER
                    if kbuffer
                    else _raster.MODE_ANALYTIC
                    if analytic
                    else _raster.MODE_ALPHA_TO_COVERAGE
                )
                run_near = np.zeros(0, dtype=np.float32)
                if not kbuffer and FRONT_TO_BACK:
                    run_near = nearest_depth(runs, screen)
                most = int(np.diff(hair_offsets).max()) if len(run_near) and len(hair_items) else 0
                scratch = tile_scratch(
                    settings.tile_size, n, settings.kbuffer_size, kbuffer, len(lights), most, analytic
                )
                with parallel_chunksize(TILE_CHUNK):
                    _raster.raster_tiles_kernel(
                        mode,
                        n,
                        settings.kbuffer_size,
                        settings.tile_size,
                        tile_order(ntiles),
                        # hair
                        runs,
                        hair.segment_start,
                        hair.segment_curve,
                        hair.segment_last,
                        screen,
                        hair.points,
                        hair.widths,
                        hair.tangents,
                        hair.colors,
                        color_per_vertex,
                        hair.opacity,
                        opacity_per_vertex,
                        hair.strand_ids,
                        main_view.clip,
                        main_view.depth_row,
                        main_view.params,
                        hair_offsets,
                        hair_items,
                        run_near,
                        # meshes
                        tri_screen,
                        tri_corners,
                        tri_normals,
                        tri_colors,
                        mesh_offsets,
                        mesh_items,
                        # shading
                        vertex_vis,
                        plan.shadow_eval == "pixel",
                        vertex_rgb,
                        bias,
                        noise,
                        settings.seed,
                        main_view.eye(),
                        lights_packed,
                        material,
                        smaps,
                        light_clip,
                        light_depth_row,
                        light_params,
                        taps,
                        *scratch,
                        rgba,
                        depth,
                        shadow_aov,
                    )
            elif name == "aov_depth":
                aovs["depth"] = depth.copy()  # view depth, +inf where nothing was drawn
            elif name == "aov_shadow":
                # written by the raster pass: the visibility the shading used at each pixel's front-most
                # sample, from the first shadow-casting light (1 where nothing was drawn or none casts)
                aovs["shadow"] = shadow_aov if len(shadow_aov) else np.ones((height, width), np.float32)
            else:  # a pass the plan knows and this function does not: a programming error
                raise AssertionError(f"unknown pass {name!r}")
    return Framebuffer(
        rgba=rgba,
        depth=depth,
        plan=plan,
        timings=timer.records,
        counts=counts,
        camera=main_view.camera,
        shadow_maps=shadow_maps,
        aovs=aovs,
    )


def interpolated_curves(baked, interpolator=None) -> Curves:
    """The final hair of a bake without final hair, interpolated in memory (one LOD level).

    ``baked`` is a :class:`hairtool.usd.scene_io.BakedHair`. The level's children are interpolated
    with :class:`hairtool.interpolate.Interpolator` from the guides at the rendered time (or the
    rest pose), exactly as ``hairtool bake`` / ``hairtool interpolate`` make them, and normalized
    as the reader would read them back (a pinned B-spline gets its end points repeated), with the
    same uniform primvars (``hairtool:childId``, ...). ``interpolator``: one made for this bake
    before (an animation's frames share it: its set-up is per bake, not per pose).
    """
    from hairtool.lod import blend_plan, level_primvars
    from hairtool.normalize import expansion_index

    bake, recipe = baked.bake, baked.bake.recipe
    level = blend_plan(bake, recipe, float(baked.level))  # (a whole level: that level's plan)
    if interpolator is None:
        interpolator = make_interpolator(baked)
    points, widths = interpolator(
        baked.guide_points,
        num_samples=level.points,
        children=level.children,
        width_multiplier=level.width_multiplier,
    )
    n, s = points.shape[:2]
    counts = np.full(n, s, np.int32)
    bspline = recipe.get("output", {}).get("curve_type", "bspline") == "bspline"
    code = Basis.BSPLINE if bspline else Basis.LINEAR
    index, new_counts = expansion_index(counts, "pinned" if bspline else "nonperiodic", code)
    return Curves(
        points=np.ascontiguousarray(points.reshape(-1, 3)[index], dtype=np.float32),
        counts=new_counts,
        basis=np.full(n, code, np.int8),
        widths=np.ascontiguousarray(widths.reshape(-1)[index], dtype=np.float32),
        group_names=(f"{baked.path} (interpolated lod{float(baked.level):g})",),
        primvars=level_primvars(bake, level.children),
    )


def make_interpolator(baked):
    """The :class:`hairtool.interpolate.Interpolator` of a :class:`~hairtool.usd.scene_io.BakedHair`."""
    from hairtool.interpolate import Interpolator

    return Interpolator(baked.bake, baked.rest_guides, baked.bake.recipe, baked.meters_per_unit)


def render_shadow_map(hair: HairPrims, mesh: Mesh, view: View, tile: int, runs=None) -> np.ndarray:
    """(R, R) float32 nearest light-view depth of hair and meshes seen from ``view`` (+inf: empty)."""
    runs = runs if runs is not None else segment_runs(hair)
    screen = project_hair(hair, view)
    hair_offsets, hair_items = bin_segments(hair, runs, screen, view, tile, False)
    tri_screen, _, _, _ = clip_triangles(mesh, view)
    mesh_offsets, mesh_items = bin_triangles(tri_screen, view, tile)
    out = np.full((view.height, view.width), np.inf, dtype=np.float32)
    ntiles = (-(-view.width // tile)) * (-(-view.height // tile))
    scratch = [np.empty((thread_rows(), tile * tile), dt) for dt in (np.float32, np.int32, np.float32)]
    with parallel_chunksize(TILE_CHUNK):
        _raster.shadow_depth_tiles_kernel(
            tile,
            tile_order(ntiles),
            runs,
            screen,
            hair.points,
            hair.widths,
            view.clip,
            view.depth_row,
            view.params,
            hair_offsets,
            hair_items,
            tri_screen,
            mesh_offsets,
            mesh_items,
            *scratch,
            out,
        )
    return out


# ----------------------------------------------------------------------------------------------------
# the command


def preview(
    scene_path: str | os.PathLike,
    output_path: str | os.PathLike,
    *,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    settings: PreviewSettings | Mapping[str, Any] | None = None,
    frame: float | None = None,
    layers: Sequence[SettingsLayer] = (),
    device: str = "auto",
) -> dict:
    """Render a USD scene to an image file; returns the JSON-able report (:func:`preview_image`)."""
    return preview_image(
        scene_path,
        output_path,
        camera=camera,
        hair=hair,
        resolution=resolution,
        settings=settings,
        frame=frame,
        layers=layers,
        keep_image=False,
        device=device,
    )[1]


def turntable_paths(output_path: str | os.PathLike, frames: int) -> list[Path]:
    """The files of a ``frames``-image turntable: ``IMAGE_0000.png``, ``IMAGE_0001.png``, ... beside
    ``IMAGE.png`` (the number before the suffix, 4 digits or more)."""
    out = Path(output_path)
    return [out.with_name(f"{out.stem}_{k:04d}{out.suffix}") for k in range(frames)]


#: Memory a render takes per sample (colour, depth keys, coverage, the k-buffer's share), measured:
#: 11.7 GB for 8192 x 8192 at 2 x 2 samples is 44 bytes a sample.
BYTES_PER_SAMPLE = 48


def _check_memory(resolution, samples: int, source: str | None) -> None:
    """Exit 2 before rendering where the image would not fit in the memory this machine has free
    (Linux ``MemAvailable``): the kernel would kill the process instead of raising MemoryError."""
    from hairtool.errors import UsageError

    w, h = (int(v) for v in resolution)
    need = w * h * samples * samples * BYTES_PER_SAMPLE
    try:
        with open("/proc/meminfo") as f:
            free = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):
        return  # not Linux: MemoryError is caught around the render instead
    if need > 0.9 * free:
        raise UsageError(
            f"resolution {w}x{h} (from {source or 'the default'}) at {samples}x{samples} samples needs "
            f"about {need / 2**30:.1f} GiB, and {free / 2**30:.1f} GiB is free here: give a smaller "
            "--resolution or --samples"
        )


def preview_image(
    scene_path: str | os.PathLike,
    output_path: str | os.PathLike | None = None,
    *,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    settings: PreviewSettings | Mapping[str, Any] | None = None,
    frame: float | None = None,
    layers: Sequence[SettingsLayer] = (),
    keep_image: bool = True,
    device: str = "auto",
) -> tuple[np.ndarray | None, dict]:
    """Render a USD scene; returns (image, report), writing a file only where ``output_path`` is given.

    Args:
        scene_path: a USD stage (a bake output, or any stage with curves and meshes).
        output_path: None (no file), ``.png`` (sRGB 8-bit RGB over ``settings.background``) or
            ``.exr`` (linear float RGBA, RGB premultiplied, A the coverage, then the channels of
            ``settings.aovs``: ``Z`` view depth (+inf where empty), ``shadow`` visibility; with
            ``settings.depth_output`` also ``<stem>_depth.exr``). AOVs with a PNG are a usage
            error. A turntable writes ``<stem>_0000<suffix>``, ... (:func:`turntable_paths`).
        camera: a Camera prim path (default: the UsdRender.Settings camera, else the only camera,
            else the automatic framing from the groom's front).
        hair: a prim path (default: the final hair ``.../hair/lod*`` where present, else every
            bake's hair interpolated in memory, else every BasisCurves prim as it is).
        resolution: (width, height), over everything; default: UsdRender.Settings, else the settings.
        settings: a complete :class:`PreviewSettings` (used as it is: the bake's recorded recipe is
            not read), or a mapping of some settings by name (over the recipe's ``[preview]`` and
            the defaults), or None (the recipe, then the defaults).
        frame: the USD time code to render (default: the default time, falling back to the
            earliest time sample); outside the stage's time samples a usage error.
        layers: more settings over ``settings`` (the CLI's flags and ``--set``, with the labels its
            errors name).
        keep_image: False returns None for the image (a turntable's frames are written and dropped).
        device: "cpu", "cuda" (the GPU renderer, :mod:`hairtool.preview.gpu`; a UsageError where
            numba-cuda or a GPU is missing) or "auto" (CUDA where usable, else the CPU);
            ``report["device"]`` says which ran and why.

    The image is (H, W, C) float32, or (N, H, W, C) for an N-image turntable: linear RGB premultiplied
    by A, A the coverage, then the AOV channels asked for (``report["channels"]``), as the EXR holds
    them, whatever the output format. Raises UsageError for a bad setting or frame, InputError for
    a bad stage.
    """
    from hairtool.errors import UsageError
    from hairtool.image import write_image
    from hairtool.usd.scene_io import read_scene

    base = settings if isinstance(settings, PreviewSettings) else None
    layers = list(layers)
    if settings is not None and base is None:
        layers.insert(0, SettingsLayer(dict(settings), source="settings"))
    if resolution is not None:
        layers.append(SettingsLayer({"resolution": resolution}, source="resolution"))
    early = PreviewSettings.from_layers(*layers, base=base)  # bad flags fail before the stage is read
    from hairtool.preview.gpu import choose_device, device_report, render_on

    ran, why = choose_device(device)  # --device cuda without a usable GPU: exit 2 before any work
    out = Path(output_path) if output_path is not None else None
    if out is not None:  # suffix, folder, writable: before any work (hairtool/paths.py)
        from hairtool.paths import check_writable

        check_writable(out, "-o", (".png", ".exr"), "a .png or .exr image")
    if out is not None and early.aovs and out.suffix.lower() != ".exr":
        raise UsageError(
            f"{out}: AOVs ({', '.join(early.aovs)}) are EXR channels; write an .exr image to get them"
        )
    timer = _Timer()
    with timer("read_scene"):
        scene, curves, info = read_scene(
            scene_path, camera=camera, hair=hair, settings=base, time=frame, layers=layers
        )
    settings = info["settings"]
    cameras = info.get("cameras")
    if info.get("baked"):
        with timer("interpolate"):
            curves = [*curves, *(interpolated_curves(b) for b in info["baked"])]
            if cameras:  # automatic framing: frame the interpolated hair, not its guides
                cameras = _framed(scene, curves, info["facing"], settings)
                scene = replace(scene, camera=cameras[0][1])
    with timer("tessellate"):
        scene = replace(
            scene,
            hair=hair_prims(
                curves,
                settings,
                meters_per_unit=scene.meters_per_unit,
                source=info.get("hair_prims", ()),
                lod=info.get("lod", -1),
            ),
        )
    shots = cameras if cameras and settings.turntable else [(None, scene.camera)]
    paths = turntable_paths(out, len(shots)) if out is not None and settings.turntable else [out] * len(shots)
    channels = ["R", "G", "B", "A"]
    images, written, frames, notes = [], [], [], list(scene.notes)
    render_seconds, first = 0.0, None
    metadata = {"Software": "hairtool preview"}
    if scene.time is not None:
        metadata["hairtool:frame"] = repr(float(scene.time))
    _check_memory(scene.resolution, settings.samples, info.get("settings_from", {}).get("resolution"))
    for (azimuth, cam), path in zip(shots, paths):
        shot = _with_defaults(replace(scene, camera=cam))
        try:
            with timer("plan"):
                plan = plan_render(shot, settings)
            start = time.perf_counter()
            fb, ran, fallback = render_on(ran, shot, settings, plan)
            if fallback:
                notes.append(fallback)
                why = fallback
            render_seconds += time.perf_counter() - start
            channels = ["R", "G", "B", "A"] + [AOV_CHANNELS[a] for a in plan.aovs]
            pixels = np.concatenate([fb.rgba, *(fb.aovs[a][:, :, None] for a in plan.aovs)], axis=2)
        except MemoryError:
            w, h = shot.resolution
            where = info.get("settings_from", {}).get("resolution", "the default")
            raise UsageError(
                f"resolution {w}x{h} (from {where}) at {settings.samples}x{settings.samples} samples: not enough "
                "memory to render it; give a smaller --resolution or --samples"
            ) from None
        if first is None:
            first = (shot, fb, plan)
            note = coverage_note(shot, fb, info, curves, settings)
            if note:
                notes.append(note)
        if keep_image:
            images.append(pixels)
        if path is not None:
            with timer("write"):
                meta = {**metadata, "hairtool:camera": shot.camera.path or "automatic"}
                if path.suffix.lower() == ".png":
                    write_image(path, fb.over(settings.background), metadata=meta, srgb=True)
                else:
                    write_image(path, pixels, metadata=meta, channel_names=channels)
                    if settings.depth_output:
                        depth_path = path.with_name(f"{path.stem}_depth.exr")
                        write_image(depth_path, fb.depth, metadata=meta)
                written.append(str(path))
                if path.suffix.lower() == ".exr" and settings.depth_output:
                    written.append(str(depth_path))
        if azimuth is not None:
            frames.append(
                {
                    "output": str(path) if path is not None else None,
                    "azimuth": azimuth,
                    "camera": cam.to_json(),
                }
            )
    shot, fb, plan = first
    passes = [{"name": name, "seconds": round(seconds, 6)} for name, seconds in fb.timings]
    detail = {p.name: p.detail for p in plan.passes}
    for entry in passes:
        entry.update(detail.get(entry["name"], {}))
    report = {
        "ok": True,
        "command": "preview",
        "scene": os.fspath(scene_path),
        "output": written,
        "resolution": list(shot.resolution),
        "frame": shot.time,
        "samples": plan.samples,
        "channels": ["R", "G", "B"] if out is not None and out.suffix.lower() == ".png" else channels,
        "camera": fb.camera.to_json() if fb.camera else None,
        "view": settings.view or ("front" if cameras else None),
        "facing": info["facing"].to_json() if info.get("facing") is not None else None,
        "settings": {
            "resolution": list(settings.resolution),
            "samples": settings.samples,
            "from": dict(info.get("settings_from", {})),
        },
        "lights": [light.to_json() for light in shot.lights],
        "hair": {
            "prims": list(info.get("hair_prims", ())),
            "interpolated": [b.path for b in info.get("baked", ())],
            "lod": info.get("lod", -1),
            **info.get("lod_info", {}),
        },
        "counts": fb.counts,
        "device": device_report(device, ran, why),
        "plan": plan.to_json(),
        "passes": passes,
        "timings": {
            **{name: round(seconds, 6) for name, seconds in timer.records},
            "render": round(render_seconds, 6),
        },
        "notes": list(dict.fromkeys([*notes, *shot.notes])),
    }
    if settings.turntable:
        report["turntable"] = frames
    image = None
    if keep_image:
        image = np.stack(images) if settings.turntable else images[0]
    return image, report


def _framed(
    scene: PreviewScene, curves: Sequence[Curves], facing, settings: PreviewSettings
) -> list[tuple[float, Camera]]:
    """The automatic cameras (:func:`~hairtool.preview.scene.view_cameras`) framing ``curves`` and the
    meshes, from the settings' view (and turntable).

    Each part's box is its control points' bounds padded by half its widest diameter, in float32,
    which is the ``extent`` ``hairtool bake`` writes: an interpolated bake is framed exactly as the
    same bake with its final hair.
    """
    from hairtool.kernels.reduce import finite_bounds
    from hairtool.preview.scene import view_cameras

    lo, hi = scene.mesh.bounds()
    for part in curves:
        if not part.num_points:
            continue
        c_lo, c_hi, _ = finite_bounds(np.ascontiguousarray(part.points))
        pad = 0.0 if part.widths is None or not len(part.widths) else float(np.max(part.widths)) * 0.5
        lo = np.minimum(lo, (c_lo - pad).astype(np.float32).astype(np.float64))
        hi = np.maximum(hi, (c_hi + pad).astype(np.float32).astype(np.float64))
    width, height = scene.resolution
    return view_cameras(
        lo, hi, scene.up_axis, width, height, facing.direction, settings.view, settings.turntable
    )


def _with_defaults(scene: PreviewScene) -> PreviewScene:
    """The scene with its documented defaults: the default key light where it has no light."""
    from hairtool.preview.scene import default_key_light

    if scene.lights:
        return scene
    return replace(
        scene, lights=(default_key_light(scene.camera),), notes=(*scene.notes, "no lights: default key light")
    )


# ----------------------------------------------------------------------------------------------------
# thin hair


#: Hair whose seen ribbons add up to less than this fraction of its screen box gets a note.
THIN_HAIR_FRACTION = 0.01
#: At most this many segments are measured (evenly strided) to estimate the covered area.
COVERAGE_SEGMENTS = 1 << 20


#: A segment counts as seen where its middle is within this fraction of the clipping range of the
#: nearest depth drawn at its pixel.
COVERAGE_DEPTH_TOLERANCE = 0.002


def hair_coverage(hair: HairPrims, camera: Camera, depth: np.ndarray) -> tuple[float, float]:
    """(seen ribbon area, box area) in pixels of ``hair`` in an image rendered by ``camera`` whose
    nearest depth per pixel is ``depth`` (H, W) (:attr:`Framebuffer.depth`).

    The seen area is the sum of screen length x width (the area the rasterizer covers) over the
    segments whose middle is the nearest thing drawn at its pixel (within
    ``COVERAGE_DEPTH_TOLERANCE`` of the clipping range): hair behind a mesh or behind other hair
    does not count. The box is the screen bounding box of the hair's vertices in front of the
    camera, clipped to the image. Segments are strided to ``COVERAGE_SEGMENTS`` (the sum scaled).
    """
    if not hair.num_segments:
        return 0.0, 0.0
    height, width = depth.shape
    view = make_view(camera, width, height)
    screen = project_hair(hair, view).astype(np.float64)
    near, far = view.camera.near, view.camera.far
    ok = np.isfinite(screen).all(axis=1) & (screen[:, 2] >= near) & (screen[:, 2] <= far)
    if not ok.any():
        return 0.0, 0.0
    xy = screen[ok, :2]
    x0, y0 = np.clip(xy.min(axis=0), 0, (width, height))
    x1, y1 = np.clip(xy.max(axis=0), 0, (width, height))
    box = float(max(x1 - x0, 0.0) * max(y1 - y0, 0.0))
    stride = max(1, -(-hair.num_segments // COVERAGE_SEGMENTS))
    a = hair.segment_start[::stride]
    a = a[ok[a] & ok[a + 1]]
    mid = 0.5 * (screen[a, :3] + screen[a + 1, :3])
    inside = (mid[:, 0] >= 0) & (mid[:, 0] < width) & (mid[:, 1] >= 0) & (mid[:, 1] < height)
    a, mid = a[inside], mid[inside]
    front = depth[mid[:, 1].astype(np.int64), mid[:, 0].astype(np.int64)]
    seen = mid[:, 2] <= front + COVERAGE_DEPTH_TOLERANCE * (far - near)
    a = a[seen]
    length = np.linalg.norm(screen[a + 1, :2] - screen[a, :2], axis=1)
    area = float(np.sum(length * 0.5 * (screen[a, 3] + screen[a + 1, 3]))) * stride
    return area, box


def coverage_note(
    scene: PreviewScene, fb: Framebuffer, info: dict, curves: Sequence[Curves], settings: PreviewSettings
) -> str | None:
    """A ``note:`` where the hair seen covers under ``THIN_HAIR_FRACTION`` of the pixels it spans (its
    screen box, :func:`hair_coverage`), suggesting what would widen it; None otherwise (or for a box
    under 16 pixels)."""
    area, box = hair_coverage(scene.hair, scene.camera, fb.depth)
    if box < 16.0 or area >= THIN_HAIR_FRACTION * box:
        return None
    fraction = area / box
    need = THIN_HAIR_FRACTION / max(fraction, 1e-9)
    text = (
        f"note: the hair covers about {100 * fraction:.2g} % of the {box:.0f} pixels it spans (under "
        f"{100 * THIN_HAIR_FRACTION:g} %), so it may hardly show: "
    )
    recorded = info.get("recipe")
    if recorded and (info.get("baked") or info.get("lod_info")):
        recipe = recorded[0]
        root = recipe.get("widths", {}).get("root")
        count = recipe.get("children", {}).get("count")
        widths = f"widths.root, now {root:g} mm; about {root * need:.2g} mm" if root else "widths.root"
        children = f"children.count, now {count}; about {count * need:.0f}" if count else "children.count"
        return text + (
            f"bake it with wider strands (the recipe's {widths} would cover {100 * THIN_HAIR_FRACTION:g} %) "
            f"or more of them ({children})"
        )
    if all(c.widths is not None for c in curves if c.num_curves):
        return (
            text
            + "its curves author their widths: widen them, or bake the curves with the recipe's widths.root"
        )
    w = settings.default_width or DEFAULT_WIDTH_METERS / scene.meters_per_unit
    return text + (
        f"its curves author no widths (drawn {w:g} scene units wide, 0.08 mm): widen them with "
        f"--set default_width={w * need:.2g}, or bake them (the recipe's widths.root and children.count)"
    )
