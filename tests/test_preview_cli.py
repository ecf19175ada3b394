"""`hairtool preview` end to end: pass planning from the scene, determinism, image ranges, hard scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SAMPLE


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    from hairtool import api

    out = tmp_path_factory.mktemp("preview") / "baked.usdc"
    api.bake(SAMPLE, out, overrides={"children.count": 1500})
    return out


def _run(cli, scene, out, *args):
    r = cli("preview", scene, "-o", out, "--resolution", "96x72", "--json", *args)
    assert r.exit_code == 0, r.stderr
    return json.loads(r.stdout)


def _names(report):
    return [p["name"].split(":")[0] for p in report["plan"]["passes"]]


def test_plan_runs_only_what_the_scene_needs(cli, baked, tmp_path):
    full = _run(cli, baked, tmp_path / "a.png", "--set", "hair_opacity=1.0")  # opaque hair
    assert "shadow_map" in _names(full) and "supersample" in full["plan"]["effects"]
    assert not full["plan"]["translucent"] and "sorting" not in full["plan"]["effects"]
    lean = _run(
        cli,
        baked,
        tmp_path / "b.png",
        "--set",
        "hair_opacity=1.0",
        "--samples",
        "1",
        "--set",
        "jitter_pixel=0",
        "--set",
        "jitter_strand=0",
        "--set",
        "shadow_taps=1",
    )
    assert "supersample" not in lean["plan"]["effects"]
    assert "pixel_noise" not in lean["plan"]["effects"] and "strand_jitter" not in _names(lean)
    # translucent hair turns on depth-ordered blending and absorption-weighted shadows
    soft = _run(cli, baked, tmp_path / "c.png", "--set", "hair_opacity=0.5")
    assert soft["plan"]["translucent"] and soft["plan"]["blending"] != "alpha_to_coverage"
    assert full["plan"]["absorption"] == 0.0 and soft["plan"]["absorption"] > 0.0


def test_lights_without_shadows_get_no_shadow_map(cli, baked, tmp_path):
    from pxr import Usd, UsdLux

    scene = tmp_path / "lit.usda"
    stage = Usd.Stage.CreateNew(str(scene))
    stage.GetRootLayer().subLayerPaths.append(str(baked))
    light = UsdLux.DistantLight.Define(stage, "/Key")
    light.CreateIntensityAttr(2.0)
    UsdLux.ShadowAPI.Apply(light.GetPrim()).CreateShadowEnableAttr(False)
    stage.Save()
    report = _run(cli, scene, tmp_path / "d.png")
    assert "shadow_map" not in _names(report)
    assert all(not lt["shadow"] for lt in report["lights"])


def test_same_input_same_bytes_and_exr_in_range(cli, baked, tmp_path):
    from hairtool.image import read_image

    _run(cli, baked, tmp_path / "x.png")
    _run(cli, baked, tmp_path / "y.png")
    assert (tmp_path / "x.png").read_bytes() == (tmp_path / "y.png").read_bytes()
    _run(cli, baked, tmp_path / "z.exr")
    img = read_image(tmp_path / "z.exr")
    assert img.shape == (72, 96, 4) and np.isfinite(img).all()
    assert (img[..., 3] >= 0).all() and (img[..., 3] <= 1 + 1e-6).all()
    assert img[..., 3].max() > 0.5  # hair and scalp cover pixels


def test_plain_curves_and_empty_scene(cli, tmp_path):
    from pxr import Usd, UsdGeom

    empty = tmp_path / "empty.usda"
    Usd.Stage.CreateNew(str(empty)).Save()
    r = cli("preview", empty, "-o", tmp_path / "e.png", "--resolution", "32x24")
    assert r.exit_code in (0, 3), r.stderr  # an empty scene renders the background or says why
    assert "Traceback" not in r.stderr
    # guides as they are (no bake), one of them exactly along the view axis and one behind the camera
    plain = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(plain))
    c = UsdGeom.BasisCurves.Define(stage, "/c")
    c.CreateTypeAttr("linear")
    c.CreateCurveVertexCountsAttr([3, 2, 2])
    c.CreatePointsAttr([(0, 0, 0), (0, 1, 0), (0, 2, 0), (0.5, 0.5, -1), (0.5, 0.5, 1), (0, 0, 0), (0, 0, 0)])
    c.CreateWidthsAttr([0.02, 0.0, 0.01])
    c.SetWidthsInterpolation("uniform")
    stage.Save()
    report = _run(cli, plain, tmp_path / "p.exr")
    assert report["counts"]["strands"] == 3
