"""An animation's hair made on the GPU, frame after frame (``preview --frames --device cuda``).

Per bake and LOD level, once: the children's per-child tables (guides, weights, rest offsets, clump,
deviations, widths) go up, with the gather that repeats a pinned B-spline's end points and the
tessellation's layout; the strand and segment arrays the renderer needs are those of the first
frame's CPU tessellation (:func:`hairtool.preview.render.hair_prims`), the strands in its spatial
order (kept for the whole animation: the picture is the same up to ties in depth). Per frame: the
guides' shapes and frames (a few hundred guides, on the CPU: :meth:`Interpolator.pose_inputs`) go
up; the children are interpolated (:func:`hairtool.kernels.cuda_geometry.interpolate_kernel`), their
end points repeated, tessellated with the renderer's samples per span (points, tangents, and the
widths evaluated with the same basis, as ``hair_prims`` does), and their box reduced (the light views
frame it), all on the device; :class:`DeviceHair` hands the device arrays to
:class:`~hairtool.preview.gpu.GpuRenderer`, which uses them where they are. Only the image comes back.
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
        from hairtool.preview.render import hair_prims, spatial_order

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
        # the first frame on the CPU: the strand order, and the strand and segment arrays
        points0, widths0 = interpolator(
            guide_points, num_samples=s, children=plan.children, width_multiplier=plan.width_multiplier
        )
        n = len(plan.children)
        index, counts = expansion_index(np.full(n, s, np.int32), "pinned", code)
        curves0 = Curves(
            points=np.ascontiguousarray(points0.reshape(-1, 3)[index], dtype=np.float32),
            counts=counts,
            basis=np.full(n, code, np.int8),
            widths=np.ascontiguousarray(widths0.reshape(-1)[index], dtype=np.float32),
            primvars=level_primvars(bake, plan.children),
        )
        unordered = hair_prims([curves0], settings, spatial_order=False)
        order = spatial_order(unordered)
        self.children = plan.children[order]
        mult = plan.width_multiplier[order]
        curves0 = Curves(
            points=curves0.points,
            counts=counts,
            basis=curves0.basis,
            widths=curves0.widths,
            primvars=level_primvars(bake, self.children),
        )
        self.static = hair_prims([curves0], settings, spatial_order=False)  # strand order: self.children
        # the device set-up
        rows = interpolator.child_inputs(s, self.children, 1.0)
        self.order = order
        self.width_base = rows["width_scale"].copy()  # times a blended LOD's multipliers per frame
        rows["width_scale"] = np.ascontiguousarray(self.width_base * mult, self.width_base.dtype)
        self.rows = {name: g.upload(f"frames.{baked.path}.{level}.{name}", a) for name, a in rows.items()}
        self.n = n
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
        self.num_points = int(curve_offsets[-1])
        tag = f"frames.{baked.path}.{level}"
        self.curve_offsets = g.upload(tag + ".curve_offsets", curve_offsets)
        self.basis = g.upload(tag + ".basis", basis)
        self.out_offsets = g.upload(tag + ".out_offsets", out_offsets)
        self.k = k
        self.tables = {}
        for dt in (np.float32, np.float64):
            w, dw = geometry.basis_tables(k, dt)
            zeros = np.zeros((n, 3), dt)
            fallback = np.tile(np.asarray(geometry.DEFAULT_FALLBACK_TANGENT, dt), (n, 1))
            name = np.dtype(dt).name
            self.tables[dt] = (
                g.upload(f"{tag}.w.{name}", np.ascontiguousarray(w)),
                g.upload(f"{tag}.dw.{name}", np.ascontiguousarray(dw)),
                g.upload(f"{tag}.fallback.{name}", fallback),
                g.upload(f"{tag}.zeros.{name}", zeros),
                g.upload(f"{tag}.consts.{name}", geometry._consts(np.dtype(dt))),
            )
        self.tag = tag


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
        """The hair of one bake at one pose (``guide_points`` (P, 3), the baked guides' points)."""
        g, k = self.gpu, self.k
        key = (baked.path, int(level), settings.samples_per_span)
        t0 = time.perf_counter()
        lv = self._levels.get(key)
        if lv is None:
            lv = self._levels[key] = _Level(self, baked, interpolator, int(level), guide_points, settings)
        t1 = time.perf_counter()
        pose = interpolator.pose_inputs(guide_points, lv.samples)
        args = {}
        for name, value in pose.items():
            if not np.isscalar(value):
                value = g.upload(f"{lv.tag}.pose.{name}", np.ascontiguousarray(value))
            args[name] = value
        args.update(lv.rows)
        if float(level) > int(level):  # continuous LOD between two levels: this frame's widths
            from hairtool.lod import blend_plan

            mult = blend_plan(baked.bake, baked.bake.recipe, float(level)).width_multiplier[lv.order]
            blended = np.ascontiguousarray(lv.width_base * mult, lv.width_base.dtype)
            args["width_scale"] = g.upload(f"{lv.tag}.width_blend", blended)
        t2 = time.perf_counter()
        from hairtool.interpolate import Interpolator

        s = lv.samples
        child_p = g.buffer(lv.tag + ".child_points", (lv.n, s, 3), np.float32)
        child_w = g.buffer(lv.tag + ".child_widths", (lv.n, s), np.float32)
        ordered = [args[name] for name in Interpolator.KERNEL_ARGS]
        self._launch(k.interpolate_kernel, lv.n * s, *ordered, child_p, child_w)
        # the pinned ends repeated: the curves' control points and widths
        cpts = g.buffer(lv.tag + ".curve_points", (lv.num_points, 3), np.float32)
        cw = g.buffer(lv.tag + ".curve_widths", (lv.num_points, 3), np.float64)
        self._launch(k.gather_rows_kernel, lv.num_points, child_p.reshape(lv.n * s, 3), lv.index, cpts)
        self._launch(k.widths_rows_kernel, lv.num_points, child_w.reshape(lv.n * s), lv.index, cw)
        # tessellation: points and tangents (float32), and the widths with the same basis (float64)
        points = g.buffer(lv.tag + ".points", (lv.total, 3), np.float32)
        tangents = g.buffer(lv.tag + ".tangents", (lv.total, 3), np.float32)
        w32, dw32, fb32, z32, c32 = lv.tables[np.float32]
        self._launch(
            k.tessellate_points_kernel, lv.n, cpts, lv.curve_offsets, lv.basis, lv.out_offsets, w32, dw32,
            lv.k, False, False, fb32, z32, z32, c32, points, tangents,
        )  # fmt: skip
        wpts = g.buffer(lv.tag + ".width_samples", (lv.total, 3), np.float64)
        wtan = g.buffer(lv.tag + ".width_tangents", (lv.total, 3), np.float64)
        w64, dw64, fb64, z64, c64 = lv.tables[np.float64]
        self._launch(
            k.tessellate_points_kernel, lv.n, cw, lv.curve_offsets, lv.basis, lv.out_offsets, w64, dw64,
            lv.k, False, False, fb64, z64, z64, c64, wpts, wtan,
        )  # fmt: skip
        widths = g.buffer(lv.tag + ".widths", (lv.total,), np.float32)
        self._launch(k.clamp_widths_kernel, lv.total, wpts, widths)
        box = g.buffer(lv.tag + ".box", (6,), np.float32)
        box.copy_to_device(np.array([np.inf] * 3 + [-np.inf] * 3, np.float32))
        per_block = 32 if g.simulated else k.BOUNDS_BLOCK
        blocks = -(-lv.total // per_block)
        if blocks:
            k.bounds_kernel[blocks, per_block](points, box)
        b = box.copy_to_host().astype(np.float64)
        t3 = time.perf_counter()
        self.last = {"setup": t1 - t0, "pose": t2 - t1, "device": t3 - t2}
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
