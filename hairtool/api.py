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
from hairtool.errors import InputError, UsageError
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
    def total_seconds(self) -> float:
        """The command's wall time (``timings["total"]``; else the top-level stages' sum)."""
        if "total" in self.timings:
            return self.timings["total"]
        return sum(v for k, v in self.timings.items() if "." not in k)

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
    report.timings = stages.report_timings()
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
    from hairtool.usd.output import check_output_path

    stages = stages or Stages(show=False)
    _check_not_input(check_output_path(output), [path])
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
    report.timings = stages.report_timings()
    return report


def bake(
    path: str | os.PathLike,
    output: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    recipe_path: str | os.PathLike | None = None,
    overrides: dict | None = None,
    strict: bool = False,
    flatten: bool = False,
    stages: Stages | None = None,
) -> Report:
    """Read and validate a groom, bake it with a recipe, and write a layer composed over it.

    ``output`` (USD) sublayers the input and adds hairtool's prim (``[output].prim``, default
    ``<default prim>/hairtool``) holding the bake data and the final hair, plus ``over`` s adding
    the density primvars to the scalp and ``purpose = "guide"`` to the guides; its companions (the
    EXR maps where the scalp has UVs, chunked hair layers) go to ``OUT_data/<generation>/``, all
    committed as one set (:mod:`hairtool.usd.output`). ``flatten``: one self-contained layer with
    the same composed content. Raises :class:`UsageError` (nothing done) for an output path that
    cannot be written or would replace input data, :class:`InputError` on invalid input or recipe.
    """
    from hairtool.bake import bake as run_bake
    from hairtool.bake import recipe_images
    from hairtool.recipe import load_recipe, recipe_to_dict
    from hairtool.usd import compose
    from hairtool.usd.output import OutputSet, check_output_path
    from hairtool.usd.read import open_stage

    stages = stages or Stages(show=False)
    out = check_output_path(output)
    report = Report("bake", os.fspath(path), output=os.fspath(output))
    _check_not_input(out, [path])
    with stages.stage("recipe", "reading the recipe"):
        recipe = load_recipe(recipe_path, overrides or {})
    source = open_stage(path)
    compose.check_not_a_bake(source, os.fspath(path))
    groom, findings = load(path, guides, scalp, strict=strict, stages=stages)
    _describe(report, groom)
    report.findings = findings
    if groom.scalp is None:
        raise InputError(f"{os.fspath(path)}: has no scalp Mesh to grow children on (name one with --scalp)")
    root = compose.hairtool_root(source, groom.guides.group_names, recipe.output.prim)
    compose.check_free(source, os.fspath(path), root, "output.prim")
    new_primvars = ("primvars:hairtool:density", "primvars:hairtool:combination")
    compose.check_free_attributes(source, os.fspath(path), groom.scalp.mesh_names, new_primvars)
    images = _read_images(recipe_images(recipe))
    with stages.stage("bake", f"baking {recipe.children.count or 'density-derived'} children"):
        baked = run_bake(groom, recipe, images)
    for name, seconds in baked.timings.items():
        stages.timings[f"bake.{name}"] = seconds
    report.findings += _empty_groups(os.fspath(path), groom, baked)
    if strict:
        from hairtool.validate import raise_on_errors

        raise_on_errors(os.fspath(path), report.findings, strict=True)
    recorded = recipe_to_dict(recipe)
    baked = type(baked)(**{**baked.__dict__, "recipe": recorded})

    from hairtool.interpolate import Interpolator
    from hairtool.usd.bake_io import write_bake
    from hairtool.usd.hair_io import write_hair
    from hairtool.usd.output import new_layer_stage

    interpolator = Interpolator(baked, groom.guides, recorded, groom.meters_per_unit)
    levels, chunk_children = _hair_levels(
        interpolator, stages, f"interpolating {baked.num_children} children"
    )
    report.counts["levels"] = _level_counts(interpolator)
    face_counts = compose.face_counts(source, groom.scalp.mesh_names)
    guide_names, scalp_names = list(groom.guides.group_names), list(groom.scalp.mesh_names)

    with OutputSet(out) as files:
        maps = []
        if groom.scalp.uvs is not None:
            with stages.stage("maps", "writing the baked maps"):
                units = f"hairs per {_unit_name(groom.meters_per_unit)}^2"
                for name, values, unit in (
                    ("density", baked.density, units),
                    ("combination", baked.combination_face, "0 multi-strand, 1 clump"),
                ):
                    metadata = {
                        "hairtool:units": unit,
                        "hairtool:map": name,
                        "hairtool:source": os.fspath(path),
                    }
                    _write_uv_map(
                        files.companion(f"{name}.exr"),
                        groom.scalp,
                        values,
                        recipe.density.map_resolution,
                        metadata,
                    )
                    maps.append(name)
        with _write_stage(stages, f"writing {out}"), new_layer_stage(files.layer_path) as stage:
            compose.sublayer_inputs(stage.GetRootLayer(), [os.fspath(path)], files.folder)
            compose.stage_metadata(stage, groom.up_axis, groom.meters_per_unit, root)
            compose.define_root(stage, root)
            bake_prim = write_bake(stage, root, baked, guide_names, scalp_names, hair_root=f"{root}/hair")
            hair = write_hair(
                stage,
                root,
                levels,
                recorded["output"]["curve_type"],
                chunk_children=chunk_children,
                files=files,
            )
            compose.author_face_primvars(
                stage,
                groom.scalp,
                {"hairtool:density": baked.density, "hairtool:combination": baked.combination_face},
                face_counts,
            )
            compose.author_guide_purpose(stage, source, guide_names)
            files.finish()
            compose.set_assets(
                stage, bake_prim, {f"hairtool:bake:{n}Map": files.asset(f"{n}.exr") for n in maps}
            )
            compose.set_layer_data(stage.GetRootLayer(), files.layer_data())
            report.written = [root, bake_prim, *hair]
        if flatten:
            with stages.stage("flatten", "flattening the output"):
                compose.flatten(files.layer_path, files.folder)
    report.counts["hair_layers"] = sum(1 for n in files.companions if n.endswith(".usdc"))
    report.written += files.written
    report.counts["children"] = baked.num_children
    report.counts["clumps"] = int(len(baked.clump_position))
    report.timings = stages.report_timings()
    return report


def _check_not_input(output: str, inputs: Sequence) -> None:
    """Exit 2 where the output would replace one of the inputs (it composes over them)."""
    for path in inputs:
        if path is not None and os.path.abspath(os.fspath(path)) == output:
            raise UsageError(f"-o {output}: is the input file; name another output")


def _read_images(names: Sequence[str]) -> dict[str, np.ndarray]:
    """The images a recipe names, read at the I/O edge (the bake reads no files)."""
    from hairtool.image import read_image

    return {name: read_image(name) for name in names}


def _empty_groups(file: str, groom: Groom, baked) -> list[Finding]:
    """A warning per guide group that got no children (its roots off every scalp mesh)."""
    counts = np.bincount(np.asarray(baked.group, np.int64), minlength=len(groom.guides.group_names))
    out = []
    for g, name in enumerate(groom.guides.group_names):
        if counts[g] == 0:
            out.append(
                Finding(
                    WARNING,
                    "group-without-children",
                    name,
                    None,
                    "got no children: no scalp triangle near its guide roots grows hair (are its roots on "
                    "another mesh? name it with --scalp too, or check the density source and masks)",
                    file=file,
                )
            )
    return out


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
    flatten: bool = False,
    stages: Stages | None = None,
) -> Report:
    """Re-apply the bake data stored in ``baked`` to the guides of ``posed`` (default: the rest pose).

    Every time sample of the posed guides gives a time sample of the output points, with the
    same strands, in the same order, at every frame. The posed file must hold the baked guide
    prims (same paths and vertex counts). The output is a layer composed over ``posed`` (or over
    ``baked`` without it) holding the hair at the bake's hair path (README, "Output").
    """
    from hairtool.interpolate import Interpolator
    from hairtool.usd import compose, read_guide_points
    from hairtool.usd.hair_io import write_hair
    from hairtool.usd.output import OutputSet, check_output_path, new_layer_stage

    stages = stages or Stages(show=False)
    out = check_output_path(output)
    file = os.fspath(baked)
    _check_not_input(out, [baked, posed])
    report = Report("interpolate", file, output=os.fspath(output))
    with stages.stage("read_bake", f"reading the bake in {file}"):
        baked_data, guide_paths, scalp_paths, root = _read_bake_file(file)
    groom, findings = load(file, guide_paths, scalp_paths, stages=stages)
    _check_bake_guides(file, baked_data, groom, guide_paths, root)
    _describe(report, groom)
    report.findings = findings
    by_time = None
    guides = groom.guides
    base = file
    if posed is not None:
        posed_file = os.fspath(posed)
        base = posed_file
        with stages.stage("read_pose", f"reading guides from {posed_file}"):
            try:
                pose, pose_findings = load(posed_file, guide_paths, (), stages=stages)
            except UsageError as exc:  # the bake's guide prims, not the user's: bad input
                raise InputError(
                    f"{posed_file}: does not hold the guide prims the bake in {file} was made from "
                    f"({', '.join(guide_paths)}): {str(exc).split(': ', 2)[-1]}"
                ) from None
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
            from hairtool.usd.read import open_stage

            compose.check_free(open_stage(posed_file), posed_file, root, "the bake's hair prim")
        report.counts["frames"] = len(by_time) if by_time else 1
    interpolator = Interpolator(baked_data, groom.guides, baked_data.recipe, groom.meters_per_unit)
    pose = guides.points if by_time is None and guides is not groom.guides else None
    levels, chunk_children = _hair_levels(interpolator, stages, "interpolating", by_time, pose)
    report.counts["levels"] = _level_counts(interpolator)

    with OutputSet(out) as files:
        with _write_stage(stages, f"writing {out}"), new_layer_stage(files.layer_path) as stage:
            compose.sublayer_inputs(stage.GetRootLayer(), [base], files.folder)
            compose.stage_metadata(stage, groom.up_axis, groom.meters_per_unit, root)
            compose.define_root(stage, root)
            hair = write_hair(
                stage,
                root,
                levels,
                baked_data.recipe["output"]["curve_type"],
                chunk_children=chunk_children,
                files=files,
            )
            if by_time:
                compose.time_range(stage, min(by_time), max(by_time))
            files.finish()
            compose.set_layer_data(stage.GetRootLayer(), files.layer_data())
            report.written = hair
        if flatten:
            with stages.stage("flatten", "flattening the output"):
                compose.flatten(files.layer_path, files.folder)
    report.counts["hair_layers"] = sum(1 for n in files.companions if n.endswith(".usdc"))
    report.written += files.written
    report.timings = stages.report_timings()
    return report


def simulate(
    path: str | os.PathLike,
    output: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    frames: Sequence[float] | None = None,
    recipe_path: str | os.PathLike | None = None,
    overrides: dict | None = None,
    stages: Stages | None = None,
):
    """Simulate the guides of ``path`` (a groom or a bake output) with the effects its scene declares
    and write ``output``, a layer over it with time samples of the guides' points (``hairtool simulate``;
    :func:`hairtool.simulate.simulate`, docs/simulate.md). ``frames``: evenly spaced time codes
    (default: the stage's time range). Returns a report whose ``plan`` lists every effect and why."""
    from hairtool.simulate import simulate as run

    return run(
        path,
        output,
        guides,
        scalp,
        frames=frames,
        recipe_path=recipe_path,
        overrides=overrides,
        stages=stages,
    )


def _read_bake_file(file: str):
    """(bake, guide prims, scalp prims, hairtool's prim) of a bake output."""
    from hairtool.usd.bake_io import hairtool_prim_of, read_bake
    from hairtool.usd.read import open_stage

    stage = open_stage(file)
    baked, guide_paths, scalp_paths = read_bake(stage, file)
    return baked, guide_paths, scalp_paths, hairtool_prim_of(stage, file)


def _check_bake_guides(file: str, baked, groom: Groom, guide_paths: Sequence[str], root: str = "") -> None:
    """Exit 3 where the guides a bake names are not the guides it was made for (naming the bake
    prim and the guide prims)."""
    bake_prim = f"{root}/bake" if root else "the bake"
    if groom.guides.num_curves != len(baked.guide_valid):
        raise InputError(
            f"{file}:{bake_prim}: was made for {len(baked.guide_valid)} guides but its guide prims "
            f"({', '.join(guide_paths)}) now hold {groom.guides.num_curves} curves: the guides were "
            "changed after the bake; bake again"
        )
    if len(baked.guide_root_normal) != groom.guides.num_curves:
        raise InputError(
            f"{file}:{bake_prim}.hairtool:bake:guideRootNormals: has {len(baked.guide_root_normal)} "
            f"entries for {groom.guides.num_curves} guides ({', '.join(guide_paths)}): broken bake data"
        )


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
    from hairtool.lod import HairLevel, LevelSource, level_primvars, plan_levels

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


def _settings_layers(settings, labels, **options):
    """(base PreviewSettings or None, settings layers) of a preview call: ``settings`` (a mapping of
    setting values, or a PreviewSettings used as the base), then the keyword options given (not
    None); one setting in both is a UsageError naming each."""
    from hairtool.preview.scene import PreviewSettings, SettingsLayer

    labels = dict(labels or {})
    options = {k: (tuple(v) if k == "aovs" else v) for k, v in options.items() if v is not None}
    base = settings if isinstance(settings, PreviewSettings) else None
    given = {} if base is not None or settings is None else dict(settings)
    for name in sorted(set(options) & set(given)):
        first = labels.get(name, f"{name}={options[name]!r}")
        raise UsageError(f"{first} and settings {name}={given[name]!r} both set {name}: give one")
    layers = [
        SettingsLayer(given, labels=labels, source="settings"),
        SettingsLayer(options, labels=labels, source="argument"),
    ]
    return base, [layer for layer in layers if layer.values]


def preview_frames(
    scene: str | os.PathLike,
    output: str | os.PathLike,
    frames,
    *,
    guides: str | os.PathLike | None = None,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    samples: int | None = None,
    aovs: Sequence[str] | None = None,
    settings=None,
    labels: dict[str, str] | None = None,
    device: str = "auto",
    progress=None,
    framing_frame: float | None = None,
) -> dict:
    """Render ``frames`` (USD time codes) of SCENE as ``hairtool preview --frames`` does, one image per
    frame (``out.####.png``: :func:`hairtool.preview.frames.frame_paths`), from the posed guides of
    ``guides`` (POSED.usd; else the stage's own) and the stored bake, no USD hair written; returns
    the ``--json`` report (per-frame stage times, frames per second). Options as :func:`preview`;
    ``progress(done, total)`` is called after each frame; ``framing_frame``: the frame the automatic
    camera frames (default the first; :func:`hairtool.farm.preview_frames` passes the range's)."""
    from hairtool.preview.frames import preview_frames as run

    base, layers = _settings_layers(settings, labels, resolution=resolution, samples=samples, aovs=aovs)
    return run(
        scene,
        output,
        frames,
        guides=guides,
        camera=camera,
        hair=hair,
        settings=base,
        layers=layers,
        device=device,
        progress=progress,
        framing_frame=framing_frame,
    )


def preview(
    scene: str | os.PathLike,
    output: str | os.PathLike | None = None,
    *,
    camera: str | None = None,
    hair: str | None = None,
    resolution: tuple[int, int] | None = None,
    samples: int | None = None,
    frame: float | None = None,
    aovs: Sequence[str] | None = None,
    view: str | None = None,
    turntable: int | None = None,
    settings=None,
    labels: dict[str, str] | None = None,
    image: bool = True,
    device: str = "auto",
) -> tuple[np.ndarray | None, dict]:
    """Render SCENE as ``hairtool preview`` does; returns (image, report), writing a file only where
    ``output`` is given (``.png`` or ``.exr``; a turntable writes ``<stem>_0000<suffix>``, ...).

    The options are the command's (docs/preview.md): ``camera``, ``hair``, ``resolution`` (width,
    height), ``samples``, ``frame``, ``aovs`` (``("depth", "shadow")``), ``view`` (``"front"``,
    ``"back"``, ``"left"``, ``"right"``, ``"top"``, ``"three-quarter"``), ``turntable`` (N images),
    and ``settings``: any other preview settings by name (``{"hair_opacity": 0.6}``, what ``--set``
    gives), or a complete :class:`~hairtool.preview.scene.PreviewSettings` used as it is. Settings
    come from these arguments, over the ``[preview]`` section of the recipe the rendered bake
    recorded, over the defaults; ``resolution`` over the stage's ``UsdRender.Settings`` over the
    recipe. Every value is checked (a UsageError names it; ``labels`` maps a setting to the name an
    error gives it, as the CLI's ``--resolution 100000x100000``). An option given both as an
    argument and in ``settings`` is a UsageError.

    ``image``: (H, W, C) float32 (N, H, W, C for a turntable), linear RGB premultiplied by A, A the
    coverage, then the AOV channels asked for (``report["channels"]``), as the EXR holds them
    whatever the output format; None with ``image=False`` (frames are written and dropped).
    ``device``: "auto" (the GPU where numba-cuda finds one, else the CPU), "cpu" or "cuda" (a
    UsageError without a usable GPU); ``report["device"]`` says which ran and why.
    ``report`` is the ``--json`` object: camera, facing direction, lights, hair, passes, timings,
    notes (``note:`` thin hair, ``warning:`` what the preview ignores).
    """
    from hairtool.preview.render import preview_image

    base, layers = _settings_layers(
        settings, labels, resolution=resolution, samples=samples, aovs=aovs, view=view, turntable=turntable
    )
    return preview_image(
        scene,
        output,
        camera=camera,
        hair=hair,
        settings=base,
        frame=frame,
        layers=layers,
        keep_image=image,
        device=device,
    )
