"""The local model over many shading points and lights (design.md §5).

:class:`ShadingPoints` holds what the G-buffer gives per point (position,
normal, view direction, material); :class:`PackedLights` holds the lights as
Dr.Jit arrays grouped by type; :func:`shade` sums every light's diffuse and
specular terms and the ambient term, each as a separate :class:`Shade` part.

The light loop is unrolled (one fused kernel); parameters are gathered from
the packed arrays rather than baked in as literals, so the compiled kernel is
reused for any scene with the same light counts and configuration.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import drjit as dr
import numpy as np

from ..scene.lights import AmbientLight, AreaSampleLight, DirectionalLight, PointLight, SpotLight
from . import kernels as K

__all__ = ["ShadingPoints", "PackedLights", "pack_lights", "light_sample", "shade"]


@dataclass
class ShadingPoints:
    """Per-point inputs of the local model (Dr.Jit arrays of one width).

    ``p`` position [m], ``n`` shading normal (unit, before orientation),
    ``v`` unit direction to the viewer, reflectances ``k_a, k_d, k_s``
    (``Color3f``), exponent ``alpha``, ``is_phong`` (Python bool or ``Bool``:
    Phong lobe, else Blinn-Phong), ``two_sided`` (bool or ``Bool``) and
    ``valid`` (``Bool``: the primary ray hit a surface).
    """

    p: Any
    n: Any
    v: Any
    k_a: Any
    k_d: Any
    k_s: Any
    alpha: Any
    is_phong: Any = False
    two_sided: Any = False
    valid: Any = True


@dataclass
class PackedLights:
    """Lights as Dr.Jit arrays, one group per type (width = count of that type)."""

    n_point: int
    n_spot: int
    n_directional: int
    n_area: int
    point: dict[str, Any]
    spot: dict[str, Any]
    directional: dict[str, Any]
    area: dict[str, Any]
    ambient_radiance: Any  # Color3f width 1: total L_a
    has_ambient: bool
    has_light_ambient: bool
    spot_kinds: tuple[str, ...]  # falloffs present ("linear", "cosine")

    @property
    def count(self) -> int:
        return self.n_point + self.n_spot + self.n_directional + self.n_area

    def groups(self) -> tuple[tuple[str, int], ...]:
        """``(kind, count)`` of every light group present."""
        counts = (
            ("point", self.n_point),
            ("spot", self.n_spot),
            ("directional", self.n_directional),
            ("area", self.n_area),
        )
        return tuple((k, c) for k, c in counts if c)


def _col(mi, rows: Sequence[np.ndarray], cls):
    a = np.asarray(rows, dtype=np.float32).reshape(-1, 3)
    return cls(a[:, 0], a[:, 1], a[:, 2])


def pack_lights(lights: Sequence[Any]) -> PackedLights:
    """Group lights by type into Dr.Jit arrays (the active Mitsuba variant)."""
    import mitsuba as mi

    pts = [x for x in lights if isinstance(x, PointLight)]
    spots = [x for x in lights if isinstance(x, SpotLight)]
    dirs = [x for x in lights if isinstance(x, DirectionalLight)]
    amb = [x for x in lights if isinstance(x, AmbientLight)]
    areas = [x for x in lights if isinstance(x, AreaSampleLight)]
    F, C, P, V, B = mi.Float, mi.Color3f, mi.Point3f, mi.Vector3f, mi.Bool

    def att(group):
        return {
            "a": F(np.array([x.attenuation.constant for x in group], np.float32)),
            "b": F(np.array([x.attenuation.linear for x in group], np.float32)),
            "c": F(np.array([x.attenuation.quadratic for x in group], np.float32)),
        }

    point = {}
    if pts:
        point = {
            "position": _col(mi, [x.position for x in pts], P),
            "intensity": _col(mi, [x.intensity for x in pts], C),
            "ambient": _col(mi, [x.ambient for x in pts], C),
            **att(pts),
        }
    spot = {}
    if spots:
        spot = {
            "position": _col(mi, [x.position for x in spots], P),
            "axis": _col(mi, [x.direction for x in spots], V),
            "r0": _col(mi, [x.to_local[0] for x in spots], V),
            "r1": _col(mi, [x.to_local[1] for x in spots], V),
            "r2": _col(mi, [x.to_local[2] for x in spots], V),
            "intensity": _col(mi, [x.intensity for x in spots], C),
            "ambient": _col(mi, [x.ambient for x in spots], C),
            "cutoff": F(np.radians([x.cutoff_angle for x in spots]).astype(np.float32)),
            "beam": F(np.radians([x.beam_width for x in spots]).astype(np.float32)),
            "cos_cutoff": F(
                np.array([math.cos(math.radians(x.cutoff_angle)) for x in spots], np.float32)
            ),
            "exponent": F(np.array([x.exponent for x in spots], np.float32)),
            "linear": B(np.array([x.falloff == "linear" for x in spots])),
            "has_cone": B(np.array([x.has_cone for x in spots])),
            **att(spots),
        }
    directional = {}
    if dirs:
        directional = {
            "l": _col(mi, [-x.direction for x in dirs], V),
            "irradiance": _col(mi, [x.irradiance for x in dirs], C),
        }
    area = {}
    if areas:
        area = {
            "position": _col(mi, [x.position for x in areas], P),
            "normal": _col(mi, [x.normal for x in areas], V),
            "intensity": _col(mi, [x.intensity for x in areas], C),
        }
    L_a = np.sum([x.radiance for x in amb], axis=0) if amb else np.zeros(3)
    return PackedLights(
        n_point=len(pts),
        n_spot=len(spots),
        n_directional=len(dirs),
        n_area=len(areas),
        point=point,
        spot=spot,
        directional=directional,
        area=area,
        ambient_radiance=C(*[float(c) for c in L_a]),
        has_ambient=bool(np.any(L_a > 0)),
        has_light_ambient=any(np.any(x.ambient > 0) for x in pts + spots),
        spot_kinds=tuple(sorted({x.falloff for x in spots})),
    )


def _get(group: dict, key: str, i):
    v = group[key]
    return dr.gather(type(v), v, i)


def light_sample(lights: PackedLights, kind: str, i, p):
    """``(l, d, E, att)`` of light ``i`` of a type at points ``p``.

    ``E`` is the light term before visibility [W/m²]; ``att`` the
    attenuation × spot factor (used by the per-light ambient); ``d`` is
    ``inf`` for directional lights.
    """
    import mitsuba as mi

    if kind == "directional":
        g = lights.directional
        l = _get(g, "l", i)
        E = _get(g, "irradiance", i)
        return mi.Vector3f(l), dr.full(mi.Float, dr.inf, 1), mi.Color3f(E), mi.Float(1)
    if kind == "area":
        g = lights.area
        l, d = K.point_light_geometry(p, _get(g, "position", i))
        att = K.attenuation(d, 0.0, 0.0, 1.0) * dr.maximum(dr.dot(_get(g, "normal", i), -l), 0)
        return l, d, _get(g, "intensity", i) * att, att
    g = lights.point if kind == "point" else lights.spot
    l, d = K.point_light_geometry(p, _get(g, "position", i))
    att = K.attenuation(d, _get(g, "a", i), _get(g, "b", i), _get(g, "c", i))
    if kind == "spot":
        w = -mi.Vector3f(l)  # direction from the light to the point, in its local frame:
        local = mi.Vector3f(
            dr.dot(_get(g, "r0", i), w), dr.dot(_get(g, "r1", i), w), dr.dot(_get(g, "r2", i), w)
        )
        cos_theta = K.safe_normalize(local).z  # as Mitsuba's spot (normalize(to_local·ω).z)
        kinds = lights.spot_kinds
        if kinds == ("linear",):
            s = K.spot_falloff_linear(cos_theta, _get(g, "cutoff", i), _get(g, "beam", i))
        elif kinds == ("cosine",):
            s = K.spot_falloff_cosine(
                cos_theta, _get(g, "cos_cutoff", i), _get(g, "exponent", i), _get(g, "has_cone", i)
            )
        else:
            s = dr.select(
                _get(g, "linear", i),
                K.spot_falloff_linear(cos_theta, _get(g, "cutoff", i), _get(g, "beam", i)),
                K.spot_falloff_cosine(
                    cos_theta,
                    _get(g, "cos_cutoff", i),
                    _get(g, "exponent", i),
                    _get(g, "has_cone", i),
                ),
            )
        att = att * s
    E = _get(g, "intensity", i) * att
    return l, d, E, att


Visibility = Callable[[str, int, Any, Any], Any]


def shade(
    pts: ShadingPoints,
    lights: PackedLights,
    *,
    normalization: str = "energy",
    specular: bool = True,
    visibility: Visibility | None = None,
    occlusion: Any = None,
) -> K.Shade:
    """Evaluate the local model at every point; the three parts of L_o.

    Parameters
    ----------
    normalization : ``"energy"`` or ``"classic"`` (design.md §5).
    specular : build the specular code (``False`` when every k_s is 0).
    visibility : ``visibility(kind, i, l, d) -> Bool`` shadow test of light
        ``i`` of a type (``None``: no shadows, V = 1).
    occlusion : ambient occlusion A per point (``None``: 1).
    """
    import mitsuba as mi

    if normalization not in ("energy", "classic"):
        raise ValueError(f"normalization {normalization!r} must be 'energy' or 'classic'")
    n, front = K.orient_normal(pts.n, pts.v, pts.two_sided)
    active = front & pts.valid
    zero = dr.zeros(mi.Color3f, dr.width(pts.p))
    L_d, L_s, L_amb = zero, zero, zero
    per_light_ambient = normalization == "classic" and lights.has_light_ambient
    for kind, count in lights.groups():
        for i in range(count):
            idx = mi.UInt32(i)
            l, d, E, att = light_sample(lights, kind, idx, pts.p)
            lit = active
            if visibility is not None:
                lit = lit & visibility(kind, i, l, d)
            d_i, s_i = K.shade_light(
                n,
                pts.v,
                l,
                E,
                pts.k_d,
                pts.k_s,
                pts.alpha,
                is_phong=pts.is_phong,
                normalization=normalization,
                specular=specular,
                active=lit,
            )
            L_d = L_d + d_i
            if specular:
                L_s = L_s + s_i
            if per_light_ambient and kind in ("point", "spot"):
                g = lights.point if kind == "point" else lights.spot
                L_amb = L_amb + K.light_ambient(pts.k_a, _get(g, "ambient", idx), att, active)
    if lights.has_ambient:
        A = 1.0 if occlusion is None else occlusion
        L_amb = L_amb + K.ambient_term(pts.k_a, lights.ambient_radiance, A, active)
    return K.Shade(L_amb, L_d, L_s)
