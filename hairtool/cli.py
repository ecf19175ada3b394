"""The ``hairtool`` command line (click). Exit codes: see :mod:`hairtool.errors` and README."""

from __future__ import annotations

import functools
import json
import sys
import traceback

import click
from rich.console import Console

from hairtool import __version__, prefetch
from hairtool.errors import EXIT_INTERNAL, EXIT_INVALID_INPUT, EXIT_OK, EXIT_USAGE, HairtoolError
from hairtool.progress import Stages

_err = Console(stderr=True, highlight=False, soft_wrap=True, emoji=False)
_out = Console(highlight=False, soft_wrap=True, emoji=False)


def _common(func):
    """--json and --quiet on every command, and one place that maps exceptions to exit codes."""

    @click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout.")
    @click.option(
        "--quiet", "-q", is_flag=True, help="No progress and no human output (errors still go to stderr)."
    )
    @functools.wraps(func)
    def wrapper(*args, as_json: bool, quiet: bool, **kwargs):
        stages = Stages(show=not (quiet or as_json))
        try:
            with stages:
                report, exit_code = func(*args, stages=stages, as_json=as_json, quiet=quiet, **kwargs)
        except HairtoolError as exc:
            _fail(str(exc), exc.exit_code, as_json, getattr(exc, "issues", []))
        except (click.exceptions.Exit, click.ClickException):
            raise
        except OSError as exc:  # a path (or address) the user gave that cannot be used: their mistake
            reason = exc.strerror or str(exc)
            _fail(f"{exc.filename}: {reason}" if exc.filename else reason, EXIT_USAGE, as_json, [])
        except Exception as exc:  # internal error: show where, exit 1
            _err.print(traceback.format_exc(), markup=False)
            _fail(f"internal error: {type(exc).__name__}: {exc}", EXIT_INTERNAL, as_json, [])
        if as_json:
            print(json.dumps(report.to_json()))
        sys.exit(exit_code)

    return wrapper


def _fail(message: str, code: int, as_json: bool, issues: list) -> None:
    _err.print(f"hairtool: {message}", markup=False)
    if as_json:
        print(
            json.dumps(
                {"ok": False, "exit_code": code, "error": message, "findings": [f.to_json() for f in issues]}
            )
        )
    sys.exit(code)


def _print_findings(report, quiet: bool, strict: bool = False) -> None:
    """Every finding on stdout; when quiet (-q, --json), only those that fail the command (errors, and
    warnings with ``strict``), on stderr, one line each: errors still go to stderr."""
    if quiet:
        from hairtool.validate import failing

        for f in failing(report.findings, strict):
            _err.print(f"hairtool: {f}", markup=False, emoji=False)
        return
    for f in report.findings:
        style = {"error": "red", "warning": "yellow"}.get(f.severity, "dim")
        _out.print(f"[{style}]{f.severity}[/{style}]: ", end="")
        _out.print(str(f).split(": ", 1)[1], markup=False, emoji=False)


def _prims_options(func):
    func = click.option(
        "--scalp",
        "scalp",
        multiple=True,
        metavar="PRIM",
        help="Mesh prim of the scalp (repeatable; a parent selects all meshes below it).",
    )(func)
    func = click.option(
        "--guides",
        "guides",
        multiple=True,
        metavar="PRIM",
        help="BasisCurves prim of the guides (repeatable; a parent selects all curves below it).",
    )(func)
    return func


class _Group(click.Group):
    """click's group, but a command-line mistake click itself catches (a bad flag value, a missing
    argument) also answers ``--json`` with a JSON object on stdout, as every other error does."""

    def main(self, args=None, *rest, standalone_mode: bool = True, **kwargs):
        argv = list(sys.argv[1:] if args is None else args)
        try:
            return super().main(argv, *rest, standalone_mode=False, **kwargs)
        except click.ClickException as exc:
            exc.show()
            if "--json" in argv:
                print(json.dumps({"ok": False, "exit_code": exc.exit_code, "error": exc.format_message()}))
            sys.exit(exc.exit_code)
        except click.exceptions.Abort:
            _err.print("Aborted!", markup=False)
            sys.exit(1)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hairtool")
def main() -> None:
    """hairtool: guide hair in USD -> bake -> interpolated hair in USD -> preview.

    Exit codes: 0 success, 1 internal error, 2 usage error, 3 invalid input (nothing written).
    """


@main.command()
@click.argument("groom", type=click.Path(dir_okay=False))
@_prims_options
@click.option("--strict", is_flag=True, help="Warnings fail too (exit 3).")
@_common
def validate(groom, guides, scalp, strict, stages, as_json, quiet):
    """Check GROOM.usd: counts, sizes, NaN/inf, vertices per basis, zero-length and duplicated
    strands, roots off or inside the scalp, degenerate scalp triangles.

    With no --guides/--scalp, every BasisCurves prim is checked against every Mesh.
    Exits 3 on errors (and on warnings with --strict).
    """
    from rich.markup import escape

    from hairtool import api
    from hairtool.validate import plural

    report = api.validate(groom, guides, scalp, strict=strict, stages=stages)
    _print_findings(report, quiet or as_json, strict=strict)
    if not (quiet or as_json):
        c = report.counts
        verdict = "[green]ok[/green]" if report.ok else "[red]FAILED[/red]"
        read = (
            f"; {c['curves']} curves, {c['points']} points in {len(report.guides)} prims, "
            f"scalp {c['scalp_triangles']} triangles"
            if c
            else ""
        )
        counted = f"{plural(len(report.errors), 'error')}, {plural(len(report.warnings), 'warning')}"
        _out.print(f"{escape(groom)}: {verdict}: {counted}{escape(read)}", emoji=False)
    return report, EXIT_OK if report.ok else EXIT_INVALID_INPUT


@main.command()
@click.argument("groom", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False), help="OUT.usda / .usdc / .usd"
)
@_prims_options
@click.option("--strict", is_flag=True, help="Warnings fail too (exit 3, nothing written).")
@click.option(
    "--units", "meters_per_unit", type=float, help="Convert to this metersPerUnit (e.g. 0.01 for cm)."
)
@click.option("--up-axis", type=click.Choice(["Y", "Z"]), help="Convert to this up axis.")
@_common
def convert(groom, output, guides, scalp, strict, meters_per_unit, up_axis, stages, as_json, quiet):
    """Read and validate GROOM.usd, then write it back normalized to OUTPUT.

    Curves come out nonperiodic with vertex widths (diameters) and extent, the scalp as
    triangles with faceVarying st and normals; time samples are kept.
    """
    from hairtool import api

    report = api.convert(
        groom,
        output,
        guides,
        scalp,
        strict=strict,
        meters_per_unit=meters_per_unit,
        up_axis=up_axis,
        stages=stages,
    )
    _print_findings(report, quiet or as_json)
    if not (quiet or as_json):
        c = report.counts
        _out.print(
            f"wrote {output}: {c['curves']} curves, {c['points']} points "
            f"({', '.join(report.written)}) in {report.total_seconds:.2f} s"
        )
    return report, EXIT_OK


_FARM_OPTIONS = (
    click.option(
        "--scheduler",
        metavar="ADDRESS|local",
        help="Run the tasks on Dask distributed: a scheduler address, or 'local' for a LocalCluster.",
    ),
    click.option("--workers", type=int, help="Workers of a --scheduler local cluster (default 2)."),
)


def _check_farm_flags(scheduler: str | None, workers: int | None) -> int:
    """The worker count of a local cluster (2 by default); --workers without one is exit 2."""
    from hairtool.errors import UsageError

    if workers is not None and scheduler != "local":
        raise UsageError(
            f"--workers {workers}: sets the size of a --scheduler local cluster; with "
            f"{'--scheduler ' + scheduler if scheduler else 'no --scheduler'} it would do nothing"
        )
    if workers is not None and workers < 1:
        raise UsageError(f"--workers {workers}: must be at least 1")
    return 2 if workers is None else workers


def _farm_options(func):
    for option in reversed(_FARM_OPTIONS):
        func = option(func)
    return func


def _progress_printer(what: str, show: bool):
    if not show:
        return None
    return lambda done, total: _err.print(f"{what}: {done}/{total} tasks done", markup=False)


@main.command()
@click.argument("groom", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(),
    help="OUT.usda / .usdc / .usd (a folder for several grooms)",
)
@_farm_options
@click.option(
    "--recipe", "recipe_path", type=click.Path(dir_okay=False), help="Recipe TOML (defaults otherwise)."
)
@click.option("--children", type=int, help="Number of children (recipe [children].count).")
@click.option("--seed", type=int, help="Random seed (recipe [children].seed).")
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override any recipe field, value in TOML syntax (e.g. --set deviations.amplitude=0.05).",
)
@_prims_options
@click.option("--strict", is_flag=True, help="Warnings fail too (exit 3, nothing written).")
@click.option(
    "--flatten", is_flag=True, help="Write one self-contained layer instead of one composed over GROOM."
)
@_common
def bake(
    groom,
    output,
    scheduler,
    workers,
    recipe_path,
    children,
    seed,
    settings,
    guides,
    scalp,
    strict,
    flatten,
    stages,
    as_json,
    quiet,
):
    """Bake GROOM.usd: density map, child roots, multi-strand weights, clumps, deviations, widths,
    then interpolate the final hair (every LOD level) and write it all.

    Writes OUTPUT, a layer that sublayers GROOM (the artist's data, untouched) and adds hairtool's
    prim (output.prim, default <default prim>/hairtool) with the bake data (bake) and the hair
    (hair/lod*), plus the density primvars on the scalp and purpose "guide" on the guides; its
    companion files (the EXR maps where the scalp has UVs, chunk layers of levels of more than
    output.chunk_children strands) go to OUTPUT_data/. --flatten: one self-contained layer.

    Several grooms (or a quoted glob): OUTPUT is a folder, one task per groom (on Dask with
    --scheduler), a summary of each at the end; a failed groom does not stop the others, and
    the exit code is 3 if any failed. Outputs are OUTPUT/<name>.usdc; grooms of the same file name
    mirror their path below the grooms' common folder (chars/a/groom.usda -> OUTPUT/a/groom.usdc).
    """
    import glob

    from hairtool import api
    from hairtool.errors import UsageError
    from hairtool.recipe import parse_set_option

    workers = _check_farm_flags(scheduler, workers)
    overrides = dict(parse_set_option(text) for text in settings)
    for flag, key, value in (("--children", "children.count", children), ("--seed", "children.seed", seed)):
        if value is None:
            continue
        if key in overrides:
            raise UsageError(f"{flag} {value} and --set {key}={overrides[key]!r}: give one of them")
        overrides[key] = value
    files = []
    for pattern in groom:
        matched = glob.glob(pattern) if glob.has_magic(pattern) else [pattern]
        if not matched:
            raise UsageError(f"{pattern}: matches no file")
        files += matched
    files = sorted(set(files))
    many = len(files) != 1 or glob.has_magic(groom[0])
    if scheduler and not many:
        raise UsageError(
            f"--scheduler {scheduler}: runs several grooms (OUTPUT a folder) as tasks; "
            f"bake one groom without it"
        )
    if many:
        from hairtool import farm

        options = dict(
            guides=guides,
            scalp=scalp,
            recipe_path=recipe_path,
            overrides=overrides,
            strict=strict,
            flatten=flatten,
        )
        report = farm.bake_many(
            files,
            output,
            scheduler=scheduler,
            workers=workers,
            options=options,
            progress=_progress_printer("bake", not (quiet or as_json)),
        )
        if not (quiet or as_json):
            for r in report.chunks:
                _out.print(
                    f"ok      {r['groom']}: {r['children']} children -> {r['output']} ({r['seconds']} s)"
                )
            for r in report.failed:
                _out.print(f"FAILED  {r['groom']}: {r['error']}", markup=False)
            _out.print(f"{len(report.chunks)} baked, {len(report.failed)} failed, in {report.seconds:.2f} s")
        return report, EXIT_OK if report.ok else EXIT_INVALID_INPUT
    groom = files[0]
    prefetch.start("bake")  # an empty cache: a second core compiles kernels ahead (hairtool/prefetch.py)
    report = api.bake(
        groom,
        output,
        guides,
        scalp,
        recipe_path=recipe_path,
        overrides=overrides,
        strict=strict,
        flatten=flatten,
        stages=stages,
    )
    _print_findings(report, quiet or as_json)
    if not (quiet or as_json):
        c = report.counts
        _out.print(
            f"wrote {', '.join([output] + [w for w in report.written if w.endswith('.exr')])}: "
            f"{c['children']} children, {c['clumps']} clumps from {c['curves']} guides "
            f"in {report.total_seconds:.2f} s"
        )
    return report, EXIT_OK


@main.command()
@click.argument("baked", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False), help="OUT.usda / .usdc / .usd"
)
@click.option(
    "--guides",
    "posed",
    type=click.Path(dir_okay=False),
    help="POSED.usd holding the baked guide prims in a new pose (time samples give frames).",
)
@click.option(
    "--frames", metavar="FIRST-LAST", help="Frames to interpolate in chunks, stitched with value clips."
)
@click.option("--chunk", type=int, help="Frames per task (with --frames; default 24).")
@click.option(
    "--resume", is_flag=True, help="Skip the chunks whose layer is already written (with --frames)."
)
@_farm_options
@click.option(
    "--flatten", is_flag=True, help="Write one self-contained layer instead of one composed over its input."
)
@_common
def interpolate(
    baked, output, posed, frames, chunk, resume, scheduler, workers, flatten, stages, as_json, quiet
):
    """Re-apply the bake data in BAKED.usd to new guide poses, without re-baking.

    OUTPUT composes over POSED.usd (over BAKED.usd without --guides) and holds the hair at the
    bake's hair prim. Animated (time-sampled) guides give time-sampled hair: every frame, same
    strands, same order.
    With --frames, the range is split into chunks of --chunk frames, one task each (in this process,
    or on Dask with --scheduler), each writing one layer under OUTPUT_clips/, stitched into OUTPUT
    with USD value clips; --resume re-runs only the missing chunks.
    """
    from hairtool import api
    from hairtool.errors import UsageError

    if not frames:
        given = [
            flag
            for flag, on in (
                ("--chunk", chunk is not None),
                ("--resume", resume),
                ("--scheduler", scheduler),
                ("--workers", workers is not None),
            )
            if on
        ]
        if given:
            raise UsageError(
                f"{', '.join(given)}: only with --frames (the farm form); without it, leave them out"
            )
    workers = _check_farm_flags(scheduler, workers)
    chunk = 24 if chunk is None else chunk
    if frames:
        from hairtool import farm

        if posed is None:
            raise click.UsageError("--frames needs --guides POSED.usd (the animated guides)")
        report = farm.interpolate_frames(
            baked,
            posed,
            output,
            farm.parse_frames(frames),
            chunk=chunk,
            scheduler=scheduler,
            workers=workers,
            resume=resume,
            progress=_progress_printer("interpolate", not (quiet or as_json)),
            flatten=flatten,
        )
        if not (quiet or as_json):
            for r in report.failed:
                _out.print(f"FAILED chunk {r['chunk']}: {r['error']}", markup=False)
            _out.print(
                f"{'wrote ' + output if report.ok else 'did not stitch ' + output}: {len(report.chunks)} "
                f"chunks run, {len(report.skipped)} skipped, {len(report.failed)} failed, "
                f"{report.workers} worker(s), {report.seconds:.2f} s ({report.per_frame_seconds:.3f} s/frame)"
            )
        return report, EXIT_OK if report.ok else EXIT_INTERNAL
    report = api.interpolate(baked, output, posed, flatten=flatten, stages=stages)
    _print_findings(report, quiet or as_json)
    if not (quiet or as_json):
        levels = ", ".join(f"{lv['strands']} strands" for lv in report.counts["levels"])
        frames = report.counts.get("frames", 1)
        _out.print(f"wrote {output}: {levels} x {frames} frame(s) in {report.total_seconds:.2f} s")
    return report, EXIT_OK


@main.command()
@click.argument("groom", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--output", required=True, type=click.Path(dir_okay=False), help="SIM.usda / .usdc / .usd"
)
@click.option(
    "--frames",
    metavar="FIRST-LAST",
    help="Frames to simulate, evenly spaced (FIRST-LAST, FIRST-LASTxSTEP; default: the stage's time range).",
)
@click.option(
    "--recipe",
    "recipe_path",
    type=click.Path(dir_okay=False),
    help="Recipe TOML ([simulate]; defaults otherwise).",
)
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override any recipe field, value in TOML syntax (e.g. --set simulate.damping=2.0).",
)
@_prims_options
@_common
def simulate(groom, output, frames, recipe_path, settings, guides, scalp, stages, as_json, quiet):
    """Simulate the guides of GROOM.usd (or of a bake output) with the effects its scene declares,
    and only those: gravity from a UsdPhysics.Scene, colliders from prims with UsdPhysics.CollisionAPI
    (Sphere, Capsule, Cube, Plane, Mesh), wind from prims with HairtoolWindAPI; the strand material from
    HairtoolStrandMaterialAPI on the guides over the recipe's [simulate] (docs/simulate.md).

    Each guide root is bound to its scalp triangle at the first frame and follows the scalp's animation.
    Writes OUTPUT, a layer over GROOM with time samples of the guides' points, velocities and extent;
    `hairtool interpolate BAKED --guides OUTPUT --frames ...` takes it. --json lists the plan: every
    effect found, used or left out, and why.
    """
    from hairtool import api, farm
    from hairtool.recipe import parse_set_option

    overrides = dict(parse_set_option(text) for text in settings)
    report = api.simulate(
        groom,
        output,
        guides,
        scalp,
        frames=farm.parse_frames(frames) if frames else None,
        recipe_path=recipe_path,
        overrides=overrides,
        stages=stages,
    )
    _print_findings(report, quiet or as_json)
    if not (quiet or as_json):
        for entry in report.plan:
            if entry["effect"] != "material":
                mark = "ran    " if entry["ran"] else "skipped"
                _out.print(f"{mark} {entry['effect']} {entry['prim'] or ''}: {entry['why']}", markup=False)
        c = report.counts
        _out.print(
            f"wrote {output}: {c['strands']} guides x {c['frames']} frames ({report.frames[0]:g}-"
            f"{report.frames[-1]:g} at {report.fps:g} fps), effects: "
            f"{', '.join(report.effects_used) or 'none'}, in {report.total_seconds:.2f} s",
            markup=False,
        )
    return report, EXIT_OK


@main.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="IMAGE.png or IMAGE.exr")
@click.option(
    "--camera", metavar="PRIM", help="Camera prim (default: the render settings' or only camera, else auto)."
)
@click.option(
    "--hair",
    metavar="PRIM",
    help="Hair to render: curves, LOD root, bake or a parent (default: final hair, else bakes, else curves).",
)
@click.option(
    "--resolution",
    metavar="WxH",
    help="Image size, 1..16384 a side (default: UsdRender.Settings, else the bake's recipe, else 960x540).",
)
@click.option(
    "--samples",
    type=int,
    help="Supersamples per pixel side (n x n, 1..8; default: the bake's recipe, else 2).",
)
@click.option(
    "--frame",
    type=float,
    metavar="F",
    help="USD time code, within the stage's time samples (default: the default time, else the earliest).",
)
@click.option(
    "--view",
    type=click.Choice(["front", "back", "left", "right", "top", "three-quarter"]),
    help="Automatic camera from this side of the groom (relative to the way it faces and the up axis).",
)
@click.option(
    "--turntable",
    type=int,
    metavar="N",
    help="N images of an orbit around the up axis: IMAGE_0000.png ... IMAGE_{N-1}.png (1..3600).",
)
@click.option(
    "--aov",
    "aovs",
    multiple=True,
    metavar="NAME[,NAME]",
    help="Extra EXR channels (repeatable or comma-separated): depth (Z), shadow. EXR output only.",
)
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="KEY=VALUE",
    help="Any preview setting (e.g. --set shadow_taps=36, --set hair_opacity=0.6), value in TOML syntax.",
)
@click.option(
    "--device",
    type=click.Choice(["auto", "cpu", "cuda"]),
    default="auto",
    show_default=True,
    help="cuda: the GPU renderer (pip install 'hairtool[cuda]'); auto: the GPU where one is usable, else "
    "the CPU (--json says which ran and why).",
)
@click.option(
    "--frames",
    metavar="FIRST-LAST",
    help="Render these frames (FIRST-LAST, FIRST-LASTxSTEP or a comma list) to OUT.####.png|exr, one image "
    "each (the # run is the zero-padded frame number).",
)
@click.option(
    "--guides",
    "posed",
    type=click.Path(dir_okay=False),
    help="With --frames: POSED.usd holding the bake's guide prims in new poses (time samples), "
    "interpolated with the stored bake at every frame (no USD hair written).",
)
@click.option("--chunk", type=int, help="With --frames and --scheduler: frames per task (default 24).")
@_farm_options
@_common
def preview(
    scene,
    output,
    camera,
    hair,
    resolution,
    samples,
    frame,
    view,
    turntable,
    aovs,
    settings,
    device,
    frames,
    posed,
    chunk,
    scheduler,
    workers,
    stages,
    as_json,
    quiet,
):
    """Render SCENE.usd (a bake output, or any stage with curves) with the numba rasterizer:
    camera-facing ribbons, Kajiya-Kay with two shifted highlights, tangent jitter, shadow maps with
    PCF (absorption-weighted for translucent hair), SSAA and depth-ordered blending.

    Hair: the final hair if the stage has it, else the guides + bake data interpolated on the fly,
    else every BasisCurves prim of purpose default or render as it is (--hair picks). Settings:
    flags and --set over the bake's recorded recipe ([preview]) over the defaults. Camera: --camera,
    else the stage's, else the automatic framing from the side the groom faces (--view, --turntable).
    Only the passes the scene calls for run; --json lists them with their times.
    """
    from hairtool import api
    from hairtool.errors import UsageError
    from hairtool.preview.scene import parse_set_option

    labels = {}
    size = None
    if resolution:
        try:
            w, h = (int(v) for v in resolution.lower().split("x"))
            size = (w, h)
        except ValueError:
            raise UsageError(f"--resolution {resolution!r}: expected WIDTHxHEIGHT, e.g. 1920x1080") from None
        labels["resolution"] = f"--resolution {resolution}"
    values = {}
    for text in settings:
        key, value = parse_set_option(text)
        values[key] = value
        labels[key] = f"--set {text!r}"
    names = None
    if aovs:
        names = [a.strip().lower() for text in aovs for a in text.split(",") if a.strip()]
        labels["aovs"] = f"--aov {','.join(aovs)}"
    for flag, value in (("samples", samples), ("view", view), ("turntable", turntable)):
        if value is not None:
            labels[flag] = f"--{flag} {value}"
    if (device or "auto").lower() != "cuda":
        prefetch.start("preview")  # an empty cache: a second core compiles kernels ahead
    if frames is None:
        given = [
            flag
            for flag, v in (("--chunk", chunk), ("--scheduler", scheduler), ("--workers", workers))
            if v is not None
        ]
        if given:
            raise UsageError(f"{', '.join(given)}: only with --frames (the farm form of an animation)")
    if frames is not None or posed is not None:
        farm_form = None
        if scheduler is not None or chunk is not None:
            farm_form = (24 if chunk is None else chunk, scheduler, _check_farm_flags(scheduler, workers))
        elif workers is not None:
            _check_farm_flags(scheduler, workers)
        return _preview_frames(
            scene, output, frames, posed, frame, camera, hair, size, samples, view, turntable, names,
            values, labels, device, as_json, quiet, farm_form,
        )  # fmt: skip
    _, report = api.preview(
        scene,
        output,
        camera=camera,
        hair=hair,
        resolution=size,
        samples=samples,
        frame=frame,
        aovs=names,
        view=view,
        turntable=turntable,
        settings=values,
        labels=labels,
        image=False,
        device=device,
    )
    if not (quiet or as_json):
        for note in report.get("notes", []):
            if note.startswith(("warning:", "note:")):
                _err.print(f"hairtool: {note}", markup=False)
        passes = report.get("passes", [])
        text = ", ".join(
            f"{p['name']} {p['seconds']:.2f} s" if isinstance(p, dict) else str(p) for p in passes
        )
        if report.get("turntable"):
            frames = report["turntable"]
            what = (
                f"1 image {frames[0]['output']}"
                if len(frames) == 1
                else f"{len(frames)} images {frames[0]['output']} .. {frames[-1]['output']}"
            )
            _out.print(f"wrote {what}: the first's {text}", markup=False)
        else:
            _out.print(f"wrote {output}: {text}", markup=False)

    class _Report:
        def to_json(self):
            return {"command": "preview", "ok": True, **report}

    return _Report(), EXIT_OK


def _preview_frames(
    scene, output, frames, posed, frame, camera, hair, size, samples, view, turntable, aovs, values,
    labels, device, as_json, quiet, farm_form=None,
):  # fmt: skip
    """``preview --frames``: one image per frame (hairtool/preview/frames.py), with a progress bar;
    ``farm_form`` (chunk, scheduler, workers): the chunks as tasks (:func:`hairtool.farm.preview_frames`)."""
    from hairtool import api
    from hairtool.errors import UsageError
    from hairtool.farm import parse_frames

    if frames is None:
        raise UsageError(f"--guides {posed}: only with --frames (the frames to render from the posed guides)")
    if frame is not None:
        raise UsageError("--frame and --frames: give one frame or a range, not both")
    for flag, value in (("--view", view), ("--turntable", turntable)):
        if value is not None:
            raise UsageError(
                f"{flag} and --frames: the automatic camera of an animation frames its first frame"
            )
    wanted = parse_frames(frames)
    show = not (quiet or as_json)
    bar = None
    if show and len(wanted) > 1:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        bar = Progress(
            TextColumn("preview"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=_err,
            transient=True,
        )  # fmt: skip
        task = bar.add_task("frames", total=len(wanted))
        bar.start()
    options = {
        "guides": posed,
        "camera": camera,
        "hair": hair,
        "resolution": size,
        "samples": samples,
        "aovs": aovs,
        "settings": values,
        "labels": labels,
        "device": device,
    }
    try:
        if farm_form is not None:
            from hairtool import farm

            chunk, scheduler, workers = farm_form
            report = farm.preview_frames(
                scene, output, wanted, chunk=chunk, scheduler=scheduler, workers=workers,
                progress=(lambda done, total: bar.update(task, completed=done * len(wanted) // total))
                if bar is not None else None,
                **options,
            )  # fmt: skip
        else:
            report = api.preview_frames(
                scene,
                output,
                wanted,
                progress=(lambda done, total: bar.update(task, completed=done)) if bar is not None else None,
                **options,
            )
    finally:
        if bar is not None:
            bar.stop()
    if not report["ok"]:
        for f in report["failed"]:
            _err.print(f"hairtool: chunk {f['chunk']} (frames {f['frames'][0]:g}-{f['frames'][1]:g}) failed: "
                       f"{f['error']}", markup=False)  # fmt: skip
    if show and report["ok"]:
        for note in report.get("notes", []):
            if note.startswith(("warning:", "note:")):
                _err.print(f"hairtool: {note}", markup=False)
        files = report["output"]
        what = f"1 image {files[0]}" if len(files) == 1 else f"{len(files)} images {files[0]} .. {files[-1]}"
        fps = report["fps"]
        _out.print(
            f"wrote {what}: {report['timings']['frames']:.2f} s, {fps['end_to_end']:.2f} frames/s end to end "
            f"({fps['render']:.2f} frames/s of render, on {report['device']['ran']})",
            markup=False,
        )

    class _Report:
        def to_json(self):
            return report

    return _Report(), EXIT_OK if report["ok"] else EXIT_INTERNAL


@main.command()
@click.argument("groom", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--out",
    "out_dir",
    default="bench_report",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Folder for bench.md, bench.csv and the plots.",
)
@click.option(
    "--children", type=int, default=20000, show_default=True, help="Children per bake in the sweeps."
)
@click.option("--quick", is_flag=True, help="A small, fast sweep (2000 children, 2 rounds, 160x90 images).")
@click.option(
    "--assets",
    "assets",
    metavar="DIR",
    default=None,
    help="Folder of the real assets also measured (default: $HAIRTOOL_ASSETS, else shared/assets beside "
    "the repository; '' for none).",
)
@_common
def bench(groom, out_dir, children, quick, assets, stages, as_json, quiet):
    """What accuracy costs in time: sweep every quality knob on GROOM.usd (the bundled sample by
    default) and on the real assets found, each against its stated reference, timing the passes it
    changes; write bench.md (with the budget table and the Pareto front of the preview knobs), CSVs
    and plots."""
    import os
    import tempfile

    from hairtool.bench import DEFAULT_ASSETS, default_groom, run_bench
    from hairtool.errors import InputError, UsageError

    if groom and not os.path.isfile(groom):
        raise InputError(f"{groom}: no such file")
    if assets and not os.path.isdir(assets):
        raise UsageError(f"--assets {assets}: no such folder")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise UsageError(f"--out {out_dir}: is a file, not a folder")
    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out_dir}: cannot make the folder ({exc.strerror or exc})") from None
    with tempfile.TemporaryDirectory() as tmp:
        groom = groom or default_groom(tmp)  # the sample: the repository's file, else generated here
        rows, written = run_bench(
            groom,
            out_dir,
            children=children,
            quick=quick,
            assets=DEFAULT_ASSETS if assets is None else assets,
            stages=stages,
        )
    if not (quiet or as_json):
        with open(written[0]) as f:  # the header and the budget table; the knobs' tables are in the file
            _out.print(f.read().split("\n## Coverage", 1)[0].split("\n## Knobs", 1)[0], markup=False)
        _out.print(f"wrote {', '.join(written)}", markup=False)

    class _Report:
        def to_json(self):
            return {
                "command": "bench",
                "ok": True,
                "input": groom,
                "written": written,
                "rows": [{k: None if v != v else v for k, v in r.__dict__.items()} for r in rows],
                "timings": dict(stages.timings),
            }

    return _Report(), EXIT_OK


@main.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option(
    "--show",
    default="guides,hair,scalp,density",
    show_default=True,
    help="Layers: guides, hair, scalp, density, weights, frames, clumps (comma-separated).",
)
@click.option(
    "--color-by", type=click.Choice(["guide", "clump", "weight", "lod"]), default="guide", show_default=True
)
@click.option(
    "--screenshot", type=click.Path(dir_okay=False), help="Render off screen to this PNG instead of a window."
)
@click.option("--highlight-child", type=int, help="Highlight a child with its 3 guides and its clump.")
@click.option("--lod", type=int, default=0, show_default=True, help="LOD level of the hair to show.")
@click.option("--window-size", metavar="WxH", default="1024x768", show_default=True)
@_prims_options
@_common
def inspect(
    file, show, color_by, screenshot, highlight_child, lod, window_size, guides, scalp, stages, as_json, quiet
):
    """Look at guides, bake data and final hair in 3D (pyvista, the 'viz' extra): an interactive
    window (right-click a strand to highlight its guides and clump), or with --screenshot an
    off-screen render."""
    from hairtool.errors import UsageError
    from hairtool.inspect import run_inspect

    try:
        size = tuple(int(v) for v in window_size.lower().split("x"))
        if len(size) != 2:
            raise ValueError
    except ValueError:
        raise UsageError(f"--window-size {window_size!r}: expected WIDTHxHEIGHT, e.g. 1024x768") from None
    if not all(16 <= v <= 8192 for v in size):
        raise UsageError(f"--window-size {window_size}: each side must be 16 to 8192 pixels")
    with stages.stage("inspect", "reading and drawing"):
        report = run_inspect(
            file,
            show,
            color_by,
            screenshot,
            size,
            guides=guides,
            scalp=scalp,
            highlight_child=highlight_child,
            lod=lod,
        )
    if not (quiet or as_json) and screenshot:
        _out.print(f"wrote {screenshot}: layers {', '.join(report.get('layers', []))}", markup=False)

    class _Report:
        def to_json(self):
            return {"ok": True, **report, "timings": stages.report_timings()}

    return _Report(), EXIT_OK


@main.command()
@_common
def warmup(stages, as_json, quiet):
    """Compile (or load) the numba kernels that bake and preview use, once: bakes and previews a small
    generated groom. Run it where a farm image or environment is built, so that jobs start warm
    (numba uses its cache on machines with the same CPU: README, Running on a farm)."""
    from hairtool.warmup import warmup as run_warmup

    with stages.stage("warmup", "compiling or loading the kernels (minutes the first time)"):
        report = run_warmup()
    if not (quiet or as_json):
        for j in report["jobs"]:
            _out.print(
                f"{j['job']}: {j['seconds']:.1f} s, {j['compiled']} kernels compiled, {j['loaded']} loaded",
                markup=False,
            )
        _out.print(f"kernel cache: {', '.join(report['cache'])}", markup=False)

    class _Report:
        def to_json(self):
            return {"command": "warmup", "ok": True, **report}

    return _Report(), EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    main()
