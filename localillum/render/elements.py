"""Gouraud and flat shading: the local model at mesh vertices or face centroids.

``gouraud`` evaluates the model at every mesh vertex (the mesh's normals,
else the average of the adjacent face normals, ``--vertex-normals``) and
interpolates the colour with the hit's barycentrics; ``flat`` evaluates it
once per triangle at its centroid with the face normal (p1 − p0) × (p2 − p0).
Shadows and ambient occlusion are evaluated where the model is (per vertex or
per face). Both need triangle meshes: an analytic shape is bad input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import BadInputError
from ..shading import kernels as K
from ..shading.model import ShadingPoints, shade
from ..shading.normals import unit_face_normal, vertex_normals
from .materials import point_materials
from .occlusion import ambient_occlusion, lane_rng, visibility

__all__ = ["Elements", "ElementShade", "mesh_check", "elements", "shade_elements", "element_lookup"]


def mesh_check(loaded, mode: str):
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
class Elements:
    """Shading points at mesh vertices (gouraud) or face centroids (flat)."""

    p: Any
    n: Any
    uv: Any
    shape_index: Any
    offsets: np.ndarray  # first element of each shape
    faces: Any  # gouraud: global vertex indices per face (Array3u), else None
    face_offsets: np.ndarray


def elements(loaded, mode: str, weighting: str) -> Elements:
    """Per-vertex / per-face shading points, cached on the loaded scene (they
    depend only on its meshes, not on the configuration)."""
    cache = loaded.caches.setdefault("elements", {})
    key = (mode, weighting if mode == "gouraud" else None)
    if key not in cache:
        cache[key] = _build_elements(loaded, mode, weighting)
    return cache[key]


def _build_elements(loaded, mode: str, weighting: str) -> Elements:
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
    return Elements(
        p=_to3(np.concatenate(ps), mi.Point3f),
        n=_to3(np.concatenate(ns)),
        uv=mi.Point2f(uv[:, 0], uv[:, 1]),
        shape_index=mi.UInt32(np.concatenate(sidx)),
        offsets=np.array(offs, np.uint32),
        faces=fg,
        face_offsets=np.array(foffs, np.uint32),
    )


def _element_kd(loaded, el: Elements, si):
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


@dataclass
class ElementShade:
    """The model evaluated at every element (evaluated arrays, one per element)."""

    mode: str
    el: Elements
    parts: tuple  # (ambient, diffuse, specular) Color3f
    albedo: Any
    n: Any  # oriented normal
    variance: Any  # AO variance of the ambient part, or None


def shade_elements(loaded, prep, frame) -> ElementShade:
    """Shade the elements of ``prep.cfg.shading`` once (before the frame kernel)."""
    cfg = prep.cfg
    el = elements(loaded, cfg.shading, cfg.vertex_normals)
    n_el = dr.width(el.p)
    if frame.orthographic:
        v = dr.zeros(mi.Vector3f, n_el) - mi.Vector3f(frame.forward)
    else:
        v = K.safe_normalize(mi.Point3f(frame.eye) - el.p)
    esi = _surface_interaction(el.p, el.n, el.uv, mi.Vector3f(v), frame.sensor.shutter_open())
    k_d = _element_kd(loaded, el, esi)
    mat = point_materials(prep.table, el.shape_index, k_d, esi, True)
    pts = ShadingPoints(p=el.p, n=el.n, v=mi.Vector3f(v), **mat)
    n_or, _ = K.orient_normal(pts.n, pts.v, pts.two_sided)
    vis = visibility(loaded.mi_scene, esi, prep.lights, True) if cfg.shadows else None
    A = None
    if prep.use_ao:
        rng = lane_rng(cfg.seed, dr.arange(mi.UInt32, n_el))
        A, _ = ambient_occlusion(loaded.mi_scene, esi, n_or, cfg.ao_samples, rng, True)
    out = shade(
        pts,
        prep.lights,
        normalization=cfg.normalization,
        specular=prep.table.specular,
        visibility=vis,
        occlusion=A,
    )
    var = None
    if A is not None:
        from .occlusion import ao_variance

        var = ao_variance(mat["k_a"], prep.lights.ambient_radiance, A, cfg.ao_samples)
    parts = tuple(out)
    dr.eval(*parts, mat["k_d"], n_or, *([] if var is None else [var]))
    return ElementShade(cfg.shading, el, parts, mat["k_d"], n_or, var)


def element_lookup(es: ElementShade, hit):
    """``(parts, albedo, n, variance)`` of each lane's hit, from the elements:
    the hit face's value (flat) or the barycentric interpolation of its
    vertices' values (gouraud)."""
    el, valid = es.el, hit.valid
    if es.mode == "flat":
        offs = mi.UInt32(el.offsets)
        idx = dr.gather(mi.UInt32, offs, hit.shape_index) + hit.pi.prim_index

        def pick(x, T=None):
            return dr.gather(T or mi.Color3f, x, idx, valid)

        parts = [pick(x) for x in es.parts]
        var = None if es.variance is None else pick(es.variance)
        return parts, pick(es.albedo), pick(es.n, mi.Vector3f), var
    foffs = mi.UInt32(el.face_offsets)
    fidx = dr.gather(mi.UInt32, foffs, hit.shape_index) + hit.pi.prim_index
    f = dr.gather(mi.Vector3u, el.faces, fidx, valid)
    b1, b2 = hit.pi.prim_uv.x, hit.pi.prim_uv.y
    b = (1.0 - b1 - b2, b1, b2)

    def interp(x, T=None):
        T = T or mi.Color3f
        return sum(b[k] * dr.gather(T, x, f[k], valid) for k in range(3))

    parts = [interp(x) for x in es.parts]
    var = None if es.variance is None else interp(es.variance)
    return parts, interp(es.albedo), K.safe_normalize(interp(es.n, mi.Vector3f)), var
