"""Scene sources: Mitsuba XML files, Python dicts and ``builtin:NAME``.

A :class:`SceneSource` is a scene resolved the way Mitsuba resolves it,
through Mitsuba's own parser (``mi.parser``): ``<include>`` files,
``<default>`` and ``-D key=value`` substitutions of ``$key``, ``<path>``
folders, ``<ref>`` ids. :func:`read_source` checks what Mitsuba does not
(non-regular files, malformed XML, NaN / infinite numbers, unsupported
emitters, empty meshes) and records

- the **parse** (Mitsuba's ``ParserState``), so that the scene can be
  instantiated again with one emitter (the per-emitter references) by
  dropping the other emitters' nodes, shape-attached ``area`` emitters
  included;
- the **dependency closure** (:attr:`SceneSource.dependencies`): every file
  Mitsuba reads for the scene — the XML file, its includes, meshes, textures,
  spectra, environment maps — and :meth:`SceneSource.content_hash`, the hash
  of their content plus the defines: a scene's identity for every cache;
- its own **file resolver**: Mitsuba's global resolver is never changed, so
  in one process scene B never sees scene A's ``mesh.ply``.

:func:`instantiate` turns a source into an ``mi.Scene`` (Mitsuba's loading
errors become one-line :class:`~localillum.errors.BadInputError`) and
registers every object's XML plugin name and file:line for messages
(:mod:`localillum.scene.names`).
"""

from __future__ import annotations

import bisect
import contextlib
import functools
import hashlib
import json
import math
import os
import re
import stat
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BadInputError
from .names import object_name, plugin_name, register_object

__all__ = [
    "SceneSource",
    "EmitterSelection",
    "read_source",
    "instantiate",
    "parse_defines",
    "mitsuba_message",
    "object_name",
    "plugin_name",
]

#: the most bytes read from one scene XML file (a scene is text, not data)
MAX_XML_BYTES = 64 << 20
#: Mitsuba 3 emitters that the local model cannot represent
_MITSUBA_EMITTERS = frozenset({"envmap", "sunsky", "projector", "directionalarea"})


@dataclass(frozen=True)
class EmitterSelection:
    """What :meth:`SceneSource.with_only_emitter` returns: keep emitter ``key``."""

    key: str | None


@dataclass
class SceneSource:
    """A scene as Mitsuba resolves it (see module docs).

    ``kind`` is ``"xml"`` (``path``, ``text`` of the top-level file,
    ``base_dir``), ``"dict"`` (``data``) or ``"builtin"`` (``name``, resolved
    to a dict). ``dependencies`` are the absolute paths of every file the
    scene reads, in the order Mitsuba reads them.
    """

    label: str
    kind: str
    data: dict | None = None
    text: str | None = None
    base_dir: str | None = None
    name: str | None = None
    #: ``$key`` substitutions of an XML scene (Mitsuba's ``-D key=value``)
    defines: dict[str, str] = field(default_factory=dict)
    path: str | None = None
    dependencies: list[Path] = field(default_factory=list)
    parse: _Parse | None = field(default=None, repr=False)
    _digests: list[tuple[str, str]] = field(default_factory=list, repr=False)

    def content_hash(self) -> str:
        """SHA-256 of the dependency closure's content, the defines and (dict
        scenes) the dict: equal hashes, equal scenes."""
        h = hashlib.sha256(b"localillum-scene-2\0" + self.kind.encode())
        if self.kind != "xml":
            h.update(_stable_repr(self.data).encode())
        for name, digest in self._digests:
            h.update(f"\0{name}\0{digest}".encode())
        h.update(json.dumps(sorted(self.defines.items())).encode())
        return h.hexdigest()

    # ----- per-emitter variants (the reference renders one emitter at a time)

    def emitter_keys(self) -> list[str]:
        """Keys of the emitters in parse order (ids, else ``plugin@file:line``)."""
        return [k for k, _ in self.parse.emitters]

    def with_only_emitter(self, key: str | None) -> EmitterSelection:
        """The scene with only emitter ``key`` (for :func:`instantiate`)."""
        if key is not None and key not in self.parse.emitter_set():
            raise KeyError(f"{self.label}: no emitter {key!r}")
        return EmitterSelection(key)

    def file_of(self, obj) -> str | None:
        """The mesh / texture file an instantiated object reads (shown path)."""
        node = self.parse.objects.get(int(obj.ptr)) if hasattr(obj, "ptr") else None
        return None if node is None else self.parse.filenames.get(node)

    def location(self, obj) -> str:
        """``file:line`` of an instantiated object's element (``""``: unknown)."""
        node = self.parse.objects.get(int(obj.ptr)) if hasattr(obj, "ptr") else None
        return "" if node is None else self.parse.locations[node]


# --------------------------------------------------------------------------- parse


@dataclass
class _Parse:
    """Mitsuba's parse of a scene and what localillum reads from it."""

    state: Any  # mi.parser.ParserState, before transforms (copied per instantiation)
    resolver: Any  # the scene's own mi.FileResolver
    plugins: list[str]  # per node: XML plugin name
    locations: list[str]  # per node: "file:line" ("" for dict nodes)
    emitters: list[tuple[str, int]]  # (key, node index) in parse order
    filenames: dict[int, str] = field(default_factory=dict)  # node → shown file it reads
    #: ``obj.ptr`` → node index, for the objects of the last full instantiation
    objects: dict[int, int] = field(default_factory=dict)
    #: the shapes inside ``shapegroup`` nodes (what hits on an ``instance``
    #: report), of the last full instantiation, in parse order
    group_shapes: list = field(default_factory=list)

    def emitter_set(self) -> frozenset[str]:
        """The emitter keys as a set (a lookup per emitter, not a scan)."""
        cached = self.__dict__.get("_emitter_set")
        if cached is None or cached[0] is not self.emitters:
            cached = (self.emitters, frozenset(k for k, _ in self.emitters))
            self.__dict__["_emitter_set"] = cached
        return cached[1]


@functools.cache
def _initial_resolver():
    """Mitsuba's file resolver as this process started with it (a copy)."""
    import mitsuba as mi

    return mi.FileResolver(mi.file_resolver())


@contextlib.contextmanager
def _resolver_scope(resolver):
    """Make ``resolver`` the thread's file resolver for the block (restored after)."""
    import mitsuba as mi

    previous = mi.file_resolver()
    mi.set_file_resolver(resolver)
    try:
        yield resolver
    finally:
        mi.set_file_resolver(previous)


def _config():
    import mitsuba as mi

    from ..variant import DEFAULT_VARIANT

    config = mi.parser.ParserConfig(mi.variant() or DEFAULT_VARIANT)
    config.merge_equivalent = False  # optimize=False: shapes keep their identity
    config.merge_meshes = False
    return config


class _Shown:
    """Paths as messages show them: the scene's as the user typed it, the
    others relative to it (``docs/scenes/include/x.xml``)."""

    def __init__(self, label: str, path: Path | None):
        self.label, self.path = label, path

    def __call__(self, p) -> str:
        p = os.path.abspath(str(p))
        if self.path is None:
            return p
        if p == str(self.path):
            return self.label
        rel = os.path.relpath(p, self.path.parent)
        return os.path.normpath(os.path.join(os.path.dirname(self.label), rel))


def _regular_file(p: Path, what: str) -> None:
    """Bad input unless ``p`` is a regular file (a FIFO or device is never read)."""
    try:
        mode = os.stat(p).st_mode
    except OSError as e:
        raise BadInputError(f"{what}: cannot read ({e.strerror})") from None
    if not stat.S_ISREG(mode):
        kind = "a directory" if stat.S_ISDIR(mode) else "not a regular file (FIFO or device)"
        raise BadInputError(f"{what}: is {kind}")


def _read_xml(p: Path, what: str) -> tuple[bytes, Any]:
    """Bytes and ElementTree of an XML file, checked before Mitsuba reads it."""
    _regular_file(p, what)
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_XML_BYTES + 1)
    except OSError as e:
        raise BadInputError(f"{what}: cannot read scene file ({e.strerror})") from None
    if len(data) > MAX_XML_BYTES:
        raise BadInputError(f"{what}: larger than {MAX_XML_BYTES >> 20} MiB: not a scene file")
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        raise BadInputError(f"{what}: malformed XML ({e})") from None
    return data, root


def _substitute(text: str, params: dict[str, str]) -> str:
    """``$key`` → value, longest keys first (as Mitsuba's parser)."""
    for key in sorted(params, key=len, reverse=True):
        text = text.replace(f"${key}", params[key])
    return text


#: the most ``$parameters`` Mitsuba's parser takes (nanobind's keyword limit)
MAX_DEFINES = 1024


def _check_defines_used(spec: str, trees: dict, defines: dict) -> None:
    """Mitsuba's "unused parameters" error, found here in one pass over the
    attributes (linear in the scene and the defines), before the parser call
    that refuses more than :data:`MAX_DEFINES` keyword arguments."""
    if not defines:
        return
    text = "\0".join(v for root in trees.values() for el in root.iter() for v in el.attrib.values())
    used = set(re.findall(r"\$([A-Za-z_][A-Za-z0-9_]*)", text))
    # Mitsuba replaces $key textually: a define is used when some $name starts with it
    prefixes = {n[:i] for n in used for i in range(1, len(n) + 1)}
    unused = [k for k in defines if k not in prefixes]
    if unused:
        shown = ", ".join(f"${shorten(k)}" for k in unused[:5])
        more = f" and {len(unused) - 5} more" if len(unused) > 5 else ""
        raise BadInputError(
            f"{spec}: unused -D parameters (the scene has no such $name): {shown}{more}"
        )
    if len(defines) > MAX_DEFINES:
        raise BadInputError(
            f"{spec}: {len(defines)} -D parameters; Mitsuba's parser takes at most {MAX_DEFINES}"
        )


def _precheck_includes(top: Path, root, defines: dict, resolver, shown: _Shown) -> dict:
    """Parse every ``<include>``d file before Mitsuba does, so that an include
    that is a FIFO or a device is refused instead of read without bound.
    Returns ``{path: (bytes, root)}`` of the files found (the top one too)."""
    params: dict[str, str] = {}
    found = {top: root}
    todo = [(top, root)]
    while todo and len(found) < 256:
        path, el = todo.pop()
        for d in el.iter("default"):
            params.setdefault(d.get("name", ""), d.get("value", ""))
        params.update(defines)
        for inc in el.iter("include"):
            name = _substitute(inc.get("filename", ""), params)
            if not name or "$" in name:
                continue
            for cand in (path.parent / name, Path(str(resolver.resolve(name)))):
                if cand.exists():
                    cand = cand.resolve()
                    if cand not in found:
                        _, inc_root = _read_xml(cand, f"{shown(path)}: <include> {name!r}")
                        found[cand] = inc_root
                        todo.append((cand, inc_root))
                    break
    return found


def _line_table(data: bytes) -> list[int]:
    return [m.start() for m in re.finditer(rb"\n", data)]


#: XML tags of Mitsuba's object types whose tag is not the lower-case type name
_TAGS = {"reconstructionfilter": "rfilter", "phasefunction": "phase", "unknown": "object"}


def _node_type_name(node) -> str:
    name = str(node.type).rsplit(".", 1)[-1].lower()
    return _TAGS.get(name, name)


def _children(state) -> dict[int, tuple[int, str]]:
    """``child node → (parent node, property name)`` of a (transformed) state."""
    import mitsuba as mi

    resolved = mi.Properties.Type.ResolvedReference
    out = {}
    for i, node in enumerate(state.nodes):
        props = node.props
        for key in props.keys():
            if props.type(key) == resolved:
                out.setdefault(props[key].index(), (i, key))
    return out


def _parse_scene(state, resolver, shown: _Shown, files: dict) -> _Parse:
    """Tables of the parse: plugins, locations, emitter keys, the closure."""
    import mitsuba as mi

    lines = {str(p): _line_table(data) for p, data in files.items()}
    state_files = [os.path.abspath(str(f)) for f in state.files]
    plugins, locations = [], []
    for node in state.nodes:
        plugins.append(node.props.plugin_name())
        loc = ""
        if state_files and node.file_index < len(state_files):
            f = state_files[node.file_index]
            table = lines.get(f)
            if table is not None:
                loc = f"{shown(f)}:{bisect.bisect_left(table, node.offset) + 1}"
        locations.append(loc)
    parse = _Parse(state, resolver, plugins, locations, [])
    _set_emitters(parse, [j for j, n in enumerate(state.nodes) if n.type == mi.ObjectType.Emitter])
    return parse


def _set_emitters(parse: _Parse, nodes) -> None:
    """The emitter keys, in parse order: the id, else ``plugin@file:line``."""
    parse.emitters = []
    seen: set[str] = set()
    for j in sorted(nodes):
        key = parse.state.nodes[j].props.id() or f"{parse.plugins[j]}@{parse.locations[j] or j}"
        while key in seen:
            key += "'"
        seen.add(key)
        parse.emitters.append((key, j))


def _describe(parse: _Parse, state, j: int) -> str:
    node = state.nodes[j]
    kind = _node_type_name(node)
    oid = node.props.id()
    if oid:
        return f"{kind} '{oid}'"
    return f"{kind} at {parse.locations[j]}" if parse.locations[j] else f"unnamed {kind}"


def _numbers(value, kind) -> np.ndarray | None:
    """A numeric property value of Mitsuba property type ``kind`` (float,
    colour, vector, transform, spectrum) as float64 numbers."""
    import mitsuba as mi

    T = mi.Properties.Type
    try:
        if kind == T.Spectrum:
            return np.array([float(x) for x in value.values], np.float64)
        if kind == T.Transform:
            return np.array(value.matrix, np.float64).reshape(-1)
        if kind == T.Float:
            return np.array([float(value)])
        # colours and vectors: by component (Dr.Jit arrays swizzle attribute
        # names, and NumPy's conversion of these scalar arrays is unreliable)
        return np.array([float(value[i]) for i in range(len(value))], np.float64)
    except (TypeError, ValueError, RuntimeError, IndexError):
        return None


def _check_nodes(source: SceneSource, parse: _Parse) -> None:
    """Unsupported emitters and NaN / infinite numbers, through includes and
    ``$key`` substitutions, before Mitsuba instantiates anything (so a missing
    ``envmap`` image is not the error, and no plugin sees a NaN)."""
    import mitsuba as mi

    from .emitters import SUPPORTED_EMITTERS

    state = parse.state
    label = source.label
    for _key, j in parse.emitters:
        kind = parse.plugins[j]
        if kind not in SUPPORTED_EMITTERS:
            what = "has no local-model meaning" if kind in _MITSUBA_EMITTERS else "is unknown"
            raise BadInputError(
                f"{label}: {_describe(parse, state, j)}: type '{kind}' {what} "
                f"(supported: {', '.join(SUPPORTED_EMITTERS)})"
            )
    T = mi.Properties.Type
    numeric = {T.Float, T.Vector, T.Transform, T.Color, T.Spectrum}
    for j, node in enumerate(state.nodes):
        props = node.props
        for key in props.keys():
            kind = props.type(key)
            if kind not in numeric:
                continue
            try:
                value = props[key]
            except Exception:  # a type Python cannot see without a variant
                continue
            if kind == T.Float and math.isfinite(float(value)):
                continue  # the common case without NumPy (10,000 lights: 30,000 values)
            a = _numbers(value, kind)
            if a is not None and a.size and not np.isfinite(a).all():
                shown = a.tolist() if a.size <= 16 else f"{a.size} values with NaN/Inf"
                raise BadInputError(
                    f"{label}: {_describe(parse, state, j)}: parameter '{key}' = "
                    f"{shown} is not finite"
                )


def _closure(source: SceneSource, parse: _Parse, files: dict, shown: _Shown) -> None:
    """The files Mitsuba reads (see :attr:`SceneSource.dependencies`), their
    digests, and the mesh checks Mitsuba does not do."""
    import mitsuba as mi

    state, resolver = parse.state, parse.resolver
    deps: dict[Path, None] = {}
    for f in state.files:
        deps[Path(os.path.abspath(str(f)))] = None
    string = mi.Properties.Type.String
    reads: list[tuple[int, Path]] = []
    for j, node in enumerate(state.nodes):
        props = node.props
        for key in props.keys():
            if props.type(key) != string or not props[key]:
                continue
            value = props[key]
            p = Path(str(resolver.resolve(value)))
            if not p.exists() or p.is_dir():
                continue
            where = f"{source.label}: {_describe(parse, state, j)}: {key} = {value!r}"
            _regular_file(p, where)
            p = p.resolve()
            deps[p] = None
            reads.append((j, p))
            if key == "filename":
                parse.filenames[j] = shown(p)
    params = dict(source.defines)
    for root in files.values():
        for d in root.iter("default"):
            params.setdefault(d.get("name", ""), d.get("value", ""))
    for root in files.values():  # spectra are read by the parser itself
        for el in root.iter("spectrum"):
            if el.get("filename"):
                p = Path(str(resolver.resolve(_substitute(el.get("filename"), params))))
                if p.is_file():
                    deps[p.resolve()] = None
    source.dependencies = list(deps)
    mesh_files = {p: j for j, p in reads if parse.plugins[j] in ("ply", "obj")}
    digests = []
    for p in source.dependencies:
        data = _read_bytes(p, source.label)
        name = os.path.relpath(p, source.base_dir) if source.base_dir else str(p)
        digests.append((name, hashlib.sha256(data).hexdigest()))
        if p in mesh_files:
            _check_mesh_file(source.label, _describe(parse, state, mesh_files[p]), shown(p), data)
    source._digests = digests


def _read_bytes(p: Path, label: str) -> bytes:
    try:
        return p.read_bytes()
    except OSError as e:
        raise BadInputError(f"{label}: {p}: cannot read ({e.strerror})") from None


_PLY_ELEMENT = re.compile(rb"^element\s+(\w+)\s+(\d+)\s*$", re.M)


def _check_mesh_file(label: str, owner: str, shown: str, data: bytes) -> None:
    """A PLY / OBJ file with no vertices or no faces is bad input (Mitsuba
    fails on it with an internal message, or renders nothing)."""
    if data.startswith(b"ply"):
        header = data[: data.find(b"end_header")] if b"end_header" in data else b""
        counts = {m.group(1).decode(): int(m.group(2)) for m in _PLY_ELEMENT.finditer(header)}
        vertices, faces = counts.get("vertex", 0), counts.get("face", 0)
    else:
        vertices = len(re.findall(rb"(?m)^[ \t]*v[ \t]", data))
        faces = len(re.findall(rb"(?m)^[ \t]*f[ \t]", data))
    if vertices == 0 or faces == 0:
        what = "no vertices" if vertices == 0 else "no faces"
        raise BadInputError(f"{label}: {owner}: mesh file '{shown}' has {what} (an empty mesh)")


# --------------------------------------------------------------------------- read


def read_source(spec, defines: dict[str, str] | None = None) -> SceneSource:
    """The source of a scene spec (dict, ``builtin:NAME`` or XML path), parsed
    by Mitsuba and checked (see module docs).

    ``defines`` fill ``$key`` in an XML scene (Mitsuba's ``-D key=value``),
    through its includes; they are bad input for dict and builtin scenes."""
    defines = {str(k): str(v) for k, v in (defines or {}).items()}
    if defines and (isinstance(spec, dict) or str(spec).startswith("builtin:")):
        raise BadInputError(
            f"{'<dict>' if isinstance(spec, dict) else spec}: -D "
            f"{', '.join(defines)}: only XML scenes have $parameters"
        )
    if isinstance(spec, dict):
        return _read_dict(SceneSource("<dict>", "dict", data=spec))
    spec = str(spec)
    if spec.startswith("builtin:"):
        from .builtin import builtin_scene_dict

        name = spec.split(":", 1)[1]
        return _read_dict(SceneSource(spec, "builtin", data=builtin_scene_dict(name), name=name))
    return _read_xml_source(spec, defines)


def _read_dict(source: SceneSource) -> SceneSource:
    import mitsuba as mi

    resolver = mi.FileResolver(_initial_resolver())
    with _resolver_scope(resolver):
        try:
            state = mi.parser.parse_dict(_config(), source.data)
        except Exception as e:
            raise BadInputError(f"{source.label}: {mitsuba_message(e)}") from None
    shown = _Shown(source.label, None)
    source.parse = _parse_scene(state, resolver, shown, {})
    _closure(source, source.parse, {}, shown)
    _check_nodes(source, source.parse)
    return source


def _read_xml_source(spec: str, defines: dict) -> SceneSource:
    import mitsuba as mi

    path = Path(spec)
    if not path.exists():
        raise BadInputError(f"{spec}: scene file not found")
    if path.is_dir():
        raise BadInputError(f"{spec}: is a directory, not a scene file")
    if path.suffix.lower() != ".xml":
        raise BadInputError(f"{spec}: scene files are Mitsuba XML (.xml), got '{path.suffix}'")
    top = path.resolve()
    data, root = _read_xml(top, spec)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise BadInputError(f"{spec}: cannot read scene file ({e})") from None
    shown = _Shown(spec, top)
    # the scene's own resolver: its folder first (as mi.load_file), then the
    # process's initial search path; <path> elements are prepended by the parser
    resolver = mi.FileResolver(_initial_resolver())
    resolver.prepend(str(top.parent))
    trees = _precheck_includes(top, root, defines, resolver, shown)
    _check_defines_used(spec, trees, defines)
    with _resolver_scope(resolver):
        try:
            state = mi.parser.parse_file(_config(), str(top), **defines)
        except Exception as e:
            raise BadInputError(_prefixed(spec, mitsuba_message(e, shown))) from None
    files = {}
    for f in state.files:  # every file Mitsuba parsed, checked as the top one
        p = Path(os.path.abspath(str(f)))
        if p not in trees:
            _, trees[p] = _read_xml(p, shown(p))
        files[p] = _read_bytes(p, spec)
    source = SceneSource(
        spec, "xml", text=text, base_dir=str(top.parent), defines=defines, path=str(top)
    )
    source.parse = _parse_scene(state, resolver, shown, files)
    _closure(source, source.parse, {p: trees[p] for p in files}, shown)
    _check_nodes(source, source.parse)
    return source


# --------------------------------------------------------------------------- instantiate


def instantiate(source: SceneSource, variant_data=None):
    """``mi.Scene`` of a source; ``variant_data`` an :class:`EmitterSelection`
    (from :meth:`SceneSource.with_only_emitter`) keeps one emitter.

    Instantiates a copy of the parse under the scene's own file resolver, as
    ``mi.load_file(path, optimize=False, **defines)`` would, and registers
    each object's plugin name and location (:mod:`localillum.scene.names`).
    """
    import mitsuba as mi

    keep = variant_data.key if isinstance(variant_data, EmitterSelection) else ...
    parse = source.parse
    state = mi.parser.ParserState(parse.state)
    config = _config()
    shown = _Shown(source.label, Path(source.path) if source.path else None)
    try:
        with _resolver_scope(mi.FileResolver(parse.resolver)):
            mi.parser.transform_all(config, state)
            parents = _children(state)
            for key, j in parse.emitters:
                if keep is not ... and key != keep and j in parents:
                    p, name = parents[j]
                    del state.nodes[p].props[name]
            scene = mi.parser.instantiate(config, state)
    except BadInputError:
        raise
    except Exception as e:
        raise BadInputError(_prefixed(source.label, mitsuba_message(e, shown))) from None
    if not isinstance(scene, mi.Scene):
        raise BadInputError(f"{source.label}: describes a {type(scene).__name__}, not a scene")
    objects, emitters, grouped = {}, set(), []
    numbered: dict[int, dict[str, list[str]]] = {}  # parent → base name → its NAME_<i> keys
    for j, (p, name) in sorted(parents.items()):
        props = state.nodes[p].props
        if p not in numbered:  # once per parent: linear in the scene's size
            numbered[p] = _numbered_keys(props.keys())
        names = [name] if name in props else []
        names += numbered[p].get(name, ())
        for k in names:
            try:
                obj = props[k]
            except Exception:  # a property Python cannot see
                continue
            if isinstance(obj, mi.Object):
                objects[int(obj.ptr)] = j
                register_object(obj, parse.plugins[j], parse.locations[j])
                if isinstance(obj, mi.Emitter):
                    emitters.add(j)
                if isinstance(obj, mi.Sensor):
                    from ..gbuffer import register_sensor_fov

                    register_sensor_fov(obj, state.nodes[j].props)
                if isinstance(obj, mi.Shape) and parse.plugins[p] == "shapegroup":
                    grouped.append(obj)
    if keep is ...:
        parse.objects = objects
        parse.group_shapes = grouped
        # plugins registered from Python (attenuated_point, ...) have no
        # object type in a dict's parse: they are known as emitters from now on
        if not emitters <= {j for _, j in parse.emitters}:
            _set_emitters(parse, emitters | {j for _, j in parse.emitters})
    return scene


_NUMBERED = re.compile(r"(.+)_\d+")


def _numbered_keys(keys) -> dict[str, list[str]]:
    """``{NAME: [NAME_0, NAME_1, …]}`` of a node's property keys (the
    parser's names for the objects a transform expanded from ``NAME``)."""
    out: dict[str, list[str]] = {}
    for k in keys:
        m = _NUMBERED.fullmatch(k)
        if m is not None:
            out.setdefault(m.group(1), []).append(k)
    return out


def _prefixed(label: str, msg: str) -> str:
    """``label: msg``, unless ``msg`` starts with a location in ``label``
    (``scene.xml:12: ...``)."""
    return msg if msg.startswith(f"{label}:") else f"{label}: {msg}"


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


def mitsuba_message(e: Exception, shown=None) -> str:
    """One line from a Mitsuba loading error (which may span several lines).

    A :class:`BadInputError` raised in a localillum plugin constructor comes
    back wrapped with a Python traceback: its own message is kept, prefixed
    with Mitsuba's location. Otherwise the lines are joined, Mitsuba's source
    tags (``[parser.cpp:444]``) and C++ class tags (``[OBJMesh]``) dropped,
    and locations ``FILE (line L, col C)`` written ``FILE:L`` (``shown(FILE)``
    when given, see :class:`_Shown`).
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
    msg = shorten_values(msg)  # first: the location pattern below backtracks on long words
    msg = re.sub(r"\[[A-Za-z_]+\.(?:cpp|h|py):\d+\]\s*", "", msg)
    msg = re.sub(r"\[[A-Z][A-Za-z0-9]*\]\s*", "", msg)

    def location(m) -> str:
        f = m.group(1)
        if f in ("string", "<string>"):
            return f"line {m.group(2)}"
        return f"{shown(f) if shown else f}:{m.group(2)}"

    # after Mitsuba's words the file name runs up to " (line": it may hold spaces
    msg = re.sub(
        r"\b(?:At|While loading|Error while loading) ([^()\n]+?) \(line (\d+), col \d+\)",
        location,
        msg,
    )
    return _parameter_hint(msg.strip())


def _parameter_hint(msg: str) -> str:
    """Name the fix of an undefined ``$name``: ``-D name=VALUE`` (a command's
    ``--name`` option, where one exists, sets the setting, not ``$name``)."""
    m = re.search(r"undefined parameter:? \$?([A-Za-z_][A-Za-z0-9_]*)", msg)
    if not m:
        return msg
    name = m.group(1)
    from ..settings import RENDER_SETTINGS

    flags = {s.flag for s in RENDER_SETTINGS.values() if s.flag}
    hint = f"give it a value with -D {name}=VALUE (Python: li.load(scene, {name}=VALUE))"
    if name.replace("_", "-") in flags:
        hint += f"; --{name.replace('_', '-')} sets localillum's setting, it does not fill ${name}"
    return f"{msg}: {hint}"


#: the longest value a message shows whole [characters]
SHOWN_VALUE_CHARS = 80
#: the longest word (a path) a message shows whole [characters]
SHOWN_WORD_CHARS = 1024


def shorten(text: str, limit: int = SHOWN_VALUE_CHARS) -> str:
    """``text``, or its head and tail around ``…(N characters)…`` when longer
    than ``limit``."""
    if len(text) <= limit:
        return text
    keep = max(8, limit // 2 - 12)
    return f"{text[:keep]}…({len(text)} characters)…{text[-8:]}"


def shorten_values(msg: str) -> str:
    """A message with long quoted values and long words shortened
    (:func:`shorten`); linear in the message's length."""
    msg = re.sub(
        rf'"([^"\n]{{{SHOWN_VALUE_CHARS + 1},}})"', lambda m: f'"{shorten(m.group(1))}"', msg
    )
    return re.sub(
        rf"\S{{{SHOWN_WORD_CHARS + 1},}}", lambda m: shorten(m.group(0), SHOWN_WORD_CHARS), msg
    )


def parse_defines(items) -> dict[str, str]:
    """``["key=value", ...]`` (``-D`` arguments) → ``{key: value}``; a malformed
    item is bad input."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key):
            raise BadInputError(
                f"-D {shorten(str(item))!r}: expected KEY=VALUE (KEY a $parameter name)"
            )
        out[key] = value
    return out
