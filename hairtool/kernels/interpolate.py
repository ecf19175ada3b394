"""Final-hair interpolation kernel: multi-strand + clump + combination + deviations + widths."""

from __future__ import annotations

import numba as nb
import numpy as np


def pad_lanes(a: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 4) float64 with a zero fourth lane: the layout of the kernel's shapes."""
    out = np.zeros(a.shape[:-1] + (4,), np.float64)
    out[..., :3] = a
    return out


@nb.njit(inline="always", fastmath=True)
def _lane(s, a, rows, coefs):
    """Component a of sum_i coefs[i] * rows[i][s]: the 12 guide terms and the clump's 3.

    Summed as a balanced tree (per guide, then across): a left-to-right chain of 15 dependent
    multiply-adds is latency-bound (4 cycles each), the tree has depth 5.
    """
    p0, t0, n0, b0, p1, t1, n1, b1, p2, t2, n2, b2, cp, cn, cb = rows
    m0, mt0, cn0, cb0, m1, mt1, cn1, cb1, m2, mt2, cn2, cb2, alpha, ru, rv = coefs
    s0 = (m0 * p0[s, a] + mt0 * t0[s, a]) + (cn0 * n0[s, a] + cb0 * b0[s, a])
    s1 = (m1 * p1[s, a] + mt1 * t1[s, a]) + (cn1 * n1[s, a] + cb1 * b1[s, a])
    s2 = (m2 * p2[s, a] + mt2 * t2[s, a]) + (cn2 * n2[s, a] + cb2 * b2[s, a])
    sc = alpha * cp[s, a] + (ru * cn[s, a] + rv * cb[s, a])
    return (s0 + s1) + (s2 + sc)


@nb.njit(cache=True, parallel=True, fastmath=True, _nrt=False)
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
    """Write S points and widths per child (parallel over children; each child writes its own rows).

    guide_p/t/n/b (G,S,4): resampled guide shapes and frames, x y z and a zero pad lane (see
    :func:`pad_lanes`); clump_p/n/b (K,S,4) likewise for clump centres. child_guides (N,3) int,
    child_weights (N,3), child_offsets (N,3,3): the child root offset from each guide's root in
    that guide's rest root frame (T, N, B components).
    child_clump (N,), clump_uv (N,2) offset in the centre frame, clump_delta_local (N,3) root
    correction in the centre's root frame, clump_frame0 (K,3,3) the centres' root frames (rows
    T, N, B), profile (S,) clump radius scale along the length. combination (N,).
    deviation (N,M,2), envelope (S,) = s^power, modes_table (M,S), guide_length (G,).
    width_root scalar, width_scale (N,), width_profile (S,). out_points (N,S,3), out_widths (N,S).

    Per child and sample, with alpha the combination, m_j = w_j (1 - alpha) and (du, dv) the
    deviation at s, the point is

        sum_j [ m_j p_j + m_j o_t,j T_j + (m_j o_n,j + w_j du) N_j + (m_j o_b,j + w_j dv) B_j ]
        + alpha (c + r (u N_c + v B_c) + delta)

    so the per-sample scalars are formed once and each axis is 15 multiply-adds, the four lanes of
    which LLVM packs into vector instructions (about a sixth less time than three lanes). The arithmetic is
    in the type of the shapes (the caller passes float64 shapes, a few hundred curves, with float32
    per-child data and outputs: mixing float32 loads with float64 scalars costs more than either).
    """
    n_children = out_points.shape[0]
    n_samples = out_points.shape[1]
    n_modes = modes_table.shape[0]
    for c in nb.prange(n_children):
        out = out_points[c]
        alpha = combination[c]
        beta = 1.0 - alpha
        g0, g1, g2 = child_guides[c, 0], child_guides[c, 1], child_guides[c, 2]
        w0, w1, w2 = child_weights[c, 0], child_weights[c, 1], child_weights[c, 2]
        # the child's length: the weighted guide lengths
        length = w0 * guide_length[g0] + w1 * guide_length[g1] + w2 * guide_length[g2]
        m0, m1, m2 = w0 * beta, w1 * beta, w2 * beta
        p0, t0, n0, b0 = guide_p[g0], guide_t[g0], guide_n[g0], guide_b[g0]
        p1, t1, n1, b1 = guide_p[g1], guide_t[g1], guide_n[g1], guide_b[g1]
        p2, t2, n2, b2 = guide_p[g2], guide_t[g2], guide_n[g2], guide_b[g2]
        off = child_offsets[c]
        mt0, mt1, mt2 = m0 * off[0, 0], m1 * off[1, 0], m2 * off[2, 0]
        mn0, mn1, mn2 = m0 * off[0, 1], m1 * off[1, 1], m2 * off[2, 1]
        mb0, mb1, mb2 = m0 * off[0, 2], m1 * off[1, 2], m2 * off[2, 2]
        # clump: centre curve + 2D offset in the centre's frame x radius profile + root correction
        k = child_clump[c]
        rows = (p0, t0, n0, b0, p1, t1, n1, b1, p2, t2, n2, b2, clump_p[k], clump_n[k], clump_b[k])
        ux = alpha * clump_uv[c, 0]
        uy = alpha * clump_uv[c, 1]
        f = clump_frame0[k]
        dx, dy, dz = clump_delta_local[c, 0], clump_delta_local[c, 1], clump_delta_local[c, 2]
        d0 = alpha * (dx * f[0, 0] + dy * f[1, 0] + dz * f[2, 0])
        d1 = alpha * (dx * f[0, 1] + dy * f[1, 1] + dz * f[2, 1])
        d2 = alpha * (dx * f[0, 2] + dy * f[1, 2] + dz * f[2, 2])
        dev = deviation[c]
        ws = width_root * width_scale[c]
        for s in range(n_samples):
            du = 0.0
            dv = 0.0
            for m in range(n_modes):
                du += dev[m, 0] * modes_table[m, s]
                dv += dev[m, 1] * modes_table[m, s]
            e = envelope[s] * length
            du *= e
            dv *= e
            cn0, cn1, cn2 = mn0 + w0 * du, mn1 + w1 * du, mn2 + w2 * du
            cb0, cb1, cb2 = mb0 + w0 * dv, mb1 + w1 * dv, mb2 + w2 * dv
            r = profile[s]
            ru = r * ux
            rv = r * uy
            coefs = (m0, mt0, cn0, cb0, m1, mt1, cn1, cb1, m2, mt2, cn2, cb2, alpha, ru, rv)
            # four lanes (x, y, z and the shapes' zero pad) of one expression: LLVM packs them
            # into vector multiply-adds; the pad lane is computed and dropped
            x = _lane(s, 0, rows, coefs)
            y = _lane(s, 1, rows, coefs)
            z = _lane(s, 2, rows, coefs)
            pad = _lane(s, 3, rows, coefs)
            out[s, 0] = x + d0
            out[s, 1] = y + d1
            out[s, 2] = z + d2 + 0.0 * pad
            out_widths[c, s] = ws * width_profile[s]
