"""The ``localillum`` command line (design.md §7).

Exit status: 0 success, 2 bad input (one line on stderr naming the file,
object and value; no traceback), 1 internal error.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from .errors import BadInputError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors are bad input: exit 2, one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def _int_at_least(name: str, minimum: int):
    """argparse type: an integer >= ``minimum`` (bad input names the flag)."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not an integer") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} {v} must be >= {minimum}")
        return v

    return parse


def _positive_int(name):
    return _int_at_least(name, 1)


def _nonneg_int(name):
    return _int_at_least(name, 0)


def _add_scene_args(p, *, resolution=True):
    if resolution:
        p.add_argument("--resolution", metavar="WxH", help="override the film size")
    p.add_argument(
        "--variant", default=None, help="Mitsuba variant [llvm_ad_rgb]; cuda_ad_rgb on a GPU"
    )
    p.add_argument(
        "--area-samples",
        type=_positive_int("--area-samples"),
        default=None,
        metavar="K",
        help="point lights per area emitter [16]",
    )


def build_parser() -> argparse.ArgumentParser:
    from . import __version__
    from .render import MODELS, NORMALIZATIONS, SHADING_MODES
    from .shading.normals import VERTEX_NORMAL_WEIGHTS

    p = _Parser(
        prog="localillum", description="Classic local illumination validated against Mitsuba 3."
    )
    p.add_argument("--version", action="version", version=f"localillum {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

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
        default=None,
        help="for --model auto: delta_e2000_mean=1.0 (default) or flip_mean=VALUE",
    )
    r.add_argument("--explain", action="store_true", help="--model auto: print the candidates")
    r.add_argument(
        "--best-effort",
        action="store_true",
        help="--model auto: render the closest configuration when none meets the "
        "tolerance (exit 0)",
    )
    r.add_argument("--normalization", choices=NORMALIZATIONS, default="energy")
    r.add_argument("--shading", choices=SHADING_MODES, default="phong")
    r.add_argument("--shadows", dest="shadows", action="store_true", default=True)
    r.add_argument("--no-shadows", dest="shadows", action="store_false")
    r.add_argument("--ao", type=_nonneg_int("--ao"), default=0, metavar="SAMPLES")
    r.add_argument("--spp", type=_positive_int("--spp"), default=1)
    r.add_argument("--seed", type=_nonneg_int("--seed"), default=0)
    r.add_argument("--vertex-normals", choices=VERTEX_NORMAL_WEIGHTS, default="uniform")
    r.add_argument("--preview", metavar="PNG", help="also write an sRGB PNG preview")
    _add_scene_args(r)

    f = sub.add_parser(
        "reference", help="render Mitsuba's direct integrator, one emitter at a time"
    )
    f.add_argument("scene")
    f.add_argument("-o", "--output", required=True, help="output .exr")
    f.add_argument("--spp", type=_positive_int("--spp"), default=1)
    f.add_argument("--seed", type=_nonneg_int("--seed"), default=0)
    f.add_argument(
        "--pixel-centres",
        action="store_true",
        help="every sample through the pixel centre (what validate compares with); "
        "default: box filter over the pixel",
    )
    f.add_argument("--no-cache", action="store_true", help="re-render even if cached")
    _add_scene_args(f)

    v = sub.add_parser("validate", help="compare local configurations with Mitsuba; write reports")
    v.add_argument("scenes", nargs="*", metavar="SCENE")
    v.add_argument("--suite", metavar="TOML", help="run a validation suite (validation/suite.toml)")
    v.add_argument(
        "--max-side",
        type=_positive_int("--max-side"),
        default=None,
        help="render at most this many pixels on the long side",
    )
    v.add_argument("-o", "--output", required=True, help="output folder")
    v.add_argument("--reference-spp", type=_positive_int("--reference-spp"), default=None)
    v.add_argument("--quick", action="store_true", help="small resolution and grid (< 1 min)")
    v.add_argument(
        "--runs",
        type=_positive_int("--runs"),
        default=None,
        help="warm timing runs per configuration [3 quick, 5 full]",
    )
    v.add_argument("--seed", type=_nonneg_int("--seed"), default=0)
    v.add_argument("--baselines", metavar="FILE", help="fail (exit 1) on a metric regression")
    v.add_argument("--write-baselines", metavar="FILE", help="record this run as baselines")
    v.add_argument("--no-cache", action="store_true", help="re-render references")
    v.add_argument("--variant", default=None)

    sub.add_parser("scenes", help="list the builtin scenes")

    from . import batch, bench

    batch.add_parser(sub)  # their parsers live beside their implementations
    bench.add_parser(sub)

    d = sub.add_parser("demo", help="the embedded default job (make demo)")
    d.add_argument("-o", "--output", default="out", help="output folder [out]")
    d.add_argument("--scene", default="builtin:spheres")
    d.add_argument("--variant", default=None)
    return p


def _cmd_batch(args) -> int:
    from . import batch

    return batch.run(args)


def _cmd_bench(args) -> int:
    from . import bench

    return bench.run(args)


def check_output_path(path: str, suffix: str = ".exr") -> Path:
    """Reject an output path before any work is done (bad input, exit 2)."""
    from .errors import BadInputError

    out = Path(path)
    if out.suffix.lower() != suffix:
        raise BadInputError(f"{path}: output must end in {suffix}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise BadInputError(f"{path}: output folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise BadInputError(f"{path}: output folder {str(parent)!r} is not writable")
    if out.is_dir():
        raise BadInputError(f"{path}: is a directory")
    return out


def _load(args):
    from .scene.loader import DEFAULT_AREA_SAMPLES, load_scene, parse_resolution
    from .variant import set_variant

    set_variant(args.variant)
    res = parse_resolution(getattr(args, "resolution", None))
    k = args.area_samples or DEFAULT_AREA_SAMPLES
    return load_scene(args.scene, resolution=res, area_samples=k, seed=getattr(args, "seed", 0))


def _cmd_render(args) -> int:
    from .outputs.exr import write_exr
    from .outputs.png import write_png_preview
    from .progress import stages
    from .render import RenderConfig, render

    out = check_output_path(args.output)
    if args.preview:
        check_output_path(args.preview, ".png")
    if args.model == "auto":
        return _render_auto(args, out)
    cfg = RenderConfig(
        model=args.model,
        normalization=args.normalization,
        shading=args.shading,
        shadows=args.shadows,
        ao_samples=args.ao,
        spp=args.spp,
        seed=args.seed,
        vertex_normals=args.vertex_normals,
    )
    with stages(["load", "render", "write"], desc="render") as step:
        loaded = _load(args)
        step("load")
        result = render(loaded, cfg)
        step("render")
        write_exr(out, result.layers, result.attributes)
        if args.preview:
            write_png_preview(args.preview, result.beauty)
        step("write")
    w, h = loaded.resolution
    print(
        f"{out}: {w}x{h}, {cfg.label()}, {result.timings['total_s'] * 1e3:.1f} ms", file=sys.stderr
    )
    return 0


def _render_auto(args, out: Path) -> int:
    from .outputs.exr import write_exr
    from .outputs.png import write_png_preview
    from .planner import format_table, loaded_for, parse_tolerance, plan
    from .render import render
    from .scene.loader import parse_resolution
    from .variant import set_variant

    tol = parse_tolerance(args.tolerance)
    set_variant(args.variant)
    res = parse_resolution(args.resolution)
    p = plan(args.scene, resolution=res, tolerance=tol, seed=args.seed)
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
    loaded = loaded_for(p, args.scene, res, args.seed)
    result = render(loaded, choice.config)
    write_exr(out, result.layers, {**result.attributes, **p.attributes()})
    if args.preview:
        write_png_preview(args.preview, result.beauty)
    return 0


def _cmd_reference(args) -> int:
    import mitsuba as mi

    from . import __version__
    from .outputs.exr import write_exr
    from .progress import progress
    from .validation.references import get_reference

    out = check_output_path(args.output)
    loaded = _load(args)
    bar = progress(total=len(loaded.emitter_keys), desc="reference")
    try:
        ref = get_reference(
            loaded,
            args.spp,
            args.seed,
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


def _cmd_validate(args) -> int:
    import json

    import mitsuba as mi

    from . import __version__
    from .progress import progress
    from .validation.baselines import check_baselines, load_baselines, make_baselines
    from .validation.report import write_reports
    from .validation.runner import validate_scene
    from .validation.suite import check_expectations, load_suite
    from .variant import set_variant

    suite = load_suite(args.suite) if args.suite else None
    specs = list(args.scenes) + ([s.name for s in suite.scenes] if suite else [])
    if not specs:
        raise BadInputError("validate: name at least one SCENE or a --suite file")
    max_side = args.max_side or (suite.max_side if suite else None)
    runs = args.runs or (suite.runs if suite else None)
    ref_spp = args.reference_spp or (suite.reference_spp if suite else None)
    variant = set_variant(args.variant)
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise BadInputError(f"{args.output}: exists and is not a folder")
    baselines = load_baselines(args.baselines) if args.baselines else None
    if args.write_baselines:
        check_output_path(args.write_baselines, ".json")
    from .scene.loader import load_scene

    for spec in specs:  # bad scenes are reported before anything is written
        load_scene(spec)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BadInputError(f"{args.output}: cannot create output folder ({e.strerror})") from None
    scenes = []
    bar = progress(specs, desc="validate")
    for spec in bar:
        scenes.append(
            validate_scene(
                spec,
                out,
                quick=args.quick,
                reference_spp=ref_spp,
                runs=runs,
                seed=args.seed,
                use_cache=not args.no_cache,
                max_side=max_side,
                log=lambda m: print(m, file=sys.stderr),
            )
        )
    report = {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "variant": variant,
        "quick": bool(args.quick),
        "scenes": scenes,
    }
    paths = write_reports(report, out)
    print(f"wrote {paths['json']}, {paths['md']}, {paths['html']}", file=sys.stderr)
    status = 0
    bad = [
        (s["scene"], r["label"])
        for s in scenes
        for r in s["results"]
        if r.get("kind") == "implementation" and not r.get("passed")
    ]
    for scene, label in bad:
        print(f"implementation check FAILED: {scene} {label}", file=sys.stderr)
        status = 1
    if suite is not None:
        for f in check_expectations(report, suite):
            print(f"expectation broken: {f}", file=sys.stderr)
            status = 1
    if args.write_baselines:
        Path(args.write_baselines).write_text(json.dumps(make_baselines(report), indent=1))
        print(f"recorded baselines in {args.write_baselines}", file=sys.stderr)
    if baselines is not None:
        failures, checked = check_baselines(report, baselines)
        for f in failures:
            print(f"regression: {f}", file=sys.stderr)
        print(f"baselines: {checked} metrics checked, {len(failures)} regressions", file=sys.stderr)
        if failures:
            status = 1
    return status


def _cmd_scenes(args) -> int:
    from .scene.builtin import BUILTIN_SCENES

    width = max(len(n) for n in BUILTIN_SCENES) + len("builtin:")
    for name, s in BUILTIN_SCENES.items():
        print(f"{'builtin:' + name:{width}s}  {s.description}")
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_demo
    from .variant import set_variant

    set_variant(args.variant)
    return run_demo(args.output, scene=args.scene)


COMMANDS = {
    "render": _cmd_render,
    "reference": _cmd_reference,
    "validate": _cmd_validate,
    "scenes": _cmd_scenes,
    "demo": _cmd_demo,
    "batch": _cmd_batch,
    "bench": _cmd_bench,
}


def main(argv: Sequence[str] | None = None) -> int:
    from .errors import BadInputError, LLVMNotFoundError

    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (BadInputError, LLVMNotFoundError) as e:
        msg = " ".join(str(e).split())
        print(f"localillum {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("localillum: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # internal error: one line, the traceback on request
        if os.environ.get("LOCALILLUM_DEBUG"):
            traceback.print_exc()
        print(
            f"localillum {args.command}: internal error: {type(e).__name__}: "
            f"{' '.join(str(e).split())[:500]} (set LOCALILLUM_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
