"""Normalize USD curve and mesh data into hairtool's one representation (pure numpy).

Curves: every ``type``/``basis``/``wrap`` combination becomes a per-curve
:class:`~hairtool.curves.Basis` code over *nonperiodic* control points that evaluate to the
same curve USD (Hydra) draws:

=========== ============== ===================================================
wrap        basis          control points after normalization (n authored)
=========== ============== ===================================================
nonperiodic any            unchanged
pinned      bspline        first and last point repeated twice more (n + 4)
pinned      catmullRom     first and last point repeated once more (n + 2)
pinned      bezier, linear unchanged (they already pass through their ends)
periodic    bspline        P0, P1, P2 appended (n + 3 points, n spans)
periodic    catmullRom     P(n-1) prepended, P0, P1 appended (n + 3, n spans)
periodic    bezier, linear P0 appended (closes the curve)
=========== ============== ===================================================

Widths and primvars of any interpolation become one value per control point (``vertex``)
where they vary along the curve; ``varying`` values (one per segment end) are interpolated
linearly at each control point's nearest segment end (:func:`varying_params`).

Meshes: polygons are fan-triangulated, holes dropped, faceVarying/vertex/uniform/constant
``st`` and normals turned into per-corner arrays, leftHanded meshes re-wound.
"""

from __future__ import annotations

import numpy as np

from hairtool.curves import Basis, Primvar, offsets_from_counts

_CUBIC_BASIS = {"bspline": Basis.BSPLINE, "bezier": Basis.BEZIER, "catmullRom": Basis.CATMULL_ROM}

#: (pre, extra, mode) of the control-point expansion per (wrap, basis code); see module doc.
_EXPANSION = {
    ("pinned", Basis.BSPLINE): (2, 4, "clamp"),
    ("pinned", Basis.CATMULL_ROM): (1, 2, "clamp"),
    ("periodic", Basis.BSPLINE): (0, 3, "wrap"),
    ("periodic", Basis.CATMULL_ROM): (1, 3, "wrap"),
    ("periodic", Basis.BEZIER): (0, 1, "wrap"),
    ("periodic", Basis.LINEAR): (0, 1, "wrap"),
}


def basis_code(curve_type: str, basis: str) -> Basis:
    """The :class:`Basis` of a USD ``type``/``basis`` pair (basis is ignored for linear)."""
    if curve_type == "linear":
        return Basis.LINEAR
    return _CUBIC_BASIS[basis]


def min_vertices(curve_type: str, basis: str, wrap: str) -> int:
    """Fewest control points one curve needs for USD to draw at least one segment."""
    code = basis_code(curve_type, basis)
    if code == Basis.LINEAR:
        return 2
    if wrap == "periodic":
        return 3
    if wrap == "pinned":
        return 2
    return 4


def varying_counts(counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> np.ndarray:
    """(C,) number of ``varying`` values per curve, exactly as ``UsdGeomBasisCurves`` counts them.

    (For pinned cubic curves USD counts the nonperiodic number although they have more
    segments: see PEERS.md section 8.)
    """
    n = np.asarray(counts, dtype=np.int64)
    code = basis_code(curve_type, basis)
    if code == Basis.LINEAR:
        return n + 1 if wrap == "periodic" else n.copy()
    if code == Basis.BEZIER:
        if wrap == "periodic":
            return n // 3
        return np.where(n >= 4, (n - 4) // 3 + 2, 0)
    if wrap == "periodic":
        return n.copy()
    return np.maximum(n - 2, 0)


def varying_params(counts: np.ndarray, curve_type: str, basis: str) -> np.ndarray:
    """(P,) position of each control point in its curve's varying index space.

    A varying value sits at each segment end; a linear curve's point i is end i, a Bezier
    curve's knot 3j is end j, and a B-spline/Catmull-Rom point i lies nearest end i - 1.
    """
    counts = np.asarray(counts, dtype=np.int64)
    offsets = offsets_from_counts(counts)
    curve_of = np.repeat(np.arange(len(counts)), counts)
    i = (np.arange(offsets[-1]) - offsets[curve_of]).astype(np.float64)
    code = basis_code(curve_type, basis)
    if code == Basis.LINEAR:
        return i
    if code == Basis.BEZIER:
        return i / 3.0
    return i - 1.0


def expansion_index(counts: np.ndarray, wrap: str, code: Basis) -> tuple[np.ndarray, np.ndarray]:
    """Gather index into the authored points that normalizes ``wrap`` away.

    Returns:
        index: (P',) int64 into the authored points.
        new_counts: (C,) int32 control points per curve after expansion.
    """
    counts = np.asarray(counts, dtype=np.int64)
    offsets = offsets_from_counts(counts)
    rule = _EXPANSION.get((wrap, code))
    if rule is None:
        return np.arange(offsets[-1], dtype=np.int64), counts.astype(np.int32)
    pre, extra, mode = rule
    new_counts = np.where(counts > 0, counts + extra, 0)
    new_offsets = offsets_from_counts(new_counts)
    curve_of = np.repeat(np.arange(len(counts)), new_counts)
    j = np.arange(new_offsets[-1], dtype=np.int64) - new_offsets[curve_of] - pre
    n = counts[curve_of]
    local = np.mod(j, n) if mode == "wrap" else np.clip(j, 0, n - 1)
    return offsets[curve_of] + local, new_counts.astype(np.int32)


def varying_to_vertex(
    values: np.ndarray, counts: np.ndarray, vcounts: np.ndarray, params: np.ndarray
) -> np.ndarray:
    """Per-curve ``varying`` rows interpolated linearly at each control point.

    Args:
        values: (sum(vcounts), ...) varying values.
        counts: (C,) control points per curve.
        vcounts: (C,) varying values per curve.
        params: (sum(counts),) each point's position in its curve's varying index space
            (:func:`varying_params`), clamped to the curve's values.
    Returns:
        (sum(counts), ...) values per control point.
    """
    counts = np.asarray(counts, dtype=np.int64)
    vcounts = np.asarray(vcounts, dtype=np.int64)
    curve_of = np.repeat(np.arange(len(counts)), counts)
    v = vcounts[curve_of]
    u = np.clip(params, 0.0, np.maximum(v - 1, 0).astype(np.float64))
    lo = np.floor(u).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(v - 1, 0))
    frac = (u - lo).reshape((-1,) + (1,) * (values.ndim - 1))
    base = offsets_from_counts(vcounts)[curve_of]
    has = v > 0
    out = np.zeros((len(u),) + values.shape[1:], dtype=values.dtype)
    a = values[(base + lo)[has]]
    b = values[(base + hi)[has]]
    out[has] = (a * (1 - frac[has]) + b * frac[has]).astype(values.dtype)
    return out


def to_vertex(
    values: np.ndarray, interpolation: str, counts: np.ndarray, vcounts: np.ndarray, params: np.ndarray
) -> np.ndarray | None:
    """Values of any interpolation as one row per control point (None: cannot map)."""
    values = np.asarray(values)
    total = int(np.sum(counts))
    if interpolation == "constant":
        return np.broadcast_to(values[:1], (total,) + values.shape[1:]).copy()
    if interpolation == "uniform":
        return np.repeat(values, counts, axis=0)
    if interpolation == "vertex":
        return values
    if interpolation in ("varying", "faceVarying"):
        return varying_to_vertex(values, counts, vcounts, params)
    return None


def normalize_primvar(
    pv: Primvar, counts: np.ndarray, vcounts: np.ndarray, params: np.ndarray, index: np.ndarray
) -> Primvar:
    """A curve primvar after wrap expansion: constant/uniform kept, the rest per vertex."""
    if pv.interpolation in ("constant", "uniform"):
        return pv
    vertex = to_vertex(pv.values, pv.interpolation, counts, vcounts, params)
    return Primvar(vertex[index], "vertex", pv.type_name)


# ----------------------------------------------------------------------------------- meshes


def triangulate(face_counts: np.ndarray, face_indices: np.ndarray, holes: np.ndarray | None = None):
    """Fan-triangulate polygons.

    Args:
        face_counts: (Fp,) vertices per polygon.
        face_indices: (sum(face_counts),) vertex index per face-vertex.
        holes: polygon indices to drop.
    Returns:
        corner_fv: (F, 3) int64 face-vertex positions (into ``face_indices``) of each corner.
        face_ids: (F,) int32 source polygon of each triangle.
    """
    face_counts = np.asarray(face_counts, dtype=np.int64)
    fv_offsets = offsets_from_counts(face_counts)
    keep = face_counts >= 3
    if holes is not None and len(holes):
        keep[np.asarray(holes, dtype=np.int64)] = False
    tris_per_face = np.where(keep, face_counts - 2, 0)
    face_ids = np.repeat(np.arange(len(face_counts)), tris_per_face)
    k = np.arange(len(face_ids)) - offsets_from_counts(tris_per_face)[face_ids]
    start = fv_offsets[face_ids]
    corner_fv = np.stack([start, start + k + 1, start + k + 2], axis=1)
    return corner_fv, face_ids.astype(np.int32)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted vertex normals (a fixed +Z-free fallback of 0 for isolated points)."""
    v = vertices.astype(np.float64)
    fn = np.cross(v[triangles[:, 1]] - v[triangles[:, 0]], v[triangles[:, 2]] - v[triangles[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, triangles[:, c], fn)
    return unit(out)


def unit(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero (never NaN)."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(length > 0, v / np.where(length > 0, length, 1.0), 0.0)
