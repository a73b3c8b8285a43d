"""Tests of localillum.renderer.environment and of environment-lit renders.

The SH basis against its published constants and orthonormality, the
irradiance kernel against Ramamoorthi & Hanrahan's quadratic form (eq. 13,
a second formulation), the projection of maps whose SH coefficients and
irradiance are known in closed form (constant, linear in the direction,
rotated by ``to_world``, scaled by ``scale``), the K directional lights, the
background (``emission`` layer) against Mitsuba, and K-directional renders
converging to Mitsuba's ``direct``.
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest
from helpers import np3, vec
from scenes import envmap_scene, every_delta_light_scene, uv_sphere, write_ply

from localillum.commands import main
from localillum.outputs.exr import read_exr
from localillum.renderer import RenderConfig, ao_rays, render
from localillum.renderer import environment as env
from localillum.scene.loader import load_scene
from localillum.shading import model as M
from localillum.shading.lights import SHEnvironmentLight
from localillum.validation.direct import (
    _direct,
    pixel_centre_rays,
    render_direct_centres,
    sample_direct,
)

#: float32 kernel against the float64 oracle (a few ulp of sums of 9 terms)
KERNEL_RTOL, KERNEL_ATOL = 2e-6, 1e-6
#: R&H 2001 print their eq. 13 constants to 6 digits
PAPER_RTOL = 2e-6
#: quadrature of a bilinearly interpolated 64 × 128 map of a linear function:
#: interpolation error ~ (π/63)²/8 ≈ 3e-4 of the slope, midpoint rule less
MAP_ATOL = 1e-3
#: stratified K = 256 directional estimate of a smooth map's irradiance
DIRECTIONAL_RTOL = 0.03


def _rotation() -> mi.ScalarTransform4f:
    axis = np.array([1, 2, 0.5]) / np.linalg.norm([1, 2, 0.5])  # Mitsuba does not normalize it
    return mi.ScalarTransform4f().rotate(axis.tolist(), 70).rotate([0, 0, 1], 25)


def _map_emitter(fn, rows=64, cols=128, scale=1.0, to_world=None):
    """An ``envmap`` whose texels hold ``fn(d_local)`` (N, 3) at Mitsuba 3.9's
    texel directions: columns at φ = 2π(x + ½)/cols, rows at θ = πy/(rows − 1)."""
    y, x = np.arange(rows) / (rows - 1), (np.arange(cols) + 0.5) / cols
    T, P = np.meshgrid(y * np.pi, x * 2 * np.pi, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1)
    img = fn(d.reshape(-1, 3)).reshape(rows, cols, 3).astype(np.float32)
    return mi.load_dict(
        {
            "type": "envmap",
            "bitmap": mi.Bitmap(img),
            "scale": float(scale),
            "to_world": to_world or mi.ScalarTransform4f(),
        }
    )


def _world(t: mi.ScalarTransform4f, v) -> np.ndarray:
    return np.asarray(t.matrix, np.float64).reshape(4, 4)[:3, :3] @ np.asarray(v, np.float64)


# ----------------------------------------------------------------- the SH basis


def test_sh_basis_spot_values():
    c0, c1 = 0.282095, 0.488603  # R&H 2001, eq. 3 (6 digits)
    table = [
        # direction, the 9 values in SH9_BAND order
        ([0, 0, 1], [c0, 0, c1, 0, 0, 0, 0.630783, 0, 0]),  # +z: Y20 = 0.315392·2
        ([1, 0, 0], [c0, 0, 0, c1, 0, 0, -0.315392, 0, 0.546274]),  # +x
        ([0, -1, 0], [c0, -c1, 0, 0, 0, 0, -0.315392, 0, -0.546274]),  # −y
    ]
    for d, want in table:
        assert np.allclose(env.sh_basis(np.array([d], float))[0], want, atol=1e-6), d
    s = 1 / math.sqrt(2)  # xy term on the diagonal: 1.092548 · ½
    assert env.sh_basis(np.array([[s, s, 0]]))[0, 4] == pytest.approx(0.546274, abs=1e-6)


def test_sh_basis_is_orthonormal():
    """∫ Y_i Y_j dω = δ_ij by Gauss–Legendre in cos θ × uniform φ (exact for
    these polynomials; independent of the module's own grid)."""
    z, wz = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * (2 * np.pi / 16)
    Z, P = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - Z * Z)
    d = np.stack([r * np.cos(P), r * np.sin(P), Z], -1).reshape(-1, 3)
    w = np.repeat(wz, 16) * (2 * np.pi / 16)
    Y = env.sh_basis(d)
    assert np.allclose((Y * w[:, None]).T @ Y, np.eye(9), atol=1e-12)


# ----------------------------------------------------------------- the irradiance kernel


def _rh_quadratic_form(L, n):
    """Ramamoorthi & Hanrahan 2001, eq. 13: E(n) = nᵀ M n, n = (x, y, z, 1),
    with their printed constants c1…c5 (per channel)."""
    c1, c2, c3, c4, c5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708
    L00, L1m1, L10, L11, L2m2, L2m1, L20, L21, L22 = L
    Mx = np.array(
        [
            [c1 * L22, c1 * L2m2, c1 * L21, c2 * L11],
            [c1 * L2m2, -c1 * L22, c1 * L2m1, c2 * L1m1],
            [c1 * L21, c1 * L2m1, c3 * L20, c2 * L10],
            [c2 * L11, c2 * L1m1, c2 * L10, c4 * L00 - c5 * L20],
        ]
    )
    n4 = np.c_[n, np.ones(len(n))]
    return np.einsum("ni,ij,nj->n", n4, Mx, n4)


def test_sh_irradiance_matches_the_quadratic_form(rng):
    N = 20_000
    L = rng.normal(0, 0.3, (9, 3))
    L[0] += 2.0  # mostly positive irradiance; the negative lanes check the clamp
    n = rng.normal(size=(N, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = n.astype(np.float32).astype(np.float64)
    L = L.astype(np.float32).astype(np.float64)
    packed = M.pack_lights([SHEnvironmentLight(L)])
    got = np3(M.sh_irradiance(packed.sh, vec(n)))
    want = np.stack([_rh_quadratic_form(L[:, c], n) for c in range(3)], axis=1)
    assert np.allclose(got, np.maximum(want, 0), rtol=PAPER_RTOL, atol=KERNEL_ATOL)
    # clamp: a map that is negative on one side (ringing) gives E = 0 there, not < 0
    ring = np.zeros((9, 3))
    ring[0], ring[2] = 1.0, 3.0  # L00 = 1, L10 = 3: E(−z) = π/(2√π) − 2π/3·0.4886·3 < 0
    down = np3(M.sh_irradiance(M.pack_lights([SHEnvironmentLight(ring)]).sh, vec([[0, 0, -1]])))
    assert np.all(down == 0)
    # non-finite normals give 0, never NaN
    bad = np3(M.sh_irradiance(packed.sh, vec([[np.nan, 0, 1], [np.inf, 0, 0]])))
    assert np.all(np.isfinite(bad))


# ----------------------------------------------------------------- projection


def test_constant_map_has_only_L00_and_irradiance_pi_L(rng):
    c, scale = np.array([0.2, 0.5, 1.5]), 2.0
    emitter = _map_emitter(lambda d: np.broadcast_to(c, d.shape), scale=scale,
                           to_world=_rotation())  # fmt: skip
    grid = env.radiance_grid(emitter)
    assert grid.solid_angle.sum() == pytest.approx(4 * math.pi, rel=1e-12)
    L = env.sh9_coefficients(grid)
    assert np.allclose(L[0], 2 * math.sqrt(math.pi) * c * scale, rtol=1e-6)  # ∫ L Y00 dω
    # the rule is exact for bands ≤ 2 in any frame: only float32 radiance rounding remains
    assert np.allclose(L[1:], 0, atol=1e-6 * L[0].max())
    assert np.allclose(env.mean_radiance(grid), c * scale, rtol=1e-6)
    n = rng.normal(size=(100, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    E = np3(M.sh_irradiance(M.pack_lights([SHEnvironmentLight(L)]).sh, vec(n)))
    assert np.allclose(E, math.pi * c * scale, rtol=1e-4)  # E = π L for every normal


def test_linear_map_projects_to_its_closed_form_in_world_space(rng):
    """L(ω) = a + b (ω · w) in the map's frame; with to_world R and scale s the
    world coefficients are s·(2√π a, √(4π/3) b (Rw)_(y,z,x), 0…) and
    E(n) = s (π a + 2π/3 b n·Rw) — forgetting to_world or scale fails."""
    a, b, s = np.array([1.0, 0.8, 0.6]), np.array([0.5, 0.3, 0.4]), 1.7
    w_local = np.array([0.3, 0.8, -0.52]) / np.linalg.norm([0.3, 0.8, -0.52])
    R = _rotation()
    emitter = _map_emitter(lambda d: a + (d @ w_local)[:, None] * b, scale=s, to_world=R)
    w = _world(R, w_local)
    L = env.sh9_coefficients(env.radiance_grid(emitter))
    k1 = math.sqrt(4 * math.pi / 3)
    assert np.allclose(L[0], s * 2 * math.sqrt(math.pi) * a, rtol=MAP_ATOL)
    for row, axis in ((1, 1), (2, 2), (3, 0)):  # (1,−1) ~ y, (1,0) ~ z, (1,1) ~ x
        assert np.allclose(L[row], s * k1 * b * w[axis], atol=MAP_ATOL * s * b.max()), row
    assert np.allclose(L[4:], 0, atol=MAP_ATOL * s * b.max())
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    E = np3(M.sh_irradiance(M.pack_lights([SHEnvironmentLight(L)]).sh, vec(n)))
    want = s * (math.pi * a + (2 * math.pi / 3) * (n @ w)[:, None] * b)
    assert np.allclose(E, want, rtol=MAP_ATOL, atol=MAP_ATOL * s)


# ----------------------------------------------------------------- K directional lights


def test_directional_samples_estimate_the_irradiance_and_follow_to_world(rng):
    a, b = np.array([1.0, 0.8, 0.6]), np.array([0.5, 0.3, 0.4])
    w_local = np.array([0.0, 1.0, 0.0])
    R = _rotation()
    emitter = _map_emitter(lambda d: a + (d @ w_local)[:, None] * b, to_world=R)
    w = _world(R, w_local)
    lights = env.directional_samples(emitter, 256, seed=3)
    assert len(lights) == 256
    l = -np.array([x.direction for x in lights])  # toward the environment
    E = np.array([x.irradiance for x in lights])
    assert np.allclose(E.sum(0), 4 * math.pi * a, rtol=DIRECTIONAL_RTOL)  # ∫ L dω
    for n in rng.normal(size=(8, 3)):
        n /= np.linalg.norm(n)
        got = (E * np.maximum(l @ n, 0)[:, None]).sum(0)
        want = math.pi * a + (2 * math.pi / 3) * (n @ w) * b
        assert np.allclose(got, want, rtol=DIRECTIONAL_RTOL), n
    again = env.directional_samples(emitter, 256, seed=3)
    other = env.directional_samples(emitter, 256, seed=4)
    assert all(np.array_equal(x.direction, y.direction) for x, y in zip(lights, again))
    assert not np.allclose([x.direction for x in lights], [x.direction for x in other])


def test_directional_samples_find_a_sun_where_to_world_puts_it():
    sun_local = np.array([0.6, 0.3, -0.74]) / np.linalg.norm([0.6, 0.3, -0.74])
    R = _rotation()

    def sun(d):
        return 0.01 + 100 * np.exp(-(1 - d @ sun_local) / 0.002)[:, None] * np.ones(3)

    emitter = _map_emitter(sun, to_world=R)
    lights = env.directional_samples(emitter, 16, seed=0)
    l = -np.array([x.direction for x in lights])
    cos_to_sun = l @ _world(R, sun_local)
    assert np.median(cos_to_sun) > math.cos(math.radians(10))  # importance sampling: the sun


# ----------------------------------------------------------------- renders


def _mitsuba_visible_emission(loaded):
    """Mitsuba direct with visible emitters minus hidden ones, same samples:
    exactly its visible-emitter term."""
    rays = pixel_centre_rays(loaded, loaded.film_resolution)
    vis, _ = sample_direct(loaded.mi_scene, rays, 1, 3, _direct(hide_emitters=False))
    hid, _ = sample_direct(loaded.mi_scene, rays, 1, 3, _direct(hide_emitters=True))
    w, h = loaded.film_resolution
    return (vis - hid).reshape(h, w, 3)


@pytest.mark.parametrize("spp", [1, 4])
def test_background_and_lamps_are_in_the_emission_layer_as_mitsuba_sees_them(tmp_path, spp):
    loaded = load_scene(str(envmap_scene(tmp_path, lamp=True)))
    out = render(loaded, RenderConfig(layers="all", environment="sh9", spp=spp))
    want = _mitsuba_visible_emission(loaded)
    if spp == 1:  # pixel-centre rays: Mitsuba's own emitter.eval, bit for bit
        assert np.array_equal(out.layers["emission"], want.astype(np.float32))
    else:  # inside the sample loop: the smooth sky stays the sky
        sky = (out.layers["coverage"] == 0) & (want.sum(-1) > 0)
        assert np.allclose(out.layers["emission"][sky], want[sky], rtol=0.05)
    lay = out.layers
    miss = lay["coverage"] == 0
    assert miss.mean() > 0.2 and np.all(lay["emission"][miss].sum(-1) > 0)  # the sky
    lamp = (lay["coverage"] > 0) & (lay["emission"].sum(-1) > 0)
    assert lamp.sum() > 10  # the lamp is not black
    total = lay["ambient"] + lay["diffuse"] + lay["specular"] + lay["emission"]
    assert np.allclose(total, lay["beauty"], rtol=1e-6, atol=1e-7)


def test_hide_emitters_hides_them_in_the_render_and_the_reference(tmp_path):
    loaded = load_scene(str(envmap_scene(tmp_path, hide_emitters=True)))
    assert loaded.hide_emitters
    out = render(loaded, RenderConfig(layers="all"))
    assert np.all(out.layers["emission"] == 0)
    ref = render_direct_centres(loaded, 4, resolution=loaded.film_resolution)
    assert np.all(ref.image[out.layers["coverage"] == 0] == 0)


def test_delta_light_scenes_stay_exact_with_visible_emitters(tmp_path):
    """An XML scene without an integrator has Mitsuba's hide_emitters = False:
    its reference now renders visible emitters, and delta lights have none,
    so the reference still equals the local render per pixel."""
    xml = every_delta_light_scene(tmp_path, 32, 24)
    loaded = load_scene(str(xml))
    assert not loaded.hide_emitters
    ref = render_direct_centres(loaded, 1, resolution=(32, 24)).image.astype(np.float64)
    out = tmp_path / "o.exr"
    assert main(["render", str(xml), "-o", str(out), "--layers", "all"]) == 0
    layers, _ = read_exr(out)
    assert "emission" in layers and np.all(layers["emission"] == 0)
    rel = np.abs(layers["beauty"] - ref) / np.maximum(np.abs(ref), 1e-3)
    assert rel.max() <= 1e-4, rel.max()


@pytest.mark.parametrize("mode", ["ambient", "sh9"])
def test_constant_map_on_a_lone_diffuse_sphere_is_exact(tmp_path, mode):
    """Under uniform radiance L an unoccluded Lambertian point reflects k_d·L:
    ambient (k_a = k_d) and SH9 are exact there."""
    look = mi.ScalarTransform4f().look_at(origin=[0, -4, 0], target=[0, 0, 0], up=[0, 0, 1])
    k_d = {"type": "rgb", "value": [0.6, 0.4, 0.2]}
    scene = {
        "type": "scene",
        "cam": {"type": "perspective", "to_world": look,
                "film": {"type": "hdrfilm", "width": 24, "height": 24}},
        "ball": {"type": "sphere", "bsdf": {"type": "diffuse", "reflectance": k_d}},
    }  # fmt: skip
    exr = tmp_path / "flat.exr"
    mi.Bitmap(np.full((8, 16, 3), 0.75, np.float32)).write(str(exr))
    scene["sky"] = {"type": "envmap", "filename": str(exr), "scale": 2.0}
    loaded = load_scene(scene)
    out = render(loaded, RenderConfig(layers="all", environment=mode))
    hit = out.layers["coverage"] > 0
    got = out.beauty - out.layers["emission"]
    assert np.allclose(got[hit], np.array([0.6, 0.4, 0.2]) * 1.5, rtol=1e-4)
    assert np.all(out.layers["emission"][~hit] == pytest.approx(1.5))


@pytest.mark.parametrize("visibility", ["fragment", "vertex"])
@pytest.mark.parametrize("shading", ["gouraud", "flat"])
def test_sh9_reaches_gouraud_and_flat_with_shadows_and_ao(tmp_path, shading, visibility):
    """Found: Gouraud and flat with shadows (or AO) at the fragment dropped the
    SH9 term (a black image, exit 0; validate's gouraud/shadows/env-sh9 had ΔE
    58). A lone tessellated Lambertian ball under a constant map reflects
    k_d·L everywhere (SH9 is exact for it, nothing is shadowed): the same for
    shadows on or off; with AO within a few per cent (AO is 1 on the convex
    surface, and below 1 only where a facet's rays graze its neighbours)."""
    look = mi.ScalarTransform4f().look_at(origin=[0, -4, 0], target=[0, 0, 0], up=[0, 0, 1])
    V, F, N = uv_sphere(12, 24)
    k_d = [0.6, 0.4, 0.2]
    scene = {
        "type": "scene",
        "cam": {"type": "perspective", "to_world": look,
                "film": {"type": "hdrfilm", "width": 24, "height": 24}},
        "ball": {"type": "ply", "filename": str(write_ply(tmp_path / "ball.ply", V, F, N)),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": k_d}}},
    }  # fmt: skip
    exr = tmp_path / "flat.exr"
    mi.Bitmap(np.full((8, 16, 3), 0.75, np.float32)).write(str(exr))
    scene["sky"] = {"type": "envmap", "filename": str(exr), "scale": 2.0}
    loaded = load_scene(scene)
    for shadows in (False, True):
        for ao in (0, 4):
            cfg = RenderConfig(
                layers="all",
                environment="sh9", shading=shading, shadows=shadows, ao_samples=ao,
                visibility=visibility, env_ao_samples=0,  # ao 0: SH9 unoccluded, exact
            )  # fmt: skip
            out = render(loaded, cfg)
            hit = out.layers["coverage"] > 0
            got = (out.beauty - out.layers["emission"])[hit]
            assert hit.sum() > 100
            want = np.array(k_d) * 1.5
            if ao == 0:
                assert np.allclose(got, want, rtol=1e-4), (shadows, got.min())
            else:  # AO rays from a facet around the interpolated normal may graze the mesh
                assert np.all(got <= want * (1 + 1e-4)), (shadows, got.max())
                assert got.mean(axis=0) == pytest.approx(want, rel=0.05), (shadows, got.mean(0))


def test_sh9_specularity_and_ao_specialize_the_terms(tmp_path):
    loaded = load_scene(str(envmap_scene(tmp_path, ball_bsdf="blinnphong")))
    sh = render(loaded, RenderConfig(layers="all", environment="sh9", env_ao_samples=0))
    assert np.all(sh.layers["specular"] == 0) and np.all(sh.layers["ambient"] == 0)
    amb = render(loaded, RenderConfig(layers="all", environment="ambient"))
    assert np.all(amb.layers["diffuse"] == 0) and amb.layers["ambient"].max() > 0
    lights = render(loaded, RenderConfig(layers="all", environment="directional", env_samples=16))
    assert lights.layers["specular"].max() > 0  # directional lights reach the glossy lobe
    ao = render(loaded, RenderConfig(layers="all", environment="sh9", ao_samples=16))
    hit = sh.layers["coverage"] > 0
    assert np.all(ao.layers["diffuse"][hit] <= sh.layers["diffuse"][hit] + 1e-6)
    assert ao.layers["diffuse"][hit].sum() < 0.97 * sh.layers["diffuse"][hit].sum()
    assert ao.variance is not None and ao.variance.max() > 0
    # the default occludes the environment with env_ao_samples = 16 rays: the
    # same rays as --ao 16 (unoccluded SH9 is 1.39x too bright; README table)
    default = render(loaded, RenderConfig(layers="all", environment="sh9"))
    assert np.array_equal(default.layers["diffuse"], ao.layers["diffuse"])
    assert ao_rays(RenderConfig(), has_sh=True) == 16 and ao_rays(RenderConfig(), False) == 0


@pytest.mark.slow
def test_k_directional_converges_to_mitsuba_direct(tmp_path):
    """The envmap analogue of area lights as K point lights: the error against
    Mitsuba's direct (emitter + BSDF sampling, MIS) falls with K and at K = 1024
    is within the reference's own noise."""
    loaded = load_scene(str(envmap_scene(tmp_path, 32, 24)))
    res = loaded.film_resolution
    ref = render_direct_centres(loaded, 1024, seed=1, resolution=res).image
    ref2 = render_direct_centres(loaded, 1024, seed=2, resolution=res).image
    hit = render(loaded, RenderConfig(layers="all")).layers["coverage"] > 0

    def err(img):
        return np.abs(img - ref)[hit].mean() / ref[hit].mean()

    floor = err(ref2)
    errors = {}
    for k in (1, 16, 256, 1024):
        cfg = RenderConfig(layers="all", environment="directional", env_samples=k, seed=0)
        errors[k] = err(render(loaded, cfg).beauty)
    assert errors[1] > errors[16] > errors[256] > errors[1024], errors
    # exact: the distance to one reference is its noise σ; floor (two references) is √2·σ
    assert errors[1024] < floor, (errors, floor)


def test_cli_environment_flags_and_notes(tmp_path, capsys):
    xml = envmap_scene(tmp_path, 24, 18)
    out = tmp_path / "env.exr"
    args = ["render", str(xml), "-o", str(out), "--environment", "directional", "--layers", "all"]
    assert main([*args, "--env-samples", "8"]) == 0
    err = capsys.readouterr().err
    assert "note: emitter 'sky' (envmap)" in err
    layers, _ = read_exr(out)
    assert layers["emission"].max() > 0 and layers["specular"].max() == 0  # diffuse scene
    with pytest.raises(SystemExit) as bad:  # argparse: exit status 2, one line
        main([*args, "--env-samples", "0"])
    assert bad.value.code == 2 and "--env-samples 0" in capsys.readouterr().err
