"""``localillum render``: a scene with the local model to a layered EXR."""

from __future__ import annotations

import sys
from pathlib import Path

from ._common import (
    ExclusiveBooleanAction,
    add_memory_arg,
    add_scene_args,
    apply_memory_arg,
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
    from ..render import FIELD_CHOICES, RenderConfig

    d = RenderConfig()
    choices = FIELD_CHOICES
    r = sub.add_parser(
        "render",
        help="render a scene with the local model to a layered EXR",
        description="Render SCENE with the local model (Phong / Blinn-Phong over a G-buffer "
        "traced by Mitsuba) into a float32 layered EXR: beauty R,G,B, coverage A, ambient, "
        "diffuse, specular, emission, position, normal, depth, albedo.",
    )
    r.add_argument("scene", help="Mitsuba XML file or builtin:NAME (see `localillum scenes`)")
    r.add_argument("-o", "--output", required=True, metavar="OUT.exr", help="output .exr")
    r.add_argument(
        "--model",
        choices=choices["model"] + ("auto",),
        default=d.model,
        help="scene: each material's own lobe; phong / blinn-phong: one lobe everywhere; "
        f"auto: the cheapest configuration meeting --tolerance on this scene [{d.model}]",
    )
    r.add_argument(
        "--tolerance",
        metavar="METRIC=VALUE",
        action="append",
        default=None,
        help="--model auto: an error bound the chosen configuration must meet "
        "(repeatable; given bounds replace the default pair) "
        "[delta_e2000_mean=1.0 and delta_e2000_worst_2x2=10]",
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
        choices=choices["normalization"],
        default=d.normalization,
        help="energy: normalized BRDF × cosine (physical); classic: the lecture's formula "
        f"[{d.normalization}]",
    )
    r.add_argument(
        "--shading",
        choices=choices["shading"],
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
        "--visibility",
        choices=choices["visibility"],
        default=d.visibility,
        help="gouraud/flat: shadow and AO rays per pixel (fragment, as multipass shadow "
        f"mapping) or per vertex/face (vertex) [{d.visibility}]",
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
        help=f"random seed (samples, area-light points, AO, envmap lights) [{d.seed}]",
    )
    r.add_argument(
        "--vertex-normals",
        choices=choices["vertex_normals"],
        default=d.vertex_normals,
        help="weights of face normals averaged into vertex normals (meshes without "
        f"normals) [{d.vertex_normals}]",
    )
    r.add_argument(
        "--materials",
        choices=choices["materials"],
        default=d.materials,
        help="standard BSDFs: mapped (hand rules), fitted (least squares to Mitsuba's "
        f"bsdf.eval) or auto (per material, the smaller fit residual) [{d.materials}]",
    )
    r.add_argument(
        "--environment",
        choices=choices["environment"],
        default=d.environment,
        help="how an envmap lights the scene: its mean radiance × k_a, 9 SH irradiance "
        "coefficients (diffuse), or --env-samples shadowed directional lights "
        f"[{d.environment}]",
    )
    r.add_argument(
        "--env-samples",
        type=positive_int("--env-samples"),
        default=d.env_samples,
        metavar="K",
        help="directional lights drawn from an envmap (--environment directional) "
        f"[{d.env_samples}]",
    )
    r.add_argument(
        "--cutouts",
        choices=choices["cutouts"],
        default=d.cutouts,
        help="at mask/null cut-outs: stop as Mitsuba's direct integrator, or continue "
        f"once through them and blend by opacity [{d.cutouts}]",
    )
    r.add_argument(
        "--preview", metavar="PNG", help="also write an sRGB PNG preview of the beauty [none]"
    )
    add_scene_args(r)
    add_memory_arg(r)
    return r


def config_of(args):
    """The :class:`~localillum.render.RenderConfig` of the render flags."""
    from ..api import make_config

    return make_config(
        model=args.model,
        normalization=args.normalization,
        shading=args.shading,
        shadows=args.shadows,
        visibility=args.visibility,
        ao_samples=args.ao,
        spp=args.spp,
        seed=args.seed,
        vertex_normals=args.vertex_normals,
        resolution=resolution_of(args),
        area_samples=area_samples_of(args),
        materials=args.materials,
        environment=args.environment,
        env_samples=args.env_samples,
        cutouts=args.cutouts,
    )


def run(args) -> int:
    from .. import api
    from ..progress import stages
    from ..render import plan_render
    from ..render.tiles import check_disk

    out = check_output_path(args.output)
    if args.preview:
        check_output_path(args.preview, ".png")
    max_memory = apply_memory_arg(args)
    if args.model == "auto":
        return _render_auto(args, out)
    with stages(["load", "trace + shade", "write"], desc="render") as stage:
        stage("load")
        scene = api.load(args.scene, variant=args.variant, **defines_of(args))
        cfg = config_of(args)
        # memory and disk space are checked before any kernel runs (exit 2)
        check_disk(out, plan_render(scene.loaded, cfg, max_memory=max_memory))
        stage("trace + shade")
        img = api.render(scene, cfg, max_memory=max_memory)
        stage("write")
        img.save(out)
        if args.preview:
            img.save(args.preview)
    for note in scene.loaded.notes:  # what the local model approximates in this scene
        print(f"localillum render: note: {note}", file=sys.stderr)
    w, h = img.resolution
    print(f"{out}: {w}x{h}, {cfg.label()}, {img.timings['total_s'] * 1e3:.1f} ms", file=sys.stderr)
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
