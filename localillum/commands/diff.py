"""``localillum diff A.exr B.exr``: image metrics of A against reference B.

Like pbrt-v4's ``imgtool diff``: prints RMSE, relMSE, SMAPE, ΔE2000 (mean,
p95) and ꟻLIP (colour layers), and the z-test pass fraction when B has a
``variance`` layer; ``-o ERR.exr`` writes the error maps; ``--tolerance``
turns it into a test. Exit status: 0 within every tolerance, 1 beyond one,
2 bad input (missing file or layer, different sizes, NaN).
"""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import BadInputError
from .arguments import check_output_path

__all__ = ["add_parser", "run", "parse_tolerances", "format_table"]


def add_parser(sub):
    d = sub.add_parser(
        "diff",
        help="compare two EXR images (metrics, error maps, tolerances)",
        description="Compare image A with reference B (B plays the reference: its exposure "
        "scales ΔE2000 and ꟻLIP, its variance layer drives the z-test). Exit 0 within "
        "every --tolerance, 1 beyond one, 2 on bad input.",
    )
    d.add_argument("a", metavar="A.exr", help="the image to test")
    d.add_argument("b", metavar="B.exr", help="the reference")
    d.add_argument(
        "-o",
        "--output",
        metavar="ERR.exr",
        default=None,
        help="write the error maps: abs_diff (|A − B| per channel), delta_e, flip and "
        "ztest_pass where computed [none]",
    )
    d.add_argument(
        "--layer",
        default="beauty",
        metavar="NAME",
        help="the layer to compare (beauty = the top-level R,G,B; diffuse, depth, …) [beauty]",
    )
    d.add_argument(
        "--tolerance",
        action="append",
        default=[],
        metavar="METRIC=VALUE",
        help="fail (exit 1) when METRIC exceeds VALUE (ztest_pass_fraction: falls below it); "
        "repeatable; metrics: rmse, relmse, smape, delta_e2000_mean, delta_e2000_p95, "
        "flip_mean, ztest_pass_fraction [none]",
    )
    return d


def parse_tolerances(items) -> dict[str, float]:
    """``["rmse=1e-3", ...]`` → ``{"rmse": 0.001}``; malformed items are bad input."""
    from ..validation.metrics import LOWER_IS_BETTER

    out: dict[str, float] = {}
    for item in items or ():
        metric, sep, text = str(item).partition("=")
        metric = metric.strip()
        if not sep:
            raise BadInputError(f"--tolerance {item!r}: expected METRIC=VALUE")
        if metric not in LOWER_IS_BETTER:
            raise BadInputError(
                f"--tolerance {item!r}: unknown metric {metric!r} "
                f"(known: {', '.join(LOWER_IS_BETTER)})"
            )
        try:
            value = float(text)
        except ValueError:
            raise BadInputError(f"--tolerance {item!r}: {text!r} is not a number") from None
        if not math.isfinite(value) or value < 0:
            raise BadInputError(f"--tolerance {item!r}: the value must be finite and >= 0")
        out[metric] = value
    return out


def format_table(result, name_a: str, name_b: str) -> str:
    """The metrics table that ``diff`` prints."""
    w, h = result.resolution
    lines = [f"{name_a} vs {name_b} (reference), layer {result.layer!r}, {w}x{h}"]
    lines.append(f"{'metric':22s} {'value':>12s} {'tolerance':>12s}  verdict")
    for metric, value in result.metrics.items():
        tol, verdict = "", ""
        if metric in result.checks:
            _, bound, ok = result.checks[metric]
            sign = ">=" if metric == "ztest_pass_fraction" else "<="
            tol, verdict = f"{sign} {bound:.4g}", ("ok" if ok else "EXCEEDED")
        lines.append(f"{metric:22s} {value:12.6g} {tol:>12s}  {verdict}".rstrip())
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from ..api import diff
    from ..outputs.exr import write_exr

    tolerances = parse_tolerances(args.tolerance)
    out = check_output_path(args.output) if args.output else None
    if out is not None:  # the error maps must never replace an image compared
        from ..outputs.safety import check_not_input

        check_not_input(out, [args.a, args.b], "error map output")
    result = diff(args.a, args.b, layer=args.layer, tolerances=tolerances)
    print(format_table(result, args.a, args.b))
    if out is not None:
        attrs: dict[str, object] = {
            "localillum.diff.a": str(args.a),
            "localillum.diff.b": str(args.b),
            "localillum.diff.layer": args.layer,
        }
        attrs.update({f"localillum.diff.{k}": float(v) for k, v in result.metrics.items()})
        write_exr(out, result.maps, attrs)
        print(f"wrote {out}: {', '.join(result.maps)}", file=sys.stderr)
    if not result.passed:
        bad = [m for m, (_, _, ok) in result.checks.items() if not ok]
        print(f"localillum diff: tolerance exceeded: {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0
