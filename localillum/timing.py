"""Timing helpers: Dr.Jit is asynchronous, so the clock stops only after
``dr.eval`` + ``dr.sync_thread()`` (design.md §2)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["Timing", "time_jit", "time_numpy"]


@dataclass(frozen=True)
class Timing:
    """``cold``: first call (tracing + JIT compile or disk-cache load) [s];
    ``warm``: median of ``runs`` later calls [s]."""

    cold: float
    warm: float
    runs: int

    @property
    def compile(self) -> float:
        """Cold minus warm: the one-off cost of tracing and compiling [s]."""
        return max(self.cold - self.warm, 0.0)


def _leaves(x: Any) -> list:
    """Dr.Jit arrays inside (named) tuples, lists, dicts and dataclasses."""
    if isinstance(x, (tuple, list)):
        return [y for e in x for y in _leaves(e)]
    if isinstance(x, dict):
        return [y for e in x.values() for y in _leaves(e)]
    if hasattr(x, "__dataclass_fields__"):
        return [y for k in x.__dataclass_fields__ for y in _leaves(getattr(x, k))]
    return [x]


def _sync(result: Any) -> None:
    """Evaluate every array in ``result`` and wait for the kernels to finish.

    (``dr.eval`` does not descend into NamedTuples, so they are flattened.)
    """
    import drjit as dr

    dr.eval(*_leaves(result))
    dr.sync_thread()


def time_jit(fn: Callable[[], Any], runs: int = 5) -> Timing:
    """Time a function that builds Dr.Jit arrays; evaluates and syncs each call."""
    import drjit as dr

    dr.sync_thread()
    t0 = time.perf_counter()
    _sync(fn())
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(runs):
        t0 = time.perf_counter()
        _sync(fn())
        warm.append(time.perf_counter() - t0)
    return Timing(cold, statistics.median(warm), runs)


def time_numpy(fn: Callable[[], Any], runs: int = 3) -> Timing:
    """Time a NumPy function (no compile step: cold is the first run)."""
    t0 = time.perf_counter()
    fn()
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t0)
    return Timing(cold, statistics.median(warm), runs)
