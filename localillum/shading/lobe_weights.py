"""The prefiltered environment's lobe weights and exponent ladder.

W(α, n·v) = ∫ f(l, v)·cos θ_l dω_l over the hemisphere of a unit-radiance
sky, for the Phong lobe (about r) and the Blinn-Phong lobe (about n, in h),
in the energy or classic normalization (docs/design.md §5): the weight that
makes a prefiltered lookup exact under a uniform environment. Tabulated at
:data:`LEVEL_EXPONENTS` (the prefiltered map's levels, 2^j − 1) × :data:`W_ANGLES`
angles of v; the renderer's prefiltered maps (:mod:`localillum.renderer.prefilter`)
use the same ladder, and :func:`localillum.shading.model.prefiltered_specular`
interpolates both.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["LEVELS_PER_OCTAVE", "LEVEL_EXPONENTS", "W_ANGLES", "lobe_weight_table"]

#: levels per doubling of 1 + α: exponents 2^j − 1
LEVELS_PER_OCTAVE = 1
#: the exponents of the table (0 … 1023); α above the last uses the last level (a
#: blurrier reflection than the lobe's; the fits of the documentation scenes stay below 200)
LEVEL_EXPONENTS = tuple(
    2.0 ** (j / LEVELS_PER_OCTAVE) - 1.0 for j in range(10 * LEVELS_PER_OCTAVE + 1)
)
#: W table: nodes in the angle of v from n (0 … π/2)
W_ANGLES = 65


def _phong_weight(exponent: float, mu: np.ndarray, energy: bool, n: int = 2000) -> np.ndarray:
    """∫_{Ω+(n)} f·cos of the Phong lobe about r (energy: (α+2)/2π (ω·r)^α (n·ω);
    classic: (ω·r)^α / π), for n·v = n·r = μ."""
    u = (np.arange(n) + 0.5) / n  # u = c^(α+1): ∫ c^α g(c) dc = ∫ g du / (α+1)
    c = u ** (1.0 / (exponent + 1.0))
    s = np.sqrt(np.maximum(1 - c * c, 0))
    mu = np.asarray(mu, np.float64)[:, None]
    a = mu * c[None, :]
    b = np.sqrt(np.maximum(1 - mu * mu, 0)) * s[None, :]
    ratio = np.clip(-a / np.where(b > 0, b, 1), -1, 1)
    inside = a >= b
    if energy:  # ∫_0^{2π} max(a + b cos φ, 0) dφ
        g = np.where(
            inside,
            2 * math.pi * a,
            2 * (a * np.arccos(ratio) + np.sqrt(np.maximum(b * b - a * a, 0))),
        )
        return (exponent + 2) / (2 * math.pi) / (exponent + 1) * g.mean(axis=1)
    g = np.where(inside, 2 * math.pi, 2 * np.arccos(ratio))  # ∫ [a + b cos φ > 0] dφ
    return g.mean(axis=1) / (math.pi * (exponent + 1))


def _blinn_weight(
    exponent: float, mu: np.ndarray, energy: bool, nu: int = 256, nphi: int = 128
) -> np.ndarray:
    """∫_{Ω+(n)} f·cos of the Blinn-Phong lobe, integrated over the half vector h
    (dω = 4 (v·h) dω_h), for n·v = μ."""
    u = (np.arange(nu) + 0.5) / nu  # u = cos^(α+1) θ_h
    ch = u ** (1.0 / (exponent + 1.0))
    sh = np.sqrt(np.maximum(1 - ch * ch, 0))
    phi = (np.arange(nphi) + 0.5) * (math.pi / nphi)  # symmetric in φ: [0, π] × 2
    out = []
    for m in np.asarray(mu, np.float64):
        sv = math.sqrt(max(1 - m * m, 0))
        vh = sv * sh[:, None] * np.cos(phi)[None, :] + m * ch[:, None]
        cos_o = 2 * vh * ch[:, None] - m  # n·ω, ω = 2(v·h)h − v
        ok = (vh > 0) & (cos_o > 0)
        f = (exponent + 8) / (8 * math.pi) * cos_o if energy else np.full_like(cos_o, 1 / math.pi)
        val = np.where(ok, f * 4 * vh, 0.0)
        out.append(val.mean() * 2 * math.pi / (exponent + 1))
    return np.array(out)


@functools.cache
def lobe_weight_table(is_phong: bool, normalization: str) -> np.ndarray:
    """W (levels, :data:`W_ANGLES`) at :data:`LEVEL_EXPONENTS` × θ_v = kπ/(2(W_ANGLES−1))."""
    energy = normalization == "energy"
    mu = np.cos(np.arange(W_ANGLES) * (0.5 * math.pi / (W_ANGLES - 1)))
    fn = _phong_weight if is_phong else _blinn_weight
    return np.stack([fn(e, mu, energy) for e in LEVEL_EXPONENTS])
