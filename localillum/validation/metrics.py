"""Image metrics of the validation report (design.md §7, §8).

Every metric compares a test image ``img`` with a reference ``ref``: two
``(H, W, 3)`` arrays of linear sRGB radiance [W/(m²·sr)], any finite float
dtype, computed in float64. An optional boolean ``mask`` of shape ``(H, W)``
selects the pixels that are averaged; spatial metrics (ꟻLIP) still see the
whole image. Each function returns a finite Python ``float``; a NaN or Inf in
an input raises :class:`~localillum.errors.BadInputError` (a
:class:`ValueError`) naming the argument.

The registry :data:`METRICS` maps each ``report.json`` name to its callable
``(img, ref, *, mask=None) -> float`` and :data:`LOWER_IS_BETTER` says which
way each one improves, as colour-science's ``*_METHODS`` registries do.

HDR normalization (ΔE2000 and ꟻLIP)
-----------------------------------
Renders are HDR and in arbitrary radiometric units, while CIELAB assumes a
reference white. Both images are therefore divided by **one common exposure
scale** ``s`` before any colour conversion:

* ``s = white`` when given (ΔE2000 only), else the 99th percentile of the reference's
  luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` (so the reference's p99
  luminance maps to ``Y = 1``, ``L* = 100``; brighter highlights get
  ``L* > 100``);
* when that percentile is 0 (fewer than 1 % of the pixels are lit) the
  reference's maximum luminance; when the reference is black, the same two
  statistics of the test image; when both are black, ``s = 1``.

Negative values (possible with negative-lobe reconstruction filters) are
clipped to 0 after scaling. Identical images give exactly 0, and with the
automatic ``s`` ΔE2000 is invariant to a common scale of both images.
HDR-ꟻLIP chooses its own exposure range from the reference, so it always
uses the automatic ``s``: it is then invariant to a common scale too (alone it
is, except for flip-evaluator's absolute floor (float32 ε) on the median
luminance, which sets its last exposure when more than half of the reference
is black), and its exposure search cannot meet a near-black reference.

References
----------
- Sharma, G., Wu, W., Dalal, E. N. (2005). The CIEDE2000 color-difference
  formula: Implementation notes, supplementary test data, and mathematical
  observations. *Color Research & Application* 30(1), 21–30.
- Andersson, P., Nilsson, J., Shirley, P., Akenine-Möller, T. (2021).
  Visualizing Errors in Rendered High Dynamic Range Images. *Eurographics
  2021 short papers* (HDR-ꟻLIP).
- Rousselle, F., Knaus, C., Zwicker, M. (2011). Adaptive Sampling and
  Reconstruction using Greedy Error Minimization. *ACM TOG* 30(6) (relMSE).
- Mitsuba 3, ``src/render/tests/test_renders.py`` (``z_test`` and the Šidák
  corrected significance level of its render tests).
- Šidák, Z. (1967). Rectangular confidence regions for the means of
  multivariate normal distributions. *JASA* 62(318), 626–633.
"""

from __future__ import annotations

import math
import types
import warnings
from collections.abc import Callable, Mapping

import flip_evaluator
import numpy as np

from ..errors import BadInputError

with warnings.catch_warnings():
    # colour-science announces, once, that SciPy is missing; nothing used here needs it.
    warnings.filterwarnings("ignore", message=r'.*"SciPy" related API features.*')
    import colour

__all__ = [
    "RELMSE_EPS",
    "EXPOSURE_PERCENTILE",
    "LUMINANCE_WEIGHTS",
    "ZTEST_ALPHA",
    "ZTEST_VARIANCE_FLOOR",
    "ZTEST_REQUIRED_PASS_FRACTION",
    "EXACT_RTOL",
    "METRIC_NAMES",
    "METRICS",
    "LOWER_IS_BETTER",
    "exposure_scale",
    "rmse",
    "relmse",
    "smape",
    "delta_e2000_map",
    "delta_e2000_mean",
    "delta_e2000_p95",
    "flip_map",
    "flip_mean",
    "sidak_alpha",
    "ztest_critical_value",
    "ztest_statistic",
    "ztest_map",
    "ztest_pass_fraction",
    "metrics_and_maps",
    "compute_metrics",
    "noise_floor",
    "error_maps",
]

#: ε of relMSE, (x − y)² / (y² + ε) (design.md §8, Rousselle et al. 2011).
RELMSE_EPS = 1e-2
#: Percentile of the reference luminance mapped to Y = 1 (L* = 100) for ΔE and ꟻLIP.
EXPOSURE_PERCENTILE = 99.0
#: Luminance Y of linear sRGB (Rec. 709 primaries, D65): the Y row of the sRGB matrix.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)
#: Family-wise significance level of the z-test (Mitsuba's render tests).
ZTEST_ALPHA = 0.01
#: Floor on the per-sample variance in the z statistic (Mitsuba's render tests).
ZTEST_VARIANCE_FLOOR = 1e-4
#: The z-test passes when at least this fraction of pixels passes (design.md §8).
ZTEST_REQUIRED_PASS_FRACTION = 0.9975
#: Relative tolerance of the exact-equality test used when no variance is known.
EXACT_RTOL = 1e-4
#: The metric names of report.json, in report order.
METRIC_NAMES = (
    "rmse",
    "relmse",
    "smape",
    "delta_e2000_mean",
    "delta_e2000_p95",
    "flip_mean",
    "ztest_pass_fraction",
)

# sRGB with the RGB → XYZ matrix derived from its primaries and D65 white point, so
# linear (1, 1, 1) maps exactly to the D65 white used for CIELAB and neutral greys get
# a* = b* = 0 (the IEC 61966-2-1 4-decimal matrix misses D65 by ~1e-4).
_SRGB = colour.RGB_COLOURSPACES["sRGB"].copy()
_SRGB.use_derived_matrix_RGB_to_XYZ = True
_D65 = np.asarray(_SRGB.whitepoint, dtype=np.float64)

# flip-evaluator aborts the whole process (not an exception) when its exposure range is
# empty, i.e. when the reference's maximum luminance is below its median floor (~1.2e-7).
# After division by the exposure scale a non-black reference has max Y >= 1.
_FLIP_SAFE_YMAX = 1e-6
_FLOAT32_MAX = float(np.finfo(np.float32).max)


# ----------------------------------------------------------------------------- input checks


def _image(x, name: str) -> np.ndarray:
    """``x`` as a finite float64 ``(H, W, 3)`` array, else a BadInputError naming ``name``."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise BadInputError(f"{name} is not a numeric array: {e}") from None
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
        raise BadInputError(f"{name} must be an (H, W, 3) linear RGB image, got shape {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise BadInputError(
            f"{name} contains {int(bad.sum())} non-finite values (NaN or Inf); "
            "metrics need finite linear RGB"
        )
    return a


def _pair(img, ref) -> tuple[np.ndarray, np.ndarray]:
    a, r = _image(img, "img"), _image(ref, "ref")
    if a.shape != r.shape:
        raise BadInputError(f"img has shape {a.shape} but ref has shape {r.shape}")
    return a, r


def _mask(mask, shape: tuple[int, ...]) -> np.ndarray | None:
    """``mask`` as a boolean ``(H, W)`` array selecting at least one pixel (None: all)."""
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.dtype != np.bool_:
        raise BadInputError(f"mask must be a boolean array, got dtype {m.dtype}")
    if m.shape != tuple(shape[:2]):
        raise BadInputError(f"mask must have shape {tuple(shape[:2])}, got {m.shape}")
    if not m.any():
        raise BadInputError("mask selects no pixel")
    return m


def _positive(x, name: str) -> float:
    if isinstance(x, bool):
        raise BadInputError(f"{name} must be a positive number, got {x!r}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise BadInputError(f"{name} must be a positive number, got {x!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise BadInputError(f"{name} must be a positive finite number, got {x!r}")
    return v


def _select(values: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Per-pixel values (``(H, W)`` or ``(H, W, C)``) of the pixels in ``mask``."""
    return values if mask is None else values[mask]


def _mean(values: np.ndarray, mask: np.ndarray | None) -> float:
    return float(np.mean(_select(values, mask)))


# ----------------------------------------------------------------------------- pixel errors


def rmse(img, ref, *, mask=None) -> float:
    r"""Root-mean-square error over pixels and channels.

    .. math:: \mathrm{RMSE} = \sqrt{\tfrac{1}{3N} \textstyle\sum_{p, c} (x_{pc} - y_{pc})^2}

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)]: test image and reference.
    mask
        Optional boolean ``(H, W)``: the N pixels averaged (default: all).

    Returns
    -------
    float
        RMSE in the unit of the images; 0 for identical images.

    Examples
    --------
    >>> rmse(np.ones((1, 1, 3)), np.zeros((1, 1, 3)))
    1.0
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return math.sqrt(_mean((a - r) ** 2, m))


def relmse(img, ref, *, eps: float = RELMSE_EPS, mask=None) -> float:
    r"""Relative mean square error (Rousselle et al. 2011), as Mitsuba reports it.

    .. math:: \mathrm{relMSE} = \tfrac{1}{3N} \textstyle\sum_{p, c}
              \frac{(x_{pc} - y_{pc})^2}{y_{pc}^2 + \varepsilon}

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    eps
        ε [(W/(m²·sr))²], keeps black reference pixels finite (default 1e-2).
    mask
        Optional boolean ``(H, W)`` of the pixels averaged.

    Returns
    -------
    float
        Dimensionless relMSE ≥ 0.

    References
    ----------
    Rousselle, Knaus, Zwicker (2011), *Adaptive Sampling and Reconstruction
    using Greedy Error Minimization*, ACM TOG 30(6).
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    e = _positive(eps, "eps")
    return _mean((a - r) ** 2 / (r * r + e), m)


def smape(img, ref, *, mask=None) -> float:
    r"""Symmetric mean absolute percentage error, the factor-2 form bounded in [0, 2].

    .. math:: \mathrm{SMAPE} = \tfrac{1}{3N} \textstyle\sum_{p, c}
              \frac{2\,|x_{pc} - y_{pc}|}{|x_{pc}| + |y_{pc}|}, \qquad 0/0 := 0

    No ε is added: a term is 0 where both values are 0 and 2 where exactly one
    is. (Vogels et al. 2018 use half of this, plus ε = 1e-2 in the
    denominator; divide by 2 to compare with numbers quoted in that form.)

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    mask
        Optional boolean ``(H, W)`` of the pixels averaged.

    Returns
    -------
    float
        Dimensionless SMAPE in [0, 2].
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    num = 2.0 * np.abs(a - r)
    den = np.abs(a) + np.abs(r)
    terms = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return _mean(terms, m)


# ----------------------------------------------------------------------------- HDR exposure


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.asarray(LUMINANCE_WEIGHTS)


def exposure_scale(img, ref, *, white: float | None = None) -> float:
    """The common scale ``s`` both images are divided by before ΔE2000 and ꟻLIP.

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    white
        Radiance [W/(m²·sr)] mapped to luminance Y = 1 (CIELAB L* = 100). If
        None: the reference's 99th-percentile luminance (negative values
        clipped to 0), falling back to its maximum, then to the same
        statistics of ``img``, then to 1 when both images are black.

    Returns
    -------
    float
        ``s`` > 0.
    """
    if white is not None:
        return _positive(white, "white")
    a, r = _pair(img, ref)
    for x in (r, a):
        y = _luminance(np.maximum(x, 0.0))
        for s in (float(np.percentile(y, EXPOSURE_PERCENTILE)), float(y.max())):
            if s > 0.0:
                return s
    return 1.0


def _normalized(a: np.ndarray, r: np.ndarray, white: float | None):
    s = exposure_scale(a, r, white=white)
    return np.maximum(a / s, 0.0), np.maximum(r / s, 0.0)


# ----------------------------------------------------------------------------- ΔE2000


def _lab(rgb: np.ndarray) -> np.ndarray:
    xyz = colour.RGB_to_XYZ(
        rgb, _SRGB, illuminant=_D65, chromatic_adaptation_transform=None, apply_cctf_decoding=False
    )
    return colour.XYZ_to_Lab(xyz, _D65)


def delta_e2000_map(img, ref, *, white: float | None = None) -> np.ndarray:
    """Per-pixel CIEDE2000 colour difference of two HDR linear sRGB images.

    Both images are divided by the common exposure scale of
    :func:`exposure_scale` and clipped to ≥ 0, then converted linear sRGB →
    CIE XYZ (no decoding CCTF, D65, matrix derived from the sRGB primaries)
    → CIELAB (D65 white, Y = 1 ↦ L* = 100) with colour-science, and compared
    with ``colour.delta_E(..., method="CIE 2000")`` (k_L = k_C = k_H = 1).

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    white
        Radiance mapped to Y = 1; see :func:`exposure_scale`.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float64 ΔE2000 ≥ 0 (1 ≈ a just noticeable difference); 0
        for identical pixels. For neutral greys it is |ΔL*| / S_L, which
        equals the CIE76 |ΔL*| only where the mean L* is 50.

    References
    ----------
    Sharma, Wu, Dalal (2005), *The CIEDE2000 color-difference formula*,
    Color Res. Appl. 30(1).
    """
    a, r = _pair(img, ref)
    a, r = _normalized(a, r, white)
    d = np.asarray(colour.delta_E(_lab(a), _lab(r), method="CIE 2000"), dtype=np.float64)
    return np.where(np.isfinite(d), d, 0.0)


def delta_e2000_mean(img, ref, *, mask=None, white: float | None = None) -> float:
    """Mean of :func:`delta_e2000_map` over the pixels in ``mask`` (default: all)."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return _mean(delta_e2000_map(a, r, white=white), m)


def delta_e2000_p95(img, ref, *, mask=None, white: float | None = None) -> float:
    """95th percentile (linear interpolation) of :func:`delta_e2000_map` over ``mask``."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return float(np.percentile(_select(delta_e2000_map(a, r, white=white), m), 95.0))


# ----------------------------------------------------------------------------- ꟻLIP


_FLIP_KEYS = {"ppd", "vc", "startExposure", "stopExposure", "numExposures", "tonemapper"}
_FLIP_TONEMAPPERS = {"aces", "hable", "reinhard"}


def _flip_parameters(parameters: Mapping | None) -> dict:
    """Checked flip-evaluator settings: it exits the process on a bad one, so check here."""
    p = dict(parameters or {})
    unknown = set(p) - _FLIP_KEYS
    if unknown:
        raise BadInputError(f"unknown ꟻLIP parameters {sorted(unknown)}; use {sorted(_FLIP_KEYS)}")
    if "ppd" in p and "vc" in p:
        raise BadInputError("ꟻLIP parameters 'ppd' and 'vc' are mutually exclusive")
    if "ppd" in p:
        p["ppd"] = _positive(p["ppd"], "ꟻLIP parameter 'ppd'")
    if "vc" in p:
        p["vc"] = [_positive(v, "ꟻLIP parameter 'vc'") for v in p["vc"]]
        if len(p["vc"]) != 3:
            raise BadInputError("ꟻLIP parameter 'vc' needs 3 values (distance, pixels, width)")
    if "tonemapper" in p and str(p["tonemapper"]).lower() not in _FLIP_TONEMAPPERS:
        raise BadInputError(
            f"ꟻLIP tonemapper must be one of {sorted(_FLIP_TONEMAPPERS)}, got {p['tonemapper']!r}"
        )
    for k in ("startExposure", "stopExposure"):
        if k in p:
            p[k] = float(p[k])
            if not math.isfinite(p[k]):
                raise BadInputError(f"ꟻLIP parameter {k!r} must be finite, got {p[k]!r}")
    if {"startExposure", "stopExposure"} <= p.keys() and p["startExposure"] > p["stopExposure"]:
        raise BadInputError(
            f"ꟻLIP startExposure {p['startExposure']} exceeds stopExposure {p['stopExposure']}"
        )
    if "numExposures" in p:
        n = p["numExposures"]
        if isinstance(n, bool) or int(n) != n or n < 2:
            raise BadInputError(f"ꟻLIP numExposures must be an integer >= 2, got {n!r}")
        p["numExposures"] = int(n)
    return p


def _flip(reference: np.ndarray, test: np.ndarray, parameters: dict):
    error, _mean_error, used = flip_evaluator.evaluate(
        reference, test, "HDR", applyMagma=False, computeMeanError=False, parameters=parameters
    )
    return np.asarray(error, dtype=np.float64).reshape(reference.shape[:2]), used


def flip_map(img, ref, *, parameters: Mapping | None = None) -> np.ndarray:
    """Per-pixel HDR-ꟻLIP error of ``img`` against the reference ``ref``.

    Calls ``flip_evaluator.evaluate(ref, img, "HDR")`` (ACES tone mapper,
    67 pixels per degree, exposure range chosen by ꟻLIP from the reference:
    from log2(x_max / Y_max) to log2(x_max / Y_median)) on both images divided
    by the automatic common exposure scale of :func:`exposure_scale` and
    clipped to ≥ 0 (HDR-ꟻLIP needs non-negative input). Degenerate inputs
    flip-evaluator cannot take are handled here: identical (e.g. both black)
    → zeros; a black reference with a non-black test → the exposure range
    ꟻLIP chooses for the test image. The result is deterministic (ꟻLIP is a
    per-pixel filter pipeline; the mean is taken here in float64).

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)]; any size (8×8 and up
        is meaningful: the spatial filters span several pixels).
    parameters
        Optional flip-evaluator settings (``"ppd"`` or ``"vc"``,
        ``"startExposure"``, ``"stopExposure"``, ``"numExposures"``,
        ``"tonemapper"``) overriding its defaults, e.g. a fixed exposure range
        to bound the cost when more than half of the reference is black (ꟻLIP
        then evaluates ~24 exposures). Exposures refer to the scaled images.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float64 ꟻLIP error in [0, 1]; 0 for identical images.

    References
    ----------
    Andersson, Nilsson, Shirley, Akenine-Möller (2021), *Visualizing Errors
    in Rendered High Dynamic Range Images*, Eurographics short papers.
    """
    a, r = _pair(img, ref)
    params = _flip_parameters(parameters)
    a, r = _normalized(a, r, None)
    a32 = np.ascontiguousarray(np.minimum(a, _FLOAT32_MAX), dtype=np.float32)
    r32 = np.ascontiguousarray(np.minimum(r, _FLOAT32_MAX), dtype=np.float32)
    if np.array_equal(a32, r32):
        return np.zeros(r.shape[:2])
    explicit = {"startExposure", "stopExposure"} <= params.keys()
    if not explicit and _luminance(r32.astype(np.float64)).max() < _FLIP_SAFE_YMAX:
        # Black reference: ꟻLIP has no exposure range of its own; take the test image's
        # (its maximum luminance is >= 1 after the division by the exposure scale).
        _, used = _flip(a32, a32, params)
        params.update({k: used[k] for k in ("startExposure", "stopExposure", "numExposures")})
    d, _ = _flip(r32, a32, params)
    return np.where(np.isfinite(d), d, 0.0)


def flip_mean(img, ref, *, mask=None, parameters: Mapping | None = None) -> float:
    """Mean of :func:`flip_map` over the pixels in ``mask`` (default: all), in [0, 1]."""
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    return _mean(flip_map(a, r, parameters=parameters), m)


# ----------------------------------------------------------------------------- z-test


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

    With a variance (design.md §8, Mitsuba's ``test_renders.py``): a channel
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


# ----------------------------------------------------------------------------- reports

#: report.json name → callable ``(img, ref, *, mask=None) -> float`` (report order).
METRICS: Mapping[str, Callable[..., float]] = types.MappingProxyType(
    {
        "rmse": rmse,
        "relmse": relmse,
        "smape": smape,
        "delta_e2000_mean": delta_e2000_mean,
        "delta_e2000_p95": delta_e2000_p95,
        "flip_mean": flip_mean,
        "ztest_pass_fraction": ztest_pass_fraction,
    }
)

#: report.json name → True when a smaller value is better (only the z-test is not).
LOWER_IS_BETTER: Mapping[str, bool] = types.MappingProxyType(
    {name: name != "ztest_pass_fraction" for name in METRIC_NAMES}
)


def metrics_and_maps(
    img,
    ref,
    *,
    ref_variance=None,
    spp=None,
    mask=None,
    alpha: float = ZTEST_ALPHA,
    variance_of_mean: bool = False,
    white: float | None = None,
    flip_parameters: Mapping | None = None,
    exact_rtol: float = EXACT_RTOL,
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """:func:`compute_metrics` and :func:`error_maps` from one ΔE and one ꟻLIP evaluation.

    Returns
    -------
    tuple
        ``(metrics, maps)``: the seven report metrics and the ``delta_e``,
        ``flip`` and ``ztest_pass`` ``(H, W)`` maps.
    """
    a, r = _pair(img, ref)
    m = _mask(mask, a.shape)
    de = delta_e2000_map(a, r, white=white)
    fl = flip_map(a, r, parameters=flip_parameters)
    passed = ztest_map(
        a,
        r,
        ref_variance,
        spp,
        alpha,
        variance_of_mean=variance_of_mean,
        mask=m,
        exact_rtol=exact_rtol,
    )
    metrics = {
        "rmse": rmse(a, r, mask=m),
        "relmse": relmse(a, r, mask=m),
        "smape": smape(a, r, mask=m),
        "delta_e2000_mean": _mean(de, m),
        "delta_e2000_p95": float(np.percentile(_select(de, m), 95.0)),
        "flip_mean": _mean(fl, m),
        "ztest_pass_fraction": _mean(passed.astype(np.float64), m),
    }
    return metrics, {"delta_e": de, "flip": fl, "ztest_pass": passed}


def compute_metrics(
    img,
    ref,
    *,
    ref_variance=None,
    spp=None,
    mask=None,
    alpha: float = ZTEST_ALPHA,
    variance_of_mean: bool = False,
    white: float | None = None,
    flip_parameters: Mapping | None = None,
) -> dict[str, float]:
    """The seven ``report.json`` metrics of ``img`` against ``ref`` (design.md §7).

    Parameters
    ----------
    img, ref
        ``(H, W, 3)`` linear RGB radiance [W/(m²·sr)].
    ref_variance, spp, alpha, variance_of_mean
        The z-test (:func:`ztest_pass_fraction`). ``ref_variance=None``: the
        exact-equality test for deterministic renders (delta lights).
    mask
        Optional boolean ``(H, W)`` of the pixels averaged.
    white
        Radiance mapped to L* = 100 for ΔE2000 (:func:`exposure_scale`).
    flip_parameters
        ꟻLIP settings (:func:`flip_map`).

    Returns
    -------
    dict
        Exactly the keys of :data:`METRIC_NAMES`, each a finite Python float.
    """
    metrics, _ = metrics_and_maps(
        img,
        ref,
        ref_variance=ref_variance,
        spp=spp,
        mask=mask,
        alpha=alpha,
        variance_of_mean=variance_of_mean,
        white=white,
        flip_parameters=flip_parameters,
    )
    return metrics


def noise_floor(ref_a, ref_b, *, mask=None, white: float | None = None) -> dict[str, float]:
    """RMSE, mean ΔE2000 and mean ꟻLIP between two references of different seeds.

    The error a perfect renderer would still show against ``ref_b`` (design
    §8). ``ref_b`` plays the reference (ꟻLIP is not symmetric; its exposure
    scale is also ``ref_b``'s).

    Returns
    -------
    dict
        ``{"rmse", "delta_e2000_mean", "flip_mean"}`` as finite floats.
    """
    a, b = _image(ref_a, "ref_a"), _image(ref_b, "ref_b")
    if a.shape != b.shape:
        raise BadInputError(f"ref_a has shape {a.shape} but ref_b has shape {b.shape}")
    m = _mask(mask, a.shape)
    return {
        "rmse": rmse(a, b, mask=m),
        "delta_e2000_mean": delta_e2000_mean(a, b, mask=m, white=white),
        "flip_mean": flip_mean(a, b, mask=m),
    }


def error_maps(img, ref, *, white: float | None = None) -> dict[str, np.ndarray]:
    """``(H, W)`` float64 error maps for EXR layers and false-colour PNGs.

    Returns
    -------
    dict
        ``"delta_e"``: :func:`delta_e2000_map`; ``"flip"``: :func:`flip_map`.
    """
    a, r = _pair(img, ref)
    return {"delta_e": delta_e2000_map(a, r, white=white), "flip": flip_map(a, r)}
