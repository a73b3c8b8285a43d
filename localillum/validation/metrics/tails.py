"""Tail statistics of the error maps (report.json ``metrics``, extra keys):
what a mean hides — a missing shadow or highlight a few pixels wide."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial

import numpy as np

__all__ = ["TAIL_METRICS", "worst_2x2", "tail_metrics"]


def _tail(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q))


def worst_2x2(values: np.ndarray) -> float:
    """The largest value that every pixel of some 2×2 block reaches (the
    maximum of the map after a 2×2 grey-level erosion).

    A tail statistic that does not scale with the image: a missing shadow or
    highlight of a few pixels shows with its full error however small a
    fraction of the image it covers (a percentile hides any feature smaller
    than its tail), while a lone aliased edge pixel or Monte Carlo outlier
    does not count (all four pixels of a block must reach the value).
    """
    v = np.asarray(values, np.float64)
    if v.shape[0] < 2 or v.shape[1] < 2:
        return float(np.max(v))
    eroded = np.minimum.reduce([v[:-1, :-1], v[1:, :-1], v[:-1, 1:], v[1:, 1:]])
    return float(np.max(eroded))


#: name → (error map, statistic), in report order
TAIL_METRICS: Mapping[str, tuple[str, Callable[[np.ndarray], float]]] = {
    "delta_e2000_p99": ("delta_e", partial(_tail, q=99.0)),
    "delta_e2000_worst_2x2": ("delta_e", worst_2x2),
    "flip_p99": ("flip", partial(_tail, q=99.0)),
}


def tail_metrics(maps: Mapping[str, np.ndarray]) -> dict[str, float]:
    """:data:`TAIL_METRICS` of the maps given (``delta_e``, ``flip``); a
    metric whose map is absent is left out."""
    return {
        name: stat(maps[map_name])
        for name, (map_name, stat) in TAIL_METRICS.items()
        if map_name in maps
    }
