r"""Fitted materials: the local model least-squares fitted to Mitsuba's ``bsdf.eval``.

The method of Ngan, Durand & Matusik (2005), who fitted Blinn-Phong and other
analytic models to measured BRDFs: choose the local model's parameters
(k_d, k_s, α and the lobe, docs/design.md §5, energy normalization) that make its
BRDF × cos θ closest to what Mitsuba's ``direct`` integrator multiplies a
delta light by, ``bsdf.eval(ctx, si, wo)`` = f(wi, wo)·cos θ_o, over a
stratified set of direction pairs.

Model, per RGB channel, with ``wi`` = v (to the viewer) and ``wo`` = l (to the
light), both in the shading frame (n = +z):

.. math:: m(\mathbf v, \mathbf l) = \Big(\frac{k_d\,t}{\pi}
          + k_s\,N(\alpha)\,\max(x, 0)^\alpha\Big)\cos\theta_l,
          \qquad x = \mathbf n\cdot\mathbf h \;(\text{Blinn-Phong}),\;
          \mathbf r\cdot\mathbf v \;(\text{Phong})

with N = (α+8)/8π or (α+2)/2π, and ``t`` the diffuse *basis*: Mitsuba's
own ``eval_diffuse_reflectance`` where the BSDF defines it by a texture
(``diffuse``, ``roughplastic``, ``plastic``, ``principled``, …; then k_d is
a per-channel **scale of the texture**, see below), else 1 (k_d a constant:
conductors, dielectrics, blends with them).

Direction pairs (:func:`direction_pairs`): midpoints of a grid in
Rusinkiewicz's (1998) half/difference angles (θ_h, φ_h, θ_d, φ_d), θ_h
spaced as u² so the specular peak is resolved down to ~2·10⁻⁴ rad, each pair
weighted by its share of the measure :math:`\cos\theta_v\,d\omega_v\,d\omega_l`
(:math:`d\omega_v d\omega_l = 4\cos\theta_d\,d\omega_h\,d\omega_d`; the
extra cos θ_v is the projected area a view direction covers on screen).

Loss (:data:`LOSSES`): ``"cbrt"`` (default) compares cube roots,
:math:`g(x) = (x+\varepsilon)^{1/3} - \varepsilon^{1/3}`, because CIELAB
lightness — what ΔE2000 measures — is :math:`116\,(Y/Y_n)^{1/3} - 16`: a
plain L2 of BRDF×cos (``"linear"``, Ngan et al.'s metric) is dominated by the
specular peak and grazing Fresnel, and leaves the dim microfacet tails, where
ΔE is large, unfitted. ε = 10⁻³ × the weighted mean of the target keeps
g differentiable at 0 (CIELAB is linear below Y/Y_n ≈ 0.009).

Solver: the model is linear in (k_d, k_s) for a fixed α, so α is found by a
1-D search (48-point log grid, then golden-section refinement, hand-written:
SciPy is not a dependency) over the *projected* residual — for each α the
best (k_d, k_s) ≥ 0 per channel in closed form (2×2 non-negative least
squares; variable projection, Golub & Pereyra 1973). The cube-root loss
enters that search to first order, as the weighted L2
:math:`\sum w\,g'(y)^2 (m - y)^2` (Lab's local sensitivity), so each α
costs a few dot products; the residual is then reported in the exact loss.
This is deterministic and needs no learning rate; Dr.Jit's ``mi.ad.Adam``
would optimize the same loss with hyper-parameters to tune and no guarantee
of finding the global α. Both lobes are fitted; the smaller residual wins.

Residual (reported, and compared with the hand mapping's in ``auto`` mode):
:math:`\sqrt{\sum w\,(g(m)-g(y))^2 / \sum w\,g(y)^2}` — 0 for an exact
model, 1 for a model that is 0 everywhere.

Textures: k_d is a **scale of the texture** — one RGB factor per material
applied to ``eval_diffuse_reflectance`` per pixel — fitted jointly over a
stratified grid of surface positions (uv) where any parameter is spatially
varying. The diffuse term of every texture-reflectance BSDF in Mitsuba is
linear in that texture (except ``nonlinear`` plastics), so one factor keeps
the texture's detail exactly while fitting the BSDF's Fresnel transmission;
a fit per texel range would multiply the fits by the number of ranges and
quantize the texture. k_s and α are one value per fit: a textured roughness,
metallic or blend weight is averaged by this fit, and fitted per point by a
table of such fits over its values instead (:mod:`localillum.scene.point_fit`).

References
----------
- Ngan, A., Durand, F., Matusik, W. (2005). Experimental analysis of BRDF
  models. *Eurographics Symposium on Rendering*, 117–126.
- Rusinkiewicz, S. (1998). A new change of variables for efficient BRDF
  representation. *Eurographics Workshop on Rendering*.
- Golub, G., Pereyra, V. (1973). The differentiation of pseudo-inverses and
  nonlinear least squares problems whose variables separate. *SIAM J. Numer.
  Anal.* 10(2), 413–432.
- Kiefer, J. (1953). Sequential minimax search for a maximum (golden-section
  search). *Proc. AMS* 4(3), 502–506.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "FIT_VERSION",
    "LOSSES",
    "DEFAULT_LOSS",
    "ALPHA_MAX",
    "LOBES",
    "PairSet",
    "LobeFit",
    "MaterialFit",
    "direction_pairs",
    "uv_grid",
    "sample_bsdf",
    "lobe_basis",
    "loss_transform",
    "fit_samples",
    "residual",
    "fit_bsdf",
    "fit_cache_dir",
]

#: changes whenever the fit's method changes (part of the disk cache key)
FIT_VERSION = "fit-v4"  # v4: the exponent is "exponent" (was "alpha")
LOSSES = ("cbrt", "linear")
DEFAULT_LOSS = "cbrt"
LOBES = ("blinn-phong", "phong")
#: largest exponent the search considers (a 10⁻³ rad wide lobe)
ALPHA_MAX = 1e5
#: ε of the cube-root loss, relative to the weighted mean of the target
CBRT_EPS_REL = 1e-3
#: points of the initial log grid of the α search, and its final width in log(1 + α)
ALPHA_GRID = 48
ALPHA_TOL = 1e-3
#: the default direction-pair grid (θ_h, φ_h, θ_d, φ_d) and uv grid side
#: (an isotropic BSDF is invariant under a rotation about n, so one φ_h suffices)
ISOTROPIC_GRID = (48, 1, 24, 24)
ANISOTROPIC_GRID = (32, 8, 16, 16)
#: the same over a uv grid (textured parameters)
TEXTURED_ISOTROPIC_GRID = (32, 1, 12, 12)
TEXTURED_ANISOTROPIC_GRID = (24, 4, 12, 12)
#: reweighted searches of the cube-root loss
IRLS_ITERATIONS = 3
DEFAULT_UV_SIDE = 6


# ----------------------------------------------------------------- samples


@dataclass(frozen=True)
class PairSet:
    """Direction pairs in the shading frame (n = +z): ``wi`` to the viewer,
    ``wo`` to the light, both unit and above the horizon, and ``weight`` the
    share of :math:`\\cos\\theta_v\\,d\\omega_v\\,d\\omega_l` of each pair [sr²]."""

    wi: np.ndarray  # (N, 3)
    wo: np.ndarray  # (N, 3)
    weight: np.ndarray  # (N,)
    grid: tuple[int, int, int, int]

    def __len__(self) -> int:
        return len(self.weight)


def direction_pairs(grid: tuple[int, int, int, int] = ISOTROPIC_GRID) -> PairSet:
    r"""The stratified direction pairs of the fit (module docs).

    Midpoints of ``grid`` = (n_θh, n_φh, n_θd, n_φd) cells in Rusinkiewicz's
    coordinates: θ_h = (π/2)u², φ_h, θ_d ∈ [0, π/2), φ_d ∈ [0, 2π) uniform;
    ``wi`` = R_z(φ_h) R_y(θ_h) d(θ_d, φ_d), ``wo`` = 2(wi·h)h − wi. Pairs with
    either direction within 10⁻⁴ of the horizon are dropped (both Mitsuba
    and the local model are 0 there). Weights: the Jacobian
    :math:`4\cos\theta_d\sin\theta_h\sin\theta_d\,\pi u` times the cell size
    and cos θ_v.
    """
    n_th, n_ph, n_td, n_pd = (int(g) for g in grid)
    if min(n_th, n_ph, n_td, n_pd) < 1:
        raise ValueError(f"direction_pairs: grid {grid} must be positive")
    u = (np.arange(n_th) + 0.5) / n_th
    th = 0.5 * np.pi * u * u
    dth = np.pi * u / n_th  # dθ_h/du · du
    ph = (np.arange(n_ph) + 0.5) / n_ph * 2 * np.pi
    td = (np.arange(n_td) + 0.5) / n_td * 0.5 * np.pi
    pd = (np.arange(n_pd) + 0.5) / n_pd * 2 * np.pi
    TH, PH, TD, PD = np.meshgrid(th, ph, td, pd, indexing="ij")
    DTH = np.meshgrid(dth, ph, td, pd, indexing="ij")[0]
    ct, st, cp, sp = np.cos(TH), np.sin(TH), np.cos(PH), np.sin(PH)
    h = np.stack([st * cp, st * sp, ct], -1)
    dx, dy, dz = np.sin(TD) * np.cos(PD), np.sin(TD) * np.sin(PD), np.cos(TD)
    x = ct * dx + st * dz
    z = -st * dx + ct * dz
    wi = np.stack([cp * x - sp * dy, sp * x + cp * dy, z], -1)
    wo = 2 * np.sum(wi * h, -1, keepdims=True) * h - wi
    cell = (0.5 * np.pi / n_td) * (2 * np.pi / n_ph) * (2 * np.pi / n_pd)
    w = 4 * np.cos(TD) * np.sin(TH) * np.sin(TD) * DTH * cell * np.clip(wi[..., 2], 0, None)
    wi, wo, w = wi.reshape(-1, 3), wo.reshape(-1, 3), w.reshape(-1)
    ok = (wi[:, 2] > 1e-4) & (wo[:, 2] > 1e-4) & (w > 0)
    wo = wo[ok] / np.linalg.norm(wo[ok], axis=1, keepdims=True)
    return PairSet(wi[ok], wo, w[ok], (n_th, n_ph, n_td, n_pd))


def uv_grid(side: int) -> np.ndarray:
    """``side²`` stratified texture coordinates (cell midpoints of [0, 1)²), (M, 2)."""
    c = (np.arange(int(side)) + 0.5) / int(side)
    u, v = np.meshgrid(c, c, indexing="ij")
    return np.stack([u.reshape(-1), v.reshape(-1)], 1)


def _channels(x, width: int) -> np.ndarray:
    """A Dr.Jit colour of ``width`` lanes (or a literal broadcast: Mitsuba
    returns a width-1 zero for a delta BSDF) as (width, 3) float64."""
    a = np.asarray(x, np.float64)
    a = a.reshape(a.shape[0], -1) if a.ndim == 2 else a.reshape(1, -1)
    a = np.broadcast_to(a, (a.shape[0], width)).T
    return np.repeat(a, 3, 1) if a.shape[1] == 1 else np.array(a[:, :3])


def sample_bsdf(bsdf, pairs: PairSet, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba's ``bsdf.eval`` at every (uv, pair) and the diffuse texture at every uv.

    One Dr.Jit evaluation of width M·N on a synthetic surface interaction
    (shading frame = the identity frame, n = +z, position 0, the given uv).

    Returns
    -------
    tuple
        ``y`` (M, N, 3) float64: f·cos θ_o [1/sr] (non-finite values → 0);
        ``t`` (M, 3) float64: ``eval_diffuse_reflectance`` with wi = n.
    """
    import drjit as dr
    import mitsuba as mi

    m, n = len(uv), len(pairs)
    uv32 = np.asarray(uv, np.float32)
    idx = np.repeat(np.arange(m), n)

    def interaction(width, uvs, wi):
        si = dr.zeros(mi.SurfaceInteraction3f, width)
        si.n = mi.Normal3f(0, 0, 1)
        si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
        si.uv = mi.Point2f(uvs[:, 0], uvs[:, 1])
        si.wi = mi.Vector3f(wi)
        si.wavelengths = dr.zeros(type(si.wavelengths), width)
        return si

    wi = np.tile(pairs.wi.astype(np.float32), (m, 1))
    wo = np.tile(pairs.wo.astype(np.float32), (m, 1))
    si = interaction(m * n, uv32[idx], (wi[:, 0], wi[:, 1], wi[:, 2]))
    f = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(wo[:, 0], wo[:, 1], wo[:, 2]), True)
    si_n = interaction(m, uv32, (np.zeros(m, np.float32),) * 2 + (np.ones(m, np.float32),))
    t = bsdf.eval_diffuse_reflectance(si_n, True)
    y = _channels(f, m * n).reshape(m, n, 3)
    t = _channels(t, m)
    y = np.where(np.isfinite(y), np.maximum(y, 0.0), 0.0)
    t = np.where(np.isfinite(t), np.maximum(t, 0.0), 0.0)
    return y, t


# ----------------------------------------------------------------- the local model


def lobe_cosine(lobe: str, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """The lobe's cosine: n·h (``"blinn-phong"``; 0 where wi = −wo) or r·v (``"phong"``)."""
    if lobe == "blinn-phong":
        s = wi + wo
        norm = np.linalg.norm(s, axis=1)
        return np.where(norm > 0, s[:, 2] / np.where(norm > 0, norm, 1), 0.0)
    if lobe == "phong":
        return 2 * wo[:, 2] * wi[:, 2] - np.sum(wo * wi, 1)
    raise ValueError(f"lobe {lobe!r}: one of {', '.join(LOBES)}")


def lobe_basis(lobe: str, exponent: float, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    r"""The specular basis :math:`N(\alpha)\max(x,0)^\alpha\cos\theta_o` of the fit [1/sr].

    The same formula as the render's kernels (:func:`localillum.shading.kernels.energy_brdf`
    times n·l, checked by the tests): x = n·h (``"blinn-phong"``, N = (α+8)/8π)
    or r·v with r = 2(n·l)n − l (``"phong"``, N = (α+2)/2π); 0^0 = 1.
    """
    x = lobe_cosine(lobe, wi, wo)
    N = (exponent + 8) / (8 * np.pi) if lobe == "blinn-phong" else (exponent + 2) / (2 * np.pi)
    cos_o = wo[:, 2]
    pos = x > 0
    with np.errstate(divide="ignore", over="ignore", under="ignore"):
        p = np.where(
            pos, np.exp(exponent * np.log(np.where(pos, x, 1.0))), 0.0 if exponent > 0 else 1.0
        )
    return N * p * cos_o


class _LobeBasis:
    """:func:`lobe_basis` of one lobe for many α: the cosine's log precomputed."""

    def __init__(self, lobe: str, wi: np.ndarray, wo: np.ndarray):
        self.lobe = lobe
        x = lobe_cosine(lobe, wi, wo)
        self.pos = x > 0
        self.log_x = np.log(np.where(self.pos, x, 1.0))
        self.cos_o = wo[:, 2]

    def __call__(self, exponent: float) -> np.ndarray:
        N = (
            (exponent + 8) / (8 * np.pi)
            if self.lobe == "blinn-phong"
            else (exponent + 2) / (2 * np.pi)
        )
        with np.errstate(under="ignore"):
            p = np.where(self.pos, np.exp(exponent * self.log_x), 0.0 if exponent > 0 else 1.0)
        return N * p * self.cos_o


def loss_transform(loss: str, y: np.ndarray, weight: np.ndarray):
    """``g`` and ``g'`` of ``loss`` for target ``y`` (module docs)."""
    if loss == "linear":
        return (lambda x: x), (lambda x: np.ones_like(x))
    if loss != "cbrt":
        raise ValueError(f"loss {loss!r}: one of {', '.join(LOSSES)}")
    wsum = float(np.sum(weight)) * (y.size // max(len(weight), 1))
    mean = float(np.sum(weight[None, :, None] * y)) / max(wsum, 1e-300) if y.ndim == 3 else 0.0
    eps = max(CBRT_EPS_REL * mean, 1e-12)
    c0 = np.cbrt(eps)
    return (lambda x: np.cbrt(np.maximum(x, 0.0) + eps) - c0), (
        lambda x: (1.0 / 3.0) * (np.maximum(x, 0.0) + eps) ** (-2.0 / 3.0)
    )


@dataclass(frozen=True)
class FitSamples:
    """What a fit needs: the targets and the diffuse basis at every (uv, pair)."""

    pairs: PairSet
    y: np.ndarray  # (M, N, 3) Mitsuba's f·cos θ_o
    t: np.ndarray  # (M, 3) the diffuse basis (texture or 1)
    loss: str

    @property
    def count(self) -> int:
        return int(self.y.shape[0] * self.y.shape[1])


def fit_samples(y, t, pairs: PairSet, loss: str = DEFAULT_LOSS) -> FitSamples:
    return FitSamples(pairs, np.asarray(y, np.float64), np.asarray(t, np.float64), loss)


def _model(S: FitSamples, a, b, spec):
    """m (M, N, 3) for diffuse factors ``a`` (3,), specular ``b`` (3,), basis ``spec`` (N,)."""
    cos_d = S.pairs.wo[:, 2] / np.pi
    return (
        a[None, None, :] * S.t[:, None, :] * cos_d[None, :, None]
        + b[None, None, :] * spec[None, :, None]
    )


def residual(S: FitSamples, k_d, k_s, exponent: float, lobe: str) -> float:
    """The fit residual (module docs) of parameters ``k_d`` (factor of the
    basis ``t``), ``k_s``, ``exponent`` and ``lobe`` on ``S``; 0 when the target is 0."""
    g, _ = loss_transform(S.loss, S.y, S.pairs.weight)
    spec = lobe_basis(lobe, float(exponent), S.pairs.wi, S.pairs.wo)
    m = _model(S, np.asarray(k_d, np.float64), np.asarray(k_s, np.float64), spec)
    w = S.pairs.weight[None, :, None]
    gy = g(S.y)
    den = float(np.sum(w * gy * gy))
    if den <= 0:
        return 0.0 if float(np.max(m, initial=0.0)) == 0.0 else 1.0
    return math.sqrt(float(np.sum(w * (g(m) - gy) ** 2)) / den)


def _nnls2(G: np.ndarray, r: np.ndarray, yy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per problem: argmin_{x ≥ 0} xᵀGx − 2rᵀx + yy for 2×2 ``G`` (..., 2, 2).

    The candidates are the unconstrained solution (Cramer's rule, when it is
    ≥ 0 and G is not singular), the two faces (one unknown 0) and the
    origin; the best is returned as ``(x (..., 2), value (...))``.
    """
    g00, g01, g11 = G[..., 0, 0], G[..., 0, 1], G[..., 1, 1]
    r0, r1 = r[..., 0], r[..., 1]
    det = g00 * g11 - g01 * g01
    # collinear bases (α = 0: the lobe is Lambertian too) leave the faces
    regular = det > 1e-10 * np.maximum(g00 * g11, 1e-300)
    safe = np.where(regular, det, 1.0)
    zero = np.zeros_like(g00)
    face_d = np.maximum(r0, 0) / np.where(g00 > 0, g00, np.inf)  # k_s = 0
    face_s = np.maximum(r1, 0) / np.where(g11 > 0, g11, np.inf)  # k_d = 0
    # candidates: unconstrained, k_d = 0, k_s = 0, origin
    x0 = np.stack([(g11 * r0 - g01 * r1) / safe, zero, face_d, zero])
    x1 = np.stack([(g00 * r1 - g01 * r0) / safe, face_s, zero, zero])
    vals = x0 * x0 * g00 + 2 * x0 * x1 * g01 + x1 * x1 * g11 - 2 * (x0 * r0 + x1 * r1) + yy
    vals[0] = np.where(regular & (x0[0] >= 0) & (x1[0] >= 0), vals[0], np.inf)
    best = np.argmin(vals, 0)[None]
    pick = lambda a: np.take_along_axis(a, best, 0)[0]  # noqa: E731
    return np.stack([pick(x0), pick(x1)], -1), np.maximum(pick(vals), 0.0)


@dataclass(frozen=True)
class _Moments:
    """The α-independent sums of the weighted normal equations, reduced to pairs."""

    Gdd: np.ndarray  # (3,) Σ W t² c_d²
    rd: np.ndarray  # (3,) Σ W t c_d y
    yy: np.ndarray  # (3,) Σ W y²
    wt_cd: np.ndarray  # (N, 3) c_d Σ_m W t
    w_sum: np.ndarray  # (N, 3) Σ_m W
    wy: np.ndarray  # (N, 3) Σ_m W y


def _moments(S: FitSamples, W: np.ndarray) -> _Moments:
    cd = (S.pairs.wo[:, 2] / np.pi)[:, None]
    wt = np.einsum("mnc,mc->nc", W, S.t)
    return _Moments(
        Gdd=np.einsum("mnc,mc,n->c", W, S.t**2, cd[:, 0] ** 2),
        rd=np.einsum("mnc,mc,mnc,n->c", W, S.t, S.y, cd[:, 0]),
        yy=np.einsum("mnc,mnc->c", W, S.y * S.y),
        wt_cd=wt * cd,
        w_sum=W.sum(0),
        wy=np.einsum("mnc,mnc->nc", W, S.y),
    )


def _weighted_solve(mo: _Moments, spec: np.ndarray):
    """Closed-form (k_d, k_s) ≥ 0 per channel of the weighted L2 for specular
    bases ``spec`` (N,) or (K, N); returns ``(k_d, k_s, value)``, each (…, 3)."""
    G = np.empty(spec.shape[:-1] + (3, 2, 2))
    G[..., 0, 0] = mo.Gdd
    G[..., 0, 1] = G[..., 1, 0] = spec @ mo.wt_cd
    G[..., 1, 1] = (spec * spec) @ mo.w_sum
    r = np.stack([np.broadcast_to(mo.rd, G.shape[:-2]), spec @ mo.wy], -1)
    x, v = _nnls2(G, r, mo.yy)
    return x[..., 0], x[..., 1], v


def golden_section(f: Callable[[float], float], lo: float, hi: float, tol: float) -> float:
    """argmin of a unimodal ``f`` on [lo, hi] to ``tol`` (Kiefer 1953)."""
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return 0.5 * (a + b)


@dataclass(frozen=True)
class LobeFit:
    """The best parameters of one lobe: k_d is the factor of the diffuse basis."""

    lobe: str
    k_d: tuple[float, float, float]
    k_s: tuple[float, float, float]
    exponent: float
    residual: float


def _search_alpha(S: FitSamples, basis: _LobeBasis, W: np.ndarray):
    """argmin over α of the weighted L2 with weights ``W``, each α with its
    best (k_d, k_s) ≥ 0: a log grid, then golden section around its best point.
    Returns ``(exponent, k_d, k_s)``."""
    mo = _moments(S, W)
    memo: dict[float, float] = {}

    def solve(x: float):
        return _weighted_solve(mo, basis(math.expm1(x)))

    def value(x: float) -> float:
        if x not in memo:
            memo[x] = float(np.sum(solve(x)[2]))
        return memo[x]

    grid = np.linspace(0.0, math.log1p(ALPHA_MAX), ALPHA_GRID)
    specs = np.stack([basis(math.expm1(float(x))) for x in grid])
    vals = np.sum(_weighted_solve(mo, specs)[2], -1)  # the whole grid in one solve
    memo.update({float(x): float(v) for x, v in zip(grid, vals)})
    i = int(np.argmin(vals))
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    x = golden_section(value, lo, hi, ALPHA_TOL)
    if value(float(grid[i])) < value(x):
        x = float(grid[i])
    a, b, _ = solve(x)
    return math.expm1(x), a, b


def _secant_weights(S: FitSamples, m: np.ndarray) -> np.ndarray:
    r"""Weights that make the weighted L2 at ``m`` equal the loss:
    :math:`w\,s^2` with :math:`s = (g(m) - g(y))/(m - y)` (g' where m = y)."""
    g, dg = loss_transform(S.loss, S.y, S.pairs.weight)
    d = m - S.y
    close = np.abs(d) <= 1e-9 * np.maximum(np.abs(S.y), 1e-30)
    slope = np.where(close, dg(S.y), (g(m) - g(S.y)) / np.where(close, 1.0, d))
    return S.pairs.weight[None, :, None] * slope * slope


def fit_lobe(S: FitSamples, lobe: str) -> LobeFit:
    """The best (k_d, k_s ≥ 0, 0 ≤ α ≤ :data:`ALPHA_MAX`) of ``lobe`` on ``S``.

    The linear loss: one α search. The cube-root loss: iteratively
    reweighted least squares — start from the linear loss's fit, then
    :data:`IRLS_ITERATIONS` searches with the secant weights of the current
    model (:func:`_secant_weights`: the weighted L2 then equals the loss
    there); the iterate with the smallest exact loss is kept.
    """
    if not np.any(S.y > 0):  # Mitsuba shows nothing under delta lights: 0 is exact
        return LobeFit(lobe, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0)
    basis = _LobeBasis(lobe, S.pairs.wi, S.pairs.wo)
    W = np.broadcast_to(S.pairs.weight[None, :, None], S.y.shape)
    exponent, a, b = _search_alpha(S, basis, W)
    best = (residual(S, a, b, exponent, lobe), exponent, a, b)
    if S.loss != "linear":
        for _ in range(IRLS_ITERATIONS):
            W = _secant_weights(S, _model(S, a, b, basis(exponent)))
            exponent, a, b = _search_alpha(S, basis, W)
            r = residual(S, a, b, exponent, lobe)
            if r < best[0]:
                best = (r, exponent, a, b)
    r, exponent, a, b = best
    k_d = tuple(float(v) for v in a)
    k_s = tuple(float(v) for v in b)
    return LobeFit(lobe, k_d, k_s, float(exponent), float(r))


@dataclass
class MaterialFit:
    """The fit of one BSDF (what reports show).

    ``lobes``: the best fit of each lobe; ``best``: the lobe with the smaller
    residual; ``diffuse_basis``: ``"texture"`` (k_d scales
    ``eval_diffuse_reflectance``) or ``"constant"``; ``samples``: the number
    of (uv, direction pair) evaluations; ``loss``; ``time_s`` to compute it
    (0 when read from the cache); ``key`` the cache key.
    """

    lobes: dict[str, LobeFit]
    best: str
    diffuse_basis: str
    samples: int
    loss: str
    uv_samples: int
    time_s: float = 0.0
    cached: bool = False
    key: str = ""
    #: the residual of the hand rule's parameters on the same samples (None: no rule)
    mapped_residual: float | None = None

    @property
    def residual(self) -> float:
        return self.lobes[self.best].residual

    def report_dict(self) -> dict:
        return {
            "method": f"least squares of f·cos θ ({self.loss} loss), Ngan et al. 2005",
            "residual": self.residual,
            "lobe": self.best,
            "lobes": {k: asdict(v) for k, v in self.lobes.items()},
            "diffuse_basis": self.diffuse_basis,
            "samples": self.samples,
            "uv_samples": self.uv_samples,
            "time_s": self.time_s,
            "cached": self.cached,
            "mapped_residual": self.mapped_residual,
        }

    def to_json(self) -> dict:
        d = self.report_dict()
        d.update(key=self.key, loss=self.loss, version=FIT_VERSION)
        return d

    @classmethod
    def from_json(cls, d: dict) -> MaterialFit:
        lobes = {}
        for k, v in d["lobes"].items():
            lf = LobeFit(
                str(v["lobe"]),
                tuple(float(x) for x in v["k_d"]),
                tuple(float(x) for x in v["k_s"]),
                float(v["exponent"]),
                float(v["residual"]),
            )
            vals = [*lf.k_d, *lf.k_s, lf.exponent, lf.residual]
            if (
                lf.lobe != k
                or len(lf.k_d) != 3
                or len(lf.k_s) != 3
                or not all(math.isfinite(x) and x >= 0 for x in vals)
            ):
                raise ValueError(f"bad lobe fit {k!r}")
            lobes[k] = lf
        if set(lobes) != set(LOBES) or d["lobe"] not in lobes:
            raise ValueError("lobes missing")
        mapped = d.get("mapped_residual")
        if mapped is not None and not (math.isfinite(float(mapped)) and float(mapped) >= 0):
            raise ValueError("bad mapped residual")
        return cls(
            lobes,
            str(d["lobe"]),
            str(d["diffuse_basis"]),
            int(d["samples"]),
            str(d["loss"]),
            int(d["uv_samples"]),
            0.0,
            True,
            str(d["key"]),
            None if mapped is None else float(mapped),
        )


def fit_from_samples(S: FitSamples, diffuse_basis: str, uv_samples: int) -> MaterialFit:
    """Fit both lobes on ``S``; the smaller residual is ``best`` (ties: Blinn-Phong)."""
    lobes = {lb: fit_lobe(S, lb) for lb in LOBES}
    best = min(LOBES, key=lambda lb: (lobes[lb].residual, LOBES.index(lb)))
    return MaterialFit(lobes, best, diffuse_basis, S.count, S.loss, uv_samples)


# ----------------------------------------------------------------- the cache


def fit_cache_dir() -> Path:
    """Folder of cached fits: ``$LOCALILLUM_CACHE/fits`` (default ``~/.cache/localillum``)."""
    root = Path(os.environ.get("LOCALILLUM_CACHE", Path.home() / ".cache" / "localillum"))
    return root / "fits"


def _param_digest(bsdf) -> str:
    """Hash of everything that determines ``bsdf.eval``: its class and printed
    state (``distribution``, ``nonlinear``, … are only printed) and every
    parameter value ``mi.traverse`` exposes (texture pixels included)."""
    import mitsuba as mi

    h = hashlib.sha256()
    h.update(bsdf.class_name().encode())
    h.update(str(bsdf).encode())
    params = mi.traverse(bsdf)
    for k in sorted(params.keys()):
        h.update(k.encode())
        try:
            v = params[k]
        except TypeError:  # a null entry (Mitsuba's hair BSDF exposes some)
            continue
        if hasattr(v, "matrix"):
            v = v.matrix
        try:
            a = np.asarray(v, dtype=np.float64)
            h.update(a.tobytes())
        except (TypeError, ValueError, RuntimeError):
            h.update(repr(v).encode())
    return h.hexdigest()


def cache_key(bsdf, diffuse_basis: str, grid, uv_side: int, loss: str, mapped=None) -> str:
    """Hash of the fit's inputs: method, Mitsuba version and variant, sample
    grids, loss, the hand rule's parameters and every parameter of ``bsdf``."""
    import mitsuba as mi

    h = hashlib.sha256()
    h.update(
        json.dumps(
            [
                FIT_VERSION,
                mi.__version__,
                mi.variant(),
                diffuse_basis,
                list(grid),
                uv_side,
                loss,
                None if mapped is None else _mapped_json(mapped),
            ]
        ).encode()
    )
    h.update(_param_digest(bsdf).encode())
    return h.hexdigest()[:32]


def _mapped_json(mapped) -> list:
    k_d, k_s, exponent, lobe = mapped
    return [
        [float(x) for x in np.broadcast_to(k_d, 3)],
        [float(x) for x in np.broadcast_to(k_s, 3)],
        float(exponent),
        str(lobe),
    ]


def _read_cached(path: Path, key: str) -> MaterialFit | None:
    """The cached fit at ``path`` if it parses, carries ``key`` and is finite; else None."""
    try:
        d = json.loads(path.read_text())
        if d.get("key") != key or d.get("version") != FIT_VERSION:
            return None
        return MaterialFit.from_json(d)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_cached(path: Path, fit: MaterialFit) -> None:
    """Write atomically (temporary file, then rename); a failure only loses the cache."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".fit-", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(fit.to_json(), f)
        os.replace(tmp, path)
    except OSError:
        pass


def default_grid(spatially_varying: bool, anisotropic: bool) -> tuple[int, int, int, int]:
    """The direction-pair grid of a fit (fewer pairs when uv is sampled too)."""
    if spatially_varying:
        return TEXTURED_ANISOTROPIC_GRID if anisotropic else TEXTURED_ISOTROPIC_GRID
    return ANISOTROPIC_GRID if anisotropic else ISOTROPIC_GRID


def fit_bsdf(
    bsdf,
    *,
    diffuse_basis: str,
    spatially_varying: bool,
    anisotropic: bool = False,
    loss: str = DEFAULT_LOSS,
    grid: tuple[int, int, int, int] | None = None,
    uv_side: int = DEFAULT_UV_SIDE,
    use_cache: bool = True,
    mapped: tuple | None = None,
) -> MaterialFit:
    """Fit the local model to ``bsdf`` (module docs), from the disk cache when present.

    Parameters
    ----------
    bsdf
        A Mitsuba BSDF (a wrapper's nested BSDF: the caller unwraps ``twosided`` etc.).
    diffuse_basis
        ``"texture"``: k_d scales ``eval_diffuse_reflectance``; ``"constant"``: k_d alone.
    spatially_varying
        Fit over ``uv_side²`` surface positions (a textured parameter), else one.
    anisotropic
        Sample the azimuth φ_h of the half vector too (else one φ_h).
    mapped
        ``(k_d, k_s, exponent, lobe)`` of a hand rule (k_d the factor of the
        diffuse basis): its residual on the same samples is recorded.
    """
    if diffuse_basis not in ("texture", "constant"):
        raise ValueError(f"diffuse_basis {diffuse_basis!r}")
    grid = grid or default_grid(spatially_varying, anisotropic)
    side = int(uv_side) if spatially_varying else 1
    key = cache_key(bsdf, diffuse_basis, grid, side, loss, mapped)
    path = fit_cache_dir() / f"{key}.json"
    if use_cache:
        cached = _read_cached(path, key)
        if cached is not None:
            return cached
    t0 = time.perf_counter()
    pairs = direction_pairs(grid)
    uv = uv_grid(side)
    y, t = sample_bsdf(bsdf, pairs, uv)
    if diffuse_basis == "constant":
        t = np.ones_like(t)
    S = fit_samples(y, t, pairs, loss)
    fit = fit_from_samples(S, diffuse_basis, len(uv))
    if mapped is not None:
        fit.mapped_residual = residual(S, *mapped)
    fit.time_s = time.perf_counter() - t0
    fit.key = key
    if use_cache:
        _write_cached(path, fit)
    return fit
