r"""Built-in scenes: ``builtin:NAME`` and ``localillum scenes`` (docs/design.md §4, §8).

Every scene is a Mitsuba 3 scene dict for ``mi.load_dict`` (load it with
``optimize=False`` so shapes keep their identity). All of them share:

- a ``perspective`` sensor with an ``hdrfilm`` (``box`` reconstruction filter,
  ``rgb``, float32) and a ``stratified`` sampler with one un-jittered sample
  per pixel (pixel-centre rays, docs/design.md §3);
- the integrator ``{"type": "direct", "hide_emitters": True}``;
- a meaningful dict key for every shape, BSDF and emitter (Mitsuba uses it as
  the object id, so ``shape.id()``, ``bsdf.id()`` and ``emitter.id()`` name
  them in error messages and per-shape tables).

Geometry (UV spheres, bowls, height fields, quads, boxes, model matrices with
the normal matrix G = (M⁻¹)ᵀ applied in NumPy) comes from
:mod:`localillum.scene.geometry`.

How a generated mesh gets its BSDF: it becomes an ``mi.Mesh`` built in Python
(``mi.Mesh(key, V, F, props, has_vertex_normals=True)``, buffers filled
through ``mi.traverse``) whose ``props["bsdf"]`` is an already-instantiated
BSDF (``mi.load_dict({"type": ..., "id": ...})``). ``mi.load_dict`` keeps
the mesh object and its BSDF as they are and names the shape after its dict
key. The mesh objects therefore belong to the Mitsuba variant that was active
when the scene was built: call :func:`builtin_scene_dict` after
:func:`localillum.variant.set_variant`. Emitters stay plain dicts (top-level
keys, and the Cornell box's ``area`` light on a ``rectangle`` dict), so the
scene loader can keep one emitter at a time. Loading the same dict again
reuses the same mesh objects (that works). Note that ``mi.load_dict`` renames
an instantiated object stored directly under a dict key to that key, so a
shared BSDF object is never put in the dict itself, only inside meshes.

Tags: ``implementation`` (the local model equals Mitsuba per pixel by
construction: ``phong``/``blinnphong`` BSDFs, delta lights, a ``constant``
emitter only on specular-free materials), ``ambient`` (needs ambient occlusion
on to be exact), ``model`` (physically based BSDFs or area lights: the local
model is an approximation) and ``failure`` (a docs/design.md §8 failure case).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from .. import oracle
from ..errors import BadInputError
from ..gbuffer import box_film, pixel_centre_sampler
from .geometry import (
    TriangleMesh,
    box,
    height_field,
    hemisphere,
    make_mesh,
    quad,
    rotate,
    scale,
    to_mitsuba_mesh,
    transform_mesh,
    translate,
    uv_sphere,
)

__all__ = [
    "BuiltinScene",
    "BUILTIN_SCENES",
    "get_builtin",
    "builtin_scene_dict",
    "NORMAL_MATRIX_TRANSFORM",
    "NORMAL_MATRIX_SEGMENTS",
    "half_vector_pixel",
]

Resolution = tuple[int, int]


def _bsdf(key: str, spec: dict):
    """Instantiate a BSDF dict with id ``key`` (nested BSDFs get ``key.inner``)."""
    import mitsuba as mi

    spec = dict(spec)
    if isinstance(spec.get("material"), dict):
        spec["material"] = {**spec["material"], "id": f"{key}.inner"}
    return mi.load_dict({**spec, "id": key})


def _rgb(value: float | Sequence[float]) -> dict:
    v = [float(x) for x in np.broadcast_to(np.asarray(value, np.float64), 3)]
    return {"type": "rgb", "value": v}


def _phong(k_d, k_s, exponent: float, lobe: str = "blinnphong") -> dict:
    """A ``phong`` / ``blinnphong`` plugin BSDF dict."""
    return {
        "type": lobe,
        "diffuse_reflectance": _rgb(k_d),
        "specular_reflectance": _rgb(k_s),
        "exponent": float(exponent),
    }


def _look_at(origin, target, up=(0.0, 1.0, 0.0)):
    import mitsuba as mi

    return mi.ScalarTransform4f().look_at(
        origin=[float(x) for x in origin],
        target=[float(x) for x in target],
        up=[float(x) for x in up],
    )


def _point(position, intensity) -> dict:
    return {"type": "point", "position": [float(x) for x in position], "intensity": _rgb(intensity)}


def _directional(direction, irradiance) -> dict:
    return {
        "type": "directional",
        "direction": [float(x) for x in direction],
        "irradiance": _rgb(irradiance),
    }


def _check_resolution(resolution, default: Resolution) -> Resolution:
    if resolution is None:
        return default
    try:
        w, h = resolution
    except (TypeError, ValueError):
        raise BadInputError(f"resolution {resolution!r} must be (width, height)") from None
    if isinstance(w, bool) or isinstance(h, bool):
        raise BadInputError(f"resolution {resolution!r} must be two positive integers")
    try:
        wi, hi = int(w), int(h)
    except (TypeError, ValueError):
        raise BadInputError(f"resolution {resolution!r} must be two positive integers") from None
    if wi != w or hi != h or wi <= 0 or hi <= 0:
        raise BadInputError(f"resolution {resolution!r} must be two positive integers")
    return wi, hi


def _sensor(resolution: Resolution, to_world, fov: float, fov_axis: str = "x") -> dict:
    w, h = resolution
    return {
        "type": "perspective",
        "fov": float(fov),
        "fov_axis": fov_axis,
        "near_clip": 1e-3,
        "far_clip": 1e3,
        "to_world": to_world,
        "film": box_film(w, h),
        "sampler": pixel_centre_sampler(),
    }


def _scene(sensor: dict, objects: dict) -> dict:
    return {
        "type": "scene",
        "integrator": {"type": "direct", "hide_emitters": True},
        "sensor": sensor,
        **objects,
    }


def _shapes(meshes: dict[str, tuple[TriangleMesh, Any]]) -> dict:
    """``{key: mi.Mesh}`` from ``{key: (mesh, bsdf object)}``."""
    return {key: to_mitsuba_mesh(key, mesh, bsdf) for key, (mesh, bsdf) in meshes.items()}


# ---------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------

_SPHERE_FINE = (64, 128)


def _two_spheres_on_ground(mat_left, mat_right, mat_ground) -> dict[str, tuple]:
    sphere = uv_sphere(*_SPHERE_FINE)
    ground = quad((9.0, 6.0), 1, 1)
    return {
        "sphere_left": (transform_mesh(sphere, translate((-1.25, 1.0, 0.0))), mat_left),
        "sphere_right": (transform_mesh(sphere, translate((1.25, 1.0, 0.0))), mat_right),
        "ground": (transform_mesh(ground, translate((0.0, 0.0, 0.5))), mat_ground),
    }


def _spheres_camera(resolution: Resolution) -> dict:
    return _sensor(resolution, _look_at((0.0, 3.0, 6.6), (0.0, 0.75, 0.0)), fov=45.0)


def build_spheres(resolution: Resolution | None = None) -> dict:
    """Two fine spheres (``phong``, ``blinnphong``) on a ground quad, five delta lights."""
    res = _check_resolution(resolution, (384, 256))
    mat_phong = _bsdf("mat_phong", _phong((0.70, 0.22, 0.16), 0.4, 40.0, "phong"))
    mat_blinn = _bsdf("mat_blinnphong", _phong((0.16, 0.32, 0.72), 0.5, 120.0, "blinnphong"))
    mat_ground = _bsdf("mat_ground", _phong(0.55, 0.04, 10.0, "blinnphong"))
    spot_target = (0.0, 0.5, 0.0)
    return _scene(
        _spheres_camera(res),
        {
            **_shapes(_two_spheres_on_ground(mat_phong, mat_blinn, mat_ground)),
            "point_key": _point((-3.5, 5.0, 3.0), 14.0),
            "attenuated_point_fill": {
                "type": "attenuated_point",
                "position": [3.5, 3.0, 3.5],
                "intensity": _rgb((2.4, 2.2, 2.0)),
                "constant_attenuation": 0.5,
                "linear_attenuation": 0.25,
                "quadratic_attenuation": 0.15,
            },
            "spot_top": {
                "type": "spot",
                "to_world": _look_at((0.5, 6.0, 1.5), spot_target),
                "intensity": _rgb(12.0),
                "cutoff_angle": 30.0,
            },
            "attenuated_spot_back": {
                "type": "attenuated_spot",
                "to_world": _look_at((-4.5, 4.0, -3.0), (-1.25, 1.0, 0.0)),
                "intensity": _rgb((14.0, 12.0, 9.0)),
                "cutoff_angle": 40.0,
                "exponent": 4.0,
            },
            "sun": _directional((0.45, -1.0, -0.35), (0.25, 0.25, 0.3)),
        },
    )


def build_three_spheres(resolution: Resolution | None = None) -> dict:
    """The benchmark's full frame: three Blinn-Phong spheres on a ground quad,
    a ``point``, a ``spot``, a ``directional`` and an ``attenuated_point`` light.

    Tessellated UV spheres (64 × 128) with ``blinnphong`` BSDFs: the local
    model equals Mitsuba per pixel (``localillum bench`` times it).
    """
    res = _check_resolution(resolution, (1024, 1024))
    sphere = uv_sphere(*_SPHERE_FINE)
    meshes = {}
    for j, (x, k_d) in enumerate(
        [(-2.2, (0.7, 0.2, 0.15)), (0.0, (0.2, 0.6, 0.25)), (2.2, (0.15, 0.3, 0.7))]
    ):
        mat = _bsdf(f"mat_{j}", _phong(k_d, 0.4, 60.0))
        meshes[f"sphere_{j}"] = (transform_mesh(sphere, translate((x, 1.0, 0.0))), mat)
    ground = transform_mesh(quad((12.0, 8.0), 1, 1), translate((0.0, 0.0, 0.5)))
    meshes["ground"] = (ground, _bsdf("mat_ground", _phong(0.55, 0.05, 10.0)))
    return _scene(
        _sensor(res, _look_at((0.0, 3.5, 7.0), (0.0, 0.8, 0.0)), fov=45.0),
        {
            **_shapes(meshes),
            "point": _point((-3.5, 5.0, 3.0), 14.0),
            "spot": {
                "type": "spot",
                "to_world": _look_at((0.5, 6.0, 1.5), (0.0, 0.5, 0.0)),
                "intensity": _rgb(12.0),
                "cutoff_angle": 35.0,
            },
            "sun": _directional((0.45, -1.0, -0.35), (0.25, 0.25, 0.3)),
            "fill": {
                "type": "attenuated_point",
                "position": [3.5, 3.0, 3.5],
                "intensity": _rgb((2.4, 2.2, 2.0)),
                "constant_attenuation": 0.5,
                "linear_attenuation": 0.25,
                "quadratic_attenuation": 0.15,
            },
        },
    )


def build_spheres_ambient(resolution: Resolution | None = None) -> dict:
    """The ``spheres`` layout, diffuse only (k_s = 0), a ``constant`` emitter and a point light."""
    res = _check_resolution(resolution, (384, 256))
    mat_phong = _bsdf("mat_phong_diffuse", _phong((0.70, 0.22, 0.16), 0.0, 40.0, "phong"))
    mat_blinn = _bsdf("mat_blinnphong_diffuse", _phong((0.16, 0.32, 0.72), 0.0, 120.0))
    mat_ground = _bsdf("mat_ground_diffuse", _phong(0.55, 0.0, 10.0))
    return _scene(
        _spheres_camera(res),
        {
            **_shapes(_two_spheres_on_ground(mat_phong, mat_blinn, mat_ground)),
            "ambient": {"type": "constant", "radiance": _rgb(0.25)},
            "point_key": _point((-3.5, 5.0, 3.0), 20.0),
        },
    )


def build_shadowed_sphere(resolution: Resolution | None = None) -> dict:
    """A sphere floating above a plane, one point light above it: a big shadow."""
    res = _check_resolution(resolution, (256, 256))
    mat_sphere = _bsdf("mat_sphere", _phong((0.75, 0.6, 0.2), 0.3, 60.0))
    mat_plane = _bsdf("mat_plane", _phong(0.6, 0.0, 1.0))
    return _scene(
        _sensor(res, _look_at((0.0, 4.2, 5.0), (0.0, 0.6, 0.0)), fov=45.0),
        {
            **_shapes(
                {
                    "sphere": (
                        transform_mesh(uv_sphere(48, 96), translate((0.0, 1.6, 0.0))),
                        mat_sphere,
                    ),
                    "plane": (quad((6.0, 6.0)), mat_plane),
                }
            ),
            "point_above": _point((0.4, 5.0, -0.3), 25.0),
        },
    )


def _dome(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """A gently curved convex cap with a small ripple (max slope < tan 25°)."""
    return 0.25 * (1.0 - 0.5 * (x * x + z * z)) + 0.02 * np.sin(3.0 * x) * np.sin(2.0 * z)


def build_diffuse_sun(resolution: Resolution | None = None) -> dict:
    """A fine, gently curved diffuse height field under one unoccluded sun.

    The surface's slope stays below tan 25° and the sun is 60° above the
    horizon, so every face sees the sun (n·l > 0) and no shadow ray can hit the
    surface again: nothing shadows anything.
    """
    res = _check_resolution(resolution, (256, 256))
    mat = _bsdf("mat_diffuse", _phong((0.65, 0.55, 0.4), 0.0, 1.0))
    elevation = math.radians(60.0)
    direction = (-math.cos(elevation) * 0.6, -math.sin(elevation), -math.cos(elevation) * 0.8)
    return _scene(
        _sensor(res, _look_at((0.0, 3.0, 1.6), (0.0, 0.1, 0.0)), fov=45.0),
        {
            **_shapes({"height_field": (height_field(_dome, 96, 96, (2.0, 2.0)), mat)}),
            "sun": _directional(direction, 2.0),
        },
    )


def build_coarse_sphere(resolution: Resolution | None = None) -> dict:
    """An 8 × 16 sphere with a tight Blinn-Phong highlight (α = 200), one point light."""
    res = _check_resolution(resolution, (256, 256))
    mat = _bsdf("mat_tight", _phong((0.25, 0.3, 0.6), 0.6, 200.0))
    return _scene(
        _sensor(res, _look_at((0.0, 0.6, 4.0), (0.0, 0.0, 0.0)), fov=40.0),
        {
            **_shapes({"sphere_coarse": (uv_sphere(8, 16), mat)}),
            "point_key": _point((1.8, 2.0, 3.5), 16.0),
        },
    )


#: Camera and highlight geometry of ``large-triangle-highlight``.
_LTH_CAMERA = np.array([0.0, 3.4, 2.6])
_LTH_HALF = 1.5  # the quad is [−1.5, 1.5]² in xz


def build_large_triangle_highlight(resolution: Resolution | None = None) -> dict:
    """One quad of two big triangles; a point light close above one triangle's middle.

    The light sits 0.4 m from the centroid of triangle 0 along the mirror
    direction of the view, so the tight Phong highlight (α = 150) is centred
    inside that triangle, far from every vertex.
    """
    res = _check_resolution(resolution, (256, 256))
    mesh = quad((2 * _LTH_HALF, 2 * _LTH_HALF))
    centroid = mesh.positions[mesh.faces[0]].mean(axis=0)
    n = np.array([0.0, 1.0, 0.0])
    v = oracle.normalize(_LTH_CAMERA - centroid)
    r = 2.0 * np.dot(n, v) * n - v
    light = centroid + 0.4 * r
    mat = _bsdf("mat_tight_phong", _phong((0.3, 0.45, 0.3), 0.6, 150.0, "phong"))
    return _scene(
        _sensor(res, _look_at(_LTH_CAMERA, (0.0, 0.0, 0.0)), fov=48.0),
        {
            **_shapes({"quad_two_triangles": (mesh, mat)}),
            "point_close": _point(light, 0.6),
        },
    )


def build_cornell_box(resolution: Resolution | None = None) -> dict:
    """Mitsuba's Cornell box (``mi.cornell_box()``): diffuse walls and boxes, an area light.

    Walls and boxes become generated meshes with the same transforms (applied
    in NumPy, normals by G); the light stays a ``rectangle`` with its ``area``
    emitter, as in ``mi.cornell_box()``.
    """
    import mitsuba as mi

    res = _check_resolution(resolution, (256, 256))
    cb = mi.cornell_box()

    def matrix(key: str) -> np.ndarray:
        M = np.array(cb[key]["to_world"].matrix, dtype=np.float64)
        M[np.abs(M) < 1e-6] = 0.0  # rotate() leaves cos(90°) ≈ −4.4e-8
        return M

    bsdfs = {k: _bsdf(k, cb[k]) for k in ("white", "red", "green")}
    # Mitsuba's rectangle is [−1, 1]² in the xy plane facing +z; our quad faces +y.
    rectangle = transform_mesh(quad((2.0, 2.0)), rotate((1, 0, 0), 90))
    shapes = {}
    for key in ("floor", "ceiling", "back", "green-wall", "red-wall"):
        shapes[key] = (transform_mesh(rectangle, matrix(key)), bsdfs[cb[key]["bsdf"]["id"]])
    for key in ("large-box", "small-box"):
        shapes[key] = (transform_mesh(box(), matrix(key)), bsdfs[cb[key]["bsdf"]["id"]])
    light = cb["light"]
    return _scene(
        _sensor(res, _look_at((0.0, 0.0, 3.9), (0.0, 0.0, 0.0)), fov=39.3077, fov_axis="smaller"),
        {
            **_shapes(shapes),
            "light": {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f(matrix("light")),
                # Its own copy of "white": a shared BSDF object stored under a dict key
                # would take that key ("bsdf") as its id.
                "bsdf": {**cb["white"], "id": "white_light"},
                "emitter": {
                    "type": "area",
                    "id": "light.emitter",
                    "radiance": dict(light["emitter"]["radiance"]),
                },
            },
        },
    )


def _pb_layout(materials: dict[str, dict], ground: dict, prefix: str) -> dict[str, tuple]:
    """Four spheres in a row on a ground quad; ``materials`` maps shape key → BSDF dict."""
    sphere = uv_sphere(48, 96)
    xs = (-2.55, -0.85, 0.85, 2.55)
    meshes = {}
    for x, (key, spec) in zip(xs, materials.items()):
        M = translate((x, 0.8, 0.0)) @ scale(0.8)
        meshes[key] = (transform_mesh(sphere, M), _bsdf(f"mat_{key}", spec))
    meshes[f"{prefix}ground"] = (
        transform_mesh(quad((9.0, 7.0)), translate((0.0, 0.0, 1.5))),
        _bsdf(f"mat_{prefix}ground", ground),
    )
    return meshes


def _pb_scene(res: Resolution, meshes: dict) -> dict:
    return _scene(
        _sensor(res, _look_at((0.0, 1.5, 7.5), (0.0, 0.7, 0.0)), fov=52.0),
        {
            **_shapes(meshes),
            "point_left": _point((-3.0, 4.5, 3.0), 18.0),
            "point_right": _point((3.5, 3.0, 2.0), 10.0),
        },
    )


def build_physically_based(resolution: Resolution | None = None) -> dict:
    """Spheres of ``diffuse``, ``roughplastic`` (Beckmann 0.1, GGX 0.2), ``roughconductor``."""
    res = _check_resolution(resolution, (384, 192))
    materials = {
        "sphere_diffuse": {"type": "diffuse", "reflectance": _rgb((0.7, 0.25, 0.2))},
        "sphere_plastic_beckmann": {
            "type": "roughplastic",
            "distribution": "beckmann",
            "alpha": 0.1,
            "diffuse_reflectance": _rgb((0.15, 0.35, 0.7)),
        },
        "sphere_plastic_ggx": {
            "type": "roughplastic",
            "distribution": "ggx",
            "alpha": 0.2,
            "diffuse_reflectance": _rgb((0.2, 0.6, 0.25)),
        },
        "sphere_conductor": {
            "type": "roughconductor",
            "distribution": "ggx",
            "alpha": 0.15,
            "material": "Au",
        },
    }
    ground = {"type": "diffuse", "reflectance": _rgb(0.5)}
    return _pb_scene(res, _pb_layout(materials, ground, "pb_"))


def build_diffuse_only_pb(resolution: Resolution | None = None) -> dict:
    """The ``physically-based`` layout with ``diffuse`` BSDFs only (the local model is exact)."""
    res = _check_resolution(resolution, (384, 192))
    albedos = {
        "sphere_red": (0.7, 0.25, 0.2),
        "sphere_blue": (0.15, 0.35, 0.7),
        "sphere_green": (0.2, 0.6, 0.25),
        "sphere_yellow": (0.75, 0.6, 0.2),
    }
    materials = {k: {"type": "diffuse", "reflectance": _rgb(a)} for k, a in albedos.items()}
    ground = {"type": "diffuse", "reflectance": _rgb(0.5)}
    return _pb_scene(res, _pb_layout(materials, ground, "diffuse_"))


def build_grazing(resolution: Resolution | None = None) -> dict:
    """A plane seen 0.3–10.5° above its horizon, lit by a sun 2° above the far horizon.

    Left half: ``blinnphong`` (exact by construction); right half:
    ``roughplastic`` (GGX 0.2), whose Fresnel rises toward grazing.
    """
    res = _check_resolution(resolution, (384, 192))
    half = quad((12.0, 40.0), 12, 40)
    mat_bp = _bsdf("mat_grazing_blinnphong", _phong((0.5, 0.5, 0.5), 0.5, 50.0))
    mat_pb = _bsdf(
        "mat_grazing_roughplastic",
        {
            "type": "roughplastic",
            "distribution": "ggx",
            "alpha": 0.2,
            "diffuse_reflectance": _rgb(0.5),
        },
    )
    sun_elevation = math.radians(2.0)
    return _scene(
        _sensor(res, _look_at((0.0, 0.2, 0.0), (0.0, 0.0, -4.0)), fov=30.0),
        {
            **_shapes(
                {
                    "plane_blinnphong": (
                        transform_mesh(half, translate((-6.0, 0.0, -20.5))),
                        mat_bp,
                    ),
                    "plane_roughplastic": (
                        transform_mesh(half, translate((6.0, 0.0, -20.5))),
                        mat_pb,
                    ),
                }
            ),
            "sun_grazing": _directional(
                (0.0, -math.sin(sun_elevation), math.cos(sun_elevation)), 10.0
            ),
            "point_grazing": _point((-1.5, 0.05, -8.0), 2.0),
        },
    )


def build_near_light(resolution: Resolution | None = None) -> dict:
    """A point light 1e-3 m above a tessellated plane, off every vertex; a dim sun."""
    res = _check_resolution(resolution, (256, 256))
    mat = _bsdf("mat_near", _phong((0.6, 0.6, 0.6), 0.3, 30.0))
    return _scene(
        _sensor(res, _look_at((0.0, 1.7, 1.7), (0.0, 0.0, 0.0)), fov=45.0),
        {
            **_shapes({"plane": (quad((2.0, 2.0), 16, 16), mat)}),
            "point_near": _point((0.0371, 1e-3, 0.0213), 1e-3),
            "sun_fill": _directional((0.3, -1.0, -0.4), 0.5),
        },
    )


#: Model matrix of ``normal-matrix``: the non-uniform scale (1.5, 1.0, 1.0)
#: followed by the shear x += 0.9·y, z += 0.3·y.
NORMAL_MATRIX_TRANSFORM = np.array(
    [
        [1.5, 0.9, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.3, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
#: (rings, segments) of the sphere that ``normal-matrix`` transforms.
NORMAL_MATRIX_SEGMENTS = (48, 96)


def build_normal_matrix(
    resolution: Resolution | None = None, normals: Literal["G", "M"] = "G"
) -> dict:
    """A fine sphere under non-uniform scale and shear; normals carried by G (or M)."""
    res = _check_resolution(resolution, (256, 256))
    if normals not in ("G", "M"):
        raise BadInputError(
            f"builtin 'normal-matrix': normals = {normals!r} must be 'G' (normal matrix) or 'M'"
        )
    mesh = transform_mesh(uv_sphere(*NORMAL_MATRIX_SEGMENTS), NORMAL_MATRIX_TRANSFORM, normals)
    key = "ellipsoid_G" if normals == "G" else "ellipsoid_M"
    mat = _bsdf(f"mat_{key}", _phong((0.6, 0.5, 0.35), 0.5, 80.0))
    return _scene(
        _sensor(res, _look_at((0.0, 0.6, 4.6), (0.0, 0.0, 0.0)), fov=45.0),
        {
            **_shapes({key: (mesh, mat)}),
            "point_key": _point((2.5, 3.0, 4.0), 25.0),
            "sun_fill": _directional((-0.6, -0.3, -1.0), 0.4),
        },
    )


def build_alpha_extremes(resolution: Resolution | None = None) -> dict:
    """Four spheres: Phong and Blinn-Phong with α = 0 (top) and α = 10⁴ (bottom)."""
    res = _check_resolution(resolution, (256, 256))
    sphere = uv_sphere(48, 96)
    specs = {
        "sphere_phong_alpha0": ((-1.1, 1.1), _phong((0.2, 0.3, 0.6), 0.4, 0.0, "phong")),
        "sphere_blinnphong_alpha0": ((1.1, 1.1), _phong((0.2, 0.3, 0.6), 0.4, 0.0)),
        "sphere_phong_alpha1e4": ((-1.1, -1.1), _phong((0.6, 0.3, 0.2), 0.4, 1e4, "phong")),
        "sphere_blinnphong_alpha1e4": ((1.1, -1.1), _phong((0.6, 0.3, 0.2), 0.4, 1e4)),
    }
    meshes = {
        key: (transform_mesh(sphere, translate((x, y, 0.0))), _bsdf(f"mat_{key[7:]}", spec))
        for key, ((x, y), spec) in specs.items()
    }
    return _scene(
        _sensor(res, _look_at((0.0, 0.0, 6.5), (0.0, 0.0, 0.0)), fov=40.0),
        {
            **_shapes(meshes),
            "point_key": _point((3.0, 3.0, 6.0), 40.0),
            "sun_fill": _directional((-0.3, -0.2, -1.0), 0.5),
        },
    )


#: Geometry of ``half-vector``: camera on +z looking at a thin quad at z = 0.
_HV_CAMERA = (0.0, 0.0, 3.0)
_HV_FOV = 40.0


def half_vector_pixel(resolution: Resolution) -> tuple[tuple[int, int], np.ndarray]:
    """The pixel (column, row) of ``half-vector`` where l = −v, and its surface point.

    The pixel nearest the image centre; its centre ray (Mitsuba ``perspective``,
    ``fov_axis="x"``, column 0 on the left, row 0 at the top) hits the quad at
    the returned point [m]. The light lies on the continuation of that ray.
    """
    w, h = resolution
    i, j = w // 2, h // 2
    t = math.tan(math.radians(_HV_FOV) / 2)
    x_ndc = (2.0 * (i + 0.5) / w - 1.0) * t
    y_ndc = (1.0 - 2.0 * (j + 0.5) / h) * t * h / w
    depth = _HV_CAMERA[2]
    return (i, j), np.array([x_ndc * depth, y_ndc * depth, 0.0])


def build_half_vector(resolution: Resolution | None = None) -> dict:
    """A thin two-sided quad with a point light behind it, exactly opposite the camera.

    At the pixel of :func:`half_vector_pixel` the light direction is the exact
    opposite of the view direction (|l + v| = 0); a sun lights the camera side.
    """
    res = _check_resolution(resolution, (255, 255))
    _, p = half_vector_pixel(res)
    camera = np.array(_HV_CAMERA)
    light = p + 2.0 * oracle.normalize(p - camera)
    facing_camera = rotate((1, 0, 0), 90)  # front side +z, toward the camera
    mat = _bsdf("mat_twosided_blinnphong", {"type": "twosided", "material": _phong(0.5, 0.5, 60.0)})
    return _scene(
        _sensor(res, _look_at(camera, (0.0, 0.0, 0.0)), fov=_HV_FOV),
        {
            **_shapes({"thin_quad": (transform_mesh(quad((2.2, 2.2), 8, 8), facing_camera), mat)}),
            "point_behind": _point(light, 4.0),
            "sun_front": _directional((0.3, -0.4, -1.0), 1.0),
        },
    )


def build_back_faces(resolution: Resolution | None = None) -> dict:
    """Two open bowls tilted toward the camera: one one-sided, one ``twosided``."""
    res = _check_resolution(resolution, (384, 256))
    bowl = hemisphere(24, 64)
    tilt = rotate((1, 0, 0), 40.0)
    spec = _phong((0.7, 0.55, 0.25), 0.4, 40.0)
    mat_one = _bsdf("mat_one_sided", spec)
    mat_two = _bsdf("mat_two_sided", {"type": "twosided", "material": spec})
    return _scene(
        _sensor(res, _look_at((0.0, 0.8, 4.6), (0.0, -0.1, 0.0)), fov=52.0),
        {
            **_shapes(
                {
                    "bowl_one_sided": (
                        transform_mesh(bowl, translate((-1.1, 0.0, 0.0)) @ tilt),
                        mat_one,
                    ),
                    "bowl_two_sided": (
                        transform_mesh(bowl, translate((1.1, 0.0, 0.0)) @ tilt),
                        mat_two,
                    ),
                }
            ),
            "point_front": _point((0.5, 2.5, 4.0), 20.0),
            "sun_below": _directional((-0.4, 0.6, -1.0), 0.6),
        },
    )


def degenerate_mesh() -> TriangleMesh:
    """A folded sheet (y = z²/2 on a 1/4-spaced grid) plus degenerate triangles.

    Coordinates are dyadic, so the degenerate faces are exactly degenerate in
    float32 too:

    - collinear triangles along grid rows (three vertices of one row);
    - a triangle with a repeated vertex index and one with all three equal;
    - a triangle whose three vertices are extra vertices, coincident in
      position with grid vertices, so that no normal face uses them (their
      vertex normal is the zero vector).
    """
    n = 8
    base = height_field(lambda x, z: 0.5 * z * z, n, n, (2.0, 2.0))
    P, F = base.positions, base.faces
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)  # idx[i_x, k_z]
    collinear = [
        (idx[1, 2], idx[2, 2], idx[3, 2]),  # along x at fixed z
        (idx[4, 5], idx[6, 5], idx[5, 5]),
        (idx[2, 6], idx[6, 6], idx[4, 6]),
    ]
    repeated = [(idx[5, 1], idx[5, 1], idx[6, 2]), (idx[3, 3], idx[3, 3], idx[3, 3])]
    extra = P[[idx[6, 3], idx[6, 3], idx[7, 3]]]  # two coincident, collinear with the third
    v0 = P.shape[0]
    lonely = [(v0, v0 + 1, v0 + 2)]
    P2 = np.concatenate([P, extra])
    F2 = np.concatenate([F, np.array(collinear + repeated + lonely, dtype=np.uint32)])
    return make_mesh(P2, F2)


def build_degenerate_triangles(resolution: Resolution | None = None) -> dict:
    """A folded sheet whose faces include collinear and zero-area triangles."""
    res = _check_resolution(resolution, (256, 256))
    mat = _bsdf("mat_sheet", _phong((0.3, 0.55, 0.6), 0.4, 50.0))
    return _scene(
        _sensor(res, _look_at((0.6, 2.2, 2.2), (0.0, 0.2, 0.0)), fov=45.0),
        {
            **_shapes({"sheet_degenerate": (degenerate_mesh(), mat)}),
            "point_key": _point((1.0, 2.0, 1.5), 6.0),
            "sun_fill": _directional((-0.4, -1.0, 0.2), 0.4),
        },
    )


# ---------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BuiltinScene:
    """A scene the package generates (``builtin:NAME``).

    Attributes
    ----------
    name : the ``NAME`` of ``builtin:NAME``.
    description : one line, shown by ``localillum scenes``.
    build : ``build(resolution=None) -> dict``, a Mitsuba scene dict.
    resolution : default ``(width, height)`` [pixels].
    failure_case : the docs/design.md §8 failure case it exhibits, if any.
    expectation : the expected failure, in words.
    tags : ``implementation``, ``ambient``, ``model``, ``failure``.
    """

    name: str
    description: str
    build: Callable[..., dict]
    resolution: tuple[int, int]
    failure_case: str | None = None
    expectation: str | None = None
    tags: tuple[str, ...] = ()


_IMPL, _FAIL = "implementation", "failure"

_SCENES = [
    BuiltinScene(
        "spheres",
        "Phong and Blinn-Phong spheres on a ground quad; point, attenuated point, spot, "
        "attenuated spot and directional lights with shadows",
        build_spheres,
        (384, 256),
        tags=(_IMPL,),
    ),
    BuiltinScene(
        "three-spheres",
        "three Blinn-Phong spheres on a ground quad, point, spot, directional and attenuated "
        "point lights (the benchmark's full frame)",
        build_three_spheres,
        (1024, 1024),
        tags=(_IMPL,),
    ),
    BuiltinScene(
        "spheres-ambient",
        "the spheres layout, diffuse only (k_s = 0), a constant emitter and one point light "
        "(exact with ambient occlusion on)",
        build_spheres_ambient,
        (384, 256),
        tags=(_IMPL, "ambient"),
    ),
    BuiltinScene(
        "shadowed-sphere",
        "a Blinn-Phong sphere above a plane, one point light casting a big shadow",
        build_shadowed_sphere,
        (256, 256),
        tags=(_IMPL,),
    ),
    BuiltinScene(
        "diffuse-sun",
        "a finely tessellated, gently curved diffuse height field under one unoccluded sun",
        build_diffuse_sun,
        (256, 256),
        tags=(_IMPL,),
    ),
    BuiltinScene(
        "coarse-sphere",
        "an 8×16 sphere with a tight Blinn-Phong highlight (α = 200) and one point light",
        build_coarse_sphere,
        (256, 256),
        failure_case="flat shading on a coarse sphere",
        expectation="flat error > gouraud error > phong error; flat shows facets, Gouraud "
        "smears or misses the α = 200 highlight between vertices; Phong shading equals Mitsuba",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "large-triangle-highlight",
        "one quad of two large triangles, a point light close above one triangle's middle, "
        "tight Phong lobe (α = 150)",
        build_large_triangle_highlight,
        (256, 256),
        failure_case="highlight inside a large triangle (Gouraud misses it)",
        expectation="gouraud error > phong error: the highlight and the near light's diffuse "
        "peak lie inside triangle 0, away from its vertices, so Gouraud (and flat) miss them; "
        "Phong shading equals Mitsuba",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "cornell-box",
        "the Cornell box (mi.cornell_box()): diffuse walls and boxes, one rectangular area light",
        build_cornell_box,
        (256, 256),
        tags=("model",),
    ),
    BuiltinScene(
        "physically-based",
        "spheres of diffuse, roughplastic (Beckmann 0.1, GGX 0.2) and roughconductor "
        "(GGX 0.15, Au) on a diffuse ground, two point lights",
        build_physically_based,
        (384, 192),
        tags=("model",),
    ),
    BuiltinScene(
        "diffuse-only-pb",
        "the physically-based layout with diffuse BSDFs only and two point lights "
        "(the local model is exact)",
        build_diffuse_only_pb,
        (384, 192),
        tags=("model",),
    ),
    BuiltinScene(
        "grazing",
        "a plane seen 0.3–10° above its horizon, a sun 2° above the far horizon and a low "
        "point light; left half blinnphong, right half roughplastic",
        build_grazing,
        (384, 192),
        failure_case="grazing light/view",
        expectation="n·l and n·v near 0: outputs stay finite and the blinnphong half still "
        "equals Mitsuba; on the roughplastic half the mapped Blinn-Phong lacks Fresnel and "
        "masking, so its relative error grows toward the horizon; classic differs most from "
        "energy there (no cosine on the specular)",
        tags=(_FAIL, "model"),
    ),
    BuiltinScene(
        "near-light",
        "a point light 1e-3 m above a tessellated Blinn-Phong plane, and a dim sun",
        build_near_light,
        (256, 256),
        failure_case="light 1e-3 from a surface",
        expectation="E = I/d² spans six orders of magnitude: the sub-pixel peak under the light "
        "is missed by flat and Gouraud (vertices ≥ 0.1 m away), float32 relative error grows "
        "next to the light; every output stays finite",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "normal-matrix",
        "a fine sphere under non-uniform scale and shear, normals carried by G = (M⁻¹)ᵀ",
        build_normal_matrix,
        (256, 256),
        failure_case="non-uniform scale/shear (normal matrix)",
        expectation="the correct half of the pair: G-normals stay perpendicular to the sheared "
        "surface, Phong shading equals Mitsuba and agrees with flat shading's face normals; "
        "compare builtin:normal-matrix-wrong",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "normal-matrix-wrong",
        "the normal-matrix ellipsoid with its normals carried by M itself (the wrong way)",
        functools.partial(build_normal_matrix, normals="M"),
        (256, 256),
        failure_case="non-uniform scale/shear (normal matrix)",
        expectation="M-normals are not perpendicular to the surface: shading and highlights "
        "move, error against builtin:normal-matrix is large for every shading mode except "
        "flat (face normals come from the winding); Mitsuba renders the same wrong normals",
        tags=(_FAIL,),
    ),
    BuiltinScene(
        "alpha-extremes",
        "Phong and Blinn-Phong spheres with exponent α = 0 and α = 10⁴",
        build_alpha_extremes,
        (256, 256),
        failure_case="α = 0 and α = 10⁴",
        expectation="α = 0: the lobe is 1 (0⁰ = 1), a constant 'specular' with no highlight; "
        "α = 10⁴: the highlight is narrower than a pixel, so pixel-centre sampling aliases it "
        "and Gouraud/flat miss it; everything finite; Phong shading equals Mitsuba, but "
        "(n·h)^α amplifies float32 rounding of n·h by α (relative differences up to ~1e-3 "
        "at the highlight)",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "half-vector",
        "a thin two-sided quad with a point light behind it exactly opposite the camera, "
        "a sun in front",
        build_half_vector,
        (255, 255),
        failure_case="l = −v (|l+v| = 0)",
        expectation="at the centre pixel l = −v, so h = (l+v)/|l+v| is undefined: the result "
        "must be finite (the light is below the horizon there, so its term is 0) and equal "
        "Mitsuba",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "back-faces",
        "two open bowls showing their insides (back faces): one one-sided, one twosided",
        build_back_faces,
        (384, 256),
        failure_case="back faces",
        expectation="inside the one-sided bowl n·v ≤ 0: black, as Mitsuba; the twosided bowl "
        "is shaded with the flipped normal; Gouraud/flat must flip per pixel like Mitsuba",
        tags=(_IMPL, _FAIL),
    ),
    BuiltinScene(
        "degenerate-triangles",
        "a folded sheet whose faces include collinear and zero-area triangles",
        build_degenerate_triangles,
        (256, 256),
        failure_case="degenerate and zero-area triangles",
        expectation="degenerate faces have a zero face normal and are never hit; vertices only "
        "they use get a zero vertex normal; every shading mode stays finite and equals "
        "Mitsuba where it hits",
        tags=(_IMPL, _FAIL),
    ),
]

#: Every built-in scene, by name, in the order ``localillum scenes`` lists them.
BUILTIN_SCENES: dict[str, BuiltinScene] = {s.name: s for s in _SCENES}


def get_builtin(name: str) -> BuiltinScene:
    """The built-in scene ``name`` (a ``builtin:`` prefix is accepted).

    Raises
    ------
    BadInputError
        No built-in scene has that name; the message lists the valid names.
    """
    key = str(name)
    if key.startswith("builtin:"):
        key = key[len("builtin:") :]
    try:
        return BUILTIN_SCENES[key]
    except KeyError:
        raise BadInputError(
            f"builtin scene {key!r} does not exist; choose one of {', '.join(BUILTIN_SCENES)}"
        ) from None


def builtin_scene_dict(name: str, resolution: Resolution | None = None) -> dict:
    """The Mitsuba scene dict of the built-in scene ``name``.

    Needs an active Mitsuba variant (the meshes are ``mi.Mesh`` objects of it).
    ``resolution`` ``(width, height)`` overrides the scene's default.
    """
    return get_builtin(name).build(resolution)
