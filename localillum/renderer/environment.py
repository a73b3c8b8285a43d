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
from dataclasses import dataclass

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

#: quadrature cells per texel along each axis of the latitude–longitude map
SUBDIVISIONS = 2


@dataclass(frozen=True)
class RadianceGrid:
    """Radiance of an environment on a quadrature grid.

    ``directions`` (N, 3) unit world directions *toward* the environment,
    ``solid_angle`` (N,) cell weights [sr] (sum 4π), ``radiance`` (N, 3)
    [W/(m²·sr)].
    """

    directions: np.ndarray
    solid_angle: np.ndarray
    radiance: np.ndarray


def _texel_grid(emitter) -> tuple[int, int]:
    """(rows, columns) of the map's stored data (periodic padding included)."""
    data = mi.traverse(emitter)["data"]
    return int(data.shape[0]), int(data.shape[1])


def sphere_quadrature(n_theta: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (N, 3) and weights (N,) [sr] of the product rule of
    the module docs, in Mitsuba's envmap convention (y up,
    :math:`\\omega = (\\sin\\phi\\sin\\theta, \\cos\\theta, -\\cos\\phi\\sin\\theta)`)."""
    z_edges = np.cos(np.linspace(0.0, math.pi, n_theta + 1))  # decreasing
    mid, half = 0.5 * (z_edges[:-1] + z_edges[1:]), 0.5 * (z_edges[:-1] - z_edges[1:])
    g = 1.0 / math.sqrt(3.0)  # 2-point Gauss–Legendre nodes ±1/√3, weights 1
    z = np.stack([mid - g * half, mid + g * half], axis=1).reshape(-1)
    wz = np.repeat(half, 2)  # ∫ dz over the cell, split between its 2 nodes
    phi = (np.arange(n_phi) + 0.5) * (2.0 * math.pi / n_phi)
    Z, P = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(np.maximum(1.0 - Z * Z, 0.0))
    d = np.stack([np.sin(P) * r, Z, -np.cos(P) * r], axis=-1).reshape(-1, 3)
    return d, np.repeat(wz * (2.0 * math.pi / n_phi), n_phi)


@dataclass(frozen=True)
class LocalGrid:
    """The quadrature grid of an envmap in the emitter's frame (see
    :func:`local_radiance_grid`): ``local`` (N, 3) directions, ``weights`` (N,)
    [sr], ``radiance`` (N, 3), laid as ``2·n_cells_theta`` rows (2 nodes in z
    per cell) × ``n_phi`` columns; ``to_local`` (3, 3) turns world directions
    into ``local``'s frame; ``texel_rows``/``texel_cols`` the map's size."""

    local: np.ndarray
    weights: np.ndarray
    radiance: np.ndarray
    world: np.ndarray
    n_cells_theta: int
    n_phi: int
    texel_rows: int
    texel_cols: int
    to_local: np.ndarray


def local_radiance_grid(emitter, subdivisions: int = SUBDIVISIONS) -> LocalGrid:
    """Mitsuba's radiance of ``emitter`` at the nodes of
    :func:`sphere_quadrature` (see module docs): laid in the emitter's frame
    with :data:`SUBDIVISIONS` cells per texel along θ and φ, evaluated along
    the world directions ``to_world`` turns them into."""
    rows, cols = _texel_grid(emitter)
    n_t, n_p = max(rows - 1, 1) * subdivisions, cols * subdivisions
    local, weights = sphere_quadrature(n_t, n_p)
    M = np.asarray(mi.traverse(emitter)["to_world"].matrix.numpy(), np.float64).reshape(4, 4)
    R = M[:3, :3]
    if np.allclose(R.T @ R, np.eye(3), atol=1e-5):
        world = local @ R.T
        world /= np.linalg.norm(world, axis=1, keepdims=True)
        to_local = R.T
    else:  # not a rotation: integrate Mitsuba's (distorted) lookup over world directions
        world, to_local = local, np.eye(3)
    si = dr.zeros(mi.SurfaceInteraction3f, len(world))
    w32 = np.ascontiguousarray(-world, np.float32)
    si.wi = mi.Vector3f(w32[:, 0], w32[:, 1], w32[:, 2])  # eval looks along −wi
    L = emitter.eval(si)
    radiance = np.asarray(L.numpy(), np.float64).reshape(3, -1).T
    return LocalGrid(local, weights, radiance, world, n_t, n_p, rows, cols, to_local)


def radiance_grid(emitter, subdivisions: int = SUBDIVISIONS) -> RadianceGrid:
    """:func:`local_radiance_grid` in world directions."""
    g = local_radiance_grid(emitter, subdivisions)
    return RadianceGrid(g.world, g.weights, g.radiance)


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
