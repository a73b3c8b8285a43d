r"""The ``phong`` and ``blinnphong`` BSDFs (docs/design.md §4):

- ``phong``: f = k_d/π + k_s·(α+2)/(2π)·max(r·v, 0)^α (Phong 1975, Lewis 1994);
- ``blinnphong``: f = k_d/π + k_s·(α+8)/(8π)·max(n·h, 0)^α (Blinn 1977).

Evaluated in the local shading frame: ``n = (0, 0, 1)``, ``v = wi`` (toward
the viewer), ``l = wo`` (toward the light). ``eval`` returns f·cos θ_o,
one-sided. The sampler mixes cosine-weighted hemisphere sampling of the
diffuse term with sampling of the specular lobe; ``pdf`` is the mixture
density (see :mod:`localillum.scene.plugins`).
"""

from __future__ import annotations

import drjit as dr

from ...shading.kernels import (
    clamped_power,
    energy_brdf,
    finite_or_zero,
    half_vector,
    reflect,
)
from .params import get_float, get_texture, plugin_owner, to_float

__all__ = ["LOBE_PROBABILITY_FLOOR", "LobeBSDF", "PhongBSDF", "BlinnPhongBSDF", "lobe_fraction"]

#: Smallest probability of either sampling strategy when both terms are
#: non-zero, so the mixture pdf is positive wherever f·cos θ_o > 0 (the
#: diffuse strategy covers the whole hemisphere, also for α = 0 where the
#: lobe is constant).
LOBE_PROBABILITY_FLOOR = 0.1

#: 1/(2π), the lobe sampler's normalization
INV_TWO_PI = 0.5 * dr.inv_pi


def lobe_fraction(m, k_d, k_s, exponent, has_diffuse: bool, has_glossy: bool, is_phong: bool):
    """Probability of the lobe strategy (the other one is cosine sampling).

    Both components: the luminance ratio k_s/(k_d + k_s), clamped to
    [floor, 1 − floor] (0 where k_s = 0). Glossy component alone: 1,
    except for the α = 0 Phong lobe, which is constant over the whole
    hemisphere (beyond the cap around r that the lobe sampler covers).
    """
    if not has_glossy:
        return m.Float(0.0)
    if not has_diffuse:
        if is_phong:
            return dr.select(exponent == 0, 1 - LOBE_PROBABILITY_FLOOR, m.Float(1.0))
        return m.Float(1.0)
    w_d = m.luminance(k_d)
    w_s = m.luminance(k_s)
    total = w_d + w_s
    ratio = w_s * dr.rcp(dr.select(total > 0, total, 1))
    clamped = dr.clip(ratio, LOBE_PROBABILITY_FLOOR, 1 - LOBE_PROBABILITY_FLOOR)
    return dr.select(w_s > 0, clamped, 0.0)


class LobeBSDF:
    """Shared implementation of ``phong`` and ``blinnphong`` (a template: the
    registered class derives from the variant's ``mi.BSDF``; ``m`` is its variant)."""

    m = None

    PLUGIN = ""
    IS_PHONG = True

    def __init__(self, props):
        m = self.m
        m.BSDF.__init__(self, props)
        owner = plugin_owner(self.PLUGIN, props)
        self.is_phong = self.IS_PHONG
        self.lobe = "phong" if self.IS_PHONG else "blinn-phong"
        self.diffuse_reflectance, _ = get_texture(m, props, owner, "diffuse_reflectance", 0.5)
        self.specular_reflectance, _ = get_texture(m, props, owner, "specular_reflectance", 0.2)
        if "ambient_reflectance" in props:
            self.ambient_reflectance, _ = get_texture(m, props, owner, "ambient_reflectance", 0.5)
        else:
            self.ambient_reflectance = self.diffuse_reflectance
        self.exponent = get_float(props, owner, "exponent", 30.0)
        self.m_exponent = m.Float(self.exponent)
        dr.make_opaque(self.m_exponent)
        diffuse_flags = m.BSDFFlags.DiffuseReflection | m.BSDFFlags.FrontSide
        glossy_flags = m.BSDFFlags.GlossyReflection | m.BSDFFlags.FrontSide
        self.m_components = [diffuse_flags, glossy_flags]
        self.m_flags = diffuse_flags | glossy_flags

    # -- helpers -------------------------------------------------------

    def _enabled(self, ctx) -> tuple[bool, bool]:
        m = self.m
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
        m = self.m
        n = m.Vector3f(0, 0, 1)
        f_d, f_s = energy_brdf(n, wo, wi, k_d, k_s, self.m_exponent, self.IS_PHONG)
        f = f_d if has_diffuse else 0.0
        if has_glossy:
            f = f + f_s
        active = active & (wi.z > 0) & (wo.z > 0)
        value = finite_or_zero(f * dr.maximum(wo.z, 0))
        return dr.select(active, value, 0)

    def _lobe_pdf(self, wi, wo):
        """Solid-angle density of the lobe sampler [1/sr]."""
        m = self.m
        exponent = self.m_exponent
        norm = (exponent + 1) * INV_TWO_PI
        if self.IS_PHONG:
            c = dr.dot(reflect(wi, m.Vector3f(0, 0, 1)), wo)
            return dr.select(c > 0, finite_or_zero(norm * clamped_power(c, exponent)), 0)
        h = half_vector(wo, wi)
        c = h.z
        pdf_h = dr.select(c > 0, norm * clamped_power(c, exponent), 0)
        dot_oh = dr.abs(dr.dot(wo, h))
        ok = dot_oh > 0
        return dr.select(ok, finite_or_zero(pdf_h * dr.rcp(4 * dr.select(ok, dot_oh, 1))), 0)

    def _lobe_sample(self, wi, sample2):
        """A direction from the lobe sampler (cos^α around the axis)."""
        m = self.m
        exponent = self.m_exponent
        cos_t = dr.exp2(dr.log2(sample2.x) * dr.rcp(exponent + 1))
        sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
        sin_p, cos_p = dr.sincos(2 * dr.pi * sample2.y)
        local = m.Vector3f(sin_t * cos_p, sin_t * sin_p, cos_t)
        if self.IS_PHONG:
            axis = reflect(wi, m.Vector3f(0, 0, 1))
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
        return lobe_fraction(
            self.m, k_d, k_s, self.m_exponent, has_diffuse, has_glossy, self.IS_PHONG
        )

    # -- mi.BSDF interface --------------------------------------------

    def sample(self, ctx, si, sample1, sample2, active=True):
        m = self.m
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
        bs.eta = m.Float(1.0)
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
        m = self.m
        has_diffuse, has_glossy = self._enabled(ctx)
        if not (has_diffuse or has_glossy):
            return m.Color3f(0)
        k_d, k_s = self._coefficients(si, active)
        return self._value(si.wi, wo, k_d, k_s, has_diffuse, has_glossy, m.Bool(active))

    def pdf(self, ctx, si, wo, active=True):
        m = self.m
        has_diffuse, has_glossy = self._enabled(ctx)
        if not (has_diffuse or has_glossy):
            return m.Float(0.0)
        k_d, k_s = self._coefficients(si, active)
        p_s = self._fraction(k_d, k_s, has_diffuse, has_glossy)
        return self._pdf(si.wi, wo, p_s, has_glossy, m.Bool(active))

    def eval_pdf(self, ctx, si, wo, active=True):
        m = self.m
        has_diffuse, has_glossy = self._enabled(ctx)
        if not (has_diffuse or has_glossy):
            return m.Color3f(0), m.Float(0.0)
        k_d, k_s = self._coefficients(si, active)
        p_s = self._fraction(k_d, k_s, has_diffuse, has_glossy)
        active = m.Bool(active)
        value = self._value(si.wi, wo, k_d, k_s, has_diffuse, has_glossy, active)
        return value, self._pdf(si.wi, wo, p_s, has_glossy, active)

    def eval_diffuse_reflectance(self, si, active=True):
        return self.diffuse_reflectance.eval(si, active)

    def traverse(self, callback):
        differentiable = +self.m.ParamFlags.Differentiable
        callback.put("diffuse_reflectance", self.diffuse_reflectance, differentiable)
        callback.put("specular_reflectance", self.specular_reflectance, differentiable)
        if self.ambient_reflectance is not self.diffuse_reflectance:
            non_differentiable = +self.m.ParamFlags.NonDifferentiable
            callback.put("ambient_reflectance", self.ambient_reflectance, non_differentiable)
        callback.put("exponent", self.m_exponent, differentiable)

    def parameters_changed(self, keys=()):
        m = self.m
        self.exponent = to_float(self.m_exponent)
        dr.make_opaque(self.m_exponent)
        m.BSDF.parameters_changed(self, keys)

    def to_string(self):
        return (
            f"{type(self).__name__}[\n"
            f"  diffuse_reflectance = {self.diffuse_reflectance},\n"
            f"  specular_reflectance = {self.specular_reflectance},\n"
            f"  exponent = {self.exponent}\n]"
        )


class PhongBSDF(LobeBSDF):
    r"""``phong``: f = k_d/π + k_s·(α+2)/(2π)·max(r·v, 0)^α (Phong 1975, Lewis 1994)."""

    PLUGIN = "phong"
    IS_PHONG = True


class BlinnPhongBSDF(LobeBSDF):
    r"""``blinnphong``: f = k_d/π + k_s·(α+8)/(8π)·max(n·h, 0)^α (Blinn 1977)."""

    PLUGIN = "blinnphong"
    IS_PHONG = False
