"""``localillum reference``: Mitsuba's ``direct`` integrator, one emitter at a time."""

from __future__ import annotations

import sys

from ._common import add_scene_args, check_output_path, load, nonneg_int, positive_int

__all__ = ["add_parser", "run"]


def add_parser(sub):
    f = sub.add_parser(
        "reference", help="render Mitsuba's direct integrator, one emitter at a time"
    )
    f.add_argument("scene")
    f.add_argument("-o", "--output", required=True, help="output .exr")
    f.add_argument("--spp", type=positive_int("--spp"), default=1)
    f.add_argument("--seed", type=nonneg_int("--seed"), default=0)
    f.add_argument(
        "--pixel-centres",
        action="store_true",
        help="every sample through the pixel centre (what validate compares with); "
        "default: box filter over the pixel",
    )
    f.add_argument("--no-cache", action="store_true", help="re-render even if cached")
    add_scene_args(f, area_samples=False)
    return f


def run(args) -> int:
    import mitsuba as mi

    from .. import __version__
    from ..outputs.exr import write_exr
    from ..progress import progress
    from ..validation.references import get_reference
    from ._common import resolution_of

    out = check_output_path(args.output)
    loaded = load(args)
    bar = progress(total=len(loaded.emitter_keys), desc="reference")
    try:
        ref = get_reference(
            loaded,
            args.spp,
            args.seed,
            resolution=resolution_of(args),
            use_cache=not args.no_cache,
            progress=lambda key: bar.update(1),
            pixel_centres=args.pixel_centres,
        )
    finally:
        bar.close()
    attrs = {
        "localillum.version": __version__,
        "localillum.model": "mitsuba-direct",
        "localillum.scene": loaded.label,
        "localillum.spp": str(args.spp),
        "localillum.seed": str(args.seed),
        "mitsuba.version": mi.__version__,
        "localillum.reference": "pixel-centres" if args.pixel_centres else "box-filter",
        "localillum.cached": "true" if ref.cached else "false",
    }
    write_exr(out, {"beauty": ref.image, "variance": ref.variance}, attrs)
    print(
        f"{out}: Mitsuba direct, one emitter at a time, {args.spp} spp"
        f"{' (cached)' if ref.cached else f', {ref.time_s:.2f} s'}",
        file=sys.stderr,
    )
    return 0
