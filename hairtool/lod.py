"""LOD chain (seed: "fewer lines, thicker lines, fewer segments; procedural or artist maps")."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from hairtool.bake import Bake
from hairtool.curves import Primvar
from hairtool.interpolate import Interpolator


@dataclass
class HairLevel:
    """One LOD level: points (N, S, 3) or {time: (N, S, 3)}, widths (N, S), uniform primvars."""

    points: np.ndarray | Mapping[float, np.ndarray]
    widths: np.ndarray
    distance: float = 0.0
    primvars: dict[str, Primvar] = field(default_factory=dict)


@dataclass
class LevelSource:
    """One LOD level made on demand: ``make(start, stop)`` is the :class:`HairLevel` of its
    children ``start:stop`` (in the level's order), so a writer can hold one chunk at a time."""

    num_children: int
    distance: float
    make: Callable[[int, int], HairLevel]


@dataclass(frozen=True)
class LevelPlan:
    """Which children a level keeps, with how many points and what width factor."""

    children: np.ndarray  # (N_l,) int64 indices into the bake's children
    points: int
    width_multiplier: np.ndarray  # (N_l,) float
    distance: float


def plan_levels(bake: Bake, recipe: dict) -> list[LevelPlan]:
    """Children of each level: rank < fraction x (artist LOD density map); widths x the coverage factor.

    A level's width factor is its ``width_scale`` or, where that is 0, 1/sqrt(fraction) (the
    total projected width of the kept strands matches the full groom's), times the artist width map.
    """
    plans = []
    for i, level in enumerate(recipe["lod"]):
        fraction = float(level["fraction"])
        keep_prob = np.full(bake.num_children, fraction)
        if bake.lod_density is not None:
            keep_prob = keep_prob * bake.lod_density[:, i]
        children = np.flatnonzero(bake.lod_rank < keep_prob)
        scale = float(level["width_scale"]) or 1.0 / np.sqrt(fraction)
        mult = np.full(len(children), scale)
        if bake.lod_width is not None:
            mult = mult * bake.lod_width[children, i]
        plans.append(LevelPlan(children, int(level["points"]), mult, float(level["distance"])))
    return plans


def level_primvars(bake: Bake, children: np.ndarray) -> dict[str, Primvar]:
    """Uniform primvars a renderer or a later tool needs on the output curves."""
    children = np.asarray(children)
    n = len(children)
    every = n == bake.num_children and (n == 0 or (children[0] == 0 and (np.diff(children) == 1).all()))

    def pick(values, dtype):  # every child in order (level 0): no gather
        return np.asarray(values if every else values[children], dtype)

    weights, indices = pick(bake.guide_weights, None), pick(bake.guide_indices, None)
    dominant = np.take_along_axis(indices, np.argmax(weights, axis=1)[:, None], axis=1)[:, 0]
    out = {
        "hairtool:childId": Primvar(children.astype(np.int32), "uniform", "int[]"),
        "hairtool:guide": Primvar(dominant.astype(np.int32), "uniform", "int[]"),
        "hairtool:clumpId": Primvar(pick(bake.clump_id, np.int32), "uniform", "int[]"),
        "hairtool:group": Primvar(pick(bake.group, np.int32), "uniform", "int[]"),
    }
    if bake.root_uv is not None:
        out["hairtool:rootUV"] = Primvar(pick(bake.root_uv, np.float32), "uniform", "texCoord2f[]")
    return out


def interpolate_levels(
    interpolator: Interpolator,
    guide_points_by_time: Mapping[float, np.ndarray] | None = None,
):
    """All LOD levels as :class:`HairLevel`, static or per time code."""
    bake, recipe = interpolator.bake, interpolator.recipe
    levels = []
    for plan in plan_levels(bake, recipe):
        if guide_points_by_time:
            frames = {}
            widths = None
            for t, pts in guide_points_by_time.items():
                frames[t], widths = interpolator(
                    pts,
                    num_samples=plan.points,
                    children=plan.children,
                    width_multiplier=plan.width_multiplier,
                )
            points = frames
        else:
            points, widths = interpolator(
                None, num_samples=plan.points, children=plan.children, width_multiplier=plan.width_multiplier
            )
        levels.append(HairLevel(points, widths, plan.distance, level_primvars(bake, plan.children)))
    return levels
