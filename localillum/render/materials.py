"""Per-shape material tables of a configuration: k_s, α, lobe and sidedness as
Dr.Jit arrays gathered by shape index; k_a / k_s textures evaluated per point."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import BadInputError

__all__ = ["MaterialTable", "material_table", "point_materials", "PLUGIN_BSDFS"]

#: BSDFs whose exponent ``RenderConfig.exponent`` overrides
PLUGIN_BSDFS = ("phong", "blinnphong")


@dataclass
class MaterialTable:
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


def material_table(loaded, model: str, exponent: float | None = None) -> MaterialTable:
    """The table of ``loaded``'s materials under ``model`` (``scene``: each
    material's own lobe; ``phong`` / ``blinn-phong``: that lobe everywhere)
    with ``exponent`` replacing α of every ``phong`` / ``blinnphong`` BSDF."""
    mats = loaded.materials
    if model == "scene":
        phong = [m.lobe == "phong" for m in mats]
    else:
        phong = [model == "phong"] * len(mats)
    two = [m.two_sided for m in mats]
    ks = np.array([m.k_s for m in mats], np.float32).reshape(-1, 3)
    kd0 = [m.bsdf_type == "roughconductor" for m in mats]
    alpha = [m.alpha for m in mats]
    if exponent is not None:
        if not any(m.bsdf_type in PLUGIN_BSDFS for m in mats):
            raise BadInputError(
                f"{loaded.label}: exponent = {exponent:g} overrides phong/blinnphong BSDFs, "
                "but the scene has none"
            )
        alpha = [float(exponent) if m.bsdf_type in PLUGIN_BSDFS else a for m, a in zip(mats, alpha)]

    def static(values):
        return values[0] if len(set(values)) == 1 else None

    return MaterialTable(
        k_s=mi.Color3f(ks[:, 0], ks[:, 1], ks[:, 2]),
        alpha=mi.Float(np.array(alpha, np.float32)),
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


def point_materials(table: MaterialTable, shape_index, k_d, si, active) -> dict:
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
