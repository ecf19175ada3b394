"""Arc-length resampling and LOD decimation of polylines (numba kernels, parallel over curves)."""

from __future__ import annotations

import numpy as np
from numba import njit

from hairtool.kernels.frames import FASTMATH
from hairtool.kernels.threads import parallel_range

#: Curves per parallel block.
BLOCK = 64


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def _lengths_kernel_part(start, stop, worker, points, offsets, out):
    """Serial part of :func:`lengths_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_curves = len(offsets) - 1
    for blk in range(start, stop):
        for c in range(blk * BLOCK, min(num_curves, (blk + 1) * BLOCK)):
            total = 0.0
            for i in range(offsets[c] + 1, offsets[c + 1]):
                dx = float(points[i, 0]) - float(points[i - 1, 0])
                dy = float(points[i, 1]) - float(points[i - 1, 1])
                dz = float(points[i, 2]) - float(points[i - 1, 2])
                total += np.sqrt(dx * dx + dy * dy + dz * dz)
            out[c] = total


def lengths_kernel(points, offsets, out):
    """(C,) float64 arc length of each polyline; points (P,3), offsets (C+1,)."""
    parallel_range(_lengths_kernel_part, -(-(len(offsets) - 1) // BLOCK), points, offsets, out)


@njit(cache=True, fastmath=FASTMATH)
def _segment_length(points, i, ox, oy, oz, out):
    """Length of segment i -> i+1 from root-relative coordinates, in the dtype of ``out``."""
    cast = out.dtype.type
    dx = cast(points[i + 1, 0] - ox) - cast(points[i, 0] - ox)
    dy = cast(points[i + 1, 1] - oy) - cast(points[i, 1] - oy)
    dz = cast(points[i + 1, 2] - oz) - cast(points[i, 2] - oz)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True, fastmath=FASTMATH)
def _resample_kernel_part(start, stop, worker, points, offsets, out):
    """Serial part of :func:`resample_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_curves = len(offsets) - 1
    num_out = out.shape[1]
    for blk in range(start, stop):
        for c in range(blk * BLOCK, min(num_curves, (blk + 1) * BLOCK)):
            start = offsets[c]
            stop = offsets[c + 1]
            n = stop - start
            # empty curve: no root to put the samples at
            if n == 0:
                for j in range(num_out):
                    out[c, j, 0] = np.nan
                    out[c, j, 1] = np.nan
                    out[c, j, 2] = np.nan
                continue
            cast = out.dtype.type
            one = cast(1)
            zero = cast(0)
            ox = points[start, 0]
            oy = points[start, 1]
            oz = points[start, 2]
            # total length (same summation order as the walk below, so the walk ends exactly at it)
            total = zero
            for i in range(start, stop - 1):
                total += _segment_length(points, i, ox, oy, oz, out)
            # root, and every sample of a zero-length curve
            for j in range(num_out):
                out[c, j, 0] = ox
                out[c, j, 1] = oy
                out[c, j, 2] = oz
            if n == 1 or not total > zero or num_out == 1:
                continue
            # walk the segments, placing samples at arc length total * j / (S - 1)
            seg = start
            before = zero
            seg_len = _segment_length(points, seg, ox, oy, oz, out)
            step = total / cast(num_out - 1)
            for j in range(1, num_out - 1):
                target = step * cast(j)
                while before + seg_len < target and seg < stop - 2:
                    before += seg_len
                    seg += 1
                    seg_len = _segment_length(points, seg, ox, oy, oz, out)
                u = zero
                if seg_len > zero:
                    u = (target - before) / seg_len
                    u = min(max(u, zero), one)
                ax = cast(points[seg, 0] - ox)
                ay = cast(points[seg, 1] - oy)
                az = cast(points[seg, 2] - oz)
                bx = cast(points[seg + 1, 0] - ox)
                by = cast(points[seg + 1, 1] - oy)
                bz = cast(points[seg + 1, 2] - oz)
                out[c, j, 0] = (ax + u * (bx - ax)) + ox
                out[c, j, 1] = (ay + u * (by - ay)) + oy
                out[c, j, 2] = (az + u * (bz - az)) + oz
            # tip exactly
            out[c, num_out - 1, 0] = points[stop - 1, 0]
            out[c, num_out - 1, 1] = points[stop - 1, 1]
            out[c, num_out - 1, 2] = points[stop - 1, 2]


def resample_kernel(points, offsets, out):
    """Resample each polyline to S points equally spaced in arc length.

    points (P,3) float32/float64, offsets (C+1,), out (C,S,3) in the compute dtype (the
    arithmetic's dtype too, on coordinates relative to the root).  Empty curves give NaN,
    zero-length curves S roots.
    """
    parallel_range(_resample_kernel_part, -(-(len(offsets) - 1) // BLOCK), points, offsets, out)


@njit(cache=True)
def _chord_ok(points, a, j, max_dist2, cos_max, slack2):
    """Whether the chord a -> j may replace vertices a+1 .. j-1 (float64 arithmetic).

    A vertex counts as on the chord when its squared distance is at most max_dist2 + slack2 * |chord|^2
    (``slack2`` absorbs rounding, so a zero tolerance still drops exactly collinear vertices).
    """
    ax = float(points[a, 0])
    ay = float(points[a, 1])
    az = float(points[a, 2])
    vx = float(points[j, 0]) - ax
    vy = float(points[j, 1]) - ay
    vz = float(points[j, 2]) - az
    v2 = vx * vx + vy * vy + vz * vz
    # every replaced segment keeps its direction within the angle tolerance
    for i in range(a, j):
        dx = float(points[i + 1, 0]) - float(points[i, 0])
        dy = float(points[i + 1, 1]) - float(points[i, 1])
        dz = float(points[i + 1, 2]) - float(points[i, 2])
        d2 = dx * dx + dy * dy + dz * dz
        if d2 == 0.0:
            continue
        if v2 == 0.0:
            return False
        if dx * vx + dy * vy + dz * vz < cos_max * np.sqrt(d2 * v2):
            return False
    # every skipped vertex lies within the distance tolerance of the chord (segment, not line)
    for i in range(a + 1, j):
        px = float(points[i, 0]) - ax
        py = float(points[i, 1]) - ay
        pz = float(points[i, 2]) - az
        u = 0.0
        if v2 > 0.0:
            u = (px * vx + py * vy + pz * vz) / v2
            u = min(max(u, 0.0), 1.0)
        ex = px - u * vx
        ey = py - u * vy
        ez = pz - u * vz
        if ex * ex + ey * ey + ez * ez > max_dist2 + slack2 * v2:
            return False
    return True


@njit(cache=True, nogil=True)
def _decimate_kernel_part(start, stop, worker, points, offsets, max_dist, cos_max, slack2, keep):
    """Serial part of :func:`decimate_kernel`: its items (blk) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_curves = len(offsets) - 1
    max_dist2 = max_dist * max_dist
    for blk in range(start, stop):
        for c in range(blk * BLOCK, min(num_curves, (blk + 1) * BLOCK)):
            start = offsets[c]
            stop = offsets[c + 1]
            if stop <= start:
                continue
            for i in range(start, stop):
                keep[i] = False
            keep[start] = True
            keep[stop - 1] = True
            # extend the chord from the last kept vertex while it stays within tolerance
            a = start
            while a < stop - 1:
                best = a + 1
                j = a + 2
                while j < stop and _chord_ok(points, a, j, max_dist2, cos_max, slack2):
                    best = j
                    j += 1
                keep[best] = True
                a = best


def decimate_kernel(points, offsets, max_dist, cos_max, slack2, keep):
    """Greedy LOD decimation: keep (P,) bool, True for kept vertices (roots and tips always).

    points (P,3), offsets (C+1,), max_dist absolute, cos_max cosine of the angle tolerance,
    slack2 squared relative rounding slack of the distance test.
    """
    parallel_range(
        _decimate_kernel_part,
        -(-(len(offsets) - 1) // BLOCK),
        points,
        offsets,
        max_dist,
        cos_max,
        slack2,
        keep,
    )
