"""A scene's ``mi.traverse`` parameters, read once per load.

Loading reads every parameter Mitsuba exposes three times over: to check
that each is finite, to keep a digest of each (what a later
``params.update()`` changed, :func:`localillum.scene.loader.follow_edits`)
and, per emitter, to read its position and intensity. One ``mi.traverse``
of the whole scene serves the three (:func:`read_parameters`); a traversal
per emitter and ``np.asarray`` of each one-element Dr.Jit array (~40 µs
each, a synchronisation every time) made loading 10,000 point lights take
8 s where Mitsuba's own load takes 0.7 s.

:func:`numeric` reads a value as ``np.asarray`` would (same shape and dtype)
but reads a one-element JIT array element by element, ~4× faster.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..counters import count

__all__ = ["SceneParameters", "read_parameters", "numeric", "digest", "snapshot"]


def _dtypes() -> dict:
    import drjit as dr

    V = dr.VarType
    return {
        V.Float32: np.float32,
        V.Float64: np.float64,
        V.Int32: np.int32,
        V.UInt32: np.uint32,
        V.Int64: np.int64,
        V.UInt64: np.uint64,
        V.Bool: np.bool_,
    }


#: per Dr.Jit array type: (NumPy dtype or None, depth, size, JIT) — its
#: one-element fast path, or None for np.asarray
_FAST: dict = {}


def _fast_path(tp):
    import drjit as dr

    if tp not in _FAST:
        fast = None
        dtype = _dtypes().get(dr.type_v(tp))
        if dtype is not None and dr.is_jit_v(tp) and dr.depth_v(tp) in (1, 2):
            if dr.depth_v(tp) == 1 or dr.size_v(tp) > 0:
                fast = (dtype, dr.depth_v(tp))
        _FAST[tp] = fast
    return _FAST[tp]


def numeric(value) -> Any:
    """``value`` (one ``mi.traverse`` value) as NumPy where it is a Dr.Jit
    array — the array ``np.asarray(value)`` gives, shape and dtype — and
    unchanged otherwise (numbers, strings, transforms, objects)."""
    if value is None or isinstance(value, (bool, int, float, str, np.ndarray)):
        return value
    import drjit as dr

    tp = type(value)
    if not dr.is_array_v(tp):
        return value
    fast = _fast_path(tp)
    if fast is not None and dr.width(value) == 1:
        dtype, depth = fast
        if depth == 1:  # Float: (1,)
            return np.array([value[0]], dtype)
        return np.array([[c[0]] for c in value], dtype)  # Color3f, Point3f: (3, 1)
    return np.asarray(value)


def digest(value) -> bytes | str:
    """What identifies one ``mi.traverse`` value (arrays, transforms,
    numbers): its dtype, shape and bytes when small (≤ 64 bytes: a colour, a
    position), else a hash of them; equal values, equal digests."""
    v = getattr(value, "matrix", value)  # transforms: their matrix
    try:
        a = np.ascontiguousarray(np.asarray(numeric(v)))
        data = a.dtype.str.encode() + str(a.shape).encode() + a.tobytes()
    except Exception:  # an object NumPy cannot read: its text
        data = repr(v).encode()
    if len(data) <= 64:
        return data
    return hashlib.blake2b(data, digest_size=16).hexdigest()


@dataclass
class SceneParameters:
    """One traversal of a scene: ``values[key]`` (:func:`numeric` of
    ``mi.traverse(scene)[key]``) and, per object that owns parameters, its
    own keys relative to it (``objects[int(obj.ptr)]``: ``{"position": …}``),
    as ``mi.traverse(obj)`` would name them — except the children that
    object shares with one traversed before it (a ``<ref>``'d texture),
    which the scene's traversal lists only once, under their first owner."""

    values: dict[str, Any]
    objects: dict[int, dict[str, Any]] = field(default_factory=dict)

    def snapshot(self) -> dict[str, bytes | str]:
        return {k: digest(v) for k, v in self.values.items()}


def read_parameters(scene) -> SceneParameters:
    """Traverse ``scene`` once (counted: ``"traverse_scene"``)."""
    import mitsuba as mi

    count("traverse_scene")
    params = mi.traverse(scene)
    hierarchy = params.hierarchy
    values: dict[str, Any] = {}
    objects: dict[int, dict[str, Any]] = {}
    for key, (ptr, value_type, node, _) in params.properties.items():
        # params[key] without its update bookkeeping (a JIT-id hash per key)
        raw = ptr if value_type is None else params.get_property(ptr, value_type, node)
        value = numeric(raw)
        values[key] = value
        # the key is <owner's name>.<child>...<node's name>.<parameter> (a
        # parameter name has no dot); each level up strips one name
        parts = key.rsplit(".", 1)
        if len(parts) != 2 or node not in hierarchy:
            continue
        prefix, rel = parts[0], parts[1]
        while node is not None and node in hierarchy:
            if isinstance(node, mi.Object) and not isinstance(node, mi.Scene):
                objects.setdefault(int(node.ptr), {})[rel] = value
            parent, _ = hierarchy[node]
            if parent is None or isinstance(parent, mi.Scene):
                break
            head = prefix.rsplit(".", 1)
            if len(head) != 2:
                break
            prefix, rel = head[0], f"{head[1]}.{rel}"
            node = parent
    return SceneParameters(values, objects)


def snapshot(scene) -> dict[str, bytes | str]:
    """``{key: digest}`` of every parameter ``mi.traverse(scene)`` exposes."""
    return read_parameters(scene).snapshot()
