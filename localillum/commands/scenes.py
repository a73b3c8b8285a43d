"""``localillum scenes``: list the builtin scenes."""

from __future__ import annotations

__all__ = ["add_parser", "run"]


def add_parser(sub):
    return sub.add_parser("scenes", help="list the builtin scenes")


def run(args) -> int:
    from ..scene.builtin import BUILTIN_SCENES

    width = max(len(n) for n in BUILTIN_SCENES) + len("builtin:")
    for name, s in BUILTIN_SCENES.items():
        print(f"{'builtin:' + name:{width}s}  {s.description}")
    return 0
