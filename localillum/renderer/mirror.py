r"""The environment's mirror reflection in delta-reflection lobes.

A smooth conductor, a smooth dielectric's or thin dielectric's reflection,
``plastic``'s coating — any BSDF whose ``flags`` have ``DeltaReflection``,
also inside ``blendbsdf`` / ``twosided`` / ``mask`` — reflects the
environment along one direction: the mirror direction
:math:`\mathbf r = 2(\mathbf n\cdot\mathbf v)\mathbf n - \mathbf v` about the
shading normal. No point, spot or directional light is ever seen in it (the
local model's k_s = 0 for these lobes is exact for them), but under an
environment (``envmap``, ``constant``) it is the material's whole look. The
classic local answer is a reflection-map lookup along r (Blinn & Newell
1976); here it is exact for the delta lobe:

.. math::

    L_\text{mirror}(\mathbf v) = W(\mathbf v)\; L_\text{env}(\mathbf r)\; V(\mathbf r)

with :math:`W` Mitsuba's own ``bsdf.sample`` restricted to ``DeltaReflection``
(``weight × pdf``: the weight evaluates Fresnel — conductor's complex index,
dielectric's real one, thin dielectric's multiple reflections, plastic's
coating — and a textured ``specular_reflectance`` at the point, the pdf is
the probability with which a ``blendbsdf`` or ``mask`` picks the delta
branch, so the product is the branch's expected contribution),
:math:`L_\text{env}` Mitsuba's ``emitter.eval`` of every infinite emitter of
the scene along r [W/(m²·sr)] and :math:`V` a visibility ray from the point
along r when shadows are on (1 without shadows: the reflection is then
unoccluded). That is exactly the term Mitsuba ``direct``'s BSDF sampling adds
for a delta lobe under an environment (MIS gives a delta lobe's sample the
full weight).

A compound BSDF (``blendbsdf``, ``mask``, ``twosided`` of them) chooses its
branch from the first sample; the term probes :data:`PROBES` values of it in
turn and keeps, per point, the first that samples a delta reflection (exact
for one delta-reflection branch, the usual case; a blend of *two* delta
BSDFs gets the first branch found only). Plain delta BSDFs are probed once.

The term is evaluated per fragment in every shading mode (it is
view-dependent, as a reflection-map lookup is) and in every
``--environment`` mode (``ambient``, ``sh9``, ``prefiltered``,
``directional``): how the environment's *diffuse and glossy* light is
approximated is that setting; the mirror image is ``envmap.eval`` along r in
all of them. It goes to the ``specular`` layer, so the per-light breakdown
counts it in the environment's share.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..shading import kernels as K

__all__ = [
    "PROBES",
    "PLAIN_DELTA_BSDFS",
    "MirrorEmitters",
    "mirror_emitters",
    "mirror_reflection",
    "coat_lobes",
    "prefiltered_allowed",
]

#: first-sample values probed in turn for a compound BSDF's delta branch: the
#: midpoints of 8 strata of [0, 1), 0.5 first (a branch picked with
#: probability ≥ 1/8 is always found)
PROBES = (0.5, 0.0625, 0.1875, 0.3125, 0.4375, 0.5625, 0.6875, 0.8125, 0.9375)
#: Mitsuba classes whose ``sample`` restricted to ``DeltaReflection`` does not
#: depend on the first sample (probed once)
PLAIN_DELTA_BSDFS = ("SmoothConductor", "SmoothDielectric", "ThinDielectric", "SmoothPlastic")


@dataclass(frozen=True)
class MirrorEmitters:
    """What the mirror term of a scene needs: its infinite emitters (the
    ``mi.Emitter``\\ s among the scene's local emitters: a per-light breakdown
    of one emitter keeps only that one), the first-sample probes and, per
    shape of ``loaded.shapes``, whether its BSDF's reflection of the
    environment is the mirror term alone (a delta reflection lobe and no
    glossy one: a lobe that stands for it would count the mirror image twice
    under a prefiltered environment, :func:`coat_lobes`)."""

    emitters: tuple
    probes: tuple[float, ...]
    mirror_only: tuple[bool, ...] = ()


def _delta_reflecting(bsdf) -> bool:
    return bool(int(bsdf.flags()) & int(mi.BSDFFlags.DeltaReflection))


def mirror_emitters(loaded) -> MirrorEmitters | None:
    """The mirror term's emitters and probes for ``loaded``; ``None`` when the
    scene has no BSDF with a delta reflection lobe or no infinite emitter
    (the render is then exactly what it was without the term)."""
    infinite = int(mi.EmitterFlags.Infinite)
    emitters = tuple(e.emitter for e in loaded.emitters if int(e.emitter.flags()) & infinite)
    if not emitters:
        return None
    bsdfs = [sh.bsdf() for sh in loaded.shapes]
    delta = [b for b in bsdfs if b is not None and _delta_reflecting(b)]
    if not delta:
        return None
    plain = all(b.class_name() in PLAIN_DELTA_BSDFS for b in delta)
    glossy = int(mi.BSDFFlags.Glossy)
    only = tuple(
        b is not None and _delta_reflecting(b) and not int(b.flags()) & glossy for b in bsdfs
    )
    return MirrorEmitters(emitters, PROBES[:1] if plain else PROBES, only)


def coat_lobes(mirror: MirrorEmitters, materials) -> tuple[bool, ...] | None:
    """Per shape: its local lobe stands for the delta reflection the mirror
    term already draws — a *mapped* material (``plastic``'s coating drawn as
    a Blinn-Phong lobe of α ≈ 2·10⁴) on a BSDF whose environment reflection
    is the mirror term alone (:class:`MirrorEmitters`). A fitted material's
    lobe is fitted to ``bsdf.eval``, which has no delta lobe (for ``plastic``
    it carries the diffuse term), so it keeps its prefiltered reflection.
    ``None`` when no shape is such (the kernels are then unchanged)."""
    out = tuple(
        bool(only) and m.mode == "mapped" and bool(np.any(np.asarray(m.k_s) > 0))
        for only, m in zip(mirror.mirror_only, materials)
    )
    return out if any(out) else None


def prefiltered_allowed(coat: tuple[bool, ...], shape_index):
    """Per lane: the prefiltered environment may reflect in the local lobe
    (False on the shapes of :func:`coat_lobes`)."""
    return ~dr.gather(mi.Bool, mi.Bool(list(coat)), shape_index)


def environment_radiance(emitters, d, wavelengths, active):
    """Σ of the infinite emitters' ``eval`` along world directions ``d``
    (arriving from ``d``) [W/(m²·sr)]."""
    ei = dr.zeros(mi.SurfaceInteraction3f, dr.width(d))
    ei.wi = -d
    ei.wavelengths = wavelengths
    L = mi.Color3f(0.0)
    for e in emitters:
        L += mi.Color3f(e.eval(ei, active))
    return L


def delta_reflection_weight(si, probes, active):
    """``(W, wo, found)``: Mitsuba's ``bsdf.sample`` restricted to
    ``DeltaReflection`` at ``si`` — ``weight × pdf`` of the first of
    ``probes`` (first-sample values) that samples a delta reflection, and its
    local outgoing direction; W = 0 where none does (no such lobe, below the
    horizon of a one-sided BSDF, non-finite).

    Compound BSDFs (more than one probe) get a second pass with ``Null``
    enabled too: Mitsuba 3.9's ``mask`` samples its null transmission
    whenever ``Null`` is masked out, and picks its nested BSDF with
    probability = opacity only when both are enabled (the pdf then carries
    the opacity)."""
    bsdf = si.bsdf()
    delta = mi.UInt32(int(mi.BSDFFlags.DeltaReflection))
    masks = [mi.BSDFFlags.DeltaReflection]
    if len(probes) > 1:
        masks.append(mi.BSDFFlags.DeltaReflection | mi.BSDFFlags.Null)
    W = mi.Color3f(0.0)
    wo = mi.Vector3f(0.0, 0.0, 1.0)
    found = mi.Bool(False)
    for type_mask in masks:
        ctx = mi.BSDFContext()
        ctx.type_mask = type_mask
        for u in probes:
            bs, weight = bsdf.sample(ctx, si, u, mi.Point2f(0.5, 0.5), active & ~found)
            ok = (
                active
                & ~found
                & (bs.pdf > 0)
                & ((bs.sampled_type & delta) != 0)
                & (mi.Frame3f.cos_theta(bs.wo) * mi.Frame3f.cos_theta(si.wi) > 0)
            )
            W = dr.select(ok, mi.Color3f(weight) * bs.pdf, W)
            wo = dr.select(ok, bs.wo, wo)
            found |= ok
    W = K.finite_or_zero(W)
    return dr.select(found, W, 0.0), wo, found


def mirror_reflection(scene, si, mirror: MirrorEmitters, shadows: bool, active):
    """:math:`W\\,L_\\text{env}(\\mathbf r)\\,V(\\mathbf r)` per lane [W/(m²·sr)]
    (module docs); 0 where the point has no delta reflection lobe, where the
    visibility ray (``shadows``) meets the scene, and off ``active``."""
    W, wo, ok = delta_reflection_weight(si, mirror.probes, active)
    ok &= dr.any(W > 0)
    ray = si.spawn_ray(si.to_world(wo))
    if shadows:
        ok &= ~scene.ray_test(ray, ok)
    L = environment_radiance(mirror.emitters, ray.d, si.wavelengths, ok)
    return K.finite_or_zero(dr.select(ok, W * L, 0.0))
