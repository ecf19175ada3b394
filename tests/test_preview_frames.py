"""``hairtool preview --frames``: posed guides to finished frames on the CPU (issue 20)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hairtool.errors import UsageError
from hairtool.preview.frames import frame_paths
from tests.conftest import sample_module
from tests.golden import assert_golden

SMALL = ("--resolution", "96x96", "--samples", "2", "--set", "shadow_resolution=256", "--device", "cpu")


@pytest.fixture(scope="module")
def head_turn(tmp_path_factory):
    """(bake of the rest groom, the head-turn animation over 24 frames: animated guides and head)."""
    from hairtool.api import bake

    folder = tmp_path_factory.mktemp("frames")
    make_sample = sample_module()
    make_sample.main(
        ["-o", str(folder / "rest.usda"), "--animated", str(folder / "turn.usda"), "--frames", "24"]
    )
    baked = folder / "baked.usdc"
    bake(folder / "rest.usda", baked, overrides={"children.count": 1500})
    return baked, folder / "turn.usda"


def test_frame_paths():
    assert [p.name for p in frame_paths("out/f.####.png", [1, 12, 1001])] == [
        "f.0001.png",
        "f.0012.png",
        "f.1001.png",
    ]
    assert [p.name for p in frame_paths("f.#.exr", [3, 12.5])] == ["f.3.exr", "f.12.5.exr"]
    assert [p.name for p in frame_paths("shot.png", [1, 2])] == ["shot.0001.png", "shot.0002.png"]
    assert [p.name for p in frame_paths("shot.png", [7])] == ["shot.png"]
    with pytest.raises(UsageError, match="one run of #"):
        frame_paths("a.##.b.##.png", [1])


def test_first_and_last_frame_of_the_head_turn(head_turn, cli, tmp_path, regen_golden):
    """Frames 1 and 24 from the animated guides and the stored bake: golden images, the hair moved
    between them, one file per frame, per-stage times per frame in --json."""
    from hairtool.image import read_image

    baked, turn = head_turn
    r = cli(
        "preview",
        baked,
        "--guides",
        turn,
        "--frames",
        "1-24x23",
        "-o",
        tmp_path / "f.####.exr",
        *SMALL,
        "--json",
    )
    assert r.exit_code == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["output"] == [str(tmp_path / "f.0001.exr"), str(tmp_path / "f.0024.exr")]
    assert [f["frame"] for f in report["frames"]] == [1.0, 24.0]
    for f in report["frames"]:
        assert set(f["seconds"]) == {"read", "interpolate", "tessellate", "render", "queue_write"}
        assert f["counts"]["strands"] > 1000 and "raster" in f["passes"]
    assert report["hair"]["interpolated"] == ["/Groom/hairtool/bake"]
    assert report["fps"]["render"] > 0 and report["device"]["ran"] == "cpu"
    first, last = (read_image(tmp_path / f"f.{n:04d}.exr") for n in (1, 24))
    assert first.shape == (96, 96, 4) and np.isfinite(first).all()
    moved = np.abs(first[..., 3] - last[..., 3]) > 0.25  # the hair's coverage moved with the head
    assert moved.mean() > 0.01
    assert_golden(
        "preview_frames_head_turn", {"first": first, "last": last}, rtol=0, atol=2e-3, regen=regen_golden
    )


def _with_camera(layer: Path, out: Path) -> Path:
    """A layer over ``layer`` with a camera /Cam looking at the head from the front-left."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(out))
    stage.GetRootLayer().subLayerPaths.append(str(layer))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateFocalLengthAttr(35.0)
    cam.AddTransformOp().Set(
        Gf.Matrix4d().SetLookAt(Gf.Vec3d(40, 160, 80), Gf.Vec3d(0, 150, 0), Gf.Vec3d(0, 1, 0)).GetInverse()
    )
    stage.Save()
    return out


def test_a_frame_equals_the_preview_of_the_interpolated_usd(head_turn, tmp_path):
    """A frame rendered from the posed guides (interpolated in memory, nothing written) is the image
    of ``hairtool interpolate --guides`` + ``preview --frame`` of its output (the same stage camera
    on both)."""
    from hairtool import api
    from hairtool.image import read_image
    from hairtool.preview.scene import PreviewSettings

    baked, turn = head_turn
    settings = {"resolution": (96, 96), "samples": 2, "shadow_resolution": 256}
    scene = _with_camera(baked, tmp_path / "scene.usda")
    report = api.preview_frames(
        scene, tmp_path / "m.####.exr", [12], guides=turn, settings=settings, device="cpu"
    )
    hair = tmp_path / "hair.usdc"
    api.interpolate(baked, hair, posed=turn)
    shot = _with_camera(hair, tmp_path / "shot.usda")
    _, one = api.preview(
        shot, tmp_path / "usd.exr", frame=12, settings=PreviewSettings(**settings), device="cpu"
    )
    assert one["camera"]["path"] == report["camera"]["path"] == "/Cam"
    assert one["counts"]["strands"] == report["frames"][0]["counts"]["strands"]
    np.testing.assert_allclose(
        read_image(tmp_path / "m.0012.exr"), read_image(tmp_path / "usd.exr"), atol=1e-5
    )


def test_frames_of_a_stage_with_final_hair(head_turn, tmp_path):
    """A stage without bake data to re-pose (``interpolate``'s output: animated final hair) is read
    at every frame."""
    from hairtool import api

    baked, turn = head_turn
    hair = tmp_path / "hair.usdc"
    api.interpolate(baked, hair, posed=turn)
    report = api.preview_frames(
        hair, tmp_path / "h.##.png", [1, 2, 3], settings={"resolution": (48, 48)}, device="cpu"
    )
    assert [Path(p).name for p in report["output"]] == ["h.01.png", "h.02.png", "h.03.png"]
    assert all(Path(p).stat().st_size > 0 for p in report["output"])
    assert report["hair"]["interpolated"] == []


@pytest.mark.parametrize(
    "args, message",
    [
        (("--guides", "TURN"), "--guides TURN: only with --frames"),
        (("--frames", "1-3", "--frame", "2"), "--frame and --frames"),
        (("--frames", "1-3", "--turntable", "4"), "--turntable and --frames"),
        (("--frames", "1-3", "--guides", "TURN", "-o", "OUT/a.##.b.##.png"), "one run of #"),
        (("--frames", "0-30", "--guides", "TURN"), "frame 0 is outside the time samples of TURN"),
        (("--frames", "3-1"), "runs backwards"),
        (("--frames", "1-3", "--aov", "depth"), "AOVs (depth) are EXR channels"),
        (("--scheduler", "local"), "--scheduler: only with --frames"),
        (("--frames", "1-3", "--guides", "TURN", "--workers", "2"), "--workers 2: sets the size of a"),
        (("--frames", "1-3", "--guides", "TURN", "--chunk", "0"), "--chunk must be at least 1"),
        (("--frames", "0-3", "--guides", "TURN", "--chunk", "2"), "frame 0 is outside the time samples"),
    ],
)
def test_usage_errors_exit_2_and_write_nothing(head_turn, cli, tmp_path, args, message):
    baked, turn = head_turn
    args = [a.replace("TURN", str(turn)).replace("OUT", str(tmp_path)) for a in args]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "f.####.png")]
    r = cli("preview", baked, *args, "--device", "cpu")
    assert r.exit_code == 2, (r.exit_code, r.stderr)
    assert message.replace("TURN", str(turn)) in r.stderr
    assert not list(tmp_path.glob("*.png"))


def test_posed_file_without_the_guides_is_bad_input(head_turn, cli, tmp_path):
    from pxr import Usd, UsdGeom

    baked, _ = head_turn
    other = tmp_path / "other.usda"
    stage = Usd.Stage.CreateNew(str(other))
    UsdGeom.BasisCurves.Define(stage, "/Elsewhere/curves")
    stage.Save()
    r = cli(
        "preview",
        baked,
        "--guides",
        other,
        "--frames",
        "1-2",
        "-o",
        tmp_path / "f.####.png",
        "--device",
        "cpu",
    )
    assert r.exit_code == 3, r.stderr
    assert "does not hold the guide prims the bake /Groom/hairtool/bake" in r.stderr
    assert not list(tmp_path.glob("*.png"))


def _png_bytes(paths):
    return [Path(p).read_bytes() for p in paths]


def test_farm_chunks_write_the_same_frames_as_one_run(head_turn, cli, tmp_path):
    """preview --frames in chunks (in this process, then on a Dask local cluster of two workers): the
    same PNG bytes as one run, so every chunk shares the automatic camera of the range's first frame."""
    from hairtool import api, farm

    baked, turn = head_turn
    settings = {"resolution": (64, 64), "samples": 1, "shadow_resolution": 128}
    frames = [1, 2, 3, 4, 5]
    one = api.preview_frames(
        baked, tmp_path / "one.####.png", frames, guides=turn, settings=settings, device="cpu"
    )
    want = _png_bytes(one["output"])
    assert len(set(want)) == len(want)  # the hair moves: every frame differs
    parts = farm.preview_frames(
        str(baked), str(tmp_path / "part.####.png"), frames, chunk=2, guides=turn, settings=settings,
        device="cpu",
    )  # fmt: skip
    assert parts["ok"] and [c["frames"] for c in parts["chunks"]] == [[1, 2], [3, 4], [5, 5]]
    assert [f["frame"] for f in parts["frames"]] == frames and parts["workers"] == 1
    assert _png_bytes(parts["output"]) == want
    pytest.importorskip("dask.distributed")
    r = cli(
        "preview", baked, "--guides", turn, "--frames", "1-5", "--chunk", "3", "--scheduler", "local",
        "--workers", "2", "-o", tmp_path / "dask.####.png", "--resolution", "64x64", "--samples", "1",
        "--set", "shadow_resolution=128", "--device", "cpu", "--json",
    )  # fmt: skip
    assert r.exit_code == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["workers"] == 2 and [c["frames"] for c in report["chunks"]] == [[1, 3], [4, 5]]
    assert _png_bytes(report["output"]) == want
    assert all(c["gpu"] is None for c in report["chunks"])  # --device cpu: no GPU chosen


def test_farm_workers_take_the_gpus_in_turn():
    """farm.worker_gpu: a LocalCluster's workers 0, 1, 2, ... take a host's GPUs in turn; other names
    by a stable hash; one GPU (or none) is GPU 0."""
    from hairtool import farm

    assert [farm.worker_gpu(i, 2) for i in range(5)] == [0, 1, 0, 1, 0]
    assert [farm.worker_gpu(str(i), 4) for i in range(6)] == [0, 1, 2, 3, 0, 1]
    assert farm.worker_gpu("tcp://10.0.0.7:4001", 8) == farm.worker_gpu("tcp://10.0.0.7:4001", 8)
    assert 0 <= farm.worker_gpu("tcp://10.0.0.7:4001", 3) < 3
    assert farm.worker_gpu(5, 1) == 0 and farm.worker_gpu("w", 0) == 0
    assert farm._select_worker_gpu("cpu") is None
    assert farm._select_worker_gpu("cuda") is None  # not on a Dask worker: nothing chosen


@pytest.fixture(scope="module")
def head_turn_lod(head_turn, tmp_path_factory):
    """The head turn's rest groom baked with two LOD levels (level 1: half the children), the
    threshold between the automatic camera's distance and the placeholder camera's (see the test)."""
    from hairtool.api import bake

    folder = Path(head_turn[0]).parent
    baked = tmp_path_factory.mktemp("frames_lod") / "baked_lod.usdc"
    levels = [{"fraction": 1.0, "distance": 0.0}, {"fraction": 0.5, "distance": LOD_THRESHOLD}]
    overrides = {"children.count": 1500, "lod": levels}
    bake(folder / "rest.usda", baked, overrides=overrides)
    return baked, head_turn[1]


#: Between the head turn's placeholder camera (read_scene's, framed on the rest guides: 92.37 cm from
#: the posed guides' centre at frame 1) and the automatic camera framed on the posed hair (93.43).
LOD_THRESHOLD = 92.9


def test_first_frame_chooses_its_lod_from_the_framed_camera(head_turn_lod, tmp_path):
    """Every frame, the first too, chooses its LOD level from the automatic camera that frames the
    groom (not from the placeholder camera read_scene made before the hair was interpolated), so frame
    1 of a run is drawn as frame 1 of a farm chunk and as every later frame."""
    from hairtool import api
    from hairtool.lod import plan_levels
    from hairtool.usd.read import read_guide_points
    from hairtool.usd.scene_io import choose_lod, read_scene

    baked, turn = head_turn_lod
    settings = {"resolution": (48, 48), "samples": 1, "shadow_resolution": 64, "lod_blend": False}
    report = api.preview_frames(
        baked, tmp_path / "l.####.png", [1, 2], guides=turn, settings=settings, device="cpu"
    )
    scene, _, info = read_scene(baked, hair="/Groom/hairtool/bake", time=1.0, settings=None)
    (b,) = info["baked"]
    pts = read_guide_points(turn, list(b.guide_paths), [1.0])[0]
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    framed = float(np.linalg.norm(centre - np.asarray(report["camera"]["position"])))
    placeholder = float(np.linalg.norm(centre - scene.camera.position))
    assert placeholder < LOD_THRESHOLD < framed  # the two cameras choose different levels
    want = choose_lod((LOD_THRESHOLD,), framed, 2, blend=False)
    assert want == 1.0
    strands = len(plan_levels(b.bake, b.bake.recipe)[1].children)
    for frame in report["frames"]:
        assert frame["counts"]["strands"] == strands, frame["frame"]  # (frame 1 had level 0's)
        assert frame["lod"] == {"/Groom/hairtool/bake": want}
