r"""G-buffer stage: primary rays traced with Mitsuba's API.

Primary rays come from ``sensor.sample_ray`` and are intersected with
``scene.ray_intersect`` — the calls Mitsuba's ``direct`` integrator makes,
without the cost of the ``aov`` integrator. Lanes are pixels, row-major,
row 0 at the top as Mitsuba's film.

Sample positions (:class:`FilmSampler`):

- ``spp = 1``: the pixel centre (docs/design.md §3: the local model and the
  validation reference see the same rays).
- ``spp > 1``: the film's reconstruction filter by **filter importance
  sampling** (Ernst, Stamminger & Greiner 2006, "Filter importance sampling";
  pbrt-v4's ``FilterSampler``): each sample of pixel (x, y) lands at the pixel
  centre plus an offset drawn from the separable filter :math:`f(x)f(y)`
  (:math:`|f|` tabulated on ``FILTER_TABLE`` nodes; the offset interpolates
  its inverse CDF tabulated on a uniform grid of ``u``: two gathers, not a
  binary search), with weight :math:`w = f(x)f(y)/p(x)p(y)`, :math:`p` the
  exact density of that map, and the pixel value is
  :math:`\sum_s w_s L_s / \sum_s w_s`. This estimates the same filtered image
  as Mitsuba's splatting into an ``ImageBlock`` (:math:`\int f L / \int f`),
  for every filter Mitsuba has (``box``, ``tent``, ``gaussian``,
  ``mitchell``, ``catmullrom``, ``lanczos``), at the cost of a box filter: a
  pixel's value depends only on its own samples, so tiles are exact and the
  sum has a fixed order.

Random numbers are a :class:`mitsuba.PCG32` per pixel, seeded with
``(seed, pixel index)``, so a pixel's samples do not depend on how the image
is split into kernel launches.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi
import numpy as np

from .errors import BadInputError

__all__ = [
    "SUPPORTED_SENSORS",
    "FILTER_TABLE",
    "Frame",
    "FilmSampler",
    "Hit",
    "box_film",
    "pixel_centre_sampler",
    "make_sensor",
    "register_sensor_fov",
    "x_fov_for_aspect",
    "make_frame",
    "shape_index_table",
    "trace",
    "trace_ray",
    "trace_frame",
    "camera_matrices",
]

#: Mitsuba sensor classes a render can re-create at another resolution, and
#: their XML plugin names
SUPPORTED_SENSORS = {
    "PerspectiveCamera": "perspective",
    "OrthographicCamera": "orthographic",
    "ThinLensCamera": "thinlens",
}
#: nodes of the tabulated 1-D filter (importance sampling of the film's rfilter)
FILTER_TABLE = 1025


def box_film(width: int, height: int) -> dict:
    """An ``hdrfilm`` with a box filter (docs/design.md §3: no Gaussian blur)."""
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


#: ``sensor.ptr`` → (fov, fov_axis, aspect of its film, x_fov at load, the
#: sensor) of the perspective and thinlens sensors instantiated in
#: this process: what the XML said (Mitsuba keeps only the horizontal field of
#: view it derived for its own film), so that a film of another size is framed
#: as Mitsuba frames it (:func:`x_fov_for_aspect`). The entry holds the sensor
#: itself: while it is registered its address cannot be reused. Keyed by the
#: address alone, a sensor freed with its scene left its entry to the next
#: sensor allocated there, one that :func:`~localillum.scene.source.instantiate`
#: did not make (``mi.load_file``): a camera framed with another scene's field
#: of view, silently (Mitsuba objects take no weak references; a sensor is a
#: few hundred bytes, its film's storage unallocated until Mitsuba renders
#: through it, which localillum never does: :func:`make_sensor` copies it).
_FOV_SPECS: dict[int, tuple] = {}


def _axis_fov(axis: str, x_fov: float, aspect: float) -> float:
    """The field of view along ``axis`` (``x``, ``y``, ``diagonal``) of a
    camera with horizontal field of view ``x_fov`` at ``aspect`` (w/h):
    the inverse of Mitsuba's ``parse_fov``."""
    t = np.tan(0.5 * np.radians(x_fov))
    if axis == "y":
        return float(np.degrees(2.0 * np.arctan(t / aspect)))
    if axis == "diagonal":
        return float(np.degrees(2.0 * np.arctan(t * np.sqrt(1.0 + 1.0 / (aspect * aspect)))))
    return float(x_fov)


def _resolve_axis(axis: str, aspect: float) -> str:
    if axis == "smaller":
        return "y" if aspect > 1 else "x"
    if axis == "larger":
        return "x" if aspect > 1 else "y"
    return axis


def x_fov_for_aspect(fov: float, axis: str, aspect: float) -> float:
    """Mitsuba's ``parse_fov`` (``include/mitsuba/render/sensor.h``): the
    horizontal field of view of a camera whose XML says ``fov`` along
    ``axis`` (``x``, ``y``, ``diagonal``, ``smaller``, ``larger``), on a film
    of ``aspect`` = width / height (in double precision, as Mitsuba)."""
    axis = _resolve_axis(axis, aspect)
    if axis == "y":
        return float(np.degrees(2.0 * np.arctan(np.tan(0.5 * np.radians(fov)) * aspect)))
    if axis == "diagonal":
        diagonal = 2.0 * np.tan(0.5 * np.radians(fov))
        width = diagonal / np.sqrt(1.0 + 1.0 / (aspect * aspect))
        return float(np.degrees(2.0 * np.arctan(0.5 * width)))
    return float(fov)


def register_sensor_fov(sensor, props) -> None:
    """Remember how ``props`` (the sensor's parsed XML properties) give its
    field of view: ``fov`` along ``fov_axis`` (default ``x``), else
    ``focal_length`` (default ``50mm``) on the diagonal, as ``parse_fov``."""
    cls = sensor.class_name()
    if cls not in ("PerspectiveCamera", "ThinLensCamera"):
        return
    keys = set(props.keys())
    if "fov" in keys:
        fov = float(props["fov"])
        axis = str(props["fov_axis"]).lower() if "fov_axis" in keys else "x"
    else:
        f = str(props["focal_length"]) if "focal_length" in keys else "50mm"
        f = f[:-2] if f.endswith("mm") else f
        try:
            value = float(f)
        except ValueError:  # Mitsuba refused it before this point
            return
        fov = float(np.degrees(2.0 * np.arctan(np.sqrt(36.0 * 36 + 24 * 24) / (2.0 * value))))
        axis = "diagonal"
    size = sensor.film().size()
    aspect = int(size[0]) / float(int(size[1]))
    x_fov = float(dr.ravel(mi.traverse(sensor)["x_fov"])[0])
    _FOV_SPECS[int(sensor.ptr)] = (fov, axis, aspect, x_fov, sensor)


def _x_fov(sensor, x_fov: float, resolution: tuple[int, int]) -> float:
    """The horizontal field of view Mitsuba gives ``sensor`` on a film of
    ``resolution`` (see :func:`x_fov_for_aspect`). A field of view edited
    through ``mi.traverse`` since loading keeps its axis; a sensor whose XML
    is unknown (made outside :func:`~localillum.scene.source.instantiate`)
    keeps its horizontal field of view (Mitsuba's default axis, ``x``)."""
    spec = _FOV_SPECS.get(int(sensor.ptr))
    if spec is None:  # (its entry holds the sensor: the same address is the same sensor)
        return x_fov
    fov, axis, aspect0, x_fov0, _ = spec
    if x_fov != x_fov0:  # edited: the same axis, the edited extent
        fov = _axis_fov(_resolve_axis(axis, aspect0), x_fov, aspect0)
    aspect = resolution[0] / float(resolution[1])
    return x_fov_for_aspect(fov, axis, aspect)


def _film_window(sensor, resolution: tuple[int, int], label: str) -> dict:
    """The box-filter film of a re-created sensor: ``resolution`` pixels, or,
    for a film with a crop window (``crop_offset_x``, ``crop_width``, ...),
    the whole film scaled so that its crop window has ``resolution`` pixels
    and the same crop: Mitsuba frames the whole film and renders the window.
    A scale that does not map the film and the window onto whole pixels is bad
    input (the framing would move)."""
    film = sensor.film()
    full = tuple(int(x) for x in film.size())
    crop = tuple(int(x) for x in film.crop_size())
    offset = tuple(int(x) for x in film.crop_offset())
    w, h = resolution
    if crop == full:
        return box_film(w, h)
    sx, sy = w / crop[0], h / crop[1]
    size = (full[0] * sx, full[1] * sy)
    off = (offset[0] * sx, offset[1] * sy)
    if abs(sx - sy) > 1e-12 or any(v != round(v) for v in size + off):
        raise BadInputError(
            f"{label}: {_sensor_name(sensor)}: the film's crop window "
            f"{crop[0]}x{crop[1]}+{offset[0]}+{offset[1]} of {full[0]}x{full[1]} cannot be "
            f"rendered at {w}x{h} (only at whole-pixel multiples of its size, "
            f"{crop[0]}x{crop[1]} itself)"
        )
    d = box_film(round(size[0]), round(size[1]))
    d.update(crop_offset_x=round(off[0]), crop_offset_y=round(off[1]), crop_width=w, crop_height=h)
    return d


def make_sensor(sensor, resolution: tuple[int, int], spp: int = 1, seed: int = 0, label="scene"):
    """A copy of ``sensor`` with a ``resolution`` film, a box filter and a sampler.

    The sampler is ``stratified`` without jitter for ``spp = 1`` (pixel-centre
    rays, docs/design.md §3) and ``independent`` seeded with ``seed`` otherwise
    (what :mod:`localillum.validation.direct` renders Mitsuba with).
    ``perspective``, ``orthographic`` and ``thinlens`` sensors are re-created
    from their parameters (``mi.traverse``), framed as Mitsuba frames the
    sensor's XML on a film of ``resolution`` (its ``fov_axis`` or focal
    length, :func:`x_fov_for_aspect`; an orthographic sensor's width is its
    ``to_world`` scale, its height follows the aspect); any other sensor is used as it is
    at its own film size (its ``sample_ray`` is all a render needs), and is bad
    input at another resolution.
    """
    cls = sensor.class_name()
    if cls not in SUPPORTED_SENSORS:
        size = tuple(int(x) for x in sensor.film().crop_size())
        if tuple(resolution) == size:
            return sensor
        raise BadInputError(
            f"{label}: {_sensor_name(sensor)}: a render at {resolution[0]}x{resolution[1]} "
            f"needs a perspective, orthographic or thinlens sensor (this one renders only "
            f"at its film size {size[0]}x{size[1]})"
        )
    p = mi.traverse(sensor)
    w, h = resolution
    film = _film_window(sensor, (w, h), label)

    def f(key):
        return float(dr.ravel(p[key])[0]) if dr.is_array_v(p[key]) else float(p[key])

    d: dict[str, Any] = {
        "type": SUPPORTED_SENSORS[cls],
        "to_world": mi.ScalarTransform4f(p["to_world"].matrix.numpy().reshape(4, 4)),
        "near_clip": f("near_clip"),
        "far_clip": f("far_clip"),
        "shutter_open": f("shutter_open"),
        "shutter_close": f("shutter_open") + f("shutter_open_time"),
        "film": film,
        "sampler": (
            pixel_centre_sampler()
            if spp == 1
            else {"type": "independent", "sample_count": int(spp), "seed": int(seed)}
        ),
    }
    if cls in ("PerspectiveCamera", "ThinLensCamera"):
        d["fov"] = _x_fov(sensor, f("x_fov"), (w, h))
        d["fov_axis"] = "x"
    if cls == "PerspectiveCamera":
        d["principal_point_offset_x"] = f("principal_point_offset_x")
        d["principal_point_offset_y"] = f("principal_point_offset_y")
    if cls == "ThinLensCamera":
        d["aperture_radius"] = f("aperture_radius")
        d["focus_distance"] = f("focus_distance")
    return mi.load_dict(d)


#: XML plugin names of Mitsuba's other sensor classes
_OTHER_SENSORS = {
    "RadianceMeter": "radiancemeter",
    "IrradianceMeter": "irradiancemeter",
    "DistantSensor": "distant",
    "BatchSensor": "batch",
}


def _sensor_name(sensor) -> str:
    """``sensor 'id' (plugin)`` for messages (the XML plugin name)."""
    cls = sensor.class_name()
    name = SUPPORTED_SENSORS.get(cls) or _OTHER_SENSORS.get(cls) or cls.lower()
    return f"sensor '{sensor.id()}' ({name})" if sensor.id() else f"sensor ({name})"


class FilmSampler:
    r"""Importance sampling of a film's reconstruction filter (see module docs).

    ``offset(u)`` maps a uniform ``Point2f`` to an offset from the pixel
    centre [pixels] and the sample's weight ``f/p``. A box filter of radius
    0.5 is exact (offset ``u − 0.5``, weight 1).

    Other filters: the inverse CDF of :math:`|f|` is tabulated at
    ``FILTER_TABLE`` uniform values of ``u`` (:math:`x_j`, from the
    trapezoidal CDF of :math:`|f|` on as many nodes over :math:`[-r, r]`) and
    a sample is :math:`x = x_j + (x_{j+1} - x_j)\,t` with
    :math:`u (N - 1) = j + t`. The density of this map is
    :math:`p(x) = 1 / ((N - 1)(x_{j+1} - x_j))` on interval :math:`j`, so the
    weight :math:`f(x)/p(x) = f(x)(N-1)(x_{j+1}-x_j)` is exact: the estimate
    is unbiased for any table size (the table only sets the variance) and
    negative lobes give negative weights.
    """

    def __init__(self, rfilter):
        self.name = rfilter.class_name() if rfilter is not None else "BoxFilter"
        self.radius = float(rfilter.radius()) if rfilter is not None else 0.5
        self.is_box = rfilter is None or (rfilter.is_box_filter() and self.radius == 0.5)
        self._inverse = None
        self.has_negative_lobes = False
        if not self.is_box:
            r = self.radius
            x = np.linspace(-r, r, FILTER_TABLE)
            f = np.asarray(rfilter.eval(mi.Float(x.astype(np.float32))).numpy(), np.float64)
            f = np.where(np.isfinite(f), f, 0.0)
            self.has_negative_lobes = bool(np.any(f < 0))
            pdf = np.abs(f)
            if not np.any(pdf > 0):
                raise BadInputError(f"film filter {self.name} is zero everywhere")
            cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]))])
            cdf /= cdf[-1]
            inverse = np.interp(np.linspace(0.0, 1.0, FILTER_TABLE), cdf, x)
            inverse[0], inverse[-1] = -r, r
            self._inverse = mi.Float(inverse.astype(np.float32))
            self._filter = rfilter

    def _sample_1d(self, u):
        """``(x, f(x)/p(x))`` for uniform ``u`` (``Float``), by the inverse table."""
        n = FILTER_TABLE
        t = u * float(n - 1)
        j = dr.minimum(mi.UInt32(t), n - 2)
        a = dr.gather(mi.Float, self._inverse, j)
        b = dr.gather(mi.Float, self._inverse, j + 1)
        width = b - a
        x = dr.fma(width, t - mi.Float(j), a)
        return x, self._filter.eval(x) * (width * float(n - 1))

    def offset(self, u):
        """``(offset, weight)`` for uniform ``u`` (``Point2f``)."""
        if self.is_box:
            return mi.Vector2f(u.x - 0.5, u.y - 0.5), mi.Float(1.0)
        dx, wx = self._sample_1d(u.x)
        dy, wy = self._sample_1d(u.y)
        w = wx * wy
        return mi.Vector2f(dx, dy), dr.select(dr.isfinite(w), w, 0.0)


@dataclass
class Frame:
    """What a render's primary rays depend on: the sensor copy, resolution,
    samples per pixel, seed and the film sampler (render-time settings)."""

    sensor: Any
    resolution: tuple[int, int]
    spp: int
    seed: int
    film: FilmSampler
    eye: Any  # camera position (per-vertex / per-face view directions)
    orthographic: bool
    forward: Any  # camera +z in world space
    #: the sensor samples an aperture (thinlens): drawn per sample at spp > 1
    aperture: bool = False

    @property
    def pixels(self) -> int:
        return self.resolution[0] * self.resolution[1]

    def key(self) -> tuple:
        return (self.resolution, self.spp, self.seed)


def make_frame(loaded, resolution=None, spp: int = 1, seed: int = 0) -> Frame:
    """The :class:`Frame` of ``loaded``'s first sensor at ``resolution`` (or its film's)."""
    res = loaded.resolution(resolution)
    if spp < 1:
        raise BadInputError(f"--spp {spp} must be >= 1")
    # the pixel-centre sensor at this resolution, made once per scene (its
    # sampler takes no seed): re-creating it costs ~2.5 ms and kernel launches
    # per frame, which small frames pay in full
    sensors = loaded.caches.setdefault("frame_sensor", {})
    if res not in sensors:
        sensors[res] = make_sensor(loaded.sensor, res, 1, seed, loaded.label)
    sensor = sensors[res]
    rfilter = loaded.sensor.film().rfilter() if spp > 1 else None
    to_world = sensor.world_transform()
    return Frame(
        sensor=sensor,
        resolution=res,
        spp=int(spp),
        seed=int(seed),
        film=FilmSampler(rfilter),
        eye=to_world @ mi.ScalarPoint3f(0, 0, 0),
        orthographic=sensor.class_name() == "OrthographicCamera",
        forward=to_world @ mi.ScalarVector3f(0, 0, 1),
        aperture=bool(sensor.needs_aperture_sample()),
    )


def shape_index_table(scene, shapes=None):
    """``lookup(shape_ptr) -> UInt32``: index in ``shapes`` (default
    ``scene.shapes()``; a loaded scene's ``shapes`` also lists the shapes
    inside shape groups, which hits on an instance report) of each lane's
    ``ShapePtr`` (0 where null). The table is evaluated once, so the lookup
    can run inside symbolic loops."""
    ptrs = scene.shapes_dr() if shapes is None else mi.ShapePtr(list(shapes))
    ids = dr.reinterpret_array(mi.UInt32, ptrs)
    size = int(dr.max(ids)[0]) + 1 if dr.width(ids) else 1
    lut = dr.zeros(mi.UInt32, size)
    dr.scatter(lut, dr.arange(mi.UInt32, dr.width(ids)), ids)
    dr.eval(lut)

    def lookup(shape_ptr):
        lane = dr.reinterpret_array(mi.UInt32, shape_ptr)
        return dr.gather(mi.UInt32, lut, dr.minimum(lane, size - 1))

    return lookup


@dataclass
class Hit:
    """One primary sample per lane: its ray, Mitsuba's surface interaction,
    the preliminary interaction (``prim_uv`` = barycentrics (b1, b2)), the hit
    mask, the hit shape's index and the sample's filter weight."""

    ray: Any
    si: Any
    pi: Any
    valid: Any
    shape_index: Any
    weight: Any

    @property
    def v(self):
        """Unit direction to the viewer, −ray.d [world]."""
        return -self.ray.d

    @property
    def depth(self):
        """Distance along the primary ray [m], 0 where nothing was hit."""
        return dr.select(self.valid, self.si.t, 0)


def trace(scene, frame: Frame, pixel, lookup, rng=None) -> Hit:
    """Trace one primary sample of each lane's ``pixel`` (``UInt32`` index).

    ``rng`` (a ``PCG32``) draws the film-filter sample and, for a sensor with
    an aperture (``thinlens``), the aperture sample (depth of field); ``None``
    means the pixel centre through the aperture's centre (a pinhole).
    """
    w, h = frame.resolution
    y = pixel // w
    x = pixel - y * w
    centre = mi.Point2f(mi.Float(x) + 0.5, mi.Float(y) + 0.5)
    if rng is None:
        pos, weight = centre, mi.Float(1.0)
    else:
        off, weight = frame.film.offset(mi.Point2f(rng.next_float32(), rng.next_float32()))
        pos = centre + off
    aperture = mi.Point2f(0.5)
    if rng is not None and frame.aperture:
        aperture = mi.Point2f(rng.next_float32(), rng.next_float32())
    uv = pos * mi.ScalarVector2f(1 / w, 1 / h)
    ray, _ = frame.sensor.sample_ray(mi.Float(frame.sensor.shutter_open()), 0.0, uv, aperture)
    return trace_ray(scene, ray, lookup, True, weight)


def trace_ray(scene, ray, lookup, active=True, weight=1.0) -> Hit:
    """Intersect ``ray`` (one per lane) where ``active``; a :class:`Hit`."""
    pi = scene.ray_intersect_preliminary(ray, coherent=True, active=active)
    si = pi.compute_surface_interaction(ray, mi.RayFlags.All, active)
    valid = si.is_valid() & active
    return Hit(ray, si, pi, valid, lookup(si.shape), mi.Float(weight))


def trace_frame(loaded, resolution=None) -> tuple[Frame, Hit]:
    """The evaluated pixel-centre G-buffer of ``loaded`` (for inspection and
    tests; renders fuse tracing with shading)."""
    frame = make_frame(loaded, resolution)
    pixel = dr.arange(mi.UInt32, frame.pixels)
    hit = trace(loaded.mi_scene, frame, pixel, shape_index_table(loaded.mi_scene, loaded.shapes))
    dr.eval(hit.ray, hit.si, hit.pi, hit.valid, hit.shape_index)
    return frame, hit


def camera_matrices(sensor, resolution: tuple[int, int]) -> dict[str, np.ndarray]:
    """OpenEXR's ``worldToCamera`` and ``worldToNDC`` of ``sensor`` at ``resolution``.

    OpenEXR's standard attributes (``ImfStandardAttributes.h``) use row
    vectors, :math:`p' = [x\\,y\\,z\\,1]\\,M`, so each matrix is the transpose of
    the column-vector one:

    - camera space is left-handed: +x right and +y up in the image, +z the
      viewing direction (Mitsuba's camera space has +x *left*, so x flips);
    - NDC has (0, 0) at the upper-left and (1, 1) at the lower-right corner of
      the display window, after the projective divide by w; this is Mitsuba's
      sample space (``perspective_projection`` / ``orthographic_projection``
      of the full film, shifted by the principal point offset).

    Returns ``{"worldToCamera", "worldToNDC"}`` as float32 4×4 arrays
    (m44f), or ``{}`` for a sensor that is neither perspective nor
    orthographic.
    """
    cls = sensor.class_name()
    if cls not in SUPPORTED_SENSORS:
        return {}
    p = mi.traverse(sensor)

    def f(key, default=0.0):
        if key not in p:
            return default
        return float(dr.ravel(p[key])[0]) if dr.is_array_v(p[key]) else float(p[key])

    to_world = np.asarray(p["to_world"].matrix.numpy(), np.float64).reshape(4, 4)
    world_to_mitsuba_camera = np.linalg.inv(to_world)
    size = mi.ScalarVector2i(int(resolution[0]), int(resolution[1]))
    near, far = f("near_clip", 1e-2), f("far_clip", 1e4)
    if cls == "PerspectiveCamera":
        proj = mi.perspective_projection(size, size, mi.ScalarVector2i(0, 0), f("x_fov"), near, far)
        shift = np.eye(4)
        shift[0, 3] = -f("principal_point_offset_x")
        shift[1, 3] = -f("principal_point_offset_y")
    else:
        proj = mi.orthographic_projection(size, size, mi.ScalarVector2i(0, 0), near, far)
        shift = np.eye(4)
    camera_to_sample = shift @ np.asarray(proj.matrix.numpy(), np.float64).reshape(4, 4)
    flip_x = np.diag([-1.0, 1.0, 1.0, 1.0])  # Mitsuba +x left -> OpenEXR +x right
    return {
        "worldToCamera": (flip_x @ world_to_mitsuba_camera).T.astype(np.float32),
        "worldToNDC": (camera_to_sample @ world_to_mitsuba_camera).T.astype(np.float32),
    }
