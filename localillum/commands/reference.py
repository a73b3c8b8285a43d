"""``localillum reference``: Mitsuba's ``direct`` integrator, one emitter at a time."""

from __future__ import annotations

import sys

from ..settings import RENDER_SETTINGS, cli_type
from .arguments import add_scene_args, check_not_inputs, check_output_path, load

__all__ = ["add_parser", "run"]


def add_parser(sub):
    f = sub.add_parser(
        "reference",
        help="render Mitsuba's direct integrator, one emitter at a time",
        description="Mitsuba's direct integrator (emitter_samples=1, bsdf_samples=1, "
        "hide_emitters) rendered with each emitter alone and summed, with the per-pixel "
        "variance of the mean as a `variance` layer; cached in $LOCALILLUM_CACHE.",
    )
    f.add_argument("scene", help="Mitsuba XML file or builtin:NAME")
    f.add_argument("-o", "--output", required=True, metavar="OUT.exr", help="output .exr")
    f.add_argument(
        "--spp",
        type=cli_type(RENDER_SETTINGS["spp"]),
        default=1,
        metavar="N",
        help="samples per pixel [1]",
    )
    f.add_argument(
        "--seed",
        type=cli_type(RENDER_SETTINGS["seed"]),
        default=0,
        metavar="S",
        help="random seed [0]",
    )
    f.add_argument(
        "--pixel-centres",
        action="store_true",
        help="every sample through the pixel centre (what validate compares with) "
        "[off: box filter over the pixel]",
    )
    f.add_argument(
        "--no-cache", action="store_true", help="re-render even if cached [off: use the cache]"
    )
    add_scene_args(f)
    return f


def run(args) -> int:
    from ..outputs.exr import write_exr
    from ..progress import progress
    from ..validation.references import get_reference, reference_attributes

    out = check_output_path(args.output)
    loaded = load(args)
    check_not_inputs(loaded, out)
    keys = loaded.emitter_keys
    bar = progress(total=len(keys), desc="reference", unit="light")
    done = []

    def advance(key):
        done.append(key)
        bar.update(1)
        if len(done) < len(keys):  # name the emitter being rendered next
            bar.set_description_str(f"reference: emitter {keys[len(done)]!r}")

    if keys:
        bar.set_description_str(f"reference: emitter {keys[0]!r}")
    try:
        res = args.resolution  # parsed by the option (None: the film)
        ref = get_reference(
            loaded,
            args.spp,
            args.seed,
            resolution=res,
            use_cache=not args.no_cache,
            progress=advance,
            pixel_centres=args.pixel_centres,
        )
    finally:
        bar.close()
    attrs = reference_attributes(
        loaded, args.spp, args.seed, res, args.pixel_centres, render_time_s=ref.render_time_s
    )
    attrs["localillum.cached"] = "true" if ref.cached else "false"
    write_exr(out, {"beauty": ref.image, "variance": ref.variance}, attrs)
    print(
        f"{out}: Mitsuba direct, one emitter at a time, {args.spp} spp"
        f"{' (cached)' if ref.cached else f', {ref.time_s:.2f} s'}",
        file=sys.stderr,
    )
    return 0
