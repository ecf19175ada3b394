"""Preview scene features: hair interpolated from a bake on the fly, dome and rect lights, EXR depth and
shadow AOVs, time samples.

Tolerances: shading twins agree to 1e-5 relative (float32 framebuffer, float64 kernels); images of the same
scene compare exactly (same bytes or equal pixels) where the claim is "the same picture".
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from hairtool.errors import InputError
from hairtool.kernels import shade as shade_kernels
from hairtool.kernels.scratch import thread_rows
from hairtool.preview import render as R
from hairtool.preview.plan import plan_render
from hairtool.preview.scene import Light, Mesh, PreviewSettings
from tests.conftest import REPO, SAMPLE
from tests.test_preview import QUIET, make_hair, quad, scene_of, unit

EXACT = replace(QUIET, samples=1)
#: Where ``hairtool bake`` puts the bake and the final hair (recipe ``output.prim``: <default prim>/hairtool).
BAKE = "/Groom/hairtool/bake"
HAIR = "/Groom/hairtool/hair"


# ------------------------------------------------------------------------------------------
# fixtures: a sample bake, the same bake without its final hair


def without_hair(src, dst):
    """A copy of the bake output ``src`` at ``dst`` (same folder: its sublayer path stays valid) with the
    final hair prims removed: the bake's ``hairtool:bake:hair`` targets and their LOD heuristic (usd-core)."""
    from pxr import Sdf, Usd

    import hairtool.usd  # noqa: F401  (schemas before the registry is built)
    from hairtool.usd import schemas

    layer = Sdf.Layer.CreateNew(str(dst))
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(src)))
    stage = Usd.Stage.Open(layer)
    for bake in [p for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API)]:
        rel = bake.GetRelationship("hairtool:bake:hair")
        for target in rel.GetTargets() if rel else []:
            for path in (target, target.GetParentPath().AppendChild("hairLodDistance")):
                if stage.GetPrimAtPath(path):
                    stage.RemovePrim(path)
        if rel:
            rel.ClearTargets(True)
    layer.Save()
    return dst


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    from hairtool import api

    folder = tmp_path_factory.mktemp("bakes")
    baked = folder / "baked.usdc"
    api.bake(SAMPLE, baked, overrides={"children.count": 1500})
    return baked, without_hair(baked, folder / "nohair.usdc")


SMALL = PreviewSettings(resolution=(96, 72), shadow_resolution=256)


# ------------------------------------------------------------------------------------------
# guides + bake data interpolated on the fly


def test_a_bake_without_final_hair_renders_as_the_bake_with_it(bakes, tmp_path):
    from hairtool.image import read_image

    baked, nohair = bakes
    with_hair = R.preview(baked, tmp_path / "a.exr", settings=SMALL)
    on_the_fly = R.preview(nohair, tmp_path / "b.exr", settings=SMALL)
    assert with_hair["hair"]["prims"] == [f"{HAIR}/lod0"] and with_hair["hair"]["interpolated"] == []
    assert on_the_fly["hair"]["interpolated"] == [BAKE]
    assert on_the_fly["counts"]["strands"] == with_hair["counts"]["strands"] == 1500
    assert "interpolate" in on_the_fly["timings"]
    assert on_the_fly["camera"] == with_hair["camera"]  # framed on the interpolated hair, as on the final
    assert np.array_equal(read_image(tmp_path / "a.exr"), read_image(tmp_path / "b.exr"))


def test_which_hair_is_rendered(bakes, tmp_path):
    from hairtool.usd.scene_io import read_scene

    baked, nohair = bakes
    _, curves, info = read_scene(baked)  # final hair wins
    assert info["hair_prims"] == (f"{HAIR}/lod0",) and not info["baked"]
    _, curves, info = read_scene(nohair)  # else the bake, interpolated by the render
    assert curves == [] and [b.path for b in info["baked"]] == [BAKE]
    assert info["baked"][0].guide_points is None and info["baked"][0].rest_guides.num_curves == 300
    # --hair picks: the guides as they are (of purpose guide in a bake output: named, so rendered)
    _, curves, info = read_scene(nohair, hair="/Groom/guides")
    assert not info["baked"] and sum(c.num_curves for c in curves) == 300
    _, curves, info = read_scene(nohair, hair="/Groom")  # a parent: the same rule below it
    assert [b.path for b in info["baked"]] == [BAKE]
    _, curves, info = read_scene(baked, hair=BAKE)  # the bake even where final hair exists
    assert [b.path for b in info["baked"]] == [BAKE] and curves == []


def test_a_bake_whose_guides_are_missing_is_an_input_error(bakes, tmp_path):
    from pxr import Usd

    from hairtool.usd.scene_io import read_scene

    broken = tmp_path / "broken.usda"
    Usd.Stage.Open(str(bakes[1])).Export(str(broken))  # flattened: the guides are in this layer
    stage = Usd.Stage.Open(str(broken))
    stage.RemovePrim("/Groom/guides/left")
    stage.Save()
    with pytest.raises(InputError, match=r"broken\.usda:/Groom/guides/left.*hairtool:bake:guides"):
        read_scene(broken)


# ------------------------------------------------------------------------------------------
# dome and rect lights: shading twins


def np_shade_hair_point(p, t, v, base, lights, settings):
    """Kajiya-Kay + two highlights of one hair point under distant, sphere, rect and dome lights."""
    gain = 2.0**settings.exposure
    rgb = settings.ambient * base
    for light in lights:
        e = np.asarray(light.color) * light.intensity * gain
        if light.kind == "dome":
            rgb = rgb + e * settings.diffuse * base
            continue
        if light.kind == "distant":
            lv = -unit(light.direction)
        else:
            dx = np.asarray(light.position) - p
            d = np.linalg.norm(dx)
            lv = dx / d
            if light.kind == "rect":
                cos_e = -(dx @ unit(light.direction)) / d
                e = e * light.area * max(cos_e, 0.0) / d**2
            else:
                e = e * (math.pi * light.radius**2 / d**2 if light.radius > 0 else 1 / d**2)
        d_, s1, s2 = R.shading_terms(
            t,
            lv,
            v,
            primary_shift=settings.primary_shift,
            secondary_shift=settings.secondary_shift,
            p1=settings.primary_exponent,
            p2=settings.secondary_exponent,
        )[0]
        rgb = rgb + e * (
            settings.diffuse * d_ * base
            + settings.primary_strength * s1 * np.asarray(settings.primary_color)
            + settings.secondary_strength * s2 * np.asarray(settings.secondary_tint) * base
        )
    return rgb


LIGHTS = (
    Light(
        kind="rect",
        position=(1.0, 3.0, 2.0),
        direction=tuple(unit((-0.2, -1.0, -0.3))),
        width=2.0,
        height=0.5,
        intensity=4.0,
        color=(1.0, 0.8, 0.6),
    ),
    Light(kind="dome", intensity=0.3, color=(0.2, 0.5, 1.0)),
    Light(kind="distant", direction=tuple(unit((0.3, -1.0, 0.2))), intensity=0.7),
    Light(
        kind="rect",
        position=(0.0, -4.0, 0.0),
        direction=(0.0, 1.0, 0.0),
        width=1.0,
        height=3.0,
        normalize=True,
        intensity=2.0,
    ),
)


def test_hair_shading_of_rect_and_dome_lights_matches_the_twin():
    rng = np.random.default_rng(5)
    strands, vertices = 40, 3
    points = rng.uniform(-1.5, 1.5, (strands * vertices, 3)).astype(np.float32)
    tangents = unit(rng.normal(size=(strands * vertices, 3))).astype(np.float32)
    offsets = np.arange(0, strands * vertices + 1, vertices, dtype=np.int64)
    colors = rng.uniform(0.1, 0.9, (strands, 3)).astype(np.float32)
    settings = replace(QUIET, exposure=0.5)
    pack = R.pack_lights(LIGHTS, {}, settings.exposure)
    eye = np.array([0.5, 1.0, 8.0])
    out = np.empty((len(points), 3), np.float32)
    shade_kernels.vertex_colors_kernel(
        points,
        tangents,
        offsets,
        colors,
        False,
        np.ones((len(points), 1), np.float32),
        np.zeros(0, np.float32),
        eye,
        True,
        pack,
        R.pack_material(settings),
        np.ones((thread_rows(), len(LIGHTS))),
        out,
    )
    for i in range(len(points)):
        p = points[i].astype(np.float64)
        want = np_shade_hair_point(p, tangents[i], unit(eye - p), colors[i // vertices], LIGHTS, settings)
        np.testing.assert_allclose(out[i], want, rtol=1e-5, atol=1e-7)
    # a point behind the rect's plane gets nothing from it; the dome adds diffuse x base only
    behind = np_shade_hair_point(
        np.array([1.0, 4.0, 2.0]), unit([1, 0, 0]), unit([0, 0, 1]), np.ones(3), LIGHTS[:1], settings
    )
    assert np.allclose(behind, settings.ambient)


def _plane_pixels(resolution=(24, 20), half=(12.0, 10.0)):
    """(H, W, 3) world points of the pixel centres on the plane z = 0 under ortho_camera(12, 10)."""
    w, h = resolution
    x = -half[0] + (np.arange(w) + 0.5) * 2 * half[0] / w
    y = half[1] - (np.arange(h) + 0.5) * 2 * half[1] / h
    gx, gy = np.meshgrid(x, y)
    return np.stack([gx, gy, np.zeros_like(gx)], axis=-1)


def test_rect_light_lights_a_plane_from_its_centre_with_cosine_falloff():
    base = np.array([0.5, 0.4, 0.3])
    rect = Light(
        kind="rect",
        position=(3.0, -2.0, 4.0),
        direction=tuple(unit((-1.0, 0.0, -0.5))),
        width=2.0,
        height=1.5,
        intensity=5.0,
        shadow=False,
    )
    scene = scene_of(mesh=quad(color=base), lights=[rect])
    fb = R.render(scene, EXACT)
    pts = _plane_pixels()
    dx = np.asarray(rect.position) - pts
    d = np.linalg.norm(dx, axis=-1)
    cos_e = -(dx @ np.asarray(rect.direction)) / d
    lambert = np.maximum(dx[..., 2] / d, 0.0)
    want = (EXACT.ambient + rect.intensity * rect.area * np.maximum(cos_e, 0) / d**2 * lambert)[
        ..., None
    ] * base
    on_quad = (np.abs(pts[..., 0]) < 10) & (np.abs(pts[..., 1]) < 10)
    np.testing.assert_allclose(fb.rgba[on_quad][:, :3], want[on_quad], rtol=1e-5)
    behind = on_quad & (cos_e < 0)  # the plane behind the light gets only the ambient term
    assert behind.sum() > 20 and (on_quad & (cos_e > 0.1)).sum() > 20
    assert np.allclose(fb.rgba[behind][:, :3], EXACT.ambient * base, rtol=1e-6)
    assert fb.plan.shadow_lights == () and not fb.plan.has("shadow_map")


def test_dome_light_brightens_unlit_regions_by_its_uniform_term():
    hair_color, mesh_color = (0.3, 0.2, 0.1), (0.5, 0.4, 0.3)
    hair = make_hair([np.array([[-8.0, 2.0, 1.0], [8.0, 2.0, 1.0]])], widths=2.0, colors=[hair_color])
    # a light from below: the plane, facing the camera, is unlit by it; the hair is shadowed by the plane
    under = Light(kind="distant", direction=(0.0, 0.0, 1.0), shadow=True)
    dome = Light(kind="dome", intensity=0.5, color=(0.2, 0.4, 0.6), shadow=True)  # shadow is ignored
    dark = R.render(scene_of(hair=hair, mesh=quad(color=mesh_color), lights=[under]), EXACT)
    lit = R.render(scene_of(hair=hair, mesh=quad(color=mesh_color), lights=[under, dome]), EXACT)
    assert lit.plan.shadow_lights == dark.plan.shadow_lights == (0,)  # the dome never gets a shadow map
    assert [n for n in lit.plan.names if n.startswith("shadow_map")] == ["shadow_map:0"]
    e = np.asarray(dome.color) * dome.intensity
    gain = lit.rgba[..., :3] - dark.rgba[..., :3]
    mesh_px, hair_px = (slice(14, 18), slice(8, 20)), (slice(7, 9), slice(6, 18))  # plane only; hair only
    assert np.allclose(dark.rgba[mesh_px][..., :3], EXACT.ambient * np.asarray(mesh_color), rtol=1e-6)
    np.testing.assert_allclose(gain[mesh_px], np.broadcast_to(e * mesh_color, gain[mesh_px].shape), rtol=1e-5)
    assert np.allclose(lit.rgba[hair_px][..., 3], 1.0)
    want = EXACT.diffuse * e * np.asarray(hair_color)
    np.testing.assert_allclose(gain[hair_px], np.broadcast_to(want, gain[hair_px].shape), rtol=1e-4)
    # only a dome: no shadow pass at all
    only = plan_render(scene_of(hair=hair, mesh=quad(), lights=[dome]), EXACT)
    assert not only.has("shadow_map") and not only.has("shadow_vertices") and only.shadow_lights == ()


def _occluder_scene(rect):
    """A receiver plane (z = 0) and a 6 x 6 occluder at z = 3 lit by ``rect`` from the side."""
    receiver, occluder = quad(z=0.0, half=10.0), quad(z=3.0, half=3.0)
    mesh = Mesh(
        corners=np.concatenate([receiver.corners, occluder.corners]),
        normals=np.concatenate([receiver.normals, occluder.normals]),
        colors=np.concatenate([receiver.colors, occluder.colors]),
    )
    return scene_of(mesh=mesh, lights=[rect], resolution=(48, 40))


def test_rect_light_shadows_soften_with_its_size():
    direction = tuple(unit((-1.0, 0.0, -1.0)))
    small = Light(kind="rect", position=(16.0, 0.0, 16.0), direction=direction, width=0.01, height=0.01)
    large = replace(small, width=4.0, height=4.0)
    settings = replace(EXACT, shadow_resolution=512, aovs=("shadow",))
    out = {}
    for name, light in (("small", small), ("large", large)):
        fb = R.render(_occluder_scene(light), settings)
        assert fb.plan.has("shadow_map:0") and fb.plan.has("aov_shadow")
        receiver = np.abs(fb.depth - 10.0) < 1e-3  # the plane, where the occluder does not hide it
        out[name] = np.where(receiver, fb.aovs["shadow"], np.nan)
    # the occluder's shadow falls on the plane at x in [-7.4, 0], |y| < 3.7; the occluder hides x > -3
    pts = _plane_pixels((48, 40))
    soft = {k: int(((v > 0.1) & (v < 0.8)).sum()) for k, v in out.items()}
    assert soft["large"] > 3 * soft["small"], soft
    centre = (np.abs(pts[..., 0] + 5.25) < 0.6) & (np.abs(pts[..., 1]) < 0.6)
    assert out["small"][centre].max() < 0.05
    lit = (pts[..., 0] > 5.0) & (pts[..., 0] < 9.5) & (pts[..., 1] < -7.0) & (pts[..., 0] != pts[..., 1])
    assert np.allclose(out["small"][lit], 1.0) and np.allclose(out["large"][lit], 1.0)
    light_view = R.make_view(R.light_camera(large, *_occluder_scene(large).bounds()), 256, 256)
    assert (
        R.pcf_radius(large, light_view, settings, *_occluder_scene(large).bounds()) > settings.shadow_radius
    )
    assert R.pcf_radius(small, light_view, settings, *_occluder_scene(small).bounds()) == pytest.approx(
        settings.shadow_radius, abs=0.05
    )
    no_shadow = plan_render(_occluder_scene(replace(large, shadow=False)), settings)
    assert not no_shadow.has("shadow_map") and no_shadow.has("aov_shadow")


def test_read_dome_and_rect_lights_from_usd(tmp_path):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    from hairtool.usd.scene_io import read_lights

    path = tmp_path / "lights.usda"
    stage = Usd.Stage.CreateNew(str(path))
    dome = UsdLux.DomeLight.Define(stage, "/Sky")
    dome.CreateIntensityAttr(0.5)
    dome.CreateExposureAttr(1.0)
    dome.CreateColorAttr(Gf.Vec3f(0.2, 0.4, 0.8))
    dome.CreateTextureFileAttr(Sdf.AssetPath("sky.exr"))
    rect = UsdLux.RectLight.Define(stage, "/Rig/Panel")
    rect.CreateWidthAttr(2.0)
    rect.CreateHeightAttr(0.5)
    rect.CreateIntensityAttr(3.0)
    UsdLux.ShadowAPI.Apply(rect.GetPrim()).CreateShadowEnableAttr(False)
    xf = UsdGeom.Xformable(rect)
    xf.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    xf.AddRotateXOp().Set(-90.0)  # -Z turns to -Y: the panel shines down
    xf.AddScaleOp().Set(Gf.Vec3f(2, 3, 1))
    stage.Save()
    lights, notes = read_lights(Usd.Stage.Open(str(path)), file=str(path))
    by_kind = {light.kind: light for light in lights}
    assert set(by_kind) == {"dome", "rect"}
    sky, panel = by_kind["dome"], by_kind["rect"]
    assert sky.intensity == pytest.approx(1.0) and not sky.casts_shadows
    assert np.allclose(sky.color, (0.2, 0.4, 0.8))
    assert np.allclose(panel.position, (1, 2, 3)) and np.allclose(panel.direction, (0, -1, 0), atol=1e-9)
    assert (
        panel.width == pytest.approx(4.0) and panel.height == pytest.approx(1.5) and not panel.casts_shadows
    )
    assert any(n.startswith("warning: /Sky.inputs:texture:file (sky.exr) is ignored") for n in notes)
    # a negative size is an input error naming the attribute
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Rig/Panel").GetAttribute("inputs:width").Set(-1.0)
    stage.Save()
    with pytest.raises(InputError, match=r"lights\.usda:/Rig/Panel\.inputs:width: -1\.0 must be"):
        read_lights(Usd.Stage.Open(str(path)), file=str(path))


# ------------------------------------------------------------------------------------------
# AOVs


def _aov_scene():
    hair = make_hair([np.array([[0.0, -6.0, 4.0], [0.0, 6.0, 4.0]])], widths=3.0, colors=[(0.3, 0.2, 0.1)])
    light = Light(kind="distant", direction=tuple(unit((0.5, 0.0, -1.0))), shadow=True)
    return scene_of(hair=hair, mesh=quad(), lights=[light])


def test_depth_and_shadow_aovs():
    fb = R.render(_aov_scene(), replace(EXACT, aovs=("depth", "shadow")))
    z, vis = fb.aovs["depth"], fb.aovs["shadow"]
    assert z.shape == vis.shape == (20, 24) and z.dtype == vis.dtype == np.float32
    assert np.array_equal(z, fb.depth)
    pts = _plane_pixels()
    on_quad = (np.abs(pts[..., 0]) < 10) & (np.abs(pts[..., 1]) < 10)
    strand = (np.abs(pts[..., 0]) < 1.0) & (np.abs(pts[..., 1]) < 5.0)  # fully covered by the strand
    hair_edge = (np.abs(pts[..., 0]) < 2.0) & (np.abs(pts[..., 1]) < 6.5)
    empty = (np.abs(pts[..., 0]) > 10) | (np.abs(pts[..., 1]) > 10)
    assert np.all(np.isinf(z[empty])) and np.all(vis[empty] == 1.0)  # empty: +inf depth, visibility 1
    assert np.allclose(z[strand], 6.0) and np.allclose(z[on_quad & ~hair_edge], 10.0)  # ortho from z = 10
    # the strand at z = 4 shadows the plane at x in [0.3, 3.7]; it hides x < 1.5 itself
    shadowed = (np.abs(pts[..., 0] - 2.5) < 0.1) & (np.abs(pts[..., 1]) < 5.0)
    assert vis[shadowed].max() < 0.05
    # the strand's half toward the light is lit; its far half (x > 0) lies behind the ribbon the light
    # sees (both ribbons are flat, each facing its own camera): docs/preview.md notes this for wide hair
    assert vis[strand & (pts[..., 0] < 0)].min() > 0.9
    assert np.allclose(vis[on_quad & (pts[..., 0] > 5)], 1.0)


def test_aov_passes_run_only_when_asked():
    scene = _aov_scene()
    names = {
        aovs: plan_render(scene, replace(EXACT, aovs=aovs)).names for aovs in [(), ("depth",), ("shadow",)]
    }
    assert not any(n.startswith("aov") for n in names[()])
    assert "aov_depth" in names[("depth",)] and "aov_shadow" not in names[("depth",)]
    assert "aov_shadow" in names[("shadow",)] and "aov_depth" not in names[("shadow",)]
    fb = R.render(scene, replace(EXACT, aovs=("shadow", "depth")))
    assert [name for name, _ in fb.timings] == fb.plan.names and list(fb.plan.aovs) == ["shadow", "depth"]
    assert set(fb.aovs) == {"shadow", "depth"}
    # no shadow-casting light: the shadow channel is all ones and no shadow map is made for it
    unlit = R.render(
        replace(scene, lights=(replace(scene.lights[0], shadow=False),)), replace(EXACT, aovs=("shadow",))
    )
    assert not unlit.plan.has("shadow_map") and np.all(unlit.aovs["shadow"] == 1.0)
    with pytest.raises(Exception, match="aovs"):
        replace(EXACT, aovs=("normals",)).validated()


# ------------------------------------------------------------------------------------------
# time samples


@pytest.fixture(scope="module")
def animated(tmp_path_factory, bakes):
    """(animated groom, the bake's final hair interpolated on it, a shot: bake + animated guides, no hair)."""
    from pxr import Sdf, UsdGeom

    from hairtool import api

    folder = tmp_path_factory.mktemp("anim")
    script = REPO / "sample_assets" / "make_sample_groom.py"
    anim = folder / "anim.usda"
    args = ["-o", str(folder / "static.usda"), "--animated", str(anim), "--frames", "12"]
    subprocess.run([sys.executable, str(script), *args], check=True, capture_output=True)
    baked, nohair = bakes
    final = folder / "final.usdc"
    api.interpolate(baked, final, posed=anim)
    shot = Sdf.Layer.CreateNew(str(folder / "shot.usda"))
    shot.subLayerPaths.append(str(anim))  # the animated guides (and head) over the bake
    shot.subLayerPaths.append(str(nohair))
    shot.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, "Y")
    shot.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 0.01)
    shot.Save()
    return anim, final, folder / "shot.usda"


def test_frames_of_an_animated_stage(animated, tmp_path):
    _, final, shot = animated
    settings = replace(SMALL, resolution=(64, 48))
    for scene in (final, shot):
        a = R.preview(scene, tmp_path / "f1.png", settings=settings, frame=1.0)
        b = R.preview(scene, tmp_path / "f4.png", settings=settings, frame=4.0)
        R.preview(scene, tmp_path / "f4b.png", settings=settings, frame=4.0)
        assert a["frame"] == 1.0 and b["frame"] == 4.0
        assert (tmp_path / "f1.png").read_bytes() != (tmp_path / "f4.png").read_bytes()
        assert (tmp_path / "f4.png").read_bytes() == (tmp_path / "f4b.png").read_bytes()
    assert b["hair"]["interpolated"] == [BAKE]


def test_hair_interpolated_at_a_frame_is_what_hairtool_interpolate_writes(animated):
    from hairtool.usd.scene_io import read_scene

    _, final, shot = animated
    _, curves, _ = read_scene(final, time=4.0)
    _, _, info = read_scene(shot, time=4.0)
    assert info["baked"][0].guide_points is not None
    mine = R.interpolated_curves(info["baked"][0])
    np.testing.assert_allclose(mine.points, curves[0].points, atol=1e-4)
    assert np.array_equal(mine.counts, curves[0].counts)
    # the rest pose (the default / earliest time) is frame 1
    rest = R.interpolated_curves(read_scene(shot)[2]["baked"][0])
    np.testing.assert_allclose(rest.points, read_scene(final, time=1.0)[1][0].points, atol=1e-4)


def test_camera_and_lights_follow_the_frame(tmp_path):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    from hairtool.usd.scene_io import read_scene

    path = tmp_path / "moving.usda"
    stage = Usd.Stage.CreateNew(str(path))
    curves = UsdGeom.BasisCurves.Define(stage, "/c")
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr([2])
    points = curves.CreatePointsAttr()
    points.Set([(0, 0, 0), (0, 1, 0)], 1.0)
    points.Set([(1, 0, 0), (1, 1, 0)], 10.0)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    op = cam.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0.5, 5), 1.0)
    op.Set(Gf.Vec3d(2, 0.5, 5), 10.0)
    light = UsdLux.DistantLight.Define(stage, "/Key")
    light.CreateIntensityAttr().Set(1.0, 1.0)
    light.GetIntensityAttr().Set(3.0, 10.0)
    stage.Save()
    first, c1, _ = read_scene(path)  # default: the earliest sample
    last, c10, _ = read_scene(path, time=10.0)
    assert np.allclose(first.camera.position, (0, 0.5, 5)) and np.allclose(last.camera.position, (2, 0.5, 5))
    assert first.lights[0].intensity == 1.0 and last.lights[0].intensity == 3.0
    assert c1[0].points[0, 0] == 0.0 and c10[0].points[0, 0] == 1.0 and last.time == 10.0


def test_grazing_light_does_not_shadow_a_plane_by_itself():
    """Normal-offset lookups: a lit plane stays fully lit from 0 to 85 degrees incidence (without the
    offset the PCF disk read 0.57 visible on average at 85 degrees)."""
    for deg in (0, 45, 60, 75, 85):
        a = math.radians(deg)
        shaded = []
        for shadow in (True, False):
            light = Light(
                kind="distant", direction=tuple(unit((math.sin(a), 0.0, -math.cos(a)))), shadow=shadow
            )
            scene = scene_of(hair=None, mesh=quad(), lights=[light])
            fb = R.render(scene, replace(EXACT, shadow_resolution=256, ambient=0.0))
            shaded.append(fb.rgba[..., 0][np.isfinite(fb.depth)])
        assert shaded[1].min() > 0.0
        np.testing.assert_allclose(shaded[0], shaded[1], rtol=1e-6), deg
        # the shadow AOV is the visibility the shading used: lit too
        light = Light(kind="distant", direction=tuple(unit((math.sin(a), 0.0, -math.cos(a)))), shadow=True)
        fb = R.render(
            scene_of(hair=None, mesh=quad(), lights=[light]),
            replace(EXACT, shadow_resolution=256, aovs=("shadow",)),
        )
        assert np.all(fb.aovs["shadow"] == 1.0), deg


# ------------------------------------------------------------------------------------------
# USD fallbacks (docs/preview.md, "USD fallbacks") and purposes


def _strands_stage(path, *, opacity=None, purposes=None, widths=True):
    """A stage of linear strands (one BasisCurves prim per purpose, under /Groom), nothing else authored:
    no displayOpacity unless ``opacity`` (constant), no widths unless ``widths``."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    import hairtool.usd  # noqa: F401  (schemas before the registry is built)

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/Groom")
    for i, purpose in enumerate(purposes or ["default"]):
        curves = UsdGeom.BasisCurves.Define(stage, f"/Groom/{purpose}{i}")
        curves.CreateTypeAttr("linear")
        n = 40
        x = np.linspace(-1.0, 1.0, n)
        pts = np.stack([np.stack([x, np.full(n, y), np.zeros(n)], 1) for y in (-1.0 + i * 0.1, 1.0)], 1)
        curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.reshape(-1, 3).astype(np.float32)))
        curves.CreateCurveVertexCountsAttr([2] * n)
        if widths:
            curves.CreateWidthsAttr([0.02])
            curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        if purpose != "default":
            curves.CreatePurposeAttr(purpose)
        if opacity is not None:
            UsdGeom.PrimvarsAPI(curves).CreatePrimvar(
                "displayOpacity", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.constant
            ).Set([opacity])
    stage.Save()
    return path


def _passes(report):
    return [p["name"].split(":")[0] for p in report["passes"]]


def test_hair_without_display_opacity_renders_opaque_and_authored_opacity_translucent(tmp_path):
    """USD renders an unauthored displayOpacity as 1: opaque hair, alpha to coverage, plain PCF, and no
    pass of the translucent path (no vertex_shading, no sorting, no absorption). displayOpacity 0.5, or the
    user's hair_opacity < 1 where none is authored, gives translucency; an authored 1 stays opaque."""
    settings = replace(PreviewSettings(), resolution=(48, 32), shadow_resolution=64)
    assert PreviewSettings().hair_opacity == 1.0
    plain = _strands_stage(tmp_path / "plain.usda")
    opaque = R.preview(plain, tmp_path / "a.png", settings=settings)
    plan = opaque["plan"]
    assert not plan["translucent"] and plan["blending"] == "analytic" and plan["absorption"] == 0.0
    assert "vertex_shading" not in _passes(opaque) and "sorting" not in plan["effects"]
    assert "absorption" not in plan["effects"] and "analytic_coverage" in plan["effects"]
    assert _passes(opaque) == [p["name"].split(":")[0] for p in plan["passes"]]  # what ran is the plan
    assert next(p for p in opaque["passes"] if p["name"] == "raster")["blending"] == "analytic"

    half = R.preview(
        _strands_stage(tmp_path / "half.usda", opacity=0.5), tmp_path / "b.png", settings=settings
    )
    assert half["plan"]["translucent"] and half["plan"]["blending"] == "kbuffer"
    assert "vertex_shading" in _passes(half) and half["plan"]["absorption"] > 0.0
    assert "sorting" in half["plan"]["effects"]

    user = R.preview(plain, tmp_path / "c.png", settings=replace(settings, hair_opacity=0.6))
    assert user["plan"]["translucent"] and "vertex_shading" in _passes(user)
    one = _strands_stage(tmp_path / "one.usda", opacity=1.0)
    authored = R.preview(one, tmp_path / "d.png", settings=replace(settings, hair_opacity=0.6))
    assert not authored["plan"]["translucent"]  # the authored value wins over the setting


def test_the_fallbacks_the_preview_reads_are_the_usd_schemas(tmp_path):
    """Every attribute the preview reads, left unauthored, gives the USD schema's fallback (read from the
    schema registry here): camera, lights, render settings, stage units, visibility and purpose; and the
    attributes the schema gives no fallback (widths, displayColor, displayOpacity) get the preview's
    documented values."""
    from pxr import Usd, UsdGeom, UsdLux, UsdRender

    from hairtool.preview.render import DEFAULT_WIDTH_METERS
    from hairtool.usd.scene_io import read_camera, read_lights, read_scene

    registry = Usd.SchemaRegistry()

    def fallback(type_name, name):
        return registry.FindConcretePrimDefinition(type_name).GetAttributeFallbackValue(name)

    path = _strands_stage(tmp_path / "bare.usda", widths=False)
    stage = Usd.Stage.Open(str(path))
    UsdGeom.Camera.Define(stage, "/Cam")
    for type_name in ("DistantLight", "SphereLight", "RectLight", "DomeLight"):
        getattr(UsdLux, type_name).Define(stage, f"/Lights/{type_name}")
    UsdRender.Settings.Define(stage, "/Render/Settings")
    stage.Save()
    stage = Usd.Stage.Open(str(path))

    cam = read_camera(stage.GetPrimAtPath("/Cam"), str(path))
    near, far = fallback("Camera", "clippingRange")
    assert (cam.near, cam.far) == pytest.approx((near, far))  # (1, 1000000)
    assert cam.focal_length == pytest.approx(fallback("Camera", "focalLength"))  # 50
    assert cam.horizontal_aperture == pytest.approx(fallback("Camera", "horizontalAperture"))  # 20.955
    assert cam.vertical_aperture == pytest.approx(fallback("Camera", "verticalAperture"))  # 15.2908
    assert cam.horizontal_aperture_offset == fallback("Camera", "horizontalApertureOffset") == 0.0
    assert cam.vertical_aperture_offset == fallback("Camera", "verticalApertureOffset") == 0.0
    assert cam.projection == fallback("Camera", "projection") == "perspective"

    lights, notes = read_lights(stage, file=str(path))
    assert not notes
    by_kind = {light.kind: light for light in lights}
    shadow = registry.FindAppliedAPIPrimDefinition("ShadowAPI").GetAttributeFallbackValue(
        "inputs:shadow:enable"
    )
    for kind, type_name in (("distant", "DistantLight"), ("sphere", "SphereLight"), ("rect", "RectLight")):
        light = by_kind[kind]
        want = fallback(type_name, "inputs:intensity") * 2.0 ** fallback(type_name, "inputs:exposure")
        assert light.intensity == pytest.approx(want), kind  # DistantLight: 50000 (sunlight), others 1
        assert light.color == pytest.approx(tuple(fallback(type_name, "inputs:color"))), kind
        assert light.shadow is bool(shadow) is True, kind  # ShadowAPI's fallback, applied or not
    assert by_kind["distant"].intensity == pytest.approx(50000.0)
    assert by_kind["sphere"].radius == pytest.approx(fallback("SphereLight", "inputs:radius"))  # 0.5
    rect = by_kind["rect"]
    assert (rect.width, rect.height) == pytest.approx(
        (fallback("RectLight", "inputs:width"), fallback("RectLight", "inputs:height"))
    )
    assert rect.normalize is bool(fallback("RectLight", "inputs:normalize")) is False
    assert by_kind["dome"].intensity == pytest.approx(fallback("DomeLight", "inputs:intensity"))
    assert not by_kind["dome"].casts_shadows

    scene, curves, info = read_scene(path, camera="/Cam")
    assert scene.resolution == tuple(fallback("RenderSettings", "resolution"))  # (2048, 1080)
    assert scene.meters_per_unit == UsdGeom.LinearUnits.centimeters  # metersPerUnit fallback 0.01
    assert scene.up_axis == str(UsdGeom.GetFallbackUpAxis())
    # visibility "inherited" and purpose "default": the curves render
    assert (
        fallback("BasisCurves", "visibility") == "inherited"
        and fallback("BasisCurves", "purpose") == "default"
    )
    assert info["hair_prims"] == ("/Groom/default0",)
    # no schema fallback for widths, displayColor, displayOpacity: the preview's values
    for name in ("widths", "primvars:displayColor", "primvars:displayOpacity"):
        assert fallback("BasisCurves", name) is None, name
    assert curves[0].widths is None
    hair = R.hair_prims(curves, PreviewSettings(), meters_per_unit=scene.meters_per_unit)
    np.testing.assert_allclose(hair.widths, DEFAULT_WIDTH_METERS / scene.meters_per_unit, rtol=1e-6)
    assert np.all(hair.opacity == 1.0) and not hair.translucent
    np.testing.assert_allclose(
        hair.colors, np.tile(PreviewSettings().hair_color, (len(hair.colors), 1)), rtol=1e-6
    )


def test_settings_and_light_inputs_the_preview_ignores_are_named(tmp_path):
    from pxr import Gf, Usd, UsdLux, UsdRender

    from hairtool.usd.scene_io import read_scene

    path = _strands_stage(tmp_path / "warm.usda")
    stage = Usd.Stage.Open(str(path))
    light = UsdLux.SphereLight.Define(stage, "/Warm")
    light.CreateEnableColorTemperatureAttr(True)
    light.CreateColorTemperatureAttr(3200.0)
    rs = UsdRender.Settings.Define(stage, "/Render/Settings")
    rs.CreateResolutionAttr(Gf.Vec2i(32, 16))
    rs.CreatePixelAspectRatioAttr(2.0)
    rs.CreateAspectRatioConformPolicyAttr(UsdRender.Tokens.cropAperture)
    stage.Save()
    scene, _, _ = read_scene(path)
    assert scene.resolution == (32, 16)
    notes = "\n".join(scene.notes)
    assert "/Warm.inputs:colorTemperature is ignored" in notes
    assert (
        "pixelAspectRatio 2 is ignored" in notes
        and "aspectRatioConformPolicy cropAperture is ignored" in notes
    )


def test_guide_and_proxy_purposes_are_not_rendered_unless_picked(tmp_path):
    """Plain curves render as USD renders by default: purposes default and render, never guide or proxy
    (nor an inherited guide purpose, nor invisible prims). A prim named with --hair renders whatever its
    purpose; below a named parent guides count too, proxies never."""
    from pxr import Usd, UsdGeom

    from hairtool.usd.scene_io import read_scene

    path = _strands_stage(tmp_path / "purposes.usda", purposes=["default", "render", "guide", "proxy"])
    stage = Usd.Stage.Open(str(path))
    UsdGeom.Xform.Define(stage, "/Guides").CreatePurposeAttr(UsdGeom.Tokens.guide)
    inherited = UsdGeom.BasisCurves.Define(stage, "/Guides/inherited")
    inherited.CreateTypeAttr("linear")
    inherited.CreatePointsAttr([(0, 0, 0), (0, 1, 0)])
    inherited.CreateCurveVertexCountsAttr([2])
    hidden = UsdGeom.BasisCurves.Define(stage, "/Groom/hidden")
    hidden.CreateTypeAttr("linear")
    hidden.CreatePointsAttr([(0, 0, 0), (0, 1, 0)])
    hidden.CreateCurveVertexCountsAttr([2])
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    stage.Save()
    assert (
        UsdGeom.Imageable(Usd.Stage.Open(str(path)).GetPrimAtPath("/Guides/inherited")).ComputePurpose()
        == "guide"
    )

    assert read_scene(path)[2]["hair_prims"] == ("/Groom/default0", "/Groom/render1")
    assert read_scene(path, hair="/Groom/guide2")[2]["hair_prims"] == ("/Groom/guide2",)
    assert read_scene(path, hair="/Groom/proxy3")[2]["hair_prims"] == ("/Groom/proxy3",)
    below = read_scene(path, hair="/Groom")[2]["hair_prims"]
    assert below == ("/Groom/default0", "/Groom/render1", "/Groom/guide2")
    assert read_scene(path, hair="/Guides")[2]["hair_prims"] == ("/Guides/inherited",)


def test_a_bake_is_interpolated_whatever_the_purpose_of_its_prims(bakes, tmp_path):
    """A bake output marks its guides and bake prims with purpose guide (issue 15): the bake is still found
    and interpolated (it is data), and its guides are never rendered as hair."""
    from pxr import Sdf, Usd, UsdGeom

    import hairtool.usd  # noqa: F401  (schemas before the registry is built)
    from hairtool.usd import schemas
    from hairtool.usd.scene_io import read_scene

    _, nohair = bakes
    path = tmp_path / "guides_purpose.usdc"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.TransferContent(Sdf.Layer.FindOrOpen(str(nohair)))
    stage = Usd.Stage.Open(layer)
    bake_prims = [p for p in stage.Traverse() if p.HasAPI(schemas.BAKE_API)]
    assert len(bake_prims) == 1
    bake = bake_prims[0]
    guides = bake.GetRelationship("hairtool:bake:guides").GetTargets()
    for prim in [bake, *(stage.GetPrimAtPath(g) for g in guides)]:
        UsdGeom.Imageable(prim).CreatePurposeAttr(UsdGeom.Tokens.guide)
    layer.Save()
    _, curves, info = read_scene(path)
    assert curves == [] and [b.path for b in info["baked"]] == [str(bake.GetPath())]
    assert info["baked"][0].rest_guides.num_curves == 300
