"""CUDA kernels of the animated preview (numba-cuda): child interpolation, tessellation with
rotation-minimizing frames, and the gathers and bounds around them.

As :mod:`hairtool.kernels.cuda_raster`, the per-sample math is the CPU kernels' own, compiled for the
GPU from the same Python functions (:func:`hairtool.kernels.cuda_shared.device`):

- :func:`interpolate_kernel`: one thread per (child, sample); its coordinate is
  :func:`hairtool.kernels.interpolate.guide_term` of its three guides plus
  :func:`~hairtool.kernels.interpolate.clump_term`, the deviation summed over the modes in the CPU
  kernel's order (the CPU kernel runs the same two functions inlined in its vectorized row loops);
- :func:`tessellate_kernel` (:func:`tessellate_points_kernel` without frames): one thread per curve
  running the CPU's general path (:func:`hairtool.kernels.tessellate._tessellate_curve`: B-spline
  spans, tangents, vanishing derivatives, double-reflection frames), the CPU's vectorized float32
  lane batches left out (they compute the same values by another loop order);
- :func:`gather_rows_kernel`: the pinned ends' repeated points; :func:`scale_widths_kernel`: a
  continuous LOD's widths (the level's at unit multiplier, scaled per strand);
- :func:`bounds_kernel`: the finite min/max of the points (the light views frame the scene's box).
"""

from __future__ import annotations

import math

import numpy as np

from hairtool.kernels import interpolate as _ip
from hairtool.kernels import tessellate as _ts
from hairtool.kernels.cuda_shared import cuda, device

KERNEL = {"cache": True}

guide_term = device(_ip.guide_term)
clump_term = device(_ip.clump_term)
tessellate_curve = device(_ts._tessellate_curve)

#: Threads per block of :func:`bounds_kernel` (its shared memory holds one box per thread).
BOUNDS_BLOCK = 256


@cuda.jit(**KERNEL)
def interpolate_kernel(
    guide_p,
    guide_t,
    guide_n,
    guide_b,
    clump_p,
    clump_n,
    clump_b,
    child_guides,
    child_weights,
    child_offsets,
    child_clump,
    clump_uv,
    clump_delta_local,
    clump_frame0,
    profile,
    combination,
    deviation,
    envelope,
    modes_table,
    guide_length,
    width_root,
    width_scale,
    width_profile,
    out_points,
    out_widths,
):
    """out_points (N,S,3) and out_widths (N,S) of every child, one thread per (child, sample);
    arguments as :func:`hairtool.kernels.interpolate.interpolate_kernel` (no scratch)."""
    i = cuda.grid(1)
    n_samples = out_points.shape[1]
    c = i // n_samples
    if c >= out_points.shape[0]:
        return
    s = i - c * n_samples
    alpha = combination[c]
    beta = 1.0 - alpha
    g0, g1, g2 = child_guides[c, 0], child_guides[c, 1], child_guides[c, 2]
    w0, w1, w2 = child_weights[c, 0], child_weights[c, 1], child_weights[c, 2]
    length = w0 * guide_length[g0] + w1 * guide_length[g1] + w2 * guide_length[g2]
    m0, m1, m2 = w0 * beta, w1 * beta, w2 * beta
    mt0, mt1, mt2 = m0 * child_offsets[c, 0, 0], m1 * child_offsets[c, 1, 0], m2 * child_offsets[c, 2, 0]
    mn0, mn1, mn2 = m0 * child_offsets[c, 0, 1], m1 * child_offsets[c, 1, 1], m2 * child_offsets[c, 2, 1]
    mb0, mb1, mb2 = m0 * child_offsets[c, 0, 2], m1 * child_offsets[c, 1, 2], m2 * child_offsets[c, 2, 2]
    k = child_clump[c]
    ux = alpha * clump_uv[c, 0]
    uy = alpha * clump_uv[c, 1]
    dx, dy, dz = clump_delta_local[c, 0], clump_delta_local[c, 1], clump_delta_local[c, 2]
    u = 0.0
    v = 0.0
    for m in range(modes_table.shape[0]):
        e = envelope[s] * modes_table[m, s]
        u += (deviation[c, m, 0] * length) * e
        v += (deviation[c, m, 1] * length) * e
    for a in range(3):
        da = alpha * (dx * clump_frame0[k, 0, a] + dy * clump_frame0[k, 1, a] + dz * clump_frame0[k, 2, a])
        s0 = guide_term(
            m0,
            mt0,
            mn0,
            mb0,
            w0,
            u,
            v,
            guide_p[g0, a, s],
            guide_t[g0, a, s],
            guide_n[g0, a, s],
            guide_b[g0, a, s],
        )
        s1 = guide_term(
            m1,
            mt1,
            mn1,
            mb1,
            w1,
            u,
            v,
            guide_p[g1, a, s],
            guide_t[g1, a, s],
            guide_n[g1, a, s],
            guide_b[g1, a, s],
        )
        s2 = guide_term(
            m2,
            mt2,
            mn2,
            mb2,
            w2,
            u,
            v,
            guide_p[g2, a, s],
            guide_t[g2, a, s],
            guide_n[g2, a, s],
            guide_b[g2, a, s],
        )
        sc = clump_term(alpha, clump_p[k, a, s], da, profile[s], ux, uy, clump_n[k, a, s], clump_b[k, a, s])
        out_points[c, s, a] = (s0 + s1) + (s2 + sc)
    out_widths[c, s] = width_root * width_scale[c] * width_profile[s]


@cuda.jit(**KERNEL)
def tessellate_kernel(
    points,
    offsets,
    basis,
    out_offsets,
    weights,
    dweights,
    k,
    pin_ends,
    linear_as_bspline,
    fallback,
    reference,
    root_normals,
    consts,
    out_points,
    out_tangents,
    out_normals,
    out_binormals,
):
    """Tessellate curve c per thread, with rotation-minimizing frames:
    :func:`hairtool.kernels.tessellate._tessellate_curve`'s general path (arguments as
    :func:`hairtool.kernels.tessellate.tessellate_kernel`). Without frames:
    :func:`tessellate_points_kernel` (a real GPU takes no ``None`` argument; the simulator does)."""
    c = cuda.grid(1)
    if c >= basis.shape[0]:
        return
    tessellate_curve(
        c,
        points,
        offsets,
        basis,
        out_offsets,
        weights,
        dweights,
        k,
        pin_ends,
        linear_as_bspline,
        fallback,
        reference,
        root_normals,
        consts,
        None,
        0,
        out_points,
        out_tangents,
        out_normals,
        out_binormals,
    )


@cuda.jit(**KERNEL)
def tessellate_points_kernel(
    points,
    offsets,
    basis,
    out_offsets,
    weights,
    dweights,
    k,
    pin_ends,
    linear_as_bspline,
    fallback,
    reference,
    root_normals,
    consts,
    out_points,
    out_tangents,
):
    """:func:`tessellate_kernel` without frames: points and tangents only (the frame code is
    dropped before typing, as on the CPU)."""
    c = cuda.grid(1)
    if c >= basis.shape[0]:
        return
    tessellate_curve(
        c,
        points,
        offsets,
        basis,
        out_offsets,
        weights,
        dweights,
        k,
        pin_ends,
        linear_as_bspline,
        fallback,
        reference,
        root_normals,
        consts,
        None,
        0,
        out_points,
        out_tangents,
        None,
        None,
    )


@cuda.jit(**KERNEL)
def gather_rows_kernel(src, index, out):
    """out[i, :] = src[index[i], :] for (N, 3) rows."""
    i = cuda.grid(1)
    if i < index.shape[0]:
        j = index[i]
        out[i, 0] = src[j, 0]
        out[i, 1] = src[j, 1]
        out[i, 2] = src[j, 2]


@cuda.jit(**KERNEL)
def scale_widths_kernel(unit, multiplier, per_curve, out):
    """out[i] = unit[i] * multiplier[i // per_curve] (float32): tessellated widths at unit multiplier
    scaled per strand (a continuous LOD's blend); every strand has ``per_curve`` samples."""
    i = cuda.grid(1)
    if i < out.shape[0]:
        out[i] = unit[i] * multiplier[i // per_curve]


@cuda.jit(**KERNEL)
def bounds_kernel(points, out):
    """out (6,) float32 = (min x, y, z, max x, y, z) of the finite rows of points (N, 3), starting
    from out's values (+inf, -inf to start): a block's boxes in shared memory, folded by a
    tree, then one atomic min/max per block and axis (min and max are exact in any order). Launch
    with a power of two of threads per block, at most BOUNDS_BLOCK."""
    i = cuda.grid(1)
    t = cuda.threadIdx.x
    box = cuda.shared.array((6, BOUNDS_BLOCK), np.float32)
    for a in range(3):
        box[a, t] = np.inf
        box[3 + a, t] = -np.inf
    if i < points.shape[0]:
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
            box[0, t] = x
            box[1, t] = y
            box[2, t] = z
            box[3, t] = x
            box[4, t] = y
            box[5, t] = z
    cuda.syncthreads()
    stride = cuda.blockDim.x // 2  # a tree over the block (a power of two <= BOUNDS_BLOCK threads)
    while stride > 0:
        if t < stride:
            for a in range(3):
                box[a, t] = min(box[a, t], box[a, t + stride])
                box[3 + a, t] = max(box[3 + a, t], box[3 + a, t + stride])
        cuda.syncthreads()
        stride //= 2
    if t == 0:
        for a in range(3):
            cuda.atomic.min(out, a, box[a, 0])
            cuda.atomic.max(out, 3 + a, box[3 + a, 0])
