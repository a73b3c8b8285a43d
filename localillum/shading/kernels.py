r"""Dr.Jit kernels of the local illumination model (docs/design.md §5).

One pure function per formula, generic over the array types of the active
variant (``mi.Float``, ``mi.Vector3f``, ``mi.Color3f`` …; Python scalars work
for the scalar arguments). No I/O, no ``print``, no lane indexing: each
function only builds Dr.Jit expressions, so a caller can fuse them into one
kernel. Every output is guarded to be finite (``dr.select(dr.isfinite(x), x,
0)``): non-finite inputs, zero normals and a light at the shading point map
to a contribution of 0.

Conventions: vectors point away from the surface — ``l`` to the light, ``v``
to the viewer, ``n`` the unit shading normal, ``r`` the mirror of ``l`` about
``n``, ``h`` the half vector. ``E`` is the light term arriving at the point
(irradiance on a surface facing the light) [W/m²]; ``L`` radiance
[W/(m²·sr)]; ``f`` a BRDF [1/sr].

References: Phong 1975 (reflection model), Blinn 1977 (half vector), Lewis
1994 / Lafortune & Willems 1994 (energy normalization (α+2)/2π of the
Phong lobe), the (α+8)/8π Blinn-Phong normalization (Akenine-Möller et al.,
*Real-Time Rendering*), OpenGL 2.1 §2.14.1 (attenuation and spot light).
"""

from __future__ import annotations

from typing import Any, NamedTuple, TypeVar

import drjit as dr

__all__ = [
    "HALF_VECTOR_EPS",
    "Shade",
    "finite_or_zero",
    "full_like",
    "safe_normalize",
    "reflect",
    "half_vector",
    "clamped_power",
    "phong_lobe",
    "blinn_phong_lobe",
    "specular_lobe",
    "phong_normalization",
    "blinn_phong_normalization",
    "lobe_normalization",
    "attenuation",
    "point_light_geometry",
    "SPHERE_SURFACE_MARGIN",
    "sphere_light_direction",
    "spot_falloff_linear",
    "spot_falloff_cosine",
    "orient_normal",
    "shade_light",
    "anisotropic_blinn_phong_lobe",
    "anisotropic_blinn_phong_normalization",
    "light_ambient",
    "ambient_term",
    "energy_brdf",
]

ArrayT = TypeVar("ArrayT")

#: |l + v|² below which the half vector is undefined (l = −v); h is 0 then.
HALF_VECTOR_EPS = 1e-12


class Shade(NamedTuple):
    """The three parts of the outgoing radiance L_o [W/(m²·sr)]."""

    ambient: Any
    diffuse: Any
    specular: Any

    @property
    def total(self):
        return self.ambient + self.diffuse + self.specular


def full_like(x, value: float):
    """An array of ``x``'s type and width filled with ``value`` (or the float)."""
    return dr.full(type(x), value, dr.width(x)) if dr.is_array_v(x) else value


def finite_or_zero(x: ArrayT) -> ArrayT:
    """``x`` where finite, 0 elsewhere (NaN/±Inf → 0)."""
    return dr.select(dr.isfinite(x), x, 0)


def safe_normalize(x: ArrayT) -> ArrayT:
    """``x / |x|``, and the zero vector where ``|x| = 0`` or is not finite."""
    n2 = dr.squared_norm(x)
    ok = (n2 > 0) & dr.isfinite(n2)
    return dr.select(ok, x * dr.rsqrt(dr.select(ok, n2, 1)), 0)


def reflect(l: ArrayT, n: ArrayT) -> ArrayT:
    r"""Mirror direction of ``l`` about ``n`` (docs/design.md §5, lecture typo fixed).

    .. math:: \mathbf r = 2(\mathbf n\cdot\mathbf l)\,\mathbf n - \mathbf l

    Unit when ``l`` and ``n`` are unit; defined for ``n·l < 0`` too.
    """
    return 2 * dr.dot(n, l) * n - l


def half_vector(l: ArrayT, v: ArrayT) -> ArrayT:
    r"""Blinn's half vector :math:`\mathbf h = (\mathbf l+\mathbf v)/|\mathbf l+\mathbf v|`.

    Where ``l = −v`` (``|l + v|² <`` :data:`HALF_VECTOR_EPS`) h is undefined;
    the zero vector is returned, so ``n·h = 0`` and the lobe is 0 (1 for α =
    0). A light exactly behind the viewer direction is below the horizon of
    any surface facing the viewer, so no visible term depends on this choice.
    """
    s = l + v
    n2 = dr.squared_norm(s)
    ok = n2 > HALF_VECTOR_EPS
    return dr.select(ok, s * dr.rsqrt(dr.select(ok, n2, 1)), 0)


def clamped_power(c: ArrayT, exponent: ArrayT) -> ArrayT:
    r"""``max(c, 0)^α`` for α >= 0, with :math:`0^0 = 1` (the limit in α).

    Computed as ``exp2(α·log2 c)`` for ``c > 0``; exact 0 for ``c <= 0``
    and α > 0; 1 for α = 0. Finite for α = 10⁴ (underflows to 0).
    """
    pos = c > 0
    p = dr.exp2(exponent * dr.log2(dr.select(pos, c, 1)))
    return dr.select(pos, p, dr.select(exponent == 0, 1, 0))


def phong_lobe(n: ArrayT, l: ArrayT, v: ArrayT, exponent) -> Any:
    r"""Phong's specular lobe :math:`\max(\mathbf r\cdot\mathbf v, 0)^\alpha` (Phong 1975)."""
    return clamped_power(dr.dot(reflect(l, n), v), exponent)


def blinn_phong_lobe(n: ArrayT, l: ArrayT, v: ArrayT, exponent) -> Any:
    r"""Blinn's lobe :math:`\max(\mathbf n\cdot\mathbf h, 0)^\alpha` (Blinn 1977)."""
    return clamped_power(dr.dot(n, half_vector(l, v)), exponent)


def anisotropic_blinn_phong_lobe(n, l, v, t, exponent_u, exponent_v) -> Any:
    r"""The anisotropic Blinn-Phong lobe (Ashikhmin & Shirley 2000)
    :math:`\max(\mathbf n\cdot\mathbf h, 0)^{e(\mathbf h)}`,
    :math:`e = (\alpha_u (\mathbf h\cdot\mathbf t)^2 + \alpha_v (\mathbf h\cdot\mathbf b)^2)
    / (1 - (\mathbf n\cdot\mathbf h)^2)`.

    ``t`` is the direction of α_u (the shading frame's first tangent, as
    Mitsuba's ``alpha_u``), made orthogonal to ``n`` here; ``b = n × t``.
    With α_u = α_v = α, e = α: the isotropic lobe. Where ``h = n`` the
    power is 1 whatever e (the limit); a degenerate ``t`` (parallel to
    ``n``) gives the isotropic lobe of exponent (α_u + α_v)/2.
    """
    h = half_vector(l, v)
    nh = dr.dot(n, h)
    t = t - dr.dot(t, n) * n
    t2 = dr.squared_norm(t)
    ok = t2 > 1e-12
    t = t * dr.rsqrt(dr.select(ok, t2, 1))
    ht, hb = dr.dot(h, t), dr.dot(h, dr.cross(n, t))
    sin2 = ht * ht + hb * hb  # = 1 - (n·h)² for a unit h, without its cancellation
    mean = 0.5 * (exponent_u + exponent_v)
    e = dr.select(
        ok & (sin2 > 1e-12),
        (exponent_u * ht * ht + exponent_v * hb * hb) / dr.select(sin2 > 1e-12, sin2, 1),
        mean,
    )
    return clamped_power(nh, e)


def anisotropic_blinn_phong_normalization(exponent_u, exponent_v):
    r"""Energy normalization of the anisotropic Blinn-Phong lobe,
    :math:`\sqrt{(\alpha_u+8)(\alpha_v+8)}/(8\pi)` [1/sr]: Blinn-Phong's
    :math:`(\alpha+8)/(8\pi)` when α_u = α_v, the lobe's solid angle
    scaling as :math:`1/\sqrt{\alpha_u\alpha_v}` otherwise (as Ashikhmin &
    Shirley's :math:`\sqrt{(\alpha_u+1)(\alpha_v+1)}/(8\pi)`)."""
    return dr.sqrt((exponent_u + 8) * (exponent_v + 8)) * (0.125 * dr.inv_pi)


def specular_lobe(n, l, v, exponent, is_phong) -> Any:
    """Phong lobe where ``is_phong`` else Blinn-Phong.

    ``is_phong`` is a Python bool (only one lobe is built: the kernel stays
    specialized) or a per-lane Dr.Jit ``Bool`` (both are built and selected).
    """
    if isinstance(is_phong, bool):
        return phong_lobe(n, l, v, exponent) if is_phong else blinn_phong_lobe(n, l, v, exponent)
    return dr.select(is_phong, phong_lobe(n, l, v, exponent), blinn_phong_lobe(n, l, v, exponent))


def phong_normalization(exponent):
    r"""Energy normalization of the Phong lobe, :math:`(\alpha+2)/(2\pi)` [1/sr]."""
    return (exponent + 2) * (0.5 * dr.inv_pi)


def blinn_phong_normalization(exponent):
    r"""Energy normalization of the Blinn-Phong lobe, :math:`(\alpha+8)/(8\pi)` [1/sr]."""
    return (exponent + 8) * (0.125 * dr.inv_pi)


def lobe_normalization(exponent, is_phong):
    """:func:`phong_normalization` where ``is_phong`` else Blinn-Phong's."""
    if isinstance(is_phong, bool):
        return phong_normalization(exponent) if is_phong else blinn_phong_normalization(exponent)
    return dr.select(is_phong, phong_normalization(exponent), blinn_phong_normalization(exponent))


def energy_brdf(n, l, v, k_d, k_s, exponent, is_phong):
    r"""The energy-normalized BRDF of the ``phong``/``blinnphong`` plugins [1/sr].

    .. math:: f = \frac{k_d}{\pi} + k_s\,\frac{\alpha+2}{2\pi}\max(\mathbf r\cdot\mathbf v,0)^\alpha
              \quad\text{or}\quad k_s\,\frac{\alpha+8}{8\pi}\max(\mathbf n\cdot\mathbf h,0)^\alpha

    Returns ``(f_d, f_s)``; no cosine and no horizon test here.
    """
    f_d = k_d * dr.inv_pi
    f_s = k_s * (
        lobe_normalization(exponent, is_phong) * specular_lobe(n, l, v, exponent, is_phong)
    )
    return f_d, f_s


def attenuation(d, a, b, c):
    r"""Distance attenuation :math:`1/(a + b\,d + c\,d^2)` (lecture; ``d`` the distance [m]).

    0 where the denominator is 0 (``a = 0`` and ``d = 0``: a light at the
    shading point contributes nothing) or the result is not finite.
    """
    den = a + d * (b + c * d)
    return dr.select(den > 0, finite_or_zero(dr.rcp(dr.select(den > 0, den, 1))), 0)


def point_light_geometry(p: ArrayT, p_light: ArrayT) -> tuple[ArrayT, Any]:
    """Unit direction ``l`` from ``p`` to ``p_light`` and the distance ``d`` [m].

    ``l = 0`` where ``d = 0`` (the light is at the shading point).
    """
    delta = p_light - p
    d = dr.norm(delta)
    ok = d > 0
    l = dr.select(ok, delta * dr.rcp(dr.select(ok, d, 1)), 0)
    return l, d


#: a point closer to a sphere lamp's centre than (1 + this)·r is on (or in)
#: the lamp: the convex lamp does not light it (a point on its surface sees
#: it below the horizon; rounding must not make a tangent ray count)
SPHERE_SURFACE_MARGIN = 1e-4


def sphere_light_direction(p, center, radius, u) -> tuple[Any, Any, Any]:
    r"""``(l, d, Ω)``: direction ``u`` of a sphere lamp's cone seen from ``p``.

    The sphere (``center``, ``radius`` r) covers the cone about
    :math:`\mathbf z = (\mathbf c - \mathbf p)/\lVert\mathbf c - \mathbf p\rVert`
    of half-angle σ, :math:`\sin^2\sigma = r^2/d_c^2`, solid angle
    :math:`\Omega = 2\pi(1-\cos\sigma)`. ``u = (u_1, u_2)`` in [0, 1)² maps
    uniformly in solid angle onto it: :math:`1-\cos\theta = u_1(1-\cos\sigma)`,
    φ = 2π u₂ about z (``l`` unit). ``d`` is the distance along ``l`` to the
    sphere's near surface (where a shadow ray ends). Written without
    cancellation: :math:`1-\cos\sigma = \sin^2\sigma/(1+\cos\sigma)` and
    :math:`d = (d_c^2-r^2)/(\mathbf l\cdot\mathbf w + \sqrt{\Delta})` with
    :math:`\mathbf w = \mathbf c - \mathbf p`,
    :math:`\Delta = r^2 - \lVert\mathbf w\times\mathbf l\rVert^2`.
    ``Ω = 0`` and ``l = 0`` where the point is on or inside the lamp
    (:data:`SPHERE_SURFACE_MARGIN`) or an input is not finite.
    """
    import mitsuba as mi

    w = center - p
    d2 = dr.squared_norm(w)
    r2 = radius * radius
    ok = d2 > r2 * ((1.0 + SPHERE_SURFACE_MARGIN) ** 2)
    inv = dr.rsqrt(dr.select(ok, d2, 1.0))
    z = w * inv
    sin2 = dr.minimum(r2 * (inv * inv), 1.0)
    omc = sin2 / (1.0 + dr.safe_sqrt(1.0 - sin2))  # 1 − cos σ
    x = u.x * omc  # 1 − cos θ
    cos_t = 1.0 - x
    sin_t = dr.safe_sqrt(x * (2.0 - x))
    sin_p, cos_p = dr.sincos(2.0 * dr.pi * u.y)
    s, t = mi.coordinate_system(z)  # Duff et al. 2017's frame
    l = s * (sin_t * cos_p) + t * (sin_t * sin_p) + z * cos_t
    b = dr.dot(l, w)
    disc = dr.maximum(r2 - dr.squared_norm(dr.cross(w, l)), 0.0)  # r² − (ray–centre distance)²
    d = (d2 - r2) / (b + dr.sqrt(disc))
    omega = (2.0 * dr.pi) * omc
    ok = ok & dr.isfinite(omega) & dr.isfinite(d) & dr.all(dr.isfinite(l))
    return dr.select(ok, l, 0), dr.select(ok, d, 0), dr.select(ok, omega, 0)


def spot_falloff_linear(cos_theta, cutoff, beam):
    r"""Mitsuba ``spot`` falloff, linear in the angle θ from the axis [rad].

    .. math:: s(\theta) = \begin{cases} 1 & \theta \le \theta_b\\
              (\theta_c-\theta)/(\theta_c-\theta_b) & \theta_b<\theta<\theta_c\\
              0 & \theta\ge\theta_c\end{cases}

    ``cutoff`` θ_c and ``beam`` θ_b in radians; the comparisons use cosines
    exactly as Mitsuba's ``falloff_curve`` (θ <= θ_b is ``cos θ >= cos θ_b``,
    inside is ``cos θ > cos θ_c``).
    """
    cos_theta = dr.clip(cos_theta, -1, 1)
    width = cutoff - beam
    ramp = (cutoff - dr.acos(cos_theta)) * dr.rcp(dr.select(width > 0, width, 1))
    inner = dr.select(cos_theta >= dr.cos(beam), 1, ramp)
    return finite_or_zero(dr.select(cos_theta > dr.cos(cutoff), inner, 0))


def spot_falloff_cosine(cos_theta, cos_cutoff, exponent, has_cone=True):
    r"""Lecture / OpenGL spot falloff :math:`\max(\cos\theta,0)^e` inside the cone.

    0 where ``cos θ < cos θ_c``; with ``has_cone = False`` (cutoff 180°) the
    factor is 1, as OpenGL's ``GL_SPOT_CUTOFF = 180``.
    """
    inside = cos_theta >= cos_cutoff
    s = dr.select(inside, clamped_power(cos_theta, exponent), 0)
    if isinstance(has_cone, bool):
        return s if has_cone else full_like(s, 1.0)
    return dr.select(has_cone, s, 1)


def orient_normal(n: ArrayT, v: ArrayT, two_sided) -> tuple[ArrayT, Any]:
    """Face ``n`` toward the viewer for two-sided materials; the front mask.

    Returns ``(n', front)``: one-sided materials keep ``n`` and are shaded
    only where ``n·v > 0`` (Mitsuba's one-sided BSDFs); two-sided ones use
    ``−n`` where ``n·v < 0``. Zero or non-finite normals give ``front =
    False``.
    """
    n = safe_normalize(n)
    cos_v = dr.dot(n, v)
    flip = cos_v < 0
    if isinstance(two_sided, bool):
        if not two_sided:
            return n, cos_v > 0
        return dr.select(flip, -n, n), dr.abs(cos_v) > 0
    n_out = dr.select(two_sided & flip, -n, n)
    front = dr.select(two_sided, dr.abs(cos_v) > 0, cos_v > 0)
    return n_out, front


def shade_light(
    n,
    v,
    l,
    E,
    k_d,
    k_s,
    exponent,
    *,
    is_phong=False,
    normalization: str = "energy",
    specular: bool = True,
    active=True,
    anisotropic=None,
):
    r"""Diffuse and specular radiance from one light [W/(m²·sr)].

    ``n`` is the (oriented) unit normal, ``E`` the light term (intensity ×
    attenuation × falloff × visibility, or irradiance) [W/m²].

    **energy** (default, equals Mitsuba with the ``phong``/``blinnphong`` BSDFs):

    .. math:: L_d = \frac{k_d}{\pi} E \max(\mathbf n\cdot\mathbf l, 0),\qquad
              L_s = k_s\,N(\alpha)\,\mathrm{lobe}\;E \max(\mathbf n\cdot\mathbf l,0)

    **classic** (the lecture as written, same units):

    .. math:: L_d = \frac{E}{\pi} k_d \max(\mathbf n\cdot\mathbf l,0),\qquad
              L_s = \frac{E}{\pi} k_s\,\mathrm{lobe}\,[\mathbf n\cdot\mathbf l > 0]

    Below the horizon (``n·l <= 0``) both are 0. ``specular=False`` omits the
    specular code entirely (a kernel specialized to k_s = 0).
    ``anisotropic=(t, α_u, α_v)``: the Blinn-Phong lobe and its normalization
    are :func:`anisotropic_blinn_phong_lobe`'s (where ``is_phong`` the Phong
    lobe of ``exponent`` stays); None (default) builds no anisotropic code.
    Returns ``(L_d, L_s)``, finite.
    """
    cos_l = dr.dot(n, l)
    lit = active & (cos_l > 0)
    cos_c = dr.maximum(cos_l, 0)
    e_pi = E * dr.inv_pi
    L_d = finite_or_zero(dr.select(lit, e_pi * (k_d * cos_c), 0))
    if not specular:
        return L_d, full_like(L_d, 0.0)
    lobe = specular_lobe(n, l, v, exponent, is_phong)
    norm = lobe_normalization(exponent, is_phong)
    static = isinstance(is_phong, bool)
    if anisotropic is not None and not (static and is_phong):  # the Blinn-Phong lanes
        t, e_u, e_v = anisotropic
        a_lobe = anisotropic_blinn_phong_lobe(n, l, v, t, e_u, e_v)
        a_norm = anisotropic_blinn_phong_normalization(e_u, e_v)
        if static:
            lobe, norm = a_lobe, a_norm
        else:
            lobe, norm = dr.select(is_phong, lobe, a_lobe), dr.select(is_phong, norm, a_norm)
    if normalization == "energy":
        s = norm * lobe * cos_c
        L_s = E * (k_s * s)
    elif normalization == "classic":
        L_s = e_pi * (k_s * lobe)
    else:
        raise ValueError(f"normalization {normalization!r} must be 'energy' or 'classic'")
    return L_d, finite_or_zero(dr.select(lit, L_s, 0))


def light_ambient(k_a, ambient, att, active=True):
    """Per-light ambient ``k_a · ambient_i · att_i`` (classic only; OpenGL's
    ``a_cm·a_cli`` scaled by attenuation × spot factor)."""
    return finite_or_zero(dr.select(active, k_a * (ambient * att), 0))


def ambient_term(k_a, L_a, occlusion=1.0, active=True):
    r"""Global ambient :math:`k_a L_a A` [W/(m²·sr)].

    ``L_a`` is the total ``constant`` radiance, ``A`` the cosine-weighted
    unoccluded fraction (ambient occlusion; 1 when off). With ``k_a = k_d``
    this equals the Lambertian reflection of uniform radiance.
    """
    return finite_or_zero(dr.select(active, k_a * (L_a * occlusion), 0))
