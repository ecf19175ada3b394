"""Final-hair interpolation kernel: multi-strand + clump + combination + deviations + widths."""

from __future__ import annotations

import numba as nb
import numpy as np

from hairtool.kernels.scratch import thread_rows
from hairtool.kernels.threads import parallel_range


def to_soa(a: np.ndarray) -> np.ndarray:
    """(C, S, 3) -> (C, 3, S) contiguous float64: the kernel's layout of guide and clump shapes
    (each component a contiguous row along the length, so the per-sample loops vectorize)."""
    return np.ascontiguousarray(np.asarray(a, np.float64).transpose(0, 2, 1))


def make_scratch(num_samples: int) -> np.ndarray:
    """The kernel's per-thread scratch: (threads, 6, S') float64, rows deviation u, v and x, y, z.

    S' is S rounded up to whole 64-byte cache lines and the sixth row is an unused gap, so no
    cache line holds two threads' rows (false sharing made two threads slower than one at S = 4).
    """
    per_line = 8
    padded = -(-max(num_samples, 1) // per_line) * per_line
    return np.zeros((thread_rows(), 6, padded), np.float64)


@nb.njit(cache=True, fastmath=True, _nrt=False, inline="always")
def guide_term(m, mt, mn, mb, w, u, v, p, t, n, b):
    """One guide's share of a child's coordinate at a sample: m (p + o_t T) + (m o_n + w du) N +
    (m o_b + w dv) B, with m = w (1 - combination) and mt, mn, mb = m o (the kernels' inner sum;
    the CPU kernel inlines it into its vectorized row loops, the GPU kernel calls its device twin)."""
    return (m * p + mt * t) + ((mn + w * u) * n + (mb + w * v) * b)


@nb.njit(cache=True, fastmath=True, _nrt=False, inline="always")
def clump_term(alpha, cp, da, prof, ux, uy, cn, cb):
    """The clump's share of a child's coordinate at a sample: alpha c + alpha delta + r (u N + v B)."""
    return (alpha * cp + da) + prof * (ux * cn + uy * cb)


@nb.njit(cache=True, nogil=True, fastmath=True, _nrt=False)
def _interpolate_kernel_part(
    start,
    stop,
    worker,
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
    scratch,
    out_points,
    out_widths,
):
    """Serial part of :func:`interpolate_kernel`: its items (c) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    n_samples = out_points.shape[1]
    n_modes = modes_table.shape[0]
    for c in range(start, stop):
        tid = worker
        du = scratch[tid, 0]
        dv = scratch[tid, 1]
        alpha = combination[c]
        beta = 1.0 - alpha
        g0, g1, g2 = child_guides[c, 0], child_guides[c, 1], child_guides[c, 2]
        w0, w1, w2 = child_weights[c, 0], child_weights[c, 1], child_weights[c, 2]
        # the child's length: the weighted guide lengths
        length = w0 * guide_length[g0] + w1 * guide_length[g1] + w2 * guide_length[g2]
        m0, m1, m2 = w0 * beta, w1 * beta, w2 * beta
        mt0, mt1, mt2 = m0 * child_offsets[c, 0, 0], m1 * child_offsets[c, 1, 0], m2 * child_offsets[c, 2, 0]
        mn0, mn1, mn2 = m0 * child_offsets[c, 0, 1], m1 * child_offsets[c, 1, 1], m2 * child_offsets[c, 2, 1]
        mb0, mb1, mb2 = m0 * child_offsets[c, 0, 2], m1 * child_offsets[c, 1, 2], m2 * child_offsets[c, 2, 2]
        # clump: centre curve + 2D offset in the centre's frame x radius profile + root correction
        k = child_clump[c]
        ux = alpha * clump_uv[c, 0]
        uy = alpha * clump_uv[c, 1]
        dx, dy, dz = clump_delta_local[c, 0], clump_delta_local[c, 1], clump_delta_local[c, 2]
        # deviation along the length: L s^power sum_m (a_m, b_m) sin_m(s)
        for s in range(n_samples):
            du[s] = 0.0
            dv[s] = 0.0
        for m in range(n_modes):
            am = deviation[c, m, 0] * length
            bm = deviation[c, m, 1] * length
            for s in range(n_samples):
                e = envelope[s] * modes_table[m, s]
                du[s] += am * e
                dv[s] += bm * e
        for a in range(3):
            acc = scratch[tid, 2 + a]
            da = alpha * (
                dx * clump_frame0[k, 0, a] + dy * clump_frame0[k, 1, a] + dz * clump_frame0[k, 2, a]
            )
            p0, t0, n0, b0 = guide_p[g0, a], guide_t[g0, a], guide_n[g0, a], guide_b[g0, a]
            p1, t1, n1, b1 = guide_p[g1, a], guide_t[g1, a], guide_n[g1, a], guide_b[g1, a]
            p2, t2, n2, b2 = guide_p[g2, a], guide_t[g2, a], guide_n[g2, a], guide_b[g2, a]
            cp, cn, cb = clump_p[k, a], clump_n[k, a], clump_b[k, a]
            for s in range(n_samples):
                u = du[s]
                v = dv[s]
                s0 = guide_term(m0, mt0, mn0, mb0, w0, u, v, p0[s], t0[s], n0[s], b0[s])
                s1 = guide_term(m1, mt1, mn1, mb1, w1, u, v, p1[s], t1[s], n1[s], b1[s])
                s2 = guide_term(m2, mt2, mn2, mb2, w2, u, v, p2[s], t2[s], n2[s], b2[s])
                sc = clump_term(alpha, cp[s], da, profile[s], ux, uy, cn[s], cb[s])
                acc[s] = (s0 + s1) + (s2 + sc)
        ax = scratch[tid, 2]
        ay = scratch[tid, 3]
        az = scratch[tid, 4]
        ws = width_root * width_scale[c]
        for s in range(n_samples):
            out_points[c, s, 0] = ax[s]
            out_points[c, s, 1] = ay[s]
            out_points[c, s, 2] = az[s]
            out_widths[c, s] = ws * width_profile[s]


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
    scratch,
    out_points,
    out_widths,
):
    """Write S points and widths per child (parallel over children; each child writes its own rows).

    guide_p/t/n/b (G,3,S) float64: resampled guide shapes and frames, one row per component
    (:func:`to_soa`); clump_p/n/b (K,3,S) likewise for clump centres. child_guides (N,3) int,
    child_weights (N,3), child_offsets (N,3,3): the child root offset from each guide's root in
    that guide's rest root frame (T, N, B components). child_clump (N,), clump_uv (N,2) offset in
    the centre frame, clump_delta_local (N,3) root correction in the centre's root frame,
    clump_frame0 (K,3,3) the centres' root frames (rows T, N, B), profile (S,) clump radius scale
    along the length. combination (N,). deviation (N,M,2), envelope (S,) = s^power, modes_table
    (M,S), guide_length (G,). width_root scalar, width_scale (N,), width_profile (S,). scratch
    (threads,6,S' >= S) float64 (:func:`make_scratch`). out_points (N,S,3), out_widths (N,S).

    Per child and sample, with alpha the combination, m_j = w_j (1 - alpha) and (du, dv) the
    deviation at s, the point is

        sum_j [ m_j p_j + m_j o_t,j T_j + (m_j o_n,j + w_j du) N_j + (m_j o_b,j + w_j dv) B_j ]
        + alpha (c + r (u N_c + v B_c) + delta)

    Every loop over the samples reads contiguous rows, so LLVM vectorizes it (about a third less
    time than a loop over samples with the three components inside); the sums are written as
    balanced trees (a chain of 15 dependent multiply-adds is latency-bound). A child's x, y, z
    rows go to this thread's scratch and are interleaved into out_points at the end. The arithmetic
    is float64 whatever the type of the per-child data and outputs (rounded once, on store).
    """
    parallel_range(
        _interpolate_kernel_part,
        out_points.shape[0],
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
        scratch,
        out_points,
        out_widths,
        grain=64,
    )


@nb.njit(cache=True, nogil=True, _nrt=False)
def _rest_offsets_kernel_part(
    start,
    stop,
    worker,
    root_position,
    guide_indices,
    guide_root,
    guide_frame,
    clump_id,
    clump_uv,
    centre_root,
    centre_frame,
    out_offsets,
    out_delta,
):
    """Serial part of :func:`rest_offsets_kernel`: its items (c) ``start:stop``."""
    for c in range(start, stop):
        rx = np.float64(root_position[c, 0])
        ry = np.float64(root_position[c, 1])
        rz = np.float64(root_position[c, 2])
        for j in range(3):
            g = guide_indices[c, j]
            dx = rx - guide_root[g, 0]
            dy = ry - guide_root[g, 1]
            dz = rz - guide_root[g, 2]
            for a in range(3):
                out_offsets[c, j, a] = (
                    dx * guide_frame[g, a, 0] + dy * guide_frame[g, a, 1] + dz * guide_frame[g, a, 2]
                )
        k = clump_id[c]
        u = np.float64(clump_uv[c, 0])
        v = np.float64(clump_uv[c, 1])
        px = centre_root[k, 0] + u * centre_frame[k, 1, 0] + v * centre_frame[k, 2, 0]
        py = centre_root[k, 1] + u * centre_frame[k, 1, 1] + v * centre_frame[k, 2, 1]
        pz = centre_root[k, 2] + u * centre_frame[k, 1, 2] + v * centre_frame[k, 2, 2]
        dx = rx - px
        dy = ry - py
        dz = rz - pz
        for a in range(3):
            out_delta[c, a] = (
                dx * centre_frame[k, a, 0] + dy * centre_frame[k, a, 1] + dz * centre_frame[k, a, 2]
            )


def rest_offsets_kernel(
    root_position, guide_indices, guide_root, guide_frame, clump_id, clump_uv, centre_root, centre_frame
):
    """The rest pose's per-child tables, parallel over children (each child writes its own rows).

    root_position (N,3) the children's roots; guide_indices (N,3); guide_root (G,3) float64 and
    guide_frame (G,3,3) float64 the guides' rest root points and frames (rows T, N, B);
    clump_id (N,), clump_uv (N,2) the offset in the clump centre's frame; centre_root (K,3) and
    centre_frame (K,3,3) the centres' rest roots and frames. Returns (offsets (N,3,3): each child's
    root offset from each of its guides' roots in that guide's root frame (T, N, B components);
    delta (N,3): the root correction of the clump path, root - (centre + u N + v B), in the
    centre's root frame), float64. (Was two gathers of (N,3,3,3) frames and an einsum: 60 ms of the
    100k-children stage's 85 ms.)"""
    n = len(root_position)
    offsets = np.empty((n, 3, 3), np.float64)
    delta = np.empty((n, 3), np.float64)
    parallel_range(
        _rest_offsets_kernel_part,
        n,
        root_position,
        np.ascontiguousarray(guide_indices),
        np.ascontiguousarray(guide_root, np.float64),
        np.ascontiguousarray(guide_frame, np.float64),
        np.ascontiguousarray(clump_id),
        clump_uv,
        np.ascontiguousarray(centre_root, np.float64),
        np.ascontiguousarray(centre_frame, np.float64),
        offsets,
        delta,
        grain=4096,
    )
    return offsets, delta
