"""Guide dynamics (issue 21): the solver's interface, independent of USD.

``hairtool/simulate.py`` reads the scene (guides, scalp animation, UsdPhysics scene, colliders, wind,
strand material), binds the roots and writes the result; this module steps the strands. Units: stage
units for lengths, seconds for time; masses from ``Material.density`` (kg/m^3) and
``meters_per_unit``.

Everything here is in float64. The kernels are in ``hairtool/kernels/sim.py`` (serial ``nogil``
kernels over a range of strands, run by ``hairtool.kernels.threads.parallel_range``), the mesh
colliders' trees in ``hairtool/kernels/sim_mesh.py``; the plain-numpy twins are in
``tests/test_sim_solver.py`` and ``tests/test_sim_mesh.py``.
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
    shape_stiffness: float = (
        0.0  # 0..1 pull toward the rest pose in the root frame per substep (global shape)
    )
    damping: float = 0.5  # velocity damping, 1/s (v *= exp(-damping dt))
    friction: float = 0.3  # Coulomb friction coefficient at colliders
    substeps: int = 4  # substeps per output frame (used where ``rate`` is 0)
    iterations: int = 1  # constraint iterations per substep
    clamp_root: bool = True  # the second point follows the root frame too (a clamped rod); False: pinned
    rate: float = 0.0  # substeps per second; > 0 fixes the internal step in seconds whatever the output
    # frame rate (substeps per frame = max(1, round(rate / fps)), so 24, 30 and 60 fps agree); 0: ``substeps``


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
    # column vectors: rest point p of strand s goes to root_points[f, s] + root_frames[f, s] @ (p - rest root)
    fps: float,  # output frames per second
    material: Material,
    effects: Effects,
    meters_per_unit: float = 0.01,
) -> SimResult:
    """Step the strands from the rest pose at frame 0 through every output frame: each strand's first
    point (and second, with ``material.clamp_root``) follows its root, linearly interpolated within a
    frame per substep; the rest follow the dynamics the effects declare. Output frame 0 is the rest
    pose carried to frame 0's root placement.

    With no effect declared (``Effects()``) nothing is simulated: every frame is the rest pose carried by
    its root frame (``root + R (p - rest root)``) and no dynamics or effect kernel runs
    (``stats["kernel_calls"]``). Otherwise the XPBD kernel of :mod:`hairtool.kernels.sim` steps every
    strand (substep ``1 / (fps * substeps_per_frame)``), evaluating only the declared effects; its
    counters are in ``stats["evaluations"]`` (point-substeps with gravity, with wind; point-collider
    distance queries).

    Material notes: ``stretch_compliance`` is per segment (m/N: a segment under tension T stretches by
    ``compliance * T``); bending compliance per interior point is ``bend_compliance_scale * L^2 D / EI``
    (L the child segment's rest length, D the Voronoi length, EI = E pi r^4 / 4, all in metres);
    ``damping`` multiplies the free points' velocities by ``exp(-damping dt)`` every substep (before
    the substep's forces are added, so damping never changes a static equilibrium);
    ``shape_stiffness`` pulls every free point that fraction of the way toward the rest pose carried by
    the root frame per substep; friction is Coulomb against each collider's own motion, limited by the
    depth resolved in the substep. Wind: per substep the wind velocity times ``1 + turbulence * gust``
    (three sines at 0.5, 1.3, 2.9 Hz with phases from ``seed`` and the strand index), and the drag
    acceleration ``drag * (relative wind normal to the strand)``, ``drag`` in 1/s.
    """
    return _simulate(rest_points, counts, root_points, root_frames, fps, material, effects, meters_per_unit)


def effects_declared(effects: Effects) -> bool:
    """Whether the scene declares any effect (gravity, a collider or wind): without one nothing moves."""
    return effects.gravity is not None or len(effects.colliders) > 0 or effects.wind is not None


def substeps_per_frame(material: Material, fps: float) -> int:
    """Substeps per output frame: ``round(rate / fps)`` (at least 1) with a rate, else ``substeps``."""
    if material.rate > 0:
        return max(1, int(round(material.rate / fps)))
    return max(1, int(material.substeps))


def bending_stiffness(material: Material, meters_per_unit: float) -> float:
    """EI in N m^2: E pi r^4 / 4 with r in metres."""
    r = material.radius * meters_per_unit
    return material.young_modulus * np.pi * r**4 / 4.0


_KINDS = {"sphere": 0, "capsule": 1, "plane": 2, "cube": 3, "mesh": 4}


def _per_frame(value, num_frames: int, shape: tuple, name: str) -> np.ndarray:
    a = np.asarray(value, np.float64)
    if a.shape == shape:
        a = np.broadcast_to(a, (num_frames, *shape))
    if a.shape != (num_frames, *shape):
        raise ValueError(f"{name} has shape {a.shape}, expected ({num_frames}, {', '.join(map(str, shape))})")
    return np.ascontiguousarray(a)


def pack_colliders(colliders, num_frames: int, u: float, margin_m: float):
    """The kernel's collider arrays (metres): kinds (K,), prm (F, K, PRM), mesh triangle ranges (K, 2),
    mesh points (F, V, 3), mesh triangles (T, 3)."""
    from hairtool.kernels import sim as ks

    K = len(colliders)
    kinds = np.zeros(K, np.int64)
    prm = np.zeros((num_frames, max(K, 0), ks.PRM), np.float64)
    tri_range = np.zeros((K, 2), np.int64)
    mesh_pts_list, mesh_tris_list = [], []
    v_base = t_base = 0
    for k, c in enumerate(colliders):
        if c.kind not in _KINDS:
            raise ValueError(f"{c.path}: collider kind {c.kind!r} is not one of {sorted(_KINDS)}")
        kinds[k] = _KINDS[c.kind]
        a = c.arrays
        try:
            if c.kind == "sphere":
                prm[:, k, 0:3] = _per_frame(a["center"], num_frames, (3,), f"{c.path} center") * u
                prm[:, k, 3] = _per_frame(a["radius"], num_frames, (), f"{c.path} radius") * u
            elif c.kind == "capsule":
                prm[:, k, 0:3] = _per_frame(a["p0"], num_frames, (3,), f"{c.path} p0") * u
                prm[:, k, 3:6] = _per_frame(a["p1"], num_frames, (3,), f"{c.path} p1") * u
                prm[:, k, 6] = _per_frame(a["radius"], num_frames, (), f"{c.path} radius") * u
            elif c.kind == "plane":
                prm[:, k, 0:3] = _per_frame(a["point"], num_frames, (3,), f"{c.path} point") * u
                nrm = _per_frame(a["normal"], num_frames, (3,), f"{c.path} normal")
                length = np.linalg.norm(nrm, axis=1, keepdims=True)
                if np.any(length <= 0):
                    raise ValueError(f"{c.path}: plane normal has zero length")
                prm[:, k, 3:6] = nrm / length
            elif c.kind == "cube":
                m = _per_frame(a["matrix"], num_frames, (4, 4), f"{c.path} matrix")
                prm[:, k, 0:9] = (m[:, :3, :3] * u).reshape(num_frames, 9)
                prm[:, k, 9:12] = m[:, 3, :3] * u
                prm[:, k, 12:15] = _per_frame(a["half"], num_frames, (3,), f"{c.path} half")
            else:
                pts = np.asarray(a["points"], np.float64)
                if pts.ndim == 2:
                    pts = np.broadcast_to(pts, (num_frames, *pts.shape))
                if pts.ndim != 3 or pts.shape[0] != num_frames or pts.shape[2] != 3:
                    raise ValueError(f"{c.path} points has shape {pts.shape}, expected ({num_frames}, V, 3)")
                tris = np.asarray(a["triangles"], np.int64).reshape(-1, 3)
                if tris.size and (tris.min() < 0 or tris.max() >= pts.shape[1]):
                    raise ValueError(f"{c.path} triangles index outside 0..{pts.shape[1] - 1}")
                pts = pts * u
                centre = pts.mean(axis=1)
                radius = np.linalg.norm(pts - centre[:, None, :], axis=2).max(axis=1)
                prm[:, k, 0:3] = centre
                # bounding sphere with the margin (1 % slack); blended per substep it still bounds the mesh
                prm[:, k, 3] = radius * 1.01 + margin_m
                tri_range[k] = (t_base, t_base + len(tris))
                mesh_pts_list.append(pts)
                mesh_tris_list.append(tris + v_base)
                v_base += pts.shape[1]
                t_base += len(tris)
        except KeyError as e:
            raise ValueError(f"{c.path}: {c.kind} collider lacks the array {e.args[0]!r}") from None
    mesh_pts = (
        np.ascontiguousarray(np.concatenate(mesh_pts_list, axis=1))
        if mesh_pts_list
        else np.zeros((num_frames, 1, 3), np.float64)
    )
    mesh_tris = np.concatenate(mesh_tris_list) if mesh_tris_list else np.zeros((0, 3), np.int64)
    return kinds, np.ascontiguousarray(prm), tri_range, mesh_pts, np.ascontiguousarray(mesh_tris)


#: Mesh colliders of at most this many triangles are searched triangle by triangle: below it the
#: tree's boxes cost more than the triangles they skip (per query at points around the mesh, on the
#: 2-core development machine: 12 triangles 0.40 us brute force, 0.49 us through the tree; 20
#: triangles 0.67 and 0.56 us; 80 triangles 2.1 and 0.93 us; the 8320 of the TressFX head 370 and
#: about 3 to 5 us).
BRUTE_FORCE_TRIANGLES = 16


def pack_mesh_bvh(kinds, tri_range, mesh_pts, mesh_tris, brute_force_triangles: int | None = None):
    """The mesh colliders' trees (:mod:`hairtool.kernels.sim_mesh`) for the arrays of
    :func:`pack_colliders`: col_bvh (K,) int64, the root node of each mesh collider of more than
    ``brute_force_triangles`` (default :data:`BRUTE_FORCE_TRIANGLES`) triangles (-1: searched triangle
    by triangle, or not a mesh); bvh_tris
    (T',) int64; bvh_node (N, 3) int64; bvh_box (F - 1, N, 6) float32, one set of boxes per frame
    interval. The topology comes from the triangles' centroids at frame 0."""
    from hairtool.kernels import sim as ks
    from hairtool.kernels import sim_mesh as km

    if brute_force_triangles is None:
        brute_force_triangles = BRUTE_FORCE_TRIANGLES
    K = len(kinds)
    col_bvh = np.full(K, -1, np.int64)
    tris_parts, node_parts = [], []
    n_base = j_base = 0
    for k in range(K):
        t0, t1 = int(tri_range[k, 0]), int(tri_range[k, 1])
        if kinds[k] != ks.MESH or t1 - t0 <= brute_force_triangles:
            continue
        centroid = np.ascontiguousarray(mesh_pts[0][mesh_tris[t0:t1]].mean(axis=1))
        order, node = km.bvh_build(centroid, km.LEAF)
        node[node[:, 2] == 0, 0] += n_base
        node[:, 1] += j_base
        col_bvh[k] = n_base
        tris_parts.append(order + t0)
        node_parts.append(node)
        n_base += len(node)
        j_base += len(order)
    bvh_tris = np.ascontiguousarray(np.concatenate(tris_parts)) if tris_parts else np.zeros(0, np.int64)
    bvh_node = np.ascontiguousarray(np.concatenate(node_parts)) if node_parts else np.zeros((0, 3), np.int64)
    bvh_box = np.zeros((max(mesh_pts.shape[0] - 1, 0), len(bvh_node), 6), np.float32)
    km.bvh_refit(mesh_pts, mesh_tris, bvh_tris, bvh_node, bvh_box)
    return col_bvh, bvh_tris, bvh_node, bvh_box


def _plan(effects: Effects) -> list[dict]:
    plan = []
    if effects.gravity is None:
        plan.append({"effect": "gravity", "ran": False, "why": "no gravity declared (no UsdPhysics.Scene)"})
    else:
        g = [float(v) for v in np.asarray(effects.gravity, np.float64).reshape(3)]
        plan.append({"effect": "gravity", "ran": True, "why": "declared", "acceleration": g})
    for c in effects.colliders:
        plan.append({"effect": "collider", "kind": c.kind, "path": c.path, "ran": True, "why": "declared"})
    if not effects.colliders:
        plan.append({"effect": "collider", "ran": False, "why": "no collider declared"})
    if effects.wind is None:
        plan.append({"effect": "wind", "ran": False, "why": "no wind declared"})
    else:
        plan.append({"effect": "wind", "path": effects.wind.path, "ran": True, "why": "declared"})
    if not effects_declared(effects):
        plan.append(
            {"effect": "dynamics", "ran": False, "why": "no effect declared: rest pose carried by roots"}
        )
    return plan


def _simulate(rest_points, counts, root_points, root_frames, fps, material, effects, meters_per_unit):
    import time

    from hairtool.kernels import sim as ks
    from hairtool.kernels.scratch import thread_rows
    from hairtool.kernels.sim_mesh import DEPTH

    t_start = time.perf_counter()
    rest = np.ascontiguousarray(np.asarray(rest_points, np.float64))
    counts = np.asarray(counts, np.int64).reshape(-1)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise ValueError(f"rest_points has shape {rest.shape}, expected (P, 3)")
    if counts.size and counts.min() < 2:
        raise ValueError(
            f"every strand needs at least 2 points; strand {int(np.argmin(counts))} has {counts.min()}"
        )
    if int(counts.sum()) != rest.shape[0]:
        raise ValueError(f"counts sum to {int(counts.sum())} but rest_points has {rest.shape[0]} points")
    S = counts.size
    root_points = np.ascontiguousarray(np.asarray(root_points, np.float64))
    root_frames = np.ascontiguousarray(np.asarray(root_frames, np.float64))
    if root_points.ndim != 3 or root_points.shape[1:] != (S, 3):
        raise ValueError(f"root_points has shape {root_points.shape}, expected (F, {S}, 3)")
    F = root_points.shape[0]
    if root_frames.shape != (F, S, 3, 3):
        raise ValueError(f"root_frames has shape {root_frames.shape}, expected ({F}, {S}, 3, 3)")
    if not (fps > 0):
        raise ValueError(f"fps must be > 0, found {fps}")
    offsets = np.zeros(S + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    P = rest.shape[0]
    out_points = np.empty((F, P, 3), np.float64)
    out_vel = np.empty((F, P, 3), np.float64)
    n_sub = substeps_per_frame(material, fps)
    stats = {
        "kernel_calls": {"carry": 0, "dynamics": 0},
        "evaluations": {"gravity": 0, "wind": 0, "collider_queries": 0},
        "substeps_per_frame": n_sub,
        "dt": 1.0 / (fps * n_sub),
        "iterations": int(material.iterations),
        "vertex_iterations": 0,
        "max_penetration": 0.0,
    }
    plan = _plan(effects)
    timings = {}
    if not effects_declared(effects) or F == 0 or S == 0:
        if F and S:
            ks.carry_kernel(rest, offsets, root_points, root_frames, float(fps), out_points, out_vel)
            stats["kernel_calls"]["carry"] = 1
        timings["carry"] = time.perf_counter() - t_start
        return SimResult(out_points, out_vel, plan, timings, stats)
    u = float(meters_per_unit)
    margin = material.radius * u
    EI = bending_stiffness(material, u)
    fp = np.zeros(ks.NUM_F, np.float64)
    dt = 1.0 / (fps * n_sub)
    fp[ks.F_DT] = dt
    fp[ks.F_DAMP] = np.exp(-material.damping * dt)
    fp[ks.F_STRETCH] = material.stretch_compliance
    scale = material.bend_compliance_scale
    fp[ks.F_BEND] = scale / EI if (EI > 0 and np.isfinite(scale) and scale >= 0) else -1.0
    fp[ks.F_SHAPE] = min(max(material.shape_stiffness, 0.0), 1.0)
    fp[ks.F_FRICTION] = material.friction
    fp[ks.F_MARGIN] = margin
    fp[ks.F_INV_U] = 1.0 / u
    fp[ks.F_FPS] = fps
    ip = np.zeros(ks.NUM_I, np.int64)
    ip[ks.I_SUB] = n_sub
    ip[ks.I_ITER] = max(1, int(material.iterations))
    ip[ks.I_CLAMP] = 1 if material.clamp_root else 0
    gravity = np.zeros(3, np.float64)
    if effects.gravity is not None:
        ip[ks.I_GRAVITY] = 1
        gravity[:] = np.asarray(effects.gravity, np.float64).reshape(3) * u
    wind_vel = np.zeros((F, 3), np.float64)
    wind_turb = np.zeros(F, np.float64)
    if effects.wind is not None:
        ip[ks.I_WIND] = 1
        ip[ks.I_SEED] = int(effects.wind.seed) & 0x7FFFFFFF
        fp[ks.F_DRAG] = effects.wind.drag
        wind_vel[:] = _per_frame(effects.wind.velocity, F, (3,), f"{effects.wind.path} velocity") * u
        wind_turb[:] = _per_frame(effects.wind.turbulence, F, (), f"{effects.wind.path} turbulence")
    kinds, prm, tri_range, mesh_pts, mesh_tris = pack_colliders(effects.colliders, F, u, margin)
    col_bvh, bvh_tris, bvh_node, bvh_box = pack_mesh_bvh(kinds, tri_range, mesh_pts, mesh_tris)
    mesh_stack = np.zeros((thread_rows(), DEPTH), np.int64)
    density_area = material.density * np.pi * (material.radius * u) ** 2
    evals = np.zeros((S, ks.NUM_E), np.int64)
    max_pen = np.zeros(S, np.float64)
    timings["prepare"] = time.perf_counter() - t_start
    t = time.perf_counter()
    ks.simulate_kernel(
        np.ascontiguousarray(rest * u),
        offsets,
        np.ascontiguousarray(root_points * u),
        root_frames,
        fp,
        ip,
        float(density_area),
        gravity,
        wind_vel,
        wind_turb,
        kinds,
        prm,
        tri_range,
        mesh_pts,
        mesh_tris,
        col_bvh,
        bvh_tris,
        bvh_node,
        bvh_box,
        mesh_stack,
        out_points,
        out_vel,
        evals,
        max_pen,
    )
    timings["dynamics"] = time.perf_counter() - t
    stats["kernel_calls"]["dynamics"] = 1
    stats["evaluations"] = {
        "gravity": int(evals[:, ks.E_GRAVITY].sum()),
        "wind": int(evals[:, ks.E_WIND].sum()),
        "collider_queries": int(evals[:, ks.E_COLLIDE].sum()),
    }
    stats["stretch_newton_steps"] = int(evals[:, ks.E_NEWTON].sum())
    stats["length_fallbacks"] = int(evals[:, ks.E_FTL].sum())
    stats["vertex_iterations"] = int(P) * max(F - 1, 0) * n_sub * int(ip[ks.I_ITER])
    stats["max_penetration"] = float(max_pen.max()) if S else 0.0
    return SimResult(out_points, out_vel, plan, timings, stats)
