r"""Per-shape material tables of a configuration: k_d's scale and offset, k_s,
α, lobe and sidedness as Dr.Jit arrays gathered by shape index; k_a / k_s
textures evaluated per point.

The materials come from :func:`localillum.scene.materials.scene_materials`
under the configuration's ``materials`` mode (``auto`` / ``mapped`` /
``fitted``); k_d per point is :math:`s \odot t + o` with ``t`` Mitsuba's
``eval_diffuse_reflectance`` (:func:`point_materials`)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import BadInputError
from ..scene.materials import scene_materials
from ..scene.plugins import PLUGIN_BSDFS

__all__ = [
    "MaterialTable",
    "material_table",
    "point_materials",
    "interpolate_table",
    "PLUGIN_BSDFS",
]

#: BSDFs whose exponent ``RenderConfig.exponent`` overrides


@dataclass
class MaterialTable:
    k_s: Any  # Color3f, one entry per shape
    exponent: Any
    is_phong: Any  # Bool per shape
    two_sided: Any
    kd_scale: Any  # Color3f: factor of eval_diffuse_reflectance (0: conductors)
    kd_offset: Any  # Color3f: constant part of k_d (fitted, no diffuse texture)
    static_phong: bool | None
    static_two_sided: bool | None
    specular: bool
    kd_identity: bool  # every shape has k_d = eval_diffuse_reflectance (no gather)
    ka_textures: list  # (shape index, texture): plugin ambient_reflectance
    ks_textures: list  # (shape index, texture): spatially varying specular_reflectance
    materials: list = None  # the ShapeMaterials the table was built from
    point_fits: list = None  # (shape index, PointFit): fits interpolated per point
    #: Float per shape: anisotropic Blinn-Phong exponents (both = exponent
    #: where isotropic); None where no shape is anisotropic (no such code)
    exponent_u: Any = None
    exponent_v: Any = None


def material_table(
    loaded,
    model: str,
    exponent: float | None = None,
    materials: str = "auto",
    *,
    lobes_lit: bool = True,
) -> MaterialTable:
    """The table of ``loaded``'s materials under ``model`` (``scene``: each
    material's own lobe; ``phong`` / ``blinn-phong``: that lobe everywhere,
    a fitted material taking that lobe's fit) and ``materials`` (``auto`` /
    ``mapped`` / ``fitted``), with ``exponent`` replacing α of every
    ``phong`` / ``blinnphong`` BSDF; ``lobes_lit`` as
    :func:`~localillum.scene.materials.scene_materials`."""
    mats = scene_materials(loaded, materials, lobes_lit=lobes_lit)
    if model != "scene":
        mats = [m.with_lobe(model) for m in mats]
    phong = [m.lobe == "phong" for m in mats]
    two = [m.two_sided for m in mats]
    ks = np.array([m.k_s for m in mats], np.float32).reshape(-1, 3)
    kd_s = np.array([m.kd_scale for m in mats], np.float32).reshape(-1, 3)
    kd_o = np.array([m.kd_offset for m in mats], np.float32).reshape(-1, 3)
    exponents = [m.exponent for m in mats]
    if exponent is not None:
        if not any(m.bsdf_type in PLUGIN_BSDFS for m in mats):
            raise BadInputError(
                f"{loaded.label}: exponent = {exponent:g} overrides phong/blinnphong BSDFs, "
                "but the scene has none"
            )
        exponents = [
            float(exponent) if m.bsdf_type in PLUGIN_BSDFS else a for m, a in zip(mats, exponents)
        ]

    point_fits = [(i, m.point_fit) for i, m in enumerate(mats) if m.point_fit is not None]
    uv = [m.exponent_uv for m in mats]  # None on Phong lobes (ShapeMaterial.with_lobe)
    aniso = None
    if any(x is not None for x in uv):
        e_u = [a if x is None else x[0] for a, x in zip(exponents, uv)]
        e_v = [a if x is None else x[1] for a, x in zip(exponents, uv)]
        aniso = tuple(mi.Float(np.array(e, np.float32)) for e in (e_u, e_v))

    def static(values):
        return values[0] if len(set(values)) == 1 else None

    return MaterialTable(
        k_s=mi.Color3f(ks[:, 0], ks[:, 1], ks[:, 2]),
        exponent=mi.Float(np.array(exponents, np.float32)),
        is_phong=mi.Bool(np.array(phong)),
        two_sided=mi.Bool(np.array(two)),
        kd_scale=mi.Color3f(kd_s[:, 0], kd_s[:, 1], kd_s[:, 2]),
        kd_offset=mi.Color3f(kd_o[:, 0], kd_o[:, 1], kd_o[:, 2]),
        static_phong=None if point_fits else static(phong),
        static_two_sided=static(two),
        specular=any(m.has_specular for m in mats),
        kd_identity=bool(np.all(kd_s == 1) and np.all(kd_o == 0)),
        ka_textures=[(i, m.k_a_texture) for i, m in enumerate(mats) if m.k_a_texture is not None],
        ks_textures=[(i, m.k_s_texture) for i, m in enumerate(mats) if m.k_s_texture is not None],
        materials=mats,
        point_fits=point_fits,
        exponent_u=None if aniso is None else aniso[0],
        exponent_v=None if aniso is None else aniso[1],
    )


def point_materials(
    table: MaterialTable, shape_index, k_d, si, active, *, anisotropic: bool = True
) -> dict:
    """Per-point material fields: k_d = scale·``k_d`` + offset (``k_d`` the
    BSDF's ``eval_diffuse_reflectance`` per point, scale and offset per
    shape), k_a and k_s from their textures where a plugin BSDF has them, the
    rest gathered from the per-shape table; where the table has anisotropic
    lobes (and ``anisotropic``), the tangent of α_u and both exponents
    (:class:`~localillum.shading.model.ShadingPoints`)."""
    g = lambda t, v: dr.gather(t, v, shape_index)  # noqa: E731
    basis = k_d
    if not table.kd_identity:
        scale = g(mi.Color3f, table.kd_scale)  # 0 × a non-finite default reflectance is 0
        k_d = dr.select(scale > 0, scale * k_d, 0) + g(mi.Color3f, table.kd_offset)
    k_s = g(mi.Color3f, table.k_s)
    exponent = g(mi.Float, table.exponent)
    is_phong = table.static_phong if table.static_phong is not None else g(mi.Bool, table.is_phong)
    aniso = anisotropic and table.exponent_u is not None
    if aniso:
        e_u, e_v = g(mi.Float, table.exponent_u), g(mi.Float, table.exponent_v)
    for i, pf in table.point_fits or ():
        m = active & (shape_index == i)
        p = _point_fit(pf, basis, si, m)
        k_d = dr.select(m, p["k_d"], k_d)
        k_s = dr.select(m, p["k_s"], k_s)
        exponent = dr.select(m, p["exponent"], exponent)
        is_phong = dr.select(m, p["is_phong"], is_phong)
        if aniso:  # a fitted lobe is isotropic
            e_u, e_v = (dr.select(m, p["exponent"], e) for e in (e_u, e_v))
    k_a = _textured(k_d, table.ka_textures, si, shape_index, active)
    k_s = _textured(k_s, table.ks_textures, si, shape_index, active)
    extra = {}
    if aniso:  # α_u along the shading frame's first tangent, as Mitsuba's alpha_u
        extra = dict(tangent=mi.Vector3f(si.sh_frame.s), exponent_u=e_u, exponent_v=e_v)
    return dict(
        **extra,
        k_d=k_d,
        k_a=k_a,
        k_s=k_s,
        exponent=exponent,
        is_phong=is_phong,
        two_sided=(
            table.static_two_sided
            if table.static_two_sided is not None
            else g(mi.Bool, table.two_sided)
        ),
    )


def interpolate_table(nodes, table: np.ndarray, xs: list) -> list:
    """Multilinear interpolation of ``table`` (one row per node of the grid
    ``nodes``, C order: the last axis fastest; one column per quantity) at
    the points ``xs`` (one ``mi.Float`` per axis), clamped to each axis's
    range; an axis of one node is constant. Returns one ``mi.Float`` per column."""
    shape = [len(n) for n in nodes]
    strides = [int(np.prod(shape[a + 1 :])) for a in range(len(shape))]
    lower, frac = [], []
    for a, n in enumerate(nodes):
        n = np.asarray(n, np.float32)
        if len(n) == 1:
            lower.append(mi.UInt32(0))
            frac.append(None)
            continue
        x = dr.clip(mi.Float(xs[a]), float(n[0]), float(n[-1]))
        i = mi.UInt32(0)
        for z in n[1:-1]:
            i += dr.select(x >= float(z), mi.UInt32(1), mi.UInt32(0))
        z0 = dr.gather(mi.Float, mi.Float(n), i)
        z1 = dr.gather(mi.Float, mi.Float(n), i + 1)
        lower.append(i)
        frac.append((x - z0) / (z1 - z0))
    cols = [mi.Float(np.ascontiguousarray(table[:, c], np.float32)) for c in range(table.shape[1])]
    out = [mi.Float(0.0) for _ in cols]
    for corner in itertools.product((0, 1), repeat=len(nodes)):
        if any(c and f is None for c, f in zip(corner, frac)):
            continue
        idx = mi.UInt32(0)
        w = mi.Float(1.0)
        for c, i, f, s in zip(corner, lower, frac, strides):
            idx += (i + c) * s
            if f is not None:
                w *= f if c else 1.0 - f
        for k, col in enumerate(cols):
            out[k] += w * dr.gather(mi.Float, col, idx)
    return out


def _point_fit(pf, basis, si, active) -> dict:
    """k_d, k_s, exponent and lobe of a :class:`~localillum.scene.point_fit.PointFit`
    at each point: its axis textures evaluated at ``si``, the table interpolated,
    the lobe with the smaller interpolated residual (or the forced one)."""
    xs = [a.texture.eval_1(si, active) for a in pf.axes]
    nodes = [a.nodes for a in pf.axes]
    per_lobe = {}
    for lobe in pf.lobes:
        v = interpolate_table(nodes, pf.table(lobe), xs)
        kd = mi.Color3f(v[0], v[1], v[2])
        per_lobe[lobe] = dict(
            k_d=kd * basis if pf.diffuse_basis == "texture" else kd,
            k_s=mi.Color3f(v[3], v[4], v[5]),
            exponent=dr.maximum(dr.exp(v[6]) - 1.0, 0.0),
            residual=v[7],
        )
    if len(per_lobe) == 1:
        ((lobe, p),) = per_lobe.items()
        return dict(p, is_phong=mi.Bool(lobe == "phong"))
    bp, ph = per_lobe["blinn-phong"], per_lobe["phong"]
    phong = ph["residual"] < bp["residual"]
    out = {k: dr.select(phong, ph[k], bp[k]) for k in ("k_d", "k_s", "exponent")}
    return dict(out, is_phong=phong)


def _textured(base, textures, si, shape_index, active):
    """``base`` with each (shape, texture) evaluated at ``si`` on that shape."""
    out = base
    for i, tex in textures:
        m = active & (shape_index == i)
        out = dr.select(m, tex.eval(si, m), out)
    return out
