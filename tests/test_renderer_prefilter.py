"""Tests of localillum.renderer.prefilter (``environment="prefiltered"``).

The prefiltered table against a brute-force NumPy quadrature of the map
against the lobe (every node, float64, a finer grid), the Dr.Jit lookup
(bilinear in direction, linear in log₂(1+α)) against the same oracle, the
lobe weights W against a second integration (Monte Carlo-free 2D product
rule in the other parametrization), and renders of phong / blinnphong
spheres under a uniform envmap against Mitsuba's ``direct`` (exact there).
"""

from __future__ import annotations

import math

import mitsuba as mi
import numpy as np
import pytest

from localillum.renderer import RenderConfig, render
from localillum.renderer import environment as env
from localillum.renderer import prefilter as PF
from localillum.scene.loader import load_scene
from localillum.shading import lobe_weights as LW
from localillum.shading import model as M
from localillum.validation.direct import render_direct_centres

#: the table at its nodes against the oracle (measured ≤ 5.4e-4 for α ≥ 1)
EXACT_RTOL = 1e-3
#: the kernel's bilinear lookup between nodes, α ≤ 511 (measured ≤ 2.4e-3 on this
#: 24 × 48 map; the top level, 1023, is 5e-3: its rows are capped at 4 × the map's)
LOOKUP_RTOL = 3e-3


def _smooth_map(rows=24, cols=48, to_world=None):
    """A smooth sky: a gradient and a broad warm blob (no texel-sized features)."""
    y, x = np.arange(rows) / (rows - 1), (np.arange(cols) + 0.5) / cols
    T, P = np.meshgrid(y * np.pi, x * 2 * np.pi, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1)
    sun = np.exp(4.0 * (d @ np.array([0.6, 0.64, -0.48]) - 1.0))
    img = np.stack(
        [0.3 + 0.2 * d[..., 1] + 3 * sun, 0.4 + 0.1 * d[..., 0] + 2 * sun, 0.6 + sun], -1
    )
    return mi.load_dict(
        {
            "type": "envmap",
            "bitmap": mi.Bitmap(img.astype(np.float32)),
            "to_world": to_world or mi.ScalarTransform4f().rotate([1, 2, 0.5], 40),
        }
    )


@pytest.fixture(scope="module")
def smooth():
    em = _smooth_map()
    sub = PF.input_subdivisions(em)
    g = env.local_radiance_grid(em, sub)
    pf = PF.prefilter_grid(
        g.local, g.weights, g.radiance, g.n_cells_theta, g.n_phi, g.texel_rows, g.texel_cols,
        g.to_local,
    )  # fmt: skip
    fine = env.local_radiance_grid(em, 2 * sub)
    return em, pf, fine


def _lookup(pf, r_world, exponent):
    packed = M.pack_prefiltered(pf)
    r = np.ascontiguousarray(r_world, np.float32)
    R = mi.Vector3f(r[:, 0], r[:, 1], r[:, 2])
    out = M.prefiltered_lookup(packed, R, mi.Float(np.asarray(exponent, np.float32)))
    return np.asarray(out.numpy(), np.float64).reshape(3, -1).T


@pytest.mark.slow
def test_table_nodes_equal_the_brute_force_quadrature(smooth, rng):
    em, pf, fine = smooth
    for j, e in enumerate(PF.LEVEL_EXPONENTS):
        if e == 0:
            continue  # the hemisphere step: first-order quadrature, see the next test
        lev = pf.level(j)
        ii, jj = rng.integers(0, lev.shape[0], 20), rng.integers(0, lev.shape[1], 20)
        th, ph = ii * np.pi / (lev.shape[0] - 1), (jj + 0.5) * 2 * np.pi / lev.shape[1]
        d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], -1)
        want = PF.brute_force(fine.local, fine.weights, fine.radiance, d, e)
        assert np.abs(lev[ii, jj] / want - 1).max() <= EXACT_RTOL, e


@pytest.mark.slow
def test_lookup_equals_the_brute_force_at_random_directions_and_exponents(smooth, rng):
    """World directions through ``to_world`` and the kernel's bilinear lookup."""
    em, pf, fine = smooth
    to_world = np.linalg.inv(pf.to_local)
    r = rng.normal(size=(64, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    e = np.array(PF.LEVEL_EXPONENTS)[rng.integers(1, len(PF.LEVEL_EXPONENTS) - 1, 64)]
    got = _lookup(pf, r, e)
    local = r @ pf.to_local.T
    for k in range(len(r)):
        want = PF.brute_force(fine.local, fine.weights, fine.radiance, local[k : k + 1], e[k])[0]
        assert np.abs(got[k] / want - 1).max() <= LOOKUP_RTOL, (e[k], got[k], want)
    assert np.allclose(local @ to_world.T, r)


#: linear interpolation in log₂(1+α) between levels an octave apart
BETWEEN_LEVELS_RTOL = 0.05


@pytest.mark.slow
def test_lookup_between_levels_is_within_its_interpolation_bound(smooth, rng):
    """Exponents between two levels: linear in log₂(1+α), one level per octave.
    The bound is the interpolation's, measured: up to 3.6 % on these 32 seeded
    directions and exponents (the levels themselves are within 5e-3)."""
    em, pf, fine = smooth
    r = rng.normal(size=(32, 3))
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    e = 2.0 ** rng.uniform(0.5, math.log2(1024), 32) - 1
    got = _lookup(pf, r, e)
    local = r @ pf.to_local.T
    worst = max(
        np.abs(
            got[k]
            / PF.brute_force(fine.local, fine.weights, fine.radiance, local[k : k + 1], e[k])[0]
            - 1
        ).max()
        for k in range(len(r))
    )
    assert worst <= BETWEEN_LEVELS_RTOL, worst


def test_a_constant_map_is_its_value_at_every_level():
    em = mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.full((8, 16, 3), 0.7, np.float32))})
    g = env.local_radiance_grid(em, 2)
    pf = PF.prefilter_grid(
        g.local, g.weights, g.radiance, g.n_cells_theta, g.n_phi, 8, 16, g.to_local
    )
    # Mitsuba's bilinear eval of the float32 texels varies by 1 ulp; the normalization is exact
    assert np.allclose(pf.data, np.float32(0.7), rtol=2.5e-7, atol=0)


def _weight_mc_free(exponent, mu, is_phong, energy, n=600):
    """W by a product rule over the sphere about n (θ, φ), the lobe in ω directly."""
    t = (np.arange(n) + 0.5) / n * (np.pi / 2)
    p = (np.arange(2 * n) + 0.5) / (2 * n) * (2 * np.pi)
    T, P = np.meshgrid(t, p, indexing="ij")
    w = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1)
    dA = np.sin(T) * (np.pi / 2 / n) * (np.pi / n)
    v = np.array([math.sqrt(1 - mu * mu), 0, mu])
    if is_phong:
        rl = 2 * w[..., 2:3] * np.array([0, 0, 1]) - w
        lobe = np.maximum(rl @ v, 0) ** exponent
        norm = (exponent + 2) / (2 * np.pi)
    else:
        h = w + v
        h /= np.linalg.norm(h, axis=-1, keepdims=True)
        lobe = np.maximum(h[..., 2], 0) ** exponent
        norm = (exponent + 8) / (8 * np.pi)
    f = norm * lobe * w[..., 2] if energy else lobe / np.pi
    return float(np.sum(f * dA))


@pytest.mark.parametrize("is_phong", [True, False])
@pytest.mark.parametrize("normalization", ["energy", "classic"])
def test_lobe_weights_match_a_second_integration(is_phong, normalization):
    table = LW.lobe_weight_table(is_phong, normalization)
    angles = np.arange(LW.W_ANGLES) * (0.5 * np.pi / (LW.W_ANGLES - 1))
    for j in (2, 5, 7):
        for k in (0, 20, 48, 60):
            want = _weight_mc_free(
                PF.LEVEL_EXPONENTS[j], math.cos(angles[k]), is_phong, normalization == "energy"
            )
            assert table[j, k] == pytest.approx(want, rel=3e-3, abs=1e-5), (j, k)


@pytest.mark.slow
@pytest.mark.parametrize("bsdf, exponent", [("phong", 30.0), ("blinnphong", 200.0), ("phong", 3.0)])
def test_uniform_envmap_on_a_glossy_sphere_matches_mitsuba_direct(tmp_path, bsdf, exponent):
    """Under uniform radiance the split is exact: the render equals Mitsuba's
    ``direct`` up to its noise (and SH9 alone, with no specular, does not)."""
    exr = tmp_path / "flat.exr"
    mi.Bitmap(np.full((8, 16, 3), 0.75, np.float32)).write(str(exr))
    look = mi.ScalarTransform4f().look_at(origin=[0, -4, 0], target=[0, 0, 0], up=[0, 0, 1])
    rgb = lambda v: {"type": "rgb", "value": v}  # noqa: E731
    scene = {
        "type": "scene",
        "cam": {"type": "perspective", "to_world": look,
                "film": {"type": "hdrfilm", "width": 24, "height": 24}},
        "ball": {"type": "sphere", "bsdf": {"type": bsdf, "exponent": exponent,
                 "diffuse_reflectance": rgb([0.3, 0.2, 0.1]),
                 "specular_reflectance": rgb([0.5, 0.5, 0.5])}},
        "sky": {"type": "envmap", "filename": str(exr), "scale": 2.0},
    }  # fmt: skip
    loaded = load_scene(scene)
    out = render(loaded, RenderConfig(environment="prefiltered"))
    ref = render_direct_centres(loaded, 1024, 0)
    hit = out.layers["coverage"].reshape(24, 24) > 0
    a, b, sd = out.beauty[hit], ref.image[hit], np.sqrt(ref.variance[hit])
    assert a.mean(0) / b.mean(0) == pytest.approx(np.ones(3), abs=0.01)
    assert np.mean(np.abs(a - b) > 4 * sd + 1e-4) < 0.01
    sh9 = render(loaded, RenderConfig(environment="sh9")).beauty[hit]
    assert np.all(sh9.mean(0) / b.mean(0) < 0.9)
