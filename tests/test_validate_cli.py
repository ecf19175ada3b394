"""Validation rules, bad-input fixtures (exit 3, message, no output) and the CLI contract."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from conftest import FIXTURES, usd_validation_errors

BAD = {
    # fixture: (rule, text the message must contain)
    "counts_mismatch": (
        "counts-match-points",
        "/Groom/guides.curveVertexCounts: sums to 6 but points has 5 entries",
    ),
    "widths_count": ("widths-count", "/Groom/guides.widths: has 4 values but vertex interpolation"),
    "nan_points": ("points-finite", "/Groom/guides.points: has 2 NaN/inf points in 2 curves"),
    "too_few_vertices": (
        "vertices-for-basis",
        "fewer than the 4 vertices a nonperiodic cubic bspline curve needs",
    ),
    "bezier_vstep": ("bezier-vstep", "1 bezier curve does not have 3n+1 vertices"),
    "negative_widths": ("widths-non-negative", "/Groom/guides.widths: has 1 negative value (min"),
    "bad_token": ("token-allowed", "/Groom/guides.basis: is 'hermite'"),
    "negative_counts": ("counts-non-negative", "/Groom/guides.curveVertexCounts: has 1 negative entry"),
    "empty_counts": ("has-curves", "/Groom/guides.curveVertexCounts: is empty"),
    "mesh_indices": ("indices-in-range", "/Groom/scalp.faceVertexIndices: has 1 entry outside 0..2"),
    "mesh_st_count": (
        "st-count",
        "/Groom/scalp.primvars:st: has 3 values but faceVarying interpolation needs 4",
    ),
    "no_curves": (None, "holds no BasisCurves prim"),
    "not_usd": (None, "not a readable USD stage"),
    "wrong_type": (None, "/Groom/guides.curveVertexCounts: has type float[] but the schema needs int[]"),
}
WARN = {
    "zero_length": ("strand-length", "1 strand has zero length (all its points coincide)"),
    "duplicate_guides": ("duplicate-guides", "1 strand duplicates an earlier strand"),
    "root_off_scalp": ("root-on-scalp", "1 root lies off the scalp (outside its surface)"),
    "root_inside_scalp": ("root-inside-scalp", "1 root lies inside the scalp (behind its surface)"),
    "degenerate_triangle": ("scalp-triangle-area", "1 triangle (from 1 face) has zero area"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_input_exits_3_with_its_message_and_writes_nothing(cli, tmp_path, name):
    rule, text = BAD[name]
    path = FIXTURES / "bad" / f"{name}.usda"
    result = cli("validate", path)
    assert result.exit_code == 3
    assert text in result.output + result.stderr
    out = tmp_path / "out.usdc"
    result = cli("convert", path, "-o", out)
    assert result.exit_code == 3
    assert text in result.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []
    result = cli("validate", path, "--json")
    payload = json.loads(result.stdout)
    assert payload["ok"] is False
    if rule:
        assert rule in {f["rule"] for f in payload["findings"]}


@pytest.mark.parametrize("name", sorted(WARN))
def test_warnings_fail_only_with_strict(cli, tmp_path, name):
    rule, text = WARN[name]
    path = FIXTURES / "warn" / f"{name}.usda"
    result = cli("validate", path)
    assert result.exit_code == 0, result.output
    assert text in result.output
    result = cli("validate", path, "--strict", "--json")
    assert result.exit_code == 3
    payload = json.loads(result.stdout)
    assert any(f["rule"] == rule and f["severity"] == "warning" for f in payload["findings"])
    out = tmp_path / "out.usda"
    assert cli("convert", path, "-o", out, "--strict").exit_code == 3
    assert not out.exists()
    assert cli("convert", path, "-o", out).exit_code == 0
    assert out.exists()


def test_ambiguous_prims_is_a_usage_error_listing_candidates(cli, tmp_path):
    from pxr import Usd, UsdGeom

    path = tmp_path / "two.usda"
    stage = Usd.Stage.CreateNew(str(path))
    for name in ("a", "b"):
        c = UsdGeom.BasisCurves.Define(stage, f"/Groom/{name}")
        c.CreateTypeAttr("linear")
        c.CreateCurveVertexCountsAttr([2])
        c.CreatePointsAttr([(0, 0, 0), (0, 1, 0)])
    m = UsdGeom.Mesh.Define(stage, "/Groom/scalp")  # a sibling that is not a curve: not one curves group
    m.CreatePointsAttr([(-5, 0, -5), (-5, 0, 5), (5, 0, 5)])
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    result = cli("convert", path, "-o", tmp_path / "o.usda")
    assert result.exit_code == 2
    assert "/Groom/a" in result.stderr and "/Groom/b" in result.stderr and "--guides" in result.stderr
    assert cli("convert", path, "-o", tmp_path / "o.usda", "--guides", "/Groom/a").exit_code == 0


def test_cli_help_json_and_exit_codes(cli, sample_groom, tmp_path):
    result = cli("--help")
    assert result.exit_code == 0 and "validate" in result.output and "convert" in result.output
    assert "Exit codes" in result.output
    for command in ("validate", "convert"):
        r = cli(command, "--help")
        assert r.exit_code == 0 and "--json" in r.output and "--quiet" in r.output
    assert cli("validate").exit_code == 2  # missing argument: usage error
    assert cli("frobnicate").exit_code == 2
    result = cli("validate", sample_groom, "--json")
    assert result.exit_code == 0
    payload = json.loads(result.stdout)
    assert payload["ok"] and payload["counts"]["curves"] == 300
    assert payload["prims"]["guides"] == ["/Groom/guides/left", "/Groom/guides/right"]
    assert "read" in payload["timings"]
    out = tmp_path / "sample.usdc"
    result = cli("convert", sample_groom, "-o", out, "--json")
    assert result.exit_code == 0
    payload = json.loads(result.stdout)
    assert payload["output"] == str(out) and out.exists()
    assert "write" in payload["timings"]
    assert usd_validation_errors(out) == []
    quiet = cli("convert", sample_groom, "-o", out, "--quiet")
    assert quiet.exit_code == 0 and quiet.output == ""


def test_missing_file_is_invalid_input(cli, tmp_path):
    result = cli("validate", tmp_path / "nope.usda")
    assert result.exit_code == 3 and "no such file" in result.stderr


def test_console_script_runs(sample_groom):
    """The installed entry point and `python -m hairtool` both work (a real subprocess)."""
    proc = subprocess.run(
        [sys.executable, "-m", "hairtool", "validate", str(sample_groom), "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["ok"]


def test_python_api_matches_cli(sample_groom, tmp_path):
    from hairtool import api

    report = api.validate(sample_groom)
    assert report.ok and report.counts["curves"] == 300
    report = api.convert(sample_groom, tmp_path / "x.usda")
    assert (tmp_path / "x.usda").exists() and report.written[-1] == "/Groom/scalp"


# ------------------------------------------------------------------------------ issue 16


def _one_line(result) -> str:
    """The one line a failing command prints on stderr (and no traceback)."""
    assert "Traceback" not in result.stderr and "internal error" not in result.stderr, result.stderr
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("fixture", "args", "line"),
    [
        (
            "bad/nan_points",
            (),
            "hairtool: error: {path}:/Groom/guides.points: has 2 NaN/inf points in 2 curves "
            "(curve indices shown) [points-finite] (e.g. 0, 1)",
        ),
        (
            "warn/zero_length",
            ("--strict",),
            "hairtool: warning: {path}:/Groom/guides.points: 1 strand has zero length "
            "(all its points coincide) [strand-length] (e.g. 1)",
        ),
    ],
)
def test_quiet_validate_prints_what_fails_it_on_stderr(cli, fixture, args, line):
    """-q: no progress and no report, but each error (each warning with --strict) still on stderr."""
    path = FIXTURES / f"{fixture}.usda"
    for quiet in ("-q", "--quiet"):
        result = cli("validate", path, *args, quiet)
        assert result.exit_code == 3
        assert result.stdout == ""
        assert _one_line(result) == line.format(path=path)
    # a warning that does not fail (no --strict): -q prints nothing at all
    if args:
        result = cli("validate", path, "-q")
        assert result.exit_code == 0 and result.output == ""


def test_validate_a_bake_finds_no_zero_length_segments_in_its_pinned_hair(cli, sample_groom, tmp_path):
    """hairtool writes hair as pinned cubic B-splines, whose end points reading repeats twice more:
    not in the data, so no finding; a point the data repeats still is one."""
    from pxr import Usd, UsdGeom

    from hairtool import api

    out = tmp_path / "baked.usdc"
    api.bake(sample_groom, out)
    result = cli("validate", out, "--json")
    assert result.exit_code == 0 and result.stderr == ""
    payload = json.loads(result.stdout)
    hair = [p for p in payload["prims"]["guides"] if p.startswith("/Groom/hairtool/hair/lod")]
    assert hair
    stage = Usd.Stage.Open(str(out))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath(hair[0]))
    assert (curves.GetBasisAttr().Get(), curves.GetWrapAttr().Get()) == ("bspline", "pinned")
    assert not [f for f in payload["findings"] if f["rule"] == "segment-length"], payload["findings"]
    # a pinned curve with a real repeated point in its middle: reported, once
    path = tmp_path / "pinned.usda"
    path.write_text(
        "#usda 1.0\n"
        'def BasisCurves "guides"\n{\n'
        '    uniform token type = "cubic"\n    uniform token basis = "bspline"\n'
        '    uniform token wrap = "pinned"\n    int[] curveVertexCounts = [4, 5]\n'
        "    point3f[] points = [(0, 0, 0), (0, 1, 0), (0, 2, 0), (0, 3, 0),\n"
        "        (1, 0, 0), (1, 1, 0), (1, 2, 0), (1, 2, 0), (1, 4, 0)]\n}\n"
    )
    result = cli("validate", path)
    assert result.exit_code == 0, result.output
    assert (
        f"info: {path}:/guides.points: 1 zero-length segment (repeated points) in 1 strand "
        "[segment-length] (e.g. 1)" in result.stdout
    )


def _two_warnings(path):
    """A groom with a zero-length strand and a duplicated one: two warnings."""
    text = (FIXTURES / "warn" / "zero_length.usda").read_text()
    text = text.replace("[3, 3]", "[3, 3, 3]").replace(
        "(1, 0, 0), (1, 0, 0), (1, 0, 0)]",
        "(1, 0, 0), (1, 0, 0), (1, 0, 0), (0, 0, 0), (0, 1, 0), (0, 2, 0)]",
    )
    path.write_text(text)
    return path


def test_counts_in_messages_agree_with_their_nouns(cli, tmp_path):
    """ "1 root lies", "2 validation warnings (failing with --strict)": no "1 roots", no "(s)"."""
    from hairtool.validate import ERROR, WARNING, Finding, raise_on_errors

    one = FIXTURES / "warn" / "zero_length.usda"
    result = cli("convert", one, "-o", tmp_path / "o.usda", "--strict")
    assert result.exit_code == 3
    assert result.stderr.splitlines()[0] == f"hairtool: {one}: 1 validation warning (failing with --strict):"
    two = _two_warnings(tmp_path / "two.usda")
    result = cli("bake", two, "-o", tmp_path / "o.usdc", "--strict", "-q")
    assert result.exit_code == 3 and "Traceback" not in result.stderr
    assert result.stderr.splitlines()[0] == f"hairtool: {two}: 2 validation warnings (failing with --strict):"
    assert "1 strand duplicates an earlier strand" in result.stderr
    assert not (tmp_path / "o.usdc").exists() and not (tmp_path / "o.usda").exists()
    # every message of every fixture: a count of 1 takes the singular
    for fixture in sorted((FIXTURES / "bad").glob("*.usda")) + sorted((FIXTURES / "warn").glob("*.usda")):
        payload = json.loads(cli("validate", fixture, "--json").stdout)
        for f in payload["findings"]:
            assert not re.search(r"(?<![\w+.])1 [a-zA-Z/-]+s\b|\(s\)", f["message"]), f["message"]
    # errors and failing warnings together
    err = Finding(ERROR, "points-finite", "/g", "points", "has 1 NaN/inf point")
    warn = Finding(WARNING, "strand-length", "/g", "points", "1 strand has zero length")
    with pytest.raises(Exception, match=r"^f: 1 validation error:\n"):
        raise_on_errors("f", [err, warn])
    with pytest.raises(Exception, match=r"^f: 2 validation errors and 1 warning \(failing with --strict\):"):
        raise_on_errors("f", [err, err, warn], strict=True)


@pytest.mark.parametrize(
    ("flag", "value", "text"),
    [
        ("--guides", "/Nope", "/Nope: no such prim (--guides /Nope); BasisCurves prims here: "),
        (
            "--guides",
            "/Groom/guide",
            "/Groom/guide: no such prim (--guides /Groom/guide); did you mean /Groom/guides?",
        ),
        (
            "--guides",
            "/Groom/guides/lefft",
            "no such prim (--guides /Groom/guides/lefft); did you mean /Groom/guides/left?",
        ),
        (
            "--guides",
            "/Groom/scalp",
            "/Groom/scalp: is a Mesh, not a BasisCurves, and holds none (--guides /Groom/scalp); "
            "did you mean /Groom/guides?",
        ),
        (
            "--scalp",
            "/Groom/scalpp",
            "/Groom/scalpp: no such prim (--scalp /Groom/scalpp); did you mean /Groom/scalp?",
        ),
        (
            "--scalp",
            "/Groom/guides",
            "is an Xform, not a Mesh, and holds none (--scalp /Groom/guides); did you mean /Groom/head?",
        ),
        (
            "--guides",
            "Groom/guides",
            ": --guides 'Groom/guides' is not an absolute prim path (one that starts with /); "
            "did you mean /Groom/guides?",
        ),
        (
            "--guides",
            "/Groom/gu ides",
            ": --guides '/Groom/gu ides' is not a valid prim path; did you mean /Groom/guides?",
        ),
        (
            "--guides",
            "/Groom/guides.points",
            ": --guides '/Groom/guides.points' names a property, not a prim; did you mean /Groom/guides?",
        ),
    ],
)
def test_named_prims_that_are_not_usable_are_a_usage_error_with_near_matches(
    cli, sample_groom, tmp_path, flag, value, text
):
    """A prim path that does not exist, is not valid or is not/holds no prim of the type: exit 2, as an
    ambiguous default choice is, one line naming it, with the nearest prim of the type; nothing written."""
    for args in (
        ("validate", sample_groom),
        ("convert", sample_groom, "-o", tmp_path / "o.usda"),
        ("bake", sample_groom, "-o", tmp_path / "o.usdc", "--children", "20"),
    ):
        result = cli(*args, flag, value)
        assert result.exit_code == 2, (args, result.output)
        line = _one_line(result)
        assert line.startswith(f"hairtool: {sample_groom}:") and text in line, line
        assert list(tmp_path.iterdir()) == []
