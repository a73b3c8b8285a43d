"""Render stage: loaded scene + configuration → image layers.

One kernel per frame at any spp: each lane is a pixel; at ``spp = 1`` it
traces the pixel-centre ray and shades it, at ``spp > 1`` a Dr.Jit symbolic
loop over the pixel's samples traces, shades and accumulates every output
layer in registers (film-filter importance sampling,
:mod:`localillum.gbuffer`), so the time is linear in spp and memory does not
grow with it.

Shading modes (design.md §5):

- ``phong``: the model per fragment with Mitsuba's shading normal (exactly
  what Mitsuba's ``direct`` integrator evaluates with the ``phong`` /
  ``blinnphong`` BSDFs);
- ``gouraud`` / ``flat``: the model at every mesh vertex / face centroid,
  evaluated once before the frame kernel (:mod:`localillum.render.elements`)
  and looked up per sample.

:func:`render_many` renders several configurations of one loaded scene:
configurations that share the camera (resolution, spp = 1, seed) trace the
primary rays once and shade N times.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import BadInputError
from ..gbuffer import Frame, Hit, make_frame, shape_index_table, trace
from ..scene.lights import DEFAULT_AREA_SAMPLES
from ..scene.loader import LoadedScene
from ..shading import kernels as K
from ..shading.model import PackedLights, ShadingPoints, pack_lights, shade
from ..shading.normals import VERTEX_NORMAL_WEIGHTS
from .elements import ElementShade, element_lookup, mesh_check, shade_elements
from .materials import MaterialTable, material_table, point_materials
from .occlusion import ambient_occlusion, ao_variance, lane_rng, visibility

__all__ = [
    "MODELS",
    "MATERIAL_MODES",
    "ENVIRONMENT_MODES",
    "NORMALIZATIONS",
    "SHADING_MODES",
    "LAYERS",
    "RenderConfig",
    "RenderOutput",
    "render",
    "render_many",
    "render_iter",
    "header_attributes",
]

MODELS = ("scene", "blinn-phong", "phong")
#: how standard BSDFs become local materials: ``mapped`` (hand rules),
#: ``fitted`` (least squares to Mitsuba's ``bsdf.eval``), ``auto`` (per
#: material, the smaller fit residual)
MATERIAL_MODES = ("auto", "mapped", "fitted")
#: local representations of an ``envmap`` emitter: ``ambient`` (mean
#: radiance × k_a), ``sh9`` (9 spherical-harmonic irradiance coefficients),
#: ``directional`` (``env_samples`` directional lights drawn from the map)
ENVIRONMENT_MODES = ("ambient", "sh9", "directional")
NORMALIZATIONS = ("energy", "classic")
SHADING_MODES = ("phong", "gouraud", "flat")
#: colour layers reconstructed per pixel, in EXR order (beauty is their sum)
_RGB_LAYERS = ("ambient", "diffuse", "specular", "position", "normal", "albedo")
#: every layer of a render
LAYERS = ("beauty", *_RGB_LAYERS, "depth", "coverage")


@dataclass(frozen=True)
class RenderConfig:
    """One local-model configuration: the render flags of the CLI.

    Everything a render may vary is here, so one
    :class:`~localillum.scene.loader.LoadedScene` serves every configuration:
    ``resolution`` (``None``: the film's), ``spp``, ``seed``,
    ``area_samples`` (K point lights per area emitter) and ``exponent`` (α of
    every ``phong`` / ``blinnphong`` BSDF; ``None``: the scene's).
    """

    model: str = "scene"
    normalization: str = "energy"
    shading: str = "phong"
    shadows: bool = True
    ao_samples: int = 0
    spp: int = 1
    seed: int = 0
    vertex_normals: str = "uniform"
    resolution: tuple[int, int] | None = None
    area_samples: int = DEFAULT_AREA_SAMPLES
    exponent: float | None = None
    materials: str = "auto"
    environment: str = "sh9"
    env_samples: int = 16

    def __post_init__(self):
        for name, value, allowed in (
            ("--model", self.model, MODELS),
            ("--materials", self.materials, MATERIAL_MODES),
            ("--environment", self.environment, ENVIRONMENT_MODES),
            ("--normalization", self.normalization, NORMALIZATIONS),
            ("--shading", self.shading, SHADING_MODES),
            ("--vertex-normals", self.vertex_normals, VERTEX_NORMAL_WEIGHTS),
        ):
            if value not in allowed:
                raise BadInputError(f"{name} {value!r}: choose one of {', '.join(allowed)}")
        if int(self.spp) < 1:
            raise BadInputError(f"--spp {self.spp}: must be >= 1")
        if int(self.ao_samples) < 0:
            raise BadInputError(f"--ao {self.ao_samples}: must be >= 0")
        if int(self.env_samples) < 1:
            raise BadInputError(f"--env-samples {self.env_samples}: must be >= 1")
        if int(self.area_samples) < 1:
            raise BadInputError(f"--area-samples {self.area_samples}: must be >= 1")
        if self.exponent is not None and not (
            float(self.exponent) >= 0 and np.isfinite(self.exponent)
        ):
            raise BadInputError(f"exponent = {self.exponent}: must be finite and >= 0")
        if self.resolution is not None:
            w, h = self.resolution
            if int(w) <= 0 or int(h) <= 0:
                raise BadInputError(f"--resolution {w}x{h}: width and height must be > 0")
            object.__setattr__(self, "resolution", (int(w), int(h)))

    def camera_key(self) -> tuple:
        """What the primary rays depend on (configurations that share it
        can share one traced G-buffer)."""
        return (self.resolution, int(self.spp), int(self.seed))

    def report_dict(self) -> dict:
        """The ``config`` object of report.json (design.md §7)."""
        return {
            "model": self.model,
            "normalization": self.normalization,
            "shading": self.shading,
            "shadows": bool(self.shadows),
            "ao_samples": int(self.ao_samples),
            "spp": int(self.spp),
        }

    def label(self) -> str:
        s = f"{self.model}/{self.normalization}/{self.shading}"
        s += "/shadows" if self.shadows else "/no-shadows"
        if self.ao_samples:
            s += f"/ao{self.ao_samples}"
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

    @property
    def beauty(self) -> np.ndarray:
        return self.layers["beauty"]


def header_attributes(loaded: LoadedScene, cfg: RenderConfig, variant: str) -> dict[str, object]:
    """EXR header attributes (design.md §6), typed as OpenEXR types them.

    Every :class:`RenderConfig` field is recorded as ``localillum.<field>``
    (ints as ``int``, reals as ``float``, booleans as ``"true"``/``"false"``,
    the resolution as a ``v2i``; ``exponent`` only when set), next to
    ``localillum.version``, ``localillum.scene``, ``localillum.variant``,
    ``mitsuba.version`` and the camera (``worldToCamera``, ``worldToNDC``:
    :func:`localillum.gbuffer.camera_matrices`).
    """
    from dataclasses import fields

    from .. import __version__
    from ..gbuffer import camera_matrices

    w, h = loaded.resolution(cfg.resolution)
    a: dict[str, object] = {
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
        a[f"localillum.{f.name}"] = value
    a.update(camera_matrices(loaded.sensor, (w, h)))
    return a


# ----------------------------------------------------------------- per-configuration state


@dataclass
class _Prepared:
    """What shading one configuration needs, built before the frame kernel."""

    cfg: RenderConfig
    lights: PackedLights
    table: MaterialTable
    use_ao: bool
    elements: ElementShade | None = None


def _packed_lights(loaded: LoadedScene, area_samples: int, seed: int) -> PackedLights:
    cache = loaded.caches.setdefault("packed_lights", {})
    key = (int(area_samples), int(seed)) if "area" in loaded.light_kinds else None
    if key not in cache:
        cache[key] = pack_lights(loaded.lights(area_samples, seed))
    return cache[key]


def _prepare(loaded: LoadedScene, cfg: RenderConfig, frame: Frame) -> _Prepared:
    if cfg.shading != "phong":
        mesh_check(loaded, cfg.shading)
    lights = _packed_lights(loaded, cfg.area_samples, cfg.seed)
    prep = _Prepared(
        cfg,
        lights,
        material_table(loaded, cfg.model, cfg.exponent),
        lights.has_ambient and cfg.ao_samples > 0,
    )
    if cfg.shading != "phong":
        prep.elements = shade_elements(loaded, prep, frame)
    return prep


def _lookup(loaded: LoadedScene):
    if "shape_lookup" not in loaded.caches:
        loaded.caches["shape_lookup"] = shape_index_table(loaded.mi_scene)
    return loaded.caches["shape_lookup"]


# ----------------------------------------------------------------- one sample


def _sample_values(loaded: LoadedScene, prep: _Prepared, hit: Hit, rng):
    """Every layer's value of one primary sample per lane (a dict), and ``rng``
    advanced by the ambient-occlusion samples."""
    cfg, lights, table = prep.cfg, prep.lights, prep.table
    si, valid = hit.si, hit.valid
    variance = None
    if prep.elements is None:  # phong shading: the model at the fragment
        k_d = si.bsdf().eval_diffuse_reflectance(si, valid)
        k_d = dr.select(valid, k_d, 0)
        mat = point_materials(table, hit.shape_index, k_d, si, valid)
        pts = ShadingPoints(p=si.p, n=si.sh_frame.n, v=hit.v, valid=valid, **mat)
        n_used, _ = K.orient_normal(pts.n, pts.v, pts.two_sided)
        vis = visibility(loaded.mi_scene, si, lights, valid) if cfg.shadows else None
        A = None
        if prep.use_ao:
            A, rng = ambient_occlusion(loaded.mi_scene, si, n_used, cfg.ao_samples, rng, valid)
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
        if A is not None:
            variance = ao_variance(mat["k_a"], lights.ambient_radiance, A, cfg.ao_samples)
    else:
        parts, albedo, n_used, variance = element_lookup(prep.elements, hit)

    def z(x):
        return dr.select(valid, x, 0)

    values = {
        "ambient": z(parts[0]),
        "diffuse": z(parts[1]),
        "specular": z(parts[2]),
        "position": z(mi.Vector3f(si.p)),
        "normal": z(mi.Vector3f(n_used)),
        "albedo": z(mi.Vector3f(albedo)),
        "depth": hit.depth,
        "coverage": dr.select(valid, 1.0, 0.0),
    }
    if variance is not None:
        values["variance"] = z(variance)
    return values, rng


# ----------------------------------------------------------------- the frame kernel


def _frame_values(loaded: LoadedScene, prep: _Prepared, frame: Frame, hit: Hit | None = None):
    """Per-pixel values of every layer (Dr.Jit arrays, not yet evaluated).

    ``spp = 1``: one pixel-centre sample per lane (``hit``: a traced G-buffer
    to reuse). ``spp > 1``: a symbolic loop over the samples, each weighted by
    its film-filter weight, normalized by the sum of the weights.
    """
    scene, lookup = loaded.mi_scene, _lookup(loaded)
    pixel = dr.arange(mi.UInt32, frame.pixels)
    rng = lane_rng(frame.seed, pixel)
    if frame.spp == 1:
        hit = hit or trace(scene, frame, pixel, lookup)
        values, _ = _sample_values(loaded, prep, hit, rng)
        return values
    names = None

    def cond(s, rng, wsum, *acc):
        return s < frame.spp

    def body(s, rng, wsum, *acc):
        h = trace(scene, frame, pixel, lookup, rng)
        vals, rng = _sample_values(loaded, prep, h, rng)
        acc = tuple(a + h.weight * vals[k] for a, k in zip(acc, names))
        return (s + 1, rng, wsum + h.weight, *acc)

    # the loop state: one accumulator per layer, typed as the layer
    probe = {
        "ambient": mi.Color3f,
        "diffuse": mi.Color3f,
        "specular": mi.Color3f,
        "position": mi.Vector3f,
        "normal": mi.Vector3f,
        "albedo": mi.Vector3f,
        "depth": mi.Float,
        "coverage": mi.Float,
    }
    if prep.use_ao and (prep.elements is None or prep.elements.variance is not None):
        probe["variance"] = mi.Color3f
    names = list(probe)
    n = frame.pixels
    state = (
        dr.zeros(mi.UInt32, n),
        rng,
        dr.zeros(mi.Float, n),
        *(dr.zeros(t, n) for t in probe.values()),
    )
    _, _, wsum, *acc = dr.while_loop(state, cond, body, label="samples")
    inv = dr.select(wsum != 0, dr.rcp(wsum), 0.0)
    out = {k: a * inv for k, a in zip(names, acc)}
    if "variance" in out:  # variance of a mean of spp samples: mean(var) / spp
        out["variance"] = out["variance"] * (1.0 / frame.spp)
    return out


def _to_numpy(values: dict, frame: Frame) -> tuple[dict, np.ndarray | None]:
    w, h = frame.resolution
    layers = {}
    for k, v in values.items():
        a = np.asarray(v.numpy(), np.float32)
        if a.ndim == 2 or a.size == 3 * w * h:
            layers[k] = a.reshape(3, h, w).transpose(1, 2, 0).copy()
        else:
            layers[k] = a.reshape(h, w)
    variance = layers.pop("variance", None)
    parts = [layers[k] for k in ("ambient", "diffuse", "specular")]
    layers = {"beauty": parts[0] + parts[1] + parts[2], **layers}
    return layers, variance


def _finish(loaded, prep, frame, values, t0, t_prep) -> RenderOutput:
    dr.eval(*values.values())
    dr.sync_thread()
    t_kernel = time.perf_counter()
    layers, variance = _to_numpy(values, frame)
    for k, v in layers.items():
        if not np.all(np.isfinite(v)):  # the kernels guard every term: this is a bug
            raise RuntimeError(f"non-finite values in layer {k!r} of {loaded.label}")
    t_end = time.perf_counter()
    return RenderOutput(
        layers,
        prep.cfg,
        header_attributes(loaded, prep.cfg, mi.variant()),
        {
            "prepare_s": t_prep - t0,
            "kernel_s": t_kernel - t_prep,
            "readback_s": t_end - t_kernel,
            "total_s": t_end - t0,
        },
        variance,
    )


def render(loaded: LoadedScene, cfg: RenderConfig = RenderConfig()) -> RenderOutput:
    """Render ``loaded`` with the local model; returns the EXR layers."""
    t0 = time.perf_counter()
    frame = make_frame(loaded, cfg.resolution, cfg.spp, cfg.seed)
    prep = _prepare(loaded, cfg, frame)
    t_prep = time.perf_counter()
    return _finish(loaded, prep, frame, _frame_values(loaded, prep, frame), t0, t_prep)


def render_many(loaded: LoadedScene, cfgs: Sequence[RenderConfig]) -> list[RenderOutput]:
    """Render several configurations of one scene; the outputs in order
    (:func:`render_iter`)."""
    out: list[RenderOutput | None] = [None] * len(cfgs)
    for i, o in render_iter(loaded, cfgs):
        out[i] = o
    return out  # type: ignore[return-value]


def render_iter(loaded: LoadedScene, cfgs: Sequence[RenderConfig]):
    """Yield ``(index, output)`` for every configuration, as each finishes.

    Configurations with the same camera (:meth:`RenderConfig.camera_key`)
    and one sample per pixel trace the primary rays once (an evaluated
    G-buffer) and shade N times; the values are bit-identical to
    :func:`render`'s (tests/test_render_sweep.py).
    """
    groups: dict[tuple, list[int]] = {}
    for i, c in enumerate(cfgs):
        groups.setdefault(c.camera_key(), []).append(i)
    for idx in groups.values():
        c0 = cfgs[idx[0]]
        frame = make_frame(loaded, c0.resolution, c0.spp, c0.seed)
        hit = None
        if c0.spp == 1 and len(idx) > 1:
            pixel = dr.arange(mi.UInt32, frame.pixels)
            hit = trace(loaded.mi_scene, frame, pixel, _lookup(loaded))
            dr.eval(hit.ray, hit.si, hit.pi, hit.valid, hit.shape_index)
        for i in idx:
            t0 = time.perf_counter()
            prep = _prepare(loaded, cfgs[i], frame)
            t_prep = time.perf_counter()
            values = _frame_values(loaded, prep, frame, hit)
            yield i, _finish(loaded, prep, frame, values, t0, t_prep)
