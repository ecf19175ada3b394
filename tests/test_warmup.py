"""``hairtool warmup``: after it, a second warmup and the real jobs on the sample compile no kernel.

Each step runs in its own process, as a farm's image build and its jobs would, and counts the
kernel signatures numba compiled (cache misses) and loaded from its cache. Where an earlier test of
the run compiled a kernel already, the warmup loads it: the assertions hold either way.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from conftest import REPO

from hairtool.warmup import kernel_cache_stats, warmup_groom

JOBS = [
    "write groom",
    "bake",
    "preview (opaque, PNG)",
    "preview (translucent, EXR with depth and shadow)",
]
#: With two cores or more: the bake's process, then this one's previews of the groom drawn as hair
#: (while the bake runs), then the previews of the bake.
PARALLEL_JOBS = [*JOBS[:2], "preview kernels (opaque)", "preview kernels (translucent)", *JOBS[2:]]

#: The commands a user runs after the warmup, in one process: bake the sample with the example
#: recipe, then preview the bake to PNG and to EXR with AOVs; prints the kernel counts of the process.
_JOBS = """
import json, sys
from hairtool import api
from hairtool.preview.render import preview
from hairtool.preview.scene import PreviewSettings
from hairtool.warmup import kernel_cache_stats
groom, recipe, out = sys.argv[1:4]
api.bake(groom, out + "/baked.usdc", recipe_path=recipe)
preview(out + "/baked.usdc", out + "/a.png")
preview(out + "/baked.usdc", out + "/b.exr", settings=PreviewSettings(aovs=("depth", "shadow")))
print(json.dumps(kernel_cache_stats()))
"""


def _warmup() -> dict:
    run = subprocess.run(
        [sys.executable, "-m", "hairtool", "warmup", "--json"], capture_output=True, text=True, timeout=1200
    )
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout)


def test_the_warmup_groom_is_valid_hair():
    groom = warmup_groom()
    g, s = groom.guides, groom.scalp
    assert g.num_curves == len(s.vertices) - 1 and set(g.counts.tolist()) == set(range(8, 21))
    assert np.isfinite(g.points).all() and np.isfinite(s.vertices).all()
    # every root is a scalp vertex, every strand ends below its root
    roots = g.points[np.concatenate([[0], np.cumsum(g.counts)[:-1]])]
    np.testing.assert_array_equal(roots, s.vertices[1:])
    tips = g.points[np.cumsum(g.counts) - 1]
    assert (tips[:, 1] < roots[:, 1]).all()
    # the scalp's triangles face outwards, as the readers require
    c = s.vertices[s.triangles].astype(np.float64)
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    assert (np.einsum("ij,ij->i", n, c.mean(1) - [0, 160, 0]) > 0).all()


def test_after_a_warmup_nothing_compiles(sample_groom, tmp_path):
    first = _warmup()
    assert [j["job"] for j in first["jobs"]] == (PARALLEL_JOBS if first["parallel"] else JOBS)
    assert first["compiled"] + first["loaded"] >= 20, first  # every kernel module's kernels took part
    assert all(j["seconds"] >= 0 for j in first["jobs"]) and first["cache"], first
    second = _warmup()
    assert second["compiled"] == 0 and second["loaded"] > 0, second
    run = subprocess.run(
        [sys.executable, "-c", _JOBS, str(sample_groom), str(REPO / "sample_assets" / "example_recipe.toml"),
         str(tmp_path)],
        capture_output=True, text=True, timeout=1200,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    after = json.loads(run.stdout.strip().splitlines()[-1])
    assert after["compiled"] == 0 and after["loaded"] > 0, after


def test_kernel_cache_stats_count_this_process():
    stats = kernel_cache_stats()
    assert set(stats) == {"compiled", "loaded"} and min(stats.values()) >= 0


def test_the_cold_start_benchmark_reports_compile_events(tmp_path):
    """``benchmarks/bench_cold_start.py --quick``: one small command over an empty cache, its compile
    events reported (timed figures are the benchmark's business, not the test's)."""
    out = tmp_path / "cold.json"
    run = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / "bench_cold_start.py"), "--quick", "--json", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    (only,) = json.loads(out.read_text())["runs"]
    assert only["cache"] == "empty" and only["signatures"] == len(only["events"]) > 0, only
    kernels = [e for e in only["events"] if e["function"].startswith("kernels.")]
    assert kernels and all(e["total"] >= e["self"] >= 0 for e in only["events"]), only["events"]
    assert "compiling s" in run.stdout and kernels[0]["function"].removeprefix("kernels.") in run.stdout
