"""Curve geometry: tessellation, tangents, rotation-minimizing frames, arc-length resampling, LOD.

Thin wrappers over the numba kernels in :mod:`hairtool.kernels`: they validate arguments,
convert dtypes, allocate outputs and call a kernel.  Shape letters: C curves, P points,
S samples (``S_total`` samples over all curves, ``S`` samples per curve after resampling).

Tessellation follows the seed talk (Tariq 2008): guides are evaluated as uniform cubic B-splines
through their control points, with the end points repeated so the strand starts at its root and
ends at its tip, ``k`` samples per span, tangents from the derivative (the seed's quadratic form).
The other USD bases go through the same weighted-sum path.  See ``docs/geometry.md``.

The tessellation's vectorized paths serve float32 work (the default compute dtype); float64 work
goes sample by sample (the same arithmetic, frames equal to rounding), so that what the commands
compile stays small: each dtype and each of frames / no frames is compiled at its first use only.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, set_num_threads

from hairtool.curves import Basis, Curves, offsets_from_counts
from hairtool.kernels import frames as _frames
from hairtool.kernels import resample as _resample
from hairtool.kernels import tessellate as _tess

# --------------------------------------------------------------------------------------------
# Tolerances (one place, each with its reason).  "eps" is the machine epsilon of the compute
# dtype; "extent" is the largest coordinate difference of a curve's points from its root.

#: A chord shorter than ``POS_TOL_EPS * eps * extent`` is "no step" (coincident samples).  Samples
#: are computed relative to the root, so their rounding error is a few eps * extent; 256 eps
#: (3e-5 relative in float32, 6e-14 in float64) is well above it and far below any real segment.
POS_TOL_EPS = 256.0

#: A derivative shorter than ``DERIV_TOL_EPS * eps * extent`` (per unit span parameter) vanishes
#: and the tangent falls back to a chord.  Same reasoning as POS_TOL_EPS: derivatives are sums of
#: control-point differences with rounding error of a few eps * extent.
DERIV_TOL_EPS = 256.0

#: A seed direction (root reference or scalp normal) within asin(1e-3) = 0.057 degrees of the root
#: tangent is "parallel" and the next fallback is used: closer than that, float32 rounding of T
#: (1e-7) would already move the seeded normal by more than 1e-4 rad.
SEED_TOL = 1e-3

#: Where T_i + T_i+1 is shorter than ``UNIT_TOL_EPS * eps`` the tangent reversed exactly and N is kept:
#: the mirror normal to that sum would be pure rounding noise.
UNIT_TOL_EPS = 64.0

#: Largest tangent turning angle per step handled by double reflection; beyond it (undersampled
#: curls, cusps) the minimal rotation is used, which keeps N within the turning angle.
MAX_DR_TURN_DEG = 45.0

#: Decimation treats a vertex within ``DECIMATE_SLACK`` x chord length of the chord as on it (on top of
#: max_distance), so that rounding in float64 (~1e-16 relative) never keeps an exactly collinear vertex.
DECIMATE_SLACK = 1e-12

#: Default tangent where a curve has no direction at all (a single point or a zero-length curve).
DEFAULT_FALLBACK_TANGENT = (0.0, 1.0, 0.0)

#: Curves are handed to the parallel kernel in blocks of about this many output samples.
_BLOCK_SAMPLES = 8192

#: Work below this many samples (about half a millisecond on one core) runs on one thread: waking
#: the others costs more, and on a busy machine waiting for a descheduled one costs milliseconds.
_SERIAL_BELOW = 32768

_LINEAR_AS = ("bspline", "linear")

#: Tessellate smooth curves by the vectorized kernel path (False: every curve sample by sample, the
#: general path; the tests compare the two).
_FAST_PATH = True


@dataclass(frozen=True, eq=False)
class Tessellation:
    """Tessellated curves as flat arrays.

    Attributes:
        points: (S_total, 3) sample positions (float32 unless float64 was asked for).
        tangents: (S_total, 3) unit tangents.
        normals: (S_total, 3) unit rotation-minimizing normals N, or None when frames were not asked for.
        binormals: (S_total, 3) B = T x N, or None.
        counts: (C,) int32 samples per curve (spans * k + 1; 0 or 1 for curves of 0 or 1 point).
        offsets: (C+1,) int64 start of each curve's samples.
        samples_per_span: k.
    """

    points: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray | None
    binormals: np.ndarray | None
    counts: np.ndarray
    offsets: np.ndarray
    samples_per_span: int

    @property
    def num_curves(self) -> int:
        return int(len(self.counts))

    @property
    def num_samples(self) -> int:
        return int(len(self.points))

    def curve(self, i: int) -> np.ndarray:
        """(counts[i], 3) view of curve i's sample positions."""
        return self.points[self.offsets[i] : self.offsets[i + 1]]

    def as_curves(self) -> Curves:
        """The samples as linear :class:`Curves` (no widths or primvars)."""
        return Curves(
            points=self.points,
            counts=self.counts,
            basis=np.full(len(self.counts), Basis.LINEAR, dtype=np.int8),
        )


@dataclass(frozen=True, eq=False)
class Decimation:
    """Result of :func:`decimate`.

    Attributes:
        keep: (P,) bool, True for each input point that is kept (roots and tips always are).
        counts: (C,) int32 kept points per curve.
        points: (P', 3) the kept points (``points[keep]``).
    """

    keep: np.ndarray
    counts: np.ndarray
    points: np.ndarray

    @property
    def offsets(self) -> np.ndarray:
        return offsets_from_counts(self.counts)


# --------------------------------------------------------------------------------------------
# argument handling


def _compute_dtype(dtype) -> np.dtype:
    dt = np.dtype(dtype)
    if dt not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise ValueError(f"dtype must be float32 or float64, got {dt}")
    return dt


def _input_points(points, name: str = "points", compute: np.dtype | None = None) -> np.ndarray:
    """(P,3) contiguous float32 or float64.

    Float32 points stay float32 for float32 work (the kernels subtract each curve's root in the input
    dtype before rounding to the compute dtype, so float64 input keeps its precision in float32 work);
    for float64 work, and for any other dtype, they become float64 (exactly).  So a kernel is compiled
    for (float32, float32), (float64, float32) and (float64, float64) only.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name} must have shape (P, 3), got {pts.shape}")
    if pts.dtype != np.dtype(np.float32) or compute != np.dtype(np.float32):
        pts = pts.astype(np.float64, copy=False)
    return np.ascontiguousarray(pts)


def _counts_offsets(counts, num_points: int, name: str = "counts") -> tuple[np.ndarray, np.ndarray]:
    cnt = np.asarray(counts)
    if cnt.ndim != 1 or (cnt.size and not np.issubdtype(cnt.dtype, np.integer)):
        raise ValueError(f"{name} must be a 1-D integer array, got shape {cnt.shape} dtype {cnt.dtype}")
    cnt = cnt.astype(np.int64)
    if cnt.size and cnt.min() < 0:
        raise ValueError(f"{name} must be >= 0, found {cnt.min()} at curve {int(np.argmin(cnt))}")
    offsets = offsets_from_counts(cnt)
    if offsets[-1] != num_points:
        raise ValueError(f"{name} sums to {offsets[-1]} but points has {num_points} entries")
    return cnt, offsets


def _per_curve_vectors(value, num_curves: int, dt: np.dtype, name: str, default, unit: bool) -> np.ndarray:
    """(C,3) array from None (default row, or zeros), a (3,) vector or a (C,3) array."""
    if value is None:
        if default is None:
            return np.zeros((num_curves, 3), dtype=dt)
        value = default
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (3,):
        arr = np.broadcast_to(arr, (num_curves, 3))
    if arr.shape != (num_curves, 3):
        raise ValueError(f"{name} must have shape (3,) or ({num_curves}, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=1))[0])
        raise ValueError(f"{name}[{bad}] = {arr[bad].tolist()} is not finite")
    length = np.linalg.norm(arr, axis=1)
    if unit:
        if (length == 0).any():
            bad = int(np.flatnonzero(length == 0)[0])
            raise ValueError(f"{name}[{bad}] is the zero vector; a fallback direction must be nonzero")
        arr = arr / length[:, None]
    else:
        arr = np.where(length[:, None] > 0, arr / np.where(length > 0, length, 1)[:, None], 0.0)
    return np.ascontiguousarray(arr, dtype=dt)


def _consts(dt: np.dtype) -> np.ndarray:
    eps = float(np.finfo(dt).eps)
    c = np.zeros(_frames.NUM_CONSTS, dtype=dt)
    c[_frames.ONE] = 1.0
    c[_frames.POS_TOL] = POS_TOL_EPS * eps
    c[_frames.DERIV_TOL] = DERIV_TOL_EPS * eps
    c[_frames.SEED_TOL] = SEED_TOL
    c[_frames.UNIT_TOL2] = (UNIT_TOL_EPS * eps) ** 2
    c[_frames.COS_MAX_TURN] = math.cos(math.radians(MAX_DR_TURN_DEG))
    # c1 > TINY2 keeps c1 * c1 * UNIT_TOL2 (the smallest divisor of the double reflection) a normal float
    c[_frames.TINY2] = 16 * math.sqrt(float(np.finfo(dt).tiny) / (UNIT_TOL_EPS * eps) ** 2)
    return c


@functools.lru_cache(maxsize=64)
def _basis_tables_cached(k: int, dtype_name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(k + 1, dtype=np.float64) / k
    one = np.ones_like(t)
    s = 1.0 - t
    w = np.zeros((4, k + 1, 4))
    d = np.zeros((4, k + 1, 4))  # derivative weights on the 4 points
    # linear: the polyline Q0 -> Q1
    w[Basis.LINEAR] = np.stack([s, t, 0 * t, 0 * t], axis=1)
    d[Basis.LINEAR] = np.stack([-one, one, 0 * t, 0 * t], axis=1)
    # uniform cubic B-spline: the seed's matrix  1/6 [P0..P3] M [t^3 t^2 t 1]
    w[Basis.BSPLINE] = (
        np.stack([s**3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3], 1) / 6
    )
    d[Basis.BSPLINE] = np.stack([-3 * s**2, 9 * t**2 - 12 * t, -9 * t**2 + 6 * t + 3, 3 * t**2], 1) / 6
    # cubic Bezier (Bernstein)
    w[Basis.BEZIER] = np.stack([s**3, 3 * t * s**2, 3 * t**2 * s, t**3], axis=1)
    d[Basis.BEZIER] = np.stack([-3 * s**2, 3 * s**2 - 6 * t * s, 6 * t * s - 3 * t**2, 3 * t**2], axis=1)
    # Catmull-Rom (uniform, tension 1/2, as USD)
    w[Basis.CATMULL_ROM] = (
        np.stack([-(t**3) + 2 * t**2 - t, 3 * t**3 - 5 * t**2 + 2, -3 * t**3 + 4 * t**2 + t, t**3 - t**2], 1)
        / 2
    )
    d[Basis.CATMULL_ROM] = (
        np.stack([-3 * t**2 + 4 * t - 1, 9 * t**2 - 10 * t, -9 * t**2 + 8 * t + 1, 3 * t**2 - 2 * t], 1) / 2
    )
    # derivative as weights on the differences Q1-Q0, Q2-Q1, Q3-Q2 (the weights on points sum to 0)
    e = np.stack([-d[..., 0], -(d[..., 0] + d[..., 1]), d[..., 3]], axis=-1)
    dt = np.dtype(dtype_name)
    weights = np.ascontiguousarray(w, dtype=dt)
    dweights = np.ascontiguousarray(e, dtype=dt)
    weights.flags.writeable = False
    dweights.flags.writeable = False
    return weights, dweights


def basis_tables(samples_per_span: int, dtype=np.float64) -> tuple[np.ndarray, np.ndarray]:
    """The precomputed tables of one tessellation level k, indexed by :class:`Basis` code.

    Returns ``weights`` (4, k+1, 4): weights of the span's 4 control points for the point at
    t = j/k, and ``dweights`` (4, k+1, 3): weights of the 3 differences Q[i+1]-Q[i] for the
    derivative d/dt there (for the B-spline, the seed's matrix [[.5,-1,.5],[-1,1,.5],[.5,0,0]]).
    Read-only arrays, cached per (k, dtype).
    """
    k = _check_k(samples_per_span)
    return _basis_tables_cached(k, _compute_dtype(dtype).name)


def _check_k(samples_per_span) -> int:
    k = int(samples_per_span)
    if k != samples_per_span or k < 1:
        raise ValueError(f"samples_per_span must be a positive integer, got {samples_per_span!r}")
    return k


def _check_curves(
    curves: Curves, compute: np.dtype | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    points = _input_points(curves.points, "curves.points", compute)
    counts, offsets = _counts_offsets(curves.counts, len(points), "curves.counts")
    basis = np.ascontiguousarray(np.asarray(curves.basis), dtype=np.int8)
    if basis.shape != counts.shape:
        raise ValueError(f"curves.basis has shape {basis.shape} but there are {len(counts)} curves")
    if basis.size and (basis.min() < 0 or basis.max() > 3):
        bad = int(np.flatnonzero((basis < 0) | (basis > 3))[0])
        raise ValueError(f"curves.basis[{bad}] = {basis[bad]} is not a Basis code (0..3)")
    return points, counts, offsets, basis


def _check_linear_as(linear_as: str) -> bool:
    if linear_as not in _LINEAR_AS:
        raise ValueError(f"linear_as must be one of {_LINEAR_AS}, got {linear_as!r}")
    return linear_as == "bspline"


@contextlib.contextmanager
def _threads_for(work: int) -> Iterator[None]:
    """Run the enclosed kernel call on one thread when ``work`` (samples) is small."""
    if work >= _SERIAL_BELOW or get_num_threads() == 1:
        yield
        return
    previous = get_num_threads()
    set_num_threads(1)
    try:
        yield
    finally:
        set_num_threads(previous)


def _blocks(out_offsets: np.ndarray, per_block: int = _BLOCK_SAMPLES) -> np.ndarray:
    """(B+1,) curve index bounds of parallel blocks holding about ``per_block`` output samples each.
    Where blocks hold many curves, their inner bounds fall on multiples of the kernel's LANES, so that
    no lane batch is cut in two."""
    num_curves = len(out_offsets) - 1
    total = int(out_offsets[-1])
    nblocks = max(1, min(num_curves, -(-total // per_block), 64 * get_num_threads() * 16))
    targets = (np.arange(1, nblocks) * (total / nblocks)).astype(np.int64)
    inner = np.searchsorted(out_offsets[1:], targets, side="left") + 1
    if num_curves >= 4 * _tess.LANES * nblocks:  # (where blocks hold few curves, keep them all)
        inner = inner // _tess.LANES * _tess.LANES
    bounds = np.concatenate([[0], inner, [num_curves]]).astype(np.int64)
    return np.unique(bounds)


# --------------------------------------------------------------------------------------------
# tessellation


def sample_counts(
    curves: Curves, samples_per_span: int = 4, *, pin_ends: bool = True, linear_as: str = "bspline"
) -> np.ndarray:
    """(C,) int32 samples each curve tessellates into (spans * k + 1; 0 and 1 for 0 and 1 points)."""
    k = _check_k(samples_per_span)
    _, counts, _, basis = _check_curves(curves, np.dtype(np.float32))
    out = np.empty(len(counts), dtype=np.int64)
    with _threads_for(len(counts) * 8):
        _tess.sample_counts_kernel(counts, basis, bool(pin_ends), _check_linear_as(linear_as), k, out)
    return out.astype(np.int32)


def tessellate(
    curves: Curves,
    samples_per_span: int = 4,
    *,
    pin_ends: bool = True,
    linear_as: str = "bspline",
    frames: bool = True,
    root_reference: np.ndarray | None = None,
    root_normals: np.ndarray | None = None,
    fallback_tangent: np.ndarray | None = None,
    dtype=np.float32,
    out: Tessellation | None = None,
) -> Tessellation:
    """Tessellate curves into points, unit tangents and rotation-minimizing frames.

    Args:
        curves: C curves, P control points, per-curve :class:`Basis` (nonperiodic).
        samples_per_span: k, samples per span; each curve gets S_c = spans * k + 1 samples (root
            and tip included, each span boundary once).
        pin_ends: repeat end points so the curve starts at its root and ends at its tip:
            B-spline P0 P0 P0 P1 .. Pn-1 Pn-1 Pn-1 (n+1 spans), Catmull-Rom P0 P0 .. Pn-1 Pn-1
            (n-1 spans).  False evaluates exactly as USD nonperiodic curves (B-spline n-3 spans,
            Catmull-Rom n-3; curves too short for that are tessellated as polylines).
            Bezier (m spans of 3 points after the first) and linear ignore it.
        linear_as: "bspline" (default, as the seed) evaluates LINEAR curves as B-splines through
            their vertices; "linear" keeps the polyline exactly (k samples per segment).
        frames: also compute normals and binormals (else they are None).
        root_reference: (C,3) or (3,) direction the root normal is seeded from (e.g. the scalp
            tangent at the root), Gram-Schmidt'ed against the root tangent.
        root_normals: (C,3) or (3,) scalp normal at the root: the seed where the reference is absent
            (zero row) or parallel to the root tangent.  Without either, the coordinate axis least
            aligned with the root tangent is used.
        fallback_tangent: (C,3) or (3,) tangent of curves with no direction (one point, zero
            length); default +Y.
        dtype: float32 (default) or float64: the dtype of every output and of the arithmetic.
        out: a Tessellation of the same curves and settings (e.g. the previous time sample of
            animated guides) whose arrays are overwritten instead of allocating new ones; it is
            returned.  Saves the allocation and first-touch of fresh memory (about a fifth of the
            time at 100k curves).

    Returns:
        A :class:`Tessellation` with points, tangents, normals, binormals (S_total, 3), counts (C,)
        and offsets (C+1,).

    Curves with 0 points give 0 samples; 1 point gives 1 sample (tangent = fallback).  With
    pin_ends a B-spline of 2 points is the straight segment P0 -> P1 (3 spans), of 3 points a
    smooth curve from P0 to P2 pulled towards P1 (4 spans).
    """
    k = _check_k(samples_per_span)
    dt = _compute_dtype(dtype)
    points, counts, offsets, basis = _check_curves(curves, dt)
    lin_bspline = _check_linear_as(linear_as)
    num_curves = len(counts)
    fallback = _per_curve_vectors(
        fallback_tangent, num_curves, dt, "fallback_tangent", DEFAULT_FALLBACK_TANGENT, unit=True
    )
    reference = _per_curve_vectors(root_reference, num_curves, dt, "root_reference", None, unit=False)
    normals_in = _per_curve_vectors(root_normals, num_curves, dt, "root_normals", None, unit=False)
    # output layout
    out_counts = np.empty(num_curves, dtype=np.int64)
    with _threads_for(len(counts) * 8):
        _tess.sample_counts_kernel(counts, basis, bool(pin_ends), lin_bspline, k, out_counts)
    out_offsets = offsets_from_counts(out_counts)
    total = int(out_offsets[-1])
    weights, dweights = basis_tables(k, dt)
    if out is not None:
        _check_out(out, out_offsets, k, dt, frames)
        out_points, out_tangents = out.points, out.tangents
        out_normals = out.normals if frames else None
        out_binormals = out.binormals if frames else None
    else:
        out_points = np.empty((total, 3), dtype=dt)
        out_tangents = np.empty((total, 3), dtype=dt)
        out_normals = np.empty((total, 3), dtype=dt) if frames else None
        out_binormals = np.empty((total, 3), dtype=dt) if frames else None
    if num_curves:
        with _threads_for(total):
            # the vectorized paths for float32 work only (None: every curve by the general path)
            fast = _FAST_PATH and dt == np.dtype(np.float32)
            scratch = _tess.make_scratch(dt) if fast else None
            _tess.tessellate_kernel(
                points,
                offsets,
                basis,
                out_offsets,
                _blocks(out_offsets),
                weights,
                dweights,
                k,
                bool(pin_ends),
                lin_bspline,
                fallback,
                reference,
                normals_in,
                _consts(dt),
                scratch,
                out_points,
                out_tangents,
                out_normals,
                out_binormals,
            )
    if out is not None:
        return out
    return Tessellation(
        points=out_points,
        tangents=out_tangents,
        normals=out_normals if frames else None,
        binormals=out_binormals if frames else None,
        counts=out_counts.astype(np.int32),
        offsets=out_offsets,
        samples_per_span=k,
    )


def _check_out(out: Tessellation, offsets: np.ndarray, k: int, dt: np.dtype, frames: bool) -> None:
    """Raise unless ``out`` can receive this tessellation in place."""
    if out.samples_per_span != k or not np.array_equal(out.offsets, offsets):
        raise ValueError("out was tessellated with other curves, counts or samples_per_span")
    arrays = [("points", out.points), ("tangents", out.tangents)]
    if frames:
        if out.normals is None or out.binormals is None:
            raise ValueError("out has no normals/binormals but frames were asked for")
        arrays += [("normals", out.normals), ("binormals", out.binormals)]
    for name, arr in arrays:
        if arr.dtype != dt or arr.shape != (int(offsets[-1]), 3) or not arr.flags.c_contiguous:
            want = f"C-contiguous {dt} of shape ({offsets[-1]}, 3)"
            raise ValueError(f"out.{name} must be {want}, got {arr.dtype} {arr.shape}")
        if not arr.flags.writeable:
            raise ValueError(f"out.{name} is read-only")


def evaluate(
    curves: Curves,
    samples_per_span: int = 4,
    *,
    pin_ends: bool = True,
    linear_as: str = "bspline",
    fallback_tangent: np.ndarray | None = None,
    dtype=np.float32,
) -> Tessellation:
    """Points and unit tangents only (:func:`tessellate` with ``frames=False``)."""
    return tessellate(
        curves,
        samples_per_span,
        pin_ends=pin_ends,
        linear_as=linear_as,
        frames=False,
        fallback_tangent=fallback_tangent,
        dtype=dtype,
    )


# --------------------------------------------------------------------------------------------
# tangents and frames of polylines


def polyline_tangents(
    points: np.ndarray, counts: np.ndarray, *, fallback_tangent: np.ndarray | None = None, dtype=np.float32
) -> np.ndarray:
    """(P,3) unit tangents of polylines: the central chord x[i+1] - x[i-1] (one-sided at the ends).

    Where that chord vanishes (duplicated points, the tip of an exact hairpin): the chord to the
    nearest distinct point forward, else backward, else ``fallback_tangent`` ((C,3) or (3,), +Y).
    """
    dt = _compute_dtype(dtype)
    pts = np.ascontiguousarray(_input_points(points, compute=dt), dtype=dt)
    cnt, offsets = _counts_offsets(counts, len(pts))
    fallback = _per_curve_vectors(
        fallback_tangent, len(cnt), dt, "fallback_tangent", DEFAULT_FALLBACK_TANGENT, unit=True
    )
    out = np.empty_like(pts)
    if len(cnt):
        with _threads_for(len(pts)):
            _frames.polyline_tangents_kernel(pts, offsets, fallback, _consts(dt), out)
    return out


def rotation_minimizing_frames(
    points: np.ndarray,
    tangents: np.ndarray,
    counts: np.ndarray,
    *,
    root_reference: np.ndarray | None = None,
    root_normals: np.ndarray | None = None,
    dtype=np.float32,
) -> tuple[np.ndarray, np.ndarray]:
    """Normals and binormals (P,3) along polylines with unit tangents (P,3), by double reflection.

    Seeding and guards as in :func:`tessellate` (see ``docs/geometry.md``).  ``tangents`` must be
    unit length (e.g. from :func:`polyline_tangents`); they are renormalized, zero rows rejected.
    """
    dt = _compute_dtype(dtype)
    pts = np.ascontiguousarray(_input_points(points, compute=dt), dtype=dt)
    tan = np.asarray(_input_points(tangents, "tangents"), dtype=np.float64)
    if tan.shape != pts.shape:
        raise ValueError(f"tangents has shape {tan.shape} but points has {pts.shape}")
    length = np.linalg.norm(tan, axis=1)
    if len(length) and not (length > 0).all():
        bad = int(np.flatnonzero(~(length > 0))[0])
        raise ValueError(f"tangents[{bad}] = {tan[bad].tolist()} is not a direction")
    tan = np.ascontiguousarray(tan / length[:, None], dtype=dt)
    cnt, offsets = _counts_offsets(counts, len(pts))
    reference = _per_curve_vectors(root_reference, len(cnt), dt, "root_reference", None, unit=False)
    normals_in = _per_curve_vectors(root_normals, len(cnt), dt, "root_normals", None, unit=False)
    out_n = np.empty_like(pts)
    out_b = np.empty_like(pts)
    if len(cnt):
        with _threads_for(len(pts)):
            _frames.frames_kernel(pts, tan, offsets, reference, normals_in, _consts(dt), out_n, out_b)
    return out_n, out_b


# --------------------------------------------------------------------------------------------
# resampling and decimation


def polyline_lengths(points: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(C,) float64 arc length of each polyline (0 for curves of 0 or 1 point)."""
    pts = _input_points(points)
    cnt, offsets = _counts_offsets(counts, len(pts))
    out = np.empty(len(cnt), dtype=np.float64)
    if len(cnt):
        with _threads_for(len(pts)):
            _resample.lengths_kernel(pts, offsets, out)
    return out


def resample(points: np.ndarray, counts: np.ndarray, num_samples: int, *, dtype=np.float32) -> np.ndarray:
    """Resample polylines to ``num_samples`` points each, equally spaced in arc length.

    Args:
        points: (P,3) polyline vertices (e.g. ``Tessellation.points``).
        counts: (C,) vertices per curve.
        num_samples: S >= 1 (S == 1 gives the root; S >= 2 includes root and tip exactly).
        dtype: float32 or float64 output and arithmetic (done relative to each root).

    Returns:
        (C, S, 3).  A zero-length curve gives S copies of its root; a curve of 0 points gives NaN.
    """
    dt = _compute_dtype(dtype)
    pts = _input_points(points, compute=dt)
    cnt, offsets = _counts_offsets(counts, len(pts))
    s = int(num_samples)
    if s != num_samples or s < 1:
        raise ValueError(f"num_samples must be a positive integer, got {num_samples!r}")
    out = np.empty((len(cnt), s, 3), dtype=dt)
    if len(cnt):
        with _threads_for(len(pts) + out.size // 3):
            _resample.resample_kernel(pts, offsets, out)
    return out


def decimate(
    points: np.ndarray, counts: np.ndarray, *, max_distance: float, max_angle_deg: float
) -> Decimation:
    """Drop polyline vertices while the result stays within a distance and an angle tolerance.

    Greedy from the root: the segment from the last kept vertex is extended while every skipped
    vertex lies within ``max_distance`` (scene units) of it and every original segment it
    replaces deviates from its direction by at most ``max_angle_deg``.  Roots and tips are kept.

    Args:
        points: (P,3) polyline vertices.
        counts: (C,) vertices per curve.

    Returns:
        :class:`Decimation` with keep (P,) bool, counts (C,) int32 and the kept points (P',3).
    """
    pts = _input_points(points)
    cnt, offsets = _counts_offsets(counts, len(pts))
    if not (max_distance >= 0 and math.isfinite(max_distance)):
        raise ValueError(f"max_distance must be finite and >= 0, got {max_distance!r}")
    if not (0 <= max_angle_deg <= 180):
        raise ValueError(f"max_angle_deg must be in [0, 180], got {max_angle_deg!r}")
    keep = np.empty(len(pts), dtype=np.bool_)
    if len(cnt):
        cos_max = math.cos(math.radians(max_angle_deg))
        with _threads_for(len(pts) * 4):
            _resample.decimate_kernel(pts, offsets, float(max_distance), cos_max, DECIMATE_SLACK**2, keep)
    kept_before = np.concatenate([[0], np.cumsum(keep, dtype=np.int64)])
    kept = kept_before[offsets[1:]] - kept_before[offsets[:-1]]
    return Decimation(keep=keep, counts=kept.astype(np.int32), points=pts[keep])
