"""The ``localillum`` command line (design.md §7): one module per command.

Each command module has ``add_parser(subparsers)`` and ``run(args) -> int``.
Exit status: 0 success, 2 bad input (one line on stderr naming the file,
object and value; no traceback), 1 internal error. Nothing in the library
imports this package.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Sequence

from . import batch, bench, demo, diff, mitsuba, reference, render, scenes, validate
from ._common import Parser

__all__ = ["main", "build_parser", "COMMANDS"]

#: command name → its module (``add_parser`` and ``run``), in ``--help`` order
COMMANDS = {
    "render": render,
    "reference": reference,
    "validate": validate,
    "diff": diff,
    "scenes": scenes,
    "batch": batch,
    "bench": bench,
    "demo": demo,
    "mitsuba": mitsuba,
}


def build_parser() -> Parser:
    from .. import __version__

    p = Parser(
        prog="localillum", description="Classic local illumination validated against Mitsuba 3."
    )
    p.add_argument("--version", action="version", version=f"localillum {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in COMMANDS.values():
        module.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from ..errors import BadInputError, LLVMNotFoundError

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return COMMANDS[args.command].run(args)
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
