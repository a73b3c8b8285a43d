"""What ``attenuated_point`` and ``attenuated_spot`` share: a delta position
light with the lecture's distance attenuation 1/(a + b·d + c·d²), ``d`` the
distance [m] (docs/design.md §4, §5)."""

from __future__ import annotations

import math

import drjit as dr

from ...errors import BadInputError
from ...shading.kernels import attenuation, finite_or_zero, point_light_geometry
from .params import constant_rgb, get_attenuations, get_texture, rgb_tuple, to_float, zeros_record

__all__ = ["AttenuatedEmitter"]


def _emitter_ptr(m):
    """``m.EmitterPtr``, or None: scalar variants store the emitter itself in
    ``DirectionSample3f.emitter``."""
    return getattr(m._module, "EmitterPtr", None)


class AttenuatedEmitter:
    """Shared implementation of the two delta position lights (a template: the
    registered class derives from the variant's ``mi.Emitter``; ``m`` is its variant)."""

    m = None

    PLUGIN = ""

    def _init_common(self, props, owner: str) -> None:
        m = self.m
        self.intensity, rgb = get_texture(m, props, owner, "intensity", 1.0, emissive=True)
        if rgb is None:
            raise BadInputError(
                f"{owner}: parameter 'intensity' cannot be spatially varying (a texture)"
            )
        self.intensity_rgb = tuple(float(x) for x in rgb)
        _, ambient = get_texture(m, props, owner, "ambient", 0.0, emissive=True)
        if ambient is None:
            raise BadInputError(
                f"{owner}: parameter 'ambient' cannot be spatially varying (a texture)"
            )
        self.ambient_rgb = tuple(float(x) for x in ambient)
        self.m_ambient = m.Color3f(*self.ambient_rgb)
        a, b, c = get_attenuations(props, owner)
        self.constant_attenuation, self.linear_attenuation, self.quadratic_attenuation = a, b, c
        self.m_constant = m.Float(a)
        self.m_linear = m.Float(b)
        self.m_quadratic = m.Float(c)
        self.m_flags = +m.EmitterFlags.DeltaPosition
        self._make_opaque()

    def _make_opaque(self) -> None:
        dr.make_opaque(self.m_position, self.m_constant, self.m_linear, self.m_quadratic)

    def _sync_common(self) -> None:
        m = self.m
        self.constant_attenuation = to_float(self.m_constant)
        self.linear_attenuation = to_float(self.m_linear)
        self.quadratic_attenuation = to_float(self.m_quadratic)
        self.ambient_rgb = rgb_tuple(self.m_ambient)
        self.intensity_rgb = rgb_tuple(constant_rgb(m, self.intensity))

    def _falloff(self, d_world):
        """Angular factor toward the world direction ``d_world`` (from the light)."""
        return 1.0

    def _light_term(self, it, l, d, active):
        """I·att(d)·s [W/m² on a surface facing the light]."""
        m = self.m
        si = dr.zeros(m.SurfaceInteraction3f)
        si.wavelengths = it.wavelengths
        I = self.intensity.eval(si, active)
        att = attenuation(d, self.m_constant, self.m_linear, self.m_quadratic)
        E = I * (att * self._falloff(-l))
        return dr.select(active & (d > 0), finite_or_zero(E), 0)

    def sample_direction(self, it, sample, active=True):
        m = self.m
        l, d = point_light_geometry(it.p, self.m_position)
        l = m.Vector3f(l)
        ds = zeros_record(m.DirectionSample3f)
        ds.p = m.Point3f(self.m_position)
        ds.n = m.Normal3f(0)
        ds.uv = m.Point2f(0)
        ds.time = it.time
        ds.pdf = m.Float(1.0)
        ds.delta = m.Bool(True)
        emitter_ptr = _emitter_ptr(m)
        ds.emitter = emitter_ptr(self) if emitter_ptr is not None else self
        ds.d = l
        ds.dist = d
        return ds, self._light_term(it, l, d, m.Bool(active))

    def eval_direction(self, it, ds, active=True):
        m = self.m
        return self._light_term(it, ds.d, ds.dist, m.Bool(active))

    def pdf_direction(self, it, ds, active=True):
        m = self.m
        return m.Float(0.0)

    def eval(self, si, active=True):
        m = self.m
        return m.Color3f(0)

    def sample_position(self, time, sample, active=True):
        m = self.m
        ps = zeros_record(m.PositionSample3f)
        ps.p = m.Point3f(self.m_position)
        ps.n = m.Normal3f(0)
        ps.uv = m.Point2f(0.5)
        ps.time = time
        ps.pdf = m.Float(1.0)
        ps.delta = m.Bool(True)
        return ps, m.Float(1.0)

    def _ray_direction(self, sample3):
        """World direction and weight factor (falloff / pdf) of an emitted ray."""
        m = self.m
        d = m.warp.square_to_uniform_sphere(sample3)
        return d, m.Float(4 * math.pi)

    def sample_ray(self, time, sample1, sample2, sample3, active=True):
        m = self.m
        d, factor = self._ray_direction(sample3)
        ray = m.Ray3f(m.Point3f(self.m_position), d)
        ray.time = time
        si = dr.zeros(m.SurfaceInteraction3f)
        weight = self.intensity.eval(si, active) * factor
        return ray, dr.select(m.Bool(active), finite_or_zero(weight), 0)

    def bbox(self):
        m = self.m
        return m.ScalarBoundingBox3f(m.ScalarPoint3f(self.position))

    def _traverse_common(self, callback) -> None:
        non_differentiable = +self.m.ParamFlags.NonDifferentiable
        callback.put("intensity", self.intensity, +self.m.ParamFlags.Differentiable)
        callback.put("constant_attenuation", self.m_constant, non_differentiable)
        callback.put("linear_attenuation", self.m_linear, non_differentiable)
        callback.put("quadratic_attenuation", self.m_quadratic, non_differentiable)
        callback.put("ambient", self.m_ambient, non_differentiable)
