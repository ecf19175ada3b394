"""``hairtool warmup``: compile (or load) the numba kernels that ``bake`` and ``preview`` use, once.

A fresh install compiles hairtool's kernels at their first use (the first ``bake`` and the first
``preview`` each take some tens of seconds on 2 cores: docs/benchmarks.md, "Cold start"). Numba
caches what it compiles (in the folder :func:`hairtool.cache.cache_dir` names: beside the installed
modules, under ``NUMBA_CACHE_DIR`` where set, else in the user's cache folder), so later processes
load the kernels in about a second. On a farm every fresh machine or container would pay the
compile again; run ``hairtool warmup`` once where the environment or image is built instead.

It bakes and previews a small generated groom through the same code as the commands: the groom is
written to USD and read back (float32 points, int32 counts, as any groom), baked with clumps,
deviations and three LOD levels, and rendered opaque (alpha to coverage, shadows, SSAA) and
translucent (k-buffer, absorption) to PNG and EXR with its AOVs. On two cores or more the bake runs
in a second process while this one compiles the preview's kernels on the same groom drawn as hair
(:func:`hair_groom`); the previews of the bake then load them. Options that change array types
(``output.float64 = true``) compile their own kernels at their first use.

Numba's cache is keyed by the CPU model and features it was compiled on: a cache built on one
machine is used only on machines with the same CPU (numba ignores it elsewhere and compiles again).
Farms with mixed CPUs can set ``NUMBA_CPU_NAME=generic`` for the warmup and the jobs alike (the
cache folder's name carries the CPU, so both kinds can sit side by side).
"""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from hairtool.curves import Basis, Curves, Groom, Scalp

#: The recipe the warmup bakes with: every stage that has kernels of its own switched on.
RECIPE = """
[children]
count = 3000
seed = 1
[clumps]
count = 40
[deviations]
amplitude = 0.03
stray_fraction = 0.05
[output]
points_per_child = 16
[[lod]]
fraction = 1.0
points = 16
[[lod]]
fraction = 0.4
points = 8
distance = 200.0
[[lod]]
fraction = 0.1
points = 4
distance = 600.0
"""


def warmup_groom(rings: int = 8, segments: int = 24) -> Groom:
    """A small groom: a spherical cap scalp (cm, Y up, radius 10 at y = 160) with one guide of 8 to
    20 control points growing from each of its vertices but the crown's."""
    radius, center = 10.0, np.array([0.0, 160.0, 0.0])
    polar = np.linspace(0.0, np.radians(100.0), rings + 1)[1:]
    azimuth = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    pa, az = np.meshgrid(polar, azimuth, indexing="ij")
    ring_dirs = np.stack([np.sin(pa) * np.cos(az), np.cos(pa), np.sin(pa) * np.sin(az)], -1).reshape(-1, 3)
    dirs = np.concatenate([[[0.0, 1.0, 0.0]], ring_dirs])
    vertices = center + radius * dirs
    tris = [(0, 1 + (s + 1) % segments, 1 + s) for s in range(segments)]
    for r in range(rings - 1):
        for s in range(segments):
            a, b = 1 + r * segments + s, 1 + r * segments + (s + 1) % segments
            tris += [(a, b, b + segments), (a, b + segments, a + segments)]
    triangles = np.array(tris, np.int32)
    # counter-clockwise seen from outside
    c = vertices[triangles]
    outward = np.einsum("ij,ij->i", np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), c.mean(1) - center)
    triangles[outward < 0] = triangles[outward < 0][:, ::-1]
    uv = 0.5 + 0.45 * (np.arccos(np.clip(dirs[:, 1], -1, 1)) / np.radians(100.0))[:, None] * np.stack(
        [np.cos(np.arctan2(dirs[:, 2], dirs[:, 0])), np.sin(np.arctan2(dirs[:, 2], dirs[:, 0]))], 1
    )
    num_faces = len(triangles)
    scalp = Scalp(
        vertices=vertices.astype(np.float32),
        triangles=triangles,
        uvs=uv[triangles].astype(np.float32),
        normals=dirs[triangles].astype(np.float32),
        face_ids=np.arange(num_faces, dtype=np.int32),
        mesh_ids=np.zeros(num_faces, dtype=np.int32),
        mesh_names=("/Groom/scalp",),
    )
    roots = vertices[1:].astype(np.float32).astype(np.float64)
    normals = dirs[1:]
    counts = 8 + np.arange(len(roots)) % 13
    strands = []
    for root, normal, n in zip(roots, normals, counts):
        t = np.linspace(0.0, 1.0, n)[:, None]
        # out along the normal, then down under gravity, 15 cm long
        strands.append(
            root + 15.0 * (normal * t * (1 - t) + np.array([0.0, -1.0, 0.0]) * t**2 + 0.2 * normal * t)
        )
    points = np.concatenate(strands).astype(np.float32)
    widths = np.concatenate([np.linspace(0.008, 0.002, n) for n in counts]).astype(np.float32)
    guides = Curves(
        points=points,
        counts=counts.astype(np.int32),
        basis=np.full(len(counts), Basis.LINEAR, np.int8),
        widths=widths,
        group_names=("/Groom/guides",),
    )
    return Groom(guides=guides, scalp=scalp, up_axis="Y", meters_per_unit=0.01, source="")


def hair_groom() -> Groom:
    """:func:`warmup_groom` with its guides made like the hair a bake writes (cubic B-splines): a
    preview of it compiles the kernels a preview of a bake uses, without a bake."""
    groom = warmup_groom()
    g = groom.guides
    hair = Curves(
        points=g.points,
        counts=g.counts,
        basis=np.full(g.num_curves, Basis.BSPLINE, np.int8),
        widths=g.widths,
        group_names=("/Groom/hair",),
    )
    return Groom(guides=hair, scalp=groom.scalp, up_axis="Y", meters_per_unit=0.01, source="")


def _job(jobs: list, name: str, run) -> None:
    """Run one job and append its time and the kernel signatures it compiled and loaded."""
    before = kernel_cache_stats()
    t0 = time.perf_counter()
    run()
    after = kernel_cache_stats()
    jobs.append(
        {
            "job": name,
            "seconds": round(time.perf_counter() - t0, 3),
            "compiled": after["compiled"] - before["compiled"],
            "loaded": after["loaded"] - before["loaded"],
        }
    )


#: The bake jobs, in a process of their own (:func:`warmup`); prints their reports as JSON.
_BAKE_JOBS = "from hairtool.warmup import _bake_jobs; _bake_jobs()"


def _bake_jobs() -> None:
    import json
    import sys

    from hairtool import api
    from hairtool.usd import write_groom

    groom_path, recipe_path, baked = sys.argv[1:4]
    jobs: list = []
    _job(jobs, "write groom", lambda: write_groom(groom_path, warmup_groom()))
    _job(jobs, "bake", lambda: api.bake(groom_path, baked, recipe_path=recipe_path))
    print(json.dumps(jobs))


def warmup(workdir: str | os.PathLike | None = None, *, parallel: bool | None = None) -> dict:
    """Run every job of the warmup (see the module doc) and return what each took, in seconds, with
    the number of kernel signatures numba compiled and loaded from its cache during it.

    With ``parallel`` (default: where there are two cores or more) the bake runs in a second process
    while this one compiles the preview's kernels by previewing :func:`hair_groom` (numba compiles
    on one core: two processes halve the wait); the previews of the bake then load them."""
    import json
    import subprocess
    import sys

    from hairtool import api
    from hairtool.preview.render import preview
    from hairtool.preview.scene import PreviewSettings
    from hairtool.usd import write_groom

    if parallel is None:
        parallel = (os.cpu_count() or 1) >= 2
    jobs: list = []
    t_start = time.perf_counter()
    size = (160, 120)
    opaque = PreviewSettings(hair_opacity=1.0)
    translucent = PreviewSettings(hair_opacity=0.6, aovs=("depth", "shadow"))
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        groom_path = os.path.join(tmp, "warmup_groom.usda")
        recipe_path = os.path.join(tmp, "warmup_recipe.toml")
        baked = os.path.join(tmp, "warmup_baked.usdc")
        with open(recipe_path, "w") as f:
            f.write(RECIPE)
        if parallel:
            bake = subprocess.Popen(
                [sys.executable, "-c", _BAKE_JOBS, groom_path, recipe_path, baked],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                hair_path = os.path.join(tmp, "warmup_hair.usda")
                write_groom(hair_path, hair_groom())
                _job(jobs, "preview kernels (opaque)", lambda: preview(
                    hair_path, os.path.join(tmp, "h.png"), resolution=size, settings=opaque
                ))  # fmt: skip
                _job(jobs, "preview kernels (translucent)", lambda: preview(
                    hair_path, os.path.join(tmp, "h.exr"), resolution=size, settings=translucent
                ))  # fmt: skip
            finally:
                out, err = bake.communicate()
            if bake.returncode != 0:
                raise RuntimeError(f"the warmup's bake failed:\n{err[-3000:]}")
            jobs[:0] = json.loads(out.strip().splitlines()[-1])
        else:
            _job(jobs, "write groom", lambda: write_groom(groom_path, warmup_groom()))
            _job(jobs, "bake", lambda: api.bake(groom_path, baked, recipe_path=recipe_path))
        _job(jobs, "preview (opaque, PNG)", lambda: preview(
            baked, os.path.join(tmp, "a.png"), resolution=size, settings=opaque
        ))  # fmt: skip
        _job(jobs, "preview (translucent, EXR with depth and shadow)", lambda: preview(
            baked, os.path.join(tmp, "b.exr"), resolution=size, settings=translucent
        ))  # fmt: skip
    return {
        "jobs": jobs,
        "seconds": round(time.perf_counter() - t_start, 3),
        "parallel": parallel,
        "compiled": sum(j["compiled"] for j in jobs),
        "loaded": sum(j["loaded"] for j in jobs),
        "cache": kernel_cache_dirs(),
    }


def _dispatchers():
    """Every numba dispatcher of hairtool's kernel modules (imported, so that they are all there)."""
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import hairtool.kernels

    for info in pkgutil.iter_modules(hairtool.kernels.__path__):
        module = importlib.import_module(f"hairtool.kernels.{info.name}")
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                yield value


def kernel_cache_stats() -> dict:
    """Kernel signatures compiled in this process and loaded from numba's cache, over all kernels."""
    compiled = loaded = 0
    for d in _dispatchers():
        stats = d.stats
        compiled += sum(stats.cache_misses.values())
        loaded += sum(stats.cache_hits.values())
    return {"compiled": compiled, "loaded": loaded}


def kernel_cache_dirs() -> list[str]:
    """The folders numba keeps the kernels' cache in (:func:`hairtool.cache.cache_dir`)."""
    dirs = set()
    for d in _dispatchers():
        path = d.stats.cache_path
        if path:
            dirs.add(os.fspath(path))
    return sorted(dirs)
