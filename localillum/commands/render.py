"""``localillum render``: a scene with the local model to a layered EXR."""

from __future__ import annotations

import sys
from pathlib import Path

from ._common import (
    add_memory_arg,
    add_scene_args,
    apply_memory_arg,
    area_samples_of,
    check_output_path,
    load,
    nonneg_int,
    positive_int,
    resolution_of,
)

__all__ = ["add_parser", "run", "config_of"]


def add_parser(sub):
    from ..render import (
        CUTOUT_MODES,
        ENVIRONMENT_MODES,
        MATERIAL_MODES,
        MODELS,
        NORMALIZATIONS,
        SHADING_MODES,
        RenderConfig,
    )
    from ..shading.normals import VERTEX_NORMAL_WEIGHTS

    r = sub.add_parser("render", help="render a scene with the local model to a layered EXR")
    r.add_argument("scene", help="Mitsuba XML file or builtin:NAME")
    r.add_argument("-o", "--output", required=True, help="output .exr")
    r.add_argument(
        "--model",
        choices=MODELS + ("auto",),
        default="scene",
        help="auto: the cheapest configuration meeting --tolerance on this scene",
    )
    r.add_argument(
        "--tolerance",
        metavar="METRIC=VALUE",
        action="append",
        default=None,
        help="--model auto: an error bound every chosen configuration must meet "
        "(repeatable; the given bounds replace the default "
        "delta_e2000_mean=1.0 and delta_e2000_worst_2x2=10, a mean and a tail)",
    )
    r.add_argument("--explain", action="store_true", help="--model auto: print the candidates")
    r.add_argument(
        "--best-effort",
        action="store_true",
        help="--model auto: render the closest configuration when none meets the "
        "tolerance (exit 0)",
    )
    r.add_argument(
        "--materials",
        choices=MATERIAL_MODES,
        default="auto",
        help="standard BSDFs: mapped (hand rules), fitted (least squares to Mitsuba's "
        "bsdf.eval) or auto (per material, the smaller fit residual) [auto]",
    )
    r.add_argument("--normalization", choices=NORMALIZATIONS, default="energy")
    r.add_argument("--shading", choices=SHADING_MODES, default="phong")
    r.add_argument("--shadows", dest="shadows", action="store_true", default=True)
    r.add_argument("--no-shadows", dest="shadows", action="store_false")
    r.add_argument("--ao", type=nonneg_int("--ao"), default=0, metavar="SAMPLES")
    r.add_argument("--spp", type=positive_int("--spp"), default=1)
    r.add_argument("--seed", type=nonneg_int("--seed"), default=0)
    r.add_argument("--vertex-normals", choices=VERTEX_NORMAL_WEIGHTS, default="uniform")
    r.add_argument(
        "--environment",
        choices=ENVIRONMENT_MODES,
        default=RenderConfig.environment,
        help="how an envmap lights the scene: its mean radiance × k_a, 9 SH irradiance "
        f"coefficients (diffuse), or --env-samples shadowed directional lights "
        f"[{RenderConfig.environment}]",
    )
    r.add_argument(
        "--env-samples",
        type=positive_int("--env-samples"),
        default=RenderConfig.env_samples,
        metavar="K",
        help="directional lights drawn from an envmap (--environment directional) "
        f"[{RenderConfig.env_samples}]",
    )
    r.add_argument(
        "--cutouts",
        choices=CUTOUT_MODES,
        default="direct",
        help="at mask/null cut-outs: stop as Mitsuba's direct integrator (default) or "
        "continue once through them and blend by opacity",
    )
    r.add_argument("--preview", metavar="PNG", help="also write an sRGB PNG preview")
    add_scene_args(r)
    add_memory_arg(r)
    return r


def config_of(args):
    """The :class:`~localillum.render.RenderConfig` of the render flags."""
    from ..render import RenderConfig

    return RenderConfig(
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
        cutouts=args.cutouts,
        materials=args.materials,
        environment=args.environment,
        env_samples=args.env_samples,
    )


def run(args) -> int:
    from ..outputs.exr import write_exr
    from ..outputs.png import write_png_preview
    from ..progress import stages
    from ..render import plan_render, render
    from ..render.tiles import check_disk

    out = check_output_path(args.output)
    if args.preview:
        check_output_path(args.preview, ".png")
    max_memory = apply_memory_arg(args)
    if args.model == "auto":
        return _render_auto(args, out)
    with stages(["load", "render", "write"], desc="render") as step:
        loaded = load(args)
        cfg = config_of(args)
        # memory and disk space are checked before any kernel runs (exit 2)
        check_disk(out, plan_render(loaded, cfg, max_memory=max_memory))
        step("load")
        result = render(loaded, cfg, max_memory=max_memory)
        step("render")
        write_exr(out, result.layers, result.attributes)
        if args.preview:
            write_png_preview(args.preview, result.beauty)
        step("write")
    h, w = result.beauty.shape[:2]
    for note in loaded.notes:  # what the local model approximates in this scene
        print(f"localillum render: note: {note}", file=sys.stderr)
    print(
        f"{out}: {w}x{h}, {cfg.label()}, {result.timings['total_s'] * 1e3:.1f} ms", file=sys.stderr
    )
    return 0


def _render_auto(args, out: Path) -> int:
    from ..outputs.exr import write_exr
    from ..outputs.png import write_png_preview
    from ..render import render
    from ..validation.planner import format_table, parse_tolerances, plan

    tol = parse_tolerances(args.tolerance)
    loaded = load(args)
    p = plan(loaded, resolution=resolution_of(args), tolerances=tol, seed=args.seed)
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
    result = render(loaded, choice.config)
    write_exr(out, result.layers, {**result.attributes, **p.attributes()})
    if args.preview:
        write_png_preview(args.preview, result.beauty)
    return 0
