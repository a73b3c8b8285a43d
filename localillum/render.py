"""Render stage: G-buffer → materials → local model → image layers.

Shading modes (design.md §5):

- ``phong``: the model per fragment with Mitsuba's shading normal (exactly
  what Mitsuba's ``direct`` integrator evaluates with the ``phong`` /
  ``blinnphong`` BSDFs);
- ``gouraud``: the model at every mesh vertex (the mesh's normals, else the
  average of the adjacent face normals, ``--vertex-normals``), the colour
  interpolated with the hit's barycentrics;
- ``flat``: the model once per triangle at its centroid with the face normal
  (p1 − p0) × (p2 − p0).

Flat and Gouraud need triangle meshes: an analytic shape (Mitsuba
``sphere``, …) is bad input for them. Shadows (Mitsuba shadow rays, as
``direct``: ``spawn_ray_to`` the light) and cosine-weighted ambient occlusion
are evaluated where the model is: per fragment, per vertex or per face.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import BadInputError
from .gbuffer import make_sensor, pixel_average, trace_gbuffer
from .scene.loader import LoadedScene
from .shading import kernels as K
from .shading.model import PackedLights, ShadingPoints, pack_lights, shade
from .shading.normals import VERTEX_NORMAL_WEIGHTS, unit_face_normal, vertex_normals

__all__ = [
    "MODELS",
    "NORMALIZATIONS",
    "SHADING_MODES",
    "RenderConfig",
    "RenderOutput",
    "render",
    "header_attributes",
]

MODELS = ("scene", "blinn-phong", "phong")
NORMALIZATIONS = ("energy", "classic")
SHADING_MODES = ("phong", "gouraud", "flat")


@dataclass(frozen=True)
class RenderConfig:
    """One local-model configuration (the CLI's render flags)."""

    model: str = "scene"
    normalization: str = "energy"
    shading: str = "phong"
    shadows: bool = True
    ao_samples: int = 0
    spp: int = 1
    seed: int = 0
    vertex_normals: str = "uniform"

    def __post_init__(self):
        for name, value, allowed in (
            ("--model", self.model, MODELS),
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
    attributes: dict[str, str]
    timings: dict[str, float] = field(default_factory=dict)
    #: (H, W, 3) variance of the per-pixel estimate from the Monte Carlo
    #: ambient occlusion (phong shading), None when the render is deterministic
    variance: np.ndarray | None = None

    @property
    def beauty(self) -> np.ndarray:
        return self.layers["beauty"]


# ----------------------------------------------------------------- materials


@dataclass
class _MaterialTable:
    k_s: Any  # Color3f, one entry per shape
    alpha: Any
    is_phong: Any  # Bool per shape
    two_sided: Any
    kd_zero: Any  # Bool: conductors have no diffuse term
    static_phong: bool | None
    static_two_sided: bool | None
    specular: bool
    any_kd_zero: bool
    ka_textures: list  # (shape index, texture): plugin ambient_reflectance
    ks_textures: list  # (shape index, texture): spatially varying specular_reflectance


def _material_table(loaded: LoadedScene, model: str) -> _MaterialTable:
    mats = loaded.materials
    if model == "scene":
        phong = [m.lobe == "phong" for m in mats]
    else:
        phong = [model == "phong"] * len(mats)
    two = [m.two_sided for m in mats]
    ks = np.array([m.k_s for m in mats], np.float32).reshape(-1, 3)
    kd0 = [m.bsdf_type == "roughconductor" for m in mats]

    def static(values):
        return values[0] if len(set(values)) == 1 else None

    return _MaterialTable(
        k_s=mi.Color3f(ks[:, 0], ks[:, 1], ks[:, 2]),
        alpha=mi.Float(np.array([m.alpha for m in mats], np.float32)),
        is_phong=mi.Bool(np.array(phong)),
        two_sided=mi.Bool(np.array(two)),
        kd_zero=mi.Bool(np.array(kd0)),
        static_phong=static(phong),
        static_two_sided=static(two),
        specular=any(m.has_specular for m in mats),
        any_kd_zero=any(kd0),
        ka_textures=[(i, m.k_a_texture) for i, m in enumerate(mats) if m.k_a_texture is not None],
        ks_textures=[(i, m.k_s_texture) for i, m in enumerate(mats) if m.k_s_texture is not None],
    )


def _points_materials(table: _MaterialTable, shape_index, k_d, si, active):
    """Per-point material fields: k_d as given (per point), k_a and k_s from
    their textures where a plugin BSDF has them, the rest gathered from the
    per-shape table."""
    g = lambda t, v: dr.gather(t, v, shape_index)  # noqa: E731
    if table.any_kd_zero:
        k_d = dr.select(g(mi.Bool, table.kd_zero), 0, k_d)
    k_a = _textured(k_d, table.ka_textures, si, shape_index, active)
    k_s = _textured(g(mi.Color3f, table.k_s), table.ks_textures, si, shape_index, active)
    return dict(
        k_d=k_d,
        k_a=k_a,
        k_s=k_s,
        alpha=g(mi.Float, table.alpha),
        is_phong=table.static_phong
        if table.static_phong is not None
        else g(mi.Bool, table.is_phong),
        two_sided=(
            table.static_two_sided
            if table.static_two_sided is not None
            else g(mi.Bool, table.two_sided)
        ),
    )


def _textured(base, textures, si, shape_index, active):
    """``base`` with each (shape, texture) evaluated at ``si`` on that shape."""
    out = base
    for i, tex in textures:
        m = active & (shape_index == i)
        out = dr.select(m, tex.eval(si, m), out)
    return out


# ----------------------------------------------------------------- shadows, AO


def _visibility(scene, si, lights: PackedLights, active):
    """Shadow test per light: Mitsuba's ``spawn_ray_to`` the light position.

    ``vis(kind, i, l, d, need=True)``: ``i`` is a Python ``int`` or a ``UInt32``
    (inside :func:`shade`'s symbolic light loop). Rays are traced only for the
    lanes in ``need`` (``shade`` passes those where the light contributes) and
    flagged coherent (neighbouring pixels aim at the same light), which
    changes Embree's traversal order, not the result.
    """
    coherent = mi.Bool(True)

    def vis(kind: str, i, l, d, need=True):
        if kind == "directional":
            ray = si.spawn_ray(mi.Vector3f(l))
        else:
            group = getattr(lights, kind)
            p_light = dr.gather(mi.Point3f, group["position"], mi.UInt32(i))
            ray = si.spawn_ray_to(p_light)
        return ~scene.ray_test(ray, coherent, active & need)

    return vis


def ao_variance(k_a, L_a, A, samples: int):
    """Variance of the AO estimate of the ambient term, (k_a L_a)² p(1−p)/n.

    ``p`` is the add-one (Laplace) estimate of the unoccluded fraction,
    (n·A + 1)/(n + 2), so the variance is never exactly 0 for a finite n.
    """
    p = (A * samples + 1.0) / (samples + 2.0)
    c = k_a * L_a
    return c * c * (p * (1.0 - p) / samples)


def ambient_occlusion(scene, si, n, samples: int, seed: int, active):
    """Cosine-weighted unoccluded fraction A of the hemisphere around ``n``.

    ``samples`` rays per point (``PCG32`` seeded by ``seed`` and the lane), no
    maximum distance: A is the fraction of a uniform ``constant`` emitter's
    light that reaches the point (1 with no occluder).
    """
    if samples <= 0:
        return mi.Float(1.0)
    width = dr.width(n)
    rng = mi.PCG32(size=width, initstate=mi.UInt64(seed), initseq=dr.arange(mi.UInt64, width))
    frame = mi.Frame3f(n)
    hits = dr.zeros(mi.Float, width)
    for _ in range(samples):
        u = mi.Point2f(rng.next_float32(), rng.next_float32())
        d = frame.to_world(mi.warp.square_to_cosine_hemisphere(u))
        hits += dr.select(scene.ray_test(si.spawn_ray(d), active), 1.0, 0.0)
        dr.eval(hits, rng)
    return 1.0 - hits * (1.0 / samples)


# ----------------------------------------------------------------- per-vertex / per-face


def _mesh_check(loaded: LoadedScene, mode: str):
    for sh in loaded.shapes:
        if not sh.is_mesh():
            raise BadInputError(
                f"{loaded.label}: shape '{sh.id()}' is an analytic {sh.class_name()}; "
                f"{mode} shading needs triangle meshes (use --shading phong)"
            )


def _np3(x) -> np.ndarray:
    return np.asarray(x.numpy(), np.float32).reshape(3, -1).T


def _to3(a: np.ndarray, cls=None):
    a = np.ascontiguousarray(a, dtype=np.float32).reshape(-1, 3)
    return (cls or mi.Vector3f)(a[:, 0], a[:, 1], a[:, 2])


@dataclass
class _Elements:
    """Shading points at mesh vertices (gouraud) or face centroids (flat)."""

    p: Any
    n: Any
    uv: Any
    shape_index: Any
    offsets: np.ndarray  # first element of each shape
    faces: Any  # gouraud: global vertex indices per face (Array3u), else None
    face_offsets: np.ndarray


def _elements(loaded: LoadedScene, mode: str, weighting: str) -> _Elements:
    """Per-vertex / per-face shading points, cached on the loaded scene (they
    depend only on its meshes, not on the configuration)."""
    cache = loaded.__dict__.setdefault("_element_cache", {})
    key = (mode, weighting if mode == "gouraud" else None)
    if key not in cache:
        cache[key] = _build_elements(loaded, mode, weighting)
    return cache[key]


def _build_elements(loaded: LoadedScene, mode: str, weighting: str) -> _Elements:
    ps, ns, uvs, sidx, offs, faces_g, foffs = [], [], [], [], [], [], []
    count = fcount = 0
    for s, sh in enumerate(loaded.shapes):
        V, F = sh.vertex_count(), sh.face_count()
        fi = sh.face_indices(dr.arange(mi.UInt32, F))
        tex = sh.has_vertex_texcoords()
        if mode == "gouraud":
            iv = dr.arange(mi.UInt32, V)
            P = sh.vertex_position(iv)
            if sh.has_vertex_normals():
                N = K.safe_normalize(sh.vertex_normal(iv))
            else:
                N = vertex_normals(mi.Point3f(P), fi, weighting)
            UV = sh.vertex_texcoord(iv) if tex else mi.Point2f(0, 0)
            n_el = V
            faces_g.append(np.asarray(fi.numpy(), np.uint32).reshape(3, -1).T + count)
        else:
            p0, p1, p2 = (sh.vertex_position(fi[k]) for k in range(3))
            P = (p0 + p1 + p2) * (1.0 / 3.0)
            N = unit_face_normal(p0, p1, p2)
            if tex:
                t = [sh.vertex_texcoord(fi[k]) for k in range(3)]
                UV = (t[0] + t[1] + t[2]) * (1.0 / 3.0)
            else:
                UV = mi.Point2f(0, 0)
            n_el = F
        ps.append(np.broadcast_to(_np3(P), (n_el, 3)))
        ns.append(np.broadcast_to(_np3(N), (n_el, 3)))
        uvs.append(np.broadcast_to(np.asarray(UV.numpy(), np.float32).reshape(2, -1).T, (n_el, 2)))
        sidx.append(np.full(n_el, s, np.uint32))
        offs.append(count)
        foffs.append(fcount)
        count += n_el
        fcount += F
    uv = np.concatenate(uvs)
    fg = None
    if mode == "gouraud":
        f = np.concatenate(faces_g).astype(np.uint32)
        fg = mi.Vector3u(f[:, 0], f[:, 1], f[:, 2])
    return _Elements(
        p=_to3(np.concatenate(ps), mi.Point3f),
        n=_to3(np.concatenate(ns)),
        uv=mi.Point2f(uv[:, 0], uv[:, 1]),
        shape_index=mi.UInt32(np.concatenate(sidx)),
        offsets=np.array(offs, np.uint32),
        faces=fg,
        face_offsets=np.array(foffs, np.uint32),
    )


def _element_kd(loaded: LoadedScene, el: _Elements, si):
    """k_d at each element: the element's own BSDF, ``eval_diffuse_reflectance``."""
    k_d = dr.zeros(mi.Color3f, dr.width(el.p))
    for s, sh in enumerate(loaded.shapes):
        m = el.shape_index == s
        k_d = dr.select(m, sh.bsdf().eval_diffuse_reflectance(si, m), k_d)
    return k_d


def _surface_interaction(p, n, uv, v, time_):
    si = dr.zeros(mi.SurfaceInteraction3f, dr.width(p))
    si.p = mi.Point3f(p)
    si.n = mi.Normal3f(n)
    si.sh_frame = mi.Frame3f(mi.Normal3f(n))
    si.uv = mi.Point2f(uv)
    si.wi = si.sh_frame.to_local(v)
    si.t = dr.zeros(mi.Float, dr.width(p))
    si.time = mi.Float(time_)
    return si


# ----------------------------------------------------------------- the renderer


def header_attributes(loaded: LoadedScene, cfg: RenderConfig, variant: str) -> dict[str, str]:
    """EXR header attributes (design.md §6)."""
    from . import __version__

    return {
        "localillum.version": __version__,
        "localillum.model": cfg.model,
        "localillum.normalization": cfg.normalization,
        "localillum.shading": cfg.shading,
        "localillum.shadows": "true" if cfg.shadows else "false",
        "localillum.spp": str(cfg.spp),
        "localillum.scene": loaded.label,
        "localillum.ao_samples": str(cfg.ao_samples),
        "localillum.seed": str(cfg.seed),
        "localillum.area_samples": str(loaded.area_samples),
        "localillum.variant": variant,
        "mitsuba.version": mi.__version__,
    }


def render(
    loaded: LoadedScene, cfg: RenderConfig = RenderConfig(), *, gbuffer=None
) -> RenderOutput:
    """Render ``loaded`` with the local model; returns the EXR layers."""
    t0 = time.perf_counter()
    scene = loaded.mi_scene
    if cfg.shading != "phong":
        _mesh_check(loaded, cfg.shading)
    sensor = make_sensor(loaded.sensor, loaded.resolution, cfg.spp, cfg.seed, loaded.label)
    lights = pack_lights(loaded.lights)
    # the G-buffer stays symbolic (fused with shading) unless AO reads it per sample
    fused = not (lights.has_ambient and cfg.ao_samples > 0)
    gb = gbuffer or trace_gbuffer(
        scene, sensor, loaded.resolution, cfg.spp, cfg.seed, evaluate=not fused
    )
    t_trace = time.perf_counter()
    table = _material_table(loaded, cfg.model)
    si, valid = gb.si, gb.valid
    specular = table.specular
    use_ao = lights.has_ambient and cfg.ao_samples > 0
    variance = None  # of the Monte Carlo AO estimate (phong shading)
    if cfg.shading == "phong":
        k_d = si.bsdf().eval_diffuse_reflectance(si, valid)
        k_d = dr.select(valid, k_d, 0)
        mat = _points_materials(table, gb.shape_index, k_d, si, valid)
        pts = ShadingPoints(p=si.p, n=si.sh_frame.n, v=gb.v, valid=valid, **mat)
        n_used, _ = K.orient_normal(pts.n, pts.v, pts.two_sided)
        vis = _visibility(scene, si, lights, valid) if cfg.shadows else None
        A = (
            ambient_occlusion(scene, si, n_used, cfg.ao_samples, cfg.seed, valid)
            if use_ao
            else None
        )
        out = shade(
            pts,
            lights,
            normalization=cfg.normalization,
            specular=specular,
            visibility=vis,
            occlusion=A,
        )
        parts = list(out)
        albedo = mat["k_d"]
        if A is not None:
            variance = dr.select(
                valid, ao_variance(mat["k_a"], lights.ambient_radiance, A, cfg.ao_samples), 0
            )
    else:
        el = _elements(loaded, cfg.shading, cfg.vertex_normals)
        if gb.orthographic:
            fwd = sensor.world_transform() @ mi.ScalarVector3f(0, 0, 1)
            v = dr.zeros(mi.Vector3f, dr.width(el.p)) - mi.Vector3f(fwd)
        else:
            v = K.safe_normalize(mi.Point3f(gb.eye) - el.p)
        esi = _surface_interaction(el.p, el.n, el.uv, mi.Vector3f(v), sensor.shutter_open())
        k_d = _element_kd(loaded, el, esi)
        mat = _points_materials(table, el.shape_index, k_d, esi, True)
        pts = ShadingPoints(p=el.p, n=el.n, v=mi.Vector3f(v), **mat)
        n_el, _ = K.orient_normal(pts.n, pts.v, pts.two_sided)
        vis = _visibility(scene, esi, lights, True) if cfg.shadows else None
        A = ambient_occlusion(scene, esi, n_el, cfg.ao_samples, cfg.seed, True) if use_ao else None
        out = shade(
            pts,
            lights,
            normalization=cfg.normalization,
            specular=specular,
            visibility=vis,
            occlusion=A,
        )
        dr.eval(*out, mat["k_d"], n_el)
        offs = mi.UInt32(el.offsets)
        if cfg.shading == "flat":
            idx = dr.gather(mi.UInt32, offs, gb.shape_index) + gb.pi.prim_index

            def pick(x, T=None):
                return dr.gather(T or mi.Color3f, x, idx, valid)

            parts = [pick(x) for x in out]
            albedo = pick(mat["k_d"])
            n_used = pick(n_el, mi.Vector3f)
        else:
            foffs = mi.UInt32(el.face_offsets)
            fidx = dr.gather(mi.UInt32, foffs, gb.shape_index) + gb.pi.prim_index
            f = dr.gather(mi.Vector3u, el.faces, fidx, valid)
            b1, b2 = gb.pi.prim_uv.x, gb.pi.prim_uv.y
            b = (1.0 - b1 - b2, b1, b2)

            def interp(x, T=None):
                T = T or mi.Color3f
                return sum(b[k] * dr.gather(T, x, f[k], valid) for k in range(3))

            parts = [interp(x) for x in out]
            albedo = interp(mat["k_d"])
            n_used = K.safe_normalize(interp(n_el, mi.Vector3f))
    zero3 = lambda x: dr.select(valid, x, 0)  # noqa: E731
    parts = [zero3(x) for x in parts]
    beauty = parts[0] + parts[1] + parts[2]
    spp = cfg.spp
    arrays = {
        "beauty": beauty,
        "ambient": parts[0],
        "diffuse": parts[1],
        "specular": parts[2],
        "position": zero3(mi.Vector3f(si.p)),
        "normal": zero3(mi.Vector3f(n_used)),
        "albedo": zero3(mi.Vector3f(albedo)),
    }
    reduced = {k: pixel_average(v, spp) for k, v in arrays.items()}
    depth = pixel_average(gb.depth, spp)
    dr.eval(*reduced.values(), depth)
    dr.sync_thread()
    t_shade = time.perf_counter()
    w, h = loaded.resolution
    layers = {
        k: np.asarray(v.numpy(), np.float32).reshape(3, h, w).transpose(1, 2, 0).copy()
        for k, v in reduced.items()
    }
    layers["depth"] = np.asarray(depth.numpy(), np.float32).reshape(h, w)
    var_np = None
    if variance is not None:  # variance of a pixel mean of spp lanes: mean(var) / spp
        v = pixel_average(variance, spp) * (1.0 / spp)
        var_np = np.asarray(v.numpy(), np.float32).reshape(3, h, w).transpose(1, 2, 0).copy()
    for k, v in layers.items():
        if not np.all(np.isfinite(v)):  # the kernels guard every term: this is a bug
            raise RuntimeError(f"non-finite values in layer {k!r} of {loaded.label}")
    t_end = time.perf_counter()
    attrs = header_attributes(loaded, cfg, mi.variant())
    return RenderOutput(
        layers,
        cfg,
        attrs,
        {
            "trace_s": t_trace - t0,
            "shade_s": t_shade - t_trace,
            "readback_s": t_end - t_shade,
            "total_s": t_end - t0,
        },
        var_np,
    )
