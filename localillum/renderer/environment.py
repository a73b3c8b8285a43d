r"""Environment maps → local lights (``RenderConfig.environment``).

An ``envmap`` emitter is distant radiance :math:`L(\omega)` [W/(m²·sr)]
arriving from every world direction ω. The local model represents it in one
of four ways, each a render-time setting:

- ``ambient``: the map's mean radiance :math:`\bar L = \frac{1}{4\pi}\int L\,d\omega`
  as an ambient light — the lecture's ambient term :math:`k_a \bar L A`
  (times ambient occlusion A when ``ao_samples > 0``);
- ``sh9``: the 9 real spherical-harmonic coefficients of L (bands 0–2), whose
  irradiance :math:`E(\mathbf n)` gives the diffuse term :math:`k_d E / \pi`
  (Ramamoorthi & Hanrahan 2001, "An efficient representation for irradiance
  environment maps"; times A when asked); no specular;
- ``prefiltered``: ``sh9`` for the diffuse term plus the specular reflection
  of the map prefiltered with each material's lobe (:mod:`.prefilter`);
- ``directional``: K directional lights with shadows, drawn by Mitsuba's own
  importance sampling of the map (``emitter.sample_direction``, luminance ×
  sin θ) at K stratified points of the unit square, each with irradiance
  :math:`E_k = L(\omega_k) / (K\,p(\omega_k))` [W/m²]. Their sum is an
  unbiased estimate of the integral Mitsuba's ``direct`` computes, with the
  same directions at every pixel: it converges to Mitsuba as K grows (the
  environment analogue of an area light as K point lights). Deterministic by
  seed.

In every mode, the environment's mirror image in delta-reflection lobes is
added by :mod:`.mirror` (``envmap.eval`` along the reflected direction).

The integrals (mean, SH projection) are a product quadrature over the
sphere in the *emitter's* frame: :data:`SUBDIVISIONS` × the map's texel grid
in each axis, cells uniform in θ and φ, each cell with 2 Gauss–Legendre nodes
in z = cos θ (weights: the cell's solid angle
:math:`(\cos\theta_0 - \cos\theta_1)\,\Delta\phi`, halved; they sum to 4π)
at the φ centre. The rule integrates every SH basis function of bands 0–2
exactly (polynomials of degree ≤ 3 in z times trigonometric polynomials in
φ), in any rotated frame, so a constant map has exactly L00 and nothing else.
The radiance at the nodes is Mitsuba's own ``emitter.eval`` (its bilinear
interpolation, ``scale`` and ``to_world``) along the node's world direction:
the coefficients are those of exactly what Mitsuba renders, whatever its
texel layout. (A ``to_world`` that is not a rotation distorts Mitsuba's
lookup; the grid is then laid in world space, which integrates that too.)
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..scene.emitters import stratified_unit_square
from ..shading.lights import (
    AmbientLight,
    DirectionalLight,
    PrefilteredEnvironmentLight,
    SHEnvironmentLight,
)
from .envmap_grid import (
    SUBDIVISIONS,
    LocalGrid,
    RadianceGrid,
    local_radiance_grid,
    radiance_grid,
    sphere_quadrature,
)

__all__ = [
    "SUBDIVISIONS",
    "RadianceGrid",
    "sphere_quadrature",
    "radiance_grid",
    "sh_basis",
    "sh9_coefficients",
    "mean_radiance",
    "directional_samples",
    "LocalGrid",
    "local_radiance_grid",
    "environment_lights",
]


def sh_basis(d: np.ndarray) -> np.ndarray:
    """The 9 real SH basis functions at unit directions ``d`` (N, 3) → (N, 9).

    Ramamoorthi & Hanrahan 2001, eq. 3, in the order of
    :data:`~localillum.shading.lights.SH9_BAND`: Y00 = 1/(2√π);
    Y1,(−1,0,1) = √(3/4π)·(y, z, x); Y2,(−2,−1,1) = √(15/4π)·(xy, yz, xz);
    Y20 = √(5/16π)·(3z² − 1); Y22 = √(15/16π)·(x² − y²).
    """
    d = np.asarray(d, np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    c1 = math.sqrt(3 / (4 * math.pi))
    c2 = math.sqrt(15 / (4 * math.pi))
    return np.stack(
        [
            np.full_like(x, 0.5 / math.sqrt(math.pi)),
            c1 * y,
            c1 * z,
            c1 * x,
            c2 * x * y,
            c2 * y * z,
            math.sqrt(5 / (16 * math.pi)) * (3 * z * z - 1),
            c2 * x * z,
            math.sqrt(15 / (16 * math.pi)) * (x * x - y * y),
        ],
        axis=-1,
    )


def sh9_coefficients(grid: RadianceGrid) -> np.ndarray:
    """(9, 3) coefficients :math:`L_{lm} = \\int L(\\omega) Y_{lm}(\\omega)\\,d\\omega`."""
    Y = sh_basis(grid.directions) * grid.solid_angle[:, None]
    return Y.T @ grid.radiance


def mean_radiance(grid: RadianceGrid) -> np.ndarray:
    """:math:`\\bar L = \\frac{1}{4\\pi}\\int L\\,d\\omega` [W/(m²·sr)] per channel."""
    return grid.solid_angle @ grid.radiance / grid.solid_angle.sum()


def directional_samples(emitter, k: int, seed: int, name: str = "envmap") -> list:
    """K directional lights drawn from ``emitter`` (see module docs).

    Samples whose density is 0 (black parts of the map) carry no light and
    are dropped, but still count in the 1/K: the estimate stays unbiased.
    """
    u = stratified_unit_square(k, seed)
    it = dr.zeros(mi.Interaction3f, k)
    u32 = u.astype(np.float32)
    ds, weight = emitter.sample_direction(it, mi.Point2f(u32[:, 0], u32[:, 1]))
    d = np.asarray(ds.d.numpy(), np.float64).reshape(3, -1).T
    w = np.asarray(mi.Color3f(weight).numpy(), np.float64).reshape(3, -1).T
    pdf = np.asarray(ds.pdf.numpy(), np.float64).reshape(-1)
    out = []
    for j in range(k):
        if not (pdf[j] > 0 and np.all(np.isfinite(w[j])) and np.any(w[j] > 0)):
            continue
        out.append(DirectionalLight(-d[j], np.maximum(w[j], 0.0) / k, name=f"{name}[{j}]"))
    return out


def environment_lights(emitter, mode: str, k: int, seed: int, name: str, cache: dict) -> list:
    """The local lights of an environment emitter under ``mode``
    (``ambient`` | ``sh9`` | ``directional``); the radiance grid is computed
    once per emitter and kept in ``cache``."""
    if mode == "directional":
        key = ("directional", int(k), int(seed))
        if key not in cache:
            cache[key] = directional_samples(emitter, int(k), int(seed), name)
        return cache[key]
    if mode not in ("ambient", "sh9", "prefiltered"):
        raise ValueError(
            f"environment mode {mode!r}: choose ambient, sh9, prefiltered or directional"
        )
    if "grid" not in cache:
        cache["grid"] = radiance_grid(emitter)
    grid = cache["grid"]
    if mode == "ambient":
        if "ambient" not in cache:
            cache["ambient"] = [AmbientLight(mean_radiance(grid), name=f"{name} (mean radiance)")]
        return cache["ambient"]
    if "sh9" not in cache:
        cache["sh9"] = [SHEnvironmentLight(sh9_coefficients(grid), name=f"{name} (SH9)")]
    if mode == "sh9":
        return cache["sh9"]
    if "prefiltered" not in cache:
        from .prefilter import prefilter

        cache["prefiltered"] = [
            PrefilteredEnvironmentLight(prefilter(emitter), name=f"{name} (prefiltered)")
        ]
    return cache["sh9"] + cache["prefiltered"]
