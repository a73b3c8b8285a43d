"""``localillum validate``: every local configuration against Mitsuba.

For each scene: a cached Mitsuba reference (``direct``, one emitter at a
time, pixel-centre rays, ``moment`` statistics), its noise floor (a second
reference with another seed), the pruned configuration grid
(:mod:`localillum.validation.grid`), each timed warm (median of several
runs; JIT compile reported apart), and Mitsuba's spp ladder (all emitters
in one pass, 1, 2, 4, … samples). Results are split into *implementation*
checks (same BRDF and delta lights: must pass the z-test / be exact) and
*model* errors (everything else).
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs.exr import write_exr
from ..render import render
from ..scene.loader import LoadedScene, load_scene
from .direct import render_direct_centres
from .grid import Candidate, config_grid, scene_traits
from .metrics import EXACT_RTOL, compute_metrics, metrics_and_maps, noise_floor
from .references import get_reference, reference_attributes

__all__ = ["validate_scene", "QUICK_MAX_SIDE", "ZTEST_PASS", "pareto_front", "exact_tolerance"]

#: --quick renders at most this many pixels on the long side
QUICK_MAX_SIDE = 160
#: design.md §8: the z-test passes when >= 99.75 % of pixels pass
ZTEST_PASS = 0.9975
#: reference spp for scenes with area or constant emitters
REFERENCE_SPP = 1024
REFERENCE_SPP_QUICK = 128
#: Mitsuba ladder ceiling for delta-only scenes (their reference needs 1 spp)
LADDER_MAX_DELTA = 64
LADDER_MAX_DELTA_QUICK = 16


def _quick_resolution(res: tuple[int, int], max_side: int = QUICK_MAX_SIDE) -> tuple[int, int]:
    w, h = res
    s = min(1.0, max_side / max(w, h))
    return max(8, int(round(w * s))), max(8, int(round(h * s)))


def _time_render(loaded, cfg, runs: int):
    """(output, cold seconds, warm median seconds)."""
    t0 = time.perf_counter()
    out = render(loaded, cfg)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = render(loaded, cfg)
        warm.append(time.perf_counter() - t0)
    return out, cold, statistics.median(warm)


#: float32 ulp: the condition number of c^alpha in c is alpha, so the
#: equality test for delta lights allows EXACT_RTOL + FLOAT32_DOT_ULPS * eps * alpha_max
FLOAT32_DOT_ULPS = 4
FLOAT32_EPS = 2.0**-23


def exact_tolerance(loaded) -> float:
    """Relative tolerance of the delta-light equality test for this scene."""
    alpha_max = max((m.alpha for m in loaded.materials if m.has_specular), default=0.0)
    return EXACT_RTOL + FLOAT32_DOT_ULPS * FLOAT32_EPS * alpha_max


def pareto_front(points: list[tuple[float, float]]) -> list[bool]:
    """True for points not dominated in (time, error), both lower-is-better."""
    flags = []
    for i, (t, e) in enumerate(points):
        dominated = any(
            (t2 <= t and e2 <= e) and (t2 < t or e2 < e)
            for j, (t2, e2) in enumerate(points)
            if j != i
        )
        flags.append(not dominated and math.isfinite(t) and math.isfinite(e))
    return flags


def _safe_name(label: str) -> str:
    return label.replace("/", "_").replace(":", "_")


def validate_scene(
    spec: str | LoadedScene,
    out_dir: Path,
    *,
    quick: bool = False,
    reference_spp: int | None = None,
    runs: int | None = None,
    seed: int = 0,
    use_cache: bool = True,
    max_side: int | None = None,
    log=None,
) -> dict[str, Any]:
    """Validate one scene; writes EXRs under ``out_dir`` and returns its
    report.json entry (design.md §7 schema plus extra keys)."""
    log = log or (lambda msg: None)
    base = spec if isinstance(spec, LoadedScene) else load_scene(spec)
    spec = base.label
    film = base.film_resolution
    if max_side is not None:
        res = _quick_resolution(film, max_side)
    else:
        res = _quick_resolution(film) if quick else film
    traits = scene_traits(base)
    candidates: list[Candidate] = [
        replace(c, config=replace(c.config, resolution=res, seed=seed))
        for c in config_grid(base, quick=quick)
    ]
    grid_area = sorted({c.area_samples for c in candidates}, key=lambda x: x or 0)
    runs = runs or (3 if quick else 5)
    deterministic = traits.delta_only
    if deterministic:  # delta lights only: one pixel-centre sample is exact
        reference_spp = 1
    elif reference_spp is None:
        reference_spp = REFERENCE_SPP_QUICK if quick else REFERENCE_SPP
    log(f"{spec}: {res[0]}x{res[1]}, reference {reference_spp} spp, {len(candidates)} configs")
    exact_rtol = exact_tolerance(base)
    ref = get_reference(base, reference_spp, seed, resolution=res, use_cache=use_cache)
    ref2 = get_reference(base, reference_spp, seed + 1, resolution=res, use_cache=use_cache)
    floor = noise_floor(ref2.image, ref.image)
    floor_all = compute_metrics(ref2.image, ref.image)
    scene_dir = out_dir / _safe_name(spec)
    scene_dir.mkdir(parents=True, exist_ok=True)
    write_exr(
        scene_dir / "reference.exr",
        {"beauty": ref.image, "variance": ref.variance},
        reference_attributes(base, reference_spp, seed, res, render_time_s=ref.render_time_s),
    )
    results = []
    for cand in candidates:
        out, cold, warm = _time_render(base, cand.config, runs)
        img = out.beauty
        finite = bool(np.all(np.isfinite(img)))
        var = None
        if not deterministic:
            local_var = out.variance
            var = ref.variance + (0 if local_var is None else local_var)
        m, maps = metrics_and_maps(
            img,
            ref.image,
            ref_variance=var,
            spp=None if var is None else reference_spp,
            variance_of_mean=var is not None,
            exact_rtol=exact_rtol,
        )
        name = _safe_name(cand.label)
        exr = scene_dir / f"{name}.exr"
        layers = out.layers
        write_exr(exr, {**layers, "delta_e": maps["delta_e"], "flip": maps["flip"]}, out.attributes)
        entry = {
            "config": cand.report_config(),
            "time_s": warm,
            "finite": finite,
            "metrics": m,
            "label": cand.label,
            "kind": cand.kind,
            "compile_s": max(cold - warm, 0.0),
            "cold_s": cold,
            "exr": str(exr.relative_to(out_dir)),
        }
        if cand.kind == "implementation":
            entry["passed"] = bool(m["ztest_pass_fraction"] >= ZTEST_PASS and finite)
        results.append(entry)
        log(
            f"  {cand.label:48s} {warm * 1e3:8.1f} ms  ΔE {m['delta_e2000_mean']:.3g}  "
            f"FLIP {m['flip_mean']:.3g}"
        )
    ladder = []
    ladder_max = (
        (LADDER_MAX_DELTA_QUICK if quick else LADDER_MAX_DELTA) if deterministic else reference_spp
    )
    spp = 1
    while spp <= ladder_max:
        # warm timing: the first call per spp traces and compiles Mitsuba's kernel
        render_direct_centres(base, spp, seed + 99, resolution=res, per_emitter=False)
        t0 = time.perf_counter()
        lad = render_direct_centres(base, spp, seed + 1000 + spp, resolution=res, per_emitter=False)
        t = time.perf_counter() - t0
        m = compute_metrics(lad.image, ref.image)
        ladder.append({"spp": spp, "time_s": t, "metrics": m})
        spp *= 2
    pts = [(r["time_s"], r["metrics"]["delta_e2000_mean"]) for r in results] + [
        (r["time_s"], r["metrics"]["delta_e2000_mean"]) for r in ladder
    ]
    front = pareto_front(pts)
    for r, f in zip(results, front[: len(results)]):
        r["pareto"] = f
    for r, f in zip(ladder, front[len(results) :]):
        r["pareto"] = f
    entry = {
        "scene": spec,
        "resolution": [int(res[0]), int(res[1])],
        "reference": {
            "spp": int(reference_spp),
            "time_s": float(ref.render_time_s),
            "noise_floor": floor,
            "noise_floor_all": floor_all,
            "cached": ref.cached,
            "exact": deterministic,
            "exact_rtol": exact_rtol,
        },
        "results": results,
        "mitsuba_ladder": ladder,
        "materials": [
            {"shape": mt.shape_id, "bsdf": mt.bsdf_type, "mapping": mt.mapped_from}
            for mt in base.materials
        ],
        "lights": sorted(base.light_kinds),
        "area_samples_grid": [k for k in grid_area if k],
        "traits": traits.__dict__,
    }
    if spec.startswith("builtin:"):
        from ..scene.builtin import get_builtin

        b = get_builtin(spec.split(":", 1)[1])
        entry["failure_case"] = b.failure_case
        entry["expectation"] = b.expectation
    return entry
