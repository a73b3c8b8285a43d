"""Per-point surface modifiers of a loaded scene: perturbed shading normals
(``normalmap`` / ``bumpmap``), opacity (``mask``) and ``null`` surfaces
(:mod:`localillum.scene.surfaces` documents what Mitsuba computes).

:func:`surface_points` returns, for a hit, what the shading model needs:
the normal to shade with, where a perturbation applies the unperturbed
normal of the lit side and the terminator term's α², and the opacity that
weights the surface's radiance. Only shapes with a modifier get code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import mitsuba as mi

from ..scene.surfaces import Surface, perturbed_local_normal
from ..shading.perturb import terminator_alpha2

__all__ = ["SurfacePoints", "modified_shapes", "surface_points"]


@dataclass
class SurfacePoints:
    """Per-lane surface data (``None``: no lane needs it)."""

    n: Any  # shading normal [world]
    two_sided: Any  # per-lane Bool or Python bool, as ShadingPoints wants it
    n_base: Any = None  # unperturbed normal of the lit side [world], where perturbed
    perturbed: Any = None  # Bool: the lane's normal is perturbed
    terminator_a2: Any = None  # α² of the terminator term (0: G = 1)
    opacity: Any = None  # weight of the surface's radiance in [0, 1]


def modified_shapes(loaded) -> list[tuple[int, Surface]]:
    """``(shape index, Surface)`` of every shape with a per-point modifier."""
    return [(i, m.surface) for i, m in enumerate(loaded.materials) if not m.surface.is_plain]


def surface_points(loaded, si, v, shape_index, valid, two_sided) -> SurfacePoints:
    """The shading normal, side and opacity of each lane's hit (see module docs).

    ``two_sided`` is the material table's sidedness (Python bool or ``Bool``).
    """
    mods = modified_shapes(loaded)
    n = si.sh_frame.n
    out = SurfacePoints(n=n, two_sided=two_sided)
    if not mods:
        return out
    perturbed = [(i, s) for i, s in mods if s.perturbation is not None]
    opaque = [(i, s) for i, s in mods if s.opacity or s.null]
    if perturbed:
        frame = si.sh_frame
        wi = frame.to_local(v)
        ts = two_sided if not isinstance(two_sided, bool) else mi.Bool(two_sided)
        out_n, out_base, any_pert, a2 = n, n, mi.Bool(False), mi.Float(0.0)
        for i, s in perturbed:
            m = valid & (shape_index == i)
            pert = s.perturbation
            if s.two_sided and not s.two_sided_inside:
                # twosided outside: Mitsuba mirrors the frame (z → −z) on the back
                back = wi.z < 0
                wi_f = dr.select(back, mi.Vector3f(wi.x, wi.y, -wi.z), wi)
                base = dr.select(back, -frame.n, frame.n)
                n_loc = perturbed_local_normal(pert, si, wi_f)
                n_w = frame.s * n_loc.x + frame.t * n_loc.y + base * n_loc.z
            else:
                # one-sided, or twosided inside: perturb in the shading frame, then
                # (twosided) face the perturbed normal toward the viewer
                n_loc = perturbed_local_normal(pert, si, wi)
                n_w = frame.to_world(n_loc)
                base = frame.n
                if s.two_sided:
                    flip = dr.dot(n_w, v) < 0
                    n_w = dr.select(flip, -n_w, n_w)
                    base = dr.select(flip, -base, base)
            out_n = dr.select(m, n_w, out_n)
            out_base = dr.select(m, base, out_base)
            if pert.use_shadowing_function:
                a2 = dr.select(m, terminator_alpha2(n_loc), a2)
            any_pert |= m
        out.n = out_n
        # the side is decided here: the shading model must not flip again
        out.two_sided = dr.select(any_pert, False, ts)
        out.n_base = out_base
        out.perturbed = any_pert
        out.terminator_a2 = a2
    if opaque:
        opacity = mi.Float(1.0)
        for i, s in opaque:
            m = valid & (shape_index == i)
            a = mi.Float(0.0) if s.null else mi.Float(1.0)
            for tex in s.opacity:
                a = a * dr.clip(tex.eval_1(si, m), 0.0, 1.0)
            opacity = dr.select(m, a, opacity)
        out.opacity = opacity
    return out
