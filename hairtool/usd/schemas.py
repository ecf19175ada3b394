"""Registers hairtool's codeless API schemas (``schemas/hairtool``) with USD, once per process."""

from __future__ import annotations

from pathlib import Path

from pxr import Plug, Usd

#: The folder holding plugInfo.json and generatedSchema.usda (the repo's ``schemas/hairtool``).
SCHEMA_DIR = Path(__file__).resolve().parents[2] / "schemas" / "hairtool"

BAKE_API = "HairtoolBakeAPI"
CHILDREN_API = "HairtoolChildrenAPI"
CLUMPS_API = "HairtoolClumpsAPI"


def register() -> None:
    """Register the schemas (idempotent); raises RuntimeError if the plugin folder is missing."""
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(BAKE_API) is not None:
        return
    if not (SCHEMA_DIR / "plugInfo.json").exists():
        raise RuntimeError(f"hairtool schemas not found at {SCHEMA_DIR}")
    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
