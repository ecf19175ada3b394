"""The USD edge of hairtool: the only package that imports ``pxr``."""

from hairtool.usd import schemas

schemas.register()  # before anything builds USD's schema registry

# isort: split

from hairtool.usd.read import GroomSelection, read_groom, read_guide_points, scan_stage  # noqa: E402
from hairtool.usd.write import write_curves, write_groom  # noqa: E402

__all__ = [
    "GroomSelection",
    "read_groom",
    "read_guide_points",
    "scan_stage",
    "write_curves",
    "write_groom",
]
