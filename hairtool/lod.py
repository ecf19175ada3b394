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

    A level's width factor is its ``width_scale`` or, where that is 0, 1/fraction (the total
    projected width of the kept strands matches the full groom's, so the coverage of strands thinner
    than a pixel holds: alpha is proportional to width there), times the artist width map.
    """
    plans = []
    for i, level in enumerate(recipe["lod"]):
        fraction = float(level["fraction"])
        keep_prob = np.full(bake.num_children, fraction)
        if bake.lod_density is not None:
            keep_prob = keep_prob * bake.lod_density[:, i]
        children = np.flatnonzero(bake.lod_rank < keep_prob)
        scale = float(level["width_scale"]) or 1.0 / fraction
        mult = np.full(len(children), scale)
        if bake.lod_width is not None:
            mult = mult * bake.lod_width[children, i]
        plans.append(LevelPlan(children, int(level["points"]), mult, float(level["distance"])))
    return plans


#: Continuous LOD: of each level's distance interval, the last quarter blends into the next level.
BLEND_BAND = 0.25
#: A child level i + 1 drops fades out over this share of the blend (staggered by its rank).
FADE_SHARE = 0.25


def blend_plan(bake: Bake, recipe: dict, level: float) -> LevelPlan:
    """The LOD between level ``i = floor(level)`` and ``i + 1`` at ``s = level - i`` (continuous LOD,
    the seed's "fewer lines, thicker lines" changing with distance): level i's children (a superset
    of level i + 1's: ranks below non-increasing fractions); the ones level i + 1 drops fade out one
    after another, a child at position ``t`` in the dropped ranks (0 next to the kept ones' edge...)
    over ``s`` in ``[t (1 - w), t (1 - w) + w]`` (``w`` = :data:`FADE_SHARE`), so on average ``1 - s``
    of them are left; the strands drawn widen so the drawn width (their number times their width
    factor) moves linearly from level i's to level i + 1's (the full groom's where both levels
    compensate automatically, 1 / fraction: the coverage holds; artist width maps lerped too). The drawn
    groom changes continuously with s: no strand pops between frames. s = 0 is level i exactly and
    s = 1 level i + 1's strands and widths; the samples per strand are level i's (they switch at 1)."""
    plans = plan_levels(bake, recipe)
    i = min(max(int(np.floor(level)), 0), len(plans) - 1)
    s = float(level) - i
    if i >= len(plans) - 1 or s <= 0.0:
        return plans[i]
    s = min(s, 1.0)
    lv_a, lv_b = recipe["lod"][i], recipe["lod"][i + 1]
    children = plans[i].children
    f_a, f_b = float(lv_a["fraction"]), float(lv_b["fraction"])
    p_a = np.full(len(children), f_a)
    p_b = np.full(len(children), f_b)
    if bake.lod_density is not None:
        p_a = p_a * bake.lod_density[children, i]
        p_b = p_b * bake.lod_density[children, i + 1]
    rank = bake.lod_rank[children]
    dropped = rank >= p_b
    t = np.where(dropped, (p_a - rank) / np.maximum(p_a - p_b, 1e-12), 0.0).clip(0.0, 1.0)
    w = FADE_SHARE
    fade = np.where(dropped, np.clip(1.0 - (s - t * (1.0 - w)) / w, 0.0, 1.0), 1.0)
    ws_a, ws_b = float(lv_a["width_scale"]), float(lv_b["width_scale"])
    scale_a = ws_a or 1.0 / f_a
    scale_b = ws_b or 1.0 / f_b
    # the drawn width (strands drawn x their width factor) goes linearly from level i's to level
    # i + 1's as the staggered fades take the dropped strands away (mean(fade) of level i's strands are
    # left: from 1 at s = 0 to level i + 1's share at s = 1, not linearly in s), and the strands drawn
    # share it: with automatic widths (1 / fraction) on both sides it stays the full groom's
    left = fade.mean() if len(fade) else 1.0
    end = float(np.mean(~dropped)) if len(fade) else 1.0
    h = (1.0 - left) / (1.0 - end) if end < 1.0 else s
    g = 1.0 - (1.0 - f_b / f_a) * h  # the fraction drawn, relative to level i's (exact at both ends)
    drawn_width = scale_a * f_a + h * (scale_b * f_b - scale_a * f_a)
    scale = drawn_width / (f_a * g)
    mult = np.full(len(children), scale) * fade
    if bake.lod_width is not None:
        wa, wb = bake.lod_width[children, i], bake.lod_width[children, i + 1]
        mult = mult * (wa + s * (wb - wa))
    return LevelPlan(children, plans[i].points, mult, plans[i].distance)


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
