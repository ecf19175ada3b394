"""Shared helpers for the benchmarks: medians after warm-up, machine description, sample loading."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

from hairtool.bench import _median, machine  # noqa: F401  (machine is re-exported to the scripts)

REPO = Path(__file__).resolve().parent.parent
ASSETS = Path(os.environ.get("HAIRTOOL_ASSETS", REPO.parent / "shared" / "assets"))


def median_time(fn, repeat: int = 5) -> float:
    """Median wall time of ``fn`` over ``repeat`` runs after one warm-up."""
    return _median(fn, repeat)


def sample_module():
    spec = importlib.util.spec_from_file_location(
        "make_sample_groom", REPO / "sample_assets" / "make_sample_groom.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def meshes_hidden(layer: Path, out: Path) -> Path:
    """A layer over ``layer`` that makes every Mesh prim invisible (written to ``out``, returned)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(out))
    stage.GetRootLayer().subLayerPaths.append(str(layer))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            UsdGeom.Imageable(prim).CreateVisibilityAttr().Set(UsdGeom.Tokens.invisible)
    stage.Save()
    return out


def fresh_process_seconds(code: str) -> float:
    """Wall time of ``code`` run in a fresh Python (includes imports and JIT cache loads)."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
    return time.perf_counter() - t


class StealMeter:
    """Share of CPU time the hypervisor gave to other guests (``steal`` in /proc/stat) between
    construction and :meth:`percent`: on a shared VM the wall-clock figures of a run with much steal
    are slower than the machine is. None where /proc/stat is not readable (not Linux)."""

    def __init__(self) -> None:
        self.start = self._read()

    @staticmethod
    def _read():
        try:
            with open("/proc/stat") as f:
                return [int(v) for v in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None

    def percent(self) -> float | None:
        end = self._read()
        if self.start is None or end is None:
            return None
        delta = [b - a for a, b in zip(self.start, end)]
        total = sum(delta)
        return 100.0 * delta[7] / total if total > 0 and len(delta) > 7 else None

    def line(self) -> str:
        p = self.percent()
        return "CPU time stolen by the hypervisor during the run: " + ("n/a" if p is None else f"{p:.0f} %")


def load_average() -> float | None:
    """The 1-minute load average (runnable processes, averaged): on this 2-core machine, above 2 means
    another job competed for the cores during the figure. None where the OS does not report it."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return None


def table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        out.append("| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r) + " |")
    return "\n".join(out)
