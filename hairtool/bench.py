"""``hairtool bench``: what accuracy costs in time, for every quality knob.

For each knob, each setting is timed (median of repeats after a warm-up) and its error measured
against a converged reference (the tool at its most accurate setting) in units a user reads:
fractions of hair length, degrees, fractions of strands. Writes ``bench.md`` (Markdown table),
``bench.csv`` and one plot per knob (error against time, the default marked) into a folder.
Preview knobs (shadow map size, PCF taps, supersampling, transparency layers, tangent jitter)
render a baked scene with :mod:`hairtool.preview` (see :func:`preview_knobs`).
"""

from __future__ import annotations

import csv
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hairtool.curves import Groom


@dataclass
class Row:
    knob: str
    setting: str
    seconds: float
    error: float
    error_unit: str
    extra: str = ""
    default: bool = False


def _median(fn: Callable[[], object], repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def machine() -> str:
    cpu = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}"


def geometry_knobs(groom: Groom, repeat: int) -> list[Row]:
    """Samples per span of the guide tessellation: distance and tangent angle to k = 64."""
    from hairtool.geometry import tessellate
    from hairtool.validate import curve_lengths

    ref = tessellate(groom.guides, 64, dtype=np.float64)
    lengths = np.maximum(curve_lengths(groom.guides), 1e-12)
    rows = []
    for k in (1, 2, 4, 8, 16):
        t = _median(lambda k=k: tessellate(groom.guides, k), repeat)
        tess = tessellate(groom.guides, k)
        # our samples sit at the reference's samples j * (64 / k)
        step = 64 // k
        ref_idx = np.concatenate(
            [np.arange(o, o + n, step) for o, n in zip(ref.offsets[:-1], ref.counts, strict=True)]
        )
        curve = np.repeat(np.arange(groom.guides.num_curves), tess.counts)
        d = np.linalg.norm(tess.points - ref.points[ref_idx], axis=1) / lengths[curve]
        # chord midpoints against the reference midway between (the real tessellation error)
        mid_ours = 0.5 * (tess.points[:-1] + tess.points[1:])
        same = curve[:-1] == curve[1:]
        mid_ref = ref.points[ref_idx[:-1] + step // 2] if step > 1 else mid_ours
        chord = np.linalg.norm(mid_ours - mid_ref, axis=1)[same] / lengths[curve[:-1][same]]
        cos = np.clip(np.einsum("pd,pd->p", tess.tangents, ref.tangents[ref_idx]), -1.0, 1.0)
        angle = np.degrees(np.arccos(cos))
        rows.append(
            Row(
                "samples per span",
                str(k),
                t,
                float(max(chord.max(initial=0), d.max())),
                "max dist / length",
                f"mean {chord.mean() if len(chord) else 0:.2e}; tangent max {angle.max():.2f} deg",
                default=k == 4,
            )
        )
    return rows


def bake_knobs(groom: Groom, children: int, repeat: int) -> list[Row]:
    """Root placement (evenness) and weight-search neighbours (agreement with 32 neighbours)."""
    from scipy.spatial import cKDTree

    from hairtool.bake import bake
    from hairtool.recipe import load_recipe

    rows = []
    for placement in ("random", "stratified"):
        recipe = load_recipe(None, {"children.count": children, "children.placement": placement})
        t = _median(lambda r=recipe: bake(groom, r), repeat)
        b = bake(groom, recipe)
        d, _ = cKDTree(b.root_position).query(b.root_position, k=2)
        nn = d[:, 1]
        rows.append(
            Row(
                "root placement",
                placement,
                t,
                float(nn.std() / nn.mean()),
                "NN distance CV",
                f"{int((nn < 0.1 * nn.mean()).sum())} near-coincident roots",
                default=placement == "stratified",
            )
        )
    reference = bake(groom, load_recipe(None, {"children.count": children, "weights.neighbours": 32}))
    ref_w = _dense_weights(reference, groom.guides.num_curves)
    for k in (4, 6, 8, 12, 16, 24):
        recipe = load_recipe(None, {"children.count": children, "weights.neighbours": k})
        t = _median(lambda r=recipe: bake(groom, r), repeat)
        b = bake(groom, recipe)
        w = _dense_weights(b, groom.guides.num_curves)
        diff = np.abs(w - ref_w).max(axis=1)
        rows.append(
            Row(
                "weight search neighbours",
                str(k),
                t,
                float((diff > 1e-4).mean()),
                "fraction of children differing",
                f"max weight difference {diff.max():.3f}",
                default=k == load_recipe(None).weights.neighbours,
            )
        )
    return rows


def _curve_distance(curves: np.ndarray, reference: np.ndarray, per_segment: int = 8) -> np.ndarray:
    """(N,) largest distance from points along each polyline to its reference polyline.

    The metric does not depend on how the two are parameterized (an arc-length shift along a
    curl is not an error): every point of the (densified) curve is matched to the nearest
    point of the densified reference.
    """
    from scipy.spatial import cKDTree

    t = np.linspace(0.0, 1.0, per_segment, endpoint=False)[None, :, None]
    out = np.empty(len(curves))
    for i, (c, r) in enumerate(zip(curves, reference, strict=True)):
        dense = (c[:-1, None] * (1 - t) + c[1:, None] * t).reshape(-1, 3)
        dense_ref = (r[:-1, None] * (1 - t) + r[1:, None] * t).reshape(-1, 3)
        out[i] = cKDTree(dense_ref).query(np.vstack([dense, c[-1:]]))[0].max()
    return out


def _dense_weights(b, g: int) -> np.ndarray:
    w = np.zeros((b.num_children, g))
    np.add.at(w, (np.arange(b.num_children)[:, None].repeat(3, 1), b.guide_indices), b.guide_weights)
    return w


def interpolation_knobs(groom: Groom, children: int, repeat: int) -> list[Row]:
    """Points per child and float32/64 (distance to a 256-point float64 reference), LOD levels."""
    from hairtool.bake import bake
    from hairtool.interpolate import Interpolator
    from hairtool.lod import plan_levels
    from hairtool.recipe import load_recipe, recipe_to_dict

    recipe = load_recipe(None, {"children.count": children})
    d = recipe_to_dict(recipe)
    b = bake(groom, recipe)
    d64 = dict(d, output=dict(d["output"], float64=True))
    interp = Interpolator(b, groom.guides, d, groom.meters_per_unit)
    interp64 = Interpolator(b, groom.guides, d64, groom.meters_per_unit)
    ref, _ = interp64(num_samples=512)
    lengths = np.linalg.norm(np.diff(ref, axis=1), axis=2).sum(1)
    probe = np.linspace(0, len(ref) - 1, min(len(ref), 400)).astype(int)  # the distance metric is per child
    rows = []
    for s in (4, 8, 16, 32, 64):
        t = _median(lambda s=s: interp(num_samples=s), repeat)
        pts, _ = interp(num_samples=s)
        err = _curve_distance(pts[probe], ref[probe]) / np.maximum(lengths[probe], 1e-12)
        rows.append(
            Row(
                "points per child",
                str(s),
                t,
                float(err.max()),
                "max dist / length",
                f"mean of per-child max {err.mean():.2e}",
                default=s == d["output"]["points_per_child"],
            )
        )
    p32, _ = interp()
    p64, _ = interp64()
    size = max(groom.size, 1e-12)
    rows.append(
        Row(
            "precision",
            "float32",
            _median(interp, repeat),
            float(np.abs(p32 - p64).max() / size),
            "max diff / groom size",
            default=True,
        )
    )
    rows.append(Row("precision", "float64", _median(interp64, repeat), 0.0, "max diff / groom size"))
    chain = dict(d)
    chain["lod"] = [
        {
            "fraction": f,
            "points": p,
            "width_scale": 0.0 if f < 1 else 1.0,
            "distance": dist,
            "density_image": "",
            "width_image": "",
        }
        for f, p, dist in ((1.0, 16, 0.0), (0.5, 8, 1.0), (0.25, 6, 2.0), (0.1, 4, 3.0))
    ]
    full = None
    for i, plan in enumerate(plan_levels(b, chain)):

        def run(plan=plan):
            return interp(
                num_samples=plan.points, children=plan.children, width_multiplier=plan.width_multiplier
            )

        t = _median(run, repeat)
        pts, widths = run()
        seg = np.linalg.norm(np.diff(pts, axis=1), axis=2)
        area = float((0.5 * (widths[:, 1:] + widths[:, :-1]) * seg).sum())
        full = full or area
        rows.append(
            Row(
                "LOD level",
                f"{i} ({len(plan.children)} strands x {plan.points} pts)",
                t,
                1.0 - area / full,
                "coverage lost",
                default=i == 0,
            )
        )
    return rows


def preview_knobs(baked_path: str, repeat: int, resolution: tuple[int, int] = (320, 240)) -> list[Row]:
    """Shadow map size, PCF taps, supersampling, transparency layers and tangent jitter.

    Error: RMSE of the linear RGB image against the most accurate setting of the knob (and the
    fraction of pixels that change by more than 1/255), PSNR in the notes.
    """
    import tempfile

    try:
        from hairtool.preview.render import preview
        from hairtool.preview.scene import PreviewSettings
    except ImportError:
        return []
    from hairtool.image import read_image

    knobs = [
        ("shadow map resolution", "shadow_resolution", [256, 512, 1024, 2048], 4096, {}),
        ("PCF taps", "shadow_taps", [1, 4, 9, 16, 25], 36, {}),
        ("supersampling (n x n)", "samples", [1, 2, 3, 4], 6, {}),
        ("transparency layers (k-buffer)", "kbuffer_size", [1, 2, 4, 8], 16, {"hair_opacity": 0.5}),
        ("tangent jitter (degrees per pixel)", "jitter_pixel", [0.0, 1.0, 3.0], None, {}),
    ]
    defaults = PreviewSettings()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:

        def render(**values):
            path = os.path.join(tmp, "r.exr")
            preview(baked_path, path, resolution=resolution, settings=PreviewSettings(**values))
            return read_image(path)[..., :3].astype(np.float64)

        for knob, field, settings, reference, extra in knobs:
            ref = render(**extra, **({field: reference} if reference is not None else {}))
            base = render(**extra, **{field: getattr(defaults, field)}) if reference is None else ref
            for value in settings:
                values = {**extra, field: value}
                t = _median(lambda values=values: render(**values), repeat)
                img = render(**extra, **{field: value})
                against = base if reference is None else ref
                diff = img - against
                rmse = float(np.sqrt(np.mean(diff**2)))
                changed = float((np.abs(diff).max(axis=2) > 1 / 255).mean())
                psnr = 10 * np.log10(1.0 / max(rmse**2, 1e-20))
                note = f"PSNR {psnr:.1f} dB; {changed:.1%} of pixels changed"
                if reference is None:
                    note = f"{changed:.1%} of pixels differ from the default ({getattr(defaults, field)})"
                rows.append(
                    Row(
                        knob,
                        str(value),
                        t,
                        rmse,
                        "image RMSE",
                        note,
                        default=value == getattr(defaults, field),
                    )
                )
    return rows


def write_outputs(rows: list[Row], out_dir: str, title: str) -> list[str]:
    """bench.md, bench.csv and one PNG per knob (error against time, the default marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    written = []
    md = [
        f"# {title}",
        "",
        f"Machine: {machine()}. Times are medians of repeated runs after a warm-up.",
        "",
        "| knob | setting | seconds | error | unit | notes | default |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r.knob} | {r.setting} | {r.seconds:.4f} | {r.error:.3g} | {r.error_unit} | {r.extra} | "
            f"{'**default**' if r.default else ''} |"
        )
    path = os.path.join(out_dir, "bench.md")
    with open(path, "w") as f:
        f.write("\n".join(md) + "\n")
    written.append(path)
    path = os.path.join(out_dir, "bench.csv")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["knob", "setting", "seconds", "error", "error_unit", "notes", "default"])
        for r in rows:
            w.writerow(
                [
                    r.knob,
                    r.setting,
                    f"{r.seconds:.6f}",
                    f"{r.error:.6g}",
                    r.error_unit,
                    r.extra,
                    int(r.default),
                ]
            )
    written.append(path)
    for knob in dict.fromkeys(r.knob for r in rows):
        sel = [r for r in rows if r.knob == knob]
        fig, ax = plt.subplots(figsize=(5, 3.5))
        x = [r.seconds for r in sel]
        y = [max(r.error, 1e-12) for r in sel]
        ax.plot(x, y, "o-", color="0.3")
        for r, xi, yi in zip(sel, x, y, strict=True):
            ax.annotate(
                r.setting.split(" ")[0], (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=8
            )
            if r.default:
                ax.plot([xi], [yi], "o", ms=11, mfc="none", mec="crimson", mew=2, label="default")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(sel[0].error_unit)
        if all(v > 0 for v in y) and max(y) / min(y) > 20:
            ax.set_yscale("log")
        ax.set_title(knob)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        path = os.path.join(out_dir, knob.replace(" ", "_") + ".png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def run_bench(
    groom_path: str,
    out_dir: str,
    *,
    children: int = 20000,
    repeat: int = 3,
    quick: bool = False,
    baked_path: str | None = None,
) -> tuple[list[Row], list[str]]:
    """Sweep every knob on a groom; returns the rows and the files written."""
    from hairtool.api import load

    if quick:
        children, repeat = min(children, 2000), 1
    groom, _ = load(groom_path)
    rows = (
        geometry_knobs(groom, repeat)
        + bake_knobs(groom, children, repeat)
        + interpolation_knobs(groom, children, repeat)
    )
    if baked_path:
        rows += preview_knobs(baked_path, repeat)
    written = write_outputs(
        rows, out_dir, f"hairtool accuracy / time report: {os.path.basename(groom_path)}, {children} children"
    )
    return rows, written
