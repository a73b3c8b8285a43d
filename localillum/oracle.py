"""NumPy oracle of the local model, written from docs/design.md §5.

An independent, plain NumPy (float64) implementation of every formula the
Dr.Jit kernels compute; the tests check the kernels against it on seeded
random inputs and ``localillum bench`` times it as the CPU baseline. It
does not import or call the Dr.Jit code.

Arrays: vectors are ``(N, 3)``, scalars ``(N,)``; everything broadcasts.
Non-finite results map to 0, as in the kernels.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "dot",
    "normalize",
    "reflect",
    "half_vector",
    "clamped_power",
    "phong_lobe",
    "blinn_phong_lobe",
    "anisotropic_blinn_phong_lobe",
    "attenuation",
    "sphere_light_direction",
    "sphere_irradiance",
    "spot_linear",
    "spot_cosine",
    "shade_light",
    "face_normals",
    "vertex_normals",
    "normal_matrix",
    "shade_points",
    "from_lights",
]


def dot(a, b):
    return np.sum(np.asarray(a, np.float64) * np.asarray(b, np.float64), axis=-1)


def normalize(x):
    x = np.asarray(x, np.float64)
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = x / n
    return np.where((n > 0) & np.isfinite(n), out, 0.0)


def _finite(x):
    return np.where(np.isfinite(x), x, 0.0)


def reflect(l, n):
    """r = 2 (n·l) n − l."""
    return 2.0 * dot(n, l)[..., None] * n - l


def half_vector(l, v, eps=1e-12):
    """h = (l + v)/|l + v|; the zero vector where |l + v|² <= eps."""
    s = np.asarray(l, np.float64) + v
    n2 = np.sum(s * s, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        h = s / np.sqrt(n2)
    return np.where(n2 > eps, h, 0.0)


def clamped_power(c, exponent):
    """max(c, 0)^α with 0^0 = 1."""
    c = np.maximum(np.asarray(c, np.float64), 0.0)
    exponent = np.asarray(exponent, np.float64)
    with np.errstate(divide="ignore", invalid="ignore", under="ignore"):
        p = np.power(c, exponent)
    return np.where(exponent == 0, 1.0, np.where(c > 0, p, 0.0))


def phong_lobe(n, l, v, exponent):
    return clamped_power(dot(reflect(l, n), v), exponent)


def blinn_phong_lobe(n, l, v, exponent):
    return clamped_power(dot(n, half_vector(l, v)), exponent)


def anisotropic_blinn_phong_lobe(n, l, v, t, exponent_u, exponent_v):
    """max(n·h, 0)^e, e = (α_u (h·t)² + α_v (h·b)²) / (1 − (n·h)²), with t
    made orthogonal to n and b = n × t (Ashikhmin & Shirley 2000); where
    n·h = 1, h is undefined (l = −v) or t ∥ n the exponent is (α_u + α_v)/2."""
    n = np.asarray(n, np.float64)
    h = half_vector(l, v)
    nh = dot(n, h)
    t = np.asarray(t, np.float64)
    t = normalize(t - dot(t, n)[..., None] * n)
    b = np.cross(n, t)
    ht, hb = dot(h, t), dot(h, b)
    eu, ev = np.asarray(exponent_u, np.float64), np.asarray(exponent_v, np.float64)
    sin2 = 1.0 - nh * nh
    # h undefined (l = −v: the zero vector) or along n, or t ∥ n: the mean exponent
    ok = (sin2 > 1e-12) & (np.linalg.norm(t, axis=-1) > 0) & (dot(h, h) > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(ok, (eu * ht * ht + ev * hb * hb) / np.where(ok, sin2, 1.0), 0.5 * (eu + ev))
    return clamped_power(nh, e)


def attenuation(d, a, b, c):
    den = a + b * d + c * np.asarray(d, np.float64) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 1.0 / den
    return np.where(den > 0, _finite(out), 0.0)


def _frame(z):
    """Duff et al. 2017's orthonormal basis (s, t) of unit z (Mitsuba's)."""
    sign = np.where(z[..., 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z[..., 2])
    b = z[..., 0] * z[..., 1] * a
    s = np.stack([1 + sign * z[..., 0] ** 2 * a, sign * b, -sign * z[..., 0]], axis=-1)
    t = np.stack([b, sign + z[..., 1] ** 2 * a, -z[..., 1]], axis=-1)
    return s, t


def sphere_light_direction(p, center, radius, u, margin=1e-4):
    """(l, d, Ω) of the sphere lamp's direction u from p: the cone of half-angle
    σ (sin σ = r/|c − p|) about c − p, 1 − cos θ = u₁(1 − cos σ), φ = 2π u₂;
    d the ray's distance to the sphere; 0 on or inside the lamp."""
    p, c = np.asarray(p, np.float64), np.asarray(center, np.float64)
    u = np.asarray(u, np.float64)
    r = np.asarray(radius, np.float64)
    w = c - p
    dc = np.linalg.norm(w, axis=-1)
    ok = dc > r * (1 + margin)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = w / dc[..., None]
        cos_s = np.sqrt(np.clip(1 - (r / dc) ** 2, 0, 1))
        cos_t = 1 - u[..., 0] * (1 - cos_s)
        sin_t = np.sqrt(np.clip(1 - cos_t**2, 0, 1))
        phi = 2 * np.pi * u[..., 1]
        s, t = _frame(z)
        l = (s * (sin_t * np.cos(phi))[..., None] + t * (sin_t * np.sin(phi))[..., None]
             + z * cos_t[..., None])  # fmt: skip
        b = dot(l, w)
        d = b - np.sqrt(np.clip(b * b - (dc * dc - r * r), 0, None))
        omega = 2 * np.pi * (1 - cos_s)
    ok = ok & np.isfinite(omega) & np.isfinite(d) & np.all(np.isfinite(l), axis=-1)
    return np.where(ok[..., None], l, 0.0), np.where(ok, d, 0.0), np.where(ok, omega, 0.0)


def sphere_irradiance(p, n, center, radius, radiance):
    """Irradiance [W/m²] at p (unit normal n) of a sphere of uniform radiance,
    clipped by the horizon of n: the cap's cosine-weighted solid angle in
    closed form (Snyder 1996, "Area light sources for real-time graphics";
    as written in Lagarde & de Rousiers 2014, "Moving Frostbite to PBR",
    listing 7). E = π L sin²σ cos θ while the cap is above the horizon."""
    p, n, c = (np.asarray(x, np.float64) for x in (p, n, center))
    w = c - p
    dc = np.linalg.norm(w, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_t = np.clip(dot(n, w) / dc, -1, 1)
        sin2 = np.clip((np.asarray(radius, np.float64) / dc) ** 2, 0, 1)
        sin_t = np.sqrt(1 - cos_t**2)
        x = np.sqrt(np.maximum(1 / sin2 - 1, 0))
        y = np.clip(-x * cos_t / sin_t, -1, 1)
        st_y = sin_t * np.sqrt(np.maximum(1 - y * y, 0))
        clipped = (cos_t * np.arccos(y) - x * st_y) * sin2 + np.arctan(st_y / x)
    e = np.where(cos_t**2 > sin2, np.pi * sin2 * np.maximum(cos_t, 0), np.maximum(clipped, 0))
    e = np.where(dc > radius, _finite(e), 0.0)
    return e[..., None] * np.asarray(radiance, np.float64)


def spot_linear(cos_theta, cutoff, beam):
    """Mitsuba spot: 1 inside the beam, linear in angle to the cutoff [rad]."""
    cos_theta = np.clip(cos_theta, -1.0, 1.0)
    theta = np.arccos(cos_theta)
    width = np.asarray(cutoff - beam, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ramp = (cutoff - theta) / np.where(width > 0, width, 1.0)
    inner = np.where(cos_theta >= np.cos(beam), 1.0, ramp)
    return np.where(cos_theta > np.cos(cutoff), inner, 0.0)


def spot_cosine(cos_theta, cos_cutoff, exponent, has_cone=True):
    """Lecture/OpenGL spot: max(cos θ, 0)^e inside the cone, 1 without a cone."""
    s = np.where(cos_theta >= cos_cutoff, clamped_power(cos_theta, exponent), 0.0)
    return np.where(has_cone, s, 1.0)


def shade_light(n, v, l, E, k_d, k_s, exponent, is_phong, normalization="energy", anisotropic=None):
    """(L_d, L_s) of one light with light term E, as docs/design.md §5;
    ``anisotropic=(t, α_u, α_v)``: the Blinn-Phong lobe is the anisotropic one,
    normalized by √((α_u + 8)(α_v + 8))/(8π)."""
    cos_l = dot(n, l)
    lit = (cos_l > 0)[..., None]
    c = np.maximum(cos_l, 0.0)[..., None]
    E = np.asarray(E, np.float64)
    exponent = np.asarray(exponent, np.float64)
    is_phong = np.asarray(is_phong, bool)
    if anisotropic is None:
        bp = blinn_phong_lobe(n, l, v, exponent)
        bp_norm = (exponent + 8) / (8 * np.pi)
    else:
        t, eu, ev = anisotropic
        bp = anisotropic_blinn_phong_lobe(n, l, v, t, eu, ev)
        bp_norm = np.sqrt((np.asarray(eu, np.float64) + 8) * (np.asarray(ev, np.float64) + 8))
        bp_norm = bp_norm / (8 * np.pi)
    lobe = np.where(is_phong, phong_lobe(n, l, v, exponent), bp)
    L_d = E / np.pi * k_d * c
    if normalization == "energy":
        norm = np.where(is_phong, (exponent + 2) / (2 * np.pi), bp_norm)
        L_s = k_s * (norm * lobe)[..., None] * E * c
    else:
        L_s = E / np.pi * k_s * lobe[..., None]
    return np.where(lit, _finite(L_d), 0.0), np.where(lit, _finite(L_s), 0.0)


def face_normals(P, F):
    """Unnormalized (p1 − p0) × (p2 − p0) per face; P (V,3), F (T,3)."""
    p0, p1, p2 = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    return np.cross(p1 - p0, p2 - p0)


def _corner(a, b):
    a, b = normalize(a), normalize(b)
    ang = np.arccos(np.clip(dot(a, b), -1, 1))
    return np.where((np.sum(a * a, -1) > 0) & (np.sum(b * b, -1) > 0), ang, 0.0)


def vertex_normals(P, F, weighting="uniform"):
    """Vertex normals averaged over adjacent faces (uniform/area/angle)."""
    P = np.asarray(P, np.float64)
    fn = face_normals(P, F)
    un = normalize(fn)
    acc = np.zeros_like(P)
    p0, p1, p2 = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    if weighting == "uniform":
        w = [un, un, un]
    elif weighting == "area":
        w = [0.5 * fn] * 3
    elif weighting == "angle":
        ang = [_corner(p1 - p0, p2 - p0), _corner(p2 - p1, p0 - p1), _corner(p0 - p2, p1 - p2)]
        w = [un * a[:, None] for a in ang]
    else:
        raise ValueError(weighting)
    for k in range(3):
        np.add.at(acc, F[:, k], w[k])
    return normalize(acc)


def normal_matrix(M):
    """G = (M⁻¹)ᵀ of the upper 3×3."""
    return np.linalg.inv(np.asarray(M, np.float64)[:3, :3]).T


def shade_points(
    p,
    n,
    v,
    k_a,
    k_d,
    k_s,
    exponent,
    is_phong,
    lights,
    normalization="energy",
    two_sided=False,
    L_a=None,
    orient=True,
):
    """Sum of all lights at each point; returns (ambient, diffuse, specular).

    ``lights`` is a list of dicts: ``{"kind": "point", "position", "intensity",
    "abc"}``, ``{"kind": "spot", ..., "axis", "falloff": "linear"|"cosine",
    "cutoff" [rad], "beam" [rad], "exponent", "has_cone"}`` or
    ``{"kind": "directional", "direction" (travel), "irradiance"}``.
    ``orient=False``: no facing test (OpenGL's per-vertex lighting): every
    point with a non-zero normal is lit with ``n`` as given.
    """
    n = normalize(n)
    cos_v = dot(n, v)
    if not orient:
        front = np.sum(n * n, axis=-1) > 0
    elif two_sided:
        n = np.where((cos_v < 0)[..., None], -n, n)
        front = np.abs(cos_v) > 0
    else:
        front = cos_v > 0
    L_d = np.zeros_like(np.asarray(p, np.float64))
    L_s = np.zeros_like(L_d)
    for light in lights:
        if light["kind"] == "directional":
            l = np.broadcast_to(-normalize(light["direction"]), L_d.shape)
            E = np.broadcast_to(light["irradiance"], L_d.shape)
        else:
            delta = light["position"] - p
            d = np.linalg.norm(delta, axis=-1)
            l = normalize(delta)
            att = attenuation(d, *light.get("abc", (0.0, 0.0, 1.0)))
            if light["kind"] == "spot":
                if "to_local" in light:
                    ct = normalize((-l) @ np.asarray(light["to_local"]).T)[..., 2]
                else:
                    ct = dot(-l, normalize(light["axis"]))
                if light.get("falloff", "linear") == "linear":
                    att = att * spot_linear(ct, light["cutoff"], light["beam"])
                else:
                    att = att * spot_cosine(
                        ct, np.cos(light["cutoff"]), light["exponent"], light.get("has_cone", True)
                    )
            E = att[..., None] * light["intensity"]
        d_i, s_i = shade_light(n, v, l, E, k_d, k_s, exponent, is_phong, normalization)
        L_d += d_i
        L_s += s_i
    m = front[..., None]
    amb = np.zeros_like(L_d) if L_a is None else np.broadcast_to(np.asarray(k_a) * L_a, L_d.shape)
    return np.where(m, amb, 0.0), np.where(m, L_d, 0.0), np.where(m, L_s, 0.0)


def from_lights(lights) -> list[dict]:
    """The oracle's plain light dicts from localillum's light data model
    (point, spot, directional; ambient and area lights are left out)."""
    out = []
    for x in lights:
        if x.kind == "directional":
            out.append(
                {"kind": "directional", "direction": x.direction, "irradiance": x.irradiance}
            )
        elif x.kind in ("point", "spot"):
            a = x.attenuation
            d = {
                "kind": x.kind,
                "position": x.position,
                "intensity": x.intensity,
                "abc": (a.constant, a.linear, a.quadratic),
            }
            if x.kind == "spot":
                d.update(
                    axis=x.direction,
                    falloff=x.falloff,
                    cutoff=np.radians(x.cutoff_angle),
                    beam=np.radians(x.beam_width),
                    exponent=x.exponent,
                    has_cone=x.has_cone,
                )
            out.append(d)
    return out
