"""The preview renderer: USD scene -> numba rasterizer (Kajiya-Kay, shadow maps, antialiasing) -> image.

The command is :func:`hairtool.api.preview` (over :func:`hairtool.preview.render.preview_image`; and
the pure stage :func:`hairtool.preview.render.render`); the scene types are in
:mod:`hairtool.preview.scene`, the pass planning in :mod:`hairtool.preview.plan`, the USD reading in
:mod:`hairtool.usd.scene_io` and the kernels in ``hairtool/kernels/`` (``raster_hair``, ``shade``,
``shadow``). See docs/preview.md.
"""

from hairtool.preview.plan import Plan, plan_render
from hairtool.preview.scene import Camera, HairPrims, Light, Mesh, PreviewScene, PreviewSettings

__all__ = ["Camera", "HairPrims", "Light", "Mesh", "Plan", "PreviewScene", "PreviewSettings", "plan_render"]
