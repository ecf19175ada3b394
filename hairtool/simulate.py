"""``hairtool simulate``: guide dynamics from what the scene declares, animated guides back to USD.

1. Read the groom at the rest frame (the first output frame): the guide prims' authored control
   points in world space (also from a bake output, through its ``hairtool:bake:guides``/``scalp``),
   and the scalp at every output frame (points time samples and transform time samples alike).
2. Bind each guide root to its closest scalp triangle and barycentric position at the rest frame
   (:class:`hairtool.spatial.ScalpLocator`, the bake's query) and carry it to every frame: the root
   moves with that point of the triangle, and turns with the triangle's frame (edge tangent,
   geometric normal) relative to its rest frame, so a rigid head motion is reproduced exactly.
3. Gather the effects from the scene only (:mod:`hairtool.usd.sim_io`): gravity from a
   ``UsdPhysics.Scene``, colliders from ``UsdPhysics.CollisionAPI`` prims, wind from
   ``HairtoolWindAPI`` prims; the strand material per guides prim from ``HairtoolStrandMaterialAPI``
   over the recipe's ``[simulate]``. An effect the scene does not declare is not passed to the solver.
4. Step the strands (:func:`hairtool.sim.simulate_strands`, once per distinct material).
5. Write a layer over the input, as ``bake`` writes its output (:mod:`hairtool.usd.compose`,
   :class:`hairtool.usd.output.OutputSet`): ``over`` s of the guide prims with time samples of
   ``points``, ``velocities`` and ``extent``; ``hairtool interpolate --frames`` takes it as the
   animated guides.

Shapes: S strands, P points, F output frames, T scalp triangles.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hairtool.api import Report, _check_not_input, _describe, load
from hairtool.errors import InputError, UsageError, location
from hairtool.progress import Stages


@dataclass
class SimulateReport(Report):
    """The ``--json`` object of ``hairtool simulate``: the common fields plus the plan (every effect
    the scene declares or leaves out, used or not, and why), the frames and the solver's figures."""

    plan: list[dict] = field(default_factory=list)
    solver_plan: list[dict] = field(default_factory=list)
    frames: list[float] = field(default_factory=list)
    fps: float = 0.0
    stats: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = super().to_json()
        out["plan"] = _plain(self.plan)
        out["solver_plan"] = _plain(self.solver_plan)
        out["frames"] = {"first": self.frames[0], "last": self.frames[-1], "count": len(self.frames)}
        out["fps"] = self.fps
        out["stats"] = _plain(self.stats)
        return out

    @property
    def effects_used(self) -> list[str]:
        return sorted(
            {
                e["effect"]
                for e in self.plan
                if e.get("ran") and e["effect"] in ("gravity", "collider", "wind")
            }
        )


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


# ------------------------------------------------------------------------------------- frames


def output_frames(
    frames: Sequence[float] | None,
    time_span: tuple[float, float] | None,
    animated: Sequence[float],
    tcps: float,
) -> tuple[list[float], float]:
    """(frames, fps): ``frames`` as given (evenly spaced), else the stage's time range, else the
    first to the last time sample of the scalp; fps = time codes per second / frame step."""
    if frames is None:
        if time_span is not None and time_span[1] > time_span[0]:
            a, b = time_span
        elif len(animated) >= 2:
            a, b = animated[0], animated[-1]
        else:
            raise UsageError(
                "the stage has no time range and the scalp no animation: say which frames to simulate "
                "with --frames FIRST-LAST"
            )
        frames = list(np.arange(a, b + 0.5, 1.0))
    frames = [float(f) for f in frames]
    if len(frames) < 2:
        raise UsageError(f"--frames: {len(frames)} frame(s); a simulation needs at least 2")
    steps = np.diff(frames)
    if not np.allclose(steps, steps[0], rtol=1e-9, atol=1e-9):
        raise UsageError("--frames: the frames must be evenly spaced (FIRST-LAST or FIRST-LASTxSTEP)")
    return frames, tcps / float(steps[0])


# ------------------------------------------------------------------------------------- roots


def triangle_frames(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3, 3) orthonormal frames of triangles (..., 3 corners, 3), columns (tangent, bitangent,
    normal): tangent along the first edge, normal the geometric normal; and (...,) whether the
    triangle is degenerate (zero area or zero first edge)."""
    e1 = corners[..., 1, :] - corners[..., 0, :]
    e2 = corners[..., 2, :] - corners[..., 0, :]
    n = np.cross(e1, e2)
    ln, lt = np.linalg.norm(n, axis=-1), np.linalg.norm(e1, axis=-1)
    bad = (ln <= 1e-300) | (lt <= 1e-300)
    n = n / np.where(bad, 1.0, ln)[..., None]
    t = e1 / np.where(bad, 1.0, lt)[..., None]
    b = np.cross(n, t)
    frames = np.stack([t, b, n], axis=-1)
    frames[bad] = np.eye(3)
    return frames, bad


@dataclass(frozen=True)
class RootBinding:
    """Each root's scalp triangle ``face`` (S,), barycentric ``bary`` (S, 3) and ``offset`` (S, 3), the
    root minus its closest scalp point at rest (kept in the triangle's frame), and ``distance`` (S,)."""

    face: np.ndarray
    bary: np.ndarray
    offset: np.ndarray
    distance: np.ndarray


def bind_roots(scalp, roots: np.ndarray) -> RootBinding:
    """Bind roots (S, 3) to their closest triangles of ``scalp`` (a :class:`hairtool.curves.Scalp` at
    the rest frame)."""
    from hairtool.spatial import ScalpLocator

    hit = ScalpLocator(scalp).query(roots)
    return RootBinding(hit.face, hit.bary, np.asarray(roots, np.float64) - hit.points, hit.distance)


def root_motion(
    vertices: np.ndarray, triangles: np.ndarray, binding: RootBinding
) -> tuple[np.ndarray, np.ndarray, int]:
    """Where each bound root is at each frame, and its rotation relative to rest.

    ``vertices`` (F, V, 3) scalp vertices per frame (frame 0 the rest frame), ``triangles`` (T, 3).
    Returns root points (F, S, 3), root rotations (F, S, 3, 3) with ``R @ v_rest = v`` (column
    vectors: the triangle's frame at the frame times its rest frame transposed), and the number of
    (frame, root) pairs whose triangle was degenerate (rotation kept from the previous frame).
    """
    corners = vertices[:, triangles[binding.face]]  # (F, S, 3, 3)
    frames, bad = triangle_frames(corners)
    rotation = np.einsum("fsij,skj->fsik", frames, frames[0])
    for f in range(1, len(rotation)):  # a degenerate triangle keeps the last good rotation
        rotation[f][bad[f]] = rotation[f - 1][bad[f]]
    rotation[0] = np.eye(3)
    points = np.einsum("sk,fskd->fsd", binding.bary, corners)
    points += np.einsum("fsij,sj->fsi", rotation, binding.offset)
    return points, rotation, int(bad[1:].sum())


def carried_pose(
    rest_points: np.ndarray, counts: np.ndarray, root_points: np.ndarray, root_frames: np.ndarray
) -> np.ndarray:
    """(F, P, 3): the rest pose moved rigidly with each root (what the output is with no effect)."""
    offsets = np.concatenate([[0], np.cumsum(counts)])
    strand = np.repeat(np.arange(len(counts)), counts)
    local = rest_points - rest_points[offsets[:-1]][strand]
    return root_points[:, strand] + np.einsum("fpij,pj->fpi", root_frames[:, strand], local)


# ------------------------------------------------------------------------------------- material


def material_of(recipe_simulate, authored: dict, meters_per_unit: float, file: str, prim: str | None):
    """A :class:`hairtool.sim.Material`: the recipe's ``[simulate]`` (radius mm -> stage units), each
    authored ``HairtoolStrandMaterialAPI`` attribute over it, checked against the recipe's bounds."""
    import jsonschema

    from hairtool.recipe import recipe_schema, recipe_to_dict
    from hairtool.sim import Material
    from hairtool.usd.sim_io import MATERIAL_ATTRIBUTES

    values = recipe_to_dict(recipe_simulate)
    values["radius"] = values["radius"] * 1e-3 / meters_per_unit
    props = recipe_schema()["properties"]["simulate"]["properties"]
    for key, value in authored.items():
        schema = dict(props[key])
        check = value * meters_per_unit * 1e3 if key == "radius" else value  # bounds in recipe units
        if schema["type"] == "integer":
            check = int(value)
        problem = None
        if isinstance(check, float) and not np.isfinite(check):
            problem = f"{value} is not finite"
        else:
            try:
                jsonschema.validate(check, {k: v for k, v in schema.items() if not k.startswith("x-")})
            except jsonschema.ValidationError as exc:
                problem = exc.message
        if problem:
            raise InputError(
                f"{location(file, prim, MATERIAL_ATTRIBUTES[key])}: {problem} "
                f"(the rule of the recipe's [simulate].{key}) [material-range]"
            )
        values[key] = type(values[key])(value)
    fields = {f.name for f in dataclasses.fields(Material)}
    return Material(**{k: v for k, v in values.items() if k in fields})


# ------------------------------------------------------------------------------------- command


def simulate(
    path: str | os.PathLike,
    output: str | os.PathLike,
    guides: Sequence[str] = (),
    scalp: Sequence[str] = (),
    *,
    frames: Sequence[float] | None = None,
    recipe_path: str | os.PathLike | None = None,
    overrides: dict | None = None,
    stages: Stages | None = None,
    solver=None,
) -> SimulateReport:
    """Simulate the guides of ``path`` over ``frames`` and write ``output``, a layer over ``path``
    (module docstring). ``solver``: the function called in place of
    :func:`hairtool.sim.simulate_strands` (tests). Raises :class:`UsageError` (exit 2) for flags and
    prims that cannot be used, :class:`InputError` (exit 3) for invalid input or recipe; nothing is
    written on error."""
    from hairtool.recipe import load_recipe
    from hairtool.sim import Effects, simulate_strands
    from hairtool.usd import compose
    from hairtool.usd import sim_io as io
    from hairtool.usd.output import OutputSet, check_output_path, new_layer_stage
    from hairtool.usd.read import open_stage

    solver = solver or simulate_strands
    stages = stages or Stages(show=False)
    file = os.fspath(path)
    out = check_output_path(output)
    _check_not_input(out, [path])
    report = SimulateReport("simulate", file, output=os.fspath(output))
    with stages.stage("recipe", "reading the recipe"):
        recipe = load_recipe(recipe_path, overrides or {})
    source = open_stage(file)
    io.check_layers(source, out)
    baked = io.bake_prims(source)
    if baked is not None:
        guides = guides or baked[0]
        scalp = scalp or baked[1]
    from hairtool.usd.read import select_prims

    _, scalp_prims = select_prims(source, file, guides, scalp)
    scalp_paths = [str(p.GetPath()) for p in scalp_prims]
    tcps, span = io.time_info(source)
    frames, fps = output_frames(frames, span, io.animated_times(source, scalp_paths), tcps)
    report.frames, report.fps = frames, fps

    groom, findings = load(file, guides, scalp, stages=stages, time=frames[0])
    _describe(report, groom)
    report.findings = findings
    mpu = groom.meters_per_unit
    with stages.stage("read_scene", f"reading the scene at {len(frames)} frames"):
        strands = io.GuidePrims(source, file, groom.guides.group_names, frames)
        rest, counts = strands.points, strands.counts
        roots = rest[np.concatenate([[0], np.cumsum(counts)[:-1]])]
        plan = []
        if groom.scalp is not None:
            vertices = io.scalp_vertices(
                source, file, groom.scalp.mesh_names, frames, len(groom.scalp.vertices)
            )
            animated = bool(io.animated_times(source, list(groom.scalp.mesh_names)))
            plan.append(
                {
                    "effect": "roots",
                    "prim": ", ".join(groom.scalp.mesh_names),
                    "ran": True,
                    "why": "roots bound to their closest scalp triangles at the rest frame "
                    f"{frames[0]:g}; the scalp is {'animated' if animated else 'static'}",
                }
            )
        gravity, gravity_plan = io.read_gravity(source, file)
        colliders, collider_plan = io.read_colliders(source, file, frames)
        wind, wind_plan = io.read_wind(source, file, frames)
        materials = io.read_materials(source, file, groom.guides.group_names)
    if not collider_plan:
        collider_plan = [
            {
                "effect": "collider",
                "prim": None,
                "ran": False,
                "why": "no prim applies UsdPhysics.CollisionAPI",
            }
        ]
    plan += gravity_plan + collider_plan + wind_plan

    with stages.stage("bind", f"binding {len(counts)} roots to the scalp"):
        if groom.scalp is not None:
            # bound on the float64 rest vertices, so frame 0 carries every root exactly onto itself
            binding = bind_roots(dataclasses.replace(groom.scalp, vertices=vertices[0]), roots)
            root_points, root_frames, degenerate = root_motion(vertices, groom.scalp.triangles, binding)
            report.counts["degenerate_root_frames"] = degenerate
            report.counts["roots_off_scalp"] = int(np.sum(binding.distance > 0.01 * max(groom.size, 1e-30)))
        else:
            root_points = np.broadcast_to(roots, (len(frames), *roots.shape)).copy()
            root_frames = np.broadcast_to(np.eye(3), (len(frames), len(roots), 3, 3)).copy()
            plan.append(
                {
                    "effect": "roots",
                    "prim": None,
                    "ran": False,
                    "why": "no scalp: the roots stay where they are",
                }
            )

    # one material per guides prim (the schema over the recipe); the prims of one material run together
    by_material: dict = {}
    for k, (where, authored) in enumerate(materials):
        material = material_of(recipe.simulate, authored, mpu, file, where)
        by_material.setdefault(material, []).append(k)
        plan.append(
            {
                "effect": "material",
                "prim": groom.guides.group_names[k],
                "ran": True,
                "why": (
                    f"HairtoolStrandMaterialAPI on {where} "
                    f"({', '.join(sorted(authored)) or 'nothing authored'}) over the recipe's [simulate]"
                    if where
                    else "the recipe's [simulate] (no HairtoolStrandMaterialAPI on or above the prim)"
                ),
                "material": dataclasses.asdict(material),
            }
        )
    for where in io.unused_schema_prims(source, groom.guides.group_names):
        plan.append(
            {
                "effect": "material",
                "prim": where,
                "ran": False,
                "why": "HairtoolStrandMaterialAPI on a prim neither a simulated guides prim nor above one",
            }
        )
    effects = Effects(gravity=gravity, colliders=tuple(colliders), wind=wind)
    report.plan = plan

    points = np.empty((len(frames), len(rest), 3))
    velocities = np.empty_like(points)
    point_rows = np.concatenate([[0], np.cumsum(counts)])
    with stages.stage("simulate", f"simulating {len(counts)} guides over {len(frames)} frames"):
        for material, prim_indices in by_material.items():
            curve_idx = np.concatenate(
                [np.arange(len(counts))[strands.curve_slices[k]] for k in prim_indices]
            )
            rows = np.concatenate([np.arange(point_rows[c], point_rows[c + 1]) for c in curve_idx])
            result = solver(
                np.ascontiguousarray(rest[rows]),
                np.ascontiguousarray(counts[curve_idx]),
                np.ascontiguousarray(root_points[:, curve_idx]),
                np.ascontiguousarray(root_frames[:, curve_idx]),
                fps,
                material,
                effects,
                mpu,
            )
            points[:, rows] = result.points
            velocities[:, rows] = result.velocities
            report.solver_plan += list(result.plan)
            for key, value in (result.stats or {}).items():
                report.stats[key] = (
                    value if key not in report.stats else _merge_stat(report.stats[key], value)
                )
            for key, seconds in (result.timings or {}).items():
                stages.timings[f"simulate.{key}"] = stages.timings.get(f"simulate.{key}", 0.0) + seconds
    if not np.all(np.isfinite(points)):
        raise RuntimeError("the solver returned non-finite points")  # a solver bug: exit 1

    root = "/" + groom.guides.group_names[0].strip("/").split("/")[0]
    with OutputSet(out) as files:
        with stages.stage("write", f"writing {out}"), new_layer_stage(files.layer_path) as stage:
            compose.sublayer_inputs(stage.GetRootLayer(), [file], files.folder)
            compose.stage_metadata(stage, groom.up_axis, mpu, root)
            report.written = io.write_guides(stage, strands, frames, points, velocities)
            layer = stage.GetRootLayer()
            layer.startTimeCode, layer.endTimeCode = frames[0], frames[-1]
            files.finish()
            compose.set_layer_data(
                layer,
                {
                    **files.layer_data(),
                    "hairtool:simulate": {
                        "frames": f"{frames[0]:g}-{frames[-1]:g}",
                        "effects": ", ".join(report.effects_used) or "none",
                    },
                },
            )
    report.written += files.written
    report.counts["frames"] = len(frames)
    report.counts["strands"] = int(len(counts))
    report.counts["colliders"] = len(colliders)
    report.timings = stages.report_timings()
    return report


def _merge_stat(a, b):
    """Solver figures of several materials' runs: counts add up, measures take the worst (largest)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a or b
    if isinstance(a, int) and isinstance(b, int):
        return a + b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return max(a, b)
    return a
