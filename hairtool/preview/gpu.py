"""The GPU preview (numba-cuda): the passes of :func:`hairtool.preview.render.render`, on the GPU.

:class:`GpuRenderer` runs the plan that :func:`~hairtool.preview.plan.plan_render` made (the same plan
for both devices) with the kernels of :mod:`hairtool.kernels.cuda_raster`, which are compiled from the
CPU kernels' own scalar functions (:mod:`hairtool.kernels.cuda_shared`): the same image within the
tolerances of docs/preview.md ("GPU"). Hair is uploaded once per :class:`~hairtool.preview.scene.HairPrims`
object and every buffer is kept and reused while the image size stays (a turntable, a notebook or a
benchmark keeps one renderer); only the image and the AOVs come back, asynchronously into page-locked
buffers kept the same way (a PNG's image as its 8-bit codes, encoded on the GPU; ``render(wait=False)``
gives a :class:`PendingFrame` to finish later). Each pass is timed with CUDA events
(:attr:`GpuRenderer.last`).

What stays on the host: the small per-view set-up the CPU path does in numpy too (views and light
cameras, packed lights and material, the triangles cut at the near plane and projected, cached per
view), uploaded as a few small arrays.

numba-cuda is optional (``pip install 'hairtool[cuda]'``): :func:`cuda_status` says whether it and a
GPU are usable (without importing anything that needs them when they are not), :func:`choose_device`
turns ``--device auto|cpu|cuda`` into the device that runs and why.
"""

from __future__ import annotations

import importlib.util
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from hairtool.kernels import shadow as _shadow
from hairtool.preview.plan import Plan, plan_render
from hairtool.preview.scene import PreviewScene, PreviewSettings

#: ``--device`` choices.
DEVICES = ("auto", "cpu", "cuda")

#: Arrays up to this many elements are compared with what was last uploaded before copying.
SMALL_UPLOAD = 1 << 16

#: Threads per block of the 1-D launches, and the resolve's block (pixels).
THREADS = 256
RESOLVE_BLOCK = (16, 8)


def _simulated() -> bool:
    """Whether ``numba.cuda`` is (or will be) numba's CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``)."""
    from numba.core import config

    return bool(config.ENABLE_CUDASIM)


_status: tuple[bool, str] | None = None


def cuda_status() -> tuple[bool, str]:
    """(usable, why): whether the CUDA preview can run here, and a line saying why (or on what).

    Usable under numba's simulator (``NUMBA_ENABLE_CUDASIM=1``: Python, for tests; ``--device cuda``
    only, never ``auto``), or where numba-cuda is installed and finds a GPU. Nothing is imported that
    needs numba-cuda where it is not installed.
    """
    global _status
    if _status is not None:
        return _status
    if _simulated():
        _status = (True, "numba's CUDA simulator (NUMBA_ENABLE_CUDASIM=1)")
        return _status
    if importlib.util.find_spec("numba_cuda") is None:
        _status = (False, "numba-cuda is not installed (pip install 'hairtool[cuda]')")
        return _status
    try:
        from hairtool.kernels.cuda_shared import import_cuda

        cuda = import_cuda()
        if not cuda.is_available():
            _status = (False, "numba-cuda finds no usable CUDA GPU or driver")
            return _status
        dev = cuda.get_current_device()
        name = dev.name.decode() if isinstance(dev.name, bytes) else str(dev.name)
        major, minor = dev.compute_capability
        _status = (True, f"{name} (compute capability {major}.{minor})")
    except Exception as exc:
        _status = (False, f"numba-cuda could not use a GPU: {type(exc).__name__}: {exc}")
    return _status


def choose_device(requested: str) -> tuple[str, str]:
    """('cpu' or 'cuda', why) for ``--device requested``.

    ``cuda`` where CUDA is not usable is a :class:`~hairtool.errors.UsageError` (exit 2) saying why;
    ``auto`` takes a real GPU only (never the simulator) and otherwise falls back to the CPU, saying why.
    """
    from hairtool.errors import UsageError

    requested = (requested or "auto").lower()
    if requested not in DEVICES:
        raise UsageError(f"--device {requested}: must be one of {', '.join(DEVICES)}")
    if requested == "cpu":
        return "cpu", "asked for"
    ok, why = cuda_status()
    if requested == "cuda":
        if not ok:
            raise UsageError(f"--device cuda: {why}")
        return "cuda", why
    if ok and not _simulated():
        return "cuda", f"auto: {why}"
    if ok:
        why = "numba's CUDA simulator is not a GPU"
    return "cpu", f"auto: CUDA not usable ({why}); the CPU renderer ran"


class GpuUnsupported(Exception):
    """A scene the GPU renderer does not take (the CPU renders it); the message says why."""


@dataclass
class _Record:
    name: str
    start: object
    end: object
    host: float


@dataclass
class GpuTimings:
    """What the last render measured: per pass GPU milliseconds (CUDA events) and host seconds."""

    passes: list[tuple[str, float]] = field(default_factory=list)  # (name, GPU ms), the plan's passes
    detail: list[tuple[str, float]] = field(default_factory=list)  # (name, GPU ms), sub-steps
    host: dict = field(default_factory=dict)  # name -> host seconds (launches and set-up)
    gpu_ms: float = 0.0  # first to last event of the passes
    wall: float = 0.0  # host seconds of the whole render, readback included

    def to_json(self) -> dict:
        return {
            "gpu_ms": round(self.gpu_ms, 4),
            "wall_s": round(self.wall, 6),
            "passes_ms": {n: round(ms, 4) for n, ms in self.passes},
            "detail_ms": {n: round(ms, 4) for n, ms in self.detail},
            "host_ms": {n: round(1000.0 * v, 4) for n, v in self.host.items()},
        }


def _stream(cuda):
    """The stream every kernel runs on (the default stream; the simulator has no default_stream:
    a stream object of its own, every call synchronous)."""
    default = getattr(cuda, "default_stream", None)
    return default() if default is not None else cuda.stream()


class PendingFrame:
    """A GPU render whose passes and read-back are queued (``GpuRenderer.render(wait=False)``):
    :meth:`result` waits for them (once) and returns the
    :class:`~hairtool.preview.render.Framebuffer`. The renderer calls it itself before its next
    read-back (which refills the same page-locked buffers): the copy out then overlaps the next
    render's passes. :attr:`timings` is the render's :class:`GpuTimings` (host ``finish_previous``:
    the time it spent finishing the render before it)."""

    def __init__(self, finish, timings: GpuTimings) -> None:
        self._finish = finish
        self._fb = None
        self.timings = timings  # (complete once result() has run)

    @property
    def ready(self) -> bool:
        """Whether :meth:`result` has run."""
        return self._fb is not None

    def result(self):
        if self._fb is None:
            self._fb = self._finish()
            self._finish = None
        return self._fb


class GpuRenderer:
    """Renders :class:`~hairtool.preview.scene.PreviewScene` s on the GPU, keeping its buffers.

    ``render(scene, settings, plan)`` returns the same :class:`~hairtool.preview.render.Framebuffer`
    as the CPU's :func:`~hairtool.preview.render.render`; :attr:`last` holds its timings.
    """

    def __init__(self) -> None:
        from hairtool.kernels import cuda_raster

        self.k = cuda_raster
        self.cuda = cuda_raster.cuda
        self.simulated = _simulated()
        self._buffers: dict[str, tuple] = {}
        self._hair_of = None
        self._hair: dict = {}
        self._hair_static = None
        self._consts: dict[str, object] = {}
        self._tri_cache: dict = {}
        self._mesh_dev = None  # (mesh, its corner arrays on the device)
        self._lut: dict = {}
        self._pinned: dict[str, tuple] = {}
        self._events: tuple[list, list] = ([], [])  # two sets, renders alternate (see _event)
        self._event_set = 0
        self._event_next = 0
        self._pending: PendingFrame | None = None
        self._png_table_d = None
        self.stream = _stream(self.cuda)
        self.last = GpuTimings()
        self.threads = 32 if self.simulated else THREADS

    # ------------------------------------------------------------------------------------ memory
    @staticmethod
    def _kept(kept: dict, make, name: str, shape, dtype):
        """The array ``kept[name]``, made by ``make(shape, dtype=...)`` where it is missing or its
        shape or dtype changed."""
        shape = tuple(int(s) for s in shape)
        dtype = np.dtype(dtype)
        got = kept.get(name)
        if got is not None and got[0] == shape and got[1] == dtype:
            return got[2]
        arr = make(shape, dtype=dtype)
        kept[name] = (shape, dtype, arr)
        return arr

    def buffer(self, name: str, shape, dtype):
        """A device array kept under ``name`` (reallocated only when its shape or dtype changes)."""
        return self._kept(self._buffers, self.cuda.device_array, name, shape, dtype)

    def pinned(self, name: str, shape, dtype) -> np.ndarray:
        """A page-locked host array kept under ``name`` (reallocated only when its shape or dtype
        changes): what the read-back copies into, asynchronously, on :attr:`stream`."""
        return self._kept(self._pinned, self.cuda.pinned_array, name, shape, dtype)

    def upload(self, name: str, host: np.ndarray, *, compare: bool = False):
        """``host`` copied into the kept device array ``name``; an empty array becomes one zero
        element of its rank (kernels never take empty arrays). Small arrays (and any with
        ``compare``: a mesh, which an animated stage reads again at every frame) equal to what was
        last uploaded under the name are not copied again (a turntable's or a benchmark's frames then
        upload nothing but what changed)."""
        host = np.ascontiguousarray(host)
        if host.size == 0:
            host = np.zeros((1,) * max(host.ndim, 1), host.dtype)
        dev = self.buffer(name, host.shape, host.dtype)
        small = compare or host.size <= SMALL_UPLOAD
        last = self._consts.get(name)
        if small and last is not None and last[0] is dev and np.array_equal(last[1], host):
            return dev
        dev.copy_to_device(host)
        if small:
            self._consts[name] = (dev, host.copy())
        return dev

    def _fill(self, arr, value) -> None:
        flat = arr.ravel()
        size = flat.shape[0]
        if size == 0:
            return
        blocks = -(-size // self.threads)
        dtype = np.dtype(arr.dtype)
        kernel = {
            np.dtype(np.float32): self.k.fill_f32_kernel,
            np.dtype(np.int32): self.k.fill_i32_kernel,
            np.dtype(np.int64): self.k.fill_i64_kernel,
            np.dtype(np.uint64): self.k.fill_u64_kernel,
        }[dtype]
        kernel[blocks, self.threads](flat, dtype.type(value))

    def _launch(self, kernel, count: int, *args) -> None:
        if count <= 0:
            return
        kernel[-(-int(count) // self.threads), self.threads](*args)

    def _launch_per_triangle(self, kernel, count: int, *args) -> None:
        """One block per triangle (the triangle kernels stride their threads over its samples)."""
        if count <= 0:
            return
        kernel[int(count), 8 if self.simulated else self.k.TRI_THREADS](*args)

    def hair_arrays(self, hair) -> dict:
        """The hair's arrays on the device (uploaded once per HairPrims object). Points, tangents
        and widths that are device arrays already (an animation's frames made on the GPU,
        :mod:`hairtool.preview.gpu_frames`) are used where they are; the strand and segment arrays
        are uploaded once per set of those array objects (the frames of one animation share them)."""
        if self._hair_of is hair:
            return self._hair
        from hairtool.preview.render import segment_runs

        def up(name, values, dtype):
            if hasattr(values, "copy_to_host"):  # a device array (numba's, or the simulator's)
                return values
            return self.upload("hair." + name, np.asarray(values, dtype=dtype))

        key = (
            hair.offsets,
            hair.colors,
            hair.opacity,
            hair.strand_ids,
            hair.segment_start,
            hair.segment_curve,
            hair.segment_last,
        )
        static = self._hair_static
        if static is None or not all(a is b for a, b in zip(key, static[0], strict=True)):
            runs = segment_runs(hair)
            arrays = {
                "offsets": up("offsets", hair.offsets, np.int64),
                "colors": up("colors", hair.colors.reshape(-1, 3), np.float32),
                "opacity": up("opacity", hair.opacity.reshape(-1), np.float32),
                "strand_ids": up("strand_ids", hair.strand_ids, np.int64),
                "seg_start": up("seg_start", hair.segment_start, np.int64),
                "seg_curve": up("seg_curve", hair.segment_curve, np.int32),
                "seg_last": up("seg_last", hair.segment_last, np.uint8),
                "runs": up("runs", runs, np.int64),
                "num_runs": int(len(runs)) if hair.num_segments else 0,
            }
            static = self._hair_static = (key, arrays)  # (the arrays kept: compared by identity)
        self._hair = {
            "points": up("points", hair.points, np.float32),
            "tangents": up("tangents", hair.tangents, np.float32),
            "widths": up("widths", hair.widths, np.float32),
            **static[1],
        }
        self._hair_of = hair
        return self._hair

    def _triangles(self, mesh, view, tag: str):
        """(count, tri_screen, corners, normals, colors) on the device of ``mesh`` cut and projected
        for ``view`` (:func:`~hairtool.preview.render.clip_triangles`), cached per view. A view that
        cuts no triangle uses the mesh's own corner arrays, uploaded once per mesh for every view
        (the camera's and the lights'): only its projection goes up."""
        from hairtool.preview.render import clip_triangles, mesh_attributes

        key = (view.width, view.height, view.clip.tobytes(), view.params.tobytes())
        got = self._tri_cache.get(tag)
        if got is not None and got[0] == key and got[1] is mesh:
            return got[2]
        tri_screen, corners, normals, colors = clip_triangles(mesh, view)
        if corners is mesh_attributes(mesh)[0]:  # nothing cut: the mesh's arrays
            if self._mesh_dev is None or self._mesh_dev[0] is not mesh:
                names = ("corners", "normals", "colors")
                attrs = (corners, normals, colors)
                self._mesh_dev = (
                    mesh,
                    tuple(self.upload(f"mesh.{n}", a, compare=True) for n, a in zip(names, attrs)),
                )
            attrs_d = self._mesh_dev[1]
        else:
            attrs_d = (
                self.upload(tag + ".corners", corners),
                self.upload(tag + ".normals", normals),
                self.upload(tag + ".colors", colors),
            )
        out = (len(tri_screen), self.upload(tag + ".screen", tri_screen), *attrs_d)
        self._tri_cache[tag] = (key, mesh, out)
        return out

    # ------------------------------------------------------------------------------------ timing
    def _event(self):
        """A CUDA event recorded on :attr:`stream` now. Events are kept and reused: two sets, the
        renders alternating between them (a render's events are read by its :meth:`PendingFrame.result`,
        which runs at the latest when the next render reads back, before the one after reuses the set)."""
        events = self._events[self._event_set]
        if self._event_next == len(events):
            events.append(self.cuda.event())
        ev = events[self._event_next]
        self._event_next += 1
        ev.record(self.stream)
        return ev

    def _ms(self, a, b) -> float:
        if self.simulated:
            return 0.0
        return float(self.cuda.event_elapsed_time(a, b))

    # ------------------------------------------------------------------------------------ render
    def render(
        self,
        scene: PreviewScene,
        settings: PreviewSettings | None = None,
        plan: Plan | None = None,
        *,
        keep_shadow_maps: bool = False,
        png: bool = False,
        wait: bool = True,
    ):
        """Render ``scene`` with the passes of ``plan`` (default: :func:`plan_render`) on the GPU.

        Returns a :class:`~hairtool.preview.render.Framebuffer` whose ``timings`` are each pass's GPU
        time (CUDA events) in seconds. ``keep_shadow_maps``: also copy the shadow maps back (tests).
        ``png``: the image comes back as the PNG's 8-bit codes only (``Framebuffer.png``, made on the
        GPU: a quarter of the float32 RGBA's bytes; ``rgba`` and ``depth`` are None, the AOVs asked
        for still come back). ``wait=False``: return a :class:`PendingFrame` as soon as the passes and
        the read-back are queued; its ``result()`` waits (the caller works on the next frame
        meanwhile). Raises :class:`GpuUnsupported` for a scene it does not take (more than
        ``MAX_LIGHTS`` lights).

        The host set-up (views, light cameras and PCF parameters, triangles cut at the near plane) is
        done and uploaded first, so the passes' kernels are launched back to back; the read-back is
        copied asynchronously into page-locked buffers kept per size, and only ``result()`` waits.
        """
        from hairtool.preview import render as R

        wall0 = time.perf_counter()
        k = self.k
        self._event_set ^= 1
        self._event_next = 0
        settings = (settings or PreviewSettings()).validated()
        plan = plan or plan_render(scene, settings)
        width, height = (int(v) for v in scene.resolution)
        n = plan.samples
        ws, hs = width * n, height * n
        hair = scene.hair
        lights = list(scene.lights)
        if len(lights) > k.MAX_LIGHTS:
            raise GpuUnsupported(f"{len(lights)} lights: the GPU renderer shades at most {k.MAX_LIGHTS}")
        lo, hi = scene.bounds()
        counts = {
            "strands": hair.num_strands,
            "vertices": hair.num_vertices,
            "segments": hair.num_segments,
            "triangles": scene.mesh.num_triangles,
            "lights": len(lights),
        }
        timings = GpuTimings()

        # ---- host set-up, as render() does it, uploaded before any pass runs
        t = time.perf_counter()
        unit_taps = _shadow.pcf_taps(settings.shadow_taps)
        slots = {light: slot for slot, light in enumerate(plan.shadow_lights)}
        num_slots = max(len(plan.shadow_lights), 1)
        light_clip = np.zeros((num_slots, 4, 4))
        light_depth_row = np.zeros((num_slots, 4))
        light_params = np.zeros((num_slots, _shadow.PARAM_FIELDS))
        taps = np.zeros((num_slots, len(unit_taps), 2))
        lights_packed = R.pack_lights(lights, slots, settings.exposure)
        if not len(lights):  # one dark light of no shadow slot: the kernels' arrays are never empty
            lights_packed = np.zeros((1, lights_packed.shape[1]))
            lights_packed[0, k.L_SLOT] = -1.0
        main_view = R.make_view(scene.camera, ws, hs)
        res = settings.shadow_resolution if plan.shadow_lights else 1
        light_views = {}
        for i in plan.shadow_lights:
            slot = slots[i]
            lview = R.make_view(R.light_camera(lights[i], lo, hi), res, res)
            light_clip[slot], light_depth_row[slot] = lview.clip, lview.depth_row
            radius = R.pcf_radius(lights[i], lview, settings, lo, hi)
            light_params[slot] = R.shadow_params(lview, settings, plan.absorption, radius)
            taps[slot] = unit_taps * light_params[slot, _shadow.P_RADIUS]
            light_views[i] = (
                bool(lview.persp),
                self.upload(f"light{slot}.clip", lview.clip),
                self.upload(f"light{slot}.depth_row", lview.depth_row),
                self.upload(f"light{slot}.params", lview.params),
                self._triangles(scene.mesh, lview, f"light{slot}.tris"),
            )
        shadow_consts = (
            self.upload("shadow.clip", light_clip),
            self.upload("shadow.depth_row", light_depth_row),
            self.upload("shadow.params", light_params),
            self.upload("shadow.taps", taps),
        )
        view_d = (
            self.upload("view.clip", main_view.clip),
            self.upload("view.depth_row", main_view.depth_row),
            self.upload("view.params", main_view.params),
        )
        eye_d = self.upload("view.eye", np.asarray(main_view.eye(), np.float64))
        lights_d = self.upload("lights", lights_packed)
        material_d = self.upload("material", R.pack_material(settings))
        tris = self._triangles(scene.mesh, main_view, "tris") if plan.has("bin") else self._no_triangles()
        lut_d = self._lut.get((n, max(ws, hs)))
        if lut_d is None:  # sample -> (pixel, sample in the pixel), per image size
            lut = np.arange(max(ws, hs), dtype=np.int64)
            lut_d = self._lut[n, max(ws, hs)] = (
                self.upload(f"lut{n}.div", lut // n),
                self.upload(f"lut{n}.mod", lut % n),
            )
        if png:  # (uploaded here: an upload once the passes run would wait for them)
            png_d = (
                self.upload("png.background", np.asarray(settings.background, np.float32).reshape(3)),
                self._png_table(),
            )
            self.buffer("out.png", (height, width, 3), np.uint8)
        timings.host["setup"] = time.perf_counter() - t
        t = time.perf_counter()
        hd = self.hair_arrays(hair) if hair.num_vertices else self._empty_hair()
        timings.host["upload_hair"] = time.perf_counter() - t

        # ---- buffers (kept between renders of one size)
        num_runs = hd["num_runs"]
        nverts = max(hair.num_vertices, 1)
        bufs = {
            "screen": self.buffer("screen", (nverts, 4), np.float32),
            "light_screen": self.buffer("light_screen", (nverts, 4), np.float32),
            "bias": self.buffer("bias", (max(hair.num_strands, 1),), np.float32),
            "vertex_vis": self.buffer(
                "vertex_vis", (nverts if plan.shadow_eval == "vertex" else 1, num_slots), np.float32
            ),
            "vertex_rgb": self.buffer("vertex_rgb0", (1, 3), np.float32),
            "smap_bits": self.buffer("smaps", (num_slots, res, res), np.int32),
            "counters": self.buffer("bin.counters", (2,), np.int64),
            "visible": self.buffer("bin.visible", (max(num_runs, 1),), np.int32),
            "box": self.buffer("bin.box", (max(num_runs, 1), 4), np.int32),
        }
        smap_bits = bufs["smap_bits"]
        smaps = smap_bits.view(np.float32)
        self._fill(bufs["bias"], 0.0)
        self._fill(bufs["vertex_vis"], 1.0)
        self._fill(bufs["counters"], 0)
        if not plan.shadow_lights:
            self._fill(smap_bits, _INF_BITS)
        records: list[_Record] = []
        detail: list[tuple[str, object, object]] = []
        run_segments = R.RUN_SEGMENTS
        # bin_runs_kernel folds a run's segments, consecutive threads of one block
        assert self.threads % run_segments == 0 and self.threads <= k.BIN_BLOCK
        color_per_vertex = hair.colors.shape[0] != hair.num_strands
        opacity_per_vertex = hair.opacity.shape[0] != hair.num_strands

        # ---- the passes, launched back to back (CUDA events between them)
        for p in plan.passes:
            name = p.name
            host0 = time.perf_counter()
            start = self._event()
            if name == "project_hair":
                self._launch(
                    k.project_kernel, hair.num_vertices, hd["points"], hd["widths"], *view_d, bufs["screen"]
                )
            elif name == "strand_jitter":
                amount = math.radians(settings.jitter_strand)
                self._launch(
                    k.strand_bias_kernel,
                    hair.num_strands,
                    hd["strand_ids"],
                    settings.seed,
                    amount,
                    bufs["bias"],
                )
            elif name.startswith("shadow_map:"):
                i = int(name.split(":")[1])
                slot = slots[i]
                persp, lclip, lrow, lparams, (lcount, ltri, *_) = light_views[i]
                self._fill(smap_bits[slot], _INF_BITS)
                self._launch_per_triangle(k.shadow_triangles_kernel, lcount, ltri, persp, smap_bits, slot)
                if hair.num_segments:
                    lscreen = bufs["light_screen"]
                    self._launch(
                        k.project_kernel,
                        hair.num_vertices,
                        hd["points"],
                        hd["widths"],
                        lclip,
                        lrow,
                        lparams,
                        lscreen,
                    )
                    self._launch(
                        k.shadow_hair_kernel,
                        num_runs * run_segments,
                        hd["runs"],
                        run_segments,
                        lscreen,
                        hd["points"],
                        hd["widths"],
                        lclip,
                        lrow,
                        lparams,
                        smap_bits,
                        slot,
                    )
            elif name.startswith("shadow_vertices:"):
                slot = slots[int(name.split(":")[1])]
                self._launch(
                    k.vertex_visibility_kernel,
                    hair.num_vertices,
                    hd["points"],
                    smaps,
                    *shadow_consts,
                    slot,
                    bufs["vertex_vis"],
                )
            elif name == "vertex_shading":
                vis = bufs["vertex_vis"]
                if plan.shadow_eval != "vertex":  # the tail's colours still take per-vertex shadows
                    vis = self.buffer("vertex_vis_tail", (hair.num_vertices, num_slots), np.float32)
                    self._fill(vis, 1.0)
                    for slot in range(len(plan.shadow_lights)):
                        self._launch(
                            k.vertex_visibility_kernel,
                            hair.num_vertices,
                            hd["points"],
                            smaps,
                            *shadow_consts,
                            slot,
                            vis,
                        )
                bufs["vertex_rgb"] = self.buffer("vertex_rgb", (hair.num_vertices, 3), np.float32)
                self._launch(
                    k.vertex_colors_kernel,
                    hair.num_strands,
                    hd["points"],
                    hd["tangents"],
                    hd["offsets"],
                    hd["colors"],
                    color_per_vertex,
                    vis,
                    bufs["bias"],
                    eye_d,
                    bool(main_view.persp),
                    lights_d,
                    material_d,
                    bufs["vertex_rgb"],
                )
            elif name == "bin":
                ts = settings.tile_size * n
                self._launch(
                    k.bin_runs_kernel,
                    num_runs * run_segments,
                    hd["runs"],
                    run_segments,
                    bufs["screen"],
                    hd["points"],
                    hd["widths"],
                    *view_d,
                    ts,
                    -(-ws // ts),
                    -(-hs // ts),
                    bufs["box"],
                    bufs["counters"],
                    bufs["visible"],
                )
            elif name == "raster":
                self._raster(
                    plan,
                    settings,
                    width,
                    height,
                    hair,
                    hd,
                    main_view,
                    view_d,
                    bufs,
                    tris,
                    lut_d,
                    color_per_vertex,
                    opacity_per_vertex,
                    eye_d,
                    lights_d,
                    material_d,
                    smaps,
                    shadow_consts,
                    detail,
                )
            elif name in ("aov_depth", "aov_shadow"):
                pass  # read back with the image below
            else:  # a pass the plan knows and this function does not: a programming error
                raise AssertionError(f"unknown pass {name!r}")
            end = self._event()
            records.append(_Record(name, start, end, time.perf_counter() - host0))

        # ---- read back the image (the PNG's codes, or float RGBA and depth) and what was asked for,
        # queued on the stream into page-locked buffers; PendingFrame.result() waits and copies out
        t = time.perf_counter()
        if self._pending is not None:  # the last render's page-locked buffers are refilled below
            self._pending.result()
            timings.host["finish_previous"] = time.perf_counter() - t
        out = self._out
        copies = {}
        if png:
            codes = self.buffer("out.png", (height, width, 3), np.uint8)
            bx, by = RESOLVE_BLOCK if not self.simulated else (8, 4)
            k.png_kernel[(-(-width // bx), -(-height // by)), (bx, by)](out["rgba"], *png_d, codes)
            copies["png"] = codes
        else:
            copies["rgba"] = out["rgba"]
        if not png or "depth" in plan.aovs:
            copies["depth"] = out["depth"]
        if "shadow" in plan.aovs and plan.shadow_lights:
            copies["shadow"] = out["shadow"]
        if keep_shadow_maps:
            copies["smaps"] = smaps
        if plan.has("bin"):
            copies["counters"] = bufs["counters"]
        encoded = self._event()
        for name, dev in copies.items():
            dev.copy_to_host(self.pinned("read." + name, dev.shape, dev.dtype), stream=self.stream)
        done = self._event()
        if png:
            detail.append(("png", records[-1].end, encoded))
        detail.append(("readback", encoded, done))
        timings.host["readback_queue"] = time.perf_counter() - t
        host_s = time.perf_counter() - wall0

        def finish():
            t = time.perf_counter()
            done.synchronize()
            t_wait = time.perf_counter()
            # copied out: the page-locked buffers are the next render's
            got = {name: np.array(self._pinned["read." + name][2]) for name in copies}
            aovs = {}
            depth = got.get("depth")
            if "depth" in plan.aovs:
                aovs["depth"] = depth.copy()
            if "shadow" in plan.aovs:
                aovs["shadow"] = got["shadow"] if plan.shadow_lights else np.ones((height, width), np.float32)
            maps = {i: got["smaps"][slots[i]] for i in plan.shadow_lights} if keep_shadow_maps else {}
            if "counters" in got:
                counts["visible_runs"] = int(got["counters"][0])
                counts["tile_run_entries"] = int(got["counters"][1])
            timings.host["wait"] = t_wait - t
            timings.host["readback"] = time.perf_counter() - t_wait
            for r in records:
                timings.passes.append((r.name, self._ms(r.start, r.end)))
                timings.host[r.name] = r.host
            timings.detail = [(name, self._ms(a, b)) for name, a, b in detail]
            timings.gpu_ms = self._ms(records[0].start, records[-1].end)
            timings.wall = host_s + (time.perf_counter() - t)
            self.last = timings
            if self._pending is pending:
                self._pending = None
            return R.Framebuffer(
                rgba=got.get("rgba"),
                depth=depth,
                plan=plan,
                timings=[(name, ms / 1000.0) for name, ms in timings.passes],
                counts=counts,
                camera=main_view.camera,
                shadow_maps=maps,
                aovs=aovs,
                png=got.get("png"),
            )

        pending = self._pending = PendingFrame(finish, timings)
        return pending.result() if wait else pending

    def _png_table(self):
        """:func:`hairtool.image.png_thresholds` (sRGB) on the device, uploaded once."""
        from hairtool.image import png_thresholds

        if self._png_table_d is None:
            self._png_table_d = self.cuda.to_device(png_thresholds(True))
        return self._png_table_d

    # ------------------------------------------------------------------------------------ helpers
    def _empty_hair(self) -> dict:
        z = np.zeros((1, 3), np.float32)
        return {
            "points": self.upload("hair0.points", z),
            "tangents": self.upload("hair0.tangents", z),
            "widths": self.upload("hair0.widths", np.zeros(1, np.float32)),
            "offsets": self.upload("hair0.offsets", np.zeros(1, np.int64)),
            "colors": self.upload("hair0.colors", z),
            "opacity": self.upload("hair0.opacity", np.ones(1, np.float32)),
            "strand_ids": self.upload("hair0.strand_ids", np.zeros(1, np.int64)),
            "seg_start": self.upload("hair0.seg_start", np.zeros(1, np.int64)),
            "seg_curve": self.upload("hair0.seg_curve", np.zeros(1, np.int32)),
            "seg_last": self.upload("hair0.seg_last", np.zeros(1, np.uint8)),
            "runs": self.upload("hair0.runs", np.zeros((1, 3), np.int64)),
            "num_runs": 0,
        }

    def _no_triangles(self):
        f32 = self.upload("tris0.f32", np.zeros((1, 3, 3), np.float32))
        return (0, self.upload("tris0.screen", np.zeros((1, 3, 3))), f32, f32, f32)

    def _raster(
        self,
        plan,
        settings,
        width,
        height,
        hair,
        hd,
        view,
        view_d,
        bufs,
        tris,
        lut_d,
        color_per_vertex,
        opacity_per_vertex,
        eye_d,
        lights_d,
        material_d,
        smaps,
        shadow_consts,
        detail,
    ) -> None:
        """The raster pass: visibility (meshes, then hair) and the resolve."""
        from hairtool.preview import render as R

        k = self.k
        n = plan.samples
        ws, hs = width * n, height * n
        kbuffer = plan.blending == "kbuffer"
        analytic = plan.blending == "analytic"
        kcap = settings.kbuffer_size if kbuffer else 1
        ntri, tri_screen, tri_corners, tri_normals, tri_colors = tris
        id_base = ntri  # triangles are ids 0..ntri-1, hair segment k is ntri + k
        n2 = float(n * n)
        rot_scale = n2 / 9007199254740992.0  # 53-bit hash -> [0, n2)
        # the light of shadow slot 0 (the shadow AOV's), -1 if none or not asked for
        k0 = plan.shadow_lights[0] if ("shadow" in plan.aovs and plan.shadow_lights) else -1
        out_rgba = self.buffer("out.rgba", (height, width, 4), np.float32)
        out_depth = self.buffer("out.depth", (height, width), np.float32)
        out_shadow = self.buffer("out.shadow", (height, width) if k0 >= 0 else (1, 1), np.float32)
        self._out = {"rgba": out_rgba, "depth": out_depth, "shadow": out_shadow}
        persp = bool(view.persp)
        a = self._event()
        vbuf = self.buffer("raster.vbuf", (hs, ws), np.uint64)  # the k-buffer's mesh buffer too
        self._fill(vbuf, EMPTY)
        if kbuffer:
            kbuf = self.buffer("raster.kbuf", (hs, ws, kcap), np.uint64)
            frag_a = self.buffer("raster.frag_a", (hs, ws, kcap), np.float32)
            frag_u = self.buffer("raster.frag_u", (hs, ws, kcap), np.float32)
            tail = self.buffer("raster.tail", (hs, ws, 5), np.int64)
            self._fill(kbuf, EMPTY)
            self._fill(tail, 0)
        elif analytic:  # the kept and the nearest key per sample, and -log(transmittance)
            kbuf = self.buffer("raster.kbuf2", (hs, ws, 2), np.uint64)
            frag_a = frag_u = self.buffer("raster.frag0", (1, 1, 1), np.float32)
            tail = self.buffer("raster.tail1", (hs, ws, 1), np.int64)
            self._fill(kbuf, EMPTY)
            self._fill(tail, 0)
        else:
            kbuf = self.buffer("raster.kbuf0", (1, 1, 1), np.uint64)
            frag_a = frag_u = self.buffer("raster.frag0", (1, 1, 1), np.float32)
            tail = self.buffer("raster.tail0", (1, 1, 5), np.int64)
        b = self._event()
        detail.append(("raster.clear", a, b))
        # meshes: the nearest triangle per sample
        self._launch_per_triangle(k.triangles_kernel, ntri, tri_screen, persp, 0, vbuf)
        c = self._event()
        detail.append(("raster.meshes", b, c))
        # hair: alpha to coverage, or the k-buffer's keys then its attributes and tail
        prev = c
        for phase in (1, 2) if kbuffer else (3,) if analytic else (0,):
            if hair.num_segments and hd["num_runs"]:
                # the load-balanced kernel unless cuda_raster.HAIR_KERNEL says "segment" (same image)
                k.hair_launch(hd["num_runs"] * R.RUN_SEGMENTS, self.threads)(
                    phase,
                    bufs["counters"],
                    bufs["visible"],
                    R.RUN_SEGMENTS,
                    hd["runs"],
                    hd["seg_curve"],
                    hd["seg_last"],
                    bufs["screen"],
                    hd["points"],
                    hd["widths"],
                    hd["opacity"],
                    opacity_per_vertex,
                    hd["strand_ids"],
                    settings.seed,
                    *view_d,
                    width,
                    n,
                    n2,
                    rot_scale,
                    *lut_d,
                    id_base,
                    vbuf,
                    vbuf,
                    kbuf,
                    frag_a,
                    frag_u,
                    tail,
                    bufs["vertex_rgb"],
                )
            ev = self._event()
            names = ("raster.hair", "raster.hair_keys", "raster.hair_tail", "raster.hair")
            detail.append((names[phase], prev, ev))
            prev = ev
        # resolve: one thread per pixel
        bx, by = RESOLVE_BLOCK if not self.simulated else (8, 4)
        grid = (-(-width // bx), -(-height // by))
        noise = math.radians(settings.jitter_pixel) if plan.pixel_noise else 0.0
        k.resolve_kernel[grid, (bx, by)](
            1 if kbuffer else 2 if analytic else 0,
            n,
            id_base,
            vbuf,
            vbuf,
            kbuf,
            frag_a,
            frag_u,
            tail,
            hd["seg_start"],
            hd["seg_curve"],
            bufs["screen"],
            hd["points"],
            hd["widths"],
            hd["tangents"],
            hd["colors"],
            color_per_vertex,
            hd["strand_ids"],
            *view_d,
            tri_screen,
            tri_corners,
            tri_normals,
            tri_colors,
            bufs["vertex_vis"],
            plan.shadow_eval == "pixel",
            bufs["bias"],
            noise,
            settings.seed,
            eye_d,
            lights_d,
            material_d,
            smaps,
            *shadow_consts,
            k0,
            out_rgba,
            out_depth,
            out_shadow,
        )
        detail.append(("raster.resolve", prev, self._event()))


#: Key of an empty sample; the float32 bits of +inf.
EMPTY = np.uint64(0xFFFFFFFFFFFFFFFF)
_INF_BITS = int(np.array(np.inf, np.float32).view(np.int32))

_default: GpuRenderer | None = None


def default_renderer() -> GpuRenderer:
    """The process's renderer (its buffers kept between renders of one size)."""
    global _default
    if _default is None:
        _default = GpuRenderer()
    return _default


def render_gpu(scene: PreviewScene, settings: PreviewSettings | None = None, plan: Plan | None = None, **kw):
    """:func:`hairtool.preview.render.render` on the GPU, with the process's :func:`default_renderer`
    (``kw``: :meth:`GpuRenderer.render`'s ``png``, ``wait``)."""
    return default_renderer().render(scene, settings, plan, **kw)


def render_on(
    device: str,
    scene: PreviewScene,
    settings: PreviewSettings,
    plan: Plan,
    *,
    png: bool = False,
    wait: bool = True,
):
    """(framebuffer, device that ran, note or None): ``scene`` rendered on ``device`` ("cpu" or
    "cuda", from :func:`choose_device`); a scene the GPU renderer does not take is rendered on the CPU
    with a ``warning:`` note saying why. On the GPU ``png`` and ``wait`` are
    :meth:`GpuRenderer.render`'s (the framebuffer may then be a :class:`PendingFrame`, and hold the
    PNG's codes instead of float RGBA); the CPU's framebuffer is always finished, float RGBA."""
    from hairtool.preview.render import render

    if device == "cuda":
        try:
            return render_gpu(scene, settings, plan, png=png, wait=wait), "cuda", None
        except GpuUnsupported as exc:
            if hasattr(scene.hair, "to_host"):  # hair made on the device (gpu_frames.DeviceHair)
                scene = replace(scene, hair=scene.hair.to_host())
            return render(scene, settings, plan), "cpu", f"warning: {exc}; rendered on the CPU"
    return render(scene, settings, plan), "cpu", None


def device_report(asked: str, ran: str, why: str) -> dict:
    """The report's ``device``: what was asked, what ran and why; for the GPU its name and the last
    render's GPU times (``gpu_ms`` first to last event, ``passes_ms`` per pass, CUDA events)."""
    out = {"asked": asked, "ran": ran, "why": why}
    if ran == "cuda" and _default is not None:
        out.update(_default.last.to_json())
    return out
