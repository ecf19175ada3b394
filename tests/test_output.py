"""Outputs that lose nothing (issue 15): a bake composes over its input, never collides with an input
prim, lands as one set even when killed, and is read back in both forms (composed and --flatten)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from conftest import ASSET_GROOMS, REPO, SAMPLE, asset_path, usd_validation_errors

import hairtool.usd  # noqa: F401  (registers the schemas before pxr builds its registry)
from hairtool import api
from hairtool.errors import UsageError

# ------------------------------------------------------------------------------ stage comparison


def _same_value(a, b) -> bool:
    from pxr import Sdf

    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, Sdf.AssetPath) and isinstance(b, Sdf.AssetPath):
        return a.path == b.path  # as authored (the resolved paths differ by folder)
    try:
        return bool(a == b)
    except (TypeError, ValueError):
        return np.array_equal(np.asarray(a), np.asarray(b))


def _differences(source, composed, allowed_new_purpose=()) -> list[str]:
    """Every way an input stage's prims, properties and metadata are not in ``composed`` as authored.

    ``allowed_new_purpose``: prims where the output may author ``purpose`` (the guides) where the
    input leaves it unauthored.
    """
    from pxr import Usd

    out = []
    for prim in source.TraverseAll():
        path = prim.GetPath()
        other = composed.GetPrimAtPath(path)
        if not other:
            out.append(f"{path}: missing")
            continue
        if prim.GetTypeName() != other.GetTypeName() or prim.GetSpecifier() != other.GetSpecifier():
            out.append(f"{path}: type or specifier changed")
        if prim.GetAppliedSchemas() != other.GetAppliedSchemas():
            out.append(f"{path}: applied schemas changed")
        for key, value in prim.GetAllAuthoredMetadata().items():
            if key not in ("specifier", "typeName") and not _same_value(value, other.GetMetadata(key)):
                out.append(f"{path}: metadata {key} changed")
        for attr in prim.GetAuthoredAttributes():
            name = attr.GetName()
            twin = other.GetAttribute(name)
            if not twin:
                out.append(f"{path}.{name}: missing")
                continue
            if attr.GetTypeName() != twin.GetTypeName():
                out.append(f"{path}.{name}: type changed")
            for key, value in attr.GetAllAuthoredMetadata().items():
                if not _same_value(value, twin.GetMetadata(key)):
                    out.append(f"{path}.{name}: metadata {key} changed")
            times = attr.GetTimeSamples()
            if list(times) != list(twin.GetTimeSamples()):
                out.append(f"{path}.{name}: time samples changed")
            for t in [Usd.TimeCode.Default(), *times]:
                if not _same_value(attr.Get(t), twin.Get(t)):
                    out.append(f"{path}.{name}: value at {t} changed")
                    break
        for rel in prim.GetAuthoredRelationships():
            twin = other.GetRelationship(rel.GetName())
            if not twin or rel.GetTargets() != twin.GetTargets():
                out.append(f"{path}.{rel.GetName()}: targets changed")
        if str(path) not in allowed_new_purpose:
            a, b = prim.GetAttribute("purpose"), other.GetAttribute("purpose")
            if a and b and a.Get() != b.Get():
                out.append(f"{path}.purpose: changed")
    for key in ("upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond"):
        if source.GetRootLayer().pseudoRoot.HasInfo(key) and not _same_value(
            source.GetMetadata(key), composed.GetMetadata(key)
        ):
            out.append(f"stage metadata {key} changed")
    return out


def _bake(groom, out, guides=(), scalp=(), **kwargs) -> api.Report:
    overrides = {"children.count": 1200, "children.seed": 3, **kwargs.pop("overrides", {})}
    return api.bake(groom, out, guides, scalp, overrides=overrides, **kwargs)


def _check_composed(source_path, out, guides) -> None:
    from pxr import Usd, UsdGeom

    source, composed = Usd.Stage.Open(str(source_path)), Usd.Stage.Open(str(out))
    assert not composed.GetCompositionErrors()
    assert _differences(source, composed, allowed_new_purpose=guides) == []
    hair = UsdGeom.BasisCurves(composed.GetPrimAtPath(f"{_root(composed)}/hair/lod0"))
    assert hair and len(hair.GetCurveVertexCountsAttr().Get()) == 1200
    for g in guides:  # guides get USD's purpose for them, unless the artist set one
        if not UsdGeom.Imageable(source.GetPrimAtPath(g)).GetPurposeAttr().HasAuthoredValue():
            assert UsdGeom.Imageable(composed.GetPrimAtPath(g)).ComputePurpose() == "guide"
    # the output layer itself holds only additions: overs on input prims, hairtool's prim new
    layer = composed.GetRootLayer()
    assert list(layer.subLayerPaths) and layer.subLayerPaths[0].startswith(("./", "../"))
    for spec_path in _spec_paths(layer):
        in_input = source.GetPrimAtPath(spec_path)
        spec = layer.GetPrimAtPath(spec_path)
        if in_input and not str(spec_path).startswith(_root(composed)):
            from pxr import Sdf

            assert spec.specifier == Sdf.SpecifierOver, spec_path
            for prop in spec.properties:  # only attributes the input does not author
                authored = in_input.GetProperty(prop.name)
                assert not (authored and authored.IsAuthored()) or prop.name == "purpose", (
                    spec_path,
                    prop.name,
                )
    assert usd_validation_errors(out) == []


def _root(stage) -> str:
    bake = next(p for p in stage.Traverse() if p.HasAPI("HairtoolBakeAPI"))
    return str(bake.GetPath().GetParentPath())


def _spec_paths(layer) -> list:
    paths = []
    layer.Traverse("/", lambda p: paths.append(p) if p.IsPrimPath() else None)
    return paths


# ------------------------------------------------------------------------------ the sample and real assets


def test_sample_bake_composes_over_its_input(tmp_path):
    from pxr import Sdf, Usd

    out = tmp_path / "out" / "baked.usdc"
    report = _bake(SAMPLE, out)
    guides = report.guides
    _check_composed(SAMPLE, out, guides)
    # the output's own layer is small: the input is not copied into it
    stage = Usd.Stage.Open(str(out))
    layer = stage.GetRootLayer()
    for path in ("/Groom/scalp", guides[0]):
        assert "points" not in [p.name for p in layer.GetPrimAtPath(Sdf.Path(path)).properties]


@pytest.mark.parametrize("name", sorted(ASSET_GROOMS))
def test_real_asset_bake_composes_over_its_input(name, tmp_path):
    path = asset_path(name)
    _, guides, scalp = ASSET_GROOMS[name]
    out = tmp_path / f"{name}.usdc"
    report = _bake(path, out, guides, scalp)
    _check_composed(path, out, report.guides)
    flat = tmp_path / "flat" / f"{name}.usdc"  # same name, same depth: the same asset paths
    _bake(path, flat, guides, scalp, flatten=True)
    _check_flat_matches(out, flat)


def _check_flat_matches(composed_path, flat_path) -> None:
    """--flatten: one layer, no sublayer, the same composed stage (both ways)."""
    from pxr import Usd

    composed, flat = Usd.Stage.Open(str(composed_path)), Usd.Stage.Open(str(flat_path))
    assert list(flat.GetRootLayer().subLayerPaths) == []
    assert _differences(composed, flat) == [] and _differences(flat, composed) == []
    assert usd_validation_errors(flat_path) == []


def test_testhair1_keeps_its_guides_and_inspects(tmp_path, cli):
    """Guides at /Groom/hair: the hair goes to hairtool's prim, the 10,027 guides stay."""
    from pxr import Usd, UsdGeom

    path = asset_path("tressfx_testhair1")
    out = tmp_path / "out.usdc"
    r = cli("bake", path, "-o", out, "--children", "2000")
    assert r.exit_code == 0, r.stderr
    stage = Usd.Stage.Open(str(out))
    guides = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hair"))
    assert len(guides.GetCurveVertexCountsAttr().Get()) == 10027
    assert stage.GetPrimAtPath("/Groom/hairtool/hair/lod0").IsA(UsdGeom.BasisCurves)
    shot = tmp_path / "a.png"
    r = cli("inspect", out, "--show", "scalp", "--screenshot", shot)
    assert r.exit_code in (0, 3), r.stderr  # 3 only where the viz extra is missing
    if r.exit_code == 3:
        assert "viz" in r.stderr
    else:
        assert shot.exists()


def test_ponytail_keeps_its_bands_and_warns_of_the_tail(tmp_path, cli):
    from pxr import Usd

    path = asset_path("tressfx_ponytail")
    out = tmp_path / "out.usdc"
    r = cli("bake", path, "--scalp", "/Groom/head", "-o", out, "--children", "4000", "--json")
    assert r.exit_code == 0, r.stderr
    payload = json.loads(r.stdout)
    warned = [f for f in payload["findings"] if f["rule"] == "group-without-children"]
    assert [f["prim"] for f in warned] == ["/Groom/hair/tail"]
    stage = Usd.Stage.Open(str(out))
    assert [c.GetName() for c in stage.GetPrimAtPath("/Groom/hair").GetChildren()] == [
        "front_top",
        "side",
        "back",
        "tail",
    ]
    for band in ("/Groom/hairBand1", "/Groom/hairBand2", "/Groom/hairBand3"):
        assert stage.GetPrimAtPath(band).IsA("Mesh")
    r = cli(
        "bake",
        path,
        "--scalp",
        "/Groom/head",
        "-o",
        tmp_path / "strict.usdc",
        "--children",
        "4000",
        "--strict",
    )
    assert r.exit_code == 3 and "/Groom/hair/tail" in r.stderr  # its roots are off the head too
    assert not (tmp_path / "strict.usdc").exists()


def test_a_group_without_children_fails_under_strict(tmp_path, monkeypatch):
    """The bake's own warning (not the reader's) stops a --strict bake, with nothing written."""
    from types import SimpleNamespace

    from hairtool.errors import InputError
    from hairtool.usd import read_groom

    groom, _ = read_groom(SAMPLE)
    only_first = SimpleNamespace(group=np.zeros(10, np.int32))  # every child in group 0
    (finding,) = api._empty_groups(str(SAMPLE), groom, only_first)
    assert finding.prim == groom.guides.group_names[1] and finding.severity == "warning"
    monkeypatch.setattr(api, "_empty_groups", lambda file, groom, baked: [finding])
    with pytest.raises(InputError, match="got no children"):
        api.bake(SAMPLE, tmp_path / "o.usdc", overrides={"children.count": 300}, strict=True)
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------------ collisions and paths


def test_a_hair_path_that_exists_in_the_input_is_exit_2(cli, tmp_path):
    out = tmp_path / "o.usdc"
    r = cli("bake", SAMPLE, "-o", out, "--children", "300", "--set", "output.prim='/Groom/guides'")
    assert r.exit_code == 2 and "/Groom/guides" in r.stderr and "exists in the input" in r.stderr
    assert os.listdir(tmp_path) == []
    # a bake output baked again collides with its own hairtool prim
    assert cli("bake", SAMPLE, "-o", out, "--children", "300").exit_code == 0
    r = cli("bake", out, "-o", tmp_path / "again.usdc", "--children", "300", "--guides", "/Groom/guides")
    assert r.exit_code == 2 and "/Groom/hairtool" in r.stderr
    assert not (tmp_path / "again.usdc").exists()


def test_output_prim_is_settable(tmp_path):
    from pxr import Usd, UsdGeom

    out = tmp_path / "o.usdc"
    _bake(SAMPLE, out, overrides={"output.prim": "/Fx/hairOutput"})
    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath("/Fx/hairOutput/hair/lod0").IsA(UsdGeom.BasisCurves)
    assert stage.GetPrimAtPath("/Fx/hairOutput/bake").HasAPI("HairtoolBakeAPI")
    assert usd_validation_errors(out) == []


@pytest.mark.parametrize("name", ["out/bear.abc", "out", "out/"])
def test_a_wrong_output_path_is_exit_2_before_any_work(cli, tmp_path, name):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "bear_density.exr").write_bytes(b"an earlier good bake")
    r = cli("bake", SAMPLE, "-o", tmp_path / name, "--children", "300")
    assert r.exit_code == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1
    assert sorted(os.listdir(tmp_path)) == ["out"] and os.listdir(tmp_path / "out") == ["bear_density.exr"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere: a read-only folder needs a normal user")
def test_an_unwritable_output_folder_is_exit_2(cli, tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        r = cli("bake", SAMPLE, "-o", folder / "o.usdc", "--children", "300")
        assert r.exit_code == 2 and "cannot write" in r.stderr
    finally:
        folder.chmod(0o755)


def test_unwritable_folder_is_a_usage_error_by_access(monkeypatch, tmp_path):
    """The same rule where the tests run as root: the folder's access check says no."""
    from hairtool.usd import output

    real = os.access
    monkeypatch.setattr(
        output.os, "access", lambda p, mode: False if str(p) == str(tmp_path) else real(p, mode)
    )
    with pytest.raises(UsageError, match="cannot write"):
        output.check_output_path(tmp_path / "o.usdc")


def test_the_output_may_not_be_its_input(cli, tmp_path):
    copy = tmp_path / "groom.usda"
    shutil.copy(SAMPLE, copy)
    r = cli("bake", copy, "-o", copy, "--children", "300")
    assert r.exit_code == 2 and "is the input" in r.stderr
    assert copy.read_bytes() == SAMPLE.read_bytes()


def test_farm_grooms_of_one_name_get_distinct_outputs(cli, tmp_path):
    for who in ("bear", "cat"):
        (tmp_path / "chars" / who).mkdir(parents=True)
        shutil.copy(SAMPLE, tmp_path / "chars" / who / "groom.usda")
    r = cli(
        "bake",
        str(tmp_path / "chars" / "*" / "groom.usda"),
        "-o",
        tmp_path / "out",
        "--children",
        "200",
        "--json",
    )
    assert r.exit_code == 0, r.stderr
    payload = json.loads(r.stdout)
    assert sorted(c["output"] for c in payload["chunks"]) == [
        str(tmp_path / "out" / "bear" / "groom.usdc"),
        str(tmp_path / "out" / "cat" / "groom.usdc"),
    ]
    for who in ("bear", "cat"):
        assert (tmp_path / "out" / who / "groom.usdc").exists()


def test_farm_grooms_that_still_collide_are_exit_2(cli, tmp_path):
    shutil.copy(SAMPLE, tmp_path / "a.usda")
    from pxr import Usd

    Usd.Stage.Open(str(tmp_path / "a.usda")).Export(str(tmp_path / "a.usdc"))
    r = cli("bake", tmp_path / "a.usda", tmp_path / "a.usdc", "-o", tmp_path / "out", "--children", "200")
    assert r.exit_code == 2 and "would both be baked to" in r.stderr
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------ reading both forms


@pytest.fixture(scope="module")
def both_forms(tmp_path_factory):
    """(composed, flattened) bakes of the sample with chunked hair, in a folder beside a copy of it."""
    folder = tmp_path_factory.mktemp("forms")
    shutil.copy(SAMPLE, folder / "groom.usda")
    overrides = {"children.count": 3000, "output.chunk_children": 1000}
    composed = folder / "out" / "baked.usdc"
    flat = folder / "flat" / "baked.usdc"  # same name, same depth: the same asset paths
    api.bake(folder / "groom.usda", composed, overrides=overrides)
    api.bake(folder / "groom.usda", flat, overrides=overrides, flatten=True)
    return composed, flat


def test_flattened_form_composes_to_the_same_stage(both_forms):
    composed, flat = both_forms
    _check_flat_matches(composed, flat)
    from pxr import Usd

    stage = Usd.Stage.Open(str(flat))  # the chunk payloads still resolve, relative to the output
    chunk = stage.GetPrimAtPath("/Groom/hairtool/hair/lod0/chunk0002")
    assert chunk.HasAuthoredPayloads() and chunk.GetAttribute("points").Get() is not None


@pytest.mark.parametrize("form", [0, 1])
def test_interpolate_preview_and_inspect_read_both_forms(both_forms, cli, tmp_path, form):
    baked = both_forms[form]
    out = tmp_path / "again.usdc"
    r = cli("interpolate", baked, "-o", out)
    assert r.exit_code == 0, r.stderr
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--resolution", "64x48", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["counts"]["strands"] == 3000
    from hairtool.usd.inspect_io import read_inspect_data

    data = read_inspect_data(baked)
    assert data.bake is not None and data.density is not None
    assert data.hair[0].num_curves == 3000


def test_moving_output_and_input_together_keeps_it_working(both_forms, cli, tmp_path):
    composed, _ = both_forms
    moved = tmp_path / "moved"
    shutil.copytree(composed.parent.parent, moved)
    baked = moved / "out" / "baked.usdc"
    r = cli("preview", baked, "-o", tmp_path / "p.png", "--resolution", "64x48", "--json")
    assert r.exit_code == 0, r.stderr
    assert json.loads(r.stdout)["counts"]["strands"] == 3000


def test_moving_only_the_output_is_exit_3_naming_the_missing_layer(both_forms, cli, tmp_path):
    composed, flat = both_forms
    alone = tmp_path / "alone"
    alone.mkdir()
    for name in ("baked.usdc", "baked_data"):
        src = composed.parent / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, alone / name)
    baked = alone / "baked.usdc"
    for args in (
        ("interpolate", baked, "-o", tmp_path / "i.usdc"),
        ("preview", baked, "-o", tmp_path / "p.png"),
        ("validate", baked),
    ):
        r = cli(*args)
        assert r.exit_code == 3, (args, r.stderr)
        assert "groom.usda" in r.stderr and "missing" in r.stderr and "Traceback" not in r.stderr
    # without its data folder, the flattened output names the chunk layer it misses
    shutil.copy(flat, tmp_path / "flat.usdc")
    r = cli("interpolate", tmp_path / "flat.usdc", "-o", tmp_path / "j.usdc")
    assert r.exit_code == 3 and "baked_data" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------------------ killed while writing

_KILLER = r"""
import os, shutil, signal, sys
import hairtool.api as api
from hairtool.usd import hair_io

kill_at, calls = int(sys.argv[3]), [0]

def hook(owner, name):
    original = getattr(owner, name)
    def wrapped(*args, **kwargs):
        calls[0] += 1
        if calls[0] == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return original(*args, **kwargs)
    setattr(owner, name, wrapped)

for owner, name in ((os, "rename"), (os, "replace"), (shutil, "rmtree"), (os, "unlink"),
                    (hair_io, "_write_chunk_layer"), (api, "_write_uv_map")):
    hook(owner, name)
api.bake(sys.argv[1], sys.argv[2], overrides={"children.count": 3000, "children.seed": int(sys.argv[4]),
                                              "output.chunk_children": 1000})
print("CALLS", calls[0])
"""


def _visible_set(out) -> dict[str, bytes | str]:
    """The output layer and every file it names, by path relative to its folder: the bytes, or a
    layer's text (usdc token tables are ordered by what the writing process met first)."""
    from pxr import Sdf

    def content(path):
        if path.suffix == ".usdc":
            return Sdf.Layer.OpenAsAnonymous(str(path)).ExportToString()
        return path.read_bytes()

    folder = out.parent
    files = {out.name: content(out)}
    generation = Sdf.Layer.OpenAsAnonymous(str(out)).customLayerData.get("hairtool:generation")
    if generation:
        data = folder / f"{out.stem}_data" / generation
        for name in sorted(os.listdir(data)):
            files[f"{out.stem}_data/{generation}/{name}"] = content(data / name)
    return files


def _run_killer(groom, out, kill_at: int, seed: int) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", _KILLER, str(groom), str(out), str(kill_at), str(seed)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=600,
    )


def test_a_bake_killed_while_it_writes_leaves_the_old_set_or_the_new(tmp_path):
    groom = tmp_path / "groom.usda"
    shutil.copy(SAMPLE, groom)
    ref_old, ref_new = tmp_path / "old" / "o.usdc", tmp_path / "new" / "o.usdc"
    assert _run_killer(groom, ref_old, 0, 7).returncode == 0
    shutil.copytree(ref_old.parent, ref_new.parent)
    done = _run_killer(groom, ref_new, 0, 8)  # over the old set, as the killed runs: its call count
    assert done.returncode == 0, done.stderr
    total = int(done.stdout.split("CALLS")[-1])
    old, new = _visible_set(ref_old), _visible_set(ref_new)
    assert old != new
    moments = sorted({max(1, round(total * k / 8)) for k in range(1, 9)})
    outcomes = []
    for k in moments:
        work = tmp_path / f"kill{k}"
        shutil.copytree(ref_old.parent, work)
        run = _run_killer(groom, work / "o.usdc", k, 8)
        assert run.returncode == -signal.SIGKILL, (k, run.stderr)
        seen = _visible_set(work / "o.usdc")
        assert seen in (old, new), f"killed at call {k} of {total}: a mixed set"
        outcomes.append(seen == new)
        # the next run cleans what the killed one left
        api.bake(
            groom,
            work / "o.usdc",
            overrides={"children.count": 3000, "children.seed": 8, "output.chunk_children": 1000},
        )
        assert _visible_set(work / "o.usdc") == new
        left = sorted(p.name for p in work.iterdir())
        assert left == ["o.usdc", "o_data"] and len(os.listdir(work / "o_data")) == 1, left
    assert not all(outcomes) and any(outcomes)  # the moments span the switch from old to new


@pytest.mark.parametrize("form", [0, 1])
def test_the_farm_form_reads_both_forms(both_forms, tmp_path, form):
    from pxr import Usd, UsdGeom

    from hairtool import farm
    from hairtool.sample import write_sample

    baked = both_forms[form]
    posed = tmp_path / "anim.usda"
    write_sample(posed, frames=3)
    out = tmp_path / "shot.usda"
    report = farm.interpolate_frames(str(baked), str(posed), str(out), [1, 2, 3], chunk=2, flatten=bool(form))
    assert report.ok, report.failed
    stage = Usd.Stage.Open(str(out))
    assert not stage.GetCompositionErrors()
    lod0 = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Groom/hairtool/hair/lod0"))
    a, b = (np.asarray(lod0.GetPointsAttr().Get(t)) for t in (1, 3))
    assert a.shape == (3000 * 16, 3) and not np.array_equal(a, b)  # the head turns: the hair moves
    assert stage.GetPrimAtPath("/Groom/head").IsA(UsdGeom.Mesh)  # composed over the posed file


def test_flatten_re_anchors_the_inputs_relative_asset_paths(tmp_path):
    """An input that references a layer beside it (written without ./, as many tools do) still
    finds it from a flattened output in another folder."""
    from pxr import Usd, UsdGeom

    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(SAMPLE, src / "groom.usda")
    (src / "props.usda").write_text(
        '#usda 1.0\n(\n    defaultPrim = "Props"\n)\n'
        'def Xform "Props"\n{\n    def Cube "box"\n    {\n    }\n}\n'
    )
    stage = Usd.Stage.Open(str(src / "groom.usda"))
    stage.DefinePrim("/Set").GetReferences().AddReference("props.usda")
    stage.Save()
    out = tmp_path / "deliver" / "flat.usdc"
    _bake(src / "groom.usda", out, flatten=True)
    flat = Usd.Stage.Open(str(out))
    assert not flat.GetCompositionErrors()
    assert flat.GetPrimAtPath("/Set/box").IsA(UsdGeom.Cube)
