"""``localillum render``: a scene with the local model to a layered EXR."""

from __future__ import annotations

import sys
from pathlib import Path

from ._common import (
    ExclusiveBooleanAction,
    add_scene_args,
    area_samples_of,
    check_output_path,
    defines_of,
    load,
    nonneg_int,
    positive_int,
    resolution_of,
)

__all__ = ["add_parser", "run", "config_of"]


def add_parser(sub):
    from ..render import MODELS, NORMALIZATIONS, SHADING_MODES, RenderConfig
    from ..shading.normals import VERTEX_NORMAL_WEIGHTS

    d = RenderConfig()
    r = sub.add_parser(
        "render",
        help="render a scene with the local model to a layered EXR",
        description="Render SCENE with the local model (Phong / Blinn-Phong over a G-buffer "
        "traced by Mitsuba) into a float32 layered EXR: beauty R,G,B, coverage A, ambient, "
        "diffuse, specular, position, normal, depth, albedo.",
    )
    r.add_argument("scene", help="Mitsuba XML file or builtin:NAME (see `localillum scenes`)")
    r.add_argument("-o", "--output", required=True, metavar="OUT.exr", help="output .exr")
    r.add_argument(
        "--model",
        choices=MODELS + ("auto",),
        default=d.model,
        help="scene: each material's own lobe; phong / blinn-phong: one lobe everywhere; "
        f"auto: the cheapest configuration meeting --tolerance on this scene [{d.model}]",
    )
    r.add_argument(
        "--tolerance",
        metavar="METRIC=VALUE",
        default=None,
        help="for --model auto: the error the choice must meet, e.g. flip_mean=0.05 "
        "[delta_e2000_mean=1.0]",
    )
    r.add_argument(
        "--explain", action="store_true", help="--model auto: print the candidates [off]"
    )
    r.add_argument(
        "--best-effort",
        action="store_true",
        help="--model auto: render the closest configuration when none meets the "
        "tolerance (exit 0) [off]",
    )
    r.add_argument(
        "--normalization",
        choices=NORMALIZATIONS,
        default=d.normalization,
        help="energy: normalized BRDF × cosine (physical); classic: the lecture's formula "
        f"[{d.normalization}]",
    )
    r.add_argument(
        "--shading",
        choices=SHADING_MODES,
        default=d.shading,
        help="phong: per fragment; gouraud: per vertex, interpolated; flat: per triangle "
        f"[{d.shading}]",
    )
    r.add_argument(
        "--shadows",
        action=ExclusiveBooleanAction,
        default=d.shadows,
        help=f"shadow rays toward every light [{'on' if d.shadows else 'off'}]",
    )
    r.add_argument(
        "--ao",
        type=nonneg_int("--ao"),
        default=d.ao_samples,
        metavar="SAMPLES",
        help=f"ambient-occlusion rays per sample for the ambient term; 0 = off [{d.ao_samples}]",
    )
    r.add_argument(
        "--spp",
        type=positive_int("--spp"),
        default=d.spp,
        metavar="N",
        help=f"samples per pixel (the film's filter at N > 1) [{d.spp}]",
    )
    r.add_argument(
        "--seed",
        type=nonneg_int("--seed"),
        default=d.seed,
        metavar="S",
        help=f"random seed (samples, area-light points, AO) [{d.seed}]",
    )
    r.add_argument(
        "--vertex-normals",
        choices=VERTEX_NORMAL_WEIGHTS,
        default=d.vertex_normals,
        help="weights of face normals averaged into vertex normals (meshes without "
        f"normals) [{d.vertex_normals}]",
    )
    r.add_argument(
        "--preview", metavar="PNG", help="also write an sRGB PNG preview of the beauty [none]"
    )
    add_scene_args(r)
    return r


def config_of(args):
    """The :class:`~localillum.render.RenderConfig` of the render flags."""
    from ..api import make_config

    return make_config(
        model=args.model,
        normalization=args.normalization,
        shading=args.shading,
        shadows=args.shadows,
        ao_samples=args.ao,
        spp=args.spp,
        seed=args.seed,
        vertex_normals=args.vertex_normals,
        resolution=resolution_of(args),
        area_samples=area_samples_of(args),
    )


def run(args) -> int:
    from .. import api
    from ..progress import stages

    out = check_output_path(args.output)
    if args.preview:
        check_output_path(args.preview, ".png")
    if args.model == "auto":
        return _render_auto(args, out)
    with stages(["load", "trace + shade", "write"], desc="render") as stage:
        stage("load")
        scene = api.load(args.scene, variant=args.variant, **defines_of(args))
        cfg = config_of(args)
        stage("trace + shade")
        img = api.render(scene, cfg)
        stage("write")
        img.save(out)
        if args.preview:
            img.save(args.preview)
    w, h = img.resolution
    print(f"{out}: {w}x{h}, {cfg.label()}, {img.timings['total_s'] * 1e3:.1f} ms", file=sys.stderr)
    return 0


def _render_auto(args, out: Path) -> int:
    from ..outputs.exr import write_exr
    from ..outputs.png import write_png_preview
    from ..render import render
    from ..validation.planner import format_table, parse_tolerance, plan

    tol = parse_tolerance(args.tolerance)
    loaded = load(args)
    p = plan(loaded, resolution=resolution_of(args), tolerance=tol, seed=args.seed)
    if args.explain:
        print(format_table(p), file=sys.stderr)
    print(p.summary(), file=sys.stderr)
    if not p.met and not args.best_effort:
        print(
            "localillum render: no output written (use --best-effort to render the closest "
            "configuration)",
            file=sys.stderr,
        )
        return 1
    choice = p.chosen or p.closest
    result = render(loaded, choice.full_config)
    write_exr(out, result.layers, {**result.attributes, **p.attributes()})
    if args.preview:
        write_png_preview(args.preview, result.beauty)
    return 0
