"""hairtool's kernel cache (:mod:`hairtool.cache`): always right, always found.

Each case runs in fresh processes over a small kernel package in a temporary folder: ``kernel.py``
inlines a helper from ``helper.py`` (as the tessellation kernel inlines the frame helpers), and the
package is registered with hairtool's cache locator as hairtool's own kernel folder is.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO

HELPER = """
from numba import njit


@njit(cache=True, inline="always")
def scale(x):
    return x * {factor}
"""

KERNEL = """
from numba import njit

from tkern.helper import scale


@njit(cache=True)
def kernel(x):
    return scale(x) + 1.0
"""

#: Runs the kernel once and prints what it returned, whether it compiled, and where it is cached.
RUN = """
import json, sys
sys.path.insert(0, sys.argv[1])
from hairtool import cache
if sys.argv[2] == "hairtool":
    if sys.argv[3] == "refuse-package":  # as a read-only install refuses every user, root included
        writable = cache._writable
        cache._writable = lambda f: "tkern" not in str(f) and writable(f)
    cache.install(sys.argv[1] + "/tkern")
from tkern.kernel import kernel
value = kernel(2.0)
st = kernel.stats
print(json.dumps({"value": value, "compiled": sum(st.cache_misses.values()),
                  "loaded": sum(st.cache_hits.values()), "cache": st.cache_path}))
"""


def _package(tmp_path: Path, factor: float) -> Path:
    pkg = tmp_path / "src" / "tkern"
    pkg.mkdir(parents=True, exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "helper.py").write_text(HELPER.format(factor=factor))
    (pkg / "kernel.py").write_text(KERNEL)
    return pkg


def _run(tmp_path: Path, locator: str = "hairtool", mode: str = "", **env) -> dict:
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    environ.update(XDG_CACHE_HOME=str(tmp_path / "xdg"), PYTHONDONTWRITEBYTECODE="1", **env)
    run = subprocess.run(
        [sys.executable, "-c", RUN, str(tmp_path / "src"), locator, mode],
        capture_output=True, text=True, env=environ, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_editing_an_inlined_helper_compiles_afresh(tmp_path):
    pkg = _package(tmp_path, 2.0)
    first = _run(tmp_path)
    assert first["value"] == 5.0 and first["compiled"] == 1, first
    assert Path(first["cache"]).parent == pkg / "__pycache__", first  # beside the modules
    assert Path(first["cache"]).name.startswith("hairtool-numba"), first
    again = _run(tmp_path)
    assert again == {**first, "compiled": 0, "loaded": 1}, again
    # the kernel's own file is untouched: only the helper it inlines changes
    (pkg / "helper.py").write_text(HELPER.format(factor=3.0))
    edited = _run(tmp_path)
    assert edited["value"] == 7.0 and edited["compiled"] == 1 and edited["cache"] == first["cache"], edited
    assert _run(tmp_path)["loaded"] == 1


def test_numbas_own_cache_serves_the_stale_kernel(tmp_path):
    """Why the key covers the imports: numba's own locator keys the kernel on its file only."""
    pkg = _package(tmp_path, 2.0)
    assert _run(tmp_path, locator="numba")["value"] == 5.0
    (pkg / "helper.py").write_text(HELPER.format(factor=3.0))
    stale = _run(tmp_path, locator="numba")
    assert stale["value"] == 5.0 and stale["loaded"] == 1, stale


def test_a_read_only_package_folder_caches_in_the_user_folder(tmp_path):
    pkg = _package(tmp_path, 2.0)
    # __pycache__ as a plain file refuses the package folder to every user (root included); the
    # folder's mode refuses it to the others
    (pkg / "__pycache__").write_text("")
    pkg.chmod(stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP | stat.S_IROTH | stat.S_IXOTH)
    try:
        first = _run(tmp_path)
        again = _run(tmp_path)
    finally:
        pkg.chmod(0o755)
    user = tmp_path / "xdg" / "hairtool" / "numba"
    assert first["value"] == 5.0 and first["compiled"] == 1, first
    assert Path(first["cache"]).parent == user, first
    assert again["loaded"] == 1 and again["compiled"] == 0 and again["cache"] == first["cache"], again


def test_a_warmed_read_only_install_is_found(tmp_path):
    """A warmup where the package folder was writable (an image build), then jobs where it is not: the
    kernels are copied into the user folder at first use, not compiled again."""
    _package(tmp_path, 2.0)
    warm = _run(tmp_path)
    assert warm["compiled"] == 1, warm
    job = _run(tmp_path, mode="refuse-package")
    assert job["value"] == 5.0 and job["compiled"] == 0 and job["loaded"] == 1, job
    assert Path(job["cache"]).parent == tmp_path / "xdg" / "hairtool" / "numba", job


def test_a_user_set_numba_cache_dir_is_respected(tmp_path):
    _package(tmp_path, 2.0)
    first = _run(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    assert Path(first["cache"]).parent == tmp_path / "mine" / "hairtool" and first["compiled"] == 1, first
    assert _run(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "mine"))["loaded"] == 1


def test_the_folder_is_named_by_numba_python_and_cpu(tmp_path):
    _package(tmp_path, 2.0)
    host = Path(_run(tmp_path)["cache"]).name
    generic = Path(_run(tmp_path, NUMBA_CPU_NAME="generic")["cache"]).name
    import numba

    assert host.startswith(f"hairtool-numba{numba.__version__}-{sys.implementation.cache_tag}-"), host
    assert generic.endswith("-generic") and generic != host


def test_the_stamp_covers_the_kernel_modules_a_kernel_imports():
    from hairtool import cache

    kernels = cache.KERNELS_DIR
    root, top = cache._package_root(kernels)
    assert top == "hairtool"

    def names(module):
        return sorted(p.name for p in cache._imports(kernels / module, root, top))

    assert names("tessellate.py") == ["frames.py", "scratch.py", "threads.py"]
    assert names("raster_hair.py") == ["shade.py", "shadow.py", "threads.py"]


def test_hairtools_kernels_are_cached_by_its_locator():
    pytest.importorskip("numba")
    import hairtool.kernels.tessellate as tess
    from hairtool import cache

    expected = cache.cache_dir()
    assert expected is not None and Path(tess._tessellate_kernel_part.stats.cache_path) == expected


#: Saves 40 entries (key "<writer>-<i>", data the same string) into one index of FOLDER, as numba
#: saves compiled kernels, once the start file exists.
SAVES = """
import os, sys, time
from numba.core import caching
from hairtool import cache
folder, go, writer, lock = sys.argv[1:5]
if lock == "lock":
    cache.install()
    cache._locked_folders.add(os.path.abspath(folder))
f = caching.IndexDataCacheFile(cache_path=folder, filename_base="k-1.py311", source_stamp="s")
open(go + "." + writer, "w").close()  # ready
while not os.path.exists(go):
    time.sleep(0.001)
for i in range(40):
    f.save(f"{writer}-{i}", f"{writer}-{i}")
"""


@pytest.mark.parametrize("lock", ["lock", "numba"])
def test_processes_saving_at_once_keep_every_entry(tmp_path, lock):
    """Four processes save entries into one kernel's index at the same moments: under hairtool's lock
    every entry is kept and loads its own data; numba alone loses entries or pairs them with another
    entry's data (the case "numba" shows it does, here)."""
    folder = tmp_path / "cache"
    folder.mkdir()
    go = tmp_path / "go"
    procs = [
        subprocess.Popen([sys.executable, "-c", SAVES, str(folder), str(go), str(w), lock], cwd=REPO)
        for w in range(4)
    ]
    while not all((tmp_path / f"go.{w}").exists() for w in range(4)):  # all four ready, then at once
        assert all(p.poll() is None for p in procs)
        time.sleep(0.01)
    go.write_text("")
    assert [p.wait(timeout=300) for p in procs] == [0] * 4
    from numba.core import caching

    f = caching.IndexDataCacheFile(cache_path=str(folder), filename_base="k-1.py311", source_stamp="s")
    keys = [f"{w}-{i}" for w in range(4) for i in range(40)]
    right = sum(f.load(k) == k for k in keys)
    if lock == "lock":
        assert right == len(keys)
    else:
        assert right < len(keys)
