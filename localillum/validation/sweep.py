"""The sweep engine of ``validate`` and ``--model auto``.

Both commands ask the same question of one loaded scene — how far is each
local configuration from Mitsuba, and what does it cost? — and answer it
with the pieces of this module, so they cannot disagree:

- **one scene analysis** (:func:`analyze`): light kinds, materials, meshes,
  whether anything casts a shadow, how coarse the meshes are for their
  highlights, how far surfaces are from area lights;
- **one candidate type** (:class:`Candidate`): a
  :class:`~localillum.renderer.RenderConfig`, its label and whether the local
  model is exact for it (an *implementation* check) or an approximation (a
  *model* error);
- **one set of ladders** (:func:`ladders`): AO samples (with a ``constant``
  emitter), area samples (``area`` emitters), the environment representation
  (``envmap`` emitters: ambient, 9 SH coefficients, K directional lights) and
  the material mapping (mapped / fitted, with BSDFs the local model only
  approximates) — ``validate`` walks them one axis at a time around the
  default (:func:`validate_candidates`), ``auto`` crosses the axes that cost
  (:func:`auto_candidates`);
- **one reference-spp rule** (:func:`reference_spp`) and **one downscaling
  rule** (:func:`downscale`);
- **one evaluation** (:func:`evaluate`): every candidate rendered with
  :func:`localillum.renderer.render_iter` (configurations sharing a 1-spp
  camera trace the G-buffer once) and compared with the same cached
  reference, the metrics of report.json plus tail statistics;
- **one timing** (:func:`time_candidates`): every candidate and every
  Mitsuba ladder rung rendered the way a user renders it, warm, interleaved
  round-robin (:func:`localillum.timing.time_interleaved`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from ..progress import progress, short_label
from ..renderer import RenderConfig, RenderOutput, render, render_iter
from ..scene.emitters import DELTA_KINDS
from ..scene.loader import DEFAULT_AREA_SAMPLES, LoadedScene
from ..scene.plugins import PLUGIN_BSDFS  # the registered plugins (docs/design.md §4)
from ..settings import RENDER_SETTINGS
from ..timing import Resolve, Timing, time_interleaved
from .metrics import (
    ALL_METRICS,
    BIAS_METRIC,
    EXACT_RTOL,
    FEATURE_PIXELS,
    TAIL_METRICS,
    mean_ratio,
    metrics_and_maps,
    tail_metrics,
    worst_feature,
)

__all__ = [
    "AO_LADDER",
    "AREA_LADDER",
    "ENV_LADDER",
    "MATERIAL_LADDER",
    "EXACT_BSDFS",
    "PLUGIN_BSDFS",
    "ENVMAP_KIND",
    "TAIL_METRICS",
    "SWEEP_METRICS",
    "BIAS_METRIC",
    "FEATURE_PIXELS",
    "worst_feature",
    "mean_ratio",
    "QUICK_MAX_SIDE",
    "CALIBRATION_MAX_SIDE",
    "REFERENCE_SPP",
    "REFERENCE_SPP_QUICK",
    "SceneAnalysis",
    "analyze",
    "Candidate",
    "Ladders",
    "ladders",
    "validate_candidates",
    "auto_candidates",
    "is_implementation",
    "downscale",
    "reference_spp",
    "exact_tolerance",
    "sweep_metrics",
    "Evaluation",
    "evaluate",
    "time_candidates",
    "pareto_front",
    "stage",
]

# ----------------------------------------------------------------------------- ladders

#: cosine-weighted AO rays per pixel (scenes with a ``constant`` emitter)
AO_LADDER = (4, 16, 64)
#: --quick tries 64 rays too (its default candidate keeps 16): on
#: bsdf_twosided_cbox (a constant background) 16 rays were less accurate than
#: Mitsuba at 16 spp (ΔE 2.60 against 2.41), 64 rays give 1.38 (160×160, 128-spp
#: reference; 57–71 ms against 25–30 ms)
AO_LADDER_QUICK = (16, 64)
#: point lights per area emitter (scenes with ``area`` emitters)
AREA_LADDER = (1, 4, 16, 64, 256)
#: --quick tries 64 and 256 too (its default candidate keeps 16): on docs
#: scenes with a mesh lamp 16 points were less accurate than Mitsuba at 16 spp
#: (shape_sphere_light_mesh: ΔE 1.43 against 0.89), 64 points 0.95 and 256
#: points 0.63 (160×120, 128-spp reference; 47 and 191 ms against 11 ms, where
#: Mitsuba's 16 spp took 3.8 s at 240×180; tools/target_table.py, issue 20.5)
AREA_LADDER_QUICK = (4, 16, 64, 256)
#: area points of the full grid's default candidate (its ladder's 256 rung is
#: one configuration; every other one keeps 64, as before that rung)
AREA_DEFAULT_FULL = 64
#: local representations of an ``envmap`` emitter: (RenderConfig.environment,
#: env_samples); None keeps RenderConfig's env_samples (only ``directional`` uses it)
ENV_LADDER = (
    ("ambient", None),
    ("sh9", None),
    ("prefiltered", None),
    ("directional", 4),
    ("directional", 16),
    ("directional", 64),
)
ENV_LADDER_QUICK = (
    ("ambient", None),
    ("sh9", None),
    ("prefiltered", None),
    ("directional", 16),
    ("directional", 64),
)
#: the environment of the default candidate (RenderConfig's)
ENV_DEFAULT = ("sh9", None)
#: RenderConfig.materials values (scenes with BSDFs the local model approximates)
MATERIAL_LADDER = ("auto", "mapped", "fitted")
#: BSDFs the local model evaluates exactly (the plugins' formulas; Lambert)
EXACT_BSDFS = (*PLUGIN_BSDFS, "diffuse")
#: :attr:`SceneEmitter.kind` of an environment map
ENVMAP_KIND = "environment"

# ----------------------------------------------------------------------------- rules

#: ``validate --quick`` renders at most this many pixels on the long side
QUICK_MAX_SIDE = 160
#: ``--model auto`` compares with Mitsuba at most this many pixels on the long side
CALIBRATION_MAX_SIDE = 96
#: reference spp for scenes with area, constant or environment emitters
REFERENCE_SPP = 1024
REFERENCE_SPP_QUICK = 128
#: float32 conditioning of the delta-light equality test: c^α has condition
#: number α in c, so the test allows EXACT_RTOL + FLOAT32_DOT_ULPS · ε · α_max
FLOAT32_DOT_ULPS = 4
FLOAT32_EPS = 2.0**-23


def downscale(resolution: tuple[int, int], max_side: int | None) -> tuple[int, int]:
    """``resolution`` scaled (aspect kept) to at most ``max_side`` pixels on
    its long side, never up and never below 8 pixels a side; ``None``: as is."""
    w, h = int(resolution[0]), int(resolution[1])
    if max_side is None:
        return w, h
    s = min(1.0, max_side / max(w, h))
    return max(8, int(round(w * s))), max(8, int(round(h * s)))


def reference_spp(delta_only: bool, *, quick: bool = False, override: int | None = None) -> int:
    """Samples per pixel of the Mitsuba reference.

    Delta lights only: 1 (pixel-centre rays make ``direct`` deterministic and
    exactly the local model's quantity; ``override`` is ignored). Otherwise
    ``override``, else :data:`REFERENCE_SPP` (:data:`REFERENCE_SPP_QUICK`).
    """
    if delta_only:
        return 1
    if override is not None:
        return int(override)
    return REFERENCE_SPP_QUICK if quick else REFERENCE_SPP


def exact_tolerance(loaded: LoadedScene) -> float:
    """Relative tolerance of the delta-light equality test for this scene."""
    exponent_max = max((m.exponent for m in loaded.materials if m.has_specular), default=0.0)
    return EXACT_RTOL + FLOAT32_DOT_ULPS * FLOAT32_EPS * exponent_max


# ----------------------------------------------------------------------------- analysis


@dataclass(frozen=True)
class SceneAnalysis:
    """What the sweep needs to know about a scene (see :func:`analyze`).

    ``has_occluders`` is None when it was not probed.
    """

    label: str
    light_kinds: tuple[str, ...]
    bsdf_types: tuple[str, ...]
    all_meshes: bool
    has_specular: bool
    has_light_ambient: bool
    has_occluders: bool | None = None
    max_normal_step_deg: float = 0.0
    min_lobe_halfwidth_deg: float = 180.0
    area_distance_in_sizes: float | None = None
    notes: tuple[str, ...] = ()
    #: some material has a normal or bump map / a mask or null cut-out
    perturbed_normals: bool = False
    cutouts: bool = False
    #: every material's BSDF is one the local model evaluates exactly (None:
    #: judged from ``bsdf_types`` alone)
    every_bsdf_exact: bool | None = None

    @property
    def has_ambient(self) -> bool:
        return "ambient" in self.light_kinds

    @property
    def has_area(self) -> bool:
        return "area" in self.light_kinds

    @property
    def has_envmap(self) -> bool:
        return ENVMAP_KIND in self.light_kinds

    @property
    def delta_only(self) -> bool:
        return set(self.light_kinds) <= set(DELTA_KINDS)

    @property
    def exact_materials(self) -> bool:
        """Every BSDF is one the local model evaluates exactly (plugins,
        ``diffuse``, blends of ``diffuse`` BSDFs)."""
        if self.every_bsdf_exact is not None:
            return self.every_bsdf_exact
        return all(b in EXACT_BSDFS for b in self.bsdf_types)

    @property
    def approximated_materials(self) -> bool:
        """Some BSDF is only approximated (mapped or fitted)."""
        return not self.exact_materials

    @property
    def coarse_for_highlight(self) -> bool:
        """A specular mesh's normals turn by more than its highlight's half-width
        across one triangle (Gouraud misses highlights between vertices)."""
        return self.has_specular and self.max_normal_step_deg > self.min_lobe_halfwidth_deg

    def to_dict(self) -> dict:
        """report.json ``analysis``."""
        return {
            "light_kinds": list(self.light_kinds),
            "bsdf_types": list(self.bsdf_types),
            "all_meshes": self.all_meshes,
            "has_specular": self.has_specular,
            "has_light_ambient": self.has_light_ambient,
            "has_occluders": self.has_occluders,
            "exact_materials": self.exact_materials,
            "delta_only": self.delta_only,
            "coarse_for_highlight": self.coarse_for_highlight,
            "max_normal_step_deg": self.max_normal_step_deg,
            "min_lobe_halfwidth_deg": self.min_lobe_halfwidth_deg,
            "area_distance_in_sizes": self.area_distance_in_sizes,
            "perturbed_normals": self.perturbed_normals,
            "cutouts": self.cutouts,
            "notes": list(self.notes),
        }


def _lobe_halfwidth_deg(exponent: float) -> float:
    """Half-width at half maximum of cos^α [deg] (180 for α = 0)."""
    if exponent <= 0:
        return 180.0
    return math.degrees(math.acos(0.5 ** (1.0 / exponent)))


def _normal_step_deg(shape) -> float:
    """Largest angle between the vertex normals of a triangle's corners [deg]
    (180 for a mesh without vertex normals: the normal jumps at every edge)."""
    import drjit as dr
    import mitsuba as mi

    if not shape.has_vertex_normals():
        return 180.0
    F = shape.face_count()
    if F == 0:
        return 0.0
    fi = shape.face_indices(dr.arange(mi.UInt32, F))
    n = [np.asarray(shape.vertex_normal(fi[k]).numpy()).reshape(3, -1).T for k in range(3)]
    n = [x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12) for x in n]
    c = np.minimum.reduce([np.sum(n[0] * n[1], 1), np.sum(n[1] * n[2], 1), np.sum(n[0] * n[2], 1)])
    return float(np.degrees(np.arccos(np.clip(np.min(c), -1, 1))))


def _has_light_ambient(loaded: LoadedScene) -> bool:
    return any(
        getattr(x, "ambient", None) is not None and float(np.sum(x.ambient)) > 0
        for e in loaded.emitters
        if e.kind in ("point", "spot")
        for x in e.lights()
    )


def analyze(
    loaded: LoadedScene, resolution: tuple[int, int] | None = None, *, probe: bool = True
) -> SceneAnalysis:
    """Analyse ``loaded``; with ``probe`` render it at ``resolution`` with and
    without shadows (does anything occlude a light?) and measure how far the
    visible surfaces are from area lights [area-light sizes]."""
    kinds = tuple(sorted(loaded.light_kinds))
    bsdfs = tuple(m.bsdf_type for m in loaded.materials if m.bsdf_type != "instance")
    all_meshes = all(s.is_mesh() for s in loaded.shapes)
    spec = [m for m in loaded.materials if m.has_specular]
    lobe = min((_lobe_halfwidth_deg(m.exponent) for m in spec), default=180.0)
    step = max(
        (
            _normal_step_deg(s)
            for s, m in zip(loaded.shapes, loaded.materials)
            if s.is_mesh() and m.has_specular
        ),
        default=0.0,
    )
    occluders, area_d = None, None
    if probe:
        from ..renderer import render_many

        lit, unshadowed = render_many(
            loaded,
            [
                RenderConfig(shadows=True, resolution=resolution),
                RenderConfig(
                    shadows=False,
                    resolution=resolution,
                    layers=("beauty", "position", "depth", "emission"),
                ),
            ],
        )
        occluders = not np.array_equal(lit.beauty, unshadowed.beauty)
        if "area" in kinds:
            area_d = _area_distance(loaded, unshadowed.layers)
    notes = [f"lights: {', '.join(kinds)}", f"BSDFs: {', '.join(sorted(set(bsdfs)))}"]
    notes.append("specular materials" if spec else "no specular material: specular code omitted")
    exact = all(_exact_bsdf(m) for m in loaded.materials if m.bsdf_type != "instance")
    if exact:
        notes.append("every BSDF is evaluated exactly by the local model")
    if occluders is not None:
        notes.append(
            "occluders between lights and visible surfaces"
            if occluders
            else "nothing occludes any light: shadows cannot change the image"
        )
    if spec and all_meshes:
        coarse = step > lobe
        notes.append(
            f"largest normal step across a triangle {step:.1f}° vs highlight half-width "
            f"{lobe:.1f}°: " + ("coarse for its highlight" if coarse else "fine enough")
        )
    if not all_meshes:
        notes.append("analytic shapes: only Phong shading")
    if area_d is not None:
        notes.append(f"nearest visible surface {area_d:.2f} area-light sizes from the light")
    return SceneAnalysis(
        label=loaded.label,
        light_kinds=kinds,
        bsdf_types=bsdfs,
        all_meshes=all_meshes,
        has_specular=bool(spec),
        has_light_ambient=_has_light_ambient(loaded),
        perturbed_normals=any(m.surface.perturbation is not None for m in loaded.materials),
        cutouts=any(m.surface.opacity or m.surface.null for m in loaded.materials),
        has_occluders=occluders,
        max_normal_step_deg=step,
        min_lobe_halfwidth_deg=lobe,
        area_distance_in_sizes=area_d,
        notes=tuple(notes),
        every_bsdf_exact=exact,
    )


def _exact_bsdf(m) -> bool:
    """The local model is this material's BSDF: a plugin, ``diffuse``, or a
    ``blendbsdf`` of diffuse BSDFs (its hand rule is exact)."""
    return m.bsdf_type in EXACT_BSDFS or (m.bsdf_type == "blendbsdf" and m.mode == "exact")


# ----------------------------------------------------------------------------- candidates

SHADING_COST = {"flat": 0, "gouraud": 1, "phong": 2}
ENV_COST = {"ambient": 0, "sh9": 1, "prefiltered": 2, "directional": 3}


@dataclass(frozen=True)
class Candidate:
    """One local configuration of a sweep.

    ``config`` carries every render-time setting (the sweep sets resolution
    and seed with :meth:`at`); ``label`` names it in reports and baselines;
    ``kind`` is ``"implementation"`` where the local model is exact for the
    scene (it must equal Mitsuba) and ``"model"`` elsewhere.
    """

    config: RenderConfig
    label: str
    kind: str = "model"

    def at(self, resolution: tuple[int, int] | None, seed: int = 0) -> Candidate:
        return replace(self, config=replace(self.config, resolution=resolution, seed=int(seed)))

    @property
    def complexity(self) -> tuple:
        """Model no more than the scene needs: flat < Gouraud < Phong, no shadows
        < shadows, fewer AO / area / environment samples."""
        c = self.config
        return (
            SHADING_COST[c.shading],
            int(c.shadows),
            c.ao_samples,
            c.area_samples,
            ENV_COST[c.environment],
            c.env_samples,
        )

    def report_config(self, analysis: SceneAnalysis) -> dict:
        """report.json ``config``: docs/design.md §7's keys plus the axes the scene uses."""
        c = self.config
        d = c.report_dict()
        if analysis.has_area:
            d["area_samples"] = int(c.area_samples)
        if analysis.has_envmap:
            d["environment"] = c.environment
            d["env_samples"] = int(c.env_samples)
        if analysis.approximated_materials:
            d["materials"] = c.materials
        return d


@dataclass(frozen=True)
class Ladders:
    """The values of every sweep axis this scene can use.

    The default candidate takes the last (most samples) of the AO ladder,
    ``area_default`` or else the last of the area ladder, RenderConfig's
    environment (``sh9``) and ``materials="auto"``.
    """

    shadings: tuple[str, ...]
    ao: tuple[int, ...]
    area: tuple[int, ...]
    environment: tuple[tuple[str, int | None], ...]
    materials: tuple[str, ...]
    #: area points of the default candidate (None: ``area[-1]``); --quick keeps
    #: 16 so that its extra rungs of 64 and 256 do not make every shading
    #: configuration trace 4-16× the shadow rays
    area_default: int | None = None
    #: AO rays of the default candidate (None: ``ao[-1]``); --quick keeps 16
    ao_default: int | None = None

    @property
    def default(self) -> RenderConfig:
        area = self.area[-1] if self.area_default is None else self.area_default
        ao = self.ao[-1] if self.ao_default is None else self.ao_default
        return _with_environment(
            RenderConfig(ao_samples=ao, area_samples=area, materials=self.materials[0]),
            ENV_DEFAULT,
        )


def _with_environment(c: RenderConfig, env: tuple[str, int | None]) -> RenderConfig:
    mode, k = env
    return replace(c, environment=mode, env_samples=RenderConfig.env_samples if k is None else k)


def _area_distance(loaded: LoadedScene, layers: dict) -> float | None:
    """The nearest visible surface's distance to an area light (its sample
    points, or a sphere lamp's surface) in sizes of the lights (the extent of
    the points, or a sphere's diameter); None without visible surfaces.
    Emitting surfaces (the lamps themselves) are not receivers."""
    from ..shading.lights import AreaSampleLight, SphereLight

    lights = loaded.lights()
    pts = np.array([x.position for x in lights if isinstance(x, AreaSampleLight)])
    spheres = [x for x in lights if isinstance(x, SphereLight)]
    receiver = (layers["depth"] > 0) & ~np.any(layers["emission"] > 0, axis=-1)
    p = layers["position"][receiver].reshape(-1, 3)
    if not len(p) or not (len(pts) or spheres):
        return None
    sizes = [2 * x.radius for x in spheres]
    d = [np.min(np.linalg.norm(p - x.center, axis=-1)) - x.radius for x in spheres]
    if len(pts):
        sizes.append(float(np.max(np.ptp(pts, axis=0))) if len(pts) > 1 else 1.0)
        d.append(np.min(np.linalg.norm(p[:, None, :] - pts[None, :, :], axis=-1)))
    return float(max(min(d), 0.0) / max(max(sizes), 1e-9))


def ladders(an: SceneAnalysis, quick: bool = False) -> Ladders:
    """The axes of ``an``'s sweep: an axis the scene cannot use has one value."""
    env = (ENV_LADDER_QUICK if quick else ENV_LADDER) if an.has_envmap else (ENV_DEFAULT,)
    return Ladders(
        shadings=("phong", "gouraud", "flat") if an.all_meshes else ("phong",),
        ao=(AO_LADDER_QUICK if quick else AO_LADDER) if an.has_ambient else (0,),
        area=(AREA_LADDER_QUICK if quick else AREA_LADDER)
        if an.has_area
        else (DEFAULT_AREA_SAMPLES,),
        environment=tuple(env),
        materials=MATERIAL_LADDER if an.approximated_materials else ("auto",),
        area_default=(DEFAULT_AREA_SAMPLES if quick else AREA_DEFAULT_FULL)
        if an.has_area
        else None,
        ao_default=AO_LADDER_QUICK[0] if quick and an.has_ambient else None,
    )


def _label(an: SceneAnalysis, c: RenderConfig) -> str:
    s = c.label()
    if an.has_area:
        s += f"/area{c.area_samples}"
    if an.has_envmap:
        s += (
            f"/env-dir{c.env_samples}"
            if c.environment == "directional"
            else f"/env-{c.environment}"
        )
        if c.environment in ("sh9", "prefiltered") and c.ao_samples == 0:
            default = RENDER_SETTINGS["env_ao_samples"].default  # the default needs no word
            if c.env_ao_samples != default:
                s += f"-ao{c.env_ao_samples}" if c.env_ao_samples else "-unoccluded"
    return s  # (RenderConfig.label() names --materials already where it is not auto)


def is_implementation(an: SceneAnalysis, c: RenderConfig) -> bool:
    """True where the local model is exact by construction (docs/design.md §8,
    question 1): every BSDF a plugin or ``diffuse`` (their formulas are the
    local model's), delta lights (plus a ``constant`` emitter on specular-free
    materials with AO on), Phong shading with shadows, materials not refitted.

    The classic normalization and forced lobes are exact too when no material
    has a specular lobe (classic diffuse is Lambert's E/π·k_d·cos θ) and no
    light has a per-light ambient term.

    BSDFs with delta lobes (``conductor``, ``dielectric``, ``thindielectric``,
    ``plastic``) are never exact materials here, although the environment's
    mirror image in them is Mitsuba's own delta sample
    (:mod:`localillum.renderer.mirror`): ``direct`` sees a ``constant``
    background *through* delta transmission where the transmitted ray
    escapes (open surfaces, thin dielectrics), which the local model does
    not draw, and Mitsuba 3.9's ``blendbsdf`` sample of a delta branch mixes
    its probability with the other branch's continuous pdf, so ``direct``
    reads less than the blend's own reflectance (measured at blend weight
    0.5 over a smooth conductor and a black diffuse: 0.83×).
    """
    if not an.exact_materials or an.has_area or an.has_envmap:
        return False
    if not set(an.light_kinds) <= {*DELTA_KINDS, "ambient"}:
        return False
    if an.has_ambient and (an.has_specular or c.ao_samples == 0 or an.perturbed_normals):
        return False  # AO is the cosine-weighted visibility about the unperturbed lobe
    if c.cutouts == "continue" and an.cutouts:
        return False  # Mitsuba's direct stops at the first surface
    if c.materials == "fitted" and any(b not in PLUGIN_BSDFS for b in an.bsdf_types):
        return False
    diffuse_only = not an.has_specular and not an.has_light_ambient
    return (
        c.shading == "phong"
        and c.shadows
        and (c.normalization == "energy" or diffuse_only)
        and (c.model == "scene" or not an.has_specular)
    )


def _candidates(an: SceneAnalysis, configs: Sequence[RenderConfig]) -> list[Candidate]:
    out: dict[RenderConfig, Candidate] = {}
    for c in configs:
        if c not in out:
            kind = "implementation" if is_implementation(an, c) else "model"
            out[c] = Candidate(c, _label(an, c), kind)
    return list(out.values())


def validate_candidates(an: SceneAnalysis, quick: bool = False) -> list[Candidate]:
    """``validate``'s grid, default first: shading × shadows crossed (the main
    trade-off), every other axis varied one at a time around the default
    (classic normalization and forced lobes only where they change the image),
    so the grid stays small enough to time every point."""
    lad = ladders(an, quick)
    base = lad.default
    cfgs = [base]
    cfgs += [replace(base, shading=s, shadows=sh) for s in lad.shadings for sh in (True, False)]
    if an.has_specular or an.has_light_ambient:
        cfgs.append(replace(base, normalization="classic"))
    if an.has_specular and not quick:
        cfgs += [replace(base, model=m) for m in ("phong", "blinn-phong")]
    if an.has_ambient:
        cfgs += [replace(base, ao_samples=k) for k in (0, *lad.ao)]
    if an.has_area:
        for k in lad.area:
            cfgs.append(replace(base, area_samples=k))
            if not quick or an.has_occluders is False:  # unoccluded: the same image, cheaper
                cfgs.append(replace(base, area_samples=k, shadows=False))
    if an.has_envmap:
        cfgs += [_with_environment(base, e) for e in lad.environment]
    cfgs += [replace(base, materials=m) for m in lad.materials]
    return _candidates(an, cfgs)


def auto_candidates(an: SceneAnalysis) -> list[Candidate]:
    """``--model auto``'s candidates: the product of the axes that change the
    cost (shading, shadows, AO, area and environment samples) and the material
    mapping, pruned by the analysis (no shadows axis when nothing occludes)."""
    lad = ladders(an)
    shadows = (False, True) if an.has_occluders in (True, None) else (False,)
    cfgs = [
        _with_environment(
            replace(lad.default, shading=s, shadows=sh, ao_samples=a, area_samples=k, materials=m),
            e,
        )
        for s in lad.shadings
        for sh in shadows
        for a in ((0, *lad.ao) if an.has_ambient else lad.ao)
        for k in lad.area
        for e in lad.environment
        for m in lad.materials
    ]
    return _candidates(an, cfgs)


# ----------------------------------------------------------------------------- metrics


#: every metric of a sweep result: report.json's seven, the tails, the bias
#: (the one list of :data:`localillum.validation.metrics.ALL_METRICS`)
SWEEP_METRICS = ALL_METRICS


def sweep_metrics(
    img: np.ndarray,
    ref: np.ndarray,
    *,
    variance: np.ndarray | None = None,
    spp: int | None = None,
    exact_rtol: float = EXACT_RTOL,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """:data:`SWEEP_METRICS` of ``img`` against ``ref`` and the error maps.

    ``variance``: the variance of the *mean* of ``img − ref`` per pixel (both
    estimators' variances summed) for the z-test; None for deterministic
    renders (the exact-equality test).
    """
    m, maps = metrics_and_maps(
        img,
        ref,
        ref_variance=variance,
        spp=None if variance is None else spp,
        variance_of_mean=variance is not None,
        exact_rtol=exact_rtol,
    )
    m.update(tail_metrics(maps))
    m[BIAS_METRIC] = mean_ratio(img, ref)
    return m, maps


# ----------------------------------------------------------------------------- evaluation


@dataclass
class Evaluation:
    """One candidate rendered and compared with the reference."""

    candidate: Candidate
    output: RenderOutput
    metrics: dict[str, float]
    maps: dict[str, np.ndarray]

    @property
    def finite(self) -> bool:
        return bool(np.all(np.isfinite(self.output.beauty)))


def evaluate(
    loaded: LoadedScene,
    candidates: Sequence[Candidate],
    reference,
    *,
    deterministic: bool,
    exact_rtol: float = EXACT_RTOL,
    on_done: Callable[[], None] | None = None,
) -> Iterator[Evaluation]:
    """Render every candidate (sharing traced G-buffers, :func:`render_iter`)
    and compare it with ``reference`` (a :class:`~.references.Reference`),
    in the order the renders finish.

    ``deterministic``: the reference is exact (delta lights, pixel centres),
    so the z-test is exact equality; otherwise its variance plus the local
    render's own (Monte Carlo AO) is the z-test's variance.
    """
    for i, out in render_iter(loaded, [c.config for c in candidates]):
        var = None
        if not deterministic:
            var = reference.variance + (0 if out.variance is None else out.variance)
        m, maps = sweep_metrics(
            out.beauty, reference.image, variance=var, spp=reference.spp, exact_rtol=exact_rtol
        )
        if on_done is not None:
            on_done()
        yield Evaluation(candidates[i], out, m, maps)


def time_candidates(
    loaded: LoadedScene,
    candidates: Sequence[Candidate],
    runs: int,
    *,
    others: Mapping[str, Callable[[], object]] | None = None,
    desc: str = "timing",
    resolve: Resolve | None = None,
) -> tuple[dict[str, Timing], dict[str, Timing]]:
    """Time every candidate as a user renders it (``render(loaded, config)``:
    trace, shade, read back, at the candidate's resolution: the caller sets
    the user's) and every case of ``others`` (Mitsuba's ladder), warm and
    interleaved round-robin, ``runs`` warm runs each, or at least ``runs``
    and more until ``resolve`` stops them.

    Returns ``(by candidate label, by name of others)``.
    """
    cases: dict[tuple[str, str], Callable[[], object]] = {
        ("local", c.label): partial(render, loaded, c.config) for c in candidates
    }
    for name, fn in (others or {}).items():
        cases[("other", name)] = fn
    bar = stage(loaded.label, desc, (runs + 1) * len(cases))
    try:
        t = time_interleaved(cases, runs, progress=lambda: bar.update(1), resolve=resolve)
    finally:
        bar.close()
    local = {k[1]: v for k, v in t.items() if k[0] == "local"}
    other = {k[1]: v for k, v in t.items() if k[0] == "other"}
    return local, other


def pareto_front(points: Sequence[tuple[float, float]]) -> list[bool]:
    """True for points not dominated in (time, error), both lower-is-better."""
    flags = []
    for i, (t, e) in enumerate(points):
        dominated = any(
            (t2 <= t and e2 <= e) and (t2 < t or e2 < e)
            for j, (t2, e2) in enumerate(points)
            if j != i
        )
        flags.append(not dominated and math.isfinite(t) and math.isfinite(e))
    return flags


def stage(label: str, name: str, total: int):
    """A progress bar for one named stage of one scene (silent off a terminal)."""
    return progress(total=total, desc=f"{short_label(label)}: {name}")
