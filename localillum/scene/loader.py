"""Scene loading: Mitsuba XML files, Python dicts and ``builtin:NAME``.

A scene is a Mitsuba 3 scene (design.md §4). :func:`load_scene` loads it with
``optimize=False`` (meshes keep their identity) and reads from it what the
local model needs:

- **lights** from the emitters: ``point``, ``spot``, ``directional``,
  ``constant``, ``attenuated_point``, ``attenuated_spot``; an ``area``
  emitter becomes K point lights stratified on its surface, each with
  intensity L·A/K and a cosine lobe. Other emitters (``envmap``, …) are an
  error naming the emitter.
- **materials** from the BSDFs, one per shape: the ``phong``/``blinnphong``
  plugins directly; ``diffuse`` → k_d; ``roughplastic``/``plastic`` → k_d and
  a Blinn-Phong lobe with k_s = F0(η)·specular_reflectance and α = 2/α_b² − 2
  (Walter et al. 2007, α_b clamped to ≥ 0.01; ``plastic`` is α_b = 0.01);
  ``roughconductor`` → a k_s lobe with the conductor's F0; ``twosided`` →
  two-sided. k_d is read per pixel with ``eval_diffuse_reflectance`` (so
  textures work); k_s, α and the lobe are per shape. The mapping of each
  shape is recorded in :attr:`ShapeMaterial.mapped_from` for reports.

Every problem is a :class:`~localillum.errors.BadInputError` naming the
scene, the object and the value.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BadInputError
from .lights import (
    AmbientLight,
    AreaSampleLight,
    Attenuation,
    DirectionalLight,
    PointLight,
    SpotLight,
)

__all__ = [
    "SceneSource",
    "ShapeMaterial",
    "LoadedScene",
    "load_scene",
    "DEFAULT_AREA_SAMPLES",
    "SUPPORTED_EMITTERS",
    "SUPPORTED_BSDFS",
]

DEFAULT_AREA_SAMPLES = 16
#: Beckmann roughness below which the Walter mapping is clamped (α_phong ≈ 2·10⁴).
MIN_ROUGHNESS = 0.01

SUPPORTED_EMITTERS = (
    "point",
    "spot",
    "directional",
    "constant",
    "area",
    "attenuated_point",
    "attenuated_spot",
)
SUPPORTED_BSDFS = (
    "phong",
    "blinnphong",
    "diffuse",
    "roughplastic",
    "plastic",
    "roughconductor",
    "twosided",
)

_EMITTER_CLASS = {
    "PointLight": "point",
    "SpotLight": "spot",
    "DirectionalEmitter": "directional",
    "ConstantBackgroundEmitter": "constant",
    "AreaLight": "area",
}
_BSDF_CLASS = {
    "SmoothDiffuse": "diffuse",
    "RoughPlastic": "roughplastic",
    "SmoothPlastic": "plastic",
    "RoughConductor": "roughconductor",
    "TwoSided": "twosided",
    "TwoSidedBRDF": "twosided",
}


# --------------------------------------------------------------------------- sources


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

    def content_hash(self) -> str:
        """SHA-256 of the scene content (for caches keyed by scene)."""
        h = hashlib.sha256()
        if self.kind == "xml":
            h.update(self.text.encode())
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


# --------------------------------------------------------------------------- materials


@dataclass
class ShapeMaterial:
    """The local-model material of one shape (k_d is evaluated per pixel)."""

    shape_id: str
    bsdf_id: str
    bsdf_type: str
    lobe: str  # "phong" | "blinn-phong"
    k_s: np.ndarray
    alpha: float
    two_sided: bool
    mapped_from: str
    bsdf: Any = field(repr=False, default=None)  # the mi.BSDF (the twosided inner one if wrapped)
    k_a_texture: Any = field(repr=False, default=None)  # None: k_a = k_d
    k_s_texture: Any = field(repr=False, default=None)  # spatially varying k_s (plugins)

    @property
    def has_specular(self) -> bool:
        return bool(np.any(self.k_s > 0)) or self.k_s_texture is not None


def _rgb(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _tex_const(tex) -> np.ndarray | None:
    """RGB of a constant texture, None if it varies in space."""
    import mitsuba as mi

    if tex is None:
        return None
    if tex.is_spatially_varying():
        return None
    si = mi.SurfaceInteraction3f()
    return _rgb(np.asarray(tex.eval(si)).reshape(-1))


def _fresnel_f0_dielectric(eta: float) -> float:
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def _walter_alpha(alpha_b: float) -> float:
    """Phong exponent from Beckmann roughness: α_p = 2/α_b² − 2 (Walter et al. 2007)."""
    a = max(float(alpha_b), MIN_ROUGHNESS)
    return max(2.0 / (a * a) - 2.0, 0.0)


def _params(obj) -> dict:
    import mitsuba as mi

    return {k: v for k, v in mi.traverse(obj).items()}


def _scalar(v) -> float:
    return float(np.asarray(v).reshape(-1)[0])


def _material(label: str, shape, bsdf, two_sided: bool = False) -> ShapeMaterial:
    sid = shape.id() or "shape"
    bid = bsdf.id() or "bsdf"
    where = f"{label}: shape '{sid}', BSDF '{bid}'"
    if hasattr(bsdf, "is_phong") and hasattr(bsdf, "specular_reflectance"):
        k_s = _tex_const(bsdf.specular_reflectance)
        amb = getattr(bsdf, "ambient_reflectance", None)
        k_a_tex = None if amb is None or amb is bsdf.diffuse_reflectance else amb
        return ShapeMaterial(
            sid,
            bid,
            "phong" if bsdf.is_phong else "blinnphong",
            "phong" if bsdf.is_phong else "blinn-phong",
            np.zeros(3) if k_s is None else k_s,
            float(bsdf.exponent),
            two_sided,
            "exact (plugin)",
            bsdf,
            k_a_tex,
            None if k_s is not None else bsdf.specular_reflectance,
        )
    cls = bsdf.class_name()
    kind = _BSDF_CLASS.get(cls)
    p = _params(bsdf)
    if kind == "twosided":
        inner = [v for v in _nested_bsdfs(bsdf)]
        if not inner:
            raise BadInputError(f"{where}: twosided without a nested BSDF")
        return _material(label, shape, inner[0], two_sided=True)
    if kind == "diffuse":
        return ShapeMaterial(
            sid,
            bid,
            "diffuse",
            "blinn-phong",
            np.zeros(3),
            1.0,
            two_sided,
            "diffuse → k_d (exact)",
            bsdf,
        )
    if kind in ("roughplastic", "plastic"):
        eta = _scalar(p.get("eta", 1.5)) if "eta" in p else _eta_from_str(bsdf, 1.49)
        spec = _rgb(p["specular_reflectance.value"]) if "specular_reflectance.value" in p else 1.0
        alpha_b = _scalar(p["alpha"]) if "alpha" in p else MIN_ROUGHNESS
        if "alpha_u" in p:
            alpha_b = math.sqrt(_scalar(p["alpha_u"]) * _scalar(p["alpha_v"]))
        k_s = _fresnel_f0_dielectric(eta) * np.broadcast_to(spec, 3).astype(np.float64)
        a = _walter_alpha(alpha_b)
        return ShapeMaterial(
            sid,
            bid,
            kind,
            "blinn-phong",
            k_s,
            a,
            two_sided,
            f"{kind} → k_d + Blinn-Phong (k_s = F0(η={eta:.3g})·spec = {k_s[0]:.3g}, "
            f"α = 2/α_b² − 2 = {a:.3g} from α_b = {alpha_b:.3g})",
            bsdf,
        )
    if kind == "roughconductor":
        eta = _rgb(p["eta.value"]) if "eta.value" in p else np.full(3, 0.2)
        k = _rgb(p["k.value"]) if "k.value" in p else np.full(3, 3.9)
        spec = _rgb(p["specular_reflectance.value"]) if "specular_reflectance.value" in p else 1.0
        f0 = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2) * spec
        alpha_b = _scalar(p["alpha"]) if "alpha" in p else 0.1
        if "alpha_u" in p:
            alpha_b = math.sqrt(_scalar(p["alpha_u"]) * _scalar(p["alpha_v"]))
        a = _walter_alpha(alpha_b)
        return ShapeMaterial(
            sid,
            bid,
            kind,
            "blinn-phong",
            f0,
            a,
            two_sided,
            f"roughconductor → Blinn-Phong lobe (k_s = F0 = {np.round(f0, 3).tolist()}, "
            f"α = {a:.3g} from α_b = {alpha_b:.3g}), k_d = 0",
            bsdf,
        )
    raise BadInputError(
        f"{where}: BSDF type {cls} has no local-model mapping "
        f"(supported: {', '.join(SUPPORTED_BSDFS)})"
    )


def _eta_from_str(bsdf, default: float) -> float:
    m = re.search(r"eta = \[?([0-9.eE+-]+)", str(bsdf))
    return float(m.group(1)) if m else default


def _nested_bsdfs(bsdf) -> list:
    """The BSDF(s) a ``twosided`` wraps (its traversal's child objects)."""
    import mitsuba as mi

    class _Children(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.found = []

        def put(self, name, obj, flags=0):
            if isinstance(obj, mi.BSDF):
                self.found.append(obj)

        def put_value(self, *args):
            pass

        def put_object(self, name, obj, flags=0):
            self.put(name, obj, flags)

    cb = _Children()
    bsdf.traverse(cb)
    return cb.found


# --------------------------------------------------------------------------- lights


def _emitter_lights(label: str, emitter, key: str, area_samples: int, seed: int) -> list:

    eid = emitter.id() or key
    where = f"{label}: emitter '{eid}'"
    if hasattr(emitter, "intensity_rgb"):  # localillum plugins
        att = Attenuation(
            emitter.constant_attenuation,
            emitter.linear_attenuation,
            emitter.quadratic_attenuation,
            owner=where,
        )
        if hasattr(emitter, "cutoff_angle"):
            return [
                SpotLight(
                    np.array(emitter.position),
                    np.array(emitter.direction),
                    np.array(emitter.intensity_rgb),
                    falloff="cosine",
                    cutoff_angle=emitter.cutoff_angle,
                    exponent=emitter.exponent,
                    attenuation=att,
                    ambient=np.array(emitter.ambient_rgb),
                    name=where,
                    to_local=np.array(emitter.to_local.matrix, np.float64).reshape(4, 4)[:3, :3],
                )
            ]
        return [
            PointLight(
                np.array(emitter.position),
                np.array(emitter.intensity_rgb),
                att,
                ambient=np.array(emitter.ambient_rgb),
                name=where,
            )
        ]
    cls = emitter.class_name()
    kind = _EMITTER_CLASS.get(cls)
    p = _params(emitter)
    if kind == "point":
        _require_constant(where, emitter, p, "intensity")
        return [PointLight(_rgb(p["position"]), _rgb(p["intensity.value"]), name=where)]
    if kind == "spot":
        _require_constant(where, emitter, p, "intensity")
        if (
            "texture.value" not in p
            and "texture" in str(emitter)
            and "UniformSpectrum" not in str(emitter)
        ):
            raise BadInputError(f"{where}: textured spot lights are not supported")
        M = np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        axis = M[:3, :3] @ np.array([0, 0, 1.0])
        tex = _rgb(p["texture.value"]) if "texture.value" in p else np.ones(3)
        return [
            SpotLight(
                M[:3, 3].copy(),
                axis,
                _rgb(p["intensity.value"]) * tex,
                falloff="linear",
                cutoff_angle=_scalar(p["cutoff_angle"]),
                beam_width=_scalar(p["beam_width"]),
                name=where,
                to_local=np.array(p["to_world"].inverse().matrix, np.float64).reshape(4, 4)[:3, :3],
            )
        ]
    if kind == "directional":
        _require_constant(where, emitter, p, "irradiance")
        M = np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        return [
            DirectionalLight(
                M[:3, :3] @ np.array([0, 0, 1.0]), _rgb(p["irradiance.value"]), name=where
            )
        ]
    if kind == "constant":
        _require_constant(where, emitter, p, "radiance")
        return [AmbientLight(_rgb(p["radiance.value"]), name=where)]
    if kind == "area":
        _require_constant(where, emitter, p, "radiance")
        return _area_lights(where, emitter, _rgb(p["radiance.value"]), area_samples, seed)
    raise BadInputError(
        f"{where}: emitter type {cls} has no local-model meaning "
        f"(supported: {', '.join(SUPPORTED_EMITTERS)})"
    )


def _require_constant(where, emitter, p, name):
    if f"{name}.value" not in p:
        raise BadInputError(f"{where}: a textured or spectral '{name}' is not supported")


def _area_lights(where: str, emitter, L: np.ndarray, k: int, seed: int) -> list:
    """K stratified samples on the emitter's shape, each I = L·A/K with a cosine lobe."""
    import drjit as dr
    import mitsuba as mi

    shape = emitter.get_shape()
    if shape is None:
        raise BadInputError(f"{where}: area emitter without a shape")
    if k < 1:
        raise BadInputError(f"{where}: --area-samples = {k} must be >= 1")
    g = int(math.ceil(math.sqrt(k)))
    rng = np.random.default_rng(seed)
    idx = np.arange(k)
    u = ((idx % g) + rng.uniform(0, 1, k)) / g
    v = ((idx // g) + rng.uniform(0, 1, k)) / int(math.ceil(k / g))
    ps = shape.sample_position(0.0, mi.Point2f(u.astype(np.float32), v.astype(np.float32)))
    sa = shape.surface_area()
    area = float(sa[0]) if dr.is_array_v(sa) else float(sa)
    P = np.broadcast_to(np.asarray(ps.p.numpy(), np.float64).reshape(3, -1).T, (k, 3))
    N = np.broadcast_to(np.asarray(ps.n.numpy(), np.float64).reshape(3, -1).T, (k, 3))
    I = L * area / k
    return [AreaSampleLight(P[j], N[j], I, name=f"{where}[{j}]") for j in range(k)]


# --------------------------------------------------------------------------- the scene


@dataclass
class LoadedScene:
    """A loaded Mitsuba scene and what the local model reads from it."""

    source: SceneSource
    mi_scene: Any
    lights: list
    emitter_keys: list[str]
    materials: list[ShapeMaterial]  # index = shape index in scene.shapes()
    shapes: list
    sensor: Any
    resolution: tuple[int, int]
    area_samples: int

    @property
    def label(self) -> str:
        return self.source.label

    @property
    def has_specular(self) -> bool:
        return any(m.has_specular for m in self.materials)

    @property
    def light_kinds(self) -> set[str]:
        return {x.kind for x in self.lights}

    def content_hash(self) -> str:
        h = hashlib.sha256(self.source.content_hash().encode())
        h.update(json.dumps([self.resolution, self.area_samples]).encode())
        return h.hexdigest()


def _load_source(spec, resolution) -> SceneSource:
    if isinstance(spec, dict):
        return SceneSource("<dict>", "dict", data=spec)
    spec = str(spec)
    if spec.startswith("builtin:"):
        from .builtin import builtin_scene_dict

        name = spec.split(":", 1)[1]
        return SceneSource(spec, "builtin", data=builtin_scene_dict(name, resolution), name=name)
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
    return SceneSource(str(path), "xml", text=text, base_dir=str(path.resolve().parent))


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


def _mitsuba_message(e: Exception) -> str:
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
            return mi.load_string(text, optimize=False)
        return mi.load_dict(data, optimize=False)
    except BadInputError:
        raise
    except Exception as e:
        raise BadInputError(f"{source.label}: {_mitsuba_message(e)}") from None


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


def load_scene(
    spec: str | os.PathLike | dict,
    *,
    resolution: tuple[int, int] | None = None,
    area_samples: int = DEFAULT_AREA_SAMPLES,
    seed: int = 0,
) -> LoadedScene:
    """Load a scene and extract its lights and materials (see module docs)."""
    if resolution is not None and (resolution[0] <= 0 or resolution[1] <= 0):
        raise BadInputError(f"resolution {resolution[0]}x{resolution[1]} must be positive")
    source = _load_source(spec, resolution)
    scene = instantiate(source)
    label = source.label
    if not scene.sensors():
        raise BadInputError(f"{label}: the scene has no sensor (camera)")
    sensor = scene.sensors()[0]
    if resolution is None:
        size = sensor.film().crop_size()
        resolution = (int(size[0]), int(size[1]))
        if resolution[0] <= 0 or resolution[1] <= 0:
            raise BadInputError(
                f"{label}: sensor '{sensor.id() or 'sensor'}': film size "
                f"{resolution[0]}x{resolution[1]} must be positive (width and height > 0)"
            )
    keys = source.emitter_keys()
    lights: list = []
    emitters = list(scene.emitters())
    if not emitters:
        raise BadInputError(f"{label}: the scene has no emitters (lights)")
    for j, e in enumerate(emitters):
        key = e.id() or (keys[j] if j < len(keys) else f"emitter_{j}")
        lights += _emitter_lights(label, e, key, area_samples, seed + j)
    shapes = list(scene.shapes())
    if not shapes:
        raise BadInputError(f"{label}: the scene has no shapes")
    materials = []
    for sh in shapes:
        b = sh.bsdf()
        if b is None:
            raise BadInputError(f"{label}: shape '{sh.id()}' has no BSDF")
        materials.append(_material(label, sh, b))
    _check_finite_parameters(label, scene)
    return LoadedScene(
        source, scene, lights, keys, materials, shapes, sensor, resolution, area_samples
    )


def _check_finite_parameters(label: str, scene) -> None:
    """Every numeric parameter Mitsuba exposes (``mi.traverse``) must be finite.

    Catches what the light and material readers do not look at (a sensor's
    field of view, a ``diffuse`` reflectance, a shape's transform or vertex
    buffer, a texture's pixels) for XML, dict and builtin scenes alike.
    """
    import mitsuba as mi

    params = mi.traverse(scene)
    for key in params.keys():
        value = params[key]
        if isinstance(value, (bool, int, str)) or value is None:
            continue
        if hasattr(value, "matrix"):
            value = value.matrix
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, RuntimeError):
            continue  # not numeric (objects, strings)
        if a.size and not np.all(np.isfinite(a)):
            obj, _, name = key.partition(".")
            shown = a.tolist() if a.size <= 16 else f"an array of {a.size} values with NaN/Inf"
            raise BadInputError(
                f"{label}: object '{obj}': parameter '{name}' = {shown} is not finite"
            )


def scene_copy_with_emitter(loaded: LoadedScene, key: str | None):
    """A new ``mi.Scene`` of the same source with only emitter ``key``."""
    return instantiate(loaded.source, loaded.source.with_only_emitter(key))
