"""G-buffer stage: primary rays traced with Mitsuba's API.

Rays come from ``sensor.sample_ray`` at pixel centres (``spp = 1``) or at
positions drawn from a seeded sampler (``spp > 1``, box filter: the samples
of a pixel are averaged with equal weights), and are intersected with
``scene.ray_intersect_preliminary`` + ``compute_surface_interaction`` — the
same calls Mitsuba's ``direct`` integrator makes, without the cost of the
``aov`` integrator. Lanes are ordered pixel-major (``spp`` consecutive lanes
per pixel), rows top to bottom as Mitsuba's film.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi

from .errors import BadInputError

__all__ = [
    "GBuffer",
    "box_film",
    "pixel_centre_sampler",
    "make_sensor",
    "trace_gbuffer",
    "shape_indices",
    "pixel_average",
]

SUPPORTED_SENSORS = ("PerspectiveCamera", "OrthographicCamera")


def box_film(width: int, height: int) -> dict:
    """An ``hdrfilm`` with a box filter (design.md §3: no Gaussian blur)."""
    return {
        "type": "hdrfilm",
        "width": int(width),
        "height": int(height),
        "rfilter": {"type": "box"},
        "pixel_format": "rgb",
        "component_format": "float32",
    }


def pixel_centre_sampler() -> dict:
    """One ray through each pixel centre (stratified, no jitter)."""
    return {"type": "stratified", "sample_count": 1, "jitter": False}


def make_sensor(sensor, resolution: tuple[int, int], spp: int = 1, seed: int = 0, label="scene"):
    """A copy of ``sensor`` with a ``resolution`` film, a box filter and a sampler.

    The sampler is ``stratified`` without jitter for ``spp = 1`` (pixel-centre
    rays, design.md §3) and ``independent`` seeded with ``seed`` otherwise.
    Only ``perspective`` and ``orthographic`` sensors are supported.
    """
    cls = sensor.class_name()
    if cls not in SUPPORTED_SENSORS:
        raise BadInputError(
            f"{label}: sensor type {cls} is not supported (use perspective or orthographic)"
        )
    p = mi.traverse(sensor)
    w, h = resolution

    def f(key):
        return float(dr.ravel(p[key])[0]) if dr.is_array_v(p[key]) else float(p[key])

    d: dict[str, Any] = {
        "type": "perspective" if cls == "PerspectiveCamera" else "orthographic",
        "to_world": mi.ScalarTransform4f(p["to_world"].matrix.numpy().reshape(4, 4)),
        "near_clip": f("near_clip"),
        "far_clip": f("far_clip"),
        "shutter_open": f("shutter_open"),
        "shutter_close": f("shutter_open") + f("shutter_open_time"),
        "film": box_film(w, h),
        "sampler": (
            pixel_centre_sampler()
            if spp == 1
            else {"type": "independent", "sample_count": int(spp), "seed": int(seed)}
        ),
    }
    if cls == "PerspectiveCamera":
        d["fov"] = f("x_fov")
        d["fov_axis"] = "x"
        d["principal_point_offset_x"] = f("principal_point_offset_x")
        d["principal_point_offset_y"] = f("principal_point_offset_y")
    return mi.load_dict(d)


@dataclass
class GBuffer:
    """Per-lane (pixel × spp) surface data of the primary hits.

    ``si`` is Mitsuba's SurfaceInteraction3f, ``pi`` the preliminary one
    (``prim_uv`` = barycentrics (b1, b2) of the hit with p = b0·p0 + b1·p1 +
    b2·p2), ``valid`` the hit mask, ``shape_index`` the index of the hit
    shape in ``scene.shapes()``.
    """

    width: int
    height: int
    spp: int
    ray: Any
    pi: Any
    si: Any
    valid: Any
    shape_index: Any
    eye: Any  # camera position (for per-vertex / per-face view directions)
    orthographic: bool

    @property
    def lanes(self) -> int:
        return self.width * self.height * self.spp

    @property
    def v(self):
        """Unit direction to the viewer, −ray.d [world]."""
        return -self.ray.d

    @property
    def depth(self):
        """Distance along the primary ray [m], 0 where nothing was hit."""
        return dr.select(self.valid, self.si.t, 0)


def shape_indices(scene, shape_ptr):
    """Index in ``scene.shapes()`` of each lane's ``ShapePtr`` (0 where null)."""
    ptrs = scene.shapes_dr()
    ids = dr.reinterpret_array(mi.UInt32, ptrs)
    lane_ids = dr.reinterpret_array(mi.UInt32, shape_ptr)
    table_size = int(dr.max(ids)[0]) + 1 if dr.width(ids) else 1
    lut = dr.zeros(mi.UInt32, table_size)
    dr.scatter(lut, dr.arange(mi.UInt32, dr.width(ids)), ids)
    return dr.gather(mi.UInt32, lut, dr.minimum(lane_ids, table_size - 1))


def trace_gbuffer(
    scene, sensor, resolution: tuple[int, int], spp: int = 1, seed: int = 0, evaluate: bool = True
):
    """Trace the primary rays of a ``resolution`` image (see module docs).

    ``evaluate=False`` leaves the G-buffer symbolic, so the caller's shading
    fuses with the primary-ray trace into one kernel (no 50 floats a pixel
    written to memory and read back); callers that read it several times
    (ambient occlusion, per-sample loops) must evaluate it.
    """
    w, h = resolution
    if w <= 0 or h <= 0:
        raise BadInputError(f"resolution {w}x{h} must be positive")
    if spp < 1:
        raise BadInputError(f"--spp {spp} must be >= 1")
    n = w * h * spp
    idx = dr.arange(mi.UInt32, n)
    pix = idx // spp if spp > 1 else idx
    y = pix // w
    x = pix - y * w
    if spp == 1:
        offset = mi.Point2f(0.5, 0.5)
        aperture = mi.Point2f(0.5, 0.5)
        time = mi.Float(sensor.shutter_open())
    else:
        sampler = sensor.sampler().clone()
        sampler.set_sample_count(spp)
        sampler.set_samples_per_wavefront(spp)
        sampler.seed(seed, n)
        offset = sampler.next_2d()
        aperture = sampler.next_2d() if sensor.needs_aperture_sample() else mi.Point2f(0.5)
        time = mi.Float(sensor.shutter_open())
        if sensor.shutter_open_time() > 0:
            time += sampler.next_1d() * sensor.shutter_open_time()
    pos = (mi.Point2f(mi.Float(x), mi.Float(y)) + offset) * mi.ScalarVector2f(1 / w, 1 / h)
    ray, _ = sensor.sample_ray(time, 0.0, pos, aperture)
    pi = scene.ray_intersect_preliminary(ray, coherent=True)
    si = pi.compute_surface_interaction(ray, mi.RayFlags.All)
    valid = si.is_valid()
    sidx = shape_indices(scene, si.shape)
    eye = sensor.world_transform() @ mi.ScalarPoint3f(0, 0, 0)
    ortho = sensor.class_name() == "OrthographicCamera"
    if evaluate:
        dr.eval(ray, si, pi, valid, sidx)
    return GBuffer(w, h, spp, ray, pi, si, valid, sidx, eye, ortho)


def pixel_average(x, spp: int):
    """Box-filter reconstruction: the mean of each pixel's ``spp`` lanes."""
    if spp == 1:
        return x
    return dr.block_sum(x, spp) * (1.0 / spp)
