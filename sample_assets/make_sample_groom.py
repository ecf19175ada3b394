"""Generate hairtool's own bundled sample groom (``sample_assets/sample_groom.usda``).

The generator itself is :mod:`hairtool.sample` (in the package, so that an installed hairtool can
make the sample without the repository); this script writes it. Its names stay importable from
here (``build_sample_groom``, ``build_head_turn_animation``, ...). See :mod:`hairtool.sample`
for what the groom contains.

Regenerate (from the repository root)::

    python sample_assets/make_sample_groom.py                     # sample_assets/sample_groom.usda
    python sample_assets/make_sample_groom.py -o out.usda --guides 500 --seed 3
    python sample_assets/make_sample_groom.py --animated sample_assets/sample_groom_anim.usda

``--animated`` also gives the head turn a physics scene for ``hairtool simulate`` (docs/simulate.md):
a ``UsdPhysics.Scene`` (gravity: USD's defaults, minus the up axis at 9.81 m/s^2 in centimetres), and
two colliders with ``UsdPhysics.CollisionAPI`` that turn with the head (transform time samples about
the neck axis): a sphere inside the head and a capsule for the neck; and ``HairtoolStrandMaterialAPI`` on
``/Groom/guides`` with a little shape stiffness (:func:`add_physics_scene`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

try:
    import hairtool  # noqa: F401
except ModuleNotFoundError:  # run as a script from a checkout: put the repository root on the path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# Re-exported: tests and scripts load the generator's names from this file.
from hairtool.sample import *  # noqa: F403
from hairtool.sample import (  # noqa: F401
    DEFAULT_SEED,
    _normalize,
    _push_out,
    _rotate_y,
    _sample_roots,
    build_head_turn_animation,
    build_sample_groom,
    head_turn_scalp_vertices,
)

DEFAULT_OUTPUT = Path(__file__).resolve().parent / "sample_groom.usda"
#: The head collider: a sphere inside the head ellipsoid (its smallest radius is 8 cm, and the roots sit
#: on it), centred on the head, cm.
HEAD_COLLIDER_RADIUS = 7.9
#: The neck collider: a capsule along Y below the head, radius and cylinder height (cm), centre height.
NECK_RADIUS, NECK_HEIGHT, NECK_CENTER_Y = 5.0, 10.0, 147.0
#: The guides' HairtoolStrandMaterialAPI: a little shape matching keeps the combed style under gravity
#: (a 40 um strand's own bending stiffness barely holds it).
SHAPE_STIFFNESS = 0.01
#: The guides' HairtoolStrandMaterialAPI: a little shape matching keeps the combed style under gravity
#: (a 40 um strand's own bending stiffness barely holds it).
SHAPE_STIFFNESS = 0.01


def add_physics_scene(path: str, frames: int = 240) -> list[str]:
    """Add the head turn's physics scene to the animated sample at ``path`` (edited in place): a
    ``UsdPhysics.Scene`` with USD's default gravity, and under ``/Groom/colliders`` (an Xform turning
    with the head: translate to the neck axis, rotateY time-sampled at every frame, translate back) a
    Sphere ``head`` and a Capsule ``neck``, both with ``UsdPhysics.CollisionAPI``; and on ``/Groom/guides``
    ``HairtoolStrandMaterialAPI`` with ``shapeStiffness`` :data:`SHAPE_STIFFNESS`. Returns the prims."""
    import numpy as np
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

    import hairtool.usd  # noqa: F401  (registers hairtool's schemas)
    from hairtool.sample import HEAD_CENTER, NECK_AXIS_XZ, head_turn_angle

    layer = Sdf.Layer.FindOrOpen(str(path))
    stage = Usd.Stage.Open(layer)
    scene = UsdPhysics.Scene.Define(stage, "/Groom/physicsScene")  # gravity: the schema's defaults
    turn = UsdGeom.Xform.Define(stage, "/Groom/colliders")
    pivot = Gf.Vec3d(NECK_AXIS_XZ[0], 0.0, NECK_AXIS_XZ[1])
    turn.AddTranslateOp(opSuffix="pivot").Set(pivot)
    rotate = turn.AddRotateYOp()
    turn.AddTranslateOp(opSuffix="pivot", isInverseOp=True)
    for f in range(1, frames + 1):
        rotate.Set(float(np.degrees(head_turn_angle(f, frames))), Usd.TimeCode(f))
    head = UsdGeom.Sphere.Define(stage, "/Groom/colliders/head")
    head.CreateRadiusAttr(HEAD_COLLIDER_RADIUS)
    head.AddTranslateOp().Set(Gf.Vec3d(*HEAD_CENTER))
    neck = UsdGeom.Capsule.Define(stage, "/Groom/colliders/neck")
    neck.CreateAxisAttr(UsdGeom.Tokens.y)
    neck.CreateRadiusAttr(NECK_RADIUS)
    neck.CreateHeightAttr(NECK_HEIGHT)
    neck.AddTranslateOp().Set(Gf.Vec3d(HEAD_CENTER[0], NECK_CENTER_Y, HEAD_CENTER[2]))
    for collider in (head, neck):
        UsdPhysics.CollisionAPI.Apply(collider.GetPrim())
        UsdGeom.Imageable(collider).CreatePurposeAttr(UsdGeom.Tokens.guide)  # not drawn as geometry
    guides = stage.GetPrimAtPath("/Groom/guides")
    guides.AddAppliedSchema("HairtoolStrandMaterialAPI")
    guides.GetAttribute("hairtool:strand:shapeStiffness").Set(SHAPE_STIFFNESS)
    layer.Save()
    return [str(scene.GetPath()), str(head.GetPath()), str(neck.GetPath()), str(guides.GetPath())]


# --------------------------------------------------------------------------------------------
# command line


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", default=str(DEFAULT_OUTPUT), help="static groom (.usda)")
    parser.add_argument("--guides", type=int, default=300, help="number of guides (default 300)")
    parser.add_argument(
        "--seed", type=int, default=DEFAULT_SEED, help=f"random seed (default {DEFAULT_SEED})"
    )
    parser.add_argument("--animated", metavar="OUT.usda", help="also write the head-turn animation here")
    parser.add_argument("--frames", type=int, default=240, help="animation frames (default 240)")
    parser.add_argument("--fps", type=float, default=24.0, help="animation frame rate (default 24)")
    args = parser.parse_args(argv)

    from hairtool.sample import write_sample

    groom = write_sample(args.output, build_sample_groom(num_guides=args.guides, seed=args.seed))
    g = groom.guides
    print(
        f"wrote {args.output}: {g.num_curves} guides, {g.num_points} points, "
        f"{groom.scalp.num_triangles} scalp triangles"
    )
    if args.animated:
        write_sample(args.animated, groom, frames=args.frames, fps=args.fps)
        added = add_physics_scene(args.animated, frames=args.frames)
        print(f"wrote {args.animated}: {args.frames} frames, physics scene {', '.join(added)}")


if __name__ == "__main__":
    main()
