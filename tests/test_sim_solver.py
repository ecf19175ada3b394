"""The guide solver (issue 21): numpy twins of the kernels in ``hairtool/kernels/sim.py`` and the
analytic tests, each with its expectation and tolerance.

Units: the tests work in centimetres (``meters_per_unit = 0.01``, gravity 981 cm/s^2) like the sample
groom, except where a test says otherwise. Twins are compared on small seeded inputs.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hairtool.kernels import sim as ks
from hairtool.sim import Collider, Effects, Material, Wind, bending_stiffness, simulate_strands

U = 0.01  # metres per stage unit (cm)
G = np.array([0.0, 0.0, -981.0])  # cm / s^2


# ---------------------------------------------------------------------------------------------------
# numpy twins
# ---------------------------------------------------------------------------------------------------


def unit(v, fallback):
    n = np.linalg.norm(v)
    return (v / n, n) if n > ks.TINY else (np.asarray(fallback, float), n)


def perpendicular(u):
    a = np.abs(u)
    if a[0] <= a[1] and a[0] <= a[2]:
        p = np.array([0.0, -u[2], u[1]])
    elif a[1] <= a[2]:
        p = np.array([u[2], 0.0, -u[0]])
    else:
        p = np.array([-u[1], u[0], 0.0])
    n = np.linalg.norm(p)
    return p / n if n > ks.TINY else np.array([1.0, 0.0, 0.0])


def transport(t, n, u):
    """Minimal rotation taking t to u (Rodrigues' matrix) applied to n, re-orthonormalized to u."""
    c = float(t @ u)
    if c > -1.0 + 1e-12:
        v = np.cross(t, u)
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        rot = np.eye(3) + vx + vx @ vx / (1.0 + c)
        m = rot @ n
    else:
        m = n.copy()
    m = m - (m @ u) * u
    ln = np.linalg.norm(m)
    return m / ln if ln > 1e-9 else perpendicular(u)


def twin_lerp_rotation(r0, r1, s):
    m = (1 - s) * r0 + s * r1
    a, _ = unit(m[:, 0], [1, 0, 0])
    b = m[:, 1] - (m[:, 1] @ a) * a
    b, _ = unit(b, perpendicular(a))
    return np.stack([a, b, np.cross(a, b)], axis=1)


def twin_strand_rest(rest, density_area):
    n = len(rest)
    seg = np.diff(rest, axis=0)
    length = np.linalg.norm(seg, axis=1)
    floor = density_area * (1e-6 * length.sum() + 1e-9)
    mass = np.zeros(n)
    mass[:-1] += 0.5 * density_area * length
    mass[1:] += 0.5 * density_area * length
    mass = np.maximum(mass, floor)
    good = np.flatnonzero(length > ks.TINY)
    t = seg[good[0]] / length[good[0]] if good.size else np.array([0.0, 0.0, 1.0])
    nn = perpendicular(t)
    frame0 = np.stack([t, nn, np.cross(t, nn)])
    ploc = np.zeros((n, 2, 3))
    for i in range(1, n - 1):
        u, _ = unit(seg[i], t)
        b = np.cross(t, nn)
        s = np.array([u @ t, u @ nn, u @ b])
        p1 = perpendicular(s)
        ploc[i, 0] = p1
        ploc[i, 1] = np.cross(s, p1)
        nn = transport(t, nn, u)
        t = u
    return length, mass, ploc, frame0


def twin_chain_rows(x, w, rest_len, ploc, alpha_s_t, abend_t, t0, n0):
    """Dense J (N, 3n), C (N,), at (N,) of the chain's constraints (the same rows as the kernel)."""
    n = len(x)
    N = 3 * (n - 1)
    J = np.zeros((N, 3 * n))
    C = np.zeros(N)
    at = -np.ones(N)
    ft, fn = np.asarray(t0, float), np.asarray(n0, float)
    l0 = 0.0
    for k in range(n - 1):
        t1, l1 = unit(x[k + 1] - x[k], ft)
        r = 3 * k
        J[r, 3 * k : 3 * k + 3] = -t1
        J[r, 3 * k + 3 : 3 * k + 6] = t1
        C[r] = l1 - rest_len[k]
        at[r] = alpha_s_t if w[k] + w[k + 1] > 0 else -1.0
        if k >= 1 and abend_t[k] >= 0 and l0 > ks.TINY and l1 > ks.TINY:
            frame = np.stack([ft, fn, np.cross(ft, fn)], axis=1)  # columns t, n, b
            for a in range(2):
                q = frame @ ploc[k, a]
                wv = frame[:, 1:] @ ploc[k, a, 1:]
                L = rest_len[k]
                g = L / l1 * (np.eye(3) - np.outer(t1, t1)) @ q
                h = L / l0 * (ploc[k, a, 0] * (np.eye(3) - np.outer(ft, ft)) @ t1 - (ft @ t1) * wv)
                J[r + 1 + a, 3 * (k - 1) : 3 * k] = -h
                J[r + 1 + a, 3 * k : 3 * k + 3] = h - g
                J[r + 1 + a, 3 * k + 3 : 3 * k + 6] = g
                C[r + 1 + a] = L * (q @ t1)
                at[r + 1 + a] = abend_t[k]
        fn = transport(ft, fn, t1)
        ft = t1
        l0 = l1
    return J, C, at


def twin_chain_solve(x, w, J, C, at, lam, rest_len, family=None):
    """Dense solve of (J W J^T + alpha~) dlambda = -C - alpha~ lambda over the rows that act (of one
    family: 0 stretch rows, 1 bending rows, None all)."""
    W = np.repeat(w, 3)
    rows = np.flatnonzero(at >= 0)
    if family is not None:
        rows = rows[(rows % 3 == 0) == (family == 0)]
    rows = rows[(J[rows] ** 2 * W).sum(axis=1) > 1e-300]
    A = (J[rows] * W) @ J[rows].T + np.diag(at[rows])
    dl = np.linalg.solve(A, -C[rows] - at[rows] * lam[rows])
    dx = (W * (J[rows].T @ dl)).reshape(-1, 3)
    # trust region (bending rows only): no segment turns by more than MAX_TURN in one iteration
    turn = np.linalg.norm(np.diff(dx, axis=0), axis=1)
    lim = (ks.MAX_TURN if family == 1 else 0.0) * rest_len
    over = (turn > lim) & (lim > 0)
    scale = min(1.0, (lim[over] / turn[over]).min()) if over.any() else 1.0
    lam = lam.copy()
    lam[rows] += scale * dl
    return x + scale * dx, lam


def twin_stretch_sweep(x, w, rl, lam, alpha_t, t0):
    x = x.copy()
    lam = lam.copy()
    prev = np.asarray(t0, float)
    for k in range(len(x) - 1):
        u, ln = unit(x[k + 1] - x[k], prev)
        prev = u
        if w[k] + w[k + 1] <= 0:
            continue
        dl = (-(ln - rl[k]) - alpha_t * lam[3 * k]) / (w[k] + w[k + 1] + alpha_t)
        lam[3 * k] += dl
        x[k] -= w[k] * dl * u
        x[k + 1] += w[k + 1] * dl * u
    return x, lam


def twin_stretch(x, w, rl, ploc, alpha_t, abend, t0, n0, lam):
    """The stretch stage of an iteration: sweeps, Newton steps kept where they lower the residual,
    follow-the-leader as the last resort (the kernel's chain_iteration after its bending solve)."""

    def residual(x, lam):
        J, C, at = twin_chain_rows(x, w, rl, ploc, alpha_t, abend, t0, n0)
        st = np.flatnonzero((np.arange(len(C)) % 3 == 0) & (at >= 0))
        r = np.abs(C[st] + at[st] * lam[st]) / np.maximum(rl[st // 3], ks.TINY)
        return (r.max() if r.size else 0.0), J, C, at

    for _ in range(ks.STRETCH_SWEEPS):
        x, lam = twin_stretch_sweep(x, w, rl, lam, alpha_t, t0)
    res, J, C, at = residual(x, lam)
    for _ in range(ks.STRETCH_NEWTON if alpha_t > 0.0 else ks.INEXT_NEWTON):
        if res <= ks.STRETCH_TOL:
            break
        xn, ln = twin_chain_solve(x, w, J, C, at, lam, rl, family=0)
        new, Jn, Cn, atn = residual(xn, ln)
        if not new < res:
            xn, ln = twin_stretch_sweep(x, w, rl, lam, alpha_t, t0)
            new, Jn, Cn, atn = residual(xn, ln)
        x, lam, res, J, C, at = xn, ln, new, Jn, Cn, atn
    if res > ks.FTL_TOL and alpha_t == 0.0:
        x = x.copy()
        for k in range(len(x) - 1):
            if w[k + 1] == 0:
                continue
            u, _ = unit(x[k + 1] - x[k], t0)
            x[k + 1] = x[k] + rl[k] * u
    return x, lam


def twin_distance(kind, prm, p):
    """(signed distance, outward normal) of an analytic collider in numpy."""
    if kind == ks.SPHERE:
        d = p - prm[:3]
        nrm, ln = unit(d, [0, 0, 1])
        return ln - prm[3], nrm
    if kind == ks.CAPSULE:
        a, b = prm[:3], prm[3:6]
        ab = b - a
        u = np.clip((p - a) @ ab / (ab @ ab), 0, 1) if ab @ ab > 1e-30 else 0.0
        nrm, ln = unit(p - (a + u * ab), perpendicular(unit(ab, [0, 0, 1])[0]))
        return ln - prm[6], nrm
    if kind == ks.PLANE:
        return (p - prm[:3]) @ prm[3:6], prm[3:6]
    m = prm[:9].reshape(3, 3)
    t, half = prm[9:12], prm[12:15]
    local = np.linalg.solve(m.T, p - t)
    out = np.abs(local) - half
    if np.any(out > 0):
        c = np.clip(local, -half, half)
        nrm, ln = unit(p - (c @ m + t), [0, 0, 1])
        return ln, nrm
    scale = np.linalg.norm(m, axis=1)
    dist = -out * scale
    a = int(np.argmin(dist))
    sg = 1.0 if local[a] >= 0 else -1.0
    return -dist[a], sg * m[a] / scale[a]


def twin_closest_on_triangle(p, a, b, c):
    """Closest point of triangle abc to p: the plane projection if it lies inside, else the nearest of
    the three edges' closest points (an independent route from the kernel's Voronoi regions)."""
    nrm = np.cross(b - a, c - a)
    if nrm @ nrm > 1e-30:
        q = p - ((p - a) @ nrm) / (nrm @ nrm) * nrm
        m = np.stack([b - a, c - a], axis=1)
        uv = np.linalg.lstsq(m, q - a, rcond=None)[0]
        if uv[0] >= 0 and uv[1] >= 0 and uv.sum() <= 1:
            return q
    best = None
    for e0, e1 in ((a, b), (b, c), (c, a)):
        e = e1 - e0
        t = np.clip((p - e0) @ e / (e @ e), 0, 1) if e @ e > 1e-30 else 0.0
        q = e0 + t * e
        if best is None or np.linalg.norm(p - q) < np.linalg.norm(p - best):
            best = q
    return best


def twin_mesh_distance(pts, tris, p):
    """Signed distance to a closed mesh: the nearest point over all triangles, the sign from the
    parity of a ray's crossings (inside: odd), another route than the kernel's pseudo-normal."""
    best = np.inf
    for t in tris:
        q = twin_closest_on_triangle(p, *pts[t])
        best = min(best, np.linalg.norm(p - q))
    direction = np.array([0.5773, 0.5774, 0.5775])
    crossings = 0
    for t in tris:
        a, b, c = pts[t]
        e1, e2 = b - a, c - a
        h = np.cross(direction, e2)
        det = e1 @ h
        if abs(det) < 1e-14:
            continue
        s = p - a
        u = s @ h / det
        qv = np.cross(s, e1)
        v = direction @ qv / det
        tt = e2 @ qv / det
        if u >= 0 and v >= 0 and u + v <= 1 and tt > 0:
            crossings += 1
    return -best if crossings % 2 else best


def twin_carry(rest, counts, root_points, root_frames, fps):
    offsets = np.concatenate([[0], np.cumsum(counts)])
    strand = np.repeat(np.arange(len(counts)), counts)
    rel = rest - rest[offsets[strand]]
    pts = root_points[:, strand] + np.einsum("fpij,pj->fpi", root_frames[:, strand], rel)
    vel = np.zeros_like(pts)
    vel[1:] = (pts[1:] - pts[:-1]) * fps
    return pts, vel


def twin_simulate(rest, counts, root_points, root_frames, fps, material, effects, u):
    """The whole dynamics kernel in numpy (one strand at a time, dense constraint solves)."""
    from hairtool.sim import bending_stiffness as ei_of
    from hairtool.sim import pack_colliders, substeps_per_frame

    F = root_points.shape[0]
    n_sub = substeps_per_frame(material, fps)
    dt = 1.0 / (fps * n_sub)
    damp = math.exp(-material.damping * dt)
    EI = ei_of(material, u)
    bend_scale = material.bend_compliance_scale / EI
    margin = material.radius * u
    density_area = material.density * math.pi * (material.radius * u) ** 2
    kinds, prm, tri_range, mesh_pts, mesh_tris = pack_colliders(effects.colliders, F, u, margin)
    g = np.zeros(3) if effects.gravity is None else np.asarray(effects.gravity, float) * u
    n_fixed = 2 if material.clamp_root else 1
    out = np.zeros((F, len(rest), 3))
    outv = np.zeros_like(out)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    rest = rest * u
    roots = root_points * u

    def distance(k, s_now, f, p):
        if kinds[k] == ks.MESH:
            pts = (1 - s_now) * mesh_pts[f - 1] + s_now * mesh_pts[f]
            tris = mesh_tris[tri_range[k, 0] : tri_range[k, 1]]
            d = twin_mesh_distance(pts, tris, p)
            # normal: direction to the nearest point, flipped inside
            best, q = np.inf, None
            for t in tris:
                c = twin_closest_on_triangle(p, *pts[t])
                if np.linalg.norm(p - c) < best:
                    best, q = np.linalg.norm(p - c), c
            nrm = (p - q) / max(best, 1e-300)
            return d, (nrm if d >= 0 else -nrm)
        cur = (1 - s_now) * prm[f - 1, k] + s_now * prm[f, k]
        return twin_distance(kinds[k], cur, p)

    for s in range(len(counts)):
        a, b = offsets[s], offsets[s + 1]
        n = b - a
        rl, mass, ploc, frame0 = twin_strand_rest(rest[a:b], density_area)
        rel = rest[a:b] - rest[a]
        abend = -np.ones(n)
        for i in range(1, n - 1):
            if rl[i - 1] > ks.TINY and rl[i] > ks.TINY:
                dvor = 0.5 * rl[i] if (material.clamp_root and i == 1) else 0.5 * (rl[i - 1] + rl[i])
                abend[i] = bend_scale * rl[i] ** 2 * dvor / dt**2
        w = np.where(np.arange(n) < n_fixed, 0.0, 1.0 / mass)
        x = roots[0, s] + rel @ root_frames[0, s].T
        v = np.zeros_like(x)
        out[0, a:b] = x / u
        for f in range(1, F):
            for sub in range(n_sub):
                sf = (sub + 1) / n_sub
                rot = twin_lerp_rotation(root_frames[f - 1, s], root_frames[f, s], sf)
                xp = x.copy()
                root = (1 - sf) * roots[f - 1, s] + sf * roots[f, s]
                x[:n_fixed] = root + rel[:n_fixed] @ rot.T
                v[n_fixed:] = v[n_fixed:] * damp + dt * g
                x[n_fixed:] += dt * v[n_fixed:]
                if material.shape_stiffness > 0:
                    tgt = root + rel @ rot.T
                    x[n_fixed:] += material.shape_stiffness * (tgt[n_fixed:] - x[n_fixed:])
                t0, n0 = rot @ frame0[0], rot @ frame0[1]
                lam = np.zeros(3 * (n - 1))
                pen = np.zeros(n)
                contact = -np.ones(n, int)
                cn = np.zeros((n, 3))
                for _ in range(material.iterations):
                    alpha_t = material.stretch_compliance / dt**2
                    if n > 2:
                        J, C, at = twin_chain_rows(x, w, rl, ploc, alpha_t, abend, t0, n0)
                        x, lam = twin_chain_solve(x, w, J, C, at, lam, rl, family=1)
                    x, lam = twin_stretch(x, w, rl, ploc, alpha_t, abend, t0, n0, lam)
                    for k in range(len(kinds)):
                        for i in range(n_fixed, n):
                            d, nrm = distance(k, sf, f, x[i])
                            if d < margin:
                                x[i] += (margin - d) * nrm
                                pen[i] += margin - d
                                contact[i] = k
                                cn[i] = nrm
                if len(kinds):
                    for i in range(n_fixed, n):
                        k = contact[i]
                        if k < 0:
                            continue
                        # the twin supports friction for static and translating spheres and planes only
                        cur = (1 - sf) * prm[f - 1, k] + sf * prm[f, k]
                        prv = (1 - sub / n_sub) * prm[f - 1, k] + sub / n_sub * prm[f, k]
                        rel_d = (x[i] - xp[i]) - (cur[:3] - prv[:3])
                        rt = rel_d - (rel_d @ cn[i]) * cn[i]
                        lt = np.linalg.norm(rt)
                        lim = material.friction * pen[i]
                        x[i] -= rt * (1.0 if lt <= lim else lim / lt)
                    for k in range(len(kinds)):
                        for i in range(n_fixed, n):
                            d, nrm = distance(k, sf, f, x[i])
                            if d < margin:
                                x[i] += (margin - d) * nrm
                v = (x - xp) / dt
            out[f, a:b] = x / u
            outv[f, a:b] = v / u
    return out, outv


# ---------------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------------


def static_roots(rest, counts, frames):
    offsets = np.concatenate([[0], np.cumsum(counts)])
    roots = np.repeat(rest[offsets[:-1]][None], frames, axis=0)
    rot = np.broadcast_to(np.eye(3), (frames, len(counts), 3, 3)).copy()
    return roots, rot


def line(n, length, direction=(1.0, 0.0, 0.0), origin=(0.0, 0.0, 0.0)):
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    return np.asarray(origin, float) + np.linspace(0.0, length, n)[:, None] * d


def run(rest, counts, frames, fps, material, effects, roots=None, rot=None, u=U):
    if roots is None:
        roots, rot = static_roots(rest, counts, frames)
    return simulate_strands(rest, np.asarray(counts), roots, rot, fps, material, effects, meters_per_unit=u)


def masses(rest, material, u=U):
    return twin_strand_rest(rest * u, material.density * math.pi * (material.radius * u) ** 2)[1]


def energy(points, vel, rest, material, fixed, u=U, g=G):
    """Kinetic + gravitational + bending energy (J) of one strand at every frame (SI)."""
    m = masses(rest, material, u)
    m[:fixed] = 0.0
    x = points * u
    v = vel * u
    kinetic = 0.5 * (m[None, :, None] * v**2).sum(axis=(1, 2))
    potential = -(m[None, :] * (x @ (g * u))).sum(axis=1)
    EI = bending_stiffness(material, u)
    seg = np.diff(x, axis=1)
    ln = np.linalg.norm(seg, axis=2)
    t = seg / np.maximum(ln, 1e-300)[..., None]
    L = np.linalg.norm(np.diff(rest * u, axis=0), axis=1)
    alpha = material.bend_compliance_scale * L[1:] ** 2 * 0.5 * (L[:-1] + L[1:]) / EI
    # straight rest: the two rows of point i are L_i q_a . t_i with q_a normal to t_i-1: |C|^2 = L^2 (1 - c^2)
    cos = np.einsum("fij,fij->fi", t[:, 1:], t[:, :-1])
    bend = (L[None, 1:] ** 2 * (1 - cos**2) / (2 * alpha)).sum(axis=1)
    return kinetic + potential + bend, m


# ---------------------------------------------------------------------------------------------------
# kernels against their twins
# ---------------------------------------------------------------------------------------------------


def test_transport_perpendicular_and_rotation_twins():
    rng = np.random.default_rng(1)
    for _ in range(50):
        t = rng.normal(size=3)
        t /= np.linalg.norm(t)
        nn = perpendicular(t)
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        got = np.array(ks.transport(*t, *nn, *u))
        np.testing.assert_allclose(got, transport(t, nn, u), atol=1e-12)
        np.testing.assert_allclose(np.array(ks.perpendicular(*t)), perpendicular(t), atol=0)
    # reversed tangent keeps n; parallel keeps n
    np.testing.assert_allclose(ks.transport(0, 0, 1, 1, 0, 0, 0, 0, -1), (1, 0, 0), atol=1e-15)
    r0 = np.eye(3)
    c, s_ = math.cos(1.0), math.sin(1.0)
    r1 = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    out = np.empty((3, 3))
    for s in (0.0, 0.3, 1.0):
        ks.lerp_rotation(np.stack([r0, r1])[:, None], 1, 0, s, out)
        np.testing.assert_allclose(out, twin_lerp_rotation(r0, r1, s), atol=1e-14)
        np.testing.assert_allclose(out @ out.T, np.eye(3), atol=1e-12)


def hard_strands():
    """Small strands with the hard cases: a curl, a zero-length segment, coincident points, a hairpin."""
    rng = np.random.default_rng(7)
    curl = np.stack([np.cos(np.linspace(0, 4, 7)), np.sin(np.linspace(0, 4, 7)), -np.linspace(0, 2, 7)], 1)
    zero = line(6, 3.0)
    zero[3] = zero[2]
    coincident = np.zeros((4, 3))
    hairpin = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 0, 0], [0, 0, 0.0]])
    jitter = line(6, 4.0, (0.3, 0.2, -1)) + rng.normal(scale=0.1, size=(6, 3))
    return [curl, zero, coincident, hairpin, jitter]


def test_strand_rest_twin():
    for strand in hard_strands():
        n = len(strand)
        out = (np.empty(n - 1), np.empty(n), np.empty((n, 2, 3)), np.empty((3, 3)))
        ks.strand_rest(strand * U, 0, n, 2e-5, *out)
        for got, want in zip(out, twin_strand_rest(strand * U, 2e-5)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        assert np.all(out[1] > 0)


def test_chain_rows_and_solve_twins():
    rng = np.random.default_rng(3)
    # the hard cases, and a 32-point strand with a clamped root (fixed first two points), whose
    # block-banded bending system has every coupling block
    long = line(32, 8.0, (0.2, -0.1, -1)) + rng.normal(scale=0.05, size=(32, 3))
    for case, strand in enumerate([*hard_strands(), long]):
        n = len(strand)
        rl, mass, ploc, frame0 = twin_strand_rest(strand * U, 2e-5)
        x = strand * U + rng.normal(scale=2e-3, size=strand.shape)
        w = 1.0 / mass
        w[0] = 0.0
        if case == len(hard_strands()):
            w[1] = 0.0
        abend = np.where(np.arange(n) >= 1, 3e4, -1.0)
        abend[-1] = -1.0
        lam = rng.normal(scale=1e-4, size=3 * (n - 1))
        N = 3 * (n - 1)
        J, C, at = np.zeros((N, 9)), np.zeros(N), np.zeros(N)
        ks.chain_rows(x, w, n, rl, ploc, 5.0, abend, lam, *frame0[0], *frame0[1], J, C, at)
        Jd, Cd, atd = twin_chain_rows(x, w, rl, ploc, 5.0, abend, frame0[0], frame0[1])
        np.testing.assert_allclose(C, Cd, atol=1e-14)
        np.testing.assert_array_equal(at, atd)
        for r in range(N):
            k = r // 3
            dense = np.zeros(3 * n + 6)
            dense[3 * (k - 1) + 3 : 3 * (k - 1) + 12] = J[r]
            np.testing.assert_allclose(dense[3:-3], Jd[r], atol=1e-12)
        for family in (0, 1):
            x_k, lam_k = x.copy(), lam.copy()
            band, rhs = np.zeros((N, ks.BLK)), np.zeros(N)
            if family == 0:
                ks.stretch_solve(x_k, w, n, J, C, at.copy(), lam_k, band, rhs)
            else:
                ks.bend_solve(
                    x_k,
                    w,
                    n,
                    rl,
                    J,
                    C,
                    at.copy(),
                    lam_k,
                    band,
                    rhs,
                    np.zeros((n, 3)),
                    np.zeros((N, 9)),
                    ks.MAX_TURN,
                )
            x_t, lam_t = twin_chain_solve(x, w, Jd, Cd, atd, lam, rl, family)
            np.testing.assert_allclose(x_k, x_t, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(lam_k, lam_t, rtol=1e-7, atol=1e-12)


def test_bending_gradient_matches_finite_differences():
    """The bending rows' gradient is that of C(x) = L q_a . t_k with the parent frame carried by the
    minimal rotation from its (held) reference onto the parent segment: central differences."""
    rng = np.random.default_rng(5)
    strand = np.stack(
        [np.linspace(0, 3, 5), 0.3 * np.sin(np.linspace(0, 3, 5)), 0.2 * np.linspace(0, 3, 5) ** 2], 1
    )
    rl, _, ploc, frame0 = twin_strand_rest(strand, 1.0)
    x = strand + rng.normal(scale=0.05, size=strand.shape)
    w = np.ones(len(x))
    abend = np.array([-1.0, 1.0, 1.0, 1.0, -1.0])
    J, _, _ = twin_chain_rows(x, w, rl, ploc, 0.0, abend, frame0[0], frame0[1])
    # the reference frame of segment 1 (parent of point 2) at x
    ft, fn = frame0[0], frame0[1]
    for k in range(2):
        t1, _ = unit(x[k + 1] - x[k], ft)
        fn = transport(ft, fn, t1)
        ft = t1
    ref_t, ref_n = ft.copy(), fn.copy()  # segment 1's frame

    def c_value(y, a):
        t0, _ = unit(y[2] - y[1], ref_t)
        n0 = transport(ref_t, ref_n, t0)
        frame = np.stack([t0, n0, np.cross(t0, n0)], axis=1)
        t1, _ = unit(y[3] - y[2], t0)
        return rl[2] * (frame @ ploc[2, a]) @ t1

    for a in range(2):
        fd = np.zeros(3 * len(x))
        for j in range(3 * len(x)):
            e = np.zeros(3 * len(x))
            e[j] = 1e-6
            fd[j] = (c_value(x + e.reshape(-1, 3), a) - c_value(x - e.reshape(-1, 3), a)) / 2e-6
        np.testing.assert_allclose(J[3 * 2 + 1 + a], fd, atol=1e-7)


def test_collider_distance_twins():
    rng = np.random.default_rng(11)
    ang = 0.7
    rotz = np.array([[math.cos(ang), math.sin(ang), 0], [-math.sin(ang), math.cos(ang), 0], [0, 0, 1]])
    m = rotz * np.array([[2.0], [1.0], [0.5]])  # rows: local axes in stage, scaled
    prms = {
        ks.SPHERE: np.r_[0.1, -0.2, 0.3, 0.8, np.zeros(12)],
        ks.CAPSULE: np.r_[0, 0, -1, 0.2, 0.1, 1, 0.5, np.zeros(9)],
        ks.PLANE: np.r_[0, 0, 0.2, 0, 0.6, 0.8, np.zeros(10)],
        ks.CUBE: np.r_[m.reshape(-1), 0.3, 0.1, -0.2, 0.5, 0.7, 0.4, 0.0],
    }
    for kind, prm in prms.items():
        for p in rng.normal(scale=1.2, size=(200, 3)):
            d, nx, ny, nz, _ = ks.analytic_distance(kind, prm[None], 0, *p)
            dt_, nt = twin_distance(kind, prm, p)
            assert d == pytest.approx(dt_, abs=1e-12)
            np.testing.assert_allclose((nx, ny, nz), nt, atol=1e-9)


def box_mesh(centre=(0, 0, 0), half=(1, 1, 1)):
    c = np.asarray(centre, float)
    h = np.asarray(half, float)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * h + c
    # outward (counter-clockwise seen from outside) triangles of the 6 faces
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = []
    for a, b, c2, d in quads:
        tris += [(a, b, c2), (a, c2, d)]
    return corners, np.array(tris)


def test_mesh_distance_twin():
    pts, tris = box_mesh((0.1, 0.2, -0.1), (1.0, 0.7, 0.5))
    rng = np.random.default_rng(2)
    fp = pts[None]
    for p in rng.normal(scale=1.0, size=(150, 3)):
        d, *_ = ks.mesh_distance(fp, tris, 0, len(tris), 0, 0, 0.0, *p)
        assert d == pytest.approx(twin_mesh_distance(pts, tris, p), abs=1e-12)
    # the closest point on a triangle against the edge / projection twin
    for _ in range(200):
        a, b, c, p = rng.normal(size=(4, 3))
        wa, wb, wc = ks.closest_on_triangle(*p, *a, *b, *c)
        np.testing.assert_allclose(wa * a + wb * b + wc * c, twin_closest_on_triangle(p, a, b, c), atol=1e-10)


def test_carry_kernel_twin():
    rng = np.random.default_rng(4)
    strands = hard_strands()
    rest = np.concatenate(strands)
    counts = np.array([len(s) for s in strands])
    F = 3
    roots = rng.normal(size=(F, len(counts), 3))
    q, _ = np.linalg.qr(rng.normal(size=(F * len(counts), 3, 3)))
    rot = q.reshape(F, len(counts), 3, 3)
    res = simulate_strands(rest, counts, roots, rot, 24.0, Material(), Effects())
    want, want_v = twin_carry(rest, counts, roots, rot, 24.0)
    np.testing.assert_allclose(res.points, want, atol=1e-12)
    np.testing.assert_allclose(res.velocities, want_v, atol=1e-9)


def test_dynamics_kernel_twin():
    """The whole dynamics kernel against the numpy twin: gravity, a sphere, a plane, a box mesh, a
    moving root, hard strands; 3 frames, 2 substeps, 2 iterations; compliant and inextensible (its
    own count of Newton steps, then follow-the-leader)."""
    strands = hard_strands()
    rest = np.concatenate(strands)
    counts = np.array([len(s) for s in strands])
    F = 4
    roots, rot = static_roots(rest, counts, F)
    roots = roots + np.linspace(0, 0.5, F)[:, None, None] * np.array([1.0, 0.3, 0.0])
    c, s_ = math.cos(0.2), math.sin(0.2)
    rot[2:] = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    mesh_pts, mesh_tris = box_mesh((2.0, 0.0, -2.0), (0.8, 0.8, 0.8))
    effects = Effects(
        gravity=G,
        colliders=(
            Collider("sphere", "/s", {"center": np.array([1.0, 0.5, -1.5]), "radius": np.full(F, 0.9)}),
            Collider("plane", "/p", {"point": np.array([0, 0, -2.2]), "normal": np.array([0, 0.1, 1.0])}),
            Collider("mesh", "/m", {"points": mesh_pts, "triangles": mesh_tris}),
        ),
    )
    for compliance in (1e-3, 0.0):
        mat = Material(
            substeps=2,
            iterations=2,
            radius=0.01,
            damping=0.3,
            stretch_compliance=compliance,
            shape_stiffness=0.05,
        )
        res = run(rest, counts, F, 24.0, mat, effects, roots, rot)
        want, want_v = twin_simulate(rest, counts, roots, rot, 24.0, mat, effects, U)
        assert np.all(np.isfinite(res.points))
        np.testing.assert_allclose(res.points, want, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(res.velocities, want_v, rtol=1e-6, atol=1e-5)
    # deterministic: same input, same bytes
    again = run(rest, counts, F, 24.0, mat, effects, roots, rot)
    assert again.points.tobytes() == res.points.tobytes()


# ---------------------------------------------------------------------------------------------------
# analytic tests
# ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fps", [24.0, 240.0])
@pytest.mark.parametrize("iterations", [4, 64])
def test_hanging_strand_inextensible(fps, iterations):
    """Released horizontal (a swinging load), an inextensible strand keeps every segment's rest length
    within 1e-3 relative at every output frame, at dt 1/24 and 1/240 (one substep) and 4 or 64
    iterations."""
    rest = line(9, 10.0)
    frames = int(fps * 0.5) + 1
    mat = Material(substeps=1, iterations=iterations, clamp_root=False, damping=0.0)
    res = run(rest, [9], frames, fps, mat, Effects(gravity=G))
    ln = np.linalg.norm(np.diff(res.points, axis=1), axis=2)
    err = np.abs(ln / 1.25 - 1).max()
    print(f"fps {fps} iterations {iterations}: max relative length error {err:.2e}")
    assert err <= 1e-3
    assert res.points[-1, -1, 2] < -5.0  # it did swing down


@pytest.mark.parametrize("fps", [24.0, 240.0])
@pytest.mark.parametrize("iterations", [4, 16, 64])
def test_hanging_strand_compliant(fps, iterations):
    """A compliant strand hanging still stretches as the discrete chain predicts: segment k carries the
    weight of the points below it, T_k = g sum_{j > k} m_j, and stretches by compliance * T_k. Within 2 %
    of the predicted extension, per segment, for dt 1/24 and 1/240 and 4 to 64 iterations."""
    n = 9
    rest = line(n, 10.0, (0, 0, -1))
    alpha = 200.0  # m/N per segment
    mat = Material(
        substeps=1, iterations=iterations, clamp_root=False, stretch_compliance=alpha, damping=20.0
    )
    frames = int(fps * 3.0) + 1
    res = run(rest, [n], frames, fps, mat, Effects(gravity=G))
    m = masses(rest, mat)
    below = np.cumsum(m[::-1])[::-1]  # below[k] = sum_{j >= k} m_j
    tension = 9.81 * below[1:]
    predicted = alpha * tension  # metres per segment
    got = (np.linalg.norm(np.diff(res.points[-1], axis=0), axis=1) - 1.25) * U
    rel = np.abs(got / predicted - 1)
    print(
        f"fps {fps} iterations {iterations}: extension {got.sum() * 100:.4f} cm,",
        f"worst segment off the prediction by {rel.max():.2e}",
    )
    assert rel.max() <= 0.02


def test_pendulum_period():
    """A one-segment strand (pinned root, point mass at the tip) swings with period 2 pi sqrt(L/g)
    within 1 % (3 degree amplitude: the finite-amplitude correction is 1.7e-4); the amplitude decay
    over the run is printed."""
    L = 10.0
    th = math.radians(3.0)
    rest = np.array([[0.0, 0.0, 0.0], [L * math.sin(th), 0.0, -L * math.cos(th)]])
    fps = 240.0
    mat = Material(substeps=10, iterations=2, clamp_root=False, damping=0.0)
    frames = int(fps * 2.6) + 1
    res = run(rest, [2], frames, fps, mat, Effects(gravity=G))
    xs = res.points[:, 1, 0]
    t = np.arange(frames) / fps
    up = np.flatnonzero((xs[:-1] < 0) & (xs[1:] >= 0))
    crossings = t[up] + (0 - xs[up]) / (xs[up + 1] - xs[up]) / fps
    period = np.diff(crossings).mean()
    expected = 2 * math.pi * math.sqrt(L * U / 9.81)
    peaks = [xs[(t >= a) & (t < b)].max() for a, b in itertools.pairwise(crossings)]
    decay = 1 - peaks[-1] / xs[0]
    print(f"period {period:.5f} s, expected {expected:.5f} s ({period / expected - 1:+.2e});")
    print(f"amplitude decay {decay:.2%} over {len(up)} periods")
    assert abs(period / expected - 1) <= 0.01


def test_energy_never_rises():
    """No damping, no contacts: a chain released horizontal (pinned root, physical bending) never has
    more energy (kinetic + gravity + bending) than at the start by more than 1e-6 of M g L."""
    n = 8
    rest = line(n, 10.0)
    fps = 60.0
    mat = Material(substeps=8, iterations=2, clamp_root=False, damping=0.0)
    frames = int(fps * 1.5) + 1
    res = run(rest, [n], frames, fps, mat, Effects(gravity=G))
    e, m = energy(res.points[:, :], res.velocities, rest, mat, 1)
    scale = m.sum() * 9.81 * 0.1
    rise = (e - e[0]).max() / scale
    print(f"energy: max rise {rise:.2e} of M g L, end {(e[-1] - e[0]) / scale:+.3f} of M g L")
    assert rise <= 1e-6


def test_cantilever_deflection():
    """A horizontal strand clamped at the root (its first segment held by the root frame) under gravity
    deflects q l^4 / (8 EI) at the tip within 5 %, l the free length, q = rho A g, EI = E pi r^4 / 4."""
    n = 21
    length = 2.0  # cm
    rest = line(n, length)
    mat = Material(substeps=4, iterations=2, clamp_root=True, damping=40.0)
    fps = 60.0
    res = run(rest, [n], int(fps * 1.0) + 1, fps, mat, Effects(gravity=G))
    EI = bending_stiffness(mat, U)
    q = mat.density * math.pi * (mat.radius * U) ** 2 * 9.81
    free = (length - length / (n - 1)) * U
    expected = q * free**4 / (8 * EI)
    got = -res.points[-1, -1, 2] * U
    settled = abs(res.points[-1, -1, 2] - res.points[-5, -1, 2]) * U
    print(f"cantilever tip deflection {got * 1e3:.4f} mm, expected {expected * 1e3:.4f} mm", end=" ")
    print(f"({got / expected - 1:+.2%}), delta / l = {got / free:.3f}")
    assert settled < 1e-3 * expected
    assert abs(got / expected - 1) <= 0.05


def sphere_pass(speed_cm_s, radius=1.0, fps=24.0, substeps=4):
    """A sphere of the given radius flies along +x through the tip of a hanging 2-point strand (no
    gravity). Returns (tip x at the end, worst penetration at the output frames, per-substep travel)."""
    L = 5.0
    rest = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -L]])
    duration = 6 * radius / speed_cm_s
    frames = max(int(math.ceil(duration * fps)) + 1, 3)
    t = np.arange(frames) / fps
    centre = np.stack([-3 * radius + speed_cm_s * t, np.zeros(frames), np.full(frames, -L)], axis=1)
    sphere = Collider("sphere", "/s", {"center": centre, "radius": np.full(frames, radius)})
    mat = Material(substeps=substeps, iterations=2, clamp_root=False, damping=0.0, friction=0.0, radius=0.004)
    res = run(rest, [2], frames, fps, mat, Effects(colliders=(sphere,)))
    d = np.linalg.norm(res.points[:, 1] - centre, axis=1) - radius - mat.radius
    return res.points[-1, 1, 0], max(0.0, -d.min()), speed_cm_s / (fps * substeps), res


def test_collisions_no_penetration_and_no_tunnelling():
    """Penetration at most 1e-3 of the collider radius at every output frame; no tunnelling while the
    per-substep travel is below the radius; the speed where tunnelling starts is printed."""
    radius = 1.0
    for travel in (0.05, 0.2, 0.5, 0.8, 0.95):
        speed = travel * radius * 24 * 4
        tip_x, pen, _, res = sphere_pass(speed, radius)
        assert pen <= 1e-3 * radius, (travel, pen)
        assert res.stats["max_penetration"] <= 1e-3 * radius
        assert tip_x > 0.1 * radius, f"tunnelled at travel {travel} r per substep"
    start = None
    for travel in (1.0, 1.2, 1.5, 2.0, 3.0):
        tip_x, _, _, _ = sphere_pass(travel * radius * 24 * 4, radius)
        if tip_x <= 0.1 * radius:
            start = travel
            break
    print(
        f"tunnelling starts at a per-substep travel of {start} radius" if start else "no tunnelling up to 3 r"
    )


def test_collisions_resting_on_colliders():
    """Strands falling on a sphere, a capsule, a plane, a box and a box mesh stay out of each by 1e-3 of
    its size at every output frame and the colliders are the only effect evaluated besides gravity."""
    F = 25
    fps = 24.0
    mesh_pts, mesh_tris = box_mesh((0.0, 0.0, -4.0), (1.0, 1.0, 1.0))
    ang = 0.4
    m = np.eye(4)
    m[:3, :3] = np.array([[math.cos(ang), math.sin(ang), 0], [-math.sin(ang), math.cos(ang), 0], [0, 0, 1]])
    m[3, :3] = (0.0, 0.0, -4.0)
    cases = [
        (Collider("sphere", "/s", {"center": np.array([0.5, 0.0, -4.0]), "radius": np.full(F, 1.5)}), 1.5),
        (
            Collider(
                "capsule",
                "/c",
                {"p0": np.array([-2, 0.3, -4.0]), "p1": np.array([2, 0.3, -4.0]), "radius": np.full(F, 1.0)},
            ),
            1.0,
        ),
        (Collider("plane", "/p", {"point": np.array([0, 0, -4.0]), "normal": np.array([0, 0, 1.0])}), 1.0),
        (Collider("cube", "/b", {"matrix": m, "half": np.array([1.0, 1.0, 1.0])}), 1.0),
        (Collider("mesh", "/m", {"points": mesh_pts, "triangles": mesh_tris}), 1.0),
    ]
    strands = [line(8, 6.0, (0.2 * i, 0.1, -1.0), (0.3 * i - 0.6, 0.0, 0.0)) for i in range(5)]
    rest = np.concatenate(strands)
    counts = [8] * 5
    mat = Material(substeps=8, iterations=2, clamp_root=False, damping=1.0)
    for col, size in cases:
        res = run(rest, counts, F, fps, mat, Effects(gravity=G, colliders=(col,)))
        assert np.all(np.isfinite(res.points))
        assert res.stats["max_penetration"] <= 1e-3 * size, (col.kind, res.stats["max_penetration"])
        assert res.stats["evaluations"]["collider_queries"] > 0
        assert res.stats["evaluations"]["wind"] == 0


def test_stability_stiff_bending_one_substep():
    """One substep at 24 fps with bending 1e6 times stiffer than hair, a head-turn of the root: no NaN,
    the kinetic energy bounded by that of the root's own motion."""
    rest = np.concatenate([line(16, 10.0, (1, 0, -0.2)), line(16, 10.0, (0, 1, -1))])
    counts = [16, 16]
    F = 25
    roots, rot = static_roots(rest, counts, F)
    angles = np.linspace(0, math.pi / 2, F)
    for f, a in enumerate(angles):
        rot[f, :] = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    mat = Material(substeps=1, iterations=2, bend_compliance_scale=1e-6, damping=0.0)
    res = run(rest, counts, F, 24.0, mat, Effects(gravity=G), roots, rot)
    assert np.all(np.isfinite(res.points)) and np.all(np.isfinite(res.velocities))
    speed = np.linalg.norm(res.velocities, axis=2).max()
    # the tip of a 10 cm strand turning 90 degrees in 1 s moves at ~16 cm/s; free fall over 1 s ~ 981
    seg = np.linalg.norm(np.diff(res.points, axis=1), axis=2)[:, np.r_[0:15, 16:31]]
    stretch = np.abs(seg / (10.0 / 15) - 1).max()
    print(f"stiff bending, one substep: max speed {speed:.1f} cm/s, max length error {stretch:.1e}")
    assert speed < 2000.0
    assert stretch <= 1e-3


def test_stability_degenerate_guides():
    """Zero-length segments, coincident points and hairpins, with gravity, a collider and a turning
    root, stay finite."""
    strands = hard_strands()
    rest = np.concatenate(strands)
    counts = [len(s) for s in strands]
    F = 13
    roots, rot = static_roots(rest, counts, F)
    for f in range(F):
        a = 0.1 * f
        rot[f, :] = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    col = Collider("sphere", "/s", {"center": np.array([0.0, 0.0, -1.0]), "radius": np.full(F, 0.7)})
    for clamp in (True, False):
        for scale in (1.0, 1e-6):
            mat = Material(substeps=2, iterations=3, clamp_root=clamp, bend_compliance_scale=scale)
            res = run(rest, counts, F, 24.0, mat, Effects(gravity=G, colliders=(col,)), roots, rot)
            assert np.all(np.isfinite(res.points)) and np.all(np.isfinite(res.velocities))
            assert np.abs(res.points).max() < 100.0


def test_frame_rate_independence():
    """Output at 24, 30 and 60 fps from the same internal rate (1200 substeps/s) agrees at the common
    times (every 1/6 s): tip RMS below 1 % of the strand length. The root sways sinusoidally."""
    rest = np.concatenate([line(10, 8.0, (1, 0, -0.3)), line(10, 8.0, (-0.5, 1, -0.5))])
    counts = [10, 10]
    duration = 1.0
    tips = {}
    for fps in (24.0, 30.0, 60.0):
        F = int(round(duration * fps)) + 1
        t = np.arange(F) / fps
        roots, rot = static_roots(rest, counts, F)
        roots = roots + (2.0 * np.sin(2 * math.pi * 1.5 * t))[:, None, None] * np.array([1.0, 0.5, 0.0])
        mat = Material(rate=1200.0, iterations=2, damping=0.5)
        res = run(rest, counts, F, fps, mat, Effects(gravity=G), roots, rot)
        assert res.stats["dt"] == pytest.approx(1 / 1200)
        step = int(round(fps / 6))
        tips[fps] = res.points[::step, [9, 19]]
    for fps in (30.0, 60.0):
        rms = np.sqrt(((tips[fps] - tips[24.0]) ** 2).sum(axis=2).mean())
        print(f"{fps:.0f} fps vs 24 fps: tip RMS {rms / 8.0:.2e} of the strand length")
        assert rms <= 0.01 * 8.0


def test_gating_no_effects():
    """Effects() empty: the output equals the rest pose carried by the root frames to 1e-6 and no
    dynamics or effect kernel ran."""
    rng = np.random.default_rng(9)
    strands = hard_strands()
    rest = np.concatenate(strands)
    counts = np.array([len(s) for s in strands])
    F = 5
    roots = rng.normal(size=(F, len(counts), 3))
    q, _ = np.linalg.qr(rng.normal(size=(F * len(counts), 3, 3)))
    rot = q.reshape(F, len(counts), 3, 3)
    res = simulate_strands(rest, counts, roots, rot, 24.0, Material(), Effects())
    want, _ = twin_carry(rest, counts, roots, rot, 24.0)
    assert np.abs(res.points - want).max() <= 1e-6
    assert res.stats["kernel_calls"] == {"carry": 1, "dynamics": 0}
    assert res.stats["evaluations"] == {"gravity": 0, "wind": 0, "collider_queries": 0}
    assert not any(p["ran"] for p in res.plan)


def test_gating_only_declared_effects_evaluate():
    """Gravity only: no collider or wind evaluation; wind only: no gravity; the counters say so."""
    rest = line(5, 4.0)
    F = 4
    res = run(rest, [5], F, 24.0, Material(substeps=2), Effects(gravity=G))
    ev = res.stats["evaluations"]
    assert ev["gravity"] == 3 * (F - 1) * 2 and ev["wind"] == 0 and ev["collider_queries"] == 0
    wind = Wind("/w", velocity=np.array([0.0, 50.0, 0.0]), turbulence=np.full(F, 0.3), drag=2.0)
    res = run(rest, [5], F, 24.0, Material(substeps=2), Effects(wind=wind))
    ev = res.stats["evaluations"]
    assert ev["gravity"] == 0 and ev["wind"] == 3 * (F - 1) * 2 and ev["collider_queries"] == 0
    assert res.points[-1, -1, 1] > 0  # the wind pushed it along +y


def test_rotated_root_keeps_the_rest_shape():
    """Rotation invariance: roots held at a rotated placement (not the rest one), the dynamics running
    (a far collider, no gravity) leave curled strands exactly in their rest shape carried by the root:
    bending is measured in the parent segment's frame, so a turned head does not bend the hair."""
    strands = [hard_strands()[0], hard_strands()[4]]
    rest = np.concatenate(strands)
    counts = [len(s) for s in strands]
    F = 6
    roots, rot = static_roots(rest, counts, F)
    q, _ = np.linalg.qr(np.random.default_rng(8).normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    rot[:] = q
    roots = roots + np.array([3.0, -2.0, 1.0])
    far = Collider("sphere", "/far", {"center": np.array([500.0, 0, 0]), "radius": np.full(F, 1.0)})
    for clamp in (True, False):
        res = run(rest, counts, F, 24.0, Material(clamp_root=clamp), Effects(colliders=(far,)), roots, rot)
        want, _ = twin_carry(rest, counts, roots, rot, 24.0)
        err = np.abs(res.points - want).max()
        print(f"clamp {clamp}: rotated rest pose kept to {err:.1e} cm")
        assert err <= 1e-9
