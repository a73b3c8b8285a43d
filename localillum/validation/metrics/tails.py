"""Tail statistics of the error maps and the bias (report.json ``metrics``,
extra keys): what a mean hides — a missing shadow or highlight a few pixels
wide — and whether a render is brighter or darker than the reference."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

__all__ = [
    "TAIL_METRICS",
    "BIAS_METRIC",
    "FEATURE_PIXELS",
    "worst_feature",
    "mean_ratio",
    "tail_metrics",
]


def _tail(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q))


#: the fewest 8-connected pixels that make a feature of the error map: a lone
#: Monte Carlo outlier is not one (two significant outliers side by side have
#: a probability of the order of the squared significance level), the shadow
#: of a small sphere two pixels tall is, and so is a line one pixel wide
FEATURE_PIXELS = 2
#: the 8-neighbourhood of :func:`worst_feature`
_EIGHT = np.ones((3, 3), bool)


def _largest_component(mask: np.ndarray) -> int:
    from scipy import ndimage

    labels, n = ndimage.label(mask, structure=_EIGHT)
    return int(np.bincount(labels.ravel())[1:].max()) if n else 0


def worst_feature(values: np.ndarray, significant: np.ndarray) -> float:
    """The largest t such that some 8-connected set of at least
    :data:`FEATURE_PIXELS` pixels, every one of them significantly different
    from the reference (``significant``: the z-test under the reference's and
    the render's variances, or the exact test of deterministic renders,
    fails), has ``values`` ≥ t everywhere (0 when there is none).

    A tail statistic that does not scale with the image: a missing shadow or
    highlight shows with its full error however small a fraction of the image
    it covers, a line one pixel wide included (8-connectivity links a line's
    pixels, diagonal ones too), while a lone outlier pixel or an error within
    the noise does not count. Exact: a bisection over the sorted values, each
    step an 8-connected labelling (``scipy.ndimage.label``) of the set
    ``significant & (values >= t)``, whose largest component only grows as t
    falls.
    """
    v = np.asarray(values, np.float64)
    sig = np.asarray(significant, bool) & np.isfinite(v)
    levels = np.unique(v[sig])
    if levels.size == 0 or _largest_component(sig & (v >= levels[0])) < FEATURE_PIXELS:
        return 0.0
    lo, hi = 0, levels.size - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if _largest_component(sig & (v >= levels[mid])) >= FEATURE_PIXELS:
            lo = mid
        else:
            hi = mid - 1
    return float(levels[lo])


def mean_ratio(img: np.ndarray, ref: np.ndarray) -> float | None:
    """Mean Rec. 709 luminance of ``img`` over that of ``ref``: the bias of a
    render (1 unbiased; 1.38 is 38 % too bright). 1 for two black images,
    None (JSON null) for a lit image against a black reference."""
    from .inputs import LUMINANCE_WEIGHTS

    Y = np.asarray(LUMINANCE_WEIGHTS, np.float64)
    a = float(np.mean(np.asarray(img, np.float64)[..., :3] @ Y))
    r = float(np.mean(np.asarray(ref, np.float64)[..., :3] @ Y))
    if r > 0:
        return a / r
    return 1.0 if a == 0 else None


def _significant(maps: Mapping[str, np.ndarray]) -> np.ndarray:
    """Pixels whose difference is significant: the z-test failed where it was
    run (``ztest_pass``), else every pixel that differs at all (two
    deterministic images, as ``diff`` of two renders)."""
    if "ztest_pass" in maps:
        return ~np.asarray(maps["ztest_pass"], bool)
    return np.asarray(maps["delta_e"], np.float64) > 0


#: tail statistics of the error maps: name → (the map it needs, statistic of
#: the maps (``delta_e``, ``flip``, optional ``ztest_pass``)), in report order
TAIL_METRICS: Mapping[str, tuple[str, Callable[[Mapping[str, np.ndarray]], float]]] = {
    "delta_e2000_p99": ("delta_e", lambda maps: _tail(maps["delta_e"], 99.0)),
    "delta_e2000_worst_feature": (
        "delta_e",
        lambda maps: worst_feature(maps["delta_e"], _significant(maps)),
    ),
    "flip_p99": ("flip", lambda maps: _tail(maps["flip"], 99.0)),
}
#: the bias metric (report.json ``metrics``): closer to 1 is better, so it is
#: no tolerance of ``--model auto`` (baselines compare its distance to 1)
BIAS_METRIC = "mean_ratio"


def tail_metrics(maps: Mapping[str, np.ndarray]) -> dict[str, float]:
    """:data:`TAIL_METRICS` of the maps given; a metric whose map is absent
    is left out."""
    return {name: stat(maps) for name, (map_name, stat) in TAIL_METRICS.items() if map_name in maps}
