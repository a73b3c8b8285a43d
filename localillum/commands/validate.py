"""``localillum validate``: local configurations against Mitsuba; reports."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import BadInputError
from ._common import (
    ExclusiveBooleanAction,
    add_define_arg,
    add_memory_arg,
    add_variant_arg,
    apply_memory_arg,
    check_output_path,
    command_line,
    defines_of,
    nonneg_int,
    positive_int,
)

__all__ = ["add_parser", "run"]


def add_parser(sub):
    v = sub.add_parser(
        "validate",
        help="compare local configurations with Mitsuba; write reports",
        description="Render every local configuration of a pruned grid, Mitsuba's reference "
        "(direct, one emitter at a time) and its spp ladder; write DIR/report.{html,md,json} "
        "and the EXRs compared. Exit 1 when an implementation check or a baseline fails.",
    )
    v.add_argument(
        "scenes", nargs="*", metavar="SCENE", help="Mitsuba XML files or builtin:NAME scenes"
    )
    v.add_argument(
        "--suite",
        metavar="TOML",
        help="also run the scenes of a validation suite (validation/suite.toml) and check "
        "its expectations [none]",
    )
    v.add_argument(
        "--max-side",
        type=positive_int("--max-side"),
        default=None,
        metavar="PIXELS",
        help="render at most this many pixels on the long side [the film's size; 160 with --quick]",
    )
    v.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created)")
    v.add_argument(
        "--reference-spp",
        type=positive_int("--reference-spp"),
        default=None,
        metavar="N",
        help="samples per pixel of the Mitsuba reference [1 for delta lights only, else 1024; "
        "128 with --quick]",
    )
    v.add_argument("--quick", action="store_true", help="small resolution and grid (< 1 min) [off]")
    v.add_argument(
        "--runs",
        type=positive_int("--runs"),
        default=None,
        metavar="N",
        help="warm timing runs per configuration [3 with --quick, else 5]",
    )
    v.add_argument(
        "--seed", type=nonneg_int("--seed"), default=0, metavar="S", help="random seed [0]"
    )
    v.add_argument(
        "--baselines", metavar="FILE", help="fail (exit 1) on a metric regression [none]"
    )
    v.add_argument(
        "--write-baselines", metavar="FILE", help="record this run as baselines (.json) [none]"
    )
    v.add_argument(
        "--no-cache", action="store_true", help="re-render references (ignore the cache) [off]"
    )
    v.add_argument(
        "--per-light",
        action=ExclusiveBooleanAction,
        default=True,
        help="add each light's share of the error of the most accurate configuration [on]",
    )
    add_define_arg(v)
    add_variant_arg(v)
    add_memory_arg(v)
    return v


def run(args) -> int:
    from ..progress import write
    from ..validation.baselines import (
        check_baselines,
        load_baselines,
        make_baselines,
        write_baselines,
    )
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
    baselines = load_baselines(args.baselines) if args.baselines else None
    if args.write_baselines:
        check_output_path(args.write_baselines, ".json")
    from ..api import validate

    rep = validate(
        specs,
        out=out,
        defines=defines_of(args),
        variant=variant,
        command=command_line(args),
        breakdown=args.per_light,
        quick=args.quick,
        reference_spp=ref_spp,
        runs=runs,
        seed=args.seed,
        use_cache=not args.no_cache,
        max_side=max_side,
        log=write,
    )
    report = rep.to_dict()
    paths = rep.save(out)
    print(f"wrote {paths['json']}, {paths['md']}, {paths['html']}", file=sys.stderr)
    status = 0
    for scene, label in rep.failed_checks():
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
