"""CUDA kernels of the preview (numba-cuda): the GPU twin of :mod:`hairtool.kernels.raster_hair`.

Every per-fragment, per-sample and per-vertex decision is the CPU kernels' own, compiled for the GPU
from the same Python functions (:func:`hairtool.kernels.cuda_shared.device`): projection and near
clipping (``segment_screen``), the thin/wide ribbon coverage and sample ownership, depth keys, the
alpha-to-coverage thresholds, shading (``shade_hair_fragment``, ``shade_mesh_sample``), PCF
(``pcf_visibility``), the per-strand jitter hash, the triangles' barycentrics. What differs is the
parallel structure:

- hair: the segments of the runs of ``RUN_SEGMENTS`` that ``bin_runs_kernel`` keeps (their screen box
  touches the image, with the CPU's ``segment_bounds`` / ``tile_box``), load-balanced
  (``hair_balanced_kernel``: a block sets up one segment per thread, then its threads share the block's
  work items, one sample candidate each; ``hair_kernel``, one thread per segment, makes the same
  fragments and is kept to compare with, :data:`HAIR_KERNEL`); one block per triangle (its threads over
  the samples of its box), one thread per pixel for the resolve;
- **alpha to coverage**: a visibility buffer of one uint64 per sample, ``depth bits << 32 | id``
  (:func:`~hairtool.kernels.cuda_shared.pack_key`), settled by ``cuda.atomic.min``: the nearest fragment
  that passes its coverage threshold, whatever the order threads run in. Triangles have ids
  0..F-1, hair segment k has F + k, so hair at exactly a mesh's depth stays behind it (as on the CPU);
  the resolve recomputes each kept fragment's parameter from (segment, sample) with the same functions;
- **k-buffer**: per sample the k smallest keys (an atomicMin cascade keeps them sorted), a second
  pass over the fragments writes the kept ones' alpha and parameter and adds every other fragment to
  the tail (colour and alpha sums and -log of the transmittance, int64 fixed point: exact sums in any
  order; the CPU multiplies the transmittance in float32, so the two differ by rounding);
- **shadow maps**: the nearest light-view depth per texel as the int32 bits of a float32,
  ``cuda.atomic.min`` (positive floats order as their bits).

Ties at exactly equal float32 depth go to the smaller id here and to the earlier fragment on the CPU;
nothing depends on the order threads run in: the same input gives the same bytes.
"""

from __future__ import annotations

import math

import numpy as np

from hairtool.kernels import raster_hair as _rh
from hairtool.kernels import shade as _sh
from hairtool.kernels import shadow as _sd
from hairtool.kernels.cuda_shared import (
    EMPTY_KEY,
    cuda,
    device,
    float_bits,
    key_ident,
    key_z,
    pack_key,
)

V_WIDTH, V_HEIGHT, V_NEAR, V_FAR, V_PERSP, V_WSCALE = (
    _rh.V_WIDTH,
    _rh.V_HEIGHT,
    _rh.V_NEAR,
    _rh.V_FAR,
    _rh.V_PERSP,
    _rh.V_WSCALE,
)
DEGENERATE_SAMPLES = _rh.DEGENERATE_SAMPLES
MIN_ALPHA = _rh.MIN_ALPHA
THIN_REACH_BOX = _rh.THIN_REACH_BOX
THIN_REACH_TENT = _rh.THIN_REACH_TENT
L_SLOT = _sh.L_SLOT

#: Lights a fragment is shaded with at most (the per-thread visibility array).
MAX_LIGHTS = 16

#: The k-buffer tail's sums are int64 fixed point with this many fractional bits (2^-32 = 2.3e-10 per
#: fragment): integer atomics are associative, so the image does not depend on thread order.
TAIL_BITS = 32
TAIL_SCALE = float(1 << TAIL_BITS)
#: -log(transmittance) of one tail fragment is capped here (alpha 1: exp(-64) = 1.6e-28).
TAIL_MAX_DEPTH = 64.0
#: Analytic coverage: a sample whose -log(transmittance) sum reaches this (fixed point) is fully
#: covered (``raster_hair.SATURATED``): past it no fragment adds, and whichever had, the alpha is 1.
SATURATED_DEPTH = int(-math.log(_rh.SATURATED) * TAIL_SCALE)

# ---------------------------------------------------------------------------------------- shared
project_point = device(_rh.project_point)
segment_screen = device(_rh.segment_screen)
footprint_half_width = device(_rh.footprint_half_width)
segment_frame = device(_rh.segment_frame)
major_range = device(_rh.major_range)
band = device(_rh.band)
minor_range = device(_rh.minor_range)
coverage = device(_rh.coverage)
depth_at = device(_rh.depth_at)
param_at = device(_rh.param_at)
thin_param = device(_rh.thin_param)
depth_key = device(_rh.depth_key)
key_depth = device(_rh.key_depth)
coverage_passes = device(_rh._coverage_passes)
segment_bounds = device(_rh.segment_bounds)
run_ok = device(_rh.run_ok)
tile_box = device(_rh.tile_box)

triangle_sample = device(_rh.triangle_sample)
shade_hair_fragment = device(_rh.shade_hair_fragment)
shade_mesh_sample = device(_rh.shade_mesh_sample)
pcf_visibility = device(_sd.pcf_visibility)
hash_u01 = device(_sh.hash_u01)
shade_strand_vertices = device(_sh.shade_strand_vertices)

KERNEL = {"cache": True}


@cuda.jit(device=True)
def to_fixed(x):
    """int64 fixed point (TAIL_BITS fractional bits) of x >= 0, rounded."""
    return np.int64(math.floor(x * TAIL_SCALE + 0.5))


@cuda.jit(device=True)
def from_fixed(v):
    return v / TAIL_SCALE


# ---------------------------------------------------------------------------------------- fills
@cuda.jit(**KERNEL)
def fill_f32_kernel(flat, value):
    i = cuda.grid(1)
    if i < flat.shape[0]:
        flat[i] = value


@cuda.jit(**KERNEL)
def fill_i32_kernel(flat, value):
    i = cuda.grid(1)
    if i < flat.shape[0]:
        flat[i] = value


@cuda.jit(**KERNEL)
def fill_i64_kernel(flat, value):
    i = cuda.grid(1)
    if i < flat.shape[0]:
        flat[i] = value


@cuda.jit(**KERNEL)
def fill_u64_kernel(flat, value):
    i = cuda.grid(1)
    if i < flat.shape[0]:
        flat[i] = value


# ---------------------------------------------------------------------------------------- image
@cuda.jit(**KERNEL)
def png_kernel(rgba, background, thresholds, out):
    """out (H, W, 3) uint8: the PNG's codes of the colour over ``background`` (3,) float32, one
    thread per pixel: ``Framebuffer.over``'s float32 sum, then per channel how many of the sorted
    float32 ``thresholds`` (255,) are at or below it (:func:`hairtool.image.png_thresholds`, made
    from the host's encoding: the codes of :func:`hairtool.image.png_codes`), by bisection."""
    px, py = cuda.grid(2)
    if py >= rgba.shape[0] or px >= rgba.shape[1]:
        return
    keep = np.float32(1.0) - rgba[py, px, 3]
    for c in range(3):
        v = rgba[py, px, c] + keep * background[c]
        code = 0
        step = 128
        while step > 0:
            if code + step <= thresholds.shape[0] and thresholds[code + step - 1] <= v:
                code += step
            step //= 2
        out[py, px, c] = code


# ---------------------------------------------------------------------------------------- vertices
@cuda.jit(**KERNEL)
def project_kernel(points, widths, clip, depth_row, view, out):
    """screen (S, 4) float32 of every hair vertex, as ``project_vertices_kernel``."""
    i = cuda.grid(1)
    if i < points.shape[0]:
        sx, sy, depth, inv = project_point(clip, depth_row, view, points[i, 0], points[i, 1], points[i, 2])
        out[i, 0] = sx
        out[i, 1] = sy
        out[i, 2] = depth
        out[i, 3] = widths[i] * view[V_WSCALE] * inv


@cuda.jit(**KERNEL)
def strand_bias_kernel(strand_ids, seed, amount, out):
    """Per-strand tangent bias (C,) float32, as ``shade.strand_bias_kernel``."""
    c = cuda.grid(1)
    if c < strand_ids.shape[0]:
        out[c] = amount * (2.0 * hash_u01(strand_ids[c], 0x5EED, 0, seed) - 1.0)


@cuda.jit(**KERNEL)
def vertex_visibility_kernel(points, smaps, light_clip, light_depth_row, light_params, taps, slot, out):
    """out[:, slot] = PCF visibility of every vertex from the light of shadow slot ``slot``."""
    i = cuda.grid(1)
    if i < points.shape[0]:
        out[i, slot] = pcf_visibility(
            smaps[slot],
            light_clip[slot],
            light_depth_row[slot],
            light_params[slot],
            taps[slot],
            points[i, 0],
            points[i, 1],
            points[i, 2],
        )


@cuda.jit(**KERNEL)
def vertex_colors_kernel(
    points, tangents, offsets, colors, color_per_vertex, vis, bias, eye, persp, lights, material, out
):
    """(S, 3) float32 per-vertex colours (the k-buffer tail's), as ``shade.vertex_colors_kernel``;
    one thread per strand."""
    c = cuda.grid(1)
    if c >= offsets.shape[0] - 1:
        return
    light_vis = cuda.local.array(MAX_LIGHTS, np.float64)
    shade_strand_vertices(
        c, points, tangents, offsets, colors, color_per_vertex, vis, bias, eye, persp, lights, material,
        light_vis, out,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------- binning
#: Threads per block of ``bin_runs_kernel`` (its shared memory holds one box per thread).
BIN_BLOCK = 256


@cuda.jit(**KERNEL)
def bin_runs_kernel(
    runs,
    run_segments,
    screen,
    points,
    widths,
    clip,
    depth_row,
    view,
    tile_samples,
    ntx,
    nty,
    box,
    counters,
    visible,
):
    """Each run's tile box (``run_bounds`` + ``tile_box``, as ``run_tiles_kernel``); the runs that touch
    the image are listed in ``visible`` (counters[0] of them, in no particular order) and counters[1]
    adds up their tile entries (the CPU's ``tile_run_entries``).

    One thread per segment slot (run r, segment j < run_segments; the block size a multiple of
    run_segments, at most BIN_BLOCK): each lane's ``segment_bounds`` goes to shared memory and the
    run's first lane folds its run's (min and max are exact in any order: the CPU's box, bit for bit).
    Adjacent lanes read adjacent vertices."""
    i = cuda.grid(1)
    t = cuda.threadIdx.x
    r = i // run_segments
    j = i - r * run_segments
    lo_x = np.inf
    lo_y = np.inf
    hi_x = -np.inf
    hi_y = -np.inf
    if r < runs.shape[0] and j < runs[r, 2]:
        lo_x, lo_y, hi_x, hi_y = segment_bounds(
            runs[r, 1] + j, screen, points, widths, clip, depth_row, view, True
        )
    part = cuda.shared.array((4, BIN_BLOCK), np.float64)
    part[0, t] = lo_x
    part[1, t] = lo_y
    part[2, t] = hi_x
    part[3, t] = hi_y
    cuda.syncthreads()  # every thread of the block gets here (no return above)
    # the block's visible runs and tile entries are counted in shared memory and added to the
    # global counters once per block (one atomic per run on one address serialized: 0.6 ms)
    tally = cuda.shared.array(3, np.int64)
    if t == 0:
        tally[0] = 0
        tally[1] = 0
    cuda.syncthreads()
    local = np.int64(-1)
    if j == 0 and r < runs.shape[0]:
        for q in range(t + 1, t + run_segments):
            lo_x = min(lo_x, part[0, q])
            lo_y = min(lo_y, part[1, q])
            hi_x = max(hi_x, part[2, q])
            hi_y = max(hi_y, part[3, q])
        if run_ok(lo_x, lo_y, hi_x, hi_y) == 0.0:
            box[r, 0] = -1
        else:
            tile_box(lo_x, lo_y, hi_x, hi_y, view, tile_samples, ntx, nty, box, r)
            if box[r, 0] >= 0:
                local = cuda.atomic.add(tally, 0, 1)
                cuda.atomic.add(tally, 1, (box[r, 2] - box[r, 0] + 1) * (box[r, 3] - box[r, 1] + 1))
    cuda.syncthreads()
    if t == 0:
        tally[2] = cuda.atomic.add(counters, 0, tally[0])
        cuda.atomic.add(counters, 1, tally[1])
    cuda.syncthreads()
    if local >= 0:
        visible[tally[2] + local] = r


# ---------------------------------------------------------------------------------------- triangles
#: Threads per block of the triangle kernels: one block per triangle, its threads stride over the
#: samples of its screen box (a head's triangles cover hundreds to thousands of samples each, so one
#: thread per triangle left most of the GPU idle: 1.4 ms for 4k triangles at 2048^2 samples).
TRI_THREADS = 128


@cuda.jit(device=True)
def _triangle_box(tri_screen, f, width, height):
    """The corners, 1 / twice the signed area and the sample box (lo_x, lo_y, columns, rows) of
    triangle f, as ``raster_triangles_in_tile`` computes them; columns 0 for a degenerate one."""
    ax, ay, az = tri_screen[f, 0, 0], tri_screen[f, 0, 1], tri_screen[f, 0, 2]
    bx, by, bz = tri_screen[f, 1, 0], tri_screen[f, 1, 1], tri_screen[f, 1, 2]
    cx, cy, cz = tri_screen[f, 2, 0], tri_screen[f, 2, 1], tri_screen[f, 2, 2]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    inv_area = 0.0
    lo_x = 0
    lo_y = 0
    cols = 0
    rows = 0
    if area != 0.0 and area == area:
        inv_area = 1.0 / area
        lo_x = max(0, int(math.ceil(min(ax, min(bx, cx)) - 0.5)))
        hi_x = min(width - 1, int(math.floor(max(ax, max(bx, cx)) - 0.5)))
        lo_y = max(0, int(math.ceil(min(ay, min(by, cy)) - 0.5)))
        hi_y = min(height - 1, int(math.floor(max(ay, max(by, cy)) - 0.5)))
        cols = max(0, hi_x - lo_x + 1)
        rows = max(0, hi_y - lo_y + 1)
    return ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, lo_x, lo_y, cols, rows


@cuda.jit(**KERNEL)
def triangles_kernel(tri_screen, persp, id_base, vbuf):
    """Nearest triangle per sample into the visibility buffer vbuf (Hs, Ws) uint64 (key id
    id_base + f); inclusive, watertight edges as ``raster_triangles_in_tile``. One block per
    triangle (launch [F, TRI_THREADS])."""
    f = cuda.blockIdx.x
    if f >= tri_screen.shape[0]:
        return
    height, width = vbuf.shape
    ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, lo_x, lo_y, cols, rows = _triangle_box(
        tri_screen, f, width, height
    )
    total = cols * rows
    idx = cuda.threadIdx.x
    while idx < total:
        dy = idx // cols
        iy = lo_y + dy
        ix = lo_x + idx - dy * cols
        inside, z, _b1, _b2 = triangle_sample(
            ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, ix + 0.5, iy + 0.5, persp
        )
        if inside != 0.0:
            key = pack_key(z, id_base + f)
            if key < vbuf[iy, ix]:
                cuda.atomic.min(vbuf, (iy, ix), key)
        idx += cuda.blockDim.x


@cuda.jit(**KERNEL)
def shadow_triangles_kernel(tri_screen, persp, smap_bits, slot):
    """Nearest depth per texel of the triangles into shadow map ``slot`` (float32 bits, int32). One
    block per triangle (launch [F, TRI_THREADS])."""
    f = cuda.blockIdx.x
    if f >= tri_screen.shape[0]:
        return
    height = smap_bits.shape[1]
    width = smap_bits.shape[2]
    ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, lo_x, lo_y, cols, rows = _triangle_box(
        tri_screen, f, width, height
    )
    total = cols * rows
    idx = cuda.threadIdx.x
    while idx < total:
        dy = idx // cols
        iy = lo_y + dy
        ix = lo_x + idx - dy * cols
        inside, z, _b1, _b2 = triangle_sample(
            ax, ay, az, bx, by, bz, cx, cy, cz, inv_area, ix + 0.5, iy + 0.5, persp
        )
        if inside != 0.0:
            bits = float_bits(z)
            if bits < smap_bits[slot, iy, ix]:
                cuda.atomic.min(smap_bits, (slot, iy, ix), bits)
        idx += cuda.blockDim.x


# ---------------------------------------------------------------------------------------- shadow maps
@cuda.jit(**KERNEL)
def shadow_hair_kernel(runs, run_segments, screen, points, widths, clip, depth_row, view, smap_bits, slot):
    """Nearest light-view depth of every hair segment into shadow map ``slot`` (float32 bits): a
    one-texel line where at most a texel wide, else point-sampled box coverage, as
    ``shadow_depth_tiles_kernel``."""
    i = cuda.grid(1)
    r = i // run_segments
    if r >= runs.shape[0]:
        return
    j = i - r * run_segments
    if j >= runs[r, 2]:
        return
    a = runs[r, 1] + j
    ok, x0, y0, z0, w0, x1, y1, z1, w1, _ta, _tb = segment_screen(
        a, screen, points, widths, clip, depth_row, view
    )
    if ok == 0.0:
        return
    height = smap_bits.shape[1]
    width = smap_bits.shape[2]
    h = footprint_half_width(w0, w1, False)
    if max(x0, x1) + h < 0 or min(x0, x1) - h > width or max(y0, y1) + h < 0 or min(y0, y1) - h > height:
        return
    if (x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0) < DEGENERATE_SAMPLES * DEGENERATE_SAMPLES:
        return
    dx, dy, inv_len2, nx, ny = segment_frame(x0, y0, x1, y1)
    iz0 = 1.0 / z0
    iz1 = 1.0 / z1
    persp = view[V_PERSP] > 0.0
    x_major = abs(dx) >= abs(dy)
    if x_major:
        lo_u, hi_u, lo_v, hi_v = 0, width, 0, height
        uu0, vv0, du, dv = x0, y0, dx, dy
    else:
        lo_u, hi_u, lo_v, hi_v = 0, height, 0, width
        uu0, vv0, du, dv = y0, x0, dy, dx
    if max(w0, w1) <= 1.0:
        # at most a texel wide: the texel holding the axis in every column
        first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, THIN_REACH_BOX, lo_u, hi_u)
        slope = dv / du
        for iu in range(first_u, last_u + 1):
            iv = int(math.floor(vv0 + (iu + 0.5 - uu0) * slope))
            if iv < lo_v or iv >= hi_v:
                continue
            ix = iu if x_major else iv
            iy = iv if x_major else iu
            tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, True)
            if tt < 0.0:
                continue
            bits = float_bits(depth_at(tt, z0, z1, iz0, iz1, persp))
            if bits < smap_bits[slot, iy, ix]:
                cuda.atomic.min(smap_bits, (slot, iy, ix), bits)
        return
    first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo_u, hi_u)
    v0, slope, half, u0 = band(x_major, x0, y0, nx, ny, h)
    for iu in range(first_u, last_u + 1):
        first_v, last_v = minor_range(iu, v0, slope, half, u0, lo_v, hi_v)
        for iv in range(first_v, last_v + 1):
            ix = iu if x_major else iv
            iy = iv if x_major else iu
            alpha, tt = coverage(ix, iy, x0, y0, w0, w1, dx, dy, inv_len2, nx, ny, True, False)
            if alpha <= 0.0:
                continue
            bits = float_bits(depth_at(tt, z0, z1, iz0, iz1, persp))
            if bits < smap_bits[slot, iy, ix]:
                cuda.atomic.min(smap_bits, (slot, iy, ix), bits)


# ---------------------------------------------------------------------------------------- hair fragments
@cuda.jit(device=True)
def _hair_fragment(
    phase,
    ix,
    iy,
    alpha,
    tt,
    k,
    a,
    z0,
    z1,
    iz0,
    iz1,
    ta,
    tb,
    op_a,
    op_b,
    opacity_per_vertex,
    persp,
    key_near,
    key_far,
    hash_strand,
    width_px,
    n,
    n2,
    rot_scale,
    lut_div,
    lut_mod,
    id_base,
    mesh_buf,
    vbuf,
    kbuf,
    frag_a,
    frag_u,
    tail,
    vertex_rgb,
):
    """One hair fragment (segment k, vertex a, screen parameter tt, geometric alpha) at sample
    (ix, iy): the decisions of ``raster_hair._fragment``, its per-sample state the GPU's.

    phase 0 (alpha to coverage): atomicMin of its key into vbuf when its alpha passes the sample's
    threshold. phase 3 (analytic coverage), when nearer than the mesh: -log(1 - alpha) added to the
    sample's sum (tail[.., 0], fixed point) until it saturates, its key into kbuf[.., 1] (the
    nearest) and, when it passes the threshold, into kbuf[.., 0] (the kept: the colour).
    phase 1 (k-buffer, keys): inserted into the sample's k smallest keys (an atomicMin
    cascade) when nearer than the mesh there. phase 2 (k-buffer, attributes): a kept fragment writes
    its alpha and parameter; every other one goes into the sample's tail.
    width_px: the image width in pixels; n: samples per pixel side; n2 = float(n * n); rot_scale: the
    hash's scale to [0, n2).

    The float32 values (opacity, vertex colours) meet float64 ones through ``float()``: what numba does
    anyway (float32 * float64 is float64; differences of two float32 stay float32), and under the
    simulator what makes numpy do the same (its float32 * Python float is float32, * np.float64 float64).
    """
    if alpha <= 0.0:
        return
    key = depth_key(tt, z0, z1, iz0, iz1, persp)
    if key > key_near or key < key_far:
        return
    if phase == 3:
        z = key_depth(key, persp)
        if opacity_per_vertex:
            alpha *= float(op_a) + (param_at(tt, z, iz1, ta, tb, persp)) * float(op_b - op_a)
        else:
            alpha *= float(op_a)
        if alpha < MIN_ALPHA:
            return
        vkey = pack_key(z, id_base + k)
        if vkey >= mesh_buf[iy, ix]:  # behind (or at) the opaque mesh of this sample
            return
        if tail[iy, ix, 0] < SATURATED_DEPTH:
            depth = min(-math.log(max(1.0 - alpha, 1e-30)), TAIL_MAX_DEPTH)
            cuda.atomic.add(tail, (iy, ix, 0), to_fixed(depth))
        elif vkey >= kbuf[iy, ix, 0]:  # saturated, and behind the kept: changes nothing
            return
        if vkey < kbuf[iy, ix, 1]:
            cuda.atomic.min(kbuf, (iy, ix, 1), vkey)
        if vkey < kbuf[iy, ix, 0] and coverage_passes(
            ix, iy, alpha, 0, 0, 0, 0, width_px, n, n2, rot_scale, hash_strand, lut_div, lut_mod
        ):
            cuda.atomic.min(kbuf, (iy, ix, 0), vkey)
        return
    if phase == 0 and not opacity_per_vertex:
        # alpha to coverage with one opacity per strand: the depth test first (a fragment behind the
        # sample's current key can never be the nearest: keys only decrease), then the threshold
        alpha *= float(op_a)
        if alpha < MIN_ALPHA:
            return
        vkey = pack_key(key_depth(key, persp), id_base + k)
        if vkey >= vbuf[iy, ix]:
            return
        if coverage_passes(
            ix, iy, alpha, 0, 0, 0, 0, width_px, n, n2, rot_scale, hash_strand, lut_div, lut_mod
        ):
            cuda.atomic.min(vbuf, (iy, ix), vkey)
        return
    z = key_depth(key, persp)
    u = param_at(tt, z, iz1, ta, tb, persp)
    if opacity_per_vertex:
        alpha *= float(op_a) + u * float(op_b - op_a)
    else:
        alpha *= float(op_a)
    if alpha < MIN_ALPHA:
        return
    vkey = pack_key(z, id_base + k)
    if phase == 0:
        if vkey < vbuf[iy, ix] and coverage_passes(
            ix, iy, alpha, 0, 0, 0, 0, width_px, n, n2, rot_scale, hash_strand, lut_div, lut_mod
        ):
            cuda.atomic.min(vbuf, (iy, ix), vkey)
        return
    if vkey >= mesh_buf[iy, ix]:  # behind (or at) the opaque mesh of this sample
        return
    kcap = kbuf.shape[2]
    # the k slots are sorted at every moment (a slot only takes a key no smaller than the one before
    # it holds), and only decrease: a key at or past the last slot is behind k others, for good
    last_key = kbuf[iy, ix, kcap - 1]
    if phase == 1:
        if vkey >= last_key:
            return
        # the k smallest keys stay sorted: each slot keeps the smaller, the larger moves on
        v = vkey
        for q in range(kcap):
            if v < kbuf[iy, ix, q]:
                old = cuda.atomic.min(kbuf, (iy, ix, q), v)
                if old == EMPTY_KEY:
                    return
                if old > v:
                    v = old
        return
    if vkey <= last_key:
        for q in range(kcap):
            if kbuf[iy, ix, q] == vkey:
                frag_a[iy, ix, q] = alpha
                frag_u[iy, ix, q] = u
                return
    # not among the k nearest: into the tail (alpha-weighted vertex colour, alpha, and -log of the
    # transmittance, in fixed point: integer sums do not depend on the order threads add them in)
    for ch in range(3):
        c0 = vertex_rgb[a, ch]
        rgb = float(c0) + u * float(vertex_rgb[a + 1, ch] - c0)
        cuda.atomic.add(tail, (iy, ix, ch), to_fixed(alpha * rgb))
    cuda.atomic.add(tail, (iy, ix, 3), to_fixed(alpha))
    cuda.atomic.add(tail, (iy, ix, 4), to_fixed(min(-math.log(max(1.0 - alpha, 1e-30)), TAIL_MAX_DEPTH)))


@cuda.jit(**KERNEL)
def hair_kernel(
    phase,
    counters,
    visible,
    run_segments,
    runs,
    seg_curve,
    seg_last,
    screen,
    points,
    widths,
    opacity,
    opacity_per_vertex,
    strand_ids,
    seed,
    clip,
    depth_row,
    view,
    width_px,
    n,
    n2,
    rot_scale,
    lut_div,
    lut_mod,
    id_base,
    mesh_buf,
    vbuf,
    kbuf,
    frag_a,
    frag_u,
    tail,
    vertex_rgb,
):
    """Every fragment of one hair segment per thread (the visible runs' segments), as the segment
    loop of ``raster_tiles_kernel`` over the whole image: thin ribbons one sample per column (alpha
    to coverage) or a tent over the two nearest (k-buffer), wide ones every sample of their band."""
    i = cuda.grid(1)
    slot = i // run_segments
    if slot >= counters[0]:
        return
    run = visible[slot]
    j = i - slot * run_segments
    if j >= runs[run, 2]:
        return
    k = runs[run, 0] + j
    a = runs[run, 1] + j
    ok, x0, y0, z0, w0, x1, y1, z1, w1, ta, tb = segment_screen(
        a, screen, points, widths, clip, depth_row, view
    )
    if ok == 0.0:
        return
    sw = int(view[V_WIDTH])
    sh = int(view[V_HEIGHT])
    h = footprint_half_width(w0, w1, True)
    if max(x0, x1) + h < 0 or min(x0, x1) - h > sw or max(y0, y1) + h < 0 or min(y0, y1) - h > sh:
        return
    if (x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0) < DEGENERATE_SAMPLES * DEGENERATE_SAMPLES:
        return
    dx, dy, inv_len2, nx, ny = segment_frame(x0, y0, x1, y1)
    iz0 = 1.0 / z0
    iz1 = 1.0 / z1
    persp = view[V_PERSP] > 0.0
    near = view[V_NEAR]
    far = view[V_FAR]
    key_near = 1.0 / near if persp else -near
    key_far = 1.0 / far if persp else -far
    c = seg_curve[k]
    last = seg_last[k] != 0
    op_a = opacity[a] if opacity_per_vertex else opacity[c]
    op_b = opacity[a + 1] if opacity_per_vertex else op_a
    hash_strand = np.uint64(strand_ids[c]) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(seed)
    kbuffer = phase == 1 or phase == 2  # (the thin ribbons' tent)
    x_major = abs(dx) >= abs(dy)
    if x_major:
        lo_u, hi_u, lo_v, hi_v = 0, sw, 0, sh
        uu0, vv0, du, dv = x0, y0, dx, dy
    else:
        lo_u, hi_u, lo_v, hi_v = 0, sh, 0, sw
        uu0, vv0, du, dv = y0, x0, dy, dx
    stretch = math.sqrt(dx * dx + dy * dy) / abs(du)
    if max(w0, w1) * stretch <= 1.0:
        # thin ribbon: at most one sample high in every column it crosses
        reach = THIN_REACH_TENT if kbuffer else THIN_REACH_BOX
        first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, reach, lo_u, hi_u)
        slope = dv / du
        for iu in range(first_u, last_u + 1):
            vc = vv0 + (iu + 0.5 - uu0) * slope
            if kbuffer:
                # tent across the two nearest rows (Wu)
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
                ix = iu if x_major else iv
                iy = iv if x_major else iu
                tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, last)
                if tt < 0.0:
                    continue
                _hair_fragment(
                    phase,
                    ix,
                    iy,
                    (w0 + tt * (w1 - w0)) * stretch * weight,
                    tt,
                    k,
                    a,
                    z0,
                    z1,
                    iz0,
                    iz1,
                    ta,
                    tb,
                    op_a,
                    op_b,
                    opacity_per_vertex,
                    persp,
                    key_near,
                    key_far,
                    hash_strand,
                    width_px,
                    n,
                    n2,
                    rot_scale,
                    lut_div,
                    lut_mod,
                    id_base,
                    mesh_buf,
                    vbuf,
                    kbuf,
                    frag_a,
                    frag_u,
                    tail,
                    vertex_rgb,
                )
        return
    # wide ribbon: the band across the major axis, every sample tested
    first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo_u, hi_u)
    v0, slope, half, u0 = band(x_major, x0, y0, nx, ny, h)
    for iu in range(first_u, last_u + 1):
        first_v, last_v = minor_range(iu, v0, slope, half, u0, lo_v, hi_v)
        for iv in range(first_v, last_v + 1):
            ix = iu if x_major else iv
            iy = iv if x_major else iu
            alpha, tt = coverage(ix, iy, x0, y0, w0, w1, dx, dy, inv_len2, nx, ny, last, True)
            if alpha <= 0.0:
                continue
            _hair_fragment(
                phase,
                ix,
                iy,
                alpha,
                tt,
                k,
                a,
                z0,
                z1,
                iz0,
                iz1,
                ta,
                tb,
                op_a,
                op_b,
                opacity_per_vertex,
                persp,
                key_near,
                key_far,
                hash_strand,
                width_px,
                n,
                n2,
                rot_scale,
                lut_div,
                lut_mod,
                id_base,
                mesh_buf,
                vbuf,
                kbuf,
                frag_a,
                frag_u,
                tail,
                vertex_rgb,
            )


# ---------------------------------------------------------------------------------------- hair, load-balanced
#: Threads per block of ``hair_balanced_kernel`` at most (its shared memory holds one segment's set-up
#: per thread: 17 float64, 2 float32, 3 + 2 64-bit and 3 32-bit integers, 196 B: 24.5 KB at 128; ptxas
#: (CUDA 13.0, sm_90): 60 registers, no spills, so 8 blocks of 128 per SM by registers and by shared
#: memory, 50 % occupancy; ``hair_kernel``: 132 registers).
HAIR_BLOCK = 128

#: Rows of ``hair_balanced_kernel``'s float64 set-up (one column per segment slot of the block).
S_X0, S_Y0, S_DX, S_DY, S_INV_LEN2, S_NX, S_NY, S_W0, S_W1 = 0, 1, 2, 3, 4, 5, 6, 7, 8
S_Z0, S_Z1, S_IZ0, S_IZ1, S_TA, S_TB, S_SLOPE, S_SPREAD = 9, 10, 11, 12, 13, 14, 15, 16
S_ROWS = 17
#: Its flags: the major axis is x, the strand's last segment, a thin ribbon.
F_X_MAJOR = 1
F_LAST = 2
F_THIN = 4

#: Which kernel :func:`hair_launch` launches: "balanced" (``hair_balanced_kernel``) or "segment"
#: (``hair_kernel``, one thread per segment: the earlier one, kept to compare with). Both make the
#: same fragments with the same arguments, so the same image.
HAIR_KERNEL = "balanced"


@cuda.jit(device=True)
def _hair_setup(
    phase,
    i,
    limit,
    visible,
    run_segments,
    runs,
    seg_curve,
    seg_last,
    screen,
    points,
    widths,
    opacity,
    opacity_per_vertex,
    strand_ids,
    seed,
    clip,
    depth_row,
    view,
    t,
    su,
    sop,
    sid,
    shash,
    smeta,
):
    """The set-up of segment slot i (< limit = visible runs x run_segments) as ``hair_kernel`` does it
    (projection and near clipping, culling, frame, thin or wide, the columns its ribbon crosses),
    stored in column t of the block's shared arrays: su (S_ROWS, B) float64 (rows S_*), sop (2, B)
    float32 (opacity at both ends), sid (2, B) int64 (segment, first vertex), shash (B,) uint64 (the
    strand's hash), smeta (3, B) int32 (first column, flags F_*, rows of a wide ribbon's band). Returns
    its number of work items (0: nothing to draw, and what was stored is not read): a thin ribbon's
    columns (x 2 for the k-buffer's tent), a wide one's columns x rows.

    S_SLOPE is the thin ribbon's dv / du or the wide one's band slope, S_SPREAD its stretch or the
    band's half-height: the values ``hair_kernel`` computes for each."""
    if i >= limit:
        return 0
    slot = i // run_segments
    run = visible[slot]
    j = i - slot * run_segments
    if j >= runs[run, 2]:
        return 0
    k = runs[run, 0] + j
    a = runs[run, 1] + j
    # (each value goes to shared memory as soon as it is known: fewer live registers)
    sid[0, t] = k
    sid[1, t] = a
    c = seg_curve[k]
    op_a = opacity[a] if opacity_per_vertex else opacity[c]
    sop[0, t] = op_a
    sop[1, t] = opacity[a + 1] if opacity_per_vertex else op_a
    shash[t] = np.uint64(strand_ids[c]) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(seed)
    flags = F_LAST if seg_last[k] != 0 else 0
    ok, x0, y0, z0, w0, x1, y1, z1, w1, ta, tb = segment_screen(
        a, screen, points, widths, clip, depth_row, view
    )
    if ok == 0.0:
        return 0
    su[S_Z0, t] = z0
    su[S_Z1, t] = z1
    su[S_IZ0, t] = 1.0 / z0
    su[S_IZ1, t] = 1.0 / z1
    su[S_TA, t] = ta
    su[S_TB, t] = tb
    su[S_W0, t] = w0
    su[S_W1, t] = w1
    sw = int(view[V_WIDTH])
    sh = int(view[V_HEIGHT])
    h = footprint_half_width(w0, w1, True)
    if max(x0, x1) + h < 0 or min(x0, x1) - h > sw or max(y0, y1) + h < 0 or min(y0, y1) - h > sh:
        return 0
    if (x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0) < DEGENERATE_SAMPLES * DEGENERATE_SAMPLES:
        return 0
    dx, dy, inv_len2, nx, ny = segment_frame(x0, y0, x1, y1)
    su[S_X0, t] = x0
    su[S_Y0, t] = y0
    su[S_DX, t] = dx
    su[S_DY, t] = dy
    su[S_INV_LEN2, t] = inv_len2
    su[S_NX, t] = nx
    su[S_NY, t] = ny
    x_major = abs(dx) >= abs(dy)
    if x_major:
        lo_u, hi_u = 0, sw
        du, dv = dx, dy
        flags |= F_X_MAJOR
    else:
        lo_u, hi_u = 0, sh
        du, dv = dy, dx
    stretch = math.sqrt(dx * dx + dy * dy) / abs(du)
    if max(w0, w1) * stretch <= 1.0:
        # thin ribbon: at most one sample high in every column it crosses
        reach = THIN_REACH_TENT if (phase == 1 or phase == 2) else THIN_REACH_BOX
        first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, reach, lo_u, hi_u)
        su[S_SLOPE, t] = dv / du
        su[S_SPREAD, t] = stretch
        flags |= F_THIN
    else:
        # wide ribbon: the band across the major axis
        first_u, last_u = major_range(x_major, x0, y0, x1, y1, nx, ny, h, lo_u, hi_u)
        _v0, slope, half, _u0 = band(x_major, x0, y0, nx, ny, h)
        su[S_SLOPE, t] = slope
        su[S_SPREAD, t] = half
    smeta[0, t] = first_u
    smeta[1, t] = flags
    if last_u < first_u:
        return 0
    if flags & F_THIN:  # (k-buffer: the tent's two rows, work items (column, row))
        return (last_u - first_u + 1) * (2 if (phase == 1 or phase == 2) else 1)
    # a wide ribbon's work items are (column, row of its band): a column's band (minor_range) holds at
    # most floor(2 half + 2 BAND_MARGIN + rounding) + 1 <= int(2 half) + 2 samples
    rows = int(2.0 * half) + 2
    smeta[2, t] = rows
    return (last_u - first_u + 1) * rows


@cuda.jit(**KERNEL)
def hair_balanced_kernel(
    phase,
    counters,
    visible,
    run_segments,
    runs,
    seg_curve,
    seg_last,
    screen,
    points,
    widths,
    opacity,
    opacity_per_vertex,
    strand_ids,
    seed,
    clip,
    depth_row,
    view,
    width_px,
    n,
    n2,
    rot_scale,
    lut_div,
    lut_mod,
    id_base,
    mesh_buf,
    vbuf,
    kbuf,
    frag_a,
    frag_u,
    tail,
    vertex_rgb,
):
    """``hair_kernel``'s fragments (the same calls of ``_hair_fragment`` with the same arguments, so
    the same image: its atomics do not depend on order), load-balanced over a block's threads.

    A block of B threads (B <= HAIR_BLOCK, launch [ceil(slots / B), B]) takes B consecutive segment
    slots: each thread sets up its segment (:func:`_hair_setup`) into shared memory with its number
    of work items; a scan of those gives each segment's first; then the threads stride over the
    block's work items, the owner found by bisection of the scan. A work item is one candidate sample:
    a thin ribbon's sample of one column (the k-buffer's tent: one of its two rows), a wide ribbon's
    (column, row of the band), past the band's end in that column nothing. A warp's threads so work on
    neighbouring samples of one segment instead of on segments of 1 to hundreds of columns each, and
    no thread keeps a loop's state (60 registers against hair_kernel's 132)."""
    t = int(cuda.threadIdx.x)
    nthreads = int(cuda.blockDim.x)
    limit = counters[0] * run_segments
    first = int(cuda.blockIdx.x) * nthreads
    if first >= limit:  # the whole block (no syncthreads passed yet): past the visible runs
        return
    su = cuda.shared.array((S_ROWS, HAIR_BLOCK), np.float64)
    sop = cuda.shared.array((2, HAIR_BLOCK), np.float32)
    sid = cuda.shared.array((2, HAIR_BLOCK), np.int64)
    shash = cuda.shared.array(HAIR_BLOCK, np.uint64)
    smeta = cuda.shared.array((3, HAIR_BLOCK), np.int32)
    scan = cuda.shared.array((2, HAIR_BLOCK), np.int64)  # (a block's items can pass 2^31: wide ribbons)

    # ---- set-up: this thread's segment, and its number of work items
    scan[0, t] = _hair_setup(
        phase,
        first + t,
        limit,
        visible,
        run_segments,
        runs,
        seg_curve,
        seg_last,
        screen,
        points,
        widths,
        opacity,
        opacity_per_vertex,
        strand_ids,
        seed,
        clip,
        depth_row,
        view,
        t,
        su,
        sop,
        sid,
        shash,
        smeta,
    )
    cuda.syncthreads()  # every thread of the block gets here and to every one below

    # ---- inclusive scan of the work items (Hillis-Steele, two rows in turn)
    src = 0
    step = 1
    while step < nthreads:
        v = scan[src, t]
        if t >= step:
            v += scan[src, t - step]
        scan[1 - src, t] = v
        cuda.syncthreads()
        src = 1 - src
        step *= 2
    total = scan[src, nthreads - 1]

    # ---- the block's work items, one per thread in turn
    sw = int(view[V_WIDTH])
    sh = int(view[V_HEIGHT])
    persp = view[V_PERSP] > 0.0
    near = view[V_NEAR]
    far = view[V_FAR]
    key_near = 1.0 / near if persp else -near
    key_far = 1.0 / far if persp else -far
    kbuffer = phase == 1 or phase == 2  # (the thin ribbons' tent)
    w = t
    while w < total:
        # its segment: the first whose inclusive sum passes w
        lo = 0
        hi = nthreads - 1
        while lo < hi:
            mid = (lo + hi) // 2
            if scan[src, mid] > w:
                hi = mid
            else:
                lo = mid + 1
        s = lo
        before = scan[src, s - 1] if s > 0 else 0
        item = w - int(before)  # the segment's work item
        w += nthreads
        flags = smeta[1, s]
        x_major = (flags & F_X_MAJOR) != 0
        last = (flags & F_LAST) != 0
        x0 = su[S_X0, s]
        y0 = su[S_Y0, s]
        if x_major:
            lo_v, hi_v = 0, sh
            uu0, vv0 = x0, y0
        else:
            lo_v, hi_v = 0, sw
            uu0, vv0 = y0, x0
        slope = su[S_SLOPE, s]
        if (flags & F_THIN) != 0:
            # thin ribbon: one sample of a column (alpha to coverage, analytic) or one of the tent's
            # two across the nearest rows (k-buffer, Wu: work items (column, row))
            if kbuffer:
                iu = int(smeta[0, s]) + (item >> 1)
                q = item & 1
            else:
                iu = int(smeta[0, s]) + item
                q = 0
            vc = vv0 + (iu + 0.5 - uu0) * slope
            if kbuffer:
                r0 = int(math.floor(vc - 0.5))
                f = vc - 0.5 - r0
            else:
                r0 = int(math.floor(vc))
                f = 0.0
            iv = r0 + q
            weight = 1.0 - f if q == 0 else f
            # (the conditions as hair_kernel's, negated: the same for NaN)
            if not (iv < lo_v or iv >= hi_v or weight <= 0.0):
                ix = iu if x_major else iv
                iy = iv if x_major else iu
                tt = thin_param(ix, iy, x0, y0, su[S_DX, s], su[S_DY, s], su[S_INV_LEN2, s], last)
                if not (tt < 0.0):
                    w0 = su[S_W0, s]
                    _hair_fragment(
                        phase,
                        ix,
                        iy,
                        (w0 + tt * (su[S_W1, s] - w0)) * su[S_SPREAD, s] * weight,
                        tt,
                        sid[0, s],
                        sid[1, s],
                        su[S_Z0, s],
                        su[S_Z1, s],
                        su[S_IZ0, s],
                        su[S_IZ1, s],
                        su[S_TA, s],
                        su[S_TB, s],
                        sop[0, s],
                        sop[1, s],
                        opacity_per_vertex,
                        persp,
                        key_near,
                        key_far,
                        shash[s],
                        width_px,
                        n,
                        n2,
                        rot_scale,
                        lut_div,
                        lut_mod,
                        id_base,
                        mesh_buf,
                        vbuf,
                        kbuf,
                        frag_a,
                        frag_u,
                        tail,
                        vertex_rgb,
                    )
        else:
            # wide ribbon: one sample of a column's band (its row r: none past the band's end)
            rows = int(smeta[2, s])
            # floor(item / rows) by a float64 division (no 64-bit integer one): item < 2^52, so a
            # quotient k - 1/rows or more below an integer k never rounds up to k
            col = int(item / rows)
            iu = int(smeta[0, s]) + col
            first_v, last_v = minor_range(iu, vv0, slope, su[S_SPREAD, s], uu0, lo_v, hi_v)
            iv = first_v + (item - col * rows)
            if iv <= last_v:
                ix = iu if x_major else iv
                iy = iv if x_major else iu
                alpha, tt = coverage(
                    ix,
                    iy,
                    x0,
                    y0,
                    su[S_W0, s],
                    su[S_W1, s],
                    su[S_DX, s],
                    su[S_DY, s],
                    su[S_INV_LEN2, s],
                    su[S_NX, s],
                    su[S_NY, s],
                    last,
                    True,
                )
                if not (alpha <= 0.0):
                    _hair_fragment(
                        phase,
                        ix,
                        iy,
                        alpha,
                        tt,
                        sid[0, s],
                        sid[1, s],
                        su[S_Z0, s],
                        su[S_Z1, s],
                        su[S_IZ0, s],
                        su[S_IZ1, s],
                        su[S_TA, s],
                        su[S_TB, s],
                        sop[0, s],
                        sop[1, s],
                        opacity_per_vertex,
                        persp,
                        key_near,
                        key_far,
                        shash[s],
                        width_px,
                        n,
                        n2,
                        rot_scale,
                        lut_div,
                        lut_mod,
                        id_base,
                        mesh_buf,
                        vbuf,
                        kbuf,
                        frag_a,
                        frag_u,
                        tail,
                        vertex_rgb,
                    )


def hair_launch(slots: int, threads: int, kernel: str | None = None):
    """The hair raster kernel (``kernel``, default :data:`HAIR_KERNEL`) configured for ``slots`` segment
    slots (visible runs x run_segments at most): ``hair_kernel`` with blocks of ``threads``, or
    ``hair_balanced_kernel`` with blocks of min(threads, HAIR_BLOCK). Call it with the kernels'
    arguments (they take the same)."""
    which = kernel or HAIR_KERNEL
    if which == "segment":
        return hair_kernel[-(-slots // threads), threads]
    if which != "balanced":
        raise ValueError(f"hair kernel {which!r}: 'balanced' or 'segment'")
    block = min(threads, HAIR_BLOCK)
    return hair_balanced_kernel[-(-slots // block), block]


@cuda.jit(device=True)
def _kept_parameter(k, a, ix, iy, screen, points, widths, clip, depth_row, view):
    """The attribute parameter u of segment k (first vertex a) at sample (ix, iy), as the raster
    pass computed it (the kept fragment's): screen parameter, depth key, depth, perspective-correct u."""
    _ok, x0, y0, z0, _w0, x1, y1, z1, _w1, ta, tb = segment_screen(
        a, screen, points, widths, clip, depth_row, view
    )
    dx, dy, inv_len2, _nx, _ny = segment_frame(x0, y0, x1, y1)
    iz0 = 1.0 / z0
    iz1 = 1.0 / z1
    persp = view[V_PERSP] > 0.0
    tt = thin_param(ix, iy, x0, y0, dx, dy, inv_len2, True)
    z = key_depth(depth_key(tt, z0, z1, iz0, iz1, persp), persp)
    return param_at(tt, z, iz1, ta, tb, persp)


@cuda.jit(device=True)
def _kept_barycentrics(tri_screen, f, ix, iy, persp):
    """(b1, b2) of triangle f at sample (ix, iy), as the raster pass computed them."""
    ax, ay, az = tri_screen[f, 0, 0], tri_screen[f, 0, 1], tri_screen[f, 0, 2]
    bx, by, bz = tri_screen[f, 1, 0], tri_screen[f, 1, 1], tri_screen[f, 1, 2]
    cx, cy, cz = tri_screen[f, 2, 0], tri_screen[f, 2, 1], tri_screen[f, 2, 2]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    _inside, _z, b1, b2 = triangle_sample(
        ax, ay, az, bx, by, bz, cx, cy, cz, 1.0 / area, ix + 0.5, iy + 0.5, persp
    )
    return b1, b2


# ---------------------------------------------------------------------------------------- resolve
@cuda.jit(**KERNEL)
def resolve_kernel(
    mode,
    n,
    id_base,
    vbuf,
    mesh_buf,
    kbuf,
    frag_a,
    frag_u,
    tail,
    # hair
    seg_start,
    seg_curve,
    screen,
    points,
    widths,
    tangents,
    colors,
    color_per_vertex,
    strand_ids,
    clip,
    depth_row,
    view,
    # meshes
    tri_screen,
    tri_corners,
    tri_normals,
    tri_colors,
    # shading
    vertex_vis,
    per_pixel_shadow,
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
    k0,
    out_rgba,
    out_depth,
    out_shadow,
):
    """Shade, composite front to back and box-filter the n x n samples of one pixel per thread, as
    the resolve of ``raster_tiles_kernel``: mode 0 alpha to coverage (the kept key of each sample),
    mode 1 k-buffer (the k nearest, then the tail, then the mesh), mode 2 analytic coverage (the kept
    fragment's colour, else the nearest's, over the coverage 1 - exp(-tail[.., 0]), then the mesh).
    k0: the light of shadow slot 0 (the shadow AOV's), -1 for none."""
    px, py = cuda.grid(2)
    height, width = out_depth.shape
    if px >= width or py >= height:
        return
    vis = cuda.local.array(MAX_LIGHTS, np.float64)
    persp = view[V_PERSP] > 0.0
    kcap = kbuf.shape[2]
    acc_r = 0.0
    acc_g = 0.0
    acc_b = 0.0
    acc_a = 0.0
    zmin = np.inf
    vis_front = 1.0
    znear = np.inf
    vis_near = 1.0
    for sj in range(n):
        for si in range(n):
            six = px * n + si
            siy = py * n + sj
            cr = 0.0
            cg = 0.0
            cb = 0.0
            trans = 1.0
            if mode != 1:
                # alpha to coverage: the sample's kept key (hair or mesh); analytic: the kept hair
                # fragment's, else the nearest's, and the mesh's apart
                kept = vbuf[siy, six] if mode == 0 else kbuf[siy, six, 0]
                key = kept if (mode == 0 or kept != EMPTY_KEY) else kbuf[siy, six, 1]
                ident = key_ident(key) if key != EMPTY_KEY else np.int64(-1)
                if ident >= id_base:
                    seg = ident - id_base
                    a = seg_start[seg]
                    u = _kept_parameter(seg, a, six, siy, screen, points, widths, clip, depth_row, view)
                    cr, cg, cb = shade_hair_fragment(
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
                    )
                    trans = 0.0
                    if mode == 2:  # that colour over the sample's coverage
                        depth = tail[siy, six, 0]
                        trans = math.exp(-from_fixed(depth)) if depth < SATURATED_DEPTH else 0.0
                        cover = 1.0 - trans
                        cr *= cover
                        cg *= cover
                        cb *= cover
                    z = key_z(key)
                    if key == kept:  # the depth AOV: the kept fragment's, as the CPU's
                        if k0 >= 0 and z < zmin:
                            vis_front = vis[k0]
                        zmin = min(zmin, z)
                    elif z < znear:  # (analytic: used where the pixel has no kept fragment nor mesh)
                        znear = z
                        if k0 >= 0:
                            vis_near = vis[k0]
                if mode == 0:
                    mkey = key if (ident >= 0 and ident < id_base) else EMPTY_KEY
                else:
                    mkey = mesh_buf[siy, six]
            else:
                for q in range(kcap):
                    key = kbuf[siy, six, q]
                    if key == EMPTY_KEY:
                        break
                    seg = key_ident(key) - id_base
                    fa = frag_a[siy, six, q]
                    hr, hg, hb = shade_hair_fragment(
                        seg,
                        frag_u[siy, six, q],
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
                    if q == 0:
                        z = key_z(key)
                        if k0 >= 0 and z < zmin:
                            vis_front = vis[k0]
                        zmin = min(zmin, z)
                tail_sum = from_fixed(tail[siy, six, 3])
                if tail_sum > 0.0:
                    tail_alpha = 1.0 - math.exp(-from_fixed(tail[siy, six, 4]))
                    scale = trans * tail_alpha / tail_sum
                    cr += scale * from_fixed(tail[siy, six, 0])
                    cg += scale * from_fixed(tail[siy, six, 1])
                    cb += scale * from_fixed(tail[siy, six, 2])
                    trans *= 1.0 - tail_alpha
                mkey = mesh_buf[siy, six]
            if trans > 0.0 and mkey != EMPTY_KEY:
                f = key_ident(mkey)
                b1, b2 = _kept_barycentrics(tri_screen, f, six, siy, persp)
                mr, mg, mb = shade_mesh_sample(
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
                )
                cr += trans * mr
                cg += trans * mg
                cb += trans * mb
                trans = 0.0
                z = key_z(mkey)
                if k0 >= 0 and z < zmin:
                    vis_front = vis[k0]
                zmin = min(zmin, z)
            acc_r += cr
            acc_g += cg
            acc_b += cb
            acc_a += 1.0 - trans
    if zmin == np.inf and znear < np.inf:
        zmin = znear
        vis_front = vis_near
    inv = 1.0 / (n * n)
    out_rgba[py, px, 0] = acc_r * inv
    out_rgba[py, px, 1] = acc_g * inv
    out_rgba[py, px, 2] = acc_b * inv
    out_rgba[py, px, 3] = acc_a * inv
    out_depth[py, px] = zmin
    if k0 >= 0:
        out_shadow[py, px] = vis_front
