"""What simulation accuracy costs (issue 21): substeps x iterations against a fine reference.

Run: ``python benchmarks/bench_simulate_accuracy.py [--frames 1-48] [--settings 1x1,2x1,4x1,8x1,8x4]
[--reference 32x8]``. Prints one Markdown table.

The scene is the README's head turn: ``sample_assets/make_sample_groom.py --animated`` (300 guides, gravity,
a head sphere and a neck capsule, the guides' ``shapeStiffness`` 0.01). Each setting runs the whole
command the user runs, ``hairtool simulate HEAD_TURN -o SIM --frames ... --set simulate.substeps=N --set
simulate.iterations=M`` in a fresh process with a warm kernel cache (one run of every setting first, so
no row pays for compiling), and is timed by its wall clock (median of ``--repeat``). The error: at every
output frame, the distance of every guide's tip to the reference run's tip, relative to the guide's rest
length; the table gives its RMS and maximum over all frames and guides.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _parse(settings: str) -> list[tuple[int, int]]:
    out = []
    for s in settings.split(","):
        a, b = s.lower().split("x")
        out.append((int(a), int(b)))
    return out


def _tips(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Tips (F, G, 3) of every output frame and the guides' rest lengths (G,)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    curves = [UsdGeom.BasisCurves(p) for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
    tips, lengths = [], []
    for c in curves:
        counts = np.asarray(c.GetCurveVertexCountsAttr().Get(), dtype=np.int64)
        ends = np.cumsum(counts) - 1
        attr = c.GetPointsAttr()
        times = attr.GetTimeSamples()
        rest = np.asarray(attr.Get(times[0]), dtype=np.float64)
        seg = np.linalg.norm(np.diff(rest, axis=0), axis=1)
        starts = ends - counts + 1
        csum = np.concatenate([[0.0], np.cumsum(seg)])
        lengths.append(csum[ends] - csum[starts])
        tips.append(np.stack([np.asarray(attr.Get(t), dtype=np.float64)[ends] for t in times]))
    return np.concatenate(tips, axis=1), np.concatenate(lengths)


def _run(scene: str, out: str, frames: str, sub: int, it: int) -> float:
    cmd = [
        sys.executable,
        "-m",
        "hairtool",
        "simulate",
        scene,
        "-o",
        out,
        "--frames",
        frames,
        "--set",
        f"simulate.substeps={sub}",
        "--set",
        f"simulate.iterations={it}",
        "-q",
    ]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", default="1-48")
    ap.add_argument("--settings", default="1x1,2x1,4x1,8x1,8x4")
    ap.add_argument("--reference", default="32x8")
    ap.add_argument("--default", default="4x1", help="the recipe's default (marked in the table)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", help="a folder to save every setting's tips to (tips_NxM.npz)")
    ap.add_argument(
        "--reference-tips", help="compare against these saved tips (e.g. another build's reference) instead"
    )
    args = ap.parse_args()
    sys.path.insert(0, HERE)
    from _common import load_average, machine, table

    ref = _parse(args.reference)[0]
    settings = [s for s in _parse(args.settings) if s != ref]  # (the reference has its own row)
    with tempfile.TemporaryDirectory() as tmp:
        scene = os.path.join(tmp, "head_turn.usda")
        subprocess.run(
            [
                sys.executable,
                os.path.join(ROOT, "sample_assets", "make_sample_groom.py"),
                "-o",
                os.path.join(tmp, "rest.usda"),
                "--animated",
                scene,
            ],
            check=True,
            capture_output=True,
        )
        outs = {s: os.path.join(tmp, f"sim_{s[0]}x{s[1]}.usdc") for s in [*settings, ref]}
        for s, out in outs.items():  # compile once (the kernel cache is shared) and make the outputs
            _run(scene, out, args.frames, *s)
        times = {s: [] for s in outs}
        for _ in range(args.repeat):  # round robin: load drifts hit every setting alike
            for s, out in outs.items():
                times[s].append(_run(scene, out, args.frames, *s))
        tips = {s: _tips(out) for s, out in outs.items()}
        if args.keep:
            os.makedirs(args.keep, exist_ok=True)
            for (a, b), (t, ln) in tips.items():
                np.savez(os.path.join(args.keep, f"tips_{a}x{b}.npz"), tips=t, lengths=ln)
        ref_tips, lengths = tips[ref]
        if args.reference_tips:
            with np.load(args.reference_tips) as z:
                ref_tips, lengths = z["tips"], z["lengths"]
        rows = []
        for s in [*settings, ref]:
            err = np.linalg.norm(tips[s][0] - ref_tips, axis=2) / np.maximum(lengths, 1e-12)[None, :]
            label = f"{s[0]} x {s[1]}" + (" (default)" if f"{s[0]}x{s[1]}" == args.default else "")
            label += " (reference)" if s == ref else ""
            t = times[s]
            rows.append(
                [
                    label,
                    f"{statistics.median(t):.2f} [{min(t):.2f}-{max(t):.2f}]",
                    f"{np.sqrt(np.mean(err**2)):.3f}",
                    f"{err.max():.3f}",
                ]
            )
    print(f"Machine: {machine()}\n")
    print(
        f"## `hairtool simulate` of the README head turn (300 guides), frames {args.frames}: "
        f"tip error against {ref[0]} x {ref[1]}\n"
    )
    print(
        table(
            [
                "substeps x iterations",
                f"whole command s (median [min-max] of {args.repeat})",
                "tip RMS / length",
                "tip max / length",
            ],
            rows,
        )
    )
    la = load_average()
    print(f"\n1-minute load average after the runs: {la:.2f}" if la is not None else "")


if __name__ == "__main__":
    main()
