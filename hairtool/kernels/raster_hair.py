"""Tile rasterizer of hair ribbons and opaque triangles (numba), with its projection and binning.

Conventions (shared with :mod:`hairtool.kernels.shadow` and :mod:`hairtool.preview.render`):

- Everything here works in **sample units**: with n x n supersampling the image is W*n x H*n
  samples, sample (row, col) centred at (col + 0.5, row + 0.5); a pixel is the box of n x n samples.
- ``screen`` (S, 4) float32 per hair vertex: sample x, sample y, view depth, width in samples
  (``widths * width_scale / w_clip``).
- ``view`` (VIEW_FIELDS,) float64: width and height in samples, near, far, 1 for perspective,
  ``width_scale`` = |clip_from_camera[0, 0]| * W_samples / 2 (samples per scene unit at w_clip 1).
- ``clip`` (4, 4) float64 clip_from_world; ``depth_row`` (4,) the row of camera_from_world whose
  negation is the view depth (``depth = -(camera_from_world @ p).z``).

A segment is a **camera-facing ribbon** between its two vertices, as wide as its interpolated
width. Its coverage of a sample is analytic: with ``w`` the width in samples, the ribbon is
widened to ``w_eff = max(w, 1)`` and faded by ``min(w, 1)`` (a sub-sample strand keeps its
coverage as alpha), and the sample is a unit box across the ribbon, so the coverage is
``clamp(w_eff / 2 + 0.5 - d, 0, 1)`` at perpendicular distance d: its integral across the strand is
exactly w. Along the strand, a sample belongs to the segment its projection parameter t falls in,
``0 <= t < 1`` (``<= 1`` on a strand's last segment), so consecutive segments never count a sample
twice. Segments shorter than ``DEGENERATE_SAMPLES`` on screen (hair seen end-on) draw nothing.

Segments crossing the near plane are clipped there (the attribute parameter range [ta, tb] of
the visible piece is kept); segments wholly in front of near or behind far are dropped. Depth is
interpolated perspective-correctly (1/depth linear in screen space) and so is the attribute
parameter u in [0, 1] along the segment.

Parallel work is split by **tile**: segments and triangles are first binned to the screen tiles
they touch (a count pass and a fill pass over fixed chunks of segments, so every tile's list is in
ascending segment order), then each tile is rasterized, resolved and written by one thread.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hairtool.kernels.shade import (
    CALL,
    INLINE,
    L_SLOT,
    RANGE,
    _eye_vector,
    hash_u01,
    mix64,
    shade_hair,
    shade_mesh,
)
from hairtool.kernels.shadow import pcf_visibility, receiver_offset
from hairtool.kernels.threads import parallel_range

VIEW_FIELDS = 6
V_WIDTH, V_HEIGHT, V_NEAR, V_FAR, V_PERSP, V_WSCALE = range(VIEW_FIELDS)

#: A segment shorter than this on screen (samples) has no direction to build a ribbon along.
DEGENERATE_SAMPLES = 1e-6

#: Fragments with less alpha than this are dropped (below one 8-bit level after any blending).
MIN_ALPHA = 1.0 / 1024.0

#: Columns of a thin ribbon handled per vectorized batch (the rows of ``s_colf`` / ``s_coli``).
COL_CHUNK = 64

MODE_ALPHA_TO_COVERAGE = 0
MODE_KBUFFER = 1
MODE_ANALYTIC = 2

#: Analytic coverage: a sample whose hair transmittance falls below this is fully covered (alpha 1)
#: and takes no more fragments (the same rule on both devices keeps the GPU's image independent of the
#: order its threads add fragments in: past this, whichever fragments were added, the alpha is 1).
SATURATED = 1.0 / 256.0
#: The transmittance is exp(-sum of -log(1 - alpha)), the sum in int32 fixed point with this many
#: fractional bits (exact in any order, so the image does not depend on the tile size; each term is
#: capped at COVER_MAX_DEPTH, and no term is added past saturation: the sum stays below 2^31).
COVER_BITS = 24
COVER_SCALE = float(1 << COVER_BITS)
COVER_MAX_DEPTH = 64.0
SATURATED_FIXED = int(-math.log(SATURATED) * COVER_SCALE)

#: A helper typed once and inlined by LLVM into each caller (numba's own inlining, ``INLINE``, types
#: and lowers every inlined copy again: for a helper this size at three call sites, seconds).
FORCE = {"cache": True, "error_model": "numpy", "_nrt": False, "forceinline": True}


# ---------------------------------------------------------------------------------------- projection
@njit(**INLINE)
def project_point(clip, depth_row, view, x, y, z):
    """(sample x, sample y, view depth, 1 / w_clip) of a world point (w_clip > 0 assumed)."""
    cx = clip[0, 0] * x + clip[0, 1] * y + clip[0, 2] * z + clip[0, 3]
    cy = clip[1, 0] * x + clip[1, 1] * y + clip[1, 2] * z + clip[1, 3]
    cw = clip[3, 0] * x + clip[3, 1] * y + clip[3, 2] * z + clip[3, 3]
    depth = -(depth_row[0] * x + depth_row[1] * y + depth_row[2] * z + depth_row[3])
    inv = 1.0 / cw if cw > 0.0 else 0.0
    sx = (cx * inv + 1.0) * 0.5 * view[V_WIDTH]
    sy = (1.0 - cy * inv) * 0.5 * view[V_HEIGHT]
    return sx, sy, depth, inv


@njit(**RANGE)
def _project_vertices_kernel_part(start, stop, worker, points, widths, clip, depth_row, view, out):
    """Serial part of :func:`project_vertices_kernel`: its items (i) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    wscale = view[V_WSCALE]
    for i in range(start, stop):
        sx, sy, depth, inv = project_point(clip, depth_row, view, points[i, 0], points[i, 1], points[i, 2])
        out[i, 0] = sx
        out[i, 1] = sy
        out[i, 2] = depth
        out[i, 3] = widths[i] * wscale * inv


def project_vertices_kernel(points, widths, clip, depth_row, view, out):
    """Fill ``screen`` (S, 4) float32 from points (S, 3) and widths (S,) (vertices behind the
    camera get their depth only; segments touching them are clipped from world positions)."""
    parallel_range(
        _project_vertices_kernel_part, points.shape[0], points, widths, clip, depth_row, view, out, grain=4096
    )


@njit(**INLINE)
def segment_screen(a, screen, points, widths, clip, depth_row, view):
    """Screen-space ends of the segment from vertex a to a + 1, after near clipping.

    Returns (ok, x0, y0, z0, w0, x1, y1, z1, w1, ta, tb): ok 1.0 when something is visible (0.0
    otherwise), sample coordinates, view depths and widths (samples) of both ends, and the
    parameter range [ta, tb] of the visible piece. (One return statement: numba passes tuples
    returned from several through memory, ten times slower.)
    """
    b = a + 1
    za = float(screen[a, 2])
    zb = float(screen[b, 2])
    near = view[V_NEAR]
    far = view[V_FAR]
    x0, y0, w0 = float(screen[a, 0]), float(screen[a, 1]), float(screen[a, 3])
    x1, y1, w1 = float(screen[b, 0]), float(screen[b, 1]), float(screen[b, 3])
    ta = 0.0
    tb = 1.0
    ok = 1.0
    # wholly behind near or beyond far, zero width (screen width 0 iff world width 0), or NaN anywhere
    # (every comparison with NaN is false, so these are written to fail for it)
    if not ((za >= near or zb >= near) and (za <= far or zb <= far) and (w0 > 0.0 or w1 > 0.0)):
        ok = 0.0
    elif not (x0 == x0 and y0 == y0 and x1 == x1 and y1 == y1 and w0 == w0 and w1 == w1):
        ok = 0.0
    elif za < near or zb < near:
        # crossing the near plane: cut at depth == near in world space and project the cut point
        f = (near - za) / (zb - za)
        px = points[a, 0] + f * (points[b, 0] - points[a, 0])
        py = points[a, 1] + f * (points[b, 1] - points[a, 1])
        pz = points[a, 2] + f * (points[b, 2] - points[a, 2])
        sx, sy, depth, inv = project_point(clip, depth_row, view, px, py, pz)
        depth = max(depth, near)
        wc = (widths[a] + f * (widths[b] - widths[a])) * view[V_WSCALE] * inv
        if za < near:
            x0, y0, za, w0, ta = sx, sy, depth, wc, f
        else:
            x1, y1, zb, w1, tb = sx, sy, depth, wc, f
    return ok, x0, y0, za, w0, x1, y1, zb, w1, ta, tb


@njit(**INLINE)
def footprint_half_width(w0, w1, analytic):
    """Half-width (samples) of a ribbon's coverage band: w_eff / 2, plus the half-diagonal of a
    sample (sqrt(2) / 2, its farthest reach across any strand) for analytic coverage."""
    h = 0.5 * max(max(w0, 1.0), max(w1, 1.0))
    return h + 0.7072 if analytic else h


@njit(**INLINE)
def _trapezoid_cdf(x, p, q):
    """CDF at x of a*p + b*q for a, b uniform in [-1/2, 1/2] (p >= q >= 0, p^2 + q^2 = 1): the
    projection of a unit sample box on a unit normal (|nx|, |ny|) is this trapezoid."""
    a = 0.5 * (p - q)
    b = 0.5 * (p + q)
    if q < 1e-9:
        c = x / p + 0.5
    elif x <= -b:
        c = 0.0
    elif x <= -a:
        c = (x + b) * (x + b) / (2.0 * p * q)
    elif x <= a:
        c = 0.5 * q / p + (x + a) / p
    elif x < b:
        c = 1.0 - (b - x) * (b - x) / (2.0 * p * q)
    else:
        c = 1.0
    return min(1.0, max(0.0, c))


@njit(**INLINE)
def strip_coverage(d, width, nx, ny):
    """Exact area of a unit sample box whose centre is at signed distance d from the axis of an
    infinite strip of the given width with unit normal (nx, ny). Summed over the samples of a
    lattice it is exactly the strip's area, at any angle."""
    p = max(abs(nx), abs(ny))
    q = min(abs(nx), abs(ny))
    return _trapezoid_cdf(0.5 * width - d, p, q) - _trapezoid_cdf(-0.5 * width - d, p, q)


@njit(**INLINE)
def segment_frame(x0, y0, x1, y1):
    """(dx, dy, 1 / |d|^2, nx, ny): direction and unit normal of a screen segment (non-degenerate)."""
    dx = x1 - x0
    dy = y1 - y0
    len2 = dx * dx + dy * dy
    inv_len = 1.0 / math.sqrt(len2)
    return dx, dy, 1.0 / len2, -dy * inv_len, dx * inv_len


#: Margin (samples) added to every band so rounding never drops a covered sample; the exact
#: per-sample test decides.
BAND_MARGIN = 1e-3

#: Reach (in band half-widths) of a thin ribbon's candidate samples beyond its ends, for the columns
#: scanned: a candidate sample is up to half a sample (box) or one sample (tent) off the axis, which is up
#: to stretch <= sqrt(2) times that along a steep segment.
THIN_REACH_BOX = 0.75
THIN_REACH_TENT = 1.5


@njit(**INLINE)
def major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo, hi):
    """[first, last] major-axis indices of the samples a band of half-width h can cover."""
    if x_major:
        a, b, spread = x0, x1, h * abs(nx)
    else:
        a, b, spread = y0, y1, h * abs(ny)
    first = max(lo, int(math.ceil(min(a, b) - spread - 0.5 - BAND_MARGIN)))
    last = min(hi - 1, int(math.floor(max(a, b) + spread - 0.5 + BAND_MARGIN)))
    return first, last


@njit(**INLINE)
def band(x_major, x0, y0, nx, ny, h):
    """(v0, slope, half, u0): across the major axis the band of half-width h around a segment's
    axis spans [v0 + (pu - u0) slope - half, ... + half] at major-axis centre pu."""
    if x_major:
        return y0, -nx / ny, abs(h / ny), x0
    return x0, -ny / nx, abs(h / nx), y0


@njit(**INLINE)
def minor_range(iu, v0, slope, half, u0, lo, hi):
    """[first, last] minor-axis indices at major index iu whose centres lie in the band."""
    vc = v0 + (iu + 0.5 - u0) * slope
    first = max(lo, int(math.ceil(vc - half - 0.5 - BAND_MARGIN)))
    last = min(hi - 1, int(math.floor(vc + half - 0.5 + BAND_MARGIN)))
    return first, last


@njit(**INLINE)
def coverage(ix, iy, x0, y0, w0, w1, dx, dy, inv_len2, nx, ny, last, analytic):
    """(alpha_geometry, t) of sample (ix, iy) by one ribbon; alpha 0 where it does not cover.

    t = projection parameter (screen space), owned in [0, 1) ([0, 1] on a strand's last segment);
    d = distance to the axis; w = width at t; box (point sampling): 1 if d < max(w, 1) / 2; analytic:
    the area of the sample box inside the strip of width max(w, 1) (:func:`strip_coverage`); both
    times min(w, 1).
    """
    qx = ix + 0.5 - x0
    qy = iy + 0.5 - y0
    t = (qx * dx + qy * dy) * inv_len2
    alpha = 0.0
    if t >= 0.0 and (t < 1.0 or (t == 1.0 and last)):
        d = qx * nx + qy * ny
        w = w0 + t * (w1 - w0)
        if analytic:
            cov = strip_coverage(d, max(w, 1.0), nx, ny)
        else:
            cov = 1.0 if abs(d) < 0.5 * max(w, 1.0) else 0.0
        if cov > 0.0:
            alpha = min(w, 1.0) * cov
    return alpha, t


@njit(**INLINE)
def depth_at(t, z0, z1, iz0, iz1, persp):
    """View depth at screen parameter t: 1/depth is linear in screen space (iz = 1/z at the ends)."""
    if persp:
        return 1.0 / (iz0 + t * (iz1 - iz0))
    return z0 + t * (z1 - z0)


@njit(**INLINE)
def param_at(t, z, iz1, ta, tb, persp):
    """Attribute parameter u along the whole segment at screen parameter t, depth z (perspective-correct)."""
    tw = t * iz1 * z if persp else t
    return ta + tw * (tb - ta)


# ---------------------------------------------------------------------------------------- binning
@njit(**INLINE)
def segment_bounds(a, screen, points, widths, clip, depth_row, view, analytic):
    """(lo_x, lo_y, hi_x, hi_y): the box (samples) that the segment from vertex a can cover, or
    (inf, inf, -inf, -inf) when nothing of it is visible (the identity of the min/max that
    :func:`run_bounds` folds these with, on the CPU one segment after another, on the GPU as a
    warp reduction)."""
    ok, x0, y0, _z0, w0, x1, y1, _z1, w1, _ta, _tb = segment_screen(
        a, screen, points, widths, clip, depth_row, view
    )
    lo_x = np.inf
    lo_y = np.inf
    hi_x = -np.inf
    hi_y = -np.inf
    if ok != 0.0:
        h = footprint_half_width(w0, w1, analytic)
        lo_x = min(x0, x1) - h
        hi_x = max(x0, x1) + h
        lo_y = min(y0, y1) - h
        hi_y = max(y0, y1) + h
    return lo_x, lo_y, hi_x, hi_y


@njit(**INLINE)
def run_bounds(r, runs, screen, points, widths, clip, depth_row, view, analytic):
    """(ok, lo_x, lo_y, hi_x, hi_y): the box (samples) that run r's visible segments can cover (ok 1.0)."""
    lo_x = np.inf
    lo_y = np.inf
    hi_x = -np.inf
    hi_y = -np.inf
    for a in range(runs[r, 1], runs[r, 1] + runs[r, 2]):
        s_lo_x, s_lo_y, s_hi_x, s_hi_y = segment_bounds(
            a, screen, points, widths, clip, depth_row, view, analytic
        )
        lo_x = min(lo_x, s_lo_x)
        hi_x = max(hi_x, s_hi_x)
        lo_y = min(lo_y, s_lo_y)
        hi_y = max(hi_y, s_hi_y)
    return run_ok(lo_x, lo_y, hi_x, hi_y), lo_x, lo_y, hi_x, hi_y


@njit(**INLINE)
def run_ok(lo_x, lo_y, hi_x, hi_y):
    """1.0 when a run's folded box holds a visible segment (0.0 for none, and for NaN)."""
    return 1.0 if (lo_x <= hi_x and lo_y <= hi_y) else 0.0


@njit(**INLINE)
def tile_box(lo_x, lo_y, hi_x, hi_y, view, tile_samples, ntx, nty, box, i):
    """box[i] = (first tile x, first tile y, last tile x, last tile y) that the sample box touches,
    or first tile x = -1 when it lies off screen."""
    if hi_x < 0.0 or hi_y < 0.0 or lo_x >= view[V_WIDTH] or lo_y >= view[V_HEIGHT]:
        box[i, 0] = -1
        return
    box[i, 0] = max(0, int(math.floor(lo_x / tile_samples)))
    box[i, 1] = max(0, int(math.floor(lo_y / tile_samples)))
    box[i, 2] = min(ntx - 1, int(math.floor(hi_x / tile_samples)))
    box[i, 3] = min(nty - 1, int(math.floor(hi_y / tile_samples)))


@njit(**RANGE)
def _run_tiles_kernel_part(
    start,
    stop,
    worker,
    runs,
    screen,
    points,
    widths,
    clip,
    depth_row,
    view,
    analytic,
    tile_samples,
    ntx,
    nty,
    box,
):
    """Serial part of :func:`run_tiles_kernel`: its items (r) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for r in range(start, stop):
        ok, lo_x, lo_y, hi_x, hi_y = run_bounds(
            r, runs, screen, points, widths, clip, depth_row, view, analytic
        )
        if ok == 0.0:
            box[r, 0] = -1
        else:
            tile_box(lo_x, lo_y, hi_x, hi_y, view, tile_samples, ntx, nty, box, r)


def run_tiles_kernel(
    runs, screen, points, widths, clip, depth_row, view, analytic, tile_samples, ntx, nty, box
):
    """box (R, 4) int32: the tiles that each run's visible segments can cover (:func:`tile_box`)."""
    parallel_range(
        _run_tiles_kernel_part,
        runs.shape[0],
        runs,
        screen,
        points,
        widths,
        clip,
        depth_row,
        view,
        analytic,
        tile_samples,
        ntx,
        nty,
        box,
        grain=256,
    )


@njit(**RANGE)
def _triangle_tiles_kernel_part(start, stop, worker, tri_screen, view, tile_samples, ntx, nty, box):
    """Serial part of :func:`triangle_tiles_kernel`: its items (f) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for f in range(start, stop):
        lo_x = min(tri_screen[f, 0, 0], min(tri_screen[f, 1, 0], tri_screen[f, 2, 0]))
        hi_x = max(tri_screen[f, 0, 0], max(tri_screen[f, 1, 0], tri_screen[f, 2, 0]))
        lo_y = min(tri_screen[f, 0, 1], min(tri_screen[f, 1, 1], tri_screen[f, 2, 1]))
        hi_y = max(tri_screen[f, 0, 1], max(tri_screen[f, 1, 1], tri_screen[f, 2, 1]))
        if not (lo_x <= hi_x and lo_y <= hi_y):
            box[f, 0] = -1  # NaN corners
        else:
            tile_box(lo_x, lo_y, hi_x, hi_y, view, tile_samples, ntx, nty, box, f)


def triangle_tiles_kernel(tri_screen, view, tile_samples, ntx, nty, box):
    """box (F, 4) int32: the tiles that each projected triangle's (F, 3, 3) bounding box touches."""
    parallel_range(
        _triangle_tiles_kernel_part,
        tri_screen.shape[0],
        tri_screen,
        view,
        tile_samples,
        ntx,
        nty,
        box,
        grain=256,
    )


@njit(**RANGE)
def _bin_boxes_kernel_part(start, stop, worker, chunk_bounds, box, ntx, fill, counts, cursor, items):
    """Serial part of :func:`bin_boxes_kernel`: its items (ch) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for ch in range(start, stop):
        for i in range(chunk_bounds[ch], chunk_bounds[ch + 1]):
            if box[i, 0] < 0:
                continue
            for ty in range(box[i, 1], box[i, 3] + 1):
                for tx in range(box[i, 0], box[i, 2] + 1):
                    t = ty * ntx + tx
                    if fill:
                        items[cursor[ch, t]] = i
                        cursor[ch, t] += 1
                    else:
                        counts[ch, t] += 1


def bin_boxes_kernel(chunk_bounds, box, ntx, fill, counts, cursor, items):
    """Count (fill=False: counts[chunk, tile] += 1) or list (fill=True: items[cursor[chunk, tile]++] = i)
    the items (runs or triangles) whose tile box (:func:`tile_box`) holds each tile. Chunks are fixed
    ranges of items, so each tile's list is in ascending item order and no two threads write alike."""
    parallel_range(
        _bin_boxes_kernel_part, len(chunk_bounds) - 1, chunk_bounds, box, ntx, fill, counts, cursor, items
    )


# ---------------------------------------------------------------------------------------- triangles
@njit(**INLINE)
def edge_function(x0, y0, x1, y1, px, py):
    """(v1 - v0) x (p - v0) of the directed edge v0 -> v1, twice the signed area of (v0, v1, p):
    computed from the lexicographically smaller end, so the reversed edge gives exactly its
    negation (the rasterizer's watertightness on shared edges rests on it)."""
    if x0 > x1 or (x0 == x1 and y0 > y1):
        return -((x0 - x1) * (py - y1) - (y0 - y1) * (px - x1))
    return (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)


@njit(**INLINE)
def triangle_sample(ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, px, py, persp):
    """(inside, depth, b1, b2) of the sample centre (px, py) in a projected triangle (corners' sample
    x, y and view depth; inv_area = 1 / twice its signed area): inside 1.0 or 0.0, and there the
    depth and the perspective-correct barycentrics of corners 1 and 2.

    Barycentrics by edge functions, sign-normalized by the area. Each edge function is evaluated from
    its two ends in a canonical order (:func:`edge_function`), so the two triangles of a shared edge
    get exactly opposite values there: a sample centre on it is claimed by at least one (no cracks;
    the depth test keeps one). (One return statement, as :func:`segment_screen`.)
    """
    wa = edge_function(bx, by, cx, cy, px, py) * inv_area
    wb = edge_function(cx, cy, ax, ay, px, py) * inv_area
    wc = edge_function(ax, ay, bx, by, px, py) * inv_area
    inside = 0.0
    z = np.inf
    b1 = 0.0
    b2 = 0.0
    if not (wa < 0.0 or wb < 0.0 or wc < 0.0):
        inside = 1.0
        norm = wa + wb + wc  # 1 up to rounding
        wa /= norm
        wb /= norm
        wc /= norm
        if persp:
            ia = wa / az
            ib = wb / bz
            ic = wc / cz
            s = ia + ib + ic
            z = 1.0 / s
            b1 = ib / s
            b2 = ic / s
        else:
            z = wa * az + wb * bz + wc * cz
            b1 = wb
            b2 = wc
    return inside, z, b1, b2


@njit(**CALL)
def raster_triangles_in_tile(
    t0, t1, items, tri_screen, persp, sx0, sy0, sx1, sy1, stride, zbuf, tri_id, bary1, bary2
):
    """Nearest triangle per sample of the tile [sx0, sx1) x [sy0, sy1) (samples): depth, id and
    perspective-correct barycentrics of corners 1 and 2. Inclusive, watertight edges (a shared
    edge's samples are claimed by at least one of its triangles, by both when exactly on it; the
    depth test keeps one)."""
    for it in range(t0, t1):
        f = items[it]
        ax, ay, az = tri_screen[f, 0, 0], tri_screen[f, 0, 1], tri_screen[f, 0, 2]
        bx, by, bz = tri_screen[f, 1, 0], tri_screen[f, 1, 1], tri_screen[f, 1, 2]
        cx, cy, cz = tri_screen[f, 2, 0], tri_screen[f, 2, 1], tri_screen[f, 2, 2]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if not (area != 0.0 and area == area):
            continue
        inv_area = 1.0 / area
        lo_x = max(sx0, int(math.ceil(min(ax, min(bx, cx)) - 0.5)))
        hi_x = min(sx1 - 1, int(math.floor(max(ax, max(bx, cx)) - 0.5)))
        lo_y = max(sy0, int(math.ceil(min(ay, min(by, cy)) - 0.5)))
        hi_y = min(sy1 - 1, int(math.floor(max(ay, max(by, cy)) - 0.5)))
        for iy in range(lo_y, hi_y + 1):
            py = iy + 0.5
            for ix in range(lo_x, hi_x + 1):
                # inside (watertight shared edges), depth and barycentrics: triangle_sample
                inside, z, b1, b2 = triangle_sample(
                    ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, ix + 0.5, py, persp
                )
                if inside == 0.0:
                    continue
                s_idx = (iy - sy0) * stride + (ix - sx0)
                if z < zbuf[s_idx]:
                    zbuf[s_idx] = z
                    tri_id[s_idx] = f
                    bary1[s_idx] = b1
                    bary2[s_idx] = b2


@njit(**INLINE)
def farthest_depth(zbuf, ns):
    """The largest depth of zbuf[:ns] (+inf as soon as one sample is empty): any segment wholly
    behind it is hidden at every sample of the tile."""
    zmax = 0.0
    for s in range(ns):
        zmax = max(zmax, zbuf[s])
    return zmax


# ---------------------------------------------------------------------------------------- resolve helpers
@njit(**INLINE)
def _lerp_unit(ax, ay, az, bx, by, bz, u, fx, fy, fz):
    """normalize(a + u (b - a)), falling back to normalize(f), then +Y."""
    x = ax + u * (bx - ax)
    y = ay + u * (by - ay)
    z = az + u * (bz - az)
    n = math.sqrt(x * x + y * y + z * z)
    if not n > 1e-12:
        x, y, z = fx, fy, fz
        n = math.sqrt(x * x + y * y + z * z)
        if not n > 1e-12:
            x, y, z, n = 0.0, 1.0, 0.0, 1.0
    return x / n, y / n, z / n


@njit(**CALL)
def shade_hair_fragment(
    seg,
    u,
    six,
    siy,
    seg_start,
    seg_curve,
    points,
    tangents,
    colors,
    color_per_vertex,
    vertex_vis,
    per_pixel_shadow,
    bias,
    noise_amount,
    strand_ids,
    seed,
    eye,
    persp,
    lights,
    material,
    smaps,
    light_clip,
    light_depth_row,
    light_params,
    taps,
    vis,
):
    """Linear RGB of hair fragment (segment seg, parameter u) seen at sample (six, siy)."""
    a = seg_start[seg]
    b = a + 1
    c = seg_curve[seg]
    # position, smooth tangent, eye vector, base colour
    px = points[a, 0] + u * (points[b, 0] - points[a, 0])
    py = points[a, 1] + u * (points[b, 1] - points[a, 1])
    pz = points[a, 2] + u * (points[b, 2] - points[a, 2])
    tx, ty, tz = _lerp_unit(
        tangents[a, 0],
        tangents[a, 1],
        tangents[a, 2],
        tangents[b, 0],
        tangents[b, 1],
        tangents[b, 2],
        u,
        points[b, 0] - points[a, 0],
        points[b, 1] - points[a, 1],
        points[b, 2] - points[a, 2],
    )
    vx, vy, vz = _eye_vector(eye, persp, px, py, pz)
    if color_per_vertex:
        br = colors[a, 0] + u * (colors[b, 0] - colors[a, 0])
        bg = colors[a, 1] + u * (colors[b, 1] - colors[a, 1])
        bb = colors[a, 2] + u * (colors[b, 2] - colors[a, 2])
    else:
        br, bg, bb = colors[c, 0], colors[c, 1], colors[c, 2]
    # visibility per light: interpolated per-vertex PCF, or PCF here
    for k in range(lights.shape[0]):
        slot = int(lights[k, L_SLOT])
        if slot < 0:
            vis[k] = 1.0
        elif per_pixel_shadow:
            vis[k] = pcf_visibility(
                smaps[slot],
                light_clip[slot],
                light_depth_row[slot],
                light_params[slot],
                taps[slot],
                px,
                py,
                pz,
            )
        else:
            vis[k] = vertex_vis[a, slot] + u * (vertex_vis[b, slot] - vertex_vis[a, slot])
    # tangent jitter: per-strand bias plus per-sample noise
    jitter = bias[c] if len(bias) else 0.0
    if noise_amount > 0.0:
        jitter += noise_amount * (2.0 * hash_u01(strand_ids[c], six, siy, seed) - 1.0)
    return shade_hair(px, py, pz, tx, ty, tz, vx, vy, vz, br, bg, bb, vis, jitter, lights, material)


@njit(**CALL)
def shade_mesh_sample(
    f,
    b1,
    b2,
    tri_corners,
    tri_normals,
    tri_colors,
    eye,
    persp,
    lights,
    material,
    smaps,
    light_clip,
    light_depth_row,
    light_params,
    taps,
    vis,
):
    """Linear RGB of triangle f at perspective-correct barycentrics (1 - b1 - b2, b1, b2)."""
    b0 = 1.0 - b1 - b2
    px = b0 * tri_corners[f, 0, 0] + b1 * tri_corners[f, 1, 0] + b2 * tri_corners[f, 2, 0]
    py = b0 * tri_corners[f, 0, 1] + b1 * tri_corners[f, 1, 1] + b2 * tri_corners[f, 2, 1]
    pz = b0 * tri_corners[f, 0, 2] + b1 * tri_corners[f, 1, 2] + b2 * tri_corners[f, 2, 2]
    nx = b0 * tri_normals[f, 0, 0] + b1 * tri_normals[f, 1, 0] + b2 * tri_normals[f, 2, 0]
    ny = b0 * tri_normals[f, 0, 1] + b1 * tri_normals[f, 1, 1] + b2 * tri_normals[f, 2, 1]
    nz = b0 * tri_normals[f, 0, 2] + b1 * tri_normals[f, 1, 2] + b2 * tri_normals[f, 2, 2]
    n = math.sqrt(nx * nx + ny * ny + nz * nz)
    if n > 0.0:
        nx, ny, nz = nx / n, ny / n, nz / n
    br = b0 * tri_colors[f, 0, 0] + b1 * tri_colors[f, 1, 0] + b2 * tri_colors[f, 2, 0]
    bg = b0 * tri_colors[f, 0, 1] + b1 * tri_colors[f, 1, 1] + b2 * tri_colors[f, 2, 1]
    bb = b0 * tri_colors[f, 0, 2] + b1 * tri_colors[f, 1, 2] + b2 * tri_colors[f, 2, 2]
    vx, vy, vz = _eye_vector(eye, persp, px, py, pz)
    for k in range(lights.shape[0]):
        slot = int(lights[k, L_SLOT])
        if slot < 0:
            vis[k] = 1.0
        else:
            # looked up off the surface (normal-offset shadows: no self-shadowing at grazing light)
            qx, qy, qz = receiver_offset(light_depth_row[slot], light_params[slot], px, py, pz, nx, ny, nz)
            vis[k] = pcf_visibility(
                smaps[slot],
                light_clip[slot],
                light_depth_row[slot],
                light_params[slot],
                taps[slot],
                qx,
                qy,
                qz,
            )
    return shade_mesh(px, py, pz, nx, ny, nz, vx, vy, vz, br, bg, bb, vis, lights, material)


@njit(**INLINE)
def _tail_add(tail_rgb, tail_sum, tail_trans, s, vertex_rgb, a, u, alpha):
    """Accumulate one fragment (vertex colours at u along segment a..a+1) into the tail of sample s."""
    for ch in range(3):
        tail_rgb[s, ch] += alpha * (vertex_rgb[a, ch] + u * (vertex_rgb[a + 1, ch] - vertex_rgb[a, ch]))
    tail_sum[s] += alpha
    tail_trans[s] *= 1.0 - alpha


@njit(**INLINE)
def thin_param(ix, iy, x0, y0, dx, dy, inv_len2, last):
    """Projection parameter t of sample (ix, iy) on a segment when the segment owns it (0 <= t < 1, or
    t <= 1 on a strand's last segment), else -1."""
    t = ((ix + 0.5 - x0) * dx + (iy + 0.5 - y0) * dy) * inv_len2
    if t < 0.0 or t > 1.0 or (t == 1.0 and not last):
        t = -1.0
    return t


@njit(**INLINE)
def _coverage_passes(
    ix, iy, alpha, sx0, sy0, pix_x0, pix_y0, width, n, n2, rot_scale, hash_strand, lut_div, lut_mod
):
    """Alpha to coverage: does sample (ix, iy) keep a fragment of this alpha? The n*n samples of a
    pixel get thresholds j / n2 rotated by a per-(strand, pixel) offset, so about alpha * n2 of
    them pass (stratified)."""
    lx = ix - sx0
    ly = iy - sy0
    pixel = (pix_y0 + lut_div[ly]) * width + pix_x0 + lut_div[lx]
    hsh = mix64(hash_strand + np.uint64(pixel) * np.uint64(0xD1B54A32D192ED03))
    thr = (lut_mod[ly] * n + lut_mod[lx]) + float(hsh >> np.uint64(11)) * rot_scale
    if thr >= n2:
        thr -= n2
    return alpha * n2 > thr


@njit(**INLINE)
def depth_key(t, z0, z1, iz0, iz1, persp):
    """A key of the view depth at screen parameter t that grows toward the camera, without a
    division: 1/depth (linear in screen space) in perspective, -depth in orthographic views."""
    if persp:
        return iz0 + t * (iz1 - iz0)
    return -(z0 + t * (z1 - z0))


@njit(**INLINE)
def key_depth(key, persp):
    """The view depth of a :func:`depth_key` (+inf for the key of +inf)."""
    if persp:
        return 1.0 / key if key > 0.0 else np.inf
    return -key


@njit(**FORCE)
def _fragment(
    ix,
    iy,
    alpha,
    tt,
    k,
    a,
    geo,
    cfg,
    limits,
    hash_strand,
    persp,
    mode,
    opacity_per_vertex,
    front,
    frag_z,
    frag_a,
    frag_seg,
    frag_u,
    frag_n,
    tail_rgb,
    tail_sum,
    tail_trans,
    vertex_rgb,
    seg_start,
    lut_div,
    lut_mod,
):
    """Depth-test one hair fragment (segment k at screen parameter tt, geometric alpha) at sample
    (ix, iy) of the tile and keep it: alpha to coverage (nearest passing fragment), analytic coverage
    (the sample's transmittance times 1 - alpha; the nearest passing and the nearest fragment) or
    k-buffer.

    ``front`` holds per sample the :func:`depth_key` a fragment must beat: the nearest mesh's, and
    with alpha to coverage the kept fragment's once nearer; with analytic coverage the mesh's until
    the sample is saturated (:data:`SATURATED`), then the kept fragment's (``frag_a`` holds the keys
    of the kept fragment and of the nearest, slots 2s and 2s + 1). The depth test comes first, on the key
    (no division): in a dense groom most fragments lie behind one already kept and stop there,
    before their opacity, coverage hash and depth are computed.

    Packed (CPython passes more than 30 arguments as *args, which numba cannot inline):
    geo = (z0, z1, 1/z0, 1/z1, ta, tb, opacity a, opacity b) of the segment; cfg = (tile's first
    sample x, y, row stride, k, tile's first pixel x, y, image width, n); limits = (depth keys of
    near and far, n*n, hash -> [0, n*n) scale).
    """
    z0, z1, iz0, iz1, ta, tb, op_a, op_b = geo
    sx0, sy0, stride, kcap, pix_x0, pix_y0, width, n = cfg
    key_near, key_far, n2, rot_scale = limits
    if alpha <= 0.0:
        return
    s = (iy - sy0) * stride + (ix - sx0)
    key = depth_key(tt, z0, z1, iz0, iz1, persp)
    if key <= front[s] or key > key_near or key < key_far:
        return
    kbuffer = mode == MODE_KBUFFER
    if mode == MODE_ANALYTIC:
        if opacity_per_vertex:
            z = key_depth(key, persp)
            u = param_at(tt, z, iz1, ta, tb, persp)
            alpha *= op_a + u * (op_b - op_a)
        else:
            alpha *= op_a
        if alpha < MIN_ALPHA:
            return
        # every fragment in front of the mesh covers 1 - alpha of what is left: the sum of -log(1 - alpha)
        # in fixed point (exact in any order), until saturated
        if frag_n[s] < SATURATED_FIXED:
            depth = min(-math.log(max(1.0 - alpha, 1e-30)), COVER_MAX_DEPTH)
            frag_n[s] += np.int32(math.floor(depth * COVER_SCALE + 0.5))
        # the colour: slot 2s the nearest fragment passing its alpha-to-coverage threshold (fragment
        # i with probability alpha_i prod_{j nearer} (1 - alpha_j), the weight it has in the
        # converged sample), slot 2s + 1 the nearest of all (where none passed)
        for q in range(2 * s, 2 * s + 2):
            if key > frag_a[q] and (
                q & 1
                or _coverage_passes(
                    ix, iy, alpha, sx0, sy0, pix_x0, pix_y0, width, n, n2, rot_scale, hash_strand, lut_div,
                    lut_mod,
                )
            ):  # fmt: skip
                z = key_depth(key, persp)
                frag_a[q] = key
                frag_z[q] = z
                frag_seg[q] = k
                frag_u[q] = param_at(tt, z, iz1, ta, tb, persp)
        # saturated: only a fragment nearer than the kept one can still change the sample (as on the
        # GPU, which keeps taking keys past saturation: its image does not depend on thread order)
        if frag_n[s] >= SATURATED_FIXED and frag_a[2 * s] > front[s]:
            front[s] = frag_a[2 * s]
        return
    # alpha to coverage with one opacity per strand: the final alpha is known before the depth, so
    # the threshold (which rejects 1 - alpha of thin hair's fragments) goes before the depth's division
    early = not kbuffer and not opacity_per_vertex
    if early:
        alpha *= op_a
        if alpha < MIN_ALPHA or not _coverage_passes(
            ix, iy, alpha, sx0, sy0, pix_x0, pix_y0, width, n, n2, rot_scale, hash_strand, lut_div, lut_mod
        ):
            return
    z = key_depth(key, persp)
    u = param_at(tt, z, iz1, ta, tb, persp)
    if not early:
        if opacity_per_vertex:
            alpha *= op_a + u * (op_b - op_a)
        else:
            alpha *= op_a
        if alpha < MIN_ALPHA:
            return
    if not kbuffer:
        if early or _coverage_passes(
            ix, iy, alpha, sx0, sy0, pix_x0, pix_y0, width, n, n2, rot_scale, hash_strand, lut_div, lut_mod
        ):
            front[s] = key
            frag_z[s] = z
            frag_seg[s] = k
            frag_u[s] = u
        return
    base = s * kcap
    cnt = frag_n[s]
    if cnt == kcap and z >= frag_z[base + cnt - 1]:
        # behind the k nearest: into the tail
        _tail_add(tail_rgb, tail_sum, tail_trans, s, vertex_rgb, a, u, alpha)
        return
    if cnt == kcap:
        # evict the farthest of the k into the tail
        e = base + cnt - 1
        _tail_add(tail_rgb, tail_sum, tail_trans, s, vertex_rgb, seg_start[frag_seg[e]], frag_u[e], frag_a[e])
        cnt -= 1
    # insertion into the sorted list (stable: after equal depths)
    j = cnt
    while j > 0 and frag_z[base + j - 1] > z:
        frag_z[base + j] = frag_z[base + j - 1]
        frag_a[base + j] = frag_a[base + j - 1]
        frag_seg[base + j] = frag_seg[base + j - 1]
        frag_u[base + j] = frag_u[base + j - 1]
        j -= 1
    frag_z[base + j] = z
    frag_a[base + j] = alpha
    frag_seg[base + j] = k
    frag_u[base + j] = u
    frag_n[s] = cnt + 1


@njit(**INLINE)
def front_to_back(items, first, count, key, buckets, order):
    """order[:count] = items[first:first + count] sorted approximately by key, nearest first: a
    counting sort into len(buckets) - 1 buckets spanning the keys' range (stable within a bucket;
    NaN keys last). Any order gives the same alpha-to-coverage image (up to depth ties); this one
    makes most fragments fail the depth test before anything else is computed for them."""
    lo = np.inf
    hi = -np.inf
    for i in range(first, first + count):
        v = key[items[i]]
        if abs(v) < np.inf:
            lo = min(lo, v)
            hi = max(hi, v)
    nb = len(buckets) - 1
    scale = (nb - 1) / (hi - lo) if hi > lo else 0.0
    for b in range(nb + 1):
        buckets[b] = 0
    for i in range(first, first + count):
        buckets[_bucket(key[items[i]], lo, scale, nb) + 1] += 1
    for b in range(nb):
        buckets[b + 1] += buckets[b]
    for i in range(first, first + count):
        b = _bucket(key[items[i]], lo, scale, nb)
        order[buckets[b]] = items[i]
        buckets[b] += 1


@njit(**INLINE)
def _bucket(v, lo, scale, nb):
    """Bucket in [0, nb) of key v (non-finite keys last)."""
    if not abs(v) < np.inf:
        return nb - 1
    return min(nb - 1, max(0, int((v - lo) * scale)))


# ---------------------------------------------------------------------------------------- the tile kernel
@njit(**RANGE)
def _raster_tiles_kernel_part(
    start,
    stop,
    worker,
    mode,
    n,
    kmax,
    tile,
    tile_order,
    # hair
    runs,
    seg_start,
    seg_curve,
    seg_last,
    screen,
    points,
    widths,
    tangents,
    colors,
    color_per_vertex,
    opacity,
    opacity_per_vertex,
    strand_ids,
    clip,
    depth_row,
    view,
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
    per_pixel_shadow,
    vertex_rgb,
    bias,
    noise_amount,
    seed,
    eye,
    lights,
    material,
    smaps,
    light_clip,
    light_depth_row,
    light_params,
    taps,
    # per-thread scratch (see hairtool.preview.render.tile_scratch)
    s_mesh_z,
    s_mesh_f,
    s_mesh_b1,
    s_mesh_b2,
    s_front,
    s_frag_z,
    s_frag_a,
    s_frag_seg,
    s_frag_u,
    s_frag_n,
    s_tail_rgb,
    s_tail_sum,
    s_tail_trans,
    s_vis,
    s_lut,
    s_colf,
    s_coli,
    s_order,
    s_buckets,
    # output
    out_rgba,
    out_depth,
    out_shadow,
):
    """Serial part of :func:`raster_tiles_kernel`: its items (oi) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    height, width = out_depth.shape
    ts = tile * n
    ntx = (width + tile - 1) // tile
    n2 = n * n
    persp = view[V_PERSP] > 0.0
    near = view[V_NEAR]
    far = view[V_FAR]
    kbuffer = mode == MODE_KBUFFER
    analytic = mode == MODE_ANALYTIC
    kcap = kmax if kbuffer else 2 if analytic else 1
    thin_reach = THIN_REACH_TENT if kbuffer else THIN_REACH_BOX
    rot_scale = n2 / 9007199254740992.0  # 53-bit hash -> [0, n2)
    lut_div = s_lut[0]  # sample offset in a tile -> pixel offset, and sample index in its pixel
    lut_mod = s_lut[1]
    key_near = 1.0 / near if persp else -near
    key_far = 1.0 / far if persp else -far
    limits = (key_near, key_far, float(n2), rot_scale)
    # the light of shadow slot 0 (the shadow AOV's), -1 if none or not asked for
    k0 = -1
    if out_shadow.shape[0] > 0:
        for k in range(lights.shape[0]):
            if lights[k, L_SLOT] == 0.0:
                k0 = k
                break
    for oi in range(start, stop):
        t = tile_order[oi]
        tid = worker
        tx = t % ntx
        ty = t // ntx
        sx0 = tx * ts
        sy0 = ty * ts
        sx1 = min(sx0 + ts, width * n)
        sy1 = min(sy0 + ts, height * n)
        stride = sx1 - sx0
        ns = stride * (sy1 - sy0)
        vis = s_vis[tid]
        col_key = s_colf[tid, 0]
        col_t = s_colf[tid, 1]
        col_s = s_coli[tid, 0]
        col_v = s_coli[tid, 1]
        col_c = s_coli[tid, 2]
        pix_x0 = tx * tile
        pix_y0 = ty * tile
        cfg = (sx0, sy0, stride, kcap, pix_x0, pix_y0, width, n)
        # ---- clear this thread's tile buffers
        mesh_z = s_mesh_z[tid]
        mesh_f = s_mesh_f[tid]
        mesh_b1 = s_mesh_b1[tid]
        mesh_b2 = s_mesh_b2[tid]
        front = s_front[tid]
        frag_z = s_frag_z[tid]
        frag_a = s_frag_a[tid]
        frag_seg = s_frag_seg[tid]
        frag_u = s_frag_u[tid]
        frag_n = s_frag_n[tid]
        tail_rgb = s_tail_rgb[tid]
        tail_sum = s_tail_sum[tid]
        tail_trans = s_tail_trans[tid]
        for s in range(ns):
            mesh_z[s] = np.inf
            mesh_f[s] = -1
        for s in range(ns * kcap):
            frag_z[s] = np.inf
            frag_seg[s] = -1
        if kbuffer:
            for s in range(ns):
                frag_n[s] = 0
                tail_rgb[s, 0] = 0.0
                tail_rgb[s, 1] = 0.0
                tail_rgb[s, 2] = 0.0
                tail_sum[s] = 0.0
                tail_trans[s] = 1.0
        if analytic:
            for s in range(ns):
                frag_n[s] = 0
            for s in range(2 * ns):
                frag_a[s] = -np.inf
        # ---- opaque triangles: nearest per sample
        if mesh_offsets[t + 1] > mesh_offsets[t]:
            raster_triangles_in_tile(
                mesh_offsets[t],
                mesh_offsets[t + 1],
                mesh_items,
                tri_screen,
                persp,
                sx0,
                sy0,
                sx1,
                sy1,
                stride,
                mesh_z,
                mesh_f,
                mesh_b1,
                mesh_b2,
            )
        # where meshes cover the whole tile, hair behind their farthest depth is hidden everywhere
        occluder = farthest_depth(mesh_z, ns)
        # what a hair fragment must beat, as a depth_key: the mesh (the key of +inf is 0 or -inf)
        for s in range(ns):
            front[s] = 1.0 / mesh_z[s] if persp else -mesh_z[s]
        # ---- hair fragments
        first = hair_offsets[t]
        count = hair_offsets[t + 1] - first
        order = s_order[tid]
        sort = len(run_near) > 0 and count > 1
        if sort:
            front_to_back(hair_items, first, count, run_near, s_buckets[tid], order)
        for it in range(count):
            run = order[it] if sort else hair_items[first + it]
            for j in range(runs[run, 2]):
                k = runs[run, 0] + j
                a = runs[run, 1] + j
                ok, x0, y0, z0, w0, x1, y1, z1, w1, ta, tb = segment_screen(
                    a, screen, points, widths, clip, depth_row, view
                )
                if ok == 0.0 or min(z0, z1) > occluder:
                    continue
                h = footprint_half_width(w0, w1, True)
                if (
                    max(x0, x1) + h < sx0
                    or min(x0, x1) - h > sx1
                    or max(y0, y1) + h < sy0
                    or min(y0, y1) - h > sy1
                ):
                    continue
                if (x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0) < DEGENERATE_SAMPLES * DEGENERATE_SAMPLES:
                    continue
                dx, dy, inv_len2, nx, ny = segment_frame(x0, y0, x1, y1)
                iz0 = 1.0 / z0
                iz1 = 1.0 / z1
                c = seg_curve[k]
                last = seg_last[k] != 0
                op_a = opacity[a] if opacity_per_vertex else opacity[c]
                op_b = opacity[a + 1] if opacity_per_vertex else op_a
                hash_strand = np.uint64(strand_ids[c]) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(seed)
                geo = (z0, z1, iz0, iz1, ta, tb, op_a, op_b)
                x_major = abs(dx) >= abs(dy)
                if x_major:
                    lo_u, hi_u, lo_v, hi_v = sx0, sx1, sy0, sy1
                    uu0, vv0, du, dv = x0, y0, dx, dy
                else:
                    lo_u, hi_u, lo_v, hi_v = sy0, sy1, sx0, sx1
                    uu0, vv0, du, dv = y0, x0, dy, dx
                stretch = math.sqrt(dx * dx + dy * dy) / abs(du)  # ribbon height per unit width, in a column
                if max(w0, w1) * stretch <= 1.0:
                    # ---- thin ribbon: at most one sample high in every column it crosses. Samples are
                    # owned by the projection parameter, as in the wide path, so joints tile whatever
                    # the major axis of each segment
                    # the candidate samples lie up to a sample off the axis (tent), so up to
                    # stretch <= sqrt(2) columns beyond the ends along it: thin_reach covers that
                    first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, thin_reach, lo_u, hi_u)
                    slope = dv / du
                    if not kbuffer:
                        # alpha to coverage: one sample per column, in chunks of COL_CHUNK columns. A
                        # vectorized loop computes each column's sample, parameter and depth key, a
                        # branch-free one keeps the columns that beat the front, and only those go on
                        # to the coverage test (most fragments of a dense groom stop at the depth test)
                        for base in range(first_u, last_u + 1, COL_CHUNK):
                            m = min(COL_CHUNK, last_u + 1 - base)
                            for c in range(m):
                                iu = base + c
                                iv = int(math.floor(vv0 + (iu + 0.5 - uu0) * slope))
                                ix = iu if x_major else iv
                                iy = iv if x_major else iu
                                tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, last)
                                key = depth_key(tt, z0, z1, iz0, iz1, persp)
                                inside = (
                                    iv >= lo_v
                                    and iv < hi_v
                                    and tt >= 0.0
                                    and key <= key_near
                                    and key >= key_far
                                )
                                col_s[c] = (iy - sy0) * stride + (ix - sx0) if inside else -1
                                col_v[c] = iv
                                col_t[c] = tt
                                col_key[c] = key
                            nc = 0
                            for c in range(m):
                                col_c[nc] = c
                                sc = col_s[c]
                                nc += 1 if (sc >= 0 and col_key[c] > front[max(sc, 0)]) else 0
                            for j in range(nc):
                                c = col_c[j]
                                iu = base + c
                                iv = col_v[c]
                                tt = col_t[c]
                                ix, iy = (iu, iv) if x_major else (iv, iu)
                                _fragment(
                                    ix,
                                    iy,
                                    (w0 + tt * (w1 - w0)) * stretch,
                                    tt,
                                    k,
                                    a,
                                    geo,
                                    cfg,
                                    limits,
                                    hash_strand,
                                    persp,
                                    mode,
                                    opacity_per_vertex,
                                    front,
                                    frag_z,
                                    frag_a,
                                    frag_seg,
                                    frag_u,
                                    frag_n,
                                    tail_rgb,
                                    tail_sum,
                                    tail_trans,
                                    vertex_rgb,
                                    seg_start,
                                    lut_div,
                                    lut_mod,
                                )
                        continue
                    for iu in range(first_u, last_u + 1):
                        vc = vv0 + (iu + 0.5 - uu0) * slope
                        if kbuffer:
                            # tent across the two nearest rows (Wu): the unit box filter of a thin line
                            r0 = int(math.floor(vc - 0.5))
                            f = vc - 0.5 - r0
                            nrows = 2
                        else:
                            r0 = int(math.floor(vc))
                            f = 0.0
                            nrows = 1
                        for q in range(nrows):
                            iv = r0 + q
                            weight = 1.0 - f if q == 0 else f
                            if iv < lo_v or iv >= hi_v or weight <= 0.0:
                                continue
                            ix, iy = (iu, iv) if x_major else (iv, iu)
                            tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, last)
                            if tt < 0.0:
                                continue
                            _fragment(
                                ix,
                                iy,
                                (w0 + tt * (w1 - w0)) * stretch * weight,
                                tt,
                                k,
                                a,
                                geo,
                                cfg,
                                limits,
                                hash_strand,
                                persp,
                                mode,
                                opacity_per_vertex,
                                front,
                                frag_z,
                                frag_a,
                                frag_seg,
                                frag_u,
                                frag_n,
                                tail_rgb,
                                tail_sum,
                                tail_trans,
                                vertex_rgb,
                                seg_start,
                                lut_div,
                                lut_mod,
                            )
                    continue
                # ---- wide ribbon: the band across the major axis, every sample tested
                first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo_u, hi_u)
                v0, slope, half, u0 = band(x_major, x0, y0, nx, ny, h)
                for iu in range(first_u, last_u + 1):
                    first_v, last_v = minor_range(iu, v0, slope, half, u0, lo_v, hi_v)
                    for iv in range(first_v, last_v + 1):
                        ix, iy = (iu, iv) if x_major else (iv, iu)
                        alpha, tt = coverage(ix, iy, x0, y0, w0, w1, dx, dy, inv_len2, nx, ny, last, True)
                        if alpha <= 0.0:
                            continue
                        _fragment(
                            ix,
                            iy,
                            alpha,
                            tt,
                            k,
                            a,
                            geo,
                            cfg,
                            limits,
                            hash_strand,
                            persp,
                            mode,
                            opacity_per_vertex,
                            front,
                            frag_z,
                            frag_a,
                            frag_seg,
                            frag_u,
                            frag_n,
                            tail_rgb,
                            tail_sum,
                            tail_trans,
                            vertex_rgb,
                            seg_start,
                            lut_div,
                            lut_mod,
                        )
        # ---- resolve: shade, composite front to back, box filter the n x n samples of each pixel
        px0 = tx * tile
        py0 = ty * tile
        px1 = min(px0 + tile, width)
        py1 = min(py0 + tile, height)
        for py in range(py0, py1):
            for px in range(px0, px1):
                acc_r = 0.0
                acc_g = 0.0
                acc_b = 0.0
                acc_a = 0.0
                zmin = np.inf
                vis_front = 1.0  # shadow AOV: visibility at the front-most sample so far
                znear = np.inf  # analytic: the nearest hair of samples without a kept fragment
                vis_near = 1.0
                for sj in range(n):
                    for si in range(n):
                        six = px * n + si
                        siy = py * n + sj
                        s = (siy - sy0) * stride + (six - sx0)
                        cr = 0.0
                        cg = 0.0
                        cb = 0.0
                        trans = 1.0
                        if not kbuffer:
                            q = s
                            if analytic:  # the kept fragment, else the nearest
                                q = 2 * s if frag_seg[2 * s] >= 0 else 2 * s + 1
                            if frag_seg[q] >= 0:
                                cr, cg, cb = shade_hair_fragment(
                                    frag_seg[q],
                                    frag_u[q],
                                    six,
                                    siy,
                                    seg_start,
                                    seg_curve,
                                    points,
                                    tangents,
                                    colors,
                                    color_per_vertex,
                                    vertex_vis,
                                    per_pixel_shadow,
                                    bias,
                                    noise_amount,
                                    strand_ids,
                                    seed,
                                    eye,
                                    persp,
                                    lights,
                                    material,
                                    smaps,
                                    light_clip,
                                    light_depth_row,
                                    light_params,
                                    taps,
                                    vis,
                                )
                                trans = 0.0
                                if analytic:  # that colour over the sample's coverage
                                    depth = frag_n[s]
                                    trans = math.exp(-depth / COVER_SCALE) if depth < SATURATED_FIXED else 0.0
                                    cover = 1.0 - trans
                                    cr *= cover
                                    cg *= cover
                                    cb *= cover
                                # the depth AOV: the kept fragment's, as alpha to coverage's (analytic:
                                # the nearest's only for a pixel that has no kept fragment nor mesh)
                                if q == s or q == 2 * s:
                                    if k0 >= 0 and frag_z[q] < zmin:
                                        vis_front = vis[k0]
                                    zmin = min(zmin, frag_z[q])
                                elif frag_z[q] < znear:
                                    znear = frag_z[q]
                                    if k0 >= 0:
                                        vis_near = vis[k0]
                        else:
                            base = s * kcap
                            cnt = frag_n[s]
                            for q in range(cnt):
                                fa = frag_a[base + q]
                                hr, hg, hb = shade_hair_fragment(
                                    frag_seg[base + q],
                                    frag_u[base + q],
                                    six,
                                    siy,
                                    seg_start,
                                    seg_curve,
                                    points,
                                    tangents,
                                    colors,
                                    color_per_vertex,
                                    vertex_vis,
                                    per_pixel_shadow,
                                    bias,
                                    noise_amount,
                                    strand_ids,
                                    seed,
                                    eye,
                                    persp,
                                    lights,
                                    material,
                                    smaps,
                                    light_clip,
                                    light_depth_row,
                                    light_params,
                                    taps,
                                    vis,
                                )
                                cr += trans * fa * hr
                                cg += trans * fa * hg
                                cb += trans * fa * hb
                                trans *= 1.0 - fa
                                if k0 >= 0 and q == 0 and frag_z[base] < zmin:
                                    vis_front = vis[k0]
                            if cnt > 0:
                                zmin = min(zmin, frag_z[base])
                            if tail_sum[s] > 0.0:
                                tail_alpha = 1.0 - tail_trans[s]
                                scale = trans * tail_alpha / tail_sum[s]
                                cr += scale * tail_rgb[s, 0]
                                cg += scale * tail_rgb[s, 1]
                                cb += scale * tail_rgb[s, 2]
                                trans *= 1.0 - tail_alpha
                        if trans > 0.0 and mesh_f[s] >= 0:
                            mr, mg, mb = shade_mesh_sample(
                                mesh_f[s],
                                mesh_b1[s],
                                mesh_b2[s],
                                tri_corners,
                                tri_normals,
                                tri_colors,
                                eye,
                                persp,
                                lights,
                                material,
                                smaps,
                                light_clip,
                                light_depth_row,
                                light_params,
                                taps,
                                vis,
                            )
                            cr += trans * mr
                            cg += trans * mg
                            cb += trans * mb
                            trans = 0.0
                            if k0 >= 0 and mesh_z[s] < zmin:
                                vis_front = vis[k0]
                            zmin = min(zmin, mesh_z[s])
                        acc_r += cr
                        acc_g += cg
                        acc_b += cb
                        acc_a += 1.0 - trans
                if zmin == np.inf and znear < np.inf:
                    zmin = znear
                    vis_front = vis_near
                inv = 1.0 / n2
                out_rgba[py, px, 0] = acc_r * inv
                out_rgba[py, px, 1] = acc_g * inv
                out_rgba[py, px, 2] = acc_b * inv
                out_rgba[py, px, 3] = acc_a * inv
                out_depth[py, px] = zmin
                if k0 >= 0:
                    out_shadow[py, px] = vis_front


def raster_tiles_kernel(
    mode,
    n,
    kmax,
    tile,
    tile_order,
    # hair
    runs,
    seg_start,
    seg_curve,
    seg_last,
    screen,
    points,
    widths,
    tangents,
    colors,
    color_per_vertex,
    opacity,
    opacity_per_vertex,
    strand_ids,
    clip,
    depth_row,
    view,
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
    per_pixel_shadow,
    vertex_rgb,
    bias,
    noise_amount,
    seed,
    eye,
    lights,
    material,
    smaps,
    light_clip,
    light_depth_row,
    light_params,
    taps,
    # per-thread scratch (see hairtool.preview.render.tile_scratch)
    s_mesh_z,
    s_mesh_f,
    s_mesh_b1,
    s_mesh_b2,
    s_front,
    s_frag_z,
    s_frag_a,
    s_frag_seg,
    s_frag_u,
    s_frag_n,
    s_tail_rgb,
    s_tail_sum,
    s_tail_trans,
    s_vis,
    s_lut,
    s_colf,
    s_coli,
    s_order,
    s_buckets,
    # output
    out_rgba,
    out_depth,
    out_shadow,
):
    """Rasterize, composite and box-filter every tile into out_rgba (H, W, 4) float32 (linear RGB
    premultiplied by A, A the coverage) and out_depth (H, W) float32 (nearest view depth, inf);
    out_shadow (H, W) float32, or (0, 0) when not asked for: the visibility from the light of shadow
    slot 0 that the shading used at the pixel's front-most sample (1 where nothing was drawn).

    Coverage: a ribbon at most one sample high in every column it crosses is "thin": each column gets
    its exact covered area (width x column height), on the sample holding the axis (alpha to
    coverage) or split between the two nearest by a tent (k-buffer, Wu's lines). Wider ribbons give
    every sample the exact area of its box inside the strip (:func:`strip_coverage`).

    mode MODE_ALPHA_TO_COVERAGE: one hair fragment per sample, the nearest whose alpha beats a
    stratified per-(strand, pixel) threshold (no sorting of fragments; when ``run_near`` (R,) gives
    each run's nearest depth, a tile takes its runs front to back, :func:`front_to_back`, so that
    most fragments fail the depth test first; empty: list order). MODE_KBUFFER: the kmax nearest fragments
    per sample in depth order, blended front to back, and every other fragment accumulated into an
    order-independent tail (alpha-weighted mean of per-vertex colours; its total transmittance is
    exact) composited behind them. MODE_ANALYTIC (opaque hair): every fragment in front of the mesh
    multiplies the sample's transmittance by 1 - alpha (the product does not depend on the order, so
    the coverage of the union of strands is exact, 1 - prod(1 - alpha_i), for strands that cross at
    random), and the alpha-to-coverage choice (else the nearest fragment) gives the sample its colour
    over that coverage; a sample whose transmittance falls below :data:`SATURATED` is fully covered and
    then takes only fragments nearer than its kept one.
    """
    parallel_range(
        _raster_tiles_kernel_part,
        len(tile_order),
        mode,
        n,
        kmax,
        tile,
        tile_order,
        runs,
        seg_start,
        seg_curve,
        seg_last,
        screen,
        points,
        widths,
        tangents,
        colors,
        color_per_vertex,
        opacity,
        opacity_per_vertex,
        strand_ids,
        clip,
        depth_row,
        view,
        hair_offsets,
        hair_items,
        run_near,
        tri_screen,
        tri_corners,
        tri_normals,
        tri_colors,
        mesh_offsets,
        mesh_items,
        vertex_vis,
        per_pixel_shadow,
        vertex_rgb,
        bias,
        noise_amount,
        seed,
        eye,
        lights,
        material,
        smaps,
        light_clip,
        light_depth_row,
        light_params,
        taps,
        s_mesh_z,
        s_mesh_f,
        s_mesh_b1,
        s_mesh_b2,
        s_front,
        s_frag_z,
        s_frag_a,
        s_frag_seg,
        s_frag_u,
        s_frag_n,
        s_tail_rgb,
        s_tail_sum,
        s_tail_trans,
        s_vis,
        s_lut,
        s_colf,
        s_coli,
        s_order,
        s_buckets,
        out_rgba,
        out_depth,
        out_shadow,
    )


# ---------------------------------------------------------------------------------------- shadow maps
@njit(**RANGE)
def _shadow_depth_tiles_kernel_part(
    start,
    stop,
    worker,
    tile,
    tile_order,
    runs,
    screen,
    points,
    widths,
    clip,
    depth_row,
    view,
    hair_offsets,
    hair_items,
    tri_screen,
    mesh_offsets,
    mesh_items,
    s_zbuf,
    s_tri,
    s_bary,
    out,
):
    """Serial part of :func:`shadow_depth_tiles_kernel`: its items (oi) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    height, width = out.shape
    ntx = (width + tile - 1) // tile
    persp = view[V_PERSP] > 0.0
    for oi in range(start, stop):
        t = tile_order[oi]
        tid = worker
        tx = t % ntx
        ty = t // ntx
        sx0 = tx * tile
        sy0 = ty * tile
        sx1 = min(sx0 + tile, width)
        sy1 = min(sy0 + tile, height)
        stride = sx1 - sx0
        ns = stride * (sy1 - sy0)
        zbuf = s_zbuf[tid]
        for s in range(ns):
            zbuf[s] = np.inf
        if mesh_offsets[t + 1] > mesh_offsets[t]:
            raster_triangles_in_tile(
                mesh_offsets[t],
                mesh_offsets[t + 1],
                mesh_items,
                tri_screen,
                persp,
                sx0,
                sy0,
                sx1,
                sy1,
                stride,
                zbuf,
                s_tri[tid],
                s_bary[tid],
                s_bary[tid],
            )
        occluder = farthest_depth(zbuf, ns)  # hair behind a mesh covering the tile cannot lower it
        col_s = s_tri[tid]
        col_z = s_bary[tid]
        for it in range(hair_offsets[t], hair_offsets[t + 1]):
            run = hair_items[it]
            for j in range(runs[run, 2]):
                a = runs[run, 1] + j
                ok, x0, y0, z0, w0, x1, y1, z1, w1, _ta, _tb = segment_screen(
                    a, screen, points, widths, clip, depth_row, view
                )
                if ok == 0.0 or min(z0, z1) > occluder:
                    continue
                h = footprint_half_width(w0, w1, False)
                if (
                    max(x0, x1) + h < sx0
                    or min(x0, x1) - h > sx1
                    or max(y0, y1) + h < sy0
                    or min(y0, y1) - h > sy1
                ):
                    continue
                if (x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0) < DEGENERATE_SAMPLES * DEGENERATE_SAMPLES:
                    continue
                dx, dy, inv_len2, nx, ny = segment_frame(x0, y0, x1, y1)
                iz0 = 1.0 / z0
                iz1 = 1.0 / z1
                x_major = abs(dx) >= abs(dy)
                if x_major:
                    lo_u, hi_u, lo_v, hi_v = sx0, sx1, sy0, sy1
                    uu0, vv0, du, dv = x0, y0, dx, dy
                else:
                    lo_u, hi_u, lo_v, hi_v = sy0, sy1, sx0, sx1
                    uu0, vv0, du, dv = y0, x0, dy, dx
                if max(w0, w1) <= 1.0:
                    # at most a texel wide: a one-texel line, the texel holding the axis in every column.
                    # A vectorized loop finds each column's texel and depth (the triangles' scratch,
                    # free by now, holds them), then a branch-free one keeps the nearer depths
                    first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, THIN_REACH_BOX, lo_u, hi_u)
                    slope = dv / du
                    m = last_u + 1 - first_u
                    for c in range(m):
                        iu = first_u + c
                        iv = int(math.floor(vv0 + (iu + 0.5 - uu0) * slope))
                        ix = iu if x_major else iv
                        iy = iv if x_major else iu
                        tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, True)
                        inside = iv >= lo_v and iv < hi_v and tt >= 0.0
                        col_s[c] = (iy - sy0) * stride + (ix - sx0) if inside else -1
                        col_z[c] = depth_at(tt, z0, z1, iz0, iz1, persp)
                    for c in range(m):
                        sc = col_s[c]
                        if sc >= 0:
                            zbuf[sc] = min(zbuf[sc], col_z[c])
                    continue
                first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo_u, hi_u)
                v0, slope, half, u0 = band(x_major, x0, y0, nx, ny, h)
                for iu in range(first_u, last_u + 1):
                    first_v, last_v = minor_range(iu, v0, slope, half, u0, lo_v, hi_v)
                    for iv in range(first_v, last_v + 1):
                        ix, iy = (iu, iv) if x_major else (iv, iu)
                        alpha, tt = coverage(ix, iy, x0, y0, w0, w1, dx, dy, inv_len2, nx, ny, True, False)
                        if alpha <= 0.0:
                            continue
                        z = depth_at(tt, z0, z1, iz0, iz1, persp)
                        s = (iy - sy0) * stride + (ix - sx0)
                        if z < zbuf[s]:
                            zbuf[s] = z
        for iy in range(sy0, sy1):
            for ix in range(sx0, sx1):
                out[iy, ix] = zbuf[(iy - sy0) * stride + (ix - sx0)]


def shadow_depth_tiles_kernel(
    tile,
    tile_order,
    runs,
    screen,
    points,
    widths,
    clip,
    depth_row,
    view,
    hair_offsets,
    hair_items,
    tri_screen,
    mesh_offsets,
    mesh_items,
    s_zbuf,
    s_tri,
    s_bary,
    out,
):
    """Nearest light-view depth per texel, out (R, R) float32 (+inf where empty), by tiles.

    Hair at most one texel wide is drawn as a one-texel line (the texel holding the axis in every
    column it crosses), wider hair by point-sampling texel centres with the main pass's box coverage,
    so every strand casts a shadow; triangles as in the main pass.
    Zero-width strands cast nothing. s_zbuf, s_bary (T, tile^2) float32 and s_tri (T, tile^2) int32
    are per-thread scratch (after a tile's triangles, s_tri and s_bary hold a thin line's columns:
    at most tile of them).
    """
    parallel_range(
        _shadow_depth_tiles_kernel_part,
        len(tile_order),
        tile,
        tile_order,
        runs,
        screen,
        points,
        widths,
        clip,
        depth_row,
        view,
        hair_offsets,
        hair_items,
        tri_screen,
        mesh_offsets,
        mesh_items,
        s_zbuf,
        s_tri,
        s_bary,
        out,
    )
