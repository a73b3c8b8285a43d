"""``localillum bench``: run :mod:`localillum.bench`, print its tables, write JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``bench`` subcommand to an ``argparse`` subparsers object."""
    b = subparsers.add_parser(
        "bench", help="benchmark the local model against NumPy and Mitsuba (not a test)"
    )
    _add_args(b)
    return b


def _add_args(b) -> None:
    b.add_argument("--quick", action="store_true", help="small sizes, under a minute [off]")
    b.add_argument(
        "-o", "--output", metavar="BENCH.json", default=None, help="write the JSON [print only]"
    )
    b.add_argument(
        "--variant", default=None, help="Mitsuba variant [llvm_ad_rgb]; cuda_ad_rgb on a GPU"
    )
    b.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)


def _check_output(path: str | None) -> Path | None:
    from ..errors import BadInputError

    if path is None:
        return None
    out = Path(path)
    if out.suffix.lower() != ".json":
        raise BadInputError(f"{path}: bench output must end in .json")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise BadInputError(f"{path}: output folder {str(parent)!r} does not exist")
    if out.is_dir():
        raise BadInputError(f"{path}: is a directory")
    return out


def _write_json(path: Path, data: dict) -> None:
    from ..bench.probes import json_default
    from ..outputs.files import atomic_write

    atomic_write(path, json.dumps(data, indent=2, default=json_default))


def run(args) -> int:
    """``localillum bench``: run, print the table, write ``--output``; exit status."""
    from ..bench import BENCH_CONFIGS, format_report, run_bench
    from ..variant import set_variant

    out = _check_output(getattr(args, "output", None))
    mode = "smoke" if getattr(args, "smoke", False) else "quick" if args.quick else "full"
    variant = set_variant(getattr(args, "variant", None))
    report = run_bench(BENCH_CONFIGS[mode], variant)
    print(format_report(report))
    if out is not None:
        _write_json(out, report)
        print(f"wrote {out}", file=sys.stderr)
    return 0
