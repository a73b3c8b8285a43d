"""Shadow rays and ambient occlusion (Mitsuba ray tests)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..shading.model import PackedLights

__all__ = ["visibility", "ambient_occlusion", "ao_variance", "lane_rng", "AO_STREAM", "FILM_STREAM"]


def visibility(scene, si, lights: PackedLights, active):
    """Shadow test per light: Mitsuba's ``spawn_ray_to`` the light position
    (for a sphere lamp's direction ``l``: to its surface, ``p + d·l``).

    ``vis(kind, i, l, d, need=True)``: ``i`` is a Python ``int`` or a ``UInt32``
    (inside :func:`~localillum.shading.model.shade`'s symbolic light loop).
    Rays are traced only for the lanes in ``need`` (``shade`` passes those
    where the light contributes) and flagged coherent (neighbouring pixels aim
    at the same light), which changes Embree's traversal order, not the result.
    """
    coherent = mi.Bool(True)

    def vis(kind: str, i, l, d, need=True):
        if kind == "directional":
            ray = si.spawn_ray(mi.Vector3f(l))
        elif kind == "sphere":  # to the lamp's surface along the cone direction
            ray = si.spawn_ray_to(si.p + mi.Vector3f(l) * d)
        else:
            group = getattr(lights, kind)
            p_light = dr.gather(mi.Point3f, group["position"], mi.UInt32(i))
            ray = si.spawn_ray_to(p_light)
        return ~scene.ray_test(ray, coherent, active & need)

    return vis


def ao_variance(k_a, L_a, A, samples: int):
    """Variance of the AO estimate of the ambient term, (k_a L_a)² p(1−p)/n.

    ``p`` is the add-one (Laplace) estimate of the unoccluded fraction,
    (n·A + 1)/(n + 2), so the variance is never exactly 0 for a finite n.
    """
    p = (A * samples + 1.0) / (samples + 2.0)
    c = k_a * L_a
    return c * c * (p * (1.0 - p) / samples)


#: ``lane_rng`` stream of the film and aperture samples of ``spp > 1`` renders
FILM_STREAM = 0
#: ``lane_rng`` stream of the ambient-occlusion rays of ``spp > 1`` renders:
#: apart from the film's, so that where the primary samples land does not
#: depend on whether the scene (or the emitter subset a per-light breakdown
#: renders) has an ambient term that draws AO rays
AO_STREAM = 1


def lane_rng(seed: int, index, stream: int = FILM_STREAM):
    """A ``PCG32`` per lane, a function of ``(seed, index, stream)`` only
    (``index``: the pixel or element), so a pixel's numbers do not depend on
    the tile it is rendered in: ``seed(initstate = seed + index, initseq =
    2 index + stream)``; streams 0 and 1 of a lane are PCG's distinct
    sequences (O'Neill 2014: the increment ``2·initseq + 1`` selects one).

    (``PCG32(size, initstate, initseq)`` adds the lane's position in the array
    to both; over a whole frame that is the pixel index, hence these values,
    but in a tile it is not.)
    """
    index = mi.UInt64(index)
    rng = mi.PCG32(size=dr.width(index))
    rng.seed(initstate=mi.UInt64(seed) + index, initseq=index + index + int(stream))
    return rng


def ambient_occlusion(scene, si, n, samples: int, rng, active):
    """``(A, rng)``: the cosine-weighted unoccluded fraction A of the hemisphere
    around ``n`` and the advanced ``rng``.

    ``samples`` rays per point, directions drawn from ``rng`` (a ``PCG32`` per
    lane), no maximum distance: A is the fraction of a uniform ``constant``
    emitter's light that reaches the point (1 with no occluder). The samples
    run in a Dr.Jit symbolic loop (compile time independent of the count).
    """
    if samples <= 0:
        return mi.Float(1.0), rng
    frame = mi.Frame3f(n)
    width = dr.width(n)

    def cond(k, rng, hits):
        return k < samples

    def body(k, rng, hits):
        u = mi.Point2f(rng.next_float32(), rng.next_float32())
        d = frame.to_world(mi.warp.square_to_cosine_hemisphere(u))
        hits += dr.select(scene.ray_test(si.spawn_ray(d), active), 1.0, 0.0)
        return k + 1, rng, hits

    _, rng, hits = dr.while_loop(
        (dr.zeros(mi.UInt32, width), rng, dr.zeros(mi.Float, width)), cond, body, label="ao"
    )
    return 1.0 - hits * (1.0 / samples), rng
