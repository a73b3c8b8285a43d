"""Progress bars (tqdm) on a terminal; silent when stderr is not one."""

from __future__ import annotations

import sys
from contextlib import contextmanager

__all__ = ["progress", "stages"]


def _enabled() -> bool:
    return sys.stderr.isatty()


def progress(iterable=None, total=None, desc: str = ""):
    """``tqdm`` over ``iterable`` on a terminal, the iterable itself otherwise."""
    from tqdm import tqdm

    return tqdm(
        iterable,
        total=total,
        desc=desc,
        disable=not _enabled(),
        leave=False,
        file=sys.stderr,
        dynamic_ncols=True,
    )


@contextmanager
def stages(names: list[str], desc: str = ""):
    """A bar that advances through named stages: ``with stages([...]) as step: step("x")``."""
    bar = progress(total=len(names), desc=desc)

    def step(name: str):
        bar.set_postfix_str(name)
        bar.update(1)

    try:
        yield step
    finally:
        bar.close()
