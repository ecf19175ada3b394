"""Interpolation benchmark: throughput, accuracy vs points per child, float32/64, LOD, end-to-end bake.

Run: ``python benchmarks/bench_interpolate.py [--million]``. Prints Markdown tables; the accuracy
sweeps come from :mod:`hairtool.bench` (``hairtool bench``).
Targets (issue 5): >= 50 M output points/s for 100k children x 16 points from the 200-guide
sample, all modes on; ``hairtool bake`` of 100k children end to end (USD write included) < 3 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from _common import REPO, fresh_process_seconds, machine, median_time, sample_module, table

from hairtool.bake import bake
from hairtool.interpolate import Interpolator
from hairtool.recipe import load_recipe, recipe_to_dict


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--million", action="store_true", help="also bake 1M children and report peak memory")
    args = ap.parse_args()
    print(f"Machine: {machine()}\n")
    make = sample_module()
    groom = make.build_sample_groom(num_guides=200)
    recipe = load_recipe(None, {"children.count": 100_000})
    d = recipe_to_dict(recipe)
    b = bake(groom, recipe)
    interp = Interpolator(b, groom.guides, d, groom.meters_per_unit)
    interp()
    t = median_time(interp, repeat=7)
    n_points = b.num_children * d["output"]["points_per_child"]
    print(
        "## Throughput: 100k children x 16 points from 200 guides (multi-strand + clump 0.5 + deviations + widths)\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "s.usda")
        from hairtool.usd import write_groom

        write_groom(path, groom)
        first = fresh_process_seconds(
            "import time; from hairtool.usd import read_groom; from hairtool.bake import bake;"
            "from hairtool.recipe import load_recipe, recipe_to_dict; from hairtool.interpolate import Interpolator;"
            f"g,_=read_groom({path!r}); r=load_recipe(None, {{'children.count': 100000}}); b=bake(g, r);"
            "i=Interpolator(b, g.guides, recipe_to_dict(r), g.meters_per_unit); t=time.perf_counter(); i();"
            "print(f'first interpolation in a fresh process: {time.perf_counter()-t:.3f} s')"
        )
        rows = [["warm (median of 7)", round(t, 4), round(n_points / t / 1e6, 1)]]
        print(table(["run", "seconds", "M points/s"], rows))
        print(f"\nfresh process incl. imports, read, bake and first interpolation: {first:.2f} s\n")

        print(
            "## `hairtool bake` end to end, 100k children (read, validate, bake, interpolate, write .usdc)\n"
        )
        rows = []
        cold = os.path.join(tmp, "numba_cache")
        runs = (
            ("empty numba cache (every kernel compiles: once per install)", {"NUMBA_CACHE_DIR": cold}),
            ("then with the cache it filled", {"NUMBA_CACHE_DIR": cold}),
            ("first, the usual cache", {}),
            ("second", {}),
        )
        for i, (run, extra_env) in enumerate(runs):
            out = os.path.join(tmp, f"b_{i}.usdc")
            t0 = time.perf_counter()
            proc = subprocess.run(
                [sys.executable, "-m", "hairtool", "bake", path, "-o", out, "--children", "100000", "--json"],
                check=True,
                capture_output=True,
                text=True,
                cwd=REPO,
                env={**os.environ, **extra_env},
            )
            wall = time.perf_counter() - t0
            import json

            timings = json.loads(proc.stdout)["timings"]
            inside = sum(v for k, v in timings.items() if "." not in k)
            rows.append([run, round(wall, 2), round(inside, 2), os.path.getsize(out) // 2**20])
        print(table(["CLI run", "wall s (with Python start-up)", "s inside the command", "file MB"], rows))
        stage_rates(path, tmp, b, groom, d, n_points)

    print("\n## Accuracy against time (points per child, float32/64, LOD levels, ...)\n")
    from hairtool.bench import interpolation_knobs

    for r in interpolation_knobs(groom, 20_000, 3):
        print(f"- {r.knob} {r.setting}: {r.seconds:.4f} s, {r.error:.3g} {r.error_unit} {r.extra}")
    print("\n(the full sweep of every knob: `hairtool bench`)")

    if args.million:
        million(groom)


#: Blender's Interpolate Curves on this stage, as issue 20 quotes it (hairtool's 14 M points/s then
#: was 2.6x Blender's, measured the same run): not measured here (no Blender on this machine).
BLENDER_POINTS_PER_S = 14e6 / 2.6


def stage_rates(path, tmp, b, groom, d, n_points) -> None:
    """The interpolation stage as ``hairtool bake`` runs it (its ``interpolate`` timing: the
    interpolator's set-up for the rest pose, every LOD level, the level primvars), in fresh
    processes with the usual (warm) cache, with the background preload of cached kernels
    (:func:`hairtool.prefetch.preload`) and without it; and in this process (set-up + call)."""
    import json
    import statistics

    print("\n## The bake command's interpolate stage, 100k children x 16 points from 200 guides\n")
    rows = []
    for label, extra in (
        ("CLI, warm cache, preload on (default)", {}),
        ("CLI, HAIRTOOL_PREFETCH=0", {"HAIRTOOL_PREFETCH": "0"}),
    ):
        stage, total = [], []
        for i in range(5):
            out = os.path.join(tmp, f"stage_{i}.usdc")
            proc = subprocess.run(
                [sys.executable, "-m", "hairtool", "bake", path, "-o", out, "--children", "100000", "--json"],
                check=True,
                capture_output=True,
                text=True,
                cwd=REPO,
                env={**os.environ, **extra},
            )
            timings = json.loads(proc.stdout)["timings"]
            stage.append(timings["interpolate"])
            total.append(timings["total"])
        t = statistics.median(stage)
        rows.append(
            [
                label,
                round(t, 4),
                round(n_points / t / 1e6, 1),
                round(n_points / t / BLENDER_POINTS_PER_S, 1),
                round(statistics.median(total), 2),
            ]
        )

    def setup_and_call():
        Interpolator(b, groom.guides, d, groom.meters_per_unit)()

    t = median_time(setup_and_call, repeat=7)
    rows.append(
        [
            "in process: new Interpolator + call (set-up included)",
            round(t, 4),
            round(n_points / t / 1e6, 1),
            round(n_points / t / BLENDER_POINTS_PER_S, 1),
            "-",
        ]
    )
    print(
        table(
            [
                "run (median of 5 / 7)",
                "stage s",
                "M points/s",
                "x Blender's rate (issue 20's figure)",
                "command total s",
            ],
            rows,
        )
    )


#: (children, chunk_children) of the --million runs: the first holds the whole level in one prim
#: (chunk_children >= children: the layout of small grooms, and of every groom before chunked
#: output); then the chunk size at 1M children; then the groom size at a fixed chunk
MILLION_RUNS = [
    (1_000_000, 1_000_000),
    (1_000_000, 250_000),
    (1_000_000, 100_000),
    (1_000_000, 50_000),
    (250_000, 100_000),
    (500_000, 100_000),
]

#: One bake in a fresh process (``api.bake``, what ``hairtool bake`` runs). Prints JSON: the report's
#: counts and timings and three memory figures (KiB) read from /proc/self/status: ``rss`` when the
#: hair starts (groom, bake data and maps in memory: the O(children) part no chunking removes),
#: ``peak_before`` the peak up to then (the bake), ``peak_after`` the peak from then to the end
#: (interpolation and USD write of guides, scalp, bake data and hair). VmHWM is reset in between
#: through /proc/self/clear_refs, which also resets what ``/usr/bin/time`` and ``ru_maxrss`` would
#: report, so the process peak is max(peak_before, peak_after).
_PROBE = """
import json, sys
from hairtool import api

def kib(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])

state, hair_levels = {}, api._hair_levels

def probed(*args, **kwargs):
    state["rss"], state["peak_before"] = kib("VmRSS"), kib("VmHWM")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return hair_levels(*args, **kwargs)

api._hair_levels = probed
groom, out, children, chunk = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
level = {"fraction": 1.0, "points": 32, "width_scale": 1.0, "distance": 0.0}
report = api.bake(groom, out, overrides={"children.count": children, "output.points_per_child": 32,
                                         "output.chunk_children": chunk, "lod": [level]})
print(json.dumps({"counts": report.counts, "timings": report.timings, "peak_after": kib("VmHWM"), **state}))
"""


def million(groom) -> None:
    """A bake of up to 1M children x 32 points (one LOD level), each in a fresh process: wall time
    and peak RSS against chunk size and against groom size."""
    from hairtool.usd import write_groom

    print("\n## 1M children x 32 points: `hairtool bake`, peak memory against chunk size\n")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "s.usda")
        write_groom(path, groom)
        for children, chunk in MILLION_RUNS:
            out = os.path.join(tmp, f"m_{children}_{chunk}.usdc")
            t0 = time.perf_counter()
            args = [path, out, str(children), str(chunk)]
            proc = subprocess.run(
                [sys.executable, "-c", _PROBE, *args],
                check=True,
                capture_output=True,
                text=True,
                cwd=REPO,
            )
            wall = time.perf_counter() - t0
            report = json.loads(proc.stdout.strip().splitlines()[-1])
            peak = max(report["peak_before"], report["peak_after"])
            layers = report["counts"].get("hair_layers", 0)
            hair = os.path.join(tmp, f"m_{children}_{chunk}_hair")
            size = os.path.getsize(out) + sum(
                os.path.getsize(os.path.join(hair, f)) for f in (os.listdir(hair) if layers else [])
            )
            rows.append(
                [
                    children,
                    chunk,
                    f"{layers} chunk layers" if layers else "one prim",
                    round(wall, 1),
                    round(report["timings"]["interpolate"] + report["timings"]["write"], 1),
                    round(peak / 2**20, 2),
                    round(report["peak_before"] / 2**20, 2),
                    round(report["rss"] / 2**20, 2),
                    round((report["peak_after"] - report["rss"]) / 2**20, 2),
                    size // 2**20,
                ]
            )
            for name in os.listdir(tmp):  # keep the disk use to one run's
                if name.startswith("m_"):
                    full = os.path.join(tmp, name)
                    shutil.rmtree(full) if os.path.isdir(full) else os.unlink(full)
    print(
        table(
            [
                "children",
                "chunk_children",
                "hair layout",
                "wall s",
                "interpolate + write s",
                "peak RSS GiB",
                "peak of the bake GiB",
                "RSS after the bake GiB",
                "interpolate + write peak above it GiB",
                "files MB",
            ],
            rows,
        )
    )
    print(
        "\npeak RSS: the whole process; peak of the bake: up to the end of the bake and maps; RSS "
        "after the bake: groom, bake data and maps in memory (O(children)); interpolate + write peak: "
        "the most the hair's interpolation and the USD write add on top (bounded by chunk_children "
        "once chunked, plus the output layer's copy of the bake data)."
    )


if __name__ == "__main__":
    main()
