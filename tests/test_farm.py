"""Farm scale: frame chunks on Dask distributed (a 2-worker LocalCluster on loopback) and in-process."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import SAMPLE, sample_module
from pxr import Usd, UsdGeom

from hairtool import farm


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from hairtool import api
    from hairtool.usd import read_groom, write_groom

    folder = tmp_path_factory.mktemp("farm")
    groom, _ = read_groom(SAMPLE)
    frames = sample_module().build_head_turn_animation(groom, frames=6)
    posed = folder / "anim.usdc"
    write_groom(posed, groom, points_by_time=frames)
    baked = folder / "baked.usdc"
    api.bake(SAMPLE, baked, overrides={"children.count": 300})
    reference = folder / "reference.usdc"
    api.interpolate(baked, reference, posed)  # in one piece, no chunks
    return folder, baked, posed, reference


def _points(path, t):
    stage = Usd.Stage.Open(str(path))
    return np.asarray(
        UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hairtool/hair/lod0")).GetPointsAttr().Get(t)
    )


def test_parse_frames():
    assert farm.parse_frames("1001-1004") == [1001.0, 1002.0, 1003.0, 1004.0]
    assert farm.parse_frames("1-9x4") == [1.0, 5.0, 9.0]
    assert farm.parse_frames("3,1,2") == [1.0, 2.0, 3.0]
    with pytest.raises(farm.UsageError):
        farm.parse_frames("9-1")


def test_in_process_chunks_stitch_into_every_frame(scene, tmp_path):
    _, baked, posed, reference = scene
    out = tmp_path / "out.usda"
    report = farm.interpolate_frames(str(baked), str(posed), str(out), [1, 2, 3, 4, 5, 6], chunk=4)
    assert report.ok and [c["chunk"] for c in report.chunks] == [0, 1] and report.workers == 1
    stage = Usd.Stage.Open(str(out))
    assert stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == 6
    for t in range(1, 7):  # plays every frame, equal to the one-piece interpolation
        np.testing.assert_array_equal(_points(out, t), _points(reference, t))


def test_distributed_matches_in_process_bytes_and_resume(scene, tmp_path):
    pytest.importorskip("dask.distributed")
    _, baked, posed, _ = scene
    local = tmp_path / "local.usda"
    dist = tmp_path / "dist.usda"
    frames = [1, 2, 3, 4, 5, 6]
    farm.interpolate_frames(str(baked), str(posed), str(local), frames, chunk=2)
    report = farm.interpolate_frames(
        str(baked), str(posed), str(dist), frames, chunk=2, scheduler="local", workers=2, fail_frames=()
    )
    assert report.ok and report.workers == 2 and len(report.chunks) == 3
    for c_local, c_dist in zip(
        farm.plan_chunks(frames, 2, str(local)), farm.plan_chunks(frames, 2, str(dist))
    ):
        assert open(c_local.layer, "rb").read() == open(c_dist.layer, "rb").read()
    # resume: only the missing chunk runs again
    missing = farm.plan_chunks(frames, 2, str(dist))[1].layer
    os.unlink(missing)
    again = farm.interpolate_frames(str(baked), str(posed), str(dist), frames, chunk=2, resume=True)
    assert again.skipped == [0, 2] and [c["chunk"] for c in again.chunks] == [1]
    for t in frames:
        np.testing.assert_array_equal(_points(dist, t), _points(local, t))


def test_failing_task_is_retried_then_reported_and_nothing_is_stitched(scene, tmp_path):
    _, baked, posed, _ = scene
    out = tmp_path / "out.usda"
    report = farm.interpolate_frames(str(baked), str(posed), str(out), [1, 2, 3, 4], chunk=2, fail_frames=[3])
    assert not report.ok and [f["chunk"] for f in report.failed] == [1]
    assert "injected failure" in report.failed[0]["error"]
    assert not out.exists()  # a run with a missing chunk is never stitched into a finished-looking file
    assert os.path.exists(farm.plan_chunks([1, 2, 3, 4], 2, str(out))[0].layer)


def test_cli_frames_and_many_grooms(cli, scene, tmp_path):
    _, baked, posed, _ = scene
    out = tmp_path / "cli.usda"
    r = cli("interpolate", baked, "--guides", posed, "--frames", "1-6", "--chunk", "3", "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    payload = json.loads(r.stdout)
    assert payload["ok"] and len(payload["chunks"]) == 2
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\ndef Xform "Groom" {}\n')
    r = cli("bake", SAMPLE, bad, "-o", tmp_path / "many", "--children", "100", "--json")
    assert r.exit_code == 3
    payload = json.loads(r.stdout)
    assert len(payload["chunks"]) == 1 and len(payload["failed"]) == 1
    assert "holds no BasisCurves" in payload["failed"][0]["error"]
    assert (tmp_path / "many" / "sample_groom.usdc").exists()
