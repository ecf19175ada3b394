"""hairtool's own sample groom, generated: ``sample_assets/sample_groom.usda`` is this, written.

The real third-party grooms stay outside the repository; this module makes a small,
synthetic, fully deterministic stand-in (numpy ``default_rng`` with a fixed seed, numpy-only
geometry) that exercises the same code paths. It lives in the package so that an installed
hairtool (``hairtool bench`` with no groom) can make the sample without the repository.

What the groom contains (defaults: ``--guides 300 --seed 7``):

* Units and axes: centimetres (``metersPerUnit = 0.01``), ``upAxis = "Y"``, the character
  faces +Z, so its *left* is +X.
* Scalp (``/Groom/scalp``): the upper part of an ellipsoid (radii 8 x 10 x 9.5 cm along
  X, Y, Z, centre at y = 160 cm, so the groom sits far from the origin as real ones do), cut
  at a hairline that is high at the forehead (55 degrees from the crown), at the ear line on
  the sides (~96 degrees) and low at the nape (110 degrees); open at the face.  It is a polar
  grid of 3008 triangles (64 azimuth segments x 24 rings, a fan at the crown), wound
  counter-clockwise seen from outside, with analytic unit normals per corner and UVs per
  corner from an azimuthal-equidistant projection centred on the crown (the cap is a disk, so
  the map has no seam; every UV triangle is positively oriented), ``face_ids = arange(F)``.
* Guides: LINEAR curves, two groups that meet at a centre parting along the top of the head
  (``/Groom/guides/left`` for roots at x > 0, ``/Groom/guides/right`` for x < 0; no roots
  within 0.25 cm of the parting plane x = 0).  Roots are spread over the scalp (area-weighted
  samples thinned by a minimum distance) and lie exactly on its triangles.  Lengths grow
  from ~8 cm at the forehead to ~25 cm at the nape, +-15 % noise; each guide has 12 to 24
  points (proportional to length).  Every strand first grows along the scalp normal, is
  combed to its side of the parting (and slightly back), droops under gravity, slides over
  the head instead of entering it (no point is inside the head ellipsoid; a small,
  tip-growing offset gives the hair volume) and curls: a helix around the strand whose
  radius grows toward the tip, strong on about a third of the strands.
* Widths: per-point diameters tapering linearly from 0.008 cm (root) to 0.002 cm (tip).
* Primvars: ``rootUV`` (uniform ``texCoord2f[]``), the scalp UV under each root.

An optional head-turn animation (:func:`build_head_turn_animation`, ``--animated``) turns the
head +-35 degrees about the neck's vertical axis (one sinusoid over 240 frames at 24 fps;
frame 1 is the rest pose) with the hair lagging and swinging behind it.

``sample_assets/make_sample_groom.py`` writes it (regenerate from the repository root)::

    python sample_assets/make_sample_groom.py                     # sample_assets/sample_groom.usda
    python sample_assets/make_sample_groom.py -o out.usda --guides 500 --seed 3
    python sample_assets/make_sample_groom.py --animated sample_assets/sample_groom_anim.usda

The build functions need only numpy and :mod:`hairtool.curves`; writing needs
:func:`hairtool.usd.write_groom` (and usd-core).
"""

from __future__ import annotations

import numpy as np

from hairtool.curves import Basis, Curves, Groom, Primvar, Scalp

#: Centre of the head ellipsoid (cm).
HEAD_CENTER = (0.0, 160.0, 0.0)
#: Radii of the head ellipsoid along X (ear to ear), Y (up), Z (face to back), cm.
HEAD_RADII = (8.0, 10.0, 9.5)
#: Polar angle (from the crown, +Y) of the hairline at the forehead and at the nape, degrees.
HAIRLINE_FRONT_DEG = 55.0
HAIRLINE_BACK_DEG = 110.0
#: Guide lengths before noise: at the front of the scalp and at the back, cm.
LENGTH_FRONT = 8.0
LENGTH_BACK = 25.0
LENGTH_NOISE = 0.15
#: Fewest and most points per guide.
MIN_POINTS = 12
MAX_POINTS = 24
#: Root and tip diameters, cm.
ROOT_WIDTH = 0.008
TIP_WIDTH = 0.002
#: No roots closer than this to the parting plane x = HEAD_CENTER[0], cm.
PARTING_GAP = 0.25
#: Strands are kept at least this far outside the head ellipsoid (cm); the rest pose uses
#: SHELL_OFFSET plus a per-strand lift growing toward the tip, the animation ANIM_SHELL_OFFSET.
SHELL_OFFSET = 0.15
ANIM_SHELL_OFFSET = 0.1
#: The neck's vertical axis (x, z) the head turns about, cm.
NECK_AXIS_XZ = (0.0, -1.0)

GROUP_NAMES = ("/Groom/guides/left", "/Groom/guides/right")
SCALP_NAME = "/Groom/scalp"
HEAD_NAME = "/Groom/head"
#: The head mesh lies this far inside the scalp's ellipsoid (cm): under the cap where hair grows,
#: the face and neck elsewhere, so the first picture reads as hair on a head.
HEAD_INSET = 0.08
DEFAULT_SEED = 7


# --------------------------------------------------------------------------------------------
# ellipsoid helpers


def _normalize(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(length > 0, length, 1.0)


def ellipsoid_value(points: np.ndarray, center=HEAD_CENTER, radii=HEAD_RADII, offset=0.0) -> np.ndarray:
    """(...,) ``sum(((p - center) / (radii + offset))**2)``: < 1 inside, 1 on, > 1 outside."""
    off = np.asarray(offset, np.float64)
    q = (np.asarray(points, np.float64) - np.asarray(center)) / (np.asarray(radii) + off[..., None])
    return np.einsum("...i,...i->...", q, q)


def ellipsoid_normal(points: np.ndarray, center=HEAD_CENTER, radii=HEAD_RADII) -> np.ndarray:
    """(..., 3) unit outward normal of the ellipsoid level set through each point."""
    r = np.asarray(radii, np.float64)
    return _normalize((np.asarray(points, np.float64) - np.asarray(center)) / (r * r))


def _push_out(points: np.ndarray, offset, center=HEAD_CENTER, radii=HEAD_RADII) -> np.ndarray:
    """Move points inside the ellipsoid grown by ``offset`` radially (from the centre) onto it."""
    c = np.asarray(center, np.float64)
    f = ellipsoid_value(points, center, radii, offset)
    inside = f < 1.0
    scale = np.where(inside, 1.0 / np.sqrt(np.where(inside, f, 1.0)), 1.0)
    return c + (points - c) * scale[..., None]


def hairline_polar_angle(azimuth: np.ndarray) -> np.ndarray:
    """Polar angle (radians from +Y) of the hairline at each azimuth (0 = front, +Z)."""
    w = ((1.0 + np.cos(azimuth)) / 2.0) ** 2
    return np.radians(HAIRLINE_BACK_DEG + (HAIRLINE_FRONT_DEG - HAIRLINE_BACK_DEG) * w)


# --------------------------------------------------------------------------------------------
# scalp


def build_scalp(
    n_azimuth: int = 64,
    n_rings: int = 24,
    center: tuple[float, float, float] = HEAD_CENTER,
    radii: tuple[float, float, float] = HEAD_RADII,
) -> Scalp:
    """The scalp cap: the head ellipsoid above the hairline, as a polar triangle grid.

    Returns a :class:`Scalp` with ``n_azimuth * (2 * n_rings - 1)`` triangles (3008 by
    default), vertices on the ellipsoid, counter-clockwise winding seen from outside, analytic
    unit normals per corner and azimuthal-projection UVs in [0, 1]^2 per corner.
    """
    c = np.asarray(center, np.float64)
    r = np.asarray(radii, np.float64)
    phi = 2.0 * np.pi * np.arange(n_azimuth) / n_azimuth  # 0 = +Z (front), pi/2 = +X (left)
    s = np.arange(1, n_rings + 1) / n_rings
    theta = s[:, None] * hairline_polar_angle(phi)[None, :]  # (rings, azimuth)
    theta = np.concatenate([[0.0], theta.ravel()])
    phi_v = np.concatenate([[0.0], np.tile(phi, n_rings)])
    unit = np.stack([np.sin(theta) * np.sin(phi_v), np.cos(theta), np.sin(theta) * np.cos(phi_v)], axis=1)
    vertices = c + r * unit

    def ring(j: int, i: np.ndarray) -> np.ndarray:  # vertex index of ring j (1-based), azimuth i
        return 1 + (j - 1) * n_azimuth + (i % n_azimuth)

    i = np.arange(n_azimuth)
    tris = [np.stack([np.zeros_like(i), ring(1, i + 1), ring(1, i)], axis=1)]
    for j in range(1, n_rings):
        a, b = ring(j, i), ring(j, i + 1)
        a2, b2 = ring(j + 1, i), ring(j + 1, i + 1)
        tris.append(np.stack([a, b, b2], axis=1))
        tris.append(np.stack([a, b2, a2], axis=1))
    triangles = np.concatenate(tris).astype(np.int32)

    # Orient counter-clockwise seen from outside (checked, not assumed).
    corners = vertices[triangles]
    geo = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    outward = np.einsum("ij,ij->i", geo, ellipsoid_normal(corners.mean(axis=1), c, r))
    if np.all(outward < 0):
        triangles = triangles[:, ::-1].copy()
    elif not np.all(outward > 0):
        raise AssertionError("scalp triangles have mixed orientation")

    # Azimuthal-equidistant UVs centred on the crown: the cap is a disk, so no seam.
    rho = theta / np.radians(HAIRLINE_BACK_DEG)
    uv_v = np.stack([0.5 + 0.5 * rho * np.sin(phi_v), 0.5 + 0.5 * rho * np.cos(phi_v)], axis=1)
    uvs = uv_v[triangles]
    e1, e2 = uvs[:, 1] - uvs[:, 0], uvs[:, 2] - uvs[:, 0]
    if np.all(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0):  # keep the UV map unmirrored
        uv_v[:, 0] = 1.0 - uv_v[:, 0]
        uvs = uv_v[triangles]

    vertices32 = vertices.astype(np.float32)
    normals = ellipsoid_normal(vertices, c, r)[triangles]
    num_faces = len(triangles)
    return Scalp(
        vertices=vertices32,
        triangles=triangles,
        uvs=uvs.astype(np.float32),
        normals=normals.astype(np.float32),
        face_ids=np.arange(num_faces, dtype=np.int32),
        mesh_ids=np.zeros(num_faces, dtype=np.int32),
        mesh_names=(SCALP_NAME,),
    )


# --------------------------------------------------------------------------------------------
# guides


def _sample_roots(
    scalp: Scalp, num: int, rng: np.random.Generator, center: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Spread ``num`` points over the scalp: area-weighted samples thinned by a minimum distance.

    Returns (triangle index (num,), barycentric coordinates (num, 3)).
    """
    areas = scalp.areas
    num_candidates = max(40 * num, 1000)
    tri = rng.choice(len(areas), size=num_candidates, p=areas / areas.sum())
    r1, r2 = rng.random(num_candidates), rng.random(num_candidates)
    sq = np.sqrt(r1)
    bary = np.stack([1.0 - sq, sq * (1.0 - r2), sq * r2], axis=1)
    pos = np.einsum("ij,ijk->ik", bary, scalp.corners[tri].astype(np.float64))
    keep = np.abs(pos[:, 0] - center[0]) >= PARTING_GAP
    tri, bary, pos = tri[keep], bary[keep], pos[keep]

    min_dist = 0.8 * np.sqrt(areas.sum() / num)
    while True:
        alive = np.ones(len(pos), dtype=bool)
        chosen: list[int] = []
        for k in range(len(pos)):
            if not alive[k]:
                continue
            chosen.append(k)
            if len(chosen) == num:
                break
            d2 = np.einsum("ij,ij->i", pos - pos[k], pos - pos[k])
            alive &= d2 >= min_dist * min_dist
        if len(chosen) == num:
            idx = np.asarray(chosen)
            return tri[idx], bary[idx]
        min_dist *= 0.9


def build_guides(
    scalp: Scalp,
    num_guides: int = 300,
    seed: int = DEFAULT_SEED,
    *,
    center: tuple[float, float, float] = HEAD_CENTER,
    radii: tuple[float, float, float] = HEAD_RADII,
) -> Curves:
    """Guide curves rooted on ``scalp`` (which must cover the ellipsoid ``center``/``radii``).

    Two groups split at the centre parting x = center[0]: group 0 ``/Groom/guides/left``
    (x > 0, combed to +X), group 1 ``/Groom/guides/right`` (x < 0, combed to -X); curves are
    ordered by group.  LINEAR curves of 12 to 24 points, float32 points (P, 3) and widths
    (P,), uniform primvar ``rootUV`` (C, 2).
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(center, np.float64)
    tri, bary = _sample_roots(scalp, num_guides, rng, c)
    roots = np.einsum("ij,ijk->ik", bary, scalp.corners[tri].astype(np.float64))
    root_normals = _normalize(np.einsum("ij,ijk->ik", bary, scalp.normals[tri].astype(np.float64)))
    root_uv = np.einsum("ij,ijk->ik", bary, scalp.uvs[tri].astype(np.float64))

    group = np.where(roots[:, 0] > c[0], 0, 1).astype(np.int32)
    order = np.argsort(group, kind="stable")
    tri, bary, roots, root_normals, root_uv, group = (
        a[order] for a in (tri, bary, roots, root_normals, root_uv, group)
    )
    num = len(roots)

    # Lengths: LENGTH_FRONT at the front-most scalp vertex, LENGTH_BACK at the back-most.
    z = scalp.vertices[:, 2].astype(np.float64)
    depth = (z.max() - roots[:, 2]) / (z.max() - z.min())
    length = LENGTH_FRONT + (LENGTH_BACK - LENGTH_FRONT) * np.clip(depth, 0.0, 1.0)
    length *= 1.0 + rng.uniform(-LENGTH_NOISE, LENGTH_NOISE, num)
    lo, hi = LENGTH_FRONT * (1 - LENGTH_NOISE), LENGTH_BACK * (1 + LENGTH_NOISE)
    counts = np.rint(MIN_POINTS + (MAX_POINTS - MIN_POINTS) * (length - lo) / (hi - lo))
    counts = np.clip(counts, MIN_POINTS, MAX_POINTS).astype(np.int32)
    seg = length / (counts - 1)

    # Style: combed to its side of the parting and a little back, with per-strand noise.
    side = np.where(group == 0, 1.0, -1.0)
    comb = np.stack([side, np.zeros(num), np.full(num, -0.35)], axis=1)
    comb = _normalize(comb + rng.normal(0.0, 0.15, (num, 3)))
    down = np.array([0.0, -1.0, 0.0])
    lift = rng.uniform(0.0, 1.0, num)  # extra offset from the head at the tip (volume), cm
    strong = rng.random(num) < 0.35
    curl_tilt = np.radians(np.where(strong, rng.uniform(40.0, 55.0, num), rng.uniform(4.0, 14.0, num)))
    curl_step = 2.0 * np.pi / rng.uniform(4.5, 6.5, num)  # helix phase advance per point
    curl_phase = rng.uniform(0.0, 2.0 * np.pi, num)

    n_max = int(counts.max())
    pts = np.zeros((num, n_max, 3))
    pts[:, 0] = roots
    direction = root_normals.copy()  # the strand's axis; the curl winds around it
    e1 = _normalize(np.cross(direction, np.array([0.0, 0.0, 1.0])) + np.array([1e-3, 0.0, 0.0]))
    for k in range(1, n_max):
        t = np.minimum(k / (counts - 1), 1.0)
        prev = pts[:, k - 1]
        if k >= 2:
            # Combed along the head (tangent to it here), fading along the strand as gravity
            # takes over; near the head, slide along it rather than into it.
            nrm = ellipsoid_normal(prev, c, radii)
            comb_t = _normalize(comb - np.einsum("ij,ij->i", comb, nrm)[:, None] * nrm)
            w = 0.8 * (1.0 - t) ** 2
            target = _normalize(w[:, None] * comb_t + (1.0 - w)[:, None] * down)
            direction = _normalize(direction + 0.6 * (target - direction))
            near = ellipsoid_value(prev, c, radii, SHELL_OFFSET + lift + 0.5) < 1.0
            inward = np.minimum(np.einsum("ij,ij->i", direction, nrm), 0.0)
            direction = _normalize(direction - np.where(near, inward, 0.0)[:, None] * nrm)
        e1 = _normalize(e1 - np.einsum("ij,ij->i", e1, direction)[:, None] * direction)
        e2 = np.cross(direction, e1)
        tilt = curl_tilt * t**1.3
        psi = curl_phase + curl_step * k
        helix = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
        step = np.cos(tilt)[:, None] * direction + np.sin(tilt)[:, None] * helix
        offset = SHELL_OFFSET + lift * t
        p = prev + seg[:, None] * step
        for _ in range(3):  # keep outside the head, and keep the segment length
            p = _push_out(p, offset, c, radii)
            p = prev + seg[:, None] * _normalize(p - prev)
        pts[:, k] = _push_out(p, offset, c, radii)

    valid = np.arange(n_max)[None, :] < counts[:, None]
    points = pts[valid]
    t_point = (np.arange(n_max)[None, :] / (counts[:, None] - 1))[valid]
    widths = ROOT_WIDTH + (TIP_WIDTH - ROOT_WIDTH) * t_point
    # The roots are exactly the barycentric points (float64 -> float32 rounding only).
    return Curves(
        points=points.astype(np.float32),
        counts=counts,
        basis=np.full(num, Basis.LINEAR, np.int8),
        widths=widths.astype(np.float32),
        group_ids=group,
        group_names=GROUP_NAMES,
        primvars={"rootUV": Primvar(root_uv.astype(np.float32), "uniform", "texCoord2f[]")},
    )


def build_head(
    n_azimuth: int = 48,
    n_rings: int = 32,
    center: tuple[float, float, float] = HEAD_CENTER,
    radii: tuple[float, float, float] = HEAD_RADII,
) -> Scalp:
    """A plain head under the scalp: the head ellipsoid shrunk by :data:`HEAD_INSET`, closed,
    as a latitude-longitude triangle grid with a neck (the lower cap stretched down by 40 %).

    Returned as a :class:`Scalp` (no UVs) only to reuse its writer: it is not grown on; the
    sample's guides name ``/Groom/scalp`` as their scalp (``hairtool:scalp``).
    """
    c = np.asarray(center, np.float64)
    r = np.asarray(radii, np.float64) - HEAD_INSET
    theta = np.pi * np.arange(1, n_rings) / n_rings  # rings between the poles
    phi = 2.0 * np.pi * np.arange(n_azimuth) / n_azimuth
    t, p = np.meshgrid(theta, phi, indexing="ij")
    unit = np.stack([np.sin(t) * np.sin(p), np.cos(t), np.sin(t) * np.cos(p)], axis=-1).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 1.0, 0.0]], unit, [[0.0, -1.0, 0.0]]])
    vertices = c + r * unit
    below = unit[:, 1] < 0
    vertices[below, 1] += 0.4 * r[1] * unit[below, 1]  # the neck: the lower half stretched down
    top, bottom = 0, len(vertices) - 1

    def at(j: int, i: np.ndarray) -> np.ndarray:
        return 1 + j * n_azimuth + (i % n_azimuth)

    i = np.arange(n_azimuth)
    tris = [np.stack([np.full_like(i, top), at(0, i + 1), at(0, i)], axis=1)]
    for j in range(n_rings - 2):
        tris.append(np.stack([at(j, i), at(j, i + 1), at(j + 1, i + 1)], axis=1))
        tris.append(np.stack([at(j, i), at(j + 1, i + 1), at(j + 1, i)], axis=1))
    tris.append(np.stack([at(n_rings - 2, i), at(n_rings - 2, i + 1), np.full_like(i, bottom)], axis=1))
    triangles = np.concatenate(tris).astype(np.int32)
    corners = vertices[triangles]
    geo = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    if np.einsum("ij,ij->i", geo, corners.mean(axis=1) - c).mean() < 0:
        triangles = triangles[:, ::-1].copy()
    normals = _normalize((vertices - c) / (r * r))[triangles]
    num_faces = len(triangles)
    return Scalp(
        vertices=vertices.astype(np.float32),
        triangles=triangles,
        uvs=None,
        normals=normals.astype(np.float32),
        face_ids=np.arange(num_faces, dtype=np.int32),
        mesh_ids=np.zeros(num_faces, dtype=np.int32),
        mesh_names=(HEAD_NAME,),
    )


def write_sample(path, groom: Groom | None = None, *, frames: int = 0, fps: float = 24.0) -> Groom:
    """Write the sample (default :func:`build_sample_groom`) as ``sample_assets/sample_groom.usda``
    is written: the guides, the scalp, the head, and ``hairtool:scalp`` on the guides' parent
    naming the scalp (so the two meshes need no ``--scalp``). ``frames`` > 0: the head-turn
    animation instead (guides, scalp and head time-sampled). Returns the groom."""
    from hairtool.usd import write_groom

    groom = groom or build_sample_groom()
    head = build_head()
    options = {}
    if frames:
        options = {
            "points_by_time": build_head_turn_animation(groom, frames=frames, fps=fps),
            "scalp_vertices_by_time": head_turn_scalp_vertices(groom.scalp, frames=frames, fps=fps),
            "mesh_vertices_by_time": [head_turn_scalp_vertices(head, frames=frames, fps=fps)],
        }
    write_groom(path, groom, meshes=[head], scalp_relationship=True, **options)
    return groom


def build_sample_groom(num_guides: int = 300, seed: int = DEFAULT_SEED) -> Groom:
    """The bundled sample groom: :func:`build_scalp` plus :func:`build_guides` (cm, Y up)."""
    scalp = build_scalp()
    guides = build_guides(scalp, num_guides=num_guides, seed=seed)
    return Groom(guides=guides, scalp=scalp, up_axis="Y", meters_per_unit=0.01, source="")


# --------------------------------------------------------------------------------------------
# head-turn animation


def head_turn_angle(frame, frames: int = 240, amplitude_deg: float = 35.0):
    """Head yaw (radians, about +Y; positive turns the face toward +X) at ``frame`` (1-based)."""
    return np.radians(amplitude_deg) * np.sin(2.0 * np.pi * (np.asarray(frame, np.float64) - 1.0) / frames)


def _rotate_y(points: np.ndarray, angle: np.ndarray, axis_xz=NECK_AXIS_XZ) -> np.ndarray:
    """Rotate points (..., 3) by ``angle`` (broadcast to ...) about the vertical axis at axis_xz."""
    ca, sa = np.cos(angle), np.sin(angle)
    x = points[..., 0] - axis_xz[0]
    zz = points[..., 2] - axis_xz[1]
    out = np.empty_like(points)
    out[..., 0] = ca * x + sa * zz + axis_xz[0]
    out[..., 1] = points[..., 1]
    out[..., 2] = -sa * x + ca * zz + axis_xz[1]
    return out


def head_turn_scalp_vertices(
    scalp: Scalp, frames: int = 240, fps: float = 24.0, amplitude_deg: float = 35.0
) -> dict[float, np.ndarray]:
    """Per-frame scalp vertices (V, 3) for the head turn of :func:`build_head_turn_animation`."""
    del fps  # the head turn is defined per frame
    v = scalp.vertices.astype(np.float64)
    return {
        float(f): _rotate_y(v, head_turn_angle(f, frames, amplitude_deg)).astype(np.float32)
        for f in range(1, frames + 1)
    }


def build_head_turn_animation(
    groom: Groom, frames: int = 240, fps: float = 24.0, amplitude_deg: float = 35.0
) -> dict[float, np.ndarray]:
    """Per-frame guide points for a head turn, keyed by time code 1.0 .. float(frames).

    The head (scalp and roots) yaws ``amplitude_deg * sin(2 pi (frame - 1) / frames)`` about
    the neck's vertical axis (x, z) = NECK_AXIS_XZ.  Every other point follows the head's yaw
    through a damped spring (world-space drag, damping ratio 0.3) whose natural frequency
    falls from ~5 Hz near the root to 0.35 Hz far along the strand, so the hair lags and
    swings behind the head, the more so toward the tips (up to about 11 degrees); each
    strand is then made inextensible again (follow-the-leader from the root; segment
    lengths stay within ~5 %) and kept outside the turned head ellipsoid.  Frame 1 is the
    rest pose (``groom.guides.points``); every frame is (P, 3) with the rest pose's dtype
    and the same counts.

    ``groom`` is meant to be :func:`build_sample_groom`'s (any seed or guide count): the
    collision shape is the HEAD_CENTER/HEAD_RADII ellipsoid, and every curve needs a point.
    Only the guides are animated; :func:`head_turn_scalp_vertices` gives the matching scalp.
    """
    guides = groom.guides
    rest = guides.points.astype(np.float64)
    counts = guides.counts.astype(np.int64)
    starts = guides.offsets[:-1]
    # Padded (C, n_max) point indices; past a curve's end they repeat its last point.
    n_max = int(counts.max()) if len(counts) else 0
    k = np.arange(n_max)
    padded = starts[:, None] + np.minimum(k[None, :], np.maximum(counts - 1, 0)[:, None])
    valid = k[None, :] < counts[:, None]
    rest_pad = rest[padded]
    seg = np.zeros(padded.shape)
    seg[:, 1:] = np.linalg.norm(np.diff(rest_pad, axis=1), axis=2)  # 0 past the end
    arc = np.cumsum(seg, axis=1)  # arc length from the root

    omega = 2.0 * np.pi * (0.35 + 5.0 * np.exp(-arc / 2.0))
    zeta = 0.3
    substeps = 8
    dt = 1.0 / (fps * substeps)
    period = frames / fps
    amp = np.radians(amplitude_deg)
    center = np.asarray(HEAD_CENTER, np.float64)
    inv_shell = 1.0 / (np.asarray(HEAD_RADII, np.float64) + ANIM_SHELL_OFFSET)

    angle = np.zeros(padded.shape)
    velocity = np.zeros(padded.shape)
    out: dict[float, np.ndarray] = {1.0: guides.points.copy()}
    for f in range(2, frames + 1):
        for sub in range(1, substeps + 1):
            time = (f - 2) / fps + sub * dt
            head = amp * np.sin(2.0 * np.pi * time / period)
            accel = omega * omega * (head - angle) - 2.0 * zeta * omega * velocity
            velocity += dt * accel
            angle += dt * velocity
        head = head_turn_angle(f, frames, amplitude_deg)
        angle[:, 0] = head
        velocity[:, 0] = amp * 2.0 * np.pi / period * np.cos(2.0 * np.pi * (f - 1) / frames)
        # Work in the turned head's frame: the roots are at rest there.  Follow the leader
        # from the root to keep every segment's rest length, and stay outside the head.
        local = _rotate_y(_rotate_y(rest_pad, angle), -head)
        local[:, 0] = rest_pad[:, 0]
        for j in range(1, n_max):
            prev = local[:, j - 1]
            p = local[:, j]
            for _ in range(2):
                d = p - prev
                d *= (seg[:, j] / np.maximum(np.sqrt((d * d).sum(axis=1)), 1e-12))[:, None]
                p = prev + d
                q = (p - center) * inv_shell
                value = (q * q).sum(axis=1)
                if value.min() >= 1.0:
                    break
                p = center + (p - center) * np.maximum(1.0, 1.0 / np.sqrt(value))[:, None]
            local[:, j] = p
        out[float(f)] = _rotate_y(local[valid], head).astype(guides.points.dtype)
    return out
