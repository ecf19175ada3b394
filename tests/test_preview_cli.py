"""`hairtool preview` end to end: pass planning from the scene, determinism, image ranges, hard scenes."""

from __future__ import annotations

import json
import math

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
    # the bake authors no displayOpacity: opaque hair (USD's fallback 1), alpha to coverage, and no pass
    # of the translucent path
    full = _run(cli, baked, tmp_path / "a.png")
    assert "shadow_map" in _names(full) and "supersample" in full["plan"]["effects"]
    assert not full["plan"]["translucent"] and "sorting" not in full["plan"]["effects"]
    assert full["plan"]["blending"] == "analytic" and "vertex_shading" not in _names(full)
    assert [p["name"] for p in full["passes"]] == [p["name"] for p in full["plan"]["passes"]]
    lean = _run(
        cli,
        baked,
        tmp_path / "b.png",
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
    # translucent hair (the user's opacity) turns on depth-ordered blending and absorption-weighted shadows
    soft = _run(cli, baked, tmp_path / "c.png", "--set", "hair_opacity=0.6")
    assert soft["plan"]["translucent"] and soft["plan"]["blending"] == "kbuffer"
    assert "vertex_shading" in _names(soft) and "sorting" in soft["plan"]["effects"]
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
    from tests.test_preview_scene import BAKE, without_hair

    nohair = without_hair(baked, tmp_path / "nohair.usdc")
    report = _run(cli, nohair, tmp_path / "h.png")
    assert report["hair"]["interpolated"] == [BAKE] and report["counts"]["strands"] == 1500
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


# ------------------------------------------------------------------------------------------
# issue 16: every mistake a clear error, every flag and setting does what it says


def _fails(r, code, *words, out=None):
    """The command exited ``code`` with one line on stderr naming every word, no traceback, and
    wrote nothing at ``out``."""
    assert r.exit_code == code, (r.exit_code, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and "internal error" not in r.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    if out is not None:
        assert not out.exists()


def test_set_values_are_checked_against_their_setting(cli, baked, tmp_path):
    out = tmp_path / "s.png"

    def run(*args):
        return cli("preview", baked, "-o", out, "--resolution", "32x24", *args)

    _fails(run("--set", "hair_color=red"), 2, "hair_color", "3 numbers", "'red'", out=out)
    _fails(run("--set", "hair_color=[1,0]"), 2, "hair_color", "3 numbers", out=out)
    _fails(run("--set", "hair_color"), 2, "--set 'hair_color'", "KEY=VALUE", out=out)  # was exit 3
    _fails(run("--set", "hair_colr=[1,0,0]"), 2, "hair_colr", "did you mean 'hair_color'", out=out)
    _fails(run("--set", "samples=9"), 2, "samples", "9", "[1, 8]", out=out)
    _fails(run("--set", "samples=2.5"), 2, "samples", "integer", out=out)
    _fails(run("--set", "hair_opacity=1.5"), 2, "hair_opacity", "[0, 1]", out=out)
    _fails(run("--set", "blending=magic"), 2, "blending", "kbuffer", out=out)
    _fails(run("--set", "shadow_taps=true"), 2, "shadow_taps", "integer", out=out)
    _fails(run("--set", "widths.root=0.2"), 2, "widths.root", "when baking", out=out)
    ok = run("--set", "hair_color=[0.5, 0.2, 0.1]", "--set", "blending=kbuffer", "--json")
    assert ok.exit_code == 0, ok.stderr
    assert out.exists()


def test_every_flag_has_the_limits_of_its_setting(cli, baked, tmp_path):
    out = tmp_path / "f.png"
    r = cli("preview", baked, "-o", out, "--resolution", "100000x100000")  # was a MemoryError traceback
    _fails(r, 2, "--resolution 100000x100000", "16384", out=out)
    _fails(cli("preview", baked, "-o", out, "--resolution", "0x10"), 2, "--resolution 0x10", out=out)
    _fails(
        cli("preview", baked, "-o", out, "--resolution", "wide"), 2, "--resolution", "WIDTHxHEIGHT", out=out
    )
    _fails(cli("preview", baked, "-o", out, "--samples", "0"), 2, "--samples 0", "[1, 8]", out=out)
    _fails(cli("preview", baked, "-o", out, "--turntable", "-2"), 2, "--turntable -2", out=out)
    _fails(cli("preview", baked, "-o", out, "--aov", "normals"), 2, "--aov normals", "unknown AOV", out=out)
    r = cli("preview", baked, "-o", out, "--samples", "2", "--set", "samples=3")
    _fails(r, 2, "--samples 2", "samples=3", "give one", out=out)
    # the recipe's values pass the same checks: a recorded [preview] out of range is the bake's error (exit 3)
    broken = _with_recipe(baked, tmp_path / "broken.usdc", {"samples": 99})
    _fails(cli("preview", broken, "-o", out), 3, "hairtool:bake:recipe", "[preview].samples", "99", out=out)


def _with_recipe(src, dst, preview: dict):
    """A copy of the bake output ``src`` (same folder as ``dst`` is not needed: the copy is flattened)
    whose recorded recipe's [preview] section is ``preview``."""
    from pxr import Usd

    from hairtool.usd import schemas

    stage = Usd.Stage.Open(str(src))
    flat = stage.Flatten()
    flat.Export(str(dst))
    stage = Usd.Stage.Open(str(dst))
    bake = next(p for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API))
    attr = bake.GetAttribute("hairtool:bake:recipe")
    recipe = json.loads(attr.Get())
    recipe["preview"] = preview
    attr.Set(json.dumps(recipe))
    stage.Save()
    return dst


def test_the_bakes_recorded_preview_settings_are_used(cli, tmp_path):
    from tests.test_preview_scene import without_hair

    baked = tmp_path / "small.usdc"
    args = ["--children", "300", "--set", "preview.resolution=[80,60]", "--set", "preview.samples=1"]
    r = cli("bake", SAMPLE, "-o", baked, *args)
    assert r.exit_code == 0, r.stderr
    nohair = without_hair(baked, tmp_path / "nohair.usdc")  # interpolated in memory: the same recipe
    for scene in (baked, nohair):
        report = json.loads(cli("preview", scene, "-o", tmp_path / "r.png", "--json").stdout)
        assert report["resolution"] == [80, 60] and report["samples"] == 1  # was 960x540, 2 x 2
        assert report["settings"]["from"] == {
            "resolution": "recipe of /Groom/hairtool/bake",
            "samples": "recipe of /Groom/hairtool/bake",
        }
        # flags over the recipe, setting by setting
        over = _run(cli, scene, tmp_path / "o.png")  # --resolution 96x72
        assert over["resolution"] == [96, 72] and over["samples"] == 1
        assert over["settings"]["from"]["resolution"] == "--resolution 96x72"
        assert _run(cli, scene, tmp_path / "p.png", "--set", "samples=3")["samples"] == 3
    # curves no bake made take the defaults
    plain = json.loads(cli("preview", SAMPLE, "-o", tmp_path / "g.png", "--json", "--samples", "1").stdout)
    assert plain["resolution"] == [960, 540] and plain["settings"]["from"] == {"samples": "--samples 1"}


def test_a_frame_outside_the_time_samples_is_a_usage_error(cli, tmp_path):
    from pxr import Usd, UsdGeom

    path = tmp_path / "anim.usda"
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/c")
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr([2])
    curves.CreateWidthsAttr([0.05, 0.05])
    points = curves.CreatePointsAttr()
    points.Set([(0, 0, 0), (0, 1, 0)], 1.0)
    points.Set([(1, 0, 0), (1, 1, 0)], 24.0)
    stage.Save()
    out = tmp_path / "f.png"
    r = cli("preview", path, "-o", out, "--resolution", "32x24", "--frame", "99")
    _fails(r, 2, "--frame 99", "1 to 24", out=out)  # was a note in --json only
    _fails(cli("preview", path, "-o", out, "--frame", "0.5"), 2, "--frame 0.5", "1 to 24", out=out)
    assert _run(cli, path, out, "--frame", "24")["frame"] == 24.0
    static = tmp_path / "static.usda"  # no time samples: any frame is the same picture
    stage = Usd.Stage.CreateNew(str(static))
    stage.DefinePrim("/c").GetReferences().AddReference(str(path), "/c")
    UsdGeom.BasisCurves(stage.GetPrimAtPath("/c")).GetPointsAttr().Clear()
    UsdGeom.BasisCurves(stage.GetPrimAtPath("/c")).GetPointsAttr().Set([(0, 0, 0), (0, 1, 0)])
    stage.Save()
    assert _run(cli, static, out, "--frame", "99")["frame"] == 99.0


def _rotated(src, dst, degrees):
    """A stage at ``dst`` that sublayers ``src`` and turns its /Groom by ``degrees`` about +Y."""
    from pxr import Sdf, Usd, UsdGeom

    layer = Sdf.Layer.CreateNew(str(dst))
    layer.subLayerPaths.append(str(src))
    layer.Save()
    stage = Usd.Stage.Open(layer)
    UsdGeom.Xformable(stage.GetPrimAtPath("/Groom")).AddRotateYOp().Set(float(degrees))
    stage.Save()
    return dst


def test_the_automatic_camera_looks_at_the_side_the_groom_faces(cli, tmp_path):
    # the sample's head faces +Z: the camera stands on +Z looking down -Z
    report = _run(cli, SAMPLE, tmp_path / "s.png")
    assert report["facing"]["direction"] == [0.0, 0.0, 1.0] and report["facing"]["snapped"]
    assert np.allclose(report["camera"]["forward"], [0, 0, -1])
    # a copy turned 90 degrees about the up axis faces +X; 120 degrees: (sin 120, 0, cos 120), within 5
    # degrees (the estimate from the hair, unsnapped there)
    turned = _run(cli, _rotated(SAMPLE, tmp_path / "r90.usda", 90), tmp_path / "r90.png")
    assert np.allclose(turned["facing"]["direction"], [1, 0, 0], atol=1e-9)
    assert np.allclose(turned["camera"]["forward"], [-1, 0, 0], atol=1e-9)
    turned = _run(cli, _rotated(SAMPLE, tmp_path / "r120.usda", 120), tmp_path / "r120.png")
    want = [math.sin(math.radians(120)), 0.0, math.cos(math.radians(120))]
    assert np.dot(turned["facing"]["direction"], want) > math.cos(math.radians(5))
    assert not turned["facing"]["snapped"]


def test_view_and_turntable(cli, baked, tmp_path):
    from hairtool.image import read_image

    images, forwards = {}, {}
    for view in ("front", "back", "left", "right", "top", "three-quarter"):
        report = _run(cli, baked, tmp_path / f"{view}.png", "--view", view)
        assert report["view"] == view
        images[view] = read_image(tmp_path / f"{view}.png")
        forwards[view] = np.array(report["camera"]["forward"])
    names = list(images)
    for i, a in enumerate(names):  # every view is a different picture
        for b in names[i + 1 :]:
            assert not np.array_equal(images[a], images[b]), (a, b)
    # relative to the facing direction (+Z) and the up axis (+Y): the groom's left is +X
    for view, want in {"front": (0, 0, -1), "back": (0, 0, 1), "left": (-1, 0, 0), "right": (1, 0, 0),
                       "top": (0, -1, 0)}.items():  # fmt: skip
        assert np.allclose(forwards[view], want, atol=1e-9), view
    assert (
        forwards["three-quarter"][1] < 0 and forwards["three-quarter"][0] < 0 < -forwards["three-quarter"][2]
    )
    # a turntable of 4: IMAGE_0000.png .. IMAGE_0003.png, the front, the left, the back, the right
    report = _run(cli, baked, tmp_path / "spin.png", "--turntable", "4")
    files = [tmp_path / f"spin_{k:04d}.png" for k in range(4)]
    assert report["output"] == [str(f) for f in files] and not (tmp_path / "spin.png").exists()
    assert [f["azimuth"] for f in report["turntable"]] == [0.0, 90.0, 180.0, 270.0]
    frames = [read_image(f) for f in files]
    assert all(not np.array_equal(frames[i], frames[j]) for i in range(4) for j in range(i + 1, 4))
    for frame, view in zip(report["turntable"], ("front", "left", "back", "right")):
        assert np.allclose(frame["camera"]["forward"], forwards[view], atol=1e-9)
    # a view moves the automatic camera: with --camera it is a usage error
    r = cli("preview", baked, "-o", tmp_path / "c.png", "--camera", "/Cam", "--view", "left")
    _fails(r, 2, "--camera", "--view", out=tmp_path / "c.png")


def test_thin_hair_gets_a_note_naming_the_recipe_width(cli, baked, tmp_path):
    from hairtool import api

    r = cli("preview", baked, "-o", tmp_path / "a.png", "--resolution", "96x72")
    assert r.exit_code == 0 and "note:" not in r.stderr  # the sample at the default width shows
    thin = tmp_path / "thin.usdc"
    api.bake(SAMPLE, thin, overrides={"children.count": 1500, "widths.root": 0.002})
    r = cli("preview", thin, "-o", tmp_path / "t.png", "--resolution", "96x72")
    assert r.exit_code == 0 and "Traceback" not in r.stderr
    notes = [line for line in r.stderr.splitlines() if "note:" in line]
    assert len(notes) == 1 and "widths.root" in notes[0] and "children.count" in notes[0], r.stderr
    assert "0.002 mm" in notes[0] and (tmp_path / "t.png").exists()
    report = _run(cli, thin, tmp_path / "t.exr")
    assert any(n.startswith("note:") for n in report["notes"])


def test_the_api_returns_the_pixels_the_cli_writes(cli, baked, tmp_path):
    from hairtool import api
    from hairtool.image import read_image

    _run(cli, baked, tmp_path / "cli.exr", "--aov", "depth", "--set", "hair_opacity=0.6")
    image, report = api.preview(baked, resolution=(96, 72), aovs=["depth"], settings={"hair_opacity": 0.6})
    assert image.dtype == np.float32 and image.shape == (72, 96, 5)
    assert report["channels"] == ["R", "G", "B", "A", "Z"] and report["output"] == []
    assert np.array_equal(image, read_image(tmp_path / "cli.exr"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cli.exr"]  # no output: no file
    # with an output it writes the same file as the CLI
    api.preview(
        baked, tmp_path / "api.exr", resolution=(96, 72), aovs=["depth"], settings={"hair_opacity": 0.6}
    )
    assert np.array_equal(read_image(tmp_path / "api.exr"), read_image(tmp_path / "cli.exr"))
    spin, report = api.preview(baked, resolution=(32, 24), turntable=3)
    assert spin.shape == (3, 24, 32, 4) and not np.array_equal(spin[0], spin[1])
    with pytest.raises(Exception, match="samples"):
        api.preview(baked, samples=2, settings={"samples": 3})
