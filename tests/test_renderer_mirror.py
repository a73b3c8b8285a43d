"""The environment's mirror reflection in delta-reflection lobes
(:mod:`localillum.renderer.mirror`, issue 20 item 4/6).

Oracle: the Fresnel reflectance of a smooth conductor (complex index) and of
a dielectric (real index) in NumPy, the mirror direction r = 2(n·v)n − v of
the analytic sphere normal, the radiance Mitsuba's ``emitter.eval`` along
that r. Correctness: Mitsuba ``direct`` on a smooth conductor sphere, whose
BSDF sample is deterministic (the reference is exact at any spp)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import localillum.renderer as R
from localillum.renderer import RenderConfig, render
from localillum.renderer.mirror import (
    PROBES,
    MirrorEmitters,
    mirror_emitters,
    mirror_reflection,
)
from localillum.scene.loader import load_scene
from localillum.validation.direct import pixel_centre_rays, render_direct_centres
from tests.scenes import GOLD, mirror_sphere_scene

#: float32 evaluation of Fresnel and of the reflected direction against a
#: float64 oracle (relative; Mitsuba's own fresnel_conductor in float32)
ORACLE_RTOL = 2e-4
#: the local render against Mitsuba direct where both evaluate the same
#: deterministic delta sample (float32 summation order only)
EXACT_RTOL = 1e-4


def fresnel_conductor(cos_i, eta, k):
    """Unpolarized reflectance of a conductor of complex index η + ik at
    cos θ_i (float64; Born & Wolf: r_s, r_p of the complex Snell law)."""
    n = eta + 1j * k
    cos_i = np.asarray(cos_i, np.complex128) + 0j
    cos_t = np.sqrt(1 - (1 - cos_i**2) / n**2)
    r_s = (cos_i - n * cos_t) / (cos_i + n * cos_t)
    r_p = (n * cos_i - cos_t) / (n * cos_i + cos_t)
    return 0.5 * (np.abs(r_s) ** 2 + np.abs(r_p) ** 2)


def _sphere_hits(scene, rng, n):
    """Seeded rays from random points at distance 3 aimed at random points of
    the unit sphere's visible cap; the surface interactions and the rays (NumPy)."""
    o = rng.normal(size=(n, 3))
    o = 3.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    t = rng.normal(size=(n, 3)) * 0.3
    d = t - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    return scene.ray_intersect(ray), o, d


def _np(c):
    return np.stack([np.asarray(c[i], np.float64) for i in range(3)], -1)


def _sphere_scene(bsdf: dict, emitter: dict):
    return mi.load_dict({"type": "scene", "ball": {"type": "sphere", "bsdf": bsdf}, "sky": emitter})


@pytest.mark.parametrize("seed", [1, 2])
def test_conductor_term_matches_numpy_oracle(seed):
    rng = np.random.default_rng(seed)
    eta, k = rng.uniform(0.2, 2.5, 3), rng.uniform(0.5, 4.0, 3)
    L = rng.uniform(0.1, 3.0, 3)
    bsdf = {"type": "conductor", "eta": {"type": "rgb", "value": eta.tolist()},
            "k": {"type": "rgb", "value": k.tolist()}}  # fmt: skip
    scene = _sphere_scene(bsdf, {"type": "constant", "radiance": {"type": "rgb", "value": L}})
    si, o, d = _sphere_hits(scene, rng, 2000)
    mirror = MirrorEmitters(tuple(scene.emitters()), PROBES[:1])
    got = _np(mirror_reflection(scene, si, mirror, False, si.is_valid()))
    valid = np.asarray(si.is_valid())
    p = _np(si.p)[valid]
    nrm = p / np.linalg.norm(p, axis=1, keepdims=True)
    d = d[valid]
    cos_v = np.clip(-(d * nrm).sum(1), 0, 1)
    want = fresnel_conductor(cos_v[:, None], eta, k) * L
    assert valid.sum() > 1500
    np.testing.assert_allclose(got[valid], want, rtol=ORACLE_RTOL, atol=1e-6)
    assert np.all(got[~valid] == 0)


def test_dielectric_and_envmap_direction_match_numpy_oracle(tmp_path):
    """A dielectric's reflectance (real index 1.5) and an envmap's radiance
    along the NumPy mirror direction (radiance: Mitsuba's eval there)."""
    from tests.scenes import envmap_image

    rng = np.random.default_rng(3)
    env = {"type": "envmap", "filename": str(envmap_image(tmp_path / "sky.exr")),
           "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], 90)}  # fmt: skip
    scene = _sphere_scene({"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}, env)
    si, o, d = _sphere_hits(scene, rng, 2000)
    mirror = MirrorEmitters(tuple(scene.emitters()), PROBES[:1])
    got = _np(mirror_reflection(scene, si, mirror, False, si.is_valid()))
    valid = np.asarray(si.is_valid())
    p = _np(si.p)[valid]
    nrm = p / np.linalg.norm(p, axis=1, keepdims=True)
    v = -d[valid]
    cos_v = (v * nrm).sum(1)
    r = 2 * cos_v[:, None] * nrm - v
    # dielectric Fresnel (real index: the conductor formula with k = 0)
    F = fresnel_conductor(np.clip(cos_v, 0, 1), 1.5, 0.0)
    ei = dr.zeros(mi.SurfaceInteraction3f, len(r))
    ei.wi = mi.Vector3f(*(-r).T.astype(np.float32))
    L = _np(scene.emitters()[0].eval(ei))
    want = F[:, None] * L
    # the envmap is bilinear: a float32 direction error moves the lookup slightly
    np.testing.assert_allclose(got[valid], want, rtol=2e-3, atol=1e-5)


# hand values: the term at normal incidence is F0 × the environment's radiance
# F0 of a conductor = ((η−1)² + k²)/((η+1)² + k²); of a dielectric ((η−1)/(η+1))²
HAND = [
    # (bsdf, F0 per channel)
    ({"type": "conductor", "eta": 2.0, "k": 3.0}, (1 + 9) / (9 + 9)),  # 10/18
    ({"type": "conductor", "eta": 1.0, "k": 0.0}, 0.0),  # index matched: no reflection
    ({"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}, 0.04),  # (0.5/2.5)²
    ({"type": "plastic", "int_ior": 1.5, "ext_ior": 1.0}, 0.04),  # its coating
]


@pytest.mark.parametrize("bsdf,f0", HAND)
def test_normal_incidence_is_f0_times_environment(bsdf, f0):
    L = np.array([0.5, 1.0, 2.0])
    scene = _sphere_scene(bsdf, {"type": "constant", "radiance": {"type": "rgb", "value": L}})
    ray = mi.Ray3f(mi.Point3f(0, 0, 3), mi.Vector3f(0, 0, -1))
    si = scene.ray_intersect(ray)
    mirror = MirrorEmitters(tuple(scene.emitters()), PROBES[:1])
    got = _np(mirror_reflection(scene, si, mirror, False, si.is_valid()))[0]
    np.testing.assert_allclose(got, f0 * L, rtol=ORACLE_RTOL, atol=1e-7)


@pytest.mark.parametrize(
    "bsdf,probes",
    [
        ('<bsdf type="conductor"/>', 1),
        ('<bsdf type="twosided"><bsdf type="conductor"/></bsdf>', len(PROBES)),
    ],
)
def test_matches_mitsuba_direct_exactly_under_constant(tmp_path, bsdf, probes):
    """The ball is a perfect mirror (``conductor``, no material: reflectance
    1): Mitsuba direct's delta sample is deterministic, so on the ball's
    pixels the two agree exactly."""
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, ("constant",))))
    assert len(mirror_emitters(loaded).probes) == probes
    _check_ball_exact(loaded, shadows=True)


def test_a_masked_mirror_reflects_opacity_times_the_environment(tmp_path):
    """A perfect mirror in a ``mask`` of opacity 0.4 under the constant
    (0.8, 1, 1.2): the ball's upper half (which sees only sky along r) is
    0.4 × (0.8, 1, 1.2) — by hand; Mitsuba direct picks the null or the
    nested branch at random, so it is no exact reference here."""
    bsdf = '<bsdf type="mask"><float name="opacity" value="0.4"/><bsdf type="conductor"/></bsdf>'
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, ("constant",))))
    res = loaded.resolution()
    ball = _ball_pixels(loaded, res)
    si = loaded.mi_scene.ray_intersect(pixel_centre_rays(loaded, res))
    upper = ball & (np.asarray(si.n.z).reshape(res[1], res[0]) > 0.3)
    spec = render(loaded, RenderConfig(layers="specular")).layers["specular"]
    assert upper.sum() > 50
    np.testing.assert_allclose(spec[upper], np.broadcast_to([0.32, 0.4, 0.48], spec[upper].shape),
                               rtol=EXACT_RTOL)  # fmt: skip


def test_matches_mitsuba_direct_on_an_envmap_with_shadows(tmp_path):
    """Gold under an envmap: the reflection rays that meet the ground are
    black in Mitsuba direct (one bounce) and in the local render's
    visibility test."""
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("envmap",))))
    _check_ball_exact(loaded, shadows=True)


def _ball_pixels(loaded, res):
    si = loaded.mi_scene.ray_intersect(pixel_centre_rays(loaded, res))
    ball = [s for s in loaded.mi_scene.shapes() if s.id() == "ball"][0]
    return np.asarray(si.shape == mi.ShapePtr(ball)).reshape(res[1], res[0])


def _check_ball_exact(loaded, shadows):
    res = loaded.resolution()
    out = render(loaded, RenderConfig(shadows=shadows, layers="beauty,specular"))
    ref = render_direct_centres(loaded, 1, 0).image
    ball = _ball_pixels(loaded, res)
    assert ball.sum() > 100
    got, want = out.beauty[ball], ref[ball]
    assert want.mean() > 0.05  # the ball is lit: the check is not 0 == 0
    np.testing.assert_allclose(got, want, rtol=EXACT_RTOL, atol=1e-6)
    np.testing.assert_array_equal(out.layers["specular"][ball], got)  # all in `specular`


def test_without_shadows_the_reflection_is_unoccluded(tmp_path):
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("constant",))))
    ball = _ball_pixels(loaded, loaded.resolution())
    on = render(loaded, RenderConfig(shadows=True)).beauty[ball]
    off = render(loaded, RenderConfig(shadows=False)).beauty[ball]
    # the lower half of the ball sees the ground along r: black with
    # shadows, the sky without
    assert (off > on * 1.5 + 1e-3).any(axis=1).sum() > 10
    assert np.all(off >= on - 1e-6)


@pytest.mark.parametrize("mode", ["ambient", "sh9", "prefiltered", "directional"])
def test_every_environment_mode_has_the_term(tmp_path, mode):
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("envmap",))))
    ball = _ball_pixels(loaded, loaded.resolution())
    spec = render(loaded, RenderConfig(environment=mode, layers="specular")).layers["specular"]
    ref = render_direct_centres(loaded, 1, 0).image
    np.testing.assert_allclose(spec[ball], ref[ball], rtol=EXACT_RTOL, atol=1e-6)


@pytest.mark.parametrize(
    "bsdf,emitters",
    [
        ('<bsdf type="diffuse"/>', ("envmap",)),  # no delta-reflection lobe
        ('<bsdf type="roughconductor"/>', ("constant",)),
        (GOLD, ("point",)),  # no environment
    ],
)
def test_scenes_without_the_term_are_bit_identical(tmp_path, monkeypatch, bsdf, emitters):
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, emitters)))
    assert mirror_emitters(loaded) is None
    cfg = RenderConfig(layers="all")
    now = render(loaded, cfg).layers
    loaded.caches.clear()
    monkeypatch.setattr(R, "_mirror", lambda loaded: None)  # the renderer before the term
    before = render(loaded, cfg).layers
    for k in now:
        np.testing.assert_array_equal(now[k], before[k], err_msg=k)


def test_per_light_images_sum_to_the_render(tmp_path):
    """With a mirror ball, an envmap and a point light, the per-light images
    (ambient + diffuse + specular of each emitter alone) plus emission are
    the render; the mirror term belongs to the environment's image."""
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("envmap", "point"))))
    cfg = RenderConfig(layers="beauty,ambient,diffuse,specular,emission")
    full = render(loaded, cfg).layers
    total = full["emission"].astype(np.float64)
    ball = _ball_pixels(loaded, loaded.resolution())
    for j, key in enumerate(loaded.emitter_keys):
        lay = render(loaded.with_emitters([j]), cfg).layers
        total += sum(lay[k].astype(np.float64) for k in ("ambient", "diffuse", "specular"))
        if key == "key":  # the point light: nothing on the delta-only ball
            assert np.all(lay["specular"][ball] == 0)
        else:
            assert lay["specular"][ball].mean() > 0.05
    np.testing.assert_allclose(total, full["beauty"], rtol=1e-5, atol=1e-6)


def test_prefiltered_does_not_count_the_mirror_twice(tmp_path):
    """``plastic``'s coating is mapped as a Blinn-Phong lobe of α ≈ 2·10⁴;
    under ``--environment prefiltered`` that lobe's lookup is the mirror
    image again. On the ball the specular layer is the mirror term alone:
    what sh9 (no environment specular of its own) gives."""
    bsdf = '<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.2,0.4,0.6"/></bsdf>'
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, ("envmap",))))
    assert mirror_emitters(loaded).mirror_only == (False, True)  # ground, ball
    ball = _ball_pixels(loaded, loaded.resolution())
    spec = {}
    for mode in ("sh9", "prefiltered"):
        cfg = RenderConfig(environment=mode, materials="mapped", layers="specular")
        spec[mode] = render(loaded, cfg).layers["specular"][ball]
    assert spec["sh9"].mean() > 0.01
    np.testing.assert_array_equal(spec["prefiltered"], spec["sh9"])
    # the fitted plastic's lobe is fitted to bsdf.eval (no delta lobe: it
    # carries the diffuse term) and keeps its prefiltered reflection
    fit = {}
    for mode in ("sh9", "prefiltered"):
        cfg = RenderConfig(environment=mode, materials="fitted", layers="specular")
        fit[mode] = render(loaded, cfg).layers["specular"][ball]
    assert fit["prefiltered"].mean() > fit["sh9"].mean() + 0.01


def test_a_glossy_lobe_beside_the_mirror_keeps_its_prefiltered_reflection(tmp_path):
    bsdf = (
        '<bsdf type="blendbsdf"><float name="weight" value="0.5"/><bsdf type="conductor"/>'
        '<bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf></bsdf>'
    )
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, ("envmap",))))
    m = mirror_emitters(loaded)
    assert m.mirror_only == (False, False) and len(m.probes) == len(PROBES)


@pytest.mark.parametrize("bsdf", [GOLD, '<bsdf type="thindielectric"/>', '<bsdf type="plastic"/>'])
def test_validate_never_calls_a_delta_bsdf_an_implementation(tmp_path, bsdf):
    """A delta BSDF under a constant background and a point light is not
    checked as exact (docstring of ``is_implementation``: transmission and
    blends are not), whatever the configuration."""
    from localillum.validation import sweep

    loaded = load_scene(str(mirror_sphere_scene(tmp_path, bsdf, ("constant", "point"))))
    an = sweep.analyze(loaded, probe=False)
    for cfg in (RenderConfig(), RenderConfig(ao_samples=16), RenderConfig(ao_samples=64)):
        assert not sweep.is_implementation(an, cfg)


def test_many_samples_and_tiles_carry_the_term(tmp_path):
    """At spp > 1 the term is inside the sample loop: tiles and sample
    batches give the same bits as one launch, and the ball keeps the
    pixel-centre render's brightness (same mirror, jittered samples)."""
    from localillum.renderer.tiles import LaunchLimits

    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("envmap",))))
    ball = _ball_pixels(loaded, loaded.resolution())
    cfg = RenderConfig(spp=4)
    one = render(loaded, cfg, limits=LaunchLimits.one_launch()).beauty
    tiled = render(loaded, cfg, limits=LaunchLimits(lanes=37, samples=2, seconds=None)).beauty
    np.testing.assert_array_equal(one, tiled)
    # under the constant sky the mirror is smooth (F(θ)·L): the pixel means
    # over jittered samples are those at the pixel centres (the envmap's
    # small bright sun is not: its reflection is aliased at pixel centres)
    loaded = load_scene(str(mirror_sphere_scene(tmp_path, GOLD, ("constant",))))
    one = render(loaded, cfg).beauty
    centre = render(loaded, RenderConfig()).beauty
    # the ball's interior (its edge pixels' samples also see the sky)
    inner = ball.copy()
    for axis in (0, 1):
        for shift in (1, -1):
            inner &= np.roll(ball, shift, axis)
    assert inner.sum() > 50 and centre[inner].mean() > 0.05
    assert one[inner].mean() == pytest.approx(centre[inner].mean(), rel=0.05)
