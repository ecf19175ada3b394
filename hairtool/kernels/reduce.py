"""Small reductions over point arrays that numpy does slowly on (P, 3) layouts."""

from __future__ import annotations

import numba as nb
import numpy as np

from hairtool.kernels.threads import parallel_range


def finite_bounds(points):
    """(lo (3,), hi (3,), n_finite) over the rows of points (P, 3) whose coordinates are all finite.

    The kernel always gets a read-only view: arrays read from USD are read-only and numba compiles a
    signature per writeability, so one signature serves every caller."""
    view = points.view()
    view.flags.writeable = False
    return _finite_bounds(view)


@nb.njit(cache=True)
def _finite_bounds(points):
    """:func:`finite_bounds` of a read-only (P, 3) array."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    n = 0
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        # skip rows with NaN/inf
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        n += 1
        lo[0] = min(lo[0], x)
        lo[1] = min(lo[1], y)
        lo[2] = min(lo[2], z)
        hi[0] = max(hi[0], x)
        hi[1] = max(hi[1], y)
        hi[2] = max(hi[2], z)
    return lo, hi, n


@nb.njit(cache=True, nogil=True)
def _polyline_lengths_part(start, stop, worker, points, offsets, out):
    """Serial part of :func:`polyline_lengths`: its items (c) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for c in range(start, stop):
        total = 0.0
        for i in range(offsets[c] + 1, offsets[c + 1]):
            dx = np.float64(points[i, 0]) - points[i - 1, 0]
            dy = np.float64(points[i, 1]) - points[i - 1, 1]
            dz = np.float64(points[i, 2]) - points[i - 1, 2]
            total += np.sqrt(dx * dx + dy * dy + dz * dz)
        out[c] = total


def polyline_lengths(points, offsets, out):
    """out[c] = length of the polyline points[offsets[c]:offsets[c+1]] (float64), parallel over curves."""
    parallel_range(_polyline_lengths_part, offsets.shape[0] - 1, points, offsets, out, grain=64)
