"""Lights: Mitsuba emitters → the local model's lights (design.md §4).

``point``, ``spot``, ``directional``, ``constant``, ``attenuated_point`` and
``attenuated_spot`` map to one light each; an ``area`` emitter becomes K
point lights stratified on its surface, each with intensity L·A/K and a
cosine lobe. K (``area_samples``) and the stratification seed are render-time
settings: :meth:`SceneEmitter.lights` draws them on demand. Other emitters
(``envmap``, …) are an error naming the emitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import BadInputError
from ..shading.lights import (
    AmbientLight,
    AreaSampleLight,
    Attenuation,
    DirectionalLight,
    PointLight,
    SpotLight,
)
from .names import object_name, plugin_name

__all__ = [
    "DEFAULT_AREA_SAMPLES",
    "SUPPORTED_EMITTERS",
    "SceneEmitter",
    "scene_emitter",
]

DEFAULT_AREA_SAMPLES = 16

SUPPORTED_EMITTERS = (
    "point",
    "spot",
    "directional",
    "constant",
    "area",
    "attenuated_point",
    "attenuated_spot",
)
_EMITTER_CLASS = {
    "PointLight": "point",
    "SpotLight": "spot",
    "DirectionalEmitter": "directional",
    "ConstantBackgroundEmitter": "constant",
    "AreaLight": "area",
}


@dataclass
class SceneEmitter:
    """One emitter of a loaded scene and its local-model lights.

    ``key`` names it in per-emitter references (its id, else its position in
    the source); ``kind`` is the local light kind (``point``, ``spot``,
    ``directional``, ``ambient`` or ``area``); ``emitter`` is the
    ``mi.Emitter``. Area emitters keep their radiance and are sampled into K
    point lights by :meth:`lights`.
    """

    key: str
    kind: str
    emitter: Any = field(repr=False)
    fixed: list = field(default_factory=list)
    area_where: str = ""
    area_radiance: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def is_delta(self) -> bool:
        return self.kind in ("point", "spot", "directional")

    def lights(self, area_samples: int = DEFAULT_AREA_SAMPLES, seed: int = 0) -> list:
        """The local lights; for an area emitter K = ``area_samples`` stratified
        samples drawn with ``seed`` (cached per (K, seed))."""
        if self.kind != "area":
            return self.fixed
        k = (int(area_samples), int(seed))
        if k not in self._cache:
            self._cache[k] = _area_lights(
                self.area_where, self.emitter, self.area_radiance, k[0], k[1]
            )
        return self._cache[k]


def scene_emitter(label: str, emitter, key: str) -> SceneEmitter:
    """Read one ``mi.Emitter`` (bad input names the scene and the emitter)."""
    out = _emitter_lights(label, emitter, key)
    if isinstance(out, tuple):
        _, where, L = out
        return SceneEmitter(key, "area", emitter, area_where=where, area_radiance=L)
    kinds = {x.kind for x in out}
    return SceneEmitter(key, kinds.pop(), emitter, fixed=out)


def _rgb(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _params(obj) -> dict:
    import mitsuba as mi

    return {k: v for k, v in mi.traverse(obj).items()}


def _scalar(v) -> float:
    return float(np.asarray(v).reshape(-1)[0])


def _emitter_lights(label: str, emitter, key: str) -> list | tuple:
    """The lights of one emitter: a list, or ``("area", where, L)`` for an
    area emitter (sampled at render time, :meth:`SceneEmitter.lights`)."""
    where = f"{label}: {object_name('emitter', emitter)}"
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
            raise BadInputError(
                f"{where}: type 'spot' with a 'texture' (a textured beam) is not supported"
            )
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
        if emitter.get_shape() is None:
            raise BadInputError(f"{where}: area emitter without a shape")
        return ("area", where, _rgb(p["radiance.value"]))
    raise BadInputError(
        f"{where}: type '{plugin_name(emitter) or cls}' has no local-model meaning "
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
