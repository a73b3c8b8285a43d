"""Shadow rays traced once for the configurations of a sweep.

Configurations that share a traced 1-spp G-buffer (:func:`render_iter`)
and their lights (the same :class:`~localillum.shading.model.PackedLights`)
cast the same shadow rays: each ray goes from the surface point to a light
and does not depend on the material, the normalization or the exponent. A
:class:`ShadowTable` traces every point, spot and directional light's ray
once per lane of the whole frame and keeps the answer (one ``Bool`` per
light and lane); each configuration's ``visibility`` reads it back
(``dr.gather``) instead of tracing.

Bit-identical to tracing per configuration: the table is made with the same
:func:`~localillum.renderer.occlusion.visibility` rays (same origin and
target, same ``ray_test``) on a superset of the lanes any configuration asks
for (valid points the light reaches, ``E > 0``; a configuration also needs
``n·l > 0`` and its own facing tests), and where a configuration asks for no
ray the answer is masked by ``lit = False`` either way. Other light kinds
(Mitsuba ``emitter`` lights) still trace per configuration.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..gbuffer import Hit
from ..shading.model import PackedLights, light_sample
from .occlusion import visibility

__all__ = ["TABLE_KINDS", "MAX_TABLE_LIGHTS", "ShadowTable", "table_bytes"]

#: the light kinds a table holds
TABLE_KINDS = ("point", "spot", "directional")
#: at most this many lights in a table (its kernel is unrolled per light)
MAX_TABLE_LIGHTS = 64


def _counts(lights: PackedLights) -> dict[str, int]:
    return {k: c for k, c in lights.groups() if k in TABLE_KINDS and c > 0}


def table_bytes(lights: PackedLights, pixels: int) -> int:
    """Bytes of the table of ``lights`` over ``pixels`` lanes (0: none is
    made, no point / spot / directional light or more than
    :data:`MAX_TABLE_LIGHTS`)."""
    n = sum(_counts(lights).values())
    return 0 if n == 0 or n > MAX_TABLE_LIGHTS else n * pixels


class ShadowTable:
    """The visibility of every table light at every lane of ``hit`` (see the
    module docs); :meth:`visibility` is a drop-in for
    :func:`~localillum.renderer.occlusion.visibility` on that ``hit``."""

    def __init__(self, scene, hit: Hit, lights: PackedLights):
        self.hit, self.lights = hit, lights
        self.pixels = dr.width(hit.valid)
        si, valid = hit.si, hit.valid
        traced = visibility(scene, si, lights, valid)
        self.tables: dict[str, mi.Bool] = {}
        lane = dr.arange(mi.UInt32, self.pixels)
        for kind, count in _counts(lights).items():
            table = dr.zeros(mi.Bool, count * self.pixels)
            for i in range(count):
                l, d, E, _ = light_sample(lights, kind, mi.UInt32(i), si.p)
                need = valid & dr.any(E > 0)
                dr.scatter(table, traced(kind, i, l, d, need), lane + i * self.pixels)
            self.tables[kind] = table
        dr.eval(*self.tables.values())

    def visibility(self, scene, si, lights: PackedLights, active):
        """``vis(kind, i, l, d, need=True)`` reading the table (other kinds trace)."""
        traced = visibility(scene, si, lights, active)
        lane = dr.arange(mi.UInt32, self.pixels)
        tables, pixels = self.tables, self.pixels

        def vis(kind: str, i, l, d, need=True):
            if kind not in tables:
                return traced(kind, i, l, d, need)
            index = mi.UInt32(i) * pixels + lane
            return dr.gather(mi.Bool, tables[kind], index, active & need)

        return vis
