"""Tests of localillum.shading.model: all lights summed, against the oracle."""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from helpers import col, flt, np3, unit, vec

from localillum import oracle as O
from localillum.scene.lights import AmbientLight, DirectionalLight, PointLight, SpotLight
from localillum.shading import model as M

N_POINTS = 100_000
#: mixed geometry: relative tolerance plus an absolute floor for grazing terms
RTOL, ATOL = 2e-4, 1e-6

LIGHTS = [
    PointLight([1, 2, 3], [5, 4, 3], name="key"),
    PointLight([-2, 1, 1], [2, 2, 2], attenuation=(0.5, 0.2, 0.1), name="soft"),
    SpotLight(
        [0, 0, 3], [0, 0, -1], [10, 10, 10], cutoff_angle=40, beam_width=20, name="mitsuba_spot"
    ),
    SpotLight(
        [2, 0, 2],
        [-1, 0, -1],
        [8, 8, 8],
        falloff="cosine",
        cutoff_angle=50,
        exponent=4,
        name="lecture_spot",
    ),
    DirectionalLight([0.3, -0.2, -1], [0.5, 0.6, 0.7], name="sun"),
    AmbientLight([0.1, 0.1, 0.2]),
]


def _oracle_lights():
    out = []
    for x in LIGHTS:
        if isinstance(x, PointLight):
            out.append(
                {
                    "kind": "point",
                    "position": x.position,
                    "intensity": x.intensity,
                    "abc": (x.attenuation.constant, x.attenuation.linear, x.attenuation.quadratic),
                }
            )
        elif isinstance(x, SpotLight):
            out.append(
                {
                    "kind": "spot",
                    "position": x.position,
                    "intensity": x.intensity,
                    "axis": x.direction,
                    "falloff": x.falloff,
                    "cutoff": math.radians(x.cutoff_angle),
                    "beam": math.radians(x.beam_width),
                    "exponent": x.exponent,
                    "has_cone": x.has_cone,
                    "abc": (x.attenuation.constant, x.attenuation.linear, x.attenuation.quadratic),
                }
            )
        elif isinstance(x, DirectionalLight):
            out.append(
                {"kind": "directional", "direction": x.direction, "irradiance": x.irradiance}
            )
    return out


@pytest.mark.parametrize("normalization", ["energy", "classic"])
def test_shade_matches_oracle_with_every_light_type(rng, normalization):
    p = rng.uniform(-1, 1, (N_POINTS, 3)) * [1, 1, 0.3]
    n = unit(rng, N_POINTS)
    v = O.normalize(np.array([0.2, -0.3, 4.0]) - p)
    k_d, k_s = rng.uniform(0, 1, (N_POINTS, 3)), rng.uniform(0, 1, (N_POINTS, 3))
    alpha = rng.uniform(1, 60, N_POINTS)
    is_phong = rng.uniform(size=N_POINTS) < 0.5
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    p, n, v, k_d, k_s, alpha = map(f, (p, n, v, k_d, k_s, alpha))
    pts = M.ShadingPoints(
        p=vec(p, mi.Point3f),
        n=vec(n),
        v=vec(v),
        k_a=col(k_d),
        k_d=col(k_d),
        k_s=col(k_s),
        alpha=flt(alpha),
        is_phong=mi.Bool(is_phong),
    )
    out = M.shade(pts, M.pack_lights(LIGHTS), normalization=normalization)
    ref = O.shade_points(
        p,
        n,
        v,
        k_d,
        k_d,
        k_s,
        alpha,
        is_phong,
        _oracle_lights(),
        normalization,
        L_a=np.array([0.1, 0.1, 0.2]),
    )
    for got, want, part in zip(out, ref, ("ambient", "diffuse", "specular")):
        got = np3(got)
        assert np.all(np.isfinite(got)), part
        assert np.allclose(got, want, rtol=RTOL, atol=ATOL), part
    assert np.mean(ref[2] > 0) > 0.2


def test_packed_kernel_is_reused_across_light_values():
    """Light parameters are gathered, not baked in: a new scene with the same
    light counts gives new numbers without a structurally different kernel."""
    pts = M.ShadingPoints(
        p=mi.Point3f(0, 0, 0),
        n=mi.Vector3f(0, 0, 1),
        v=mi.Vector3f(0, 0, 1),
        k_a=mi.Color3f(0.5),
        k_d=mi.Color3f(0.5),
        k_s=mi.Color3f(0),
        alpha=mi.Float(1),
    )
    a = M.shade(pts, M.pack_lights([PointLight([0, 0, 1], [1, 1, 1])]), specular=False)
    b = M.shade(pts, M.pack_lights([PointLight([0, 0, 2], [1, 1, 1])]), specular=False)
    # 0.5/pi * I/d^2 at d = 1 and d = 2
    assert np3(a.diffuse)[0, 0] == pytest.approx(0.5 / math.pi, rel=1e-6)
    assert np3(b.diffuse)[0, 0] == pytest.approx(0.125 / math.pi, rel=1e-6)


def test_per_light_ambient_only_in_classic():
    light = PointLight([0, 0, 2], [1, 1, 1], ambient=[0.4, 0.4, 0.4])
    pts = M.ShadingPoints(
        p=mi.Point3f(0, 0, 0),
        n=mi.Vector3f(0, 0, 1),
        v=mi.Vector3f(0, 0, 1),
        k_a=mi.Color3f(0.5),
        k_d=mi.Color3f(0.5),
        k_s=mi.Color3f(0),
        alpha=mi.Float(1),
    )
    lights = M.pack_lights([light])
    classic = M.shade(pts, lights, normalization="classic")
    energy = M.shade(pts, lights, normalization="energy")
    # k_a * ambient * att = 0.5 * 0.4 / 4
    assert np3(classic.ambient)[0, 0] == pytest.approx(0.05, rel=1e-6)
    assert np3(energy.ambient)[0, 0] == 0


def test_back_face_and_missed_pixels_are_black():
    pts = M.ShadingPoints(
        p=mi.Point3f(0, 0, 0),
        n=mi.Vector3f([0, 0], [0, 0], [1, -1]),
        v=mi.Vector3f(0, 0, 1),
        k_a=mi.Color3f(0.5),
        k_d=mi.Color3f(0.5),
        k_s=mi.Color3f(0.5),
        alpha=mi.Float(10),
        valid=mi.Bool([False, True]),
    )
    out = M.shade(pts, M.pack_lights([PointLight([0, 0, 2], [1, 1, 1]), AmbientLight([1, 1, 1])]))
    assert np.all(np3(out.total) == 0)
