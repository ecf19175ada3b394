"""Final-hair interpolation kernel: multi-strand + clump + combination + deviations + widths."""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True, parallel=True, fastmath=True)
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

    guide_p/t/n/b (G,S,3): resampled guide shapes and frames; clump_p/n/b (K,S,3) likewise for
    clump centres. child_guides (N,3) int, child_weights (N,3), child_offsets (N,3,3): the child
    root offset from each guide's root in that guide's rest root frame (T, N, B components).
    child_clump (N,), clump_uv (N,2) offset in the centre frame, clump_delta_local (N,3) root
    correction in the centre's root frame, clump_frame0 (K,3,3) the centres' root frames (rows
    T, N, B), profile (S,) clump radius scale along the length. combination (N,).
    deviation (N,M,2), envelope (S,) = s^power, modes_table (M,S), guide_length (G,).
    width_root scalar, width_scale (N,), width_profile (S,). out_points (N,S,3), out_widths (N,S).

    The deviation term is linear in the blended frame, so it is added per guide (weighted),
    which keeps every inner loop a contiguous pass over one guide's S samples.
    """
    n_children = out_points.shape[0]
    n_samples = out_points.shape[1]
    n_modes = modes_table.shape[0]
    for c in nb.prange(n_children):
        out = out_points[c]
        alpha = combination[c]
        # the child's length: the weighted guide lengths
        length = 0.0
        for j in range(3):
            length += child_weights[c, j] * guide_length[child_guides[c, j]]
        for s in range(n_samples):
            out[s, 0] = 0.0
            out[s, 1] = 0.0
            out[s, 2] = 0.0
        # multi-strand (weight 1 - alpha) and deviations (weight 1), one guide at a time
        for j in range(3):
            w = child_weights[c, j]
            if w == 0.0:
                continue
            g = child_guides[c, j]
            p, t, n, b = guide_p[g], guide_t[g], guide_n[g], guide_b[g]
            ot = child_offsets[c, j, 0]
            on = child_offsets[c, j, 1]
            ob = child_offsets[c, j, 2]
            wm = w * (1.0 - alpha)
            for s in range(n_samples):
                du = 0.0
                dv = 0.0
                for m in range(n_modes):
                    du += deviation[c, m, 0] * modes_table[m, s]
                    dv += deviation[c, m, 1] * modes_table[m, s]
                e = w * envelope[s] * length
                du *= e
                dv *= e
                for a in range(3):
                    out[s, a] += (
                        wm * (p[s, a] + ot * t[s, a] + on * n[s, a] + ob * b[s, a])
                        + du * n[s, a]
                        + dv * b[s, a]
                    )
        # clump: centre curve + 2D offset in the centre's frame, scaled by the radius profile
        if alpha != 0.0:
            k = child_clump[c]
            cp, cn, cb = clump_p[k], clump_n[k], clump_b[k]
            ux = clump_uv[c, 0]
            uy = clump_uv[c, 1]
            f = clump_frame0[k]
            dx = clump_delta_local[c, 0]
            dy = clump_delta_local[c, 1]
            dz = clump_delta_local[c, 2]
            d0 = dx * f[0, 0] + dy * f[1, 0] + dz * f[2, 0]
            d1 = dx * f[0, 1] + dy * f[1, 1] + dz * f[2, 1]
            d2 = dx * f[0, 2] + dy * f[1, 2] + dz * f[2, 2]
            for s in range(n_samples):
                r = profile[s]
                out[s, 0] += alpha * (cp[s, 0] + r * (ux * cn[s, 0] + uy * cb[s, 0]) + d0)
                out[s, 1] += alpha * (cp[s, 1] + r * (ux * cn[s, 1] + uy * cb[s, 1]) + d1)
                out[s, 2] += alpha * (cp[s, 2] + r * (ux * cn[s, 2] + uy * cb[s, 2]) + d2)
        # widths
        ws = width_root * width_scale[c]
        for s in range(n_samples):
            out_widths[c, s] = ws * width_profile[s]
