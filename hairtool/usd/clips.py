"""Stitch per-chunk layers into one animated layer with USD value clips."""

from __future__ import annotations

import os
from collections.abc import Sequence

from pxr import Sdf, UsdUtils


def stitch_layers(
    output: str,
    layers: Sequence[str],
    start: float,
    end: float,
    clip_prim: str = "/Groom",
    base: str | None = None,
) -> str:
    """Write ``output`` (plus ``output``.topology/.manifest) whose ``clip_prim`` plays the layers as
    clips; ``base`` (a layer the clips compose over, e.g. the animated guides) is sublayered below
    the clips' topology, with its root-layer metadata (units, axis, default prim) copied."""
    output = os.path.abspath(output)
    for suffix in ("", ".topology", ".manifest"):  # a previous stitch is replaced, not merged into
        stem, ext = os.path.splitext(output)
        path = stem + suffix + ext
        if os.path.exists(path):
            os.unlink(path)
    result = Sdf.Layer.CreateNew(output)
    UsdUtils.StitchClips(
        result, [os.path.abspath(p) for p in layers], Sdf.Path(clip_prim), float(start), float(end)
    )
    if base is not None:
        from hairtool.usd.compose import sublayer_inputs

        times = result.startTimeCode, result.endTimeCode
        sublayer_inputs(result, [base], os.path.dirname(output))
        result.startTimeCode, result.endTimeCode = times
    result.Save()
    return output
