"""The grid of local configurations ``validate`` compares with Mitsuba.

The grid is pruned to what the scene can use: forced lobes and the classic
normalization only with specular materials, flat/Gouraud only on triangle
meshes, AO sample counts only with a ``constant`` emitter, area-light sample
counts only with ``area`` emitters. Axes are crossed where they interact
(shading × shadows) and varied one at a time around the default elsewhere,
so the grid stays small enough to time every point.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..render import RenderConfig
from ..scene.loader import LoadedScene

__all__ = ["Candidate", "SceneTraits", "scene_traits", "config_grid"]

AO_LADDER = (4, 16, 64)
AO_LADDER_QUICK = (16,)
AREA_LADDER = (1, 4, 16, 64)
AREA_LADDER_QUICK = (4, 16)


@dataclass(frozen=True)
class SceneTraits:
    all_meshes: bool
    has_specular: bool
    has_ambient: bool
    has_area: bool
    has_light_ambient: bool
    exact_materials: bool  # every BSDF is a phong/blinnphong plugin
    has_environment: bool = False  # an envmap (never exact, never delta)

    @property
    def delta_only(self) -> bool:
        return not self.has_area and not self.has_ambient and not self.has_environment


def scene_traits(loaded: LoadedScene) -> SceneTraits:
    kinds = loaded.light_kinds
    return SceneTraits(
        all_meshes=all(s.is_mesh() for s in loaded.shapes),
        has_specular=loaded.has_specular,
        has_ambient="ambient" in kinds,
        has_area="area" in kinds,
        has_light_ambient=any(
            getattr(x, "ambient", None) is not None and float(sum(x.ambient)) > 0
            for x in loaded.lights(1)
            if x.kind in ("point", "spot")
        ),
        exact_materials=all(m.bsdf_type in ("phong", "blinnphong") for m in loaded.materials),
        has_environment="environment" in kinds,
    )


@dataclass(frozen=True)
class Candidate:
    """A local configuration and how ``validate`` classifies it."""

    config: RenderConfig
    area_samples: int | None
    kind: str  # "implementation" (must equal Mitsuba) or "model"

    @property
    def label(self) -> str:
        s = self.config.label()
        return s + (f"/area{self.area_samples}" if self.area_samples else "")

    def report_config(self) -> dict:
        d = self.config.report_dict()
        if self.area_samples:
            d["area_samples"] = self.area_samples
        return d


def _is_implementation(t: SceneTraits, cfg: RenderConfig) -> bool:
    """Exact by construction (design.md §8, question 1)."""
    if not t.exact_materials or t.has_area or t.has_environment:
        return False
    if t.has_ambient and (t.has_specular or cfg.ao_samples == 0):
        return False
    return (cfg.model, cfg.normalization, cfg.shading, cfg.shadows) == (
        "scene",
        "energy",
        "phong",
        True,
    )


def config_grid(loaded: LoadedScene, quick: bool = False) -> list[Candidate]:
    """The pruned grid of configurations for ``loaded`` (default first)."""
    t = scene_traits(loaded)
    ao_ladder = (AO_LADDER_QUICK if quick else AO_LADDER) if t.has_ambient else (0,)
    area_ladder = (AREA_LADDER_QUICK if quick else AREA_LADDER) if t.has_area else (None,)
    ao_default = ao_ladder[-1]
    area_default = area_ladder[-1]
    shadings = ("phong", "gouraud", "flat") if t.all_meshes else ("phong",)
    out: list[tuple[RenderConfig, int | None]] = []

    def add(cfg: RenderConfig, k):
        if k is not None:
            cfg = replace(cfg, area_samples=k)
        if (cfg, k) not in out:
            out.append((cfg, k))

    base = RenderConfig(ao_samples=ao_default)
    add(base, area_default)
    for shading in shadings:  # shading x shadows: the main trade-off
        for shadows in (True, False):
            add(RenderConfig(shading=shading, shadows=shadows, ao_samples=ao_default), area_default)
    if t.has_specular or t.has_light_ambient:
        add(RenderConfig(normalization="classic", ao_samples=ao_default), area_default)
    if t.has_specular and not quick:
        for model in ("phong", "blinn-phong"):
            add(RenderConfig(model=model, ao_samples=ao_default), area_default)
    if t.has_ambient:
        for ao in (0, *ao_ladder):
            add(RenderConfig(ao_samples=ao), area_default)
    if t.has_area:
        for k in area_ladder:
            add(RenderConfig(ao_samples=ao_default), k)
            if not quick:
                add(RenderConfig(ao_samples=ao_default, shadows=False), k)
    return [
        Candidate(c, k, "implementation" if _is_implementation(t, c) else "model") for c, k in out
    ]
