"""Progress bars (tqdm) on a terminal; silent when stderr is not one.

Long commands show what they are doing by name: :func:`stages` for a fixed
list of steps (``render: trace+shade``), :func:`progress` for counted work
(``reference: light 2/4 'key'``). :func:`write` prints a line *above* the
active bars, so messages never end up inside a bar.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager

__all__ = [
    "progress",
    "stages",
    "write",
    "enabled",
    "set_verbosity",
    "verbosity",
    "short_label",
]

#: -1 quiet (``-q``: no bars, no notes; errors still print), 0 normal, 1 verbose
#: (``-v``: tracebacks of internal errors, as ``LOCALILLUM_DEBUG=1``)
_VERBOSITY = [0]


def set_verbosity(level: int) -> None:
    """The command line's ``-q`` (-1) / ``-v`` (1) for this process."""
    _VERBOSITY[0] = int(level)


def verbosity() -> int:
    return _VERBOSITY[0]


def enabled() -> bool:
    """Bars are drawn only when stderr is a terminal and ``-q`` was not given."""
    return _VERBOSITY[0] >= 0 and sys.stderr.isatty()


def progress(iterable=None, total=None, desc: str = "", unit: str = "it"):
    """``tqdm`` over ``iterable`` on a terminal, a disabled (silent) one otherwise."""
    from tqdm import tqdm

    return tqdm(
        iterable,
        total=total,
        desc=desc,
        unit=unit,
        disable=not enabled(),
        leave=False,
        file=sys.stderr,
        dynamic_ncols=True,
    )


@contextmanager
def stages(names: list[str], desc: str = ""):
    """A bar over named stages: ``with stages(["load", "render"], "render") as stage:``
    then ``stage("load")`` when loading *starts*. The bar reads ``render: load``
    while that stage runs and counts the stages finished."""
    bar = progress(total=len(names), desc=desc, unit="stage")
    started = []

    def stage(name: str):
        if started:
            bar.update(1)
        started.append(name)
        bar.set_description_str(f"{desc}: {name}" if desc else name)

    try:
        yield stage
        if started:
            bar.update(1)
    finally:
        bar.close()


def write(message: str) -> None:
    """Print ``message`` on stderr, above any active bar (``tqdm.write``);
    nothing under ``-q``."""
    from tqdm import tqdm

    if _VERBOSITY[0] < 0:
        return

    tqdm.write(message, file=sys.stderr)


def short_label(label: str) -> str:
    """A scene's name for a bar's prefix: ``builtin:NAME`` as it is, a file by
    its name (an absolute path would fill a terminal line before the bar)."""
    if label.startswith("builtin:") or "/" not in label:
        return label
    return label.rstrip("/").rsplit("/", 1)[-1]
