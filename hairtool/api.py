"""The Python API: the same operations as the CLI, returning results instead of printing.

>>> from hairtool import api
>>> report = api.validate("sample_assets/sample_groom.usda")
>>> report.ok
True
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hairtool.curves import Groom
from hairtool.errors import InputError
from hairtool.progress import Stages
from hairtool.validate import ERROR, WARNING, Finding


@dataclass
class Report:
    """What a command read, wrote and found (the ``--json`` object of the CLI)."""

    command: str
    input: str
    ok: bool = True
    guides: list[str] = field(default_factory=list)
    scalp: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    findings: list[Finding] = field(default_factory=list)
    written: list[str] = field(default_factory=list)
    output: str | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity == WARNING]

    def to_json(self) -> dict:
        return {
            "command": self.command,
            "ok": self.ok,
            "input": self.input,
            "output": self.output,
            "prims": {"guides": self.guides, "scalp": self.scalp, "written": self.written},
            "counts": self.counts,
            "errors": len(self.errors),
            "warnings": len(self.warnings),
            "findings": [f.to_json() for f in self.findings],
            "timings": {k: round(v, 6) for k, v in self.timings.items()},
        }


def _describe(report: Report, groom: Groom) -> None:
    report.guides = list(groom.guides.group_names)
    report.scalp = list(groom.scalp.mesh_names) if groom.scalp else []
    report.counts = {
        "curves": groom.guides.num_curves,
        "points": groom.guides.num_points,
        "scalp_triangles": groom.scalp.num_triangles if groom.scalp else 0,
        "time_samples": len(groom.time_codes),
    }


def load(
    path: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    strict: bool = False,
    stages: Stages | None = None,
    **read_options,
) -> tuple[Groom, list[Finding]]:
    """Read and validate a groom (raises :class:`InputError` on errors): every command's first step."""
    from hairtool.usd import read_groom

    stages = stages or Stages(show=False)
    with stages.stage("read", f"reading {os.fspath(path)}"):
        return read_groom(path, guides, scalp, strict=strict, **read_options)


def validate(
    path: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    strict: bool = False,
    stages: Stages | None = None,
) -> Report:
    """Validate a groom file. With no prims named, every BasisCurves and Mesh is checked.

    Returns a :class:`Report` whose ``ok`` is False when there are errors (or warnings, when
    ``strict``); never raises for invalid content, only for unreadable files.
    """
    stages = stages or Stages(show=False)
    report = Report("validate", os.fspath(path))
    try:
        groom, findings = load(path, guides, scalp, strict=False, stages=stages, all_prims=True)
        _describe(report, groom)
    except InputError as exc:
        if not exc.issues:
            raise
        findings = exc.issues
    report.findings = findings
    report.ok = not report.errors and not (strict and report.warnings)
    report.timings = dict(stages.timings)
    return report


def convert(
    path: str | os.PathLike,
    output: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    strict: bool = False,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    stages: Stages | None = None,
) -> Report:
    """Read, validate, normalize and write a groom back (format by the output's extension).

    Curves come out nonperiodic with vertex widths (pinned/periodic expanded), the scalp as
    triangles with faceVarying ``st`` and normals, animated guide points with all their time
    samples. Raises :class:`InputError` (nothing written) when validation fails.
    """
    from hairtool.usd import read_guide_points, write_groom

    stages = stages or Stages(show=False)
    report = Report("convert", os.fspath(path), output=os.fspath(output))
    groom, findings = load(
        path, guides, scalp, strict=strict, stages=stages, meters_per_unit=meters_per_unit, up_axis=up_axis
    )
    _describe(report, groom)
    report.findings = findings
    by_time = None
    if groom.time_codes:
        with stages.stage("read_time_samples", f"reading {len(groom.time_codes)} time samples"):
            frames = read_guide_points(
                path,
                groom.guides.group_names,
                groom.time_codes,
                meters_per_unit=meters_per_unit,
                up_axis=up_axis,
            )
            by_time = dict(zip(groom.time_codes, frames, strict=True))
    with stages.stage("write", f"writing {os.fspath(output)}"):
        report.written = write_groom(output, groom, points_by_time=by_time)
    report.timings = dict(stages.timings)
    return report


def _root_of(paths: Sequence[str]) -> str:
    first = paths[0].strip("/").split("/")[0] if paths else "Groom"
    return f"/{first}"


def bake(
    path: str | os.PathLike,
    output: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    recipe_path: str | os.PathLike | None = None,
    overrides: dict | None = None,
    strict: bool = False,
    stages: Stages | None = None,
) -> Report:
    """Read and validate a groom, bake it with a recipe, and write guides + scalp + bake data.

    Writes ``output`` (USD) and, where the scalp has UVs, ``<output stem>_density.exr`` beside it
    (hairs per scene unit², in UV space). Raises :class:`InputError` on invalid input or recipe.
    """
    from hairtool.bake import bake as run_bake
    from hairtool.recipe import load_recipe, recipe_to_dict
    from hairtool.usd import write_groom
    from hairtool.usd.bake_io import write_bake

    stages = stages or Stages(show=False)
    report = Report("bake", os.fspath(path), output=os.fspath(output))
    with stages.stage("recipe", "reading the recipe"):
        recipe = load_recipe(recipe_path, overrides or {})
    groom, findings = load(path, guides, scalp, strict=strict, stages=stages)
    _describe(report, groom)
    report.findings = findings
    if groom.scalp is None:
        raise InputError(f"{os.fspath(path)}: has no scalp Mesh to grow children on (name one with --scalp)")
    with stages.stage("bake", f"baking {recipe.children.count or 'density-derived'} children"):
        baked = run_bake(groom, recipe)
    for name, seconds in baked.timings.items():
        stages.timings[f"bake.{name}"] = seconds
    recorded = recipe_to_dict(recipe)
    out = os.fspath(output)
    density_map = ""
    maps_written: list[str] = []
    if groom.scalp.uvs is not None:
        with stages.stage("maps", "writing the baked maps"):
            stem = os.path.splitext(out)[0]
            units = f"hairs per {_unit_name(groom.meters_per_unit)}^2"
            maps = {
                "density": (baked.density, units),
                "combination": (baked.combination_face, "0 multi-strand, 1 clump"),
            }
            for name, (values, unit) in maps.items():
                maps_written.append(
                    _write_uv_map(
                        f"{stem}_{name}.exr",
                        groom.scalp,
                        values,
                        recipe.density.map_resolution,
                        {"hairtool:units": unit, "hairtool:map": name, "hairtool:source": os.fspath(path)},
                    )
                )
            density_map = maps_written[0]
    baked = type(baked)(**{**baked.__dict__, "recipe": recorded})

    from hairtool.interpolate import Interpolator
    from hairtool.usd.hair_io import HairFiles, write_hair

    interpolator = Interpolator(baked, groom.guides, recorded, groom.meters_per_unit)
    levels, chunk_children = _hair_levels(
        interpolator, stages, f"interpolating {baked.num_children} children"
    )
    report.counts["levels"] = _level_counts(interpolator)
    root = _root_of(list(groom.guides.group_names))

    with HairFiles(out) as files:

        def author(stage) -> list[str]:
            bake_prim = write_bake(
                stage,
                root,
                baked,
                list(groom.guides.group_names),
                list(groom.scalp.mesh_names),
                density_map=os.path.basename(density_map),
            )
            hair = write_hair(
                stage,
                root,
                levels,
                recorded["output"]["curve_type"],
                chunk_children=chunk_children,
                files=files,
            )
            files.commit()  # last: the output layer is saved and renamed next
            return [bake_prim, *hair]

        with _write_stage(stages, f"writing {out}"):
            report.written = write_groom(
                out,
                groom,
                scalp_face_primvars={
                    "hairtool:density": baked.density,
                    "hairtool:combination": baked.combination_face,
                },
                extra=author,
            )
    report.counts["hair_layers"] = len(files.layers)
    report.written += [os.path.join(files.final, name) for name in files.layers]
    report.written += maps_written
    report.counts["children"] = baked.num_children
    report.counts["clumps"] = int(len(baked.clump_position))
    report.timings = dict(stages.timings)
    return report


def _write_uv_map(path: str, scalp, face_values: np.ndarray, resolution: int, metadata: dict) -> str:
    """A per-triangle map as a float EXR in UV space: channel Y the value, A the UV coverage."""
    from hairtool.image import write_image
    from hairtool.maps import face_map_to_image

    image, coverage = face_map_to_image(scalp, np.asarray(face_values, np.float32), resolution)
    pixels = np.concatenate(
        [np.asarray(image).reshape(resolution, resolution, -1)[..., :1], coverage[..., None]], axis=2
    )
    write_image(path, pixels, metadata=metadata)
    return path


def _unit_name(meters_per_unit: float) -> str:
    names = {1.0: "m", 0.01: "cm", 0.001: "mm", 0.1: "dm", 0.0254: "inch"}
    return names.get(round(meters_per_unit, 6), f"({meters_per_unit:g} m)")


def interpolate(
    baked: str | os.PathLike,
    output: str | os.PathLike,
    posed: str | os.PathLike | None = None,
    *,
    stages: Stages | None = None,
) -> Report:
    """Re-apply the bake data stored in ``baked`` to the guides of ``posed`` (default: the rest pose).

    Every time sample of the posed guides gives a time sample of the output points, with the
    same strands, in the same order, at every frame. The posed file must hold the baked guide
    prims (same paths and vertex counts).
    """
    from hairtool.interpolate import Interpolator
    from hairtool.usd import read_guide_points, write_groom
    from hairtool.usd.bake_io import read_bake
    from hairtool.usd.hair_io import HairFiles, write_hair
    from hairtool.usd.read import open_stage

    stages = stages or Stages(show=False)
    file = os.fspath(baked)
    report = Report("interpolate", file, output=os.fspath(output))
    with stages.stage("read_bake", f"reading the bake in {file}"):
        baked_data, guide_paths, scalp_paths = read_bake(open_stage(file), file)
    groom, findings = load(file, guide_paths, scalp_paths, stages=stages)
    _describe(report, groom)
    report.findings = findings
    by_time = None
    guides = groom.guides
    if posed is not None:
        posed_file = os.fspath(posed)
        with stages.stage("read_pose", f"reading guides from {posed_file}"):
            pose, pose_findings = load(posed_file, guide_paths, (), stages=stages)
            report.findings += pose_findings
            if not np.array_equal(pose.guides.counts, groom.guides.counts):
                raise InputError(
                    f"{posed_file}: the guides' vertex counts differ from the baked guides in {file} "
                    f"({pose.guides.num_curves} curves / {pose.guides.num_points} points vs "
                    f"{groom.guides.num_curves} / {groom.guides.num_points})"
                )
            if pose.time_codes:
                frames = read_guide_points(posed_file, guide_paths, list(pose.time_codes))
                by_time = dict(zip(pose.time_codes, frames, strict=True))
            else:
                guides = pose.guides
        report.counts["frames"] = len(by_time) if by_time else 1
    interpolator = Interpolator(baked_data, groom.guides, baked_data.recipe, groom.meters_per_unit)
    pose = guides.points if by_time is None and guides is not groom.guides else None
    levels, chunk_children = _hair_levels(interpolator, stages, "interpolating", by_time, pose)
    report.counts["levels"] = _level_counts(interpolator)

    with HairFiles(output) as files:

        def author(stage) -> list[str]:
            hair = write_hair(
                stage,
                _root_of(guide_paths),
                levels,
                baked_data.recipe["output"]["curve_type"],
                chunk_children=chunk_children,
                files=files,
            )
            files.commit()  # last: the output layer is saved and renamed next
            return hair

        with _write_stage(stages, f"writing {os.fspath(output)}"):
            report.written = write_groom(output, groom, points_by_time=by_time, guides=guides, extra=author)
    report.counts["hair_layers"] = len(files.layers)
    report.written += [os.path.join(files.final, name) for name in files.layers]
    report.timings = dict(stages.timings)
    return report


#: The :class:`hairtool.bake.Bake` fields with one row per child (its docstring's "child arrays").
_CHILD_FIELDS = (
    "root_face",
    "root_bary",
    "root_uv",
    "root_position",
    "root_normal",
    "root_tangent",
    "group",
    "guide_indices",
    "guide_weights",
    "clump_id",
    "clump_offset",
    "combination",
    "deviation",
    "width_scale",
    "stray",
    "lod_rank",
    "lod_density",
    "lod_width",
)


def _children_of(bake, children: np.ndarray):
    """The bake of ``children`` (sorted indices) only, same guides, clumps and maps: what one chunk
    interpolates. A contiguous run (a full level's chunk) is a view, not a copy."""
    rows = children
    if len(children) and children[-1] - children[0] + 1 == len(children):
        rows = slice(int(children[0]), int(children[-1]) + 1)
    picked = {name: getattr(bake, name) for name in _CHILD_FIELDS}
    return dataclasses.replace(
        bake, **{name: None if values is None else values[rows] for name, values in picked.items()}
    )


def _hair_levels(
    interpolator,
    stages: Stages,
    description: str,
    by_time: dict | None = None,
    pose: np.ndarray | None = None,
) -> tuple[list, int]:
    """The LOD levels to write, and ``[output].chunk_children``.

    Where every level has at most ``chunk_children`` children, the levels are interpolated here
    (stage "interpolate") and written whole. Otherwise they are :class:`LevelSource` s that
    :func:`hairtool.usd.hair_io.write_hair` interpolates chunk by chunk while it writes, each
    chunk dropped once its layer is saved (their time still counts under "interpolate"). A chunk
    is interpolated by an :class:`~hairtool.interpolate.Interpolator` of its own children only, so
    the interpolator's per-child tables (and their float64 temporaries) are the chunk's size too;
    every child's result is its own (the kernel runs per child), so the values are the same.
    ``by_time``: {time code: (P, 3) guide points}, one time sample each; ``pose``: one static
    pose; neither: the rest pose.
    """
    from hairtool.interpolate import Interpolator
    from hairtool.lod import level_primvars, plan_levels
    from hairtool.usd.hair_io import HairLevel, LevelSource

    bake = interpolator.bake
    chunk_children = int(interpolator.recipe["output"].get("chunk_children", 100_000))

    def source(plan) -> LevelSource:
        def make(start: int, stop: int) -> HairLevel:
            children = plan.children[start:stop]
            options = {"num_samples": plan.points, "width_multiplier": plan.width_multiplier[start:stop]}
            if stop - start == bake.num_children:  # every child: the shared interpolator
                interp, options["children"] = interpolator, children
            else:
                interp = Interpolator(
                    _children_of(bake, children),
                    interpolator.rest_guides,
                    interpolator.recipe,
                    interpolator.meters_per_unit,
                )
            if by_time:
                points = {}
                for t, guide_points in by_time.items():
                    points[t], widths = interp(guide_points, **options)
            else:
                points, widths = interp(pose, **options)
            return HairLevel(points, widths, plan.distance, level_primvars(bake, children))

        return LevelSource(len(plan.children), plan.distance, make)

    def timed(source: LevelSource) -> LevelSource:
        def make(start: int, stop: int) -> HairLevel:
            t0 = time.perf_counter()
            level = source.make(start, stop)
            stages.timings["interpolate"] = stages.timings.get("interpolate", 0.0) + time.perf_counter() - t0
            return level

        return LevelSource(source.num_children, source.distance, make)

    sources = [source(plan) for plan in plan_levels(bake, interpolator.recipe)]
    if any(s.num_children > chunk_children for s in sources):
        return [timed(s) for s in sources], chunk_children
    with stages.stage("interpolate", description):
        return [s.make(0, s.num_children) for s in sources], chunk_children


def _level_counts(interpolator) -> list[dict]:
    from hairtool.lod import plan_levels

    plans = plan_levels(interpolator.bake, interpolator.recipe)
    return [{"strands": len(p.children), "points": len(p.children) * p.points} for p in plans]


@contextlib.contextmanager
def _write_stage(stages: Stages, description: str):
    """Stage "write", less the interpolation done inside it (chunked output interpolates as it writes)."""
    before = stages.timings.get("interpolate", 0.0)
    with stages.stage("write", description):
        yield
    stages.timings["write"] -= stages.timings.get("interpolate", 0.0) - before
