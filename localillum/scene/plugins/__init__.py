r"""Mitsuba plugins for the lecture's materials and lights (docs/design.md §3–§5).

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

One class per module, as Mitsuba's Python plugins are written:
:mod:`.lobe` (``phong``, ``blinnphong``), :mod:`.attenuated_point`,
:mod:`.attenuated_spot` (their shared part in :mod:`.delta_light`), the
parameter parsing in :mod:`.params`. A Mitsuba plugin class derives from one
variant's ``mi.BSDF`` / ``mi.Emitter``, so the classes there are templates:
:func:`register` makes, per variant, a subclass of that variant's base with
the template's methods (:func:`_bind`) and ``m``, the variant's namespace.
"""

from __future__ import annotations

import importlib
import re

from ...errors import BadInputError
from .attenuated_point import AttenuatedPointEmitter
from .attenuated_spot import NO_CONE_CUTOFF, AttenuatedSpotEmitter
from .lobe import LOBE_PROBABILITY_FLOOR, BlinnPhongBSDF, PhongBSDF

__all__ = [
    "BSDF_PLUGINS",
    "EMITTER_PLUGINS",
    "LOBE_PROBABILITY_FLOOR",
    "NO_CONE_CUTOFF",
    "register",
    "registered_variants",
    "plugin_classes",
    "PLUGIN_BSDFS",
    "unwrap_plugin_error",
]

#: BSDF plugin names and whether each uses the Phong (True) or Blinn-Phong lobe.
BSDF_PLUGINS = {"phong": True, "blinnphong": False}
#: the registered BSDF plugins' names (the one list every stage reads)
PLUGIN_BSDFS = tuple(BSDF_PLUGINS)

#: Emitter plugin names.
EMITTER_PLUGINS = ("attenuated_point", "attenuated_spot")

#: plugin name -> its class template
_TEMPLATES = {
    "phong": PhongBSDF,
    "blinnphong": BlinnPhongBSDF,
    "attenuated_point": AttenuatedPointEmitter,
    "attenuated_spot": AttenuatedSpotEmitter,
}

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
    classes = {name: _bind(_TEMPLATES[name], m.BSDF, m) for name in BSDF_PLUGINS}
    classes.update({name: _bind(_TEMPLATES[name], m.Emitter, m) for name in EMITTER_PLUGINS})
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


def _bind(template: type, base: type, m: _VariantNamespace) -> type:
    """A subclass of the variant's ``base`` (``m.BSDF``, ``m.Emitter``) with the
    methods of ``template`` and of its template bases, and ``m`` as a class
    attribute.

    Mitsuba's Python plugins derive from a variant's class, and its bindings
    allow one base class only: the template's methods are copied onto a class
    made per variant (named as the template, so ``to_string`` and reports
    say ``PhongBSDF``). The templates call each other's methods by class
    (``AttenuatedEmitter._make_opaque(self)``), never with ``super()``.
    """
    namespace: dict = {}
    for klass in reversed(template.__mro__[:-1]):  # object last: not copied
        namespace.update(
            (k, v) for k, v in vars(klass).items() if k not in ("__dict__", "__weakref__")
        )
    namespace["m"] = m
    return type(template.__name__, (base,), namespace)
