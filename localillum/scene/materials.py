"""Materials: Mitsuba BSDFs → the local model's k_d, k_s, α and lobe.

One :class:`ShapeMaterial` per shape (design.md §4): the ``phong`` /
``blinnphong`` plugins directly; ``diffuse`` → k_d; ``roughplastic`` /
``plastic`` → k_d and a Blinn-Phong lobe with k_s = F0(η)·specular_reflectance
and α = 2/α_b² − 2 (Walter et al. 2007, α_b clamped to ≥ 0.01; ``plastic`` is
α_b = 0.01); ``roughconductor`` → a k_s lobe with the conductor's F0;
``twosided`` → two-sided. k_d is read per pixel with
``eval_diffuse_reflectance`` (so textures work); k_s, α and the lobe are per
shape. The mapping of each shape is recorded in
:attr:`ShapeMaterial.mapped_from` for reports.

Reflectances are RGB in [0, ∞) (values above 1 are allowed but not energy
conserving); the exponent α is >= 0 and finite. ``lobe`` is ``"phong"``
(max(r·v, 0)^α) or ``"blinn-phong"`` (max(n·h, 0)^α).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..checks import check_rgb, check_scalar
from ..errors import BadInputError
from .surfaces import Surface, surface_of

__all__ = ["ShapeMaterial", "shape_material", "LOBES", "SUPPORTED_BSDFS", "MIN_ROUGHNESS"]

LOBES = ("phong", "blinn-phong")
#: Beckmann roughness below which the Walter mapping is clamped (α_phong ≈ 2·10⁴).
MIN_ROUGHNESS = 0.01

SUPPORTED_BSDFS = (
    "phong",
    "blinnphong",
    "diffuse",
    "roughplastic",
    "plastic",
    "roughconductor",
    "twosided",
)
_BSDF_CLASS = {
    "SmoothDiffuse": "diffuse",
    "RoughPlastic": "roughplastic",
    "SmoothPlastic": "plastic",
    "RoughConductor": "roughconductor",
    "TwoSided": "twosided",
    "TwoSidedBRDF": "twosided",
}


@dataclass
class ShapeMaterial:
    """The local-model material of one shape (k_d is evaluated per pixel)."""

    shape_id: str
    bsdf_id: str
    bsdf_type: str
    lobe: str  # "phong" | "blinn-phong"
    k_s: np.ndarray
    alpha: float
    two_sided: bool
    mapped_from: str
    bsdf: Any = field(repr=False, default=None)  # the mi.BSDF (the twosided inner one if wrapped)
    k_a_texture: Any = field(repr=False, default=None)  # None: k_a = k_d
    k_s_texture: Any = field(repr=False, default=None)  # spatially varying k_s (plugins)
    #: the adapters around the leaf BSDF (mask, normal/bump map, null)
    surface: Surface = field(repr=False, default_factory=Surface)

    def __post_init__(self) -> None:
        owner = f"shape '{self.shape_id}', BSDF '{self.bsdf_id}'"
        self.k_s = check_rgb(owner, "specular_reflectance", self.k_s)
        self.alpha = check_scalar(owner, "exponent", self.alpha)
        if self.lobe not in LOBES:
            raise BadInputError(f"{owner}: lobe = {self.lobe!r} must be one of {', '.join(LOBES)}")
        self.two_sided = bool(self.two_sided)

    @property
    def has_specular(self) -> bool:
        return bool(np.any(self.k_s > 0)) or self.k_s_texture is not None


def _rgb(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _tex_const(tex) -> np.ndarray | None:
    """RGB of a constant texture, None if it varies in space."""
    import mitsuba as mi

    if tex is None:
        return None
    if tex.is_spatially_varying():
        return None
    si = mi.SurfaceInteraction3f()
    return _rgb(np.asarray(tex.eval(si)).reshape(-1))


def _fresnel_f0_dielectric(eta: float) -> float:
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def _walter_alpha(alpha_b: float) -> float:
    """Phong exponent from Beckmann roughness: α_p = 2/α_b² − 2 (Walter et al. 2007)."""
    a = max(float(alpha_b), MIN_ROUGHNESS)
    return max(2.0 / (a * a) - 2.0, 0.0)


def _params(obj) -> dict:
    import mitsuba as mi

    return {k: v for k, v in mi.traverse(obj).items()}


def _scalar(v) -> float:
    return float(np.asarray(v).reshape(-1)[0])


def shape_material(label: str, shape, bsdf, two_sided: bool = False) -> ShapeMaterial:
    """The local-model material of ``shape`` whose BSDF is ``bsdf`` (see module docs).

    Adapters (``twosided``, ``mask``, ``normalmap``, ``bumpmap``, ``null``) are
    unwrapped first (:mod:`localillum.scene.surfaces`); the leaf BSDF is
    mapped, and the adapter chain is kept on :attr:`ShapeMaterial.surface`.
    """
    sid = shape.id() or "shape"
    bid = bsdf.id() or "bsdf"
    surface = surface_of(bsdf, f"{label}: shape '{sid}', BSDF '{bid}'")
    if surface.null:
        m = ShapeMaterial(
            sid,
            bid,
            "null",
            "blinn-phong",
            np.zeros(3),
            1.0,
            False,
            "null → no reflection, as Mitsuba's direct integrator (not a smooth BSDF)",
            surface.leaf,
        )
    else:
        m = _leaf_material(label, shape, surface.leaf, two_sided or surface.two_sided)
    m.surface = surface
    if surface.adapters and not surface.null:
        m.mapped_from = f"{surface.describe().replace('…', m.bsdf_type)}: {m.mapped_from}"
    return m


def _leaf_material(label: str, shape, bsdf, two_sided: bool = False) -> ShapeMaterial:
    sid = shape.id() or "shape"
    bid = bsdf.id() or "bsdf"
    where = f"{label}: shape '{sid}', BSDF '{bid}'"
    if hasattr(bsdf, "is_phong") and hasattr(bsdf, "specular_reflectance"):
        k_s = _tex_const(bsdf.specular_reflectance)
        amb = getattr(bsdf, "ambient_reflectance", None)
        k_a_tex = None if amb is None or amb is bsdf.diffuse_reflectance else amb
        return ShapeMaterial(
            sid,
            bid,
            "phong" if bsdf.is_phong else "blinnphong",
            "phong" if bsdf.is_phong else "blinn-phong",
            np.zeros(3) if k_s is None else k_s,
            float(bsdf.exponent),
            two_sided,
            "exact (plugin)",
            bsdf,
            k_a_tex,
            None if k_s is not None else bsdf.specular_reflectance,
        )
    cls = bsdf.class_name()
    kind = _BSDF_CLASS.get(cls)
    p = _params(bsdf)
    if kind == "twosided":
        inner = [v for v in _nested_bsdfs(bsdf)]
        if not inner:
            raise BadInputError(f"{where}: twosided without a nested BSDF")
        return _leaf_material(label, shape, inner[0], two_sided=True)
    if kind == "diffuse":
        return ShapeMaterial(
            sid,
            bid,
            "diffuse",
            "blinn-phong",
            np.zeros(3),
            1.0,
            two_sided,
            "diffuse → k_d (exact)",
            bsdf,
        )
    if kind in ("roughplastic", "plastic"):
        eta = _scalar(p.get("eta", 1.5)) if "eta" in p else _eta_from_str(bsdf, 1.49)
        spec = _rgb(p["specular_reflectance.value"]) if "specular_reflectance.value" in p else 1.0
        alpha_b = _scalar(p["alpha"]) if "alpha" in p else MIN_ROUGHNESS
        if "alpha_u" in p:
            alpha_b = math.sqrt(_scalar(p["alpha_u"]) * _scalar(p["alpha_v"]))
        k_s = _fresnel_f0_dielectric(eta) * np.broadcast_to(spec, 3).astype(np.float64)
        a = _walter_alpha(alpha_b)
        return ShapeMaterial(
            sid,
            bid,
            kind,
            "blinn-phong",
            k_s,
            a,
            two_sided,
            f"{kind} → k_d + Blinn-Phong (k_s = F0(η={eta:.3g})·spec = {k_s[0]:.3g}, "
            f"α = 2/α_b² − 2 = {a:.3g} from α_b = {alpha_b:.3g})",
            bsdf,
        )
    if kind == "roughconductor":
        eta = _rgb(p["eta.value"]) if "eta.value" in p else np.full(3, 0.2)
        k = _rgb(p["k.value"]) if "k.value" in p else np.full(3, 3.9)
        spec = _rgb(p["specular_reflectance.value"]) if "specular_reflectance.value" in p else 1.0
        f0 = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2) * spec
        alpha_b = _scalar(p["alpha"]) if "alpha" in p else 0.1
        if "alpha_u" in p:
            alpha_b = math.sqrt(_scalar(p["alpha_u"]) * _scalar(p["alpha_v"]))
        a = _walter_alpha(alpha_b)
        return ShapeMaterial(
            sid,
            bid,
            kind,
            "blinn-phong",
            f0,
            a,
            two_sided,
            f"roughconductor → Blinn-Phong lobe (k_s = F0 = {np.round(f0, 3).tolist()}, "
            f"α = {a:.3g} from α_b = {alpha_b:.3g}), k_d = 0",
            bsdf,
        )
    raise BadInputError(
        f"{where}: BSDF type {cls} has no local-model mapping "
        f"(supported: {', '.join(SUPPORTED_BSDFS)})"
    )


def _eta_from_str(bsdf, default: float) -> float:
    m = re.search(r"eta = \[?([0-9.eE+-]+)", str(bsdf))
    return float(m.group(1)) if m else default


def _nested_bsdfs(bsdf) -> list:
    """The BSDF(s) a ``twosided`` wraps (its traversal's child objects)."""
    import mitsuba as mi

    class _Children(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.found = []

        def put(self, name, obj, flags=0):
            if isinstance(obj, mi.BSDF):
                self.found.append(obj)

        def put_value(self, *args):
            pass

        def put_object(self, name, obj, flags=0):
            self.put(name, obj, flags)

    cb = _Children()
    bsdf.traverse(cb)
    return cb.found
