"""Rasterize triangles in UV space into a square texture, and dilate it (numba kernels).

Conventions shared with :mod:`hairtool.maps`, which validates and prepares the inputs:

- Pixel space: x = u * R, y = (1 - v) * R, so row 0 is v = 1 (the top of the image) and texel
  (row, col) has its centre at x = col + 0.5, y = row + 0.5.
- Corners are snapped to fixed point, ``SUBPIXEL`` steps per texel, and every inside test is
  done in int64, so an edge shared by two triangles gives exactly opposite edge values in
  both and the tie rule below is exact.
- Tie rule (top-left, as Direct3D/OpenGL): a texel centre on an edge belongs to the triangle
  for which that edge is a *top* edge (horizontal, with the triangle below it) or a *left*
  edge. With every triangle oriented so that its edge functions are positive inside, an edge
  a->b is top-left iff ``dy < 0 or (dy == 0 and dx > 0)`` (d = b - a, y down). A shared edge is
  walked in opposite directions by its two triangles, so exactly one owns it; the same
  holds at shared vertices. Result: a mesh without overlaps covers every texel centre inside
  its UV footprint exactly once.
- Overlaps (stacked or mirrored shells): the lowest triangle index wins.
"""

from __future__ import annotations

import numba as nb

from hairtool.kernels.threads import parallel_range

#: Fixed-point steps per texel (8 bits of subpixel precision, as GPU rasterizers use).
SUBPIXEL = 256


@nb.njit(cache=True)
def _edge(ax, ay, bx, by, px, py):
    """Edge function of a->b at p (int64): > 0 on the inside of a positively oriented triangle."""
    return (bx - ax) * (py - ay) - (by - ay) * (px - ax)


@nb.njit(cache=True)
def _owns(ax, ay, bx, by):
    """Whether edge a->b is a top or left edge (owns the texel centres lying on it)."""
    dx = bx - ax
    dy = by - ay
    return dy < 0 or (dy == 0 and dx > 0)


@nb.njit(cache=True, nogil=True)
def _rasterize_uv_kernel_part(
    start, stop, worker, xy, corner_values, col_lo, col_hi, row_offsets, row_faces, image, coverage
):
    """Serial part of :func:`rasterize_uv_kernel`: its items (row) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    num_channels = image.shape[2]
    half = SUBPIXEL // 2
    for row in range(start, stop):
        py = row * SUBPIXEL + half
        for k in range(row_offsets[row], row_offsets[row + 1]):
            f = row_faces[k]
            ax, ay = xy[f, 0, 0], xy[f, 0, 1]
            bx, by = xy[f, 1, 0], xy[f, 1, 1]
            cx, cy = xy[f, 2, 0], xy[f, 2, 1]
            # twice the area, and which of the three edges own their texel centres
            area2 = float(_edge(ax, ay, bx, by, cx, cy))
            own_bc = _owns(bx, by, cx, cy)
            own_ca = _owns(cx, cy, ax, ay)
            own_ab = _owns(ax, ay, bx, by)
            for col in range(col_lo[f], col_hi[f] + 1):
                # first (lowest-index) triangle wins where triangles overlap
                if coverage[row, col] != 0.0:
                    continue
                px = col * SUBPIXEL + half
                # inside test, exact in int64, ties by the top-left rule
                e_bc = _edge(bx, by, cx, cy, px, py)
                if e_bc < 0 or (e_bc == 0 and not own_bc):
                    continue
                e_ca = _edge(cx, cy, ax, ay, px, py)
                if e_ca < 0 or (e_ca == 0 and not own_ca):
                    continue
                e_ab = _edge(ax, ay, bx, by, px, py)
                if e_ab < 0 or (e_ab == 0 and not own_ab):
                    continue
                # barycentric interpolation, written so a constant triangle gives its value exactly
                wb = e_ca / area2
                wc = e_ab / area2
                for c in range(num_channels):
                    va = corner_values[f, 0, c]
                    image[row, col, c] = (
                        va + wb * (corner_values[f, 1, c] - va) + wc * (corner_values[f, 2, c] - va)
                    )
                coverage[row, col] = 1.0


def rasterize_uv_kernel(xy, corner_values, col_lo, col_hi, row_offsets, row_faces, image, coverage):
    """Fill the texels whose centres lie inside each triangle.

    xy (F,3,2) int64 fixed-point pixel coordinates, positively oriented (edge functions > 0
    inside, zero-area triangles removed); corner_values (F,3,K) float64; col_lo/col_hi (F,)
    int64 inclusive column range of each triangle's bounding box (clipped to the image);
    row_offsets (R+1,) int64 and row_faces (M,) int64: the triangles whose bounding box spans
    each row, ascending. Writes image (R,R,K) float32 and coverage (R,R) float32 (1 covered),
    which must start at 0. Parallel over rows: each row is written by one thread only.
    """
    parallel_range(
        _rasterize_uv_kernel_part,
        image.shape[0],
        xy,
        corner_values,
        col_lo,
        col_hi,
        row_offsets,
        row_faces,
        image,
        coverage,
    )


@nb.njit(cache=True, nogil=True)
def _dilate_step_kernel_part(start, stop, worker, src, src_filled, dst, dst_filled):
    """Serial part of :func:`dilate_step_kernel`: its items (row) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    height, width, num_channels = src.shape
    for row in range(start, stop):
        for col in range(width):
            # filled texels stay as they are
            if src_filled[row, col]:
                for c in range(num_channels):
                    dst[row, col, c] = src[row, col, c]
                dst_filled[row, col] = 1
                continue
            # count the filled neighbours
            n = 0
            for r in range(max(row - 1, 0), min(row + 2, height)):
                for q in range(max(col - 1, 0), min(col + 2, width)):
                    n += src_filled[r, q]
            if n == 0:
                for c in range(num_channels):
                    dst[row, col, c] = src[row, col, c]
                dst_filled[row, col] = 0
                continue
            # their mean, channel by channel (in float64, neighbours in row-major order)
            for c in range(num_channels):
                total = 0.0
                for r in range(max(row - 1, 0), min(row + 2, height)):
                    for q in range(max(col - 1, 0), min(col + 2, width)):
                        if src_filled[r, q]:
                            total += src[r, q, c]
                dst[row, col, c] = total / n
            dst_filled[row, col] = 1


def dilate_step_kernel(src, src_filled, dst, dst_filled):
    """One dilation step: every unfilled texel with a filled 8-neighbour gets their mean.

    src (H,W,K) float32, src_filled (H,W) uint8; writes dst (H,W,K) float32 and dst_filled
    (H,W) uint8 (filled texels are copied). Parallel over rows: each row of dst is written by
    one thread, reading src only.
    """
    parallel_range(_dilate_step_kernel_part, src.shape[0], src, src_filled, dst, dst_filled)
