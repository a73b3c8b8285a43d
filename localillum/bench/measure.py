"""Timing and input helpers shared by the bench sections and probes (warm,
round-robin medians after ``dr.sync_thread()``; aligned synthetic inputs)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any


def bench_scene(resolution: tuple[int, int] = (1024, 1024)) -> dict:
    """The full-frame scene (``builtin:three-spheres``) at ``resolution``."""
    from ..scene.builtin import builtin_scene_dict

    return builtin_scene_dict("three-spheres", resolution)


def _leaves(x: Any) -> list:
    from ..timing import _leaves as leaves

    return leaves(x)


def _sync(result: Any = None) -> None:
    import drjit as dr

    if result is not None:
        dr.eval(*[x for x in _leaves(result) if dr.is_array_v(x)])
    dr.sync_thread()


def _stats(times: Sequence[float]) -> dict:
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "runs": len(times),
        "times_s": [round(t, 6) for t in times],
    }


def _measure(cases: dict[str, Callable[[], Any]], runs: int) -> dict[str, dict]:
    """Warm every case once (cold time), then ``runs`` round-robin rounds.

    A case returns Dr.Jit arrays (evaluated and synced inside the clock) or a
    dict of extra named times ``{"name": seconds}`` it measured itself.
    """
    cold: dict[str, float] = {}
    times: dict[str, list[float]] = {k: [] for k in cases}
    extra: dict[str, dict[str, list[float]]] = {k: {} for k in cases}

    def once(key):
        _sync()
        t0 = time.perf_counter()
        out = cases[key]()
        if not isinstance(out, dict):  # Dr.Jit results (or None): evaluate, wait
            _sync(out)
            out = {}
        _sync()
        return time.perf_counter() - t0, out

    for key in cases:
        cold[key], _ = once(key)
    for _ in range(runs):
        for key in cases:
            t, sub = once(key)
            times[key].append(t)
            for name, v in sub.items():
                extra[key].setdefault(name, []).append(v)
    out = {}
    for key in cases:
        out[key] = {**_stats(times[key]), "cold_s": cold[key]}
        for name, v in extra[key].items():
            out[key][name] = _stats(v)
    return out


def _aligned(a):
    """A contiguous copy of ``a`` in a 64-byte aligned NumPy buffer.

    Dr.Jit maps NumPy memory without copying and compiles a different kernel
    for an unaligned buffer, so inputs of arbitrary alignment would make every
    process compile (and miss the disk cache) at random.
    """
    import numpy as np

    a = np.asarray(a)
    buf = np.empty(a.size * a.itemsize + 64, np.uint8)
    off = -buf.ctypes.data % 64
    out = buf[off : off + a.size * a.itemsize].view(a.dtype)
    out[:] = a.ravel()
    return out


def _synthetic_points(width: int, height: int, *, diffuse_only=False, static_lobe=False):
    """ShadingPoints of the synthetic G-buffer (evaluated) and its NumPy arrays."""
    import drjit as dr
    import numpy as np

    from .synthetic import shading_points, synthetic_gbuffer

    g = synthetic_gbuffer(width, height)
    if diffuse_only:
        g = replace(g, k_s=np.zeros_like(g.k_s))
    if static_lobe:
        g = replace(g, is_phong=np.zeros_like(g.is_phong))

    pts = shading_points(g, _aligned, static_lobe=static_lobe)
    dr.eval(*[x for x in _leaves(pts) if dr.is_array_v(x)])
    return pts, g


def _oracle(g, lights, idx=None):
    """NumPy oracle on the synthetic G-buffer (optionally a pixel subset)."""
    import numpy as np

    from .. import oracle

    sel = (lambda a: a) if idx is None else (lambda a: a[idx])
    p, n, v, k_d, k_s, exponent = (
        sel(x).astype(np.float64) for x in (g.p, g.n, g.v, g.k_d, g.k_s, g.exponent)
    )
    return oracle.shade_points(
        p, n, v, k_d, k_d, k_s, exponent, sel(g.is_phong), oracle.from_lights(lights)
    )


def _ns(t: float, pixels: int, lights: int) -> float:
    return t / (pixels * max(lights, 1)) * 1e9


def _ops(fn) -> tuple[Any, int]:
    """Run ``fn`` (evaluated) with the kernel history on; its result and IR op count."""
    import drjit as dr

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()
        out = fn()
        _sync(out)
        hist = dr.kernel_history()
    ops = sum(k.get("operation_count", 0) for k in hist if k["type"] == dr.KernelType.JIT)
    return out, int(ops)


def _same(a, b) -> float:
    """max |a − b| / max |b| over every part (0: identical)."""
    import numpy as np

    num = den = 0.0
    for x, y in zip(_leaves(a), _leaves(b)):
        x, y = np.asarray(x.numpy(), np.float64), np.asarray(y.numpy(), np.float64)
        num = max(num, float(np.abs(x - y).max()))
        den = max(den, float(np.abs(y).max()))
    return num / den if den > 0 else num


def _proc_kib(path: str, key: str) -> int:
    """A ``key: N kB`` field of a /proc file [KiB], 0 where unavailable."""
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1])
    except OSError:
        pass
    return 0
