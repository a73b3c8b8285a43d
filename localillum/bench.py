"""``localillum bench``: how fast the local model is, measured in one run.

A benchmark, not a test: it measures on this machine, prints a table and
writes JSON (``-o BENCH.json``); it never fails on a slow result. Sections:

- **kernel**: :func:`~localillum.shading.model.shade` alone on a fixed
  synthetic G-buffer (1 MP; 1, 8, 64, 512 lights) against the NumPy oracle
  (:func:`localillum.oracle.shade_points`), warm; JIT compile time apart.
- **light loops**: unrolled Python loop against the Dr.Jit symbolic loop per
  light count (warm time, compile time): the measurement behind
  :data:`~localillum.shading.model.UNROLL_MAX`.
- **specialization**: a kernel built for what the scene needs against a
  generic one (specular code, per-lane lobe select, both spot falloffs,
  ambient code, shadow rays); same values, different speed.
- **frame**: G-buffer trace + shade at 1 MP with 4 delta lights, shadows on
  and off, against Mitsuba ``direct`` one emitter at a time (the
  equal-quality baseline, design.md §3) and a single noisy all-lights 1-spp
  ``direct`` pass.
- **scaling**: time per pixel·light from 256² to 2048² pixels and 1 to 512
  lights; compile time against the light count (a subprocess with Dr.Jit's
  disk cache off, so every kernel is compiled from scratch).
- **memory**: peak RSS of a 3840×2160 render (a subprocess).
- **cuda**: the same on ``cuda_ad_rgb`` when a GPU is present.

Timings are the median of ``runs`` (>= 5) warm runs, candidates measured
round-robin so they share the machine's noise, with ``dr.sync_thread()``
before the clock stops; every ratio is against a baseline of the same run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

__all__ = [
    "BenchConfig",
    "BENCH_CONFIGS",
    "TARGETS",
    "add_parser",
    "run",
    "run_bench",
    "bench_scene",
    "format_report",
]

#: ``(key, description, comparison, threshold)`` of the issue's targets.
TARGETS = (
    ("kernel_vs_numpy_8", "shading kernel vs NumPy oracle, 1 MP x 8 lights", ">=", 50.0),
    ("frame_noshadow_vs_equal", "frame, no shadows, vs Mitsuba equal quality", ">=", 10.0),
    ("frame_shadow_vs_equal", "frame, shadows, vs Mitsuba equal quality", ">=", 4.0),
    ("frame_shadow_vs_single", "frame, shadows, time / Mitsuba 1-spp all lights", "<=", 1.2),
    ("frame_noise_free", "frame, shadows, max rel. diff. to Mitsuba equal quality", "<=", 1e-4),
    ("pixel_light_64_512", "time per pixel·light, max/min over 64..512 lights", "<=", 1.5),
    ("compile_512_vs_8", "compile time, 512 lights / 8 lights", "<=", 2.0),
    ("rss_4k_gb", "peak RSS of a 3840x2160 render [GB = 1e9 B]", "<=", 3.0),
)


@dataclass(frozen=True)
class BenchConfig:
    """Sizes and repetitions of one benchmark mode."""

    mode: str
    runs: int
    kernel_size: tuple[int, int]
    kernel_lights: tuple[int, ...]
    #: the oracle is timed on at most this many pixel·lights (a strided pixel
    #: subset beyond, its time scaled by the pixel ratio: NumPy is linear in N)
    oracle_budget: int
    loop_lights: tuple[int, ...]
    frame_size: tuple[int, int]
    scaling_sizes: tuple[int, ...]
    scaling_lights: tuple[int, ...]
    compile_lights: tuple[int, ...]
    memory_size: tuple[int, int] | None
    cuda: bool = True
    #: warm runs of the full-frame section (cheap, and the noisiest numbers)
    frame_runs: int = 5


BENCH_CONFIGS = {
    "full": BenchConfig(
        mode="full",
        runs=5,
        kernel_size=(1024, 1024),
        kernel_lights=(1, 8, 64, 512),
        oracle_budget=8 << 20,
        loop_lights=(1, 2, 4, 8, 16, 32, 64),
        frame_size=(1024, 1024),
        scaling_sizes=(256, 512, 1024, 2048),
        scaling_lights=(1, 8, 64, 512),
        compile_lights=(1, 2, 4, 8, 16, 32, 64, 128, 512),
        memory_size=(3840, 2160),
        frame_runs=9,
    ),
    "quick": BenchConfig(
        mode="quick",
        runs=5,
        kernel_size=(256, 256),
        kernel_lights=(1, 8, 64, 512),
        oracle_budget=1 << 20,
        loop_lights=(1, 4, 8, 16),
        frame_size=(256, 256),
        scaling_sizes=(128, 256, 512),
        scaling_lights=(1, 8, 64),
        compile_lights=(1, 8, 64, 512),
        memory_size=(3840, 2160),
    ),
    # a few seconds: the schema test (tests/test_bench.py); numbers mean nothing
    "smoke": BenchConfig(
        mode="smoke",
        runs=1,
        kernel_size=(64, 64),
        kernel_lights=(1, 36),  # 36 mixed lights: groups of 9, 18, 9 (loops)
        oracle_budget=1 << 16,
        loop_lights=(1, 12),
        frame_size=(64, 64),
        scaling_sizes=(32, 64),
        scaling_lights=(1, 36),
        compile_lights=(1, 36),
        memory_size=(96, 54),
        cuda=False,
        frame_runs=1,
    ),
}

#: Mitsuba ``direct`` as the references use it (design.md §3)
_DIRECT = {"type": "direct", "hide_emitters": True, "emitter_samples": 1, "bsdf_samples": 1}
_GB = 1e9


# ----------------------------------------------------------------- the frame scene


def bench_scene(resolution: tuple[int, int] = (1024, 1024)) -> dict:
    """The full-frame scene: three spheres on a ground quad, four delta lights.

    Tessellated UV spheres (64 × 128) and a quad with ``blinnphong`` BSDFs
    (the local model equals Mitsuba per pixel), lit by a ``point``, a
    ``spot``, a ``directional`` and an ``attenuated_point`` light; pixel-centre
    rays and a box filter. Call after :func:`localillum.variant.set_variant`.
    """
    import mitsuba as mi

    from .gbuffer import box_film, pixel_centre_sampler
    from .scene.builtin import quad, to_mitsuba_mesh, transform_mesh, translate, uv_sphere

    def rgb(v):
        v = [float(v)] * 3 if isinstance(v, (int, float)) else [float(x) for x in v]
        return {"type": "rgb", "value": v}

    def blinnphong(key, k_d, k_s, alpha):
        bsdf = {
            "type": "blinnphong",
            "diffuse_reflectance": rgb(k_d),
            "specular_reflectance": rgb(k_s),
            "exponent": float(alpha),
        }
        return mi.load_dict({**bsdf, "id": key})

    def look_at(origin, target, up=(0.0, 1.0, 0.0)):
        return mi.ScalarTransform4f().look_at(origin=origin, target=target, up=up)

    w, h = resolution
    sphere = uv_sphere(64, 128)
    shapes = {}
    for j, (x, k_d) in enumerate(
        [(-2.2, (0.7, 0.2, 0.15)), (0.0, (0.2, 0.6, 0.25)), (2.2, (0.15, 0.3, 0.7))]
    ):
        key = f"sphere_{j}"
        mesh = transform_mesh(sphere, translate((x, 1.0, 0.0)))
        shapes[key] = to_mitsuba_mesh(key, mesh, blinnphong(f"mat_{j}", k_d, 0.4, 60.0))
    ground = transform_mesh(quad((12.0, 8.0), 1, 1), translate((0.0, 0.0, 0.5)))
    shapes["ground"] = to_mitsuba_mesh("ground", ground, blinnphong("mat_ground", 0.55, 0.05, 10))
    return {
        "type": "scene",
        "integrator": dict(_DIRECT),
        "sensor": {
            "type": "perspective",
            "fov": 45.0,
            "fov_axis": "x",
            "to_world": look_at((0.0, 3.5, 7.0), (0.0, 0.8, 0.0)),
            "film": box_film(w, h),
            "sampler": pixel_centre_sampler(),
        },
        **shapes,
        "point": {"type": "point", "position": [-3.5, 5.0, 3.0], "intensity": rgb(14.0)},
        "spot": {
            "type": "spot",
            "to_world": look_at((0.5, 6.0, 1.5), (0.0, 0.5, 0.0)),
            "intensity": rgb(12.0),
            "cutoff_angle": 35.0,
        },
        "sun": {
            "type": "directional",
            "direction": [0.45, -1.0, -0.35],
            "irradiance": rgb((0.25, 0.25, 0.3)),
        },
        "fill": {
            "type": "attenuated_point",
            "position": [3.5, 3.0, 3.5],
            "intensity": rgb((2.4, 2.2, 2.0)),
            "constant_attenuation": 0.5,
            "linear_attenuation": 0.25,
            "quadratic_attenuation": 0.15,
        },
    }


# ----------------------------------------------------------------- timing helpers


def _leaves(x: Any) -> list:
    from .timing import _leaves as leaves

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


# ----------------------------------------------------------------- synthetic inputs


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
    import mitsuba as mi
    import numpy as np

    from .shading.model import ShadingPoints
    from .synthetic import synthetic_gbuffer

    g = synthetic_gbuffer(width, height)
    if diffuse_only:
        g = replace(g, k_s=np.zeros_like(g.k_s))
    if static_lobe:
        g = replace(g, is_phong=np.zeros_like(g.is_phong))

    def v3(a, cls=mi.Vector3f):
        return cls(*(_aligned(a[:, k]) for k in range(3)))

    pts = ShadingPoints(
        p=v3(g.p, mi.Point3f),
        n=v3(g.n),
        v=v3(g.v),
        k_a=v3(g.k_d, mi.Color3f),
        k_d=v3(g.k_d, mi.Color3f),
        k_s=v3(g.k_s, mi.Color3f),
        alpha=mi.Float(_aligned(g.alpha)),
        is_phong=False if static_lobe else mi.Bool(_aligned(g.is_phong)),
        valid=mi.Bool(_aligned(g.valid)),
    )
    dr.eval(*[x for x in _leaves(pts) if dr.is_array_v(x)])
    return pts, g


def _oracle(g, lights, idx=None):
    """NumPy oracle on the synthetic G-buffer (optionally a pixel subset)."""
    import numpy as np

    from . import oracle

    sel = (lambda a: a) if idx is None else (lambda a: a[idx])
    p, n, v, k_d, k_s, alpha = (
        sel(x).astype(np.float64) for x in (g.p, g.n, g.v, g.k_d, g.k_s, g.alpha)
    )
    return oracle.shade_points(
        p, n, v, k_d, k_d, k_s, alpha, sel(g.is_phong), oracle.from_lights(lights)
    )


def _ns(t: float, pixels: int, lights: int) -> float:
    return t / (pixels * max(lights, 1)) * 1e9


# ----------------------------------------------------------------- sections


def _kernel_rows(cfg: BenchConfig, size, light_counts, *, oracle: bool, step) -> list[dict]:
    """Dr.Jit ``shade`` (and the oracle) on the synthetic G-buffer of ``size``."""
    import numpy as np

    from .shading.model import pack_lights, shade
    from .synthetic import synthetic_lights
    from .timing import time_numpy

    w, h = size
    pts, g = _synthetic_points(w, h)
    px = w * h
    rows = []
    for count in light_counts:
        step(f"kernel {w}x{h} x {count} lights")
        lights = synthetic_lights(count)
        packed = pack_lights(lights)
        res = {}

        def jit(packed=packed, res=res):
            res["out"] = shade(pts, packed)
            return res["out"]

        m = _measure({"jit": jit}, cfg.runs)["jit"]
        row = {
            "width": w,
            "height": h,
            "pixels": px,
            "lights": count,
            "light_loop": _loop_label(packed),
            "jit_warm_s": m["median_s"],
            "jit_min_s": m["min_s"],
            "jit_cold_s": m["cold_s"],
            "jit_times_s": m["times_s"],
            "ns_per_pixel_light": _ns(m["median_s"], px, count),
        }
        if oracle:
            sub = max(1, min(px, cfg.oracle_budget // max(count, 1)))
            stride = max(1, px // sub)
            idx = None if stride == 1 else np.arange(0, px, stride)
            n_sub = px if idx is None else len(idx)
            ref = {}

            def run_np(lights=lights, idx=idx, ref=ref):
                ref["np"] = _oracle(g, lights, idx)

            t = time_numpy(run_np, runs=cfg.runs)
            scale = px / n_sub
            got = sum(np.asarray(x.numpy(), np.float64).reshape(3, -1).T for x in res["out"])
            want = sum(ref["np"])
            if idx is not None:
                got = got[idx]
            valid = g.valid if idx is None else g.valid[idx]
            got, want = got[valid], want[valid]
            row.update(
                numpy_warm_s=t.warm * scale,
                numpy_pixels=n_sub,
                numpy_extrapolated=idx is not None,
                speedup_vs_numpy=t.warm * scale / m["median_s"],
                max_rel_diff=float(np.abs(got - want).max() / max(np.abs(want).max(), 1e-30)),
            )
        rows.append(row)
    return rows


def _loop_label(packed) -> str:
    """How ``light_loop="auto"`` runs these lights: unrolled, loop or mixed."""
    from .shading.model import UNROLL_MAX

    kinds = {"unroll" if c <= UNROLL_MAX else "loop" for _, c in packed.groups()}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _light_loop_rows(cfg: BenchConfig, step) -> list[dict]:
    """Unrolled vs symbolic loop per light count (warm), on the kernel G-buffer."""
    from .shading.model import pack_lights, shade
    from .synthetic import synthetic_lights

    w, h = cfg.kernel_size
    pts, _ = _synthetic_points(w, h)
    rows = []
    for count in cfg.loop_lights:
        step(f"light loops x {count}")
        packed = pack_lights(synthetic_lights(count))
        cases = {
            s: (lambda s=s, packed=packed: shade(pts, packed, light_loop=s))
            for s in ("unroll", "loop")
        }
        m = _measure(cases, cfg.runs)
        for s, r in m.items():
            rows.append(
                {
                    "lights": count,
                    "light_loop": s,
                    "warm_s": r["median_s"],
                    "min_s": r["min_s"],
                    "cold_s": r["cold_s"],
                    "ns_per_pixel_light": _ns(r["median_s"], w * h, count),
                }
            )
    return rows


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


def _specialization_rows(cfg: BenchConfig, step) -> list[dict]:
    """A kernel with only what the scene needs vs a generic one, same values."""
    import mitsuba as mi
    import numpy as np

    from .scene.lights import DirectionalLight, PointLight, SpotLight
    from .shading.model import pack_lights, shade

    w, h = cfg.kernel_size
    px = w * h
    # 8 lights, three types, only Mitsuba (linear) spots, no ambient light
    lights = []
    for i in range(8):
        pos = [math.cos(i) * 3.0, -2.0 + 0.3 * i, 2.5 + 0.2 * i]
        k = i % 3
        if k == 0:
            lights.append(PointLight(pos, [3.0, 2.8, 2.5], name=f"point{i}"))
        elif k == 1:
            lights.append(SpotLight(pos, [-x for x in pos], [6, 6, 6], cutoff_angle=40))
        else:
            lights.append(DirectionalLight([-x for x in pos], [0.4, 0.4, 0.4], name=f"sun{i}"))
    packed = pack_lights(lights)
    # generic variants of the same lights: both falloffs built (and selected per
    # light), the (zero) ambient term built
    both_falloffs = replace(packed, spot_kinds=("cosine", "linear"))
    with_ambient = replace(packed, has_ambient=True, ambient_radiance=mi.Color3f(0.0))
    generic_lights = replace(both_falloffs, has_ambient=True, ambient_radiance=mi.Color3f(0.0))
    diffuse, _ = _synthetic_points(w, h, diffuse_only=True, static_lobe=True)
    glossy, _ = _synthetic_points(w, h, static_lobe=True)
    # the same all-Blinn-Phong points with the lobe as a per-lane Bool (both built)
    lane_lobe = mi.Bool(_aligned(np.zeros(px, bool)))
    diffuse_lane = replace(diffuse, is_phong=lane_lobe)
    glossy_lane = replace(glossy, is_phong=lane_lobe)
    cases = [
        (
            "no specular code (every k_s = 0)",
            lambda: shade(diffuse, packed, specular=False),
            lambda: shade(diffuse, packed, specular=True),
        ),
        (
            "one lobe (static) vs per-lane lobe select",
            lambda: shade(glossy, packed),
            lambda: shade(glossy_lane, packed),
        ),
        (
            "only the spot falloff present vs both",
            lambda: shade(glossy, packed),
            lambda: shade(glossy, both_falloffs),
        ),
        (
            "no ambient code (no constant emitter)",
            lambda: shade(glossy, packed),
            lambda: shade(glossy, with_ambient),
        ),
        (
            "all of the above (diffuse-only scene)",
            lambda: shade(diffuse, packed, specular=False),
            lambda: shade(diffuse_lane, generic_lights, specular=True),
        ),
    ]
    rows = []
    for name, spec, generic in cases:
        step(f"specialization: {name}")
        a, ops_a = _ops(spec)
        b, ops_b = _ops(generic)
        m = _measure({"specialized": spec, "generic": generic}, cfg.runs)
        rows.append(
            {
                "name": name,
                "pixels": px,
                "lights": len(lights),
                "specialized_s": m["specialized"]["median_s"],
                "generic_s": m["generic"]["median_s"],
                "gain": m["generic"]["median_s"] / m["specialized"]["median_s"],
                "ops_specialized": ops_a,
                "ops_generic": ops_b,
                "max_rel_diff": _same(a, b),
            }
        )
    return rows


def _generic_visibility(render_module):
    """A shadow test that traces and then ignores its rays (a runtime flag)."""
    import drjit as dr
    import mitsuba as mi

    original = render_module._visibility

    def factory(scene, si, lights, active):
        vis = original(scene, si, lights, active)
        off = dr.opaque(mi.Bool, True)  # "shadows disabled", known only at run time

        def generic(kind, i, l, d, need=True):
            return vis(kind, i, l, d, need) | off

        return generic

    return original, factory


def _proc_kib(path: str, key: str) -> int:
    """A ``key: N kB`` field of a /proc file [KiB], 0 where unavailable."""
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _frame_section(cfg: BenchConfig, step) -> dict:
    """Full frame: local model vs Mitsuba ``direct`` on :func:`bench_scene`."""
    import mitsuba as mi
    import numpy as np

    from . import render as R
    from .gbuffer import make_sensor, trace_gbuffer
    from .reference import render_direct
    from .scene.loader import instantiate, load_scene

    w, h = cfg.frame_size
    loaded = load_scene(bench_scene((w, h)))
    scene = loaded.mi_scene
    sensor = make_sensor(loaded.sensor, loaded.resolution, 1, 0, loaded.label)
    integrator = mi.load_dict(_DIRECT)
    per_emitter = [
        instantiate(loaded.source, loaded.source.with_only_emitter(k)) for k in loaded.emitter_keys
    ]
    n_lights = len(loaded.lights)
    off, on = R.RenderConfig(shadows=False), R.RenderConfig(shadows=True)
    gb = trace_gbuffer(scene, sensor, loaded.resolution)

    def local(c):
        def f():
            t = R.render(loaded, c).timings
            return {"frame_s": t["trace_s"] + t["shade_s"], "readback_s": t["readback_s"]}

        return f

    def shade_only(c):
        return lambda: {"shade_s": R.render(loaded, c, gbuffer=gb).timings["shade_s"]}

    def trace():
        return trace_gbuffer(scene, sensor, loaded.resolution).valid

    def mitsuba_equal():
        img = None
        for s in per_emitter:
            x = mi.render(s, sensor=sensor, integrator=integrator, spp=1)
            img = x if img is None else img + x
        return img

    def mitsuba_single():
        return mi.render(scene, sensor=sensor, integrator=integrator, spp=1)

    cases = {
        "local_noshadow": local(off),
        "local_shadow": local(on),
        "trace": trace,
        "shade_noshadow": shade_only(off),
        "shade_shadow": shade_only(on),
        "mitsuba_equal": mitsuba_equal,
        "mitsuba_single": mitsuba_single,
        "mitsuba_equal_render_direct": lambda: render_direct(loaded) and None,
    }
    step(f"frame {w}x{h}: local and Mitsuba")
    m = _measure(cases, cfg.frame_runs)
    step(f"frame {w}x{h}: generic shadow kernel")
    original, generic = _generic_visibility(R)
    try:
        R._visibility = generic
        g = _measure({"generic": local(on)}, cfg.frame_runs)["generic"]
        same_generic = float(
            np.abs(R.render(loaded, on).beauty - R.render(loaded, off).beauty).max()
        )
    finally:
        R._visibility = original
    # accuracy: local (shadows) against the equal-quality reference, and the noise
    ref = render_direct(loaded).image.astype(np.float64)
    local_img = R.render(loaded, on).beauty.astype(np.float64)
    single = np.asarray(mitsuba_single(), np.float64)[..., :3]
    rel = np.abs(local_img - ref) / np.maximum(np.abs(ref), 1e-3)
    mean_ref = max(float(np.mean(ref)), 1e-30)
    t = {k: v["median_s"] for k, v in m.items()}
    f_off = m["local_noshadow"]["frame_s"]["median_s"]
    f_on = m["local_shadow"]["frame_s"]["median_s"]
    rows = [
        ("local, no shadows: trace + shade", f_off, 1, m["local_noshadow"]["frame_s"]),
        ("local, shadows: trace + shade", f_on, 1 + n_lights, m["local_shadow"]["frame_s"]),
        ("local, no shadows: render() incl. read-back", t["local_noshadow"], 1, None),
        ("local, shadows: render() incl. read-back", t["local_shadow"], 1 + n_lights, None),
        ("  G-buffer trace alone", t["trace"], 1, None),
        ("  shade alone, no shadows", m["shade_noshadow"]["shade_s"]["median_s"], 0, None),
        ("  shade alone, shadows", m["shade_shadow"]["shade_s"]["median_s"], n_lights, None),
        ("  read-back of 8 layers to NumPy", m["local_shadow"]["readback_s"]["median_s"], 0, None),
        (
            "  generic kernel: shadow rays traced, ignored",
            g["frame_s"]["median_s"],
            1 + n_lights,
            None,
        ),
        ("Mitsuba direct, one emitter at a time", t["mitsuba_equal"], 3 * n_lights, None),
        (
            "Mitsuba reference.render_direct() (+ loads)",
            t["mitsuba_equal_render_direct"],
            3 * n_lights,
            None,
        ),
        ("Mitsuba direct, all lights, 1 spp (noisy)", t["mitsuba_single"], 3, None),
    ]
    return {
        "resolution": [w, h],
        "lights": n_lights,
        "light_kinds": sorted(loaded.light_kinds),
        "rows": [
            {"name": name, "time_s": tt, "rays_per_pixel": rays, **({"stats": s} if s else {})}
            for name, tt, rays, s in rows
        ],
        "raw": m,
        "ratios": {
            "noshadow_vs_equal": t["mitsuba_equal"] / f_off,
            "shadow_vs_equal": t["mitsuba_equal"] / f_on,
            "shadow_over_single": f_on / t["mitsuba_single"],
            "user_noshadow_vs_render_direct": t["mitsuba_equal_render_direct"]
            / t["local_noshadow"],
            "user_shadow_vs_render_direct": t["mitsuba_equal_render_direct"] / t["local_shadow"],
            "user_shadow_over_single": t["local_shadow"] / t["mitsuba_single"],
            "generic_shadow_kernel_over_noshadow": g["frame_s"]["median_s"] / f_off,
        },
        "accuracy": {
            "local_vs_equal_max_rel": float(rel.max()),
            "single_pass_rel_rmse": float(np.sqrt(np.mean((single - ref) ** 2)) / mean_ref),
            "generic_kernel_max_abs_diff": same_generic,
        },
    }


def _scaling_rows(cfg: BenchConfig, kernel_rows: list[dict], step) -> list[dict]:
    """ns per pixel·light over sizes × light counts (the kernel size is reused)."""
    rows = [
        {k: r[k] for k in ("width", "height", "lights", "jit_warm_s", "ns_per_pixel_light")}
        for r in kernel_rows
    ]
    have = {(r["width"], r["lights"]) for r in rows}
    for s in cfg.scaling_sizes:
        todo = [c for c in cfg.scaling_lights if (s, c) not in have]
        if not todo:
            continue
        for r in _kernel_rows(cfg, (s, s), todo, oracle=False, step=step):
            rows.append({k: r[k] for k in rows[0]})
    rows.sort(key=lambda r: (r["lights"], r["width"]))
    return rows


# ----------------------------------------------------------------- subprocess probes


def _child(probe: str, spec: dict, *, no_disk_cache: bool = False) -> tuple[dict, int]:
    """Run ``python -m localillum.bench --_probe PROBE``; its JSON and peak RSS [B].

    The peak RSS is the child's own (``os.wait4``), so the parent's memory
    does not count.
    """
    env = dict(os.environ)
    pkg_root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = pkg_root + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "localillum.bench", "--_probe", probe, "--_spec", json.dumps(spec)]
    with tempfile.TemporaryDirectory(prefix="localillum-bench-") as tmp:
        if no_disk_cache:  # a path that cannot be a folder: Dr.Jit turns its disk cache off
            blocker = Path(tmp) / "file"
            blocker.write_text("")
            env["DRJIT_CACHE_DIR"] = str(blocker / "cache")
        with open(Path(tmp) / "stderr.txt", "w+") as err:
            p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=env, text=True)
            out = p.stdout.read()
            p.stdout.close()
            _, status, usage = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
            err.seek(0)
            err_text = err.read()
    if p.returncode != 0:
        tail = " ".join(err_text.strip().splitlines()[-3:])[:400]
        raise RuntimeError(f"bench probe {probe!r} failed (status {p.returncode}): {tail}")
    data = json.loads(out.strip().splitlines()[-1])
    return data, int(usage.ru_maxrss) * 1024  # Linux: kB


def _probe_compile(spec: dict) -> dict:
    """Compile times from scratch (caches flushed, disk cache off) per light count."""
    import drjit as dr

    from .render import RenderConfig, render
    from .scene.loader import load_scene
    from .shading.model import pack_lights, shade
    from .synthetic import synthetic_lights

    pts, _ = _synthetic_points(64, 64)
    rows = []

    def compiled(fn):
        dr.flush_kernel_cache()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            dr.kernel_history()
            t0 = time.perf_counter()
            _sync(fn())
            cold = time.perf_counter() - t0
            hist = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
        return {
            "compile_s": sum(k.get("backend_time", 0.0) for k in hist) / 1e3,
            "codegen_s": sum(k.get("codegen_time", 0.0) for k in hist) / 1e3,
            "cold_s": cold,
            "kernels": len(hist),
            "ops": int(sum(k.get("operation_count", 0) for k in hist)),
            "disk_cache_hits": int(sum(bool(k.get("cache_disk", False)) for k in hist)),
        }

    for task in spec["tasks"]:
        packed = pack_lights(synthetic_lights(task["lights"]))
        r = compiled(lambda packed=packed, s=task["light_loop"]: shade(pts, packed, light_loop=s))
        rows.append({**task, **r})
    frames = []
    if spec.get("frame"):
        loaded = load_scene(bench_scene(tuple(spec["frame"])))
        for shadows in (False, True):

            def frame(s=shadows):
                render(loaded, RenderConfig(shadows=s))

            frames.append({"shadows": shadows, **compiled(frame)})
    return {"rows": rows, "frame": frames}


def _probe_memory(spec: dict) -> dict:
    """One render of :func:`bench_scene` at ``spec["size"]`` (this process only)."""
    import resource

    from .render import RenderConfig, render
    from .scene.loader import load_scene

    w, h = spec["size"]
    loaded = load_scene(bench_scene((w, h)))
    t0 = time.perf_counter()
    out = render(loaded, RenderConfig(shadows=True))
    elapsed = time.perf_counter() - t0
    hwm = _proc_kib("/proc/self/status", "VmHWM:") * 1024
    return {
        "size": [w, h],
        "time_s": elapsed,
        "timings": out.timings,
        "vm_hwm_bytes": hwm,
        "ru_maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }


def _compile_section(cfg: BenchConfig, variant: str, step) -> dict:
    step("compile times (subprocess, no disk cache)")
    tasks = [{"light_loop": "auto", "lights": c} for c in cfg.compile_lights]
    tasks += [{"light_loop": s, "lights": c} for c in cfg.loop_lights for s in ("unroll", "loop")]
    data, _ = _child(
        "compile",
        {"variant": variant, "tasks": tasks, "frame": [64, 64]},
        no_disk_cache=True,
    )
    return data


def _memory_section(cfg: BenchConfig, variant: str, step) -> dict | None:
    if cfg.memory_size is None:
        return None
    w, h = cfg.memory_size
    step(f"peak RSS of a {w}x{h} render (subprocess)")
    data, maxrss = _child("memory", {"variant": variant, "size": [w, h]})
    peak = max(maxrss, data.get("vm_hwm_bytes", 0))
    return {**data, "peak_rss_bytes": peak, "peak_rss_gb": peak / _GB}


def _cuda_section(cfg: BenchConfig, variant: str) -> dict:
    import drjit as dr

    if not cfg.cuda or variant.startswith("cuda"):
        return {"skipped": "not requested in this mode" if not cfg.cuda else "this run is CUDA"}
    if not dr.has_backend(dr.JitBackend.CUDA):
        return {"skipped": "no CUDA device or driver on this machine (cuda_ad_rgb not run)"}
    try:
        data, _ = _child("bench", {"variant": "cuda_ad_rgb", "mode": cfg.mode})
        return data
    except Exception as e:  # a GPU problem must not lose the CPU results
        return {"skipped": f"cuda_ad_rgb run failed: {' '.join(str(e).split())[:300]}"}


# ----------------------------------------------------------------- the benchmark


def _machine() -> dict:
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from . import LIBLLVM_PATH, __version__

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = _proc_kib("/proc/meminfo", "MemTotal:") * 1024 or None
    return {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "numpy_version": np.__version__,
        "python": platform.python_version(),
        "machine": {
            "cpu_count": os.cpu_count(),
            "cpu": cpu,
            "platform": platform.platform(),
            "memory_bytes": mem,
            "libllvm": LIBLLVM_PATH,
            "load_average_start": list(os.getloadavg()),
        },
    }


def _target(key: str, measured: float | None, note: str = "") -> dict:
    desc, op, thr = next((d, o, t) for k, d, o, t in TARGETS if k == key)
    ok = None
    if measured is not None and math.isfinite(measured):
        ok = measured >= thr if op == ">=" else measured <= thr
    return {
        "key": key,
        "target": f"{desc} {op} {thr:g}",
        "threshold": thr,
        "comparison": op,
        "measured": measured,
        "pass": ok,
        "note": note,
    }


def _targets(report: dict, cfg: BenchConfig) -> list[dict]:
    out = []
    k8 = next((r for r in report["kernel"] if r["lights"] == 8), None)
    full_kernel = cfg.kernel_size == (1024, 1024)
    out.append(
        _target(
            "kernel_vs_numpy_8",
            k8["speedup_vs_numpy"] if k8 and "speedup_vs_numpy" in k8 else None,
            "" if full_kernel else f"measured at {cfg.kernel_size[0]}x{cfg.kernel_size[1]}",
        )
    )
    fr = report.get("frame")
    note = "trace + shade (device image) vs mi.render sum (device image)"
    if fr:
        r = fr["ratios"]
        size = "" if cfg.frame_size == (1024, 1024) else f"; at {fr['resolution']}"
        out.append(_target("frame_noshadow_vs_equal", r["noshadow_vs_equal"], note + size))
        out.append(_target("frame_shadow_vs_equal", r["shadow_vs_equal"], note + size))
        out.append(_target("frame_shadow_vs_single", r["shadow_over_single"], note + size))
        out.append(
            _target("frame_noise_free", fr["accuracy"]["local_vs_equal_max_rel"], "floor 1e-3")
        )
    rows = [r for r in report["kernel"] if 64 <= r["lights"] <= 512]
    if len(rows) >= 2:
        ns = [r["ns_per_pixel_light"] for r in rows]
        out.append(
            _target(
                "pixel_light_64_512",
                max(ns) / min(ns),
                f"lights {[r['lights'] for r in rows]} at {cfg.kernel_size}",
            )
        )
    comp = report.get("compile")
    if comp:
        auto = {r["lights"]: r["compile_s"] for r in comp["rows"] if r["light_loop"] == "auto"}
        if 8 in auto and 512 in auto:
            out.append(
                _target(
                    "compile_512_vs_8",
                    auto[512] / max(auto[8], 1e-9),
                    f"{auto[512]:.3f} s vs {auto[8]:.3f} s, from scratch",
                )
            )
    mem = report.get("memory")
    if mem:
        ok_size = tuple(mem["size"]) == (3840, 2160)
        out.append(
            _target(
                "rss_4k_gb",
                mem["peak_rss_gb"] if ok_size else None,
                f"{mem['peak_rss_bytes'] / 2**30:.2f} GiB" if ok_size else "not at 3840x2160",
            )
        )
    return out


def run_bench(cfg: BenchConfig, variant: str | None = None, *, subprocesses: bool = True) -> dict:
    """Run every section of ``cfg`` under the active (or given) variant; the report dict."""
    import mitsuba as mi

    from .progress import progress
    from .variant import set_variant

    variant = set_variant(variant) if variant else (mi.variant() or set_variant(None))
    n_steps = (
        len(cfg.kernel_lights)
        + len(cfg.loop_lights)
        + 5
        + 2
        + len(cfg.scaling_sizes) * len(cfg.scaling_lights)
        + 2
    )
    bar = progress(total=n_steps, desc=f"bench ({cfg.mode})")

    def step(name: str):
        bar.set_postfix_str(name)
        bar.update(1)

    t_start = time.perf_counter()
    report: dict[str, Any] = {**_machine(), "variant": variant, "mode": cfg.mode}
    report["settings"] = asdict(cfg)
    try:
        report["kernel"] = _kernel_rows(
            cfg, cfg.kernel_size, cfg.kernel_lights, oracle=True, step=step
        )
        report["light_loops"] = _light_loop_rows(cfg, step)
        report["specialization"] = _specialization_rows(cfg, step)
        report["frame"] = _frame_section(cfg, step)
        report["scaling"] = {"pixel_light": _scaling_rows(cfg, report["kernel"], step)}
        if subprocesses:
            report["compile"] = _compile_section(cfg, variant, step)
            report["scaling"]["compile"] = [
                r for r in report["compile"]["rows"] if r["light_loop"] == "auto"
            ]
            report["memory"] = _memory_section(cfg, variant, step)
            report["cuda"] = _cuda_section(cfg, variant)
    finally:
        bar.close()
    from .shading import model

    report["light_loop_policy"] = {
        "unroll_max": model.UNROLL_MAX,
        "loop_chunk": model.LOOP_CHUNK,
    }
    report["targets"] = _targets(report, cfg)
    report["machine"]["load_average_end"] = list(os.getloadavg())
    report["elapsed_s"] = time.perf_counter() - t_start
    return report


# ----------------------------------------------------------------- the table


def _fmt_t(t: float | None) -> str:
    if t is None:
        return "-"
    return f"{t * 1e3:.1f} ms" if t < 10 else f"{t:.2f} s"


def format_report(r: dict) -> str:
    """The report as readable text tables."""
    m = r["machine"]
    out = [
        f"localillum {r['localillum_version']} bench ({r['mode']}), variant {r['variant']}, "
        f"mitsuba {r['mitsuba_version']}, drjit {r['drjit_version']}",
        f"machine: {m['cpu_count']} CPUs ({m['cpu']}), {m['platform']}, "
        f"load average {m['load_average_start'][0]:.2f} -> {m.get('load_average_end', [0])[0]:.2f}",
        f"timings: median of {r['settings']['runs']} warm runs (full frame: "
        f"{r['settings']['frame_runs']}), candidates round-robin, dr.sync_thread()",
    ]
    out += ["", "shading kernel alone (synthetic G-buffer, mixed lights), warm"]
    out.append(
        f"{'pixels':>9} {'lights':>6} {'loop':>6} {'Dr.Jit':>10} {'ns/px·l':>8} "
        f"{'cold':>9} {'NumPy':>10} {'speed-up':>9} {'max rel':>9}"
    )
    for k in r["kernel"]:
        np_t = k.get("numpy_warm_s")
        ext = "*" if k.get("numpy_extrapolated") else " "
        out.append(
            f"{k['pixels']:>9} {k['lights']:>6} {k['light_loop']:>6} {_fmt_t(k['jit_warm_s']):>10} "
            f"{k['ns_per_pixel_light']:>8.2f} {_fmt_t(k['jit_cold_s']):>9} "
            f"{_fmt_t(np_t):>9}{ext} {k.get('speedup_vs_numpy', float('nan')):>8.1f}x "
            f"{k.get('max_rel_diff', float('nan')):>9.1e}"
        )
    out.append("  * NumPy timed on a strided pixel subset, scaled by the pixel ratio")
    if r.get("compile"):
        out.append("  compile from scratch (64x64, disk cache off), light_loop=auto:")
        out.append(
            "   "
            + ", ".join(
                f"{c['lights']}: {c['compile_s'] * 1e3:.0f} ms"
                for c in r["compile"]["rows"]
                if c["light_loop"] == "auto"
            )
        )
    out += ["", "light loops: unrolled vs symbolic loop (kernel G-buffer), warm and compile"]
    comp = {}
    for c in (r.get("compile") or {}).get("rows", []):
        comp[(c["light_loop"], c["lights"])] = c["compile_s"]
    out.append(
        f"{'lights':>6} {'unroll ns/px·l':>15} {'loop ns/px·l':>13} "
        f"{'unroll compile':>15} {'loop compile':>13}"
    )
    by = {(x["light_loop"], x["lights"]): x for x in r["light_loops"]}
    for c in sorted({x["lights"] for x in r["light_loops"]}):
        u, lp = by[("unroll", c)], by[("loop", c)]
        cu, cl = comp.get(("unroll", c)), comp.get(("loop", c))
        out.append(
            f"{c:>6} {u['ns_per_pixel_light']:>15.2f} {lp['ns_per_pixel_light']:>13.2f} "
            f"{_fmt_t(cu):>15} {_fmt_t(cl):>13}"
        )
    pol = r.get("light_loop_policy", {})
    out.append(
        f"  policy: unroll groups of <= {pol.get('unroll_max')} lights, else loop "
        f"({pol.get('loop_chunk')} lights per iteration)"
    )
    out += ["", "specialization: kernel for what the scene needs vs generic (same values)"]
    out.append(f"{'':44} {'special':>9} {'generic':>9} {'gain':>6} {'ops':>12} {'max diff':>9}")
    for s in r["specialization"]:
        out.append(
            f"{s['name']:44} {_fmt_t(s['specialized_s']):>9} {_fmt_t(s['generic_s']):>9} "
            f"{s['gain']:>5.2f}x {s['ops_specialized']:>5}/{s['ops_generic']:<6} "
            f"{s['max_rel_diff']:>9.1e}"
        )
    fr = r.get("frame")
    if fr:
        w, h = fr["resolution"]
        out += [
            "",
            f"full frame {w}x{h}, {fr['lights']} delta lights "
            f"({', '.join(fr['light_kinds'])}), 1 spp",
        ]
        out.append(f"{'':48} {'time':>10} {'rays/px':>8}")
        for row in fr["rows"]:
            out.append(f"{row['name']:48} {_fmt_t(row['time_s']):>10} {row['rays_per_pixel']:>8}")
        q = fr["ratios"]
        a = fr["accuracy"]
        out.append(
            f"  trace+shade vs Mitsuba equal quality: {q['noshadow_vs_equal']:.1f}x (no shadows), "
            f"{q['shadow_vs_equal']:.1f}x (shadows); shadows / Mitsuba 1-spp: "
            f"{q['shadow_over_single']:.2f}x"
        )
        out.append(
            f"  as called (render() with 8-layer read-back vs render_direct()): "
            f"{q['user_noshadow_vs_render_direct']:.1f}x, "
            f"{q['user_shadow_vs_render_direct']:.1f}x; "
            f"shadows / 1-spp {q['user_shadow_over_single']:.2f}x"
        )
        out.append(
            f"  local (shadows) vs equal-quality Mitsuba: max rel diff "
            f"{a['local_vs_equal_max_rel']:.1e}; "
            f"Mitsuba 1-spp all lights: rel. RMSE {a['single_pass_rel_rmse']:.2f} (noise)"
        )
    sc = r.get("scaling")
    if sc:
        out += ["", "scaling: ns per pixel·light (Dr.Jit, warm)"]
        sizes = sorted({x["width"] for x in sc["pixel_light"]})
        lights = sorted({x["lights"] for x in sc["pixel_light"]})
        cell = {(x["width"], x["lights"]): x["ns_per_pixel_light"] for x in sc["pixel_light"]}
        out.append(f"{'lights':>6} " + " ".join(f"{f'{s}²':>8}" for s in sizes))
        for c in lights:
            vals = [f"{cell[(s, c)]:>8.2f}" if (s, c) in cell else f"{'-':>8}" for s in sizes]
            out.append(f"{c:>6} " + " ".join(vals))
        if sc.get("compile"):
            out.append(
                "  compile vs lights (auto): "
                + ", ".join(
                    f"{c['lights']}: {c['compile_s'] * 1e3:.0f} ms ({c['kernels']} kernels)"
                    for c in sc["compile"]
                )
            )
        if r.get("compile", {}).get("frame"):
            out.append(
                "  frame compile from scratch: "
                + ", ".join(
                    f"shadows {'on' if f['shadows'] else 'off'} {f['compile_s'] * 1e3:.0f} ms"
                    for f in r["compile"]["frame"]
                )
            )
    mem = r.get("memory")
    if mem:
        w, h = mem["size"]
        out += [
            "",
            f"memory: {w}x{h} render (shadows) peak RSS {mem['peak_rss_gb']:.2f} GB "
            f"({mem['peak_rss_bytes'] / 2**30:.2f} GiB), {_fmt_t(mem['time_s'])} incl. compile",
        ]
    cu = r.get("cuda")
    if cu is not None:
        out += ["", "cuda_ad_rgb: " + (cu["skipped"] if "skipped" in cu else "see JSON 'cuda'")]
    out += ["", "targets"]
    for t in r["targets"]:
        mark = {True: "PASS", False: "MISS", None: "n/a "}[t["pass"]]
        val = "-" if t["measured"] is None else f"{t['measured']:.3g}"
        out.append(f"  [{mark}] {t['target']:66} measured {val:>8}  {t['note']}")
    out.append(f"\nelapsed {r['elapsed_s']:.0f} s")
    return "\n".join(out)


# ----------------------------------------------------------------- command line


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``bench`` subcommand to an ``argparse`` subparsers object."""
    b = subparsers.add_parser(
        "bench", help="benchmark the local model against NumPy and Mitsuba (not a test)"
    )
    _add_args(b)
    return b


def _add_args(b) -> None:
    b.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    b.add_argument("-o", "--output", metavar="BENCH.json", default=None, help="write the JSON")
    b.add_argument(
        "--variant", default=None, help="Mitsuba variant [llvm_ad_rgb]; cuda_ad_rgb on a GPU"
    )
    b.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)
    b.add_argument("--_probe", default=None, help=argparse.SUPPRESS)
    b.add_argument("--_spec", default=None, help=argparse.SUPPRESS)


def _check_output(path: str | None) -> Path | None:
    from .errors import BadInputError

    if path is None:
        return None
    out = Path(path)
    if out.suffix.lower() != ".json":
        raise BadInputError(f"{path}: bench output must end in .json")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise BadInputError(f"{path}: output folder {str(parent)!r} does not exist")
    if out.is_dir():
        raise BadInputError(f"{path}: is a directory")
    return out


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default))
    os.replace(tmp, path)


def _json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    return str(x)


def run(args) -> int:
    """``localillum bench``: run, print the table, write ``--output``; exit status."""
    from .variant import set_variant

    probe = getattr(args, "_probe", None)
    if probe:
        return _run_probe(probe, json.loads(args._spec or "{}"))
    out = _check_output(getattr(args, "output", None))
    mode = "smoke" if getattr(args, "smoke", False) else "quick" if args.quick else "full"
    variant = set_variant(getattr(args, "variant", None))
    report = run_bench(BENCH_CONFIGS[mode], variant)
    print(format_report(report))
    if out is not None:
        _write_json(out, report)
        print(f"wrote {out}", file=sys.stderr)
    return 0


def _run_probe(probe: str, spec: dict) -> int:
    from .variant import set_variant

    set_variant(spec.get("variant"))
    if probe == "compile":
        data = _probe_compile(spec)
    elif probe == "memory":
        data = _probe_memory(spec)
    elif probe == "bench":  # the CUDA run: every section but the probes
        data = run_bench(BENCH_CONFIGS[spec["mode"]], spec["variant"], subprocesses=False)
    else:
        raise SystemExit(f"unknown bench probe {probe!r}")
    sys.stdout.write(json.dumps(data, default=_json_default) + "\n")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m localillum.bench``."""
    p = argparse.ArgumentParser(prog="localillum bench", description=__doc__.splitlines()[0])
    _add_args(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    import localillum  # noqa: F401  (libLLVM before drjit)

    sys.exit(main())
