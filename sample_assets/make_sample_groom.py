"""Generate hairtool's own bundled sample groom (``sample_assets/sample_groom.usda``).

The generator itself is :mod:`hairtool.sample` (in the package, so that an installed hairtool can
make the sample without the repository); this script writes it. Its names stay importable from
here (``build_sample_groom``, ``build_head_turn_animation``, ...). See :mod:`hairtool.sample`
for what the groom contains.

Regenerate (from the repository root)::

    python sample_assets/make_sample_groom.py                     # sample_assets/sample_groom.usda
    python sample_assets/make_sample_groom.py -o out.usda --guides 500 --seed 3
    python sample_assets/make_sample_groom.py --animated sample_assets/sample_groom_anim.usda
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
        print(f"wrote {args.animated}: {args.frames} frames")


if __name__ == "__main__":
    main()
