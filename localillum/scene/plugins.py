r"""Mitsuba plugins for the lecture's materials and lights (design.md §3–§5).

:func:`register` registers, for the active Mitsuba variant, four Python
plugins that the scene language can name:

========================  =======  ==============================================
plugin                    kind     Mitsuba renders it as
========================  =======  ==============================================
``phong``                 BSDF     f = k_d/π + k_s·(α+2)/(2π)·max(r·v, 0)^α
``blinnphong``            BSDF     f = k_d/π + k_s·(α+8)/(8π)·max(n·h, 0)^α
``attenuated_point``      emitter  I / (a + b·d + c·d²)
``attenuated_spot``       emitter  I·s(θ) / (a + b·d + c·d²)
========================  =======  ==============================================

The formulas are those of :mod:`localillum.shading.kernels` (the plugins call
the same kernels), so Mitsuba's ``direct`` integrator with these plugins and
delta lights equals localillum's local model per pixel to float precision
(≤ 1e-4 relative; the BSDFs work in the local frame, the renderer in world
space, so the last bits may differ).

BSDFs (Phong 1975, Blinn 1977, energy normalization after Lewis 1994 and
Lafortune & Willems 1994) are evaluated in the local shading frame: ``n =
(0, 0, 1)``, ``v = wi`` (toward the viewer), ``l = wo`` (toward the light),
``r`` the mirror of ``wo`` about ``n`` and ``h = (wo + wi)/|wo + wi|``.
``eval`` returns f·cos θ_o, one-sided like Mitsuba's ``diffuse``: 0 unless
cos θ_i > 0 and cos θ_o > 0 (wrap in ``twosided`` for two-sided shading).
The sampler mixes cosine-weighted hemisphere sampling of the diffuse term
with sampling of the specular lobe (Lafortune & Willems 1994 for Phong, the
cos^α half-vector distribution for Blinn-Phong; Walter et al. 2007 for the
half-vector Jacobian 1/(4|wo·h|)); ``pdf`` is the full mixture density.

Emitters are delta position lights with the lecture's distance attenuation
1/(a + b·d + c·d²), ``d`` the distance [m] (so ``(0, 0, 1)`` is Mitsuba's
``point``), and for the spot the OpenGL falloff s(θ) = max(cos θ, 0)^e inside
the cutoff, 0 outside, and 1 everywhere for a cutoff of exactly 180°.

Every parameter is validated on construction; a bad value raises
:class:`~localillum.errors.BadInputError` naming the plugin, its id, the
parameter and the value. Mitsuba wraps exceptions raised in a plugin
constructor in a ``RuntimeError`` (with a traceback in the message);
:func:`unwrap_plugin_error` recovers the one-line :class:`BadInputError`.

Besides the Mitsuba-typed members used when rendering (and exposed through
``mi.traverse``), each plugin stores its parsed parameters as plain Python
attributes, so localillum's scene loader reads them without rendering:

- BSDFs: ``diffuse_reflectance``, ``specular_reflectance``,
  ``ambient_reflectance`` (``mi.Texture``), ``exponent`` (float), ``lobe``
  (``"phong"`` / ``"blinn-phong"``), ``is_phong``.
- ``attenuated_point``: ``position`` (``ScalarPoint3f``), ``intensity``
  (``mi.Texture``), ``intensity_rgb``, ``ambient_rgb`` (3-tuples),
  ``constant_attenuation``, ``linear_attenuation``, ``quadratic_attenuation``.
- ``attenuated_spot``: the same plus ``to_world`` and ``to_local`` (its
  inverse, ``ScalarAffineTransform4f``), ``direction`` (world axis, unit
  ``ScalarVector3f``), ``cutoff_angle`` [deg], ``cos_cutoff`` (the float the
  cone test compares with; -1 without a cone), ``has_cone`` and ``exponent``.
  Under a non-uniform scale or shear the cone is the image of a circular one
  in the light's local frame, not a circular cone about ``direction``: use
  ``to_local`` for cos θ to match the plugin.

Units: intensity ``I`` [W/sr], distances [m], angles [deg]; the light term
``E = I·att·s`` is the irradiance on a surface facing the light [W/m²].
``intensity`` and ``ambient`` are read as Mitsuba reads an emitter's
``intensity`` (``get_emissive_texture``): in RGB variants ``<float>`` and
``<rgb>`` give that RGB, while ``<spectrum value="x">`` is a flat spectrum
that becomes a D65-balanced colour (x·(1.20, 0.95, 0.91)), exactly as for
Mitsuba's own ``point``; ``intensity_rgb`` holds the values used.
"""

from __future__ import annotations

import importlib
import math
import re

import drjit as dr
import numpy as np

from ..checks import check_rgb, check_scalar, check_vec3
from ..errors import BadInputError
from ..shading.kernels import (
    attenuation,
    clamped_power,
    energy_brdf,
    finite_or_zero,
    half_vector,
    point_light_geometry,
    reflect,
    safe_normalize,
    spot_falloff_cosine,
)

__all__ = [
    "BSDF_PLUGINS",
    "EMITTER_PLUGINS",
    "LOBE_PROBABILITY_FLOOR",
    "NO_CONE_CUTOFF",
    "register",
    "registered_variants",
    "plugin_classes",
    "unwrap_plugin_error",
]

#: BSDF plugin names and whether each uses the Phong (True) or Blinn-Phong lobe.
BSDF_PLUGINS = {"phong": True, "blinnphong": False}

#: Emitter plugin names.
EMITTER_PLUGINS = ("attenuated_point", "attenuated_spot")

#: Smallest probability of either sampling strategy when both terms are
#: non-zero, so the mixture pdf is positive wherever f·cos θ_o > 0 (the
#: diffuse strategy covers the whole hemisphere, also for α = 0 where the
#: lobe is constant).
LOBE_PROBABILITY_FLOOR = 0.1

#: ``cutoff_angle`` that means "no cone" (OpenGL's ``GL_SPOT_CUTOFF = 180``).
NO_CONE_CUTOFF = 180.0

# Variant name -> {plugin name: class}, filled by register().
_REGISTERED: dict[str, dict[str, type]] = {}


def registered_variants() -> tuple[str, ...]:
    """The Mitsuba variants for which :func:`register` has run."""
    return tuple(_REGISTERED)


def plugin_classes(variant: str | None = None) -> dict[str, type]:
    """The plugin classes registered for ``variant`` (default: the active one).

    Use them for ``isinstance`` checks on loaded scene objects.
    """
    import mitsuba as mi

    variant = variant or mi.variant()
    if variant not in _REGISTERED:
        raise BadInputError(
            f"localillum's Mitsuba plugins are not registered for variant {variant!r}; "
            "call localillum.variant.set_variant() first"
        )
    return dict(_REGISTERED[variant])


_WRAPPED = re.compile(r"BadInputError: (.+?)\s*$", re.S)


def unwrap_plugin_error(exc: BaseException) -> BadInputError | None:
    """The :class:`BadInputError` that a Mitsuba loading error wraps, or ``None``.

    ``mi.load_file`` / ``mi.load_dict`` turn an exception raised in a plugin
    constructor into ``RuntimeError("[parser.cpp] At ...: failed to
    instantiate ... Traceback ... BadInputError: <message>")``. This returns
    ``BadInputError(<message>)`` (prefixed with Mitsuba's location, e.g. the
    file and line) so the command line can print one clear line.
    """
    if isinstance(exc, BadInputError):
        return exc
    text = str(exc)
    match = _WRAPPED.search(text)
    if match is None:
        return None
    where = re.match(r"\s*(?:\[[^\]]*\]\s*)?At ([^:]+(?::\d+)?[^:]*):", text)
    message = match.group(1).strip().splitlines()[-1].strip()
    return BadInputError(f"{where.group(1).strip()}: {message}" if where else message)


def register() -> None:
    """Register ``phong``, ``blinnphong``, ``attenuated_point`` and
    ``attenuated_spot`` for the active Mitsuba variant.

    Idempotent: a variant is registered once (per process). The classes are
    built per variant (``mi.BSDF`` and friends depend on it).

    Raises
    ------
    BadInputError
        No Mitsuba variant is set.
    """
    import mitsuba as mi

    variant = mi.variant()
    if variant is None:
        raise BadInputError("no Mitsuba variant is set; call localillum.variant.set_variant()")
    if variant in _REGISTERED:
        return
    m = _VariantNamespace(mi, variant)
    classes = _make_classes(m)
    for name in BSDF_PLUGINS:
        m.register_bsdf(name, classes[name])
    for name in EMITTER_PLUGINS:
        m.register_emitter(name, classes[name])
    _REGISTERED[variant] = classes


class _VariantNamespace:
    """Attributes of one Mitsuba variant module (``mitsuba.llvm_ad_rgb`` …).

    Binds the plugin classes to the variant they were registered for, not to
    whatever variant is active when a method runs. The variant-independent
    flag enums (``BSDFFlags``, ``ParamFlags``, ``EmitterFlags``) live in the
    top-level module; scalar variants name ``ScalarPoint3f`` as ``Point3f``.
    """

    def __init__(self, mi, variant: str) -> None:
        self._module = importlib.import_module(f"mitsuba.{variant}")
        self._mi = mi
        self._variant = variant

    def __getattr__(self, name: str):
        if hasattr(self._module, name):
            value = getattr(self._module, name)
        elif name.endswith("Flags"):
            value = getattr(self._mi, name)
        elif name.startswith("Scalar") and self._variant.startswith("scalar"):
            value = getattr(self._module, name[len("Scalar") :])  # scalar: Scalar* = *
        else:
            raise AttributeError(f"Mitsuba variant {self._variant} has no {name!r}")
        setattr(self, name, value)
        return value


# ---------------------------------------------------------------------------
# Parameter parsing (plain Python, on construction)
# ---------------------------------------------------------------------------


def _owner(plugin: str, props) -> str:
    """``plugin 'id'`` (or just the plugin name) for error messages."""
    ident = props.id()
    return f"{plugin} '{ident}'" if ident else plugin


def _get_float(
    props, owner: str, name: str, default: float, *, minimum: float | None = 0.0
) -> float:
    """A finite float parameter >= ``minimum`` (None: no bound)."""
    value = props.get(name, default)
    if isinstance(value, bool):
        raise BadInputError(f"{owner}: parameter '{name}' = {value!r} is not a number")
    return check_scalar(owner, name, value, minimum=minimum)


def _flatten3(value) -> np.ndarray:
    """Three floats from a Dr.Jit colour/vector (scalar or width-1 JIT)."""
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _constant_rgb(m, texture) -> np.ndarray:
    """RGB of a texture that does not vary in space (evaluated once)."""
    si = dr.zeros(m.SurfaceInteraction3f)
    si.uv = m.Point2f(0.5, 0.5)
    return _flatten3(texture.eval(si))


def _get_texture(m, props, owner: str, name: str, default: float, *, emissive: bool = False):
    """A texture parameter (float, rgb, spectrum or nested texture) and its RGB.

    Uniform textures are checked to be finite and non-negative; the RGB is
    ``None`` for spatially varying ones (whose mean is checked finite).
    """
    getter = props.get_emissive_texture if emissive else props.get_texture
    try:
        texture = getter(name, float(default))
    except RuntimeError as e:
        raise BadInputError(
            f"{owner}: parameter '{name}' is not a valid spectrum or texture: {e}"
        ) from None
    if texture.is_spatially_varying():
        mean = _scalar(texture.mean())
        if not math.isfinite(mean):
            raise BadInputError(
                f"{owner}: parameter '{name}' (a texture) has a non-finite mean {mean}"
            )
        return texture, None
    rgb = check_rgb(owner, name, _constant_rgb(m, texture))
    return texture, rgb


def _get_transform(props, owner: str, name: str) -> np.ndarray | None:
    """A finite, invertible 4×4 matrix (float64), or ``None`` when absent."""
    if name not in props:
        return None
    value = props.get(name)
    try:
        matrix = np.array(value.matrix, dtype=np.float64)
    except (AttributeError, TypeError, ValueError):
        raise BadInputError(f"{owner}: parameter '{name}' = {value!r} is not a transform") from None
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise BadInputError(f"{owner}: parameter '{name}' = {matrix.tolist()} is not finite")
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-12:
        raise BadInputError(f"{owner}: parameter '{name}' = {matrix.tolist()} is not invertible")
    return matrix


def _attenuations(props, owner: str) -> tuple[float, float, float]:
    """``(a, b, c)``: finite, >= 0, not all zero."""
    a = _get_float(props, owner, "constant_attenuation", 0.0)
    b = _get_float(props, owner, "linear_attenuation", 0.0)
    c = _get_float(props, owner, "quadratic_attenuation", 1.0)
    if a == b == c == 0.0:
        raise BadInputError(
            f"{owner}: parameters 'constant_attenuation', 'linear_attenuation', "
            "'quadratic_attenuation' = (0, 0, 0) divide by zero; at least one must be > 0"
        )
    return a, b, c


def _zeros(cls):
    """A zero-initialized Mitsuba record (``dr.zeros`` fails for some in scalar variants)."""
    try:
        return dr.zeros(cls)
    except RuntimeError:
        return cls()


def _scalar(x) -> float:
    """A Python float from a Mitsuba scalar or a width-1 JIT array."""
    return float(x[0]) if hasattr(x, "__len__") else float(x)


def _rgb_tuple(x) -> tuple[float, float, float]:
    return tuple(float(c) for c in _flatten3(x))


# ---------------------------------------------------------------------------
# Plugin classes (built per variant)
# ---------------------------------------------------------------------------


def _make_classes(m) -> dict[str, type]:
    """Define the four plugin classes for the variant module ``m``."""
    Float, Vector3f = m.Float, m.Vector3f
    diffuse_flags = m.BSDFFlags.DiffuseReflection | m.BSDFFlags.FrontSide
    glossy_flags = m.BSDFFlags.GlossyReflection | m.BSDFFlags.FrontSide
    differentiable = +m.ParamFlags.Differentiable
    non_differentiable = +m.ParamFlags.NonDifferentiable
    inv_two_pi = 0.5 * dr.inv_pi
    # Scalar variants store the emitter itself in DirectionSample3f.emitter.
    emitter_ptr = getattr(m._module, "EmitterPtr", None)

    def lobe_fraction(k_d, k_s, alpha, has_diffuse: bool, has_glossy: bool, is_phong: bool):
        """Probability of the lobe strategy (the other one is cosine sampling).

        Both components: the luminance ratio k_s/(k_d + k_s), clamped to
        [floor, 1 − floor] (0 where k_s = 0). Glossy component alone: 1,
        except for the α = 0 Phong lobe, which is constant over the whole
        hemisphere (beyond the cap around r that the lobe sampler covers).
        """
        if not has_glossy:
            return Float(0.0)
        if not has_diffuse:
            if is_phong:
                return dr.select(alpha == 0, 1 - LOBE_PROBABILITY_FLOOR, Float(1.0))
            return Float(1.0)
        w_d = m.luminance(k_d)
        w_s = m.luminance(k_s)
        total = w_d + w_s
        ratio = w_s * dr.rcp(dr.select(total > 0, total, 1))
        clamped = dr.clip(ratio, LOBE_PROBABILITY_FLOOR, 1 - LOBE_PROBABILITY_FLOOR)
        return dr.select(w_s > 0, clamped, 0.0)

    class _LocalBSDF(m.BSDF):
        """Shared implementation of ``phong`` and ``blinnphong``."""

        PLUGIN = ""
        IS_PHONG = True

        def __init__(self, props):
            m.BSDF.__init__(self, props)
            owner = _owner(self.PLUGIN, props)
            self.is_phong = self.IS_PHONG
            self.lobe = "phong" if self.IS_PHONG else "blinn-phong"
            self.diffuse_reflectance, _ = _get_texture(m, props, owner, "diffuse_reflectance", 0.5)
            self.specular_reflectance, _ = _get_texture(
                m, props, owner, "specular_reflectance", 0.2
            )
            if "ambient_reflectance" in props:
                self.ambient_reflectance, _ = _get_texture(
                    m, props, owner, "ambient_reflectance", 0.5
                )
            else:
                self.ambient_reflectance = self.diffuse_reflectance
            self.exponent = _get_float(props, owner, "exponent", 30.0)
            self.m_alpha = Float(self.exponent)
            dr.make_opaque(self.m_alpha)
            self.m_components = [diffuse_flags, glossy_flags]
            self.m_flags = diffuse_flags | glossy_flags

        # -- helpers -------------------------------------------------------

        def _enabled(self, ctx) -> tuple[bool, bool]:
            return (
                ctx.is_enabled(m.BSDFFlags.DiffuseReflection, 0),
                ctx.is_enabled(m.BSDFFlags.GlossyReflection, 1),
            )

        def _coefficients(self, si, active):
            return (
                self.diffuse_reflectance.eval(si, active),
                self.specular_reflectance.eval(si, active),
            )

        def _value(self, wi, wo, k_d, k_s, has_diffuse, has_glossy, active):
            """f·cos θ_o, 0 unless both directions are above the horizon."""
            n = Vector3f(0, 0, 1)
            f_d, f_s = energy_brdf(n, wo, wi, k_d, k_s, self.m_alpha, self.IS_PHONG)
            f = f_d if has_diffuse else 0.0
            if has_glossy:
                f = f + f_s
            active = active & (wi.z > 0) & (wo.z > 0)
            value = finite_or_zero(f * dr.maximum(wo.z, 0))
            return dr.select(active, value, 0)

        def _lobe_pdf(self, wi, wo):
            """Solid-angle density of the lobe sampler [1/sr]."""
            alpha = self.m_alpha
            norm = (alpha + 1) * inv_two_pi
            if self.IS_PHONG:
                c = dr.dot(reflect(wi, Vector3f(0, 0, 1)), wo)
                return dr.select(c > 0, finite_or_zero(norm * clamped_power(c, alpha)), 0)
            h = half_vector(wo, wi)
            c = h.z
            pdf_h = dr.select(c > 0, norm * clamped_power(c, alpha), 0)
            dot_oh = dr.abs(dr.dot(wo, h))
            ok = dot_oh > 0
            return dr.select(ok, finite_or_zero(pdf_h * dr.rcp(4 * dr.select(ok, dot_oh, 1))), 0)

        def _lobe_sample(self, wi, sample2):
            """A direction from the lobe sampler (cos^α around the axis)."""
            alpha = self.m_alpha
            cos_t = dr.exp2(dr.log2(sample2.x) * dr.rcp(alpha + 1))
            sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
            sin_p, cos_p = dr.sincos(2 * dr.pi * sample2.y)
            local = Vector3f(sin_t * cos_p, sin_t * sin_p, cos_t)
            if self.IS_PHONG:
                axis = reflect(wi, Vector3f(0, 0, 1))
                return m.Frame3f(axis).to_world(local)
            return reflect(wi, local)

        def _pdf(self, wi, wo, p_s, has_glossy, active):
            """Mixture density of the two strategies [1/sr]; 0 unless both
            directions are above the horizon (where ``sample`` returns 0)."""
            pdf = (1 - p_s) * (dr.maximum(wo.z, 0) * dr.inv_pi)
            if has_glossy:  # else p_s = 0
                pdf = pdf + p_s * self._lobe_pdf(wi, wo)
            active = active & (wi.z > 0) & (wo.z > 0)
            return dr.select(active, finite_or_zero(pdf), 0)

        def _fraction(self, k_d, k_s, has_diffuse, has_glossy):
            return lobe_fraction(k_d, k_s, self.m_alpha, has_diffuse, has_glossy, self.IS_PHONG)

        # -- mi.BSDF interface --------------------------------------------

        def sample(self, ctx, si, sample1, sample2, active=True):
            has_diffuse, has_glossy = self._enabled(ctx)
            wi = si.wi
            active = m.Bool(active) & (wi.z > 0)
            bs = dr.zeros(m.BSDFSample3f)
            if not (has_diffuse or has_glossy):
                return bs, m.Color3f(0)
            k_d, k_s = self._coefficients(si, active)
            p_s = self._fraction(k_d, k_s, has_diffuse, has_glossy)
            pick_lobe = sample1 < p_s
            wo = dr.select(
                pick_lobe,
                self._lobe_sample(wi, sample2),
                m.warp.square_to_cosine_hemisphere(sample2),
            )
            valid = active & (wo.z > 0)
            value = self._value(wi, wo, k_d, k_s, has_diffuse, has_glossy, valid)
            pdf = self._pdf(wi, wo, p_s, has_glossy, valid)
            bs.wo = wo
            bs.pdf = pdf
            bs.eta = Float(1.0)
            # The sampled component (not the strategy: with the glossy
            # component alone, cosine-sampled directions are glossy too).
            glossy = pick_lobe if has_diffuse else m.Bool(True)
            bs.sampled_type = dr.select(
                glossy,
                m.UInt32(+m.BSDFFlags.GlossyReflection),
                m.UInt32(+m.BSDFFlags.DiffuseReflection),
            )
            bs.sampled_component = dr.select(glossy, m.UInt32(1), m.UInt32(0))
            ok = valid & (pdf > 0)
            weight = finite_or_zero(value * dr.rcp(dr.select(ok, pdf, 1)))
            return bs, dr.select(ok, weight, 0)

        def eval(self, ctx, si, wo, active=True):
            has_diffuse, has_glossy = self._enabled(ctx)
            if not (has_diffuse or has_glossy):
                return m.Color3f(0)
            k_d, k_s = self._coefficients(si, active)
            return self._value(si.wi, wo, k_d, k_s, has_diffuse, has_glossy, m.Bool(active))

        def pdf(self, ctx, si, wo, active=True):
            has_diffuse, has_glossy = self._enabled(ctx)
            if not (has_diffuse or has_glossy):
                return Float(0.0)
            k_d, k_s = self._coefficients(si, active)
            p_s = self._fraction(k_d, k_s, has_diffuse, has_glossy)
            return self._pdf(si.wi, wo, p_s, has_glossy, m.Bool(active))

        def eval_pdf(self, ctx, si, wo, active=True):
            has_diffuse, has_glossy = self._enabled(ctx)
            if not (has_diffuse or has_glossy):
                return m.Color3f(0), Float(0.0)
            k_d, k_s = self._coefficients(si, active)
            p_s = self._fraction(k_d, k_s, has_diffuse, has_glossy)
            active = m.Bool(active)
            value = self._value(si.wi, wo, k_d, k_s, has_diffuse, has_glossy, active)
            return value, self._pdf(si.wi, wo, p_s, has_glossy, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self.diffuse_reflectance.eval(si, active)

        def traverse(self, callback):
            callback.put("diffuse_reflectance", self.diffuse_reflectance, differentiable)
            callback.put("specular_reflectance", self.specular_reflectance, differentiable)
            if self.ambient_reflectance is not self.diffuse_reflectance:
                callback.put("ambient_reflectance", self.ambient_reflectance, non_differentiable)
            callback.put("exponent", self.m_alpha, differentiable)

        def parameters_changed(self, keys=()):
            self.exponent = _scalar(self.m_alpha)
            dr.make_opaque(self.m_alpha)
            m.BSDF.parameters_changed(self, keys)

        def to_string(self):
            return (
                f"{type(self).__name__}[\n"
                f"  diffuse_reflectance = {self.diffuse_reflectance},\n"
                f"  specular_reflectance = {self.specular_reflectance},\n"
                f"  exponent = {self.exponent}\n]"
            )

    class PhongBSDF(_LocalBSDF):
        r"""``phong``: f = k_d/π + k_s·(α+2)/(2π)·max(r·v, 0)^α (Phong 1975, Lewis 1994)."""

        PLUGIN = "phong"
        IS_PHONG = True

    class BlinnPhongBSDF(_LocalBSDF):
        r"""``blinnphong``: f = k_d/π + k_s·(α+8)/(8π)·max(n·h, 0)^α (Blinn 1977)."""

        PLUGIN = "blinnphong"
        IS_PHONG = False

    class _AttenuatedEmitter(m.Emitter):
        """Shared implementation of the two delta position lights."""

        PLUGIN = ""

        def _init_common(self, props, owner: str) -> None:
            self.intensity, rgb = _get_texture(m, props, owner, "intensity", 1.0, emissive=True)
            if rgb is None:
                raise BadInputError(
                    f"{owner}: parameter 'intensity' cannot be spatially varying (a texture)"
                )
            self.intensity_rgb = tuple(float(x) for x in rgb)
            _, ambient = _get_texture(m, props, owner, "ambient", 0.0, emissive=True)
            if ambient is None:
                raise BadInputError(
                    f"{owner}: parameter 'ambient' cannot be spatially varying (a texture)"
                )
            self.ambient_rgb = tuple(float(x) for x in ambient)
            self.m_ambient = m.Color3f(*self.ambient_rgb)
            a, b, c = _attenuations(props, owner)
            self.constant_attenuation, self.linear_attenuation, self.quadratic_attenuation = a, b, c
            self.m_constant = Float(a)
            self.m_linear = Float(b)
            self.m_quadratic = Float(c)
            self.m_flags = +m.EmitterFlags.DeltaPosition
            self._make_opaque()

        def _make_opaque(self) -> None:
            dr.make_opaque(self.m_position, self.m_constant, self.m_linear, self.m_quadratic)

        def _sync_common(self) -> None:
            self.constant_attenuation = _scalar(self.m_constant)
            self.linear_attenuation = _scalar(self.m_linear)
            self.quadratic_attenuation = _scalar(self.m_quadratic)
            self.ambient_rgb = _rgb_tuple(self.m_ambient)
            self.intensity_rgb = _rgb_tuple(_constant_rgb(m, self.intensity))

        def _falloff(self, d_world):
            """Angular factor toward the world direction ``d_world`` (from the light)."""
            return 1.0

        def _light_term(self, it, l, d, active):
            """I·att(d)·s [W/m² on a surface facing the light]."""
            si = dr.zeros(m.SurfaceInteraction3f)
            si.wavelengths = it.wavelengths
            I = self.intensity.eval(si, active)
            att = attenuation(d, self.m_constant, self.m_linear, self.m_quadratic)
            E = I * (att * self._falloff(-l))
            return dr.select(active & (d > 0), finite_or_zero(E), 0)

        def sample_direction(self, it, sample, active=True):
            l, d = point_light_geometry(it.p, self.m_position)
            l = m.Vector3f(l)
            ds = _zeros(m.DirectionSample3f)
            ds.p = m.Point3f(self.m_position)
            ds.n = m.Normal3f(0)
            ds.uv = m.Point2f(0)
            ds.time = it.time
            ds.pdf = Float(1.0)
            ds.delta = m.Bool(True)
            ds.emitter = emitter_ptr(self) if emitter_ptr is not None else self
            ds.d = l
            ds.dist = d
            return ds, self._light_term(it, l, d, m.Bool(active))

        def eval_direction(self, it, ds, active=True):
            return self._light_term(it, ds.d, ds.dist, m.Bool(active))

        def pdf_direction(self, it, ds, active=True):
            return Float(0.0)

        def eval(self, si, active=True):
            return m.Color3f(0)

        def sample_position(self, time, sample, active=True):
            ps = _zeros(m.PositionSample3f)
            ps.p = m.Point3f(self.m_position)
            ps.n = m.Normal3f(0)
            ps.uv = m.Point2f(0.5)
            ps.time = time
            ps.pdf = Float(1.0)
            ps.delta = m.Bool(True)
            return ps, Float(1.0)

        def _ray_direction(self, sample3):
            """World direction and weight factor (falloff / pdf) of an emitted ray."""
            d = m.warp.square_to_uniform_sphere(sample3)
            return d, Float(4 * math.pi)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            d, factor = self._ray_direction(sample3)
            ray = m.Ray3f(m.Point3f(self.m_position), d)
            ray.time = time
            si = dr.zeros(m.SurfaceInteraction3f)
            weight = self.intensity.eval(si, active) * factor
            return ray, dr.select(m.Bool(active), finite_or_zero(weight), 0)

        def bbox(self):
            return m.ScalarBoundingBox3f(m.ScalarPoint3f(self.position))

        def _traverse_common(self, callback) -> None:
            callback.put("intensity", self.intensity, differentiable)
            callback.put("constant_attenuation", self.m_constant, non_differentiable)
            callback.put("linear_attenuation", self.m_linear, non_differentiable)
            callback.put("quadratic_attenuation", self.m_quadratic, non_differentiable)
            callback.put("ambient", self.m_ambient, non_differentiable)

    class AttenuatedPointEmitter(_AttenuatedEmitter):
        r"""``attenuated_point``: E = I / (a + b·d + c·d²) (lecture; OpenGL 2.1 §2.14.1).

        ``sample_ray`` (used by particle tracing only) weights rays by 4π·I:
        exact for the inverse-square law (0, 0, 1), which transport itself
        produces; other attenuations have no ray-space counterpart.
        """

        PLUGIN = "attenuated_point"

        def __init__(self, props):
            m.Emitter.__init__(self, props)
            owner = _owner(self.PLUGIN, props)
            matrix = _get_transform(props, owner, "to_world")
            if "position" in props:
                if matrix is not None:
                    raise BadInputError(
                        f"{owner}: give only one of the parameters 'position' and 'to_world'"
                    )
                position = check_vec3(owner, "position", list(props.get("position")))
            elif matrix is not None:
                position = matrix[:3, 3] / matrix[3, 3]
            else:
                position = np.zeros(3)
            self.position = m.ScalarPoint3f(*(float(x) for x in position))
            self.m_position = m.Point3f(self.position)
            self._init_common(props, owner)

        def traverse(self, callback):
            callback.put("position", self.m_position, differentiable)
            self._traverse_common(callback)

        def parameters_changed(self, keys=()):
            self.position = m.ScalarPoint3f(*_flatten3(self.m_position))
            self._sync_common()
            self._make_opaque()
            m.Emitter.parameters_changed(self, keys)

        def to_string(self):
            return (
                f"AttenuatedPointEmitter[position={list(self.position)}, "
                f"intensity={self.intensity_rgb}, attenuation=({self.constant_attenuation}, "
                f"{self.linear_attenuation}, {self.quadratic_attenuation})]"
            )

    class AttenuatedSpotEmitter(_AttenuatedEmitter):
        r"""``attenuated_spot``: E = I·s(θ) / (a + b·d + c·d²) (lecture; OpenGL 2.1 §2.14.1).

        s(θ) = max(cos θ, 0)^e where cos θ >= cos(cutoff), 0 outside; 1 for
        a cutoff of exactly 180° (OpenGL). θ is measured from the light's
        local +z axis: cos θ is the z component of the normalized
        ``to_world⁻¹·(−d)`` (as Mitsuba's ``spot``).
        """

        PLUGIN = "attenuated_spot"

        def __init__(self, props):
            m.Emitter.__init__(self, props)
            owner = _owner(self.PLUGIN, props)
            matrix = _get_transform(props, owner, "to_world")
            if matrix is None:
                matrix = np.eye(4)
            cutoff = _get_float(props, owner, "cutoff_angle", NO_CONE_CUTOFF)
            if not (cutoff <= 90.0 or cutoff == NO_CONE_CUTOFF):
                raise BadInputError(
                    f"{owner}: parameter 'cutoff_angle' = {cutoff} must be in [0°, 90°] "
                    "or exactly 180° (no cone), as OpenGL"
                )
            self.cutoff_angle = cutoff
            self.has_cone = cutoff != NO_CONE_CUTOFF
            self.cos_cutoff = math.cos(math.radians(cutoff)) if self.has_cone else -1.0
            self.exponent = _get_float(props, owner, "exponent", 0.0)
            self._set_transform(
                m.ScalarAffineTransform4f(np.ascontiguousarray(matrix, dtype=np.float32))
            )
            self.m_exponent = Float(self.exponent)
            self._init_common(props, owner)

        def _set_transform(self, to_world) -> None:
            self.to_world = to_world
            self.to_local = to_world.inverse()
            self.position = to_world @ m.ScalarPoint3f(0, 0, 0)
            self.direction = dr.normalize(to_world @ m.ScalarVector3f(0, 0, 1))
            self.m_to_world = m.AffineTransform4f(to_world)
            self.m_to_local = m.AffineTransform4f(self.to_local)
            self.m_position = m.Point3f(self.position)

        def _make_opaque(self) -> None:
            _AttenuatedEmitter._make_opaque(self)
            dr.make_opaque(self.m_exponent)

        def _falloff(self, d_world):
            # Vector3f: a Point3f (as p_light − p is typed) would be translated.
            local = safe_normalize(self.m_to_local @ m.Vector3f(d_world))
            return spot_falloff_cosine(local.z, self.cos_cutoff, self.m_exponent, self.has_cone)

        def _ray_direction(self, sample3):
            if not self.has_cone:
                return AttenuatedPointEmitter._ray_direction(self, sample3)
            local = m.warp.square_to_uniform_cone(sample3, self.cos_cutoff)
            pdf = m.warp.square_to_uniform_cone_pdf(local, self.cos_cutoff)
            s = spot_falloff_cosine(local.z, self.cos_cutoff, self.m_exponent, True)
            d = safe_normalize(self.m_to_world @ m.Vector3f(local))
            return d, finite_or_zero(s * dr.rcp(pdf))

        def traverse(self, callback):
            callback.put("to_world", self.m_to_world, non_differentiable)
            callback.put("exponent", self.m_exponent, non_differentiable)
            self._traverse_common(callback)

        def parameters_changed(self, keys=()):
            matrix = np.array(self.m_to_world.matrix, dtype=np.float32).reshape(4, 4)
            self._set_transform(m.ScalarAffineTransform4f(np.ascontiguousarray(matrix)))
            self.exponent = _scalar(self.m_exponent)
            self._sync_common()
            self._make_opaque()
            m.Emitter.parameters_changed(self, keys)

        def to_string(self):
            return (
                f"AttenuatedSpotEmitter[position={list(self.position)}, "
                f"direction={list(self.direction)}, intensity={self.intensity_rgb}, "
                f"cutoff_angle={self.cutoff_angle}, exponent={self.exponent}, "
                f"attenuation=({self.constant_attenuation}, {self.linear_attenuation}, "
                f"{self.quadratic_attenuation})]"
            )

    return {
        "phong": PhongBSDF,
        "blinnphong": BlinnPhongBSDF,
        "attenuated_point": AttenuatedPointEmitter,
        "attenuated_spot": AttenuatedSpotEmitter,
    }
