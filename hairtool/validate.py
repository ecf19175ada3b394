"""Rule-based validation of grooms, in the style of ``usdchecker``.

Two layers:

* :func:`check_raw` on the values as authored (counts, sizes, NaN/inf, vertices per basis):
  an error here means the prim cannot be read at all; also the zero-length segments as authored
  (not those that normalization adds to pinned and periodic curves);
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


def plural(count: int, noun: str, nouns: str | None = None) -> str:
    """``1 root``, ``2 roots``: a count with its noun in the right number (``nouns``: irregular plural)."""
    count = int(count)
    return f"{count} {noun if count == 1 else nouns or noun + 's'}"


def _verb(count: int, singular: str, plural_form: str) -> str:
    """The verb form that agrees with ``count`` (``has``/``have``, ``lies``/``lie``)."""
    return singular if int(count) == 1 else plural_form


def _examples(mask_or_index: np.ndarray) -> list[int]:
    idx = np.flatnonzero(mask_or_index) if mask_or_index.dtype == bool else mask_or_index
    return [int(i) for i in idx[: tol.MAX_EXAMPLES]]


def raise_on_errors(file: str, findings: list[Finding], strict: bool = False) -> None:
    """Raise :class:`InputError` listing every error (and warning, when strict)."""
    bad = failing(findings, strict)
    if bad:
        lines = "\n  ".join(str(f) for f in bad)
        errors = sum(f.severity == ERROR for f in bad)
        warnings = len(bad) - errors
        what = [plural(errors, "validation error")] if errors else []
        if warnings:
            noun = "warning" if errors else "validation warning"
            what.append(f"{plural(warnings, noun)} (failing with --strict)")
        raise InputError(f"{file}: {' and '.join(what)}:\n  {lines}", issues=findings)


def failing(findings: list[Finding], strict: bool = False) -> list[Finding]:
    """The findings that fail a command: every error, and every warning with ``--strict``."""
    return [f for f in findings if f.severity == ERROR or (strict and f.severity == WARNING)]


# ------------------------------------------------------------------------------ raw values


def check_raw(file: str, raw_curves: list, raw_meshes: list) -> list[Finding]:
    """Findings on authored values; drops malformed primvars from the raw prims (warning)."""
    findings: list[Finding] = []
    for raw in raw_curves:
        findings += _check_raw_curves(file, raw)
    if not any(f.severity == ERROR for f in findings):  # else the groom is not read: no geometry
        findings += _check_segments(raw_curves)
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
            f"has {plural(negative.sum(), 'negative entry', 'negative entries')}",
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
            f"sums to {total} but points has {plural(len(raw.points), 'entry', 'entries')}",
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
            f"has {plural(bad_points.sum(), 'NaN/inf point')} in {plural(len(curves_hit), 'curve')} "
            "(curve indices shown)",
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
            f"{plural(short.sum(), 'curve')} {_verb(short.sum(), 'has', 'have')} fewer than the {need} "
            f"vertices a {raw.wrap} "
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
                f"{plural(bad.sum(), 'bezier curve')} {_verb(bad.sum(), 'does', 'do')} not have {rule} "
                "vertices (vstep 3)",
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
                f"has {plural(len(raw.widths), 'value')} but {interp} interpolation over "
                f"{plural(len(counts), 'curve')} / {plural(total, 'point')} needs {n_expected}",
            )
        else:
            w = raw.widths
            if not np.isfinite(w).all():
                add(
                    ERROR,
                    "widths-finite",
                    "widths",
                    f"has {plural((~np.isfinite(w)).sum(), 'NaN/inf value')}",
                )
            elif (w < 0).any():
                add(
                    ERROR,
                    "widths-non-negative",
                    "widths",
                    f"has {plural((w < 0).sum(), 'negative value')} (min {w.min():g}); widths are diameters",
                )
            elif (w == 0).any():
                add(
                    WARNING,
                    "widths-positive",
                    "widths",
                    f"has {plural((w == 0).sum(), 'zero value')}: invisible hair",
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
                f"has {plural(len(pv.values), 'value')} but {pv.interpolation} needs {n_expected}: "
                "not carried",
            )
            del raw.primvars[name]
        elif pv.values.dtype.kind == "f" and not np.isfinite(pv.values).all():
            add(WARNING, "primvar-finite", attr, "has NaN/inf values: carried as they are")
    return out


def _check_segments(raw_curves: list) -> list[Finding]:
    """Zero-length segments (repeated points) in the points as authored, in world space.

    Checked here, on the authored values, and not on the normalized groom: normalization repeats a
    pinned curve's end points (twice more for a B-spline, once for a Catmull-Rom) and appends a
    periodic curve's first points (:func:`hairtool.normalize.expansion_index`), which makes zero-length
    segments (or copies of authored ones) that are not in the data. A periodic curve's closing
    segment (last point to first) is checked: a periodic curve that repeats its first point at its end
    has a real repeated point. Strands of zero length as a whole are ``strand-length`` warnings, not
    counted here. The tolerance is :data:`tolerances.ZERO_LENGTH_REL` of the groom size (the diagonal
    of every prim's world-space bounding box, as :attr:`hairtool.curves.Groom.size`).
    """
    from hairtool.kernels.reduce import finite_bounds

    out: list[Finding] = []
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    linear = []
    for raw in raw_curves:
        m3 = np.asarray(raw.world_from_local[:3, :3], dtype=np.float64)
        linear.append(None if np.array_equal(m3, np.eye(3)) else m3.astype(np.float32))
        if len(raw.points) == 0:
            continue
        if np.count_nonzero(m3 - np.diag(np.diag(m3))) == 0:  # scale and translation: the box's corners
            box = np.stack(finite_bounds(np.ascontiguousarray(raw.points))[:2]) * np.diag(m3)
        else:
            box = raw.points.astype(np.float64) @ m3
        box = box + raw.world_from_local[3, :3]
        lo, hi = np.minimum(lo, box.min(axis=0)), np.maximum(hi, box.max(axis=0))
    if not np.isfinite(lo).all():
        return out
    limit = tol.ZERO_LENGTH_REL * float(np.linalg.norm(hi - lo))
    for raw, m3 in zip(raw_curves, linear, strict=True):
        counts = raw.counts
        if len(counts) == 0 or counts.min() < 2:
            continue
        offsets = np.concatenate([[0], np.cumsum(counts)])
        tips = offsets[1:-1] - 1  # the step from one curve's tip to the next root: no segment
        d = np.diff(raw.points, axis=0)
        if m3 is not None:
            d = d @ m3
        squared = np.einsum("ij,ij->i", d, d)
        del d
        squared[tips] = np.inf
        short = np.flatnonzero(squared <= limit * limit)
        closing = None
        if raw.wrap == "periodic":  # the closing segment, last point to first
            closing = raw.points[offsets[1:] - 1] - raw.points[offsets[:-1]]
            closing = np.flatnonzero(np.linalg.norm(closing if m3 is None else closing @ m3, axis=1) <= limit)
        if not len(short) and (closing is None or not len(closing)):
            continue
        seg = np.sqrt(squared)
        seg[tips] = 0.0
        zero_strand = np.add.reduceat(seg, offsets[:-1]) <= limit  # strand-length's, not counted here
        short_curves = np.searchsorted(offsets, short, side="right") - 1
        if closing is not None:
            short_curves = np.concatenate([short_curves, closing])
        short_curves = short_curves[~zero_strand[short_curves]]
        if len(short_curves):
            strands = np.unique(short_curves)
            out.append(
                Finding(
                    INFO,
                    "segment-length",
                    raw.path,
                    "points",
                    f"{plural(len(short_curves), 'zero-length segment')} (repeated points) in "
                    f"{plural(len(strands), 'strand')}",
                    len(short_curves),
                    _examples(strands),
                )
            )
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
            f"sums to {int(fc.sum())} but faceVertexIndices has {plural(len(fi), 'entry', 'entries')}",
        )
        return out
    if len(fi) and (fi.min() < 0 or fi.max() >= len(raw.points)):
        bad = (fi < 0) | (fi >= len(raw.points))
        add(
            ERROR,
            "indices-in-range",
            "faceVertexIndices",
            f"has {plural(bad.sum(), 'entry', 'entries')} outside 0..{len(raw.points) - 1}",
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
            f"has {plural(bad.sum(), 'NaN/inf point')}",
            int(bad.sum()),
            _examples(bad),
        )
    small = fc < 3
    if small.any():
        add(
            WARNING,
            "faces-have-3-vertices",
            "faceVertexCounts",
            f"{plural(small.sum(), 'face')} {_verb(small.sum(), 'has', 'have')} fewer than 3 vertices: "
            "skipped",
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
                f"has {plural(len(pv.values), 'value')}, which {_verb(len(pv.values), 'does', 'do')} not fit "
                f"{pv.interpolation} interpolation: "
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
                f"has {plural(len(values), 'value')} but {interp} interpolation needs {sizes[interp]}",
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


def check_groom(file: str, groom: Groom, scalp_uvs: dict[str, bool] | None = None) -> list[Finding]:
    """Geometric findings on a normalized groom (all warnings or infos). ``scalp_uvs``: which scalp
    meshes author UVs (the normalized scalp has UVs only where all do)."""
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
                        message(len(hit)),
                        len(hit),
                        _local(curves, g, hit),
                        file,
                    )
                )

    zero = lengths <= tol.ZERO_LENGTH_REL * size
    per_group(
        "strand-length",
        "points",
        zero,
        lambda n: (
            f"{plural(n, 'strand')} {_verb(n, 'has', 'have')} zero length "
            f"(all {_verb(n, 'its', 'their')} points coincide)"
        ),
    )
    median = float(np.median(lengths[~zero])) if (~zero).any() else 0.0
    near = ~zero & (lengths < tol.NEAR_ZERO_LENGTH_REL * median)
    per_group(
        "strand-length",
        "points",
        near,
        lambda n: (
            f"{plural(n, 'strand')} {_verb(n, 'is', 'are')} shorter than "
            f"{tol.NEAR_ZERO_LENGTH_REL:.0%} of the median length {median:.4g}"
        ),
    )
    per_group(
        "duplicate-guides",
        "points",
        _duplicates(curves, tol.DUPLICATE_REL * size),
        lambda n: (
            f"{plural(n, 'strand')} {_verb(n, 'duplicates', 'duplicate')} an earlier strand (same points)"
        ),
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
        out += _check_scalp(file, groom, size, scalp_uvs or {})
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


def _check_scalp(file: str, groom: Groom, size: float, scalp_uvs: dict[str, bool]) -> list[Finding]:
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
                    f"{plural(degenerate.sum(), 'triangle')} (from {plural(len(faces), 'face')}) "
                    f"{_verb(degenerate.sum(), 'has', 'have')} zero area",
                    int(degenerate.sum()),
                    _examples(faces),
                    file,
                )
            )
        if scalp.uvs is None and not scalp_uvs.get(name, False):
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
        elif scalp.uvs is None:
            out.append(
                Finding(
                    INFO,
                    "scalp-uvs",
                    name,
                    "primvars:st",
                    "has UVs but another scalp mesh has none: density maps are baked per face",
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
        ("root-on-scalp", hit.signed_distance > limit, "off the scalp (outside its surface)"),
        ("root-inside-scalp", hit.signed_distance < -limit, "inside the scalp (behind its surface)"),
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
                        f"{plural(sel.sum(), 'root')} {_verb(sel.sum(), 'lies', 'lie')} {what} "
                        f"by more than {limit:.3g} "
                        f"({tol.ROOT_OFF_SCALP_REL:.0%} of the groom size); "
                        f"distance median {np.median(d):.3g}, max {d.max():.3g}",
                        int(sel.sum()),
                        _local(curves, g, index[sel]),
                        file,
                    )
                )
    return out
