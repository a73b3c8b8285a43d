"""``localillum demo``: the embedded default job behind ``make demo``.

Shades a synthetic 1 MP G-buffer (analytic sphere on a plane, 8 lights of
every type) with the Dr.Jit kernels and the NumPy oracle, prints a timing
and agreement table, and writes the image as a layered EXR and a PNG.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["run_demo", "kernel_table"]


def kernel_table(width: int = 1024, height: int = 1024, n_lights: int = 8, runs: int = 5):
    """Time one shading pass in Dr.Jit (cold, warm) and in the NumPy oracle.

    Returns ``(rows, images)``: rows of the table and the Dr.Jit result as
    (H, W, 3) NumPy arrays per part.
    """
    import drjit as dr

    from .. import oracle
    from ..bench.synthetic import shading_points, synthetic_gbuffer, synthetic_lights
    from ..shading.model import pack_lights, shade
    from ..timing import time_jit, time_numpy

    g = synthetic_gbuffer(width, height)
    lights = synthetic_lights(n_lights)
    pts = shading_points(g)
    dr.eval(pts.p, pts.n, pts.v, pts.k_d, pts.k_s, pts.exponent, pts.is_phong, pts.valid)
    packed = pack_lights(lights)
    result = {}

    def run_jit():
        result["out"] = shade(pts, packed)
        return result["out"]

    t_jit = time_jit(run_jit, runs)
    olights = oracle.from_lights(lights)
    p64 = [x.astype(np.float64) for x in (g.p, g.n, g.v, g.k_d, g.k_s, g.exponent)]

    def run_np():
        result["np"] = oracle.shade_points(
            p64[0], p64[1], p64[2], p64[3], p64[3], p64[4], p64[5], g.is_phong, olights
        )

    t_np = time_numpy(run_np, runs=1)
    parts = [np.asarray(x.numpy(), np.float64).reshape(3, -1).T for x in result["out"]]
    valid = g.valid[:, None]
    ref = [np.where(valid, r, 0) for r in result["np"]]
    tot, ref_tot = sum(parts), sum(ref)
    err = np.abs(tot - ref_tot).max() / max(np.abs(ref_tot).max(), 1e-30)
    px = width * height
    rows = [
        (f"Dr.Jit warm (median of {runs})", t_jit.warm, t_jit.warm / (px * n_lights) * 1e9),
        ("Dr.Jit cold (trace + JIT)", t_jit.cold, float("nan")),
        ("NumPy oracle", t_np.warm, t_np.warm / (px * n_lights) * 1e9),
    ]
    images = {
        k: v.reshape(height, width, 3) for k, v in zip(("ambient", "diffuse", "specular"), parts)
    }
    return (
        rows,
        images,
        {"speedup": t_np.warm / t_jit.warm, "max_rel_diff": err, "pixels": px, "lights": n_lights},
    )


def _render_and_validate(scene: str, out: Path) -> bool:
    """Render ``scene`` (default configuration) and validate it (--quick)."""
    from .. import api

    s = api.load(scene)
    stem = scene.split(":", 1)[-1].replace("/", "_")
    api.render(s)  # compile
    img = api.render(s)
    img.save(out / f"{stem}.exr")
    img.save(out / f"{stem}.png")
    w, h = s.resolution
    print(
        f"{scene}: {w}x{h}, {len(s.loaded.lights())} lights, {len(s.loaded.shapes)} shapes; "
        f"rendered {img.config.label()} in {img.timings['total_s'] * 1e3:.1f} ms "
        f"-> {out / (stem + '.exr')}, {stem}.png"
    )
    rep = api.validate(  # the scene loaded above: one load per process
        s, out=out / "report", quick=True, command=f"localillum demo --scene {scene}"
    )
    entry = rep.scenes[0]
    paths = rep.save(out / "report")
    print(
        f"\nvalidation against Mitsuba direct ({entry['resolution'][0]}x"
        f"{entry['resolution'][1]}, --quick):"
    )
    from ..validation.report.terminal import scene_summary

    print("\n".join(scene_summary(entry)))
    impl = [r for r in entry["results"] if r["kind"] == "implementation"]
    ok = bool(impl) and all(r["passed"] for r in impl)
    print(
        f"implementation check (local = Mitsuba for the same BRDF): "
        f"{'PASS' if ok else 'FAIL'}; reports: {paths['html']}"
    )
    return ok


def run_demo(
    out_dir: str | Path = "out",
    scene: str = "builtin:spheres",
    width: int = 1024,
    height: int = 1024,
) -> int:
    """Run the demo into ``out_dir``; returns the exit status."""
    from .. import __version__
    from ..outputs.exr import write_exr
    from ..outputs.png import write_png_preview

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    exact = _render_and_validate(scene, out)
    rows, images, info = kernel_table(width, height)
    print(
        f"\nshading kernel alone on a synthetic {width}x{height} G-buffer x "
        f"{info['lights']} lights (localillum {__version__})"
    )
    print(f"{'':30s} {'time [ms]':>10s} {'ns / pixel·light':>17s}")
    for name, t, ns in rows:
        print(f"{name:30s} {t * 1e3:10.2f} {ns:17.3f}")
    print(
        f"speed-up Dr.Jit vs NumPy (warm): {info['speedup']:.1f}x; "
        f"max |Dr.Jit - NumPy| / max: {info['max_rel_diff']:.2e}"
    )
    beauty = images["ambient"] + images["diffuse"] + images["specular"]
    write_exr(
        out / "synthetic.exr",
        {"beauty": beauty, **images},
        {"localillum.version": __version__, "localillum.scene": "synthetic"},
    )
    write_png_preview(out / "synthetic.png", beauty)
    return 0 if exact else 1


def add_parser(sub):
    d = sub.add_parser(
        "demo",
        help="the embedded default job (make demo)",
        description="Render a scene, validate it (--quick) and time the shading kernel "
        "against the NumPy oracle; exit 1 if the implementation check fails.",
    )
    d.add_argument("-o", "--output", default="out", metavar="DIR", help="output folder [out]")
    d.add_argument(
        "--scene",
        default="builtin:spheres",
        help="the scene to render and validate [builtin:spheres]",
    )
    from .arguments import add_variant_arg

    add_variant_arg(d)
    return d


def run(args) -> int:
    from ..variant import set_variant

    set_variant(args.variant)
    return run_demo(args.output, scene=args.scene)
