"""Load a scene once: the Mitsuba scene with its materials and lights.

A scene is a Mitsuba 3 scene (docs/design.md §4): an XML file, a Python dict or
``builtin:NAME``. :func:`load_scene` instantiates it once (``optimize=False``,
so meshes keep their identity) and reads what the local model needs:

- the **emitters** (:mod:`localillum.scene.emitters`), area emitters kept as
  emitters and sampled into K point lights at render time;
- the **materials**, one per shape (:mod:`localillum.scene.materials`);
- the **sensor** and its film (size and reconstruction filter).

Everything that a render may vary — resolution, samples per pixel, seed, area
samples, material overrides — is a render-time setting
(:class:`localillum.renderer.RenderConfig`), so one :class:`LoadedScene` serves
every configuration of a sweep. Every problem is a
:class:`~localillum.errors.BadInputError` naming the scene, the object and the
value.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..counters import count
from ..errors import BadInputError
from .emitters import DEFAULT_AREA_SAMPLES, SceneEmitter, scene_emitter
from .materials import ShapeMaterial, instance_material, shape_material
from .names import object_key_name, object_name
from .names import plugin_name as _plugin_name
from .parameters import read_parameters, snapshot
from .source import SceneSource, instantiate, read_source

__all__ = [
    "LoadedScene",
    "load_scene",
    "DEFAULT_AREA_SAMPLES",
    "scene_copy_with_emitter",
    "EmitterScenes",
    "parameter_snapshot",
    "edited_parameters",
    "follow_edits",
    "refuse_edited",
]


@dataclass
class LoadedScene:
    r"""A loaded Mitsuba scene and what the local model reads from it.

    ``film_resolution`` is the scene's own film size (the default render
    resolution); ``emitters`` are in ``mi_scene.emitters()`` order;
    ``materials[i]`` belongs to ``shapes[i]``: ``mi_scene.shapes()`` first,
    then the shapes inside ``shapegroup``\ s, which hits on an ``instance``
    report (:func:`~localillum.gbuffer.shape_index_table` maps them; the
    instances' own entries are never hit).
    """

    source: SceneSource
    mi_scene: Any
    emitters: list[SceneEmitter]
    materials: list[ShapeMaterial]
    shapes: list
    sensor: Any
    film_resolution: tuple[int, int]
    #: per-process caches of data that depend only on the scene (element
    #: shading points, packed lights, ...), keyed by their owner module
    caches: dict = field(default_factory=dict, repr=False)
    #: what the local model approximates or ignores in this scene, one
    #: sentence each (environment maps, participating media, ...): reports show them
    notes: list[str] = field(default_factory=list)
    #: the scene integrator's ``hide_emitters`` (Mitsuba's default: False):
    #: whether primary rays see emitters (the ``emission`` layer, the references)
    hide_emitters: bool = False
    #: ``mi.traverse`` key → digest of its value when the scene was read
    #: (:func:`follow_edits` re-reads a scene edited since)
    snapshot: dict = field(default_factory=dict, repr=False)
    #: the ``mi.traverse`` keys edited before the scene was read again
    #: (:func:`follow_edits`): the Mitsuba scene is no longer what its source
    #: describes; empty for a scene as loaded
    edited: tuple = ()

    @property
    def label(self) -> str:
        return self.source.label

    @property
    def emitter_keys(self) -> list[str]:
        return [e.key for e in self.emitters]

    @property
    def has_specular(self) -> bool:
        return any(m.has_specular for m in self.materials)

    @property
    def light_kinds(self) -> set[str]:
        return {e.kind for e in self.emitters}

    @property
    def delta_only(self) -> bool:
        """Every emitter is a delta light (point, spot, directional)."""
        return all(e.is_delta for e in self.emitters)

    def lights(self, area_samples: int = DEFAULT_AREA_SAMPLES, seed: int = 0) -> list:
        """Every local light; area emitter ``j`` sampled with ``seed + j``."""
        out: list = []
        for e in self.emitters:
            out += e.lights(area_samples, seed + e.index)
        return out

    def with_emitters(self, indices) -> LoadedScene:
        """The same scene lit by the emitters ``indices`` alone, each sampled
        exactly as in the full scene (its own seed offset); the Mitsuba scene
        (geometry, visible emitters) is shared, per-process caches are not."""
        return dataclasses.replace(self, emitters=[self.emitters[i] for i in indices], caches={})

    def resolution(self, override: tuple[int, int] | None = None) -> tuple[int, int]:
        """``override`` (checked) or the film's size."""
        if override is None:
            return self.film_resolution
        w, h = int(override[0]), int(override[1])
        if w <= 0 or h <= 0:
            raise BadInputError(f"{self.label}: resolution {w}x{h} must be positive")
        return w, h

    def content_hash(self) -> str:
        """The scene's identity: the hash of its dependency closure and defines
        (:meth:`~localillum.scene.source.SceneSource.content_hash`)."""
        return self.source.content_hash()

    @property
    def dependencies(self) -> list:
        """Every file the scene reads (absolute paths, in reading order)."""
        return self.source.dependencies


def load_scene(spec: str | os.PathLike | dict, defines: dict | None = None) -> LoadedScene:
    """Load a scene and extract its emitters and materials (see module docs).

    ``defines`` fill ``$key`` parameters of an XML scene (``-D key=value``).
    Every call is counted (:mod:`localillum.counters`, ``"load_scene"``).
    """
    count("load_scene")
    source = read_source(spec, defines)
    if len(source.parse.emitters) < PROGRESS_EMITTERS:
        return _read_scene(source, instantiate(source))
    from ..progress import short_label, stages

    # a large scene: its stages on a terminal (10,000 lights: seconds)
    with stages(["instantiate", "read"], f"load {short_label(source.label)}") as stage:
        stage("instantiate")
        scene = instantiate(source)
        stage("read")  # emitters (their own bar), materials, checks
        return _read_scene(source, scene)


def _read_scene(source: SceneSource, scene, edited: tuple = ()) -> LoadedScene:
    """What the local model reads from the ``mi.Scene`` of ``source``."""
    label = source.label
    if not scene.sensors():
        raise BadInputError(f"{label}: the scene has no sensor (camera)")
    sensor = scene.sensors()[0]
    size = sensor.film().crop_size()
    film_res = (int(size[0]), int(size[1]))
    if film_res[0] <= 0 or film_res[1] <= 0:
        raise BadInputError(
            f"{label}: {object_name('sensor', sensor)}: film size "
            f"{film_res[0]}x{film_res[1]} must be positive (width and height > 0)"
        )
    emitters = list(scene.emitters())
    if not emitters:
        raise BadInputError(f"{label}: the scene has no emitters (lights)")
    key_of = {j: key for key, j in source.parse.emitters}
    params = read_parameters(scene)  # one traversal for emitters, checks and the snapshot
    infos = []
    # a bar on a terminal for large scenes (reading an emitter takes ~1 ms)
    shown = emitters if len(emitters) < PROGRESS_EMITTERS else _bar(emitters, label)
    for e in shown:
        node = source.parse.objects.get(int(e.ptr))
        if node not in key_of:  # every emitter comes from a node of the parse
            raise RuntimeError(f"{label}: {object_name('emitter', e)} is not in the parse")
        infos.append(scene_emitter(label, e, key_of[node], params.objects.get(int(e.ptr))))
        infos[-1].index = len(infos) - 1
    shapes = list(scene.shapes())
    if not shapes:
        raise BadInputError(f"{label}: the scene has no shapes")
    if any(is_instance(sh) for sh in shapes):  # hits report the group's shapes: list them
        shapes += [sh for sh in source.parse.group_shapes if not is_instance(sh)]
    _check_meshes(source, shapes)
    materials = []
    for sh in shapes:
        if is_instance(sh):
            materials.append(instance_material(sh))
            continue
        b = sh.bsdf()
        if b is None:
            raise BadInputError(f"{label}: {object_name('shape', sh)} has no BSDF")
        materials.append(shape_material(label, sh, b))
    _check_finite_parameters(label, params.values)
    notes = [e.note for e in infos if e.note] + _media_notes(shapes)
    notes += _seen_through_notes(infos, shapes)
    integrator = scene.integrator()
    hide = bool(getattr(integrator, "hide_emitters", False)) if integrator is not None else False
    return LoadedScene(
        source,
        scene,
        infos,
        materials,
        shapes,
        sensor,
        film_res,
        notes=notes,
        hide_emitters=hide,
        snapshot=params.snapshot(),
        edited=edited,
    )


def parameter_snapshot(scene) -> dict[str, bytes | str]:
    """``{key: digest}`` of every parameter ``mi.traverse(scene)`` exposes: what
    a user edits with ``params[key] = …; params.update()``."""
    return snapshot(scene)


def edited_parameters(loaded: LoadedScene) -> list[str]:
    """The ``mi.traverse`` keys of ``loaded.mi_scene`` whose values changed
    since it was read (added or removed keys too), sorted."""
    now = parameter_snapshot(loaded.mi_scene)
    keys = set(now) | set(loaded.snapshot)
    return sorted(k for k in keys if now.get(k) != loaded.snapshot.get(k))


def refuse_edited(loaded: LoadedScene, caller: str) -> None:
    """Bad input when ``mi.traverse`` edits changed the scene since it was
    loaded: references are rendered (and cached) from the scene's source, so
    they would not show the edits."""
    changed = sorted(set(loaded.edited) | set(edited_parameters(loaded)))
    if changed:
        more = f" and {len(changed) - 3} more" if len(changed) > 3 else ""
        raise BadInputError(
            f"{caller}: {loaded.label}: the scene was edited through mi.traverse "
            f"({', '.join(changed[:3])}{more}) after loading; Mitsuba references are "
            "rendered from its source and would not show the edits: write the edited "
            "scene to a file or dict and load that (li.render follows such edits)"
        )


def follow_edits(loaded: LoadedScene) -> LoadedScene:
    """``loaded`` itself, or — when ``mi.traverse`` edits (``params.update()``)
    changed its Mitsuba scene since it was read — the scene read again from
    the edited ``mi.Scene``: its emitters, materials, film and notes, with
    fresh caches and :attr:`LoadedScene.edited` naming the keys (its content is no longer
    its source's: references, which are rendered from the source, refuse it)."""
    changed = edited_parameters(loaded)
    if not changed:
        return loaded
    count("follow_edits")
    return _read_scene(
        loaded.source, loaded.mi_scene, edited=tuple(sorted(set(loaded.edited) | set(changed)))
    )


#: scenes with this many emitters show a progress bar while they load
PROGRESS_EMITTERS = 500


def _bar(emitters: list, label: str):
    from ..progress import progress, short_label

    desc = f"load {short_label(label)}: emitters"
    return progress(emitters, total=len(emitters), desc=desc, unit="light")


def is_instance(shape) -> bool:
    """An ``instance`` of a ``shapegroup`` (its hits report the group's shapes)."""
    return shape.class_name() == "Instance"


def _media_notes(shapes) -> list[str]:
    """Participating media are ignored, as Mitsuba's ``direct`` integrator
    ignores them (it neither attenuates nor scatters in a medium)."""
    with_media = [
        sh.id() or sh.class_name()
        for sh in shapes
        if sh.interior_medium() is not None or sh.exterior_medium() is not None
    ]
    if not with_media:
        return []
    return [
        f"participating media (on shape(s) {', '.join(with_media)}) are ignored, as "
        "Mitsuba's direct integrator ignores them: no attenuation, no in-scattering"
    ]


def _seen_through_notes(infos, shapes) -> list[str]:
    """A note when a visible background (``envmap``, ``constant``) lies behind
    a delta-transmission surface (``dielectric``, ``thindielectric``, …):
    neither Mitsuba ``direct`` nor the local model shows it through the
    glass, where a user expects it (the background's mirror image in the
    surface both draw: :mod:`localillum.renderer.mirror`)."""
    import mitsuba as mi

    backgrounds = [e for e in infos if e.kind in ("environment", "ambient") and not e.is_delta]
    backgrounds = [e for e in backgrounds if e.emitter.class_name() != "AttenuatedPoint"]
    if not backgrounds:
        return []
    through = []
    for sh in shapes:
        b = sh.bsdf() if not is_instance(sh) else None
        if b is not None and int(b.flags()) & int(mi.BSDFFlags.DeltaTransmission):
            through.append(object_name("shape", sh))
    if not through:
        return []
    more = f" and {len(through) - 2} more" if len(through) > 2 else ""
    kinds = ", ".join(sorted({_plugin_name(e.emitter) or e.kind for e in backgrounds}))
    return [
        f"the background ({kinds}) behind {', '.join(through[:2])}{more} (delta "
        "transmission) is not seen through it, as in Mitsuba's direct integrator; its "
        "mirror image in that surface is rendered, as Mitsuba does"
    ]


def _check_meshes(source: SceneSource, shapes) -> None:
    """Meshes Mitsuba loads without complaint but cannot render: no faces or
    vertices, or faces that index past the vertex count (a gather out of
    bounds: different pixels on every run)."""

    for sh in shapes:
        if not sh.is_mesh():
            continue
        file = source.file_of(sh)
        what = f"{source.label}: {object_name('shape', sh)}" + (
            f": mesh file '{file}'" if file else ""
        )
        n_v, n_f = int(sh.vertex_count()), int(sh.face_count())
        if n_v == 0 or n_f == 0:
            raise BadInputError(f"{what} has {'no vertices' if n_v == 0 else 'no faces'}")
        top = int(np.asarray(sh.faces_buffer().numpy()).max())
        if top >= n_v:
            raise BadInputError(
                f"{what}: a face uses vertex index {top}, but the mesh has {n_v} vertices "
                f"(indices 0..{n_v - 1})"
            )


def _check_finite_parameters(label: str, values: dict) -> None:
    """Every numeric parameter Mitsuba exposes (``mi.traverse``; ``values``
    from :func:`~localillum.scene.parameters.read_parameters`) must be finite.

    Catches what the light and material readers do not look at (a sensor's
    field of view, a ``diffuse`` reflectance, a shape's transform or vertex
    buffer, a texture's pixels) for XML, dict and builtin scenes alike.
    """
    for key, value in values.items():
        if isinstance(value, (bool, int, str)) or value is None:
            continue
        if isinstance(value, float) and math.isfinite(value):
            continue
        if "Transform" in type(value).__name__:  # (hasattr would match a swizzle)
            value = value.matrix
        try:
            a = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, RuntimeError):
            continue  # not numeric (objects, strings)
        if a.size and not np.isfinite(a).all():
            obj, _, name = key.partition(".")
            owner = object_key_name(obj)
            shown = a.tolist() if a.size <= 16 else f"an array of {a.size} values with NaN/Inf"
            raise BadInputError(f"{label}: {owner}: parameter '{name}' = {shown} is not finite")


def scene_copy_with_emitter(loaded: LoadedScene, key: str | None):
    """A new ``mi.Scene`` of the same source with only emitter ``key``."""
    return instantiate(loaded.source, loaded.source.with_only_emitter(key))


class EmitterScenes:
    """``EmitterScenes(loaded).scene(key)``: a Mitsuba scene lit by emitter
    ``key`` alone, for the per-emitter references.

    When no shape carries an emitter (no ``area`` light: point, spot,
    directional, projector, constant and envmap emitters only), that scene is
    made of ``loaded.mi_scene``'s own objects — its shapes, in order, and the
    one emitter — by ``mi.load_dict`` (:attr:`shared`): nothing is
    instantiated or read again, no kernel is compiled again, and each
    emitter's render costs what a one-emitter scene's does, whatever the
    number of emitters (renders under :meth:`calls`). Its images are bit-identical to
    :func:`scene_copy_with_emitter`'s (tests/test_reference_per_emitter.py).
    A scene with area lights (a shape and its emitter are one object: the
    shape cannot be shared without its light) or with instances (their shape
    groups are not among the scene's shapes): :func:`scene_copy_with_emitter`,
    the source instantiated again per emitter.
    """

    def __init__(self, loaded: LoadedScene):
        self.loaded = loaded
        shapes = list(loaded.mi_scene.shapes())
        # an instance refers to its shape group, which load_dict cannot take
        # from the loaded scene ("Couldn't find key"): instantiate as for area lights
        self.shared = all(sh.emitter() is None and sh.class_name() != "Instance" for sh in shapes)
        self._shapes = shapes
        self._emitters = {e.key: e.emitter for e in loaded.emitters}

    def calls(self):
        """Where its renders run: a shared scene of :data:`EVALUATED_CALLS_MIN`
        or more emitters with Dr.Jit's evaluated (wavefront) calls, where a
        symbolic call traces every emitter alive in the process — the loaded
        scene's N — on every emitter's render (1000 lights: 190 ms per emitter,
        26 ms evaluated); the images are bit-identical
        (tests/test_reference_per_emitter.py). Dr.Jit keeps the calls nested in
        other symbolic operations (a mesh's) symbolic and says so on every
        launch: a notice, silenced here."""
        import contextlib

        if not self.shared or len(self.loaded.emitters) < EVALUATED_CALLS_MIN:
            return contextlib.nullcontext()
        return _evaluated_calls()

    def scene(self, key: str):
        if not self.shared:
            return scene_copy_with_emitter(self.loaded, key)
        import mitsuba as mi

        d: dict = {"type": "scene"}
        for i, sh in enumerate(self._shapes):
            d[f"shape{i:06d}"] = sh
        d["emitter"] = self._emitters[key]
        ids = [(obj, obj.id()) for obj in d.values() if isinstance(obj, mi.Object)]
        try:
            return mi.load_dict(d)
        finally:  # load_dict names each object by its dict key: their own names back
            for obj, oid in ids:
                obj.set_id(oid)


#: shared per-emitter scenes of this many emitters render with evaluated calls
#: (:meth:`EmitterScenes.calls`); below, symbolic ones cost no more
EVALUATED_CALLS_MIN = 64


@contextlib.contextmanager
def _evaluated_calls():
    import drjit as dr

    level = dr.log_level()
    dr.set_log_level(dr.LogLevel.Error if level.value > dr.LogLevel.Error.value else level)
    try:
        with dr.scoped_set_flag(dr.JitFlag.SymbolicCalls, False):
            yield
    finally:
        dr.set_log_level(level)
