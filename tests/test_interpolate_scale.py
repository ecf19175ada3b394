"""Chunked hair output (issue 5, "Scale"): a level of more than ``[output].chunk_children`` children
is written as chunk prims, each in its own layer. Same values as the whole layout, valid USD, read
back by ``hairtool interpolate`` and ``preview``, atomic. (Memory and time: benchmarks, never here.)
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import SAMPLE, usd_validation_errors

from hairtool import api
from hairtool.usd import hair_io

CHILDREN = 5000
CHUNK = 2000  # lod0: chunks of 2000, 2000, 1000; lod1 (1500 children) stays whole
LOD = [
    {"fraction": 1.0, "points": 16, "width_scale": 1.0, "distance": 0.0},
    {"fraction": 0.3, "points": 8, "width_scale": 0.0, "distance": 80.0},
]


def _overrides(chunk: int) -> dict:
    return {"children.count": CHILDREN, "children.seed": 5, "output.chunk_children": chunk, "lod": LOD}


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    """(chunked output, whole output) of the same bake."""
    folder = tmp_path_factory.mktemp("scale")
    chunked, whole = folder / "chunked.usdc", folder / "whole.usdc"
    report = api.bake(SAMPLE, chunked, overrides=_overrides(CHUNK))
    assert report.counts["hair_layers"] == 3
    assert api.bake(SAMPLE, whole, overrides=_overrides(100_000)).counts["hair_layers"] == 0
    return chunked, whole


def _level(path, level: int, time=None) -> dict[str, np.ndarray]:
    """Points, widths, counts and every primvar of one level, chunks concatenated in order."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    prims = hair_io.level_curve_prims(stage.GetPrimAtPath(f"/Groom/hairtool/hair/lod{level}"))
    assert prims
    code = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    parts: dict[str, list] = {}
    for prim in prims:
        curves = UsdGeom.BasisCurves(prim)
        values = {
            "points": curves.GetPointsAttr().Get(code),
            "widths": curves.GetWidthsAttr().Get(),
            "counts": curves.GetCurveVertexCountsAttr().Get(),
        }
        for pv in UsdGeom.PrimvarsAPI(prim).GetAuthoredPrimvars():
            assert pv.GetInterpolation() == "uniform"
            values[pv.GetPrimvarName()] = pv.Get()
        assert (curves.GetTypeAttr().Get(), curves.GetBasisAttr().Get(), curves.GetWrapAttr().Get()) == (
            "cubic",
            "bspline",
            "pinned",
        )
        for name, value in values.items():
            parts.setdefault(name, []).append(np.asarray(value))
    return {name: np.concatenate(chunks) for name, chunks in parts.items()}


def _generation(output):
    """The one generation folder ``OUT_data/<hash>/`` of an output."""
    data = output.parent / f"{output.stem}_data"
    (name,) = os.listdir(data)
    return data / name


def _assert_same_hair(a, b, levels=(0, 1), times=(None,)) -> None:
    for level in levels:
        for t in times:
            got, want = _level(a, level, t), _level(b, level, t)
            assert sorted(got) == sorted(want)
            for name in want:
                np.testing.assert_array_equal(got[name], want[name], err_msg=f"lod{level} {name} t={t}")


def test_chunked_layout_and_files(bakes):
    from pxr import Usd, UsdGeom

    chunked, _ = bakes
    stage = Usd.Stage.Open(str(chunked))
    lod0 = stage.GetPrimAtPath("/Groom/hairtool/hair/lod0")
    assert lod0.GetTypeName() == "Xform"
    chunks = hair_io.level_curve_prims(lod0)
    assert [c.GetName() for c in chunks] == ["chunk0000", "chunk0001", "chunk0002"]
    assert [len(UsdGeom.BasisCurves(c).GetCurveVertexCountsAttr().Get()) for c in chunks] == [
        2000,
        2000,
        1000,
    ]
    assert all(c.HasAuthoredPayloads() for c in chunks)
    assert stage.GetPrimAtPath("/Groom/hairtool/hair/lod1").IsA(UsdGeom.BasisCurves)  # 1500 <= CHUNK: whole
    folder = chunked.parent
    assert sorted(os.listdir(_generation(chunked))) == sorted(
        [f"lod0_chunk000{k}.usdc" for k in range(3)] + ["combination.exr", "density.exr"]
    )
    assert not [n for n in os.listdir(folder) if n.startswith(".")]  # no temporary file or folder left
    # the output layer itself holds no hair: the chunks' points are only in their layers
    unloaded = Usd.Stage.Open(str(chunked), Usd.Stage.LoadNone)
    stub = UsdGeom.BasisCurves(unloaded.GetPrimAtPath("/Groom/hairtool/hair/lod0/chunk0001"))
    assert stub.GetPointsAttr().Get() is None and stub.GetExtentAttr().Get() is not None
    loaded = UsdGeom.BasisCurves(chunks[1]).GetExtentAttr().Get()
    np.testing.assert_array_equal(np.asarray(stub.GetExtentAttr().Get()), np.asarray(loaded))


def test_chunked_bake_matches_whole_bake(bakes):
    _assert_same_hair(*bakes)


def test_chunked_output_validates(bakes):
    chunked, _ = bakes
    assert usd_validation_errors(chunked) == []
    for name in sorted(os.listdir(_generation(chunked))):
        if name.endswith(".usdc"):
            assert usd_validation_errors(_generation(chunked) / name) == []


def test_interpolate_reads_chunked_bake_and_writes_chunked(bakes, cli, tmp_path):
    chunked, whole = bakes
    out = tmp_path / "again.usdc"
    r = cli("interpolate", chunked, "-o", out, "--json")
    assert r.exit_code == 0, r.stderr
    payload = json.loads(r.stdout)
    assert payload["counts"]["hair_layers"] == 3
    assert "/Groom/hairtool/hair/lod0/chunk0002" in payload["prims"]["written"]
    _assert_same_hair(out, whole)  # the rest pose again: the bake's own hair
    assert usd_validation_errors(out) == []


def test_interpolate_animated_chunked_matches_whole(bakes, cli, tmp_path):
    from conftest import REPO
    from pxr import Usd, UsdGeom

    from hairtool.usd import read_groom, write_groom

    chunked, whole = bakes
    import importlib.util

    spec = importlib.util.spec_from_file_location("make", REPO / "sample_assets" / "make_sample_groom.py")
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    groom, _ = read_groom(SAMPLE)
    posed = tmp_path / "posed.usdc"
    write_groom(posed, groom, points_by_time=make.build_head_turn_animation(groom, frames=3))
    outs = []
    for baked in (chunked, whole):
        out = tmp_path / f"anim_{baked.stem}.usdc"
        assert cli("interpolate", baked, "--guides", posed, "-o", out).exit_code == 0
        outs.append(out)
    _assert_same_hair(*outs, times=(1.0, 3.0))
    # the stub's extent (in the output layer) is time-sampled like the chunk's own
    stage = Usd.Stage.Open(str(outs[0]), Usd.Stage.LoadNone)
    extent = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hairtool/hair/lod0/chunk0000")).GetExtentAttr()
    assert list(extent.GetTimeSamples()) == [1.0, 2.0, 3.0]
    assert usd_validation_errors(outs[0]) == []


@pytest.mark.parametrize("level", [0, 1])
def test_preview_renders_chunked_like_whole(bakes, cli, tmp_path, level):
    reports, images = [], []
    for baked in bakes:
        # a fixed camera: automatic framing would use the chunks' extents, whose width padding is
        # each chunk's own (tighter than the whole level's), so the framing would differ a little
        scene = baked.parent / f"{baked.stem}_scene.usda"
        scene.write_text(
            "#usda 1.0\n"
            f'(\n    subLayers = [@./{baked.name}@]\n    upAxis = "Y"\n    metersPerUnit = 0.01\n)\n'
            'def Camera "Cam"\n{\n    double3 xformOp:translate = (0, 155, 140)\n'
            '    uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n'
        )
        image = tmp_path / f"{baked.stem}.png"
        args = ("--camera", "/Cam", "--resolution", "64x48", "--set", f"lod={level}", "--json")
        r = cli("preview", scene, "-o", image, *args)
        assert r.exit_code == 0, r.stderr
        reports.append(json.loads(r.stdout))
        images.append(image.read_bytes())
    chunked, whole = reports
    if level == 0:
        assert chunked["hair"]["prims"] == [f"/Groom/hairtool/hair/lod0/chunk000{k}" for k in range(3)]
    else:
        assert chunked["hair"]["prims"] == whole["hair"]["prims"] == ["/Groom/hairtool/hair/lod1"]
    assert chunked["counts"]["strands"] == whole["counts"]["strands"] == (CHILDREN if level == 0 else 1500)
    assert images[0] == images[1]  # the same strands in the same order: the same image


def _snapshot(folder) -> dict[str, bytes]:
    out = {}
    for base, _, files in os.walk(folder):
        for name in files:
            full = os.path.join(base, name)
            with open(full, "rb") as f:
                out[os.path.relpath(full, folder)] = f.read()
    return out


def _fail_on_second_chunk(monkeypatch):
    original, calls = hair_io._write_chunk_layer, []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("injected failure while writing chunk 1")
        return original(*args, **kwargs)

    monkeypatch.setattr(hair_io, "_write_chunk_layer", failing)


def test_failure_mid_write_leaves_no_output(tmp_path, monkeypatch):
    _fail_on_second_chunk(monkeypatch)
    out = tmp_path / "groom.usdc"
    with pytest.raises(RuntimeError, match="injected"):
        api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    assert os.listdir(tmp_path) == []  # no layer, no map, no temporary


def test_failure_mid_write_keeps_the_previous_output(tmp_path, monkeypatch):
    out = tmp_path / "groom.usdc"
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    before = _snapshot(tmp_path)
    _fail_on_second_chunk(monkeypatch)
    with pytest.raises(RuntimeError, match="injected"):
        api.bake(SAMPLE, out, overrides={**_overrides(CHUNK), "children.seed": 6})
    assert _snapshot(tmp_path) == before  # every file, maps included, byte for byte


def test_failure_at_the_last_rename_keeps_the_previous_output(tmp_path, monkeypatch):
    from hairtool.usd import output as output_module

    out = tmp_path / "groom.usdc"
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    before = _snapshot(tmp_path)
    replace = os.replace

    def failing_replace(src, dst):  # the new generation is in OUT_data/, the layer fails to land
        if str(dst) == str(out):
            raise OSError("injected failure renaming the layer")
        replace(src, dst)

    monkeypatch.setattr(output_module.os, "replace", failing_replace)
    with pytest.raises(OSError, match="injected"):
        api.bake(SAMPLE, out, overrides={**_overrides(CHUNK), "children.seed": 6})
    monkeypatch.undo()
    assert _snapshot(tmp_path) == before


def test_failure_moving_the_new_generation_in_keeps_the_previous_output(tmp_path, monkeypatch):
    from hairtool.usd import output as output_module

    out = tmp_path / "groom.usdc"
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    before = _snapshot(tmp_path)
    rename = os.rename

    def failing_rename(src, dst):
        if str(src).endswith(".staging"):
            raise OSError("injected rename failure")
        rename(src, dst)

    monkeypatch.setattr(output_module.os, "rename", failing_rename)
    with pytest.raises(OSError, match="injected"):
        api.bake(SAMPLE, out, overrides={**_overrides(CHUNK), "children.seed": 6})
    monkeypatch.undo()
    assert _snapshot(tmp_path) == before


def test_same_bake_twice_gives_the_same_bytes(tmp_path):
    out = tmp_path / "groom.usdc"
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    first = _snapshot(tmp_path)
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    assert _snapshot(tmp_path) == first  # same generation (a hash of the companions), same layer


def test_whole_output_removes_the_old_chunks(tmp_path):
    out = tmp_path / "groom.usdc"
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    assert any(n.endswith(".usdc") for n in os.listdir(_generation(out)))
    api.bake(SAMPLE, out, overrides=_overrides(100_000))
    assert sorted(os.listdir(_generation(out))) == ["combination.exr", "density.exr"]  # one generation
    assert usd_validation_errors(out) == []


def test_other_files_in_the_data_folder_are_left_alone(tmp_path):
    out = tmp_path / "groom.usdc"
    (tmp_path / "groom_data").mkdir()
    (tmp_path / "groom_data" / "notes.txt").write_text("mine")
    api.bake(SAMPLE, out, overrides=_overrides(CHUNK))
    api.bake(SAMPLE, out, overrides={**_overrides(CHUNK), "children.seed": 6})
    assert (tmp_path / "groom_data" / "notes.txt").read_text() == "mine"
    assert len(os.listdir(tmp_path / "groom_data")) == 2  # the notes and one generation


def test_inspect_reads_a_chunked_level_as_one(bakes, cli, tmp_path):
    from hairtool.usd.inspect_io import read_inspect_data

    chunked, whole = bakes
    outs = []
    for baked in bakes:  # `hairtool interpolate` output: hair but no bake, so guides are "the rest"
        out = tmp_path / f"re_{baked.stem}.usdc"
        assert cli("interpolate", baked, "-o", out).exit_code == 0
        outs.append(out)
    for a, b in ((chunked, whole), tuple(outs)):
        got, want = read_inspect_data(a), read_inspect_data(b)
        assert got.hair_paths == want.hair_paths == ("/Groom/hairtool/hair/lod0", "/Groom/hairtool/hair/lod1")
        assert list(got.guides.group_names) == list(want.guides.group_names)
        for g, w in zip(got.hair, want.hair, strict=True):
            np.testing.assert_array_equal(g.points, w.points)
            np.testing.assert_array_equal(g.counts, w.counts)
