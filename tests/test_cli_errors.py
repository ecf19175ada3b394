"""A new user's mistakes (issue 16): one line on stderr naming the thing, a documented exit code, no
traceback, nothing written where it fails."""

from __future__ import annotations

import json
import shutil

import pytest
from conftest import SAMPLE

from hairtool import api


def _one_line(result) -> str:
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.startswith("hairtool:")]
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def composed_bake(tmp_path_factory):
    """A bake composed over a copy of the sample (so the copy can be changed after the bake)."""
    folder = tmp_path_factory.mktemp("errors")
    groom = folder / "groom.usda"
    shutil.copy(SAMPLE, groom)
    out = folder / "baked.usdc"
    api.bake(groom, out, overrides={"children.count": 400})
    return groom, out


def test_an_unwritable_path_is_exit_2_in_one_line(cli, tmp_path):
    """A path below a file (the same OSError as a read-only folder, and one root cannot bypass)."""
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    for args in (
        ("bake", SAMPLE, "-o", blocker / "o.usdc", "--children", "200"),
        ("convert", SAMPLE, "-o", blocker / "o.usda"),
    ):
        r = cli(*args, "-q")
        assert r.exit_code == 2, (args, r.stderr)
        assert str(blocker) in _one_line(r)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


def test_interpolate_on_a_bake_whose_guides_changed_is_exit_3_naming_both(cli, composed_bake, tmp_path):
    from pxr import Usd, UsdGeom

    groom, baked = composed_bake
    original = groom.read_bytes()
    try:
        stage = Usd.Stage.Open(str(groom))
        curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/guides/left"))
        counts = list(curves.GetCurveVertexCountsAttr().Get())
        points = list(curves.GetPointsAttr().Get())
        curves.GetCurveVertexCountsAttr().Set(counts[:-3])
        curves.GetPointsAttr().Set(points[: sum(counts[:-3])])
        widths = curves.GetWidthsAttr().Get()
        if widths is not None:
            curves.GetWidthsAttr().Set(list(widths)[: sum(counts[:-3])])
        stage.Save()
        r = cli("interpolate", baked, "-o", tmp_path / "i.usdc")
        assert r.exit_code == 3, r.stderr
        line = _one_line(r)
        assert "/Groom/hairtool/bake" in line and "/Groom/guides/left" in line
        assert not (tmp_path / "i.usdc").exists()
    finally:
        groom.write_bytes(original)
        from pxr import Sdf

        layer = Sdf.Layer.Find(str(groom))  # in-process: USD keeps the edited layer in its registry
        if layer:
            layer.Reload(force=True)


def test_frames_outside_the_animation_are_exit_2(cli, composed_bake, tmp_path):
    from hairtool.sample import build_head_turn_animation
    from hairtool.usd import read_groom, write_groom

    groom_path, baked = composed_bake
    groom, _ = read_groom(groom_path)
    anim = tmp_path / "anim.usdc"
    write_groom(anim, groom, points_by_time=build_head_turn_animation(groom, frames=4))
    r = cli("interpolate", baked, "--guides", anim, "--frames", "1001-1010", "-o", tmp_path / "o.usda")
    assert r.exit_code == 2, r.stderr
    line = _one_line(r)
    assert "--frames 1001" in line and "1 to 4" in line
    assert not (tmp_path / "o.usda").exists() and not (tmp_path / "o_clips").exists()
    r = cli("interpolate", baked, "--guides", groom_path, "--frames", "1-3", "-o", tmp_path / "o.usda")
    assert r.exit_code == 2 and "no time samples" in _one_line(r)


def test_the_bake_reports_its_wall_time_once(cli, tmp_path):
    r = cli("bake", SAMPLE, "-o", tmp_path / "o.usdc", "--children", "300", "--json")
    timings = json.loads(r.stdout)["timings"]
    top = sum(v for k, v in timings.items() if "." not in k and k != "total")
    assert timings["total"] >= top * 0.99  # the stages are parts of the total, not added twice
    assert sum(v for k, v in timings.items() if k.startswith("bake.")) <= timings["bake"] * 1.01


def test_posed_guides_without_the_baked_prims_are_exit_3_naming_them(cli, composed_bake, tmp_path):
    _, baked = composed_bake
    other = tmp_path / "other.usda"
    other.write_text(
        '#usda 1.0\ndef BasisCurves "curves" {\n int[] curveVertexCounts = [2]\n'
        " point3f[] points = [(0,0,0), (0,1,0)]\n}\n"
    )
    r = cli("interpolate", baked, "--guides", other, "-o", tmp_path / "o.usdc")
    assert r.exit_code == 3
    line = _one_line(r)
    assert str(other) in line and "/Groom/guides/left" in line and "--guides /Groom" not in line


def test_a_convert_output_that_cannot_be_written_is_exit_2_before_reading(cli, tmp_path, monkeypatch):
    from hairtool.usd import output

    real = output.os.access
    monkeypatch.setattr(output.os, "access", lambda p, m: False if str(p) == str(tmp_path) else real(p, m))
    r = cli("convert", SAMPLE, "-o", tmp_path / "o.usda", "-q")
    assert r.exit_code == 2 and "permission denied" in _one_line(r)
    r = cli("convert", SAMPLE, "-o", tmp_path / "o.abc")
    assert r.exit_code == 2 and ".usda" in _one_line(r)
    assert list(tmp_path.iterdir()) == []


def test_a_preview_image_path_that_cannot_be_written_is_exit_2_before_rendering(cli, tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    for out, says in ((blocker / "x.png", "is a file"), (tmp_path / "x.abc", ".png, .exr")):
        r = cli("preview", SAMPLE, "-o", out, "--resolution", "32x24")
        assert r.exit_code == 2 and says in _one_line(r)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]


# ------------------------------------------------------------------------------ found by a new user's pass


def test_flags_that_would_do_nothing_are_exit_2(cli, composed_bake, tmp_path):
    _, baked = composed_bake
    out = tmp_path / "o.usdc"
    for args, says in (
        (("interpolate", baked, "-o", out, "--resume"), "only with --frames"),
        (("interpolate", baked, "-o", out, "--chunk", "4"), "only with --frames"),
        (("interpolate", baked, "-o", out, "--scheduler", "local"), "only with --frames"),
        (("bake", SAMPLE, "-o", out, "--workers", "4"), "--scheduler local"),
        (("bake", SAMPLE, "-o", out, "--scheduler", "local"), "several grooms"),
        (("bake", SAMPLE, "-o", out, "--children", "100", "--set", "children.count=abc"), "give one"),
        (("bake", str(tmp_path / "nomatch" / "*.usda"), SAMPLE, "-o", tmp_path / "d"), "matches no file"),
    ):
        r = cli(*args)
        assert r.exit_code == 2, (args, r.stderr)
        assert says in _one_line(r), (args, r.stderr)
    assert list(tmp_path.iterdir()) == []


def test_baking_a_bake_output_says_so(cli, composed_bake, tmp_path):
    _, baked = composed_bake
    r = cli("bake", baked, "-o", tmp_path / "o.usdc")
    assert r.exit_code == 2
    line = _one_line(r)
    assert "is a bake output" in line and "groom.usda" in line and "hairtool interpolate" in line


def test_preview_levels_window_sizes_and_memory_are_checked(cli, composed_bake, tmp_path, monkeypatch):
    from hairtool.preview import render

    _, baked = composed_bake
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--set", "lod=9", "--resolution", "32x24")
    assert r.exit_code == 2 and "--set lod 9" in _one_line(r)
    r = cli("inspect", baked, "--window-size", "0x0", "--screenshot", tmp_path / "i.png")
    assert r.exit_code == 2 and "--window-size" in _one_line(r)
    monkeypatch.setattr(render, "BYTES_PER_SAMPLE", 2**40)  # as if the image were far too large
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--resolution", "64x48")
    assert r.exit_code == 2 and "GiB" in _one_line(r)
    assert list(tmp_path.iterdir()) == []


def test_bench_with_a_missing_groom_makes_no_folder(cli, tmp_path):
    r = cli("bench", tmp_path / "nothere.usda", "--out", tmp_path / "report")
    assert r.exit_code == 3 and "nothere.usda" in _one_line(r)
    assert list(tmp_path.iterdir()) == []


def test_preview_prims_named_by_a_flag_are_exit_2_with_near_matches(cli, composed_bake, tmp_path):
    _, baked = composed_bake
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--hair", "/Groom/hairtol")
    assert r.exit_code == 2 and "did you mean /Groom/hairtool?" in _one_line(r)
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--camera", "/Cam")
    assert r.exit_code == 2 and "--camera /Cam" in _one_line(r)


def test_a_backwards_frame_range_says_so(cli, composed_bake, tmp_path):
    groom, baked = composed_bake
    r = cli("interpolate", baked, "--guides", groom, "--frames", "12-1", "-o", tmp_path / "o.usda")
    assert r.exit_code == 2 and "runs backwards" in _one_line(r)


def test_json_answers_a_flag_click_rejects_with_json(cli, tmp_path):
    r = cli("bake", SAMPLE, "-o", tmp_path / "o.usdc", "--children", "abc", "--json")
    assert r.exit_code == 2
    payload = json.loads(r.stdout)
    assert payload["ok"] is False and payload["exit_code"] == 2 and "--children" in payload["error"]
