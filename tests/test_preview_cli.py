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


def test_a_bake_without_final_hair_is_interpolated(cli, baked, tmp_path):
    from tests.test_preview_scene import without_hair

    nohair = without_hair(baked, tmp_path / "nohair.usdc")
    report = _run(cli, nohair, tmp_path / "h.png")
    assert report["hair"]["interpolated"] == ["/Groom/bake"] and report["counts"]["strands"] == 1500
    assert "interpolate" in report["timings"]
    guides = _run(cli, nohair, tmp_path / "g.png", "--hair", "/Groom/guides")  # --hair picks the guides
    assert guides["hair"]["interpolated"] == [] and guides["counts"]["strands"] == 300


def test_aov_channels_in_the_exr_and_not_in_a_png(cli, baked, tmp_path):
    from hairtool.image import read_channel_names, read_image

    plain = _run(cli, baked, tmp_path / "rgba.exr")
    assert not any(p["name"].startswith("aov") for p in plain["plan"]["passes"])
    assert read_channel_names(tmp_path / "rgba.exr") == ("R", "G", "B", "A")
    both = _run(cli, baked, tmp_path / "aov.exr", "--aov", "depth,shadow")
    assert read_channel_names(tmp_path / "aov.exr") == ("R", "G", "B", "A", "Z", "shadow")
    assert both["channels"] == ["R", "G", "B", "A", "Z", "shadow"] and _names(both)[-2:] == [
        "aov_depth",
        "aov_shadow",
    ]
    img = read_image(tmp_path / "aov.exr")
    covered = img[..., 3] > 0
    assert np.isinf(img[..., 4][~covered]).all() and np.isfinite(img[..., 4][covered]).all()
    assert (
        (img[..., 5] >= 0).all() and (img[..., 5] <= 1).all() and img[..., 5].min() < 0.5
    )  # something shadowed
    assert np.array_equal(img[..., :4], read_image(tmp_path / "rgba.exr"))  # AOVs change no pixel
    depth_only = _run(cli, baked, tmp_path / "z.exr", "--aov", "depth")
    assert "aov_shadow" not in _names(depth_only) and read_channel_names(tmp_path / "z.exr")[-1] == "Z"
    r = cli("preview", baked, "-o", tmp_path / "aov.png", "--aov", "depth")
    assert r.exit_code == 2 and "EXR" in r.stderr and not (tmp_path / "aov.png").exists()
    r = cli("preview", baked, "-o", tmp_path / "n.exr", "--aov", "normals")
    assert r.exit_code == 2 and "unknown AOV" in r.stderr


def test_frame_option(cli, baked, tmp_path):
    report = _run(cli, baked, tmp_path / "f.png", "--frame", "12")
    assert report["frame"] == 12.0
    r = cli("preview", baked, "-o", tmp_path / "nan.png", "--frame", "nan")
    assert r.exit_code == 2 and "finite" in r.stderr


def test_dome_and_rect_lights_from_the_stage(cli, baked, tmp_path):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    scene = tmp_path / "rig.usda"
    stage = Usd.Stage.CreateNew(str(scene))
    stage.GetRootLayer().subLayerPaths.append(str(baked))
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateIntensityAttr(0.4)
    dome.CreateTextureFileAttr(Sdf.AssetPath("studio.exr"))
    rect = UsdLux.RectLight.Define(stage, "/Softbox")
    rect.CreateIntensityAttr(20.0)
    rect.CreateWidthAttr(20.0)
    rect.CreateHeightAttr(20.0)
    UsdGeom.Xformable(rect).AddTranslateOp().Set(Gf.Vec3d(0, 160, 80))
    UsdLux.ShadowAPI.Apply(rect.GetPrim()).CreateShadowEnableAttr(False)
    stage.Save()
    report = _run(cli, scene, tmp_path / "rig.png")
    assert sorted(light["kind"] for light in report["lights"]) == ["dome", "rect"]
    assert "shadow_map" not in _names(report)  # a dome never casts shadows; the rect's are off
    assert any("studio.exr" in note and note.startswith("warning:") for note in report["notes"])
    r = cli("preview", scene, "-o", tmp_path / "rig2.png", "--resolution", "32x24")
    assert r.exit_code == 0 and "studio.exr" in r.stderr  # the warning is shown
    UsdLux.ShadowAPI(stage.GetPrimAtPath("/Softbox")).GetShadowEnableAttr().Set(True)
    stage.Save()
    shadowed = _run(cli, scene, tmp_path / "rig3.png")
    assert [n for n in _names(shadowed) if n == "shadow_map"] == ["shadow_map"]
