"""Where a command's output goes, and how it lands: checked before any work, committed as one set.

An output ``OUT.usdc`` is a **set**: the USD layer itself and its companion files (the chunk
layers of large hair, the baked EXR maps), which live in ``OUT_data/<generation>/`` beside it and
which the layer names by relative asset paths. The generation is a hash of the companion files'
bytes, so the same bake gives the same names (and an ``OUT.usdc`` of the same content) every time.

How the set is committed (:class:`OutputSet`), so that a reader never sees the layer of one run
with the files of another, even if the process is killed at any moment:

1. companions are written into a staging folder ``.OUT.<pid>.<random>.staging/`` beside ``OUT``;
   the layer into ``.OUT.<pid>.<random>.tmp.usdc`` in the same folder (relative paths resolve
   the same there as at ``OUT.usdc``);
2. the staging folder is renamed to ``OUT_data/<generation>/``: a new name, which the previous
   ``OUT.usdc`` does not use (where it exists already, its bytes are the same, by the hash);
3. the layer is renamed over ``OUT.usdc`` (``os.replace``, atomic): the one moment the set changes;
4. the generations the new layer does not use are removed.

A kill before 3 leaves the previous set as it was (plus unused files); a kill after it, the new
set. The unused files (temporaries of a killed run, an old generation) are removed by the next
command that writes the same output, where the process that made them is gone.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import shutil
from collections.abc import Iterator

from pxr import Sdf, Usd

from hairtool.paths import check_writable

#: The USD formats an output may have (by its suffix).
FORMATS = (".usd", ".usda", ".usdc")
#: A generation folder's name: 16 hex digits of the companions' hash.
_GENERATION = re.compile(r"[0-9a-f]{16}$")


def data_folder_name(output: str | os.PathLike) -> str:
    """``OUT_data``: the folder beside ``OUT.usd*`` that holds its companion files."""
    return f"{os.path.splitext(os.path.basename(os.fspath(output)))[0]}_data"


def check_output_path(output: str | os.PathLike, flag: str = "-o") -> str:
    """The absolute output path, or a :class:`UsageError` (exit 2) before any work is done: a USD
    suffix, not a folder, a writable folder (:func:`hairtool.paths.check_writable`)."""
    return check_writable(output, flag, FORMATS, "a USD layer")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _generation_of(folder: str) -> str:
    """16 hex digits of a hash over the files of ``folder`` (names and bytes, in name order)."""
    digest = hashlib.blake2b(digest_size=8)
    for name in sorted(os.listdir(folder)):
        digest.update(name.encode() + b"\0")
        with open(os.path.join(folder, name), "rb") as f:
            digest.update(hashlib.file_digest(f, "blake2b").digest())
    return digest.hexdigest()


def referenced_generations(layer_path: str, data_name: str) -> set[str]:
    """The generations of ``OUT_data/`` that the layer at ``layer_path`` names (empty if none)."""
    if not os.path.exists(layer_path):
        return set()
    try:
        layer = Sdf.Layer.OpenAsAnonymous(layer_path) or Sdf.Layer.FindOrOpen(layer_path)
    except Exception:  # an unreadable previous output: nothing of it is worth keeping
        return set()
    if layer is None:
        return set()
    found = set()
    pattern = re.compile(rf"(?:^|/){re.escape(data_name)}/([0-9a-f]{{16}})/")
    for asset in layer.GetCompositionAssetDependencies():
        match = pattern.search(asset)
        if match:
            found.add(match.group(1))
    info = layer.customLayerData.get("hairtool:generation")
    if info:
        found.add(str(info))
    return found


class OutputSet:
    """One output layer and its companions, committed together (module docstring).

    Use as a context manager::

        with OutputSet("out/groom.usdc") as out:
            exr = out.companion("density.exr")       # write the file there now
            asset = out.asset("density.exr")          # what the layer names it by (after finish)
            stage = Usd.Stage.Open(Sdf.Layer.CreateNew(out.layer_path))
            ...                                       # author, then:
            out.finish()                              # hash the companions: assets are known now
            ...                                       # author the asset paths, save the layer
        # leaving the block normally commits; an exception removes every new file

    ``written`` lists the final paths, once committed.
    """

    def __init__(self, output: str | os.PathLike) -> None:
        self.path = check_output_path(output)
        self.folder, file = os.path.split(self.path)
        self.stem, self.ext = os.path.splitext(file)
        self.data_name = data_folder_name(self.path)
        self.data_folder = os.path.join(self.folder, self.data_name)
        self.generation: str | None = None
        self.companions: list[str] = []  # file names, in the order written
        self._token = f"{os.getpid()}.{secrets.token_hex(4)}"
        self.staging = os.path.join(self.folder, f".{self.stem}.{self._token}.staging")
        self.layer_path = os.path.join(self.folder, f".{self.stem}.{self._token}.tmp{self.ext}")
        self.written: list[str] = []
        self._finished = False
        self._after_finish: list = []
        self._moved_in: str | None = None  # a new generation folder, until the layer lands

    # -------------------------------------------------------------- writing

    def __enter__(self) -> OutputSet:
        os.makedirs(self.folder, exist_ok=True)
        self.remove_strays()
        return self

    def companion(self, name: str) -> str:
        """Where to write the companion file ``name`` now (in the staging folder)."""
        if self._finished:
            raise RuntimeError("companion files are written before finish()")
        if not os.path.isdir(self.staging):
            os.makedirs(self.staging)
        self.companions.append(name)
        return os.path.join(self.staging, name)

    def after_finish(self, author) -> None:
        """Call ``author()`` in :meth:`finish`, once the asset paths are known."""
        self._after_finish.append(author)

    def finish(self) -> str | None:
        """Hash the companions into the generation (None without companions), then run the
        :meth:`after_finish` callbacks (which author :meth:`asset` paths)."""
        self._finished = True
        if self.companions:
            self.generation = _generation_of(self.staging)
        for author in self._after_finish:
            author()
        self._after_finish.clear()
        return self.generation

    def asset(self, name: str) -> str:
        """The relative asset path the output layer names companion ``name`` by."""
        if not self._finished:
            raise RuntimeError("asset paths are known after finish()")
        return f"./{self.data_name}/{self.generation}/{name}"

    def layer_data(self) -> dict[str, str]:
        """What the output layer records of its companions (``customLayerData``): the generation
        and the folder, relative to the layer (empty without companions); readers check the folder."""
        if not self.generation:
            return {"hairtool:generation": ""}
        return {
            "hairtool:generation": self.generation,
            "hairtool:data": f"./{self.data_name}/{self.generation}",
        }

    def final_path(self, name: str) -> str:
        return os.path.join(self.data_folder, str(self.generation), name)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._discard()
            return
        try:
            self._commit()
        except BaseException:
            self._discard()
            raise

    # -------------------------------------------------------------- committing

    def _commit(self) -> None:
        if not os.path.exists(self.layer_path):
            raise RuntimeError(f"{self.layer_path}: the output layer was not saved")
        if self.companions:
            if self.generation is None:
                raise RuntimeError("finish() was not called before the output was committed")
            target = os.path.join(self.data_folder, self.generation)
            os.makedirs(self.data_folder, exist_ok=True)
            if os.path.isdir(target):  # the same bytes (same hash): keep the one in place
                shutil.rmtree(self.staging)
            else:
                os.rename(self.staging, target)
                self._moved_in = target
        os.replace(self.layer_path, self.path)  # the set changes here, at once
        self._moved_in = None
        self.written = [self.path] + [self.final_path(n) for n in self.companions]
        self._remove_old_generations()

    def _discard(self) -> None:
        if self._moved_in:  # renamed in, but the layer naming it did not land
            shutil.rmtree(self._moved_in, ignore_errors=True)
        shutil.rmtree(self.staging, ignore_errors=True)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.layer_path)

    def _remove_old_generations(self) -> None:
        if not os.path.isdir(self.data_folder):
            return
        keep = {self.generation} if self.generation else set()
        for name in os.listdir(self.data_folder):
            if _GENERATION.match(name) and name not in keep:
                shutil.rmtree(os.path.join(self.data_folder, name), ignore_errors=True)
        with contextlib.suppress(OSError):
            os.rmdir(self.data_folder)  # only where it is empty now

    def remove_strays(self) -> None:
        """Remove what a killed run of this output left: its temporaries (where that process is
        gone) and generations of ``OUT_data/`` that the current ``OUT`` does not name."""
        if not os.path.isdir(self.folder):
            return
        pattern = re.compile(rf"\.{re.escape(self.stem)}\.(\d+)\.[0-9a-f]{{8}}\.(staging|tmp\.usd[ac]?)$")
        for name in os.listdir(self.folder):
            match = pattern.match(name)
            if not match or _alive(int(match.group(1))):
                continue
            path = os.path.join(self.folder, name)
            if os.path.isdir(path):
                shutil.rmtree(path, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)
        if os.path.isdir(self.data_folder):
            keep = referenced_generations(self.path, self.data_name)
            for name in os.listdir(self.data_folder):
                if _GENERATION.match(name) and name not in keep and not self._in_use(name):
                    shutil.rmtree(os.path.join(self.data_folder, name), ignore_errors=True)

    def _in_use(self, generation: str) -> bool:
        """A generation that another live process may be committing right now (it renamed its
        staging folder in, and renames its layer next): kept where any live temporary exists."""
        pattern = re.compile(rf"\.{re.escape(self.stem)}\.(\d+)\.[0-9a-f]{{8}}\.tmp\.usd[ac]?$")
        return any(
            (m := pattern.match(n)) and _alive(int(m.group(1))) and int(m.group(1)) != os.getpid()
            for n in os.listdir(self.folder)
        )


@contextlib.contextmanager
def new_layer_stage(path: str) -> Iterator[Usd.Stage]:
    """A stage on a new layer at ``path`` (a temporary of :class:`OutputSet`), saved on success."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    layer = Sdf.Layer.CreateNew(path)
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadNone)
    yield stage
    layer.Save()
    del stage, layer
