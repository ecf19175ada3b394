"""The files of ``hairtool bench``: ``bench.md`` (read it first), ``bench.csv`` (every row),
``pareto.csv`` (every combination of the budget table), ``bench.json`` (all of it, machine-readable)
and the plots (one per knob, the coverage sweep, the Pareto front)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import time

from hairtool.bench import KNOBS, Report, Row, machine

#: Columns of bench.csv, in order (every :class:`~hairtool.bench.Row` field).
CSV_FIELDS = [f.name for f in dataclasses.fields(Row)]


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def _num(v: float, fmt: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return format(v, fmt)


def _secs(r) -> str:
    if not r.repeats:
        return ""
    return f"{r.seconds:.4f} [{r.seconds_min:.4f}-{r.seconds_max:.4f}]"


def _gpu(r: Row) -> str:
    return "absent" if r.gpu_seconds is None else f"{r.gpu_seconds:.5f}"


def knob_order(rows: list[Row]) -> list[str]:
    present = dict.fromkeys(r.knob for r in rows)
    return [k for k in KNOBS if k in present] + [k for k in present if k not in KNOBS]


def to_json(report: Report) -> dict:
    return {
        "machine": machine(),
        "quick": report.quick,
        "children": report.children,
        "repeat": report.repeat,
        "gpu": report.gpu,
        "code": report.code,
        "subjects": [dataclasses.asdict(s) for s in report.subjects],
        "scenes": report.scenes,
        "knobs": {k: dataclasses.asdict(v) for k, v in KNOBS.items()},
        "rows": [dataclasses.asdict(r) for r in report.rows],
        "budget": report.budget,
        "run": [
            {
                "part": m.label,
                "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(m.started)),
                "seconds": round(m.seconds, 3),
                "load_start": m.load_start,
                "load_end": m.load_end,
                "steal_percent": m.steal,
            }
            for m in report.meters
        ],
        "notes": report.notes,
    }


def _markdown(report: Report) -> list[str]:
    rows = report.rows
    whole = report.meters[-1] if report.meters else None
    md = ["# hairtool accuracy / time report", ""]
    when = time.strftime("%Y-%m-%d %H:%M", time.localtime(whole.started)) if whole else ""
    md += [
        f"Measured {when} on {machine()} with `hairtool bench{' --quick' if report.quick else ''}`: "
        f"{report.children} children per bake, every time the median of {report.repeat} rounds after a "
        "warm-up, "
        "the settings of a sweep timed in turn (round robin). Times are of the pass(es) the knob changes, "
        "`median [min-max]` in seconds; *vs previous* is the difference of medians from the setting before, "
        "or *within spread* where the two interquartile ranges overlap (the difference is not shown by this "
        "run). "
        f"GPU: {report.gpu or 'absent: the preview sweeps did not run'}.",
        "",
    ]
    if whole:
        md += [f"Conditions: {whole.text()} (each part in [Run](#run)).", ""]
    if report.code:
        md += [f"Code: {report.code}.", ""]
    md += [
        "How to read it: [docs/benchmarks.md, Reading the accuracy "
        "report](../benchmarks.md#reading-the-accuracy-report).",
        "",
    ]
    md += ["Grooms and scenes:", ""]
    for s in report.subjects:
        scene = report.scenes.get(s.name)
        md.append(
            f"- **{s.name}** (`{os.path.basename(s.path)}`): {s.why}"
            + (f". Preview scene: {scene}" if scene else "")
        )
    for n in report.notes:
        md.append(f"- note: {n}")
    md.append("")

    b = report.budget
    if b:
        md += _budget_md(b)
    cov = [r for r in rows if r.knob.startswith("coverage")]
    if cov:
        md += [
            "## Coverage (alpha) against samples and blending",
            "",
            f"Hair alone (meshes removed, so alpha is the hair's coverage everywhere); reference: "
            f"{KNOBS['coverage, alpha to coverage'].reference}. Error: mean |alpha error| over the pixels "
            "the reference covers (the alpha RMSE is in the JSON rows' notes); bias: the total coverage "
            "against the reference's (negative: thinner hair).",
            "",
            "| scene | blending | samples | mean abs alpha error | coverage bias | bin + raster s "
            "| vs previous | GPU s | default |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in cov:
            md.append(
                f"| {r.groom} | {r.knob.split(', ', 1)[1]} | {r.setting} | {_num(r.error)} | "
                f"{_num(r.error2, '+.2%')} | "
                f"{_secs(r)} | {r.vs_previous} | {_gpu(r)} | {'**default**' if r.default else ''} |"
            )
        checks = [r.extra.split("reference check: ", 1)[1] for r in cov if "reference check: " in r.extra]
        if checks:
            md += ["", "Reference checks (how converged the 16 x 16 reference is): "]
            groom_of = [r.groom for r in cov if "reference check: " in r.extra]
            md += [f"- {g}: {c}" for g, c in dict(zip(groom_of, checks, strict=True)).items()]
        md += ["", "![coverage](coverage.png)", ""]

    md += [
        "## Knobs",
        "",
        "Kind: **accuracy** (the error falls toward the reference; rows go from the least to the most "
        "accurate "
        "setting), **look** (changes the picture on purpose: its cost only), **choice** (a method choice "
        "with a "
        "quality figure and no converged reference), **exact** (the same result: speed only).",
        "",
        "| knob | stage | kind | setting (recipe key / preview setting) | reference | timed | measured on |",
        "|---|---|---|---|---|---|---|",
    ]
    order = knob_order(rows)
    for k in order:
        info = KNOBS.get(k)
        on = ", ".join(dict.fromkeys(r.groom for r in rows if r.knob == k))
        if info:
            md.append(
                f"| [{k}](#{_slug(k).replace('_', '-')}) | {info.stage} | {info.kind} | `{info.key}` | "
                f"{info.reference} | {info.timed} | {on} |"
            )
    md.append("")
    for k in order:
        if k.startswith("coverage"):
            continue
        info = KNOBS.get(k)
        sel = [r for r in rows if r.knob == k]
        md += [f"### {k}", ""]
        if info:
            md.append(
                f"*{info.kind}*; reference: {info.reference}; timed: {info.timed}."
                + (f" {info.why}." if info.why else "")
            )
            md.append("")
        has2 = any(not math.isnan(r.error2) for r in sel)
        head = "| groom | setting | error | unit |" + (" second error | unit |" if has2 else "")
        head += " timed s | vs previous | whole s | GPU s | notes | default |"
        md += [head, "|" + "---|" * (head.count("|") - 1)]
        for r in sel:
            unit = r.error_unit if not math.isnan(r.error) else "a look"
            line = f"| {r.groom} | {r.setting} | {_num(r.error)} | {unit} |"
            if has2:
                line += f" {_num(r.error2, '.4g')} | {r.error2_unit} |"
            line += (
                f" {_secs(r)} | {r.vs_previous} | {_num(r.total_seconds, '.4f')} | "
                f"{_gpu(r) if info and info.stage == 'preview' else ''} | "
                f"{r.extra} | {'**default**' if r.default else ''} |"
            )
            md.append(line)
        md += ["", f"![{k}]({_slug(k)}.png)", ""]

    md += [
        "## Run",
        "",
        "| part | started | seconds | load average (1 min) start -> end | CPU stolen by the hypervisor |",
        "|---|---|---|---|---|",
    ]
    for m in report.meters:
        md.append(
            f"| {m.label} | {time.strftime('%H:%M:%S', time.localtime(m.started))} | {m.seconds:.0f} | "
            f"{_num(m.load_start, '.2f')} -> {_num(m.load_end, '.2f')} | {_num(m.steal, '.1f')} % |"
        )
    md.append("")
    return md


def _budget_md(b: dict) -> list[str]:
    entries = b["entries"]
    md = [
        f"## Budget table: {b['scene']} at {b['resolution'][0]} x {b['resolution'][1]}",
        "",
        f"Scene: {b['what']}. Every combination of {', '.join(f'{k} {v}' for k, v in b['grid'].items())} "
        f"({len(entries)} settings, the shadow map's PCF radius and bias scaled with its resolution so the "
        "filter "
        "is fixed in world space), its image RMSE against one reference with every knob converged "
        f"({b['reference']}), "
        f"and its render time (every pass; median [min-max] of {b['repeats']} rounds). The Pareto front: no "
        "other "
        "setting has a lower error and a lower median time.",
        "",
        "| | settings | image RMSE | alpha RMSE | render s | on the Pareto front |",
        "|---|---|---|---|---|---|",
    ]
    for e in sorted((e for e in entries if e["mark"]), key=lambda e: e["seconds"]):
        front = "yes" if e["front"] else ("within the timing spread" if e["front_within_spread"] else "no")
        front += "" if e["front_by_work"] else " (a setting doing less work has a lower error)"
        md.append(
            f"| **{e['mark']}** | {e['label']} | {e['error']:.4g} | {e['alpha_error']:.4g} | "
            f"{e['seconds']:.4f} [{e['seconds_min']:.4f}-{e['seconds_max']:.4f}] | {front} |"
        )
    md.append("")
    for name, p in b.get("presets", {}).items():
        sets = " ".join(f"--set {k}={v}" for k, v in p["preview"].items() if k != "samples")
        bake = ", ".join(f"`{k} = {v}`" for k, v in p["recipe"].items()) or "none"
        md.append(
            f"- **{name}**: `{p['file']}`: `hairtool bake ... --recipe {p['file']}` (bake keys: {bake}), "
            "then "
            f"`hairtool preview ... --samples {p['preview'].get('samples')} {sets}`."
        )
    md += [
        "",
        "Least error within a time budget (a multiple of the defaults' render time on this machine):",
        "",
        "| budget | seconds | settings on the front | image RMSE |",
        "|---|---|---|---|",
    ]
    by_label = {e["label"]: e for e in entries}
    for row in b["budgets"]:
        e = by_label.get(row["best"])
        md.append(
            f"| {row['factor']:g} x defaults | {row['seconds']:.4f} | {row['best'] or 'nothing this fast'} | "
            f"{e['error']:.4g} |"
            if e
            else f"| {row['factor']:g} x defaults | {row['seconds']:.4f} | nothing this fast | |"
        )
    md += [
        "",
        "The Pareto front, fastest first:",
        "",
        "| settings | image RMSE | alpha RMSE | render s | mark |",
        "|---|---|---|---|---|",
    ]
    for e in sorted((e for e in entries if e["front"]), key=lambda e: e["seconds"]):
        md.append(
            f"| {e['label']} | {e['error']:.4g} | {e['alpha_error']:.4g} | "
            f"{e['seconds']:.4f} [{e['seconds_min']:.4f}-{e['seconds_max']:.4f}] | {e['mark']} |"
        )
    md += ["", "![pareto](pareto.png)", ""]
    return md


def write_outputs(report: Report, out_dir: str) -> list[str]:
    """bench.md, bench.csv, pareto.csv, bench.json and the plots; returns their paths (bench.md first)."""
    os.makedirs(out_dir, exist_ok=True)
    written = []
    path = os.path.join(out_dir, "bench.md")
    with open(path, "w") as f:
        f.write("\n".join(_markdown(report)))
    written.append(path)
    path = os.path.join(out_dir, "bench.csv")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_FIELDS)
        for r in report.rows:
            w.writerow(
                [
                    "" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)
                    for v in dataclasses.astuple(r)
                ]
            )
    written.append(path)
    if report.budget:
        path = os.path.join(out_dir, "pareto.csv")
        fields = [
            "label",
            "error",
            "alpha_error",
            "seconds",
            "seconds_min",
            "seconds_max",
            "seconds_q1",
            "seconds_q3",
            "repeats",
            "front",
            "front_within_spread",
            "front_by_work",
            "mark",
        ]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(fields + list(report.budget["entries"][0]["settings"]))
            for e in report.budget["entries"]:
                w.writerow([e[k] for k in fields] + list(e["settings"].values()))
        written.append(path)
    path = os.path.join(out_dir, "bench.json")
    with open(path, "w") as f:
        json.dump(_finite(to_json(report)), f, indent=1, default=_json_default)
    written.append(path)
    written += _plots(report, out_dir)
    return written


def _finite(v):
    """``v`` with every NaN float as None (JSON has no NaN)."""
    if isinstance(v, float) and math.isnan(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_finite(x) for x in v]
    return v


def load_report(path: str) -> Report:
    """The :class:`~hairtool.bench.Report` a ``bench.json`` holds (to write its files again without
    measuring: ``python -m hairtool.bench_report BENCH.json OUT_DIR``)."""
    from hairtool.bench import LoadMeter, Subject

    with open(path) as f:
        d = json.load(f)
    nan = {f.name for f in dataclasses.fields(Row) if f.type in ("float", float)}
    rows = [Row(**{k: (math.nan if v is None and k in nan else v) for k, v in r.items()}) for r in d["rows"]]
    meters = []
    for m in d.get("run", []):
        meter = LoadMeter(m["part"])
        meter.started = time.mktime(time.strptime(m["started"], "%Y-%m-%d %H:%M:%S"))
        meter.seconds, meter.load_start, meter.load_end, meter.steal = (
            m["seconds"],
            m["load_start"],
            m["load_end"],
            m["steal_percent"],
        )
        meters.append(meter)
    return Report(
        rows=rows,
        budget=d.get("budget") or {},
        subjects=[
            Subject(**{k: tuple(v) if isinstance(v, list) else v for k, v in s.items()})
            for s in d["subjects"]
        ],
        meters=meters,
        notes=d.get("notes", []),
        quick=d.get("quick", False),
        children=d.get("children", 0),
        repeat=d.get("repeat", 0),
        gpu=d.get("gpu", ""),
        scenes=d.get("scenes", {}),
        code=d.get("code", ""),
    )


def _json_default(v):
    if hasattr(v, "item"):
        return v.item()
    return str(v)


def _plots(report: Report, out_dir: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    written = []
    rows = report.rows
    colours = {}
    palette = ["0.2", "tab:blue", "tab:orange", "tab:green", "tab:purple"]
    for s in dict.fromkeys(r.groom for r in rows):
        colours[s] = palette[len(colours) % len(palette)]

    def save(fig, name):
        path = os.path.join(out_dir, name)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

    for knob in knob_order(rows):
        info = KNOBS.get(knob)
        sel = [r for r in rows if r.knob == knob]
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        look = info is not None and info.kind in ("look", "exact")
        for g in dict.fromkeys(r.groom for r in sel):
            gs = [r for r in sel if r.groom == g]
            x = [r.seconds for r in gs]
            xerr = [[r.seconds - r.seconds_min for r in gs], [r.seconds_max - r.seconds for r in gs]]
            if look:
                y = list(range(len(gs)))
                ax.errorbar(x, y, xerr=xerr, fmt="o-", color=colours[g], label=g, capsize=3)
                ax.set_yticks(y, [r.setting for r in gs])
            else:
                y = [max(r.error, 1e-12) for r in gs]
                ax.errorbar(x, y, xerr=xerr, fmt="o-", color=colours[g], label=g, capsize=3)
                for r, xi, yi in zip(gs, x, y, strict=True):
                    ax.annotate(
                        r.setting.split(" ")[0],
                        (xi, yi),
                        textcoords="offset points",
                        xytext=(4, 4),
                        fontsize=7,
                    )
            for r, xi, yi in zip(gs, x, y, strict=True):
                if r.default:
                    ax.plot([xi], [yi], "o", ms=11, mfc="none", mec="crimson", mew=2)
        ax.set_xlabel(f"time of {info.timed if info else 'the run'} (s; median, min-max)")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        if look:
            ax.set_ylabel("setting")
        else:
            ax.set_ylabel(sel[0].error_unit)
            ys = [r.error for r in sel if r.error > 0]
            if ys and max(ys) / min(ys) > 20:
                ax.set_yscale("log")
        ax.set_title(f"{knob} ({info.kind if info else ''}; red: default)", fontsize=9)
        ax.legend(loc="best", fontsize=7)
        save(fig, _slug(knob) + ".png")

    cov = [r for r in rows if r.knob.startswith("coverage")]
    if cov:
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for g, k in dict.fromkeys((r.groom, r.knob) for r in cov):
            gs = [r for r in cov if r.groom == g and r.knob == k]
            style = "o-" if "alpha to coverage" in k else "^-" if "analytic" in k else "s--"
            ax.plot(
                [int(r.setting) for r in gs],
                [max(r.error, 1e-12) for r in gs],
                style,
                color=colours[g],
                label=f"{g}, {k.split(', ', 1)[1]}",
            )
        ax.set_xlabel("n (n x n samples per pixel)")
        ax.set_ylabel("mean |alpha error| against 16 x 16")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
        ax.set_title("hair coverage against samples and blending", fontsize=9)
        save(fig, "coverage.png")

    b = report.budget
    if b:
        fig, ax = plt.subplots(figsize=(6.5, 4.2))
        es = b["entries"]
        ax.plot(
            [e["seconds"] for e in es], [e["error"] for e in es], ".", color="0.7", label="every combination"
        )
        fr = sorted((e for e in es if e["front"]), key=lambda e: e["seconds"])
        ax.plot(
            [e["seconds"] for e in fr],
            [e["error"] for e in fr],
            "o-",
            color="tab:blue",
            ms=4,
            label="Pareto front",
        )
        for e in es:
            if e["mark"]:
                ax.errorbar(
                    [e["seconds"]],
                    [e["error"]],
                    xerr=[[e["seconds"] - e["seconds_min"]], [e["seconds_max"] - e["seconds"]]],
                    fmt="o",
                    ms=9,
                    mfc="none",
                    mec="crimson",
                    ecolor="crimson",
                    mew=2,
                )
                ax.annotate(
                    e["mark"],
                    (e["seconds"], e["error"]),
                    textcoords="offset points",
                    xytext=(6, 6),
                    fontsize=8,
                    color="crimson",
                )
        ax.set_xlabel("render time (s, median)")
        ax.set_ylabel("image RMSE against every knob converged")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_yscale("log")
        ax.set_title(
            f"preview knobs together: {b['scene']} at {b['resolution'][0]} x {b['resolution'][1]}", fontsize=9
        )
        ax.legend(fontsize=8)
        save(fig, "pareto.png")
    return written


if (
    __name__ == "__main__"
):  # python -m hairtool.bench_report BENCH.json OUT_DIR: the files again, from the data
    import sys

    for p in write_outputs(load_report(sys.argv[1]), sys.argv[2]):
        print(p)
