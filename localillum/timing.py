"""Timing: warm, interleaved round-robin runs with their spread reported.

Dr.Jit is asynchronous, so the clock stops only after ``dr.eval`` +
``dr.sync_thread()`` (docs/design.md §2); NumPy results pass through unchanged.

One helper times everything the package reports (``validate``, ``--model
auto``, ``bench``, ``demo``): :func:`time_interleaved` calls every case once
(the *cold* run: tracing, JIT compile or a disk-cache load), then ``runs``
rounds in which each case runs once, in the same order. A change in the
machine's load during the measurement then hits every case alike, and each
case's :class:`Timing` keeps all its warm runs so reports can state the
median, the interquartile range and the min–max spread, not one number.

With a :class:`Resolve` rule the rounds go on (for the cases not yet
resolved, still interleaved among themselves) until every median is
*resolved* — its distribution-free 95 % confidence interval (order
statistics of the binomial(n, ½) law, Conover 1999, §3.2) is within
``rel_ci`` of the median on either side — or ``max_runs`` or the time budget
is reached. Whether it was resolved is kept (:attr:`Timing.resolved`), so a
report can say which medians are not.

References
----------
Conover, W. J. (1999). *Practical Nonparametric Statistics*, 3rd ed.,
§3.2 (confidence interval for a quantile).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = [
    "Timing",
    "Resolve",
    "MIN_CI_RUNS",
    "median_ci",
    "ranges_overlap",
    "time_interleaved",
    "time_jit",
    "time_numpy",
]

K = TypeVar("K", bound=Hashable)

#: confidence of the median's interval
CI_CONFIDENCE = 0.95


def median_ci(times: tuple[float, ...] | list[float], confidence: float = CI_CONFIDENCE):
    """Distribution-free confidence interval of the median of ``times`` [s].

    The interval ``[x_(j), x_(n+1-j)]`` of the sorted runs with the largest
    ``j`` such that ``P(B <= j - 1) <= (1 - confidence) / 2`` for
    ``B ~ binomial(n, 1/2)`` (Conover 1999, §3.2): it covers the true median
    with at least ``confidence`` whatever the distribution of the runs. Below
    6 runs no such ``j`` exists at 95 %: the interval is then the whole
    min–max range (the honest answer: the median is not resolved).
    """
    x = sorted(times)
    n = len(x)
    alpha = (1.0 - confidence) / 2.0
    j, cum = 0, 0.0  # cum = P(B <= j - 1)
    while j < n // 2:
        nxt = cum + math.comb(n, j) / 2.0**n  # P(B <= j)
        if nxt > alpha:
            break
        cum, j = nxt, j + 1
    j = max(j, 1)  # 1-based order statistic
    return x[j - 1], x[n - j]


#: the fewest runs whose median has a confidence interval at CI_CONFIDENCE
#: (2 · 2^-n <= 5 %): with fewer, min–max covers the median less often
MIN_CI_RUNS = next(n for n in range(1, 64) if 2.0 * 0.5**n <= 1.0 - CI_CONFIDENCE)


def ranges_overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Two closed intervals share a point."""
    return a[0] <= b[1] and b[0] <= a[1]


@dataclass(frozen=True)
class Timing:
    """The runs of one timed case.

    ``cold``: the first call [s]; ``times``: the warm calls [s], in order;
    ``resolved``: whether a :class:`Resolve` rule was met (None: none was asked).
    """

    cold: float
    times: tuple[float, ...]
    resolved: bool | None = None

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
    def quartiles(self) -> tuple[float, float]:
        """First and third quartile of the warm runs [s] (the interquartile range)."""
        if len(self.times) == 1:
            return self.times[0], self.times[0]
        q = statistics.quantiles(self.times, n=4, method="inclusive")
        return q[0], q[2]

    @property
    def ci(self) -> tuple[float, float]:
        """The median's 95 % confidence interval [s] (:func:`median_ci`)."""
        return median_ci(self.times)

    @property
    def ci_rel(self) -> float:
        """The widest side of :attr:`ci` relative to the median (infinite below
        :data:`MIN_CI_RUNS` runs: no interval reaches 95 % there)."""
        if self.runs < MIN_CI_RUNS:
            return math.inf
        lo, hi = self.ci
        m = self.warm
        return max(m - lo, hi - m) / m if m > 0 else math.inf

    def overlaps(self, other: Timing) -> bool:
        """The medians' confidence intervals overlap: which is faster is not resolved."""
        return ranges_overlap(self.ci, other.ci)

    @property
    def compile(self) -> float:
        """Cold minus warm: the one-off cost of tracing and compiling [s]."""
        return max(self.cold - self.warm, 0.0)

    def to_dict(self) -> dict[str, float | int | bool | None]:
        """report.json ``timing``: ``runs``, ``median_s``, ``min_s``, ``max_s``,
        ``cold_s``, the quartiles ``q1_s``/``q3_s``, the median's 95 %
        confidence interval ``ci_low_s``/``ci_high_s`` and ``resolved``."""
        q1, q3 = self.quartiles
        lo, hi = self.ci
        return {
            "runs": self.runs,
            "median_s": self.warm,
            "min_s": self.min,
            "max_s": self.max,
            "cold_s": self.cold,
            "q1_s": q1,
            "q3_s": q3,
            "ci_low_s": lo,
            "ci_high_s": hi,
            "resolved": self.resolved,
        }


@dataclass(frozen=True)
class Resolve:
    """When interleaved rounds may stop: every median's 95 % confidence
    interval within ``rel_ci`` of it (:attr:`Timing.ci_rel`), or ``max_runs``
    warm runs of a case, or ``budget_s`` seconds of warm runs in all."""

    rel_ci: float = 0.05
    max_runs: int = 30
    budget_s: float = 30.0

    def to_dict(self) -> dict[str, float | int]:
        return {"rel_ci": self.rel_ci, "max_runs": self.max_runs, "budget_s": self.budget_s}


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
    resolve: Resolve | None = None,
) -> dict[K, Timing]:
    """Time every case warm, interleaved round-robin (see module docs).

    Parameters
    ----------
    cases
        Name → a function of no arguments; what it returns is evaluated and
        synchronized inside the clock (Dr.Jit arrays, possibly nested).
    runs
        Warm runs per case (>= 1), one per round (the minimum with ``resolve``).
    progress
        Called after every call (``(runs + 1) · len(cases)`` times, more with
        ``resolve``).
    resolve
        Go on with further rounds, for the cases whose median is not resolved
        yet, until :class:`Resolve`'s rule stops them.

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
    t_start = time.perf_counter()
    for _ in range(int(runs)):
        for k, fn in cases.items():
            warm[k].append(once(fn))
    if resolve is None:
        return {k: Timing(cold[k], tuple(warm[k])) for k in cases}

    def done(k) -> bool:
        return bool(Timing(cold[k], tuple(warm[k])).ci_rel <= resolve.rel_ci)

    open_ = [k for k in cases if not done(k)]
    while open_ and time.perf_counter() - t_start < resolve.budget_s:
        open_ = [k for k in open_ if len(warm[k]) < resolve.max_runs]
        for k in open_:
            warm[k].append(once(cases[k]))
        open_ = [k for k in open_ if not done(k)]
    return {k: Timing(cold[k], tuple(warm[k]), done(k)) for k in cases}


def time_jit(fn: Callable[[], Any], runs: int = 5) -> Timing:
    """Time one function that builds Dr.Jit arrays (:func:`time_interleaved`)."""
    return time_interleaved({0: fn}, runs)[0]


def time_numpy(fn: Callable[[], Any], runs: int = 3) -> Timing:
    """Time one NumPy function (no compile step: cold is the first run)."""
    return time_interleaved({0: fn}, runs)[0]
