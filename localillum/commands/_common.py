"""What the commands share: the parser class, typed arguments, scene loading
and output checks. Bad input is one line and exit status 2."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..errors import BadInputError
from ..outputs.exr import check_output_name

__all__ = [
    "Parser",
    "ExclusiveBooleanAction",
    "int_at_least",
    "positive_int",
    "nonneg_int",
    "add_scene_args",
    "check_output_path",
    "command_line",
    "load",
    "add_memory_arg",
    "apply_memory_arg",
]


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # usage errors are bad input: exit 2, one line
        self.exit(2, f"{self.prog}: error: {message}\n")


class ExclusiveBooleanAction(argparse.BooleanOptionalAction):
    """``--flag`` / ``--no-flag`` (argparse's ``BooleanOptionalAction``), but
    giving both on one command line is an error instead of "last one wins"."""

    def __call__(self, parser, namespace, values, option_string=None):
        seen = getattr(namespace, "_seen_flags", None)
        if seen is None:
            seen = {}
            namespace._seen_flags = seen
        earlier = seen.get(self.dest)
        if earlier is not None and earlier != option_string:
            parser.error(f"{earlier} and {option_string} contradict each other: give one")
        seen[self.dest] = option_string
        super().__call__(parser, namespace, values, option_string)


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


def positive_int(name):
    return int_at_least(name, 1)


def nonneg_int(name):
    return int_at_least(name, 0)


def add_scene_args(p, *, resolution=True, area_samples=True):
    """``-D``, ``--resolution``, ``-m/--variant`` and ``--area-samples``."""
    add_define_arg(p)
    if resolution:
        p.add_argument(
            "--resolution", metavar="WxH", help="override the film size [the scene's film]"
        )
    add_variant_arg(p)
    if area_samples:
        p.add_argument(
            "--area-samples",
            type=positive_int("--area-samples"),
            default=None,
            metavar="K",
            help="point lights per area emitter [16]",
        )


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


def load(args):
    """Set the variant and load ``args.scene`` once."""
    from ..scene.loader import load_scene
    from ..variant import set_variant

    set_variant(args.variant)
    return load_scene(args.scene, defines_of(args))


def resolution_of(args):
    """``--resolution`` parsed (None: the scene's film)."""
    from ..scene.source import parse_resolution

    return parse_resolution(getattr(args, "resolution", None))


def area_samples_of(args) -> int:
    from ..scene.lights import DEFAULT_AREA_SAMPLES

    return getattr(args, "area_samples", None) or DEFAULT_AREA_SAMPLES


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
    (:func:`localillum.render.tiles.set_memory_limit`); None when not given."""
    from ..render.tiles import parse_memory, set_memory_limit

    text = getattr(args, "max_memory", None)
    limit = None if text is None else parse_memory(text)
    set_memory_limit(limit)
    return limit
