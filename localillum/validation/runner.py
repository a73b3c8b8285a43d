"""``localillum validate`` for one scene: every local configuration against Mitsuba.

Built on the sweep engine (:mod:`localillum.validation.sweep`), in named
stages (each with its progress bar):

1. **references**: a cached Mitsuba reference (``direct``, one emitter at a
   time, pixel-centre rays, per-pixel variance) and a second one with
   another seed, whose difference is the noise floor (every metric, the
   z-test with both references' variances);
2. **timing**: every configuration rendered as a user renders it and every
   rung of Mitsuba's spp ladder (``mi.render`` with ``direct``), at the
   scene's film resolution (what a user renders at, whatever smaller
   resolution the errors are computed at), warm, interleaved round-robin,
   until each median is resolved (:data:`RESOLVE`); each gets the median,
   quartiles, min, max and the median's confidence interval, and the
   configurations whose intervals overlap are named;
3. **configurations**: the grid (:func:`~.sweep.validate_candidates`)
   rendered sharing traced G-buffers, compared with the reference, written
   as EXRs with their error maps;
4. **ladder**: the ladder's images (the same estimator with pixel-centre
   rays) compared with the reference.

Results are split into *implementation* checks (the local model is exact:
must pass the z-test) and *model* errors.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..outputs.exr import write_exr
from ..outputs.safety import claim
from ..scene.emitters import DELTA_KINDS
from ..scene.loader import LoadedScene, load_scene
from ..timing import Resolve, Timing
from . import sweep
from .direct import ladder_spps, render_direct_centres, user_render
from .metrics import ZTEST_REQUIRED_PASS_FRACTION
from .references import ReferenceReadAhead, get_reference, reference_attributes

__all__ = ["validate_scene", "ZTEST_PASS", "LADDER_MAX_DELTA", "timing_entry", "materials_report"]

#: docs/design.md §8: the z-test passes when >= 99.75 % of pixels pass
ZTEST_PASS = ZTEST_REQUIRED_PASS_FRACTION
#: Mitsuba ladder ceiling for delta-only scenes (their reference needs 1 spp)
LADDER_MAX_DELTA = 64
LADDER_MAX_DELTA_QUICK = 16
#: the noise floor of docs/design.md §7's schema (every metric is in noise_floor_all)
NOISE_FLOOR_KEYS = ("rmse", "delta_e2000_mean", "flip_mean")
#: warm timing runs per configuration and ladder rung (at least; more until resolved)
RUNS = 5
RUNS_QUICK = 3
#: further rounds until each median's 95 % CI is within 5 % of it, or the
#: budget of warm timing runs is spent (--quick: a smaller budget, never a
#: smaller resolution)
RESOLVE = Resolve(rel_ci=0.05, max_runs=30, budget_s=60.0)
RESOLVE_QUICK = Resolve(rel_ci=0.05, max_runs=15, budget_s=12.0)
#: how report.json says everything was timed
TIMING_METHOD = (
    "at the scene's film resolution (or validate's --resolution); one cold run, "
    "then warm runs interleaved round-robin with every configuration and ladder "
    "rung, repeated (for the cases not yet resolved) until the median's "
    "distribution-free 95 % confidence interval is within rel_ci of it, max_runs "
    "or the budget; time_s is the median, "
    "timing gives min/max, quartiles and the interval; time_overlaps names the "
    "configurations whose intervals overlap (not resolved as faster or slower)"
)


def _safe_name(label: str) -> str:
    return label.replace("/", "_").replace(":", "_")


def _ratio(x) -> str:
    """A mean ratio for the terminal (``–`` for a lit image on a black reference)."""
    return "–" if x is None else f"{x:.3f}"


def timing_entry(t: Timing) -> dict[str, Any]:
    """``time_s`` (the median) and ``timing`` (:meth:`Timing.to_dict`)."""
    return {"time_s": t.warm, "timing": t.to_dict()}


def time_overlaps(timings: dict[str, Timing]) -> dict[str, list[str]]:
    """Label → the other labels whose median's confidence interval overlaps its own."""
    return {
        a: [b for b, tb in timings.items() if b != a and ta.overlaps(tb)]
        for a, ta in timings.items()
    }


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
    resolution: tuple[int, int] | None = None,
    log=None,
) -> dict[str, Any]:
    """Validate one scene; writes EXRs under ``out_dir`` and returns its
    report.json entry (docs/design.md §7 schema plus extra keys).

    ``resolution``: the frame the timings are taken at (None: the film's), as
    ``render --resolution`` frames it; errors are computed at that frame scaled
    to ``max_side``."""
    log = log or (lambda msg: None)
    loaded = spec if isinstance(spec, LoadedScene) else load_scene(spec)
    label = loaded.label
    time_res = tuple(int(x) for x in (resolution or loaded.film_resolution))
    res = sweep.downscale(time_res, max_side or (sweep.QUICK_MAX_SIDE if quick else None))
    # --runs N: exactly N warm runs; otherwise at least RUNS, more until resolved
    resolve = None if runs else (RESOLVE_QUICK if quick else RESOLVE)
    runs = runs or (RUNS_QUICK if quick else RUNS)
    # the cached references are read from disk while the scene is analysed
    delta_only = set(loaded.light_kinds) <= set(DELTA_KINDS)  # as SceneAnalysis.delta_only
    ref_spp = sweep.reference_spp(delta_only, quick=quick, override=reference_spp)
    ahead = ReferenceReadAhead(loaded, ref_spp, (seed, seed + 1), res) if use_cache else None
    an = sweep.analyze(loaded, res)
    candidates = [c.at(res, seed) for c in sweep.validate_candidates(an, quick)]
    deterministic = an.delta_only
    spps = ladder_spps(
        deterministic, ref_spp, LADDER_MAX_DELTA_QUICK if quick else LADDER_MAX_DELTA
    )
    log(f"{label}: {res[0]}x{res[1]}, reference {ref_spp} spp, {len(candidates)} configurations")
    exact_rtol = sweep.exact_tolerance(loaded)
    scene_dir = out_dir / _safe_name(label)

    # 1. references and the noise floor
    ref, floor_all = _references(
        loaded, ref_spp, seed, res, use_cache, deterministic, exact_rtol, scene_dir, ahead
    )

    # 2. timing at the film's resolution (or --resolution): local configurations and
    # Mitsuba's ladder
    ladder_cases = {
        f"mitsuba {spp} spp": user_render(loaded, time_res, spp, seed + 1000 + spp) for spp in spps
    }
    local_t, ladder_t = sweep.time_candidates(
        loaded,
        [c.at(time_res, seed) for c in candidates],
        runs,
        others=ladder_cases,
        resolve=resolve,
    )

    # 3. configurations, 4. Mitsuba's ladder, the Pareto front over both
    results = _configurations(
        loaded, an, candidates, ref, local_t, deterministic, exact_rtol, out_dir, scene_dir, log
    )
    overlaps = time_overlaps(local_t)
    for r in results:
        r["time_overlaps"] = overlaps[r["label"]]
    ladder = _ladder(loaded, spps, seed, res, ref, ladder_t)
    pts = [(r["time_s"], r["metrics"]["delta_e2000_mean"]) for r in results + ladder]
    for r, f in zip(results + ladder, sweep.pareto_front(pts)):
        r["pareto"] = f
    return _scene_entry(
        loaded,
        an,
        seed,
        res,
        ref_spp,
        ref,
        floor_all,
        deterministic,
        exact_rtol,
        runs,
        resolve,
        time_res,
        results,
        ladder,
    )


def _references(
    loaded, ref_spp, seed, res, use_cache, deterministic, exact_rtol, scene_dir, ahead=None
):
    """1. The reference (written as ``reference.exr``), a second one of the next
    seed, and the noise floor: the metrics between the two (the cache files
    from ``ahead``, a :class:`~.references.ReferenceReadAhead`, when given)."""
    label = loaded.label
    bar = sweep.stage(label, "references", 2 * len(loaded.emitters))
    try:
        refs = [
            get_reference(
                loaded,
                ref_spp,
                s,
                resolution=res,
                use_cache=use_cache,
                progress=lambda _key: bar.update(1),
                read_ahead=ahead,
            )
            for s in (seed, seed + 1)
        ]
    finally:
        bar.close()
    ref, ref2 = refs
    floor_all, _ = sweep.sweep_metrics(
        ref2.image,
        ref.image,
        variance=None if deterministic else ref.variance + ref2.variance,
        spp=ref_spp,
        exact_rtol=exact_rtol,
    )
    scene_dir.mkdir(parents=True, exist_ok=True)
    claim(scene_dir, f"validate {label}")
    write_exr(
        scene_dir / "reference.exr",
        {"beauty": ref.image, "variance": ref.variance},
        reference_attributes(loaded, ref_spp, seed, res, render_time_s=ref.render_time_s),
    )
    return ref, floor_all


def _configurations(
    loaded, an, candidates, ref, local_t, deterministic, exact_rtol, out_dir, scene_dir, log
) -> list[dict[str, Any]]:
    """3. Every local configuration against the reference: its EXR (with the
    error maps) and its ``results`` entry, in the candidates' order."""
    label = loaded.label
    results = []
    bar = sweep.stage(label, "configurations", len(candidates))
    try:
        for ev in sweep.evaluate(
            loaded,
            candidates,
            ref,
            deterministic=deterministic,
            exact_rtol=exact_rtol,
            on_done=lambda: bar.update(1),
        ):
            cand, m, t = ev.candidate, ev.metrics, local_t[ev.candidate.label]
            exr = scene_dir / f"{_safe_name(cand.label)}.exr"
            write_exr(
                exr,
                {**ev.output.layers, "delta_e": ev.maps["delta_e"], "flip": ev.maps["flip"]},
                ev.output.attributes,
            )
            entry = {
                "config": cand.report_config(an),
                **timing_entry(t),
                "finite": ev.finite,
                "metrics": m,
                "label": cand.label,
                "kind": cand.kind,
                "compile_s": t.compile,
                "cold_s": t.cold,
                "exr": str(exr.relative_to(out_dir)),
            }
            if cand.kind == "implementation":
                entry["passed"] = bool(m["ztest_pass_fraction"] >= ZTEST_PASS and ev.finite)
            results.append(entry)
            log(
                f"  {cand.label:48s} {t.warm * 1e3:8.1f} ms "
                f"[{t.min * 1e3:.1f}–{t.max * 1e3:.1f}]  ΔE {m['delta_e2000_mean']:.3g}  "
                f"mean ratio {_ratio(m['mean_ratio'])}  "
                f"FLIP {m['flip_mean']:.3g}"
            )
    finally:
        bar.close()
    order = {c.label: i for i, c in enumerate(candidates)}
    results.sort(key=lambda r: order[r["label"]])
    return results


def _ladder(loaded, spps, seed, res, ref, ladder_t) -> list[dict[str, Any]]:
    """4. Mitsuba's ladder: images with pixel-centre rays, times from mi.render."""
    ladder = []
    label = loaded.label
    bar = sweep.stage(label, "ladder", len(spps))
    try:
        for spp in spps:
            lad = render_direct_centres(
                loaded, spp, seed + 1000 + spp, resolution=res, per_emitter=False
            )
            m, _ = sweep.sweep_metrics(
                lad.image, ref.image, variance=lad.variance + ref.variance, spp=spp
            )
            t = ladder_t[f"mitsuba {spp} spp"]
            ladder.append({"spp": spp, **timing_entry(t), "metrics": m, "cold_s": t.cold})
            bar.update(1)
    finally:
        bar.close()
    return ladder


def _scene_entry(
    loaded,
    an,
    seed,
    res,
    ref_spp,
    ref,
    floor_all,
    deterministic,
    exact_rtol,
    runs,
    resolve,
    time_res,
    results,
    ladder,
) -> dict[str, Any]:
    """The scene's report.json entry."""
    label = loaded.label
    entry = {
        "scene": label,
        "content_hash": loaded.content_hash(),
        "seed": int(seed),
        "resolution": [int(res[0]), int(res[1])],
        "reference": {
            "spp": int(ref_spp),
            "time_s": float(ref.render_time_s),
            "noise_floor": {k: floor_all[k] for k in NOISE_FLOOR_KEYS},
            "noise_floor_all": floor_all,
            "cached": ref.cached,
            "exact": deterministic,
            "exact_rtol": exact_rtol,
        },
        "timing_method": {
            "runs": int(runs),
            "min_runs": int(runs),
            "resolve": None if resolve is None else resolve.to_dict(),
            "resolution": [int(time_res[0]), int(time_res[1])],
            "frame": "film" if time_res == tuple(loaded.film_resolution) else "--resolution",
            "error_resolution": [int(res[0]), int(res[1])],
            "statistic": "median",
            "spread": "min_s/max_s, quartiles q1_s/q3_s",
            "confidence_interval": "distribution-free 95 % CI of the median (order statistics)",
            "interleaved": True,
            "all_resolved": all(x["timing"]["resolved"] is not False for x in results + ladder),
            "description": TIMING_METHOD,
            "local": "localillum.renderer.render(scene, config): trace, shade, read back",
            "mitsuba_ladder": (
                "mi.render(scene, integrator=direct, spp=N) (time); the same estimator "
                "with pixel-centre primary rays (error)"
            ),
        },
        "results": results,
        "mitsuba_ladder": ladder,
        "materials": materials_report(loaded),
        "lights": sorted(loaded.light_kinds),
        # what the local model approximates or ignores (envmaps, media, ...)
        "notes": list(loaded.notes),
        "area_samples_grid": sorted({r["config"]["area_samples"] for r in results})
        if an.has_area
        else [],
        "analysis": an.to_dict(),
    }
    if label.startswith("builtin:"):
        from ..scene.builtin import get_builtin

        b = get_builtin(label.split(":", 1)[1])
        entry["failure_case"] = b.failure_case
        entry["expectation"] = b.expectation
    return entry


def materials_report(loaded) -> list[dict]:
    """report.json's materials: each shape's BSDF and hand mapping, and the
    per-point fit table (``point_fit``) where a configuration fitted one
    (the materials the run computed, ``loaded.caches``; nothing is fitted here)."""
    computed = loaded.caches.get("materials", {})
    out = []
    for i, mt in enumerate(loaded.materials):
        d = {"shape": mt.shape_id, "bsdf": mt.bsdf_type, "mapping": mt.mapped_from}
        fits = [ms[i].point_fit for ms in computed.values() if ms[i].point_fit is not None]
        if fits:
            d["point_fit"] = fits[0].report_dict()
        out.append(d)
    return out
