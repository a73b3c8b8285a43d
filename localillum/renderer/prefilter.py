r"""A reflection map prefiltered with the specular lobe (``environment="prefiltered"``).

The specular radiance an energy-normalized Phong lobe reflects from distant
radiance :math:`L(\omega)` is

.. math:: L_s(\mathbf v) = k_s \int_{\Omega^+(\mathbf n)} L(\omega)\,
          \tfrac{\alpha+2}{2\pi}\max(\omega\cdot\mathbf r, 0)^\alpha
          \,(\mathbf n\cdot\omega)\,d\omega,
          \qquad \mathbf r = \mathrm{reflect}(\mathbf v, \mathbf n).

The classic local answer (Miller & Hoffman 1984; Heidrich & Seidel 1999 for
Phong lobes; the "split sum" of real-time engines) separates it into

.. math:: L_s \approx k_s\, W(\alpha, \mathbf n\cdot\mathbf v)\; P(\mathbf r, \alpha),
          \qquad P(\mathbf r, \alpha) =
          \frac{\int L(\omega)\max(\omega\cdot\mathbf r,0)^\alpha d\omega}
          {\int \max(\omega\cdot\mathbf r,0)^\alpha d\omega}

- :math:`P` is the map convolved with the normalized lobe: a table over
  exponents (:data:`LEVEL_EXPONENTS`, :math:`1+\alpha_j = 2^j`) of
  latitude–longitude maps in the emitter's frame, built here with Dr.Jit
  once per envmap content (cached in process and on disk, :mod:`..cache`),
  looked up bilinearly along r and interpolated linearly in
  :math:`\log_2(1+\alpha)` between levels;
- :math:`W` is the lobe's weight ∫ f·cos (its directional albedo under a
  uniform environment; with the horizon clip), a NumPy table over
  (α, angle of v) computed once per lobe and normalization
  (:func:`lobe_weight_table`).

The product is exact when L is constant (Mitsuba's ``direct`` on a uniform
envmap is matched up to its own noise, whatever α and n·v) and when the lobe
is narrow; what it drops is the correlation of L with the cosine and horizon
over the lobe (a wide lobe at grazing angles). **Blinn-Phong**: the
:math:`(\mathbf n\cdot\mathbf h)^\alpha` lobe is looked up along r with the
standard Phong-equivalent exponent :math:`\alpha/4` (the n·h lobe, mapped to
ω, is about a Phong lobe of a quarter of the exponent around r); its W is the
exact ∫ f·cos of the n·h lobe, so a uniform environment is still exact.
Diffuse light comes from SH9 (:mod:`.environment`); with ``ao_samples > 0``
both it and the specular term are multiplied by the ambient occlusion A (the
usual "specular occlusion ≈ AO" approximation: without it the specular
reflection of an object standing on a floor sees the sky through the floor,
+35 % on the roughconductor documentation scene).

Construction of level j (exponent e), in NumPy (float64; a one-off
precompute per map, see :func:`_level` for why not Dr.Jit): the radiance grid
of :func:`~.environment.local_radiance_grid` (Mitsuba's own ``emitter.eval``,
2 × 2 cells per texel, 2 Gauss–Legendre nodes in cos θ per cell) has its
columns merged in blocks of about :data:`INPUT_SPACING` × σ (σ = 1/√(e+1) the
lobe's angular width, capped at :data:`MAX_SIGMA`); the output lat-long grid
has rows at θ = iπ/(n−1) (poles included, spacing about
:data:`OUTPUT_SPACING` × σ but no finer than a texel) and columns at the input
blocks' centres φ = 2π(c+½)/m. Every output node is the lobe-weighted sum over
every input node whose row is within the angle where the lobe falls below
:data:`LOBE_CUTOFF` of its peak, normalized by the discrete lobe weight, so a
constant map gives exactly its value. No random numbers and no threaded
reductions: the table does not depend on the core count.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import mitsuba as mi
import numpy as np

from ..shading.lobe_weights import LEVEL_EXPONENTS, LEVELS_PER_OCTAVE, lobe_weight_table
from .envmap_grid import SUBDIVISIONS, local_radiance_grid

__all__ = [
    "LEVELS_PER_OCTAVE",
    "LEVEL_EXPONENTS",
    "LOBE_CUTOFF",
    "Prefiltered",
    "prefilter",
    "prefilter_grid",
    "lobe_weight_table",
    "brute_force",
]

#: input blocks and output spacing, in units of the lobe width σ = 1/√(e+1)
INPUT_SPACING = 0.25
OUTPUT_SPACING = 1 / 6
#: σ is capped here for wide lobes (e ≈ 0: a hemisphere) so that they are resolved too
MAX_SIGMA = 0.1
#: the window of an output direction: where the lobe is above this fraction of its peak
LOBE_CUTOFF = 1e-5


@dataclass(frozen=True)
class Prefiltered:
    """The prefiltered levels of one environment (NumPy, float32-ready).

    ``data`` (N, 3): every level's lat-long grid, flattened and concatenated;
    ``offset``, ``rows``, ``cols`` (L,): where level j starts and its shape;
    ``exponents`` (L,); ``to_local`` (3, 3): world → emitter-frame rotation
    (the grid's directions are in that frame).
    """

    data: np.ndarray
    offset: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    exponents: np.ndarray
    to_local: np.ndarray

    def level(self, j: int) -> np.ndarray:
        """Level ``j`` as a (rows, cols, 3) array."""
        o, r, c = int(self.offset[j]), int(self.rows[j]), int(self.cols[j])
        return self.data[o : o + r * c].reshape(r, c, 3)


def _sigma(e: float) -> float:
    return min(1.0 / math.sqrt(e + 1.0), MAX_SIGMA)


def _cutoff_angle(e: float) -> float:
    """Largest angle from r at which cos^e reaches :data:`LOBE_CUTOFF` (π/2 for e ≤ 0)."""
    if e <= 0:
        return 0.5 * math.pi
    return math.acos(min(1.0, LOBE_CUTOFF ** (1.0 / e)))


def _level(local, weights, radiance, n_cells_theta, n_phi, texel_rows, texel_cols, e):
    """Level of exponent ``e`` (see module docs) → (rows, cols, 3) float64.

    The input is the radiance grid with its columns merged in blocks of about
    :data:`INPUT_SPACING` × σ (weights summed, radiance weight-averaged, the
    node at the block's centre); its rows (2 Gauss–Legendre nodes in cos θ a
    cell) are kept. On such a product grid the lobe between an output row θ_o
    and an input row θ_i depends on the columns only through Δφ, so each
    output row is a sum over input rows of circular convolutions in φ: one
    FFT per row pair (NumPy's pocketfft, float64; Dr.Jit has no FFT). The
    output columns are the input's block centres; input rows farther than the
    lobe's :data:`LOBE_CUTOFF` angle from θ_o are skipped (their lobe is below
    the cutoff everywhere).
    """
    sigma = _sigma(e)
    n_rows = 2 * n_cells_theta
    cell_p = 2.0 * math.pi / n_phi
    g_p = max(1, int(INPUT_SPACING * sigma / cell_p))
    while n_phi % g_p:
        g_p -= 1
    C = n_phi // g_p
    g_t = max(1, int(INPUT_SPACING * sigma / (math.pi / n_cells_theta)))
    starts = np.arange(0, n_rows, 2 * g_t)  # whole cells of 2 z-nodes
    w = weights.reshape(n_rows, n_phi)
    wL = (radiance * weights[:, None]).reshape(n_rows, n_phi, 3)
    wz = w[:, 0] * local.reshape(n_rows, n_phi, 3)[:, 0, 1]
    w_in = np.add.reduceat(w.reshape(n_rows, C, g_p).sum(axis=2)[:, 0], starts)
    wL_in = np.add.reduceat(wL.reshape(n_rows, C, g_p, 3).sum(axis=2), starts, axis=0)
    z_in = np.add.reduceat(wz, starts) / np.add.reduceat(w[:, 0], starts)
    theta_in = np.arccos(np.clip(z_in, -1, 1))  # the rows' weighted mean height
    F_in = np.fft.rfft(wL_in, axis=1)  # (rows, C/2+1, 3)
    h = OUTPUT_SPACING * max(sigma, math.pi / max(texel_rows - 1, 1))
    out_rows = int(np.clip(math.ceil(math.pi / h) + 1, 5, max(4 * texel_rows, 5)))
    theta_out = np.arange(out_rows) * (math.pi / (out_rows - 1))
    dphi = np.arange(C) * (2.0 * math.pi / C)
    cap = _cutoff_angle(e)
    out = np.empty((out_rows, C, 3))
    for o, t_o in enumerate(theta_out):
        rows = np.nonzero(np.abs(theta_in - t_o) <= cap + 1e-9)[0]
        if len(rows) == 0:
            rows = np.array([int(np.argmin(np.abs(theta_in - t_o)))])
        ti = theta_in[rows][:, None]
        c = np.cos(t_o) * np.cos(ti) + np.sin(t_o) * np.sin(ti) * np.cos(dphi)[None, :]
        lobe = np.where(c > 0, np.maximum(c, 0) ** e, 0.0) if e > 0 else (c > 0).astype(float)
        norm = float(np.sum(lobe.sum(axis=1) * w_in[rows]))
        conv = np.fft.irfft(
            np.einsum("rk,rkc->kc", np.fft.rfft(lobe, axis=1), F_in[rows]), n=C, axis=0
        )
        out[o] = conv / (norm if norm > 0 else 1.0)
    return out


def prefilter_grid(
    local, weights, radiance, n_cells_theta, n_phi, texel_rows, texel_cols, to_local
):
    """:class:`Prefiltered` of a radiance quadrature grid (see module docs)."""
    levels = [
        _level(local, weights, radiance, n_cells_theta, n_phi, texel_rows, texel_cols, e)
        for e in LEVEL_EXPONENTS
    ]
    rows = np.array([x.shape[0] for x in levels], np.int64)
    cols = np.array([x.shape[1] for x in levels], np.int64)
    offset = np.concatenate([[0], np.cumsum(rows * cols)[:-1]])
    data = np.concatenate([x.reshape(-1, 3) for x in levels])
    return Prefiltered(data, offset, rows, cols, np.array(LEVEL_EXPONENTS), np.asarray(to_local))


def input_subdivisions(emitter) -> int:
    """Quadrature cells per texel so that the narrowest lobe of the table is
    resolved (:data:`INPUT_SPACING` × its σ), at least
    :data:`~.envmap_grid.SUBDIVISIONS`: a small map is refined, a large one is not."""
    rows = int(mi.traverse(emitter)["data"].shape[0])
    texel = math.pi / max(rows - 1, 1)
    need = texel / (INPUT_SPACING * _sigma(LEVEL_EXPONENTS[-1]))
    return max(SUBDIVISIONS, int(math.ceil(need)))


def _content_key(emitter) -> str:
    p = mi.traverse(emitter)
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(p["data"].numpy(), np.float32).tobytes())
    h.update(np.asarray(p["to_world"].matrix.numpy(), np.float64).tobytes())
    scale = p["scale"] if "scale" in p.keys() else 1.0
    h.update(np.float64(float(np.asarray(scale).reshape(-1)[0])).tobytes())
    h.update(
        repr((LEVEL_EXPONENTS, INPUT_SPACING, OUTPUT_SPACING, MAX_SIGMA, LOBE_CUTOFF)).encode()
    )
    return h.hexdigest()[:32]


_MEMORY: dict[str, Prefiltered] = {}


def prefilter(emitter) -> Prefiltered:
    """The prefiltered levels of an ``envmap`` emitter, cached by its content
    (texels, ``to_world``, ``scale`` and the construction constants) in this
    process and on disk (``$LOCALILLUM_CACHE/prefiltered``, a verified ``.npz``)."""
    key = _content_key(emitter)
    if key in _MEMORY:
        return _MEMORY[key]
    pf = _read_disk(key)
    if pf is None:
        g = local_radiance_grid(emitter, input_subdivisions(emitter))
        pf = prefilter_grid(
            g.local, g.weights, g.radiance, g.n_cells_theta, g.n_phi, g.texel_rows,
            g.texel_cols, g.to_local,
        )  # fmt: skip
        _write_disk(key, pf)
    _MEMORY[key] = pf
    return pf


_FIELDS = ("data", "offset", "rows", "cols", "exponents", "to_local")


def _read_disk(key: str) -> Prefiltered | None:
    from .. import cache

    path = cache.entry_path("prefiltered", key, ".npz")
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or int(z["schema"]) != cache.SCHEMA:
                return None
            pf = Prefiltered(*(np.array(z[f]) for f in _FIELDS))
    except (OSError, KeyError, ValueError):
        return None
    ok = (
        pf.data.ndim == 2
        and pf.data.shape[1] == 3
        and np.all(np.isfinite(pf.data))
        and len(pf.exponents) == len(LEVEL_EXPONENTS)
        and int(np.sum(pf.rows * pf.cols)) == len(pf.data)
    )
    return pf if ok else None


def _write_disk(key: str, pf: Prefiltered) -> None:
    import os
    import tempfile

    from .. import cache

    path = cache.entry_path("prefiltered", key, ".npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=key, schema=cache.SCHEMA, **{k: getattr(pf, k) for k in _FIELDS})
        os.replace(tmp, path)
    except OSError:  # the cache is an optimisation, never a failure
        pass


# ----------------------------------------------------------------- the oracle


def brute_force(directions, weights, radiance, r, e) -> np.ndarray:
    """NumPy oracle of P: Σ L·max(ω·r,0)^e w / Σ max(ω·r,0)^e w over every node (float64)."""
    c = np.asarray(r, np.float64) @ np.asarray(directions, np.float64).T  # (M, N)
    lobe = np.where(c > 0, np.maximum(c, 0) ** e, 0.0) * weights[None, :]
    return (lobe @ radiance) / lobe.sum(axis=1, keepdims=True)


# ----------------------------------------------------------------- W(α, θ_v)
