"""What accuracy costs in curve geometry: tessellation error, tangent error and time per level k.

Run ``python benchmarks/bench_geometry.py`` (``--quick`` for a smaller run); it prints Markdown
tables (copied into docs/geometry.md with the machine they ran on):

1. For k = 1, 2, 4, 8, 16 samples per span on each groom: the largest and mean distance of the
   exact curve from the tessellated polyline (relative to each hair's length), the angle between the
   exact tangent and (a) the polyline segment's direction, (b) the tessellated tangents interpolated
   along the segment, and the time to tessellate with frames.  "Exact" is the same B-spline
   evaluated at 256 samples per span (its agreement with scipy is a test); the coarse polyline's
   segment j of span s is compared with the dense samples of t in [j/k, (j+1)/k].
2. Rotation-minimizing frames against a naive fixed-up-vector frame N = normalize(up - (up.T) T):
   time (inside ``tessellate``, as its extra over ``evaluate``; and on the samples alone, through
   ``rotation_minimizing_frames``, against the naive frame's kernel), and flips (N_i . N_i+1 < 0
   where T_i . T_i+1 > 0, between defined normals) and undefined normals (T parallel to up) on the
   hard cases and the real grooms.
3. Throughput: 100k curves x 16 control points, k = 4, with tangents and frames: warm (fresh output
   arrays, and reusing them with ``out=``), and the first call in a fresh process (JIT compile with
   an empty numba cache, and with the cache filled); and, for the machine's state at that moment, the
   time to only store as many bytes (no computing), into fresh arrays and into reused ones.

Grooms: a synthetic curly groom made here with numpy; ``sample_assets/sample_groom.usda`` when it
exists (read with hairtool.usd); the Sintel guides ``../shared/assets/sintel_lite/sintel_lite.usdc``
``/Groom/guides`` when present (read with pxr here, in the benchmark only).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import get_num_threads, njit, prange

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hairtool import geometry as geo  # noqa: E402
from hairtool.curves import Basis, Curves  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from _common import StealMeter  # noqa: E402

SINTEL = ROOT.parent / "shared" / "assets" / "sintel_lite" / "sintel_lite.usdc"
if not SINTEL.exists():
    SINTEL = Path("/work/shared/assets/sintel_lite/sintel_lite.usdc")
SAMPLE = ROOT / "sample_assets" / "sample_groom.usda"
LEVELS = (1, 2, 4, 8, 16)
DENSE = 256


# ------------------------------------------------------------------------------------------
# grooms


def curly_groom(num: int, seed: int = 0) -> Curves:
    """Curly strands: helices of varying radius and pitch around a drooping axis, with noise."""
    rng = np.random.default_rng(seed)
    n = 24
    s = np.linspace(0, 1, n)
    strands = []
    for _ in range(num):
        length = rng.uniform(10, 30)
        radius = rng.uniform(0.3, 1.5)
        turns = rng.uniform(2, 7)
        phase = rng.uniform(0, 2 * np.pi)
        a = 2 * np.pi * turns * s + phase
        axis = np.stack([0.3 * length * s**2, -length * s, np.zeros(n)], 1)  # grows down, bending outwards
        curl = (
            np.stack([radius * np.cos(a), np.zeros(n), radius * np.sin(a)], 1) * np.minimum(1, 4 * s)[:, None]
        )
        root = rng.normal(size=3) * 5
        strands.append(root + axis + curl + rng.normal(scale=0.05, size=(n, 3)))
    pts = np.concatenate(strands).astype(np.float32)
    return Curves(pts, np.full(num, n, np.int32), np.full(num, Basis.LINEAR, np.int8))


def sintel_guides() -> Curves | None:
    if not SINTEL.exists():
        return None
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(SINTEL))
    prim = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/guides"))
    pts = np.asarray(prim.GetPointsAttr().Get(), dtype=np.float32)
    counts = np.asarray(prim.GetCurveVertexCountsAttr().Get(), dtype=np.int32)
    return Curves(pts, counts, np.full(len(counts), Basis.LINEAR, np.int8))


def sample_groom() -> Curves | None:
    if not SAMPLE.exists():
        return None
    from hairtool.usd import read_groom

    result = read_groom(SAMPLE)
    groom = result[0] if isinstance(result, tuple) else result
    return groom.guides


def hard_cases() -> Curves:
    """Strands that break naive frames: through +Y (the up vector), along it, hairpins, tight curls."""
    curves = []
    for a in (np.linspace(-np.pi / 2, np.pi / 2, 12), np.linspace(-np.pi / 2, np.pi / 3, 11)):
        curves.append(np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1))  # tangent passes through +Y
    curves.append(np.stack([np.zeros(8), np.linspace(0, 3, 8), np.zeros(8)], 1))  # straight up
    curves.append(np.stack([np.zeros(8), -np.linspace(0, 3, 8), np.zeros(8)], 1))  # straight down
    curves.append(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1e-3, 0], [0, 1e-3, 0]], float))  # hairpin
    curves.append(
        np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [1e-3, 1, 0], [1e-3, 0, 0]], float)
    )  # hairpin up
    t = np.linspace(0, 6 * np.pi, 40)
    curves.append(np.stack([0.05 * np.cos(t), t / 6, 0.05 * np.sin(t)], 1))  # thin helix along +Y
    curves.append(np.stack([np.cos(t), t / 20, np.sin(t)], 1))  # flat helix
    loop = np.linspace(-np.pi / 2, 1.5 * np.pi, 20)
    curves.append(np.stack([np.cos(loop), 1 + np.sin(loop), 0.1 * loop], 1))  # loop over the top
    pts = np.concatenate(curves)
    return Curves(
        pts, np.array([len(c) for c in curves], np.int32), np.full(len(curves), Basis.LINEAR, np.int8)
    )


# ------------------------------------------------------------------------------------------
# measurements


def _time(fn, repeat: int, batch_seconds: float = 0.05) -> float:
    """Best time per call over ``repeat`` batches of calls lasting at least ``batch_seconds`` each
    (the minimum is the figure least disturbed by other processes on a shared machine)."""
    t0 = time.perf_counter()
    fn()
    calls = max(1, int(batch_seconds / max(time.perf_counter() - t0, 1e-6)))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def accuracy(curves: Curves, k: int, exact: geo.Tessellation) -> dict[str, float]:
    """Distance of the exact curve from the k-polyline and tangent errors, per dense sample."""
    tess = geo.tessellate(curves, k, frames=False, dtype=np.float64)
    per = DENSE // k
    dist_max, dist_sum, ang_seg_max, ang_seg_sum, ang_lerp_max, ang_lerp_sum, count = 0.0, 0.0, 0, 0, 0, 0, 0
    for c in range(curves.num_curves):
        xe = exact.curve(c)
        te = exact.tangents[exact.offsets[c] : exact.offsets[c + 1]]
        if len(xe) < 2:
            continue
        length = float(np.linalg.norm(np.diff(xe, axis=0), axis=1).sum())
        if length == 0:
            continue
        xc = tess.curve(c)
        tc = tess.tangents[tess.offsets[c] : tess.offsets[c + 1]]
        m = np.arange(len(xe))
        seg = np.minimum(m // per, len(xc) - 2)  # coarse segment holding each dense sample
        u = (m - seg * per) / per
        a, b = xc[seg], xc[seg + 1]
        ab = b - a
        d2 = np.einsum("ij,ij->i", ab, ab)
        w = np.clip(np.einsum("ij,ij->i", xe - a, ab) / np.where(d2 > 0, d2, 1), 0, 1)
        dist = np.linalg.norm(xe - (a + w[:, None] * ab), axis=1) / length
        seg_dir = ab / np.maximum(np.sqrt(d2), 1e-300)[:, None]
        lerp = (1 - u)[:, None] * tc[seg] + u[:, None] * tc[seg + 1]
        lerp /= np.maximum(np.linalg.norm(lerp, axis=1), 1e-300)[:, None]
        ang_seg = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seg_dir, te), -1, 1)))
        ang_lerp = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", lerp, te), -1, 1)))
        dist_max = max(dist_max, float(dist.max()))
        ang_seg_max = max(ang_seg_max, float(ang_seg.max()))
        ang_lerp_max = max(ang_lerp_max, float(ang_lerp.max()))
        dist_sum += float(dist.sum())
        ang_seg_sum += float(ang_seg.sum())
        ang_lerp_sum += float(ang_lerp.sum())
        count += len(dist)
    return {
        "dist_max": dist_max,
        "dist_mean": dist_sum / max(count, 1),
        "seg_max": ang_seg_max,
        "seg_mean": ang_seg_sum / max(count, 1),
        "lerp_max": ang_lerp_max,
        "lerp_mean": ang_lerp_sum / max(count, 1),
    }


def accuracy_table(name: str, curves: Curves, repeat: int) -> str:
    exact = geo.tessellate(curves, DENSE, frames=False, dtype=np.float64)
    rows = [
        f"**{name}**: {curves.num_curves} curves, {curves.num_points} control points "
        f"(distance relative to each hair's length; angles in degrees)",
        "",
        "| k | samples | max dist | mean dist | max angle, segment | mean angle, segment "
        "| max angle, interp. T | mean angle, interp. T | time (frames, float32) | Mvert/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k in LEVELS:
        acc = accuracy(curves, k, exact)
        geo.tessellate(curves, k)
        seconds = _time(lambda k=k: geo.tessellate(curves, k), repeat)
        samples = int(geo.sample_counts(curves, k).sum())
        rows.append(
            f"| {k} | {samples} | {acc['dist_max']:.2e} | {acc['dist_mean']:.2e} | {acc['seg_max']:.2f} | "
            f"{acc['seg_mean']:.3f} | {acc['lerp_max']:.2f} | {acc['lerp_mean']:.3f} | "
            f"{seconds * 1e3:.2f} ms | {samples / seconds / 1e6:.1f} |"
        )
    return "\n".join(rows)


@njit(cache=True, parallel=True)
def naive_frames(tangents, up, out):
    """N = normalize(up - (up.T) T) per sample (NaN where T is parallel to up)."""
    for i in prange(len(tangents)):
        d = up[0] * tangents[i, 0] + up[1] * tangents[i, 1] + up[2] * tangents[i, 2]
        x = up[0] - d * tangents[i, 0]
        y = up[1] - d * tangents[i, 1]
        z = up[2] - d * tangents[i, 2]
        inv = 1.0 / np.sqrt(x * x + y * y + z * z)
        out[i, 0] = x * inv
        out[i, 1] = y * inv
        out[i, 2] = z * inv


def flips(tess: geo.Tessellation, normals: np.ndarray) -> tuple[int, int]:
    """(flips, undefined): N reversing (N . N' < 0) between consecutive defined normals of a curve
    whose tangents do not reverse (T . T' > 0), and the count of undefined (non-finite) normals."""
    defined = np.isfinite(normals).all(axis=1)
    count = 0
    for c in range(tess.num_curves):
        idx = np.arange(tess.offsets[c], tess.offsets[c + 1])[defined[tess.offsets[c] : tess.offsets[c + 1]]]
        if len(idx) < 2:
            continue
        a, b = idx[:-1], idx[1:]
        forward = np.einsum("ij,ij->i", tess.tangents[a], tess.tangents[b]) > 0
        flipped = np.einsum("ij,ij->i", normals[a], normals[b]) < 0
        count += int((forward & flipped).sum())
    return count, int((~defined).sum())


def frames_table(grooms: dict[str, Curves], repeat: int) -> str:
    rows = [
        "| curves | samples | RMF in tessellate (over evaluate) | RMF on the samples | naive | RMF flips "
        "| naive flips | naive undefined |",
        "|---|---|---|---|---|---|---|---|",
    ]
    up = np.array([0, 1, 0], np.float32)
    for name, curves in grooms.items():
        tess = geo.tessellate(curves, 4)
        base = _time(lambda c=curves: geo.evaluate(c, 4), repeat)
        full = _time(lambda c=curves: geo.tessellate(c, 4), repeat)
        naive = np.empty_like(tess.tangents)
        with np.errstate(all="ignore"):
            naive_frames(tess.tangents, up, naive)
            tangents = tess.tangents
            t_naive = _time(lambda t=tangents: naive_frames(t, up, np.empty_like(t)), repeat)
        t_rmf = _time(lambda t=tess: geo.rotation_minimizing_frames(t.points, t.tangents, t.counts), repeat)
        rmf_flips, _ = flips(tess, tess.normals)
        naive_flips, undefined = flips(tess, naive)
        rows.append(
            f"| {name} | {tess.num_samples} | {(full - base) * 1e3:.2f} ms | {t_rmf * 1e3:.2f} ms | "
            f"{t_naive * 1e3:.2f} ms | {rmf_flips} | {naive_flips} | {undefined} |"
        )
    return "\n".join(rows)


_FIRST_RUN = """
import sys, time
t0 = time.perf_counter()
sys.path.insert(0, {root!r})
import numpy as np
from hairtool import geometry as geo
from hairtool.curves import Curves, Basis
rng = np.random.default_rng(0)
C, n = {curves}, 16
pts = np.cumsum(rng.normal(size=(C, n, 3)).astype(np.float32) * 0.1 + [0, 1, 0], axis=1)
cv = Curves(pts.reshape(-1, 3).astype(np.float32), np.full(C, n, np.int32), np.full(C, Basis.LINEAR, np.int8))
t1 = time.perf_counter()
tess = geo.tessellate(cv, 4)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


@njit(cache=True, parallel=True)
def store_only(a, b, c, d):
    """The memory floor: store what the tessellation stores (four (S, 3) float32 arrays), computing nothing."""
    n = a.shape[0]
    for blk in prange(64):
        for i in range(blk * n // 64, (blk + 1) * n // 64):
            x = np.float32(i)
            for j in range(3):
                a[i, j] = x
                b[i, j] = x
                c[i, j] = x
                d[i, j] = x


def throughput_table(num_curves: int, repeat: int) -> str:
    rng = np.random.default_rng(0)
    n = 16
    pts = np.cumsum(rng.normal(size=(num_curves, n, 3)).astype(np.float32) * 0.1 + [0, 1, 0], axis=1)
    cv = Curves(
        pts.reshape(-1, 3).astype(np.float32),
        np.full(num_curves, n, np.int32),
        np.full(num_curves, Basis.LINEAR, np.int8),
    )
    geo.tessellate(cv, 4)
    samples = int(geo.sample_counts(cv, 4).sum())
    rows = [
        f"{num_curves} curves x {n} control points, k = 4: {samples} output vertices "
        f"(points, tangents, normals, binormals: {samples * 48 / 1e6:.0f} MB float32)",
        "",
        "| run | time | Mvert/s |",
        "|---|---|---|",
    ]
    fresh = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        tess = geo.tessellate(cv, 4)
        fresh.append(time.perf_counter() - t0)
        del tess
    reuse_buf = geo.tessellate(cv, 4)
    reused = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        geo.tessellate(cv, 4, out=reuse_buf)
        reused.append(time.perf_counter() - t0)
    points_only = _time(lambda: geo.evaluate(cv, 4), repeat)
    mb = f"{samples * 48 / 1e6:.0f} MB"
    # the machine's memory floor at this moment (on this shared VM it moves by 2x between hours)
    floor = [np.empty((samples, 3), np.float32) for _ in range(4)]
    store_only(*floor)
    floor_reused = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        store_only(*floor)
        floor_reused.append(time.perf_counter() - t0)
    del floor
    floor_fresh = []
    for _ in range(repeat):
        floor = [np.empty((samples, 3), np.float32) for _ in range(4)]
        t0 = time.perf_counter()
        store_only(*floor)
        floor_fresh.append(time.perf_counter() - t0)
        del floor
    for label, seconds in (
        ("warm, fresh outputs, best", min(fresh)),
        ("warm, fresh outputs, median", statistics.median(fresh)),
        ("warm, reused outputs (`out=`), best", min(reused)),
        ("warm, reused outputs (`out=`), median", statistics.median(reused)),
        ("warm, points + tangents only (`evaluate`), best", points_only),
        (f"floor: only storing the same {mb} into fresh arrays, median", statistics.median(floor_fresh)),
        (f"floor: only storing the same {mb} into reused arrays, median", statistics.median(floor_reused)),
    ):
        rows.append(f"| {label} | {seconds * 1e3:.1f} ms | {samples / seconds / 1e6:.1f} |")
    # first call in a fresh process: empty numba cache (compiles), then the cache it filled
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = _FIRST_RUN.format(root=str(ROOT), curves=num_curves)
        for label in (
            "first call, fresh process, empty cache (JIT compile)",
            "first call, fresh process, cache",
        ):
            out = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            setup, first = (float(v) for v in out.stdout.split())
            rows.append(
                f"| {label} | {first * 1e3:.0f} ms (import {setup:.2f} s) | {samples / first / 1e6:.1f} |"
            )
    return "\n".join(rows)


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return (
        f"{cpu}, {os.cpu_count()} cores, numba {numba.__version__} ({get_num_threads()} threads), "
        f"numpy {np.__version__}, Python {platform.python_version()}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller grooms and fewer repeats")
    parser.add_argument(
        "--only", choices=("accuracy", "frames", "throughput"), help="run one section (default: all)"
    )
    parser.add_argument("--repeat", type=int, default=None, help="timed batches per figure (default 7)")
    args = parser.parse_args()
    repeat = args.repeat or (3 if args.quick else 7)
    steal = StealMeter()
    print(f"Machine: {machine()}; load average at start {os.getloadavg()[0]:.2f}\n")
    if args.only == "throughput":
        print(throughput_table(20_000 if args.quick else 100_000, repeat))
        print(f"\nLoad average at the end: {os.getloadavg()[0]:.2f}; {steal.line()}")
        return
    grooms = {"synthetic curly groom": curly_groom(200 if args.quick else 1000)}
    sample = sample_groom()
    if sample is not None:
        grooms["sample_groom.usda"] = sample
    sintel = sintel_guides()
    if sintel is not None:
        grooms["Sintel guides"] = sintel
    if sample is None:
        print("(sample_assets/sample_groom.usda not found: skipped)\n")
    if sintel is None:
        print(f"({SINTEL} not found: skipped)\n")
    if args.only in (None, "accuracy"):
        print("## Accuracy and time per tessellation level\n")
        for name, curves in grooms.items():
            print(accuracy_table(name, curves, repeat) + "\n")
    if args.only in (None, "frames"):
        print("## Rotation-minimizing vs naive fixed-up frames (k = 4, up = +Y)\n")
        print(frames_table({"hard cases": hard_cases(), **grooms}, repeat) + "\n")
    if args.only == "accuracy" or args.only == "frames":
        print(f"Load average at the end: {os.getloadavg()[0]:.2f}; {steal.line()}")
        return
    print("## Throughput\n")
    print(throughput_table(20_000 if args.quick else 100_000, repeat))
    print(
        f"\nLoad average at the end: {os.getloadavg()[0]:.2f} (other processes on the machine skew timings); "
        + steal.line()
    )


if __name__ == "__main__":
    main()
