"""Registers hairtool's codeless API schemas (``schemas/hairtool``) with USD, once per process."""

from __future__ import annotations

from pxr import Plug, Usd

from hairtool.resources import schemas_dir

#: The folder holding plugInfo.json and generatedSchema.usda (the repo's ``schemas/hairtool``).
SCHEMA_DIR = schemas_dir() / "hairtool"

BAKE_API = "HairtoolBakeAPI"
CHILDREN_API = "HairtoolChildrenAPI"
CLUMPS_API = "HairtoolClumpsAPI"


def register() -> None:
    """Register the schemas (idempotent).

    USD builds its schema registry once, on first use, from the plugins registered by then:
    ``hairtool.usd`` calls this on import, so import hairtool before using USD schemas yourself.
    Raises RuntimeError if the plugin folder is missing or the registry was built too early.
    """
    if Plug.Registry().GetPluginWithName("hairtool") is None:
        if not (SCHEMA_DIR / "plugInfo.json").exists():
            raise RuntimeError(f"hairtool schemas not found at {SCHEMA_DIR}")
        Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(BAKE_API) is None:
        raise RuntimeError(
            "hairtool's USD schemas were registered after USD built its schema registry: "
            "import hairtool.usd before using pxr schemas"
        )
