"""Process-wide event counters: how often a process loads and traces a scene.

``localillum bench`` reports them per command (the target is one load per
scene per process). :func:`count` is called by :func:`localillum.scene.loader.load_scene`
(``"load_scene"``) and :func:`localillum.gbuffer.trace` (``"trace"``: one
primary-ray trace built into a kernel, i.e. once per frame or tile, whatever
the number of samples per pixel).
"""

from __future__ import annotations

from collections import Counter

__all__ = ["count", "counts", "reset"]

_COUNTS: Counter = Counter()


def count(event: str, n: int = 1) -> None:
    """Add ``n`` to ``event``'s counter."""
    _COUNTS[event] += n


def counts() -> dict[str, int]:
    """A copy of every counter."""
    return dict(_COUNTS)


def reset() -> None:
    """Set every counter back to zero."""
    _COUNTS.clear()
