"""Hair and mesh shading (numba): Kajiya-Kay diffuse and two shifted highlights, Lambert meshes.

Kajiya-Kay in angles. With T the unit tangent (root to tip), L toward the light and V toward the
eye, let ``theta_i = asin(T.L)`` and ``theta_r = asin(T.V)`` (the inclinations out of the plane
normal to the hair, positive toward the tip). Then::

    diffuse      = sin(T, L) = sqrt(1 - (T.L)^2)                    = cos(theta_i)
    kajiya_kay   = (sin(T,L) sin(T,V) - (T.L)(T.V))^p               = cos(theta_i + theta_r)^p
    shifted(b)   = cos(theta_i + theta_r - 2 b)^p,  b the peak's half-angle theta_h = (theta_i + theta_r)/2

so the unshifted term peaks on the mirror cone ``T.V = -T.L`` and a highlight shifted by b peaks
where the half-angle is b: the primary at ``b = +primary_shift`` (toward the tip), the coloured
secondary at ``b = -secondary_shift`` (toward the root). A tangent jitter j (per-strand bias plus
per-pixel noise) tilts the tangent along the strand, which moves both peaks by +j. Every
``sqrt(1 - x^2)`` argument is clamped to [0, 1] (rounding makes |T.L| exceed 1 otherwise).

The terms are symmetric in L and V (the diffuse term reads L only), and flipping T negates the
shifts (``shifted(-T, b) == shifted(T, -b)``).

Packed inputs (built by :mod:`hairtool.preview.render`):

``lights`` (L, LIGHT_FIELDS) float64, one row per light::

    [kind (0 distant, 1 sphere, 2 dome, 3 rect), x, y, z (toward-light unit vector, or the sphere's /
     rect's centre), r, g, b (colour * intensity * 2^exposure), radius^2 (sphere; 0 = point) or area
     (rect), shadow slot (-1 none), nx, ny, nz (rect: unit emission axis, the light's -Z)]

A sphere light gives irradiance ``E pi r^2 / d^2`` (``E / d^2`` for r = 0), a rect light
``E A max(0, cos) / d^2`` with cos between its emission axis and the direction to the point (light
from its centre, A its area). A dome light is a uniform sky with no direction: it adds
``E * diffuse * base`` to hair (no highlights) and ``E * base`` to meshes, never shadowed.

``material`` (MATERIAL_FIELDS,) float64, see the ``M_*`` indices.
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
#: The serial part of a parallel kernel, run by threads on parts of a range without the GIL
#: (:mod:`hairtool.kernels.threads`).
RANGE = {"cache": True, "nogil": True, "error_model": "numpy", "_nrt": False}

LIGHT_FIELDS = 12
L_KIND, L_X, L_Y, L_Z, L_R, L_G, L_B, L_RADIUS2, L_SLOT, L_NX, L_NY, L_NZ = range(LIGHT_FIELDS)
DISTANT, SPHERE, DOME, RECT = 0, 1, 2, 3

MATERIAL_FIELDS = 18
(
    M_DIFFUSE,
    M_AMBIENT,
    M_P1,
    M_K1,
    M_C1R,
    M_C1G,
    M_C1B,
    M_P2,
    M_K2,
    M_T2R,
    M_T2G,
    M_T2B,
    M_SHIFT1,
    M_SHIFT2,
    M_COS1,  # cos and sin of 2 x the primary shift (precomputed: see shade_hair)
    M_SIN1,
    M_COS2,  # ... of 2 x (-secondary shift)
    M_SIN2,
) = range(MATERIAL_FIELDS)


def shift_rotations(material: np.ndarray) -> None:
    """Fill M_COS1.. M_SIN2 of a material from its M_SHIFT1 / M_SHIFT2 (radians)."""
    material[M_COS1] = math.cos(2.0 * material[M_SHIFT1])
    material[M_SIN1] = math.sin(2.0 * material[M_SHIFT1])
    material[M_COS2] = math.cos(-2.0 * material[M_SHIFT2])
    material[M_SIN2] = math.sin(-2.0 * material[M_SHIFT2])


# ---------------------------------------------------------------------------------------- hashing
@njit(**INLINE)
def mix64(x):
    """SplitMix64 finalizer (uint64 -> uint64), the one hash behind every seeded choice here."""
    x = np.uint64(x)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@njit(**INLINE)
def hash_u01(a, b, c, seed):
    """Uniform float in [0, 1) from four integers (strand, x, y, seed)."""
    h = mix64(np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(a))
    h = mix64(h ^ (np.uint64(b) * np.uint64(0xD1B54A32D192ED03)))
    h = mix64(h ^ (np.uint64(c) * np.uint64(0x8CB92BA72F3D8DD7)))
    return float(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(**RANGE)
def _strand_bias_kernel_part(start, stop, worker, strand_ids, seed, amount, out):
    """Serial part of :func:`strand_bias_kernel`: its items (c) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for c in range(start, stop):
        out[c] = amount * (2.0 * hash_u01(strand_ids[c], 0x5EED, 0, seed) - 1.0)


def strand_bias_kernel(strand_ids, seed, amount, out):
    """Per-strand tangent bias (C,) float32: uniform in [-amount, amount] radians, from the strand id."""
    parallel_range(_strand_bias_kernel_part, len(strand_ids), strand_ids, seed, amount, out, grain=4096)


# ---------------------------------------------------------------------------------------- terms
@njit(**INLINE)
def kajiya_kay_rotated(tx, ty, tz, lx, ly, lz, vx, vy, vz, c1, s1, c2, s2, p1, p2):
    """:func:`kajiya_kay_terms` given (cos 2 b, sin 2 b) of both half-angle shifts."""
    s_i = tx * lx + ty * ly + tz * lz
    s_r = tx * vx + ty * vy + tz * vz
    s_i = min(1.0, max(-1.0, s_i))
    s_r = min(1.0, max(-1.0, s_r))
    c_i = math.sqrt(max(0.0, 1.0 - s_i * s_i))
    c_r = math.sqrt(max(0.0, 1.0 - s_r * s_r))
    # cos and sin of theta_i + theta_r
    cos_sum = c_i * c_r - s_i * s_r
    sin_sum = s_i * c_r + c_i * s_r
    x1 = cos_sum * c1 + sin_sum * s1
    x2 = cos_sum * c2 + sin_sum * s2
    spec1 = math.pow(min(x1, 1.0), p1) if x1 > 0.0 else 0.0
    spec2 = math.pow(min(x2, 1.0), p2) if x2 > 0.0 else 0.0
    return c_i, spec1, spec2


@njit(**INLINE)
def kajiya_kay_terms(tx, ty, tz, lx, ly, lz, vx, vy, vz, b1, b2, p1, p2):
    """(diffuse, primary, secondary) for unit T, L, V; peaks at half-angles b1 and b2 (radians).

    Every term is in [0, 1]. b1 > 0 shifts toward the tip; pass b2 = -secondary_shift.
    """
    return kajiya_kay_rotated(
        tx,
        ty,
        tz,
        lx,
        ly,
        lz,
        vx,
        vy,
        vz,
        math.cos(2.0 * b1),
        math.sin(2.0 * b1),
        math.cos(2.0 * b2),
        math.sin(2.0 * b2),
        p1,
        p2,
    )


#: Below this |2 x jitter| (radians) its cosine and sine come from their Taylor polynomials (error
#: < 3e-13), above it from libm.
SMALL_ANGLE = 0.25


@njit(**INLINE)
def cos_sin(x):
    """(cos x, sin x); a short polynomial for the small angles tangent jitter makes."""
    if abs(x) < SMALL_ANGLE:
        x2 = x * x
        c = 1.0 - x2 * (0.5 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0 - x2 * (1.0 / 40320.0))))
        sn = x * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 * (1.0 / 5040.0 - x2 * (1.0 / 362880.0)))))
        return c, sn
    return math.cos(x), math.sin(x)


@njit(**INLINE)
def light_at(lights, k, px, py, pz):
    """(lx, ly, lz, r, g, b) unit toward-light vector and irradiance colour of light k at p."""
    r, g, b = lights[k, L_R], lights[k, L_G], lights[k, L_B]
    lx, ly, lz = lights[k, L_X], lights[k, L_Y], lights[k, L_Z]
    if lights[k, L_KIND] != DISTANT:
        dx = lx - px
        dy = ly - py
        dz = lz - pz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > 0.0:
            inv = 1.0 / math.sqrt(d2)
            radius2 = lights[k, L_RADIUS2]
            falloff = (math.pi * radius2 / d2) if radius2 > 0.0 else 1.0 / d2
            if lights[k, L_KIND] == RECT:  # from the centre, cosine falloff about the emission axis
                cos_e = -(dx * lights[k, L_NX] + dy * lights[k, L_NY] + dz * lights[k, L_NZ]) * inv
                falloff = radius2 * max(cos_e, 0.0) / d2
            lx, ly, lz = dx * inv, dy * inv, dz * inv
            r, g, b = r * falloff, g * falloff, b * falloff
        else:
            lx, ly, lz, r, g, b = 0.0, 0.0, 1.0, 0.0, 0.0, 0.0
    return lx, ly, lz, r, g, b


@njit(**INLINE)
def shade_hair(px, py, pz, tx, ty, tz, vx, vy, vz, br, bg, bb, vis, jitter, lights, material):
    """Linear RGB of a hair point: ambient + sum over lights of vis * E * (diffuse + 2 highlights).

    T and V unit; (br, bg, bb) the base colour; vis (L,) visibility per light (1 unshadowed);
    jitter radians added to both highlight half-angles.
    """
    kd = material[M_DIFFUSE]
    ka = material[M_AMBIENT]
    # the shifted half-angles b + jitter as rotations: the shifts' cos/sin come precomputed, the
    # jitter's once per point (not four trigonometric calls per light)
    cj, sj = cos_sin(2.0 * jitter)
    c1 = material[M_COS1] * cj - material[M_SIN1] * sj
    s1 = material[M_SIN1] * cj + material[M_COS1] * sj
    c2 = material[M_COS2] * cj - material[M_SIN2] * sj
    s2 = material[M_SIN2] * cj + material[M_COS2] * sj
    p1 = material[M_P1]
    p2 = material[M_P2]
    k1 = material[M_K1]
    k2 = material[M_K2]
    r = ka * br
    g = ka * bg
    b = ka * bb
    for k in range(lights.shape[0]):
        v = vis[k]
        if v <= 0.0:
            continue
        if lights[k, L_KIND] == DOME:  # uniform sky: diffuse only, no direction, no shadow
            r += lights[k, L_R] * kd * br
            g += lights[k, L_G] * kd * bg
            b += lights[k, L_B] * kd * bb
            continue
        lx, ly, lz, er, eg, eb = light_at(lights, k, px, py, pz)
        diffuse, spec1, spec2 = kajiya_kay_rotated(tx, ty, tz, lx, ly, lz, vx, vy, vz, c1, s1, c2, s2, p1, p2)
        h1 = k1 * spec1
        h2 = k2 * spec2
        r += v * er * (kd * diffuse * br + h1 * material[M_C1R] + h2 * material[M_T2R] * br)
        g += v * eg * (kd * diffuse * bg + h1 * material[M_C1G] + h2 * material[M_T2G] * bg)
        b += v * eb * (kd * diffuse * bb + h1 * material[M_C1B] + h2 * material[M_T2B] * bb)
    return r, g, b


@njit(**INLINE)
def shade_mesh(px, py, pz, nx, ny, nz, vx, vy, vz, br, bg, bb, vis, lights, material):
    """Linear RGB of an opaque mesh point: ambient + Lambert, the normal turned toward the eye."""
    if nx * vx + ny * vy + nz * vz < 0.0:
        nx, ny, nz = -nx, -ny, -nz
    ka = material[M_AMBIENT]
    r = ka * br
    g = ka * bg
    b = ka * bb
    for k in range(lights.shape[0]):
        v = vis[k]
        if v <= 0.0:
            continue
        if lights[k, L_KIND] == DOME:  # uniform sky, unshadowed
            r += lights[k, L_R] * br
            g += lights[k, L_G] * bg
            b += lights[k, L_B] * bb
            continue
        lx, ly, lz, er, eg, eb = light_at(lights, k, px, py, pz)
        d = nx * lx + ny * ly + nz * lz
        if d <= 0.0:
            continue
        r += v * er * d * br
        g += v * eg * d * bg
        b += v * eb * d * bb
    return r, g, b


# ---------------------------------------------------------------------------------------- batch kernels
@njit(**RANGE)
def _terms_kernel_part(start, stop, worker, tangents, to_light, to_eye, b1, b2, p1, p2, out):
    """Serial part of :func:`terms_kernel`: its items (i) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for i in range(start, stop):
        d, s1, s2 = kajiya_kay_terms(
            tangents[i, 0],
            tangents[i, 1],
            tangents[i, 2],
            to_light[i, 0],
            to_light[i, 1],
            to_light[i, 2],
            to_eye[i, 0],
            to_eye[i, 1],
            to_eye[i, 2],
            b1,
            b2,
            p1,
            p2,
        )
        out[i, 0] = d
        out[i, 1] = s1
        out[i, 2] = s2


def terms_kernel(tangents, to_light, to_eye, b1, b2, p1, p2, out):
    """(N, 3) float64 diffuse, primary, secondary for rows of T, L, V (N, 3); for tests and tools."""
    parallel_range(
        _terms_kernel_part, tangents.shape[0], tangents, to_light, to_eye, b1, b2, p1, p2, out, grain=4096
    )


@njit(**INLINE)
def _eye_vector(eye, persp, px, py, pz):
    """Unit vector from p toward the eye (perspective) or the camera's back axis (orthographic)."""
    vx, vy, vz = eye[0], eye[1], eye[2]
    if persp:
        vx, vy, vz = vx - px, vy - py, vz - pz
        n = math.sqrt(vx * vx + vy * vy + vz * vz)
        if n > 0.0:
            vx, vy, vz = vx / n, vy / n, vz / n
        else:
            vx, vy, vz = 0.0, 0.0, 1.0
    return vx, vy, vz


@njit(**INLINE)
def shade_strand_vertices(
    c, points, tangents, offsets, colors, color_per_vertex, vis, bias, eye, persp, lights, material,
    light_vis, out,
):  # fmt: skip
    """The shaded colour of every vertex of strand ``c`` into ``out`` (the k-buffer tail's colours):
    one body for the CPU kernel and the GPU's (``light_vis``: a scratch row of MAX_LIGHTS)."""
    jitter = bias[c] if len(bias) else 0.0
    for i in range(offsets[c], offsets[c + 1]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        vx, vy, vz = _eye_vector(eye, persp, px, py, pz)
        for k in range(lights.shape[0]):
            slot = int(lights[k, L_SLOT])
            light_vis[k] = vis[i, slot] if slot >= 0 else 1.0
        ci = np.int64(i) if color_per_vertex else np.int64(c)
        r, g, b = shade_hair(
            px, py, pz, tangents[i, 0], tangents[i, 1], tangents[i, 2], vx, vy, vz,
            colors[ci, 0], colors[ci, 1], colors[ci, 2], light_vis, jitter, lights, material,
        )  # fmt: skip
        out[i, 0] = r
        out[i, 1] = g
        out[i, 2] = b


@njit(**RANGE)
def _vertex_colors_kernel_part(
    start,
    stop,
    worker,
    points,
    tangents,
    offsets,
    colors,
    color_per_vertex,
    vis,
    bias,
    eye,
    persp,
    lights,
    material,
    scratch,
    out,
):
    """Serial part of :func:`vertex_colors_kernel`: its items (c) ``start:stop``; ``worker``
    indexes per-thread scratch (:func:`hairtool.kernels.threads.parallel_range`)."""

    for c in range(start, stop):
        shade_strand_vertices(
            c, points, tangents, offsets, colors, color_per_vertex, vis, bias, eye, persp, lights, material,
            scratch[worker], out,
        )  # fmt: skip


def vertex_colors_kernel(
    points,
    tangents,
    offsets,
    colors,
    color_per_vertex,
    vis,
    bias,
    eye,
    persp,
    lights,
    material,
    scratch,
    out,
):
    """Shade every hair vertex (no per-pixel noise): (S, 3) float32 linear RGB.

    points/tangents (S, 3); offsets (C+1,); colors (C or S, 3); vis (S, Ls) visibility per
    shadowed light slot (Ls may be 0); bias (C,) or (0,) per-strand jitter (radians); eye (3,)
    the eye position (perspective) or the unit back axis (orthographic); scratch (T, L) float64.
    Parallel over strands.
    """
    parallel_range(
        _vertex_colors_kernel_part,
        len(offsets) - 1,
        points,
        tangents,
        offsets,
        colors,
        color_per_vertex,
        vis,
        bias,
        eye,
        persp,
        lights,
        material,
        scratch,
        out,
        grain=64,
    )
