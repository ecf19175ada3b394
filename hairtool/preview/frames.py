"""Animated preview: ``hairtool preview SCENE --frames A-B [--guides POSED.usd] -o out.####.png``.

Every frame is made from the posed guides and the stored bake, with no USD hair written in between:
the guides' points at the frame (from ``--guides POSED.usd``, else the stage's own, e.g. a
``hairtool simulate`` output composed over the bake), the children interpolated in memory by the
bake's :class:`~hairtool.interpolate.Interpolator` (made once, every mode, deviations, widths; the LOD
level chosen per frame by the camera's distance), tessellated with rotation-minimizing frames, shadow
maps and raster. A stage camera, the lights and the meshes are read at every frame (animated ones
move); the automatic camera frames the first frame and stays. A stage without bake data (final hair,
e.g. ``hairtool interpolate --frames``'s output) is read whole at every frame.

Images are written by a pool of background threads while the next frame renders (the encoders run
in OpenImageIO's C++, outside the GIL); the report gives per-stage times per frame. On the GPU a frame's
render is queued and not waited for: the next frame's reading and guide shapes run on the CPU while
it renders, and its image (a PNG's 8-bit codes, made on the GPU) is copied out of the page-locked
read-back buffer while the next frame's passes run.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from hairtool.errors import InputError, UsageError
from hairtool.preview.plan import plan_render
from hairtool.preview.scene import AOV_CHANNELS, PreviewSettings, SettingsLayer

_HASHES = re.compile(r"#+")


def frame_paths(output: str | os.PathLike, frames: Sequence[float]) -> list[Path]:
    """The image of each frame: the run of ``#`` in the file name replaced by the frame number,
    zero-padded to its length (``out.####.png``: ``out.0001.png``; a fractional frame keeps its
    decimals: ``out.0001.5.png``); a name without ``#`` gets ``.####`` before its suffix, except for
    a single frame, which is written to the name as given."""
    out = Path(output)
    name = out.name
    runs = _HASHES.findall(name)
    if len(runs) > 1:
        raise UsageError(f"-o {output}: one run of # for the frame number, not {len(runs)}")
    if not runs:
        if len(frames) == 1:
            return [out]
        name = f"{out.stem}.####{out.suffix}"
    pad = len(_HASHES.search(name).group(0))

    def number(f: float) -> str:
        whole = int(np.floor(f))
        text = f"{whole:0{pad}d}" if whole >= 0 else f"-{-whole:0{pad}d}"
        if f != whole:
            text += repr(float(f) - whole)[1:]  # ".5"
        return text

    return [out.with_name(_HASHES.sub(number(f), name, count=1)) for f in frames]


def _check_in_span(what: str, frames: Sequence[float], span, file: str) -> None:
    if span is None:
        return
    bad = [f for f in frames if not (span[0] <= f <= span[1])]
    if bad:
        raise UsageError(
            f"--frames: frame {bad[0]:g} is outside the time samples of {file} ({what}: frames "
            f"{span[0]:g} to {span[1]:g}); give frames inside them"
        )


def _posed_points(posed: str, baked, frames: Sequence[float], scene_file: str) -> list[np.ndarray]:
    """The guides' points at each frame from POSED.usd, checked against the bake's guides."""
    from hairtool.usd.read import open_stage, read_guide_points
    from hairtool.usd.scene_io import time_sample_range

    try:
        stage = open_stage(posed)
    except InputError:
        raise
    _check_in_span("--guides", frames, time_sample_range(stage), posed)
    try:
        points = read_guide_points(posed, list(baked.guide_paths), list(frames))
    except UsageError as exc:  # the bake's guide prims, not names the user gave: bad input
        raise InputError(
            f"{posed}: does not hold the guide prims the bake {baked.path} in {scene_file} was made "
            "from "
            f"({', '.join(baked.guide_paths)}): {str(exc).split(': ', 2)[-1]}"
        ) from None
    want = baked.rest_guides.points.shape
    if points and points[0].shape != want:
        raise InputError(
            f"{posed}: the guides' vertex counts differ from the baked guides of {baked.path} in "
            f"{scene_file} ({points[0].shape[0]} points vs {want[0]})"
        )
    return points


def _lod_of(baked, guide_points: np.ndarray, eye, levels: dict, settings, choose_lod) -> float:
    """The (continuous) LOD level of a bake posed at ``guide_points`` seen from ``eye``: by the
    distance from the eye to the centre of the guides' box, as ``read_scene`` chooses it."""
    thresholds, num_levels = levels[baked.path]
    pts = guide_points
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0)) if len(pts) else np.zeros(3)
    distance = float(np.linalg.norm(centre - np.asarray(eye, dtype=np.float64)))
    return choose_lod(thresholds, distance, num_levels, settings.lod, settings.lod_blend)


def preview_frames(
    scene_path: str | os.PathLike,
    output: str | os.PathLike,
    frames: Sequence[float],
    *,
    guides: str | os.PathLike | None = None,
    camera: str | None = None,
    hair: str | None = None,
    settings: PreviewSettings | Mapping[str, Any] | None = None,
    layers: Sequence[SettingsLayer] = (),
    device: str = "auto",
    progress: Callable[[int, int], None] | None = None,
    writers: int | None = None,
    framing_frame: float | None = None,
) -> dict:
    """Render ``frames`` (USD time codes) of SCENE to the images of :func:`frame_paths`; returns the
    report (``--json``): the files, per-frame stage times (read, interpolate, tessellate, render and
    its passes, queued write), each bake's LOD level (``lod``) and on the GPU where the time went
    (``gpu``: the render's :class:`~hairtool.preview.gpu.GpuTimings`, the hair's steps in ms), frames
    per second of the render and end to end, the device.

    ``guides``: POSED.usd holding the bake's guide prims in new poses (time samples), as
    ``hairtool interpolate --guides`` takes; without it the stage's own guides at each frame. With
    ``guides`` the hair is the stage's bake (``hair`` may name it; a stage with several needs it).
    Settings as :func:`hairtool.preview.render.preview_image`; ``--turntable`` does not combine with
    frames. ``writers``: threads encoding the images (default: half the CPUs, 2 to 8).
    ``framing_frame``: the frame the automatic camera frames (default the first of ``frames``; a farm
    chunk passes the range's first, so every chunk shares one camera). UsageError (nothing written)
    for a bad output name, frames outside the time samples or a bad setting; InputError for a bad
    stage or posed file."""
    from hairtool.image import write_image
    from hairtool.paths import check_writable
    from hairtool.preview.gpu import choose_device, device_report, render_on
    from hairtool.preview.render import (
        _check_memory,
        _framed,
        _Timer,
        _with_defaults,
        hair_prims,
        interpolated_curves,
        make_interpolator,
    )
    from hairtool.usd.read import open_stage
    from hairtool.usd.scene_io import (
        _bake_levels,
        bake_prim_paths,
        choose_lod,
        posed_facing,
        read_camera,
        read_lights,
        read_meshes,
        read_scene,
        time_sample_range,
    )

    file = os.fspath(scene_path)
    frames = [float(f) for f in frames]
    if not frames:
        raise UsageError("--frames: no frames given")
    if writers is None:
        writers = min(8, max(2, (os.cpu_count() or 2) // 2))
    frame0 = frames[0] if framing_frame is None else float(framing_frame)
    base = settings if isinstance(settings, PreviewSettings) else None
    layers = list(layers)
    if settings is not None and base is None:
        layers.insert(0, SettingsLayer(dict(settings), source="settings"))
    early = PreviewSettings.from_layers(*layers, base=base)
    if early.turntable:
        raise UsageError("--frames and --turntable: a turntable orbits a static groom; give one of them")
    paths = frame_paths(output, frames)
    suffix = paths[0].suffix.lower()
    for path in (paths[0], paths[-1]):
        check_writable(path, "-o", (".png", ".exr"), "a .png or .exr image (one per frame)")
    if early.aovs and suffix != ".exr":
        raise UsageError(
            f"{output}: AOVs ({', '.join(early.aovs)}) are EXR channels; write .exr frames to get them"
        )
    ran, why = choose_device(device)
    posed = os.fspath(guides) if guides is not None else None
    if posed is not None and not hair:
        bakes = bake_prim_paths(file)
        if not bakes:
            raise UsageError(
                f"--guides {posed}: {file} holds no bake data (HairtoolBakeAPI) to apply new guide poses to"
            )
        if len(bakes) > 1:
            raise UsageError(
                f"--guides {posed}: {file} holds {len(bakes)} bakes ({', '.join(bakes)}); "
                "pick one with --hair"
            )
        hair = bakes[0]

    timer = _Timer()
    stage = open_stage(file)
    span = time_sample_range(stage)
    if posed is None:
        _check_in_span("the stage", [*frames, frame0], span, file)
    with timer("read_scene"):
        # static parts read once: settings, bake data, rest guides, the camera's choice
        scene, curves, info = read_scene(
            file, camera=camera, hair=hair, settings=base, time=frames[0], layers=layers
        )
    settings = info["settings"]
    baked = list(info["baked"])
    if posed is not None and not baked:
        raise UsageError(f"--guides {posed}: --hair {hair} in {file} is no bake (HairtoolBakeAPI) to re-pose")
    points = {}
    with timer("read_guides"):
        for b in baked:
            if posed is not None:
                points[b.path] = _posed_points(posed, b, frames, file)
            else:
                from hairtool.usd.read import read_guide_points

                points[b.path] = read_guide_points(file, list(b.guide_paths), frames)
    interpolators = {b.path: make_interpolator(b) for b in baked}
    levels = {b.path: _bake_levels(b.bake) for b in baked}
    stage_camera = info.get("cameras") is None and scene.camera.path
    cam_prim = stage.GetPrimAtPath(scene.camera.path) if stage_camera else None
    animated = span is not None
    # the meshes: with --guides, the posed file's where it holds any (the animated head the guides
    # were posed or simulated on), read at every frame; else the stage's
    mesh_stage, mesh_file = stage, file
    if posed is not None:
        posed_stage = open_stage(posed)
        if read_meshes(posed_stage, posed, settings.mesh_color, frames[0]).num_triangles:
            mesh_stage, mesh_file = posed_stage, posed
            animated = True
    facing = info.get("facing")
    first_mesh = None  # the meshes at the framing frame, where read
    points0 = {k: v[0] for k, v in points.items()}  # the guides at the framing frame
    if frame0 != frames[0]:
        for b in baked:
            if posed is not None:
                points0[b.path] = _posed_points(posed, b, [frame0], file)[0]
            else:
                from hairtool.usd.read import read_guide_points

                points0[b.path] = read_guide_points(file, list(b.guide_paths), [frame0])[0]
    if info.get("cameras") and baked and (posed is not None or animated):
        # the automatic camera frames the side the posed groom faces at the framing frame
        first_mesh = read_meshes(mesh_stage, mesh_file, settings.mesh_color, frame0)
        guides0 = [(b.rest_guides, points0[b.path]) for b in baked]
        facing = posed_facing(guides0, first_mesh, scene.up_axis)
    _check_memory(scene.resolution, settings.samples, info.get("settings_from", {}).get("resolution"))

    # on the GPU, one bake and nothing else: its children interpolated and tessellated there too
    device_hair = None
    if ran == "cuda" and len(baked) == 1 and not curves:
        from hairtool.preview.gpu import default_renderer
        from hairtool.preview.gpu_frames import GpuFrames

        device_hair = GpuFrames(default_renderer())
    pool = ThreadPoolExecutor(max_workers=max(1, int(writers)), thread_name_prefix="hairtool-write")
    pending = []
    per_frame = []
    notes = list(scene.notes)
    first = None
    metadata = {"Software": "hairtool preview"}
    start_all = time.perf_counter()
    render_total = 0.0
    fixed_camera = None
    framing = {}  # bake path -> (level, curves) the automatic camera was framed on
    if info.get("cameras") and baked:
        # the automatic camera frames the framing frame's hair (the range's first: every farm chunk
        # shares it), interpolated at the level the placeholder camera of read_scene chooses; every
        # frame, the first included, then chooses its LOD from the framed camera
        mesh0 = first_mesh
        if mesh0 is None:
            same = mesh_stage is stage and frame0 == frames[0]  # (read_scene read these meshes)
            mesh0 = scene.mesh if same else read_meshes(mesh_stage, mesh_file, settings.mesh_color, frame0)
        curves0 = list(curves)
        for b in baked:
            pts = points0[b.path]
            level = _lod_of(b, pts, scene.camera.position, levels, settings, choose_lod)
            made0 = interpolated_curves(replace(b, guide_points=pts, level=level), interpolators[b.path])
            framing[b.path] = (level, made0)
            curves0.append(made0)
        fixed_camera = _framed(replace(scene, mesh=mesh0), curves0, facing, settings)[0][1]

    def finish(frame) -> None:
        """Frame ``frame`` rendered (its read-back waited for where it was queued): its image queued
        to the writers, its report entry."""
        nonlocal first, render_total
        index, t, path, times, fb, plan, shot, hair_s, chosen = frame
        gpu_t = None
        if hasattr(fb, "result"):  # a PendingFrame: the GPU's read-back, queued (or done meanwhile)
            gpu_t = fb.timings
            fb = fb.result()
            times["render"] += gpu_t.host["wait"] + gpu_t.host["readback"]  # (wherever they ran)
        render_total += times["render"]
        if first is None:
            first = (shot, fb, plan)
        meta = {**metadata, "hairtool:frame": repr(t), "hairtool:camera": shot.camera.path or "automatic"}
        t4 = time.perf_counter()
        if suffix == ".png":
            pixels = fb.png if fb.png is not None else fb.over(settings.background)
            pending.append(pool.submit(write_image, path, pixels, metadata=meta, srgb=True))
        else:
            channels = ["R", "G", "B", "A"] + [AOV_CHANNELS[a] for a in plan.aovs]
            pixels = np.concatenate([fb.rgba, *(fb.aovs[a][:, :, None] for a in plan.aovs)], axis=2)
            pending.append(pool.submit(write_image, path, pixels, metadata=meta, channel_names=channels))
        times["queue_write"] = time.perf_counter() - t4
        entry = {
            "frame": t,
            "output": str(path),
            "seconds": {k: round(v, 6) for k, v in times.items()},
            "passes": {name: round(sec, 6) for name, sec in fb.timings},
            "counts": {k: fb.counts[k] for k in ("strands", "segments") if k in fb.counts},
        }
        if chosen:
            entry["lod"] = dict(chosen)
        if gpu_t is not None:  # where the wall time went on the GPU path (docs/preview.md)
            entry["gpu"] = {"render": gpu_t.to_json()}
            if hair_s is not None:
                entry["gpu"]["hair_ms"] = {k: round(1000.0 * v, 4) for k, v in hair_s.items()}
        per_frame.append(entry)
        if progress is not None:
            progress(index + 1, len(frames))

    queued = None  # the frame whose read-back is in flight (finished once the next one is queued)
    try:
        for index, (t, path) in enumerate(zip(frames, paths, strict=True)):
            times: dict[str, float] = {}
            t0 = time.perf_counter()
            chosen = {}
            if baked:
                shot = scene
                if animated and (index or mesh_stage is not stage):
                    cam = read_camera(cam_prim, file, t) if cam_prim is not None else scene.camera
                    lights, _ = read_lights(stage, t, file)
                    mesh = read_meshes(mesh_stage, mesh_file, settings.mesh_color, t)
                    shot = replace(scene, camera=cam, lights=tuple(lights), mesh=mesh, time=t)
                elif index:
                    shot = replace(scene, time=t)
                times["read"] = time.perf_counter() - t0
                t1 = time.perf_counter()
                frame_curves = list(curves)
                eye = shot.camera.position if fixed_camera is None else fixed_camera.position
                for b in baked:
                    pts = points[b.path][index]
                    chosen[b.path] = _lod_of(b, pts, eye, levels, settings, choose_lod)
                    if device_hair is None:  # the CPU's curves (the framing's where they are these)
                        framed = framing.get(b.path)
                        if index == 0 and frame0 == frames[0] and framed and framed[0] == chosen[b.path]:
                            frame_curves.append(framed[1])
                        else:
                            level_b = replace(b, guide_points=pts, level=chosen[b.path])
                            frame_curves.append(interpolated_curves(level_b, interpolators[b.path]))
                times["interpolate"] = time.perf_counter() - t1
            else:
                shot, frame_curves, _ = read_scene(
                    file, camera=camera, hair=hair, settings=settings, time=t, layers=()
                )
                times["read"] = time.perf_counter() - t0
                times["interpolate"] = 0.0
            if info.get("cameras"):
                if fixed_camera is None:  # automatic framing of the first frame's hair, then held
                    fixed_camera = _framed(shot, frame_curves, facing, settings)[0][1]
                shot = replace(shot, camera=fixed_camera)
            t2 = time.perf_counter()
            hair_s = None
            if device_hair is not None:
                # interpolation and tessellation on the GPU (only the guides' shapes go up)
                b = baked[0]
                made = device_hair.hair(
                    b, interpolators[b.path], chosen[b.path], points[b.path][index], settings
                )
                made = replace(made, source=tuple(info.get("hair_prims", ())), lod=info.get("lod", -1))
                hair_s = dict(device_hair.last)
                times["interpolate"] = hair_s["pose"] + hair_s["setup"]
                times["tessellate"] = hair_s["device"]
            else:
                made = hair_prims(
                    frame_curves,
                    settings,
                    meters_per_unit=shot.meters_per_unit,
                    source=info.get("hair_prims", ()),
                    lod=info.get("lod", -1),
                )
                times["tessellate"] = time.perf_counter() - t2
            shot = replace(shot, hair=made)
            shot = _with_defaults(shot)
            t3 = time.perf_counter()
            plan = plan_render(shot, settings)
            fb, ran, fallback = render_on(ran, shot, settings, plan, png=suffix == ".png", wait=False)
            if fallback:
                notes.append(fallback)
                why = fallback
            times["render"] = time.perf_counter() - t3
            if hasattr(fb, "result"):  # (the last frame's copy out, done in there: counted there)
                times["render"] -= fb.timings.host.get("finish_previous", 0.0)
            if queued is not None:  # the last frame: its image read back while this one renders
                finish(queued)
                queued = None
            frame = (index, t, path, times, fb, plan, shot, hair_s, chosen)
            if hasattr(fb, "result"):
                queued = frame
            else:  # (the CPU's: done)
                finish(frame)
        if queued is not None:
            finish(queued)
        t5 = time.perf_counter()
        for job in pending:
            job.result()  # a failed write raises here
        drain = time.perf_counter() - t5
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    total = time.perf_counter() - start_all
    shot, fb, plan = first
    n = len(frames)
    return {
        "ok": True,
        "command": "preview",
        "scene": file,
        "guides": posed,
        "output": [str(p) for p in paths],
        "frames": per_frame,
        "resolution": list(shot.resolution),
        "samples": plan.samples,
        "camera": fb.camera.to_json() if fb.camera else None,
        "hair": {
            "prims": list(info.get("hair_prims", ())),
            "interpolated": [b.path for b in baked],
        },
        "device": device_report(device, ran, why),
        "plan": plan.to_json(),
        "timings": {
            **{name: round(seconds, 6) for name, seconds in timer.records},
            "frames": round(total, 6),
            "render": round(render_total, 6),
            "write_drain": round(drain, 6),
        },
        "fps": {
            "render": round(n / render_total, 3) if render_total > 0 else None,
            "end_to_end": round(n / total, 3) if total > 0 else None,
        },
        "notes": list(dict.fromkeys(notes)),
    }
