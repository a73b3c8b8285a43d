"""Lights: Mitsuba emitters → the local model's lights (docs/design.md §4).

``point``, ``spot``, ``directional``, ``constant``, ``attenuated_point`` and
``attenuated_spot`` map to one light each; an ``area`` emitter becomes K
point lights stratified on its surface, each with intensity L(x_k)·A/K (the
emitter's radiance, textured or not, at the sample) and a cosine lobe, except
on an analytic ``sphere`` of uniform radiance: there it is one
:class:`~localillum.shading.lights.SphereLight`, K directions on the cone the
sphere subtends at each shading point. K (``area_samples``) and the
stratification seed are render-time settings: :meth:`SceneEmitter.lights`
draws them on demand.

Delta emitters that the local formulas do not describe — ``projector``, a
``spot`` with a texture, a ``point`` or ``spot`` whose intensity is a
spectrum Mitsuba keeps as a texture (e.g. ``blackbody``) — become an
:class:`~localillum.shading.lights.EmitterLight`: Mitsuba's own
``sample_direction`` in the shading kernel, exact as the native formulas.

An ``envmap`` is an ``environment`` emitter with no fixed lights: its local
representation (mean radiance, SH9 or K directional lights) is a render
setting, built by :mod:`localillum.renderer.environment`. A
``directionalarea`` emitter emits only along its surface normal, which
Mitsuba's ``direct`` integrator never connects to (its ``sample_direction``
returns zero): it contributes nothing, there and here, and says so in
:attr:`SceneEmitter.note`. Any other emitter is an error naming it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..counters import count
from ..errors import BadInputError
from ..settings import RENDER_SETTINGS
from ..shading.lights import (
    AmbientLight,
    AreaSampleLight,
    Attenuation,
    DirectionalLight,
    EmitterLight,
    PointLight,
    SphereLight,
    SpotLight,
)
from .names import object_name, plugin_name

__all__ = [
    "DEFAULT_AREA_SAMPLES",
    "SUPPORTED_EMITTERS",
    "SceneEmitter",
    "scene_emitter",
    "stratified_unit_square",
    "mesh_strata",
]

DEFAULT_AREA_SAMPLES = RENDER_SETTINGS["area_samples"].default

SUPPORTED_EMITTERS = (
    "point",
    "spot",
    "directional",
    "constant",
    "area",
    "attenuated_point",
    "attenuated_spot",
    "envmap",
    "projector",
    "directionalarea",
)
_EMITTER_CLASS = {
    "PointLight": "point",
    "SpotLight": "spot",
    "DirectionalEmitter": "directional",
    "ConstantBackgroundEmitter": "constant",
    "AreaLight": "area",
    "EnvironmentMapEmitter": "environment",
    "Projector": "projector",
    "DirectionalArea": "directionalarea",
}
#: scene emitter kinds that are delta lights (a 1-spp reference is exact)
DELTA_KINDS = ("point", "spot", "directional", "projector", "directionalarea")


@dataclass
class SceneEmitter:
    """One emitter of a loaded scene and its local-model lights.

    ``key`` names it in per-emitter references (its id, else its position in
    the source); ``kind`` is the scene emitter kind (``point``, ``spot``,
    ``directional``, ``ambient``, ``area``, ``environment``, ``projector`` or
    ``directionalarea``); ``emitter`` is the ``mi.Emitter``. Area emitters are
    sampled into K point lights by :meth:`lights`; environment emitters have
    no fixed lights (:mod:`localillum.renderer.environment`). ``note`` says
    what the local model approximates or leaves out for this emitter ("" when
    it is exact).
    """

    key: str
    kind: str
    emitter: Any = field(repr=False)
    fixed: list = field(default_factory=list)
    area_where: str = ""
    note: str = ""
    #: the emitter's position in ``mi_scene.emitters()``: its samples use
    #: ``seed + index``, also in a copy of the scene that keeps it alone
    index: int = 0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def is_delta(self) -> bool:
        return self.kind in DELTA_KINDS

    def lights(self, area_samples: int = DEFAULT_AREA_SAMPLES, seed: int = 0) -> list:
        """The local lights; for an area emitter K = ``area_samples`` stratified
        samples drawn with ``seed`` (cached per (K, seed)); none for an
        ``environment`` emitter (its representation is a render setting:
        :func:`localillum.renderer.environment.environment_lights`)."""
        if self.kind != "area":
            return self.fixed
        k = (int(area_samples), int(seed))
        if k not in self._cache:
            self._cache[k] = _area_lights(self.area_where, self.emitter, k[0], k[1])
        return self._cache[k]


def scene_emitter(label: str, emitter, key: str, params: dict | None = None) -> SceneEmitter:
    """Read one ``mi.Emitter`` (bad input names the scene and the emitter).

    ``params``: the emitter's own parameters from the scene's one traversal
    (:class:`localillum.scene.parameters.SceneParameters`), used where they
    are complete (:func:`_own_params`); else the emitter is traversed."""
    eid = emitter.id() or key
    where = f"{label}: emitter '{eid}'"
    kind = _EMITTER_CLASS.get(emitter.class_name())
    if kind == "environment":
        note = (
            f"emitter '{eid}' (envmap): represented as --environment "
            "ambient (mean radiance × k_a), sh9 (9 SH irradiance coefficients, diffuse "
            "only) or directional (K shadowed directional lights from Mitsuba's "
            "importance sampling); the background, and its mirror image in delta-reflection "
            "lobes (smooth conductors, dielectrics, plastic's coating), show the map exactly"
        )
        return SceneEmitter(key, "environment", emitter, area_where=where, note=note)
    if kind == "directionalarea":
        note = (
            f"emitter '{eid}' (directionalarea): emits only along its surface normal; "
            "Mitsuba's direct integrator never samples it, so it adds no light there "
            "nor here"
        )
        return SceneEmitter(key, "directionalarea", emitter, area_where=where, note=note)
    out = _emitter_lights(label, emitter, key, params)
    if out == "area":
        return SceneEmitter(key, "area", emitter, area_where=where)
    if kind == "projector":
        return SceneEmitter(key, "projector", emitter, fixed=out)
    kinds = {x.kind for x in out}
    local = kinds.pop()
    if local == "emitter":  # a textured / spectral native light: its scene kind
        local = kind
    return SceneEmitter(key, local, emitter, fixed=out)


def stratified_unit_square(k: int, seed: int) -> np.ndarray:
    """K stratified points in [0, 1)², (K, 2), deterministic by ``seed``.

    A jittered m × n grid with m·n = K, m the largest divisor of K not above
    √K (one point per cell: 8 × 8 for 64, 8 × 16 for 128); for a prime K,
    K-rooks (Latin hypercube: one point per row and per column of a K × K
    grid, columns permuted by ``seed``). The cells have equal areas and cover
    the square, so an equal-weight sum over the points is unbiased for any K
    (a g × g grid partly filled, for K not a square, was not).
    """
    k = int(k)
    rng = np.random.default_rng(seed)
    m = max(d for d in range(1, math.isqrt(k) + 1) if k % d == 0)
    if m > 1 or k == 1:
        n = k // m
        idx = np.arange(k)
        cell = np.stack([idx % n, idx // n], axis=1).astype(np.float64)
        # u jitters then v jitters: for a square K the points of earlier releases
        jitter = np.stack([rng.uniform(0, 1, k), rng.uniform(0, 1, k)], axis=1)
        return (cell + jitter) / np.array([n, m], np.float64)
    rows = np.arange(k, dtype=np.float64)
    cols = rng.permutation(k).astype(np.float64)
    return np.stack([rows, cols], axis=1) / k + rng.uniform(0, 1, (k, 2)) / k


def _kd_strata(centroid: np.ndarray, area: np.ndarray, k: int) -> list[tuple]:
    """K strata of equal area of a triangle set: ``(face, lo, hi)`` arrays per
    stratum, each piece the part ``lo <= rem < hi`` of triangle ``face`` (``rem``
    the remainder of ``u.y`` that Mitsuba's ``sample_position`` maps into the
    triangle, uniform in area within it).

    Recursive area-weighted bisection (a k-d tree, e.g. Pharr et al., *PBRT*
    4th ed. §7.3.2, on the triangles' centroids): a set of area ``a`` that is
    to give ``k`` strata is cut across the longest axis of its centroids' box
    where the area sorted along that axis reaches ``a·⌊k/2⌋/k`` (the triangle
    the cut falls in is shared, by its remainder), and each side is cut into
    ``⌊k/2⌋`` and ``k − ⌊k/2⌋`` strata. Every stratum has area exactly
    ``A/K`` and is compact in position (on a curved lamp also in normal).
    """
    strata: list[tuple] = []
    todo = [(np.arange(len(area)), np.zeros(len(area)), np.ones(len(area)), int(k))]
    while todo:
        face, lo, hi, n = todo.pop()
        if n == 1:
            strata.append((face, lo, hi))
            continue
        c = centroid[face]
        order = np.argsort(c[:, int(np.argmax(np.ptp(c, axis=0)))], kind="stable")
        face, lo, hi = face[order], lo[order], hi[order]
        piece = area[face] * (hi - lo)
        cum = np.cumsum(piece)
        left = n // 2
        target = cum[-1] * left / n
        i = min(int(np.searchsorted(cum, target, side="left")), len(face) - 1)
        f = (target - (cum[i] - piece[i])) / piece[i] if piece[i] > 0 else 0.0
        cut = lo[i] + min(max(f, 0.0), 1.0) * (hi[i] - lo[i])
        # right first, so that strata come out in the tree's left-to-right order
        todo.append((face[i:], np.r_[cut, lo[i + 1 :]], hi[i:], n - left))
        todo.append((face[: i + 1], lo[: i + 1], np.r_[hi[:i], cut], left))
    return strata


def mesh_strata(mesh, k: int, seed: int) -> np.ndarray:
    """K points of Mitsuba's ``[0, 1)²`` of ``mesh.sample_position``, (K, 2),
    one uniform point in each of K spatially compact strata of equal area.

    A mesh's ``sample_position`` picks the triangle from ``u.y`` in the
    order of its faces (and reuses the remainder), so a 2-D grid of the
    square stratifies nothing in space: on a sphere mesh at K = 16 the
    irradiance of one receiver ranged 0.24–1.47× the analytic value over 20
    seeds. The strata here are the leaves of an area-weighted k-d bisection
    of the triangles (:func:`_kd_strata`); each point is a uniform point of
    its stratum (the stratum's piece by area, ``rem`` uniform in the piece:
    ``u.y`` in Mitsuba's face order) with ``u.x`` uniform, so each point is
    uniform on a patch of area A/K and the equal-weight sum is unbiased.

    Measured (issue 18, the receiver 2 below a sphere-mesh lamp of radius
    0.5, relative spread of its irradiance over 200 seeds): 0.30 at K = 16
    (the Morton order of centroids this replaces: 0.31), 0.059 at K = 64
    (0.10). At K = 16 each stratum is 1/16 of the sphere, across which the
    receiver's view of the surface goes from head-on to edge-on: that spread
    is the lamp's shape, not the strata's (Mitsuba's analytic ``sphere`` on a
    4 × 4 grid: 0.23).
    """
    import mitsuba as mi

    p = mi.traverse(mesh)
    V = np.asarray(p["vertex_positions"], np.float64).reshape(-1, 3)
    F = np.asarray(p["faces"], np.int64).reshape(-1, 3)
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    total = float(a.sum())
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, k)  # where in its stratum's area each point lies
    ux = rng.uniform(0, 1, k)
    if not (total > 0 and np.isfinite(total)):
        return np.stack([ux, (np.arange(k) + t) / k], axis=1)
    w = a / total
    cdf_mitsuba = np.concatenate([[0.0], np.cumsum(w)])
    uy = np.empty(k)
    for s, (face, lo, hi) in enumerate(_kd_strata(V[F].mean(axis=1), a, k)):
        piece = a[face] * (hi - lo)
        cum = np.concatenate([[0.0], np.cumsum(piece)])
        x = t[s] * cum[-1]
        j = min(int(np.searchsorted(cum, x, side="right")) - 1, len(face) - 1)
        frac = (x - cum[j]) / piece[j] if piece[j] > 0 else 0.5
        rem = lo[j] + min(max(frac, 0.0), 1.0) * (hi[j] - lo[j])
        # keep the remainder off the face's ends so float32 rounding of u.y stays in it
        uy[s] = cdf_mitsuba[face[j]] + min(max(rem, 1e-6), 1 - 1e-6) * w[face[j]]
    return np.stack([ux, np.clip(uy, 0.0, np.nextafter(1.0, 0.0))], axis=1)


def _rgb(value) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64).reshape(-1)
    return np.full(3, a[0]) if a.size == 1 else a[:3]


def _params(obj) -> dict:
    import mitsuba as mi

    count("traverse_emitter")
    return {k: v for k, v in mi.traverse(obj).items()}


#: the parameters ``mi.traverse`` gives for an emitter class whose lights are
#: read from the scene's traversal: exactly these keys, or the emitter's own
#: traversal (a ``<ref>``'d intensity appears in the scene's under its first
#: owner only; a textured one has other keys)
_SCENE_KEYS = {"PointLight": frozenset({"sampling_weight", "position", "intensity.value"})}


def _own_params(emitter, params: dict | None) -> dict:
    """``params`` when they are what ``mi.traverse(emitter)`` would give (see
    :data:`_SCENE_KEYS`), else the emitter's own traversal."""
    expected = _SCENE_KEYS.get(emitter.class_name())
    if params is not None and expected is not None and params.keys() == expected:
        return params
    return _params(emitter)


def _scalar(v) -> float:
    return float(np.asarray(v).reshape(-1)[0])


def _emitter_lights(label: str, emitter, key: str, params: dict | None = None) -> list | str:
    """The lights of one emitter: a list, or ``"area"`` for an area emitter
    (sampled at render time, :meth:`SceneEmitter.lights`)."""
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
    p = _own_params(emitter, params)
    if kind == "projector" or (kind in ("point", "spot") and not _plain(p, kind)):
        return [_mitsuba_evaluated(where, emitter, p)]
    if kind == "point":
        return [PointLight(_rgb(p["position"]), _rgb(p["intensity.value"]), name=where)]
    if kind == "spot":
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
        if emitter.get_shape() is None:
            raise BadInputError(f"{where}: area emitter without a shape")
        return "area"
    raise BadInputError(
        f"{where}: type '{plugin_name(emitter) or cls}' has no local-model meaning "
        f"(supported: {', '.join(SUPPORTED_EMITTERS)})"
    )


def _require_constant(where, emitter, p, name):
    if f"{name}.value" not in p:
        raise BadInputError(f"{where}: a textured or spectral '{name}' is not supported")


def _plain(p: dict, kind: str) -> bool:
    """A native point / spot whose intensity (and spot texture) is one RGB value."""
    if "intensity.value" not in p:
        return False
    texture = [k for k in p if k.startswith("texture.")]
    return kind == "point" or not texture or texture == ["texture.value"]


def _mitsuba_evaluated(where: str, emitter, p: dict) -> EmitterLight:
    """A delta emitter left to Mitsuba's ``sample_direction`` (projector,
    textured spot, spectral point): exact by construction.

    It is evaluated once here: an emitter the active variant cannot evaluate
    (a ``blackbody`` intensity in an RGB variant) fails Mitsuba's own
    renderer too, and is bad input naming it.
    """
    import drjit as dr
    import mitsuba as mi

    if "to_world" in p:
        M = np.array(p["to_world"].matrix, dtype=np.float64).reshape(4, 4)
        position = M[:3, 3].copy()
    else:
        position = _rgb(p["position"])
    try:
        it = dr.zeros(mi.Interaction3f, 1)
        _, w = emitter.sample_direction(it, mi.Point2f(0.5, 0.5))
        dr.eval(w)
    except RuntimeError as e:
        msg = " ".join(str(e).split())
        raise BadInputError(
            f"{where}: Mitsuba's {mi.variant()} cannot evaluate this emitter ({msg})"
        ) from None
    return EmitterLight(emitter, position, name=where)


def _sphere_lamp(where: str, emitter, shape, k: int, seed: int) -> SphereLight | None:
    """The :class:`SphereLight` of an area emitter on an analytic ``sphere``
    of uniform radiance that emits outward, or ``None`` (another shape, a
    textured radiance, ``flip_normals``: those are K points on the surface).

    Its K directions per shading point are the stratified unit square mapped
    onto the cone the sphere subtends there. On the documentation scene
    ``shape_sphere_light_analytic`` (a sphere lamp over a glossy floor,
    160×120 against 1024 spp, mean ΔE2000) 64 directions give 0.42, as 256
    do (the floor of the local material), where K points on the surface gave
    0.73 and 0.53 (half of them face away from any receiver; README, "Lights
    and environment maps").
    """
    import mitsuba as mi

    if shape.class_name() != "Sphere":
        return None
    params = mi.traverse(emitter)
    if set(params.keys()) - {"sampling_weight"} != {"radiance.value"}:
        return None  # a textured radiance varies over the sphere
    box = shape.bbox()
    lo, hi = np.asarray(box.min, np.float64).ravel(), np.asarray(box.max, np.float64).ravel()
    half = 0.5 * (hi - lo)
    radius = float(half.mean())
    if not radius > 0 or np.max(np.abs(half - radius)) > 1e-5 * radius:
        return None
    center = 0.5 * (lo + hi)
    ps = shape.sample_position(0.0, mi.Point2f(0.3, 0.6))
    p = np.asarray(ps.p.numpy(), np.float64).ravel()
    n = np.asarray(ps.n.numpy(), np.float64).ravel()
    if not np.dot(n, p - center) > 0:
        return None  # flip_normals: it emits inward
    (L,) = _emitted(where, emitter, ps, 1)
    return SphereLight(center, radius, L, stratified_unit_square(k, seed), name=where)


def _emitted(where: str, emitter, ps, k: int) -> np.ndarray:
    """(k, 3) radiance of ``emitter`` at its ``k`` sampled positions ``ps``,
    seen along the normal (the front side, which emits); a negative or
    non-finite value is bad input."""
    import drjit as dr
    import mitsuba as mi

    si = mi.SurfaceInteraction3f(ps, dr.zeros(mi.Color0f))
    si.wi = mi.Vector3f(0, 0, 1)
    L = np.asarray(mi.Color3f(emitter.eval(si)).numpy(), np.float64).reshape(3, -1).T
    L = np.broadcast_to(L, (k, 3))
    if not np.all(np.isfinite(L)) or np.any(L < 0):
        bad = L[~np.all(np.isfinite(L) & (L >= 0), axis=1)][0]
        raise BadInputError(f"{where}: radiance {bad.tolist()} is negative or not finite")
    return L


def _area_lights(where: str, emitter, k: int, seed: int) -> list:
    """K stratified samples x_k on the emitter's shape, each a point light of
    intensity I_k = L(x_k)·A/K [W/sr] with a cosine lobe; for an analytic
    sphere of uniform radiance, one :class:`SphereLight` of K directions
    (:func:`_sphere_lamp`).

    L(x_k) is Mitsuba's ``emitter.eval`` at the sample (the radiance texture
    at its uv, seen along the normal), so a textured area light is its
    radiance-weighted point lights; ``shape.sample_position`` is uniform in
    area, so the sum estimates the emitted power without bias. Its samples
    are :func:`stratified_unit_square` for analytic shapes (whose square maps
    onto the surface) and :func:`mesh_strata` for meshes (whose square picks
    a triangle with one coordinate).
    """
    import drjit as dr
    import mitsuba as mi

    shape = emitter.get_shape()
    if k < 1:
        raise BadInputError(f"{where}: --area-samples = {k} must be >= 1")
    sphere = _sphere_lamp(where, emitter, shape, k, seed)
    if sphere is not None:
        return [sphere]
    if isinstance(shape, mi.Mesh) and "vertex_positions" in mi.traverse(shape).keys():
        u = mesh_strata(shape, k, seed).astype(np.float32)
    else:
        u = stratified_unit_square(k, seed).astype(np.float32)
    ps = shape.sample_position(0.0, mi.Point2f(u[:, 0], u[:, 1]))
    Lk = _emitted(where, emitter, ps, k)
    sa = shape.surface_area()
    area = float(sa[0]) if dr.is_array_v(sa) else float(sa)
    P = np.broadcast_to(np.asarray(ps.p.numpy(), np.float64).reshape(3, -1).T, (k, 3))
    N = np.broadcast_to(np.asarray(ps.n.numpy(), np.float64).reshape(3, -1).T, (k, 3))
    return [AreaSampleLight(P[j], N[j], Lk[j] * area / k, name=f"{where}[{j}]") for j in range(k)]
