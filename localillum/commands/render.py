"""``localillum render``: a scene with the local model to a layered EXR."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import BadInputError
from .arguments import (
    add_define_arg,
    add_memory_arg,
    add_variant_arg,
    apply_memory_arg,
    check_not_inputs,
    check_output_path,
    defines_of,
    load,
)

__all__ = ["add_parser", "run", "config_of"]


def add_parser(sub):
    from ..settings import AUTO_SETTINGS, RENDER_SETTINGS, add_arguments

    r = sub.add_parser(
        "render",
        help="render a scene with the local model to a layered EXR",
        description="Render SCENE with the local model (Phong / Blinn-Phong over a G-buffer "
        "traced by Mitsuba) into a float32 layered EXR: by default beauty R,G,B and coverage A; "
        "--layers adds ambient, diffuse, specular, emission, position, normal, depth, albedo "
        "(or all).",
    )
    r.add_argument("scene", help="Mitsuba XML file or builtin:NAME (see `localillum scenes`)")
    r.add_argument("-o", "--output", required=True, metavar="OUT.exr", help="output .exr")
    # every render setting, from the one schema; --model also takes auto
    add_arguments(r, RENDER_SETTINGS, extra_choices={"model": ("auto",)})
    r.add_argument(
        "--tolerance",
        metavar="METRIC=VALUE",
        action="append",
        default=None,
        help="--model auto: an error bound the chosen configuration must meet "
        "(repeatable; given bounds replace the default pair) "
        "[delta_e2000_mean=1.0 and delta_e2000_worst_feature=10]",
    )
    add_arguments(r, AUTO_SETTINGS)
    r.add_argument(
        "--preview", metavar="PNG", help="also write an sRGB PNG preview of the beauty [none]"
    )
    add_define_arg(r)
    add_variant_arg(r)
    add_memory_arg(r)
    return r


def given_of(args) -> dict:
    """The render settings the command line gave, checked (defaults left out)."""
    from ..settings import RENDER_SETTINGS, given_settings

    return given_settings(args, RENDER_SETTINGS)


def check_modes(args) -> dict:
    """The given render settings, after refusing those that cannot apply in
    the chosen mode (``--visibility`` with Phong shading, ``--tolerance`` /
    ``--explain`` / ``--best-effort`` without ``--model auto``): exit 2."""
    from ..settings import AUTO_SETTINGS, CLI, RENDER_SETTINGS, check_applicable, given_settings

    given = given_of(args)
    auto = given_settings(args, AUTO_SETTINGS)
    values = {name: s.default for name, s in RENDER_SETTINGS.items()} | given
    if args.tolerance is not None and values["model"] != "auto":
        raise BadInputError(
            f"--tolerance {args.tolerance[0]} applies only with --model auto "
            "(it would be ignored here)"
        )
    check_applicable([*given, *auto], values | auto, CLI)
    return given


def config_of(args):
    """The :class:`~localillum.renderer.RenderConfig` of the render flags."""
    from ..renderer import RenderConfig

    return RenderConfig(**given_of(args))


def run(args) -> int:
    from .. import api
    from ..outputs.files import check_disk
    from ..progress import stages
    from ..renderer import render

    given = check_modes(args)
    out = check_output_path(args.output)
    if args.preview:
        check_output_path(args.preview, ".png")
    max_memory = apply_memory_arg(args)
    if given.get("model") == "auto":
        return _render_auto(args, out, given)
    cfg = config_of(args)
    with stages(["load", "trace + shade", "write"], desc="render") as stage:
        stage("load")
        scene = api.load(args.scene, variant=args.variant, **defines_of(args))
        check_not_inputs(scene.loaded, out, args.preview)
        _warn_scene(scene.loaded, given, cfg)
        stage("trace + shade")
        # memory and disk space are checked on the render's own plan, before
        # any kernel runs (exit 2 / the ENOSPC line)
        result = render(
            scene.loaded, cfg, max_memory=max_memory, on_plan=lambda plan: check_disk(out, plan)
        )
        img = api.Image.of(result)
        stage("write")
        img.save(out)
        if args.preview:
            img.save(args.preview)
    from ..progress import verbosity

    for note in scene.loaded.notes if verbosity() >= 0 else ():  # what is approximated here
        print(f"localillum render: note: {note}", file=sys.stderr)
    w, h = img.resolution
    print(f"{out}: {w}x{h}, {cfg.label()}, {img.timings['total_s'] * 1e3:.1f} ms", file=sys.stderr)
    return 0


def _warn_scene(loaded, given: dict, cfg) -> None:
    """One warning line per given setting that does nothing on this scene."""
    from dataclasses import asdict

    from ..settings import scene_warnings

    for line in scene_warnings(loaded, given, asdict(cfg)):
        print(f"localillum render: warning: {line}", file=sys.stderr)


#: what ``--model auto`` takes besides its own options: the camera (the
#: planner chooses every other setting)
_AUTO_TAKES = ("model", "resolution", "seed")


def _render_auto(args, out: Path, given: dict) -> int:
    from ..outputs.exr import write_exr
    from ..outputs.png import write_png_preview
    from ..renderer import render
    from ..settings import RENDER_SETTINGS
    from ..validation.planner import format_table, parse_tolerances, plan

    chosen_by_auto = [k for k in given if k not in _AUTO_TAKES]
    if chosen_by_auto:
        flags = ", ".join(f"--{RENDER_SETTINGS[k].flag}" for k in chosen_by_auto)
        raise BadInputError(
            f"{flags}: --model auto chooses this itself (give --model scene, phong or "
            "blinn-phong to set it)"
        )
    tol = parse_tolerances(args.tolerance)
    loaded = load(args)
    check_not_inputs(loaded, out, args.preview)
    p = plan(
        loaded,
        resolution=given.get("resolution"),
        tolerances=tol,
        seed=given.get("seed", RENDER_SETTINGS["seed"].default),
    )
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
