"""Maps on the scalp: values per face, per point and per texel, and conversions between them.

UV convention (the same everywhere in hairtool, and in :mod:`hairtool.kernels.raster_uv`):
an image (H, W, C) covers the UV square [0, 1]^2 with row 0 at v = 1 (the top, as image
files store it) and column 0 at u = 0; texel (row, col) has its centre at
u = (col + 0.5) / W, v = 1 - (row + 0.5) / H. Texture lookups are bilinear between texel
centres and clamp to the border texels outside them (UVs outside [0, 1] read the border).

Shape letters: F faces (scalp triangles), Q query points, K or C channels, R texture size.
"""

from __future__ import annotations

import numpy as np

from hairtool.curves import Scalp
from hairtool.errors import InputError
from hairtool.kernels.raster_uv import SUBPIXEL, dilate_step_kernel, rasterize_uv_kernel

#: Texels :func:`rasterize_uv` grows each UV shell by into uncovered texels. A bilinear lookup
#: at a shell border reads one texel outside it; a 2x2 box downsample (mip level) reads two;
#: 4 keeps two mip levels free of the zero background.
UV_DILATE_TEXELS = 4

#: Largest fixed-point coordinate magnitude of a rasterized corner: edge functions multiply
#: two coordinate differences (< 2^30) and add two such products, which stays below 2^62,
#: inside int64.
_FIXED_LIMIT = 2**29

#: Texture lookups per chunk in :func:`face_values_from_image` (bounds temporary memory).
_SAMPLE_CHUNK = 1 << 20


# --------------------------------------------------------------------------- helpers
def _scalp_name(scalp: Scalp) -> str:
    return ", ".join(scalp.mesh_names) if scalp.mesh_names else "scalp"


def _require_uvs(scalp: Scalp, purpose: str) -> np.ndarray:
    """(F, 3, 2) float64 UVs of the scalp, or InputError naming the scalp and the purpose."""
    if scalp.uvs is None:
        raise InputError(f"scalp {_scalp_name(scalp)} has no UVs (primvars:st) to {purpose}")
    uvs = np.asarray(scalp.uvs, dtype=np.float64)
    bad = ~np.isfinite(uvs).all(axis=(1, 2))
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{scalp.mesh_names[int(scalp.mesh_ids[f])]}.primvars:st: triangle {f} (polygon "
            f"{int(scalp.face_ids[f])}) has non-finite UVs {uvs[f].tolist()}; UVs must be finite "
            f"({int(bad.sum())} triangles break this)"
        )
    return uvs


def _primvar(scalp: Scalp, name: str) -> np.ndarray:
    """The per-corner primvar (F, 3) or (F, 3, K) called ``name`` (with or without ``primvars:``)."""
    key = name.removeprefix("primvars:")
    if key not in scalp.primvars:
        available = ", ".join(sorted(scalp.primvars)) or "none"
        raise InputError(
            f"scalp {_scalp_name(scalp)} has no primvar '{key}' (primvars:{key}); available: {available}"
        )
    values = np.asarray(scalp.primvars[key])
    if values.ndim not in (2, 3) or values.shape[:2] != (scalp.num_triangles, 3):
        raise ValueError(
            f"scalp primvar '{key}' has shape {values.shape}; expected per corner "
            f"({scalp.num_triangles}, 3) or ({scalp.num_triangles}, 3, K)"
        )
    return values


def _check_points(scalp: Scalp, face: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    face = np.asarray(face)
    bary = np.asarray(bary, dtype=np.float64)
    if face.ndim != 1 or face.dtype.kind not in "iu":
        raise ValueError(f"face must be (Q,) integer, got shape {face.shape} dtype {face.dtype}")
    if bary.shape != (len(face), 3):
        raise ValueError(f"bary must be (Q, 3) = ({len(face)}, 3), got {bary.shape}")
    if len(face) and (face.min() < 0 or face.max() >= scalp.num_triangles):
        raise ValueError(
            f"face indices must lie in [0, {scalp.num_triangles}), got {face.min()}..{face.max()}"
        )
    return face.astype(np.int64), bary


def _check_image(image: np.ndarray) -> tuple[np.ndarray, bool]:
    """(H, W, C) view of an (H, W) or (H, W, C) image, and whether it had a channel axis."""
    image = np.asarray(image)
    if image.ndim == 2:
        return image[:, :, None], False
    if image.ndim != 3 or min(image.shape) < 1:
        raise ValueError(f"image must be (H, W) or (H, W, C) with H, W, C >= 1, got {image.shape}")
    return image, True


# --------------------------------------------------------------------------- texture lookup
def sample_uv(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``image`` at UV points.

    image (H, W, C) (or (H, W)), uv (Q, 2) -> (Q, C) (or (Q,)) float32. Texel centres are at
    u = (col + 0.5) / W, v = 1 - (row + 0.5) / H (row 0 is the top, v = 1); outside the
    texel centres the border texels are repeated (clamp to edge). A lookup at a texel centre
    (given in float64) returns that texel's value exactly. Non-finite UVs give NaN.
    """
    image3, has_channels = _check_image(image)
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (Q, 2), got {uv.shape}")
    height, width, _ = image3.shape
    # continuous texel coordinates: integer values at texel centres
    x = uv[:, 0] * width - 0.5
    y = (1.0 - uv[:, 1]) * height - 0.5
    finite = np.isfinite(x) & np.isfinite(y)
    x = np.clip(np.where(finite, x, 0.0), 0.0, width - 1)
    y = np.clip(np.where(finite, y, 0.0), 0.0, height - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), width - 1)
    y0 = np.minimum(np.floor(y).astype(np.int64), height - 1)
    x1 = np.minimum(x0 + 1, width - 1)
    y1 = np.minimum(y0 + 1, height - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    img = image3.astype(np.float64, copy=False)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    out = (top * (1.0 - fy) + bottom * fy).astype(np.float32)
    out[~finite] = np.nan
    return out if has_channels else out[:, 0]


def _subtriangle_centroids(n: int) -> np.ndarray:
    """(n*n, 3) barycentrics of the centroids of the n*n congruent sub-triangles of a triangle.

    Each sub-triangle has area 1/n^2 of the triangle, so the plain mean over these points is an
    area-weighted quadrature (exact for values linear over the triangle). No point lies on an
    edge, so lookups never straddle into a neighbouring UV shell.
    """
    pts = []
    for i in range(n):
        for j in range(n - i):
            pts.append(((3 * i + 1) / (3 * n), (3 * j + 1) / (3 * n)))  # upward sub-triangle
            if i + j <= n - 2:
                pts.append(((3 * i + 2) / (3 * n), (3 * j + 2) / (3 * n)))  # downward sub-triangle
    ab = np.array(pts, dtype=np.float64)
    return np.column_stack([1.0 - ab[:, 0] - ab[:, 1], ab[:, 0], ab[:, 1]])


def face_values_from_image(
    scalp: Scalp, image: np.ndarray, samples_per_face: int = 4, *, image_name: str = "map"
) -> np.ndarray:
    """Mean of ``image`` over each triangle's UV footprint.

    image (H, W, C) (or (H, W)) -> (F, C) (or (F,)) float32. Each triangle is split into
    ``samples_per_face``^2 congruent sub-triangles (``samples_per_face`` per edge) and the image
    is looked up (:func:`sample_uv`) at their centroids; the mean is area-weighted in UV space.
    Raise the count where triangles span many texels. InputError if the scalp has no UVs;
    ``image_name`` (e.g. the file) names the image in that message.
    """
    n = int(samples_per_face)
    if n < 1:
        raise ValueError(f"samples_per_face must be >= 1, got {samples_per_face}")
    uvs = _require_uvs(scalp, f"look up image {image_name}")
    image3, has_channels = _check_image(image)
    bary = _subtriangle_centroids(n)
    per_face = len(bary)
    out = np.empty((len(uvs), image3.shape[2]), dtype=np.float32)
    chunk = max(1, _SAMPLE_CHUNK // per_face)
    for start in range(0, len(uvs), chunk):
        stop = min(start + chunk, len(uvs))
        points = np.einsum("sk,fkd->fsd", bary, uvs[start:stop]).reshape(-1, 2)
        values = sample_uv(image3, points).astype(np.float64)
        out[start:stop] = values.reshape(stop - start, per_face, -1).mean(axis=1)
    return out if has_channels else out[:, 0]


# --------------------------------------------------------------------------- primvars
def face_values_from_primvar(scalp: Scalp, name: str) -> np.ndarray:
    """Mean of the per-corner primvar ``name`` over each triangle: (F,) or (F, K) float32.

    InputError naming the primvar and listing the available ones when the scalp lacks it.
    """
    values = _primvar(scalp, name).astype(np.float64)
    return values.mean(axis=1).astype(np.float32)


def point_values_from_primvar(scalp: Scalp, name: str, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """The primvar at surface points: face (Q,) int, bary (Q, 3) -> (Q,) or (Q, K) float32.

    Barycentric interpolation of the triangle's corner values (bary[:, k] weights corner k).
    """
    values = _primvar(scalp, name)
    face, bary = _check_points(scalp, face, bary)
    corners = values[face].astype(np.float64)  # (Q, 3[, K])
    weights = bary if corners.ndim == 2 else bary[:, :, None]
    return (weights * corners).sum(axis=1).astype(np.float32)


def point_values_from_image(
    scalp: Scalp, image: np.ndarray, face: np.ndarray, bary: np.ndarray, *, image_name: str = "map"
) -> np.ndarray:
    """The image at surface points: face (Q,), bary (Q, 3) -> (Q, C) (or (Q,)) float32.

    The point's UV is the barycentric mix of its triangle's corner UVs, then :func:`sample_uv`.
    """
    uvs = _require_uvs(scalp, f"look up image {image_name}")
    face, bary = _check_points(scalp, face, bary)
    uv = np.einsum("qk,qkd->qd", bary, uvs[face])
    return sample_uv(image, uv)


# --------------------------------------------------------------------------- rasterization
def rasterize_uv(
    uvs: np.ndarray,
    values: np.ndarray,
    resolution: int,
    *,
    per_corner: bool = False,
    dilate: int = UV_DILATE_TEXELS,
) -> tuple[np.ndarray, np.ndarray]:
    """Paint triangles into a square UV texture.

    uvs (F, 3, 2); values (F,) or (F, K) per face, or per corner (F, 3, K), or (F, 3) per
    corner when ``per_corner`` (otherwise (F, 3) is read as K = 3 per face).
    Returns image (R, R, K) float32 and coverage (R, R) float32.

    Every texel whose centre lies inside a triangle's UV footprint gets the triangle's value
    (per-corner values interpolated barycentrically) and coverage 1. Centres on shared edges
    and vertices go to exactly one triangle (top-left rule, see
    :mod:`hairtool.kernels.raster_uv`); where triangles overlap the lowest index wins.
    Corners are snapped to 1/``SUBPIXEL`` texel. Then ``dilate`` passes grow the painted
    region into uncovered texels (each gets the mean of its painted 8-neighbours), so bilinear
    lookups at shell borders do not fetch the zero background; coverage stays 0 there.
    Zero-area (in UV) triangles paint nothing.
    """
    R = int(resolution)
    if R < 1 or R != resolution:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}")
    if int(dilate) < 0:
        raise ValueError(f"dilate must be >= 0, got {dilate}")
    uvs = np.asarray(uvs, dtype=np.float64)
    if uvs.ndim != 3 or uvs.shape[1:] != (3, 2):
        raise ValueError(f"uvs must be (F, 3, 2), got {uvs.shape}")
    F = len(uvs)
    corner_values = _corner_values(np.asarray(values), F, per_corner)
    K = corner_values.shape[2]
    if not np.isfinite(uvs).all():
        f = int(np.flatnonzero(~np.isfinite(uvs).all(axis=(1, 2)))[0])
        raise ValueError(f"uvs of triangle {f} are not finite: {uvs[f].tolist()}")

    # fixed-point pixel coordinates: x = u R, y = (1 - v) R, SUBPIXEL steps per texel
    scale = float(R * SUBPIXEL)
    x = np.stack([uvs[:, :, 0] * scale, (1.0 - uvs[:, :, 1]) * scale], axis=-1)
    lo_f = x.min(axis=1)
    hi_f = x.max(axis=1)
    half = SUBPIXEL // 2
    # triangles whose box misses every texel centre paint nothing: drop them before the
    # int64 range check, so far-away UV shells (other UDIM tiles) are simply ignored
    reach = (hi_f >= half).all(axis=1) & (lo_f <= (R - 1) * SUBPIXEL + half).all(axis=1)
    keep = np.flatnonzero(reach)
    big = np.abs(x[keep]).max(axis=(1, 2)) >= _FIXED_LIMIT if len(keep) else np.zeros(0, bool)
    if big.any():
        f = int(keep[np.flatnonzero(big)[0]])
        raise ValueError(
            f"uvs of triangle {f} ({uvs[f].tolist()}) reach too far outside [0, 1] for resolution {R}: "
            f"|u|, |v| must stay below {_FIXED_LIMIT / scale:g}"
        )
    xy = np.rint(x[keep]).astype(np.int64)
    cv = corner_values[keep]

    # orientation: edge functions positive inside (swap corners 1 and 2 where negative)
    a, b, c = xy[:, 0], xy[:, 1], xy[:, 2]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    flip = area2 < 0
    xy[flip] = xy[flip][:, [0, 2, 1]]
    cv[flip] = cv[flip][:, [0, 2, 1]]
    nonzero = area2 != 0
    keep, xy, cv = keep[nonzero], np.ascontiguousarray(xy[nonzero]), np.ascontiguousarray(cv[nonzero])

    # inclusive texel ranges whose centres (k SUBPIXEL + half) lie in each bounding box
    lo = xy.min(axis=1)
    hi = xy.max(axis=1)
    first = np.clip(-((half - lo) // SUBPIXEL), 0, R)  # ceil((lo - half) / SUBPIXEL)
    last = np.clip((hi - half) // SUBPIXEL, -1, R - 1)  # floor((hi - half) / SUBPIXEL)
    col_lo, col_hi = np.ascontiguousarray(first[:, 0]), np.ascontiguousarray(last[:, 0])
    row_offsets, row_faces = _row_buckets(first[:, 1], last[:, 1], R)

    image = np.zeros((R, R, K), dtype=np.float32)
    coverage = np.zeros((R, R), dtype=np.float32)
    if len(xy):
        rasterize_uv_kernel(xy, cv, col_lo, col_hi, row_offsets, row_faces, image, coverage)
    if dilate:
        image = _dilate(image, coverage, int(dilate))
    return image, coverage


def _corner_values(values: np.ndarray, F: int, per_corner: bool) -> np.ndarray:
    """(F, 3, K) float64 corner values from any accepted layout (a copy)."""
    if values.dtype.kind not in "biuf":
        raise ValueError(f"values must be numeric, got dtype {values.dtype}")
    if len(values) != F:
        raise ValueError(f"values must have one row per triangle ({F}), got shape {values.shape}")
    v = values.astype(np.float64)
    if values.ndim == 1:
        return np.repeat(v[:, None, None], 3, axis=1)
    if values.ndim == 2 and per_corner:
        if values.shape[1] != 3:
            raise ValueError(f"per-corner values must be (F, 3) or (F, 3, K), got {values.shape}")
        return v[:, :, None].copy()
    if values.ndim == 2:
        return np.repeat(v[:, None, :], 3, axis=1)
    if values.ndim == 3 and values.shape[1] == 3:
        return v.copy()
    raise ValueError(f"values must be (F,), (F, K), (F, 3) or (F, 3, K), got {values.shape}")


def _row_buckets(row_lo: np.ndarray, row_hi: np.ndarray, R: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR list of the triangles spanning each row: offsets (R+1,), faces (M,) ascending per row."""
    spans = np.maximum(row_hi - row_lo + 1, 0).astype(np.int64)
    faces = np.repeat(np.arange(len(spans), dtype=np.int64), spans)
    starts = np.zeros(len(spans) + 1, dtype=np.int64)
    np.cumsum(spans, out=starts[1:])
    rows = row_lo[faces] + (np.arange(len(faces), dtype=np.int64) - starts[faces])
    order = np.argsort(rows, kind="stable")  # stable: ascending triangle index within a row
    offsets = np.zeros(R + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=R), out=offsets[1:])
    return offsets, np.ascontiguousarray(faces[order])


def _dilate(image: np.ndarray, coverage: np.ndarray, passes: int) -> np.ndarray:
    filled = (coverage != 0).astype(np.uint8)
    src, dst = image, np.empty_like(image)
    dst_filled = np.empty_like(filled)
    for _ in range(passes):
        dilate_step_kernel(src, filled, dst, dst_filled)
        src, dst = dst, src
        filled, dst_filled = dst_filled, filled
    return src


def face_map_to_image(
    scalp: Scalp,
    face_values: np.ndarray,
    resolution: int,
    *,
    per_corner: bool = False,
    dilate: int = UV_DILATE_TEXELS,
) -> tuple[np.ndarray, np.ndarray]:
    """Paint per-face values (F,) or (F, K) (or per corner (F, 3, K), or (F, 3) with
    ``per_corner``) into the scalp's UV space.

    Returns image (R, R, K) float32 and coverage (R, R) float32; see :func:`rasterize_uv`.
    InputError if the scalp has no UVs.
    """
    uvs = _require_uvs(scalp, "paint a face map into")
    face_values = np.asarray(face_values)
    if len(face_values) != scalp.num_triangles:
        raise ValueError(
            f"face_values must have one row per scalp triangle ({scalp.num_triangles}), "
            f"got shape {face_values.shape}"
        )
    return rasterize_uv(uvs, face_values, resolution, per_corner=per_corner, dilate=dilate)
