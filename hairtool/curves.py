"""Structure-of-arrays types for curves, scalps and grooms.

Shape letters (used in every docstring of the package): C curves, P points, G guides,
N children, S samples per curve, F faces (triangles), V scalp vertices.

Everything downstream of the USD reader sees one representation: the USD
``type``/``basis``/``wrap`` triple is normalized once, in :mod:`hairtool.usd.read`, into a
per-curve :class:`Basis` code over *nonperiodic* control points (pinned and periodic curves
are expanded there by repeating or wrapping control points exactly as USD/Hydra does), and
widths of any interpolation are normalized to one diameter per control point.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


class Basis(enum.IntEnum):
    """How the control points of one curve are evaluated (wrap is always nonperiodic here)."""

    LINEAR = 0
    """Polyline through the points (USD ``type = linear``)."""
    BSPLINE = 1
    """Uniform cubic B-spline; does not pass through its end points unless they are repeated."""
    BEZIER = 2
    """Cubic Bezier, 3 points per segment after the first (vstep 3), passes through its knots."""
    CATMULL_ROM = 3
    """Catmull-Rom; passes through points 1..n-2 (the end points are tangent handles)."""


#: Fewest control points a nonperiodic curve of each basis needs to define one segment.
MIN_VERTICES = {Basis.LINEAR: 2, Basis.BSPLINE: 4, Basis.BEZIER: 4, Basis.CATMULL_ROM: 4}


@dataclass(frozen=True)
class Primvar:
    """A primvar carried through from USD.

    ``values`` has one row per element of its ``interpolation`` (already flattened through
    its indices): constant 1, uniform C, vertex P.  ``varying``/``faceVarying`` primvars on
    curves are resampled to ``vertex`` by the reader, so a later stage sees only these three.
    """

    values: np.ndarray
    interpolation: str
    type_name: str


def offsets_from_counts(counts: np.ndarray) -> np.ndarray:
    """Return offsets (C+1,) int64 with ``offsets[i]:offsets[i+1]`` the points of curve i."""
    offsets = np.zeros(len(counts) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets


@dataclass(frozen=True, eq=False)
class Curves:
    """A set of curves, stored as USD stores them.

    Attributes:
        points: (P, 3) float32 (or float64) control points, world space.
        counts: (C,) int32 control points per curve; ``counts.sum() == P``.
        basis: (C,) int8 :class:`Basis` code per curve (wrap normalized to nonperiodic).
        widths: (P,) float32 diameters per control point, or None when none were authored.
        group_ids: (C,) int32 index into ``group_names`` (one group per source prim).
        group_names: source prim path of each group.
        primvars: other primvars carried through (see :class:`Primvar`).
    """

    points: np.ndarray
    counts: np.ndarray
    basis: np.ndarray
    widths: np.ndarray | None = None
    group_ids: np.ndarray | None = None
    group_names: tuple[str, ...] = ("/curves",)
    primvars: Mapping[str, Primvar] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.group_ids is None:
            object.__setattr__(self, "group_ids", np.zeros(len(self.counts), dtype=np.int32))

    @property
    def num_curves(self) -> int:
        return len(self.counts)

    @property
    def num_points(self) -> int:
        return len(self.points)

    @property
    def offsets(self) -> np.ndarray:
        """(C+1,) int64 start of each curve's points, plus the total."""
        return offsets_from_counts(self.counts)

    @property
    def roots(self) -> np.ndarray:
        """(C, 3) first control point of each curve (where an empty curve has none: NaN)."""
        out = np.full((self.num_curves, 3), np.nan, dtype=self.points.dtype)
        nonempty = self.counts > 0
        out[nonempty] = self.points[self.offsets[:-1][nonempty]]
        return out

    def curve(self, i: int) -> np.ndarray:
        """(counts[i], 3) view of curve i's points."""
        o = self.offsets
        return self.points[o[i] : o[i + 1]]

    def group(self, g: int) -> Curves:
        """The curves of group g alone (a copy), with their primvars."""
        return self.select(np.flatnonzero(self.group_ids == g))

    def select(self, curve_indices: np.ndarray) -> Curves:
        """A new Curves holding the given curves (in that order), primvars included."""
        curve_indices = np.asarray(curve_indices, dtype=np.int64)
        o = self.offsets
        counts = self.counts[curve_indices]
        point_index = _gather_ranges(o[curve_indices], counts)
        primvars = {}
        for name, pv in self.primvars.items():
            if pv.interpolation == "vertex":
                values = pv.values[point_index]
            elif pv.interpolation == "uniform":
                values = pv.values[curve_indices]
            else:
                values = pv.values
            primvars[name] = Primvar(values, pv.interpolation, pv.type_name)
        return Curves(
            points=self.points[point_index],
            counts=counts.astype(np.int32),
            basis=self.basis[curve_indices],
            widths=None if self.widths is None else self.widths[point_index],
            group_ids=self.group_ids[curve_indices],
            group_names=self.group_names,
            primvars=primvars,
        )


def _gather_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenate ``arange(s, s + n)`` for every (s, n), vectorized."""
    counts = np.asarray(counts, dtype=np.int64)
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    out_offsets = offsets_from_counts(counts)
    curve_of = np.repeat(np.arange(len(counts)), counts)
    return np.asarray(starts, dtype=np.int64)[curve_of] + (np.arange(total) - out_offsets[curve_of])


@dataclass(frozen=True, eq=False)
class Scalp:
    """A triangulated growth mesh, world space.

    Attributes:
        vertices: (V, 3) float32.
        triangles: (F, 3) int32 vertex indices, counter-clockwise seen from outside
            (a leftHanded source is re-wound on read).
        uvs: (F, 3, 2) float32 per triangle corner (faceVarying-safe, seams kept), or None.
        normals: (F, 3, 3) float32 unit normal per triangle corner (authored, or area-weighted
            vertex normals when none are authored).
        face_ids: (F,) int32 source polygon of each triangle.
        mesh_ids: (F,) int32 index into ``mesh_names`` (several meshes may form one scalp).
        mesh_names: source prim paths.
        primvars: other numeric primvars (e.g. a painted density), per triangle corner:
            (F, 3) for scalars, (F, 3, K) for K-vectors, whatever their USD interpolation.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uvs: np.ndarray | None
    normals: np.ndarray
    face_ids: np.ndarray
    mesh_ids: np.ndarray
    mesh_names: tuple[str, ...]
    primvars: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def num_triangles(self) -> int:
        return len(self.triangles)

    @property
    def corners(self) -> np.ndarray:
        """(F, 3, 3) triangle corner positions."""
        return self.vertices[self.triangles]

    @property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit geometric normals (zero for degenerate triangles)."""
        c = self.corners.astype(np.float64)
        n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(length > 0, n / np.where(length > 0, length, 1), 0.0)

    @property
    def areas(self) -> np.ndarray:
        """(F,) triangle areas (float64)."""
        c = self.corners.astype(np.float64)
        return 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)


@dataclass(frozen=True, eq=False)
class Groom:
    """Guides plus the scalp they grow from, and the stage facts they were read with.

    Attributes:
        guides: the guide curves (all selected BasisCurves prims, one group each).
        scalp: the growth mesh, or None where the stage has none.
        up_axis: "Y" or "Z", the stage's ``upAxis``.
        meters_per_unit: the stage's ``metersPerUnit`` (after any unit conversion on read).
        source: the file the groom was read from.
        time_codes: time codes at which guide points are sampled (empty: static guides).
        time: the time code ``guides.points`` were read at (None: default time).
    """

    guides: Curves
    scalp: Scalp | None
    up_axis: str = "Y"
    meters_per_unit: float = 0.01
    source: str = ""
    time_codes: tuple[float, ...] = ()
    time: float | None = None

    @property
    def size(self) -> float:
        """Diagonal of the guides' bounding box, the scale that relative tolerances use."""
        from hairtool.kernels.reduce import finite_bounds

        if self.guides.num_points == 0:
            return 0.0
        lo, hi, n = finite_bounds(np.ascontiguousarray(self.guides.points))
        return float(np.linalg.norm(hi - lo)) if n else 0.0
