"""What the commands share: the parser class, typed arguments, scene loading
and output checks. Bad input is one line and exit status 2."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..errors import BadInputError
from ..outputs.files import check_output_name

__all__ = [
    "Parser",
    "int_at_least",
    "nonneg_int",
    "add_scene_args",
    "check_output_path",
    "command_line",
    "load",
    "add_memory_arg",
    "apply_memory_arg",
    "check_not_inputs",
]


class Parser(argparse.ArgumentParser):
    """argparse, with usage errors as bad input (exit 2, one line) and an
    unknown option answered with the subcommand and the closest options."""

    def parse_known_args(self, args=None, namespace=None):
        self._argv = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(args, namespace)

    def error(self, message: str):
        prefix, prog = "unrecognized arguments: ", self.prog
        if message.startswith(prefix):
            prog, message = self._unknown_options(message[len(prefix) :].split())
        self.exit(2, f"{prog}: error: {message}\n")

    def _unknown_options(self, unknown: list[str]) -> tuple[str, str]:
        """``validate: unknown option --quik (did you mean --quick?); …``."""
        import difflib

        sub, prog = None, self.prog
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                for token in getattr(self, "_argv", []):
                    if token in action.choices:
                        sub, prog = action.choices[token], action.choices[token].prog
                        break
        options = [
            o for a in (sub or self)._actions for o in a.option_strings if o.startswith("--")
        ]
        hints = []
        for u in unknown:
            name = u.split("=", 1)[0]
            close = (
                difflib.get_close_matches(name, options, n=1, cutoff=0.6)
                if name.startswith("-")
                else []
            )
            hints.append(f"{u}" + (f" (did you mean {close[0]}?)" if close else ""))
        word = "option" if all(u.startswith("-") for u in unknown) else "argument"
        plural = "s" if len(unknown) > 1 else ""
        return prog, f"unknown {word}{plural} {', '.join(hints)}; see {prog} --help"


def int_at_least(name: str, minimum: int):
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


def nonneg_int(name):
    return int_at_least(name, 0)


def add_scene_args(p, *, resolution=True):
    """``-D``, ``--resolution`` and ``-m/--variant``."""
    from ..settings import RENDER_SETTINGS, cli_type

    add_define_arg(p)
    if resolution:
        p.add_argument(
            "--resolution",
            type=cli_type(RENDER_SETTINGS["resolution"]),
            metavar="WxH",
            help="override the film size [the scene's film]",
        )
    add_variant_arg(p)


def add_define_arg(p):
    p.add_argument(
        "-D",
        dest="defines",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="fill $KEY in an XML scene, as Mitsuba's -D (repeatable) [none]",
    )


def add_variant_arg(p):
    p.add_argument(
        "-m",
        "--variant",
        default=None,
        help="Mitsuba variant [llvm_ad_rgb]; cuda_ad_rgb on an NVIDIA GPU",
    )


def command_line(args) -> str:
    """The command line that ran (``main`` stores its argv on ``args``)."""
    import shlex

    return shlex.join(["localillum", *getattr(args, "argv", [])])


def defines_of(args) -> dict[str, str]:
    from ..scene.source import parse_defines

    return parse_defines(getattr(args, "defines", None))


def check_output_path(path: str, suffix: str = ".exr") -> Path:
    """Reject an output path before any work is done (bad input, exit 2)."""
    out = Path(path)
    if out.suffix.lower() != suffix:
        raise BadInputError(f"{path}: output must end in {suffix}")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise BadInputError(f"{path}: output folder {str(parent)!r} does not exist")
    check_output_name(out)  # a name the file system cannot hold fails now, not after rendering
    if not os.access(parent, os.W_OK):
        raise BadInputError(f"{path}: output folder {str(parent)!r} is not writable")
    if out.is_dir():
        raise BadInputError(f"{path}: is a directory")
    return out


def check_not_inputs(loaded, *outputs) -> None:
    """Bad input when an output path is a file the scene reads (its XML,
    includes, meshes, textures): writing it would destroy the input."""
    from ..outputs.safety import check_not_input

    for out in outputs:
        if out is not None:
            check_not_input(out, loaded.dependencies)


def load(args):
    """Set the variant and load ``args.scene`` once."""
    from ..scene.loader import load_scene
    from ..variant import set_variant

    set_variant(args.variant)
    return load_scene(args.scene, defines_of(args))


def add_memory_arg(p):
    """``--max-memory SIZE``: the memory budget of every render of the command."""
    p.add_argument(
        "--max-memory",
        metavar="SIZE",
        default=None,
        help="memory budget of a render (8G = 8 GiB, 8GB = 8e9 B, 512M); larger frames "
        "render in tiles, a frame that cannot fit is refused before rendering "
        "[80%% of the available memory]",
    )


def apply_memory_arg(args) -> int | None:
    """``--max-memory`` parsed [B] and set as this process's render budget
    (:func:`localillum.renderer.tiles.set_memory_limit`); None when not given."""
    from ..renderer.tiles import parse_memory, set_memory_limit

    text = getattr(args, "max_memory", None)
    limit = None if text is None else parse_memory(text)
    set_memory_limit(limit)
    return limit
