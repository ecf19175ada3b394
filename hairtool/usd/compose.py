"""Output layers that compose over their input instead of copying it.

A bake (or interpolate) output is a new layer whose ``subLayers`` bring in the input by a path
relative to the output, and which holds only what hairtool adds: new prims (the bake data and the
final hair, under one prim of hairtool's) and ``over`` s that add attributes to input prims (the
density primvars on the scalp, ``purpose = "guide"`` on guides). Every prim, attribute and
metadata of the input is then in the composed stage as authored. Why a sublayer and not a
reference: a reference brings one prim (the default prim) and drops the rest of the input's root
prims (cameras, lights, materials beside the groom) and its layer metadata; a sublayer keeps the
whole input at its own paths, and the output adds to it in the same namespace.

USD reads stage metadata (``upAxis``, ``metersPerUnit``, time codes, ``defaultPrim``) from the
root layer only, and scales a sublayer's time by its ``timeCodesPerSecond`` against the root's:
the input's root-layer metadata is copied so the composed stage keeps its units, axis and times.

``flatten`` turns the output into one self-contained layer with the same composed content
(``UsdUtils.FlattenLayerStack``): the input's layer stack is merged in; references, payloads
(hairtool's chunked hair among them) and value clips stay arcs, their relative asset paths
re-anchored to the output's folder.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdUtils, Vt

from hairtool.errors import InputError

#: Root-layer metadata that is not copied from the input (hairtool sets its own).
_NOT_COPIED = {"subLayers", "subLayerOffsets"}


def relative_asset(path: str, folder: str) -> str:
    """``path`` relative to ``folder`` as an anchored USD asset path (``./x`` or ``../x``)."""
    rel = os.path.relpath(os.path.abspath(path), folder).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


def sublayer_inputs(layer: Sdf.Layer, inputs: Sequence[str], final_folder: str) -> None:
    """Sublayer ``inputs`` (strongest first) and copy the first one's root-layer metadata."""
    for path in inputs:
        layer.subLayerPaths.append(relative_asset(path, final_folder))
    source = Sdf.Layer.FindOrOpen(os.path.abspath(inputs[0]))
    for key in source.pseudoRoot.ListInfoKeys():
        if key not in _NOT_COPIED:
            layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))


def set_layer_data(layer: Sdf.Layer, values: dict) -> None:
    """Add ``values`` to the layer's ``customLayerData`` (keeping what the input put there)."""
    data = dict(layer.customLayerData)
    data.update(values)
    layer.customLayerData = data


def flatten(layer_path: str, final_folder: str) -> None:
    """Replace the layer at ``layer_path`` by its flattened layer stack (module docstring)."""

    def anchor(source: Sdf.Layer, asset: str) -> str:
        if not asset or os.path.isabs(asset) or "://" in asset:
            return asset  # absolute, a URI or empty: as authored
        found = source.ComputeAbsolutePath(asset)
        if asset.startswith(("./", "../")) or os.path.exists(found):
            return relative_asset(found, final_folder)  # relative to its layer: to the output now
        return asset  # a search path the resolver finds elsewhere: as authored

    stage = Usd.Stage.Open(layer_path, Usd.Stage.LoadNone)
    flat = UsdUtils.FlattenLayerStack(stage, anchor)
    folder, name = os.path.split(layer_path)
    tmp = os.path.join(folder, f".flat{name}")
    flat.Export(tmp)
    del stage, flat
    os.replace(tmp, layer_path)


def check_composition(stage: Usd.Stage, file: str) -> None:
    """Raise :class:`InputError` naming the first layer the stage cannot find or read.

    A composed output whose input (or ``OUT_data/``) did not move with it is one such case: the
    message says which asset is missing and where it was looked for.
    """
    errors = stage.GetCompositionErrors()
    for error in errors:
        text = str(error)
        if type(error).__name__ in ("ErrorInvalidAssetPath", "ErrorInvalidSublayerPath"):
            asset = text.split("@")[1] if text.count("@") >= 2 else text
            raise InputError(
                f"{file}: a layer it composes is missing or unreadable: {asset} "
                "(copy a hairtool output with its OUT_data/ folder; a composed output also needs its "
                "input at the same relative path, or write one self-contained layer with --flatten)"
            )


# ------------------------------------------------------------------------------ what is added


def hairtool_root(stage: Usd.Stage, guide_paths: Sequence[str], requested: str = "") -> str:
    """The prim under which an output puts its bake and hair (README, "Output").

    ``requested`` (recipe ``[output].prim``) where set; else ``<default prim>/hairtool`` where
    the stage's default prim is not a gprim, else ``/<first guide's root prim>/hairtool`` where
    that is not a gprim, else ``/hairtool``.
    """
    if requested:
        return requested.rstrip("/")
    candidates = []
    default = stage.GetDefaultPrim()
    if default:
        candidates.append(default)
    if guide_paths:
        top = Sdf.Path(guide_paths[0]).GetPrefixes()[0]
        candidates.append(stage.GetPrimAtPath(top))
    for prim in candidates:
        if prim and not prim.IsA(UsdGeom.Gprim) and not prim.IsInstanceProxy():
            return f"{prim.GetPath()}/hairtool"
    return "/hairtool"


def check_not_a_bake(stage: Usd.Stage, file: str) -> None:
    """Exit 2 for a bake output given to ``bake``: its groom is the layer it composes over."""
    from hairtool.errors import UsageError

    for prim in stage.Traverse():
        if prim.HasAPI("HairtoolBakeAPI"):
            below = list(stage.GetRootLayer().subLayerPaths)
            hint = f"; it composes over {', '.join(below)}" if below else ""
            raise UsageError(
                f"{file}: is a bake output (it holds {prim.GetPath()}); bake the groom it was made "
                f"from{hint}, or use `hairtool interpolate` to re-apply this bake"
            )


def check_free(stage: Usd.Stage, file: str, path: str, what: str) -> None:
    """Exit 2 where ``path`` (or an ancestor's type) would make the output replace input data."""
    from hairtool.errors import UsageError

    if not Sdf.Path.IsValidPathString(path) or not Sdf.Path(path).IsAbsoluteRootOrPrimPath():
        raise UsageError(f"{what} {path!r}: not an absolute prim path (e.g. /Groom/hairtool)")
    prim = stage.GetPrimAtPath(path)
    if prim and prim.IsValid():
        raise UsageError(
            f"{file}:{path}: exists in the input; hairtool never writes over an input prim. Set "
            "another path with --set output.prim=/PATH"
        )
    for prefix in Sdf.Path(path).GetPrefixes()[:-1]:
        parent = stage.GetPrimAtPath(prefix)
        if parent and parent.IsA(UsdGeom.Gprim):
            raise UsageError(
                f"{file}:{prefix}: is a {parent.GetTypeName()}; {what} {path} cannot go below it "
                "(set another path with --set output.prim=/PATH)"
            )


def check_free_attributes(stage: Usd.Stage, file: str, prims: Sequence[str], names: Sequence[str]) -> None:
    """Exit 2 where an input prim already authors an attribute the output would add."""
    from hairtool.errors import UsageError

    for path in prims:
        prim = stage.GetPrimAtPath(path)
        for name in names:
            attr = prim.GetAttribute(name) if prim else None
            if attr and attr.HasAuthoredValue():
                raise UsageError(
                    f"{file}:{path}.{name}: is authored in the input; hairtool never writes over input "
                    "data (bake the original groom, not a bake output)"
                )


def define_root(stage: Usd.Stage, path: str) -> None:
    """hairtool's prim: an Xform that resets the transform stack, since hairtool writes world
    space (guides and scalp are read with their world transforms applied)."""
    for prefix in Sdf.Path(path).GetPrefixes()[:-1]:
        if not stage.GetPrimAtPath(prefix):
            UsdGeom.Xform.Define(stage, prefix)
    UsdGeom.Xform.Define(stage, path).SetResetXformStack(True)


def author_face_primvars(
    stage: Usd.Stage, scalp, values: dict[str, np.ndarray], face_counts: Sequence[int]
) -> None:
    """``over`` s adding uniform float primvars to the scalp meshes: one value per source polygon,
    the area-weighted mean of the per-triangle ``values`` ({name: (F,)}) of its triangles.

    ``face_counts``: the number of polygons of each scalp mesh (``faceVertexCounts`` length).
    """
    areas = scalp.areas.astype(np.float64)
    for k, path in enumerate(scalp.mesh_names):
        sel = np.flatnonzero(scalp.mesh_ids == k)
        faces = scalp.face_ids[sel]
        weight = np.bincount(faces, areas[sel], minlength=face_counts[k])
        api = UsdGeom.PrimvarsAPI(stage.OverridePrim(path))
        for name, per_triangle in values.items():
            v = np.asarray(per_triangle, np.float64)[sel]
            total = np.bincount(faces, v * areas[sel], minlength=face_counts[k])
            plain = np.bincount(faces, v, minlength=face_counts[k]) / np.maximum(
                np.bincount(faces, minlength=face_counts[k]), 1
            )
            mean = np.where(weight > 0, total / np.where(weight > 0, weight, 1.0), plain)
            pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform)
            pv.Set(Vt.FloatArray.FromNumpy(mean.astype(np.float32)))


def author_guide_purpose(stage: Usd.Stage, input_stage: Usd.Stage, paths: Sequence[str]) -> None:
    """``purpose = "guide"`` on the guide prims whose input authors no purpose: USD's purpose for
    geometry that guides, so usdview and other Hydra viewers draw the hair, not the guides."""
    for path in paths:
        attr = UsdGeom.Imageable(input_stage.GetPrimAtPath(path)).GetPurposeAttr()
        if not attr.HasAuthoredValue():
            UsdGeom.Imageable(stage.OverridePrim(path)).CreatePurposeAttr(UsdGeom.Tokens.guide)


def face_counts(stage: Usd.Stage, meshes: Sequence[str]) -> list[int]:
    """The number of polygons of each Mesh prim (its ``faceVertexCounts`` length)."""
    return [len(UsdGeom.Mesh(stage.GetPrimAtPath(m)).GetFaceVertexCountsAttr().Get() or []) for m in meshes]


def set_assets(stage: Usd.Stage, prim: str, values: dict[str, str]) -> None:
    """Asset-valued attributes of ``prim`` ({attribute: asset path})."""
    target = stage.GetPrimAtPath(prim)
    for name, asset in values.items():
        target.GetAttribute(name).Set(Sdf.AssetPath(asset))


def stage_metadata(stage: Usd.Stage, up_axis: str, meters_per_unit: float, root: str) -> None:
    """What the input's root layer does not set: the up axis, the units and a default prim."""
    layer = stage.GetRootLayer()
    if not layer.pseudoRoot.HasInfo("upAxis"):
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
    if not layer.pseudoRoot.HasInfo("metersPerUnit"):
        UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit)
    if not layer.defaultPrim:
        layer.defaultPrim = Sdf.Path(root).GetPrefixes()[0].name


def time_range(stage: Usd.Stage, start: float, end: float) -> None:
    """Start and end time codes, where the input's root layer does not set them."""
    layer = stage.GetRootLayer()
    if not layer.HasStartTimeCode():
        layer.startTimeCode = float(start)
    if not layer.HasEndTimeCode():
        layer.endTimeCode = float(end)
