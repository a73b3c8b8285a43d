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

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's usage errors are bad input: exit 2, one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="localillum", description=__doc__.splitlines()[0])
    from . import __version__

    p.add_argument("--version", action="version", version=f"localillum {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("demo", help="the embedded default job (make demo)")
    d.add_argument("-o", "--output", default="out", help="output folder [out]")
    d.add_argument("--variant", default=None, help="Mitsuba variant [llvm_ad_rgb]")
    return p


def _cmd_demo(args) -> int:
    from .demo import run_demo
    from .variant import set_variant

    set_variant(args.variant)
    return run_demo(args.output)


COMMANDS = {"demo": _cmd_demo}


def main(argv: Sequence[str] | None = None) -> int:
    from .errors import BadInputError, LLVMNotFoundError

    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (BadInputError, LLVMNotFoundError) as e:
        print(f"localillum {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("localillum: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # internal error: one line, the traceback on request
        if os.environ.get("LOCALILLUM_DEBUG"):
            traceback.print_exc()
        print(
            f"localillum {args.command}: internal error: {type(e).__name__}: {e} "
            "(set LOCALILLUM_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
