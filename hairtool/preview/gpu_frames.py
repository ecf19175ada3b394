"""An animation's hair made on the GPU, frame after frame (``preview --frames --device cuda``).

Per bake and LOD level, once: the children's per-child tables (guides, weights, rest offsets, clump,
deviations, widths) go up, with the gather that repeats a pinned B-spline's end points and the
tessellation's layout; the strand and segment arrays the renderer needs are those of the first
frame's CPU tessellation (:func:`hairtool.preview.render.hair_prims`), the strands in the Morton
order of their roots on the scalp (kept for the whole animation; the CPU orders each frame by its
strands' middles: the picture is the same up to ties in depth, and pose-independent, so the frames do
not depend on which frame a process started at). Per frame: the
guides' shapes and frames (a few hundred guides, on the CPU: :meth:`Interpolator.pose_inputs`) go
up; the children are interpolated (:func:`hairtool.kernels.cuda_geometry.interpolate_kernel`), their
end points repeated, tessellated with the renderer's samples per span (points and tangents), and
their box reduced (the light views frame it: six floats come back), all on the device;
:class:`DeviceHair` hands the device arrays to :class:`~hairtool.preview.gpu.GpuRenderer`, which uses
them where they are. Only the image comes back.

Widths do not depend on the pose (a child's width at a sample is its root width x its width scale x
the taper profile): a whole LOD level's tessellated widths are the first frame's CPU widths
(``hair_prims``' own), uploaded once per level. A frame between two levels (continuous LOD) scales
the level's widths at unit multiplier, per strand, by the blend's multipliers
(:func:`~hairtool.kernels.cuda_geometry.scale_widths_kernel`, float32), uploaded only when the blend
changes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hairtool.preview.scene import HairPrims


@dataclass(frozen=True, eq=False)
class DeviceHair(HairPrims):
    """:class:`HairPrims` whose points, tangents and widths are device arrays; ``box`` is their
    finite bounds (lo (3,), hi (3,)), reduced on the device."""

    box: tuple = ()

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.box

    def to_host(self) -> HairPrims:
        """The same hair with its arrays copied to the host (a scene the CPU renders instead)."""
        fields = {f: getattr(self, f) for f in HairPrims.__dataclass_fields__}
        for name in ("points", "tangents", "widths"):
            fields[name] = fields[name].copy_to_host()
        return HairPrims(**fields)


class _Level:
    """One bake level's device set-up (see the module docstring)."""

    def __init__(self, frames, baked, interpolator, level: int, guide_points, settings) -> None:
        from hairtool import geometry
        from hairtool.curves import Basis, Curves
        from hairtool.kernels import tessellate as T
        from hairtool.lod import level_primvars, plan_levels
        from hairtool.normalize import expansion_index
        from hairtool.preview.render import hair_prims, morton_order

        g = frames.gpu
        bake, recipe = baked.bake, baked.bake.recipe
        plans = plan_levels(bake, recipe)
        plan = plans[min(max(int(level), 0), len(plans) - 1)]
        self.samples = plan.points
        s = self.samples
        bspline = recipe.get("output", {}).get("curve_type", "bspline") == "bspline"
        code = Basis.BSPLINE if bspline else Basis.LINEAR
        if code != Basis.BSPLINE:
            raise NotImplementedError("linear child curves")  # (the recipe's curve_type: CPU frames)
        # the first frame on the CPU: the strand and segment arrays and the widths
        points0, widths0 = interpolator(
            guide_points, num_samples=s, children=plan.children, width_multiplier=plan.width_multiplier
        )
        n = len(plan.children)
        index, counts = expansion_index(np.full(n, s, np.int32), "pinned", code)
        # the strands in the order of their roots on the scalp (pose-independent): which of two
        # fragments at exactly the same depth wins goes by this order, so a frame's image does not
        # depend on the frame its process started at (a farm chunk's frames equal one run's)
        order = morton_order(bake.root_position[plan.children])
        self.children = plan.children[order]
        self.multiplier = plan.width_multiplier[order]
        # the first frame's curves in the strand order: its widths are every frame's (whole level)
        self.curves0 = Curves(
            points=np.ascontiguousarray(points0[order].reshape(-1, 3)[index], dtype=np.float32),
            counts=counts,
            basis=np.full(n, code, np.int8),
            widths=np.ascontiguousarray(widths0[order].reshape(-1)[index], dtype=np.float32),
            primvars=level_primvars(bake, self.children),
        )
        self.static = hair_prims([self.curves0], settings, spatial_order=False)  # strands: self.children
        # the device set-up
        rows = interpolator.child_inputs(s, self.children, self.multiplier)
        self.order = order
        self.rows = {name: g.upload(f"frames.{baked.path}.{level}.{name}", a) for name, a in rows.items()}
        self.n = n
        self.index_host = index
        self.index = g.upload(f"frames.{baked.path}.{level}.index", index.astype(np.int64))
        curve_offsets = np.zeros(n + 1, np.int64)
        np.cumsum(counts, out=curve_offsets[1:])
        basis = np.full(n, code, np.int8)
        k = settings.samples_per_span
        out_counts = np.empty(n, np.int64)
        T.sample_counts_kernel(counts.astype(np.int64), basis, False, False, k, out_counts)
        out_offsets = np.zeros(n + 1, np.int64)
        np.cumsum(out_counts, out=out_offsets[1:])
        assert np.array_equal(out_offsets, self.static.offsets)
        self.total = int(out_offsets[-1])
        self.per_curve = int(out_counts[0]) if n else 0  # (every child has s points: one layout)
        assert (out_counts == self.per_curve).all()
        tag = f"frames.{baked.path}.{level}"
        self.widths = g.upload(tag + ".widths", self.static.widths)
        self.interpolator, self.settings, self.guide_points = interpolator, settings, guide_points
        self.unit_widths = None  # at unit multiplier, for blended frames (made at the first one)
        self.blend = None  # (level, its widths on the device) of the last blended frame
        self.num_points = int(curve_offsets[-1])
        self.curve_offsets = g.upload(tag + ".curve_offsets", curve_offsets)
        self.basis = g.upload(tag + ".basis", basis)
        self.out_offsets = g.upload(tag + ".out_offsets", out_offsets)
        self.k = k
        dt = np.dtype(np.float32)
        w, dw = geometry.basis_tables(k, dt)
        zeros = np.zeros((n, 3), dt)
        fallback = np.tile(np.asarray(geometry.DEFAULT_FALLBACK_TANGENT, dt), (n, 1))
        self.tables = (
            g.upload(f"{tag}.w", np.ascontiguousarray(w)),
            g.upload(f"{tag}.dw", np.ascontiguousarray(dw)),
            g.upload(f"{tag}.fallback", fallback),
            g.upload(f"{tag}.zeros", zeros),
            g.upload(f"{tag}.consts", geometry._consts(dt)),
        )
        self.box_start = g.upload(tag + ".box_start", np.array([np.inf] * 3 + [-np.inf] * 3, np.float32))
        self.tag = tag

    def blended_widths(self, frames, bake, level: float):
        """The widths (device, float32) at a level between two (continuous LOD): the unit-multiplier
        widths (the CPU's, made once) scaled per strand by the blend's multipliers."""
        from hairtool.curves import Curves
        from hairtool.lod import blend_plan
        from hairtool.preview.render import hair_prims

        if self.blend is not None and self.blend[0] == level:
            return self.blend[1]
        g = frames.gpu
        if self.unit_widths is None:
            _, unit = self.interpolator(
                self.guide_points, num_samples=self.samples, children=self.children, width_multiplier=1.0
            )
            c0 = self.curves0
            widths = np.ascontiguousarray(unit.reshape(-1)[self.index_host], dtype=np.float32)
            curves = Curves(points=c0.points, counts=c0.counts, basis=c0.basis, widths=widths)
            unit_prims = hair_prims([curves], self.settings, spatial_order=False)
            self.unit_widths = g.upload(self.tag + ".unit_widths", unit_prims.widths)
        mult = blend_plan(bake, bake.recipe, level).width_multiplier[self.order]
        mult_d = g.upload(self.tag + ".blend_multiplier", np.ascontiguousarray(mult, np.float32))
        out = g.buffer(self.tag + ".blend_widths", (self.total,), np.float32)
        frames._launch(
            frames.k.scale_widths_kernel, self.total, self.unit_widths, mult_d, self.per_curve, out
        )
        self.blend = (level, out)
        return out


class GpuFrames:
    """Makes each frame's :class:`DeviceHair` on the renderer's device (see the module docstring)."""

    def __init__(self, gpu) -> None:
        from hairtool.kernels import cuda_geometry

        self.gpu = gpu
        self.k = cuda_geometry
        self.cuda = cuda_geometry.cuda
        self._levels: dict = {}
        self.last: dict[str, float] = {}

    def _launch(self, kernel, count: int, *args) -> None:
        if count > 0:
            threads = self.gpu.threads
            kernel[-(-int(count) // threads), threads](*args)

    def hair(self, baked, interpolator, level: float, guide_points, settings) -> DeviceHair:
        """The hair of one bake at one pose (``guide_points`` (P, 3), the baked guides' points).

        :attr:`last` gets the host seconds of its steps: ``setup`` (a level's first frame),
        ``pose_cpu`` (the guides' shapes on the CPU, while the GPU may still render the last frame),
        ``wait_previous`` (for the work queued before: uploads wait for it), ``upload``, ``launch``
        (the kernels queued), ``wait`` (until the box is back); ``pose`` (shapes and upload) and
        ``device`` (the waits and launches) are the report's ``interpolate`` and ``tessellate``."""
        g, k = self.gpu, self.k
        key = (baked.path, int(level), settings.samples_per_span)
        t0 = time.perf_counter()
        lv = self._levels.get(key)
        if lv is None:
            lv = self._levels[key] = _Level(self, baked, interpolator, int(level), guide_points, settings)
        t1 = time.perf_counter()
        pose = interpolator.pose_inputs(guide_points, lv.samples)
        t_pose = time.perf_counter()
        g.stream.synchronize()  # the work queued before (the last frame's render): uploads wait for it
        t_prev = time.perf_counter()
        args = {}
        for name, value in pose.items():
            if not np.isscalar(value):
                value = g.upload(f"{lv.tag}.pose.{name}", np.ascontiguousarray(value))
            args[name] = value
        args.update(lv.rows)
        t2 = time.perf_counter()
        from hairtool.interpolate import Interpolator

        s = lv.samples
        child_p = g.buffer(lv.tag + ".child_points", (lv.n, s, 3), np.float32)
        child_w = g.buffer(lv.tag + ".child_widths", (lv.n, s), np.float32)  # (unused: lv.widths)
        ordered = [args[name] for name in Interpolator.KERNEL_ARGS]
        self._launch(k.interpolate_kernel, lv.n * s, *ordered, child_p, child_w)
        # the pinned ends repeated: the curves' control points
        cpts = g.buffer(lv.tag + ".curve_points", (lv.num_points, 3), np.float32)
        self._launch(k.gather_rows_kernel, lv.num_points, child_p.reshape(lv.n * s, 3), lv.index, cpts)
        # tessellation: points and tangents
        points = g.buffer(lv.tag + ".points", (lv.total, 3), np.float32)
        tangents = g.buffer(lv.tag + ".tangents", (lv.total, 3), np.float32)
        w, dw, fallback, zeros, consts = lv.tables
        self._launch(
            k.tessellate_points_kernel, lv.n, cpts, lv.curve_offsets, lv.basis, lv.out_offsets, w, dw,
            lv.k, False, False, fallback, zeros, zeros, consts, points, tangents,
        )  # fmt: skip
        # widths: the level's (pose-independent), or scaled for a blend between two levels
        widths = lv.widths
        if float(level) > int(level):
            widths = lv.blended_widths(self, baked.bake, float(level))
        # the box of the points, reduced on the device; six floats come back
        box = g.buffer(lv.tag + ".box", (6,), np.float32)
        box.copy_to_device(lv.box_start, stream=g.stream)
        per_block = 32 if g.simulated else k.BOUNDS_BLOCK
        blocks = -(-lv.total // per_block)
        if blocks:
            k.bounds_kernel[blocks, per_block](points, box)
        box_host = g.pinned(lv.tag + ".box", (6,), np.float32)
        box.copy_to_host(box_host, stream=g.stream)
        t3 = time.perf_counter()
        g.stream.synchronize()
        b = box_host.astype(np.float64)
        t4 = time.perf_counter()
        self.last = {
            "setup": t1 - t0,
            "pose": (t_pose - t1) + (t2 - t_prev),  # (the CPU's shapes, and their upload)
            "device": (t_prev - t_pose) + (t4 - t2),  # (the waits, and the kernels queued)
            "pose_cpu": t_pose - t1,
            "wait_previous": t_prev - t_pose,
            "upload": t2 - t_prev,
            "launch": t3 - t2,
            "wait": t4 - t3,
        }
        return DeviceHair(
            **{f: getattr(lv.static, f) for f in ("offsets", "colors", "opacity", "strand_ids")},
            points=points,
            tangents=tangents,
            widths=widths,
            segment_start=lv.static.segment_start,
            segment_curve=lv.static.segment_curve,
            segment_last=lv.static.segment_last,
            source=lv.static.source,
            lod=lv.static.lod,
            box=(b[:3], b[3:]),
        )
