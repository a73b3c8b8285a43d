"""Scene sources: Mitsuba XML files, Python dicts and ``builtin:NAME``.

A :class:`SceneSource` is where a scene came from, kept so that the scene can
be instantiated again with one emitter (the per-emitter references) and so
that caches can key on its content. :func:`read_source` checks a scene
before Mitsuba parses it (file kind, malformed XML, NaN / infinite numbers);
:func:`instantiate` turns a source into an ``mi.Scene`` and maps Mitsuba's
loading errors to one-line :class:`~localillum.errors.BadInputError`.
"""

from __future__ import annotations

import hashlib
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BadInputError
from .lights import SUPPORTED_EMITTERS

__all__ = [
    "SceneSource",
    "read_source",
    "instantiate",
    "parse_resolution",
    "parse_defines",
    "mitsuba_message",
    "object_name",
]


@dataclass
class SceneSource:
    """Where a scene came from, kept so it can be re-loaded with one emitter.

    ``kind`` is ``"xml"`` (``text`` + ``base_dir``), ``"dict"`` (``data``) or
    ``"builtin"`` (``name``, resolved to a dict).
    """

    label: str
    kind: str
    data: dict | None = None
    text: str | None = None
    base_dir: str | None = None
    name: str | None = None
    #: ``$key`` substitutions of an XML scene (Mitsuba's ``-D key=value``)
    defines: dict[str, str] = field(default_factory=dict)

    def content_hash(self) -> str:
        """SHA-256 of the scene content (for caches keyed by scene)."""
        h = hashlib.sha256()
        if self.kind == "xml":
            h.update(self.text.encode())
            h.update(repr(sorted(self.defines.items())).encode())
        else:
            h.update(_stable_repr(self.data).encode())
        return h.hexdigest()

    # ----- per-emitter variants (the reference renders one emitter at a time)

    def emitter_keys(self) -> list[str]:
        """Keys of the emitters in source order (dict keys / XML ids or indices)."""
        if self.kind == "xml":
            return [k for k, _ in _xml_emitters(ET.fromstring(self.text))]
        return [k for k, _ in _dict_emitters(self.data)]

    def with_only_emitter(self, key: str | None):
        """A copy of the scene source (dict or XML text) with one emitter kept."""
        if self.kind == "xml":
            root = ET.fromstring(self.text)
            for k, (parent, el) in _xml_emitters(root):
                if k != key:
                    parent.remove(el)
            return ET.tostring(root, encoding="unicode")
        d = _copy_dict(self.data)
        for k, (parent, pk) in _dict_emitters(d):
            if k != key:
                del parent[pk]
        return d


def _stable_repr(x: Any) -> str:
    if isinstance(x, dict):
        return "{" + ",".join(f"{k!r}:{_stable_repr(x[k])}" for k in sorted(x)) + "}"
    if isinstance(x, (list, tuple)):
        return "[" + ",".join(_stable_repr(v) for v in x) + "]"
    if isinstance(x, (str, int, float, bool)) or x is None:
        return repr(x)
    if isinstance(x, np.ndarray):
        return hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()
    try:
        import mitsuba as mi

        if isinstance(x, mi.Mesh):
            params = mi.traverse(x)
            parts = [
                np.asarray(params[k]).tobytes()
                for k in ("vertex_positions", "faces", "vertex_normals")
                if k in params
            ]
            return "mesh:" + hashlib.sha256(b"".join(parts)).hexdigest()
    except Exception:  # pragma: no cover
        pass
    return repr(x)


def _copy_dict(d: dict) -> dict:
    """Deep-copy nested dicts; Mitsuba objects (meshes) are shared, not copied."""
    return {k: (_copy_dict(v) if isinstance(v, dict) else v) for k, v in d.items()}


def _dict_emitters(d: dict):
    """``(key, (parent, parent_key))`` for every emitter of a scene dict."""
    out = []
    for k, v in d.items():
        if not isinstance(v, dict):
            continue
        t = v.get("type")
        if t in SUPPORTED_EMITTERS or t in ("envmap", "skysun", "sunsky", "projector"):
            if t != "area":
                out.append((k, (d, k)))
        elif "emitter" in v and isinstance(v["emitter"], dict):
            out.append((f"{k}.emitter", (v, "emitter")))
        for kk, vv in v.items():
            if isinstance(vv, dict) and vv.get("type") == "area" and kk != "emitter":
                out.append((f"{k}.{kk}", (v, kk)))
    return out


def _xml_emitters(root):
    """``(key, (parent, element))`` of every ``<emitter>`` in an XML tree."""
    out = []
    counter = 0
    for parent in root.iter():
        for el in list(parent):
            if el.tag == "emitter":
                key = el.get("id") or f"emitter_{counter}"
                if parent.tag == "shape" and not el.get("id"):
                    key = f"{parent.get('id') or 'shape'}.emitter_{counter}"
                counter += 1
                out.append((key, (parent, el)))
    return out


def read_source(spec, defines: dict[str, str] | None = None) -> SceneSource:
    """The source of a scene spec (dict, ``builtin:NAME`` or XML path), checked.

    ``defines`` fill ``$key`` in an XML scene (Mitsuba's ``-D key=value``);
    they are bad input for dict and builtin scenes."""
    defines = {str(k): str(v) for k, v in (defines or {}).items()}
    if defines and (isinstance(spec, dict) or str(spec).startswith("builtin:")):
        raise BadInputError(
            f"{'<dict>' if isinstance(spec, dict) else spec}: -D "
            f"{', '.join(defines)}: only XML scenes have $parameters"
        )
    if isinstance(spec, dict):
        return SceneSource("<dict>", "dict", data=spec)
    spec = str(spec)
    if spec.startswith("builtin:"):
        from .builtin import builtin_scene_dict

        name = spec.split(":", 1)[1]
        return SceneSource(spec, "builtin", data=builtin_scene_dict(name), name=name)
    path = Path(spec)
    if not path.exists():
        raise BadInputError(f"{spec}: scene file not found")
    if path.is_dir():
        raise BadInputError(f"{spec}: is a directory, not a scene file")
    if path.suffix.lower() != ".xml":
        raise BadInputError(f"{spec}: scene files are Mitsuba XML (.xml), got '{path.suffix}'")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise BadInputError(f"{spec}: cannot read scene file ({e})") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise BadInputError(f"{spec}: malformed XML ({e})") from None
    _check_xml_numbers(spec, root)
    return SceneSource(
        str(path), "xml", text=text, base_dir=str(path.resolve().parent), defines=defines
    )


#: XML elements whose attributes hold numbers (Mitsuba's scene language)
_XML_NUMERIC_TAGS = frozenset(
    {"float", "integer", "rgb", "point", "vector", "spectrum", "translate", "scale", "rotate"}
    | {"matrix", "lookat"}
)
_XML_NUMERIC_ATTRS = ("value", "x", "y", "z", "angle", "origin", "target", "up")
#: Mitsuba 3 emitters that the local model cannot represent
_MITSUBA_EMITTERS = frozenset({"envmap", "sunsky", "projector", "directionalarea"})
#: elements that name a scene object in error messages
_XML_OBJECT_TAGS = frozenset(
    {"scene", "sensor", "film", "rfilter", "sampler", "integrator", "emitter", "shape"}
    | {"bsdf", "texture", "medium", "phase", "volume"}
)


def _check_xml_numbers(spec: str, root) -> None:
    """Reject unsupported emitters and NaN / infinite numbers in an XML scene
    before Mitsuba parses it (so a missing ``envmap`` image is not the error).

    Mitsuba accepts ``nan`` and ``inf`` in most numeric properties (and some
    plugins then fail with unrelated messages); the local model needs finite
    parameters (design.md §8). The message names the object (the nearest
    enclosing ``<emitter>``, ``<bsdf>``, … by id, else by type), the
    parameter (its ``name``) and the value.
    """
    parents = {child: parent for parent in root.iter() for child in parent}
    for el in root.iter("emitter"):
        kind = el.get("type")
        if kind is not None and kind not in SUPPORTED_EMITTERS:
            what = "has no local-model meaning" if kind in _MITSUBA_EMITTERS else "is unknown"
            raise BadInputError(
                f"{spec}: emitter '{el.get('id') or kind}': type '{kind}' {what} "
                f"(supported: {', '.join(SUPPORTED_EMITTERS)})"
            )
    for el in root.iter():
        if el.tag not in _XML_NUMERIC_TAGS:
            continue
        for attr in _XML_NUMERIC_ATTRS:
            text = el.get(attr)
            if text is None or not any(
                _non_finite(tok) for tok in re.split(r"[\s,:]+", text.strip())
            ):
                continue
            name, node = el.get("name"), el
            while node is not None and node.tag not in _XML_OBJECT_TAGS:
                node = parents.get(node)
                if name is None and node is not None:
                    name = node.get("name")
            owner = "scene"
            if node is not None and node.tag != "scene":
                owner = f"{node.tag} '{node.get('id') or node.get('type') or '?'}'"
            raise BadInputError(
                f"{spec}: {owner}: parameter '{name or el.tag}' = {text!r} is not finite"
            )


def _non_finite(token: str) -> bool:
    try:
        return not math.isfinite(float(token))
    except ValueError:  # not a number ($variables, spectrum file names, ...)
        return False


def mitsuba_message(e: Exception) -> str:
    """One line from a Mitsuba loading error (which may span several lines).

    A :class:`BadInputError` raised in a localillum plugin constructor comes
    back wrapped with a Python traceback: its own message is kept, prefixed
    with Mitsuba's location. Otherwise the lines are joined, Mitsuba's source
    tags (``[parser.cpp:444]``) dropped and ``string (line L, col C)``
    (``mi.load_string``) shortened to ``line L, col C``.
    """
    from .plugins import unwrap_plugin_error

    wrapped = unwrap_plugin_error(e)
    if wrapped is not None:
        msg = str(wrapped)
    else:
        lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
        if any(ln.startswith("Traceback") for ln in lines):
            lines = lines[:1] + lines[-1:]  # a Python error inside a plugin: first + last
        msg = " ".join(lines) or type(e).__name__
    msg = re.sub(r"\[[A-Za-z_]+\.(?:cpp|h|py):\d+\]\s*", "", msg)
    msg = re.sub(
        r"(?:\b(?:At|While loading|Error while loading) )?string \((line \d+, col \d+)\)",
        r"\1",
        msg,
    )
    return msg.strip()


def instantiate(source: SceneSource, variant_data=None):
    """``mi.Scene`` of a source (or of ``variant_data``: a dict or XML text)."""
    import mitsuba as mi

    data = source.data if variant_data is None and source.kind != "xml" else variant_data
    try:
        if source.kind == "xml":
            text = source.text if variant_data is None else variant_data
            resolver = mi.file_resolver()
            if source.base_dir and source.base_dir not in [str(p) for p in resolver]:
                resolver.prepend(source.base_dir)
            return mi.load_string(text, optimize=False, **source.defines)
        return mi.load_dict(data, optimize=False)
    except BadInputError:
        raise
    except Exception as e:
        raise BadInputError(f"{source.label}: {mitsuba_message(e)}") from None


def parse_resolution(text: str | None) -> tuple[int, int] | None:
    """``"WxH"`` → ``(W, H)``; bad or non-positive values are bad input."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", str(text))
    if not m:
        raise BadInputError(f"--resolution {text!r}: expected WIDTHxHEIGHT, e.g. 640x480")
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        raise BadInputError(f"--resolution {text!r}: width and height must be > 0")
    return w, h


def parse_defines(items) -> dict[str, str]:
    """``["key=value", ...]`` (``-D`` arguments) → ``{key: value}``; a malformed
    item is bad input."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise BadInputError(f"-D {item!r}: expected KEY=VALUE (KEY a $parameter name)")
        out[key] = value
    return out


def object_name(kind: str, obj) -> str:
    """How messages name a scene object: ``shape 'id'`` (an unnamed object:
    its class, e.g. ``shape (PLYMesh)``)."""
    oid = obj.id() if obj is not None else ""
    if oid:
        return f"{kind} '{oid}'"
    return f"{kind} ({obj.class_name() if obj is not None else '?'})"
