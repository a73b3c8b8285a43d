r"""Surface modifiers: the BSDF adapters around a shape's material.

Mitsuba wraps a BSDF in adapters that change *where* or *how much* it
reflects rather than its lobe: ``twosided`` (both sides), ``mask`` (an opacity
cut-out), ``normalmap`` and ``bumpmap`` (a perturbed shading frame) and
``null`` (no surface at all). :func:`surface_of` unwraps the chain of a
shape's BSDF into its leaf BSDF (mapped to the local model by
:mod:`localillum.scene.materials`) and a :class:`Surface` record that the
renderer evaluates per point (:mod:`localillum.renderer.surface_points`).

What Mitsuba 3.9 computes, and the local model reproduces (docs/design.md §5 is
unchanged otherwise):

- ``normalmap`` (``normalmap`` texture, RGB): the perturbed normal in the
  shading frame is :math:`\mathbf n' = 2\,\mathrm{tex}(uv) - 1`;
- ``bumpmap`` (``tex`` height texture, ``scale``): with
  :math:`\nabla h = \mathrm{scale}\cdot\mathrm{tex}'(uv)`, the perturbed
  tangents :math:`\partial p/\partial u + \mathbf n(\nabla h_u - \mathbf n\cdot
  \partial p/\partial u)` (and v), their cross product flipped to the
  geometric normal's side, in the shading frame;
- both then (``flip_invalid_normals``, default on) mirror
  :math:`(x, y) \to (-x, -y)` where :math:`\cos\theta_i\,(\omega_i\cdot\mathbf
  n') \le 0` (Schüssler et al. 2017), normalize, and evaluate the nested BSDF
  in the perturbed frame, only for light directions on the same side of both
  normals, times (``use_shadowing_function``, default on) the terminator
  shadowing of Conty Estevez, Lecocq & Stein 2019 (Ray Tracing Gems,
  "A microfacet-based shadowing function to solve the bump terminator
  problem"):
  :math:`G = 2/(1 + \sqrt{1 + \alpha^2\tan^2\theta_o})`,
  :math:`\alpha^2 = \min(\tan^2\theta_{n'}/8, 1)`.
  The two flags are constructor properties Mitsuba does not expose, so
  :func:`probe_perturbation_flags` recovers them by evaluating the adapter
  against its nested BSDF on synthetic points.
- ``mask`` (``opacity`` texture): Mitsuba's ``direct`` integrator evaluates
  opacity × the nested BSDF and does **not** continue the primary ray through
  the transparent part (only its BSDF sample can reach an emitter behind),
  and shadow rays treat the surface as opaque: the local model weights the
  surface's shading by the clipped opacity, exactly so.
- ``null``: no reflection in ``direct`` (it is not a smooth BSDF): the
  local model gives 0, as Mitsuba.

Adapters nest in any order; ``twosided`` applies to everything inside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import BadInputError

__all__ = [
    "ADAPTERS",
    "Perturbation",
    "Surface",
    "surface_of",
    "probe_perturbation_flags",
    "perturbed_local_normal",
    "children",
]

#: Mitsuba class name → XML plugin name of the adapters unwrapped here
ADAPTERS = {
    "TwoSided": "twosided",
    "TwoSidedBRDF": "twosided",
    "MaskBSDF": "mask",
    "Mask": "mask",
    "NormalMap": "normalmap",
    "BumpMap": "bumpmap",
    "Null": "null",
}


@dataclass
class Perturbation:
    """A ``normalmap`` or ``bumpmap`` adapter: its texture and flags."""

    kind: str  # "normalmap" | "bumpmap"
    texture: Any = field(repr=False)
    scale: float = 1.0  # bumpmap
    flip_invalid_normals: bool = True
    use_shadowing_function: bool = True


@dataclass
class Surface:
    """The adapters around one shape's leaf BSDF (outermost first)."""

    leaf: Any = field(repr=False, default=None)
    two_sided: bool = False
    opacity: list = field(default_factory=list, repr=False)  # mask opacity textures
    perturbation: Perturbation | None = None
    null: bool = False
    adapters: list[str] = field(default_factory=list)  # XML plugin names, outermost first
    #: ``twosided`` inside the normal/bump map: the perturbed normal is flipped
    #: toward the viewer (else the unperturbed frame is, before perturbing)
    two_sided_inside: bool = False

    @property
    def is_plain(self) -> bool:
        """No per-point modifier (the leaf BSDF alone, maybe two-sided)."""
        return not self.opacity and self.perturbation is None and not self.null

    def describe(self) -> str:
        """The adapter chain for reports, e.g. ``twosided(normalmap(…))``."""
        return (
            "(".join(self.adapters)
            + ("(" if self.adapters else "")
            + "…"
            + ")" * len(self.adapters)
        )


def children(obj) -> dict[str, Any]:
    """Child objects (BSDFs, textures) and plain values of a Mitsuba object's
    traversal, by the name Mitsuba gives them."""
    import mitsuba as mi

    class _Children(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.found: dict[str, Any] = {}

        def put(self, name, value, *args):
            self.found[name] = value

        put_value = put_object = put_parameter = put

    cb = _Children()
    obj.traverse(cb)
    return cb.found


def _nested_bsdf(bsdf, where: str):
    import mitsuba as mi

    kids = [v for v in children(bsdf).values() if isinstance(v, mi.BSDF)]
    if not kids:
        raise BadInputError(f"{where}: {ADAPTERS[bsdf.class_name()]} without a nested BSDF")
    return kids[0]


def surface_of(bsdf, where: str) -> Surface:
    """Unwrap ``bsdf``'s adapters (see module docs); ``where`` names the shape."""
    import mitsuba as mi

    s = Surface(leaf=bsdf)
    b = bsdf
    while b.class_name() in ADAPTERS:
        kind = ADAPTERS[b.class_name()]
        s.adapters.append(kind)
        if kind == "null":
            s.null = True
            break
        kids = children(b)
        if kind == "twosided":
            s.two_sided = True
            s.two_sided_inside = s.perturbation is not None
        elif kind == "mask":
            tex = kids.get("opacity")
            if not isinstance(tex, mi.Texture):
                raise BadInputError(f"{where}: mask without an opacity texture")
            s.opacity.append(tex)
        else:
            if s.perturbation is not None:
                raise BadInputError(
                    f"{where}: {kind} inside {s.perturbation.kind}: nested normal/bump "
                    "maps have no local-model meaning (one perturbed frame per surface)"
                )
            tex = kids.get("normalmap" if kind == "normalmap" else "nested_texture")
            if not isinstance(tex, mi.Texture):
                raise BadInputError(f"{where}: {kind} without its texture")
            scale = 1.0
            if kind == "bumpmap":
                scale = float(mi.traverse(b)["scale"])
            s.perturbation = Perturbation(kind, tex, scale)
            flip, shadow = probe_perturbation_flags(b, s.perturbation)
            s.perturbation.flip_invalid_normals = flip
            s.perturbation.use_shadowing_function = shadow
        b = _nested_bsdf(b, where)
    s.leaf = b
    return s


#: lanes of the synthetic points :func:`probe_perturbation_flags` evaluates
PROBE_LANES = 512
#: relative difference below which a flag combination reproduces Mitsuba
PROBE_RTOL = 1e-4


def probe_perturbation_flags(adapter, pert: Perturbation) -> tuple[bool, bool]:
    """``(flip_invalid_normals, use_shadowing_function)`` of a ``normalmap`` /
    ``bumpmap`` adapter, recovered by comparing ``adapter.eval`` with the
    four predictions from its nested BSDF on seeded synthetic points (a flat
    frame, random uv, ω_i and ω_o). Bad input when none of them reproduces
    Mitsuba (an adapter that behaves otherwise would be silently wrong)."""
    import drjit as dr
    import mitsuba as mi

    from ..shading.perturb import terminator

    rng = np.random.default_rng(20261215)
    n = PROBE_LANES

    def unit_upper(k, zmin):
        v = rng.normal(size=(k, 3))
        v[:, 2] = np.abs(v[:, 2]) + zmin
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    wi = unit_upper(n, 0.05)
    wi[: n // 4, 2] *= -1  # some back faces
    wo = unit_upper(n, 0.05)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    si.p = mi.Point3f(0, 0, 0)
    si.n = mi.Normal3f(0, 0, 1)
    si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Normal3f(0, 0, 1))
    si.dp_du = mi.Vector3f(1, 0, 0)
    si.dp_dv = mi.Vector3f(0, 1, 0)
    si.uv = mi.Point2f(*rng.uniform(0, 1, (2, n)).astype(np.float32))
    si.wi = mi.Vector3f(*wi.T.astype(np.float32))
    si.t = mi.Float(1.0)
    wo_v = mi.Vector3f(*wo.T.astype(np.float32))
    ctx = mi.BSDFContext()
    try:
        truth = np.asarray(adapter.eval(ctx, si, wo_v).numpy(), np.float64)
    except RuntimeError as e:  # e.g. a bump texture without a gradient: Mitsuba fails too
        msg = " ".join(str(e).split())
        raise BadInputError(
            f"{pert.kind}: Mitsuba cannot evaluate it with its "
            f"{pert.texture.class_name()} texture ({msg[:200]})"
        ) from None
    nested = _nested_bsdf(adapter, "normal/bump map")
    scale = np.maximum(np.abs(truth).max(), 1e-12)
    for flip in (True, False):
        n_loc = perturbed_local_normal(pert, si, si.wi, flip)
        s = dr.normalize(dr.fma(-n_loc, n_loc.x, mi.Vector3f(1, 0, 0)))
        frame = mi.Frame3f(s, dr.cross(n_loc, s), n_loc)
        psi = mi.SurfaceInteraction3f(si)
        psi.sh_frame = frame
        psi.wi = frame.to_local(si.wi)
        pwo = frame.to_local(wo_v)
        ok = wo_v.z * pwo.z > 0
        base = dr.select(ok, nested.eval(ctx, psi, pwo, ok), 0)
        for shadow in (True, False):
            pred = base * terminator(n_loc, wo_v.z) if shadow else base
            p = np.asarray(pred.numpy(), np.float64)
            if np.all(np.abs(p - truth) <= PROBE_RTOL * scale):
                return flip, shadow
    raise BadInputError(
        f"{pert.kind}: Mitsuba's evaluation of this adapter matches none of the "
        "known normal-perturbation rules (no local-model meaning)"
    )


def perturbed_local_normal(pert: Perturbation, si, wi, flip: bool | None = None):
    """The unit perturbed normal of ``pert`` at ``si`` in local shading
    coordinates, with ω_i = ``wi`` in the same coordinates; ``flip`` overrides
    the adapter's ``flip_invalid_normals``. On the back of a two-sided surface
    Mitsuba interprets these coordinates in the mirrored frame (s, t, −n)."""
    from ..shading.perturb import (
        bumpmap_normal,
        flip_invalid,
        normalize_or_up,
        normalmap_normal,
    )

    if pert.kind == "normalmap":
        n = normalmap_normal(pert.texture.eval_3(si))
    else:
        grad = pert.texture.eval_1_grad(si) * pert.scale
        n = bumpmap_normal(grad, si.sh_frame, si.dp_du, si.dp_dv, si.n)
    if pert.flip_invalid_normals if flip is None else flip:
        n = flip_invalid(n, wi)
    return normalize_or_up(n)
