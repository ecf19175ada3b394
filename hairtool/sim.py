"""Guide dynamics (issue 21): the solver's interface, independent of USD.

``hairtool/simulate.py`` reads the scene (guides, scalp animation, UsdPhysics scene, colliders, wind,
strand material), binds the roots and writes the result; this module steps the strands. Units: stage
units for lengths, seconds for time; masses from ``Material.density`` (kg/m^3) and
``meters_per_unit``.

Everything here is in float64. The kernels are in ``hairtool/kernels/sim.py`` (serial ``nogil``
kernels over a range of strands, run by ``hairtool.kernels.threads.parallel_range``); the plain-numpy
twins are in ``tests/test_sim_solver.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Material:
    """Strand material and solver settings (recipe ``[simulate]`` defaults, overridden per guides prim by
    the ``HairtoolStrandMaterialAPI`` schema)."""

    radius: float = 0.004  # strand radius in stage units (collision margin); 40 um in cm
    density: float = 1300.0  # kg/m^3 (keratin)
    young_modulus: float = 3.0e9  # Pa: bending stiffness EI = E * pi r^4 / 4 (r in metres)
    stretch_compliance: float = 0.0  # XPBD compliance of the segment lengths (m/N); 0: inextensible
    bend_compliance_scale: float = 1.0  # multiplies the bending compliance the rod model gives (1: physical)
    shape_stiffness: float = 0.0  # 0..1 pull toward the rest pose in the root frame per substep (global shape)
    damping: float = 0.5  # velocity damping, 1/s (v *= exp(-damping dt))
    friction: float = 0.3  # Coulomb friction coefficient at colliders
    substeps: int = 8  # substeps per output frame
    iterations: int = 4  # constraint iterations per substep
    clamp_root: bool = True  # the second point follows the root frame too (a clamped rod); False: pinned


@dataclass(frozen=True)
class Collider:
    """One kinematic collider, sampled at every output frame (arrays with a leading frame axis F).

    kind "sphere": ``center`` (F, 3), ``radius`` (F,). "capsule": ``p0``, ``p1`` (F, 3), ``radius`` (F,).
    "plane": ``point``, ``normal`` (F, 3) (the solid side is behind the normal). "cube": ``matrix``
    (F, 4, 4) local-to-stage (row vectors, USD's convention) and ``half`` (F, 3) half extents in local
    units. "mesh": ``points`` (F, V, 3) and ``triangles`` (T, 3) (closed, consistently wound).
    ``path``: the prim it came from."""

    kind: str
    path: str
    arrays: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Wind:
    """Wind from a ``HairtoolWindAPI`` prim: ``velocity`` (F, 3) stage units/s per output frame,
    ``turbulence`` (F,) relative gust amplitude (0..1), ``drag`` coefficient; ``seed`` for the gusts."""

    path: str
    velocity: np.ndarray
    turbulence: np.ndarray
    drag: float = 1.0
    seed: int = 0


@dataclass(frozen=True)
class Effects:
    """What the scene declares; an absent effect is never evaluated. ``gravity``: (3,) stage units/s^2
    or None."""

    gravity: np.ndarray | None = None
    colliders: tuple[Collider, ...] = ()
    wind: Wind | None = None


@dataclass
class SimResult:
    """``points`` (F, P, 3) and ``velocities`` (F, P, 3) at the output frames, float64; ``plan``: the
    effects that ran and why (for ``--json``); ``timings``: seconds per stage; ``stats``: solver
    figures (vertex-iterations, max penetration)."""

    points: np.ndarray
    velocities: np.ndarray
    plan: list[dict]
    timings: dict
    stats: dict


def simulate_strands(
    rest_points: np.ndarray,  # (P, 3) float64, the guides' rest pose (stage units), strands concatenated
    counts: np.ndarray,  # (S,) int, points per strand (>= 2)
    root_points: np.ndarray,  # (F, S, 3): where each root is at each output frame (from the scalp)
    root_frames: np.ndarray,  # (F, S, 3, 3): each root's rotation at each output frame relative to rest,
    # column vectors: a rest point p of strand s is carried to root_points[f, s] + root_frames[f, s] @ (p - root)
    fps: float,  # output frames per second
    material: Material,
    effects: Effects,
    meters_per_unit: float = 0.01,
) -> SimResult:
    """Step the strands from the rest pose at frame 0 through every output frame: each strand's first
    point (and second, with ``material.clamp_root``) follows its root, linearly interpolated within a
    frame per substep; the rest follow the dynamics the effects declare. Output frame 0 is the rest
    pose carried to frame 0's root placement."""
    raise NotImplementedError("the solver lands with issue 21 (hairtool/kernels/sim.py)")
