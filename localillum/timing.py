"""Timing: warm, interleaved round-robin runs with their spread reported.

Dr.Jit is asynchronous, so the clock stops only after ``dr.eval`` +
``dr.sync_thread()`` (docs/design.md §2); NumPy results pass through unchanged.

One helper times everything the package reports (``validate``, ``--model
auto``, ``bench``, ``demo``): :func:`time_interleaved` calls every case once
(the *cold* run: tracing, JIT compile or a disk-cache load), then ``runs``
rounds in which each case runs once, in the same order. A change in the
machine's load during the measurement then hits every case alike, and each
case's :class:`Timing` keeps all its warm runs so reports can state the
median and the min–max spread, not one number.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["Timing", "time_interleaved", "time_jit", "time_numpy"]

K = TypeVar("K", bound=Hashable)


@dataclass(frozen=True)
class Timing:
    """The runs of one timed case.

    ``cold``: the first call [s]; ``times``: the warm calls [s], in order.
    """

    cold: float
    times: tuple[float, ...]

    def __post_init__(self):
        if not self.times:
            raise ValueError("a Timing needs at least one warm run")

    @property
    def runs(self) -> int:
        return len(self.times)

    @property
    def warm(self) -> float:
        """The statistic every report uses: the median of the warm runs [s]."""
        return statistics.median(self.times)

    median = warm

    @property
    def min(self) -> float:
        return min(self.times)

    @property
    def max(self) -> float:
        return max(self.times)

    @property
    def noise(self) -> float:
        """Median minus fastest run [s]: how much the machine added (noise only adds)."""
        return self.warm - self.min

    @property
    def compile(self) -> float:
        """Cold minus warm: the one-off cost of tracing and compiling [s]."""
        return max(self.cold - self.warm, 0.0)

    def to_dict(self) -> dict[str, float | int]:
        """``{"runs", "median_s", "min_s", "max_s", "cold_s"}`` (report.json ``timing``)."""
        return {
            "runs": self.runs,
            "median_s": self.warm,
            "min_s": self.min,
            "max_s": self.max,
            "cold_s": self.cold,
        }


def _leaves(x: Any) -> list:
    """Dr.Jit arrays inside (named) tuples, lists, dicts and dataclasses."""
    if isinstance(x, (tuple, list)):
        return [y for e in x for y in _leaves(e)]
    if isinstance(x, dict):
        return [y for e in x.values() for y in _leaves(e)]
    if hasattr(x, "__dataclass_fields__"):
        return [y for k in x.__dataclass_fields__ for y in _leaves(getattr(x, k))]
    return [x]


def _sync(result: Any = None) -> None:
    """Evaluate every Dr.Jit array in ``result`` and wait for the kernels to finish.

    (``dr.eval`` does not descend into NamedTuples, so they are flattened;
    anything that is not a Dr.Jit array is ignored.)
    """
    import drjit as dr

    if result is not None:
        arrays = [x for x in _leaves(result) if dr.is_array_v(x)]
        if arrays:
            dr.eval(*arrays)
    dr.sync_thread()


def time_interleaved(
    cases: Mapping[K, Callable[[], Any]],
    runs: int,
    *,
    progress: Callable[[], None] | None = None,
) -> dict[K, Timing]:
    """Time every case warm, interleaved round-robin (see module docs).

    Parameters
    ----------
    cases
        Name → a function of no arguments; what it returns is evaluated and
        synchronized inside the clock (Dr.Jit arrays, possibly nested).
    runs
        Warm runs per case (>= 1), one per round.
    progress
        Called after every call (``(runs + 1) · len(cases)`` times).

    Returns
    -------
    dict
        Name → :class:`Timing` (cold call and ``runs`` warm calls), in the
        order of ``cases``.
    """
    if int(runs) < 1:
        raise ValueError(f"runs = {runs}: at least one warm run is needed")

    def once(fn) -> float:
        _sync()
        t0 = time.perf_counter()
        _sync(fn())
        t = time.perf_counter() - t0
        if progress is not None:
            progress()
        return t

    cold = {k: once(fn) for k, fn in cases.items()}
    warm: dict[K, list[float]] = {k: [] for k in cases}
    for _ in range(int(runs)):
        for k, fn in cases.items():
            warm[k].append(once(fn))
    return {k: Timing(cold[k], tuple(warm[k])) for k in cases}


def time_jit(fn: Callable[[], Any], runs: int = 5) -> Timing:
    """Time one function that builds Dr.Jit arrays (:func:`time_interleaved`)."""
    return time_interleaved({0: fn}, runs)[0]


def time_numpy(fn: Callable[[], Any], runs: int = 3) -> Timing:
    """Time one NumPy function (no compile step: cold is the first run)."""
    return time_interleaved({0: fn}, runs)[0]
