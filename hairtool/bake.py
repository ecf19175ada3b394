"""The bake: everything that final hair needs, computed once per groom (seed: "pre-compute and store").

``bake(groom, recipe) -> Bake`` is a pure function of the groom, the recipe and its seed.
Stages, in order (each a function below):

1. :func:`guide_frames`: each guide's root on the scalp (closest point), its normal and a
   stable tangent; guides of zero length are left out of interpolation.
2. :func:`density_per_face`: the recipe's density source (guides' root spacing, uniform, a
   painted image, a scalp primvar) times masks times the growth region.
3. :func:`place_roots`: exactly N child roots in proportion to density x area, stratified along
   a space-filling order of the faces (well spread, deterministic for a seed).
4. multi-strand weights (:mod:`hairtool.weights`): 3 guides around each child, barycentric.
5. :func:`assign_clumps`: clump centres (the guides, or placed like children), each child's
   clump and 2D offset in the centre's root frame.
6. deviations (mode coefficients growing toward the tip, strays), widths, LOD ranks.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from hairtool.curves import Groom, Scalp
from hairtool.errors import InputError
from hairtool.normalize import unit
from hairtool.validate import curve_lengths

#: Axis each stage up-axis token names (used for the no-UV reference tangent).
_UP = {"Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}
_FORWARD = {"Y": np.array([0.0, 0.0, 1.0]), "Z": np.array([0.0, -1.0, 0.0])}


@dataclass(frozen=True, eq=False)
class Bake:
    """Bake data. N children, K clump centres, G guides, F scalp triangles, M deviation modes, L LOD levels.

    Child arrays: ``root_face (N,) int32``, ``root_bary (N,3)``, ``root_uv (N,2)`` or None,
    ``root_position (N,3)``, ``root_normal (N,3)``, ``root_tangent (N,3)``, ``group (N,) int32``,
    ``guide_indices (N,3) int32``, ``guide_weights (N,3)``, ``clump_id (N,) int32``,
    ``clump_offset (N,2)`` (scene units, in the centre's root frame tangent/bitangent),
    ``combination (N,)`` (0 multi-strand .. 1 clump), ``deviation (N,M,2)`` (fractions of the
    strand length, normal/bitangent components per mode), ``width_scale (N,)``, ``stray (N,) bool``,
    ``lod_rank (N,)`` in [0, 1), ``lod_density``/``lod_width (N,L)`` or None.
    Clump arrays: ``clump_guide_indices (K,3)``, ``clump_guide_weights (K,3)``,
    ``clump_position (K,3)``, ``clump_normal (K,3)``, ``clump_tangent (K,3)``.
    Guide arrays: ``guide_root_normal (G,3)``, ``guide_root_tangent (G,3)``, ``guide_valid (G,) bool``.
    ``density (F,)`` hairs per scene unit² per scalp triangle; ``combination_face (F,)``.
    """

    root_face: np.ndarray
    root_bary: np.ndarray
    root_uv: np.ndarray | None
    root_position: np.ndarray
    root_normal: np.ndarray
    root_tangent: np.ndarray
    group: np.ndarray
    guide_indices: np.ndarray
    guide_weights: np.ndarray
    clump_id: np.ndarray
    clump_offset: np.ndarray
    combination: np.ndarray
    deviation: np.ndarray
    width_scale: np.ndarray
    stray: np.ndarray
    lod_rank: np.ndarray
    clump_guide_indices: np.ndarray
    clump_guide_weights: np.ndarray
    clump_position: np.ndarray
    clump_normal: np.ndarray
    clump_tangent: np.ndarray
    guide_root_normal: np.ndarray
    guide_root_tangent: np.ndarray
    guide_valid: np.ndarray
    density: np.ndarray
    combination_face: np.ndarray
    lod_density: np.ndarray | None = None
    lod_width: np.ndarray | None = None
    recipe: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def num_children(self) -> int:
        return int(len(self.root_face))


# ------------------------------------------------------------------------------ surface frames


def surface_frames(scalp: Scalp, face: np.ndarray, bary: np.ndarray, up_axis: str = "Y"):
    """Points, unit normals and stable unit tangents at surface points (face (Q,), bary (Q,3)).

    The tangent is the scalp's dP/du where it has UVs, else the up axis projected onto the
    tangent plane (the forward axis where the normal is along the up axis); it is orthogonal
    to the normal and never NaN. (A tangent field on a closed surface must vanish somewhere,
    so no choice is continuous everywhere; the frame only has to be the same at bake and at
    interpolation time, which storing it guarantees.)
    """
    corners = scalp.corners[face].astype(np.float64)
    pos = np.einsum("qk,qkd->qd", bary, corners)
    n = unit(np.einsum("qk,qkd->qd", bary, scalp.normals[face].astype(np.float64)))
    geometric = scalp.face_normals[face]
    n = np.where(np.linalg.norm(n, axis=1, keepdims=True) > 0.5, n, geometric)
    n = np.where(np.linalg.norm(n, axis=1, keepdims=True) > 0.5, n, _UP[up_axis])
    t = np.zeros_like(n)
    if scalp.uvs is not None:
        uv = scalp.uvs[face].astype(np.float64)
        e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
        d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
        det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
        ok = np.abs(det) > 1e-20
        t[ok] = (e1[ok] * d2[ok, 1:2] - e2[ok] * d1[ok, 1:2]) / det[ok, None]
    # project onto the tangent plane; where that leaves (almost) nothing, try the next reference
    t = unit(t)
    t = t - np.einsum("qd,qd->q", t, n)[:, None] * n
    for ref in (_UP[up_axis], _FORWARD[up_axis], np.array([1.0, 0.0, 0.0])):
        bad = np.linalg.norm(t, axis=1) < 0.1
        if not bad.any():
            break
        t[bad] = ref - (n[bad] @ ref)[:, None] * n[bad]
    t = unit(t)
    return pos, n, t


def guide_frames(groom: Groom):
    """Per guide: closest scalp point (face, bary), root normal and tangent, and validity.

    Returns (face (G,), bary (G,3), normal (G,3), tangent (G,3), valid (G,) bool): a guide is
    valid when it has points and nonzero length.
    """
    from hairtool import tolerances as tol
    from hairtool.spatial import ScalpLocator

    curves = groom.guides
    lengths = curve_lengths(curves)
    valid = (curves.counts > 0) & (lengths > tol.ZERO_LENGTH_REL * groom.size)
    roots = np.nan_to_num(curves.roots.astype(np.float64))
    hit = ScalpLocator(groom.scalp).query(roots)
    _, n, t = surface_frames(groom.scalp, hit.face, hit.bary, groom.up_axis)
    return hit.face, hit.bary, n, t, valid


# ----------------------------------------------------------------------------------- density


def growth_region(scalp: Scalp, guide_roots: np.ndarray, margin: float) -> np.ndarray:
    """(F,) bool: triangles within ``margin`` x (median guide root spacing) of a guide root."""
    tree = cKDTree(guide_roots)
    if len(guide_roots) >= 2:
        d, _ = tree.query(guide_roots, k=2)
        spacing = float(np.median(d[:, 1]))
    else:
        spacing = 0.0
    corners = scalp.corners.astype(np.float64)
    centroids = corners.mean(axis=1)
    reach = np.linalg.norm(corners - centroids[:, None], axis=2).max(axis=1)
    dist, _ = tree.query(centroids)
    # a triangle is in when any part of it can lie within the margin of a root
    return dist <= margin * spacing + reach


def guide_spacing_density(scalp: Scalp, guide_roots: np.ndarray, k: int = 6) -> np.ndarray:
    """(F,) relative density from guide root spacing: k / (pi r_k^2) at each triangle centroid."""
    k = min(k, len(guide_roots))
    centroids = scalp.corners.astype(np.float64).mean(axis=1)
    d, _ = cKDTree(guide_roots).query(centroids, k=k)
    r = np.asarray(d).reshape(len(centroids), -1)[:, -1]
    r = np.maximum(r, 1e-12 + 1e-6 * float(np.median(r)) if len(r) else 1e-12)
    return k / (np.pi * r * r)


def recipe_images(recipe) -> list[str]:
    """Every image file the recipe names (painted density, masks, combination, LOD maps), in
    order: what the command reads (at the I/O edge) and hands :func:`bake` as arrays."""
    d, lv = recipe.density, recipe.lod
    names = [d.image if d.source == "image" else ""]
    names += [m.image for m in d.masks]
    names.append(recipe.interpolation.combination_image)
    names += [name for level in lv for name in (level.density_image, level.width_image)]
    return list(dict.fromkeys(n for n in names if n))


def _map_source(
    scalp: Scalp, image: str, primvar: str, what: str, images: Mapping[str, np.ndarray]
) -> np.ndarray | None:
    """Per-face values of an image (on UVs) or a scalp primvar; None when neither is named."""
    from hairtool import maps

    if image:
        if image not in images:
            raise InputError(f"recipe: the {what} image {image} was not read (pass it in images=)")
        return maps.face_values_from_image(scalp, images[image])[:, 0].astype(np.float64)
    if primvar:
        values = maps.face_values_from_primvar(scalp, primvar)
        return np.asarray(values, dtype=np.float64).reshape(len(values), -1)[:, 0]
    return None


def density_per_face(
    groom: Groom, recipe, guide_roots: np.ndarray, images: Mapping[str, np.ndarray]
) -> np.ndarray:
    """(F,) density in hairs per scene unit² (or relative, when only proportions are known)."""
    scalp = groom.scalp
    d = recipe.density
    if d.source == "guides":
        density = guide_spacing_density(scalp, guide_roots)
    elif d.source == "uniform":
        density = np.full(scalp.num_triangles, d.value if d.value > 0 else 1.0)
    else:
        density = _map_source(scalp, d.image if d.source == "image" else "", d.primvar, "density", images)
        if density is None:
            raise InputError(f"recipe: [density].source = {d.source!r} needs [density].{d.source} to be set")
    for mask in d.masks:
        m = _map_source(scalp, mask.image, mask.primvar, "mask", images)
        if m is not None:
            density = density * (1.0 - m if mask.invert else m)
    if d.region == "guides":
        density = density * growth_region(scalp, guide_roots, d.region_margin)
    return np.clip(np.nan_to_num(density, nan=0.0, posinf=0.0), 0.0, None)


# ------------------------------------------------------------------------------------ roots


def _morton_order(points: np.ndarray) -> np.ndarray:
    """Indices sorting 3D points along a Z-order curve (10 bits per axis)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-30) * 1023).astype(np.uint64)
    code = np.zeros(len(points), dtype=np.uint64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(3 * bit + axis)
    return np.argsort(code, kind="stable")


def place_roots(
    scalp: Scalp, face_weight: np.ndarray, n: int, rng: np.random.Generator, placement: str = "stratified"
) -> tuple[np.ndarray, np.ndarray]:
    """N surface points distributed in proportion to ``face_weight`` (density x area).

    ``stratified``: the N quantiles (i + u_i)/N of the weight CDF taken along a space-filling
    order of the triangles, so per-triangle counts are exact to +-1 and neighbouring samples
    come from neighbouring triangles; inside a triangle the points follow an R2 low-discrepancy
    sequence with a random per-triangle offset. ``random``: independent samples (white noise).
    Returns face (N,) int32 and barycentrics (N,3) float64.
    """
    total = float(face_weight.sum())
    if n == 0 or total <= 0:
        return np.zeros(0, np.int32), np.zeros((0, 3))
    if placement == "random":
        face = rng.choice(len(face_weight), size=n, p=face_weight / total)
        r1, r2 = rng.random(n), rng.random(n)
    else:
        order = _morton_order(scalp.corners.astype(np.float64).mean(axis=1))
        cdf = np.cumsum(face_weight[order])
        u = (np.arange(n) + rng.random(n)) / n * cdf[-1]
        face = order[np.minimum(np.searchsorted(cdf, u, side="right"), len(order) - 1)]
        # rank of each sample among the samples of its triangle (samples are grouped by face)
        starts = np.flatnonzero(np.r_[True, face[1:] != face[:-1]])
        rank = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
        offset = rng.random((len(face_weight), 2))
        g = 1.32471795724474602596  # plastic number: R2 sequence
        r1 = np.mod(rank / g + offset[face, 0], 1.0)
        r2 = np.mod(rank / (g * g) + offset[face, 1], 1.0)
    s = np.sqrt(r1)
    bary = np.stack([1.0 - s, s * (1.0 - r2), s * r2], axis=1)
    return face.astype(np.int32), bary


# ----------------------------------------------------------------------------------- clumps


def assign_clumps(
    child_pos: np.ndarray,
    child_group: np.ndarray,
    centre_pos: np.ndarray,
    centre_group: np.ndarray,
    centre_normal: np.ndarray,
    centre_tangent: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Each child's nearest clump centre of its group, and its 2D offset in the centre's root frame.

    Returns clump_id (N,) int32 and offset (N,2): the child root minus the centre root,
    projected on the centre's (tangent, bitangent = normal x tangent) axes.
    """
    clump = np.zeros(len(child_pos), dtype=np.int32)
    for g in np.unique(child_group):
        members = np.flatnonzero(centre_group == g) if g >= 0 else np.arange(len(centre_pos))
        if len(members) == 0:
            members = np.arange(len(centre_pos))
        sel = np.flatnonzero(child_group == g)
        _, idx = cKDTree(centre_pos[members]).query(child_pos[sel])
        clump[sel] = members[idx]
    d = child_pos - centre_pos[clump]
    t = centre_tangent[clump]
    b = np.cross(centre_normal[clump], t)
    offset = np.stack([np.einsum("nd,nd->n", d, t), np.einsum("nd,nd->n", d, b)], axis=1)
    return clump, offset


# ------------------------------------------------------------------------------------ bake


def bake(groom: Groom, recipe, images: Mapping[str, np.ndarray] | None = None) -> Bake:
    """Bake a groom with a recipe (:class:`hairtool.recipe.Recipe`). Deterministic for the seed.

    ``images``: {file name: (H, W, C) float32} for every image the recipe names
    (:func:`recipe_images`), read by the caller: the bake reads no files.
    """
    import time

    from hairtool.weights import child_groups_from_guides, multistrand_weights

    if groom.scalp is None:
        raise InputError(f"{groom.source}: no scalp Mesh to grow children on (name one with --scalp)")
    timings: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        timings[name] = now - clock
        clock = now

    scalp, curves = groom.scalp, groom.guides
    rng = np.random.default_rng(recipe.children.seed)
    streams = rng.spawn(6)  # independent streams: adding a stage does not change the others
    _, _, g_normal, g_tangent, valid = guide_frames(groom)
    if not valid.any():
        raise InputError(f"{groom.source}: every guide has zero length: nothing to interpolate")
    roots = np.nan_to_num(curves.roots.astype(np.float64))
    lap("guide_frames")

    # density and child count
    images = dict(images or {})
    density = density_per_face(groom, recipe, roots[valid], images)
    areas = scalp.areas
    weight = density * areas
    if weight.sum() <= 0:
        raise InputError(f"{groom.source}: the density is zero everywhere on the scalp: no child can grow")
    n = recipe.children.count
    if n == 0:
        n = int(round(weight.sum()))
        if n == 0 or recipe.density.source == "guides":
            raise InputError(
                "recipe: [children].count = 0 takes the count from the density, which needs absolute units: "
                "set [density].source to 'uniform' (with value > 0), 'image' or 'primvar'"
            )
    else:
        density = density * (n / weight.sum())  # hairs per unit² that give exactly n
    lap("density")

    face, bary = place_roots(scalp, density * areas, n, streams[0], recipe.children.placement)
    pos, normal, tangent = surface_frames(scalp, face, bary, groom.up_axis)
    root_uv = None
    if scalp.uvs is not None:
        root_uv = np.einsum("nk,nkd->nd", bary, scalp.uvs[face].astype(np.float64)).astype(np.float32)
    lap("roots")

    guide_groups = curves.group_ids.astype(np.int32)
    if recipe.weights.per_group:
        child_group = child_groups_from_guides(pos, roots, guide_groups, valid)
    else:
        child_group = np.full(n, -1, np.int32)
        guide_groups = np.zeros_like(guide_groups)  # one group for all
    idx, w = multistrand_weights(
        pos, normal, child_group, roots, guide_groups, recipe.weights.neighbours, valid
    )
    lap("weights")

    # clump centres: the valid guides, or K centres placed like children
    k = recipe.clumps.count
    if k == 0:
        centres = np.flatnonzero(valid)
        c_pos, c_normal, c_tangent = roots[centres], g_normal[centres], g_tangent[centres]
        c_group = guide_groups[centres]
        c_idx = np.repeat(centres[:, None], 3, axis=1).astype(np.int32)
        c_w = np.tile(np.array([1.0, 0.0, 0.0], np.float32), (len(centres), 1))
    else:
        c_face, c_bary = place_roots(scalp, density * areas, k, streams[1], "stratified")
        c_pos, c_normal, c_tangent = surface_frames(scalp, c_face, c_bary, groom.up_axis)
        c_group = (
            child_groups_from_guides(c_pos, roots, guide_groups, valid)
            if recipe.weights.per_group
            else np.full(k, -1, np.int32)
        )
        c_idx, c_w = multistrand_weights(
            c_pos, c_normal, c_group, roots, guide_groups, recipe.weights.neighbours, valid
        )
    clump, offset = assign_clumps(pos, child_group, c_pos, c_group, c_normal, c_tangent)
    lap("clumps")

    # combination map
    comb_face = _map_source(
        scalp,
        recipe.interpolation.combination_image,
        recipe.interpolation.combination_primvar,
        "combination",
        images,
    )
    if comb_face is None:
        combination = np.full(n, recipe.interpolation.combination, np.float32)
        comb_face = np.full(scalp.num_triangles, recipe.interpolation.combination)
    else:
        combination = np.clip(comb_face[face], 0.0, 1.0).astype(np.float32)

    # deviations: mode coefficients, RMS `amplitude` at the tip; strays much more deviant and thinner
    dev = recipe.deviations
    m = dev.modes
    coeff = streams[2].normal(size=(n, m, 2)) * (dev.amplitude / np.sqrt(m))
    stray = streams[3].random(n) < dev.stray_fraction
    coeff[stray] *= dev.stray_amplitude
    widths = recipe.widths
    width_scale = np.exp(streams[4].normal(size=n) * widths.random_scale)
    width_scale[stray] *= dev.stray_width
    lod_rank = (streams[5].permutation(n) + 0.5) / max(n, 1)
    lod_density, lod_width = _lod_maps(scalp, recipe, face, images)
    lap("deviations_widths")

    return Bake(
        root_face=face,
        root_bary=bary.astype(np.float32),
        root_uv=root_uv,
        root_position=pos.astype(np.float32),
        root_normal=normal.astype(np.float32),
        root_tangent=tangent.astype(np.float32),
        group=child_group.astype(np.int32),
        guide_indices=idx.astype(np.int32),
        guide_weights=w.astype(np.float32),
        clump_id=clump,
        clump_offset=offset.astype(np.float32),
        combination=combination,
        deviation=coeff.astype(np.float32),
        width_scale=width_scale.astype(np.float32),
        stray=stray,
        lod_rank=lod_rank.astype(np.float32),
        clump_guide_indices=np.asarray(c_idx, np.int32),
        clump_guide_weights=np.asarray(c_w, np.float32),
        clump_position=c_pos.astype(np.float32),
        clump_normal=c_normal.astype(np.float32),
        clump_tangent=c_tangent.astype(np.float32),
        guide_root_normal=g_normal.astype(np.float32),
        guide_root_tangent=g_tangent.astype(np.float32),
        guide_valid=valid,
        density=density.astype(np.float32),
        combination_face=np.asarray(comb_face, np.float32),
        lod_density=lod_density,
        lod_width=lod_width,
        timings=timings,
    )


def _lod_maps(scalp: Scalp, recipe, face: np.ndarray, images: Mapping[str, np.ndarray]):
    """(N, L) artist LOD density and width map values at the child roots, or None without maps."""
    levels = recipe.lod
    if not any(lv.density_image or lv.width_image for lv in levels):
        return None, None
    dens = np.ones((len(face), len(levels)), np.float32)
    width = np.ones((len(face), len(levels)), np.float32)
    for i, lv in enumerate(levels):
        d = _map_source(scalp, lv.density_image, "", "lod density", images)
        if d is not None:
            dens[:, i] = np.clip(d[face], 0.0, 1.0)
        wv = _map_source(scalp, lv.width_image, "", "lod width", images)
        if wv is not None:
            width[:, i] = np.clip(wv[face], 0.0, None)
    return dens, width
