r"""Materials: Mitsuba BSDFs → the local model's k_d, k_s, α and lobe.

One :class:`ShapeMaterial` per shape (docs/design.md §4). k_d is read per pixel
as :math:`k_d = s \odot t(\mathbf x) + o` with ``t`` Mitsuba's
``eval_diffuse_reflectance`` (so textures work), ``s`` = :attr:`kd_scale`
and ``o`` = :attr:`kd_offset` per shape; k_s, α, the lobe and sidedness are
per shape. Three ways to get them (``RenderConfig.materials``):

``mapped`` — the hand rules (every parameter read under Mitsuba 3.9's names,
``mi.traverse`` / the BSDF's printed state for ``distribution`` and
``nonlinear``):

- ``phong`` / ``blinnphong`` (localillum's plugins): exact.
- ``diffuse``: ``reflectance`` → k_d (exact).
- ``roughplastic``: ``diffuse_reflectance`` → k_d; a Blinn-Phong lobe with
  k_s = F0(η)·``specular_reflectance``, F0 = ((η−1)/(η+1))², η =
  ``int_ior``/``ext_ior``, and α = 2/α_b² − 2 from ``alpha`` (Walter et al.
  2007, the Phong exponent whose peak equals the microfacet peak
  1/(πα_b²); α_b clamped to ≥ :data:`MIN_ROUGHNESS`). Not honoured, and
  recorded in :attr:`ShapeMaterial.approximations`: the ``distribution``'s
  shape (GGX tails), Fresnel's rise toward grazing, the diffuse term's
  Fresnel transmission and ``nonlinear`` internal scattering.
- ``plastic``: as ``roughplastic`` with α_b = 0.01 (its delta coating drawn
  as a sharp lobe; recorded: Mitsuba shows no highlight of it from delta
  lights).
- ``roughconductor``: k_d = 0 and a Blinn-Phong lobe with k_s = F0 of the
  complex index (``eta``, ``k`` or ``material``) × ``specular_reflectance``,
  α from ``alpha`` (isotropic) or :math:`\sqrt{\alpha_u\alpha_v}`
  (``alpha_u`` / ``alpha_v``, recorded); a textured roughness or
  reflectance → its mean (recorded).
- ``conductor``, ``dielectric``, ``thindielectric``: delta lobes only, which
  have no response to point, spot or directional lights in Mitsuba either:
  k_d = k_s = 0 is exact there. Under an environment their mirror image is
  the renderer's mirror term (:mod:`localillum.renderer.mirror`, exact for
  the delta reflection); of area lights it is not modelled (recorded).
- ``twosided``: its (front) BSDF, two-sided; ``normalmap`` / ``bumpmap`` /
  ``mask``: the nested BSDF's material, their perturbed normal and opacity
  evaluated per point exactly as Mitsuba does (:mod:`localillum.scene.surfaces`,
  kept on :attr:`ShapeMaterial.surface`); ``null``: no reflection (exact).
- ``blendbsdf`` of ``diffuse`` BSDFs (nested blends too): k_d is its
  ``eval_diffuse_reflectance`` per point, the weight texture evaluated there
  (exact).
- anything else (``principled``, ``principledthin``, other ``blendbsdf``\ s,
  ``roughdielectric``, ``pplastic``, …): no hand rule — fitted (recorded).

``fitted`` — k_d (a per-channel scale of the texture, or a constant where
the BSDF has no diffuse texture), k_s, α and the lobe by least squares of
the local BRDF × cos θ to Mitsuba's ``bsdf.eval``
(:mod:`localillum.scene.fit`, Ngan et al. 2005), for every BSDF Mitsuba
can evaluate; exact materials stay exact. ``--model phong`` /
``blinn-phong`` then use that lobe's own fit. Textured scalar parameters
(``metallic``, ``alpha``, a blend ``weight``, …) are fitted per point
(:attr:`ShapeMaterial.point_fit`, :mod:`localillum.scene.point_fit`).

``auto`` (the default) — per material, the one of the two with the smaller
fit residual (a hand rule that is exact has residual 0). The residual weighs
every lobe as lit; where the scene's light is an environment lit through
k_d only (``--environment sh9`` / ``ambient``: no local lobe sees it),
``lobes_lit=False`` keeps the hand rule wherever there is one: a fit moves
reflectance from k_d into a wide lobe, which that light then drops
(``bsdf_plastic_shiny`` under SH9: fitted ΔE 11.9, the hand rule 5.5), or
which a prefiltered lookup approximates poorly
(:func:`localillum.renderer.lobes_lit`). An anisotropic BSDF keeps its hand
rule (α = √(α_u·α_v)) under any light: both rules are one isotropic lobe,
and the fit's smaller residual made worse images on both anisotropic
documentation scenes (96×72, 4 spp, against 64 spp; hand rule / fit ΔE2000
under ``--environment directional`` with 64 samples:
``bsdf_roughconductor_anisotropic_aluminium`` 4.88 / 5.60,
``bsdf_roughconductor_textured_carbon`` 5.88 / 7.11; under ``prefiltered``
5.94 / 6.28 and 7.96 / 8.38).

Every material records how it was obtained (:attr:`ShapeMaterial.mapped_from`,
:attr:`mode`, :attr:`approximations`, :attr:`fit`; :meth:`report_dict` for
reports). Reflectances are RGB in [0, ∞); α ≥ 0 and finite; ``lobe`` is
``"phong"`` (max(r·v, 0)^α) or ``"blinn-phong"`` (max(n·h, 0)^α).

References
----------
- Walter, B., Marschner, S., Li, H., Torrance, K. (2007). Microfacet models
  for refraction through rough surfaces. *EGSR*, 195–206.
- Ngan, A., Durand, F., Matusik, W. (2005). Experimental analysis of BRDF
  models. *EGSR*, 117–126.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..checks import check_rgb, check_scalar
from ..errors import BadInputError
from ..settings import CHOICES
from . import fit as _fit
from . import point_fit as _point_fits
from .bsdf_tree import children as _children
from .bsdf_tree import printed as _printed
from .bsdf_tree import spatially_varying as _spatially_varying
from .names import location_of
from .names import plugin_name as _registered_plugin_name
from .plugins import PLUGIN_BSDFS
from .source import object_name
from .surfaces import Surface, surface_of

__all__ = [
    "ShapeMaterial",
    "shape_material",
    "scene_materials",
    "plugin_name",
    "LOBES",
    "MATERIAL_MODES",
    "HAND_RULES",
    "MIN_ROUGHNESS",
]

LOBES = ("phong", "blinn-phong")
#: how standard BSDFs become local materials (module docs)
MATERIAL_MODES = CHOICES["materials"]
#: Beckmann roughness below which the Walter mapping is clamped (α_phong ≈ 2·10⁴).
MIN_ROUGHNESS = 0.01

#: Mitsuba 3.9 class name → XML plugin name (messages and reports use the plugin name)
_PLUGIN_OF_CLASS = {
    "SmoothDiffuse": "diffuse",
    "RoughPlastic": "roughplastic",
    "SmoothPlastic": "plastic",
    "RoughConductor": "roughconductor",
    "SmoothConductor": "conductor",
    "SmoothDielectric": "dielectric",
    "RoughDielectric": "roughdielectric",
    "ThinDielectric": "thindielectric",
    "Principled": "principled",
    "PrincipledThin": "principledthin",
    "BlendBSDF": "blendbsdf",
    "TwoSided": "twosided",
    "TwoSidedBRDF": "twosided",
    "NormalMap": "normalmap",
    "BumpMap": "bumpmap",
    "Mask": "mask",
    "MaskBSDF": "mask",
    "Null": "null",
    "PolarizedPlastic": "pplastic",
    "Hair": "hair",
    "Measured": "measured",
    "MeasuredPolarized": "measured_polarized",
    "Polarizer": "polarizer",
    "LinearPolarizer": "polarizer",
    "Retarder": "retarder",
    "LinearRetarder": "retarder",
    "CircularPolarizer": "circular",
}
#: BSDFs with a hand rule (``mapped``); every other one is fitted
HAND_RULES = (
    "phong",
    "blinnphong",
    "diffuse",
    "roughplastic",
    "plastic",
    "roughconductor",
    "conductor",
    "dielectric",
    "thindielectric",
    "twosided",
)
#: wrappers whose nested BSDF carries the material
_WRAPPERS = ("twosided", "normalmap", "bumpmap", "mask")
#: BSDFs whose ``eval_diffuse_reflectance`` is their diffuse texture (k_d scales it)
_TEXTURE_DIFFUSE = ("diffuse", "roughplastic", "plastic", "principled", "principledthin")
#: BSDFs with delta lobes only (black under delta lights, exactly) and their XML parameters
_DELTA_ONLY = {
    "conductor": ("eta", "k", "material", "specular_reflectance"),
    "dielectric": ("int_ior", "ext_ior", "specular_reflectance", "specular_transmittance"),
    "thindielectric": ("int_ior", "ext_ior", "specular_reflectance", "specular_transmittance"),
}
_MIRROR_NOTE = (
    "the mirror image of the environment (envmap, constant) in the delta lobe is rendered "
    "exactly (Mitsuba's bsdf.sample of the delta reflection × the environment along the "
    "mirror direction, occluded when shadows are on: renderer/mirror.py); the mirror image "
    "of area lights is not modelled"
)


def plugin_name(bsdf) -> str:
    """The XML plugin name of a Mitsuba BSDF (``dielectric``, not ``SmoothDielectric``)."""
    if hasattr(bsdf, "is_phong") and hasattr(bsdf, "specular_reflectance"):
        return "phong" if bsdf.is_phong else "blinnphong"
    registered = _registered_plugin_name(bsdf)  # the XML name the scene was written with
    if registered:
        return registered
    cls = bsdf.class_name()
    return _PLUGIN_OF_CLASS.get(cls, cls)


@dataclass
class ShapeMaterial:
    """The local-model material of one shape (k_d = kd_scale·texture + kd_offset per pixel).

    ``mode``: ``"exact"`` (the local model is the BSDF), ``"mapped"`` (a hand
    rule) or ``"fitted"``; ``approximations``: one sentence per thing the
    material does not honour, naming the Mitsuba parameter; ``fit``: the
    :class:`~localillum.scene.fit.MaterialFit` (residuals, both lobes) when
    a fit was made; ``mapped_residual``: the hand rule's residual on the
    same samples (None when not computed).
    """

    shape_id: str
    bsdf_id: str
    bsdf_type: str  # the XML plugin name of the BSDF (inside twosided & co.)
    lobe: str  # "phong" | "blinn-phong"
    k_s: np.ndarray
    exponent: float
    two_sided: bool
    mapped_from: str
    bsdf: Any = field(repr=False, default=None)  # the mi.BSDF (the twosided inner one if wrapped)
    k_a_texture: Any = field(repr=False, default=None)  # None: k_a = k_d
    k_s_texture: Any = field(repr=False, default=None)  # spatially varying k_s (plugins)
    kd_scale: Any = 1.0  # RGB factor of eval_diffuse_reflectance [1]
    kd_offset: Any = 0.0  # RGB constant added to k_d [1]
    mode: str = "mapped"
    approximations: list[str] = field(default_factory=list)
    fit: Any = field(repr=False, default=None)
    mapped_residual: float | None = None
    #: no hand rule: ``mapped`` falls back to the fit
    needs_fit: bool = False
    #: the BSDF has a glossy lobe Mitsuba evaluates (drives ``has_specular`` before a fit)
    glossy: bool = False
    #: the adapters around the leaf BSDF (mask, normal/bump map, null), evaluated
    #: per point by the renderer (:mod:`localillum.scene.surfaces`)
    surface: Surface = field(repr=False, default_factory=Surface)
    #: textured scalar parameters: the fit interpolated per point (:mod:`.point_fit`)
    point_fit: Any = field(repr=False, default=None)
    #: an anisotropic hand rule's Blinn-Phong exponents ``(α_u, α_v)`` from
    #: Mitsuba's ``alpha_u`` / ``alpha_v`` (2/α² − 2 each; α_u along the
    #: shading frame's first tangent), for the lights evaluated per direction;
    #: ``exponent`` (from √(α_u·α_v)) is the lobe wherever one isotropic lobe
    #: is needed (prefiltered environment, mirror term, per-vertex shading).
    #: None: isotropic
    exponent_uv: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        owner = f"{shape_ref(self.shape_id)}, BSDF '{self.bsdf_id}'"
        self.k_s = check_rgb(owner, "specular_reflectance", self.k_s)
        self.kd_scale = check_rgb(owner, "diffuse scale", self.kd_scale)
        self.kd_offset = check_rgb(owner, "diffuse offset", self.kd_offset)
        self.exponent = check_scalar(owner, "exponent", self.exponent)
        if self.lobe not in LOBES:
            raise BadInputError(f"{owner}: lobe = {self.lobe!r} must be one of {', '.join(LOBES)}")
        self.two_sided = bool(self.two_sided)
        self.approximations = list(self.approximations)

    @property
    def has_specular(self) -> bool:
        if self.needs_fit:
            return self.glossy
        if self.point_fit is not None and self.point_fit.has_specular:
            return True
        return bool(np.any(self.k_s > 0)) or self.k_s_texture is not None

    @property
    def kd_zero(self) -> bool:
        """k_d is 0 everywhere (conductors)."""
        return not (np.any(self.kd_scale > 0) or np.any(self.kd_offset > 0))

    def with_lobe(self, lobe: str) -> ShapeMaterial:
        """This material with ``lobe`` forced (``--model phong`` / ``blinn-phong``):
        a fitted material takes that lobe's own fit, any other keeps k_s and α."""
        if self.point_fit is not None and self.point_fit.lobe != lobe:
            # per point the lobe varies: force it there too, whatever the per-material lobe
            out = self if lobe == self.lobe else self.with_lobe_of_fit(lobe)
            return dataclasses.replace(out, point_fit=self.point_fit.with_lobe(lobe))
        if lobe == self.lobe:
            return self
        if self.mode == "fitted" and self.fit is not None:
            return _from_lobe_fit(self, self.fit, lobe)
        # the Phong lobe has no anisotropic form here: its isotropic exponent
        uv = self.exponent_uv if lobe == "blinn-phong" else None
        return dataclasses.replace(self, lobe=lobe, exponent_uv=uv)

    def with_lobe_of_fit(self, lobe: str) -> ShapeMaterial:
        """This fitted material with ``lobe``'s own per-material fit."""
        return _from_lobe_fit(self, self.fit, lobe)

    def report_dict(self) -> dict:
        """What reports show of this material (JSON-ready)."""
        return {
            "shape": self.shape_id,
            "bsdf": self.bsdf_type,
            "bsdf_id": self.bsdf_id,
            "mode": self.mode,
            "mapping": self.mapped_from,
            "lobe": self.lobe,
            "k_d_scale": [float(x) for x in self.kd_scale],
            "k_d_offset": [float(x) for x in self.kd_offset],
            "k_s": [float(x) for x in self.k_s],
            "exponent": float(self.exponent),
            "exponent_uv": None
            if self.exponent_uv is None
            else [float(x) for x in self.exponent_uv],
            "two_sided": self.two_sided,
            "approximations": list(self.approximations),
            "fit": None if self.fit is None else self.fit.report_dict(),
            "mapped_residual": self.mapped_residual,
            "point_fit": None if self.point_fit is None else self.point_fit.report_dict(),
        }


# ----------------------------------------------------------------- reading parameters


def _rgb(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _nested_bsdfs(bsdf) -> list:
    """The BSDF(s) a wrapper (``twosided``, ``blendbsdf``, …) holds, in order."""
    import mitsuba as mi

    return [v for v in _children(bsdf).values() if isinstance(v, mi.BSDF)]


def _texture_rgb(tex) -> tuple[np.ndarray, bool]:
    """``(rgb, varies)``: a constant texture's RGB, or a spatially varying one's mean."""
    import mitsuba as mi

    if tex.is_spatially_varying():
        return np.full(3, float(np.asarray(tex.mean()).reshape(-1)[0])), True
    si = mi.SurfaceInteraction3f()
    return _rgb(np.asarray(tex.eval(si)).reshape(-1)), False


def _scalar(v) -> float:
    return float(np.asarray(v).reshape(-1)[0])


def _param(params, name: str, default: float) -> float:
    return _scalar(params[name]) if name in params.keys() else default


class _Reader:
    """Reads a BSDF's parameters under Mitsuba 3.9's names and collects the
    approximations of the hand rule."""

    def __init__(self, bsdf):
        import mitsuba as mi

        self.bsdf = bsdf
        self.params = mi.traverse(bsdf)
        self.children = _children(bsdf)
        self.notes: list[str] = []

    def rgb(self, name: str, default: float, what: str) -> np.ndarray:
        tex = self.children.get(name)
        if tex is None:
            return np.full(3, float(default))
        value, varies = _texture_rgb(tex)
        if varies:
            self.notes.append(
                f"textured {name}: its mean {value[0]:.4g} is used for {what} (hand rule)"
            )
        return value

    def roughness(self) -> float:
        """α_b of a microfacet BSDF: ``alpha`` (value or texture), else
        :math:`\\sqrt{\\alpha_u\\alpha_v}`."""
        if "alpha" in self.children or "alpha" in self.params.keys():
            if "alpha" in self.children:
                return float(self.rgb("alpha", 0.1, "the roughness α_b")[0])
            return _scalar(self.params["alpha"])
        if "alpha_u" in self.children:
            au = float(self.rgb("alpha_u", 0.1, "the roughness α_u")[0])
            av = float(self.rgb("alpha_v", 0.1, "the roughness α_v")[0])
            ab = math.sqrt(au * av)
            if au != av:
                self.notes.append(
                    f"anisotropic alpha_u = {au:.4g}, alpha_v = {av:.4g}: the anisotropic "
                    "Blinn-Phong lobe for point, spot, area and directional lights; an "
                    f"isotropic lobe with α_b = √(α_u·α_v) = {ab:.4g} for the prefiltered "
                    "environment, the mirror term and per-vertex (Gouraud, flat) shading"
                )
            return ab
        return 0.1

    def distribution(self) -> str:
        d = _printed(self.bsdf, "distribution", "beckmann")
        self.notes.append(
            f"distribution = {d}: the microfacet lobe (with Fresnel and shadowing) is drawn as "
            "a Blinn-Phong lobe of the same peak (Walter 2007); its shape and Fresnel's rise "
            "toward grazing are not represented"
        )
        return d

    def anisotropic_exponents(self) -> tuple[float, float] | None:
        """``(2/α_u² − 2, 2/α_v² − 2)`` where ``alpha_u`` ≠ ``alpha_v`` (their
        means where textured), else None; each α clamped as :meth:`walter`."""
        if "alpha_u" not in self.children:
            return None
        au = float(_texture_rgb(self.children["alpha_u"])[0][0])
        av = float(_texture_rgb(self.children["alpha_v"])[0][0])
        if au == av:
            return None
        return (_walter_exponent(au), _walter_exponent(av))

    def walter(self, alpha_b: float) -> float:
        """Phong exponent α_p = 2/α_b² − 2 (Walter et al. 2007), α_b clamped to
        ≥ :data:`MIN_ROUGHNESS` (noted)."""
        if alpha_b < MIN_ROUGHNESS:
            self.notes.append(
                f"alpha = {alpha_b:.4g} below {MIN_ROUGHNESS}: clamped (α = "
                f"{2 / MIN_ROUGHNESS**2 - 2:.0f})"
            )
        return _walter_exponent(alpha_b)


def _walter_exponent(alpha_b: float) -> float:
    """2/α_b² − 2 with α_b clamped to ≥ :data:`MIN_ROUGHNESS` (Walter et al. 2007)."""
    a = max(float(alpha_b), MIN_ROUGHNESS)
    return max(2.0 / (a * a) - 2.0, 0.0)


def _fresnel_f0_dielectric(eta: float) -> float:
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def _fresnel_f0_conductor(eta: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Normal-incidence reflectance of a conductor, ((η−1)² + k²)/((η+1)² + k²)."""
    return ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)


# ----------------------------------------------------------------- the hand rules


def _unwrap(label: str, bsdf) -> tuple[Any, bool, list[str]]:
    """The BSDF that carries the material, whether it is two-sided, and notes."""
    notes: list[str] = []
    two_sided = False
    for _ in range(16):  # wrappers nest (twosided(normalmap(...)))
        kind = plugin_name(bsdf)
        if kind not in _WRAPPERS:
            return bsdf, two_sided, notes
        inner = _nested_bsdfs(bsdf)
        if not inner:
            raise BadInputError(
                f"{label}: {object_name('BSDF', bsdf)}: {kind} without a nested BSDF"
            )
        if kind == "twosided":
            two_sided = True
            if len(inner) > 1 and inner[1] is not inner[0] and str(inner[1]) != str(inner[0]):
                notes.append(
                    f"twosided with a different back BSDF ({plugin_name(inner[1])}): the front "
                    "side's material is used on both sides"
                )
        elif kind in ("normalmap", "bumpmap"):
            pass  # the perturbed normal is evaluated per point (scene.surfaces), exactly
        elif kind == "mask":
            pass  # so is the opacity
        bsdf = inner[0]
    raise BadInputError(f"{label}: {object_name('BSDF', bsdf)}: wrappers nested too deeply")


def _has_texture_diffuse(bsdf) -> bool:
    """k_d can be a scale of this BSDF's ``eval_diffuse_reflectance`` (module docs)."""
    kind = plugin_name(bsdf)
    if kind in _TEXTURE_DIFFUSE or kind in PLUGIN_BSDFS:
        return True
    if kind in _WRAPPERS:
        inner = _nested_bsdfs(bsdf)
        return bool(inner) and _has_texture_diffuse(inner[0])
    if kind == "blendbsdf":
        inner = _nested_bsdfs(bsdf)
        return len(inner) == 2 and all(_has_texture_diffuse(b) for b in inner)
    return False


def _lambertian_blend(bsdf) -> bool:
    """A ``blendbsdf`` whose BSDFs are ``diffuse`` or such blends: Lambertian
    everywhere, its albedo Mitsuba's ``eval_diffuse_reflectance`` (the
    weighted sum of the nested reflectances, the weight texture — bitmap,
    checkerboard, face or vertex ``mesh_attribute`` — evaluated at each
    shading point), so k_d = that, exactly."""
    inner = _nested_bsdfs(bsdf)
    return len(inner) == 2 and all(
        plugin_name(b) == "diffuse" or (plugin_name(b) == "blendbsdf" and _lambertian_blend(b))
        for b in inner
    )


def _mesh_attributes(obj) -> list[str]:
    """The ``mesh_attribute`` textures below ``obj`` (their attribute names)."""
    import mitsuba as mi

    out = []
    for child in _children(obj).values():
        if isinstance(child, mi.Texture) and child.class_name() == "MeshAttribute":
            m = re.search(r'\bname = "([^"]*)"', str(child))
            out.append(repr(m.group(1) if m else child.id() or "?"))
        elif isinstance(child, mi.BSDF):
            out += _mesh_attributes(child)
    return out


def _anisotropic(bsdf) -> bool:
    import mitsuba as mi

    return bool(int(bsdf.flags()) & int(mi.BSDFFlags.Anisotropic))


def _glossy(bsdf) -> bool:
    import mitsuba as mi

    return bool(int(bsdf.flags()) & int(mi.BSDFFlags.Glossy))


def shape_key(shape) -> str:
    """How materials name their shape: its id, else where it is written
    (``at scene.xml:12``: the file's name and the line), else ``shape``."""
    if shape.id():
        return shape.id()
    file, _, line = location_of(shape).rpartition(":")
    return f"at {Path(file).name}:{line}" if file else "shape"


def shape_ref(key: str) -> str:
    """A :func:`shape_key` in a sentence: ``shape 'ball'`` or ``shape at scene.xml:12``."""
    return f"shape {key}" if key.startswith("at ") else f"shape '{key}'"


def instance_material(shape) -> ShapeMaterial:
    """The entry of an ``instance`` itself: never hit (hits report the shapes
    of its ``shapegroup``, which have their own materials), black."""
    return ShapeMaterial(
        shape_key(shape), "none", "instance", "blinn-phong", np.zeros(3), 1.0, False,
        "instance → its shapegroup's shapes and materials (the instance itself is never hit)",
        None, mode="exact", kd_scale=0.0,
    )  # fmt: skip


def shape_material(label: str, shape, bsdf, two_sided: bool = False) -> ShapeMaterial:
    """The ``mapped`` material of ``shape`` whose BSDF is ``bsdf`` (module docs).

    BSDFs without a hand rule get a placeholder (``needs_fit``) that
    :func:`scene_materials` replaces by the fit.
    """
    sid = shape_key(shape)
    surface = surface_of(bsdf, f"{label}: {object_name('BSDF', bsdf)}")
    if surface.null:
        return ShapeMaterial(
            sid, bsdf.id() or "bsdf", "null", "blinn-phong", np.zeros(3), 1.0, False,
            "null → no reflection, as Mitsuba's direct integrator (not a smooth BSDF)",
            surface.leaf, mode="exact", kd_scale=0.0, surface=surface,
        )  # fmt: skip
    m = _wrapped_material(label, shape, bsdf, two_sided)
    m.surface = surface
    if surface.adapters:
        m.mapped_from = f"{surface.describe().replace('…', m.bsdf_type)}: {m.mapped_from}"
    return m


def _wrapped_material(label: str, shape, bsdf, two_sided: bool = False) -> ShapeMaterial:
    sid = shape_key(shape)
    inner, wrapped_two, notes = _unwrap(label, bsdf)
    two_sided = two_sided or wrapped_two
    bid = inner.id() or bsdf.id() or "bsdf"
    kind = plugin_name(inner)

    def make(lobe, k_s, exponent, mapped_from, mode="mapped", **kw):
        return ShapeMaterial(
            sid, bid, kind, lobe, k_s, exponent, two_sided, mapped_from, inner,
            mode=mode, approximations=notes + kw.pop("extra", []), **kw,
        )  # fmt: skip

    if kind in PLUGIN_BSDFS:
        k_s, ks_varies = _texture_rgb(inner.specular_reflectance)
        amb = getattr(inner, "ambient_reflectance", None)
        k_a_tex = None if amb is None or amb is inner.diffuse_reflectance else amb
        return make(
            "phong" if inner.is_phong else "blinn-phong",
            np.zeros(3) if ks_varies else k_s,
            float(inner.exponent),
            "exact (plugin)",
            mode="exact",
            k_a_texture=k_a_tex,
            k_s_texture=inner.specular_reflectance if ks_varies else None,
        )
    if kind == "diffuse":
        return make("blinn-phong", np.zeros(3), 1.0, "diffuse → k_d (exact)", mode="exact")
    if kind == "blendbsdf" and _lambertian_blend(inner):
        return make(
            "blinn-phong",
            np.zeros(3),
            1.0,
            "blendbsdf of diffuse BSDFs → k_d = its eval_diffuse_reflectance per point, "
            "the weight texture evaluated there (exact)",
            mode="exact",
        )
    if kind in _DELTA_ONLY:
        names = ", ".join(_DELTA_ONLY[kind])
        return make(
            "blinn-phong",
            np.zeros(3),
            1.0,
            f"{kind} → black under point/spot/directional lights (exact: delta lobes only)",
            mode="exact",
            kd_scale=0.0,
            extra=[f"{kind}'s {names} shape only its delta lobes: {_MIRROR_NOTE}"]
            + _transmission_notes(inner),
        )
    if kind in ("roughplastic", "plastic"):
        r = _Reader(inner)
        eta = _param(r.params, "eta", 1.49)
        spec = r.rgb("specular_reflectance", 1.0, "k_s")
        r.rgb("diffuse_reflectance", 0.5, "k_d")  # per pixel; read for the textured note only
        r.notes = [n for n in r.notes if not n.startswith("textured diffuse_reflectance")]
        nonlinear = _printed(inner, "nonlinear", "0") in ("1", "true")
        r.notes.append(
            f"nonlinear = {'true' if nonlinear else 'false'}: the diffuse term's Fresnel "
            "transmission and internal scattering"
            + (" k_d/(1 − k_d·F_dr)" if nonlinear else "")
            + " are taken as 1 (k_d = diffuse_reflectance)"
        )
        if kind == "plastic":
            alpha_b = MIN_ROUGHNESS
            r.notes.append(
                "plastic's delta coating is drawn as a Blinn-Phong lobe of α_b = 0.01: Mitsuba "
                "shows it from no point/spot/directional light (fitted: k_s = 0, exact); "
                + _MIRROR_NOTE
            )
        else:
            r.distribution()
            alpha_b = r.roughness()
        k_s = _fresnel_f0_dielectric(eta) * spec
        a = r.walter(alpha_b)
        return make(
            "blinn-phong",
            k_s,
            a,
            f"{kind} → k_d + Blinn-Phong (k_s = F0(η={eta:.4g})·spec = "
            f"{np.round(k_s, 4).tolist()}, α = 2/α_b² − 2 = {a:.4g} from α_b = {alpha_b:.4g})",
            extra=r.notes,
            glossy=True,
        )
    if kind == "roughconductor":
        r = _Reader(inner)
        eta = r.rgb("eta", 0.0, "the Fresnel F0")
        k = r.rgb("k", 1.0, "the Fresnel F0")
        spec = r.rgb("specular_reflectance", 1.0, "k_s")
        f0 = _fresnel_f0_conductor(eta, k) * spec
        r.distribution()
        alpha_b = r.roughness()
        a = r.walter(alpha_b)
        uv = r.anisotropic_exponents()
        lobe = f"α = {a:.4g} from α_b = {alpha_b:.4g}"
        if uv is not None:
            lobe = f"anisotropic α_u, α_v = {uv[0]:.4g}, {uv[1]:.4g} ({lobe} where isotropic)"
        return make(
            "blinn-phong",
            f0,
            a,
            f"roughconductor → Blinn-Phong lobe (k_s = F0 = {np.round(f0, 4).tolist()}, "
            f"{lobe}), k_d = 0",
            extra=r.notes,
            kd_scale=0.0,
            glossy=True,
            exponent_uv=uv,
        )
    # no hand rule: the fit gives the material (scene_materials)
    return make(
        "blinn-phong",
        np.zeros(3),
        1.0,
        f"{kind}: no hand rule (fitted)",
        kd_scale=1.0 if _has_texture_diffuse(inner) else 0.0,
        needs_fit=True,
        glossy=_glossy(inner),
    )


# ----------------------------------------------------------------- fitted materials


#: the measured error of a smooth dielectric's local material under an
#: environment (tools/delta_environment.py on the documentation envmap scenes,
#: 120×90, default configuration, against a 256-spp Mitsuba direct reference)
_DIELECTRIC_MEASURED = (
    "measured under an environment (documentation scenes glass, thin glass, diamond): "
    "ΔE2000 4.6 / 4.6 / 4.3 vs Mitsuba direct with the environment's Fresnel mirror "
    "reflection (6.4 / 7.1 / 7.5 without it); Mitsuba direct shows no transmission through "
    "these closed meshes (the transmitted ray meets the object), and adding the environment "
    "along the transmitted direction unoccluded (a thin-surface approximation) would raise "
    "ΔE2000 to 17 / 21 / 9 (measured with the tool's earlier version, at 2ab24ef)"
)


def _transmission_notes(bsdf) -> list[str]:
    import mitsuba as mi

    if not int(bsdf.flags()) & int(mi.BSDFFlags.Transmission):
        return []
    note = (
        f"{plugin_name(bsdf)} transmits light (specular_transmittance, the far side's "
        "light): only its reflection is modelled"
    )
    if plugin_name(bsdf) in ("dielectric", "thindielectric"):
        note += f"; {_DIELECTRIC_MEASURED}"
    return [note]


def _fit_notes(bsdf, point_fit=None) -> list[str]:
    """What a fit cannot honour, from the BSDF's lobes and parameters
    (``point_fit``: the textured parameters fitted per point, if any)."""
    import mitsuba as mi

    kind = plugin_name(bsdf)
    flags = int(bsdf.flags())
    notes = []
    if flags & int(mi.BSDFFlags.DeltaReflection):
        notes.append(f"{kind} has a delta reflection lobe: {_MIRROR_NOTE}")
    notes += _transmission_notes(bsdf)
    if flags & int(mi.BSDFFlags.Anisotropic):
        notes.append(f"{kind} is anisotropic: fitted by one isotropic lobe")
    tabled = [] if point_fit is None else [a.name for a in point_fit.axes]
    attrs = [] if point_fit is None else _point_fits.attribute_names(point_fit.axes)
    if point_fit is not None:
        notes.append(point_fit.describe())
    if len(_mesh_attributes(bsdf)) > len(attrs):
        notes.append(
            f"{kind}'s mesh_attribute texture(s) {', '.join(_mesh_attributes(bsdf))} are read "
            "per point only through the diffuse texture; the fit of k_s, α and the k_d scale "
            "samples the BSDF off the mesh, where they are 0"
        )
    if _spatially_varying(bsdf) and not _only_tabled(bsdf, tabled):
        notes.append(
            "textured parameters"
            + (f" other than {', '.join(tabled)}" if tabled else "")
            + ": k_d is a scale of the diffuse texture; k_s and α are "
            "one value per material (per node), fitted over the texture"
        )
    if kind in ("roughplastic", "plastic") and _printed(bsdf, "nonlinear", "0") in ("1", "true"):
        if _spatially_varying(bsdf):
            notes.append("nonlinear = true with a texture: k_d is a linear scale of it")
    return notes


def _only_tabled(bsdf, tabled: list[str]) -> bool:
    """Every spatially varying texture of ``bsdf`` is a per-point axis."""
    import mitsuba as mi

    for name, child in _children(bsdf).items():
        if isinstance(child, mi.Texture) and child.is_spatially_varying() and name not in tabled:
            return False
        if isinstance(child, mi.BSDF) and _spatially_varying(child):
            return False
    return True


def _lobe_params(fit, lobe: str, basis: str) -> dict:
    lf = fit.lobes[lobe]
    k_d = np.asarray(lf.k_d, np.float64)
    return dict(
        lobe=lobe,
        k_s=np.asarray(lf.k_s, np.float64),
        exponent=float(lf.exponent),
        kd_scale=k_d if basis == "texture" else np.zeros(3),
        kd_offset=np.zeros(3) if basis == "texture" else k_d,
    )


def _from_lobe_fit(base: ShapeMaterial, fit, lobe: str) -> ShapeMaterial:
    p = _lobe_params(fit, lobe, fit.diffuse_basis)
    lf = fit.lobes[lobe]
    basis = "k_d = scale·texture" if fit.diffuse_basis == "texture" else "k_d constant"
    return dataclasses.replace(
        base,
        mode="fitted",
        fit=fit,
        needs_fit=False,
        k_a_texture=None,
        k_s_texture=None,
        exponent_uv=None,  # a fitted lobe is isotropic
        mapped_from=(
            f"{base.bsdf_type} fitted → {lobe} (k_d = {np.round(lf.k_d, 4).tolist()} "
            f"[{basis}], k_s = {np.round(lf.k_s, 4).tolist()}, α = {lf.exponent:.4g}; "
            f"residual {lf.residual:.4f})"
        ),
        **p,
    )


def fitted_material(
    label: str, m: ShapeMaterial, use_cache: bool = True, grid: tuple | None = None
) -> ShapeMaterial:
    """``m``'s BSDF fitted (module docs), with the hand rule's residual when it
    has one; ``grid``: the direction-pair grid (None: the fit's default)."""
    bsdf = m.bsdf
    basis = "texture" if _has_texture_diffuse(bsdf) else "constant"
    varying = _spatially_varying(bsdf)
    mapped = None
    if not m.needs_fit:
        mapped = (m.kd_scale if basis == "texture" else m.kd_offset, m.k_s, m.exponent, m.lobe)
    try:
        fit = _fit.fit_bsdf(
            bsdf, diffuse_basis=basis, spatially_varying=varying, use_cache=use_cache,
            mapped=mapped, anisotropic=_anisotropic(bsdf), grid=grid,
        )  # fmt: skip
    except RuntimeError as e:  # Mitsuba could not evaluate it
        raise BadInputError(
            f"{label}: {object_name('BSDF', bsdf)} ({m.bsdf_type}): Mitsuba's eval failed, "
            f"so it has no local meaning: {' '.join(str(e).split())}"
        ) from None
    out = _from_lobe_fit(m, fit, fit.best)
    lf = fit.lobes[fit.best]
    pf, pf_notes = _point_fit(label, m, basis, use_cache)
    notes = [n for n in m.approximations if not _is_rule_note(n)]
    notes += _fit_notes(bsdf, pf) + pf_notes
    if lf.residual > 0:
        notes.append(
            f"{m.bsdf_type} is approximated by k_d and a {fit.best} lobe fitted to its eval: "
            f"residual {lf.residual:.3g} (relative RMS of cube roots; 0 = exact)"
        )
    if m.needs_fit:
        notes.insert(0, f"{m.bsdf_type}: no hand rule; fitted")
    return dataclasses.replace(
        out, approximations=notes, mapped_residual=fit.mapped_residual, point_fit=pf
    )


def _point_fit(label: str, m: ShapeMaterial, basis: str, use_cache: bool):
    """The per-point fit of ``m``'s BSDF where it has textured scalar parameters."""
    try:
        return _point_fits.build_point_fit(
            m.bsdf, plugin_name(m.bsdf), diffuse_basis=basis,
            anisotropic=_anisotropic(m.bsdf), use_cache=use_cache,
        )  # fmt: skip
    except RuntimeError as e:  # Mitsuba could not rebuild or evaluate a node
        raise BadInputError(
            f"{label}: {object_name('BSDF', m.bsdf)} ({m.bsdf_type}): the per-point fit "
            f"failed: {' '.join(str(e).split())}"
        ) from None


def _is_rule_note(note: str) -> bool:
    """Notes about a hand rule's simplifications (not true of a fit)."""
    return note.startswith(
        ("distribution = ", "nonlinear = ", "plastic's delta coating", "alpha = ", "textured ")
    ) or ("α_b = √" in note)


def scene_materials(
    loaded, mode: str = "auto", use_cache: bool = True, *, lobes_lit: bool = True
) -> list[ShapeMaterial]:
    """The materials of ``loaded`` (one per shape) under ``mode`` (module docs),
    computed once per scene and mode (``loaded.caches``; fits also on disk).
    ``lobes_lit`` False: every light is seen through k_d only, and ``auto``
    keeps the hand rules (module docs)."""
    if mode not in MATERIAL_MODES:
        raise BadInputError(f"--materials {mode!r}: choose one of {', '.join(MATERIAL_MODES)}")
    if mode != "auto":
        lobes_lit = True  # only auto's choice depends on the light
    cache = loaded.caches.setdefault("materials", {})
    if (mode, lobes_lit) in cache:
        return cache[mode, lobes_lit]
    fits = loaded.caches.setdefault("material_fits", {})
    out = []
    for m in loaded.materials:
        if m.mode == "exact" or (mode == "mapped" and not m.needs_fit):
            out.append(m)
            continue
        key = id(m.bsdf)
        if key not in fits:
            fits[key] = (m.bsdf, fitted_material(loaded.label, m, use_cache))
        f = dataclasses.replace(fits[key][1], shape_id=m.shape_id, two_sided=m.two_sided)
        fitted = f.fit.residual if f.point_fit is None else f.point_fit.mean_residual
        rule_wins = not lobes_lit or _anisotropic(m.bsdf) or (f.mapped_residual or 0.0) <= fitted
        if mode == "auto" and not m.needs_fit and rule_wins:
            out.append(dataclasses.replace(m, mapped_residual=f.mapped_residual, fit=f.fit))
            continue
        out.append(f)
    cache[mode, lobes_lit] = out
    return out
