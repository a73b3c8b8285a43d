"""``localillum validate``: local configurations against Mitsuba; reports."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from ..errors import BadInputError
from .arguments import (
    add_define_arg,
    add_memory_arg,
    add_variant_arg,
    apply_memory_arg,
    check_output_path,
    command_line,
    defines_of,
)

__all__ = ["add_parser", "run"]


def add_parser(sub):
    from ..settings import VALIDATE_SETTINGS, add_arguments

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
    v.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created)")
    # every validate setting, from the one schema
    add_arguments(v, VALIDATE_SETTINGS)
    v.add_argument(
        "--recommend",
        action="append",
        default=None,
        metavar="METRIC=VALUE[,METRIC=VALUE]",
        help="recommend the cheapest configuration within this tolerance (all bounds hold); "
        "repeatable [delta_e2000_mean=1, =2 and =5]",
    )
    v.add_argument(
        "--baselines", metavar="FILE", help="fail (exit 1) on a metric regression [none]"
    )
    v.add_argument(
        "--write-baselines", metavar="FILE", help="record this run as baselines (.json) [none]"
    )
    add_define_arg(v)
    add_variant_arg(v)
    add_memory_arg(v)
    return v


def run(args) -> int:
    from ..progress import write
    from ..settings import VALIDATE_SETTINGS, given_settings
    from ..validation.baselines import (
        check_baselines,
        load_baselines,
        make_baselines,
        write_baselines,
    )
    from ..validation.suite import check_expectations, load_suite
    from ..variant import set_variant

    apply_memory_arg(args)
    given = given_settings(args, VALIDATE_SETTINGS)
    suite = load_suite(args.suite) if args.suite else None
    specs = list(args.scenes) + ([s.name for s in suite.scenes] if suite else [])
    if not specs:
        raise BadInputError("validate: name at least one SCENE or a --suite file")
    if suite is not None:  # the suite's [settings] fill what the command line left out
        for name in ("max_side", "runs", "reference_spp"):
            if name not in given and getattr(suite, name, None) is not None:
                given[name] = getattr(suite, name)
    from ..validation.report.recommend import parse_recommend

    recommend = parse_recommend(args.recommend)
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
        log=write,
        recommend=recommend,
        **given,
    )
    report = rep.to_dict()
    paths = rep.save(out)
    from ..validation.report.terminal import scene_summary

    width = shutil.get_terminal_size((100, 24)).columns
    for entry in report["scenes"]:
        print("\n".join(scene_summary(entry, width)) + "\n")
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
