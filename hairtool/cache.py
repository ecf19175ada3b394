"""Where and under what key numba caches hairtool's compiled kernels.

numba's own cache (``cache=True``) keys a kernel on the source file that defines it. A kernel that
inlines a helper from another file (the tessellation kernel inlines the frame helpers of
``frames.py``, the tile rasterizer the shading of ``shade.py`` and ``shadow.py``) was then served
stale after an edit of the helper, unless a stamp comment in the kernel's own file was bumped by
hand. Here every kernel file's key (:func:`source_stamp`, which numba stores in each kernel's index
and checks at every load) is a hash of that file *and of every module of the package it imports,
transitively*, so an edit of any source a kernel is compiled from starts a fresh compile of exactly
the kernels that depend on it, and nothing is bumped by hand.

The folder (:func:`cache_dir`) is named by what else the machine code depends on, numba's and
Python's versions and the CPU numba compiles for (``NUMBA_CPU_NAME`` where set, e.g. ``generic``,
else the host's), e.g. ``hairtool-numba0.68.1-cpython-311-znver5``; the first that is writable of:

1. ``$NUMBA_CACHE_DIR/hairtool/<name>`` where the user set ``NUMBA_CACHE_DIR`` (then only that);
2. ``hairtool/kernels/__pycache__/<name>`` beside the installed modules;
3. the user cache folder, ``~/.cache/hairtool/numba/<name>`` on Linux (``$XDG_CACHE_HOME`` where
   set; the platform's cache folder elsewhere), where the package folder is read-only (a system or
   container install). Kernels a warmup left in the read-only package folder are copied into it at
   first use (each kernel's files once), so the jobs of a warmed image find them.

Only the files of hairtool's kernel folder are placed so (a locator put first in numba's list);
every other numba function of the process is cached as numba would. In the package folder, the
folders of other numba versions and the per-file caches of the scheme before this one are removed
when a new folder is made. Saving and loading an entry there hold a lock on the folder, so that
processes compiling at the same time (cold farm jobs on one machine, the warmup's two processes)
never pair one signature's index entry with another's machine code (:func:`_lock_index_files`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
import shutil
import sys
from pathlib import Path

#: The kernels' package folder (the files this locator places).
KERNELS_DIR = Path(__file__).resolve().parent / "kernels"

#: Prefix of the cache folders' names.
PREFIX = "hairtool-"

_FROM = re.compile(r"^[ \t]*from[ \t]+([.\w]+)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]+)", re.M)
_NAME = r"[\w.]+(?:[ \t]+as[ \t]+\w+)?"
_IMPORT = re.compile(rf"^[ \t]*import[ \t]+({_NAME}(?:[ \t]*,[ \t]*{_NAME})*)", re.M)

_stamps: dict[tuple, str] = {}
_dirs: dict[Path, Path | None] = {}


# --------------------------------------------------------------------------------------------- keys


def _package_root(folder: Path) -> tuple[Path, str]:
    """(the folder holding the top-level package, the top-level package's name) of a package folder."""
    top = folder
    while (top.parent / "__init__.py").exists():
        top = top.parent
    return top.parent, top.name


def _module_file(root: Path, name: str) -> Path | None:
    base = root.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(path: Path, root: Path, top: str) -> list[Path]:
    """The files of the package ``top`` that the module at ``path`` imports (a textual scan: a name
    too many only widens the key)."""
    text = path.read_text(encoding="utf-8", errors="replace")
    here = path.relative_to(root).with_suffix("").parts
    package = here[:-1]  # the package a relative import starts from (also for an __init__.py)
    found = []

    def add(name: str) -> None:
        if name == top or name.startswith(top + "."):
            f = _module_file(root, name)
            if f is not None:
                found.append(f)

    for source, names in _FROM.findall(text):
        if source.startswith("."):
            dots = len(source) - len(source.lstrip("."))
            rest = source.lstrip(".")
            parent = package[: len(package) - (dots - 1)] if dots > 1 else package
            source = ".".join((*parent, *([rest] if rest else [])))
        add(source)
        for item in names.strip("()").split(","):
            word = item.split()[0] if item.split() else ""
            if word.isidentifier():
                add(f"{source}.{word}")  # a submodule imported from its package
    for group in _IMPORT.findall(text):
        for item in group.split(","):
            add(item.split()[0])
    return found


def environment_name() -> str:
    """The cache folder's name: ``hairtool-numba<version>-<python cache tag>-<cpu>`` (CPU features,
    where NUMBA_CPU_FEATURES sets them, as 8 hex digits of their hash)."""
    import numba
    from numba.core import config

    cpu = config.CPU_NAME
    if not cpu:
        import llvmlite.binding as ll

        cpu = ll.get_host_cpu_name()
    if config.CPU_FEATURES:
        cpu += "+" + hashlib.sha256(config.CPU_FEATURES.encode()).hexdigest()[:8]
    cpu = re.sub(r"[^\w.+-]", "_", cpu)
    return f"{PREFIX}numba{numba.__version__}-{sys.implementation.cache_tag}-{cpu}"


def source_stamp(py_file: os.PathLike) -> str:
    """SHA-256 (hex) of a kernel file, of every module of its package it imports (transitively, names
    and contents) and of the numba and llvmlite versions: numba keeps it in each kernel's index and
    compiles afresh where it differs."""
    st = os.stat(py_file)
    memo = (os.fspath(py_file), st.st_mtime_ns, st.st_size)
    if memo in _stamps:
        return _stamps[memo]
    path = Path(py_file).resolve()
    import llvmlite
    import numba

    root, top = _package_root(path.parent)
    seen: dict[Path, None] = {}
    todo = [path]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen[f] = None
        todo.extend(_imports(f, root, top))
    h = hashlib.sha256(f"numba {numba.__version__} llvmlite {llvmlite.__version__}\0".encode())
    for f in sorted(seen):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    _stamps[memo] = stamp = h.hexdigest()
    return stamp


# --------------------------------------------------------------------------------------------- folders


def user_cache_root() -> Path:
    """The user's cache folder for hairtool's kernels (``~/.cache/hairtool/numba`` on Linux)."""
    from numba.misc.appdirs import AppDirs

    return Path(AppDirs(appname="hairtool", appauthor=False).user_cache_dir) / "numba"


def package_cache_dir(kernels_dir: os.PathLike = KERNELS_DIR) -> Path:
    """The cache folder beside the modules: ``kernels/__pycache__/<environment_name()>``."""
    return Path(kernels_dir) / "__pycache__" / environment_name()


def _writable(folder: Path) -> bool:
    """Make ``folder`` and write a file in it (as numba does before caching there)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def _prune(pycache: Path, keep: Path) -> None:
    """Remove from ``pycache`` the folders of other numba versions and the files of numba's per-file
    scheme (the cache before this one)."""
    import numba

    mine = f"{PREFIX}numba{numba.__version__}-"
    try:
        entries = list(pycache.iterdir())
    except OSError:
        return
    for entry in entries:
        try:
            if entry.is_dir() and entry.name.startswith(PREFIX + "numba") and not entry.name.startswith(mine):
                shutil.rmtree(entry, ignore_errors=True)
            elif entry.is_file() and entry.suffix in (".nbi", ".nbc"):
                entry.unlink()
        except OSError:
            pass


def seed(src: Path, dst: Path) -> int:
    """Copy into ``dst`` the kernels cached in ``src`` that ``dst`` lacks (each kernel's index and
    its data files); returns how many kernels were copied."""
    try:
        indexes = [p for p in Path(src).iterdir() if p.suffix == ".nbi"]
    except OSError:
        return 0
    copied = 0
    for index in indexes:
        if (dst / index.name).exists():
            continue
        stem = index.name[: -len(".nbi")]
        try:
            for data in src.glob(f"{stem}.*.nbc"):
                shutil.copy2(data, dst / data.name)
            shutil.copy2(index, dst / index.name)  # last: the index names the data files
            copied += 1
        except OSError:
            continue
    return copied


def cache_dir(kernels_dir: os.PathLike = KERNELS_DIR) -> Path | None:
    """The folder the kernels of ``kernels_dir`` are cached in (see the module doc); None where none
    of the candidates is writable (numba then caches them as it would without hairtool's locator)."""
    kernels_dir = Path(kernels_dir).resolve()
    if kernels_dir in _dirs:
        return _dirs[kernels_dir]
    from numba.core import config

    name = environment_name()
    chosen = None
    if config.CACHE_DIR:  # NUMBA_CACHE_DIR, as numba read it
        folder = Path(config.CACHE_DIR) / "hairtool" / name
        chosen = folder if _writable(folder) else None
    else:
        package = package_cache_dir(kernels_dir)
        fresh = not package.is_dir()
        if _writable(package):
            chosen = package
            if fresh:
                _prune(package.parent, package)
        else:
            user = user_cache_root() / name
            if _writable(user):
                chosen = user
                if package.is_dir():
                    seed(package, user)
    _dirs[kernels_dir] = chosen
    if chosen is not None:
        _locked_folders.add(os.path.abspath(chosen))
    return chosen


# --------------------------------------------------------------------------------------------- numba


@functools.cache
def _resolved_parent(py_file: str) -> Path | None:
    try:
        return Path(py_file).resolve().parent
    except (OSError, TypeError, ValueError):
        return None


def _locator_class():
    """numba's cache locator for the files of hairtool's kernel folders (None where numba's caching
    internals are not as expected: numba then caches as it would)."""
    from numba.core import caching

    base = getattr(caching, "_CacheLocator", None)
    if base is None:
        return None

    class HairtoolCacheLocator(base):
        """Caches the kernels of a registered folder in :func:`cache_dir`, keyed by :func:`source_stamp`."""

        folders: tuple[Path, ...] = (KERNELS_DIR,)

        def __init__(self, py_func, py_file, folder: Path):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(folder)

        def get_cache_path(self):
            return self._cache_path

        def get_source_stamp(self):
            return source_stamp(self._py_file)

        def get_disambiguator(self):
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            parent = _resolved_parent(py_file)
            if parent is None or parent not in cls.folders or not os.path.isfile(py_file):
                return None
            folder = cache_dir(parent)
            if folder is None:
                return None
            self = cls(py_func, py_file, folder)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    return HairtoolCacheLocator


@contextlib.contextmanager
def _folder_lock(folder: str, exclusive: bool):
    """An advisory lock on a cache folder (``fcntl.flock`` of its ``.lock`` file; nothing where the
    platform has no ``fcntl``)."""
    try:
        import fcntl
    except ImportError:  # (Windows: numba's own behaviour)
        yield
        return
    try:
        fd = os.open(os.path.join(folder, ".lock"), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # a read-only folder: nobody writes there
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        yield
    finally:
        os.close(fd)  # (closing releases the lock)


def _lock_index_files(caching) -> None:
    """Make numba's save and load of a cache entry atomic for hairtool's cache folders.

    numba saves an entry as two files, the index (signature -> data file name) and then the data
    file. Two processes compiling two signatures of one kernel into one folder (two cold farm jobs on
    a machine, or the warmup's two processes) can both pick the same data file name, and a process
    loading between the two writes can read the other signature's machine code. Within a lock on the
    folder (exclusive to save, shared to load) neither happens; other folders are left as numba has
    them."""
    cls = getattr(caching, "IndexDataCacheFile", None)
    if cls is None or getattr(cls, "_hairtool_locked", False):
        return
    save, load = cls.save, cls.load

    def ours(self) -> bool:
        return os.path.dirname(os.path.abspath(self._index_path)) in _locked_folders

    def locked_save(self, key, data):
        if not ours(self):
            return save(self, key, data)
        with _folder_lock(self._cache_path, exclusive=True):
            return save(self, key, data)

    def locked_load(self, key):
        if not ours(self):
            return load(self, key)
        with _folder_lock(self._cache_path, exclusive=False):
            return load(self, key)

    cls.save, cls.load = locked_save, locked_load
    cls._hairtool_locked = True


#: The folders whose entries are saved and loaded under :func:`_folder_lock`.
_locked_folders: set[str] = set()

_installed = None


def install(*extra_folders: os.PathLike) -> type | None:
    """Put hairtool's locator first in numba's list (once; before any kernel is defined) for
    :data:`KERNELS_DIR` and ``extra_folders`` (the tests' kernel modules). Returns the locator
    class, or None where numba's internals do not allow it (numba then caches as it would)."""
    global _installed
    from numba.core import caching

    if _installed is None:
        impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
        cls = _locator_class()
        if cls is None or not isinstance(getattr(impl, "_locator_classes", None), list):
            return None
        impl._locator_classes.insert(0, cls)
        _lock_index_files(caching)
        _installed = cls
    if extra_folders:
        new = tuple(Path(f).resolve() for f in extra_folders)
        _installed.folders = tuple(dict.fromkeys(_installed.folders + new))
    return _installed
