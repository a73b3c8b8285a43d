"""Image metrics of the validation report (docs/design.md §7, §8).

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

import types
from collections.abc import Callable, Mapping

import numpy as np

from ...errors import BadInputError
from .colour import delta_e2000_map, delta_e2000_mean, delta_e2000_p95
from .flip import flip_map, flip_mean
from .inputs import (
    EXPOSURE_PERCENTILE,
    LUMINANCE_WEIGHTS,
    _image,
    _mask,
    _mean,
    _pair,
    _select,
    exposure_scale,
)
from .pixel import RELMSE_EPS, relmse, rmse, smape
from .tails import (
    BIAS_METRIC,
    FEATURE_PIXELS,
    TAIL_METRICS,
    mean_ratio,
    tail_metrics,
    worst_feature,
)
from .ztest import (
    EXACT_RTOL,
    ZTEST_ALPHA,
    ZTEST_REQUIRED_PASS_FRACTION,
    ZTEST_VARIANCE_FLOOR,
    sidak_alpha,
    ztest_critical_value,
    ztest_map,
    ztest_pass_fraction,
    ztest_statistic,
)

__all__ = [
    "RELMSE_EPS",
    "EXPOSURE_PERCENTILE",
    "LUMINANCE_WEIGHTS",
    "ZTEST_ALPHA",
    "ZTEST_VARIANCE_FLOOR",
    "ZTEST_REQUIRED_PASS_FRACTION",
    "EXACT_RTOL",
    "METRIC_NAMES",
    "ALL_METRICS",
    "parse_bound",
    "TAIL_METRICS",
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
    "tail_metrics",
    "worst_feature",
    "mean_ratio",
    "BIAS_METRIC",
    "FEATURE_PIXELS",
]

#: ε of relMSE, (x − y)² / (y² + ε) (docs/design.md §8, Rousselle et al. 2011).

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

#: Every metric name localillum computes, in report order: the seven of
#: :data:`METRIC_NAMES`, then the tails (:data:`.tails.TAIL_METRICS`) and the
#: bias (:data:`.tails.BIAS_METRIC`, ``mean_ratio``). The one list that ``diff``,
#: ``--model auto`` tolerances, baselines and the reports' ``--recommend`` read.
ALL_METRICS = (*METRIC_NAMES, *TAIL_METRICS, BIAS_METRIC)

#: metric name → True when a smaller value is better (the z-test's pass
#: fraction is better larger; the bias, ``mean_ratio``, is better closer to 1
#: and is in neither direction, so it is not here)
LOWER_IS_BETTER: Mapping[str, bool] = types.MappingProxyType(
    {name: name != "ztest_pass_fraction" for name in ALL_METRICS if name != BIAS_METRIC}
)


def parse_bound(text: str, flag: str, allowed=None, *, positive: bool = False) -> tuple[str, float]:
    """``"METRIC=VALUE"`` → ``(metric, value)``: the one parser of the metric
    bounds of ``diff --tolerance``, ``render --model auto --tolerance`` and
    ``validate --recommend`` (``allowed``: the metrics the caller accepts,
    default :data:`ALL_METRICS`; ``positive``: the value must be > 0, else
    >= 0). Bad input names ``flag`` and the text."""
    import math

    from ...errors import BadInputError

    allowed = ALL_METRICS if allowed is None else tuple(allowed)
    metric, sep, value = str(text).partition("=")
    metric = metric.strip()
    if not sep:
        raise BadInputError(f"{flag} {text!r}: expected METRIC=VALUE")
    if metric not in allowed:
        raise BadInputError(
            f"{flag} {text!r}: unknown metric {metric!r} (known: {', '.join(allowed)})"
        )
    try:
        v = float(value)
    except ValueError:
        raise BadInputError(f"{flag} {text!r}: {value!r} is not a number") from None
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        raise BadInputError(
            f"{flag} {text!r}: the value must be finite and {'>' if positive else '>='} 0"
        )
    return metric, v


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
    """The seven ``report.json`` metrics of ``img`` against ``ref`` (docs/design.md §7).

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
