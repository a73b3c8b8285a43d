"""``localillum validate``: local configurations against Mitsuba; reports."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import BadInputError
from ._common import (
    add_define_arg,
    add_memory_arg,
    add_variant_arg,
    apply_memory_arg,
    check_output_path,
    defines_of,
    nonneg_int,
    positive_int,
)

__all__ = ["add_parser", "run"]


def add_parser(sub):
    v = sub.add_parser("validate", help="compare local configurations with Mitsuba; write reports")
    v.add_argument("scenes", nargs="*", metavar="SCENE")
    v.add_argument("--suite", metavar="TOML", help="run a validation suite (validation/suite.toml)")
    v.add_argument(
        "--max-side",
        type=positive_int("--max-side"),
        default=None,
        help="render at most this many pixels on the long side",
    )
    v.add_argument("-o", "--output", required=True, help="output folder")
    v.add_argument("--reference-spp", type=positive_int("--reference-spp"), default=None)
    v.add_argument("--quick", action="store_true", help="small resolution and grid (< 1 min)")
    v.add_argument(
        "--runs",
        type=positive_int("--runs"),
        default=None,
        help="warm timing runs per configuration [3 quick, 5 full]",
    )
    v.add_argument("--seed", type=nonneg_int("--seed"), default=0)
    v.add_argument("--baselines", metavar="FILE", help="fail (exit 1) on a metric regression")
    v.add_argument("--write-baselines", metavar="FILE", help="record this run as baselines")
    v.add_argument("--no-cache", action="store_true", help="re-render references")
    add_define_arg(v)
    add_variant_arg(v)
    add_memory_arg(v)
    return v


def run(args) -> int:
    import mitsuba as mi

    from .. import __version__
    from ..validation.baselines import (
        check_baselines,
        load_baselines,
        make_baselines,
        write_baselines,
    )
    from ..validation.report import write_reports
    from ..validation.runner import validate_scene
    from ..validation.suite import check_expectations, load_suite
    from ..variant import set_variant

    apply_memory_arg(args)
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
    from ..scene.loader import load_scene

    defines = defines_of(args)
    # every scene is loaded once, up front: bad scenes fail before anything is written
    loaded = {spec: load_scene(spec, defines if _is_xml(spec) else None) for spec in specs}
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise BadInputError(f"{args.output}: cannot create output folder ({e.strerror})") from None
    scenes = []
    for i, spec in enumerate(specs):
        _log(f"[{i + 1}/{len(specs)}] {spec}")
        scenes.append(
            validate_scene(
                loaded[spec],
                out,
                quick=args.quick,
                reference_spp=ref_spp,
                runs=runs,
                seed=args.seed,
                use_cache=not args.no_cache,
                max_side=max_side,
                log=_log,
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
        write_baselines(args.write_baselines, make_baselines(report))
        print(f"recorded baselines in {args.write_baselines}", file=sys.stderr)
    if baselines is not None:
        failures, checked = check_baselines(report, baselines)
        for f in failures:
            print(f"baseline check FAILED: {f}", file=sys.stderr)
        print(
            f"baselines: {checked} metrics checked, {len(failures)} failures ({args.baselines})",
            file=sys.stderr,
        )
        if failures:
            status = 1
    return status


def _log(message: str) -> None:
    """One line on stderr that does not break a progress bar on a terminal."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


def _is_xml(spec: str) -> bool:
    return not str(spec).startswith("builtin:")
