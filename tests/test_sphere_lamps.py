"""Sphere lamps: an ``area`` emitter on an analytic ``sphere`` is K directions
on the cone it subtends at each shading point (docs/design.md §4).

The kernel (:func:`localillum.shading.kernels.sphere_light_direction`)
against its NumPy oracle on seeded random inputs, hand-computed values on
the axis and the cone's edge, the edge cases (on, inside and far from the
lamp, non-finite input); the diffuse sum against the closed-form irradiance
of a sphere (itself checked by quadrature), above and across the horizon;
which emitters become a :class:`~localillum.shading.lights.SphereLight`; and
renders against Mitsuba's ``direct``.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from helpers import np1, np3

from localillum import oracle as O
from localillum.renderer import RenderConfig, render
from localillum.scene.emitters import stratified_unit_square
from localillum.scene.loader import load_scene
from localillum.shading import kernels as K
from localillum.shading.lights import AreaSampleLight, SphereLight
from localillum.validation.direct import render_direct_centres

#: float32 evaluation of a direction / distance / solid angle (relative)
RTOL = 2e-5
N_RANDOM = 50_000


def _kernel(p, c, r, u):
    """The Dr.Jit kernel on NumPy inputs: (l, d, Ω) as float64 NumPy."""
    p, c, u = (np.atleast_2d(np.asarray(x, np.float32)) for x in (p, c, u))
    n = max(len(p), len(c), len(u))
    p, c, u = (np.broadcast_to(x, (n, x.shape[1])) for x in (p, c, u))
    r = np.broadcast_to(np.asarray(r, np.float32), (n,))
    l, d, omega = K.sphere_light_direction(
        mi.Point3f(p[:, 0], p[:, 1], p[:, 2]),
        mi.Point3f(c[:, 0], c[:, 1], c[:, 2]),
        mi.Float(r),
        mi.Point2f(u[:, 0], u[:, 1]),
    )
    return np3(l), np1(d), np1(omega)


def test_sphere_direction_matches_oracle(rng):
    """Random points at 1.01–1000 radii from random spheres, random u."""
    c = rng.normal(size=(N_RANDOM, 3)) * 3
    r = np.exp(rng.uniform(np.log(0.01), np.log(10), N_RANDOM))
    w = rng.normal(size=(N_RANDOM, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    dist = r * np.exp(rng.uniform(np.log(1.01), np.log(1000), N_RANDOM))
    p = c + w * dist[:, None]
    u = rng.uniform(0, 1, (N_RANDOM, 2))
    f32 = [np.asarray(x, np.float32).astype(np.float64) for x in (p, c, r, u)]
    l, d, omega = _kernel(*f32)
    l_o, d_o, omega_o = O.sphere_light_direction(*f32)
    # the direction to 5e-6 of a unit vector; d to 1e-5, 5e-5 within 1 % of
    # the cone's edge, where it is ill-conditioned (a tangent ray): far less
    # than the 1e-3 by which a shadow ray stops short of its target
    assert np.max(np.abs(l - l_o)) < 5e-6
    rel = np.abs(d - d_o) / d_o
    assert np.max(rel[f32[3][:, 0] < 0.99]) < 1e-5 and np.max(rel) < 5e-5
    np.testing.assert_allclose(omega, omega_o, rtol=RTOL)
    np.testing.assert_allclose(np.linalg.norm(l, axis=1), 1.0, atol=2e-6)
    # every direction lands on the sphere: p + d·l is on its surface
    hit = np.linalg.norm(f32[0] + l * d[:, None] - f32[1], axis=1)
    assert np.all(np.abs(hit - f32[2]) <= 1e-5 * dist)


@pytest.mark.parametrize("D", [2.0, 5.0, 1.5])
def test_sphere_direction_spot_values(D):
    """A unit sphere at the origin seen from (0, D, 0): the cone's axis
    (u₁ = 0) points at the centre, d = D − 1; its edge (u₁ = 1) is tangent,
    cos θ = cos σ = √(1 − 1/D²), d = √(D² − 1); Ω = 2π(1 − √(1 − 1/D²))."""
    p, c = (0.0, D, 0.0), (0.0, 0.0, 0.0)
    l, d, omega = _kernel(p, c, 1.0, [(0.0, 0.3)])
    cos_s = math.sqrt(1 - 1 / D**2)
    assert l[0] == pytest.approx([0, -1, 0], abs=1e-7) and d[0] == pytest.approx(D - 1, rel=1e-6)
    assert omega[0] == pytest.approx(2 * math.pi * (1 - cos_s), rel=1e-6)
    l, d, _ = _kernel(p, c, 1.0, [(1.0, 0.3)])
    assert -l[0, 1] == pytest.approx(cos_s, rel=1e-6)
    assert d[0] == pytest.approx(math.sqrt(D * D - 1), rel=1e-5)
    # φ turns about the axis: u₂ and u₂ + ½ are opposite about it
    a, _, _ = _kernel(p, c, 1.0, [(0.5, 0.1)])
    b, _, _ = _kernel(p, c, 1.0, [(0.5, 0.6)])
    assert (a + b)[0] == pytest.approx(2 * (a[0] @ [0, -1, 0]) * np.array([0, -1, 0]), abs=1e-6)


def test_sphere_direction_edge_cases():
    """On the lamp (d = r), inside it, non-finite input: no light (Ω = 0,
    l = 0); a lamp 10⁴ radii away keeps Ω = π r²/d² to float32 precision
    (1 − cos σ written as sin²σ/(1 + cos σ), not as a difference)."""
    c, r = (0.0, 0.0, 0.0), 1.0
    for p in ((0.0, 1.0, 0.0), (0.0, 1.00001, 0.0), (0.0, 0.3, 0.1), (0.0, 0.0, 0.0)):
        l, d, omega = _kernel(p, c, r, [(0.5, 0.5)])
        assert omega[0] == 0 and d[0] == 0 and not np.any(l), p
    for bad in (np.nan, np.inf, -np.inf):
        for p, cc, rr in (((bad, 2.0, 0.0), c, r), ((0.0, 2.0, 0.0), (0.0, bad, 0.0), r),
                          ((0.0, 2.0, 0.0), c, bad)):  # fmt: skip
            l, d, omega = _kernel(p, cc, rr, [(0.5, 0.5)])
            assert np.all(np.isfinite(l)) and omega[0] == 0 and d[0] == 0, (p, cc, rr)
    D = 1e4
    _, d, omega = _kernel((0.0, D, 0.0), c, r, [(0.0, 0.5)])  # the axis
    exact = 2 * math.pi * (1 / D**2) / (1 + math.sqrt(1 - 1 / D**2))
    assert omega[0] == pytest.approx(exact, rel=1e-5)
    assert d[0] == pytest.approx(D - 1, rel=1e-5)


def _quadrature_irradiance(p, n, c, r, m=1500):
    """E/L by brute force: the cosine-weighted solid angle of the sphere's
    cone clipped at the horizon, on an (m × 2m) grid of the cone's (θ, φ)."""
    w = np.asarray(c, float) - p
    dc = np.linalg.norm(w)
    z = w / dc
    cos_s = math.sqrt(1 - (r / dc) ** 2)
    s, t = O._frame(z)
    ct = 1 - (np.arange(m) + 0.5) / m * (1 - cos_s)
    phi = 2 * np.pi * (np.arange(2 * m) + 0.5) / (2 * m)
    st = np.sqrt(1 - ct**2)
    cos_n = (np.outer(st, np.cos(phi)) * (s @ n) + np.outer(st, np.sin(phi)) * (t @ n)
             + ct[:, None] * (z @ n))  # fmt: skip
    return float(np.maximum(cos_n, 0).mean() * 2 * np.pi * (1 - cos_s))


@pytest.mark.parametrize(
    "height,tilt",
    [(3.0, 0.0), (3.0, 60.0), (1.2, 80.0), (0.9, 0.0), (0.3, 0.0), (-0.6, 0.0), (2.0, 95.0)],
)
def test_sphere_irradiance_formula_equals_quadrature(height, tilt):
    """The closed form (Snyder 1996) against quadrature: caps above, across
    and below the horizon (a unit sphere at (1.5, height, 0) seen from the
    origin, the normal tilted from +y toward −x by ``tilt`` degrees)."""
    p, c = np.zeros(3), np.array([1.5, height, 0.0])
    a = math.radians(tilt)
    n = np.array([-math.sin(a), math.cos(a), 0.0])
    got = float(O.sphere_irradiance(p, n, c, 1.0, [1.0])[0])
    assert got == pytest.approx(_quadrature_irradiance(p, n, c, 1.0), rel=1e-4, abs=1e-7)


def _diffuse_sum(p, n, c, r, L, u):
    """The local model's Lambert sum Σ L·Ω/K·max(n·l, 0) of the kernel's directions."""
    k = len(u)
    l, _, omega = _kernel(np.broadcast_to(p, (k, 3)), c, r, u)
    return float(np.sum(L * omega / k * np.maximum(l @ n, 0)))


def test_the_directions_sum_to_the_sphere_irradiance():
    """Above the horizon with symmetric strata (the cell centres of a grid:
    mean u₁ = ½) the sum is exactly π L sin²σ cos θ (the cone's cos θ is
    linear in u₁); across the horizon a 64 × 64 stratification is within
    0.1 % of the closed form; below it, 0."""
    g = 16
    centres = np.stack(np.meshgrid((np.arange(g) + 0.5) / g, (np.arange(g) + 0.5) / g), -1)
    centres = centres.reshape(-1, 2)
    p, c, L = np.zeros(3), np.array([1.5, 3.0, 0.0]), 2.5
    for tilt in (0.0, 20.0, 40.0, -60.0):  # the cap (σ = 17.3°, 26.6° from +y) above it
        a = math.radians(tilt)
        n = np.array([-math.sin(a), math.cos(a), 0.0])
        exact = float(O.sphere_irradiance(p, n, c, 1.0, [L])[0])
        assert _diffuse_sum(p, n, c, 1.0, L, centres) == pytest.approx(exact, rel=2e-5)
    u = stratified_unit_square(4096, 3)
    for height, tilt in ((0.9, 0.0), (0.3, 0.0), (1.2, 80.0), (2.0, 95.0)):
        a = math.radians(tilt)
        n = np.array([-math.sin(a), math.cos(a), 0.0])
        c = np.array([1.5, height, 0.0])
        exact = float(O.sphere_irradiance(p, n, c, 1.0, [L])[0])
        assert _diffuse_sum(p, n, c, 1.0, L, u) == pytest.approx(exact, rel=1e-3)
    below = np.array([1.5, -1.2, 0.0])
    assert _diffuse_sum(p, np.array([0, 1.0, 0]), below, 1.0, L, u) == 0


@pytest.mark.parametrize("k,light_loop", [(4, "unroll"), (9, "loop"), (9, "unroll")])
@pytest.mark.parametrize("normalization", ["energy", "classic"])
def test_shade_with_sphere_lamps_matches_oracle(rng, k, light_loop, normalization):
    """Two sphere lamps of K directions each (and a point light between them)
    through :func:`~localillum.shading.model.shade`, against the oracle's sum
    of ``shade_light`` over every direction with E = L·Ω/K: random points
    around the lamps (some near, some inside one), normals, views, materials."""
    from localillum.shading import model as M
    from localillum.shading.lights import PointLight

    n_pts = 20_000
    lamps = [
        SphereLight([0.0, 2.0, 0.0], 0.5, [4.0, 3.0, 2.0], rng.uniform(0, 1, (k, 2)), name="a"),
        SphereLight([1.5, 0.5, -1.0], 0.2, [9.0, 9.0, 9.0], rng.uniform(0, 1, (k, 2)), name="b"),
    ]
    point = PointLight([-1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    p = f(rng.uniform(-2, 2, (n_pts, 3)) * [1, 0.5, 1] + [0, 1.0, 0])
    n, v = f(O.normalize(rng.normal(size=(n_pts, 3)))), f(O.normalize(rng.normal(size=(n_pts, 3))))
    k_d, k_s = f(rng.uniform(0, 1, (n_pts, 3))), f(rng.uniform(0, 1, (n_pts, 3)))
    exponent = f(np.exp(rng.uniform(0, np.log(500), n_pts)))
    is_phong = rng.uniform(size=n_pts) < 0.5
    pts = M.ShadingPoints(
        p=mi.Point3f(*p.T.astype(np.float32)), n=mi.Vector3f(*n.T.astype(np.float32)),
        v=mi.Vector3f(*v.T.astype(np.float32)), k_a=mi.Color3f(*k_d.T.astype(np.float32)),
        k_d=mi.Color3f(*k_d.T.astype(np.float32)), k_s=mi.Color3f(*k_s.T.astype(np.float32)),
        exponent=mi.Float(exponent.astype(np.float32)), is_phong=mi.Bool(is_phong),
        two_sided=True,
    )  # fmt: skip
    packed = M.pack_lights([lamps[0], point, lamps[1]])
    assert packed.n_sphere == 2 * k
    out = M.shade(pts, packed, normalization=normalization, light_loop=light_loop)
    n_o = np.where((O.dot(n, v) < 0)[:, None], -n, n)  # two-sided: toward the viewer
    L_d = np.zeros((n_pts, 3))
    L_s = np.zeros((n_pts, 3))
    for lamp in lamps:
        for u in lamp.samples:
            l, _, omega = O.sphere_light_direction(p, lamp.center, lamp.radius, f(u))
            E = lamp.radiance * (omega / k)[:, None]
            d_i, s_i = O.shade_light(n_o, v, l, E, k_d, k_s, exponent, is_phong, normalization)
            L_d, L_s = L_d + d_i, L_s + s_i
    w = point.position - p
    dist = np.linalg.norm(w, axis=1)
    E = point.intensity / dist[:, None] ** 2
    d_i, s_i = O.shade_light(n_o, v, w / dist[:, None], E, k_d, k_s, exponent, is_phong,
                             normalization)  # fmt: skip
    L_d, L_s = L_d + d_i, L_s + s_i
    inside = np.linalg.norm(p - lamps[0].center, axis=1) < lamps[0].radius
    assert inside.sum() > 50 and np.mean(np.any(L_s > 0, axis=1)) > 0.2
    np.testing.assert_allclose(np3(out.diffuse), L_d, rtol=5e-4, atol=1e-5)
    np.testing.assert_allclose(np3(out.specular), L_s, rtol=5e-4, atol=1e-5)


# ----------------------------------------------------------------- scenes

_SCENE = """<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="55"/>
  <transform name="to_world"><lookat origin="0,2.6,3.2" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/>
  </film>
 </sensor>
 {lamp}{flip}
  <emitter type="area" id="bulb">{radiance}</emitter></shape>
 <shape type="rectangle" id="floor">
  <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
  <bsdf type="diffuse"><rgb name="reflectance" value="0.5, 0.4, 0.3"/></bsdf></shape>
 <shape type="cube" id="block">
  <transform name="to_world"><scale value="0.15"/><translate x="0.95" y="0.3" z="0.45"/></transform>
  <bsdf type="diffuse"><rgb name="reflectance" value="0.7"/></bsdf></shape>
</scene>"""

_UNIFORM = '<rgb name="radiance" value="4, 3, 2"/>'


_SPHERE = (
    '<shape type="sphere" id="lamp"><float name="radius" value="0.5"/>'
    '<point name="center" x="0" y="{y}" z="0"/>'
)


def _scene(tmp_path, flip=False, radiance=_UNIFORM, lamp=_SPHERE, name="sphere", y=0.25):
    lamp = lamp.format(y=y)
    path = tmp_path / f"{name}_{flip}_{len(radiance)}_{y}.xml"
    flag = '<boolean name="flip_normals" value="true"/>' if flip else ""
    path.write_text(_SCENE.format(lamp=lamp, flip=flag, radiance=radiance))
    return load_scene(str(path))


def test_an_analytic_sphere_of_uniform_radiance_is_a_sphere_lamp(tmp_path):
    loaded = _scene(tmp_path)
    (lamp,) = [e for e in loaded.emitters if e.kind == "area"]
    (light,) = lamp.lights(16, 7)
    assert isinstance(light, SphereLight)
    np.testing.assert_allclose(light.center, [0, 0.25, 0], atol=1e-6)
    assert light.radius == pytest.approx(0.5, rel=1e-6)
    np.testing.assert_allclose(light.radiance, [4, 3, 2], rtol=1e-6)
    np.testing.assert_array_equal(light.samples, stratified_unit_square(16, 7))


@pytest.mark.parametrize(
    "flip,radiance",
    [
        (True, _UNIFORM),  # it emits inward: points on the surface, front side only
        (False, '<texture type="checkerboard" name="radiance"/>'),  # varies over the sphere
    ],
)
def test_other_sphere_lamps_stay_points_on_the_surface(tmp_path, flip, radiance):
    loaded = _scene(tmp_path, flip=flip, radiance=radiance)
    (lamp,) = [e for e in loaded.emitters if e.kind == "area"]
    lights = lamp.lights(16, 0)
    assert len(lights) == 16 and all(isinstance(x, AreaSampleLight) for x in lights)


def _floor(layers, centre=(0.0, 0.25, 0.0), radius=0.5):
    """Floor points (y = 0, not the lamp) off the ring where the floor meets
    the lamp: there (2 pixels at 1.0001 r) Mitsuba's ray offsets dim the
    light to 0–4 % of the sphere's closed form, the local model gives 75 %."""
    P = layers["position"]
    d = np.linalg.norm(P - np.array(centre), axis=-1)
    seen = (layers["emission"].sum(-1) == 0) & (layers["depth"] > 0)
    return seen & (np.abs(P[..., 1]) < 1e-4) & (d > 1.02 * radius)


@pytest.mark.slow
def test_a_sphere_lamp_across_the_horizon_and_shadowed_equals_mitsuba(tmp_path):
    """A sphere lamp sunk a quarter into a diffuse floor (floor points near it
    see its cap cut by the horizon; those under it are inside it) and a block
    casting a soft shadow. Unshadowed, every floor pixel is the closed-form
    irradiance k_d·E/π (Snyder 1996) within 2 %, the total within 0.5 %
    (measured 0.4 % / 0.13 % at K = 256); shadowed, the floor's total per
    channel is Mitsuba ``direct``'s at 1024 spp within 1 % (measured
    0.3–0.6 % by distance band; Mitsuba's own noise here 0.1–0.4 %), and
    the block's shadow shows. Lambert is exact in the local model, so what
    is left is K's error."""
    loaded = _scene(tmp_path)
    k_d = np.array([0.5, 0.4, 0.3])
    free = render(loaded, RenderConfig(shadows=False, area_samples=256, layers="all")).layers
    floor = _floor(free)
    P, N = free["position"][floor], free["normal"][floor]
    exact = O.sphere_irradiance(P, N, [0, 0.25, 0], 0.5, [4, 3, 2]) * k_d / math.pi
    got = free["beauty"][floor]
    np.testing.assert_allclose(got, exact, rtol=0.02)
    np.testing.assert_allclose(got.sum(0) / exact.sum(0), 1.0, atol=5e-3)
    ref = render_direct_centres(loaded, 1024, 5).image
    lit = render(loaded, RenderConfig(shadows=True, area_samples=256)).beauty
    ratio = lit[floor].sum(0) / ref[floor].sum(0)
    np.testing.assert_allclose(ratio, 1.0, atol=0.01)
    assert np.all(free["beauty"][floor].sum(0) > 1.01 * lit[floor].sum(0))  # the block's shadow


@pytest.mark.slow
def test_sphere_lamp_directions_beat_points_on_the_lamp(tmp_path):
    """The lamp raised clear of the floor (centre 0.8 above it) as a triangle
    mesh (K points on its surface, half of them facing away from any
    receiver) and as the analytic sphere (K directions on each point's
    cone), both with K = 16 and shadows, each against its own 1024-spp
    Mitsuba reference: the floor's relative L1 error of the directions is
    the smaller by far (measured 1.7 % against 26.5 %; at K = 64, 1.2 % against
    10 %)."""
    from scenes import uv_sphere, write_ply

    V, F, _ = uv_sphere(48, 96, radius=0.5)
    write_ply(tmp_path / "lamp.ply", V + np.array([0, 0.8, 0]), F)
    ply = f'<shape type="ply" id="lamp"><string name="filename" value="{tmp_path / "lamp.ply"}"/>'
    errors = {}
    for name, lamp in (("analytic", _SPHERE), ("mesh", ply)):
        loaded = _scene(tmp_path, lamp=lamp, name=name, y=0.8)
        ref = render_direct_centres(loaded, 1024, 5).image
        lay = render(loaded, RenderConfig(shadows=True, area_samples=16, layers="all")).layers
        floor = _floor(lay, centre=(0.0, 0.8, 0.0))
        errors[name] = np.abs(lay["beauty"][floor] - ref[floor]).sum() / ref[floor].sum()
    assert errors["analytic"] < 0.5 * errors["mesh"], errors


def test_the_scene_analysis_measures_the_distance_to_a_sphere_lamp(tmp_path):
    """validate's note "nearest visible surface … area-light sizes from the
    light" for a sphere lamp: its surface, in diameters (the floor under a
    lamp raised 0.3 above it: 0.3; a sunk lamp touches the floor: 0)."""
    from localillum.validation.sweep import analyze

    raised = analyze(_scene(tmp_path, y=0.8), (64, 48))
    assert 0.3 <= raised.area_distance_in_sizes < 0.4
    assert analyze(_scene(tmp_path), (64, 48)).area_distance_in_sizes < 0.01
