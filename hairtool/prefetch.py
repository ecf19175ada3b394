"""Compile a command's kernels on a second core while the command runs (an empty cache only).

Numba compiles a kernel at its first call, one after the other in the calling process (numba holds
one compile lock per process), so a command's first run over an empty cache waits for every kernel
it uses in turn while the machine's other cores idle. Where :func:`start` finds the cache cold for
``bake`` or ``preview``, it starts one child process (``python -m hairtool.prefetch --compile
COMMAND``) that compiles the signatures the command uses *in the reverse order of their first use*,
straight into the shared cache (:mod:`hairtool.cache`): the command compiles from the front, the
child from the back, and when the command reaches a kernel the child has saved it loads it from
the cache instead. They meet in the middle; the child is stopped when the command ends. A warm
cache starts nothing (the check is a few ``stat`` calls: a kernel with no cache index at all), a
one-core machine starts nothing, and ``HAIRTOOL_PREFETCH=0`` turns it off. Where the cache is warm,
:func:`preload` loads the same signatures from it on a background thread instead.

The signatures are those the README's commands use: :data:`MANIFEST` (``hairtool/kernels/
prefetch.json``), written by ``python -m hairtool.prefetch --record`` (it runs the sample bake with
the example recipe and the preview of its output, and records every kernel signature they call, in
the order of first use); ``tests/test_prefetch.py`` checks that it is current. A command whose
input takes other paths (another recipe, float64 output, translucent hair) compiles what the
manifest lacks itself, as before; a signature the manifest has that a command does not use costs
the idle core only.
"""

from __future__ import annotations

import atexit
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

#: The recorded signatures: {"commands": {command: [[module, function, [type, ...]], ...]}}.
MANIFEST = Path(__file__).resolve().parent / "kernels" / "prefetch.json"

#: The commands :func:`start` knows.
COMMANDS = ("bake", "preview")

_children: list[subprocess.Popen] = []


# ------------------------------------------------------------------------------------- the types


def encode_type(t) -> dict:
    """A numba argument type as JSON (arrays, numbers, booleans, literals, tuples, None)."""
    from numba.core import types

    if isinstance(t, types.Array):
        return {"array": str(t.dtype), "ndim": t.ndim, "layout": t.layout, "readonly": not t.mutable}
    if isinstance(t, types.Literal):
        return {"literal": t.literal_value}
    if isinstance(t, types.BaseTuple):
        return {"tuple": [encode_type(x) for x in t.types]}
    if isinstance(t, types.NoneType):
        return {"none": True}
    if isinstance(t, (types.Number, types.Boolean)):
        return {"scalar": str(t)}
    raise TypeError(f"no JSON form for the numba type {t}")


def _scalar(name: str):
    from numba.core import types

    return types.boolean if name == "bool" else getattr(types, name)


def decode_type(d: dict):
    """The numba type :func:`encode_type` wrote."""
    from numba.core import types

    if "array" in d:
        return types.Array(_scalar(d["array"]), d["ndim"], d["layout"], readonly=d["readonly"])
    if "literal" in d:
        return types.literal(d["literal"])
    if "tuple" in d:
        return types.Tuple([decode_type(x) for x in d["tuple"]])
    if "none" in d:
        return types.none
    return _scalar(d["scalar"])


# -------------------------------------------------------------------------------- the manifest


def load(command: str) -> list[tuple[object, tuple]]:
    """[(dispatcher, argument types)] of ``command`` in the order of first use; entries whose module,
    function or types this numba does not have are left out."""
    try:
        entries = json.loads(MANIFEST.read_text())["commands"][command]
    except (OSError, ValueError, KeyError):
        return []
    out = []
    for module, function, args in entries:
        try:
            dispatcher = getattr(importlib.import_module(module), function)
            out.append((dispatcher, tuple(decode_type(a) for a in args)))
        except Exception:  # a renamed kernel or a type this numba lacks: the command compiles it
            continue
    return out


def _index_path(dispatcher) -> str | None:
    """The cache index file numba keeps for ``dispatcher`` (None where it is not cached)."""
    try:
        return dispatcher._cache._cache_file._index_path
    except AttributeError:
        return None


def cold(entries) -> bool:
    """Whether some kernel of ``entries`` has no cache index yet (nothing of it was ever saved)."""
    paths = {_index_path(d) for d, _ in entries}
    return any(p is not None and not os.path.exists(p) for p in paths)


def _claim(folder: str, i: int, who: str) -> str:
    """Claim entry ``i`` for ``who`` ("parent" or "child"), atomically; returns who holds it."""
    claim = os.path.join(folder, f"{i}.claim")
    tmp = os.path.join(folder, f"{i}.{who}.{os.getpid()}.{threading.get_ident()}")
    with open(tmp, "w") as f:
        f.write(who)
    try:
        os.link(tmp, claim)  # fails where the other one claimed it first
        return who
    except FileExistsError:
        with open(claim) as f:
            return f.read()
    finally:
        os.unlink(tmp)


def _key(module: str, function: str, args) -> str:
    return json.dumps([module, function, [encode_type(a) for a in args]])


def start(command: str) -> subprocess.Popen | None:
    """Start the child that compiles ``command``'s kernels from the back, where it pays: the cache
    is cold, the machine has two cores or more, and ``HAIRTOOL_PREFETCH`` is not ``0``. Until this
    process exits (then the child is stopped), its first call of a manifest signature claims it,
    or, where the child claimed it first, waits until the child has saved it and loads it. Returns
    the child (or None)."""
    from numba.core import config

    if os.environ.get("HAIRTOOL_PREFETCH", "1") == "0" or config.DISABLE_JIT or _children:
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # (not on Linux)
        cores = os.cpu_count() or 1
    if cores < 2:
        return None
    entries = load(command)
    if not entries:
        return None
    if not cold(entries):
        preload(entries)
        return None
    try:  # a full /tmp or no way to start a process: the command compiles alone, as it would
        folder = tempfile.mkdtemp(prefix="hairtool-prefetch-")
        log = os.environ.get("HAIRTOOL_PREFETCH_LOG")  # (the tests: the child's counts)
        with open(log or os.devnull, "a") as out:
            child = subprocess.Popen(
                [sys.executable, "-m", "hairtool.prefetch", "--compile", command, folder],
                stdin=subprocess.DEVNULL, stdout=out, stderr=out,
            )  # fmt: skip
    except OSError:
        return None
    _children.append(child)
    atexit.register(stop, folder)
    index = {_key(d.py_func.__module__, d.py_func.__name__, a): i for i, (d, a) in enumerate(entries)}
    _hook_compile(index, folder, child)
    return child


_preload_stop = threading.Event()


def preload(entries) -> threading.Thread:
    """A warm cache: load ``entries`` (the command's signatures, in the order of first use) from the
    cache on a background thread while the command reads its input. Loading a cached kernel links
    its machine code with LLVM (about 36 ms of the 100k-children interpolation stage of a warm
    ``bake``, 5 kernels); numba's compile lock lets a kernel the command reaches first load there
    instead, the other waits. The thread stops between kernels when the command exits."""

    def run() -> None:
        for dispatcher, args in entries:
            if _preload_stop.is_set():
                return
            try:
                dispatcher.compile(args)
            except Exception:  # the command compiles (and reports) it at its call
                continue

    thread = threading.Thread(target=run, name="hairtool-preload", daemon=True)
    thread.start()

    def finish() -> None:
        _preload_stop.set()
        thread.join(timeout=10)

    atexit.register(finish)
    return thread


def _hook_compile(index: dict, folder: str, child: subprocess.Popen) -> None:
    """Wrap numba's ``Dispatcher.compile`` in this process: see :func:`start`."""
    from numba.core import dispatcher as nd

    compile_ = nd.Dispatcher.compile

    def compile(self, sig):
        if child.poll() is None:
            try:
                args = tuple(sig) if isinstance(sig, tuple) else tuple(sig.args)
                i = index.get(_key(self.py_func.__module__, self.py_func.__name__, args))
                owner = None if i is None else _claim(folder, i, "parent")
            except Exception:  # (a type with no JSON form, a folder gone): compile as numba would
                owner = None
            if owner == "child":
                done = os.path.join(folder, f"{i}.done")
                while not os.path.exists(done) and child.poll() is None:
                    time.sleep(0.01)
        return compile_(self, sig)

    nd.Dispatcher.compile = compile


def stop(folder: str | None = None) -> None:
    """Stop the child :func:`start` started (what it saved stays in the cache)."""
    while _children:
        child = _children.pop()
        if child.poll() is None:
            child.terminate()
            try:
                child.wait(timeout=5)
            except subprocess.TimeoutExpired:
                child.kill()
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


def compile_backwards(command: str, folder: str | None = None, limit: int | None = None) -> tuple[int, int]:
    """The child's work: compile (or load) ``command``'s signatures from the last used to the first
    (``limit``: only that many), each claimed in ``folder`` first; it stops at the first the parent
    claimed (the parent has reached it). Returns (compiled, loaded from the cache)."""
    entries = load(command)
    compiled = loaded = 0
    for i in list(range(len(entries)))[::-1][:limit]:
        dispatcher, args = entries[i]
        if folder is not None and _claim(folder, i, "child") != "child":
            break
        hits = sum(dispatcher.stats.cache_hits.values())
        try:
            dispatcher.compile(args)
        except Exception:  # the command compiles it itself
            pass
        else:
            if sum(dispatcher.stats.cache_hits.values()) > hits:
                loaded += 1
            else:
                compiled += 1
        if folder is not None:
            open(os.path.join(folder, f"{i}.done"), "w").close()
    return compiled, loaded


# ------------------------------------------------------------------------------------ recording


def record(argv: list[str]) -> list[list]:
    """Run ``hairtool ARGV`` in this process; [[module, function, [type, ...]], ...]: every hairtool
    kernel signature it called (compiled or loaded), in the order of first use."""
    from numba.core import dispatcher as nd

    from hairtool.cli import main

    calls: list[list] = []
    seen: set = set()
    depth = [0]  # signatures compiled on the way (callees of a kernel being compiled) are not recorded
    compile_ = nd.Dispatcher.compile

    def recording(self, sig):
        module = getattr(self.py_func, "__module__", "")
        if (
            depth[0] == 0
            and module.startswith("hairtool.kernels.")
            and self._cache.__class__.__name__ != "NullCache"
        ):
            args = tuple(sig) if isinstance(sig, tuple) else tuple(sig.args)
            key = (module, self.py_func.__name__, args)
            if key not in seen:
                seen.add(key)
                calls.append([module, self.py_func.__name__, [encode_type(a) for a in args]])
        depth[0] += 1
        try:
            return compile_(self, sig)
        finally:
            depth[0] -= 1

    nd.Dispatcher.compile = recording
    try:
        main(argv, prog_name="hairtool")
    except SystemExit as exc:
        if exc.code not in (0, None):
            raise
    finally:
        nd.Dispatcher.compile = compile_
    return calls


def readme_commands(folder: Path) -> dict[str, list[str]]:
    """The README's two commands on the bundled sample, writing into ``folder``."""
    assets = Path(__file__).resolve().parent.parent / "sample_assets"  # (a checkout's)
    out = folder / "sample_groom.usdc"
    recipe = assets / "example_recipe.toml"
    return {
        "bake": ["bake", str(assets / "sample_groom.usda"), "-o", str(out), "--recipe", str(recipe), "-q"],
        "preview": ["preview", str(out), "-o", str(folder / "sample_groom.png"), "-q"],
    }


def record_manifest() -> dict:
    """{"commands": {"bake": [...], "preview": [...]}} recorded from the README's commands (each in a
    fresh process, so that each records all it calls)."""
    commands = {}
    with tempfile.TemporaryDirectory() as tmp:
        for command in COMMANDS:
            out = Path(tmp) / f"{command}.json"
            argv = [sys.executable, "-m", "hairtool.prefetch", "--record-one", command, tmp, str(out)]
            subprocess.run(argv, check=True)
            commands[command] = json.loads(out.read_text())
    return {"commands": commands}


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--compile"]:  # --compile COMMAND [FOLDER [LIMIT]]
        os.environ["HAIRTOOL_PREFETCH"] = "0"
        folder = argv[2] if len(argv) > 2 and argv[2] != "-" else None
        compiled, loaded = compile_backwards(argv[1], folder, int(argv[3]) if len(argv) > 3 else None)
        print(f"prefetch {argv[1]}: compiled {compiled}, loaded {loaded}", flush=True)
    elif argv[:1] == ["--record-one"]:
        command, folder, out = argv[1], Path(argv[2]), Path(argv[3])
        os.environ["HAIRTOOL_PREFETCH"] = "0"
        Path(out).write_text(json.dumps(record(readme_commands(folder)[command])))
    elif argv[:1] == ["--record"]:
        manifest = record_manifest()
        MANIFEST.write_text(json.dumps(manifest, indent=0) + "\n")
        print(
            f"{MANIFEST}: " + ", ".join(f"{c} {len(v)} signatures" for c, v in manifest["commands"].items())
        )
    else:
        sys.exit("usage: python -m hairtool.prefetch --record | --compile COMMAND [FOLDER|- [LIMIT]]")


if __name__ == "__main__":
    main()
