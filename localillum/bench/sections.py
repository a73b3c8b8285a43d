"""The sections of ``localillum bench`` (see :mod:`localillum.bench`)."""

from __future__ import annotations

import math
from dataclasses import replace

from .config import BenchConfig
from .measure import (
    _aligned,
    _measure,
    _ns,
    _ops,
    _oracle,
    _same,
    _sync,
    _synthetic_points,
    bench_scene,
)
from .probes import child, cli

_GB = 1e9
#: Mitsuba ``direct`` as the references use it (docs/design.md §3)
_DIRECT = {"type": "direct", "hide_emitters": True, "emitter_samples": 1, "bsdf_samples": 1}


def _kernel_rows(cfg: BenchConfig, size, light_counts, *, oracle: bool, step) -> list[dict]:
    """Dr.Jit ``shade`` (and the oracle) on the synthetic G-buffer of ``size``."""
    import numpy as np

    from ..shading.model import pack_lights, shade
    from ..timing import time_numpy
    from .synthetic import synthetic_lights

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
    from ..shading.model import UNROLL_MAX

    kinds = {"unroll" if c <= UNROLL_MAX else "loop" for _, c in packed.groups()}
    return kinds.pop() if len(kinds) == 1 else "mixed"


def _light_loop_rows(cfg: BenchConfig, step) -> list[dict]:
    """Unrolled vs symbolic loop per light count (warm), on the kernel G-buffer."""
    from ..shading.model import pack_lights, shade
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


def _specialization_rows(cfg: BenchConfig, step) -> list[dict]:
    """A kernel with only what the scene needs vs a generic one, same values."""
    import mitsuba as mi
    import numpy as np

    from ..shading.lights import DirectionalLight, PointLight, SpotLight
    from ..shading.model import pack_lights, shade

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

    original = render_module.visibility

    def factory(scene, si, lights, active):
        vis = original(scene, si, lights, active)
        off = dr.opaque(mi.Bool, True)  # "shadows disabled", known only at run time

        def generic(kind, i, l, d, need=True):
            return vis(kind, i, l, d, need) | off

        return generic

    return original, factory


#: the small frame of the fixed-cost row (the size of Mitsuba's own test scenes)
SMALL_FRAME = (48, 48)


def _small_frame_section(cfg: BenchConfig, step) -> dict:
    """The per-frame fixed cost: ``render()`` of a 48×48 frame of
    :func:`bench_scene` (1 spp, shadows, default layers, read-back) against
    Mitsuba ``direct`` (all emitters, ``mi.render``) at 1, 4 and 16 spp of the
    same scene, warm, interleaved, each synchronized (``dr.sync_thread``)."""
    from ..renderer import RenderConfig, render
    from ..scene.loader import load_scene
    from ..timing import time_interleaved
    from ..validation.direct import user_render

    loaded = load_scene(bench_scene(SMALL_FRAME))
    cases = {"local": lambda: render(loaded, RenderConfig(shadows=True))}
    for spp in (1, 4, 16):
        cases[f"direct_{spp}spp"] = user_render(loaded, SMALL_FRAME, spp, 1)
    t = time_interleaved(cases, max(cfg.frame_runs, 5) * 3)
    step("small frame")
    base = t["direct_4spp"].warm
    return {
        "resolution": list(SMALL_FRAME),
        "rows": [
            {"case": k, **v.to_dict(), "ratio_vs_direct_4spp": v.warm / base} for k, v in t.items()
        ],
        "local_vs_direct_4spp": t["local"].warm / base,
    }


def _frame_section(cfg: BenchConfig, step) -> dict:
    """Full frame: local model vs Mitsuba ``direct`` on :func:`bench_scene`."""
    import time

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from .. import renderer as R
    from ..gbuffer import make_frame, make_sensor, trace
    from ..scene.loader import load_scene
    from ..scene.source import instantiate
    from ..validation.direct import render_direct

    w, h = cfg.frame_size
    loaded = load_scene(bench_scene((w, h)))
    scene = loaded.mi_scene
    sensor = make_sensor(loaded.sensor, loaded.film_resolution, 1, 0, loaded.label)
    integrator = mi.load_dict(_DIRECT)
    per_emitter = [
        instantiate(loaded.source, loaded.source.with_only_emitter(k)) for k in loaded.emitter_keys
    ]
    n_lights = len(loaded.lights())
    off, on = R.RenderConfig(shadows=False), R.RenderConfig(shadows=True)
    frame = make_frame(loaded)
    pixel = mi.UInt32(np.arange(frame.pixels, dtype=np.uint32))
    lookup = R._lookup(loaded)
    gb = trace(scene, frame, pixel, lookup)
    dr.eval(gb.ray, gb.si, gb.pi, gb.valid, gb.shape_index)

    def local(c):
        def f():
            t = R.render(loaded, c).timings
            return {"frame_s": t["prepare_s"] + t["kernel_s"], "readback_s": t["readback_s"]}

        return f

    def shade_only(c):
        prep = R._prepare(loaded, c, frame)

        def f():
            _sync()
            t0 = time.perf_counter()
            _sync(list(R._frame_values(loaded, prep, frame, gb).values()))
            return {"shade_s": time.perf_counter() - t0}

        return f

    def trace_only():
        return trace(scene, frame, pixel, lookup).valid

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
        "trace": trace_only,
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
        R.visibility = generic
        g = _measure({"generic": local(on)}, cfg.frame_runs)["generic"]
        same_generic = float(
            np.abs(R.render(loaded, on).beauty - R.render(loaded, off).beauty).max()
        )
    finally:
        R.visibility = original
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


def _compile_section(cfg: BenchConfig, variant: str, step) -> dict:
    step("compile times (subprocess, no disk cache)")
    tasks = [{"light_loop": "auto", "lights": c} for c in cfg.compile_lights]
    tasks += [{"light_loop": s, "lights": c} for c in cfg.loop_lights for s in ("unroll", "loop")]
    data, _ = child(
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
    data, maxrss = child("memory", {"variant": variant, "size": [w, h]})
    peak = max(maxrss, data.get("vm_hwm_bytes", 0))
    out = {**data, "peak_rss_bytes": peak, "peak_rss_gb": peak / _GB}
    if cfg.refusal_size is not None:
        out["refusal"] = _refusal(cfg, variant, step)
    return out


def _refusal(cfg: BenchConfig, variant: str, step) -> dict:
    """``render`` at ``refusal_size`` under ``--max-memory refusal_limit`` (a
    child process): refused before rendering (exit 2) or rendered in tiles;
    its time, peak RSS and the memory plan."""
    import tempfile

    from ..renderer import RenderConfig, plan_render
    from ..scene.loader import load_scene

    w, h = cfg.refusal_size
    step(f"memory: {w}x{h} under {cfg.refusal_limit / 2**30:.0f} GiB (subprocess)")
    plan = plan_render(
        load_scene(bench_scene((64, 64))), RenderConfig(resolution=(w, h)), max_memory=1 << 60
    )
    with tempfile.TemporaryDirectory(prefix="localillum-big-") as tmp:
        argv = ["render", "builtin:three-spheres", "--resolution", f"{w}x{h}"]
        argv += [
            "--max-memory",
            str(cfg.refusal_limit),
            "-o",
            f"{tmp}/big.exr",
            "--variant",
            variant,
        ]
        data, maxrss = cli(argv)
    return {
        "size": [w, h],
        "limit_bytes": cfg.refusal_limit,
        "status": data["status"],
        "time_s": data["time_s"],
        "peak_rss_bytes": maxrss,
        "estimated_output_bytes": plan.output_bytes,
        "lane_bytes": plan.lane_bytes,
        "max_lanes_under_limit": max(
            int((cfg.refusal_limit - plan.output_bytes) // plan.lane_bytes), 0
        ),
    }


def _cuda_section(cfg: BenchConfig, variant: str) -> dict:
    import drjit as dr

    if not cfg.cuda or variant.startswith("cuda"):
        return {"skipped": "not requested in this mode" if not cfg.cuda else "this run is CUDA"}
    if not dr.has_backend(dr.JitBackend.CUDA):
        return {"skipped": "no CUDA device or driver on this machine (cuda_ad_rgb not run)"}
    try:
        data, _ = child("bench", {"variant": "cuda_ad_rgb", "mode": cfg.mode})
        return data
    except Exception as e:  # a GPU problem must not lose the CPU results
        return {"skipped": f"cuda_ad_rgb run failed: {' '.join(str(e).split())[:300]}"}
