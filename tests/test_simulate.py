"""``hairtool simulate``, the USD and CLI side (issue 21): effects only from the scene (gating at the USD
level), gravity's USD defaults, colliders only with CollisionAPI enabled and sampled with their world
transform, the wind and material schemas, root binding on a moving scalp, errors, and the output as a
layer over the input that ``hairtool interpolate --frames`` reads. The solver's own physics is tested in
tests/test_sim_solver.py. Small scenes (4 guides x 6 points) keep this file fast."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import hairtool.usd  # noqa: F401  (registers hairtool's schemas before any pxr schema use)
from hairtool import api
from hairtool.errors import InputError
from hairtool.simulate import carried_pose, material_of
from hairtool.usd import sim_io

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, Vt  # noqa: E402

FRAMES = 6
SEGMENT = 1.0  # cm
POINTS = 6


def rigid(f: float) -> np.ndarray:
    """(4, 4) row-vector rigid transform of the moving head at frame f (identity at frame 1): a turn
    about Y and a tilt about X, then a slide."""
    a, b = math.radians(12.0 * (f - 1)), math.radians(5.0 * (f - 1))
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    m = np.eye(4)
    m[:3, :3] = (ry @ rx).T  # column-vector rotation -> row-vector matrix
    m[3, :3] = [0.4 * (f - 1), 0.1 * (f - 1), -0.2 * (f - 1)]
    return m


def scalp_grid() -> tuple[np.ndarray, list[int], list[int]]:
    """A 3 x 3 quad grid in the y = 0 plane, 4 cm a side, facing -Y (hair hangs from it)."""
    xs = np.linspace(-2.0, 2.0, 4)
    pts = np.array([(x, 0.0, z) for z in xs for x in xs])
    indices = []
    for j in range(3):
        for i in range(3):
            a = j * 4 + i
            indices += [a, a + 1, a + 5, a + 4]
    return pts, [4] * 9, indices


def guide_points() -> tuple[np.ndarray, list[int]]:
    """4 straight guides hanging from the grid's inner vertices, slightly splayed."""
    roots = [(-2 / 3, 0, -2 / 3), (2 / 3, 0, -2 / 3), (-2 / 3, 0, 2 / 3), (2 / 3, 0, 2 / 3)]
    strands = []
    for r in roots:
        d = np.array([0.1 * r[0], -1.0, 0.1 * r[2]])
        d /= np.linalg.norm(d)
        strands.append(np.array(r) + SEGMENT * np.arange(POINTS)[:, None] * d)
    return np.concatenate(strands), [POINTS] * len(roots)


def make_scene(path, motion: str = "xform", up: str = "Y", mpu: float = 0.01, build=None) -> str:
    """A small groom: /Groom/guides (4 linear guides) on /Groom/head/scalp, animated over frames 1..6
    by ``motion``: "xform" (the head's transform time-sampled), "points" (the scalp's points
    time-sampled, a skinned head) or "static". ``build(stage)`` adds more (a physics scene, colliders)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(FRAMES)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Groom").GetPrim())
    head = UsdGeom.Xform.Define(stage, "/Groom/head")
    mesh = UsdGeom.Mesh.Define(stage, "/Groom/head/scalp")
    pts, counts, indices = scalp_grid()
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(indices)
    points_attr = mesh.CreatePointsAttr()
    if motion == "xform":
        op = head.AddTransformOp()
        for f in range(1, FRAMES + 1):
            op.Set(Gf.Matrix4d(rigid(f).tolist()), Usd.TimeCode(f))
    if motion == "points":
        for f in range(1, FRAMES + 1):
            m = rigid(f)
            points_attr.Set(Vt.Vec3fArray.FromNumpy((pts @ m[:3, :3] + m[3, :3]).astype(np.float32)), f)
    else:
        points_attr.Set(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    curves = UsdGeom.BasisCurves.Define(stage, "/Groom/guides")
    gp, gc = guide_points()
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr(gc)
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(gp.astype(np.float32)))
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(np.full(len(gp), 0.008, np.float32)))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    if build is not None:
        build(stage)
    stage.Save()
    return str(path)


def authored_points(path, prim: str, t: float) -> np.ndarray:
    stage = Usd.Stage.Open(str(path))
    return np.asarray(UsdGeom.BasisCurves(stage.GetPrimAtPath(prim)).GetPointsAttr().Get(t), np.float64)


def physics_scene(direction=None, magnitude=None):
    def build(stage):
        scene = UsdPhysics.Scene.Define(stage, "/physicsScene")
        if direction is not None:
            scene.CreateGravityDirectionAttr(Gf.Vec3f(*direction))
        if magnitude is not None:
            scene.CreateGravityMagnitudeAttr(magnitude)

    return build


def memory_stage(up="Y", mpu=0.01) -> Usd.Stage:
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    return stage


def nothing_written(folder, keep) -> bool:
    return sorted(p.name for p in folder.iterdir()) == sorted(keep)


# ------------------------------------------------------------------------------------- gating


@pytest.mark.parametrize("motion", ["xform", "points"])
def test_without_any_effect_the_output_is_the_rest_pose_carried_by_the_scalp(tmp_path, motion):
    """No PhysicsScene, no collider, no wind: every frame is the rest pose moved rigidly with the
    scalp, to 1e-6 of the strand length, and the plan says no effect ran."""
    groom = make_scene(tmp_path / "groom.usda", motion)
    captured = {}

    def solver(*args):
        from hairtool.sim import simulate_strands

        captured["args"] = args
        captured["result"] = simulate_strands(*args)
        return captured["result"]

    from hairtool.simulate import simulate

    report = simulate(groom, tmp_path / "sim.usdc", solver=solver)
    assert report.effects_used == []
    for effect in ("gravity", "collider", "wind"):
        entries = [e for e in report.plan if e["effect"] == effect]
        assert entries and not any(e["ran"] for e in entries), (effect, report.plan)
    effects = captured["args"][6]
    assert effects.gravity is None and effects.colliders == () and effects.wind is None
    stats = captured["result"].stats  # no dynamics or effect kernel ran, nothing was evaluated
    assert stats["kernel_calls"]["dynamics"] == 0 and not any(stats["evaluations"].values())
    assert not any(e["ran"] for e in report.solver_plan if e["effect"] in ("gravity", "collider", "wind"))
    # the expected pose, from the analytic head motion (not from the binding code)
    rest, counts = guide_points()
    rest = rest.astype(np.float32).astype(np.float64)  # as authored
    expected = np.stack([rest @ rigid(f)[:3, :3] + rigid(f)[3, :3] for f in range(1, FRAMES + 1)])
    length = SEGMENT * (POINTS - 1)
    assert np.abs(captured["args"][2] - expected[:, ::POINTS]).max() < 1e-6 * length  # the roots
    assert np.abs(captured["result"].points - expected).max() < 1e-6 * length
    carried = carried_pose(rest, np.asarray(counts), captured["args"][2], captured["args"][3])
    assert np.abs(carried - expected).max() < 1e-6 * length
    for f in range(1, FRAMES + 1):  # what the layer holds (float32)
        assert (
            np.abs(authored_points(tmp_path / "sim.usdc", "/Groom/guides", f) - expected[f - 1]).max()
            < 1e-6 * 6
        )


# ------------------------------------------------------------------------------------- gravity


@pytest.mark.parametrize(
    ("up", "mpu", "direction", "magnitude", "expected"),
    [
        ("Y", 0.01, None, None, (0.0, -981.0, 0.0)),  # USD's defaults: -up axis, 9.81 m/s^2 in cm
        ("Z", 1.0, None, None, (0.0, 0.0, -9.81)),
        ("Z", 0.001, (0, 0, 0), -1.0, (0.0, 0.0, -9810.0)),  # any negative magnitude: Earth's, in mm
        ("Y", 0.01, (2, 0, 0), 5.0, (5.0, 0.0, 0.0)),  # authored: normalized direction x magnitude
    ],
)
def test_gravity_comes_from_the_physics_scene_with_usd_defaults(up, mpu, direction, magnitude, expected):
    stage = memory_stage(up, mpu)
    physics_scene(direction, magnitude)(stage)
    gravity, plan = sim_io.read_gravity(stage, "scene.usda")
    np.testing.assert_allclose(gravity, expected, rtol=1e-9)
    assert plan[0]["ran"] and plan[0]["prim"] == "/physicsScene"


def test_no_physics_scene_or_zero_magnitude_is_no_gravity():
    gravity, plan = sim_io.read_gravity(memory_stage(), "s.usda")
    assert gravity is None and not plan[0]["ran"] and "UsdPhysics.Scene" in plan[0]["why"]
    stage = memory_stage()
    physics_scene(None, 0.0)(stage)
    gravity, plan = sim_io.read_gravity(stage, "s.usda")
    assert gravity is None and not plan[0]["ran"]


# ------------------------------------------------------------------------------------- colliders


def _sphere(stage, path, api=True, enabled=None, radius=1.0):
    sphere = UsdGeom.Sphere.Define(stage, path)
    sphere.CreateRadiusAttr(radius)
    if api:
        collision = UsdPhysics.CollisionAPI.Apply(sphere.GetPrim())
        if enabled is not None:
            collision.CreateCollisionEnabledAttr(enabled)
    return sphere


def test_only_prims_with_collision_api_enabled_collide():
    stage = memory_stage()
    _sphere(stage, "/plain", api=False)
    _sphere(stage, "/disabled", enabled=False)
    _sphere(stage, "/enabled", enabled=True)
    _sphere(stage, "/default")  # collisionEnabled unauthored: true
    UsdPhysics.CollisionAPI.Apply(UsdGeom.Cylinder.Define(stage, "/cylinder").GetPrim())
    colliders, plan = sim_io.read_colliders(stage, "s.usda", [1.0, 2.0])
    assert [c.path for c in colliders] == ["/enabled", "/default"]
    by_prim = {e["prim"]: e for e in plan}
    assert "/plain" not in by_prim
    assert not by_prim["/disabled"]["ran"] and "collisionEnabled = false" in by_prim["/disabled"]["why"]
    assert not by_prim["/cylinder"]["ran"] and "not a supported collider" in by_prim["/cylinder"]["why"]


def test_colliders_follow_their_animated_world_transform():
    stage = memory_stage()
    parent = UsdGeom.Xform.Define(stage, "/rig")
    move = parent.AddTranslateOp()
    scale = parent.AddScaleOp()
    frames = [1.0, 2.0, 3.0]
    for f in frames:
        move.Set(Gf.Vec3d(f, 0, 0), f)
        scale.Set(Gf.Vec3f(1 + f, 1 + f, 1 + f), f)  # uniform: stays a sphere
    sphere = _sphere(stage, "/rig/ball", radius=0.5)
    sphere.AddTranslateOp().Set(Gf.Vec3d(0, 1, 0))
    capsule = UsdGeom.Capsule.Define(stage, "/rig/neck")
    capsule.CreateAxisAttr("Y")
    capsule.CreateRadiusAttr(0.25)
    capsule.CreateHeightAttr(2.0)
    UsdPhysics.CollisionAPI.Apply(capsule.GetPrim())
    plane = UsdGeom.Plane.Define(stage, "/floor")
    plane.CreateAxisAttr("Y")
    UsdPhysics.CollisionAPI.Apply(plane.GetPrim())
    cube = UsdGeom.Cube.Define(stage, "/box")
    cube.CreateSizeAttr(4.0)
    cube.AddRotateZOp().Set(90.0)
    UsdPhysics.CollisionAPI.Apply(cube.GetPrim())
    colliders, plan = sim_io.read_colliders(stage, "s.usda", frames)
    found = {c.path: c for c in colliders}
    s = np.array([1 + f for f in frames])
    np.testing.assert_allclose(
        found["/rig/ball"].arrays["center"], [[f, 1 + f, 0] for f in frames], atol=1e-9
    )
    np.testing.assert_allclose(found["/rig/ball"].arrays["radius"], 0.5 * s)
    neck = found["/rig/neck"].arrays
    np.testing.assert_allclose(neck["p0"], [[f, -(1 + f), 0] for f in frames], atol=1e-9)
    np.testing.assert_allclose(neck["p1"], [[f, 1 + f, 0] for f in frames], atol=1e-9)
    np.testing.assert_allclose(neck["radius"], 0.25 * s)
    np.testing.assert_allclose(found["/floor"].arrays["normal"], [[0, 1, 0]] * 3, atol=1e-12)
    np.testing.assert_allclose(found["/box"].arrays["half"], [[2, 2, 2]] * 3)
    np.testing.assert_allclose(
        found["/box"].arrays["matrix"][0][:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12
    )
    animated = {e["prim"]: e["animated"] for e in plan if e["ran"]}
    assert animated["/rig/ball"] and not animated["/floor"]


def test_non_uniform_scale_and_mesh_approximations():
    stage = memory_stage()
    ball = _sphere(stage, "/egg", radius=1.0)
    ball.AddScaleOp().Set(Gf.Vec3f(1, 2, 1))
    cube_pts = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float32) + [
        5,
        0,
        0,
    ]
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    for name, approximation in (
        ("hull", "convexHull"),
        ("ball", "boundingSphere"),
        ("box", "boundingCube"),
        ("raw", None),
    ):
        mesh = UsdGeom.Mesh.Define(stage, f"/{name}")
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(cube_pts))
        mesh.CreateFaceVertexCountsAttr([4] * 6)
        mesh.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
        UsdPhysics.CollisionAPI.Apply(mesh.GetPrim())
        if approximation:
            UsdPhysics.MeshCollisionAPI.Apply(mesh.GetPrim()).CreateApproximationAttr(approximation)
    colliders, _ = sim_io.read_colliders(stage, "s.usda", [1.0])
    found = {c.path: c for c in colliders}
    egg = found["/egg"]
    assert egg.kind == "mesh"  # an ellipsoid: tessellated, its points on it
    p = egg.arrays["points"][0]
    np.testing.assert_allclose((p[:, 0] ** 2 + (p[:, 1] / 2) ** 2 + p[:, 2] ** 2), 1.0, atol=1e-9)
    assert sim_io._open_edges(egg.arrays["triangles"]) == 0
    assert found["/hull"].kind == "mesh" and len(found["/hull"].arrays["triangles"]) == 12
    assert found["/ball"].kind == "sphere"
    np.testing.assert_allclose(found["/ball"].arrays["center"], [[5, 0, 0]])
    np.testing.assert_allclose(found["/ball"].arrays["radius"], [math.sqrt(3)])
    assert found["/box"].kind == "cube"
    np.testing.assert_allclose(found["/box"].arrays["half"], [[1, 1, 1]])
    np.testing.assert_allclose(found["/box"].arrays["matrix"][0][3, :3], [5, 0, 0])
    raw = found["/raw"]
    assert (
        raw.kind == "mesh"
        and len(raw.arrays["triangles"]) == 12
        and sim_io._open_edges(raw.arrays["triangles"]) == 0
    )
    c = raw.arrays["points"][0][raw.arrays["triangles"]]  # wound outward: positive volume
    assert (
        np.einsum("ij,ij->i", c[:, 0] - [5, 0, 0], np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])).min() > 0
    )


# ------------------------------------------------------------------------------------- wind, material


def test_wind_comes_from_the_wind_schema_only():
    stage = memory_stage()
    assert sim_io.read_wind(stage, "s.usda", [1.0, 2.0])[0] is None
    fan = UsdGeom.Xform.Define(stage, "/fan")
    fan.AddRotateYOp().Set(90.0)  # local +X blows toward world -Z
    prim = fan.GetPrim()
    prim.AddAppliedSchema("HairtoolWindAPI")
    speed = prim.GetAttribute("hairtool:wind:speed")
    speed.Set(100.0, 1.0)
    speed.Set(300.0, 3.0)
    prim.GetAttribute("hairtool:wind:turbulence").Set(0.25)
    prim.GetAttribute("hairtool:wind:seed").Set(7)
    off = UsdGeom.Xform.Define(stage, "/off").GetPrim()
    off.AddAppliedSchema("HairtoolWindAPI")
    off.GetAttribute("hairtool:wind:speed").Set(50.0)
    off.GetAttribute("hairtool:wind:enabled").Set(False)
    wind, plan = sim_io.read_wind(stage, "s.usda", [1.0, 2.0, 3.0])
    np.testing.assert_allclose(wind.velocity, [[0, 0, -100], [0, 0, -200], [0, 0, -300]], atol=1e-9)
    np.testing.assert_allclose(wind.turbulence, 0.25)
    assert wind.seed == 7 and wind.path == "/fan"
    assert {e["prim"]: e["ran"] for e in plan} == {"/fan": True, "/off": False}
    speed.Set(-1.0, 2.0)
    with pytest.raises(InputError, match=r"s.usda:/fan.hairtool:wind:speed: -1 at time 2 is negative"):
        sim_io.read_wind(stage, "s.usda", [1.0, 2.0, 3.0])


def test_a_wind_prim_alone_runs_the_wind_and_nothing_else(tmp_path):
    def build(stage):
        prim = UsdGeom.Xform.Define(stage, "/wind").GetPrim()
        prim.AddAppliedSchema("HairtoolWindAPI")
        prim.GetAttribute("hairtool:wind:direction").Set(Gf.Vec3f(0, 0, 1))
        prim.GetAttribute("hairtool:wind:speed").Set(200.0)

    groom = make_scene(tmp_path / "groom.usda", "static", build=build)
    report = api.simulate(groom, tmp_path / "sim.usdc", frames=[1, 2, 3, 4])
    assert report.effects_used == ["wind"]
    assert report.stats["evaluations"]["wind"] > 0 and report.stats["evaluations"]["gravity"] == 0
    assert report.stats["evaluations"]["collider_queries"] == 0
    tip = authored_points(tmp_path / "sim.usdc", "/Groom/guides", 4)[POINTS - 1]
    assert tip[2] > guide_points()[0][POINTS - 1][2] + 1e-3  # blown toward +Z


def test_guides_under_a_transform_are_written_back_in_their_local_space(tmp_path):
    """Guides below a translated and scaled Xform: the solver works in world space, the layer holds
    local points, and what a reader composes (world) is the carried rest pose."""
    from hairtool.usd import read_guide_points

    def build(stage):
        old = stage.GetPrimAtPath("/Groom/guides")
        rig = UsdGeom.Xform.Define(stage, "/Groom/rig")
        rig.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
        rig.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
        curves = UsdGeom.BasisCurves.Define(stage, "/Groom/rig/guides")
        curves.CreateTypeAttr("linear")
        curves.CreateCurveVertexCountsAttr(old.GetAttribute("curveVertexCounts").Get())
        local = (guide_points()[0] - [1, 2, 3]) / 2.0
        curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
        stage.RemovePrim("/Groom/guides")

    groom = make_scene(tmp_path / "groom.usda", "xform", build=build)
    api.simulate(groom, tmp_path / "sim.usdc")
    world = read_guide_points(tmp_path / "sim.usdc", ["/Groom/rig/guides"], [1.0, 4.0, 6.0])
    rest = ((guide_points()[0] - [1, 2, 3]) / 2.0).astype(np.float32).astype(np.float64) * 2.0 + [1, 2, 3]
    for f, got in zip((1, 4, 6), world, strict=True):
        np.testing.assert_allclose(got, rest @ rigid(f)[:3, :3] + rigid(f)[3, :3], atol=2e-5)
    local = authored_points(tmp_path / "sim.usdc", "/Groom/rig/guides", 1)
    np.testing.assert_allclose(local, (rest - [1, 2, 3]) / 2.0, atol=1e-5)


def test_without_a_time_range_the_frames_must_be_given(cli, tmp_path):
    groom = make_scene(tmp_path / "groom.usda", "static")
    layer = Sdf.Layer.FindOrOpen(groom)
    layer.ClearStartTimeCode()
    layer.ClearEndTimeCode()
    layer.Save()
    r = cli("simulate", groom, "-o", tmp_path / "out.usdc", "-q")
    assert r.exit_code == 2 and "say which frames to simulate with --frames" in r.stderr
    r = cli("simulate", groom, "-o", tmp_path / "out.usdc", "--frames", "1-3x0.5", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["fps"] == 48  # 24 time codes per second, half a time code a frame


def test_material_schema_overrides_the_recipe(tmp_path):
    from hairtool.recipe import load_recipe

    def build(stage):
        elsewhere = stage.GetPrimAtPath("/Groom/head")  # not above the guides: listed as unused
        elsewhere.AddAppliedSchema("HairtoolStrandMaterialAPI")
        prim = stage.GetPrimAtPath("/Groom")  # above the guides: the nearest applies
        prim.AddAppliedSchema("HairtoolStrandMaterialAPI")
        prim.GetAttribute("hairtool:strand:damping").Set(2.5)
        prim.GetAttribute("hairtool:strand:radius").Set(0.01)  # stage units (cm)

    groom = make_scene(tmp_path / "groom.usda", "static", build=build)
    recipe = load_recipe(None, {"simulate.damping": 1.0, "simulate.substeps": 3, "simulate.radius": 0.05})
    stage = Usd.Stage.Open(groom)
    [(where, authored)] = sim_io.read_materials(stage, groom, ["/Groom/guides"])
    assert where == "/Groom" and authored == {"damping": 2.5, "radius": pytest.approx(0.01)}
    material = material_of(recipe.simulate, authored, 0.01, groom, where)
    assert material.damping == 2.5 and material.substeps == 3 and material.radius == pytest.approx(0.01)
    assert material_of(recipe.simulate, {}, 0.01, groom, None).radius == pytest.approx(0.005)  # mm -> cm
    with pytest.raises(
        InputError, match=r"groom.usda:/Groom.hairtool:strand:substeps: 0 is less than the minimum"
    ):
        material_of(recipe.simulate, {"substeps": 0}, 0.01, groom, "/Groom")
    # through the command: the solver gets the schema's damping and the recipe's substeps
    seen = {}

    def solver(*args):
        from hairtool.sim import simulate_strands

        seen["material"] = args[5]
        return simulate_strands(*args)

    from hairtool.simulate import simulate

    report = simulate(
        groom, tmp_path / "s.usdc", frames=[1, 2, 3], overrides={"simulate.substeps": 3}, solver=solver
    )
    assert seen["material"].damping == 2.5 and seen["material"].substeps == 3
    entries = {e["prim"]: e for e in report.plan if e["effect"] == "material"}
    assert (
        entries["/Groom/guides"]["ran"]
        and "HairtoolStrandMaterialAPI on /Groom " in entries["/Groom/guides"]["why"]
    )
    assert not entries["/Groom/head"]["ran"]


# ------------------------------------------------------------------------------------- errors


def test_errors_exit_2_or_3_in_one_line_and_write_nothing(cli, tmp_path):
    groom = make_scene(tmp_path / "groom.usda", "xform", build=physics_scene())
    bad = tmp_path / "bad.toml"
    bad.write_text("[simulate]\ndampnig = 1.0\n")
    keep = ["groom.usda", "bad.toml"]
    cases = [
        (("--guides", "/Groom/nope"), 2, "/Groom/nope"),
        (("--recipe", bad), 3, "[simulate]: unknown key 'dampnig' (did you mean 'damping'?)"),
        (("--set", "simulate.substeps=0"), 2, "[simulate].substeps"),
        (("--frames", "3-1"), 2, "runs backwards"),
        (("--frames", "1,2,4"), 2, "evenly spaced"),
    ]
    for args, code, text in cases:
        r = cli("simulate", groom, "-o", tmp_path / "out.usdc", *args, "-q")
        lines = [line for line in r.stderr.splitlines() if line.startswith("hairtool:")]
        assert r.exit_code == code, (args, r.stderr)
        assert "Traceback" not in r.stderr and len(lines) == 1 and text in lines[0], (args, r.stderr)
        assert nothing_written(tmp_path, keep), (args, list(tmp_path.iterdir()))
    r = cli("simulate", groom, "-o", tmp_path / "out.usdc", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["ok"]


def test_invalid_scene_values_are_exit_3_naming_the_attribute(cli, tmp_path):
    def build(stage):
        prim = UsdGeom.Xform.Define(stage, "/wind").GetPrim()
        prim.AddAppliedSchema("HairtoolWindAPI")
        prim.GetAttribute("hairtool:wind:turbulence").Set(1.5)
        prim.GetAttribute("hairtool:wind:speed").Set(10.0)

    groom = make_scene(tmp_path / "groom.usda", "static", build=build)
    r = cli("simulate", groom, "-o", tmp_path / "out.usdc", "--frames", "1-3", "-q")
    assert r.exit_code == 3
    assert "groom.usda:/wind.hairtool:wind:turbulence: 1.5 at time 1 is not in 0..1" in r.stderr
    assert nothing_written(tmp_path, ["groom.usda"])


# ------------------------------------------------------------------------------------- output and pipeline


def test_output_is_a_layer_over_the_input_with_animated_guides(tmp_path):
    groom = make_scene(tmp_path / "groom.usda", "points", build=physics_scene())
    out = tmp_path / "sim.usdc"
    report = api.simulate(groom, out)
    assert report.effects_used == ["gravity"] and report.frames == [1.0, 2, 3, 4, 5, 6] and report.fps == 24
    api.simulate(groom, tmp_path / "again.usdc")  # deterministic: the same input gives the same bytes
    assert (tmp_path / "again.usdc").read_bytes() == out.read_bytes()
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["./groom.usda"]
    spec = layer.GetPrimAtPath("/Groom/guides")
    assert spec.specifier == Sdf.SpecifierOver
    assert {c.name for c in layer.rootPrims} == {"Groom"}
    assert not layer.GetPrimAtPath("/Groom/head")  # nothing of the input is copied
    stage = Usd.Stage.Open(str(out))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/guides"))
    assert curves.GetPointsAttr().GetTimeSamples() == [1, 2, 3, 4, 5, 6]
    assert curves.GetVelocitiesAttr().GetTimeSamples() == [1, 2, 3, 4, 5, 6]
    assert len(curves.GetExtentAttr().GetTimeSamples()) == 6
    assert stage.GetPrimAtPath("/physicsScene") and stage.GetPrimAtPath("/Groom/head/scalp")
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    first, last = authored_points(out, "/Groom/guides", 1), authored_points(out, "/Groom/guides", 6)
    np.testing.assert_allclose(first, guide_points()[0], atol=1e-6)  # frame 1: the rest pose
    assert not np.allclose(last[1:POINTS], first[1:POINTS])
    from conftest import usd_validation_errors

    assert usd_validation_errors(out) == []


def test_sample_pipeline_simulate_then_interpolate_frames(cli, tmp_path):
    """The README's lines on a short head turn: the sample's physics scene (gravity, a head sphere
    and a neck capsule turning with the head), simulate, then interpolate --frames the bake of the rest
    groom with the simulated guides; and simulate on the bake output itself."""
    from conftest import sample_module

    make_sample = sample_module()
    make_sample.main(
        [
            "-o",
            str(tmp_path / "rest.usda"),
            "--guides",
            "60",
            "--animated",
            str(tmp_path / "turn.usda"),
            "--frames",
            "24",
        ]
    )
    r = cli("simulate", tmp_path / "turn.usda", "-o", tmp_path / "sim.usdc", "--frames", "1-4", "--json")
    assert r.exit_code == 0, r.stderr
    report = json.loads(r.stdout)
    used = {(e["effect"], e["prim"]) for e in report["plan"] if e["ran"]}
    assert {
        ("gravity", "/Groom/physicsScene"),
        ("collider", "/Groom/colliders/head"),
        ("collider", "/Groom/colliders/neck"),
    } <= used
    assert report["frames"] == {"first": 1.0, "last": 4.0, "count": 4}
    [material] = [e for e in report["plan"] if e["effect"] == "material" and e["prim"].endswith("/left")]
    assert "on /Groom/guides (shape_stiffness)" in material["why"]
    assert material["material"]["shape_stiffness"] == pytest.approx(make_sample.SHAPE_STIFFNESS)
    r = cli("bake", tmp_path / "rest.usda", "-o", tmp_path / "baked.usdc", "--children", "300", "-q")
    assert r.exit_code == 0, r.stderr

    def interpolate(baked, sim, hair) -> np.ndarray:
        args = ("interpolate", baked, "--guides", sim, "--frames", "1-4", "-o", hair, "-q")
        r = cli(*args)
        assert r.exit_code == 0, r.stderr
        stage = Usd.Stage.Open(str(hair))
        prims = [
            p
            for p in stage.Traverse()
            if p.IsA(UsdGeom.BasisCurves) and "/hairtool/hair/" in str(p.GetPath())
        ]
        points = UsdGeom.BasisCurves(prims[0]).GetPointsAttr()
        assert points.GetTimeSamples() == [1, 2, 3, 4]
        return np.stack([np.asarray(points.Get(f)) for f in (1, 2, 3, 4)])

    hair = interpolate(tmp_path / "baked.usdc", tmp_path / "sim.usdc", tmp_path / "hair.usda")
    assert np.abs(hair[3] - hair[0]).max() > 0.1  # cm: the hair moves with the simulated guides
    # a bake output as input: its guides and scalp through the bake's relationships; interpolate --frames
    # plays the simulated guides over the bake's own hair (value clips win over the bake's points)
    r = cli("bake", tmp_path / "turn.usda", "-o", tmp_path / "turn_baked.usdc", "--children", "300", "-q")
    assert r.exit_code == 0, r.stderr
    r = cli(
        "simulate",
        tmp_path / "turn_baked.usdc",
        "-o",
        tmp_path / "sim_bake.usdc",
        "--frames",
        "1-4",
        "--json",
    )
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["prims"]["guides"] == ["/Groom/guides/left", "/Groom/guides/right"]
    hair = interpolate(tmp_path / "turn_baked.usdc", tmp_path / "sim_bake.usdc", tmp_path / "hair_bake.usda")
    assert np.abs(hair[3] - hair[0]).max() > 0.1
