"""Look at a groom, its bake and its final hair in 3D with pyvista (the optional ``viz`` extra).

pyvista is imported lazily, here only: without it every entry point raises
:class:`~hairtool.errors.InputError` (exit 3) naming the extra, ``pip install 'hairtool[viz]'``.

Conversions (thin, array in / array out):

- :func:`curves_to_polydata` / :func:`polydata_to_curves`: :class:`~hairtool.curves.Curves` as
  ``pyvista.PolyData`` lines and back (counts, widths, basis, groups and primvars survive).
- :func:`scalp_to_polydata`: a :class:`~hairtool.curves.Scalp` as a triangle mesh with per-face values.

Views: :func:`make_plotter` builds a configured ``pyvista.Plotter`` from a file or from
:class:`~hairtool.usd.inspect_io.InspectData`; :func:`run_inspect` is what ``hairtool inspect``
runs (a window, or an off-screen screenshot). Layers (``show``):

- ``scalp``: the growth mesh; ``density``: the scalp painted with the baked per-face density
  (it implies the scalp surface);
- ``guides``: guide curves; ``hair``: final hair of one LOD level, colored by ``color_by``
  (``guide``: dominant guide, ``clump``: clump, ``weight``: the child's largest guide weight,
  ``lod``: the coarsest LOD level that still keeps the strand);
- ``frames``: root frames as arrows (normal blue, tangent red) at a subset of child roots
  (guide roots in an un-baked groom); ``clumps``: clump centres as points;
  ``weights``: a line from a subset of child roots to each of their 3 guide roots, shaded by weight.

A picked child (right-click a strand in the window, or ``highlight_child=`` off screen)
highlights its strand, its 3 guides (line width by weight) and its clump (centre and strands).

Shape letters: C curves, P points, G guides, N children, K clump centres, F faces, V vertices.
"""

from __future__ import annotations

import contextlib
import functools
import os
import re
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hairtool.curves import Basis, Curves, Primvar, Scalp, offsets_from_counts
from hairtool.errors import HairtoolError, InputError, UsageError, check_in_range

if TYPE_CHECKING:  # pragma: no cover
    import pyvista

    from hairtool.usd.inspect_io import InspectData

#: Every layer, in drawing order; and what ``hairtool inspect`` shows by default.
LAYERS = ("scalp", "density", "guides", "hair", "clumps", "frames", "weights")
DEFAULT_SHOW = ("guides", "hair", "scalp", "density")
COLOR_BY = ("guide", "clump", "weight", "lod")
#: Colour bars: vertical, inside the window with room for their labels (three significant digits,
#: so a label never runs past the right edge), whatever the window size.
SCALAR_BAR = {
    "vertical": True,
    "position_x": 0.84,
    "position_y": 0.08,
    "width": 0.06,
    "height": 0.5,
    "fmt": "%.3g",
    "title_font_size": 14,
    "label_font_size": 12,
}

#: The install hint every "pyvista missing" error names.
VIZ_EXTRA = "pip install 'hairtool[viz]' (from a checkout: pip install -e \".[viz]\")"

BACKGROUND = "#1b1d23"
SCALP_COLOR = "#c8b4a0"
GUIDE_COLOR = "#ffffff"
CLUMP_COLOR = "#40e0ff"
HIGHLIGHT_COLOR = "#ff30c0"
#: Height above the scalp (fraction of the scene's diagonal) of marks drawn on it: clumps, weights.
LIFT = 0.004
#: Opacity of the hair and the guides while a child is highlighted.
DIM_HAIR, DIM_GUIDES = 0.25, 0.3

_WINDOW_KEY = "VTK_DEFAULT_OPENGL_WINDOW"
#: VTK's OpenGL windows that never appear on screen: VTK falls back to them where X fails.
OFFSCREEN_WINDOWS = frozenset({"vtkEGLRenderWindow", "vtkOSOpenGLRenderWindow"})
_ANSI = re.compile(r"\x1b\[[0-9;]*m")

#: Field-data keys that record what :func:`polydata_to_curves` needs to rebuild Curves.
_GROUP_NAMES = "hairtool:group_names"
_PRIMVAR_NAMES = "hairtool:primvar_names"
_PRIMVAR_INTERP = "hairtool:primvar_interpolations"
_PRIMVAR_TYPES = "hairtool:primvar_types"


# ------------------------------------------------------------------------------------ pyvista


def import_pyvista():
    """The pyvista module, or :class:`InputError` (exit 3) naming the ``viz`` extra."""
    try:
        import pyvista
    except ImportError as exc:
        raise InputError(
            f"hairtool inspect needs pyvista, which is not installed or does not import ({exc}): "
            f"install the viz extra: {VIZ_EXTRA}"
        ) from None
    return pyvista


def has_display() -> bool:
    """Whether a window can open here (always on Windows/macOS; X11 or Wayland on Linux)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@contextlib.contextmanager
def _headless_backend(off_screen: bool):
    """While a render window is made: without a display, ask VTK for its EGL window first.

    The VTK wheels (9.4+) pick the OpenGL window class when one is made (X, then EGL, then
    OSMesa); asking for EGL up front skips a failed X connection and its warning, and VTK still
    falls back to OSMesa where EGL does not work. The environment is restored afterwards (child
    processes and later windows are not affected); a ``VTK_DEFAULT_OPENGL_WINDOW`` already set wins.
    """
    if not off_screen or has_display() or _WINDOW_KEY in os.environ:
        yield
        return
    os.environ[_WINDOW_KEY] = "vtkEGLRenderWindow"
    try:
        yield
    finally:
        os.environ.pop(_WINDOW_KEY, None)


#: Renders 8x8 pixels off screen in a child process: exit 0 and the window class when VTK can.
_PROBE = """
import sys
from vtkmodules.vtkCommonCore import vtkUnsignedCharArray
from vtkmodules.vtkRenderingCore import vtkRenderWindow, vtkRenderer
import vtkmodules.vtkRenderingOpenGL2  # registers the OpenGL windows
renderer = vtkRenderer()
renderer.SetBackground(1.0, 0.5, 0.0)
window = vtkRenderWindow()
window.SetOffScreenRendering(1)
window.SetSize(8, 8)
window.AddRenderer(renderer)
window.Render()
pixels = vtkUnsignedCharArray()
window.GetPixelData(0, 0, 7, 7, 1, pixels, 0)
print(window.GetClassName())
sys.exit(0 if pixels.GetValue(0) > 200 and pixels.GetValue(1) > 64 else 3)
"""

#: What to install where VTK cannot render off screen (Debian/Ubuntu package names).
OPENGL_HINT = (
    "install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) or OSMesa (libosmesa6), "
    "or run under a virtual X server (apt-get install xvfb xauth; xvfb-run -a hairtool inspect ...)"
)


@functools.cache
def offscreen_backend() -> str:
    """The VTK window class that renders off screen here (e.g. ``vtkEGLRenderWindow``).

    Probed once per process in a child process, because a VTK that finds no usable OpenGL can
    crash the process that asks. Raises :class:`InputError` (exit 3) naming what to install.
    """
    import_pyvista()
    env = dict(os.environ)
    if not has_display():
        env.setdefault(_WINDOW_KEY, "vtkEGLRenderWindow")
    try:
        run = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=120
        )
    except subprocess.TimeoutExpired:
        raise InputError(f"VTK's off-screen render test did not finish in 120 s: {OPENGL_HINT}") from None
    if run.returncode != 0:
        tail = " | ".join(_ANSI.sub("", run.stderr).strip().splitlines()[-2:])
        raise InputError(
            f"VTK cannot render off screen here (test render exit {run.returncode}: {tail}): {OPENGL_HINT}"
        )
    return run.stdout.strip().splitlines()[-1]


# -------------------------------------------------------------------------------- conversions


def curve_of_points(counts: np.ndarray) -> np.ndarray:
    """(P,) int64 curve index of every point."""
    counts = np.asarray(counts, np.int64)
    return np.repeat(np.arange(len(counts)), counts)


def point_tangents(curves: Curves) -> np.ndarray:
    """(P, 3) float32 unit tangents along each curve's control polygon.

    Sum of the unit vectors of the segments before and after each point; points on
    zero-length segments (repeated control points) take the nearest nonzero tangent of their
    curve; a curve with no nonzero segment gets zeros.
    """
    p = np.asarray(curves.points, np.float64)
    n = len(p)
    if n == 0:
        return np.zeros((0, 3), np.float32)
    curve = curve_of_points(curves.counts)
    seg = p[1:] - p[:-1]
    length = np.linalg.norm(seg, axis=1, keepdims=True)
    same = (curve[1:] == curve[:-1])[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        seg = np.where(same & (length > 0), seg / np.where(length > 0, length, 1.0), 0.0)
    t = np.zeros_like(p)
    t[1:] += seg  # segment before each point
    t[:-1] += seg  # segment after
    norm = np.linalg.norm(t, axis=1)
    ok = norm > 1e-12
    t[ok] /= norm[ok, None]
    # fill points without a tangent from the nearest later, then earlier, point of the same curve
    idx = np.arange(n)
    later = np.where(ok, idx, n)
    later = np.minimum.accumulate(later[::-1])[::-1]
    earlier = np.maximum.accumulate(np.where(ok, idx, -1))
    for src in (later, earlier):
        take = ~ok & (src >= 0) & (src < n)
        take[take] &= curve[src[take]] == curve[take]
        t[take] = t[src[take]]
        ok = ok | take
    return t.astype(np.float32)


def _line_cells(counts: np.ndarray) -> np.ndarray:
    """VTK legacy cell array ``[n0, 0, 1, .., n1, ...]`` for consecutive curves."""
    counts = np.asarray(counts, np.int64)
    c, p = len(counts), int(counts.sum())
    cells = np.empty(c + p, np.int64)
    heads = offsets_from_counts(counts)[:-1] + np.arange(c)
    cells[heads] = counts
    body = np.ones(c + p, bool)
    body[heads] = False
    cells[body] = np.arange(p)
    return cells


def curves_to_polydata(
    curves: Curves,
    point_data: Mapping[str, np.ndarray] | None = None,
    cell_data: Mapping[str, np.ndarray] | None = None,
) -> pyvista.PolyData:
    """Curves as ``pyvista.PolyData`` lines: one line cell per curve, its control points in order.

    Point data: ``tangent`` (P,3) float32 (:func:`point_tangents`), ``width`` (P,) where widths are
    authored, ``curve_index`` (P,) int32, ``guide_index`` (P,) int32 (the ``hairtool:guide``
    primvar of final hair, else the curve itself: guides are their own guide), every vertex
    primvar under its name, then ``point_data`` (each (P,) or (P, k)).
    Cell data: ``basis`` (C,) int8, ``group_id`` (C,) int32, every uniform primvar under its name,
    then ``cell_data`` (each (C,) or (C, k)). Field data: group names and each primvar's
    interpolation and type (constant primvars' values too), for :func:`polydata_to_curves`.
    """
    pv = import_pyvista()
    points = np.ascontiguousarray(curves.points, np.float32).reshape(-1, 3)
    c, p = curves.num_curves, curves.num_points
    poly = pv.PolyData(points, lines=_line_cells(curves.counts)) if c else pv.PolyData(points)
    curve = curve_of_points(curves.counts).astype(np.int32)
    poly.point_data["tangent"] = point_tangents(curves)
    if curves.widths is not None:
        poly.point_data["width"] = np.asarray(curves.widths, np.float32)
    poly.point_data["curve_index"] = curve
    guide_pv = curves.primvars.get("hairtool:guide")
    if guide_pv is not None and guide_pv.interpolation == "uniform":
        poly.point_data["guide_index"] = np.asarray(guide_pv.values, np.int32).reshape(-1)[curve]
    else:
        poly.point_data["guide_index"] = curve
    poly.cell_data["basis"] = np.asarray(curves.basis, np.int8)
    poly.cell_data["group_id"] = np.asarray(curves.group_ids, np.int32)
    names, interps, types = [], [], []
    for name, primvar in curves.primvars.items():
        values = np.asarray(primvar.values)
        if primvar.interpolation == "vertex":
            poly.point_data[name] = values
        elif primvar.interpolation == "uniform":
            poly.cell_data[name] = values
        else:
            poly.field_data[name] = values
        names.append(name)
        interps.append(primvar.interpolation)
        types.append(primvar.type_name)
    poly.field_data[_GROUP_NAMES] = np.array(curves.group_names, dtype=str)
    poly.field_data[_PRIMVAR_NAMES] = np.array(names, dtype=str)
    poly.field_data[_PRIMVAR_INTERP] = np.array(interps, dtype=str)
    poly.field_data[_PRIMVAR_TYPES] = np.array(types, dtype=str)
    for what, data, size in (("point_data", point_data, p), ("cell_data", cell_data, c)):
        for name, values in (data or {}).items():
            values = np.asarray(values)
            if len(values) != size:
                raise ValueError(f"{what}[{name!r}] has {len(values)} rows, the curves have {size}")
            getattr(poly, what)[name] = values
    return poly


def _lines_of(poly) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (C+1,), connectivity) of the line cells of a PolyData."""
    lines = poly.GetLines()
    try:
        from vtkmodules.util.numpy_support import vtk_to_numpy

        offsets = vtk_to_numpy(lines.GetOffsetsArray()).astype(np.int64)
        connectivity = vtk_to_numpy(lines.GetConnectivityArray()).astype(np.int64)
        if len(offsets) == 0:
            offsets = np.zeros(1, np.int64)
        return offsets, connectivity
    except Exception:  # an implicit (affine) storage: walk the legacy array instead
        flat = np.asarray(poly.lines, np.int64)
        sizes, i = [], 0
        while i < len(flat):
            sizes.append(flat[i])
            i += flat[i] + 1
        heads = offsets_from_counts(np.asarray(sizes))[:-1] + np.arange(len(sizes))
        body = np.ones(len(flat), bool)
        body[heads] = False
        return offsets_from_counts(np.asarray(sizes)), flat[body]


def polydata_to_curves(poly: pyvista.PolyData) -> Curves:
    """The line cells of a PolyData as Curves (the inverse of :func:`curves_to_polydata`).

    Points are gathered through the line connectivity (so a PolyData whose lines share or skip
    points works too). ``width``, ``basis``, ``group_id`` and the primvars named in the field data
    are restored where present; otherwise curves are linear, in one group, without widths.
    """
    offsets, connectivity = _lines_of(poly)
    counts = np.diff(offsets).astype(np.int32)
    c = len(counts)
    points = np.asarray(poly.points, np.float32).reshape(-1, 3)[connectivity]
    pdata, cdata, fdata = poly.point_data, poly.cell_data, poly.field_data
    # line cells follow any vertex cells in VTK's cell order
    first_line = int(poly.n_verts) if hasattr(poly, "n_verts") else 0
    cells = slice(first_line, first_line + c)

    def cell(name):
        return np.asarray(cdata[name])[cells] if name in cdata else None

    widths = np.asarray(pdata["width"], np.float32)[connectivity] if "width" in pdata else None
    basis = cell("basis")
    group_ids = cell("group_id")
    group_names = tuple(str(s) for s in fdata[_GROUP_NAMES]) if _GROUP_NAMES in fdata else ("/curves",)
    primvars = {}
    if _PRIMVAR_NAMES in fdata:
        for name, interp, type_name in zip(
            fdata[_PRIMVAR_NAMES], fdata[_PRIMVAR_INTERP], fdata[_PRIMVAR_TYPES], strict=True
        ):
            name, interp, type_name = str(name), str(interp), str(type_name)
            if interp == "vertex" and name in pdata:
                values = np.asarray(pdata[name])[connectivity]
            elif interp == "uniform" and name in cdata:
                values = cell(name)
            elif name in fdata:
                values = np.asarray(fdata[name])
            else:
                continue
            primvars[name] = Primvar(np.array(values), interp, type_name)
    return Curves(
        points=points,
        counts=counts,
        basis=np.full(c, Basis.LINEAR, np.int8) if basis is None else basis.astype(np.int8),
        widths=widths,
        group_ids=None if group_ids is None else group_ids.astype(np.int32),
        group_names=group_names,
        primvars=primvars,
    )


def scalp_to_polydata(
    scalp: Scalp, face_values: np.ndarray | Mapping[str, np.ndarray] | None = None
) -> pyvista.PolyData:
    """A Scalp as a triangle ``pyvista.PolyData`` (its V vertices shared, F faces in order).

    Cell data: ``face_id``, ``mesh_id`` (F,) int32, ``normal`` (F,3) geometric face normals, and
    ``face_values``: an (F,) array (stored as ``value``) or {name: (F,) or (F, k)}. Point data:
    ``Normals`` (V,3), the authored corner normals averaged per vertex (smooth shading).
    """
    pv = import_pyvista()
    tris = np.asarray(scalp.triangles, np.int64).reshape(-1, 3)
    f = len(tris)
    faces = np.hstack([np.full((f, 1), 3, np.int64), tris]).reshape(-1)
    poly = pv.PolyData(np.ascontiguousarray(scalp.vertices, np.float32), faces=faces)
    poly.cell_data["face_id"] = np.asarray(scalp.face_ids, np.int32)
    poly.cell_data["mesh_id"] = np.asarray(scalp.mesh_ids, np.int32)
    poly.cell_data["normal"] = np.asarray(scalp.face_normals, np.float32)
    normals = np.zeros((len(scalp.vertices), 3))
    np.add.at(normals, tris.reshape(-1), np.asarray(scalp.normals, np.float64).reshape(-1, 3))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
    poly.point_data["Normals"] = normals.astype(np.float32)
    poly.point_data.active_normals_name = "Normals"
    if face_values is not None:
        items = face_values.items() if isinstance(face_values, Mapping) else [("value", face_values)]
        for name, values in items:
            values = np.asarray(values)
            if len(values) != f:
                raise ValueError(f"face_values[{name!r}] has {len(values)} rows, the scalp has {f} triangles")
            poly.cell_data[name] = values
    return poly


# ------------------------------------------------------------------------------------ colors


def id_colors(ids: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 distinct colors for integer ids (golden-ratio hues: neighbouring ids differ)."""
    ids = np.asarray(ids, np.int64)
    hue = np.mod(ids * 0.6180339887498949 + 0.11, 1.0)
    sat = np.where(ids % 2 == 0, 0.75, 0.55)
    val = np.where(ids % 3 == 0, 0.95, 0.82)
    return _hsv_to_rgb(hue, sat, val)


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    i = np.floor(h * 6.0).astype(np.int64) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = np.stack(
        [
            np.stack([v, t, p], -1),
            np.stack([q, v, p], -1),
            np.stack([p, v, t], -1),
            np.stack([p, q, v], -1),
            np.stack([t, p, v], -1),
            np.stack([v, p, q], -1),
        ],
        0,
    )
    rgb = table[i, np.arange(len(h))]
    return np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)


#: Colors of LOD levels 0, 1, 2, ... (cycled).
LOD_COLORS = np.array(
    [[150, 150, 165], [255, 190, 60], [80, 200, 255], [255, 90, 90], [150, 255, 120], [200, 120, 255]],
    np.uint8,
)


# ------------------------------------------------------------------------------------- views


@dataclass
class InspectView:
    """What a plotter from :func:`make_plotter` shows; kept on it as ``plotter.hairtool``.

    ``layers``: layers drawn; ``skipped``: {layer: why not}; ``highlighted``: the child shown
    highlighted (None: none); ``pick(point)``: highlight the child nearest a 3D point (the
    picking callback); ``highlight(child)``: highlight a child by index.
    """

    data: Any
    show: tuple[str, ...]
    color_by: str
    lod: int
    layers: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    highlighted: int | None = None
    plotter: Any = None
    _tree: Any = None
    _top: Any = None
    _highlight_actors: list = field(default_factory=list)

    # ---------------------------------------------------------------- picking

    def pick(self, point) -> int | None:
        """Highlight the child whose strand (or root) is nearest ``point`` (3,); returns it."""
        if point is None or self.data.bake is None:
            return None
        from scipy.spatial import cKDTree

        hair = self._hair_level()
        if self._tree is None:
            pts = hair.points if hair is not None else self.data.bake.root_position
            self._tree = cKDTree(np.asarray(pts, np.float64))
        _, i = self._tree.query(np.asarray(point, np.float64).reshape(3))
        if hair is not None:
            curve = int(curve_of_points(hair.counts)[i])
            child = int(_uniform(hair, "hairtool:childId", np.arange(hair.num_curves))[curve])
        else:
            child = int(i)
        self.highlight(child)
        return child

    def highlight(self, child: int | None) -> None:
        """Show child ``child``'s strand, its 3 guides (line width by weight) and its clump.

        Drawn in an overlay layer that shares the camera, so the highlight shows through the
        hair and the scalp; the rest of the hair and the guides fade meanwhile. None clears it.
        """
        plotter, data = self.plotter, self.data
        top = self._overlay()
        for actor in self._highlight_actors:
            top.RemoveActor(actor)
        self._highlight_actors = []
        plotter.remove_actor("hl_text", render=False)
        self.highlighted = None
        self._dim(child is not None)
        if child is None:
            plotter.render()  # property changes alone do not re-render
            return
        _check_child(data, child)
        bake = data.bake
        pv = import_pyvista()
        size = _scene_size(data)
        hair = self._hair_level(child)
        guides = bake.guide_indices[child]
        weights = bake.guide_weights[child]
        clump = int(bake.clump_id[child])
        # its clump: the strands, then the centre
        if hair is not None:
            members = np.flatnonzero(_uniform(hair, "hairtool:clumpId", bake.clump_id) == clump)
            if len(members):
                self._add(curves_to_polydata(hair.select(members)), color=CLUMP_COLOR, line_width=1.5)
        self._add(
            pv.Sphere(radius=0.01 * size, center=bake.clump_position[clump].astype(np.float64)),
            color=CLUMP_COLOR,
        )
        # the 3 guides, each as wide as its weight, in its guide color
        for g, w in zip(guides, weights):
            if w > 0:
                color = tuple(id_colors(np.array([g]))[0] / 255.0)
                self._add(
                    curves_to_polydata(data.guides.select([g])), color=color, line_width=2 + 6 * float(w)
                )
        # the child's strand (its root where there is no final hair)
        strand = []
        if hair is not None:
            strand = np.flatnonzero(_uniform(hair, "hairtool:childId", np.arange(hair.num_curves)) == child)
        if len(strand):
            self._add(curves_to_polydata(hair.select(strand)), color=HIGHLIGHT_COLOR, line_width=4)
        else:
            self._add(
                pv.Sphere(radius=0.008 * size, center=bake.root_position[child].astype(np.float64)),
                color=HIGHLIGHT_COLOR,
            )
        text = f"child {child}: guides " + ", ".join(f"{int(g)} ({w:.2f})" for g, w in zip(guides, weights))
        plotter.add_text(f"{text}; clump {clump}", position="upper_left", font_size=10, name="hl_text")
        self.highlighted = int(child)
        plotter.render()

    def _overlay(self):
        """The renderer of layer 1 (drawn over the scene, same camera), made on first use."""
        if self._top is None:
            from vtkmodules.vtkRenderingCore import vtkRenderer

            window, base = self.plotter.render_window, self.plotter.renderer
            window.SetNumberOfLayers(max(2, window.GetNumberOfLayers()))
            top = vtkRenderer()
            top.SetLayer(1)
            top.SetViewport(base.GetViewport())
            top.SetActiveCamera(base.GetActiveCamera())
            top.InteractiveOff()
            window.AddRenderer(top)
            self._top = top
        return self._top

    def _add(self, mesh, **kwargs) -> None:
        """Add an unlit mesh to the overlay layer (built by pyvista, moved to the overlay)."""
        plotter = self.plotter
        actor = plotter.add_mesh(mesh, lighting=False, reset_camera=False, render=False, **kwargs)
        plotter.remove_actor(actor, reset_camera=False, render=False)
        self._overlay().AddActor(actor)
        self._highlight_actors.append(actor)

    def _dim(self, on: bool) -> None:
        """Fade the hair and guides while a child is highlighted (so its strands stand out)."""
        for name, faded in (("hair", DIM_HAIR), ("guides", DIM_GUIDES)):
            actor = self.plotter.actors.get(name)
            if actor is not None:
                actor.prop.opacity = faded if on else 1.0

    def _hair_level(self, child: int | None = None) -> Curves | None:
        """The shown LOD level, or level 0 where ``child`` is not in the shown level."""
        hair = self.data.hair
        if not hair:
            return None
        level = hair[min(self.lod, len(hair) - 1)]
        if child is not None and child not in set(_uniform(level, "hairtool:childId", []).tolist()):
            level = hair[0]
        return level


def _check_child(data, child: int) -> None:
    if data.bake is None:
        raise UsageError(f"{data.source}: highlight_child needs bake data, which this file does not hold")
    n = data.bake.num_children
    if not 0 <= child < n:
        raise UsageError(f"--highlight-child {child}: the bake has {n} children (0 to {n - 1})")


def _uniform(curves: Curves, name: str, default) -> np.ndarray:
    """(C,) values of a uniform primvar of ``curves`` (``default`` where absent)."""
    pv = curves.primvars.get(name)
    if pv is None or pv.interpolation != "uniform":
        return np.asarray(default)
    return np.asarray(pv.values).reshape(curves.num_curves, -1)[:, 0]


def _scene_size(data) -> float:
    pts = [np.asarray(data.guides.points, np.float64).reshape(-1, 3)]
    if data.scalp is not None:
        pts.append(np.asarray(data.scalp.vertices, np.float64))
    allp = np.concatenate(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    return float(np.linalg.norm(allp.max(0) - allp.min(0))) if len(allp) else 1.0


def _subset(n: int, count: int) -> np.ndarray:
    """At most ``count`` indices spread evenly over range(n) (deterministic)."""
    if n <= count:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, count).round().astype(np.int64))


def _check_choices(show: Sequence[str] | str, color_by: str) -> tuple[str, ...]:
    if isinstance(show, str):
        show = [s.strip() for s in show.split(",") if s.strip()]
    show = tuple(dict.fromkeys(show))
    unknown = [s for s in show if s not in LAYERS]
    if unknown:
        raise UsageError(f"--show: unknown layer {', '.join(unknown)} (layers: {', '.join(LAYERS)})")
    if not show:
        raise UsageError(f"--show: no layer named (layers: {', '.join(LAYERS)})")
    if color_by not in COLOR_BY:
        raise UsageError(f"--color-by: {color_by!r} is not one of {', '.join(COLOR_BY)}")
    return show


def _hair_colors(data, hair: Curves, color_by: str) -> tuple[str, np.ndarray, dict]:
    """(array name, (C, ...) per-strand values, add_mesh keywords) for the hair layer."""
    n = hair.num_curves
    if color_by == "guide":
        return "rgb", id_colors(_uniform(hair, "hairtool:guide", np.zeros(n, np.int64))), {"rgb": True}
    if color_by == "clump":
        return "rgb", id_colors(_uniform(hair, "hairtool:clumpId", np.zeros(n, np.int64))), {"rgb": True}
    child = _uniform(hair, "hairtool:childId", np.arange(n)).astype(np.int64)
    if color_by == "weight":
        w = np.asarray(data.bake.guide_weights, np.float32)[child].max(axis=1)
        return (
            "largest guide weight",
            w,
            {"cmap": "viridis", "clim": (1.0 / 3.0, 1.0), "show_scalar_bar": True},
        )
    # lod: the coarsest level that still holds each strand
    coarsest = np.zeros(n, np.int64)
    for i, level in enumerate(data.hair):
        kept = np.isin(child, _uniform(level, "hairtool:childId", []))
        coarsest[kept] = i
    return "rgb", LOD_COLORS[coarsest % len(LOD_COLORS)], {"rgb": True, "coarsest": coarsest}


def _set_camera(plotter, data, up_axis: str) -> None:
    """A three-quarter front view (azimuth 35°, elevation 25°) with the stage's up axis up."""
    up = np.array([0.0, 1.0, 0.0]) if up_axis == "Y" else np.array([0.0, 0.0, 1.0])
    front = np.array([0.0, 0.0, 1.0]) if up_axis == "Y" else np.array([0.0, -1.0, 0.0])
    side = np.cross(up, front)
    az, el = np.radians(35.0), np.radians(25.0)
    direction = np.cos(el) * (np.cos(az) * front + np.sin(az) * side) + np.sin(el) * up
    lo, hi = np.array(plotter.bounds[0::2]), np.array(plotter.bounds[1::2])
    centre = 0.5 * (lo + hi)
    dist = max(float(np.linalg.norm(hi - lo)), 1e-6) * 2.0
    plotter.camera_position = [tuple(centre + dist * direction), tuple(centre), tuple(up)]
    plotter.reset_camera()
    plotter.camera.zoom(1.4)  # reset_camera fits the bounding sphere, with room to spare


def make_plotter(
    source: str | os.PathLike | InspectData,
    show: Sequence[str] | str = DEFAULT_SHOW,
    color_by: str = "guide",
    off_screen: bool = False,
    *,
    highlight_child: int | None = None,
    lod: int = 0,
    window_size: Sequence[int] = (1024, 768),
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    time: float | None = None,
    max_glyphs: int = 400,
) -> pyvista.Plotter:
    """A configured ``pyvista.Plotter`` showing a file's groom, bake and final hair.

    Args:
        source: a USD file (baked or not) or :class:`~hairtool.usd.inspect_io.InspectData`.
        show: layers (see the module docstring), or one comma-separated string. Layers the file
            cannot give (``hair`` of an un-baked groom) are left out and listed in
            ``plotter.hairtool.skipped``.
        color_by: ``guide``, ``clump``, ``weight`` or ``lod`` (the hair layer).
        off_screen: render without a window (``plotter.screenshot(...)``).
        highlight_child: a child index to highlight (as picking it would), or None.
        lod: which LOD level the hair layer shows (run_inspect checks it is one the file has).
        window_size: (width, height) pixels.
        guides, scalp, time: prims and time code to read (files only; see ``read_inspect_data``).
        max_glyphs: most root frames / weight fans drawn (an even subset of the children).
    Returns:
        The plotter; ``plotter.hairtool`` is its :class:`InspectView`. In a window, right-clicking
        over a strand picks its child.
    Raises:
        InputError: pyvista missing (names the ``viz`` extra) or unreadable input.
        UsageError: unknown layer or color, nothing to show, a highlight without bake data.
    """
    pv = import_pyvista()
    show = _check_choices(show, color_by)
    if isinstance(source, str | os.PathLike):
        from hairtool.usd.inspect_io import read_inspect_data

        data = read_inspect_data(source, guides, scalp, time=time)
    else:
        data = source
    if highlight_child is not None:
        _check_child(data, int(highlight_child))
    if color_by == "weight" and "hair" in show and data.hair and data.bake is None:
        raise UsageError(f"{data.source}: --color-by weight needs bake data, which this file does not hold")
    with _headless_backend(off_screen):
        plotter = pv.Plotter(off_screen=off_screen, window_size=list(window_size))
        plotter.render_window.GetClassName()  # the window exists from here on
    plotter.set_background(BACKGROUND)
    view = InspectView(data=data, show=show, color_by=color_by, lod=int(lod), plotter=plotter)
    _set_attribute(plotter, "hairtool", view)
    size = _scene_size(data)
    lift = LIFT * size  # marks on the scalp drawn this far above it (no z-fighting, no chords inside)
    bake = data.bake

    def skip(layer: str, why: str) -> None:
        view.skipped[layer] = why

    # scalp surface, plain or painted with the density
    want_density = "density" in show
    if "scalp" in show or want_density:
        if data.scalp is None:
            for layer in ("scalp", "density"):
                if layer in show:
                    skip(layer, "the file has no scalp mesh")
        else:
            density = data.density if want_density else None
            if want_density and density is None:
                skip("density", "the scalp has no primvars:hairtool:density (not baked)")
            values = {"density": density} if density is not None else None
            poly = scalp_to_polydata(data.scalp, values)
            if density is not None:
                plotter.add_mesh(
                    poly,
                    scalars="density",
                    preference="cell",
                    cmap="viridis",
                    smooth_shading=True,
                    show_scalar_bar=True,
                    scalar_bar_args={"title": "hairs/unit²", **SCALAR_BAR},
                    name="density",
                )
                view.layers.append("density")
                if "scalp" in show:
                    view.layers.append("scalp")
            else:
                plotter.add_mesh(poly, color=SCALP_COLOR, smooth_shading=True, name="scalp")
                if "scalp" in show:
                    view.layers.append("scalp")

    if "guides" in show:
        if data.guides.num_curves:
            with_hair = "hair" in show and bool(data.hair)
            # without final hair, guides colored by guide index are the "hair" (white over hair)
            by_guide = color_by == "guide" and not with_hair
            colors = {"rgb": id_colors(np.arange(data.guides.num_curves))} if by_guide else None
            plotter.add_mesh(
                curves_to_polydata(data.guides, cell_data=colors),
                scalars="rgb" if by_guide else None,
                rgb=by_guide,
                preference="cell",
                color=None if by_guide else GUIDE_COLOR,
                line_width=1 if with_hair else 2,
                lighting=False,
                name="guides",
            )
            view.layers.append("guides")
        else:
            skip("guides", "no guide curves")

    if "hair" in show:
        if not data.hair:
            skip("hair", "the file holds no final hair (<hairtool prim>/hair/lod*): run `hairtool bake`")
        else:
            level = data.hair[min(max(view.lod, 0), len(data.hair) - 1)]
            name, values, kwargs = _hair_colors(data, level, color_by)
            coarsest = kwargs.pop("coarsest", None)
            kwargs.setdefault("show_scalar_bar", False)
            if kwargs.get("show_scalar_bar"):
                kwargs["scalar_bar_args"] = {"title": name, **SCALAR_BAR, "position_x": 0.05}
            poly = curves_to_polydata(level, cell_data={name: values})
            plotter.add_mesh(
                poly, scalars=name, preference="cell", line_width=1, lighting=False, name="hair", **kwargs
            )
            if color_by == "lod" and len(data.hair) > 1:
                labels = [
                    [f"kept to lod{i}: {int(n)}", LOD_COLORS[i % len(LOD_COLORS)] / 255.0]
                    for i, n in enumerate(np.bincount(coarsest, minlength=len(data.hair)))
                ]
                plotter.add_legend(
                    labels, bcolor=None, size=(0.3, 0.045 * len(labels)), loc="lower left", face="-"
                )
            view.layers.append("hair")

    if "clumps" in show:
        if bake is None:
            skip("clumps", "no bake data")
        else:
            k = len(bake.clump_position)
            plotter.add_mesh(
                pv.PolyData((bake.clump_position + lift * bake.clump_normal).astype(np.float32)),
                scalars=id_colors(np.arange(k)) if color_by == "clump" else None,
                rgb=color_by == "clump",
                color=None if color_by == "clump" else CLUMP_COLOR,
                point_size=9,
                render_points_as_spheres=True,
                name="clumps",
            )
            view.layers.append("clumps")

    if "frames" in show:
        frames = _root_frames(data)
        if frames is None:
            skip("frames", "no bake data and no scalp to find guide roots on")
        else:
            pos, normal, tangent = frames
            sel = _subset(len(pos), max_glyphs)
            cloud = pv.PolyData(np.asarray(pos[sel], np.float32))
            cloud.point_data["normal"] = np.asarray(normal[sel], np.float32)
            cloud.point_data["tangent"] = np.asarray(tangent[sel], np.float32)
            arrow = pv.Arrow(tip_length=0.3, tip_radius=0.12, shaft_radius=0.04)
            for vec, color in (("normal", "#4f8cff"), ("tangent", "#ff5a4f")):
                glyphs = cloud.glyph(orient=vec, scale=False, factor=0.04 * size, geom=arrow)
                plotter.add_mesh(glyphs, color=color, name=f"frames_{vec}")
            view.layers.append("frames")

    if "weights" in show:
        if bake is None:
            skip("weights", "no bake data")
        else:
            sel = _subset(bake.num_children, max_glyphs)
            # chords between points of a convex scalp run inside it: lift both ends off the surface
            roots = np.nan_to_num(np.asarray(data.guides.roots, np.float64))
            roots = roots + lift * np.asarray(bake.guide_root_normal, np.float64)
            start = bake.root_position[sel] + lift * np.asarray(bake.root_normal[sel], np.float64)
            start = np.repeat(start, 3, axis=0)
            end = roots[np.asarray(bake.guide_indices)[sel].reshape(-1)]
            pts = np.stack([start, end], axis=1).reshape(-1, 3).astype(np.float32)
            m = len(start)
            lines = np.column_stack([np.full(m, 2), 2 * np.arange(m), 2 * np.arange(m) + 1]).reshape(-1)
            fan = pv.PolyData(pts, lines=lines)
            fan.cell_data["weight"] = np.asarray(bake.guide_weights, np.float32)[sel].reshape(-1)
            plotter.add_mesh(
                fan,
                scalars="weight",
                cmap="cool",
                clim=(0.0, 1.0),
                line_width=2,
                lighting=False,
                show_scalar_bar=False,
                name="weights",
            )
            view.layers.append("weights")

    if not view.layers:
        why = "; ".join(f"{k}: {v}" for k, v in view.skipped.items())
        raise UsageError(f"{data.source}: nothing to show ({why})")
    _set_camera(plotter, data, data.up_axis)
    if highlight_child is not None:
        view.highlight(int(highlight_child))
    if not off_screen and bake is not None:
        plotter.enable_point_picking(
            callback=view.pick,
            show_message="right-click a strand: highlight its child, its 3 guides and its clump",
            font_size=10,
            show_point=False,
        )
    return plotter


def _set_attribute(obj, name: str, value) -> None:
    """Set a new attribute on a pyvista object (pyvista >= 0.46 refuses plain new attributes)."""
    import pyvista

    setter = getattr(pyvista, "set_new_attribute", None)
    if setter is not None:
        setter(obj, name, value)
    else:
        setattr(obj, name, value)


def _root_frames(data) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(positions, normals, tangents) of child roots (baked) or guide roots (un-baked, with a scalp)."""
    if data.bake is not None:
        b = data.bake
        return b.root_position, b.root_normal, b.root_tangent
    if data.scalp is None:
        return None
    from hairtool.bake import guide_frames, surface_frames
    from hairtool.curves import Groom

    groom = Groom(guides=data.guides, scalp=data.scalp, up_axis=data.up_axis, source=data.source)
    face, bary, normal, tangent, _ = guide_frames(groom)
    pos, _, _ = surface_frames(data.scalp, face, bary, data.up_axis)
    return pos, normal, tangent


# -------------------------------------------------------------------------------------- run


def image_stats(image: np.ndarray, background: str = BACKGROUND) -> dict:
    """How much of an (H, W, 3|4) uint8 image differs from the background color."""
    bg = np.array([int(background[i : i + 2], 16) for i in (1, 3, 5)])
    rgb = np.asarray(image)[..., :3].astype(np.int64)
    differs = np.abs(rgb - bg).max(axis=-1) > 8
    return {
        "width": int(rgb.shape[1]),
        "height": int(rgb.shape[0]),
        "non_background_fraction": float(differs.mean()),
    }


def run_inspect(
    path: str | os.PathLike,
    show: Sequence[str] | str = DEFAULT_SHOW,
    color_by: str = "guide",
    screenshot: str | os.PathLike | None = None,
    window_size: Sequence[int] = (1024, 768),
    *,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    highlight_child: int | None = None,
    lod: int = 0,
    time: float | None = None,
) -> dict:
    """What ``hairtool inspect FILE`` does: a window, or with ``screenshot`` an off-screen PNG.

    Returns a JSON-ready dict: ``command``, ``input``, ``layers`` drawn, ``skipped`` {layer: why},
    ``color_by``, ``lod``, ``highlighted``, ``counts`` (guides, scalp triangles, hair strands per
    level, children), and with a screenshot ``screenshot`` (the path) and ``image``
    (:func:`image_stats`) plus ``render_window`` (the VTK window class that drew it).
    Raises:
        InputError: pyvista missing (exit 3, names ``pip install 'hairtool[viz]'``), no off-screen
            OpenGL (names the packages), bad input.
        UsageError: bad layer/color names, nothing to show, no display and no ``screenshot``.
        HairtoolError: the off-screen render came out blank (a broken OpenGL backend).
    """
    import_pyvista()
    show = _check_choices(show, color_by)
    off_screen = screenshot is not None
    if not off_screen and not has_display():
        raise UsageError(
            "hairtool inspect: no display here (DISPLAY/WAYLAND_DISPLAY unset): "
            "render off screen with --screenshot OUT.png"
        )
    from hairtool.usd.inspect_io import read_inspect_data

    if off_screen:
        from hairtool.paths import check_writable

        check_writable(screenshot, "--screenshot", (".png",), "a PNG screenshot")
    data = read_inspect_data(path, guides, scalp, time=time)
    if data.hair:
        check_in_range("--lod", lod, 0, len(data.hair) - 1, f"{os.fspath(path)} has LOD levels")
    elif lod:
        raise UsageError(f"--lod {lod}: {os.fspath(path)} holds no final hair (no LOD levels)")
    if off_screen and not has_display():
        offscreen_backend()  # a clear error instead of a crash where VTK finds no OpenGL
    plotter = make_plotter(
        data,
        show,
        color_by,
        off_screen=off_screen,
        highlight_child=highlight_child,
        lod=lod,
        window_size=window_size,
    )
    view: InspectView = plotter.hairtool
    result = {
        "command": "inspect",
        "input": os.fspath(path),
        "layers": list(view.layers),
        "skipped": dict(view.skipped),
        "color_by": color_by,
        "lod": lod,
        "highlighted": view.highlighted,
        "counts": {
            "guides": data.guides.num_curves,
            "scalp_triangles": 0 if data.scalp is None else data.scalp.num_triangles,
            "hair": [lv.num_curves for lv in data.hair],
            "children": 0 if data.bake is None else data.bake.num_children,
        },
    }
    if off_screen:
        out = os.fspath(screenshot)
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        image = plotter.screenshot(out, return_img=True)
        result["screenshot"] = out
        result["image"] = image_stats(image)
        result["render_window"] = plotter.render_window.GetClassName()
        plotter.close()
        if result["image"]["non_background_fraction"] == 0.0:
            raise HairtoolError(
                f"{out}: the off-screen render is blank ({result['render_window']}): VTK found no working "
                "OpenGL (EGL/OSMesa, or X via xvfb-run); see docs/inspect.md"
            )
    else:
        window = plotter.render_window.GetClassName()
        if window in OFFSCREEN_WINDOWS:
            plotter.close()
            shown = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            raise UsageError(
                f"hairtool inspect: VTK could not open a window on display {shown!r} and fell back to "
                f"{window}, which draws off screen (an X server without GLX, or one that refused the "
                "connection): render with --screenshot OUT.png, or install Mesa's GLX "
                "(apt-get install libglx-mesa0 libgl1-mesa-dri)"
            )
        plotter.show(title=f"hairtool inspect {os.path.basename(os.fspath(path))}")
    return result
