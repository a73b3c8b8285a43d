"""An envmap's radiance on a quadrature grid of the sphere: what the SH9
projection, the mean radiance (:mod:`.environment`) and the prefiltered lobes
(:mod:`.prefilter`) integrate. The rule is a product of 2-point
Gauss–Legendre in z = cos θ and the midpoint rule in φ, :data:`SUBDIVISIONS`
cells per texel along each axis, laid in the emitter's frame and evaluated
with Mitsuba's own ``emitter.eval`` along the world directions."""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

__all__ = [
    "SUBDIVISIONS",
    "RadianceGrid",
    "LocalGrid",
    "sphere_quadrature",
    "local_radiance_grid",
    "radiance_grid",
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
