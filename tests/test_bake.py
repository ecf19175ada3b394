"""The bake: roots, density, region, weights, clumps, deviations, widths, storage; hard cases."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import ASSET_GROOMS, asset_path, usd_validation_errors

from hairtool.bake import Bake, bake, place_roots
from hairtool.curves import Basis, Curves, Groom, Scalp
from hairtool.recipe import load_recipe
from hairtool.spatial import ScalpLocator
from hairtool.usd import read_groom


@pytest.fixture(scope="module")
def sample(request):
    from conftest import SAMPLE

    groom, _ = read_groom(SAMPLE)
    return groom


def _recipe(**overrides):
    return load_recipe(None, overrides)


def _check_invariants(groom: Groom, b: Bake, n: int) -> None:
    assert b.num_children == n
    for name in (
        "root_position",
        "root_normal",
        "root_tangent",
        "guide_weights",
        "clump_offset",
        "deviation",
    ):
        assert np.isfinite(getattr(b, name)).all(), name
    w = b.guide_weights.astype(np.float64)
    assert (w >= 0).all() and np.allclose(w.sum(axis=1), 1.0, atol=1e-6)
    g = groom.guides.num_curves
    assert (b.guide_indices >= 0).all() and (b.guide_indices < g).all()
    assert b.guide_valid[b.guide_indices[w > 0]].all()  # zero-length guides are never blended
    # roots on the scalp
    hit = ScalpLocator(groom.scalp).query(b.root_position)
    assert hit.distance.max() <= 1e-4 * groom.size
    # frames orthonormal
    np.testing.assert_allclose(np.linalg.norm(b.root_normal, axis=1), 1, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(b.root_tangent, axis=1), 1, atol=1e-5)
    assert np.abs(np.einsum("nd,nd->n", b.root_normal, b.root_tangent)).max() < 1e-5
    assert (b.width_scale > 0).all()
    assert (b.lod_rank >= 0).all() and (b.lod_rank < 1).all()


def test_sample_bake_invariants_and_groups(sample):
    b = bake(sample, _recipe(**{"children.count": 5000}))
    _check_invariants(sample, b, 5000)
    # parting: a child blends guides of its own group only
    guide_group = sample.guides.group_ids
    assert (guide_group[b.guide_indices] == b.group[:, None]).all()
    assert set(np.unique(b.group)) == {0, 1}
    # one clump per valid guide by default; a child's clump is in its group
    assert len(b.clump_position) == int(b.guide_valid.sum())
    assert (guide_group[b.clump_guide_indices[b.clump_id, 0]] == b.group).all()


def test_same_seed_same_bytes_other_seed_differs(sample):
    a = bake(sample, _recipe(**{"children.count": 2000, "children.seed": 5}))
    b = bake(sample, _recipe(**{"children.count": 2000, "children.seed": 5}))
    c = bake(sample, _recipe(**{"children.count": 2000, "children.seed": 6}))
    for name in (
        "root_position",
        "guide_indices",
        "guide_weights",
        "clump_offset",
        "deviation",
        "width_scale",
    ):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.root_position.tobytes() != c.root_position.tobytes()


def test_achieved_density_matches_map(sample):
    """Counts per triangle group follow density x area: a chi-square-like bound on 64 regions."""
    n = 20000
    b = bake(sample, _recipe(**{"children.count": n}))
    expected_face = b.density.astype(np.float64) * sample.scalp.areas
    # group triangles into 64 regions along the stratification order (any fixed partition works)
    regions = np.arange(sample.scalp.num_triangles) % 64
    exp = np.bincount(regions, weights=expected_face, minlength=64)
    exp = exp / exp.sum() * n
    got = np.bincount(regions[b.root_face], minlength=64)
    keep = exp > 20
    # stratified placement is far tighter than Poisson: |got - exp| < 4 sqrt(exp) everywhere
    assert (np.abs(got[keep] - exp[keep]) < 4 * np.sqrt(exp[keep])).all()
    assert b.density[b.root_face].min() > 0  # no child where the density is zero


def test_stratified_roots_are_better_spread_than_random(sample):
    from scipy.spatial import cKDTree

    def nn_cv(placement):
        b = bake(sample, _recipe(**{"children.count": 5000, "children.placement": placement}))
        d, _ = cKDTree(b.root_position).query(b.root_position, k=2)
        return d[:, 1].std() / d[:, 1].mean(), d[:, 1].min()

    cv_strat, _ = nn_cv("stratified")
    cv_rand, _ = nn_cv("random")
    assert cv_strat < cv_rand


def _flat_groom(guide_roots, lengths=None, scalp_size=10.0):
    """A flat square scalp (y = 0) with straight guides growing up from the given roots."""
    r = np.asarray(guide_roots, np.float64)
    lengths = np.ones(len(r)) if lengths is None else np.asarray(lengths, np.float64)
    pts = np.concatenate([np.stack([p, p + [0, h / 2, 0], p + [0, h, 0]]) for p, h in zip(r, lengths)])
    curves = Curves(
        points=pts.astype(np.float32),
        counts=np.full(len(r), 3, np.int32),
        basis=np.full(len(r), Basis.LINEAR, np.int8),
    )
    s = scalp_size
    verts = np.array([[-s, 0, -s], [-s, 0, s], [s, 0, s], [s, 0, -s], [0, 0, 0]], np.float32)
    tris = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], np.int32)
    normals = np.zeros((4, 3, 3), np.float32)
    normals[..., 1] = 1
    uvs = ((verts[tris][..., [0, 2]] / s + 1) / 2).astype(np.float32)
    scalp = Scalp(verts, tris, uvs, normals, np.arange(4, dtype=np.int32), np.zeros(4, np.int32), ("/s",))
    return Groom(guides=curves, scalp=scalp, source="flat")


@pytest.mark.parametrize(
    "roots",
    [
        [[0, 0, 0]],  # one guide
        [[-1, 0, 0], [1, 0, 0]],  # two
        [[-1, 0, -1], [1, 0, -1], [0, 0, 1]],  # three
        [[-1, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0]],  # collinear
        [[0, 0, 0], [0, 0, 0], [1, 0, 1], [-1, 0, 1]],  # coincident
    ],
    ids=["one", "two", "three", "collinear", "coincident"],
)
def test_hard_guide_layouts_bake_cleanly(roots):
    groom = _flat_groom(roots)
    b = bake(groom, _recipe(**{"children.count": 500, "density.region": "everywhere"}))
    _check_invariants(groom, b, 500)


def test_zero_length_guide_is_left_out():
    groom = _flat_groom([[-1, 0, -1], [1, 0, -1], [0, 0, 1], [0, 0, 0]], lengths=[1, 1, 1, 0])
    b = bake(groom, _recipe(**{"children.count": 300, "density.region": "everywhere"}))
    assert not b.guide_valid[3] and b.guide_valid[:3].all()
    _check_invariants(groom, b, 300)


def test_zero_area_triangles_get_no_children():
    groom = _flat_groom([[-1, 0, -1], [1, 0, -1], [0, 0, 1]])
    s = groom.scalp
    verts = np.vstack([s.vertices, [[20, 0, 0]]]).astype(np.float32)
    tris = np.vstack([s.triangles, [[4, 4, 5]]]).astype(np.int32)  # a zero-area triangle
    normals = np.concatenate([s.normals, s.normals[:1]])
    uvs = np.concatenate([s.uvs, s.uvs[:1]])
    scalp = Scalp(verts, tris, uvs, normals, np.arange(5, dtype=np.int32), np.zeros(5, np.int32), ("/s",))
    groom = Groom(guides=groom.guides, scalp=scalp, source="flat")
    b = bake(groom, _recipe(**{"children.count": 400, "density.region": "everywhere"}))
    assert (b.root_face != 4).all()
    _check_invariants(groom, b, 400)


def test_place_roots_counts_exact_and_on_triangles():
    groom = _flat_groom([[0, 0, 0]])
    rng = np.random.default_rng(0)
    w = np.array([1.0, 0.0, 2.0, 1.0])
    face, bary = place_roots(groom.scalp, w, 4000, rng)
    assert len(face) == 4000 and (face != 1).all()
    counts = np.bincount(face, minlength=4)
    np.testing.assert_allclose(counts, [1000, 0, 2000, 1000], atol=1)  # stratified: exact to +-1
    assert (bary >= 0).all() and np.allclose(bary.sum(1), 1)


@pytest.mark.assets
def test_growth_region_keeps_sintel_hair_off_the_shoulders():
    _, guides, scalp = ASSET_GROOMS["sintel_lite"]
    groom, _ = read_groom(asset_path("sintel_lite"), guides, scalp)
    b = bake(groom, _recipe(**{"children.count": 20000}))
    roots = groom.guides.roots
    lowest_root = roots[:, 1].min()
    # no child grows well below the lowest guide root (her shoulders are ~25 cm lower)
    assert b.root_position[:, 1].min() > lowest_root - 0.03
    _check_invariants(groom, b, 20000)


@pytest.mark.assets
@pytest.mark.parametrize("name", sorted(ASSET_GROOMS))
def test_every_real_asset_bakes(cli, tmp_path, name):
    _, guides, scalp = ASSET_GROOMS[name]
    out = tmp_path / f"{name}.usdc"
    args = ["bake", asset_path(name), "-o", out, "--children", "3000", "--json"]
    for g in guides:
        args += ["--guides", g]
    for s in scalp:
        args += ["--scalp", s]
    result = cli(*args)
    assert result.exit_code == 0, result.stderr
    payload = json.loads(result.stdout)
    assert payload["counts"]["children"] == 3000
    assert out.exists()


def test_bake_storage_round_trip_and_usd_compliance(cli, tmp_path, sample_groom):
    from pxr import Usd

    from hairtool.usd.bake_io import read_bake

    out = tmp_path / "baked.usda"
    result = cli("bake", sample_groom, "-o", out, "--children", "1500", "--seed", "4", "--json")
    assert result.exit_code == 0, result.stderr
    payload = json.loads(result.stdout)
    maps = [w for w in payload["prims"]["written"] if w.endswith(".exr")]
    assert [os.path.basename(m) for m in maps] == ["density.exr", "combination.exr"]
    assert all(
        os.path.isfile(m) and os.path.dirname(m).startswith(str(tmp_path / "baked_data")) for m in maps
    )
    stage = Usd.Stage.Open(str(out))
    b, guides, scalp = read_bake(stage, str(out))
    assert guides == payload["prims"]["guides"] and scalp == ["/Groom/scalp"]
    assert b.num_children == 1500 and b.recipe["children"]["seed"] == 4
    groom, _ = read_groom(sample_groom)
    direct = bake(groom, load_recipe(None, {"children.count": 1500, "children.seed": 4}))
    for name in ("root_face", "guide_indices", "clump_id", "stray"):
        np.testing.assert_array_equal(getattr(b, name), getattr(direct, name), err_msg=name)
    for name in ("root_position", "guide_weights", "clump_offset", "deviation", "width_scale", "lod_rank"):
        np.testing.assert_allclose(getattr(b, name), getattr(direct, name), atol=1e-6, err_msg=name)
    assert usd_validation_errors(out) == []
    # the per-triangle density is on the scalp
    from pxr import UsdGeom

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Groom/scalp"))
    pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("hairtool:density")
    assert pv.GetInterpolation() == "uniform" and len(pv.Get()) == len(mesh.GetFaceVertexCountsAttr().Get())
    # the bake names its maps by asset paths that resolve to the companion files
    scope = stage.GetPrimAtPath("/Groom/hairtool/bake")
    assert scope.GetAttribute("hairtool:bake:densityMap").Get().resolvedPath == maps[0]


def test_bake_errors_are_invalid_input(cli, tmp_path, sample_groom):
    """A bad value given by a flag is a usage error (2); a bad recipe file is invalid input (3)."""
    out = tmp_path / "o.usda"
    r = cli("bake", sample_groom, "-o", out, "--children", "-5")
    assert r.exit_code == 2 and "children" in r.stderr and not out.exists()
    r = cli("bake", sample_groom, "-o", out, "--set", "deviations.nope=1")
    assert r.exit_code == 2 and "nope" in r.stderr and not out.exists()
    r = cli("bake", sample_groom, "-o", out, "--set", "children.count")
    assert r.exit_code == 2 and "no '='" in r.stderr and not out.exists()
    recipe = tmp_path / "bad.toml"
    recipe.write_text("[children]\ncount = -5\n")
    r = cli("bake", sample_groom, "-o", out, "--recipe", recipe)
    assert r.exit_code == 3 and "bad.toml" in r.stderr and not out.exists()
