"""Regenerate generatedSchema.usda and plugInfo.json from schema.usda with usd-core's usdGenSchema.

Run: ``python schemas/regenerate.py`` (needs jinja2). The outputs are committed; tests check
that the schemas register and that the committed files are what usdGenSchema makes.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from pxr import Usd

here = Path(__file__).resolve().parent
gen = Path(Usd.__file__).resolve().parent / "usdGenSchema.py"
env = dict(os.environ, USD_DISABLE_PRIM_DEFINITIONS_FOR_USDGENSCHEMA="1")
subprocess.run(
    [sys.executable, str(gen), str(here / "schema.usda"), str(here / "hairtool")], check=True, env=env
)

# Codeless and registered at run time from this folder: no library, paths relative to here,
# type names equal to the schema identifiers (usdGenSchema prefixes the library name), no alias.
plug = here / "hairtool" / "plugInfo.json"
text = plug.read_text()
lines = text.splitlines(keepends=True)
header = "".join(line for line in lines if line.startswith("#"))
info = json.loads("".join(line for line in lines if not line.startswith("#")))
for plugin in info["Plugins"]:
    types = plugin["Info"]["Types"]
    plugin["Info"]["Types"] = {
        t["schemaIdentifier"]: {k: v for k, v in t.items() if k != "alias"} for t in types.values()
    }
    plugin.update(LibraryPath="", ResourcePath=".", Root=".")
plug.write_text(header + json.dumps(info, indent=4, sort_keys=True) + "\n")
