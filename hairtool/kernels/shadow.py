"""Shadow-map lookups (numba): percentage-closer filtering, plain or absorption-weighted.

A shadow map (R, R) float32 holds, per texel, the light-view depth of the nearest occluder (hair
or mesh; +inf where nothing is). It is rendered by
:func:`hairtool.kernels.raster_hair.shadow_depth_tiles_kernel` with the light's own camera.

PCF: a point p projects to texel coordinates (u, v) and light depth z. Each of the ``taps``
offsets (a Vogel disk of radius ``radius`` texels, centre first) reads one texel's occluder depth
z_occ; the tap is occluded when ``d = z - z_occ - bias > 0``. Plain PCF counts occluded taps;
absorption-weighted PCF (translucent hair) weighs each by ``1 - exp(-sigma_a d)``, d the depth
behind the first occluder (sigma_a d clamped at ``ABSORBED``; exp by :func:`exp_neg`).
Visibility = 1 - (weighted occluded taps) / taps, in [0, 1]. A point
outside the map, or behind no occluder, is lit.

``params`` (PARAM_FIELDS,) float64 per light: [1 perspective / 0 orthographic, constant bias,
bias per unit depth (perspective texels grow with depth), radius (texels), sigma_a (0: plain),
texel size (world) constant and per unit depth].

A surface seen at a grazing angle by the light would shadow itself inside the PCF disk (at 60
degrees, a lit plane read 0.84 visible on average, at 75 degrees 0.65): a receiver with a normal is
looked up from a point moved off its surface, toward the light, by the disk's radius plus one texel
(:func:`receiver_offset`), which keeps the whole disk in front of the plane at every angle. Hair has
no normal and keeps the plain lookup (its self-shadowing is wanted).

``taps`` (T, 2) float64 are the offsets already scaled to texels (``pcf_taps(T) * radius``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hairtool.kernels.threads import parallel_range

#: numba options. Kernels run without reference counting (``_nrt=False``: they allocate nothing, every
#: buffer comes from the wrapper) and the small helpers of their inner loops are inlined into them
#: (a call passing arrays costs ~100 ns in numba: every array travels as an exploded struct and is
#: reference counted). Division by zero gives inf/nan as in numpy, not an exception.
INLINE = {"cache": True, "error_model": "numpy", "_nrt": False, "forceinline": True}
CALL = {"cache": True, "error_model": "numpy", "_nrt": False}
KERNEL = {"cache": True, "parallel": True, "error_model": "numpy", "_nrt": False}
RANGE = {"cache": True, "nogil": True, "error_model": "numpy", "_nrt": False}  # as shade.RANGE

PARAM_FIELDS = 7
P_PERSP, P_BIAS0, P_BIAS1, P_RADIUS, P_SIGMA, P_TEXEL0, P_TEXEL1 = range(PARAM_FIELDS)

#: Receivers with a normal (meshes) are looked up this many texels beyond the PCF radius off their
#: surface (normal-offset shadows, :func:`receiver_offset`).
NORMAL_OFFSET_TEXELS = 1.0

#: sigma_a * depth past which an absorption-weighted tap counts as fully occluded (exp(-9) = 1.2e-4).
ABSORBED = 9.0

#: Golden angle (radians) of the Vogel disk.
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def pcf_taps(taps: int) -> np.ndarray:
    """(taps, 2) float64 offsets in units of the PCF radius: a Vogel (golden-angle) disk.

    Tap 0 is the centre, so one tap is a plain shadow test; the others fill the unit disk evenly
    at radius sqrt(i / (taps - 1)). Deterministic: the same count gives the same pattern.
    """
    taps = int(taps)
    if not 1 <= taps <= 36:
        raise ValueError(f"PCF taps must be 1..36, got {taps}")
    out = np.zeros((taps, 2))
    for i in range(1, taps):
        radius = math.sqrt(i / (taps - 1))
        angle = i * GOLDEN_ANGLE
        out[i] = radius * math.cos(angle), radius * math.sin(angle)
    return out


#: 2^-k for k = 0..63 (a table: ``math.ldexp`` costs more than the whole polynomial).
_INV_POW2 = np.array([2.0**-k for k in range(64)])


@njit(**INLINE)
def exp_neg(x):
    """exp(-x) for 0 <= x <= ABSORBED, to a relative 3e-6: 2^-k * 2^-f, with 2^-f on [0, 1) by its
    Taylor polynomial of degree 7 (libm exp plus the branch it needs cost ~3x more in the PCF loop)."""
    y = x * 1.4426950408889634
    k = int(y)
    f = y - k
    p = 1.0 + f * (
        -0.6931471805599453
        + f
        * (
            0.2402265069591007
            + f
            * (
                -0.05550410866482158
                + f
                * (
                    0.009618129107628477
                    + f * (-0.0013333558146428443 + f * (0.00015403530393381606 - f * 1.525273380405984e-05))
                )
            )
        )
    )
    return p * _INV_POW2[k]


@njit(**INLINE)
def receiver_offset(depth_row, params, px, py, pz, nx, ny, nz):
    """Point p of a surface with unit normal n moved along n, toward the light, by (PCF radius +
    NORMAL_OFFSET_TEXELS) texels at p's depth: where the lookup of a receiver with a normal is made.

    A point at height o above a plane tilted by theta to the light is o / cos(theta) in front of the
    plane along the light, and the plane rises by R tan(theta) across a disk of radius R: o >= R keeps
    every tap in front of it whatever theta (the depth bias then only covers the map's quantization).
    """
    depth = -(depth_row[0] * px + depth_row[1] * py + depth_row[2] * pz + depth_row[3])
    texel = params[P_TEXEL0] + params[P_TEXEL1] * max(depth, 0.0)
    o = (params[P_RADIUS] + NORMAL_OFFSET_TEXELS) * texel
    # the light looks along -depth_row[:3]: turn n toward it
    if nx * depth_row[0] + ny * depth_row[1] + nz * depth_row[2] < 0.0:
        o = -o
    return px + o * nx, py + o * ny, pz + o * nz


@njit(**INLINE)
def pcf_visibility(smap, clip, depth_row, params, taps, px, py, pz):
    """Visibility in [0, 1] of world point p from one light (see the module docstring)."""
    res = smap.shape[0]
    cx = clip[0, 0] * px + clip[0, 1] * py + clip[0, 2] * pz + clip[0, 3]
    cy = clip[1, 0] * px + clip[1, 1] * py + clip[1, 2] * pz + clip[1, 3]
    cw = clip[3, 0] * px + clip[3, 1] * py + clip[3, 2] * pz + clip[3, 3]
    occluded = 0.0
    ntaps = taps.shape[0]
    if cw > 0.0:
        depth = -(depth_row[0] * px + depth_row[1] * py + depth_row[2] * pz + depth_row[3])
        u = (cx / cw + 1.0) * 0.5 * res
        v = (1.0 - cy / cw) * 0.5 * res
        limit = depth - (params[P_BIAS0] + params[P_BIAS1] * depth)
        sigma = params[P_SIGMA]
        if sigma <= 0.0:
            # plain PCF: count the occluded taps
            for k in range(ntaps):
                fu = u + taps[k, 0]
                fv = v + taps[k, 1]
                if fu < 0.0 or fv < 0.0 or fu >= res or fv >= res:
                    continue
                # d = depth - bias - z_occ: how far behind the first occluder
                if limit - smap[int(fv), int(fu)] > 0.0:
                    occluded += 1.0
        else:
            # absorption-weighted: 1 - exp(-sigma_a d) per tap, branch-free (d <= 0 weighs 0); past
            # sigma_a d = ABSORBED the weight is 1 - exp(-ABSORBED) = 0.99988
            for k in range(ntaps):
                fu = u + taps[k, 0]
                fv = v + taps[k, 1]
                if fu < 0.0 or fv < 0.0 or fu >= res or fv >= res:
                    continue
                x = min(sigma * max(limit - smap[int(fv), int(fu)], 0.0), ABSORBED)
                occluded += 1.0 - exp_neg(x)
    return 1.0 - occluded / ntaps


@njit(**RANGE)
def _vertex_visibility_kernel_part(
    start, stop, worker, points, smap, clip, depth_row, params, taps, slot, out
):
    """Serial part of :func:`vertex_visibility_kernel`: its items (i) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for i in range(start, stop):
        out[i, slot] = pcf_visibility(
            smap, clip, depth_row, params, taps, points[i, 0], points[i, 1], points[i, 2]
        )


def vertex_visibility_kernel(points, smap, clip, depth_row, params, taps, slot, out):
    """out[:, slot] = visibility of every point (S, 3) from one light. Parallel over points."""
    parallel_range(
        _vertex_visibility_kernel_part,
        points.shape[0],
        points,
        smap,
        clip,
        depth_row,
        params,
        taps,
        slot,
        out,
        grain=1024,
    )


@njit(**RANGE)
def _points_visibility_kernel_part(start, stop, worker, points, smap, clip, depth_row, params, taps, out):
    """Serial part of :func:`points_visibility_kernel`: its items (i) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for i in range(start, stop):
        out[i] = pcf_visibility(smap, clip, depth_row, params, taps, points[i, 0], points[i, 1], points[i, 2])


def points_visibility_kernel(points, smap, clip, depth_row, params, taps, out):
    """(N,) visibility of points (N, 3) from one light (for tests and tools)."""
    parallel_range(
        _points_visibility_kernel_part,
        points.shape[0],
        points,
        smap,
        clip,
        depth_row,
        params,
        taps,
        out,
        grain=1024,
    )
