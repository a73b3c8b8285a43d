"""``localillum diff A B``: image metrics of A against reference B.

Like pbrt-v4's ``imgtool diff`` and NVIDIA's ꟻLIP tool: reads OpenEXR, PNG
(sRGB decoded to linear), Radiance HDR and PFM; prints the mean of A and B
and the bias (mean A / mean B), RMSE, relMSE, SMAPE, ΔE2000 (mean, p95, p99,
worst 2×2) and ꟻLIP (mean, weighted median and quartiles, as the ꟻLIP tool)
for colour layers, and the z-test pass fraction when B has a ``variance``
layer. ``--crop`` compares a rectangle, ``--exposure`` moves ΔE2000's
white, ``--json`` writes every number (ꟻLIP histogram included),
``--error-png`` a false-colour map with its colour bar, ``-o ERR.exr`` the
error maps (the chosen one in the top-level R, G, B that viewers open);
``--tolerance`` turns it into a test. Exit status: 0 within every
tolerance, 1 beyond one, 2 bad input (missing file or layer, different
sizes, NaN).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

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
    d.add_argument("a", metavar="A", help="the image to test (.exr, .png, .hdr, .pfm)")
    d.add_argument("b", metavar="B", help="the reference (.exr, .png, .hdr, .pfm)")
    d.add_argument(
        "-o",
        "--output",
        metavar="ERR.exr",
        default=None,
        help="write the error maps: abs_diff (|A − B| per channel), delta_e, flip and "
        "ztest_pass where computed, the --error-map one also as the top-level R,G,B [none]",
    )
    d.add_argument(
        "--error-map",
        choices=("flip", "delta_e", "abs_diff"),
        default=None,
        help="the map of -o's top-level R,G,B and of --error-png [flip; abs_diff for "
        "non-colour layers]",
    )
    d.add_argument(
        "--error-png",
        metavar="ERR.png",
        default=None,
        help="write the --error-map as a false-colour PNG with its colour bar [none]",
    )
    d.add_argument(
        "--json",
        nargs="?",
        const="-",
        default=None,
        metavar="FILE",
        help="write every number as JSON to FILE, or to stdout (instead of the table) when "
        "FILE is omitted or - [none]",
    )
    d.add_argument(
        "--crop",
        metavar="X,Y,W,H",
        default=None,
        help="compare only this rectangle [pixels, row 0 at the top] [the whole image]",
    )
    d.add_argument(
        "--exposure",
        type=float,
        default=0.0,
        metavar="STOPS",
        help="view the pair 2^STOPS brighter for ΔE2000 (its white is B's p99 luminance / "
        "2^STOPS) and --error-png's scale; ꟻLIP (HDR) and pixel metrics do not change [0]",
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
        f"repeatable; metrics: {', '.join(_metric_names())} [none]",
    )
    return d


def _metric_names() -> tuple[str, ...]:
    from ..validation.metrics import ALL_METRICS

    return ALL_METRICS


def parse_crop(text: str | None) -> tuple[int, int, int, int] | None:
    """``"10,20,64,32"`` → (10, 20, 64, 32); malformed text is bad input."""
    if text is None:
        return None
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = tuple(int(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 4:
        raise BadInputError(f"--crop {text!r}: expected X,Y,W,H (four integers, pixels)")
    return values


def parse_tolerances(items) -> dict[str, float]:
    """``["rmse=1e-3", ...]`` → ``{"rmse": 0.001}``; malformed items are bad input."""
    from ..validation.metrics import parse_bound

    return dict(parse_bound(item, "--tolerance") for item in items or ())


def format_table(result, name_a: str, name_b: str) -> str:
    """The metrics table that ``diff`` prints."""
    w, h = result.resolution
    where = f", crop {','.join(map(str, result.crop))}" if result.crop else ""
    lines = [f"{name_a} vs {name_b} (reference), layer {result.layer!r}, {w}x{h}{where}"]
    lines.append(f"{'metric':22s} {'value':>12s} {'tolerance':>12s}  verdict")
    for metric, value in result.metrics.items():
        tol, verdict = "", ""
        if metric in result.checks:
            _, bound, ok = result.checks[metric]
            sign = ">=" if metric == "ztest_pass_fraction" else "<="
            tol, verdict = f"{sign} {bound:.4g}", ("ok" if ok else "EXCEEDED")
        lines.append(f"{metric:22s} {value:12.6g} {tol:>12s}  {verdict}".rstrip())
    # the means and the bias (as imgtool's "avg"), then ꟻLIP's pooled
    # statistics as NVIDIA's ꟻLIP tool prints them: one "name value" row each
    st = result.stats
    for key, note in (
        ("mean_a", "mean of A"),
        ("mean_b", "mean of B"),
        ("mean_ratio", "bias: mean A / mean B"),
    ):
        if key in st:
            v = st[key]
            text = f"{v:12.6g}" if v is not None else f"{'–':>12s}"
            if key == "mean_ratio" and v is not None:
                note += f" ({100 * (v - 1):+.2f} %)"
            lines.append(f"{key:22s} {text} {'':12s}  {note}")
    pooled = ("weighted_median", "weighted_q1", "weighted_q3", "median", "q1", "q3", "min", "max")
    for key in pooled:
        if key in result.flip:
            lines.append(f"{'flip_' + key:22s} {result.flip[key]:12.6g}")
    return "\n".join(lines)


def chosen_map(result, name: str | None) -> str:
    """The error map ``-o``'s top level and ``--error-png`` show."""
    name = name or ("flip" if "flip" in result.maps else "abs_diff")
    if name not in result.maps:
        raise BadInputError(
            f"--error-map {name}: not computed for layer {result.layer!r} "
            f"(maps: {', '.join(sorted(result.maps))})"
        )
    return name


def _scalar(m):
    import numpy as np

    return m if m.ndim == 2 else np.mean(m, axis=-1)


def run(args: argparse.Namespace) -> int:
    from ..api import diff
    from ..outputs.exr import write_exr

    tolerances = parse_tolerances(args.tolerance)
    out = check_output_path(args.output) if args.output else None
    crop = parse_crop(args.crop)
    png = check_output_path(args.error_png, ".png") if args.error_png else None
    to_file = args.json not in (None, "-")
    if to_file:
        check_output_path(args.json, ".json")
    # no output may replace an image compared
    from ..outputs.safety import check_not_input

    for path, what in (
        (out, "error map output"),
        (png, "--error-png"),
        (args.json if to_file else None, "--json"),
    ):
        if path is not None:
            check_not_input(path, [args.a, args.b], what)
    result = diff(
        args.a, args.b, layer=args.layer, tolerances=tolerances, crop=crop, exposure=args.exposure
    )
    shown = chosen_map(result, args.error_map) if (out or png or args.error_map) else None
    if args.json == "-":
        print(json.dumps(_json_data(result, args), indent=2, allow_nan=False))
    else:
        print(format_table(result, args.a, args.b))
    if to_file:
        from ..outputs.files import atomic_write

        atomic_write(Path(args.json), json.dumps(_json_data(result, args), indent=2) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    if png is not None:
        from ..outputs.png import error_png_with_bar

        error_png_with_bar(png, _scalar(result.maps[shown]), shown, exposure=args.exposure)
        print(f"wrote {png}: {shown} with its colour bar", file=sys.stderr)
    if out is not None:
        attrs: dict[str, object] = {
            "localillum.diff.a": str(args.a),
            "localillum.diff.b": str(args.b),
            "localillum.diff.layer": args.layer,
        }
        attrs.update({f"localillum.diff.{k}": float(v) for k, v in result.metrics.items()})
        attrs["localillum.diff.top_level"] = shown
        import numpy as np

        top = result.maps[shown]
        top = top if top.ndim == 3 else np.repeat(top[..., None], 3, axis=-1)
        write_exr(out, {"beauty": top, **result.maps}, attrs)
        print(f"wrote {out}: R,G,B = {shown}; layers {', '.join(result.maps)}", file=sys.stderr)
    if not result.passed:
        bad = [m for m, (_, _, ok) in result.checks.items() if not ok]
        print(f"localillum diff: tolerance exceeded: {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


def _json_data(result, args) -> dict:
    data = {"a": str(args.a), "b": str(args.b), **result.to_dict()}
    return data
