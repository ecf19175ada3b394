"""Final hair from guides and bake data (seed: "tessellate and interpolate guide hair").

:class:`Interpolator` is built once per bake from the rest-pose guides; calling it with guide
points of any pose (the rest pose, or one frame of an animation) gives every child's points and
widths. Per child and sample s along the length (S samples, s = j / (S - 1)):

* multi-strand: ``sum_g w_g (guide_g(s) + F_g(s) o_g)`` where ``o_g`` is the child root's offset
  from guide g's root in that guide's rest root frame and ``F_g(s)`` the guide's rotation-
  minimizing frame (T, N, B) at s: the child keeps its own root and follows the guides' frames;
  with weights (1, 0, 0) at a guide root, ``o = 0`` and the child *is* the guide;
* clump: ``centre(s) + profile(s) (u N_c(s) + v B_c(s)) + delta``, the 2D offset (u, v) in the
  clump centre's frame scaled by the radius profile, ``delta`` the small root correction that
  keeps the root exactly on the child's baked root;
* combination: ``lerp(multi, clump, combination)``;
* deviations: ``L s^power sum_m (a_m N + b_m B) sin((m + 1/2) pi s)`` in the blended guide frame
  (L the child's length), strays with larger coefficients;
* widths: ``root x scale x (1 + (tip_ratio - 1) s^taper_power)`` (diameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hairtool.bake import Bake
from hairtool.curves import Curves
from hairtool.geometry import (
    polyline_lengths,
    polyline_tangents,
    resample,
    rotation_minimizing_frames,
    tessellate,
)
from hairtool.kernels.interpolate import interpolate_kernel, make_scratch, rest_offsets_kernel, to_soa


@dataclass(frozen=True, eq=False)
class Shapes:
    """Resampled curves with frames: points/tangents/normals/binormals (C, S, 3), lengths (C,)."""

    points: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    binormals: np.ndarray
    lengths: np.ndarray


def _frames(points: np.ndarray, root_normals: np.ndarray, root_tangents: np.ndarray, dtype) -> Shapes:
    c, s, _ = points.shape
    flat = np.ascontiguousarray(points.reshape(-1, 3))
    counts = np.full(c, s, np.int32)
    tangents = polyline_tangents(flat, counts, fallback_tangent=root_normals, dtype=dtype)
    normals, binormals = rotation_minimizing_frames(
        flat, tangents, counts, root_reference=root_tangents, root_normals=root_normals, dtype=dtype
    )
    return Shapes(
        points.astype(dtype, copy=False),
        tangents.reshape(c, s, 3),
        normals.reshape(c, s, 3),
        binormals.reshape(c, s, 3),
        polyline_lengths(flat, counts),
    )


def guide_shapes(
    curves: Curves,
    num_samples: int,
    root_normals: np.ndarray,
    root_tangents: np.ndarray,
    *,
    samples_per_span: int = 4,
    dtype=np.float32,
) -> Shapes:
    """Tessellate (B-spline with pinned ends), resample to S points by arc length, and frame guides.

    Guides of any vertex count become (G, S, 3), so they can be blended.
    """
    tess = tessellate(curves, samples_per_span, frames=False, dtype=dtype)
    points = resample(tess.points, tess.counts, num_samples, dtype=dtype)
    points = np.where(np.isfinite(points), points, 0.0).astype(dtype)  # curves of 0 points (never used)
    return _frames(points, root_normals, root_tangents, dtype)


def _ramp(pairs, s: np.ndarray) -> np.ndarray:
    xs = np.array([p[0] for p in pairs], np.float64)
    ys = np.array([p[1] for p in pairs], np.float64)
    return np.interp(s, xs, ys)


def _blend(shapes: Shapes, idx: np.ndarray, w: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(R, S, 3) sum_j w_j (p_g + o_t T_g + o_n N_g + o_b B_g) for rows of 3 guides each (numpy twin
    of the kernel's multi-strand term; used for the few clump centres)."""
    out = np.zeros((len(idx),) + shapes.points.shape[1:], dtype=np.float64)
    for j in range(3):
        g = idx[:, j]
        o = offsets[:, j, :, None, None]  # (R, 3 axes, 1, 1)
        term = (
            shapes.points[g]
            + o[:, 0] * shapes.tangents[g]
            + o[:, 1] * shapes.normals[g]
            + o[:, 2] * shapes.binormals[g]
        )
        out += w[:, j, None, None] * term
    return out


def _frame_at_root(shapes: Shapes, g: np.ndarray) -> np.ndarray:
    """(R, 3, 3) rows T, N, B of the root frames of curves g."""
    return np.stack([shapes.tangents[g, 0], shapes.normals[g, 0], shapes.binormals[g, 0]], axis=1)


class Interpolator:
    """Re-applies one bake to any guide pose.

    Args:
        bake: the bake data.
        rest_guides: the guides the bake was made from (rest pose).
        recipe: the recipe dict recorded in the bake (``Bake.recipe``) or a Recipe's dict.
        meters_per_unit: scene units (widths are given in millimetres in the recipe).
    """

    def __init__(self, bake: Bake, rest_guides: Curves, recipe: dict, meters_per_unit: float) -> None:
        self.bake = bake
        self.rest_guides = rest_guides
        self.recipe = recipe
        out = recipe["output"]
        self.dtype = np.float64 if out.get("float64") else np.float32
        self.meters_per_unit = meters_per_unit
        self._rest: dict[int, tuple] = {}
        self._prepared: dict[tuple, dict] = {}

    # -- per sample count: the rest pose's offsets (cached)
    def _rest_data(self, num_samples: int):
        if num_samples in self._rest:
            return self._rest[num_samples]
        b = self.bake
        shapes = guide_shapes(
            self.rest_guides, num_samples, b.guide_root_normal, b.guide_root_tangent, dtype=np.float64
        )
        clump_offsets = self._centre_offsets(shapes)
        centres = self._centres(shapes, clump_offsets)
        # each child's offsets in its guides' rest root frames, and the root correction of the clump
        # path in the centre's rest root frame (one kernel pass over the children)
        all_guides = np.arange(len(shapes.points))
        all_centres = np.arange(len(centres.points))
        child_offsets, delta_local = rest_offsets_kernel(
            b.root_position,
            b.guide_indices,
            shapes.points[:, 0],
            _frame_at_root(shapes, all_guides),
            b.clump_id,
            b.clump_offset,
            centres.points[:, 0],
            _frame_at_root(centres, all_centres),
        )
        self._rest[num_samples] = (child_offsets, clump_offsets, delta_local)
        return self._rest[num_samples]

    def _centre_offsets(self, rest: Shapes) -> np.ndarray:
        b = self.bake
        d = b.clump_position.astype(np.float64)[:, None, :] - rest.points[b.clump_guide_indices, 0]
        frames = np.stack(
            [
                rest.tangents[b.clump_guide_indices, 0],
                rest.normals[b.clump_guide_indices, 0],
                rest.binormals[b.clump_guide_indices, 0],
            ],
            axis=2,
        )
        return np.einsum("njd,njad->nja", d, frames)

    def _centres(self, guides: Shapes, clump_offsets: np.ndarray) -> Shapes:
        b = self.bake
        points = _blend(
            guides,
            b.clump_guide_indices,
            b.clump_guide_weights.astype(np.float64),
            clump_offsets,
        )
        return _frames(np.ascontiguousarray(points), b.clump_normal, b.clump_tangent, guides.points.dtype)

    def _per_child(self, num_samples: int, children: np.ndarray | None) -> dict[str, np.ndarray]:
        """Contiguous per-child kernel inputs in the compute dtype (all children cached; subsets gathered)."""
        key = ("all", num_samples)
        if key not in self._prepared:
            b, dt = self.bake, self.dtype
            child_offsets, _, delta_local = self._rest_data(num_samples)
            self._prepared[key] = {
                "guide_indices": np.ascontiguousarray(b.guide_indices, np.int32),
                "guide_weights": np.ascontiguousarray(b.guide_weights, dt),
                "child_offsets": np.ascontiguousarray(child_offsets, dt),
                "clump_id": np.ascontiguousarray(b.clump_id, np.int32),
                "clump_offset": np.ascontiguousarray(b.clump_offset, dt),
                "delta_local": np.ascontiguousarray(delta_local, dt),
                "combination": np.ascontiguousarray(b.combination, dt),
                "deviation": np.ascontiguousarray(b.deviation, dt),
                "width_scale": np.ascontiguousarray(b.width_scale, dt),
            }
        full = self._prepared[key]
        if children is None:
            return full
        index = np.asarray(children, np.int64)
        n = len(full["guide_indices"])
        if len(index) == n and (n == 0 or (index[0] == 0 and (np.diff(index) == 1).all())):
            return full  # every child in order (LOD level 0): no gathered copies
        return {name: np.ascontiguousarray(values[index]) for name, values in full.items()}

    def pose_inputs(self, guide_points: np.ndarray | None, num_samples: int) -> dict[str, object]:
        """The pose's arguments of the interpolation kernels (the guides' and clump centres' shapes
        and frames, their lengths) and the per-sample tables, by argument name."""
        b, recipe = self.bake, self.recipe
        s_count = num_samples
        _, clump_offsets, _ = self._rest_data(s_count)
        guides = self.rest_guides
        if guide_points is not None:
            guides = Curves(
                points=np.asarray(guide_points, np.float32),
                counts=guides.counts,
                basis=guides.basis,
                group_ids=guides.group_ids,
                group_names=guides.group_names,
            )
        # the few hundred guide and centre shapes, and the tables, are float64 whatever the output
        # type: the kernel then does its arithmetic in float64 and rounds once on store (faster
        # than float32 arithmetic mixed with float64 scalars, and more accurate)
        shapes = guide_shapes(guides, s_count, b.guide_root_normal, b.guide_root_tangent, dtype=np.float64)
        centres = self._centres(shapes, clump_offsets)
        s = np.linspace(0.0, 1.0, s_count)
        dev = recipe["deviations"]
        modes = b.deviation.shape[1]
        w = recipe["widths"]
        names = ("guide_p", "guide_t", "guide_n", "guide_b", "clump_p", "clump_n", "clump_b")
        arrays = (
            shapes.points,
            shapes.tangents,
            shapes.normals,
            shapes.binormals,
            centres.points,
            centres.normals,
            centres.binormals,
        )
        return {
            **{name: to_soa(a) for name, a in zip(names, arrays, strict=True)},
            "clump_frame0": np.ascontiguousarray(_frame_at_root(centres, np.arange(len(centres.points)))),
            "profile": _ramp(recipe["clumps"]["radius_profile"], s),
            "envelope": s ** dev["power"],
            "modes_table": np.sin((np.arange(modes)[:, None] + 0.5) * np.pi * s[None, :]),
            "guide_length": shapes.lengths.astype(np.float64),
            "width_root": float(w["root"] * 1e-3 / self.meters_per_unit),  # millimetres -> scene units
            "width_profile": 1.0 + (w["tip_ratio"] - 1.0) * s ** w["taper_power"],
        }

    def child_inputs(
        self, num_samples: int, children: np.ndarray | None = None, width_multiplier: np.ndarray | float = 1.0
    ) -> dict[str, np.ndarray]:
        """The per-child arguments of the interpolation kernels (the same for every pose), by name."""
        per_child = self._per_child(num_samples, children)
        n = len(per_child["guide_indices"])
        mult = np.broadcast_to(np.asarray(width_multiplier, self.dtype), (n,))
        return {
            "child_guides": per_child["guide_indices"],
            "child_weights": per_child["guide_weights"],
            "child_offsets": per_child["child_offsets"],
            "child_clump": per_child["clump_id"],
            "clump_uv": per_child["clump_offset"],
            "clump_delta_local": per_child["delta_local"],
            "combination": per_child["combination"],
            "deviation": per_child["deviation"],
            "width_scale": np.ascontiguousarray(per_child["width_scale"] * mult, self.dtype),
        }

    #: The interpolation kernels' arguments in order (less scratch and outputs).
    KERNEL_ARGS = (
        "guide_p",
        "guide_t",
        "guide_n",
        "guide_b",
        "clump_p",
        "clump_n",
        "clump_b",
        "child_guides",
        "child_weights",
        "child_offsets",
        "child_clump",
        "clump_uv",
        "clump_delta_local",
        "clump_frame0",
        "profile",
        "combination",
        "deviation",
        "envelope",
        "modes_table",
        "guide_length",
        "width_root",
        "width_scale",
        "width_profile",
    )

    def kernel_inputs(
        self,
        guide_points: np.ndarray | None = None,
        *,
        num_samples: int,
        children: np.ndarray | None = None,
        width_multiplier: np.ndarray | float = 1.0,
    ) -> tuple[list, set[int]]:
        """(args, rows): the arguments of :func:`hairtool.kernels.interpolate.interpolate_kernel` for
        this pose, less scratch and outputs (the CUDA kernel takes the same), and the indices of the
        per-child ones (sliced for a chunk of children)."""
        pose = self.pose_inputs(guide_points, num_samples)
        rows = self.child_inputs(num_samples, children, width_multiplier)
        both = {**pose, **rows}
        return [both[name] for name in self.KERNEL_ARGS], {
            i for i, name in enumerate(self.KERNEL_ARGS) if name in rows
        }

    def __call__(
        self,
        guide_points: np.ndarray | None = None,
        *,
        num_samples: int | None = None,
        children: np.ndarray | None = None,
        width_multiplier: np.ndarray | float = 1.0,
        chunk: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Points (N', S, 3) and widths (N', S) of the children (all, or the given indices).

        Args:
            guide_points: (P, 3) guide control points in this pose (None: the rest pose); the
                counts are the rest guides'.
            num_samples: S points per child (default: the recipe's points_per_child).
            children: indices of the children to make (an LOD subset); default all.
            width_multiplier: scalar or (N',) extra width factor (LOD coverage compensation).
            chunk: children per kernel call (bounds the temporaries; default from the recipe).
        """
        dt = self.dtype
        s_count = num_samples or self.recipe["output"]["points_per_child"]
        per_child = self._per_child(s_count, children)
        n = len(per_child["guide_indices"])
        out_points = np.empty((n, s_count, 3), dt)
        out_widths = np.empty((n, s_count), dt)
        step = chunk or self.recipe["output"].get("chunk_children", 100_000)
        shared, rows = self.kernel_inputs(
            guide_points, num_samples=s_count, children=children, width_multiplier=width_multiplier
        )
        scratch = make_scratch(s_count)
        for start in range(0, n, step):
            sl = slice(start, min(start + step, n))
            args = [a[sl] if i in rows else a for i, a in enumerate(shared)]
            interpolate_kernel(*args, scratch, out_points[sl], out_widths[sl])
        return out_points, out_widths
