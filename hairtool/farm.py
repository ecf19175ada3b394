"""Farm scale: many frames and many grooms on Dask distributed (an optional extra, ``hairtool[farm]``).

Frames: :func:`interpolate_frames` splits a frame range into chunks; each chunk is one task that
interpolates its frames and writes one USD layer (atomically: a layer that exists is complete);
the layers are stitched into one output with USD value clips (``UsdUtils.StitchClips``), so
consumers see one animated prim. The bake is loaded once per worker process, not once per frame.
Without a scheduler the same task function runs in this process, in the same order, giving the
same bytes. ``resume`` skips the chunks whose layer already exists.

Grooms: :func:`bake_many` runs one bake per groom as a task and reports each result; a failed
groom does not stop the others.
"""

from __future__ import annotations

import os
import time
import traceback
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hairtool.errors import HairtoolError, InputError, UsageError


@dataclass(frozen=True)
class Chunk:
    """One task: frames [first, last] written to ``layer``."""

    index: int
    frames: tuple[float, ...]
    layer: str


@dataclass
class FarmReport:
    """What a farm run did (the ``--json`` object)."""

    command: str
    output: str
    chunks: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    workers: int = 0
    seconds: float = 0.0
    per_frame_seconds: float = 0.0
    ok: bool = True

    def to_json(self) -> dict:
        return {
            "command": self.command,
            "ok": self.ok,
            "output": self.output,
            "workers": self.workers,
            "chunks": self.chunks,
            "failed": self.failed,
            "skipped": self.skipped,
            "timings": {"total": round(self.seconds, 4), "per_frame": round(self.per_frame_seconds, 5)},
        }


def parse_frames(text: str) -> list[float]:
    """``1001-1240`` (inclusive), ``1001-1240x2`` (step), ``1,5,9`` or one number."""
    try:
        frames: list[float] = []
        for part in text.split(","):
            part = part.strip()
            if "-" in part[1:]:
                head, _, tail = part[1:].partition("-")
                head = part[0] + head
                step = 1.0
                if "x" in tail:
                    tail, _, s = tail.partition("x")
                    step = float(s)
                a, b = float(head), float(tail)
                if b < a:
                    raise UsageError(
                        f"--frames {text!r}: the range {part} runs backwards (FIRST-LAST, FIRST <= LAST)"
                    )
                if step <= 0:
                    raise UsageError(f"--frames {text!r}: the step of {part} must be > 0")
                frames += list(np.arange(a, b + step / 2, step))
            else:
                frames.append(float(part))
        return sorted(set(frames))
    except ValueError:
        raise UsageError(f"--frames {text!r}: expected FIRST-LAST, FIRST-LASTxSTEP or a comma list") from None


def plan_chunks(frames: Sequence[float], chunk: int, output: str) -> list[Chunk]:
    """Chunks of ``chunk`` consecutive frames, each with its layer path next to ``output``."""
    if chunk < 1:
        raise UsageError("--chunk must be at least 1")
    stem, _ = os.path.splitext(os.path.abspath(output))
    folder = f"{stem}_clips"
    return [
        Chunk(i, tuple(frames[s : s + chunk]), os.path.join(folder, f"chunk_{i:04d}.usdc"))
        for i, s in enumerate(range(0, len(frames), chunk))
    ]


# ------------------------------------------------------------------------------ worker side

_WORKER_CACHE: dict[tuple, tuple] = {}


def _load(baked: str):
    """(interpolator, groom, guide paths): once per worker process and baked file version."""
    key = (os.path.abspath(baked), os.path.getmtime(baked))
    if key not in _WORKER_CACHE:
        from hairtool.api import _check_bake_guides, _read_bake_file, load
        from hairtool.interpolate import Interpolator

        bake, guide_paths, scalp_paths, root = _read_bake_file(baked)
        groom, _ = load(baked, guide_paths, scalp_paths)
        _check_bake_guides(baked, bake, groom, guide_paths, root)
        _WORKER_CACHE.clear()
        _WORKER_CACHE[key] = (
            Interpolator(bake, groom.guides, bake.recipe, groom.meters_per_unit),
            groom,
            guide_paths,
            root,
        )
    return _WORKER_CACHE[key]


def run_chunk(baked: str, posed: str, chunk: Chunk, fail_frames: Sequence[float] = ()) -> dict:
    """Interpolate one chunk's frames and write its layer (atomically). Returns a small summary.

    ``fail_frames`` makes the task raise on those frames (for tests of retries and reporting).
    """
    from hairtool.lod import interpolate_levels
    from hairtool.usd import read_guide_points
    from hairtool.usd.hair_io import write_clip_layer

    start = time.perf_counter()
    if any(f in fail_frames for f in chunk.frames):
        raise RuntimeError(f"chunk {chunk.index}: injected failure")
    interpolator, groom, guide_paths, root = _load(baked)
    points = read_guide_points(posed, guide_paths, list(chunk.frames))
    for frame, p in zip(chunk.frames, points, strict=True):
        if p.shape != groom.guides.points.shape:
            raise InputError(
                f"{posed}: frame {frame:g} has {len(p)} guide points, the bake {len(groom.guides.points)}"
            )
    by_time = dict(zip(chunk.frames, points, strict=True))
    levels = interpolate_levels(interpolator, by_time)
    os.makedirs(os.path.dirname(chunk.layer), exist_ok=True)
    write_clip_layer(
        chunk.layer,
        root,
        levels,
        interpolator.recipe["output"]["curve_type"],
        groom.up_axis,
        groom.meters_per_unit,
    )
    return {
        "chunk": chunk.index,
        "frames": [chunk.frames[0], chunk.frames[-1]],
        "layer": chunk.layer,
        "seconds": round(time.perf_counter() - start, 4),
        "pid": os.getpid(),
    }


# ------------------------------------------------------------------------------ scheduling


def _client(scheduler: str | None, workers: int):
    """A dask.distributed Client for an address, or a LocalCluster for "local"; None in-process."""
    if scheduler is None:
        return None, None
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'hairtool[farm]'") from None
    if scheduler == "local":
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        return Client(cluster), cluster
    return Client(scheduler), None


def _task_index(key: str) -> int:
    """The index a task key ends in (``hairtool-chunk-3``: 3)."""
    return int(key.rsplit("-", 1)[1])


def _error_text(error: BaseException) -> str:
    """A failed task's exception as one line of text, for the report."""
    return "".join(traceback.format_exception_only(type(error), error)).strip()


def _run_tasks(
    tasks: list[tuple[str, Callable, tuple]],
    scheduler: str | None,
    workers: int,
    on_done: Callable[[str, dict | None, BaseException | None], None],
) -> int:
    """Run (key, function, args) tasks, each retried once on failure; returns the worker count."""
    client, cluster = _client(scheduler, workers)
    if client is None:
        for key, fn, args in tasks:
            result, error = None, None
            for _attempt in range(2):  # one retry, as on the cluster
                try:
                    result, error = fn(*args), None
                    break
                except Exception as exc:
                    error = exc
            on_done(key, result, error)
        return 1
    from dask.distributed import as_completed

    try:
        futures = {client.submit(fn, *args, key=key, retries=1, pure=False): key for key, fn, args in tasks}
        for future in as_completed(futures):
            key = futures[future]
            if future.status == "error":
                on_done(key, None, future.exception())
            else:
                on_done(key, future.result(), None)
        return len(client.scheduler_info()["workers"])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _check_frames(baked: str, posed: str, frames: Sequence[float]) -> None:
    """Exit 2 where the frames asked for are not in the posed guides' animation (the one rule for
    frames outside the data, :func:`hairtool.errors.check_in_range`): a frame there would give
    frozen hair."""
    from hairtool.api import load
    from hairtool.errors import check_in_range

    guide_paths = _load(baked)[2]
    pose, _ = load(posed, guide_paths)
    if not pose.time_codes:
        raise UsageError(
            f"--frames: the guides in {posed} ({', '.join(guide_paths)}) have no time samples; "
            "--frames needs animated guides (interpolate a static pose without --frames)"
        )
    first, last = pose.time_codes[0], pose.time_codes[-1]
    for frame in (min(frames), max(frames)):
        check_in_range("--frames", frame, first, last, f"the guides in {posed} are animated from frame")


def interpolate_frames(
    baked: str,
    posed: str,
    output: str,
    frames: Sequence[float],
    *,
    chunk: int = 24,
    scheduler: str | None = None,
    workers: int = 2,
    resume: bool = False,
    fail_frames: Sequence[float] = (),
    progress: Callable[[int, int], None] | None = None,
    flatten: bool = False,
) -> FarmReport:
    """Interpolate ``frames`` of ``posed`` with the bake in ``baked``, chunk by chunk, into ``output``.

    Each chunk layer holds the hair only (hairtool's prim, as in the bake); ``output`` plays them
    as value clips on that prim and sublayers ``posed`` below them, so it composes over the
    animation as ``hairtool interpolate`` does (README, "Output"). ``flatten``: the posed layer
    stack merged into ``output`` (the clips stay clips).
    """
    from hairtool.api import _check_not_input
    from hairtool.usd.clips import stitch_layers
    from hairtool.usd.output import check_output_path

    output = check_output_path(output)
    _check_not_input(output, [baked, posed])
    _check_frames(os.path.abspath(baked), posed, frames)
    start = time.perf_counter()
    report = FarmReport("interpolate", output)
    chunks = plan_chunks(list(frames), chunk, output)
    todo = []
    for c in chunks:
        if resume and os.path.exists(c.layer):
            report.skipped.append(c.index)
        else:
            todo.append(c)
    done = [0]

    def on_done(key: str, result: dict | None, error: BaseException | None) -> None:
        index = _task_index(key)
        if error is None:
            report.chunks.append(result)
        else:
            text = _error_text(error)
            report.failed.append({"chunk": index, "error": text})
        done[0] += 1
        if progress:
            progress(done[0], len(todo))

    tasks = [
        (
            f"hairtool-chunk-{c.index}",
            run_chunk,
            (os.path.abspath(baked), os.path.abspath(posed), c, tuple(fail_frames)),
        )
        for c in todo
    ]
    report.workers = _run_tasks(tasks, scheduler, workers, on_done)
    report.chunks.sort(key=lambda r: r["chunk"])
    report.ok = not report.failed
    if report.ok:
        root = _load(os.path.abspath(baked))[3]
        stitch_layers(output, [c.layer for c in chunks], frames[0], frames[-1], root, base=posed)
        if flatten:
            from hairtool.usd.compose import flatten as flatten_layer

            flatten_layer(output, os.path.dirname(output))
    report.seconds = time.perf_counter() - start
    report.per_frame_seconds = report.seconds / max(len(frames), 1)
    return report


def _bake_task(groom: str, output: str, options: dict) -> dict:
    from hairtool import api

    try:
        r = api.bake(groom, output, **options)
    except HairtoolError as exc:  # reported, not retried: the input will not change
        return {"groom": groom, "ok": False, "exit_code": exc.exit_code, "error": str(exc)}
    return {
        "groom": groom,
        "ok": True,
        "output": output,
        "children": r.counts["children"],
        "seconds": round(r.total_seconds, 4),
    }


def output_paths(grooms: Sequence[str], out_dir: str) -> list[str]:
    """``out_dir/<name>.usdc`` per groom, or, where two grooms share a file name, the groom's path
    below the grooms' common folder.

    ``chars/bear/groom.usda`` and ``chars/cat/groom.usda`` give ``OUT/bear/groom.usdc`` and
    ``OUT/cat/groom.usdc``; ``a/bear.usda`` and ``b/cat.usda`` give ``OUT/bear.usdc`` and
    ``OUT/cat.usdc``. Two grooms that still map to one output (``a.usda`` and ``a.usdc`` side by
    side) are a usage error, before any work.
    """
    from hairtool.usd.output import check_output_path

    paths = [os.path.abspath(g) for g in grooms]
    names = [os.path.splitext(os.path.basename(p))[0] for p in paths]
    if len(set(names)) < len(names):
        common = os.path.commonpath([os.path.dirname(p) for p in paths])
        names = [os.path.splitext(os.path.relpath(p, common))[0] for p in paths]
    outputs = [os.path.join(os.path.abspath(out_dir), f"{name}.usdc") for name in names]
    seen: dict[str, str] = {}
    for groom, out in zip(grooms, outputs, strict=True):
        if out in seen:
            raise UsageError(
                f"{seen[out]} and {groom} would both be baked to {out}; rename one or bake them separately"
            )
        seen[out] = groom
        check_output_path(out)
    return outputs


def bake_many(
    grooms: Sequence[str],
    out_dir: str,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    options: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> FarmReport:
    """Bake every groom (one task each) into ``out_dir``; failures are reported, not fatal.

    Outputs mirror the grooms' paths below their common folder (:func:`output_paths`), so two
    grooms of the same file name in different folders never write the same output.
    """
    start = time.perf_counter()
    report = FarmReport("bake", out_dir)
    outputs = output_paths(grooms, out_dir)
    os.makedirs(out_dir, exist_ok=True)
    done = [0]

    def on_done(key: str, result: dict | None, error: BaseException | None) -> None:
        index = _task_index(key)
        if error is not None:
            result = {
                "groom": grooms[index],
                "ok": False,
                "exit_code": 1,
                "error": _error_text(error),
            }
        (report.chunks if result["ok"] else report.failed).append(result)
        done[0] += 1
        if progress:
            progress(done[0], len(grooms))

    tasks = [
        (f"hairtool-bake-{i}", _bake_task, (os.path.abspath(groom), target, dict(options or {})))
        for i, (groom, target) in enumerate(zip(grooms, outputs, strict=True))
    ]
    report.workers = _run_tasks(tasks, scheduler, workers, on_done)
    report.ok = not report.failed
    report.seconds = time.perf_counter() - start
    return report


# ------------------------------------------------------------------------------ preview frames


def worker_gpu(name, count: int) -> int:
    """The GPU (0 .. count - 1) a Dask worker of this ``name`` takes on a host that has ``count``: a
    LocalCluster's workers are named 0, 1, ..., so they take the GPUs in turn; any other name by a
    stable hash of it (the same worker always takes the same GPU)."""
    if count <= 1:
        return 0
    if isinstance(name, int) or (isinstance(name, str) and name.isdigit()):
        return int(name) % count
    return zlib.crc32(str(name).encode()) % count


def _select_worker_gpu(device: str) -> dict | None:
    """On a Dask worker of a host with several GPUs, make this process use :func:`worker_gpu`'s
    (``numba.cuda.select_device``, before the renderer makes its context), unless the device asked
    for is the CPU or ``CUDA_VISIBLE_DEVICES`` already gives the process one GPU. Returns what it
    chose (for the chunk's report), or None where it chose nothing."""
    if device == "cpu":
        return None
    try:
        from distributed import get_worker

        name = get_worker().name
    except (ImportError, ValueError):
        return None  # not on a Dask worker
    from hairtool.preview.gpu import cuda_status

    if not cuda_status()[0] or os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
        return None
    from hairtool.kernels.cuda_shared import import_cuda

    cuda = import_cuda()
    count = len(cuda.gpus)
    if count <= 1:
        return None
    index = worker_gpu(name, count)
    cuda.select_device(index)
    return {"worker": str(name), "gpu": index, "gpus": count}


def _preview_task(scene: str, output: str, frames: tuple, first: float, options: dict) -> dict:
    """Render one chunk of ``preview --frames`` (on the worker: its own GPU where its host has
    several, :func:`worker_gpu`, with ``device`` auto or cuda), the automatic camera framed on the
    range's first frame."""
    from hairtool import api

    chose = _select_worker_gpu(str(options.get("device", "auto")))
    report = api.preview_frames(scene, output, list(frames), framing_frame=first, **options)
    return {"pid": os.getpid(), "gpu": chose, **report}


def preview_frames(
    scene: str,
    output: str,
    frames: Sequence[float],
    *,
    chunk: int = 24,
    scheduler: str | None = None,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
    **options,
) -> dict:
    """``hairtool preview --frames ... --scheduler``: the frames in chunks of ``chunk``, one task each
    (on Dask, or in this process without ``scheduler``), every chunk writing its own images
    (:func:`hairtool.preview.frames.frame_paths` of the whole range) with one automatic camera;
    ``options`` as :func:`hairtool.api.preview_frames`. Returns the merged report: the frames in
    order, each chunk's worker (pid), device and timings; a failed chunk (after one retry) is listed
    and makes ``ok`` false. Usage errors (a bad name, frames outside the animation) are raised before
    any task runs."""
    from hairtool.paths import check_writable
    from hairtool.preview.frames import _check_in_span, frame_paths
    from hairtool.usd.read import open_stage
    from hairtool.usd.scene_io import time_sample_range

    frames = [float(f) for f in frames]
    if not frames:
        raise UsageError("--frames: no frames given")
    paths = frame_paths(output, frames)
    for path in (paths[0], paths[-1]):
        check_writable(path, "-o", (".png", ".exr"), "a .png or .exr image (one per frame)")
    if chunk < 1:
        raise UsageError("--chunk must be at least 1")
    posed = options.get("guides")
    what, file = ("--guides", os.fspath(posed)) if posed is not None else ("the stage", scene)
    _check_in_span(what, frames, time_sample_range(open_stage(file)), file)
    start = time.perf_counter()
    pieces = [tuple(frames[s : s + chunk]) for s in range(0, len(frames), chunk)]
    results: dict[int, dict] = {}
    failed = []

    def on_done(key: str, result: dict | None, error: BaseException | None) -> None:
        index = _task_index(key)
        if error is None:
            results[index] = result
        else:
            text = _error_text(error)
            failed.append({"chunk": index, "frames": [pieces[index][0], pieces[index][-1]], "error": text})
        if progress:
            progress(len(results) + len(failed), len(pieces))

    # a chunk of one frame and no # in the name would write the name as given: always pass the pattern
    pattern = output if "#" in os.path.basename(os.fspath(output)) else None
    if pattern is None:
        stem, ext = os.path.splitext(os.fspath(output))
        pattern = f"{stem}.####{ext}" if len(frames) > 1 else os.fspath(output)
    tasks = [
        (f"hairtool-preview-{i}", _preview_task, (os.fspath(scene), pattern, p, frames[0], options))
        for i, p in enumerate(pieces)
    ]
    used = _run_tasks(tasks, scheduler, workers, on_done)
    seconds = time.perf_counter() - start
    done = [results[i] for i in sorted(results)]
    per_frame = [f for r in done for f in r["frames"]]
    render = sum(r["timings"]["render"] for r in done)
    report = {
        "ok": not failed,
        "command": "preview",
        "scene": os.fspath(scene),
        "guides": os.fspath(posed) if posed is not None else None,
        "output": [str(p) for p in paths],
        "frames": per_frame,
        "workers": used,
        "chunks": [
            {
                "chunk": i,
                "frames": [pieces[i][0], pieces[i][-1]],
                "pid": results[i]["pid"],
                "device": results[i]["device"],
                "gpu": results[i].get("gpu"),
                "seconds": results[i]["timings"]["frames"],
            }
            for i in sorted(results)
        ],
        "failed": failed,
        "timings": {"frames": round(seconds, 6), "render": round(render, 6)},
        "fps": {
            "render": round(len(per_frame) / render, 3) if render > 0 else None,
            "end_to_end": round(len(per_frame) / seconds, 3) if seconds > 0 else None,
        },
        "notes": list(dict.fromkeys(n for r in done for n in r.get("notes", []))),
    }
    if done:
        for key in ("resolution", "samples", "camera", "hair", "plan"):
            report[key] = done[0][key]
        report["device"] = done[0]["device"]
    return report
