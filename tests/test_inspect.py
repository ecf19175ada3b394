"""Inspection with pyvista: conversions round-trip, off-screen images show each layer, picking.

Rendering tests need pyvista (the ``viz`` extra) and a working off-screen OpenGL (the VTK wheel's
EGL or OSMesa window, or X through xvfb-run); they skip with the reason where either is missing.
A failing image test writes its images next to the failure (the path is in the message).
"""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import ASSET_GROOMS, SAMPLE, asset_path

from hairtool.curves import Basis, Curves, Primvar, Scalp
from hairtool.errors import InputError, UsageError

#: A pixel "differs" where a channel moves by more than this (of 255).
PIXEL_TOL = 16
#: Fewest differing pixels (of 320 x 240) that count as "the image changed".
MIN_CHANGED = 30

ALL_LAYERS = ("scalp", "density", "guides", "hair", "clumps", "frames", "weights")
SIZE = (320, 240)


def _need_pyvista():
    """pyvista, or skip (not installed, or installed but broken: any ImportError)."""
    try:
        import pyvista
    except ImportError as exc:
        pytest.skip(f"pyvista does not import ({exc}): the viz extra, pip install 'hairtool[viz]'")
    return pyvista


@pytest.fixture(scope="session")
def offscreen():
    """Skip unless pyvista imports and VTK renders off screen here (probed in a child process)."""
    _need_pyvista()
    from hairtool.inspect import offscreen_backend

    try:
        return offscreen_backend()
    except InputError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    """The sample groom baked with 1500 children and three LOD levels, read for inspection."""
    from hairtool import api
    from hairtool.usd.inspect_io import read_inspect_data

    folder = tmp_path_factory.mktemp("inspect")
    recipe = folder / "lod.toml"
    recipe.write_text(
        "[children]\ncount = 1500\n"
        "[[lod]]\nfraction = 1.0\n"
        "[[lod]]\nfraction = 0.3\npoints = 8\ndistance = 100.0\n"
        "[[lod]]\nfraction = 0.1\npoints = 4\ndistance = 300.0\n"
    )
    out = folder / "baked.usdc"
    api.bake(SAMPLE, out, recipe_path=recipe)
    return out, read_inspect_data(out)


def _render(data, **kwargs) -> np.ndarray:
    from hairtool.inspect import make_plotter

    plotter = make_plotter(data, off_screen=True, window_size=SIZE, **kwargs)
    image = np.asarray(plotter.screenshot(return_img=True))[..., :3].copy()
    plotter.close()
    return image


def _changed(a: np.ndarray, b: np.ndarray) -> int:
    return int((np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=-1) > PIXEL_TOL).sum())


def _save(folder, **images) -> str:
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    for name, image in images.items():
        Image.fromarray(image).save(folder / f"{name}.png")
    return str(folder)


def _not_background(image: np.ndarray) -> np.ndarray:
    from hairtool.inspect import BACKGROUND

    bg = np.array([int(BACKGROUND[i : i + 2], 16) for i in (1, 3, 5)])
    return np.abs(image.astype(np.int16) - bg).max(axis=-1) > PIXEL_TOL


# ------------------------------------------------------------------------------ no pyvista


def test_without_pyvista_inspect_fails_with_exit_3_naming_the_extra(monkeypatch, tmp_path):
    from hairtool import inspect

    monkeypatch.setitem(sys.modules, "pyvista", None)  # `import pyvista` raises ImportError
    with pytest.raises(InputError) as err:
        inspect.run_inspect(SAMPLE, screenshot=str(tmp_path / "x.png"))
    assert err.value.exit_code == 3
    assert "pip install 'hairtool[viz]'" in str(err.value)
    with pytest.raises(InputError, match=r"hairtool\[viz\]"):
        inspect.make_plotter(SAMPLE, off_screen=True)


def test_importing_the_inspect_module_imports_neither_pyvista_nor_pxr():
    code = "import sys, hairtool.inspect; print(sorted({'pyvista', 'vtk', 'pxr'} & set(sys.modules)))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == "[]", run.stdout + run.stderr


# ----------------------------------------------------------------------------- conversions


def _curves() -> Curves:
    rng = np.random.default_rng(3)
    counts = np.array([2, 5, 4, 3], np.int32)
    p = int(counts.sum())
    points = rng.normal(size=(p, 3)).astype(np.float32)
    points[3] = points[2]  # a zero-length segment at the root of curve 1 (a repeated point)
    return Curves(
        points=points,
        counts=counts,
        basis=np.array([Basis.LINEAR, Basis.BSPLINE, Basis.CATMULL_ROM, Basis.LINEAR], np.int8),
        widths=rng.uniform(0.01, 0.1, p).astype(np.float32),
        group_ids=np.array([0, 1, 1, 0], np.int32),
        group_names=("/Groom/a", "/Groom/b"),
        primvars={
            "hairtool:guide": Primvar(np.array([7, 3, 3, 1], np.int32), "uniform", "int[]"),
            "rootUV": Primvar(rng.random((4, 2)).astype(np.float32), "uniform", "texCoord2f[]"),
            "age": Primvar(rng.random(p).astype(np.float32), "vertex", "float[]"),
            "tint": Primvar(np.array([[0.1, 0.2, 0.3]], np.float32), "constant", "color3f[]"),
        },
    )


def test_curves_polydata_round_trip_keeps_counts_and_point_data():
    _need_pyvista()
    from hairtool.inspect import curves_to_polydata, polydata_to_curves

    curves = _curves()
    extra = np.arange(curves.num_points, dtype=np.float32) * 2
    poly = curves_to_polydata(curves, point_data={"extra": extra})
    assert poly.n_points == curves.num_points and poly.n_lines == curves.num_curves
    np.testing.assert_array_equal(poly.point_data["curve_index"], np.repeat(np.arange(4), curves.counts))
    np.testing.assert_array_equal(poly.point_data["guide_index"], np.repeat([7, 3, 3, 1], curves.counts))
    np.testing.assert_array_equal(poly.point_data["width"], curves.widths)
    np.testing.assert_array_equal(poly.point_data["extra"], extra)
    t = np.asarray(poly.point_data["tangent"])
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)  # repeated point filled too
    np.testing.assert_allclose(t[2], t[3], atol=1e-6)
    back = polydata_to_curves(poly)
    np.testing.assert_array_equal(back.counts, curves.counts)
    np.testing.assert_array_equal(back.points, curves.points)
    np.testing.assert_array_equal(back.widths, curves.widths)
    np.testing.assert_array_equal(back.basis, curves.basis)
    np.testing.assert_array_equal(back.group_ids, curves.group_ids)
    assert back.group_names == curves.group_names
    assert set(back.primvars) == set(curves.primvars)
    for name, pv in curves.primvars.items():
        got = back.primvars[name]
        assert (got.interpolation, got.type_name) == (pv.interpolation, pv.type_name), name
        np.testing.assert_array_equal(got.values, pv.values, err_msg=name)


def test_polydata_to_curves_follows_connectivity_of_foreign_lines():
    pv = _need_pyvista()
    from hairtool.inspect import polydata_to_curves

    points = np.arange(15, dtype=np.float32).reshape(5, 3)
    poly = pv.PolyData(points, lines=np.array([3, 4, 2, 0, 2, 1, 3]))  # points out of order
    curves = polydata_to_curves(poly)
    np.testing.assert_array_equal(curves.counts, [3, 2])
    np.testing.assert_array_equal(curves.points, points[[4, 2, 0, 1, 3]])
    assert curves.widths is None and (curves.basis == Basis.LINEAR).all()


def test_scalp_polydata_keeps_faces_and_face_values():
    _need_pyvista()
    from hairtool.inspect import scalp_to_polydata

    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    scalp = Scalp(
        vertices=verts,
        triangles=tris,
        uvs=None,
        normals=np.tile(np.array([0, 0, 1], np.float32), (2, 3, 1)),
        face_ids=np.array([0, 0], np.int32),
        mesh_ids=np.zeros(2, np.int32),
        mesh_names=("/Groom/scalp",),
    )
    poly = scalp_to_polydata(scalp, {"density": np.array([2.0, 5.0])})
    assert poly.n_points == 4 and poly.n_cells == 2
    np.testing.assert_array_equal(poly.regular_faces, tris)
    np.testing.assert_array_equal(poly.cell_data["density"], [2.0, 5.0])
    np.testing.assert_allclose(poly.point_data["Normals"], np.tile([0, 0, 1], (4, 1)))
    with pytest.raises(ValueError, match="2 triangles"):
        scalp_to_polydata(scalp, np.ones(3))


def test_read_inspect_data_of_a_bake(baked):
    _, data = baked
    assert data.bake is not None and data.bake.num_children == 1500
    assert data.density.shape == (data.scalp.num_triangles,) and (data.density >= 0).all()
    assert data.density.max() > 0
    np.testing.assert_allclose(data.bake.density, data.density)
    assert data.hair_paths == (
        "/Groom/hairtool/hair/lod0",
        "/Groom/hairtool/hair/lod1",
        "/Groom/hairtool/hair/lod2",
    )
    ids = [np.asarray(h.primvars["hairtool:childId"].values) for h in data.hair]
    np.testing.assert_array_equal(ids[0], np.arange(1500))
    assert len(ids[0]) > len(ids[1]) > len(ids[2]) > 0 and set(ids[2]) <= set(ids[1])


def test_read_inspect_data_of_interpolated_hair_without_bake(baked, tmp_path):
    from hairtool import api
    from hairtool.usd.inspect_io import read_inspect_data

    path, data = baked
    out = tmp_path / "hair.usdc"
    api.interpolate(path, out, posed=SAMPLE)  # composed over the posed groom: no bake in it
    hair = read_inspect_data(out)  # final hair beside the guides: not taken for guides
    assert hair.bake is None and hair.density is None
    assert hair.guides.group_names == data.guides.group_names
    assert [h.num_curves for h in hair.hair] == [h.num_curves for h in data.hair]


# ------------------------------------------------------------------------------- rendering


def test_screenshot_of_the_sample_bake_shows_hair_and_scalp(offscreen, baked, tmp_path):
    from hairtool.inspect import SCALP_COLOR, run_inspect

    path, data = baked
    out = tmp_path / "shot.png"
    result = run_inspect(path, screenshot=str(out), window_size=SIZE)
    assert out.exists() and result["screenshot"] == str(out)
    assert result["layers"] == ["density", "scalp", "guides", "hair"] and not result["skipped"]
    assert (result["image"]["width"], result["image"]["height"]) == SIZE
    assert result["image"]["non_background_fraction"] > 0.05, result

    scalp = _render(data, show=("scalp",))
    hair = _render(data, show=("hair",))
    lit = scalp[_not_background(scalp)].astype(float)
    assert _not_background(scalp).mean() > 0.01, _save(tmp_path, scalp=scalp)
    skin = np.array([int(SCALP_COLOR[i : i + 2], 16) for i in (1, 3, 5)], float)
    # shaded skin: warm (red >= blue) and in the direction of the scalp color
    mean = lit.mean(axis=0)
    assert mean[0] >= mean[2] and np.dot(mean / np.linalg.norm(mean), skin / np.linalg.norm(skin)) > 0.97
    strands = hair[_not_background(hair)]
    assert _not_background(hair).mean() > 0.03, _save(tmp_path, hair=hair)
    assert len(np.unique(strands // 32, axis=0)) > 20  # many guide colors, not one flat color


def test_each_layer_changes_the_image(offscreen, baked, tmp_path):
    _, data = baked
    changed = {}
    for layer in ALL_LAYERS:
        # each layer over the scalp (the scalp itself over the guides), and in the full view for
        # those drawn above the hair (marks on the scalp hide under the hair there, as they should)
        base = ("guides",) if layer == "scalp" else ("scalp",)
        cases = [(base, (*base, layer))]
        if layer in ("guides", "hair", "frames", "density"):
            cases.append((tuple(s for s in ALL_LAYERS if s != layer), ALL_LAYERS))
        for i, (without_layer, with_layer) in enumerate(cases):
            a, b = _render(data, show=without_layer), _render(data, show=with_layer)
            changed[f"{layer}.{i}"] = _changed(a, b)
            if changed[f"{layer}.{i}"] < MIN_CHANGED:
                _save(tmp_path / f"{layer}.{i}", without=a, with_layer=b)
    assert min(changed.values()) >= MIN_CHANGED, (changed, str(tmp_path))


def test_color_by_gives_different_hair_colors(offscreen, baked, tmp_path):
    _, data = baked
    images = {c: _render(data, show=("hair",), color_by=c) for c in ("guide", "clump", "weight", "lod")}
    # guide and clump coincide where the clump centres are the guides (the default): compare others
    for a, b in (("guide", "weight"), ("guide", "lod"), ("weight", "lod")):
        assert _changed(images[a], images[b]) >= MIN_CHANGED, _save(tmp_path, **images)
    assert _changed(_render(data, show=("hair",), lod=2), images["guide"]) >= MIN_CHANGED


def test_highlight_child_changes_the_image_and_picking_finds_the_child(offscreen, baked, tmp_path):
    from hairtool.inspect import make_plotter

    _, data = baked
    plain = _render(data)
    child = 321
    lit = _render(data, highlight_child=child)
    assert _changed(plain, lit) >= MIN_CHANGED, _save(tmp_path, plain=plain, lit=lit)

    plotter = make_plotter(data, off_screen=True, window_size=SIZE)
    view = plotter.hairtool
    assert view.highlighted is None
    # the picking callback: a point on the child's strand picks that child
    hair = data.hair[0]
    strand = hair.curve(int(np.flatnonzero(hair.primvars["hairtool:childId"].values == child)[0]))
    assert view.pick(strand[len(strand) // 2]) == child and view.highlighted == child
    picked = np.asarray(plotter.screenshot(return_img=True))[..., :3].copy()
    assert _changed(picked, lit) < MIN_CHANGED  # the same highlight as highlight_child=
    view.highlight(None)  # clearing restores the plain view
    cleared = np.asarray(plotter.screenshot(return_img=True))[..., :3].copy()
    plotter.close()
    assert _changed(cleared, plain) < MIN_CHANGED, _save(tmp_path, cleared=cleared, plain=plain)
    with pytest.raises(UsageError, match="1500 children"):
        make_plotter(data, off_screen=True, window_size=SIZE, highlight_child=1500)


def test_bad_choices_and_no_display_are_usage_errors(offscreen, baked, monkeypatch, tmp_path):
    from hairtool.inspect import make_plotter, run_inspect

    path, data = baked
    with pytest.raises(UsageError, match="unknown layer"):
        make_plotter(data, show="hair,fur", off_screen=True)
    with pytest.raises(UsageError, match="color-by"):
        make_plotter(data, color_by="age", off_screen=True)
    if sys.platform.startswith("linux"):
        monkeypatch.delenv("DISPLAY", raising=False)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        with pytest.raises(UsageError, match="--screenshot"):
            run_inspect(path)


_WINDOW = """
import sys
import numpy as np
from hairtool.inspect import make_plotter
from hairtool.usd.inspect_io import read_inspect_data

data = read_inspect_data(sys.argv[1])
child = int(sys.argv[2])
plotter = make_plotter(data, window_size=(400, 300))
plotter.show(auto_close=False, interactive_update=True)
hair = data.hair[0]
strand = hair.curve(int(np.flatnonzero(hair.primvars["hairtool:childId"].values == child)[0]))
renderer = plotter.renderer
renderer.SetWorldPoint(*strand[len(strand) // 2], 1.0)
renderer.WorldToDisplay()
x, y, _ = renderer.GetDisplayPoint()
plotter.iren._mouse_right_button_click(int(x), int(y))  # what a user's right-click does
picked = plotter.hairtool.highlighted
# the strand under the cursor may be another one in front: the pick is the strand through the point
ids = hair.primvars["hairtool:childId"].values
mine = hair.curve(int(np.flatnonzero(ids == picked)[0]))
gap = np.linalg.norm(mine - np.asarray(plotter.picked_point), axis=1).min()
others = np.linalg.norm(hair.points - np.asarray(plotter.picked_point), axis=1).min()
print(plotter.render_window.GetClassName(), picked, gap <= others + 1e-6)
plotter.close()
"""


_NO_XVFB = pytest.mark.skipif(
    shutil.which("xvfb-run") is None, reason="xvfb-run not installed (apt-get install xvfb xauth)"
)


def _under_xvfb(args, server="-screen 0 640x480x24"):
    return subprocess.run(
        ["xvfb-run", "-a", "-s", server, sys.executable, *args],
        capture_output=True,
        text=True,
        timeout=180,
    )


@_NO_XVFB
def test_a_window_under_xvfb_picks_the_clicked_child(offscreen, baked):
    path, _ = baked
    child = 700
    # xvfb-run -a now and then hands over a display whose server refuses the first connection
    # ("bad X server connection"); VTK then falls back to EGL. Up to three fresh servers.
    for _attempt in range(3):
        run = _under_xvfb(["-c", _WINDOW, str(path), str(child)])
        assert run.returncode == 0, run.stderr[-2000:]
        window, picked, nearest = run.stdout.split()[-3:]
        if window not in ("vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow"):
            break
    if window != "vtkXOpenGLRenderWindow" and "Failed to load GLX" in run.stderr:
        pytest.skip("Xvfb here has no GLX (Mesa's libglx-mesa0 missing): VTK cannot open an X window")
    assert window == "vtkXOpenGLRenderWindow", (window, run.stderr[-2000:])
    assert picked != "None" and nearest == "True", run.stdout


@_NO_XVFB
def test_inspect_refuses_a_window_that_vtk_turned_off_screen(offscreen, baked):
    """An X server without GLX: VTK falls back to EGL, whose window never shows. Exit 2, not a hang."""
    path, _ = baked
    run = _under_xvfb(["-m", "hairtool", "inspect", str(path)], "-screen 0 640x480x24 -extension GLX")
    assert run.returncode == 2, (run.returncode, run.stderr[-2000:])
    assert "could not open a window" in run.stderr and "--screenshot" in run.stderr, run.stderr[-2000:]


@pytest.mark.assets
def test_inspect_an_unbaked_real_asset(offscreen, tmp_path):
    from hairtool.inspect import run_inspect

    path = asset_path("tressfx_testhair1")
    _, guides, scalp = ASSET_GROOMS["tressfx_testhair1"]
    out = tmp_path / "testhair1.png"
    result = run_inspect(path, screenshot=str(out), window_size=SIZE, guides=guides, scalp=scalp)
    assert out.exists()
    assert result["layers"] == ["scalp", "guides"], result
    assert set(result["skipped"]) == {"density", "hair"}
    assert result["counts"]["guides"] == 10027 and result["counts"]["scalp_triangles"] == 760
    assert result["image"]["non_background_fraction"] > 0.05, result
    with pytest.raises(UsageError, match="bake data"):
        run_inspect(path, screenshot=str(out), guides=guides, scalp=scalp, highlight_child=0)


# ------------------------------------------------------------------------------ a new user's mistakes


def test_a_lod_the_file_does_not_have_is_exit_2(cli, baked, tmp_path):
    path, _ = baked
    r = cli("inspect", path, "--lod", "5", "--screenshot", tmp_path / "a.png")
    assert r.exit_code == 2 and "--lod 5" in r.stderr and "0 to 2" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "a.png").exists()


@pytest.mark.parametrize("name", ["a.jpg", "sub"])
def test_a_screenshot_path_that_is_no_png_file_is_exit_2(cli, baked, tmp_path, name):
    (tmp_path / "sub").mkdir()
    r = cli("inspect", baked[0], "--screenshot", tmp_path / name)
    assert r.exit_code == 2 and "--screenshot" in r.stderr and "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


@pytest.mark.parametrize("size", [(320, 240), (640, 400), (1024, 768)])
def test_the_colour_bar_and_its_labels_stay_inside_the_window(offscreen, baked, size):
    from hairtool.inspect import make_plotter

    _, data = baked
    plotter = make_plotter(data, show=("scalp", "density"), off_screen=True, window_size=size)
    image = np.asarray(plotter.screenshot(return_img=True))[..., :3].copy()
    plotter.close()
    drawn = _not_background(image)
    margin = max(2, size[0] // 100)
    assert not drawn[:, -margin:].any(), "something is drawn at the right edge: a clipped label"
    assert drawn[:, int(size[0] * 0.8) : -margin].any()  # the bar is there, left of the edge
