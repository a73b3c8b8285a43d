"""Each light's share of a configuration's error (report.json ``per_light``).

The reference is Mitsuba ``direct`` one emitter at a time (docs/design.md
§8), so each emitter j has its own reference image R_j (the same seeds as the
reference: Σ_j R_j is the reference) and, with the scene lit by light j alone
(:meth:`~localillum.scene.loader.LoadedScene.with_emitters`, sampled as in
the full scene), its own local image L_j. Light transport is linear, so the
L_j add up to the full local render and the R_j to the reference; where a
light's bias or error share is large, the model's error comes from it.

Emission is no light's error: what a primary ray sees of an emitter (an area
lamp's surface, the ``constant`` / ``envmap`` background) is the same in both
images and would swamp the bias of the light it belongs to (and, in the local
images of a shared Mitsuba scene, of every light). So L_j is the ``ambient``
+ ``diffuse`` + ``specular`` layers of the render with light j alone, and
R_j has emitter j's visible radiance E_j removed: E_j is Mitsuba
``direct``'s visible-emitter term, ``si.emitter(scene).eval(si)`` at the
reference's pixel-centre rays where the emitter seen is j. The per-light
images plus the full render's ``emission`` layer sum to its ``beauty``
(``sum_residual``, exact up to float32 rounding for additive configurations).
"""

from __future__ import annotations

import numpy as np

__all__ = ["light_breakdown", "per_emitter_reference", "visible_emission", "BREAKDOWN_SUM_RTOL"]

#: the per-light local renders must add up to the full render (light
#: transport is linear) within float32 rounding of a sum of a few terms
BREAKDOWN_SUM_RTOL = 1e-4


def light_breakdown(
    scene, entry: dict, *, seed: int = 0, use_cache: bool = True, config: dict | None = None
) -> dict | None:
    """Each light's share of the error of one configuration (report.json
    ``per_light``).

    The reference is rendered one emitter at a time (docs/design.md §8), so for
    each emitter j there is a reference image R_j (Mitsuba ``direct`` with
    emitter j alone, the same seeds as the reference, so Σ_j R_j is the
    reference) and a local image L_j (the configuration with light j alone).
    Emission is excluded from both (module docs): L_j is the configuration's
    ``ambient + diffuse + specular`` with light j alone, R_j the reference of
    emitter j minus what the camera sees of emitter j itself.
    Per light: ``radiance_share`` = Σ Y(R_j) / Σ Y(R) (Y the Rec. 709
    luminance), ``bias`` = Σ Y(L_j) / Σ Y(R_j) − 1 (the local model's over-
    (+) or under-estimate of that light), ``rmse`` of L_j against R_j, and
    ``error_share`` = SSE_j / Σ_k SSE_k with SSE_j = Σ (L_j − R_j)². A light
    with a large ``error_share`` is where the model's error comes from.

    ``config``: the report ``config`` to break down (default: the most
    accurate result by mean ΔE2000). Returns None for a scene with no results.
    """
    from ..renderer import RenderConfig
    from ..renderer import render as render_layers
    from ..scene.loader import refuse_edited
    from ..settings import RENDER_SETTINGS
    from .metrics import LUMINANCE_WEIGHTS, rmse

    loaded = getattr(scene, "loaded", scene)  # an api.Scene or a LoadedScene
    refuse_edited(loaded, "light_breakdown()")
    results = entry.get("results") or []
    if config is None:
        if not results:
            return None
        best = min(results, key=lambda r: r["metrics"]["delta_e2000_mean"])
        config, label = best["config"], best.get("label", "")
    else:
        label = ""
    known = set(RENDER_SETTINGS)
    res = tuple(entry["resolution"])
    given = {k: v for k, v in config.items() if k in known and k != "layers"}
    # the terms each light adds and what the camera sees of the emitters
    parts = "beauty,ambient,diffuse,specular,emission"
    cfg = RenderConfig(**given, resolution=res, seed=seed, layers=parts)
    spp = int(entry["reference"]["spp"])
    refs = per_emitter_reference(loaded, spp, seed, res, use_cache)
    out = render_layers(loaded, cfg)
    full = out.beauty.astype(np.float64)
    emission = out.layers["emission"].astype(np.float64)
    seen = visible_emission(loaded, res)
    Y = np.asarray(LUMINANCE_WEIGHTS, np.float64)
    lights, total = [], emission.copy()
    for j, key in enumerate(loaded.emitter_keys):
        layers = render_layers(loaded.with_emitters([j]), cfg).layers
        local = sum(layers[k].astype(np.float64) for k in ("ambient", "diffuse", "specular"))
        total += local
        ref = refs[j].astype(np.float64) - seen[j]
        lights.append(
            {
                "emitter": key,
                "kind": loaded.emitters[j].kind,
                "reference_luminance": float((ref @ Y).sum()),
                "local_luminance": float((local @ Y).sum()),
                "sse": float(((local - ref) ** 2).sum()),
                "rmse": rmse(local, ref),
            }
        )
    ref_lum = sum(x["reference_luminance"] for x in lights)
    sse = sum(x["sse"] for x in lights)
    for x in lights:
        x["radiance_share"] = x["reference_luminance"] / ref_lum if ref_lum > 0 else 0.0
        x["error_share"] = x["sse"] / sse if sse > 0 else 0.0
        x["bias"] = (
            x["local_luminance"] / x["reference_luminance"] - 1.0
            if x["reference_luminance"] > 0
            else 0.0
        )
    # Σ_j L_j + emission against beauty (docs/design.md §7: "the per-light
    # images plus emission sum to the local image")
    residual = float(np.abs(total - full).max() / max(np.abs(full).max(), 1e-30))
    return {
        "label": label or cfg.label(),
        "config": dict(config),
        "reference_spp": spp,
        "sum_residual": residual,
        "additive": residual <= BREAKDOWN_SUM_RTOL,
        "emission_excluded": True,
        "lights": lights,
    }


def per_emitter_reference(loaded, spp: int, seed: int, res, use_cache: bool) -> list[np.ndarray]:
    """R_j of every emitter: the reference's own per-emitter images (same seeds),
    kept by :func:`~localillum.validation.references.get_reference` in this
    process and in the cache; rendered only when neither has them."""
    from .direct import render_direct_centres
    from .references import (
        PER_EMITTER_CACHE,
        get_reference,
        read_per_emitter,
        write_per_emitter,
    )

    n = len(loaded.emitter_keys)
    if n == 1:  # the reference itself (cached by validate)
        return [get_reference(loaded, spp, seed, resolution=res, use_cache=use_cache).image]
    memo = loaded.caches.get(PER_EMITTER_CACHE, {}).get((spp, seed, tuple(res)))
    if memo is not None:
        return memo
    cached = read_per_emitter(loaded, spp, seed, res) if use_cache else None
    if cached is not None:
        return cached
    d = render_direct_centres(loaded, spp, seed, resolution=res, per_emitter=True)
    images = [d.per_emitter[k] for k in loaded.emitter_keys]
    if use_cache:
        write_per_emitter(loaded, spp, seed, res, images)
    return images


def visible_emission(loaded, res) -> list[np.ndarray]:
    """E_j (H, W, 3) float64 per emitter: the radiance of emitter j that the
    reference's pixel-centre rays see directly (Mitsuba ``direct``'s
    ``si.emitter(scene).eval(si)`` where the emitter hit, or the environment
    missed into, is j; 0 with the scene's ``hide_emitters``)."""
    import drjit as dr
    import mitsuba as mi

    from .direct import pixel_centre_rays

    w, h = res
    zero = [np.zeros((h, w, 3)) for _ in loaded.emitters]
    if loaded.hide_emitters:
        return zero
    scene = loaded.mi_scene
    si = scene.ray_intersect(pixel_centre_rays(loaded, res))
    seen = si.emitter(scene)
    value = mi.Color3f(seen.eval(si))
    for j, e in enumerate(loaded.emitters):
        mine = dr.select(seen == mi.EmitterPtr(e.emitter), value, 0.0)
        a = np.stack([np.asarray(c, np.float64) for c in (mine.x, mine.y, mine.z)], -1)
        zero[j] = np.where(np.isfinite(a), a, 0.0).reshape(h, w, 3)
    return zero
