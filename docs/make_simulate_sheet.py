"""Regenerate docs/simulate_sheet.png: the README's simulate pipeline on the sample head turn, tiled.

    python docs/make_simulate_sheet.py [--frames 1-97x24] [--resolution 320x360] [-o docs/simulate_sheet.png]

Runs, in a temporary folder, exactly what a user runs (README, "Simulating the guides"): bake the
sample, write the head-turn scene, ``hairtool simulate`` over the frames, then ``hairtool preview BAKE
--guides SIM --frames ...`` (every frame from the stored bake and the simulated guides; the camera is
framed once, on the first frame, so the head turns in a fixed view), and tiles the frames left to right.
Prints the commands and their wall times. The solver settings are the recipe's defaults.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def run(cmd: list[str]) -> float:
    print("$", shlex.join(cmd), flush=True)
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    took = time.perf_counter() - t
    print(f"  {took:.1f} s", flush=True)
    return took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", default="1-97x24")
    ap.add_argument("--resolution", default="320x360")
    ap.add_argument("-o", "--output", default=str(ROOT / "docs" / "simulate_sheet.png"))
    args = ap.parse_args()
    first, _, rest = args.frames.partition("-")
    last, _, step = rest.partition("x")
    frames = list(range(int(first), int(last) + 1, int(step or 1)))
    exe = Path(sys.executable).parent / "hairtool"
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        bake, rest_usd, turn = t / "sample_groom.usdc", t / "rest.usda", t / "head_turn.usda"
        sim, pattern = t / "head_turn_sim.usdc", t / "sheet.####.png"
        run(
            [
                str(exe),
                "bake",
                "sample_assets/sample_groom.usda",
                "-o",
                str(bake),
                "--recipe",
                "sample_assets/example_recipe.toml",
                "-q",
            ]
        )
        run([py, "sample_assets/make_sample_groom.py", "-o", str(rest_usd), "--animated", str(turn)])
        run([str(exe), "simulate", str(turn), "-o", str(sim), "--frames", f"{frames[0]}-{frames[-1]}", "-q"])
        run(
            [
                str(exe),
                "preview",
                str(bake),
                "--guides",
                str(sim),
                "--frames",
                args.frames,
                "--resolution",
                args.resolution,
                "--device",
                "cpu",
                "-o",
                str(pattern),
                "-q",
            ]
        )
        import OpenImageIO as oiio

        tiles = []
        for f in frames:
            buf = oiio.ImageBuf(str(t / f"sheet.{f:04d}.png"))
            tiles.append(buf.get_pixels(oiio.FLOAT))
        sheet = np.concatenate(tiles, axis=1)
        out = oiio.ImageBuf(oiio.ImageSpec(sheet.shape[1], sheet.shape[0], sheet.shape[2], oiio.UINT8))
        out.set_pixels(oiio.ROI(), sheet)
        if not out.write(args.output):
            raise SystemExit(f"could not write {args.output}: {out.geterror()}")
    print(f"wrote {args.output}: frames {', '.join(map(str, frames))}")


if __name__ == "__main__":
    main()
