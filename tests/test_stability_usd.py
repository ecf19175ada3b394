"""Stability suite, USD input: malformed files fuzzed through the CLI always exit 3 with a message
naming the file (and the prim and attribute where the file parses), never a traceback, never output;
mistyped --guides/--scalp paths are read or exit 2 with one line naming them."""

from __future__ import annotations

import re

from hypothesis import given
from hypothesis import strategies as st

VALID = """#usda 1.0
(
    metersPerUnit = 0.01
    upAxis = "Y"
)

def Xform "Groom"
{
    def Mesh "scalp"
    {
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-5, 0, -5), (-5, 0, 5), (5, 0, 5), (5, 0, -5)]
        texCoord2f[] primvars:st = [(0, 0), (0, 1), (1, 1), (1, 0)] (interpolation = "vertex")
    }

    def BasisCurves "guides"
    {
        uniform token type = "cubic"
        uniform token basis = "bspline"
        int[] curveVertexCounts = [4, 5]
        point3f[] points = [(0, 0, 0), (0, 1, 0), (0, 2, 0), (0, 3, 0),
            (1, 0, 0), (1, 1, 0), (1, 2, 0), (1, 3, 0), (1, 4, 0)]
        float[] widths = [0.01, 0.02] (interpolation = "uniform")
    }
}
"""

MUTATIONS = [
    ("counts", lambda t, r: t.replace("[4, 5]", f"[4, {r % 9 + 6}]")),
    ("nan", lambda t, r: t.replace("(0, 2, 0)", "(0, nan, 0)" if r % 2 else "(inf, 2, 0)")),
    (
        "no_points",
        lambda t, r: re.sub(r"\n\s*point3f\[\] points = \[\(0, 0, 0\).*?\]\n", "\n", t, flags=re.S),
    ),
    ("no_counts", lambda t, r: t.replace("int[] curveVertexCounts = [4, 5]", "")),
    ("counts_type", lambda t, r: t.replace("int[] curveVertexCounts", "float[] curveVertexCounts")),
    (
        "widths_count",
        lambda t, r: t.replace("[0.01, 0.02]", "[0.01, 0.02, 0.03]" if r % 2 else "[0.01, 0.02, 0, 1]"),
    ),
    ("widths_interp", lambda t, r: t.replace('"uniform"', '"vertex"')),
    (
        "empty_prim",
        lambda t, r: re.sub(
            r'def BasisCurves "guides"\n    \{.*?\n    \}',
            'def BasisCurves "guides"\n    {\n    }',
            t,
            flags=re.S,
        ),
    ),
    ("basis", lambda t, r: t.replace('"bspline"', '"hermite"' if r % 2 else '"linearish"')),
    ("short", lambda t, r: t.replace("[4, 5]", "[4, 2]").replace("(1, 2, 0), (1, 3, 0), (1, 4, 0)", "")),
    ("mesh_index", lambda t, r: t.replace("[0, 1, 2, 3]", f"[0, 1, 2, {r % 5 + 4}]")),
    ("st_count", lambda t, r: t.replace("[(0, 0), (0, 1), (1, 1), (1, 0)]", "[(0, 0), (0, 1)]")),
    ("truncated", lambda t, r: t[: 20 + r % (len(t) - 40)]),
]


@given(st.sampled_from(MUTATIONS), st.integers(0, 10_000))
def test_malformed_usd_exits_3_with_a_message_and_no_output(cli, tmp_path_factory, mutation, r):
    name, mutate = mutation
    folder = tmp_path_factory.mktemp(name)
    text = mutate(VALID, r)
    assert text != VALID or name == "truncated"
    path = folder / "bad.usda"
    path.write_text(text)
    out = folder / "out.usdc"
    for args in (
        ("validate", path),
        ("convert", path, "-o", out),
        ("bake", path, "-o", out, "--children", "50"),
    ):
        result = cli(*args)
        if name == "truncated" and result.exit_code == 0:
            continue  # a cut that still leaves a valid stage (e.g. only the closing brace lost is not)
        assert result.exit_code == 3, (name, args[0], result.stderr)
        assert "Traceback" not in result.stderr and "internal error" not in result.stderr
        assert str(path) in result.stderr or str(path) in result.output
        assert not out.exists()
        if name not in ("truncated",):
            assert "/Groom/" in result.stderr + result.output, (name, result.stderr)


def test_valid_fixture_passes(cli, tmp_path):
    path = tmp_path / "ok.usda"
    path.write_text(VALID)
    assert cli("validate", path).exit_code == 0
    assert cli("bake", path, "-o", tmp_path / "o.usdc", "--children", "50").exit_code == 0


#: What a mistyped prim path is made of: names of the fixture's prims, separators, and characters
#: that make a path invalid (space, brackets), a property (.) or a variant selection ({=}).
PATH_PARTS = [
    "/",
    "Groom",
    "guides",
    "scalp",
    "guide",
    "Scalp",
    ".",
    "points",
    " ",
    "[",
    "]",
    "{",
    "=",
    "}",
    "x",
]


@given(
    st.lists(st.sampled_from(PATH_PARTS), max_size=8).map("".join), st.sampled_from(["--guides", "--scalp"])
)
def test_any_named_prim_path_is_read_or_a_one_line_usage_error(cli, tmp_path_factory, text, flag):
    """Whatever is typed after --guides/--scalp: the prims are read (exit 0), or exit 2 with one line
    naming the path and the flag (never 3, 1 or a traceback)."""
    path = tmp_path_factory.mktemp("named") / "ok.usda"
    path.write_text(VALID)
    result = cli("validate", path, flag, text, "-q")
    assert result.exit_code in (0, 2), (text, result.exit_code, result.stderr)
    assert "Traceback" not in result.stderr and result.stdout == ""
    if result.exit_code == 2:
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"hairtool: {path}:"), result.stderr
        assert f"({flag} {text})" in lines[0] or f"{path}: {flag} {text!r}" in lines[0], lines[0]
    else:
        assert result.stderr == ""
