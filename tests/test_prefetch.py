"""The second core's compile-ahead of a cold command (hairtool/prefetch.py, issue 17)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from hairtool import prefetch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(ROOT, "sample_assets", "sample_groom.usda")
RECIPE = os.path.join(ROOT, "sample_assets", "example_recipe.toml")


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "HAIRTOOL_PREFETCH")}
    return {**env, **extra}


@pytest.mark.parametrize("command", prefetch.COMMANDS)
def test_every_manifest_type_round_trips(command):
    entries = json.loads(prefetch.MANIFEST.read_text())["commands"][command]
    assert entries, "the manifest has no signatures"
    for _module, _function, args in entries:
        for a in args:
            assert prefetch.encode_type(prefetch.decode_type(a)) == a
    loaded = prefetch.load(command)
    assert len(loaded) == len(entries)  # every kernel and type found


def test_the_manifest_is_what_the_readme_commands_call(tmp_path):
    """Recorded again (the README's bake, then the preview of its output): the same signatures in the
    same order. After a kernel's signature changes: ``python -m hairtool.prefetch --record``."""
    manifest = json.loads(prefetch.MANIFEST.read_text())["commands"]
    for command in prefetch.COMMANDS:
        out = tmp_path / f"{command}.json"
        argv = [sys.executable, "-m", "hairtool.prefetch", "--record-one", command, str(tmp_path), str(out)]
        subprocess.run(argv, check=True, cwd=ROOT, env=_env(), capture_output=True)
        assert json.loads(out.read_text()) == manifest[command], (
            f"{command}: hairtool/kernels/prefetch.json is stale: run python -m hairtool.prefetch --record"
        )


def test_claims_are_exclusive(tmp_path):
    assert prefetch._claim(str(tmp_path), 3, "child") == "child"
    assert prefetch._claim(str(tmp_path), 3, "parent") == "child"
    assert prefetch._claim(str(tmp_path), 4, "parent") == "parent"
    assert prefetch._claim(str(tmp_path), 4, "child") == "parent"
    assert sorted(os.listdir(tmp_path)) == ["3.claim", "4.claim"]  # no temporary file left


def test_the_child_stops_where_the_parent_has_been(tmp_path):
    """The child works from the back and stops at the first signature the command claimed."""
    last = len(prefetch.load("bake")) - 1
    prefetch._claim(str(tmp_path), last, "parent")
    assert prefetch.compile_backwards("bake", str(tmp_path)) == (0, 0)


def test_a_cold_bake_with_the_child_gives_the_same_hair(tmp_path, sample_bake_points):
    """An empty cache: the bake starts the child (it compiles some kernels, the bake loads them), the
    output is the warm bake's; then the cache is warm and nothing starts. Switched off: no child."""
    log = tmp_path / "prefetch.log"
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"), HAIRTOOL_PREFETCH_LOG=str(log))
    out = tmp_path / "cold.usdc"
    argv = [sys.executable, "-m", "hairtool", "bake", SAMPLE, "-o", str(out), "--recipe", RECIPE, "-q"]
    run = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    text = log.read_text()
    # the child stops where it meets the bake, before the bake ends (the bake waits for what it claimed)
    assert re.fullmatch(r"prefetch bake: compiled [1-9]\d*, loaded \d+\n", text), text
    np.testing.assert_array_equal(_hair_points(out), sample_bake_points)
    check = "from hairtool import prefetch as p; print(p.cold(p.load('bake')), p.start('bake'))"
    probe = subprocess.run([sys.executable, "-c", check], cwd=ROOT, env=env, capture_output=True, text=True)
    assert probe.stdout.split() == ["False", "None"], probe.stderr
    off = subprocess.run(
        [sys.executable, "-c", "from hairtool import prefetch as p; print(p.start('bake'))"],
        cwd=ROOT, env={**env, "NUMBA_CACHE_DIR": str(tmp_path / "other"), "HAIRTOOL_PREFETCH": "0"},
        capture_output=True, text=True,
    )  # fmt: skip
    assert off.stdout.strip() == "None", off.stderr


def _hair_points(path):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    prims = [
        p
        for p in stage.Traverse()
        if p.IsA(UsdGeom.BasisCurves) and "/hairtool/hair/lod0" in str(p.GetPath())
    ]
    assert prims
    return np.concatenate([np.asarray(UsdGeom.BasisCurves(p).GetPointsAttr().Get()) for p in prims])


@pytest.fixture
def sample_bake_points(tmp_path):
    """The README's bake, warm, in this process without the child."""
    from hairtool.api import bake

    out = tmp_path / "warm.usdc"
    bake(SAMPLE, out, recipe_path=RECIPE)
    return _hair_points(out)


def test_a_child_that_cannot_start_leaves_the_command_alone(monkeypatch):
    """A cold cache but no temporary folder (a full /tmp): no child, no error; the command compiles alone."""
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one core: no child is ever started")
    tried = []

    def full(*args, **kwargs):
        tried.append(True)
        raise OSError(28, "No space left on device")

    monkeypatch.delenv("HAIRTOOL_PREFETCH", raising=False)
    monkeypatch.setattr(prefetch, "_children", [])
    monkeypatch.setattr(prefetch, "cold", lambda entries: True)
    monkeypatch.setattr(prefetch.tempfile, "mkdtemp", full)
    assert prefetch.start("bake") is None
    assert tried and not prefetch._children
