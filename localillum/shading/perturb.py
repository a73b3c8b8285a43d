r"""Perturbed shading normals: normal maps, bump maps and the terminator term.

Pure Dr.Jit functions (generic over the variant's types, no I/O), in the
local shading frame of a point (z = the unperturbed shading normal), as
Mitsuba 3.9's ``normalmap`` and ``bumpmap`` adapters compute them
(:mod:`localillum.scene.surfaces` documents the rules and their sources):

- :func:`normalmap_normal`: :math:`\mathbf n' = 2\,c - 1` of an RGB texel ``c``;
- :func:`bumpmap_normal`: the bump-mapped normal from the height gradient;
- :func:`flip_invalid`: Schüssler et al. 2017's fold toward the viewer;
- :func:`terminator`: Conty Estevez et al. 2019's shadowing of the bump
  terminator, :math:`G = 2/(1 + \sqrt{1 + \alpha^2 \tan^2\theta_o})` with
  :math:`\alpha^2 = \min(\tan^2\theta_{n'}/8, 1)`.

Degenerate input (a zero or non-finite normal) gives the unperturbed normal
(0, 0, 1), as Mitsuba's robust normalization does; every output is finite.
"""

from __future__ import annotations

import drjit as dr

__all__ = [
    "normalmap_normal",
    "bumpmap_normal",
    "flip_invalid",
    "normalize_or_up",
    "tan2_theta",
    "terminator",
    "terminator_alpha2",
    "terminator_from_alpha2",
]


def normalmap_normal(rgb):
    """Unnormalized perturbed normal (local frame) of a normal-map texel [0, 1]³."""
    import mitsuba as mi

    return mi.Vector3f(dr.fma(rgb, 2.0, -1.0))


def bumpmap_normal(grad_uv, sh_frame, dp_du, dp_dv, n_geo):
    r"""Bump-mapped normal in the local shading frame (unnormalized is fine).

    ``grad_uv`` is scale × ∇h(uv) (``Texture.eval_1_grad``), ``sh_frame`` the
    unperturbed shading frame, ``dp_du`` / ``dp_dv`` the surface tangents and
    ``n_geo`` the geometric normal [world]:

    .. math:: \partial p/\partial u' = \partial p/\partial u + \mathbf n
              (h_u - \mathbf n\cdot\partial p/\partial u),\quad
              \mathbf n' = \pm\,\partial p/\partial u' \times \partial p/\partial v'

    flipped onto the geometric normal's side, returned in the shading frame.
    """
    n = sh_frame.n
    du = dr.fma(n, grad_uv.x - dr.dot(n, dp_du), dp_du)
    dv = dr.fma(n, grad_uv.y - dr.dot(n, dp_dv), dp_dv)
    nw = dr.normalize(dr.cross(du, dv))
    nw = dr.select(dr.dot(n_geo, nw) < 0, -nw, nw)
    return sh_frame.to_local(nw)


def flip_invalid(n, wi):
    """Mirror (x, y) → (−x, −y) where cos θ_i (ω_i · n) ≤ 0 (Schüssler et al. 2017)."""
    import mitsuba as mi

    flip = wi.z * dr.dot(wi, n) <= 0
    return dr.select(flip, mi.Vector3f(-n.x, -n.y, n.z), n)


def normalize_or_up(n):
    """``n / |n|``, or (0, 0, 1) where that is not finite (a zero normal)."""
    import mitsuba as mi

    inv = dr.rsqrt(dr.squared_norm(n))
    ok = (inv > 0) & dr.isfinite(inv)
    return dr.select(ok, n * inv, mi.Vector3f(0, 0, 1))


def tan2_theta(cos_theta):
    """tan² θ from cos θ (∞ at cos θ = 0, as Mitsuba's ``Frame3f.tan_theta_2``)."""
    c2 = cos_theta * cos_theta
    return dr.maximum(1.0 - c2, 0.0) / c2


def terminator_alpha2(n_local):
    """α² = min(tan² θ_n' / 8, 1) of the unit perturbed normal ``n_local``."""
    return dr.minimum(0.125 * tan2_theta(n_local.z), 1.0)


def terminator_from_alpha2(alpha2, cos_theta_o):
    """G = 2 / (1 + sqrt(1 + α² tan² θ_o)) ∈ [0, 1]; 1 where α² = 0."""
    g = 2.0 / (1.0 + dr.sqrt(1.0 + alpha2 * tan2_theta(cos_theta_o)))
    return dr.select(dr.isfinite(g), g, dr.select(alpha2 == 0, 1.0, 0.0))


def terminator(n_local, cos_theta_o):
    """Shadowing of the bump terminator G ∈ (0, 1] for the unit perturbed normal
    ``n_local`` (local frame) and the light direction's cos θ_o in the
    unperturbed frame (Conty Estevez, Lecocq & Stein 2019)."""
    return terminator_from_alpha2(terminator_alpha2(n_local), cos_theta_o)
