"""The z-test of Mitsuba's render tests, Šidák-corrected (docs/design.md §8).

References
----------
- Mitsuba 3, ``src/render/tests/test_renders.py`` (``z_test`` and the Šidák
  corrected significance level of its render tests).
- Šidák, Z. (1967). Rectangular confidence regions for the means of
  multivariate normal distributions. *JASA* 62(318), 626–633.
"""

from __future__ import annotations

import math

import numpy as np

from ...errors import BadInputError
from .inputs import _mask, _mean, _pair, _positive, exposure_scale

__all__ = [
    "ZTEST_ALPHA",
    "ZTEST_VARIANCE_FLOOR",
    "ZTEST_REQUIRED_PASS_FRACTION",
    "EXACT_RTOL",
    "sidak_alpha",
    "ztest_critical_value",
    "ztest_statistic",
    "ztest_map",
    "ztest_pass_fraction",
]

#: Family-wise significance level of the z-test (Mitsuba's render tests).
ZTEST_ALPHA = 0.01
#: Floor on the per-sample variance in the z statistic (Mitsuba's render tests).
ZTEST_VARIANCE_FLOOR = 1e-4
#: The z-test passes when at least this fraction of pixels passes (docs/design.md §8).
ZTEST_REQUIRED_PASS_FRACTION = 0.9975
#: Relative tolerance of the exact-equality test used when no variance is known.
EXACT_RTOL = 1e-4


def sidak_alpha(alpha: float, n: int) -> float:
    r"""Per-test significance level of ``n`` independent tests at family-wise ``alpha``.

    .. math:: \alpha_s = 1 - (1 - \alpha)^{1/n}

    evaluated as ``-expm1(log1p(-alpha) / n)`` (no cancellation for large n).

    Examples
    --------
    >>> round(sidak_alpha(0.01, 1), 12)
    0.01
    """
    a = float(alpha)
    if not (0.0 < a < 1.0):
        raise BadInputError(f"alpha must lie in (0, 1), got {alpha!r}")
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise BadInputError(f"the number of tests must be a positive integer, got {n!r}")
    return -math.expm1(math.log1p(-a) / int(n))


def ztest_critical_value(alpha_s: float) -> float:
    r"""The |z| at which the two-sided normal p-value equals ``alpha_s``.

    Solves :math:`p(z) = \operatorname{erfc}(z / \sqrt{2}) = \alpha_s` by
    bisection (``math.erfc``, no SciPy). A value passes when ``p > alpha_s``,
    i.e. when ``|z| < z_crit``.

    Examples
    --------
    >>> round(ztest_critical_value(0.05), 6)
    1.959964
    """
    a = float(alpha_s)
    if not (0.0 < a < 1.0):
        raise BadInputError(f"alpha_s must lie in (0, 1), got {alpha_s!r}")
    lo, hi = 0.0, 40.0  # erfc(40/√2) underflows to 0 < any alpha_s of interest
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if math.erfc(mid / math.sqrt(2.0)) > a:
            lo = mid
        else:
            hi = mid
    return hi


def _variance(ref_variance, shape: tuple[int, ...]) -> np.ndarray:
    v = np.asarray(ref_variance, dtype=np.float64)
    if v.shape == shape[:2]:
        v = v[..., None]
    if v.shape not in (shape, (*shape[:2], 1)):
        raise BadInputError(
            f"ref_variance must have shape {shape} or {shape[:2]}, got {np.shape(ref_variance)}"
        )
    bad = ~np.isfinite(v)
    if bad.any():
        raise BadInputError(f"ref_variance contains {int(bad.sum())} non-finite values")
    return np.broadcast_to(v, shape)


def ztest_statistic(img, ref, ref_variance, spp, *, variance_of_mean: bool = False) -> np.ndarray:
    r"""The z statistic of Mitsuba's render tests, per pixel and channel.

    .. math:: z = |x - y| \sqrt{\frac{\mathrm{spp}}{\max(\sigma^2, 10^{-4})}}

    where σ² is the variance of **one sample** of the pixel estimator and spp
    the sample count of ``img``, so σ²/spp is the variance of ``img`` under
    the null hypothesis E[x] = y. Mitsuba's reference variance (``moment``
    integrator: m₂ − m₁²) is such a per-sample variance.

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    ref_variance
        ``(H, W, 3)`` or ``(H, W)`` variance [(W/(m²·sr))²]: per sample by
        default; with ``variance_of_mean=True`` the variance of the
        ``spp``-sample mean, which is converted to σ² = spp · var before the
        floor (so the floor means the same thing in both cases and
        z = |x − y| / √max(var, 1e-4 / spp)).
    spp
        Samples per pixel of ``img`` (> 0).
    variance_of_mean
        See ``ref_variance``.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float64 z ≥ 0.
    """
    a, r = _pair(img, ref)
    n = _positive(spp, "spp")
    var = _variance(ref_variance, a.shape)
    if variance_of_mean:
        var = var * n
    return np.abs(a - r) * np.sqrt(n / np.maximum(var, ZTEST_VARIANCE_FLOOR))


def ztest_map(
    img,
    ref,
    ref_variance=None,
    spp=None,
    alpha: float = ZTEST_ALPHA,
    *,
    variance_of_mean: bool = False,
    mask=None,
    exact_rtol: float = EXACT_RTOL,
) -> np.ndarray:
    r"""Boolean ``(H, W)`` map of the pixels whose three channels all pass the z-test.

    With a variance (docs/design.md §8, Mitsuba's ``test_renders.py``): a channel
    passes when its two-sided p-value ``erfc(z/√2)`` exceeds the Šidák
    corrected level :math:`\alpha_s = 1 - (1-\alpha)^{1/N}` over the N pixels
    tested (those in ``mask``, default all), z from :func:`ztest_statistic`.

    Without a variance (``ref_variance=None``: deterministic renders, delta
    lights) the test degenerates to exact equality up to float error: a
    channel passes when ``|x − y| ≤ exact_rtol · (|y| + s)``, with ``s`` the
    exposure scale of :func:`exposure_scale` (the reference's p99 luminance),
    so near-black pixels get an absolute tolerance of ``exact_rtol · s``.

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    ref_variance, spp, variance_of_mean
        See :func:`ztest_statistic`; ``spp`` is required with a variance.
    alpha
        Family-wise significance level in (0, 1) (default 0.01).
    mask
        Optional boolean ``(H, W)``; sets N. The map covers every pixel.
    exact_rtol
        Relative tolerance of the exact-equality test.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool, True where the pixel passes.
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    if ref_variance is None:
        tol = _positive(exact_rtol, "exact_rtol") * (np.abs(r) + exposure_scale(a, r))
        return np.all(np.abs(a - r) <= tol, axis=-1)
    if spp is None:
        raise BadInputError("the z-test needs spp (samples per pixel of img) with ref_variance")
    z = ztest_statistic(a, r, ref_variance, spp, variance_of_mean=variance_of_mean)
    n = int(a.shape[0] * a.shape[1]) if m is None else int(m.sum())
    z_crit = ztest_critical_value(sidak_alpha(alpha, n))
    return np.all(z < z_crit, axis=-1)


def ztest_pass_fraction(
    img,
    ref,
    ref_variance=None,
    spp=None,
    alpha: float = ZTEST_ALPHA,
    *,
    variance_of_mean: bool = False,
    mask=None,
    exact_rtol: float = EXACT_RTOL,
) -> float:
    """Fraction of the pixels in ``mask`` that pass :func:`ztest_map` (all channels).

    The test as a whole passes when this is at least
    :data:`ZTEST_REQUIRED_PASS_FRACTION` (0.9975). Note that Mitsuba counts
    passing *channel values* (``count_nonzero(success) / 3``); a pixel here
    passes only when its three channels do, so this fraction is never larger
    than Mitsuba's. Parameters as in :func:`ztest_map`; returns a float in
    [0, 1], 1.0 for identical images.
    """
    passed = ztest_map(
        img,
        ref,
        ref_variance,
        spp,
        alpha,
        variance_of_mean=variance_of_mean,
        mask=mask,
        exact_rtol=exact_rtol,
    )
    return _mean(passed.astype(np.float64), _mask(mask, np.shape(ref)))
