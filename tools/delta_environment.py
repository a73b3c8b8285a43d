"""Measure what smooth dielectrics' local materials leave out under an environment.

For each documentation scene named on the command line (under
``$MITSUBA_DATA/docs/scenes``, default /work/shared/scenes/mitsuba-data), at
120×90 with the default render configuration, against a 256-spp Mitsuba
``direct`` reference at pixel centres: ΔE2000 and mean ratio of the local
render alone, and with the environment seen through the BSDF's delta lobes
added — Mitsuba's own ``bsdf.sample`` restricted to ``DeltaReflection`` and
to ``DeltaTransmission | Null`` at each pixel centre's hit, ``envmap.eval``
along the sampled direction, zero where a visibility ray is blocked (what
``direct``'s BSDF sampling adds for a delta lobe) — and with the thin-surface
approximation (the environment along the transmitted direction — straight
through for ``thindielectric``, refracted for ``dielectric`` — never occluded).

The numbers in materials._DIELECTRIC_MEASURED come from::

    python tools/delta_environment.py bsdf_dielectric_glass.xml \\
        bsdf_thindielectric_glass.xml bsdf_dielectric_diamond.xml
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

import localillum  # noqa: F401  (finds libLLVM before Dr.Jit loads: import it first)

RES = (120, 90)
REF_SPP = 256


def delta_term(loaded, frame, kinds, occluded=True):
    """The environment through the delta lobes ``kinds`` at each pixel centre (H, W, 3)."""
    import drjit as dr
    import mitsuba as mi

    scene = loaded.mi_scene
    w, h = RES
    idx = dr.arange(mi.UInt32, w * h)
    pos = mi.Point2f((mi.Float(idx % w) + 0.5) / w, (mi.Float(idx // w) + 0.5) / h)
    ray, _ = frame.sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(mi.Ray3f(ray))
    env = scene.environment()
    out = mi.Color3f(0.0)
    if env is None:
        return np.zeros((h, w, 3))
    bsdf = si.bsdf(ray)
    for kind, mask in kinds:
        ctx = mi.BSDFContext()
        ctx.type_mask = mask
        bs, weight = bsdf.sample(ctx, si, 0.5, mi.Point2f(0.5, 0.5), si.is_valid())
        ok = si.is_valid() & (bs.pdf > 0) & dr.all(dr.isfinite(weight))
        r2 = si.spawn_ray(si.to_world(bs.wo))
        if occluded or kind == "reflection":
            ok &= ~scene.ray_test(r2, ok)
        ei = dr.zeros(mi.SurfaceInteraction3f)
        ei.wi = -r2.d
        ei.wavelengths = si.wavelengths
        out += dr.select(ok, weight * env.eval(ei, ok), 0.0)
    return np.asarray(out).T.reshape(h, w, 3)


def main(names) -> None:
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    from localillum.gbuffer import make_frame
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.metrics.colour import delta_e2000_mean
    from localillum.validation.references import get_reference

    root = os.environ.get("MITSUBA_DATA", "/work/shared/scenes/mitsuba-data")
    refl = ("reflection", mi.BSDFFlags.DeltaReflection)
    trans = ("transmission", mi.BSDFFlags.DeltaTransmission | mi.BSDFFlags.Null)
    for name in names:
        loaded = load_scene(f"{root}/docs/scenes/{name}", {"spp": "16"})
        ref = get_reference(loaded, REF_SPP, 0, resolution=RES).image
        local = render(loaded, RenderConfig(resolution=RES)).beauty
        frame = make_frame(loaded, RES)
        rows = {"local": local}
        rows["+ mirror reflection"] = local + delta_term(loaded, frame, [refl])
        rows["+ reflection + transmission (as direct)"] = local + delta_term(
            loaded, frame, [refl, trans]
        )
        thin = "+ reflection + transmitted direction unoccluded (thin-surface approximation)"
        rows[thin] = local + delta_term(loaded, frame, [refl, trans], occluded=False)
        out = {
            k: {"delta_e2000": round(delta_e2000_mean(v, ref), 3),
                "mean_ratio": round(float(v.mean() / ref.mean()), 3)}
            for k, v in rows.items()
        }  # fmt: skip
        print(name, json.dumps(out), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
