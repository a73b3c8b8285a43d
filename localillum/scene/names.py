"""How messages name a scene object: by id, else by file and line.

Every object that :func:`localillum.scene.source.instantiate` creates is
registered here with the XML plugin name of its node (``dielectric``, not
Mitsuba's class ``SmoothDielectric``) and, for XML scenes, where the node is
written (``include/room.xml:12``). :func:`object_name` and
:func:`plugin_name` read that registry, so a message about an unnamed object
says where to find it (never ``shape 'shape'``).
"""

from __future__ import annotations

import re

__all__ = ["object_name", "object_key_name", "plugin_name", "register_object", "location_of"]

#: ``obj.ptr`` → (class name, XML plugin name, "file:line" or "") of the
#: objects of the scenes instantiated in this process. The class name guards
#: against a pointer reused by a later, unregistered object.
_REGISTRY: dict[int, tuple[str, str, str]] = {}


def register_object(obj, plugin: str, location: str) -> None:
    """Remember ``obj``'s plugin name and source location (see module docs)."""
    _REGISTRY[int(obj.ptr)] = (obj.class_name(), plugin, location)


def _entry(obj) -> tuple[str, str, str] | None:
    if obj is None or not hasattr(obj, "ptr"):
        return None
    entry = _REGISTRY.get(int(obj.ptr))
    if entry is None or entry[0] != obj.class_name():
        return None
    return entry


def plugin_name(obj) -> str | None:
    """The XML plugin name of ``obj`` (``"dielectric"``), None when unknown."""
    entry = _entry(obj)
    return entry[1] if entry else None


def location_of(obj) -> str:
    """Where ``obj`` is written (``"scene.xml:12"``), ``""`` when unknown."""
    entry = _entry(obj)
    return entry[2] if entry else ""


def object_name(kind: str, obj) -> str:
    """How messages name a scene object.

    ``shape 'id'`` for an object with an id; ``shape at scene.xml:12`` for an
    unnamed object of an XML scene (file and line of its element); otherwise
    ``unnamed shape (ply)`` with its plugin (or class) name.
    """
    oid = obj.id() if obj is not None else ""
    if oid:
        return f"{kind} '{oid}'"
    loc = location_of(obj)
    if loc:
        return f"{kind} at {loc}"
    what = plugin_name(obj) or (obj.class_name() if obj is not None else "?")
    return f"unnamed {kind} ({what})"


def object_key_name(prefix: str) -> str:
    """How messages name the object of an ``mi.traverse`` key prefix: Mitsuba
    writes unnamed objects as ``object_<ptr>``, which is mapped back to the
    registered file:line (``object 'prefix'`` otherwise)."""
    m = re.fullmatch(r"object_(\d+)", prefix)
    entry = _REGISTRY.get(int(m.group(1))) if m else None
    if entry is not None:
        return f"{entry[1]} at {entry[2]}" if entry[2] else f"unnamed {entry[1]}"
    return f"object '{prefix}'"
