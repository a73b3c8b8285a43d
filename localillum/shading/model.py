"""The local model over many shading points and lights (docs/design.md §5).

:class:`ShadingPoints` holds what the G-buffer gives per point (position,
normal, view direction, material); :class:`PackedLights` holds the lights as
Dr.Jit arrays grouped by type; :func:`shade` sums every light's diffuse and
specular terms and the ambient term, each as a separate :class:`Shade` part.

Light groups: ``point``, ``spot``, ``directional``, ``area`` (area-light
samples) and ``sphere`` (directions on a sphere lamp's cone, one entry per
direction: :class:`~.lights.SphereLight`) are evaluated by the local
formulas (:mod:`.kernels`); ``emitter``
lights (projectors, textured spots: :class:`~.lights.EmitterLight`) by
Mitsuba's own ``sample_direction``; a spherical-harmonic environment
(:class:`~.lights.SHEnvironmentLight`) adds its irradiance to the diffuse
term (:func:`sh_irradiance`); ambient lights (``constant``, an environment
map's mean) add k_a·L_a·A.

Small light groups are unrolled into one fused kernel; large ones run in a
Dr.Jit symbolic loop whose compile time does not grow with the count (see
:func:`shade`). Parameters are gathered from the packed arrays rather than
baked in as literals, so the compiled kernel is reused for any scene with the
same structure.
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import drjit as dr
import numpy as np

from . import kernels as K
from .lights import (
    SH9_BAND,
    AmbientLight,
    AreaSampleLight,
    DirectionalLight,
    EmitterLight,
    PointLight,
    PrefilteredEnvironmentLight,
    SHEnvironmentLight,
    SphereLight,
    SpotLight,
)
from .lobe_weights import LEVELS_PER_OCTAVE, lobe_weight_table
from .perturb import terminator_from_alpha2

__all__ = [
    "ShadingPoints",
    "PackedLights",
    "pack_lights",
    "light_sample",
    "light_terms",
    "sh_irradiance",
    "sh_diffuse",
    "prefiltered_specular",
    "shade",
    "LIGHT_LOOPS",
    "UNROLL_MAX",
    "LOOP_CHUNK",
    "LOOP_CHUNK_SHADOWED",
]


@dataclass
class ShadingPoints:
    """Per-point inputs of the local model (Dr.Jit arrays of one width).

    ``p`` position [m], ``n`` shading normal (unit, before orientation),
    ``v`` unit direction to the viewer, reflectances ``k_a, k_d, k_s``
    (``Color3f``), the Phong exponent ``exponent`` (α), ``is_phong`` (Python bool or ``Bool``:
    Phong lobe, else Blinn-Phong), ``two_sided`` (bool or ``Bool``) and
    ``valid`` (``Bool``: the primary ray hit a surface).
    """

    p: Any
    n: Any
    v: Any
    k_a: Any
    k_d: Any
    k_s: Any
    exponent: Any
    is_phong: Any = False
    two_sided: Any = False
    valid: Any = True
    #: perturbed normals (normal / bump maps): the unperturbed normal of the lit
    #: side, where ``perturbed``; light from below it is cut off and the rest
    #: weighted by the terminator term with ``terminator_a2`` (None: no lane)
    n_base: Any = None
    perturbed: Any = None
    terminator_a2: Any = None
    #: the prefiltered environment reflects in the local lobe here (``Bool``
    #: or True): False where the environment's reflection is the mirror
    #: term of :mod:`localillum.renderer.mirror` alone
    env_specular: Any = True
    #: anisotropic Blinn-Phong lobes (None: none in the scene, no such code):
    #: the direction of ``exponent_u`` (the shading frame's first tangent)
    #: and the two exponents; isotropic materials have both = ``exponent``.
    #: Lights evaluated per direction use them; the prefiltered environment,
    #: the mirror term and per-vertex shading use ``exponent``
    tangent: Any = None
    exponent_u: Any = None
    exponent_v: Any = None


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
    #: Mitsuba-evaluated delta emitters (:class:`~.lights.EmitterLight`): the
    #: ``mi.Emitter`` objects (always unrolled) and their positions
    n_emitter: int = 0
    emitter: dict[str, Any] = field(default_factory=dict)
    emitters: tuple = ()
    #: summed spherical-harmonic environment: Color3f of width 9 (L_lm), or None
    sh: Any = None
    #: prefiltered environments (:func:`pack_prefiltered` of each), summed in :func:`shade`
    prefiltered: tuple = ()
    #: sphere lamps, one entry per direction of each (K entries for K samples):
    #: centre, radius, radiance / K and the unit-square sample u
    n_sphere: int = 0
    sphere: dict[str, Any] = field(default_factory=dict)

    @property
    def has_sh(self) -> bool:
        return self.sh is not None

    @property
    def count(self) -> int:
        counts = (self.n_point, self.n_spot, self.n_directional, self.n_area, self.n_sphere)
        return sum(counts) + self.n_emitter

    def groups(self) -> tuple[tuple[str, int], ...]:
        """``(kind, count)`` of every light group present."""
        counts = (
            ("point", self.n_point),
            ("spot", self.n_spot),
            ("directional", self.n_directional),
            ("area", self.n_area),
            ("sphere", self.n_sphere),
            ("emitter", self.n_emitter),
        )
        return tuple((k, c) for k, c in counts if c)


def _opaque(x):
    dr.make_opaque(x)
    return x


def _arr(cls, values):
    """An evaluated Dr.Jit array that owns its memory, from float32-rounded values.

    Light parameters must reach the kernel the same way in every call, or the
    kernel is compiled again for each new scene: Dr.Jit maps a NumPy buffer
    without copying (and the code it generates depends on whether that buffer
    happens to be 64-byte aligned), and a width-1 array built from Python
    values is a literal (baked into the kernel). So the arrays are built from
    lists and made opaque.
    """
    a = np.asarray(values)
    if a.dtype.kind in "ui":
        return _opaque(cls(a.astype(np.int64).tolist()))
    return _opaque(cls((a.astype(np.float32) if a.dtype != bool else a).tolist()))


def _col(mi, rows: Sequence[np.ndarray], cls):
    a = np.asarray(rows, dtype=np.float32).reshape(-1, 3)
    return _opaque(cls(a[:, 0].tolist(), a[:, 1].tolist(), a[:, 2].tolist()))


def pack_lights(lights: Sequence[Any]) -> PackedLights:
    """Group lights by type into Dr.Jit arrays (the active Mitsuba variant)."""
    import mitsuba as mi

    pts = [x for x in lights if isinstance(x, PointLight)]
    spots = [x for x in lights if isinstance(x, SpotLight)]
    dirs = [x for x in lights if isinstance(x, DirectionalLight)]
    amb = [x for x in lights if isinstance(x, AmbientLight)]
    areas = [x for x in lights if isinstance(x, AreaSampleLight)]
    spheres = [x for x in lights if isinstance(x, SphereLight)]
    emitters = [x for x in lights if isinstance(x, EmitterLight)]
    shs = [x for x in lights if isinstance(x, SHEnvironmentLight)]
    pfs = [x for x in lights if isinstance(x, PrefilteredEnvironmentLight)]
    known = (
        PrefilteredEnvironmentLight,
        PointLight,
        SpotLight,
        DirectionalLight,
        AmbientLight,
        AreaSampleLight,
        SphereLight,
        EmitterLight,
        SHEnvironmentLight,
    )
    for x in lights:
        if not isinstance(x, known):
            raise TypeError(f"pack_lights: {x!r} is not a light of localillum.shading.lights")
    F, C, P, V, B = mi.Float, mi.Color3f, mi.Point3f, mi.Vector3f, mi.Bool

    def att(group):
        return {
            "a": _arr(F, [x.attenuation.constant for x in group]),
            "b": _arr(F, [x.attenuation.linear for x in group]),
            "c": _arr(F, [x.attenuation.quadratic for x in group]),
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
            "cutoff": _arr(F, np.radians([x.cutoff_angle for x in spots])),
            "beam": _arr(F, np.radians([x.beam_width for x in spots])),
            "cos_cutoff": _arr(F, [math.cos(math.radians(x.cutoff_angle)) for x in spots]),
            "exponent": _arr(F, [x.exponent for x in spots]),
            "linear": _arr(B, [x.falloff == "linear" for x in spots]),
            "has_cone": _arr(B, [x.has_cone for x in spots]),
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
    sphere = {}
    if spheres:
        rows = [(x, u) for x in spheres for u in x.samples]
        sphere = {
            "center": _col(mi, [x.center for x, _ in rows], P),
            "radius": _arr(F, [x.radius for x, _ in rows]),
            "radiance": _col(mi, [x.radiance / len(x.samples) for x, _ in rows], C),  # L/K
            "u": _opaque(mi.Point2f(*(np.float32([u for _, u in rows]).T.tolist()))),
        }
    L_a = np.sum([x.radiance for x in amb], axis=0) if amb else np.zeros(3)
    sh = None
    if shs:  # irradiance is linear in L: several environments add their coefficients
        L_lm = np.sum([x.coefficients for x in shs], axis=0)
        sh = _col(mi, list(L_lm), C)
    emitter = {"position": _col(mi, [x.position for x in emitters], P)} if emitters else {}
    return PackedLights(
        n_point=len(pts),
        n_spot=len(spots),
        n_directional=len(dirs),
        n_area=len(areas),
        point=point,
        spot=spot,
        directional=directional,
        area=area,
        # opaque, not a literal: another L_a must not compile another kernel
        ambient_radiance=_col(mi, [L_a], C),
        has_ambient=bool(np.any(L_a > 0)),
        has_light_ambient=any(np.any(x.ambient > 0) for x in pts + spots),
        spot_kinds=tuple(sorted({x.falloff for x in spots})),
        n_emitter=len(emitters),
        emitter=emitter,
        emitters=tuple(x.emitter for x in emitters),
        sh=sh,
        prefiltered=tuple(pack_prefiltered(x.levels) for x in pfs),
        n_sphere=sum(len(x.samples) for x in spheres),
        sphere=sphere,
    )


def pack_prefiltered(levels) -> dict[str, Any]:
    """Dr.Jit arrays of a :class:`~localillum.renderer.prefilter.Prefiltered`."""
    import mitsuba as mi

    rot = np.asarray(levels.to_local, np.float64)
    return {
        "data": _col(mi, levels.data, mi.Color3f),
        "offset": _arr(mi.UInt32, np.asarray(levels.offset, np.uint32)),
        "rows": _arr(mi.UInt32, np.asarray(levels.rows, np.uint32)),
        "cols": _arr(mi.UInt32, np.asarray(levels.cols, np.uint32)),
        "r0": _col(mi, [rot[0]], mi.Vector3f),
        "r1": _col(mi, [rot[1]], mi.Vector3f),
        "r2": _col(mi, [rot[2]], mi.Vector3f),
        "n_levels": len(levels.rows),
    }


def _lerp(a, b, t):
    return a + (b - a) * t


def _prefiltered_level(pf, j, theta, phi):
    """Bilinear lookup of level ``j`` (UInt32 per lane) at (θ, φ) of the emitter
    frame: rows at θ = iπ/(rows − 1), columns at φ = 2π(c + ½)/cols (periodic)."""
    import mitsuba as mi

    rows = dr.gather(mi.UInt32, pf["rows"], j)
    cols = dr.gather(mi.UInt32, pf["cols"], j)
    off = dr.gather(mi.UInt32, pf["offset"], j)
    y = theta * (mi.Float(rows - 1) * dr.inv_pi)
    y0 = mi.UInt32(dr.clip(dr.floor(y), 0, mi.Float(rows - 2)))
    fy = dr.clip(y - mi.Float(y0), 0, 1)
    x = phi * (mi.Float(cols) * (0.5 * dr.inv_pi)) - 0.5  # columns at φ = 2π(c + ½)/cols
    xf = dr.floor(x)
    fx = dr.clip(x - xf, 0, 1)
    x0 = dr.select(xf < 0, cols - 1, mi.UInt32(dr.clip(xf, 0, mi.Float(cols - 1))))
    x1 = dr.select(x0 + 1 >= cols, 0, x0 + 1)

    def at(r, c):
        return dr.gather(mi.Color3f, pf["data"], off + r * cols + c)

    top = _lerp(at(y0, x0), at(y0, x1), fx)
    bottom = _lerp(at(y0 + 1, x0), at(y0 + 1, x1), fx)
    return _lerp(top, bottom, fy)


def _level_coordinate(exponent, n_levels: int):
    """(j0, j1, t): the ladder levels bracketing exponent α and the blend (log₂(1+α) steps)."""
    import mitsuba as mi

    u = dr.clip(dr.log2(1 + dr.maximum(exponent, 0)) * LEVELS_PER_OCTAVE, 0, n_levels - 1)
    j0 = mi.UInt32(dr.minimum(dr.floor(u), n_levels - 2))
    return j0, j0 + 1, u - mi.Float(j0)


def _lobe_weight(table, exponent, cos_v):
    """W(α, n·v) from a (levels, angles) table, bilinear in (log₂(1+α), θ_v)."""
    import mitsuba as mi

    n_levels, n_angles = table.shape
    flat = _arr(mi.Float, table.reshape(-1))
    j0, j1, t = _level_coordinate(exponent, n_levels)
    a = dr.acos(dr.clip(cos_v, 0, 1)) * ((n_angles - 1) * 2 * dr.inv_pi)
    k0 = mi.UInt32(dr.clip(dr.floor(a), 0, n_angles - 2))
    s = dr.clip(a - mi.Float(k0), 0, 1)

    def at(j, k):
        return dr.gather(mi.Float, flat, j * n_angles + k)

    w0 = _lerp(at(j0, k0), at(j0, k0 + 1), s)
    w1 = _lerp(at(j1, k0), at(j1, k0 + 1), s)
    return _lerp(w0, w1, t)


def prefiltered_lookup(pf, r, exponent):
    """P(r, α): the prefiltered map along world directions ``r`` for Phong exponent α."""
    import mitsuba as mi

    local = mi.Vector3f(dr.dot(dr.gather(mi.Vector3f, pf["r0"], 0), r),
                        dr.dot(dr.gather(mi.Vector3f, pf["r1"], 0), r),
                        dr.dot(dr.gather(mi.Vector3f, pf["r2"], 0), r))  # fmt: skip
    local = K.safe_normalize(local)
    theta = dr.acos(dr.clip(local.y, -1, 1))
    phi = dr.atan2(local.x, -local.z)
    phi = dr.select(phi < 0, phi + 2 * dr.pi, phi)
    j0, j1, t = _level_coordinate(exponent, pf["n_levels"])
    return _lerp(_prefiltered_level(pf, j0, theta, phi), _prefiltered_level(pf, j1, theta, phi), t)


def prefiltered_specular(pts: ShadingPoints, n, pf, normalization: str, active):
    """k_s·W(α, n·v)·P(r, α') of one prefiltered environment (see
    :mod:`localillum.renderer.prefilter`): r = reflect(v, n); α' = α for the
    Phong lobe, α/4 for Blinn-Phong (its Phong-equivalent width about r)."""
    cos_v = dr.dot(n, pts.v)
    r = K.reflect(pts.v, n)
    exponent = pts.exponent
    is_phong = pts.is_phong
    if isinstance(is_phong, bool):
        W = _lobe_weight(lobe_weight_table(is_phong, normalization), exponent, cos_v)
        a_p = exponent if is_phong else exponent * 0.25
    else:
        W = dr.select(
            is_phong,
            _lobe_weight(lobe_weight_table(True, normalization), exponent, cos_v),
            _lobe_weight(lobe_weight_table(False, normalization), exponent, cos_v),
        )
        a_p = dr.select(is_phong, exponent, exponent * 0.25)
    P = prefiltered_lookup(pf, r, a_p)
    L_s = pts.k_s * (P * W)
    return K.finite_or_zero(dr.select(active & (cos_v > 0), L_s, 0))


def _get(group: dict, key: str, i):
    v = group[key]
    return dr.gather(type(v), v, i)


def light_sample(lights: PackedLights, kind: str, i, p):
    """``(l, d, E, att)`` of light ``i`` of a type at points ``p``.

    ``E`` is the light term before visibility [W/m²]; ``att`` the
    attenuation × spot factor (used by the per-light ambient); ``d`` is
    ``inf`` for directional lights. An ``emitter`` light (``i`` a Python
    ``int``: that group is always unrolled) is Mitsuba's
    ``sample_direction(it, ·)`` at ``p``: ``l = ds.d``, ``d = ds.dist``, ``E``
    its weight (the emitter's own intensity, texture and falloff over d²).
    """
    import mitsuba as mi

    if kind == "emitter":
        emitter = lights.emitters[int(i)]
        it = dr.zeros(mi.Interaction3f, dr.width(p))
        it.p = mi.Point3f(p)
        ds, weight = emitter.sample_direction(it, mi.Point2f(0.5, 0.5))
        E = K.finite_or_zero(mi.Color3f(weight))
        return mi.Vector3f(ds.d), ds.dist, E, mi.Float(1)
    if kind == "directional":
        g = lights.directional
        l = _get(g, "l", i)
        E = _get(g, "irradiance", i)
        return mi.Vector3f(l), dr.full(mi.Float, dr.inf, 1), mi.Color3f(E), mi.Float(1)
    if kind == "sphere":  # one direction of a sphere lamp's cone: E = (L/K)·Ω
        g = lights.sphere
        l, d, omega = K.sphere_light_direction(
            p, _get(g, "center", i), _get(g, "radius", i), _get(g, "u", i)
        )
        return l, d, _get(g, "radiance", i) * omega, omega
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


#: real SH normalization constants (Ramamoorthi & Hanrahan 2001, eq. 3):
#: Y00, Y1m / (x, y, z), Y2m (xy, yz, xz), Y20 / (3z² − 1), Y22 / (x² − y²)
_SH_C0 = 0.5 / math.sqrt(math.pi)
_SH_C1 = math.sqrt(3.0 / (4.0 * math.pi))
_SH_C2 = math.sqrt(15.0 / (4.0 * math.pi))
_SH_C20 = math.sqrt(5.0 / (16.0 * math.pi))
_SH_C22 = math.sqrt(15.0 / (16.0 * math.pi))
#: the clamped-cosine kernel's SH coefficients Â_l = π, 2π/3, π/4 (ibid., eq. 8)
_SH_A = (math.pi, 2.0 * math.pi / 3.0, math.pi / 4.0)


def sh_diffuse(k_d, L_lm, n, occlusion=1.0):
    """Lambert under the SH environment: k_d·E(n)/π times the ambient
    occlusion (:func:`sh_irradiance` of the unit normals ``n``)."""
    return k_d * (sh_irradiance(L_lm, n) * (occlusion * (1.0 / math.pi)))


def light_terms(pts: ShadingPoints, n, l, E, *, normalization: str, specular: bool, active):
    """``(L_d, L_s)`` of one light (unit direction ``l``, light term ``E``) at
    ``pts`` lit with normal ``n``: :func:`~localillum.shading.kernels.shade_light`
    with the points' material, as :func:`shade` adds every light."""
    return K.shade_light(
        n,
        pts.v,
        l,
        E,
        pts.k_d,
        pts.k_s,
        pts.exponent,
        is_phong=pts.is_phong,
        normalization=normalization,
        specular=specular,
        active=active,
        anisotropic=None if pts.tangent is None else (pts.tangent, pts.exponent_u, pts.exponent_v),
    )


def sh_irradiance(L_lm, n):
    """Irradiance E(n) [W/m²] of 9 SH radiance coefficients at unit normals ``n``.

    Ramamoorthi & Hanrahan 2001, eq. 12:
    :math:`E(\\mathbf n) = \\sum_{l\\le2,m} \\hat A_l L_{lm} Y_{lm}(\\mathbf n)`
    with the real basis in the order of
    :data:`~localillum.shading.lights.SH9_BAND`. ``L_lm`` is a ``Color3f`` of
    width 9 [W/(m²·sr)]. A band-limited E can dip below 0 behind a bright
    source (ringing); it is clamped to 0, as irradiance cannot be negative.
    """
    import mitsuba as mi

    x, y, z = n.x, n.y, n.z
    basis = (
        _SH_C0,
        _SH_C1 * y,
        _SH_C1 * z,
        _SH_C1 * x,
        _SH_C2 * (x * y),
        _SH_C2 * (y * z),
        _SH_C20 * (3.0 * z * z - 1.0),
        _SH_C2 * (x * z),
        _SH_C22 * (x * x - y * y),
    )
    E = dr.zeros(mi.Color3f, dr.width(n))
    for j, (band, Y) in enumerate(zip(SH9_BAND, basis)):
        E = E + dr.gather(mi.Color3f, L_lm, j) * (_SH_A[band] * Y)
    return K.finite_or_zero(dr.maximum(E, 0.0))


Visibility = Callable[..., Any]

#: light-loop strategies of :func:`shade`
LIGHT_LOOPS = ("auto", "unroll", "loop")

#: ``light_loop="auto"``: a light group of at most this many lights is unrolled
#: (one straight-line kernel, fastest per pixel·light); a larger one runs in a
#: Dr.Jit symbolic loop (compile time independent of the count). Measured with
#: ``localillum bench`` (2-core machine, 1 MP, mixed lights): unrolled is 1.1–1.7×
#: faster per pixel·light at every count, but its compile time grows by ≈ 20–35
#: ms a light (170 ms at 8, 350 ms at 16, 2.3 s at 64) while the loop compiles in
#: ≈ 140 ms at any count; 8 is where the two compile times meet.
UNROLL_MAX = 8

#: lights evaluated per iteration of the symbolic loop without shadow rays.
#: Measured (Dr.Jit 1.5, LLVM 19, 2 cores, mixed point / spot / directional
#: lights, 512×512 points, 5 interleaved rounds): one light per iteration is
#: 15–25 % faster than two (64 lights 186–280 against 225–329 ms; 512 lights
#: 1.61–1.86 against 1.92–2.28 s) and compiles in half the time (512 lights
#: 260 against 560–660 ms; 8 unrolled lights 280–330 ms)
LOOP_CHUNK = 1
#: … and with shadow rays, where two per iteration stay 5–8 % faster warm
#: (a 640×480 scene with 16 / 64 shadowed point lights: 169–206 against
#: 195–201 ms, 529–653 against 570–675 ms), the ray tests of two lights
#: overlapping; they compile slower, which Dr.Jit's disk cache pays once
LOOP_CHUNK_SHADOWED = 2


def _takes_mask(visibility) -> bool:
    """Whether ``visibility`` accepts a fifth argument: the lanes that need a ray.

    (Per code object for plain functions and closures, which renderers make
    afresh every frame: ``inspect.signature`` costs ~0.4 ms a call.)"""
    code = getattr(visibility, "__code__", None)
    if code is not None and not hasattr(visibility, "__wrapped__"):
        return _code_takes_mask(code, getattr(visibility, "__self__", None) is not None)
    return _signature_takes_mask(visibility)


@functools.lru_cache(maxsize=256)
def _code_takes_mask(code, bound: bool) -> bool:
    if code.co_flags & inspect.CO_VARARGS:
        return True
    return code.co_argcount - int(bound) >= 5


def _signature_takes_mask(visibility) -> bool:
    try:
        params = list(inspect.signature(visibility).parameters.values())
    except (TypeError, ValueError):
        return False
    if any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in params):
        return True
    positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return sum(p.kind in positional for p in params) >= 5


def _unrolled(count: int, light_loop: str) -> bool:
    if light_loop == "unroll":
        return True
    if light_loop == "loop":
        return False
    return count <= UNROLL_MAX


def shade(
    pts: ShadingPoints,
    lights: PackedLights,
    *,
    normalization: str = "energy",
    specular: bool = True,
    visibility: Visibility | None = None,
    occlusion: Any = None,
    light_loop: str = "auto",
    orient: bool = True,
) -> K.Shade:
    """Evaluate the local model at every point; the three parts of L_o.

    The kernel contains only what the configuration needs: no specular code
    with ``specular=False``, no shadow rays with ``visibility=None``, only the
    light types present in ``lights`` (and only the spot falloffs present), no
    ambient or occlusion code without an ambient light (``constant`` or an
    environment's mean), no SH code without an SH environment, no per-light
    ambient unless ``classic`` with a light that has one, one lobe when
    ``pts.is_phong`` is a Python bool. Light parameters are gathered from the
    packed arrays (never Python literals) and a loop's light count is opaque,
    so a new scene with the same structure reuses the compiled kernel.

    Parameters
    ----------
    normalization : ``"energy"`` or ``"classic"`` (docs/design.md §5).
    specular : build the specular code (``False`` when every k_s is 0).
    visibility : ``visibility(kind, i, l, d[, active]) -> Bool``: shadow test
        of light ``i`` of a type (``None``: no shadows, V = 1). ``i`` is a
        Python ``int`` in an unrolled group and a ``UInt32`` array inside a
        symbolic loop (``mi.UInt32(i)`` accepts both). A callable with a fifth
        parameter gets the lanes where the light contributes (front face, n·l
        > 0, E > 0, light index in range): only those need a shadow ray.
    occlusion : ambient occlusion A per point (``None``: 1); it multiplies the
        ambient term, the SH environment's diffuse term and the prefiltered
        environment's specular term (the usual specular-occlusion ≈ AO
        approximation).
    light_loop : ``"auto"`` (unroll groups of at most :data:`UNROLL_MAX`
        lights, loop over larger ones), ``"unroll"`` (a Python loop: one
        straight-line kernel whose compile time grows with the count) or
        ``"loop"`` (a Dr.Jit symbolic ``while_loop`` over the light index,
        :data:`LOOP_CHUNK` lights per iteration, :data:`LOOP_CHUNK_SHADOWED`
        with shadow rays: compile time flat). All give
        the same values: the lights are summed in the same order. ``emitter``
        lights are always unrolled (each is its own Mitsuba code).
    orient : ``True`` (per fragment, as Mitsuba): face ``n`` toward the viewer
        for two-sided materials and shade only points with ``n·v > 0`` (one-
        sided) or ``n·v ≠ 0`` (two-sided). ``False``: use ``pts.n`` as given
        (normalized) and light every valid point whatever the viewer sees,
        as OpenGL 2.1 lights a vertex (§2.14.1: no facing test at the vertex;
        the caller decides front or back per fragment and lights the back
        side by passing −n). Points with a zero normal are 0 either way.
    """
    import mitsuba as mi

    if normalization not in ("energy", "classic"):
        raise ValueError(f"normalization {normalization!r} must be 'energy' or 'classic'")
    if light_loop not in LIGHT_LOOPS:
        raise ValueError(f"light_loop {light_loop!r} must be one of {', '.join(LIGHT_LOOPS)}")
    if orient:
        n, front = K.orient_normal(pts.n, pts.v, pts.two_sided)
    else:
        n = K.safe_normalize(pts.n)
        front = dr.squared_norm(n) > 0
    active = front & pts.valid
    n_base = None if pts.n_base is None else dr.select(pts.perturbed, pts.n_base, n)
    zero = dr.zeros(mi.Color3f, dr.width(pts.p))
    L_d, L_s, L_amb = zero, zero, zero
    per_light_ambient = normalization == "classic" and lights.has_light_ambient
    vis_mask = visibility is not None and _takes_mask(visibility)

    def add_light(kind: str, i, idx, acc, in_range=None):
        """``acc`` (L_d, L_s, L_amb) plus light ``idx`` of a group.

        ``i`` is what ``visibility`` gets; ``in_range`` masks the padding
        slots of the loop's last chunk (their terms are exactly 0).
        """
        L_d, L_s, L_amb = acc
        l, d, E, att = light_sample(lights, kind, i if kind == "emitter" else idx, pts.p)
        lit = active if in_range is None else active & in_range
        if n_base is not None:  # a perturbed normal: Mitsuba's normal/bump map rules
            cos_b = dr.dot(n_base, l)
            lit = lit & (cos_b > 0)
            E = E * terminator_from_alpha2(pts.terminator_a2, cos_b)
        if visibility is not None:
            if vis_mask:  # a shadow ray only where the light adds something
                lit = lit & (dr.dot(n, l) > 0) & dr.any(E > 0)
                lit = lit & visibility(kind, i, l, d, lit)
            else:
                lit = lit & visibility(kind, i, l, d)
        d_i, s_i = light_terms(
            pts, n, l, E, normalization=normalization, specular=specular, active=lit
        )
        L_d = L_d + d_i
        if specular:
            L_s = L_s + s_i
        if per_light_ambient and kind in ("point", "spot"):
            g = lights.point if kind == "point" else lights.spot
            amb_on = active if in_range is None else active & in_range
            L_amb = L_amb + K.light_ambient(pts.k_a, _get(g, "ambient", idx), att, amb_on)
        return L_d, L_s, L_amb

    acc = (L_d, L_s, L_amb)
    for kind, count in lights.groups():
        if kind == "emitter" or _unrolled(count, light_loop):
            for i in range(count):
                acc = add_light(kind, i, mi.UInt32(i), acc)
        else:
            chunk = LOOP_CHUNK if visibility is None else LOOP_CHUNK_SHADOWED
            acc = _light_loop(kind, count, add_light, acc, specular, per_light_ambient, chunk)
    L_d, L_s, L_amb = acc
    if lights.has_sh:  # Lambert under the SH environment: k_d E(n) / π, times A
        A = 1.0 if occlusion is None else occlusion
        L_d = L_d + K.finite_or_zero(dr.select(active, sh_diffuse(pts.k_d, lights.sh, n, A), 0))
    if specular:  # the reflection of prefiltered environments, times A (specular occlusion ≈ AO)
        A = 1.0 if occlusion is None else occlusion
        for pf in lights.prefiltered:
            on = active if pts.env_specular is True else active & pts.env_specular
            L_s = L_s + prefiltered_specular(pts, n, pf, normalization, on) * A
    if lights.has_ambient:
        A = 1.0 if occlusion is None else occlusion
        L_amb = L_amb + K.ambient_term(pts.k_a, lights.ambient_radiance, A, active)
    return K.Shade(L_amb, L_d, L_s)


def _light_loop(kind: str, count: int, add_light, acc, specular, per_light_ambient, chunk):
    """Sum the ``count`` lights of a group in a Dr.Jit symbolic loop.

    Each iteration adds ``chunk`` consecutive lights (in index
    order, as the unrolled sum); slots past the last light are masked to an
    exact 0. The count is an opaque variable, so one compiled kernel serves
    every light count; only the accumulators that change are loop state.
    """
    import mitsuba as mi

    chunk = max(int(chunk), 1)
    n_lights = dr.opaque(mi.UInt32, count)
    last = dr.opaque(mi.UInt32, count - 1)
    n_iter = dr.opaque(mi.UInt32, -(-count // chunk))
    L_d, L_s, L_amb = acc

    def cond(it, *state):
        return it < n_iter

    def body(it, *state):
        L_d, L_s, L_amb = unpack(state)
        for j in range(chunk):
            idx = it * chunk + j
            ok = idx < n_lights
            idx = dr.select(ok, idx, last)  # in bounds; masked below
            L_d, L_s, L_amb = add_light(kind, idx, idx, (L_d, L_s, L_amb), ok)
        return (it + 1, *pack(L_d, L_s, L_amb))

    def pack(L_d, L_s, L_amb):
        return (L_d,) + ((L_s,) if specular else ()) + ((L_amb,) if per_light_ambient else ())

    def unpack(state):
        state = list(state)
        L_d_ = state.pop(0)
        L_s_ = state.pop(0) if specular else L_s
        L_amb_ = state.pop(0) if per_light_ambient else L_amb
        return L_d_, L_s_, L_amb_

    labels = (
        ("it", "L_d") + (("L_s",) if specular else ()) + (("L_amb",) if per_light_ambient else ())
    )
    it0 = dr.zeros(mi.UInt32, dr.width(L_d))
    out = dr.while_loop(
        (it0, *pack(L_d, L_s, L_amb)), cond, body, labels=labels, label=f"lights_{kind}"
    )
    return unpack(out[1:])
