"""Every real groom in ../shared/assets reads, validates and reports its real oddities."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import ASSET_GROOMS, asset_path

from hairtool.usd import read_groom, write_groom

pytestmark = pytest.mark.assets


@pytest.mark.parametrize("name", sorted(ASSET_GROOMS))
def test_asset_validates_with_exit_0(cli, name):
    result = cli("validate", asset_path(name), "--json")
    assert result.exit_code == 0, result.stderr
    payload = json.loads(result.stdout)
    assert payload["ok"] and payload["errors"] == 0


@pytest.mark.parametrize("name", sorted(ASSET_GROOMS))
def test_asset_reads_as_one_groom_and_round_trips(tmp_path, name):
    _, guides, scalp = ASSET_GROOMS[name]
    groom, _ = read_groom(asset_path(name), guides, scalp)
    g = groom.guides
    assert g.num_curves > 0 and np.isfinite(g.points).all()
    assert groom.scalp is not None and groom.scalp.num_triangles > 0
    out = tmp_path / f"{name}.usdc"
    write_groom(out, groom)
    again, _ = read_groom(out, guides=list(g.group_names), scalp=list(groom.scalp.mesh_names))
    np.testing.assert_array_equal(again.guides.counts, g.counts)
    np.testing.assert_allclose(again.guides.points, g.points, atol=0)
    assert again.up_axis == groom.up_axis and again.meters_per_unit == groom.meters_per_unit


def _findings(name, **kw):
    _, guides, scalp = ASSET_GROOMS[name]
    _, findings = read_groom(asset_path(name), guides, scalp, **kw)
    return findings


def test_ratboy_reports_its_degenerate_strand_and_missing_uvs():
    findings = _findings("tressfx_ratboy_mohawk")
    zero = [f for f in findings if f.rule == "strand-length" and "zero length" in f.message]
    assert len(zero) == 1 and zero[0].count == 1 and zero[0].prim == "/Groom/mohawk"
    assert any(f.rule == "scalp-uvs" for f in findings)
    assert any(f.rule == "segment-length" for f in findings)
    assert not any(f.rule.startswith("root") for f in findings)  # its roots lie on the body (max 0.7 mm)


def test_ponytail_is_four_groups_with_tail_roots_off_the_head():
    groom, findings = read_groom(asset_path("tressfx_ponytail"), ["/Groom/hair"], ["/Groom/head"])
    assert len(groom.guides.group_names) == 4
    assert groom.guides.num_curves == 4933
    off = {f.prim: f.count for f in findings if f.rule == "root-on-scalp"}
    assert off.get("/Groom/hair/tail") == 474  # every tail root sits 8-9 units off the head, at the bands


def test_bear_reports_near_degenerate_strands_and_hovering_roots():
    findings = _findings("tressfx_bear")
    rules = {f.rule for f in findings}
    assert {"strand-length", "root-on-scalp", "root-inside-scalp"} <= rules
    short = sum(f.count for f in findings if f.rule == "strand-length")
    assert 250 <= short <= 290  # SOURCE.md: 270 strands shorter than 1 % of the median


def test_sintel_guides_hover_off_the_body():
    findings = _findings("sintel_lite")
    off = [f for f in findings if f.rule == "root-on-scalp"]
    assert off and off[0].prim == "/Groom/guides"
