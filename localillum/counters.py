"""Process-wide event counters: how often a process loads and traces a scene.

``localillum bench`` reports them per command (the target is one load per
scene per process). Counted events:

- ``"load_scene"``: :func:`localillum.scene.loader.load_scene` (a scene
  instantiated and read);
- ``"follow_edits"``: a loaded scene read again after ``mi.traverse`` edits
  (:func:`localillum.scene.loader.follow_edits`);
- ``"trace"``: a frame's primary rays traced by the render driver
  (:mod:`localillum.renderer`): once per rendered configuration, or once per
  group of configurations that share a traced G-buffer; a frame rendered in
  several tiles counts once.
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
