"""Rule-based validation of grooms, in the style of ``usdchecker``.

Two layers:

* :func:`check_raw` on the values as authored (counts, sizes, NaN/inf, vertices per basis):
  an error here means the prim cannot be read at all;
* :func:`check_groom` on the normalized groom (zero-length, near-zero and duplicated guides,
  roots off or inside the scalp, degenerate scalp triangles, missing UVs).

Each :class:`Finding` names the file, prim, attribute and rule, with a count and examples.
Errors make a command fail (exit 3); warnings only with ``--strict``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from hairtool import tolerances as tol
from hairtool.curves import Curves, Groom
from hairtool.errors import InputError, location
from hairtool.normalize import min_vertices, varying_counts

ERROR, WARNING, INFO = "error", "warning", "info"

_TOKENS = {
    "type": ("linear", "cubic"),
    "basis": ("bezier", "bspline", "catmullRom"),
    "wrap": ("nonperiodic", "periodic", "pinned"),
}
_INTERPOLATIONS = ("constant", "uniform", "varying", "vertex", "faceVarying")


@dataclass
class Finding:
    """One rule broken (or one fact worth reporting) on one prim attribute."""

    severity: str
    rule: str
    prim: str
    attribute: str | None
    message: str
    count: int = 1
    examples: list = field(default_factory=list)
    file: str = ""

    def __str__(self) -> str:
        where = location(self.file, self.prim, self.attribute)
        text = f"{self.severity}: {where}: {self.message} [{self.rule}]"
        if self.examples:
            text += f" (e.g. {', '.join(str(e) for e in self.examples)})"
        return text

    def to_json(self) -> dict:
        return asdict(self)


def _examples(mask_or_index: np.ndarray) -> list[int]:
    idx = np.flatnonzero(mask_or_index) if mask_or_index.dtype == bool else mask_or_index
    return [int(i) for i in idx[: tol.MAX_EXAMPLES]]


def raise_on_errors(file: str, findings: list[Finding], strict: bool = False) -> None:
    """Raise :class:`InputError` listing every error (and warning, when strict)."""
    bad = [f for f in findings if f.severity == ERROR or (strict and f.severity == WARNING)]
    if bad:
        lines = "\n  ".join(str(f) for f in bad)
        kind = "error" if any(f.severity == ERROR for f in bad) else "warning (--strict)"
        raise InputError(f"{file}: {len(bad)} validation {kind}(s):\n  {lines}", issues=findings)


# ------------------------------------------------------------------------------ raw values


def check_raw(file: str, raw_curves: list, raw_meshes: list) -> list[Finding]:
    """Findings on authored values; drops malformed primvars from the raw prims (warning)."""
    findings: list[Finding] = []
    for raw in raw_curves:
        findings += _check_raw_curves(file, raw)
    for raw in raw_meshes:
        findings += _check_raw_mesh(file, raw)
    for f in findings:
        f.file = file
    return findings


def _check_raw_curves(file: str, raw) -> list[Finding]:
    out: list[Finding] = []
    p = raw.path

    def add(sev, rule, attr, msg, count=1, examples=None):
        out.append(Finding(sev, rule, p, attr, msg, count, examples or []))

    for attr, allowed in _TOKENS.items():
        value = getattr(raw, "curve_type" if attr == "type" else attr)
        if value not in allowed:
            add(ERROR, "token-allowed", attr, f"is {value!r}; allowed: {', '.join(allowed)}")
    if out:
        return out
    counts = raw.counts
    if len(counts) == 0:
        add(ERROR, "has-curves", "curveVertexCounts", "is empty: the prim holds no curves")
        return out
    negative = counts < 0
    if negative.any():
        add(
            ERROR,
            "counts-non-negative",
            "curveVertexCounts",
            f"has {negative.sum()} negative entries",
            int(negative.sum()),
            _examples(negative),
        )
        return out
    total = int(counts.sum())
    if total != len(raw.points):
        add(
            ERROR,
            "counts-match-points",
            "curveVertexCounts",
            f"sums to {total} but points has {len(raw.points)} entries",
        )
        return out
    bad_points = ~np.isfinite(raw.points).all(axis=1)
    if bad_points.any():
        curve_of = np.repeat(np.arange(len(counts)), counts)
        curves_hit = np.unique(curve_of[bad_points])
        add(
            ERROR,
            "points-finite",
            "points",
            f"has {bad_points.sum()} NaN/inf points in {len(curves_hit)} curves (curve indices shown)",
            int(bad_points.sum()),
            _examples(curves_hit),
        )
    need = min_vertices(raw.curve_type, raw.basis, raw.wrap)
    short = counts < need
    if short.any():
        add(
            ERROR,
            "vertices-for-basis",
            "curveVertexCounts",
            f"{short.sum()} curves have fewer than the {need} vertices a {raw.wrap} "
            f"{raw.curve_type} {raw.basis if raw.curve_type == 'cubic' else ''} curve needs".replace(
                "  ", " "
            ),
            int(short.sum()),
            _examples(short),
        )
    if raw.curve_type == "cubic" and raw.basis == "bezier":
        bad = ((counts % 3) != 0) if raw.wrap == "periodic" else (((counts - 4) % 3) != 0) & (counts >= 4)
        if bad.any():
            rule = "3n" if raw.wrap == "periodic" else "3n+1"
            add(
                ERROR,
                "bezier-vstep",
                "curveVertexCounts",
                f"{bad.sum()} bezier curves do not have {rule} vertices (vstep 3)",
                int(bad.sum()),
                _examples(bad),
            )
    vcounts = varying_counts(counts, raw.curve_type, raw.basis, raw.wrap)
    expected = {"constant": 1, "uniform": len(counts), "varying": int(vcounts.sum()), "vertex": total}
    expected["faceVarying"] = expected["varying"]
    if raw.widths is not None:
        interp = raw.widths_interpolation
        n_expected = expected.get(interp)
        if n_expected is None:
            add(ERROR, "interpolation-allowed", "widths", f"has interpolation {interp!r}")
        elif len(raw.widths) != n_expected:
            add(
                ERROR,
                "widths-count",
                "widths",
                f"has {len(raw.widths)} values but {interp} interpolation over "
                f"{len(counts)} curves / {total} points needs {n_expected}",
            )
        else:
            w = raw.widths
            if not np.isfinite(w).all():
                add(ERROR, "widths-finite", "widths", f"has {(~np.isfinite(w)).sum()} NaN/inf values")
            elif (w < 0).any():
                add(
                    ERROR,
                    "widths-non-negative",
                    "widths",
                    f"has {(w < 0).sum()} negative values (min {w.min():g}); widths are diameters",
                )
            elif (w == 0).any():
                add(
                    WARNING,
                    "widths-positive",
                    "widths",
                    f"has {(w == 0).sum()} zero values: invisible hair",
                    int((w == 0).sum()),
                )
        if raw.wrap == "pinned" and interp == "varying":
            add(
                WARNING,
                "no-varying-on-pinned",
                "widths",
                "is varying on pinned curves, where USD's own size functions disagree; read as spread "
                "evenly over the control points",
            )
    for name in list(raw.primvars):
        pv = raw.primvars[name]
        n_expected = expected.get(pv.interpolation)
        attr = f"primvars:{name}"
        if n_expected is None:
            add(
                WARNING, "interpolation-allowed", attr, f"has interpolation {pv.interpolation!r}: not carried"
            )
            del raw.primvars[name]
        elif len(pv.values) != n_expected:
            add(
                WARNING,
                "primvar-count",
                attr,
                f"has {len(pv.values)} values but {pv.interpolation} needs {n_expected}: not carried",
            )
            del raw.primvars[name]
        elif pv.values.dtype.kind == "f" and not np.isfinite(pv.values).all():
            add(WARNING, "primvar-finite", attr, "has NaN/inf values: carried as they are")
    return out


def _check_raw_mesh(file: str, raw) -> list[Finding]:
    out: list[Finding] = []
    p = raw.path

    def add(sev, rule, attr, msg, count=1, examples=None):
        out.append(Finding(sev, rule, p, attr, msg, count, examples or []))

    fc, fi = raw.face_counts, raw.face_indices
    if len(fc) == 0:
        add(ERROR, "has-faces", "faceVertexCounts", "is empty: the mesh has no faces")
        return out
    if (fc < 0).any() or int(fc.sum()) != len(fi):
        add(
            ERROR,
            "face-counts-match-indices",
            "faceVertexCounts",
            f"sums to {int(fc.sum())} but faceVertexIndices has {len(fi)} entries",
        )
        return out
    if len(fi) and (fi.min() < 0 or fi.max() >= len(raw.points)):
        bad = (fi < 0) | (fi >= len(raw.points))
        add(
            ERROR,
            "indices-in-range",
            "faceVertexIndices",
            f"has {bad.sum()} entries outside 0..{len(raw.points) - 1}",
            int(bad.sum()),
            _examples(bad),
        )
        return out
    if not np.isfinite(raw.points).all():
        bad = ~np.isfinite(raw.points).all(axis=1)
        add(
            ERROR,
            "points-finite",
            "points",
            f"has {bad.sum()} NaN/inf points",
            int(bad.sum()),
            _examples(bad),
        )
    small = fc < 3
    if small.any():
        add(
            WARNING,
            "faces-have-3-vertices",
            "faceVertexCounts",
            f"{small.sum()} faces have fewer than 3 vertices: skipped",
            int(small.sum()),
            _examples(small),
        )
    sizes = {
        "constant": 1,
        "uniform": len(fc),
        "vertex": len(raw.points),
        "varying": len(raw.points),
        "faceVarying": len(fi),
    }
    for name in list(raw.primvars):
        pv = raw.primvars[name]
        if pv.interpolation not in sizes or len(pv.values) != sizes[pv.interpolation]:
            add(
                WARNING,
                "primvar-count",
                f"primvars:{name}",
                f"has {len(pv.values)} values, which does not fit {pv.interpolation} interpolation: "
                "not carried",
            )
            del raw.primvars[name]
    for attr, values, interp in (
        ("primvars:st", raw.st, raw.st_interpolation),
        ("normals", raw.normals, raw.normals_interpolation),
    ):
        if values is None:
            continue
        if interp not in sizes:
            add(ERROR, "interpolation-allowed", attr, f"has interpolation {interp!r}")
        elif len(values) != sizes[interp]:
            add(
                ERROR,
                f"{attr.split(':')[-1]}-count",
                attr,
                f"has {len(values)} values but {interp} interpolation needs {sizes[interp]}",
            )
        elif not np.isfinite(values).all():
            add(ERROR, "values-finite", attr, "has NaN/inf values")
    return out


# ------------------------------------------------------------------------- normalized groom


def curve_lengths(curves: Curves) -> np.ndarray:
    """(C,) polyline length through each curve's control points (float64)."""
    from hairtool.kernels.reduce import polyline_lengths

    out = np.zeros(curves.num_curves, dtype=np.float64)
    polyline_lengths(np.ascontiguousarray(curves.points), curves.offsets, out)
    return out


def _local(curves: Curves, g: int, global_idx: np.ndarray) -> list[int]:
    """Curve indices within their source prim."""
    first = int(np.flatnonzero(curves.group_ids == g)[0]) if (curves.group_ids == g).any() else 0
    return [int(i) - first for i in global_idx[: tol.MAX_EXAMPLES]]


def check_groom(file: str, groom: Groom) -> list[Finding]:
    """Geometric findings on a normalized groom (all warnings or infos)."""
    out: list[Finding] = []
    curves = groom.guides
    size = groom.size
    lengths = curve_lengths(curves)

    def per_group(rule, attr, mask, message):
        for g, name in enumerate(curves.group_names):
            hit = np.flatnonzero(mask & (curves.group_ids == g))
            if len(hit):
                out.append(
                    Finding(
                        WARNING,
                        rule,
                        name,
                        attr,
                        message.format(n=len(hit)),
                        len(hit),
                        _local(curves, g, hit),
                        file,
                    )
                )

    zero = lengths <= tol.ZERO_LENGTH_REL * size
    per_group("strand-length", "points", zero, "{n} strands have zero length (all their points coincide)")
    # zero-length segments inside strands that are not zero-length as a whole
    d = np.diff(curves.points, axis=0)
    seg = np.sqrt(np.einsum("ij,ij->i", d, d))
    inner = np.ones(len(seg), dtype=bool)
    inner[curves.offsets[1:-1] - 1] = False  # the step from one curve's tip to the next root
    curve_of_seg = (
        np.repeat(np.arange(curves.num_curves), curves.counts)[:-1] if len(seg) else seg.astype(int)
    )
    short_seg = inner & (seg <= tol.ZERO_LENGTH_REL * size) & ~zero[curve_of_seg] if len(seg) else inner
    if short_seg.any():
        hit_curves = np.zeros(curves.num_curves, dtype=bool)
        hit_curves[curve_of_seg[short_seg]] = True
        for g, name in enumerate(curves.group_names):
            sel = short_seg & (curves.group_ids[curve_of_seg] == g)
            if sel.any():
                strands = np.flatnonzero(hit_curves & (curves.group_ids == g))
                out.append(
                    Finding(
                        INFO,
                        "segment-length",
                        name,
                        "points",
                        f"{sel.sum()} zero-length segments (repeated points) in {len(strands)} strands",
                        int(sel.sum()),
                        _local(curves, g, strands),
                        file,
                    )
                )
    median = float(np.median(lengths[~zero])) if (~zero).any() else 0.0
    near = ~zero & (lengths < tol.NEAR_ZERO_LENGTH_REL * median)
    per_group(
        "strand-length",
        "points",
        near,
        f"{{n}} strands are shorter than {tol.NEAR_ZERO_LENGTH_REL:.0%} of the median length {median:.4g}",
    )
    per_group(
        "duplicate-guides",
        "points",
        _duplicates(curves, tol.DUPLICATE_REL * size),
        "{n} strands duplicate an earlier strand (same points)",
    )
    # float32 resolution at these coordinates against the strand lengths
    finite = curves.points[np.isfinite(curves.points).all(axis=1)]
    magnitude = float(np.abs(finite).max()) if len(finite) else 0.0
    resolution = magnitude * 2.0**-23
    if resolution > tol.FLOAT32_RESOLUTION_REL * median or (median == 0.0 and magnitude > 0.0):
        loss = (
            "all strands collapse"
            if median == 0
            else f"{resolution / median:.1%} of the median length {median:.3g}"
        )
        out.append(
            Finding(
                WARNING,
                "float32-precision",
                curves.group_names[0],
                "points",
                f"coordinates reach {magnitude:.3g}, where float32 resolves only {resolution:.3g}: {loss}; "
                "move the groom near the origin (its transform) before baking",
                file=file,
            )
        )
    if groom.scalp is None:
        out.append(
            Finding(
                INFO, "has-scalp", "", None, "no scalp Mesh: roots not checked against a surface", file=file
            )
        )
    else:
        out += _check_scalp(file, groom, size)
    return out


def _duplicates(curves: Curves, eps: float) -> np.ndarray:
    """(C,) True for curves equal (to eps) to an earlier curve with the same count."""
    c = curves.num_curves
    dup = np.zeros(c, dtype=bool)
    if c < 2:
        return dup
    offsets = curves.offsets
    nonempty = curves.counts > 0
    roots = np.zeros((c, 3))
    tips = np.zeros((c, 3))
    roots[nonempty] = curves.points[offsets[:-1][nonempty]]
    tips[nonempty] = curves.points[offsets[1:][nonempty] - 1]
    q = max(eps, 1e-30) * 4.0
    key = np.concatenate([curves.counts[:, None], np.round(roots / q), np.round(tips / q)], axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    for k in np.flatnonzero(counts > 1):
        members = np.flatnonzero(inverse == k)
        first = curves.curve(members[0])
        for m in members[1:]:
            if np.abs(curves.curve(m) - first).max() <= eps:
                dup[m] = True
    return dup


def _check_scalp(file: str, groom: Groom, size: float) -> list[Finding]:
    from hairtool.spatial import ScalpLocator

    out: list[Finding] = []
    scalp = groom.scalp
    curves = groom.guides
    areas = scalp.areas
    mean_area = float(areas.mean()) if len(areas) else 0.0
    for k, name in enumerate(scalp.mesh_names):
        mine = scalp.mesh_ids == k
        degenerate = mine & (areas <= tol.DEGENERATE_TRIANGLE_REL * mean_area)
        if degenerate.any():
            faces = np.unique(scalp.face_ids[degenerate])
            out.append(
                Finding(
                    WARNING,
                    "scalp-triangle-area",
                    name,
                    "faceVertexIndices",
                    f"{degenerate.sum()} triangles (from {len(faces)} faces) have zero area",
                    int(degenerate.sum()),
                    _examples(faces),
                    file,
                )
            )
        if scalp.uvs is None:
            out.append(
                Finding(
                    INFO,
                    "scalp-uvs",
                    name,
                    "primvars:st",
                    "has no UVs: density maps are baked per face",
                    file=file,
                )
            )
    if not (areas > 0).any():
        return out
    nonempty = curves.counts > 0
    roots = curves.points[curves.offsets[:-1][nonempty]]
    finite = np.isfinite(roots).all(axis=1)
    hit = ScalpLocator(scalp).query(roots[finite])
    index = np.flatnonzero(nonempty)[finite]
    limit = tol.ROOT_OFF_SCALP_REL * size
    for rule, mask, what in (
        ("root-on-scalp", hit.signed_distance > limit, "lie off the scalp (outside)"),
        ("root-not-inside-scalp", hit.signed_distance < -limit, "lie inside the scalp (behind the surface)"),
    ):
        for g, name in enumerate(curves.group_names):
            sel = mask & (curves.group_ids[index] == g)
            if sel.any():
                d = np.abs(hit.signed_distance[sel])
                out.append(
                    Finding(
                        WARNING,
                        rule,
                        name,
                        "points",
                        f"{sel.sum()} roots {what} by more than {limit:.3g} "
                        f"({tol.ROOT_OFF_SCALP_REL:.0%} of the groom size); "
                        f"distance median {np.median(d):.3g}, max {d.max():.3g}",
                        int(sel.sum()),
                        _local(curves, g, index[sel]),
                        file,
                    )
                )
    return out
