"""Tests of localillum.shading.kernels: spot values, NumPy oracle, edge cases."""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from helpers import col, flt, np1, np3, unit, vec

from localillum import oracle as O
from localillum.shading import kernels as K

#: Relative tolerance of a well-conditioned float32 evaluation.
RTOL = 1e-5
#: Absolute error of a float32 dot product of unit vectors (a few ulp of 1).
DOT_EPS = 3e-7
#: Number of seeded random inputs checked against the oracle.
N_RANDOM = 100_000
#: Spot values are hand-computed to 6 significant digits.
SPOT_RTOL = 2e-6

INV_PI = 1 / math.pi
S2 = 1 / math.sqrt(2)
S3 = math.sqrt(3) / 2


def _shade(n, v, l, E=1.0, k_d=0.0, k_s=0.0, exponent=10.0, phong=False, norm="energy"):
    d, s = K.shade_light(
        vec([n]),
        vec([v]),
        vec([l]),
        col([[E] * 3]),
        col([[k_d] * 3]),
        col([[k_s] * 3]),
        flt([exponent]),
        is_phong=phong,
        normalization=norm,
    )
    return float(np3(d)[0, 0]), float(np3(s)[0, 0])


# (n, v, l, E, k_d, k_s, exponent, phong, normalization) -> (L_d, L_s)
SHADE_TABLE = [
    # Lambert at normal incidence: k_d/pi * E * 1
    (((0, 0, 1), (0, 0, 1), (0, 0, 1), 1, 1, 0, 10, False, "energy"), (INV_PI, 0)),
    # Lambert with the light at 60 deg: cos = 0.5
    (((0, 0, 1), (0, 0, 1), (S3, 0, 0.5), 1, 1, 0, 10, False, "energy"), (0.5 * INV_PI, 0)),
    # Phong energy, l = v = n: (a+2)/2pi = 12/2pi
    (((0, 0, 1), (0, 0, 1), (0, 0, 1), 1, 0, 1, 10, True, "energy"), (0, 6 * INV_PI)),
    # Blinn-Phong energy, l = v = n: (a+8)/8pi = 18/8pi
    (((0, 0, 1), (0, 0, 1), (0, 0, 1), 1, 0, 1, 10, False, "energy"), (0, 2.25 * INV_PI)),
    # Phong classic, l = v = n: E/pi * k_s * 1 (no cosine, no normalization)
    (((0, 0, 1), (0, 0, 1), (0, 0, 1), 1, 0, 1, 10, True, "classic"), (0, INV_PI)),
    # Phong energy, mirror configuration at 45 deg: 12/2pi * cos45
    (((0, 0, 1), (-S2, 0, S2), (S2, 0, S2), 1, 0, 1, 10, True, "energy"), (0, 6 * INV_PI * S2)),
    # Blinn-Phong energy, light at 60 deg, v = n: n.h = cos30, a=2: 10/8pi * 0.75 * 0.5
    (
        ((0, 0, 1), (0, 0, 1), (S3, 0, 0.5), 1, 0, 1, 2, False, "energy"),
        (0, 10 / 8 * INV_PI * 0.375),
    ),
    # Blinn-Phong classic, same: E/pi * 0.75 (lobe only)
    (((0, 0, 1), (0, 0, 1), (S3, 0, 0.5), 1, 0, 1, 2, False, "classic"), (0, 0.75 * INV_PI)),
    # Phong classic, light at 60 deg, v = n: r.v = cos 60 = 0.5, a=3: 0.125/pi; diffuse 0.5/pi*0.5
    (
        ((0, 0, 1), (0, 0, 1), (S3, 0, 0.5), 1, 0.5, 1, 3, True, "classic"),
        (0.25 * INV_PI, 0.125 * INV_PI),
    ),
    # Light term E = 4 scales both
    (((0, 0, 1), (0, 0, 1), (0, 0, 1), 4, 0.5, 0, 10, False, "energy"), (2 * INV_PI, 0)),
    # Below the horizon: nothing, either normalization
    (((0, 0, 1), (0, 0, 1), (0, 0, -1), 1, 1, 1, 10, True, "classic"), (0, 0)),
    # Grazing light (n.l = 0): nothing
    (((0, 0, 1), (0, 0, 1), (1, 0, 0), 1, 1, 1, 0, False, "classic"), (0, 0)),
    # exponent = 0: the lobe is 1 everywhere above the horizon; Phong energy 2/2pi * cos60
    (((0, 0, 1), (1, 0, 0), (S3, 0, 0.5), 1, 0, 1, 0, True, "energy"), (0, INV_PI * 0.5)),
]


@pytest.mark.parametrize("args,expected", SHADE_TABLE)
def test_shade_light_spot_values(args, expected):
    n, v, l, E, k_d, k_s, exponent, phong, norm = args
    got = _shade(n, v, l, E, k_d, k_s, exponent, phong, norm)
    assert got == pytest.approx(expected, rel=SPOT_RTOL, abs=1e-7)


# (d, a, b, c) -> 1/(a + b d + c d^2)
ATTENUATION_TABLE = [
    (2.0, 0, 0, 1, 0.25),  # inverse square at 2 m
    (2.0, 1, 0, 0, 1.0),  # constant only: no falloff
    (2.0, 1, 0.5, 0.25, 1 / 3),  # OpenGL-style soft falloff: 1 + 1 + 1
    (0.5, 0, 1, 0, 2.0),  # linear only at 0.5 m
    (0.0, 0, 0, 1, 0.0),  # light at the point, a = 0: defined as 0 (no contribution)
    (0.0, 1, 0, 1, 1.0),  # d = 0 with a constant term: finite
    (1e-3, 0, 0, 1, 1e6),  # light 1 mm away: large but finite
]


@pytest.mark.parametrize("d,a,b,c,expected", ATTENUATION_TABLE)
def test_attenuation_spot_values(d, a, b, c, expected):
    got = np1(K.attenuation(flt([d]), a, b, c))[0]
    assert got == pytest.approx(expected, rel=SPOT_RTOL)
    assert O.attenuation(d, a, b, c) == pytest.approx(expected, rel=1e-12)


# (theta [deg], cutoff [deg], beam [deg]) -> Mitsuba spot falloff
SPOT_LINEAR_TABLE = [
    (10.0, 20.0, 15.0, 1.0),  # inside the beam
    (17.5, 20.0, 15.0, 0.5),  # half-way through the transition
    (19.0, 20.0, 15.0, 0.2),  # near the cutoff
    (25.0, 20.0, 15.0, 0.0),  # outside the cone
    (0.0, 20.0, 20.0, 1.0),  # beam = cutoff: a hard edge
    (100.0, 120.0, 90.0, 2 / 3),  # wide cone, transition 90..120
]


@pytest.mark.parametrize("theta,cutoff,beam,expected", SPOT_LINEAR_TABLE)
def test_spot_linear_spot_values(theta, cutoff, beam, expected):
    ct = flt([math.cos(math.radians(theta))])
    got = np1(K.spot_falloff_linear(ct, math.radians(cutoff), math.radians(beam)))[0]
    assert got == pytest.approx(expected, rel=1e-5, abs=2e-6)


# (cos theta, cutoff [deg], exponent, cone) -> lecture/OpenGL falloff
SPOT_COSINE_TABLE = [
    (0.5, 70.0, 2.0, True, 0.25),  # inside the cone: cos^2
    (0.3, 70.0, 2.0, True, 0.0),  # outside (cos 70 = 0.342)
    (1.0, 0.0, 5.0, True, 1.0),  # on the axis of a zero-width cone
    (0.5, 90.0, 0.0, True, 1.0),  # exponent 0: a hard cone
    (-0.5, 180.0, 3.0, False, 1.0),  # cutoff 180: no cone, factor 1 (OpenGL)
    (0.8, 60.0, 1e4, True, 0.0),  # huge exponent underflows to 0, finite
]


@pytest.mark.parametrize("ct,cutoff,e,cone,expected", SPOT_COSINE_TABLE)
def test_spot_cosine_spot_values(ct, cutoff, e, cone, expected):
    got = np1(K.spot_falloff_cosine(flt([ct]), math.cos(math.radians(cutoff)), e, cone))[0]
    assert got == pytest.approx(expected, rel=SPOT_RTOL, abs=1e-7)


# (c, exponent) -> max(c, 0)^exponent with 0^0 = 1
POWER_TABLE = [
    (0.5, 2.0, 0.25),  # plain power
    (0.0, 0.0, 1.0),  # 0^0 = 1 (limit in exponent)
    (-0.5, 0.0, 1.0),  # exponent = 0: constant lobe
    (-0.5, 2.0, 0.0),  # negative cosine clamps to 0
    (1.0, 1e4, 1.0),  # peak of a mirror-like lobe
    (0.99, 1e4, 0.0),  # 0.99^1e4 = 2e-44 underflows in float32
    (0.0, 1e4, 0.0),  # 0^exponent = 0
]


@pytest.mark.parametrize("c,exponent,expected", POWER_TABLE)
def test_clamped_power_spot_values(c, exponent, expected):
    got = np1(K.clamped_power(flt([c]), flt([exponent])))[0]
    assert got == pytest.approx(expected, rel=SPOT_RTOL, abs=1e-30)
    assert float(O.clamped_power(c, exponent)) == pytest.approx(expected, rel=1e-12, abs=1e-30)


def test_reflect_and_half_vector_spot_values():
    n, l, v = vec([(0, 0, 1)]), vec([(S2, 0, S2)]), vec([(0, 0, 1)])
    # r of a 45 deg light is its mirror image
    assert np3(K.reflect(l, n))[0] == pytest.approx([-S2, 0, S2], abs=1e-6)
    # h between a 90 deg light and the normal is at 22.5 deg... here 45/2
    h = np3(K.half_vector(l, v))[0]
    t = math.radians(22.5)
    assert h == pytest.approx([math.sin(t), 0, math.cos(t)], abs=1e-6)
    # l = -v: h undefined, returned as the zero vector (finite)
    assert np3(K.half_vector(vec([(0, 0, -1)]), v))[0] == pytest.approx([0, 0, 0])


def _f32(a):
    return np.asarray(a, np.float32).astype(np.float64)


@pytest.fixture(scope="module")
def random_inputs():
    rng = np.random.default_rng(1234)
    n, l, v = unit(rng, N_RANDOM), unit(rng, N_RANDOM), unit(rng, N_RANDOM)
    E = rng.uniform(0, 10, (N_RANDOM, 3))
    k_d, k_s = rng.uniform(0, 1, (N_RANDOM, 3)), rng.uniform(0, 1, (N_RANDOM, 3))
    exponent = np.exp(rng.uniform(np.log(0.1), np.log(1e3), N_RANDOM))
    exponent[:1000] = 0.0
    return [_f32(x) for x in (n, v, l, E, k_d, k_s, exponent)]


@pytest.mark.parametrize("normalization", ["energy", "classic"])
@pytest.mark.parametrize("phong", [True, False])
def test_shade_light_matches_oracle(random_inputs, normalization, phong):
    """1e5 seeded inputs: relative error within RTOL plus float32 conditioning.

    The condition number of c^exponent in c is exponent/c and that of cos(l) is
    1/cos, so the tolerance is RTOL + DOT_EPS (1/cos_l + exponent/c).
    """
    n, v, l, E, k_d, k_s, exponent = random_inputs
    d, s = K.shade_light(
        vec(n),
        vec(v),
        vec(l),
        col(E),
        col(k_d),
        col(k_s),
        flt(exponent),
        is_phong=phong,
        normalization=normalization,
    )
    d, s = np3(d), np3(s)
    od, os_ = O.shade_light(n, v, l, E, k_d, k_s, exponent, phong, normalization)
    cos_l = np.abs(O.dot(n, l))
    c = np.abs(O.dot(O.reflect(l, n), v) if phong else O.dot(n, O.half_vector(l, v)))
    tol_d = RTOL + DOT_EPS / np.maximum(cos_l, 1e-12)
    tol_s = RTOL + DOT_EPS * (1 / np.maximum(cos_l, 1e-12) + exponent / np.maximum(c, 1e-12))
    assert np.all(np.abs(d - od) <= tol_d[:, None] * np.abs(od) + 1e-12)
    assert np.all(np.abs(s - os_) <= tol_s[:, None] * np.abs(os_) + 1e-12)
    assert (od > 0).mean() > 0.4 and (os_ > 0).mean() > 0.2  # the test sees lit points
    # well-conditioned points meet 1e-5 relative on their own
    good = (tol_s < 2 * RTOL) & (os_[:, 0] > 0)
    assert good.sum() > 1000
    assert np.max(np.abs(s - os_)[good] / os_[good]) < 2 * RTOL


def test_lobes_match_oracle(random_inputs):
    n, v, l, *_, exponent = random_inputs
    for kern, orac in ((K.phong_lobe, O.phong_lobe), (K.blinn_phong_lobe, O.blinn_phong_lobe)):
        got = np1(kern(vec(n), vec(l), vec(v), flt(exponent)))
        ref = orac(n, l, v, exponent)
        assert np.all(np.isfinite(got))
        assert np.allclose(got, ref, rtol=1e-3, atol=1e-6)


def test_spot_falloffs_match_oracle(rng):
    ct = rng.uniform(-1, 1, N_RANDOM)
    cut = rng.uniform(0.05, math.pi, N_RANDOM)
    beam = cut * rng.uniform(0, 1, N_RANDOM)
    got = np1(K.spot_falloff_linear(flt(ct), flt(cut), flt(beam)))
    ref = O.spot_linear(_f32(ct), _f32(cut), _f32(beam))
    # acos is ill-conditioned at |cos| -> 1; compare away from the cone edges
    edge = (np.abs(_f32(ct) - np.cos(_f32(cut))) < 1e-5) | (
        np.abs(_f32(ct) - np.cos(_f32(beam))) < 1e-5
    )
    assert np.allclose(got[~edge], ref[~edge], rtol=1e-4, atol=1e-4)
    e = rng.uniform(0, 50, N_RANDOM)
    cc = np.cos(rng.uniform(0, math.pi / 2, N_RANDOM))
    got = np1(K.spot_falloff_cosine(flt(ct), flt(cc), flt(e)))
    ref = O.spot_cosine(_f32(ct), _f32(cc).astype(np.float32).astype(np.float64), _f32(e))
    ok = np.abs(_f32(ct) - _f32(cc)) > 1e-6
    assert np.allclose(got[ok], ref[ok], rtol=1e-4, atol=1e-6)


def test_attenuation_matches_oracle(rng):
    d = rng.uniform(0, 100, N_RANDOM)
    a, b, c = rng.uniform(0, 2, (3, N_RANDOM))
    got = np1(K.attenuation(flt(d), flt(a), flt(b), flt(c)))
    ref = O.attenuation(*(_f32(x) for x in (d, a, b, c)))
    assert np.allclose(got, ref, rtol=1e-5, atol=0)


# ---------------------------------------------------------------- edge cases


def _shade_all(n, v, l, E=(1, 1, 1), exponent=10.0, two_sided=False, norm="energy", phong=True):
    nn, front = K.orient_normal(vec(n), vec(v), two_sided)
    d, s = K.shade_light(
        nn,
        vec(v),
        vec(l),
        col(E),
        col([(0.5, 0.5, 0.5)] * len(n)),
        col([(0.5, 0.5, 0.5)] * len(n)),
        flt(np.broadcast_to(exponent, len(n))),
        is_phong=phong,
        normalization=norm,
        active=front,
    )
    return np3(d), np3(s)


@pytest.mark.parametrize("norm", ["energy", "classic"])
@pytest.mark.parametrize("phong", [True, False])
def test_edge_cases_finite(norm, phong):
    z = (0, 0, 1)
    cases = [
        (z, z, (0, 0, -1)),  # light below the horizon
        (z, z, (1, 0, 0)),  # grazing light
        (z, (1, 0, 0), (S2, 0, S2)),  # grazing view
        (z, (0.6, 0, 0.8), (-0.6, 0, -0.8)),  # l = -v: |l + v| = 0
        ((0, 0, 0), z, z),  # zero normal
        (z, (0, 0, -1), z),  # back face
    ]
    n, v, l = (np.array([c[i] for c in cases], float) for i in range(3))
    for exponent in (0.0, 1e4):
        d, s = _shade_all(n, v, l, exponent=exponent, norm=norm, phong=phong)
        assert np.all(np.isfinite(d)) and np.all(np.isfinite(s))
        # every case except the grazing view contributes nothing
        assert np.all(d[[0, 1, 3, 4, 5]] == 0) and np.all(s[[0, 1, 3, 4, 5]] == 0)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs_map_to_zero(bad):
    z = np.array([[0, 0, 1.0]] * 4)
    n, v, l = z.copy(), z.copy(), z.copy()
    E = np.ones((4, 3))
    n[0, 0], v[1, 1], l[2, 2], E[3, 0] = bad, bad, bad, bad
    d, s = _shade_all(n, v, l, E=E)
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(s))
    assert np.all(d[:3] == 0)  # a non-finite direction kills the contribution
    assert d[3, 0] == 0 and d[3, 1] > 0  # a non-finite channel of E is 0, others survive


def test_two_sided_flips_toward_viewer():
    n, v, l = np.array([[0, 0, 1.0]]), np.array([[0, 0, -1.0]]), np.array([[0, 0, -1.0]])
    d1, _ = _shade_all(n, v, l, two_sided=False)
    d2, _ = _shade_all(n, v, l, two_sided=True)
    assert d1[0, 0] == 0  # one-sided back face: black, as Mitsuba
    assert d2[0, 0] == pytest.approx(0.5 * INV_PI, rel=SPOT_RTOL)


def test_point_light_at_shading_point_is_finite():
    p = mi.Point3f(1, 2, 3)
    l, d = K.point_light_geometry(p, mi.Point3f(1, 2, 3))
    assert np3(l)[0].tolist() == [0, 0, 0] and np1(d)[0] == 0
    assert np1(K.attenuation(d, 0.0, 0.0, 1.0))[0] == 0


def test_ambient_term():
    k_a, L_a = col([(0.5, 0.25, 1.0)]), mi.Color3f(2.0, 2.0, 2.0)
    # k_a * L_a * A with A = 0.5
    assert np3(K.ambient_term(k_a, L_a, flt([0.5])))[0] == pytest.approx([0.5, 0.25, 1.0])
    assert np3(K.ambient_term(k_a, L_a, 1.0, active=mi.Bool(False)))[0].tolist() == [0, 0, 0]


def test_single_element_and_wide_arrays_agree():
    n, v, l = (0, 0, 1), (0, 0.6, 0.8), (0.6, 0, 0.8)
    one = _shade(n, v, l, 1, 0.5, 0.5, 20, True)
    wide = K.shade_light(
        vec([n] * 4096),
        vec([v] * 4096),
        vec([l] * 4096),
        col([(1, 1, 1)] * 4096),
        col([(0.5,) * 3] * 4096),
        col([(0.5,) * 3] * 4096),
        flt([20] * 4096),
        is_phong=True,
    )
    assert np.all(np3(wide[0])[:, 0] == one[0]) and np.all(np3(wide[1])[:, 0] == one[1])
    assert dr.width(wide[0]) == 4096


def test_specular_false_builds_no_specular():
    d, s = K.shade_light(
        vec([(0, 0, 1)]),
        vec([(0, 0, 1)]),
        vec([(0, 0, 1)]),
        col([(1, 1, 1)]),
        col([(1, 1, 1)]),
        col([(1, 1, 1)]),
        flt([10]),
        specular=False,
    )
    assert np3(s)[0].tolist() == [0, 0, 0] and np3(d)[0, 0] == pytest.approx(INV_PI)


# ----------------------------------------------------------------- anisotropic lobe


@pytest.fixture(scope="module")
def anisotropic_inputs(random_inputs):
    rng = np.random.default_rng(4321)
    t = _f32(unit(rng, N_RANDOM))
    e_u = _f32(np.exp(rng.uniform(np.log(0.1), np.log(1e3), N_RANDOM)))
    e_v = _f32(np.exp(rng.uniform(np.log(0.1), np.log(1e3), N_RANDOM)))
    return (*random_inputs, t, e_u, e_v)


@pytest.mark.parametrize("normalization", ["energy", "classic"])
def test_anisotropic_shade_light_matches_oracle(anisotropic_inputs, normalization):
    """1e5 seeded inputs, random tangents and exponent pairs 0.1–1000: the
    anisotropic Blinn-Phong radiance equals the NumPy oracle; the conditioning
    of c^e in c is e/c (e the per-direction exponent, at most max(α_u, α_v))."""
    n, v, l, E, k_d, k_s, exponent, t, e_u, e_v = anisotropic_inputs
    d, s = K.shade_light(
        vec(n), vec(v), vec(l), col(E), col(k_d), col(k_s), flt(exponent),
        normalization=normalization, anisotropic=(vec(t), flt(e_u), flt(e_v)),
    )  # fmt: skip
    od, os_ = O.shade_light(
        n, v, l, E, k_d, k_s, exponent, False, normalization, anisotropic=(t, e_u, e_v)
    )
    s = np3(s)
    c = np.abs(O.dot(n, O.half_vector(l, v)))
    cos_l = np.abs(O.dot(n, l))
    tol_d = RTOL + DOT_EPS / np.maximum(cos_l, 1e-12)
    assert np.all(np.abs(np3(d) - od) <= tol_d[:, None] * np.abs(od) + 1e-12)
    e_max = np.maximum(e_u, e_v)
    # the exponent's own rounding: e·ln(c) of a float32 e and (h·t)² terms
    tol = RTOL + DOT_EPS * (1 / np.maximum(cos_l, 1e-12) + 4 * e_max / np.maximum(c, 1e-12))
    tol += 4e-7 * e_max * np.abs(np.log(np.maximum(c, 1e-30)))
    assert np.all(np.abs(s - os_) <= tol[:, None] * np.abs(os_) + 1e-12)
    assert (os_ > 0).mean() > 0.2


def test_anisotropic_lobe_spot_values():
    """Hand-computed: n = z, t = x, l and v symmetric about h. h along n: 1
    whatever the exponents; h tilted by θ in the x-z plane: cos θ^α_u; in the
    y-z plane: cos θ^α_v; at 45° azimuth: cos θ^((α_u+α_v)/2); a tangent given
    off the tangent plane is made orthogonal to n first."""
    th = 0.3
    c, s_ = math.cos(th), math.sin(th)

    def lobe(h, t=(1, 0, 0), eu=100.0, ev=4.0):
        h = np.asarray(h, np.float64) / np.linalg.norm(h)
        n = np.array([0.0, 0, 1])
        v = np.array([0.0, 0, 1]) if np.allclose(h, n) else 2 * h[2] * h - n  # h = (l+v)/|l+v|
        lv = 2 * np.dot(n, h) * h - v
        args = (vec([0, 0, 1]), vec(lv), vec(v), vec(t), flt([eu]), flt([ev]))
        return np1(K.anisotropic_blinn_phong_lobe(*args))[0]

    assert lobe([0, 0, 1]) == pytest.approx(1.0)
    assert lobe([s_, 0, c]) == pytest.approx(c**100, rel=1e-4)
    assert lobe([0, s_, c]) == pytest.approx(c**4, rel=1e-5)
    r = s_ / math.sqrt(2)
    assert lobe([r, r, c]) == pytest.approx(c**52, rel=1e-4)
    assert lobe([s_, 0, c], t=(1, 0, 0.7)) == pytest.approx(c**100, rel=1e-4)
    assert lobe([s_, 0, c], t=(0, 1, 0)) == pytest.approx(c**4, rel=1e-5)  # axes swapped
    norm = np1(K.anisotropic_blinn_phong_normalization(flt([100.0]), flt([4.0])))[0]
    assert norm == pytest.approx(math.sqrt(108 * 12) / (8 * math.pi), rel=1e-6)


def test_anisotropic_lobe_with_equal_exponents_is_blinn_phong(random_inputs):
    n, v, l, *_, exponent = random_inputs
    t = unit(np.random.default_rng(9), N_RANDOM)
    a = np1(
        K.anisotropic_blinn_phong_lobe(vec(n), vec(l), vec(v), vec(t), flt(exponent), flt(exponent))
    )
    b = np1(K.blinn_phong_lobe(vec(n), vec(l), vec(v), flt(exponent)))
    assert np.allclose(a, b, rtol=2e-5, atol=1e-7)
    an = np1(K.anisotropic_blinn_phong_normalization(flt(exponent), flt(exponent)))
    bn = np1(K.blinn_phong_normalization(flt(exponent)))
    assert np.allclose(an, bn, rtol=1e-6)


@pytest.mark.parametrize(
    "case",
    [
        "h_along_n",
        "l_opposite_v",
        "below_horizon",
        "t_along_n",
        "t_zero",
        "alpha_0",
        "alpha_1e4",
        "nan",
    ],
)
def test_anisotropic_lobe_edge_cases(case):
    """n·l < 0, |l + v| = 0, α = 0, α = 10⁴, a tangent parallel to n or zero,
    NaN input: finite, and the limits the docstring gives."""
    n, l, v, t = [0.0, 0, 1], [0.6, 0, 0.8], [-0.6, 0, 0.8], [1.0, 0, 0]
    eu = ev = 50.0
    want = 1.0
    if case == "l_opposite_v":
        l, v, want = [0.6, 0, 0.8], [-0.6, 0, -0.8], 0.0
    elif case == "below_horizon":
        l, v = [0.6, 0, -0.8], [-0.6, 0, -0.8]
        want = 0.0
    elif case in ("t_along_n", "t_zero"):
        t = [0, 0, 2.0] if case == "t_along_n" else [0, 0, 0.0]
        l, v = [0.6, 0, 0.8], [0.0, 0, 1]
        h = np.array([0.6, 0, 1.8]) / np.linalg.norm([0.6, 0, 1.8])
        eu, ev, want = 10.0, 30.0, h[2] ** 20
    elif case == "alpha_0":
        l, v, eu, ev = [0.6, 0, 0.8], [0.0, 0.6, 0.8], 0.0, 0.0
    elif case == "alpha_1e4":
        l, v, eu, ev, want = [0.6, 0, 0.8], [0.0, 0.6, 0.8], 1e4, 1e4, 0.0
    elif case == "nan":
        l = [math.nan, 0, 0.8]
    got = np1(K.anisotropic_blinn_phong_lobe(vec(n), vec(l), vec(v), vec(t), flt([eu]), flt([ev])))
    if case == "nan":
        _, s = K.shade_light(
            vec(n), vec(v), vec(l), col([1, 1, 1]), col([0, 0, 0]), col([1, 1, 1]), flt([eu]),
            anisotropic=(vec(t), flt([eu]), flt([ev])),
        )  # fmt: skip
        assert np.all(np3(s) == 0)
        return
    assert np.isfinite(got).all()
    assert got[0] == pytest.approx(want, rel=1e-4, abs=1e-12)
    ref = O.anisotropic_blinn_phong_lobe(
        np.array([n]), np.array([l]), np.array([v]), np.array([t]), eu, ev
    )
    assert got[0] == pytest.approx(ref[0], rel=1e-4, abs=1e-12)
