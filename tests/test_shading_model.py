"""Tests of localillum.shading.model: all lights summed, against the oracle."""

from __future__ import annotations

import math
from dataclasses import replace

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest
from helpers import col, flt, np3, unit, vec

from localillum import oracle as O
from localillum.shading import model as M
from localillum.shading.lights import AmbientLight, DirectionalLight, PointLight, SpotLight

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


def _oracle_lights(lights=LIGHTS):
    return O.from_lights(lights)


@pytest.mark.parametrize("normalization", ["energy", "classic"])
def test_shade_matches_oracle_with_every_light_type(rng, normalization):
    p = rng.uniform(-1, 1, (N_POINTS, 3)) * [1, 1, 0.3]
    n = unit(rng, N_POINTS)
    v = O.normalize(np.array([0.2, -0.3, 4.0]) - p)
    k_d, k_s = rng.uniform(0, 1, (N_POINTS, 3)), rng.uniform(0, 1, (N_POINTS, 3))
    exponent = rng.uniform(1, 60, N_POINTS)
    is_phong = rng.uniform(size=N_POINTS) < 0.5
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    p, n, v, k_d, k_s, exponent = map(f, (p, n, v, k_d, k_s, exponent))
    pts = M.ShadingPoints(
        p=vec(p, mi.Point3f),
        n=vec(n),
        v=vec(v),
        k_a=col(k_d),
        k_d=col(k_d),
        k_s=col(k_s),
        exponent=flt(exponent),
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
        exponent,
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


def _point(n=(0, 0, 1), k_s=0.0, exponent=1.0, **extra) -> M.ShadingPoints:
    """Shading points at the origin seen from +z, k_a = k_d = 0.5 (``n``: one
    normal, or a tuple of per-lane component lists)."""
    return M.ShadingPoints(
        p=mi.Point3f(0, 0, 0),
        n=mi.Vector3f(*n),
        v=mi.Vector3f(0, 0, 1),
        k_a=mi.Color3f(0.5),
        k_d=mi.Color3f(0.5),
        k_s=mi.Color3f(k_s),
        exponent=mi.Float(exponent),
        **extra,
    )


def test_packed_kernel_is_reused_across_light_values():
    """Light parameters are gathered, not baked in: a new scene with the same
    light counts gives new numbers without a structurally different kernel."""
    pts = _point()
    a = M.shade(pts, M.pack_lights([PointLight([0, 0, 1], [1, 1, 1])]), specular=False)
    b = M.shade(pts, M.pack_lights([PointLight([0, 0, 2], [1, 1, 1])]), specular=False)
    # 0.5/pi * I/d^2 at d = 1 and d = 2
    assert np3(a.diffuse)[0, 0] == pytest.approx(0.5 / math.pi, rel=1e-6)
    assert np3(b.diffuse)[0, 0] == pytest.approx(0.125 / math.pi, rel=1e-6)


def test_per_light_ambient_only_in_classic():
    light = PointLight([0, 0, 2], [1, 1, 1], ambient=[0.4, 0.4, 0.4])
    pts = _point()
    lights = M.pack_lights([light])
    classic = M.shade(pts, lights, normalization="classic")
    energy = M.shade(pts, lights, normalization="energy")
    # k_a * ambient * att = 0.5 * 0.4 / 4
    assert np3(classic.ambient)[0, 0] == pytest.approx(0.05, rel=1e-6)
    assert np3(energy.ambient)[0, 0] == 0


def test_back_face_and_missed_pixels_are_black():
    pts = _point(n=([0, 0], [0, 0], [1, -1]), k_s=0.5, exponent=10, valid=mi.Bool([False, True]))
    out = M.shade(pts, M.pack_lights([PointLight([0, 0, 2], [1, 1, 1]), AmbientLight([1, 1, 1])]))
    assert np.all(np3(out.total) == 0)


@pytest.mark.parametrize("light_loop", ["unroll", "loop"])
def test_unoriented_shading_lights_every_point_with_its_normal(rng, light_loop):
    """``orient=False`` (OpenGL's per-vertex lighting): no n·v test, n as
    given, also where it faces away from the viewer; the oracle's ``orient=False``."""
    count = 4000
    p = rng.uniform(-1, 1, (count, 3)) * [1, 1, 0.3]
    n = unit(rng, count)  # about half face away from the viewer
    v = O.normalize(np.array([0.2, -0.3, 4.0]) - p)
    k_d, k_s = rng.uniform(0, 1, (count, 3)), rng.uniform(0, 1, (count, 3))
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    p, n, v, k_d, k_s = map(f, (p, n, v, k_d, k_s))
    pts = M.ShadingPoints(
        p=vec(p, mi.Point3f),
        n=vec(n),
        v=vec(v),
        k_a=col(k_d),
        k_d=col(k_d),
        k_s=col(k_s),
        exponent=mi.Float(20.0),
        two_sided=True,
    )
    lights = M.pack_lights(LIGHTS)
    out = M.shade(pts, lights, normalization="classic", orient=False, light_loop=light_loop)
    ref = O.shade_points(
        p,
        n,
        v,
        k_d,
        k_d,
        k_s,
        20.0,
        False,
        _oracle_lights(),
        "classic",
        L_a=np.array([0.1, 0.1, 0.2]),
        orient=False,
    )
    for got, want in zip(out, ref):
        assert np.allclose(np3(got), want, rtol=RTOL, atol=ATOL)
    away = np.sum(n * v, axis=1) < 0
    assert ref[1][away].sum() > 0.05 * ref[1].sum()  # lit where n faces away from v
    # oriented: the points facing away are flipped (two-sided), so the values differ there
    flipped = M.shade(pts, lights, normalization="classic")
    assert not np.allclose(np3(flipped.diffuse)[away], ref[1][away], rtol=RTOL, atol=ATOL)
    # a zero normal is lit by nothing, not even the ambient
    zero = _point(n=(0, 0, 0), k_s=0.5, exponent=10)
    assert np.all(np3(M.shade(zero, lights, orient=False).total) == 0)


# ----------------------------------------------------------------- light loops


def _many_lights(count: int, seed: int = 7, ambient: bool = False) -> list:
    """``count`` lights cycling point, attenuated point, both spots, directional."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        pos = [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(1, 3)]
        c = rng.uniform(0.2, 1.0, 3) * 8 / count**0.5
        amb = c * 0.1 if ambient else [0, 0, 0]
        k = i % 5
        if k == 0:
            out.append(PointLight(pos, c * 3, ambient=amb, name=f"p{i}"))
        elif k == 1:
            out.append(PointLight(pos, c, attenuation=(0.3, 0.2, 0.4), ambient=amb, name=f"a{i}"))
        elif k == 2:
            out.append(SpotLight(pos, [-x for x in pos], c * 5, cutoff_angle=40, ambient=amb))
        elif k == 3:
            out.append(
                SpotLight(pos, [-x for x in pos], c * 5, falloff="cosine", cutoff_angle=50,
                          exponent=3, attenuation=(0.1, 0.1, 0.5), ambient=amb)
            )  # fmt: skip
        else:
            out.append(DirectionalLight([-x for x in pos], c * 0.3, name=f"d{i}"))
    return out


def _aligned(a):
    from localillum.bench.measure import _aligned as aligned

    return aligned(np.asarray(a, np.float32) if np.asarray(a).dtype != bool else a)


def _random_points(rng, count=20_000, static_lobe=False):
    p = rng.uniform(-1, 1, (count, 3)) * [1, 1, 0.3]
    n = unit(rng, count)
    v = O.normalize(np.array([0.2, -0.3, 4.0]) - p)
    k_d, k_s = rng.uniform(0, 1, (count, 3)), rng.uniform(0, 1, (count, 3))
    exponent = rng.uniform(1, 60, count)
    is_phong = rng.uniform(size=count) < 0.5
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    p, n, v, k_d, k_s, exponent = map(f, (p, n, v, k_d, k_s, exponent))

    def v3(a, cls=mi.Vector3f):  # aligned buffers: the same kernel in every process
        return cls(*(_aligned(a[:, k]) for k in range(3)))

    pts = M.ShadingPoints(
        p=v3(p, mi.Point3f),
        n=v3(n),
        v=v3(v),
        k_a=v3(k_d, mi.Color3f),
        k_d=v3(k_d, mi.Color3f),
        k_s=v3(k_s, mi.Color3f),
        exponent=mi.Float(_aligned(exponent)),
        is_phong=False if static_lobe else mi.Bool(_aligned(is_phong)),
    )
    return pts, (p, n, v, k_d, k_s, exponent, np.zeros(count, bool) if static_lobe else is_phong)


def _parts(out):
    return [np3(x) for x in out]


@pytest.mark.parametrize(
    "count,normalization",
    [(M.UNROLL_MAX + 1, "energy"), (M.UNROLL_MAX + 2, "classic"), (64, "classic"), (100, "energy")],
)
def test_symbolic_loop_equals_unrolled_and_oracle(rng, count, normalization):
    pts, arrays = _random_points(rng, 10_000)
    lights = _many_lights(count)
    packed = M.pack_lights(lights)
    loop = _parts(M.shade(pts, packed, normalization=normalization, light_loop="loop"))
    unrolled = _parts(M.shade(pts, packed, normalization=normalization, light_loop="unroll"))
    auto = _parts(M.shade(pts, packed, normalization=normalization))
    p, n, v, k_d, k_s, exponent, is_phong = arrays
    ref = O.shade_points(
        p, n, v, k_d, k_d, k_s, exponent, is_phong, _oracle_lights(lights), normalization
    )
    for a, b, c, want, part in zip(loop, unrolled, auto, ref, ("ambient", "diffuse", "specular")):
        # the same operations summed in the same order: bit for bit
        assert np.array_equal(a, b), part
        assert np.array_equal(c, b), part
        assert np.allclose(a, want, rtol=RTOL, atol=ATOL), part
    assert np.mean(ref[1] > 0) > 0.3  # random normals: about half face the viewer


def test_symbolic_loop_per_light_ambient(rng):
    pts, _ = _random_points(rng, 5000)
    packed = M.pack_lights(_many_lights(23, ambient=True))
    assert packed.has_light_ambient
    loop = _parts(M.shade(pts, packed, normalization="classic", light_loop="loop"))
    unrolled = _parts(M.shade(pts, packed, normalization="classic", light_loop="unroll"))
    for a, b in zip(loop, unrolled):
        assert np.array_equal(a, b)
    assert np.mean(loop[0] > 0) > 0.3  # the per-light ambient is there


def test_auto_unrolls_small_groups_and_loops_large_ones():
    assert M._unrolled(M.UNROLL_MAX, "auto") and not M._unrolled(M.UNROLL_MAX + 1, "auto")
    assert M._unrolled(10**6, "unroll") and not M._unrolled(1, "loop")
    with pytest.raises(ValueError, match="light_loop"):
        M.shade(_random_points(np.random.default_rng(0), 4)[0], M.pack_lights(LIGHTS),
                light_loop="fast")  # fmt: skip


def _visibility_pair(pts):
    """The same shadow test as a 4-argument and as a mask-taking callable."""

    def four(kind, i, l, d):
        return (pts.p.x + 0.1 * dr.dot(l, l) < 0.3) | (pts.p.y > 0.5)

    def five(kind, i, l, d, active):
        return four(kind, i, l, d)

    return four, five


@pytest.mark.parametrize("light_loop", ["unroll", "loop"])
def test_shadow_mask_changes_nothing(rng, light_loop):
    pts, _ = _random_points(rng, 5000)
    packed = M.pack_lights(_many_lights(17))
    four, five = _visibility_pair(pts)
    a = _parts(M.shade(pts, packed, visibility=four, light_loop=light_loop))
    b = _parts(M.shade(pts, packed, visibility=five, light_loop=light_loop))
    none = _parts(M.shade(pts, packed, light_loop=light_loop))
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    assert np.sum(a[1]) < 0.9 * np.sum(none[1])  # the test does shadow


def test_visibility_gets_the_lanes_that_need_a_ray():
    pts = _point(
        n=([0, 0, 0], [0, 0, 0], [1, 1, -1]), two_sided=False, valid=mi.Bool([True, False, True])
    )
    seen = []

    def vis(kind, i, l, d, active):
        seen.append(active)
        return mi.Bool(True)

    out = M.shade(pts, M.pack_lights([PointLight([0, 0, 2], [1, 1, 1])]), visibility=vis)
    dr.eval(out.diffuse)
    # lane 0 is lit; lane 1 missed the scene; lane 2 faces away from the viewer
    assert list(np.asarray(seen[0].numpy())) == [True, False, False]


# ----------------------------------------------------------------- specialization


def test_specialization_flags_change_nothing(rng):
    pts, _ = _random_points(rng, 5000, static_lobe=True)
    packed = M.pack_lights(_many_lights(12))
    width = dr.width(pts.p)
    lane_false = mi.Bool(np.zeros(width, bool))
    base = _parts(M.shade(pts, packed))
    generic = [
        M.shade(replace(pts, is_phong=lane_false), packed),  # both lobes, select
        M.shade(replace(pts, two_sided=lane_false), packed),  # per-lane sidedness
        M.shade(pts, replace(packed, spot_kinds=("cosine", "linear"))),  # both falloffs
        M.shade(pts, replace(packed, has_ambient=True, ambient_radiance=mi.Color3f(0))),
    ]
    for out in generic:
        for x, y in zip(_parts(out), base):
            assert np.array_equal(x, y)
    diffuse = replace(pts, k_s=mi.Color3f(0))
    a = _parts(M.shade(diffuse, packed, specular=False))
    b = _parts(M.shade(diffuse, packed, specular=True))
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def _jit_ops(fn) -> int:
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()
        out = fn()
        dr.eval(*out)
        hist = dr.kernel_history()
    return sum(k["operation_count"] for k in hist if k["type"] == dr.KernelType.JIT)


def test_specialized_kernels_are_smaller(rng):
    pts, _ = _random_points(rng, 1000, static_lobe=True)
    packed = M.pack_lights(_many_lights(5))
    ops = _jit_ops(lambda: M.shade(pts, packed))
    assert _jit_ops(lambda: M.shade(pts, packed, specular=False)) < 0.8 * ops
    lane = replace(pts, is_phong=mi.Bool(np.zeros(1000, bool)))
    assert _jit_ops(lambda: M.shade(lane, packed)) > ops
    amb = replace(packed, has_ambient=True, ambient_radiance=mi.Color3f(0))
    assert _jit_ops(lambda: M.shade(pts, amb)) > ops


# ----------------------------------------------------------------- no recompilation


def _misses(fn) -> int:
    """Kernels ``fn`` had to compile (not in Dr.Jit's in-memory cache)."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()
        dr.eval(*fn())
        dr.sync_thread()
        hist = dr.kernel_history()
    return sum(not k["cache_hit"] for k in hist if k["type"] == dr.KernelType.JIT)


@pytest.mark.parametrize("kind", ["one of each type", "many point lights"])
def test_new_light_values_and_counts_reuse_the_kernel(rng, kind):
    """Frames with other light values (and, in a loop, other light counts)
    must not compile again. Groups of one light used to flip between two
    kernel parameter layouts from call to call."""
    pts, _ = _random_points(rng, 4096)
    other = mi.Float(np.arange(4096, dtype=np.float32))
    counts = []
    for frame in range(6):
        if kind == "one of each type":
            lights = [
                PointLight([0.1 * frame, 1, 2], [1, 2, 3]),
                SpotLight([1, 0, 2], [-1, 0, -2], [5, 5, 5], cutoff_angle=30 + frame),
                DirectionalLight([0.2, 0.1, -1], [0.5, 0.5, 0.5 + frame]),
            ]
        else:
            lights = [
                PointLight([0.1 * j, 1, 2], [1, 1, 1]) for j in range(M.UNROLL_MAX + 1 + frame)
            ]
        counts.append(_misses(lambda lights=lights: M.shade(pts, M.pack_lights(lights))))
        dr.eval(dr.sin(other) * frame)  # other work between frames
    assert counts[1:] == [0] * 5, counts


# ----------------------------------------------------------------- with shadow rays


def _many_light_scene(w=48, h=36):
    """Two spheres over a ground, 10 point + 9 spot + 2 directional lights."""

    def rgb(v):
        return {"type": "rgb", "value": [float(x) for x in np.broadcast_to(v, 3)]}

    def bp(k_d, k_s, exponent):
        return {
            "type": "blinnphong",
            "diffuse_reflectance": rgb(k_d),
            "specular_reflectance": rgb(k_s),
            "exponent": float(exponent),
        }

    def look_at(o, t):
        return mi.ScalarTransform4f().look_at(origin=o, target=t, up=[0, 0, 1])

    d = {
        "type": "scene",
        "sensor": {
            "type": "perspective",
            "fov": 45,
            "to_world": look_at([0, -6, 3], [0, 0, 0]),
            "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
            "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
        },
        "ball": {"type": "sphere", "center": [-0.6, 0, 0], "radius": 0.8, "bsdf": bp(0.6, 0.3, 40)},
        "ball2": {"type": "sphere", "center": [1.2, 0.5, -0.3], "radius": 0.5,
                  "bsdf": bp(0.3, 0.5, 90)},
        "ground": {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().translate([0, 0, -0.8]).scale(5),
            "bsdf": bp(0.5, 0.05, 10),
        },
    }  # fmt: skip
    rng = np.random.default_rng(3)
    for i in range(10):
        pos = [rng.uniform(-3, 3), rng.uniform(-3, 1), rng.uniform(1.5, 4)]
        d[f"point_{i}"] = {"type": "point", "position": pos, "intensity": rgb(rng.uniform(1, 3))}
    for i in range(9):
        pos = [rng.uniform(-3, 3), rng.uniform(-3, 1), rng.uniform(2, 4)]
        d[f"spot_{i}"] = {
            "type": "spot",
            "to_world": look_at(pos, [rng.uniform(-1, 1), rng.uniform(-1, 1), -0.8]),
            "intensity": rgb(rng.uniform(3, 8)),
            "cutoff_angle": float(rng.uniform(15, 40)),
        }
    for i in range(2):
        d[f"sun_{i}"] = {
            "type": "directional",
            "direction": [rng.uniform(-1, 1), rng.uniform(-1, 1), -1.0],
            "irradiance": rgb(0.2),
        }
    return d


def test_shadowed_symbolic_loop_equals_unrolled_and_mitsuba(monkeypatch):
    """Shadow rays (``scene.ray_test``) inside the symbolic loop: the same image
    as the unrolled loop, and Mitsuba ``direct`` (one emitter at a time)."""
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.direct import render_direct

    loaded = load_scene(_many_light_scene())
    packed = M.pack_lights(loaded.lights())
    assert packed.n_point == 10 and packed.n_spot == 9 and packed.n_directional == 2
    cfg = RenderConfig(shadows=True)
    monkeypatch.setattr(M, "UNROLL_MAX", 0)  # every group in the symbolic loop
    loop = render(loaded, cfg).beauty
    monkeypatch.setattr(M, "UNROLL_MAX", 10**6)  # every group unrolled
    unrolled = render(loaded, cfg).beauty
    no_shadows = render(loaded, RenderConfig(shadows=False)).beauty
    assert np.array_equal(loop, unrolled)
    assert np.sum(loop) < 0.95 * np.sum(no_shadows)  # the shadow rays do something
    ref = render_direct(loaded).image.astype(np.float64)
    rel = np.abs(loop - ref) / np.maximum(np.abs(ref), 1e-3)
    assert rel.max() <= 1e-4, rel.max()


# ----------------------------------------------------------------- environment lights


def _sh_oracle(L_lm, n):
    """E(n) = Σ Â_l L_lm Y_lm(n) in float64 (R&H 2001, eq. 12), clamped at 0."""
    from localillum.renderer.environment import sh_basis
    from localillum.shading.lights import SH9_BAND

    A = np.array([(math.pi, 2 * math.pi / 3, math.pi / 4)[b] for b in SH9_BAND])
    return np.maximum(sh_basis(n) @ (A[:, None] * L_lm), 0)


def test_sh_environment_adds_lambert_irradiance_times_occlusion(rng):
    """Diffuse part = k_d E(n)/π · A, with n oriented toward the viewer as for
    every light; nothing in ambient or specular; off lanes and back faces 0."""
    from localillum.shading.lights import SHEnvironmentLight

    pts, (p, n, v, k_d, *_) = _random_points(rng, 5000)
    L_lm = rng.normal(0, 0.2, (9, 3))
    L_lm[0] += 1.5
    A = rng.uniform(0, 1, 5000).astype(np.float32)
    half = [SHEnvironmentLight(L_lm * 0.25), SHEnvironmentLight(L_lm * 0.75)]  # they add
    packed = M.pack_lights(half)
    assert packed.has_sh and packed.count == 0 and not packed.has_ambient
    out = M.shade(pts, packed, occlusion=flt(A))
    n_or = np.where((O.dot(n, v) < 0)[:, None], -n, n)  # one-sided: the back is black
    front = O.dot(n, v) > 0
    want = np.where(front[:, None], k_d * _sh_oracle(L_lm, n_or) / math.pi * A[:, None], 0)
    assert np.allclose(np3(out.diffuse), want, rtol=RTOL, atol=ATOL)
    assert np.all(np3(out.ambient) == 0) and np.all(np3(out.specular) == 0)
    assert front.mean() > 0.3 and (~front).mean() > 0.3


def test_no_sh_code_without_an_sh_environment(rng):
    from localillum.shading.lights import SHEnvironmentLight

    pts, _ = _random_points(rng, 1000, static_lobe=True)
    base = [PointLight([0, 0, 3], [1, 1, 1])]
    ops = _jit_ops(lambda: M.shade(pts, M.pack_lights(base)))
    sh = M.pack_lights(base + [SHEnvironmentLight(np.ones((9, 3)))])
    assert not M.pack_lights(base).has_sh
    assert _jit_ops(lambda: M.shade(pts, sh)) > ops + 20  # 9 basis terms × 3 channels


def test_sh_environment_light_is_validated():
    from localillum.errors import BadInputError
    from localillum.shading.lights import SHEnvironmentLight

    with pytest.raises(BadInputError, match=r"sky.*coefficients.*shape \(4, 3\)"):
        SHEnvironmentLight(np.zeros((4, 3)), name="sky")
    bad = np.zeros((9, 3))
    bad[3, 1] = math.nan
    with pytest.raises(BadInputError, match=r"sky.*not finite"):
        SHEnvironmentLight(bad, name="sky")
    with pytest.raises(TypeError, match="not a light"):
        M.pack_lights([object()])


def test_emitter_lights_are_unrolled_even_in_loop_mode(rng):
    """A Mitsuba-evaluated light is its own code: light_loop="loop" keeps it
    unrolled and gives the same values."""
    from localillum.shading.lights import EmitterLight

    pts, _ = _random_points(rng, 2000)
    spots = [
        mi.load_dict({
            "type": "spot",
            "to_world": mi.ScalarTransform4f().look_at(origin=[j, 0, 3], target=[0, 0, 0],
                                                       up=[0, 1, 0]),
            "cutoff_angle": 40.0,
        })
        for j in range(3)
    ]  # fmt: skip
    packed = M.pack_lights([EmitterLight(s, [j, 0, 3]) for j, s in enumerate(spots)])
    assert packed.groups() == (("emitter", 3),)
    a = M.shade(pts, packed, light_loop="loop")
    b = M.shade(pts, packed, light_loop="unroll")
    assert np.array_equal(np3(a.total), np3(b.total)) and np3(a.total).max() > 0
