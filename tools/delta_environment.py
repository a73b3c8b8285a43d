"""Measure the environment's mirror reflection in delta-reflection lobes.

For each documentation scene named on the command line (under
``$MITSUBA_DATA/docs/scenes``, default /work/shared/scenes/mitsuba-data), at
120×90, against a 256-spp Mitsuba ``direct`` reference at pixel centres:
ΔE2000 and mean ratio of the local render *before* (the mirror term off:
:mod:`localillum.renderer.mirror` disabled) and *after* (the renderer as it
is), for each ``--environment`` mode given with ``--modes`` (default sh9,
the default mode). The numbers in README ("Mirror reflection of the
environment") and in materials._DIELECTRIC_MEASURED come from::

    python tools/delta_environment.py bsdf_conductor_gold.xml \\
        bsdf_conductor_aluminium.xml bsdf_dielectric_glass.xml \\
        bsdf_thindielectric_glass.xml bsdf_dielectric_diamond.xml \\
        bsdf_plastic_shiny.xml bsdf_plastic_default.xml bsdf_pplastic_specular.xml
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import localillum  # noqa: F401  (finds libLLVM before Dr.Jit loads: import it first)

RES = (120, 90)
REF_SPP = 256
#: timed renders per configuration and variant (median reported)
REPEATS = 5


def main(argv=None) -> None:
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    import localillum.renderer as R
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.metrics.colour import delta_e2000_mean
    from localillum.validation.references import get_reference

    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--modes", default="sh9")
    ap.add_argument("--materials", default="auto")
    args = ap.parse_args(argv)
    root = os.environ.get("MITSUBA_DATA", "/work/shared/scenes/mitsuba-data")
    on = R._mirror
    for name in args.scenes:
        loaded = load_scene(f"{root}/docs/scenes/{name}", {"spp": "16"})
        ref = get_reference(loaded, REF_SPP, 0, resolution=RES).image
        for mode in args.modes.split(","):
            cfg = RenderConfig(resolution=RES, environment=mode, materials=args.materials)
            row, images, times = {}, {}, {"before": [], "after": []}
            fns = (("before", lambda loaded: None), ("after", on))
            for label, fn in fns:  # warm: kernel compilation, caches
                R._mirror = fn
                loaded.caches.clear()
                images[label] = render(loaded, cfg).beauty
            for _ in range(REPEATS):  # interleaved, so machine load hits both alike
                for label, fn in fns:
                    R._mirror = fn
                    loaded.caches.clear()
                    render(loaded, cfg)  # the caches (SH grid, prefilter) rebuilt
                    t0 = time.perf_counter()
                    render(loaded, cfg)
                    times[label].append(time.perf_counter() - t0)
            for label, img in images.items():
                row[label] = {
                    "delta_e2000": round(delta_e2000_mean(img, ref), 3),
                    "mean_ratio": round(float(img.mean() / ref.mean()), 3),
                    "render_s": round(statistics.median(times[label]), 4),
                }
            row["time_ratio"] = round(row["after"]["render_s"] / row["before"]["render_s"], 3)
            R._mirror = on
            print(name, mode, args.materials, json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
