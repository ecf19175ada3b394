"""The preview half of ``hairtool bench``: every preview knob, the coverage sweep and the budget table.

A scene is read once (:func:`subject_scene`: a bake of the groom, or a real asset's dense hair as it
is) and rendered with :func:`hairtool.preview.render.render` for each setting, so the times are the
render's own per-pass timings (``Framebuffer.timings``), never the file reading or writing.

References, all rendered here by the same CPU renderer at settings past what the knob allows:

- 16 x 16 samples per pixel: the image at twice the resolution with 8 x 8 samples, box-filtered
  2 x 2 (the regular 16 x 16 grid of the pixel exactly); the coverage reference is checked against
  the k-buffer's own and against 32 x 32 (four times the resolution);
- PCF over 1024 taps of the same disk (:func:`dense_taps`: the Vogel disk of ``pcf_taps`` without
  its cap of 36);
- a 4096 shadow map with the PCF radius and depth bias fixed in world space.

Errors are RMSE over the pixels the reference covers (alpha > 0, dilated by one pixel): of the linear
RGB composited over the background for image errors, of alpha for coverage (hair alone, without the
meshes, which are opaque and would hide the hair's coverage).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from hairtool.bench import KNOBS, SAMPLE_ASSETS, Spread, Subject, pass_spread, round_robin, timed_row

#: Image size of the sweeps: the preview's default (full run) and a small one (``--quick``).
RESOLUTION = (960, 540)
QUICK_RESOLUTION = (160, 90)

#: The presets shipped as recipes (bake keys and ``[preview]``; the other preview settings on the
#: ``#   hairtool preview ... --set KEY=VALUE`` line of the file).
PRESETS = {"draft": "preset_draft.toml", "final": "preset_final.toml"}


# --------------------------------------------------------------------------------------------- scenes


@dataclass
class PreviewSubject:
    name: str
    scene: object  # PreviewScene with its lights (the default key light where it has none)
    curves: list
    info: dict
    linear: bool  # every curve linear: the preview's samples_per_span does not apply
    what: str
    path: str = ""  # the file it was read from


def load_scene(path: str, resolution, hair: str | None, name: str, what: str) -> PreviewSubject:
    """A preview scene as ``hairtool preview`` builds it (camera, lights, meshes, hair tessellated at
    the default settings), with the curves kept to tessellate again."""
    from hairtool.curves import Basis
    from hairtool.preview import render as R
    from hairtool.preview.scene import PreviewSettings
    from hairtool.usd.scene_io import read_scene

    base = PreviewSettings(resolution=tuple(resolution))
    scene, curves, info = read_scene(path, hair=hair, settings=base)
    cameras = info.get("cameras")
    if info.get("baked"):
        curves = [*curves, *(R.interpolated_curves(b) for b in info["baked"])]
        if cameras:
            cameras = R._framed(scene, curves, info["facing"], base)
            scene = replace(scene, camera=cameras[0][1])
    sub = PreviewSubject(name, scene, list(curves), info, False, what, os.fspath(path))
    sub.linear = all(bool((np.asarray(c.basis) == int(Basis.LINEAR)).all()) for c in curves)
    sub.scene = R._with_defaults(tessellated(sub, base))
    return sub


def tessellated(sub: PreviewSubject, settings):
    """The subject's scene with its hair tessellated for ``settings`` (samples_per_span, hair_opacity)."""
    from hairtool.preview import render as R

    hair = R.hair_prims(
        sub.curves,
        settings,
        meters_per_unit=sub.scene.meters_per_unit,
        source=sub.info.get("hair_prims", ()),
        lod=sub.info.get("lod", -1),
    )
    return replace(sub.scene, hair=hair)


def subject_scene(
    s: Subject, tmp: str, children: int, quick: bool, baked: str | None = None
) -> PreviewSubject:
    """The preview scene of a subject: its dense hair as it is (``preview_hair``), else a bake of it."""
    from hairtool import api

    res = QUICK_RESOLUTION if quick else RESOLUTION
    if s.preview_hair:
        return load_scene(s.path, res, s.preview_hair, s.name, f"{s.preview_hair} as it is, with its meshes")
    count = min(children, 20000)
    if baked is None:
        baked = os.path.join(tmp, f"{s.name}_baked.usdc")
        api.bake(s.path, baked, list(s.guides), list(s.scalp), overrides={"children.count": count})
    return load_scene(baked, res, None, s.name, f"a bake of {count} children, with its meshes")


# -------------------------------------------------------------------------------------------- render


@contextlib.contextmanager
def dense_taps(taps: int) -> Iterator[None]:
    """While active, every PCF disk has ``taps`` taps (the Vogel disk of
    :func:`hairtool.kernels.shadow.pcf_taps` past its cap of 36): the converged PCF reference."""
    from hairtool.kernels import shadow

    if not taps:
        yield
        return
    original = shadow.pcf_taps

    def many(_count: int) -> np.ndarray:
        out = np.zeros((taps, 2))
        for i in range(1, taps):
            r, a = math.sqrt(i / (taps - 1)), i * shadow.GOLDEN_ANGLE
            out[i] = r * math.cos(a), r * math.sin(a)
        return out

    shadow.pcf_taps = many
    try:
        yield
    finally:
        shadow.pcf_taps = original


@dataclass
class Image:
    rgb: np.ndarray  # (H, W, 3) float64 linear, composited over the background
    alpha: np.ndarray  # (H, W) float64


def image_of(fb, settings, factor: int = 1) -> Image:
    """The framebuffer's image, box-filtered ``factor`` x ``factor`` (premultiplied) to the base size."""
    rgba = fb.rgba.astype(np.float64)
    if factor > 1:
        h, w = rgba.shape[0] // factor, rgba.shape[1] // factor
        rgba = rgba[: h * factor, : w * factor].reshape(h, factor, w, factor, 4).mean(axis=(1, 3))
    bg = np.asarray(settings.background, np.float64).reshape(1, 1, 3)
    return Image(rgba[..., :3] + (1.0 - rgba[..., 3:4]) * bg, rgba[..., 3])


def render_image(scene, settings, *, factor: int = 1, taps: int = 0):
    """(Image, Framebuffer) of ``scene`` at ``factor`` times its resolution, box-filtered back."""
    from hairtool.preview.render import render

    if factor > 1:
        w, h = scene.resolution
        scene = replace(scene, resolution=(w * factor, h * factor))
        settings = replace(settings, resolution=(w * factor, h * factor))
    with dense_taps(taps):
        fb = render(scene, settings)
    return image_of(fb, settings, factor), fb


def covered(ref: Image) -> np.ndarray:
    """Pixels the reference covers (alpha > 0), dilated by one pixel."""
    m = ref.alpha > 0
    out = m.copy()
    out[1:] |= m[:-1]
    out[:-1] |= m[1:]
    out[:, 1:] |= m[:, :-1]
    out[:, :-1] |= m[:, 1:]
    return out


def rgb_rmse(img: Image, ref: Image, mask: np.ndarray) -> float:
    d = (img.rgb - ref.rgb)[mask]
    return float(np.sqrt(np.mean(d**2))) if d.size else 0.0


def alpha_mean_abs(img: Image, ref: Image, mask: np.ndarray) -> float:
    """Mean |alpha - reference alpha| over the mask (the coverage error a compositor sees)."""
    d = (img.alpha - ref.alpha)[mask]
    return float(np.mean(np.abs(d))) if d.size else 0.0


def alpha_rmse(img: Image, ref: Image, mask: np.ndarray) -> float:
    d = (img.alpha - ref.alpha)[mask]
    return float(np.sqrt(np.mean(d**2))) if d.size else 0.0


def _timings(fb) -> dict[str, float]:
    return {name: seconds for name, seconds in fb.timings}


# ------------------------------------------------------------------------------------------------ GPU


def _gpu_renderer():
    """A GPU renderer where a real GPU is usable (never numba's simulator), else None."""
    try:
        from hairtool.preview import gpu
    except ImportError:
        return None
    try:
        ok, _ = gpu.cuda_status()
        if not ok or gpu._simulated():
            return None
        return gpu.GpuRenderer()
    except Exception:
        return None


def gpu_status() -> str:
    """A line for the report: whether the GPU column is measured, and why not."""
    try:
        from hairtool.preview import gpu
    except ImportError:
        return "absent: this hairtool has no GPU preview (hairtool.preview.gpu)"
    try:
        ok, why = gpu.cuda_status()
    except Exception as exc:
        return f"absent: {type(exc).__name__}: {exc}"
    if ok and not gpu._simulated():
        return f"measured on {why}"
    return f"absent: {why}"


# ------------------------------------------------------------------------------------------- sweeps


@dataclass
class Variant:
    setting: str
    settings: object  # PreviewSettings
    scene: object | None = None  # None: the subject's scene
    default: bool = False
    tessellate: bool = False  # the time includes tessellating the hair for these settings


def sweep(sub: PreviewSubject, knob: str, variants: list[Variant], repeat: int, gpu=None):
    """Render every variant (round robin, ``repeat`` rounds after a warm-up); returns
    ({setting: (Image, Framebuffer) of the warm-up}, {setting: Spread of the knob's passes},
    {setting: Spread of the whole render}, {setting: GPU seconds of the knob's passes or None})."""
    passes = tuple(p.strip() for p in KNOBS[knob].timed.replace("+", ",").split(","))

    def call(v: Variant):
        def run():
            scene = v.scene if v.scene is not None else sub.scene
            extra = {}
            if v.tessellate:
                t = time.perf_counter()
                scene = tessellated(sub, v.settings)
                extra["tessellate"] = time.perf_counter() - t
            img, fb = render_image(scene, v.settings)
            return {**extra, **_timings(fb)}, (img, fb)

        return run

    samples, results = round_robin({v.setting: call(v) for v in variants}, repeat)
    gpu_times: dict[str, float | None] = {v.setting: None for v in variants}
    if gpu is not None:
        for v in variants:
            try:
                scene = v.scene if v.scene is not None else sub.scene
                got = []
                for _ in range(repeat + 1):
                    gpu.render(scene, v.settings)
                    got.append(
                        sum(ms for name, ms in gpu.last.passes if name.split(":")[0] in passes) / 1000.0
                    )
                gpu_times[v.setting] = float(np.median(got[1:] or got))
            except Exception:
                gpu_times[v.setting] = None
    knob_times = {k: pass_spread(s, passes) for k, s in samples.items()}
    totals = {k: pass_spread(s, None) for k, s in samples.items()}
    return results, knob_times, totals, gpu_times


def _rows(sub, knob, variants, results, knob_times, totals, gpu_times, errors) -> list:
    rows = []
    for v in variants:
        err, extra, kw = errors(v, *results[v.setting])
        rows.append(
            timed_row(
                knob,
                v.setting,
                knob_times[v.setting],
                err,
                extra=extra,
                default=v.default,
                groom=sub.name,
                total_seconds=totals[v.setting].median,
                gpu_seconds=gpu_times[v.setting],
                **kw,
            )
        )
    return rows


def preview_knobs(sub: PreviewSubject, repeat: int, quick: bool = False) -> list:
    """Every preview knob of :data:`hairtool.bench.KNOBS` on one scene."""
    from hairtool.preview.scene import PreviewSettings, empty_mesh

    base = PreviewSettings(resolution=tuple(sub.scene.resolution)).validated()
    gpu = _gpu_renderer()
    rows: list = []

    def run(knob, variants, reference: Image | None, errors=None, scene=None):
        results, knob_times, totals, gpu_times = sweep(sub, knob, variants, repeat, gpu)
        if errors is None:
            mask = covered(reference)

            def errors(v, img, fb):
                e = rgb_rmse(img, reference, mask)
                a = alpha_rmse(img, reference, mask)
                return (
                    e,
                    f"PSNR {10 * math.log10(1.0 / (e * e)):.1f} dB" if e > 0 else "the reference itself",
                    {
                        "error2": a,
                        "error2_unit": "alpha RMSE",
                    },
                )

        rows.extend(_rows(sub, knob, variants, results, knob_times, totals, gpu_times, errors))

    # shadow map resolution, the PCF disk and the depth bias fixed in world space
    def world(res: int):
        scale = res / base.shadow_resolution
        return replace(
            base,
            shadow_resolution=res,
            shadow_radius=base.shadow_radius * scale,
            shadow_bias=base.shadow_bias * scale,
        )

    ref, _ = render_image(sub.scene, world(4096))
    run(
        "shadow map resolution",
        [Variant(str(r), world(r), default=r == base.shadow_resolution) for r in (256, 512, 1024, 2048)],
        ref,
    )

    # PCF taps against 1024 taps on the same disk
    ref, _ = render_image(sub.scene, replace(base, shadow_taps=36), taps=1024)
    run(
        "PCF taps",
        [
            Variant(str(t), replace(base, shadow_taps=t), default=t == base.shadow_taps)
            for t in (1, 4, 9, 16, 25, 36)
        ],
        ref,
    )

    # supersampling against 16 x 16
    ref, _ = render_image(sub.scene, replace(base, samples=8, blending="kbuffer", kbuffer_size=16), factor=2)
    counts = (1, 2, 4) if quick else (1, 2, 3, 4, 6, 8)
    run(
        "supersampling (n x n)",
        [Variant(str(n), replace(base, samples=n), default=n == base.samples) for n in counts],
        ref,
    )

    # coverage (alpha) of the hair alone, against 16 x 16 alpha to coverage
    bare = replace(sub.scene, mesh=empty_mesh())
    cov_ref, _ = render_image(bare, replace(base, samples=8, blending="kbuffer", kbuffer_size=16), factor=2)
    cov_mask = covered(cov_ref)

    def coverage_errors(v, img, fb):
        e = alpha_mean_abs(img, cov_ref, cov_mask)
        bias = float(img.alpha[cov_mask].sum() / max(cov_ref.alpha[cov_mask].sum(), 1e-12) - 1.0)
        return (
            e,
            f"coverage {bias:+.2%} against the reference's, alpha RMSE "
            f"{alpha_rmse(img, cov_ref, cov_mask):.4f}",
            {
                "error2": bias,
                "error2_unit": "total coverage bias",
            },
        )

    for knob, blending, ns in (
        ("coverage, alpha to coverage", "alpha_to_coverage", counts),
        ("coverage, analytic", "analytic", counts),  # what "auto" gives opaque hair
        ("coverage, k-buffer", "kbuffer", counts if quick else (1, 2, 4, 8)),  # it converges at few samples
    ):
        run(
            knob,
            [
                Variant(
                    str(n),
                    replace(base, samples=n, blending=blending),
                    scene=bare,
                    default=n == base.samples,
                )
                for n in ns
            ],
            None,
            errors=coverage_errors,
        )
    # how converged the coverage reference is: alpha to coverage at 16 x 16 and (full run) 32 x 32 tend to it
    a2c = replace(base, samples=8, blending="alpha_to_coverage")
    coarse, _ = render_image(bare, a2c, factor=2)
    checks = [f"alpha to coverage at 16 x 16: alpha RMSE {alpha_rmse(coarse, cov_ref, cov_mask):.2e}"]
    if not quick:
        fine, _ = render_image(bare, a2c, factor=4)
        checks.append(f"at 32 x 32: {alpha_rmse(fine, cov_ref, cov_mask):.2e}")
        k32, _ = render_image(bare, replace(base, samples=8, blending="kbuffer", kbuffer_size=16), factor=4)
        checks.append(f"the k-buffer at 32 x 32: {alpha_rmse(k32, cov_ref, cov_mask):.2e}")
    for r in rows:
        if r.knob.startswith("coverage") and r.groom == sub.name and r.default:
            r.extra += "; reference check: " + ", ".join(checks)

    # transparency layers on translucent hair
    glass = replace(base, hair_opacity=0.5)
    translucent = tessellated(sub, glass)
    ref, _ = render_image(translucent, replace(glass, kbuffer_size=16))
    run(
        "transparency layers (k-buffer)",
        [
            Variant(str(k), replace(glass, kbuffer_size=k), scene=translucent, default=k == base.kbuffer_size)
            for k in (1, 2, 4, 8)
        ],
        ref,
    )

    # shadow evaluation: per vertex against per pixel
    ref, _ = render_image(sub.scene, replace(base, shadow_eval="pixel"))
    run(
        "shadow evaluation",
        [
            Variant(e, replace(base, shadow_eval=e), default=e == base.shadow_eval)
            for e in ("vertex", "pixel")
        ],
        ref,
    )

    # tessellation of the hair in the preview (cubic curves only)
    if sub.linear:
        run(
            "preview samples per span",
            [Variant("any (linear curves)", base, default=True, tessellate=True)],
            None,
            errors=lambda v, img, fb: (0.0, "exact: linear curves are kept as they are", {}),
        )
    else:
        fine = replace(base, samples_per_span=32)
        ref, _ = render_image(tessellated(sub, fine), fine)
        run(
            "preview samples per span",
            [
                Variant(
                    str(k),
                    replace(base, samples_per_span=k),
                    default=k == base.samples_per_span,
                    tessellate=True,
                )
                for k in (1, 2, 3, 4, 8)
            ],
            ref,
        )

    # looks: their cost only (and how much of the picture they change, against off)
    for knob, field_name, values in (
        ("tangent jitter per pixel (degrees)", "jitter_pixel", (0.0, 1.0, 3.0)),
        ("tangent jitter per strand (degrees)", "jitter_strand", (0.0, 2.0, 6.0)),
    ):
        off, _ = render_image(sub.scene, replace(base, **{field_name: 0.0}))
        mask = covered(off)

        def look(v, img, fb, off=off, mask=mask):
            changed = (
                float((np.abs(img.rgb - off.rgb).max(axis=2)[mask] > 1 / 255).mean()) if mask.any() else 0.0
            )
            return (
                math.nan,
                f"a look: {changed:.1%} of the covered pixels differ from 0 by more than 1/255",
                {},
            )

        run(
            knob,
            [
                Variant(f"{x:g}", replace(base, **{field_name: x}), default=x == getattr(base, field_name))
                for x in values
            ],
            None,
            errors=look,
        )

    # tile size: exact (the same image)
    same, _ = render_image(sub.scene, base)

    def exact(v, img, fb):
        d = float(np.abs(img.rgb - same.rgb).max(initial=0.0))
        return d, "exact: the same image" if d == 0 else f"differs by up to {d:.2e}", {}

    run(
        "tile size",
        [Variant(str(t), replace(base, tile_size=t), default=t == base.tile_size) for t in (16, 32, 64, 128)],
        None,
        errors=exact,
    )
    rows += lod_dolly_rows(sub, repeat, quick=quick)
    return rows


#: The dolly-out of ``lod_dolly_rows``: camera distances as multiples of the framed camera's, the LOD
#: levels it crosses (fraction of strands, share of the bake's points per child, start distance).
DOLLY = (1.0, 6.0)
DOLLY_LEVELS = ((1.0, 1.0, 0.0), (0.4, 0.5, 2.0), (0.1, 0.25, 4.0))
DOLLY_KNOB = "continuous LOD (dolly-out)"


def lod_dolly_rows(sub: PreviewSubject, repeat: int, quick: bool = False) -> list:
    """Continuous LOD along a dolly-out (issue 20), on a baked subject: its hair alone (no meshes)
    rendered from the framed camera moved back along its axis from 1 to 6 times its distance, with three
    LOD levels (fraction 1, 0.4, 0.1 of the strands, from 2 and 4 times the distance, automatic
    widths 1 / fraction), three ways: full detail (level 0 everywhere), discrete levels (the level
    switches at each threshold) and continuous (the default: :func:`hairtool.lod.blend_plan`). Each
    way's row: the largest change of its coverage (sum of alpha, relative to full detail's at the same
    distance) between neighbouring distances (a pop), the mean |coverage / full - 1| over the dolly,
    and the time of the whole dolly (interpolate + tessellate + render at every distance). A subject
    whose preview is not a bake (Sintel's dense hair as it is) has no levels to blend: no rows."""
    from hairtool.preview import render as R
    from hairtool.preview.scene import PreviewSettings, empty_mesh
    from hairtool.usd.scene_io import _bake_levels, bake_prim_paths, choose_lod, read_scene

    baked_list = list(sub.info.get("baked") or ())
    if not baked_list and sub.path and sub.path.endswith((".usd", ".usda", ".usdc")):
        prims = bake_prim_paths(sub.path)  # the bake behind the final hair the scene shows
        if prims:
            _, _, info = read_scene(sub.path, hair=prims[0], settings=PreviewSettings())
            baked_list = list(info.get("baked") or ())
    if not baked_list:
        return []
    baked = baked_list[0]
    size = 64 if quick else 256
    steps = 21  # every quarter of the framed distance: two or three in each blend band
    repeat = min(repeat, 3)
    settings = PreviewSettings(resolution=(size, size), samples=2)
    recipe = dict(baked.bake.recipe)
    points = int(recipe["output"]["points_per_child"])
    cam0 = sub.scene.camera
    pts = baked.rest_guides.points
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    axis = np.asarray(cam0.position, dtype=np.float64) - centre
    d0 = float(np.linalg.norm(axis))
    axis /= max(d0, 1e-30)
    recipe["lod"] = [
        {
            "fraction": f,
            "points": max(4, int(round(points * share))),
            "width_scale": 0.0,
            "distance": start * d0,
            "density_image": "",
            "width_image": "",
        }
        for f, share, start in DOLLY_LEVELS
    ]
    # (the bake's artist LOD maps belong to its own levels, not to these)
    baked = replace(baked, bake=replace(baked.bake, recipe=recipe, lod_density=None, lod_width=None))
    interp = R.make_interpolator(baked)
    thresholds, num_levels = _bake_levels(baked.bake)
    scene = replace(sub.scene, mesh=empty_mesh())
    distances = d0 * np.linspace(DOLLY[0], DOLLY[1], steps)  # (2 d0 and 4 d0 exactly: the thresholds)
    ways = {
        "full detail": [0.0] * steps,
        "discrete levels": [choose_lod(thresholds, d, num_levels, blend=False) for d in distances],
        "continuous (blend)": [choose_lod(thresholds, d, num_levels) for d in distances],
    }
    shots = []
    for d in distances:
        m = np.array(cam0.world_from_camera, dtype=np.float64)
        m[:3, 3] = centre + axis * d
        shots.append(replace(cam0, world_from_camera=m, far=max(cam0.far, 4 * d)))

    def dolly(levels):
        coverage = []
        for cam, level in zip(shots, levels, strict=True):
            c = R.interpolated_curves(replace(baked, level=level), interp)
            hair = R.hair_prims([c], settings, meters_per_unit=scene.meters_per_unit)
            fb = R.render(R._with_defaults(replace(scene, camera=cam, hair=hair)), settings)
            coverage.append(float(fb.rgba[..., 3].sum()))
        return coverage

    times = {w: [] for w in ways}
    cover = {}
    for w, levels in ways.items():
        cover[w] = dolly(levels)  # (the warm-up: kernels compiled, and the coverage)
    for _ in range(max(repeat, 1)):
        for w, levels in ways.items():  # in turn: load drifts hit every way alike
            t = time.perf_counter()
            dolly(levels)
            times[w].append(time.perf_counter() - t)
    full = np.maximum(np.asarray(cover["full detail"]), 1e-12)
    rows = []
    for w, levels in ways.items():
        ratio = np.asarray(cover[w]) / full
        pop = float(np.abs(np.diff(ratio)).max()) if steps > 1 else 0.0
        rows.append(
            timed_row(
                DOLLY_KNOB,
                w,
                Spread.of(times[w]),
                pop,
                extra=(
                    f"{steps} distances {distances[0]:.4g}-{distances[-1]:.4g}; levels "
                    + " ".join(f"{lv:.2f}" for lv in levels)
                    + "; coverage vs full "
                    + " ".join(f"{r:.3f}" for r in ratio)
                ),
                default=w.startswith("continuous"),
                groom=sub.name,
                error2=float(np.abs(ratio - 1.0).mean()),
                error2_unit="mean |coverage / full detail's - 1|",
            )
        )
    return rows


# ------------------------------------------------------------------------------------- presets, budget


_SET = re.compile(r"--set\s+(\S+)")
_SAMPLES = re.compile(r"--samples\s+(\d+)")


def read_preset(path: str) -> dict:
    """{"recipe": the recipe's keys that are not the defaults (dotted), "preview": the preview settings}
    of a preset recipe: ``[preview]`` (resolution, samples) and the ``--set KEY=VALUE`` options of its
    ``#   hairtool preview`` comment line, checked as the preview checks them."""
    from hairtool.preview.scene import PreviewSettings, SettingsLayer, parse_set_option
    from hairtool.recipe import load_recipe, recipe_to_dict

    recipe = load_recipe(path)
    d, default = recipe_to_dict(recipe), recipe_to_dict(load_recipe(None))
    changed = {}
    for section, values in d.items():
        if isinstance(values, dict):
            for k, v in values.items():
                if v != default.get(section, {}).get(k):
                    changed[f"{section}.{k}"] = v
    preview = {"samples": recipe.preview.samples}
    with open(path) as f:
        for line in f:
            if line.lstrip("#").strip().startswith("hairtool preview"):
                for option in _SET.findall(line):
                    key, value = parse_set_option(option)
                    preview[key] = value
                for n in _SAMPLES.findall(line):
                    if int(n) != recipe.preview.samples:
                        raise ValueError(
                            f"{path}: --samples {n} but [preview].samples = {recipe.preview.samples}"
                        )
    PreviewSettings.from_layers(SettingsLayer(preview, source=os.path.basename(path)))  # checked
    return {"recipe": changed, "preview": preview}


def presets() -> dict[str, dict]:
    """The shipped presets found in ``sample_assets`` (none in an installed package)."""
    out = {}
    for name, file in PRESETS.items():
        path = os.path.join(SAMPLE_ASSETS, file)
        if os.path.isfile(path):
            out[name] = {"file": f"sample_assets/{file}", **read_preset(path)}
    return out


def _label(s: dict) -> str:
    names = {"alpha_to_coverage": "a2c", "analytic": "analytic"}
    blend = names.get(s["blending"], f"kbuffer k={s['kbuffer_size']}")
    return f"{s['samples']}x{s['samples']}, {s['shadow_taps']} taps, map {s['shadow_resolution']}, {blend}"


def budget_table(sub: PreviewSubject, repeat: int = 3, quick: bool = False) -> dict:
    """The combined table: every combination of samples x PCF taps x shadow map resolution (PCF disk
    fixed in world space) x blending (alpha to coverage, k-buffer of k layers) on one scene, its
    image error against the reference of every knob converged and its render time; the Pareto front,
    the defaults and the presets on it, and the least error within each time budget."""
    from hairtool.preview.scene import PreviewSettings

    base = PreviewSettings(resolution=tuple(sub.scene.resolution)).validated()
    if quick:
        grid = {
            "samples": (1, 2, 4),
            "shadow_taps": (1, 4, 16),
            "shadow_resolution": (512, 1024),
            "blend": ("a2c", "analytic", 4),
        }
    else:
        grid = {
            "samples": (1, 2, 3, 4),
            "shadow_taps": (1, 4, 16, 36),
            "shadow_resolution": (256, 512, 1024, 2048),
            "blend": ("a2c", "analytic", 1, 4, 8),
        }

    def settings_of(values: dict):
        res = int(values["shadow_resolution"])
        scale = res / base.shadow_resolution
        blend = values.get("blending", "analytic")
        return replace(
            base,
            samples=int(values["samples"]),
            shadow_taps=int(values["shadow_taps"]),
            shadow_resolution=res,
            shadow_radius=float(values.get("shadow_radius", base.shadow_radius * scale)),
            shadow_bias=float(values.get("shadow_bias", base.shadow_bias * scale)),
            blending=blend,
            kbuffer_size=int(values.get("kbuffer_size", base.kbuffer_size)),
        ).validated()

    configs: dict[str, object] = {}
    for s, t, r, b in itertools.product(*grid.values()):
        values = {"samples": s, "shadow_taps": t, "shadow_resolution": r}
        values.update(
            {"blending": "alpha_to_coverage"}
            if b == "a2c"
            else {"blending": "analytic"}
            if b == "analytic"
            else {"blending": "kbuffer", "kbuffer_size": b}
        )
        st = settings_of(values)
        configs[_label(_plain(st))] = st
    marks: dict[str, str] = {}
    default = replace(base, blending="analytic")  # what "auto" gives opaque hair
    configs.setdefault(_label(_plain(default)), default)
    marks[_label(_plain(default))] = "defaults"
    shipped = presets()
    for name, p in shipped.items():
        values = {**_plain(default), **p["preview"]}
        st = settings_of(values)
        label = _label(_plain(st))
        configs.setdefault(label, st)
        marks[label] = f"{marks[label]} + {name}" if label in marks else name

    ref_settings = replace(
        base,
        samples=8,
        shadow_taps=36,
        shadow_resolution=4096,
        shadow_radius=6.0,
        shadow_bias=6.0,
        blending="kbuffer",
        kbuffer_size=16,
    )
    ref, _ = render_image(sub.scene, ref_settings, factor=2, taps=1024)
    mask = covered(ref)
    errors: dict[str, tuple[float, float]] = {}

    def call(label, st):
        def run():
            img, fb = render_image(sub.scene, st)
            if label not in errors:
                errors[label] = (rgb_rmse(img, ref, mask), alpha_rmse(img, ref, mask))
            return _timings(fb)

        return run

    samples, _ = round_robin({k: call(k, st) for k, st in configs.items()}, repeat)
    times = {k: pass_spread(v, None) for k, v in samples.items()}
    entries = []
    for label, st in configs.items():
        t: Spread = times[label]
        entries.append(
            {
                "label": label,
                "settings": _plain(st),
                "error": errors[label][0],
                "alpha_error": errors[label][1],
                "seconds": t.median,
                "seconds_min": t.lo,
                "seconds_max": t.hi,
                "seconds_q1": t.q1,
                "seconds_q3": t.q3,
                "repeats": t.n,
                "mark": marks.get(label, ""),
            }
        )
    _front(entries)
    default_time = next(e["seconds"] for e in entries if "defaults" in e["mark"])
    budgets = []
    front = sorted((e for e in entries if e["front"]), key=lambda e: e["seconds"])
    for factor in (0.5, 0.75, 1.0, 1.5, 2.0, 4.0):
        within = [e for e in front if e["seconds"] <= factor * default_time]
        best = min(within, key=lambda e: e["error"]) if within else None
        budgets.append(
            {"factor": factor, "seconds": factor * default_time, "best": best["label"] if best else ""}
        )
    return {
        "scene": sub.name,
        "what": sub.what,
        "resolution": list(sub.scene.resolution),
        "reference": "16 x 16 samples (2x the resolution at 8 x 8), a 4096 map with the PCF disk and bias "
        "fixed in world space, 1024 PCF taps, the k-buffer with k = 16",
        "grid": {k: list(v) for k, v in grid.items()},
        "repeats": repeat,
        "entries": entries,
        "budgets": budgets,
        "presets": shipped,
    }


def _plain(st) -> dict:
    return {
        "samples": st.samples,
        "shadow_taps": st.shadow_taps,
        "shadow_resolution": st.shadow_resolution,
        "shadow_radius": round(float(st.shadow_radius), 6),
        "shadow_bias": round(float(st.shadow_bias), 6),
        "blending": st.blending,
        "kbuffer_size": st.kbuffer_size,
    }


def _front(entries: list[dict]) -> None:
    """Mark each entry's ``front`` (no other has an error as low and a median time lower: the Pareto
    front of the medians) and ``front_within_spread`` (no other has an error as low and its whole
    interquartile range of time below this one's: not dominated by more than the timing spread) and
    ``front_by_work`` (no setting that does no more work in every knob has a lower error: the front's
    condition without the clock, what a noisy machine cannot change)."""
    for e in entries:
        e["front"] = not any(
            o is not e
            and o["error"] <= e["error"]
            and o["seconds"] <= e["seconds"]
            and (o["error"] < e["error"] or o["seconds"] < e["seconds"])
            for o in entries
        )
        e["front_within_spread"] = e["front"] or not any(
            o is not e and o["error"] <= e["error"] and o["seconds_q3"] < e["seconds_q1"] for o in entries
        )
        # time-free: no setting that does no more work in any knob has a lower error
        e["front_by_work"] = not any(
            o is not e and o["error"] < e["error"] and _no_more_work(o["settings"], e["settings"])
            for o in entries
        )


def _work(s: dict) -> tuple:
    """Each knob's work, in an order where more is never cheaper: samples, taps, map size, blending
    (alpha to coverage, analytic coverage, then the k-buffer by its layers)."""
    blend = {"alpha_to_coverage": 0, "analytic": 1}.get(s["blending"], 2 + s["kbuffer_size"])
    return s["samples"], s["shadow_taps"], s["shadow_resolution"], blend


def _no_more_work(a: dict, b: dict) -> bool:
    return all(x <= y for x, y in zip(_work(a), _work(b), strict=True))
