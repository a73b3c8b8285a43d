"""The ``attenuated_spot`` emitter (docs/design.md §4): the attenuated point
light with OpenGL's spot falloff."""

from __future__ import annotations

import math

import drjit as dr
import numpy as np

from ...errors import BadInputError
from ...shading.kernels import finite_or_zero, safe_normalize, spot_falloff_cosine
from .delta_light import AttenuatedEmitter
from .params import get_float, get_transform, plugin_owner, to_float

__all__ = ["NO_CONE_CUTOFF", "AttenuatedSpotEmitter"]

#: ``cutoff_angle`` that means "no cone" (OpenGL's ``GL_SPOT_CUTOFF = 180``).
NO_CONE_CUTOFF = 180.0


class AttenuatedSpotEmitter(AttenuatedEmitter):
    r"""``attenuated_spot``: E = I·s(θ) / (a + b·d + c·d²) (lecture; OpenGL 2.1 §2.14.1).

    s(θ) = max(cos θ, 0)^e where cos θ >= cos(cutoff), 0 outside; 1 for
    a cutoff of exactly 180° (OpenGL). θ is measured from the light's
    local +z axis: cos θ is the z component of the normalized
    ``to_world⁻¹·(−d)`` (as Mitsuba's ``spot``).
    """

    PLUGIN = "attenuated_spot"

    def __init__(self, props):
        m = self.m
        m.Emitter.__init__(self, props)
        owner = plugin_owner(self.PLUGIN, props)
        matrix = get_transform(props, owner, "to_world")
        if matrix is None:
            matrix = np.eye(4)
        cutoff = get_float(props, owner, "cutoff_angle", NO_CONE_CUTOFF)
        if not (cutoff <= 90.0 or cutoff == NO_CONE_CUTOFF):
            raise BadInputError(
                f"{owner}: parameter 'cutoff_angle' = {cutoff} must be in [0°, 90°] "
                "or exactly 180° (no cone), as OpenGL"
            )
        self.cutoff_angle = cutoff
        self.has_cone = cutoff != NO_CONE_CUTOFF
        self.cos_cutoff = math.cos(math.radians(cutoff)) if self.has_cone else -1.0
        self.exponent = get_float(props, owner, "exponent", 0.0)
        self._set_transform(
            m.ScalarAffineTransform4f(np.ascontiguousarray(matrix, dtype=np.float32))
        )
        self.m_exponent = m.Float(self.exponent)
        self._init_common(props, owner)

    def _set_transform(self, to_world) -> None:
        m = self.m
        self.to_world = to_world
        self.to_local = to_world.inverse()
        self.position = to_world @ m.ScalarPoint3f(0, 0, 0)
        self.direction = dr.normalize(to_world @ m.ScalarVector3f(0, 0, 1))
        self.m_to_world = m.AffineTransform4f(to_world)
        self.m_to_local = m.AffineTransform4f(self.to_local)
        self.m_position = m.Point3f(self.position)

    def _make_opaque(self) -> None:
        AttenuatedEmitter._make_opaque(self)
        dr.make_opaque(self.m_exponent)

    def _falloff(self, d_world):
        # Vector3f: a Point3f (as p_light − p is typed) would be translated.
        m = self.m
        local = safe_normalize(self.m_to_local @ m.Vector3f(d_world))
        return spot_falloff_cosine(local.z, self.cos_cutoff, self.m_exponent, self.has_cone)

    def _ray_direction(self, sample3):
        m = self.m
        if not self.has_cone:
            return AttenuatedEmitter._ray_direction(self, sample3)
        local = m.warp.square_to_uniform_cone(sample3, self.cos_cutoff)
        pdf = m.warp.square_to_uniform_cone_pdf(local, self.cos_cutoff)
        s = spot_falloff_cosine(local.z, self.cos_cutoff, self.m_exponent, True)
        d = safe_normalize(self.m_to_world @ m.Vector3f(local))
        return d, finite_or_zero(s * dr.rcp(pdf))

    def traverse(self, callback):
        non_differentiable = +self.m.ParamFlags.NonDifferentiable
        callback.put("to_world", self.m_to_world, non_differentiable)
        callback.put("exponent", self.m_exponent, non_differentiable)
        self._traverse_common(callback)

    def parameters_changed(self, keys=()):
        m = self.m
        matrix = np.array(self.m_to_world.matrix, dtype=np.float32).reshape(4, 4)
        self._set_transform(m.ScalarAffineTransform4f(np.ascontiguousarray(matrix)))
        self.exponent = to_float(self.m_exponent)
        self._sync_common()
        self._make_opaque()
        m.Emitter.parameters_changed(self, keys)

    def to_string(self):
        return (
            f"AttenuatedSpotEmitter[position={list(self.position)}, "
            f"direction={list(self.direction)}, intensity={self.intensity_rgb}, "
            f"cutoff_angle={self.cutoff_angle}, exponent={self.exponent}, "
            f"attenuation=({self.constant_attenuation}, {self.linear_attenuation}, "
            f"{self.quadratic_attenuation})]"
        )
