"""Cold start: what each command costs the first time (numba compiling hairtool's kernels) and warm.

Each command runs in a fresh Python process.  Cold: ``NUMBA_CACHE_DIR`` is a new empty folder, so
every kernel signature the command uses is compiled.  Warm: the same command again over the cache
the cold run filled.  Per run it reports the wall time of the whole process (interpreter start,
imports, the command) and every kernel signature numba compiled with its compile time, from numba's
own ``numba:compile`` events (``numba.core.event``): *self* is the time spent compiling that
signature less the time of the signatures it compiled on the way (its callees that were not in
the cache), *total* includes them.  The load average and the CPU time the hypervisor stole during
each run are printed with it (the machine is shared; wall times of a run with much steal read slow).
A cold ``bake`` or ``preview`` starts a second process that compiles kernels ahead
(``hairtool/prefetch.py``); its compiles are not among the command's events, only in its wall time.

    python benchmarks/bench_cold_start.py                     # bake, preview, warmup: cold then warm
    python benchmarks/bench_cold_start.py --commands bake     # some of them
    python benchmarks/bench_cold_start.py --quick             # one small command (validate), cold only
    python benchmarks/bench_cold_start.py --json out.json     # also the raw figures

The commands (as a newcomer types them, from the repository root):

    hairtool bake sample_assets/sample_groom.usda -o OUT --recipe sample_assets/example_recipe.toml
    hairtool preview OUT -o x.png
    hairtool warmup

``preview`` cold runs over an empty cache of its own (it compiles everything it uses, the kernels it
shares with ``bake`` included); the row "preview after bake" is the README's order, the first preview
over the cache the first bake filled.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# --------------------------------------------------------------------------------------------
# the child: run one hairtool command in this process and record numba's compile events


def _function_name(dispatcher) -> str:
    func = dispatcher.py_func
    return f"{func.__module__.removeprefix('hairtool.')}.{func.__qualname__}"


def brief(event: dict) -> str:
    """A signature in a few words: the function, its argument count, the float types of its arrays
    and its literal arguments (``tessellate.tessellate_kernel(21 args, f32 arrays)``)."""
    args = event["args"]
    floats = sorted({a.split("[")[0] for a in args if "[" in a and a.startswith("f")})
    literals = [a for a in args if a.startswith("Literal")]
    parts = [f"{len(args)} args"] + ([f"{'+'.join(floats)} arrays"] if floats else []) + literals
    return f"{event['function'].removeprefix('kernels.')}({', '.join(parts)})"


def _short_type(t) -> str:
    """numba's type names, shortened: array(float32, 2d, C) -> f32[:,:]C, float64 -> f64."""
    from numba.core import types

    short = {"float32": "f32", "float64": "f64", "int64": "i64", "int32": "i32", "int8": "i8",
             "uint8": "u8", "uint32": "u32", "uint64": "u64", "bool": "b1", "boolean": "b1"}  # fmt: skip
    if isinstance(t, types.Array):
        dims = ",".join(":" * t.ndim)
        layout = "" if t.layout == "A" else t.layout
        ro = "" if t.mutable else " ro"
        return f"{short.get(str(t.dtype), str(t.dtype))}[{dims}]{layout}{ro}"
    name = str(t)
    for long, s in short.items():
        name = name.replace(long, s)
    return name


def _child(out_json: str, argv: list[str]) -> int:
    """Run ``hairtool ARGV`` with a listener on numba's compile events; write them to OUT_JSON."""
    t_start = time.perf_counter()
    from numba.core import event

    events = []
    stack = []

    class Recorder(event.Listener):
        def on_start(self, ev):
            stack.append([time.perf_counter(), 0.0])

        def on_end(self, ev):
            t0, nested = stack.pop()
            total = time.perf_counter() - t0
            if stack:
                stack[-1][1] += total
            data = ev.data or {}
            disp = data.get("dispatcher")
            function = _function_name(disp) if disp is not None else "?"
            args = [_short_type(a) for a in data.get("args", ())]
            events.append({"function": function, "args": args, "signature": f"{function}({', '.join(args)})",
                           "self": total - nested, "total": total, "depth": len(stack)})  # fmt: skip

    event.register("numba:compile", Recorder())
    code = 0
    try:
        from hairtool.cli import main

        main(argv, prog_name="hairtool")
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        with open(out_json, "w") as f:
            json.dump({"events": events, "seconds_in_python": time.perf_counter() - t_start, "rc": code}, f)
    return code


# --------------------------------------------------------------------------------------------
# the parent: run the commands cold and warm


def run_command(argv: list[str], cache_dir: Path, cwd: Path) -> dict:
    """One fresh process of ``hairtool ARGV`` with NUMBA_CACHE_DIR=cache_dir: wall time, compile events."""
    from _common import StealMeter, load_average

    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir))
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out_json = f.name
    load = load_average()
    steal = StealMeter()
    t = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, __file__, "--child", out_json, "--", *argv],
        cwd=cwd, env=env, capture_output=True, text=True,
    )  # fmt: skip
    wall = time.perf_counter() - t
    with open(out_json) as f:
        rec = json.load(f)
    os.unlink(out_json)
    if proc.returncode != 0:
        raise RuntimeError(f"hairtool {' '.join(argv)} exited {proc.returncode}:\n{proc.stderr[-3000:]}")
    events = rec["events"]
    top = [e for e in events if e["depth"] == 0]
    return {
        "argv": argv,
        "wall": wall,
        "compile": sum(e["total"] for e in top),
        "signatures": len(events),
        "events": sorted(events, key=lambda e: -e["self"]),
        "load_at_start": load,
        "load_at_end": load_average(),
        "steal_percent": steal.percent(),
    }


def _fmt_load(r: dict) -> str:
    a, b = r["load_at_start"], r["load_at_end"]
    return "n/a" if a is None else f"{a:.2f} / {b:.2f}"


def _fmt_steal(r: dict) -> str:
    return "n/a" if r["steal_percent"] is None else f"{r['steal_percent']:.0f} %"


def summary_table(rows: list[tuple[str, str, dict]]) -> str:
    from _common import table

    body = [
        [name, cache, f"{r['wall']:.1f}", f"{r['compile']:.1f}", r["signatures"], _fmt_load(r), _fmt_steal(r)]
        for name, cache, r in rows
    ]
    header = ["command", "numba cache", "wall s", "compiling s", "signatures compiled",
              "load avg (start / end)", "steal"]  # fmt: skip
    return table(header, body)


def signature_table(r: dict, top: int | None, full: bool = False) -> str:
    from _common import table

    events = r["events"] if top is None else r["events"][:top]
    body = [
        [f"`{e['signature'] if full else brief(e)}`", f"{e['self']:.2f}", f"{e['total']:.2f}"] for e in events
    ]
    rest = r["events"][len(events) :]
    if rest:
        body.append([f"({len(rest)} more)", f"{sum(e['self'] for e in rest):.2f}", ""])
    return table(["signature", "self s", "total s"], body)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--commands", default="bake,preview,warmup", help="comma-separated: bake,preview,warmup"
    )
    parser.add_argument(
        "--quick", action="store_true", help="one small command (validate the sample), cold only"
    )
    parser.add_argument("--top", type=int, default=None, help="signatures listed per run (default: all)")
    parser.add_argument("--full-signatures", action="store_true", help="every argument type, not a summary")
    parser.add_argument("--json", help="also write the raw figures here")
    parser.add_argument("--no-warm", action="store_true", help="cold runs only")
    args = parser.parse_args()

    from _common import REPO, machine

    sample = REPO / "sample_assets" / "sample_groom.usda"
    recipe = REPO / "sample_assets" / "example_recipe.toml"
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(f"Machine: {machine()}\nStarted {started}\n")
    rows: list[tuple[str, str, dict]] = []
    with tempfile.TemporaryDirectory(prefix="hairtool-cold-") as tmp:
        tmp = Path(tmp)

        def cache(name: str) -> Path:
            path = tmp / f"numba-{name}"
            path.mkdir(exist_ok=True)
            return path

        def run(name: str, kind: str, argv: list[str], cache_name: str) -> dict:
            r = run_command(argv, cache(cache_name), REPO)
            rows.append((name, kind, r))
            print(f"  {name} ({kind}): {r['wall']:.1f} s, {r['signatures']} signatures compiled "
                  f"in {r['compile']:.1f} s; load {_fmt_load(r)}, steal {_fmt_steal(r)}", flush=True)  # fmt: skip
            return r

        if args.quick:
            run("validate", "empty", ["validate", str(sample)], "validate")
        else:
            commands = [c.strip() for c in args.commands.split(",") if c.strip()]
            baked = tmp / "sample_baked.usdc"
            bake = ["bake", str(sample), "-o", str(baked), "--recipe", str(recipe), "--quiet"]
            preview = ["preview", str(baked), "-o", str(tmp / "x.png"), "--quiet"]
            if "bake" in commands or "preview" in commands:
                run("bake", "empty", bake, "bake")
                if not args.no_warm:
                    run("bake", "warm", bake, "bake")
            if "preview" in commands:
                run("preview", "empty", preview, "preview")
                if not args.no_warm:
                    run("preview", "warm", preview, "preview")
                run("preview after bake", "bake's", preview, "bake")
            if "warmup" in commands:
                run("warmup", "empty", ["warmup", "--quiet"], "warmup")
                if not args.no_warm:
                    run("warmup", "warm", ["warmup", "--quiet"], "warmup")

    print(f"\n## Cold and warm runs (started {started})\n")
    print(summary_table(rows))
    for name, kind, r in rows:
        if r["events"]:
            print(
                f"\n### {name}, {kind} cache: {r['signatures']} signatures, {r['compile']:.1f} s compiling\n"
            )
            print(signature_table(r, args.top, args.full_signatures))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"started": started, "machine": machine(),
                       "runs": [{"name": n, "cache": k, **r} for n, k, r in rows]}, f, indent=1)  # fmt: skip
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2], sys.argv[4:] if sys.argv[3] == "--" else sys.argv[3:]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    sys.exit(main())
