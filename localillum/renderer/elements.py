r"""Gouraud and flat shading as OpenGL 2.1's fixed-function pipeline computes them.

The model is evaluated at *elements* — every mesh vertex (``gouraud``: the
mesh's normals, else the average of the adjacent face normals,
``--vertex-normals``) or every triangle's centroid with its face normal
(p1 − p0) × (p2 − p0) (``flat``) — once, before the frame kernel; each
fragment then looks its colour up. Which part of the computation belongs
where follows OpenGL 2.1 (§2.14.1 lighting, §3.5.1 polygon rasterization):

- **Lighting at the element, without a facing test.** An element is lit with
  its normal whatever the viewer sees (OpenGL computes a vertex's colour
  with no n·v test): its *front colour*. A two-sided material also gets a
  *back colour*, lit with −n (``GL_LIGHT_MODEL_TWO_SIDE``). A one-sided
  material has none: seen from behind it is black, as Mitsuba's one-sided
  BSDFs (in OpenGL: two-sided lighting with a zero ``GL_BACK`` material).
- **Facing at the fragment.** A fragment takes the front colour where its
  triangle faces the viewer — the geometric normal (Mitsuba's ``si.n``, from
  the winding) toward the camera, the same decision as the sign of the
  polygon's area in window coordinates (§2.14.1) — and the back colour
  otherwise.
- **Visibility at the fragment** (``visibility="fragment"``, the default).
  The element colours are kept per light, and a fragment sums
  :math:`\sum_i V_i(\mathbf p)\,\mathrm{interp}(\mathbf c_i)` with its own
  shadow ray per light — what multipass shadow mapping computes (one pass
  per light: that light's vertex colours, times the fragment's shadow-map
  test). Ambient occlusion likewise: the unoccluded ambient k_a·L_a
  interpolated, times the fragment's A (rays about the interpolated
  normal); OpenGL has no occlusion, so this keeps the one rule "lighting at
  the element, visibility at the fragment". Per-light ambient is never
  occluded. ``visibility="vertex"`` traces the shadow and AO rays from the
  elements instead and interpolates the shadowed colours: cheaper (no
  per-light colours, rays per element rather than per sample), but a
  shadow smaller than a triangle vanishes.

Interpolation: ``gouraud`` weights the three vertex colours with the hit's
barycentrics, which is OpenGL's perspective-correct interpolation (§3.5.1,
eq. 3.9) at the sample position; ``flat`` takes the face's colour. OpenGL's
``GL_FLAT`` takes the colour of the triangle's *provoking vertex* (the last
one, §2.14.7), lit at that vertex's position: it equals ``flat`` where the
model does not vary over the triangle (directional lights, no specular) and
differs by that variation otherwise (tests/test_renderer_opengl.py draws each
triangle as three with the centroid as the provoking vertex to compare).

Memory: with ``visibility="fragment"`` and shadows on, every light keeps a
diffuse and a specular colour per element and side, 24 bytes × sides ×
lights × elements (12 without specular; an area emitter counts as its K
samples; sides = 2 when any material is two-sided), in place of the summed
colours. Measured: a 250 000-vertex diffuse mesh under 64 area-light
samples stores 192 MB (peak RSS 459 MB against 235 MB in Phong mode); its
fragment loop costs about what Phong mode's does (the shadow rays dominate),
the per-light colours about what the unshadowed vertex lighting does.

Both modes need triangle meshes: an analytic shape is bad input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import BadInputError
from ..scene.loader import is_instance
from ..scene.names import object_name, plugin_name
from ..settings import CHOICES
from ..shading import kernels as K
from ..shading.model import (
    UNROLL_MAX,
    PackedLights,
    ShadingPoints,
    light_sample,
    light_terms,
    sh_diffuse,
    shade,
)
from ..shading.normals import unit_face_normal, vertex_normals
from .mirror import prefiltered_allowed
from .occlusion import ambient_occlusion, ao_variance, lane_rng, visibility
from .point_materials import MaterialTable, point_materials

__all__ = [
    "VISIBILITY_SAMPLING",
    "Elements",
    "ElementShade",
    "mesh_check",
    "non_mesh",
    "elements",
    "shade_elements",
    "element_lookup",
]

#: where gouraud / flat sample shadow and ambient-occlusion visibility
VISIBILITY_SAMPLING = CHOICES["visibility"]


def non_mesh(loaded) -> str | None:
    """Why flat / Gouraud shading cannot run on ``loaded`` (the first shape
    that is not a world-space triangle mesh), or None."""
    for sh in loaded.shapes:
        if is_instance(sh):
            return (
                f"{object_name('shape', sh)} is an 'instance' of a 'shapegroup' (its "
                "meshes' vertices are in the group's space)"
            )
        if not sh.is_mesh():
            kind = plugin_name(sh) or sh.class_name().lower()
            return f"{object_name('shape', sh)} is an analytic '{kind}'"
    return None


def mesh_check(loaded, mode: str):
    why = non_mesh(loaded)
    if why is not None:
        raise BadInputError(
            f"{loaded.label}: {why}; {mode} shading needs triangle meshes (use --shading phong)"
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


def _element_kd(loaded, shape_index, si):
    """k_d at each element: the element's own BSDF, ``eval_diffuse_reflectance``."""
    k_d = dr.zeros(mi.Color3f, dr.width(shape_index))
    for s, sh in enumerate(loaded.shapes):
        m = shape_index == s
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
    """The model at every element and side, and what the fragments need.

    Element arrays have width W = sides × elements: the front colours
    (indices ``j``), then, when a material is two-sided, the back colours
    (``elements + j``; 0 for one-sided materials). ``per_light[kind]`` holds
    ``(diffuse, specular)`` of every light of a group, element-major: light
    ``i``'s colour of side-element ``e`` is at ``e·count + i`` (a fragment's
    light loop reads consecutive entries).
    """

    mode: str
    el: Elements
    sides: int  # 1 (every material one-sided) or 2 (front, back)
    n: Any  # Vector3f W: the normal each side is lit with (−n on back sides)
    albedo: Any  # Color3f W: k_d
    ambient: Any  # Color3f W: ambient (vertex AO included; per-light only with fragment AO)
    unoccluded: Any  # Color3f W: k_a·L_a before occlusion (fragment AO), else None
    diffuse: Any  # Color3f W: summed over the lights (None with fragment shadows)
    specular: Any
    per_light: dict | None  # kind -> (diffuse, specular), width count·W (fragment shadows)
    variance: Any  # Color3f W: AO variance of the ambient (vertex AO), else None
    #: Color3f W: k_d·E_sh(n)/π, the SH9 environment's diffuse term before
    #: occlusion, kept apart where the fragment decides (fragment shadows: it
    #: is in no light's colour; fragment AO: it waits for A); else None
    sh_diffuse: Any
    scene: Any
    lights: PackedLights
    table: MaterialTable
    ao_samples: int  # > 0: AO rays at the fragment
    has_specular: bool

    @property
    def width(self) -> int:
        return dr.width(self.albedo)


def _sided(el: Elements, sides: int, two_sided):
    """Element fields repeated per side: ``(p, n, uv, shape_index, lit)`` of
    width sides × elements; ``n`` flipped on the back side of two-sided
    materials, ``lit`` False on the back side of one-sided ones."""
    n_el = dr.width(el.p)
    if sides == 1:
        return el.p, el.n, el.uv, el.shape_index, True
    e = dr.arange(mi.UInt32, sides * n_el)
    n_front = dr.opaque(mi.UInt32, n_el)
    back = e >= n_front
    j = dr.select(back, e - n_front, e)
    shape_index = dr.gather(mi.UInt32, el.shape_index, j)
    if isinstance(two_sided, bool):
        two = mi.Bool(two_sided)
    else:
        two = dr.gather(mi.Bool, two_sided, shape_index)
    n = dr.gather(mi.Vector3f, el.n, j)
    return (
        dr.gather(mi.Point3f, el.p, j),
        dr.select(back & two, -n, n),
        dr.gather(mi.Point2f, el.uv, j),
        shape_index,
        ~back | two,
    )


def shade_elements(loaded, prep, frame) -> ElementShade:
    """Light the elements of ``prep.cfg.shading`` once (before the frame kernel)."""
    cfg, table, lights = prep.cfg, prep.table, prep.lights
    scene = loaded.mi_scene
    el = elements(loaded, cfg.shading, cfg.vertex_normals)
    sides = 1 if table.static_two_sided is False else 2
    p, n, uv, shape_index, lit = _sided(el, sides, table.two_sided)
    width = dr.width(p)
    if frame.orthographic:
        v = dr.zeros(mi.Vector3f, width) - mi.Vector3f(frame.forward)
    else:
        v = K.safe_normalize(mi.Point3f(frame.eye) - p)
    esi = _surface_interaction(p, n, uv, mi.Vector3f(v), frame.sensor.shutter_open())
    k_d = _element_kd(loaded, shape_index, esi)
    # per vertex: one isotropic lobe (exponent √(α_u·α_v)), no shading frame here
    mat = point_materials(table, shape_index, k_d, esi, True, anisotropic=False)
    if prep.coat is not None:  # lobes standing for the mirror term's reflection (.mirror)
        mat["env_specular"] = prefiltered_allowed(prep.coat, shape_index)
    pts = ShadingPoints(p=p, n=n, v=mi.Vector3f(v), valid=lit, **mat)
    at_fragment = cfg.visibility == "fragment"
    fragment_shadows = cfg.shadows and at_fragment
    fragment_ao = prep.use_ao and at_fragment
    vis = visibility(scene, esi, lights, True) if cfg.shadows and not at_fragment else None
    A = variance = unoccluded = None
    if prep.use_ao and not at_fragment:
        rng = lane_rng(cfg.seed, dr.arange(mi.UInt32, width))
        A, _ = ambient_occlusion(scene, esi, n, prep.ao_samples, rng, lit)
        var = ao_variance(mat["k_a"], lights.ambient_radiance, A, prep.ao_samples)
        variance = dr.select(lit, var, 0)
    if fragment_ao:  # the ambient here is the per-light part; k_a·L_a waits for A
        A = 0.0
        unoccluded = K.ambient_term(mat["k_a"], lights.ambient_radiance, 1.0, lit)
    out = shade(
        pts,
        lights,
        normalization=cfg.normalization,
        specular=table.specular,
        visibility=vis,
        occlusion=A,
        orient=False,
    )
    sh_term = None
    if lights.has_sh and (fragment_shadows or fragment_ao):
        # shade() put it in out.diffuse (A = 1), which fragment shadows do not use,
        # or multiplied it by A = 0 (fragment AO): the fragment adds it instead
        term = sh_diffuse(mat["k_d"], lights.sh, K.safe_normalize(n))
        sh_term = dr.select(lit, K.finite_or_zero(term), 0)
    keep = [out.ambient, mat["k_d"], n]
    keep += [x for x in (unoccluded, variance, sh_term) if x is not None]
    diffuse = specular = per_light = None
    if fragment_shadows:
        per_light = {
            kind: _per_light_colours(pts, lights, kind, count, cfg.normalization, table.specular)
            for kind, count in lights.groups()
        }
        keep += [x for pair in per_light.values() for x in pair if x is not None]
    else:
        diffuse, specular = out.diffuse, out.specular
        keep += [diffuse, specular]
    dr.eval(*keep)
    return ElementShade(
        mode=cfg.shading,
        el=el,
        sides=sides,
        n=n,
        albedo=mat["k_d"],
        ambient=out.ambient,
        unoccluded=unoccluded,
        diffuse=diffuse,
        specular=specular,
        per_light=per_light,
        variance=variance,
        sh_diffuse=sh_term,
        scene=scene,
        lights=lights,
        table=table,
        ao_samples=prep.ao_samples if fragment_ao else 0,
        has_specular=table.specular,
    )


def _per_light_colours(pts: ShadingPoints, lights, kind, count, normalization, specular):
    """``(L_d, L_s)`` of every light of a group at every side-element, without
    visibility, element-major (light ``i`` of element ``e`` at ``e·count + i``).

    The terms are :func:`~localillum.shading.model.light_terms` of
    :func:`~localillum.shading.model.light_sample`, as
    :func:`~localillum.shading.model.shade` adds them (``orient=False``), so
    their sum over the lights is the unshadowed colour. One lane per element
    loops over the lights (unrolled up to :data:`UNROLL_MAX`, else a symbolic
    loop) and scatters each light's colour: the element's data stay in
    registers, as in ``shade``'s light loop.
    """
    width = dr.width(pts.p)
    n_lights = dr.opaque(mi.UInt32, count)  # not a literal: one kernel for every count
    row = dr.arange(mi.UInt32, width) * n_lights
    n = K.safe_normalize(pts.n)
    L_d = dr.zeros(mi.Color3f, width * count)
    L_s = dr.zeros(mi.Color3f, width * count) if specular else None

    def one(i):
        l, _, E, _ = light_sample(lights, kind, i, pts.p)
        d_i, s_i = light_terms(
            pts, n, l, E, normalization=normalization, specular=specular, active=pts.valid
        )
        dr.scatter(L_d, d_i, row + i)
        if specular:
            dr.scatter(L_s, s_i, row + i)

    if count <= UNROLL_MAX:
        for i in range(count):
            one(mi.UInt32(i))
    else:

        def body(i):
            one(i)
            return (i + 1,)

        dr.while_loop(
            (dr.zeros(mi.UInt32, width),),
            lambda i: i < n_lights,
            body,
            labels=("i",),
            label=f"element_colours_{kind}",
        )
    return L_d, L_s


def element_lookup(es: ElementShade, hit, rng):
    """``(parts, albedo, n, variance, rng)`` of each lane's hit from the elements.

    The hit's triangle gives the elements (its face, or its three vertices
    weighted with the barycentrics), its facing gives the side (front where
    ``si.n · v > 0``; back: the back colour of a two-sided material, 0 for a
    one-sided one), and with ``visibility="fragment"`` the fragment's own
    shadow rays weight each light's interpolated colour and its own AO rays
    the unoccluded ambient. ``rng`` is advanced by the AO samples.
    """
    el, valid, si = es.el, hit.valid, hit.si
    front = dr.dot(si.n, hit.v) > 0
    two = es.table.static_two_sided
    if two is None:
        two = dr.gather(mi.Bool, es.table.two_sided, hit.shape_index)
    lit = valid & (front | two)
    if es.mode == "flat":
        offs = mi.UInt32(el.offsets)
        corners = [(dr.gather(mi.UInt32, offs, hit.shape_index) + hit.pi.prim_index, None)]
    else:
        foffs = mi.UInt32(el.face_offsets)
        fidx = dr.gather(mi.UInt32, foffs, hit.shape_index) + hit.pi.prim_index
        f = dr.gather(mi.Vector3u, el.faces, fidx, valid)
        b1, b2 = hit.pi.prim_uv.x, hit.pi.prim_uv.y
        corners = list(zip((f[0], f[1], f[2]), (1.0 - b1 - b2, b1, b2)))
    if es.sides == 2:  # the back half of the element arrays
        n_el = dr.opaque(mi.UInt32, dr.width(el.p))  # opaque: one kernel for any mesh size
        back = dr.select(~front & two, n_el, 0)
        corners = [(idx + back, w) for idx, w in corners]

    def interp(x, T=mi.Color3f, active=lit, corners=corners):
        out = None
        for idx, w in corners:
            c = dr.gather(T, x, idx, active)
            c = c if w is None else w * c
            out = c if out is None else out + c
        return out

    def z(x):
        return dr.select(lit, x, 0)

    n_used = K.safe_normalize(interp(es.n, mi.Vector3f, active=valid))
    ambient = interp(es.ambient)
    variance = None if es.variance is None else z(interp(es.variance))
    c_sh = None if es.sh_diffuse is None else interp(es.sh_diffuse)
    if es.unoccluded is not None:
        c = interp(es.unoccluded)
        A, rng = ambient_occlusion(es.scene, si, n_used, es.ao_samples, rng, lit)
        ambient = ambient + c * A
        if c_sh is not None:  # the AO-weighted terms: k_a L_a (ambient) + k_d E_sh / π
            c, c_sh = c + c_sh, c_sh * A
        variance = z(ao_variance(c, 1.0, A, es.ao_samples))
    if es.per_light is None:
        diffuse, specular = interp(es.diffuse), interp(es.specular)
    else:
        diffuse, specular = _shadowed_lights(es, si, lit, interp, corners)
    if c_sh is not None:
        diffuse = diffuse + c_sh
    parts = [z(ambient), z(diffuse), z(specular)]
    return parts, interp(es.albedo, active=valid), n_used, variance, rng


def _shadowed_lights(es: ElementShade, si, lit, interp, corners):
    """Σ_i V_i(fragment) · interp(c_i): every light's interpolated element
    colour, counted where the fragment's shadow ray to the light is free
    (unrolled for small groups, a symbolic loop over the light index for
    large ones, as :func:`~localillum.shading.model.shade`). ``corners``:
    the fragment's ``(side-element index, weight)`` pairs."""
    lights, specular = es.lights, es.has_specular
    vis = visibility(es.scene, si, lights, lit)
    zero = dr.zeros(mi.Color3f, dr.width(lit))
    L_d, L_s = zero, zero

    def add(kind, i, rows, L_d, L_s, ok=None):
        D, S = es.per_light[kind]
        at = [(row + i, w) for row, w in rows]
        c_d = interp(D, corners=at)
        c_s = interp(S, corners=at) if specular else None
        need = lit if ok is None else lit & ok
        need = need & (dr.any(c_d > 0) | (dr.any(c_s > 0) if specular else False))
        l, d, _, _ = light_sample(lights, kind, i, si.p)
        seen = need & vis(kind, i, l, d, need)
        L_d = L_d + dr.select(seen, c_d, 0)
        if specular:
            L_s = L_s + dr.select(seen, c_s, 0)
        return L_d, L_s

    for kind, count in lights.groups():
        n_lights = dr.opaque(mi.UInt32, count)
        rows = [(e * n_lights, w) for e, w in corners]  # element-major: e·count + i
        if count <= UNROLL_MAX:
            for i in range(count):
                L_d, L_s = add(kind, mi.UInt32(i), rows, L_d, L_s)
            continue

        def cond(i, L_d, L_s, n_lights=n_lights):
            return i < n_lights

        def body(i, L_d, L_s, kind=kind, rows=rows, n_lights=n_lights):
            L_d, L_s = add(kind, i, rows, L_d, L_s, i < n_lights)
            return i + 1, L_d, L_s

        _, L_d, L_s = dr.while_loop(
            (dr.zeros(mi.UInt32, dr.width(lit)), L_d, L_s),
            cond,
            body,
            labels=("i", "L_d", "L_s"),
            label=f"element_lights_{kind}",
        )
    return L_d, L_s
