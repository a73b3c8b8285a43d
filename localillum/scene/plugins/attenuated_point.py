"""The ``attenuated_point`` emitter (docs/design.md §4)."""

from __future__ import annotations

import numpy as np

from ...checks import check_vec3
from ...errors import BadInputError
from .delta_light import AttenuatedEmitter
from .params import flatten3, get_transform, plugin_owner

__all__ = ["AttenuatedPointEmitter"]


class AttenuatedPointEmitter(AttenuatedEmitter):
    r"""``attenuated_point``: E = I / (a + b·d + c·d²) (lecture; OpenGL 2.1 §2.14.1).

    ``sample_ray`` (used by particle tracing only) weights rays by 4π·I:
    exact for the inverse-square law (0, 0, 1), which transport itself
    produces; other attenuations have no ray-space counterpart.
    """

    PLUGIN = "attenuated_point"

    def __init__(self, props):
        m = self.m
        m.Emitter.__init__(self, props)
        owner = plugin_owner(self.PLUGIN, props)
        matrix = get_transform(props, owner, "to_world")
        if "position" in props:
            if matrix is not None:
                raise BadInputError(
                    f"{owner}: give only one of the parameters 'position' and 'to_world'"
                )
            position = check_vec3(owner, "position", list(props.get("position")))
        elif matrix is not None:
            position = matrix[:3, 3] / matrix[3, 3]
        else:
            position = np.zeros(3)
        self.position = m.ScalarPoint3f(*(float(x) for x in position))
        self.m_position = m.Point3f(self.position)
        self._init_common(props, owner)

    def traverse(self, callback):
        callback.put("position", self.m_position, +self.m.ParamFlags.Differentiable)
        self._traverse_common(callback)

    def parameters_changed(self, keys=()):
        m = self.m
        self.position = m.ScalarPoint3f(*flatten3(self.m_position))
        self._sync_common()
        self._make_opaque()
        m.Emitter.parameters_changed(self, keys)

    def to_string(self):
        return (
            f"AttenuatedPointEmitter[position={list(self.position)}, "
            f"intensity={self.intensity_rgb}, attenuation=({self.constant_attenuation}, "
            f"{self.linear_attenuation}, {self.quadratic_attenuation})]"
        )
