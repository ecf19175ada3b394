"""Where the data files beside the code live: the repository's ``schemas/`` folder.

A source checkout (or an editable install) reads ``schemas/`` at the top of the repository; a
wheel carries the same folder inside the package as ``hairtool/_schemas`` (pyproject.toml maps the
package ``hairtool._schemas`` to ``schemas/``). Both hold the recipe JSON schema and the USD schema
plugin (``hairtool/plugInfo.json``, ``hairtool/generatedSchema.usda``).
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def schemas_dir() -> Path:
    """The folder holding ``recipe.schema.json`` and the ``hairtool`` USD schema plugin."""
    installed = _PACKAGE / "_schemas"
    if (installed / "recipe.schema.json").exists():
        return installed
    return _PACKAGE.parent / "schemas"
