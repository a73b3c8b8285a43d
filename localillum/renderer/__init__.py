"""Render stage: loaded scene + configuration → image layers.

One kernel per frame at any spp: each lane is a pixel; at ``spp = 1`` it
traces the pixel-centre ray and shades it, at ``spp > 1`` a Dr.Jit symbolic
loop over the pixel's samples traces, shades and accumulates every output
layer in registers (film-filter importance sampling,
:mod:`localillum.gbuffer`), so the time is linear in spp and memory does not
grow with it. The frame is launched as pixel tiles and sample batches under a
memory budget, each launch short (:mod:`localillum.renderer.tiles`); the split
never changes a value. The layers are read back into planar NumPy buffers
tile by tile (one pass, no copy left for the EXR writer).

Shading modes (docs/design.md §5):

- ``phong``: the model per fragment with Mitsuba's shading normal (exactly
  what Mitsuba's ``direct`` integrator evaluates with the ``phong`` /
  ``blinnphong`` BSDFs);
- ``gouraud`` / ``flat``: the model at every mesh vertex / face centroid,
  evaluated once before the frame kernel (:mod:`localillum.renderer.elements`)
  and looked up per sample.

:func:`render_many` renders several configurations of one loaded scene:
configurations that share the camera (resolution, spp = 1, seed) trace the
primary rays once and shade N times.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import drjit as dr
import mitsuba as mi
import numpy as np

from ..counters import count
from ..gbuffer import Frame, Hit, make_frame, shape_index_table, trace, trace_ray
from ..scene.loader import LoadedScene
from ..scene.materials import MATERIAL_MODES  # auto | mapped | fitted (module docs there)
from ..settings import CHOICES, LAYER_NAMES, RENDER_SETTINGS, Caller
from ..shading import kernels as K
from ..shading.model import PackedLights, ShadingPoints, pack_lights, sh_diffuse, shade
from ..variant import ensure_kernel_threads
from .elements import (
    VISIBILITY_SAMPLING,
    ElementShade,
    element_lookup,
    mesh_check,
    shade_elements,
)
from .environment import environment_lights
from .mirror import (
    MirrorEmitters,
    coat_lobes,
    mirror_emitters,
    mirror_reflection,
    prefiltered_allowed,
)
from .occlusion import AO_STREAM, ambient_occlusion, ao_variance, lane_rng, visibility
from .point_materials import MaterialTable, material_table, point_materials
from .shadow_table import ShadowTable, table_bytes
from .surface_points import surface_points
from .tiles import (
    INITIAL_LANE_SAMPLES,
    SAMPLE_BLOCK,
    FramePlan,
    LaunchLimits,
    Schedule,
    plan_frame,
)

__all__ = [
    "MODELS",
    "MATERIAL_MODES",
    "ENVIRONMENT_MODES",
    "CUTOUT_MODES",
    "NORMALIZATIONS",
    "SHADING_MODES",
    "VISIBILITY_SAMPLING",
    "LAYERS",
    "RenderConfig",
    "RenderOutput",
    "render",
    "render_many",
    "render_iter",
    "plan_render",
    "ao_rays",
    "header_attributes",
]

MODELS = CHOICES["model"]
ENVIRONMENT_MODES = CHOICES["environment"]
CUTOUT_MODES = CHOICES["cutouts"]
NORMALIZATIONS = CHOICES["normalization"]
SHADING_MODES = CHOICES["shading"]
#: colour layers reconstructed per pixel, in EXR order (beauty is the sum of
#: ambient, diffuse, specular and emission)
_RGB_LAYERS = ("ambient", "diffuse", "specular", "emission", "position", "normal", "albedo")
#: scene emitter kinds that primary rays can see (Mitsuba's ``emitter.eval``)
VISIBLE_KINDS = ("area", "environment", "ambient")
#: every layer of a render (``RenderConfig.layers`` chooses among them)
LAYERS = LAYER_NAMES
assert set(LAYERS) == {"beauty", *_RGB_LAYERS, "depth", "coverage"}


#: RenderConfig's own checks are worded for Python callers (``spp=0``); the
#: CLI and manifests check first, worded for theirs
_CALLER = Caller("python")


def _default(name: str):
    return RENDER_SETTINGS[name].default


@dataclass(frozen=True)
class RenderConfig:
    """One local-model configuration: the render settings of
    :data:`localillum.settings.RENDER_SETTINGS` (types, defaults, bounds and
    help are there; the fields here are those settings, in that order).

    Everything a render may vary is here, so one
    :class:`~localillum.scene.loader.LoadedScene` serves every configuration:
    ``resolution`` (``None``: the film's), ``spp``, ``seed``,
    ``area_samples`` (K point lights per area emitter), ``exponent`` (α of
    every ``phong`` / ``blinnphong`` BSDF; ``None``: the scene's) and
    ``visibility`` (gouraud / flat: shadow and AO rays per ``fragment``, or
    per ``vertex`` with the lighting, :mod:`localillum.renderer.elements`).
    ``layers`` names the layers computed and read back (``"all"`` or names of
    :data:`LAYERS`, as a tuple or a comma-separated string; default the
    beauty and its coverage, R, G, B, A): the others are not computed.

    Every value is checked with its exact type when the config is made (an
    integer setting given ``2.5``, ``"4"`` or ``True`` is a
    :class:`~localillum.errors.BadInputError`, worded for Python callers);
    ``resolution`` may be given as ``"WxH"``.
    """

    model: str = _default("model")
    normalization: str = _default("normalization")
    shading: str = _default("shading")
    shadows: bool = _default("shadows")
    ao_samples: int = _default("ao_samples")
    spp: int = _default("spp")
    seed: int = _default("seed")
    vertex_normals: str = _default("vertex_normals")
    resolution: tuple[int, int] | None = _default("resolution")
    area_samples: int = _default("area_samples")
    exponent: float | None = _default("exponent")
    materials: str = _default("materials")
    environment: str = _default("environment")
    env_samples: int = _default("env_samples")
    env_ao_samples: int = _default("env_ao_samples")
    cutouts: str = _default("cutouts")
    visibility: str = _default("visibility")
    layers: tuple[str, ...] = _default("layers")

    def __post_init__(self):
        for name, setting in RENDER_SETTINGS.items():
            object.__setattr__(self, name, setting.check(getattr(self, name), _CALLER))

    def camera_key(self) -> tuple:
        """What the primary rays depend on (configurations that share it
        can share one traced G-buffer)."""
        return (self.resolution, self.spp, self.seed)

    def report_dict(self) -> dict:
        """The ``config`` object of report.json (docs/design.md §7)."""
        return {
            "model": self.model,
            "normalization": self.normalization,
            "shading": self.shading,
            "shadows": self.shadows,
            "ao_samples": self.ao_samples,
            "spp": self.spp,
            "materials": self.materials,
        }

    def label(self) -> str:
        s = f"{self.model}/{self.normalization}/{self.shading}"
        s += "/shadows" if self.shadows else "/no-shadows"
        if self.ao_samples:
            s += f"/ao{self.ao_samples}"
        if self.shading != "phong" and self.visibility != "fragment":
            s += f"/{self.visibility}-visibility"
        if self.materials != "auto":  # the default keeps the labels baselines know
            s += f"/{self.materials}"
        return s + f"/{self.spp}spp"


@dataclass
class RenderOutput:
    """Image layers (H, W, C) float32 and what produced them."""

    layers: dict[str, np.ndarray]
    config: RenderConfig
    attributes: dict[str, object]
    timings: dict[str, float] = field(default_factory=dict)
    #: (H, W, 3) variance of the per-pixel estimate from the Monte Carlo
    #: ambient occlusion, None when the render is deterministic
    variance: np.ndarray | None = None
    #: how the frame was split: tiles, tile lanes, launches, memory budget
    #: (:meth:`localillum.renderer.tiles.Schedule.summary`)
    tiling: dict = field(default_factory=dict)

    @property
    def beauty(self) -> np.ndarray:
        return self.layers["beauty"]


def header_attributes(loaded: LoadedScene, cfg: RenderConfig, variant: str) -> dict[str, object]:
    """EXR header attributes (docs/design.md §6), typed as OpenEXR types them.

    Every :class:`RenderConfig` field is recorded as ``localillum.<field>``
    (ints as ``int``, reals as ``float``, booleans as ``"true"``/``"false"``,
    the resolution as a ``v2i``; ``exponent`` only when set), next to
    ``localillum.version``, ``localillum.scene``, ``localillum.variant``,
    ``mitsuba.version``, OpenEXR's standard ``software``
    (``localillum 0.1.0 (Mitsuba 3.9.1)``) and the camera (``worldToCamera``,
    ``worldToNDC``: :func:`localillum.gbuffer.camera_matrices`). The render
    adds ``localillum.render_s``, its wall time [s] (:func:`render`).
    """
    from dataclasses import fields

    from .. import __version__
    from ..gbuffer import camera_matrices

    w, h = loaded.resolution(cfg.resolution)
    a: dict[str, object] = {
        "software": f"localillum {__version__} (Mitsuba {mi.__version__})",
        "localillum.version": __version__,
        "localillum.scene": loaded.label,
        "localillum.variant": variant,
        "mitsuba.version": mi.__version__,
    }
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if f.name == "resolution":
            value = np.array([w, h], np.int32)
        elif value is None:
            continue
        elif isinstance(value, bool):
            value = "true" if value else "false"
        elif f.name == "layers":
            value = ",".join(value)
        a[f"localillum.{f.name}"] = value
    # per scene and resolution (mi.traverse of the sensor launches kernels)
    cams = loaded.caches.setdefault("camera_matrices", {})
    if (w, h) not in cams:
        cams[(w, h)] = camera_matrices(loaded.sensor, (w, h))
    a.update({k: np.copy(v) if isinstance(v, np.ndarray) else v for k, v in cams[(w, h)].items()})
    return a


# ----------------------------------------------------------------- per-configuration state


@dataclass
class _Prepared:
    """What shading one configuration needs, built before the frame kernel."""

    cfg: RenderConfig
    lights: PackedLights
    table: MaterialTable
    use_ao: bool
    #: AO rays per sample: ``ao_samples``, else ``env_ao_samples`` where an
    #: environment is lit as SH9 / prefiltered (:func:`ao_rays`)
    ao_samples: int = 0
    elements: ElementShade | None = None
    #: primary rays see emitters: the ``emission`` layer is computed
    emission: bool = False
    #: shadow rays traced once for a sweep's configurations on a shared
    #: G-buffer (:mod:`.shadow_table`; used only with that G-buffer)
    shadow_table: ShadowTable | None = None
    #: the environment's mirror reflection in delta-reflection lobes
    #: (:mod:`.mirror`; ``None``: the scene has no such lobe or no environment)
    mirror: MirrorEmitters | None = None
    #: per shape: the prefiltered environment skips its local lobe, which
    #: stands for the mirror term's delta reflection (:func:`.mirror.coat_lobes`;
    #: ``None``: no such shape or no prefiltered environment)
    coat: tuple[bool, ...] | None = None


def _mirror(loaded: LoadedScene) -> MirrorEmitters | None:
    """The scene's mirror-term emitters (cached: it reads every shape's BSDF)."""
    cache = loaded.caches.setdefault("mirror", {})
    if "m" not in cache:
        cache["m"] = mirror_emitters(loaded)
    return cache["m"]


def _packed_lights(loaded: LoadedScene, cfg: RenderConfig) -> PackedLights:
    """The packed local lights of ``cfg`` (cached per the settings they depend
    on). Emitter ``j`` is sampled with seed ``cfg.seed + j``, as
    :meth:`LoadedScene.lights`; environment emitters become lights here
    (:mod:`.environment`)."""
    cache = loaded.caches.setdefault("packed_lights", {})
    kinds = loaded.light_kinds
    key = (
        (int(cfg.area_samples), int(cfg.seed)) if "area" in kinds else None,
        (cfg.environment, int(cfg.env_samples), int(cfg.seed)) if "environment" in kinds else None,
    )
    if key not in cache:
        env_cache = loaded.caches.setdefault("environment", {})
        lights: list = []
        for e in loaded.emitters:
            if e.kind == "environment":
                lights += environment_lights(
                    e.emitter,
                    cfg.environment,
                    cfg.env_samples,
                    cfg.seed + e.index,
                    e.area_where,
                    env_cache.setdefault(e.key, {}),
                )
            else:
                lights += e.lights(cfg.area_samples, cfg.seed + e.index)
        cache[key] = pack_lights(lights)
    return cache[key]


def ao_rays(cfg: RenderConfig, has_sh: bool) -> int:
    """Ambient-occlusion rays per sample of ``cfg``: ``ao_samples`` when given,
    else, where an envmap is lit as SH9 or prefiltered light (``has_sh``),
    ``env_ao_samples``: an environment without visibility is biased (SH9
    unoccluded is 1.39× Mitsuba's mean on the diffuse documentation envmap
    scenes, with 16 AO rays 1.03×; README, "Environment maps"). The AO
    factor multiplies the ambient and environment terms alike."""
    if cfg.ao_samples > 0:
        return cfg.ao_samples
    return cfg.env_ao_samples if has_sh else 0


def _material_table(loaded: LoadedScene, cfg: RenderConfig) -> MaterialTable:
    """The material table of ``cfg`` (cached per the settings it depends on:
    building it uploads seven arrays, a fixed cost every frame would pay)."""
    cache = loaded.caches.setdefault("material_table", {})
    lit = lobes_lit(loaded, cfg)
    key = (cfg.model, cfg.exponent, cfg.materials, lit)
    if key not in cache:
        cache[key] = material_table(loaded, cfg.model, cfg.exponent, cfg.materials, lobes_lit=lit)
    return cache[key]


def lobes_lit(loaded: LoadedScene, cfg: RenderConfig) -> bool:
    """Whether some light of the scene lights the local lobes as the fit
    residual weighs them (per direction, as a point, spot, area light or an
    environment's directional samples do). False where every emitter is a
    ``constant`` background (the ambient term) or an environment map under
    ``--environment sh9`` / ``ambient`` (k_d only) or ``prefiltered`` (k_d
    through SH9, the lobe through a prefiltered lookup about the reflected
    direction, which is poorest for the wide lobes a fit moves k_d into).
    ``--materials auto`` then keeps the hand rules
    (:func:`~localillum.scene.materials.scene_materials`). Measured, 96×72, 4
    spp, against 64 spp, under ``prefiltered``: hand rule / fit ΔE2000
    ``bsdf_plastic_shiny`` 6.06 / 6.67, ``bsdf_plastic_default`` 6.12 / 6.82,
    ``bsdf_roughplastic_beckmann`` 7.12 / 7.19, ``bsdf_roughconductor_copper``
    6.61 / 6.76, ``bsdf_roughplastic_ggx`` 6.91 / 6.77 (the one the fit
    wins); under ``directional`` the fit wins all five (3.83-4.81 against
    4.00-5.43), so directional samples keep the residual's choice."""
    unlit = {"constant"} | (
        {"environment"} if cfg.environment in ("sh9", "ambient", "prefiltered") else set()
    )
    return not (loaded.emitters and loaded.light_kinds <= unlit)


def _prepare(loaded: LoadedScene, cfg: RenderConfig, frame: Frame) -> _Prepared:
    if cfg.shading != "phong":
        mesh_check(loaded, cfg.shading)
    lights = _packed_lights(loaded, cfg)
    rays = ao_rays(cfg, lights.has_sh)
    prep = _Prepared(
        cfg,
        lights,
        _material_table(loaded, cfg),
        (lights.has_ambient or lights.has_sh) and rays > 0,
        ao_samples=rays,
        emission=not loaded.hide_emitters and bool(loaded.light_kinds & set(VISIBLE_KINDS)),
        mirror=_mirror(loaded),
    )
    if prep.mirror is not None and lights.prefiltered:
        prep.coat = coat_lobes(prep.mirror, prep.table.materials)
    if cfg.shading != "phong":
        prep.elements = shade_elements(loaded, prep, frame)
    return prep


def _lookup(loaded: LoadedScene):
    if "shape_lookup" not in loaded.caches:
        loaded.caches["shape_lookup"] = shape_index_table(loaded.mi_scene, loaded.shapes)
    return loaded.caches["shape_lookup"]


# ----------------------------------------------------------------- one sample


def _sample_values(loaded: LoadedScene, prep: _Prepared, hit: Hit, rng):
    """Every layer's value of one primary sample per lane (a dict), and ``rng``
    advanced by the ambient-occlusion samples.

    ``cutouts="continue"``: where the surface is partly transparent (``mask``,
    ``null``), the primary ray continues once through it and the surface
    behind adds its radiance × (1 − opacity), as alpha blending (and Mitsuba's
    ``path`` integrator) do; ``"direct"`` (default) stops at the first surface
    as Mitsuba's ``direct`` integrator does.
    """
    values, rng, opacity = _surface_values(loaded, prep, hit, rng)
    if prep.cfg.cutouts != "continue" or opacity is None:
        return _kept(prep, values), rng
    through = hit.valid & (opacity < 1)
    behind = trace_ray(loaded.mi_scene, hit.si.spawn_ray(hit.ray.d), _lookup(loaded), through)
    more, rng, _ = _surface_values(loaded, prep, behind, rng)
    t = dr.select(through, 1.0 - opacity, 0.0)
    for k in ("ambient", "diffuse", "specular"):
        values[k] = values[k] + t * more[k]
    if "variance" in values:
        values["variance"] = values["variance"] + (t * t) * more["variance"]
    return _kept(prep, values), rng


def _computed(cfg: RenderConfig) -> frozenset[str]:
    """The per-sample values a configuration computes: its layers (the beauty
    as its parts, summed after read-back) and the AO variance."""
    wanted = set(cfg.layers) - {"beauty"}
    if "beauty" in cfg.layers:
        wanted |= set(BEAUTY_PARTS)
    return frozenset(wanted | {"variance"})


def _kept(prep: _Prepared, values: dict) -> dict:
    """``values`` without the layers nobody asked for (Dr.Jit then never
    computes them, nor carries them through the sample loop)."""
    keep = _computed(prep.cfg)
    return {k: v for k, v in values.items() if k in keep}


def _surface_values(loaded: LoadedScene, prep: _Prepared, hit: Hit, rng):
    """``(values, rng, opacity)`` of the surface each lane's ``hit`` found
    (``opacity``: ``None`` when no shape has a cut-out)."""
    cfg, lights, table = prep.cfg, prep.lights, prep.table
    si, valid = hit.si, hit.valid
    variance = None
    if prep.elements is None:  # phong shading: the model at the fragment
        k_d = si.bsdf().eval_diffuse_reflectance(si, valid)
        k_d = dr.select(valid, k_d, 0)
        mat = point_materials(table, hit.shape_index, k_d, si, valid)
        if prep.coat is not None:
            mat["env_specular"] = prefiltered_allowed(prep.coat, hit.shape_index)
        sp = surface_points(loaded, si, hit.v, hit.shape_index, valid, mat["two_sided"])
        mat["two_sided"] = sp.two_sided
        pts = ShadingPoints(
            p=si.p,
            n=sp.n,
            v=hit.v,
            valid=valid,
            n_base=sp.n_base,
            perturbed=sp.perturbed,
            terminator_a2=sp.terminator_a2,
            **mat,
        )
        n_used, _ = K.orient_normal(pts.n, pts.v, pts.two_sided)
        vis = None
        if cfg.shadows:
            st = prep.shadow_table
            shared = st is not None and st.hit is hit and st.lights is lights
            vis = (st.visibility if shared else visibility)(loaded.mi_scene, si, lights, valid)
        A = None
        if prep.use_ao:
            A, rng = ambient_occlusion(loaded.mi_scene, si, n_used, prep.ao_samples, rng, valid)
        parts = list(
            shade(
                pts,
                lights,
                normalization=cfg.normalization,
                specular=table.specular,
                visibility=vis,
                occlusion=A,
            )
        )
        albedo = mat["k_d"]
        if A is not None:  # the AO-weighted terms: k_a L_a (ambient) + k_d E_sh / π
            c = mat["k_a"] * lights.ambient_radiance
            if lights.has_sh:
                c = c + sh_diffuse(mat["k_d"], lights.sh, n_used)
            variance = ao_variance(1.0, c, A, prep.ao_samples)
        opacity = sp.opacity
        if opacity is not None:  # mask / null: the surface's share of the radiance
            parts = [x * opacity for x in parts]
            if variance is not None:
                variance = variance * (opacity * opacity)
    else:
        parts, albedo, n_used, variance, rng = element_lookup(prep.elements, hit, rng)
        opacity = surface_points(loaded, si, hit.v, hit.shape_index, valid, False).opacity
        if opacity is not None:
            parts = [x * opacity for x in parts]
            if variance is not None:
                variance = variance * (opacity * opacity)
    if prep.mirror is not None:  # Mitsuba's sample of a mask's delta branch has its opacity
        mirror = mirror_reflection(loaded.mi_scene, si, prep.mirror, cfg.shadows, valid)
        parts = [parts[0], parts[1], parts[2] + mirror]

    def z(x):
        return dr.select(valid, x, 0)

    values = {
        "ambient": z(parts[0]),
        "diffuse": z(parts[1]),
        "specular": z(parts[2]),
        **({"emission": _emission(loaded.mi_scene, si)} if prep.emission else {}),
        "position": z(mi.Vector3f(si.p)),
        "normal": z(mi.Vector3f(n_used)),
        "albedo": z(mi.Vector3f(albedo)),
        "depth": hit.depth,
        "coverage": dr.select(valid, 1.0, 0.0),
    }
    if variance is not None:
        values["variance"] = z(variance)
    return values, rng, opacity


def _emission(scene, si):
    """Radiance of the emitter each primary ray sees [W/(m²·sr)]: the hit
    shape's area emitter (0 on its back), else the environment (``envmap``,
    ``constant``) for rays that miss — Mitsuba ``direct``'s visible-emitter
    term, ``si.emitter(scene).eval(si)``."""
    return K.finite_or_zero(mi.Color3f(si.emitter(scene).eval(si)))


# ----------------------------------------------------------------- the frame kernel

#: layers whose sum is the beauty image (those a configuration has)
BEAUTY_PARTS = ("ambient", "diffuse", "specular", "emission")


def _channels(t) -> int:
    """Components of a layer's Dr.Jit type (``Color3f`` 3, ``Float`` 1)."""
    return dr.size_v(t) if dr.depth_v(t) > 1 else 1


def _components(v) -> list:
    """A layer value's components as flat Dr.Jit arrays."""
    return [v[i] for i in range(dr.size_v(v))] if dr.depth_v(v) > 1 else [v]


def _layer_types(loaded: LoadedScene, prep: _Prepared, frame: Frame) -> dict[str, type]:
    """Each layer of this configuration and its Dr.Jit type, in the order of
    :func:`_sample_values` (read from one pixel-centre lane, never evaluated;
    cached per configuration up to the values that change no layer's type:
    the exponent, seed and resolution, so the jobs of an exponent sweep trace
    it once)."""
    cache = loaded.caches.setdefault("layer_types", {})
    cfg = prep.cfg
    exponent = None if cfg.exponent is None else 1.0
    key = (replace(cfg, exponent=exponent, seed=0, resolution=None), frame.spp > 1)
    if key not in cache:
        pixel = dr.zeros(mi.UInt32, 1)
        hit = trace(loaded.mi_scene, frame, pixel, _lookup(loaded))
        values, _ = _sample_values(loaded, prep, hit, lane_rng(frame.seed, pixel))
        cache[key] = {k: type(v) for k, v in values.items()}
    return cache[key]


def _hit_lane_bytes(loaded: LoadedScene, frame: Frame) -> int:
    """Bytes per lane of an evaluated G-buffer (:class:`~localillum.gbuffer.Hit`),
    measured on a 16-lane trace."""
    cache = loaded.caches.setdefault("hit_lane_bytes", {})
    if "bytes" not in cache:
        lanes = 16
        hit = trace(loaded.mi_scene, frame, dr.arange(mi.UInt32, lanes), _lookup(loaded))
        parts = (hit.ray, hit.si, hit.pi, hit.valid, hit.shape_index)
        dr.eval(parts)

        def size(x) -> int:  # bytes of the evaluated arrays in a PyTree
            if isinstance(x, (tuple, list)):
                return sum(size(y) for y in x)
            if hasattr(x, "DRJIT_STRUCT"):
                return sum(size(getattr(x, k)) for k in x.DRJIT_STRUCT)
            if not dr.is_array_v(x):
                return 0
            if dr.depth_v(x) > 1:
                return sum(size(x[i]) for i in range(len(x)))
            return dr.itemsize_v(x) * dr.width(x) if dr.width(x) == lanes else 0

        cache["bytes"] = max(size(parts) // lanes, 1)
    return cache["bytes"]


def _pixels(start: int, lanes: int):
    """Global pixel indices ``[start, start + lanes)`` (``start`` opaque: one
    kernel for every tile)."""
    return dr.opaque(mi.UInt32, start) + dr.arange(mi.UInt32, lanes)


def _wide(frame: Frame) -> bool:
    """Sums in float64 across blocks of :data:`~localillum.renderer.tiles.SAMPLE_BLOCK`
    samples (float32 alone stops growing past 2²⁴ terms)."""
    return frame.spp > SAMPLE_BLOCK


def _centre_values(loaded: LoadedScene, prep: _Prepared, frame: Frame, pixel, hit=None) -> dict:
    """``spp = 1``: every layer of the pixel-centre sample of each lane."""
    hit = hit or trace(loaded.mi_scene, frame, pixel, _lookup(loaded))
    values, _ = _sample_values(loaded, prep, hit, lane_rng(frame.seed, pixel))
    return values


def _initial_state(frame: Frame, types: dict, pixel, lanes: int) -> tuple:
    """Loop state before sample 0: ``(s, (film_rng, ao_rng), wsum, *acc[,
    wsum64, *acc64])``: the film's and the AO rays' numbers are separate
    streams (:data:`~localillum.renderer.occlusion.AO_STREAM`), so the
    primary samples are the same whatever the lights (the per-light images
    of a breakdown add up to the render)."""
    state = (
        dr.opaque(mi.UInt32, 0, lanes),
        (lane_rng(frame.seed, pixel), lane_rng(frame.seed, pixel, AO_STREAM)),
        dr.zeros(mi.Float, lanes),
        *(dr.zeros(t, lanes) for t in types.values()),
    )
    if _wide(frame):
        state += (dr.zeros(mi.Float64, lanes),)
        state += tuple(dr.zeros(_float64(t), lanes) for t in types.values())
    return state


def _float64(t):
    """The float64 type of a layer type (``Color3f`` → ``Color3d``)."""
    return {mi.Float: mi.Float64, mi.Color3f: mi.Color3d, mi.Vector3f: mi.Vector3d}[t]


def _advance(loaded: LoadedScene, prep: _Prepared, frame: Frame, types: dict, pixel, state, s1):
    """Run samples ``[s, s1)`` of every lane from ``state`` (a symbolic loop:
    trace, shade, add each layer times the sample's film-filter weight, in
    sample order); the new state, not yet evaluated."""
    scene, lookup, names = loaded.mi_scene, _lookup(loaded), list(types)
    n = len(names)
    wide = _wide(frame)
    end = dr.opaque(mi.UInt32, s1)

    def cond(s, rngs, *rest):
        return s < end

    def body(s, rngs, wsum, *rest):
        acc = rest[:n]
        film, ao = rngs
        h = trace(scene, frame, pixel, lookup, film)
        vals, ao = _sample_values(loaded, prep, h, ao)
        rng = (film, ao)
        acc = tuple(a + h.weight * vals[k] for a, k in zip(acc, names))
        wsum = wsum + h.weight
        s = s + 1
        if not wide:
            return (s, rng, wsum, *acc)
        # at the end of a block (or of the pixel's samples) the float32 sums
        # go to the float64 ones and restart from 0
        wsum64, acc64 = rest[n], rest[n + 1 :]
        flush = (s % SAMPLE_BLOCK == 0) | (s == frame.spp)
        wsum64 = dr.select(flush, wsum64 + mi.Float64(wsum), wsum64)
        acc64 = tuple(dr.select(flush, b + type(b)(a), b) for a, b in zip(acc, acc64))
        wsum = dr.select(flush, 0.0, wsum)
        acc = tuple(dr.select(flush, 0.0, a) for a in acc)
        return (s, rng, wsum, *acc, wsum64, *acc64)

    return dr.while_loop(state, cond, body, label="samples")


def _normalized(frame: Frame, types: dict, state) -> dict:
    """Per-pixel layer values from the loop state after the last sample:
    Σ w·L / Σ w (0 where every weight is 0)."""
    names, n = list(types), len(types)
    if _wide(frame):
        wsum, acc = state[3 + n], state[4 + n :]
        inv = dr.select(wsum != 0, dr.rcp(wsum), 0.0)
        out = {k: types[k](a * inv) for k, a in zip(names, acc)}
    else:
        wsum, acc = state[2], state[3 : 3 + n]
        inv = dr.select(wsum != 0, dr.rcp(wsum), 0.0)
        out = {k: a * inv for k, a in zip(names, acc)}
    if "variance" in out:  # variance of a mean of spp samples: mean(var) / spp
        out["variance"] = out["variance"] * (1.0 / frame.spp)
    return out


def _fuses_beauty(cfg: RenderConfig) -> bool:
    """The beauty is summed in the kernel: it is asked for and none of its
    parts is (read back 3 channels, not 3 per part)."""
    return "beauty" in cfg.layers and not set(BEAUTY_PARTS) & set(cfg.layers)


def _fused(prep: _Prepared, values: dict) -> dict:
    """Per-pixel ``values`` with the beauty parts replaced by their sum where
    :func:`_fuses_beauty`: the same float32 additions, in the same order
    (:data:`BEAUTY_PARTS`), as the read-back sums them otherwise, so the
    values are bit-identical either way."""
    if not _fuses_beauty(prep.cfg):
        return values
    parts = [k for k in BEAUTY_PARTS if k in values]
    out = {k: v for k, v in values.items() if k not in parts}
    beauty = values[parts[0]]
    for k in parts[1:]:
        beauty = beauty + values[k]
    out["beauty"] = beauty
    return out


def _frame_values(loaded: LoadedScene, prep: _Prepared, frame: Frame, hit: Hit | None = None):
    """Per-pixel values of every layer of the whole frame in one launch
    (Dr.Jit arrays, not yet evaluated; ``hit``: a traced G-buffer to reuse
    at ``spp = 1``). :func:`render` runs the same kernels in tiles."""
    pixel = _pixels(0, frame.pixels)
    if frame.spp == 1:
        return _fused(prep, _centre_values(loaded, prep, frame, pixel, hit))
    types = _layer_types(loaded, prep, frame)
    state = _initial_state(frame, types, pixel, frame.pixels)
    state = _advance(loaded, prep, frame, types, pixel, state, frame.spp)
    return _fused(prep, _normalized(frame, types, state))


def _cost(prep: _Prepared) -> float:
    """Rough cost of one lane-sample relative to a frame with 4 lights and
    shadows (only the first launch's size; later ones are timed)."""
    c = prep.cfg
    rays = prep.lights.count * (2 if c.shadows else 1) + 2 * (prep.ao_samples if prep.use_ao else 0)
    if prep.mirror is not None:  # the delta sample(s) and the reflection's visibility ray
        rays += len(prep.mirror.probes) + (1 if c.shadows else 0)
    return max(1.0, (1 + rays) / 9)


def _plan(loaded, prep, frame, types, shared_bytes, max_memory) -> FramePlan:
    channels = sum(_channels(t) for t in types.values()) + 3  # + beauty
    # what the EXR holds: the chosen layers
    exr = sum(3 if k in _RGB_LAYERS or k == "beauty" else 1 for k in prep.cfg.layers)
    if frame.spp == 1:
        lane = 4 * (channels - 3)
    else:
        state = 4 * (channels - 3 + 2) + 16 + (8 * (channels - 3 + 1) if _wide(frame) else 0)
        lane = 2 * state + 4 * (channels - 3)
    w, h = frame.resolution
    return plan_frame(w, h, frame.spp, channels, exr, lane, shared_bytes, max_memory)


@dataclass
class _Ahead:
    """The one launch of a frame on a shared G-buffer, its graph built before
    the frame before it was read back (:func:`render_iter`): ``values`` (the
    fused layers, lazy until ``launched``), the schedule and its tile."""

    sched: Schedule
    tile: tuple[int, int]
    values: dict
    launched: float | None = None  # perf_counter() at dr.eval
    #: the caller's time while it ran (between a yield and the generator's
    #: resumption): not the frame's own time
    overlapped: float = 0.0

    def launch(self) -> None:
        """Start the kernel (Dr.Jit's LLVM backend runs it on its workers and
        returns; :func:`_render_frame` waits for it)."""
        dr.eval(self.values)
        self.launched = time.perf_counter()


def _launched(ahead):
    """``ahead`` launched (if not yet), or the exception its launch raised."""
    if isinstance(ahead, _Ahead) and ahead.launched is None:
        try:
            ahead.launch()
        except Exception as e:  # noqa: BLE001 - reported as the frame's failure
            return e
    return ahead


def _build_ahead(
    loaded: LoadedScene, prep: _Prepared, frame: Frame, plan: FramePlan, hit: Hit
) -> _Ahead:
    """The graph of a 1-spp frame on the shared ``hit``, not launched (the
    shared G-buffer exists only at 1 spp and for frames that fit one launch:
    :func:`render_iter`)."""
    sched = Schedule(plan, LaunchLimits.one_launch(), _cost(prep))
    ((start, lanes),) = sched.tiles()
    values = _fused(prep, _centre_values(loaded, prep, frame, _pixels(start, lanes), hit))
    return _Ahead(sched, (start, lanes), values)


def _render_frame(
    loaded: LoadedScene,
    prep: _Prepared,
    frame: Frame,
    plan: FramePlan,
    types: dict,
    limits: LaunchLimits | None = None,
    ahead: _Ahead | None = None,
):
    """Every layer of the frame in planar NumPy arrays ``{name: (C, P)}``,
    rendered tile by tile (:class:`~localillum.renderer.tiles.Schedule`); the
    schedule and the kernel / read-back times. ``ahead``: the frame's one
    launch on a shared G-buffer, launched already (:func:`render_iter`)."""
    from ..progress import progress

    sched = ahead.sched if ahead is not None else Schedule(plan, limits, _cost(prep))
    p, spp = plan.pixels, frame.spp
    kept = {k: t for k, t in types.items() if not (_fuses_beauty(prep.cfg) and k in BEAUTY_PARTS)}
    if _fuses_beauty(prep.cfg):
        kept["beauty"] = mi.Color3f
    out = {k: np.empty((_channels(t), p), np.float32) for k, t in kept.items()}
    parts = [k for k in BEAUTY_PARTS if k in out] if "beauty" in prep.cfg.layers else []
    beauty = np.empty((3, p if parts else 0), np.float32)
    t_kernel = t_read = 0.0
    bar = progress(total=p * spp, desc="render") if p * spp > INITIAL_LANE_SAMPLES else None
    try:
        for start, lanes in [ahead.tile] if ahead is not None else sched.tiles():
            pixel = _pixels(start, lanes)
            t0 = time.perf_counter()
            if ahead is not None:
                t0 = ahead.launched + ahead.overlapped
                values = ahead.values
                ahead.values = {}
                _evaluate(values)  # waits for the launch
                sched.timed(lanes, time.perf_counter() - t0)
            elif spp == 1:
                values = _fused(prep, _centre_values(loaded, prep, frame, pixel))
                _evaluate(values)
                sched.timed(lanes, time.perf_counter() - t0)
            else:
                state = _initial_state(frame, types, pixel, lanes)
                for s0, s1 in sched.batches(lanes):
                    t1 = time.perf_counter()
                    state = _advance(loaded, prep, frame, types, pixel, state, s1)
                    if s1 == spp:  # the last batch: normalize in the same launch
                        state = values = _fused(prep, _normalized(frame, types, state))
                    _evaluate(state)
                    sched.timed(lanes * (s1 - s0), time.perf_counter() - t1)
                    if bar is not None:
                        bar.update(lanes * (s1 - s0))
                del state
            t1 = time.perf_counter()
            t_kernel += t1 - t0
            sl = slice(start, start + lanes)
            for k, v in values.items():
                dst = out[k]
                for c, x in enumerate(_components(v)):
                    dst[c, sl] = x.numpy()
            del values
            checked = [(k, out[k][:, sl]) for k in out]
            if parts:
                b = beauty[:, sl]
                np.copyto(b, out[parts[0]][:, sl])
                for k in parts[1:]:
                    b += out[k][:, sl]
                checked.append(("beauty", b))
            for k, a in checked:
                if not np.isfinite(a).all():  # the kernels guard every term: a bug
                    raise RuntimeError(f"non-finite values in layer {k!r} of {loaded.label}")
            t_read += time.perf_counter() - t1
            if bar is not None and spp == 1:
                bar.update(lanes)
    finally:
        if bar is not None:
            bar.close()
    chosen = prep.cfg.layers
    out = {k: a for k, a in out.items() if k in chosen or k == "variance"}
    return ({"beauty": beauty} if parts else {}) | out, sched, t_kernel, t_read


def _evaluate(x) -> None:
    """Evaluate every Dr.Jit array in ``x`` (a PyTree: one launch) and wait for it."""
    dr.eval(x)
    dr.sync_thread()


def _to_numpy(planar: dict, frame: Frame, chosen: tuple) -> tuple[dict, np.ndarray | None]:
    """``{name: (C, P)}`` planar arrays as the layers of :class:`RenderOutput`:
    (H, W, 3) views of the planar buffers (each channel contiguous, so the EXR
    writer copies nothing) and (H, W) arrays; the variance apart."""
    w, h = frame.resolution
    layers = {}
    for k, a in planar.items():
        layers[k] = a.reshape(3, h, w).transpose(1, 2, 0) if a.shape[0] == 3 else a.reshape(h, w)
    variance = layers.pop("variance", None)
    if "emission" in chosen and "emission" not in layers:
        layers["emission"] = np.zeros((h, w, 3), np.float32)  # no visible emitter: exactly 0
    return {k: layers[k] for k in chosen}, variance


def _finish(loaded, prep, frame, plan, types, t0, t_prep, limits=None, ahead=None) -> RenderOutput:
    planar, sched, t_kernel, t_read = _render_frame(loaded, prep, frame, plan, types, limits, ahead)
    layers, variance = _to_numpy(planar, frame, prep.cfg.layers)
    t_end = time.perf_counter()
    attributes = header_attributes(loaded, prep.cfg, mi.variant())
    attributes["localillum.render_s"] = float(t_end - t0)  # prepare, kernels, read-back
    return RenderOutput(
        layers,
        prep.cfg,
        attributes,
        {
            "prepare_s": t_prep - t0,
            "kernel_s": t_kernel,
            "readback_s": t_read,
            "total_s": t_end - t0,
        },
        variance,
        sched.summary(),
    )


def plan_render(
    loaded: LoadedScene, cfg: RenderConfig = RenderConfig(), *, max_memory: int | None = None
) -> FramePlan:
    """The memory plan of ``render(loaded, cfg)`` (raises
    :class:`~localillum.renderer.tiles.MemoryBudgetError` when it cannot fit),
    without rendering: for checks before any work (disk space, budget)."""
    frame = make_frame(loaded, cfg.resolution, cfg.spp, cfg.seed)
    prep = _prepare(loaded, cfg, frame)
    plan = _plan(loaded, prep, frame, _layer_types(loaded, prep, frame), 0, max_memory)
    plan.check(loaded.label)
    return plan


def render(
    loaded: LoadedScene,
    cfg: RenderConfig = RenderConfig(),
    *,
    max_memory: int | None = None,
    limits: LaunchLimits | None = None,
    on_plan: Callable[[FramePlan], None] | None = None,
) -> RenderOutput:
    """Render ``loaded`` with the local model; returns the EXR layers.

    The frame is rendered in tiles and sample batches that fit ``max_memory``
    [B] (default: :func:`~localillum.renderer.tiles.memory_budget`) and keep each
    launch short; the result does not depend on the split
    (:mod:`localillum.renderer.tiles`). A frame that cannot fit is refused
    before any kernel runs (:class:`~localillum.renderer.tiles.MemoryBudgetError`).
    ``limits`` caps launches (tests). ``on_plan(plan)`` is called with the
    frame's plan before any kernel runs (the CLI's disk-space check).
    """
    ensure_kernel_threads()  # FTZ on every kernel, whatever the core count
    t0 = time.perf_counter()
    frame = make_frame(loaded, cfg.resolution, cfg.spp, cfg.seed)
    prep = _prepare(loaded, cfg, frame)
    types = _layer_types(loaded, prep, frame)
    plan = _plan(loaded, prep, frame, types, 0, max_memory)
    plan.check(loaded.label)
    if on_plan is not None:
        on_plan(plan)
    count("trace")
    t_prep = time.perf_counter()
    return _finish(loaded, prep, frame, plan, types, t0, t_prep, limits)


def render_many(
    loaded: LoadedScene, cfgs: Sequence[RenderConfig], *, max_memory: int | None = None
) -> list[RenderOutput]:
    """Render several configurations of one scene; the outputs in order
    (:func:`render_iter`)."""
    out: list[RenderOutput | None] = [None] * len(cfgs)
    for i, o in render_iter(loaded, cfgs, max_memory=max_memory):
        out[i] = o
    return out  # type: ignore[return-value]


def _share_shadows(loaded, frame: Frame, hit: Hit, preps: list, max_memory) -> int:
    """Give the configurations on the shared ``hit`` that cast the same shadow
    rays (shadows on, Phong shading, the same lights) one
    :class:`~.shadow_table.ShadowTable` per light set, where two or more
    share it and the tables fit next to the G-buffer and a frame; the tables'
    bytes (0: none made)."""
    users: dict[int, list] = {}
    for prep, types in preps:
        if prep.cfg.shadows and prep.elements is None:
            users.setdefault(id(prep.lights), []).append((prep, types))
    groups = [g for g in users.values() if len(g) > 1]
    extra = sum(table_bytes(g[0][0].lights, frame.pixels) for g in groups)
    if extra == 0:
        return 0
    shared = _hit_lane_bytes(loaded, frame) * frame.pixels + extra
    for g in groups:  # every configuration's frame fits beside the tables
        for prep, types in g:
            if _plan(loaded, prep, frame, types, shared, max_memory).max_lanes < frame.pixels:
                return 0
    for g in groups:
        if table_bytes(g[0][0].lights, frame.pixels) == 0:
            continue
        table = ShadowTable(loaded.mi_scene, hit, g[0][0].lights)
        count("shadow_table")
        for prep, _ in g:
            prep.shadow_table = table
    return extra


def render_iter(
    loaded: LoadedScene,
    cfgs: Sequence[RenderConfig],
    *,
    max_memory: int | None = None,
    limits: LaunchLimits | None = None,
    on_error: Callable[[int, Exception], None] | None = None,
):
    """Yield ``(index, output)`` for every configuration, as each finishes.

    Configurations with the same camera (:meth:`RenderConfig.camera_key`)
    and one sample per pixel trace the primary rays once (an evaluated
    G-buffer of the whole frame, when it fits the memory budget next to one
    frame's layers) and shade N times; those of them with shadows, Phong
    shading and the same lights also trace their shadow rays once
    (:mod:`.shadow_table`); otherwise each configuration traces its own
    tiles. At ``spp > 1`` each configuration traces its own samples: the
    primary rays are about a quarter of a 16-spp frame with shadows
    (``localillum bench``, sweep section: the most sharing could save) while a
    G-buffer of P × spp samples costs ~200 B per sample to write and read. The
    values are bit-identical to :func:`render`'s (tests/test_renderer_sweep.py).

    On a shared G-buffer the frames are pipelined: frame k+1's graph is built
    while frame k's kernel runs, and k+1 is launched as soon as k is read
    back, before k is yielded, so the caller's work with k (a batch's write)
    overlaps k+1's kernel instead of Dr.Jit's workers spinning idle (a 12-job
    1024×768 batch sweep: CPU 4.21 -> 3.73 s, wall 1.58 -> 1.39 s, medians
    of 6 interleaved pairs). A frame's ``timings`` are its own: its graph,
    its kernel from its launch and its read-back, less the caller's time.

    ``on_error(index, exception)``: when given, a configuration that fails
    (bad input such as a frame over the memory budget, or an internal error)
    is reported there and the others go on; otherwise the error propagates.
    """
    ensure_kernel_threads()
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(cfgs):
        groups.setdefault(c.camera_key(), []).append(i)

    def failed(i: int, e: Exception) -> None:
        if on_error is None:
            raise e
        on_error(i, e)

    for idx in groups.values():
        c0 = cfgs[idx[0]]
        try:
            frame = make_frame(loaded, c0.resolution, c0.spp, c0.seed)
        except Exception as e:  # noqa: BLE001 - the group's camera: every config fails
            for i in idx:
                failed(i, e)
            continue
        preps: dict[int, tuple] = {}
        for i in idx:  # every configuration is checked before the group renders
            try:
                prep = _prepare(loaded, cfgs[i], frame)
                types = _layer_types(loaded, prep, frame)
                _plan(loaded, prep, frame, types, 0, max_memory).check(loaded.label)
                preps[i] = (prep, types)
            except Exception as e:  # noqa: BLE001 - reported per configuration
                failed(i, e)
        idx = [i for i in idx if i in preps]
        hit, shared = None, 0
        if c0.spp == 1 and len(idx) > 1:
            shared = _hit_lane_bytes(loaded, frame) * frame.pixels
            prep0, types0 = preps[idx[0]]
            plan = _plan(loaded, prep0, frame, types0, shared, max_memory)
            if plan.max_lanes >= frame.pixels:
                hit = trace(loaded.mi_scene, frame, _pixels(0, frame.pixels), _lookup(loaded))
                dr.eval(hit.ray, hit.si, hit.pi, hit.valid, hit.shape_index)
                count("trace")
                shared += _share_shadows(loaded, frame, hit, [preps[i] for i in idx], max_memory)
        # On the shared G-buffer, a frame's graph is built while the frame
        # before it runs, and launched as soon as that one is read back,
        # before it is handed on: the caller's work (a batch writing files)
        # overlaps the next kernel, whose workers would otherwise spin idle.
        pending = None  # (i, plan, t0, t_prep, ahead): launched, not read back

        def collect(job, preps=preps, frame=frame):
            j, plan_j, t0_j, t_prep_j, ahead_j = job
            prep_j, types_j = preps[j]
            t0_j, t_prep_j = t0_j + ahead_j.overlapped, t_prep_j + ahead_j.overlapped
            try:
                return j, _finish(
                    loaded, prep_j, frame, plan_j, types_j, t0_j, t_prep_j, limits, ahead_j
                )
            except Exception as e:  # noqa: BLE001 - reported per configuration
                failed(j, e)
                return None

        for i in idx:
            t0 = time.perf_counter()
            prep, types = preps[i]
            own = hit
            if hit is not None:  # the shared G-buffer needs the frame in one tile
                plan = _plan(loaded, prep, frame, types, shared, max_memory)
                if plan.max_lanes < frame.pixels:
                    own = None
            if own is None:
                plan = _plan(loaded, prep, frame, types, 0, max_memory)
                count("trace")
            t_prep = time.perf_counter()
            ahead = None
            if own is not None:
                try:
                    ahead = _build_ahead(loaded, prep, frame, plan, own)
                except Exception as e:  # noqa: BLE001 - reported after the job before
                    ahead = e
            t_built = time.perf_counter()
            if pending is not None:
                done, pending = collect(pending), None
                ahead = _launched(ahead)
                if done is not None:
                    t_yield = time.perf_counter()
                    yield done
                    if isinstance(ahead, _Ahead):
                        ahead.overlapped += time.perf_counter() - t_yield
            ahead = _launched(ahead)
            if isinstance(ahead, Exception):
                failed(i, ahead)
                continue
            if ahead is not None:
                # its own time: the graph's build, then from its launch on
                t0_own = ahead.launched - (t_built - t0)
                pending = (i, plan, t0_own, t0_own + (t_prep - t0), ahead)
                continue
            try:  # no shared G-buffer: its own tiles
                out = _finish(loaded, prep, frame, plan, types, t0, t_prep, limits)
            except Exception as e:  # noqa: BLE001 - reported per configuration
                failed(i, e)
                continue
            yield i, out
        if pending is not None:
            done, pending = collect(pending), None
            if done is not None:
                yield done
