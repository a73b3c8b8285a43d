"""Reading a Mitsuba BSDF's tree: its child textures and BSDFs (``traverse``),
the values it prints but does not traverse, and whether any texture below it
varies over the surface. Shared by the hand rules (:mod:`.materials`) and the
per-point fits (:mod:`.point_fit`)."""

from __future__ import annotations

import re
from typing import Any

__all__ = ["children", "printed", "spatially_varying", "varies_per_point"]


def children(obj) -> dict[str, Any]:
    """The child objects (textures, nested BSDFs) ``obj`` traverses, by name."""
    import mitsuba as mi

    class _Children(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.found: dict[str, Any] = {}

        def put(self, name, obj, *rest):
            if isinstance(obj, (mi.Texture, mi.BSDF)):
                self.found[name] = obj

        def put_value(self, *args):
            pass

        def put_object(self, name, obj, *rest):
            self.put(name, obj)

    cb = _Children()
    obj.traverse(cb)
    return cb.found


def printed(bsdf, name: str, default: str) -> str:
    """A value Mitsuba prints but does not traverse (``distribution``, ``nonlinear``)."""
    m = re.search(rf"\b{name} = ([A-Za-z0-9_.+-]+)", str(bsdf))
    return m.group(1) if m else default


def spatially_varying(obj) -> bool:
    """Any texture below ``obj`` varies over the surface."""
    import mitsuba as mi

    for child in children(obj).values():
        if isinstance(child, mi.Texture) and child.is_spatially_varying():
            return True
        if isinstance(child, mi.BSDF) and spatially_varying(child):
            return True
    return False


def varies_per_point(tex) -> bool:
    """``tex`` takes different values at different shading points: spatially
    varying, or a ``mesh_attribute`` (whose ``is_spatially_varying()`` is
    False in Mitsuba 3.9)."""
    return bool(tex.is_spatially_varying()) or tex.class_name() == "MeshAttribute"
