"""Pass planning: which passes a render runs, decided from the scene and settings before any runs.

Rules (each one tested in ``tests/test_preview.py``; docs/preview.md lists them too):

1. ``project_hair`` runs when the scene has hair segments.
2. ``strand_jitter`` runs when there is hair and ``jitter_strand > 0``.
3. ``shadow_map:<i>`` runs for light i only when it casts shadows (``inputs:shadow:enable``; a dome
   light never does) and the scene has geometry (hair segments or triangles) to cast them; no
   shadow-casting light, no map.
4. ``shadow_vertices:<i>`` follows each shadow map when there is hair and ``shadow_eval = "vertex"``
   (per-pixel shadows are looked up inside ``raster`` instead).
5. Hair is **translucent** when any strand's opacity is below 1. Only translucent hair gets
   absorption-weighted PCF (sigma_a > 0); opaque hair gets plain PCF.
6. ``blending = "auto"`` sorts (``kbuffer``) only translucent hair; opaque hair takes alpha to
   coverage, which needs no sorting. ``vertex_shading`` (the colours of the k-buffer's tail)
   runs only with the k-buffer and hair.
7. Supersampling is an effect of ``raster`` only when ``samples > 1``.
8. Per-pixel tangent noise is an effect of ``raster`` only when there is hair and
   ``jitter_pixel > 0``.
9. ``bin`` runs when there is anything to draw; ``raster`` always runs (an empty scene still
   fills the image with its background).
10. AOVs run only when asked (``settings.aovs``), after ``raster``: ``aov_depth`` (the ``Z``
    channel) for "depth", ``aov_shadow`` (the ``shadow`` channel: visibility of each pixel's
    front-most sample from the first shadow-casting light, 1 without one) for "shadow".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hairtool.preview.scene import PreviewScene, PreviewSettings

#: sigma_a of the automatic absorption: the weight 1 - exp(-sigma_a d) reaches 1 - 1/e at a depth of
#: ``1 / AUTO_ABSORPTION_PER_SIZE`` of the hair's bounding-box diagonal behind the first occluder.
AUTO_ABSORPTION_PER_SIZE = 25.0


@dataclass(frozen=True)
class Pass:
    """One planned pass: its name and what it will do (JSON-able)."""

    name: str
    detail: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Plan:
    """The passes of one render, in order, and the decisions behind them."""

    passes: tuple[Pass, ...]
    blending: str  # "kbuffer", "analytic" or "alpha_to_coverage"
    samples: int
    shadow_lights: tuple[int, ...]  # indices into scene.lights that get a shadow map
    translucent: bool
    absorption: float  # sigma_a per scene unit; 0: plain PCF
    strand_jitter: bool
    pixel_noise: bool
    shadow_eval: str
    effects: frozenset[str] = frozenset()
    aovs: tuple[str, ...] = ()  # extra EXR channels, in the order asked

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.passes]

    def has(self, name: str) -> bool:
        """Whether a pass of that name (or ``name:<i>`` for any i) is planned."""
        return any(p.name == name or p.name.startswith(name + ":") for p in self.passes)

    def to_json(self) -> dict:
        return {
            "passes": [{"name": p.name, **p.detail} for p in self.passes],
            "blending": self.blending,
            "samples": self.samples,
            "translucent": self.translucent,
            "absorption": self.absorption,
            "effects": sorted(self.effects),
            "aovs": list(self.aovs),
        }


def plan_render(scene: PreviewScene, settings: PreviewSettings) -> Plan:
    """The plan for rendering ``scene`` with ``settings`` (pure; nothing runs)."""
    settings = settings.validated()
    hair = scene.hair
    has_hair = hair.num_segments > 0
    has_mesh = scene.mesh.num_triangles > 0
    has_geometry = has_hair or has_mesh
    translucent = has_hair and hair.translucent
    shadow_lights = (
        tuple(i for i, light in enumerate(scene.lights) if light.casts_shadows) if has_geometry else ()
    )
    absorption = 0.0
    if translucent and shadow_lights:
        absorption = settings.absorption or _auto_absorption(scene)
    blending = settings.blending
    if blending == "auto":
        blending = "kbuffer" if translucent else "analytic"
    samples = int(settings.samples)
    strand_jitter = has_hair and settings.jitter_strand > 0
    pixel_noise = has_hair and settings.jitter_pixel > 0

    passes: list[Pass] = []
    effects: set[str] = set()
    if has_hair:
        passes.append(Pass("project_hair", {"vertices": hair.num_vertices}))
    if strand_jitter:
        passes.append(Pass("strand_jitter", {"degrees": settings.jitter_strand}))
        effects.add("strand_jitter")
    for i in shadow_lights:
        light = scene.lights[i]
        passes.append(
            Pass(
                f"shadow_map:{i}",
                {
                    "light": light.path or "(default key light)",
                    "kind": light.kind,
                    "resolution": settings.shadow_resolution,
                },
            )
        )
        effects.add("shadows")
        if has_hair and settings.shadow_eval == "vertex":
            passes.append(Pass(f"shadow_vertices:{i}", {"taps": settings.shadow_taps}))
    if shadow_lights:
        effects.add("pcf" if settings.shadow_taps > 1 else "shadow_test")
        if absorption > 0:
            effects.add("absorption")
        if settings.shadow_eval == "pixel" and has_hair:
            effects.add("per_pixel_shadows")
    if blending == "kbuffer" and has_hair:
        passes.append(Pass("vertex_shading", {"why": "colours of the k-buffer tail"}))
    if has_geometry:
        passes.append(Pass("bin", {"tile": settings.tile_size}))
    raster_effects = []
    if samples > 1:
        raster_effects.append("supersample")
    if has_hair:
        raster_effects.append(
            {"kbuffer": "sorting", "analytic": "analytic_coverage"}.get(blending, "alpha_to_coverage")
        )
    if pixel_noise:
        raster_effects.append("pixel_noise")
    if "per_pixel_shadows" in effects:
        raster_effects.append("per_pixel_shadows")
    effects.update(raster_effects)
    detail = {"blending": blending, "samples": f"{samples}x{samples}", "effects": raster_effects}
    if blending == "kbuffer":
        detail["k"] = settings.kbuffer_size
    passes.append(Pass("raster", detail))
    if "depth" in settings.aovs:
        passes.append(Pass("aov_depth", {"channel": "Z", "empty": "inf"}))
        effects.add("aov_depth")
    if "shadow" in settings.aovs:
        first = scene.lights[shadow_lights[0]] if shadow_lights else None
        light = (first.path or "(default key light)") if first is not None else None
        passes.append(Pass("aov_shadow", {"channel": "shadow", "light": light}))
        effects.add("aov_shadow")
    return Plan(
        passes=tuple(passes),
        blending=blending,
        samples=samples,
        shadow_lights=shadow_lights,
        translucent=translucent,
        absorption=float(absorption),
        strand_jitter=strand_jitter,
        pixel_noise=pixel_noise,
        shadow_eval=settings.shadow_eval,
        effects=frozenset(effects),
        aovs=tuple(settings.aovs),
    )


def _auto_absorption(scene: PreviewScene) -> float:
    lo, hi = scene.hair.bounds()
    size = float(math.dist(lo.tolist(), hi.tolist())) if (hi >= lo).all() else 1.0
    return AUTO_ABSORPTION_PER_SIZE / max(size, 1e-12)
