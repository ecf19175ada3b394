"""Validation rules, bad-input fixtures (exit 3, message, no output) and the CLI contract."""

from __future__ import annotations

import json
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
    "bezier_vstep": ("bezier-vstep", "do not have 3n+1 vertices"),
    "negative_widths": ("widths-non-negative", "/Groom/guides.widths: has 1 negative values"),
    "bad_token": ("token-allowed", "/Groom/guides.basis: is 'hermite'"),
    "negative_counts": ("counts-non-negative", "/Groom/guides.curveVertexCounts: has 1 negative entries"),
    "empty_counts": ("has-curves", "/Groom/guides.curveVertexCounts: is empty"),
    "mesh_indices": ("indices-in-range", "/Groom/scalp.faceVertexIndices: has 1 entries outside 0..2"),
    "mesh_st_count": (
        "st-count",
        "/Groom/scalp.primvars:st: has 3 values but faceVarying interpolation needs 4",
    ),
    "no_curves": (None, "holds no BasisCurves prim"),
    "not_usd": (None, "not a readable USD stage"),
    "wrong_type": (None, "/Groom/guides.curveVertexCounts: has type float[] but the schema needs int[]"),
}
WARN = {
    "zero_length": ("strand-length", "1 strands have zero length"),
    "duplicate_guides": ("duplicate-guides", "1 strands duplicate an earlier strand"),
    "root_off_scalp": ("root-on-scalp", "1 roots lie off the scalp (outside)"),
    "root_inside_scalp": ("root-not-inside-scalp", "1 roots lie inside the scalp"),
    "degenerate_triangle": ("scalp-triangle-area", "1 triangles (from 1 faces) have zero area"),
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
