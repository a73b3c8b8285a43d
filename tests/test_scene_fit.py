"""Tests of localillum.scene.fit: the sample set, the local model it fits,
the solver (recovers known parameters), Mitsuba's own plugins, the cache."""

from __future__ import annotations

import json
import math

import mitsuba as mi
import numpy as np
import pytest
from helpers import col, flt, np3, unit, vec

from localillum.scene import fit as F
from localillum.shading import kernels as K

#: a small grid: fast fits in tests (the defaults are ~10× denser)
SMALL = (16, 1, 8, 8)
SMALL_ANISO = (12, 4, 6, 6)
#: the midpoint rule's error of Σ weight at the default grid (θ_h spaced as u²)
MEASURE_RTOL = 5e-3
#: relative error of the specular basis against the float32 Dr.Jit kernel (α ≤ 300)
KERNEL_RTOL = 2e-4
#: recovered parameters of an exactly representable target
RECOVER_RTOL = 2e-2
#: residual of a fit to a target the model represents exactly (float32 Mitsuba evaluation)
EXACT_RESIDUAL = 2e-3

S2 = 1 / math.sqrt(2)


def synthetic(pairs, k_d, k_s, exponent, lobe, t=None):
    """Targets of the local model itself, (M, N, 3)."""
    t = np.ones((1, 3)) if t is None else np.asarray(t, np.float64)
    spec = F.lobe_basis(lobe, exponent, pairs.wi, pairs.wo)
    cd = pairs.wo[:, 2] / np.pi
    return (
        np.asarray(k_d)[None, None, :] * t[:, None, :] * cd[None, :, None]
        + np.asarray(k_s)[None, None, :] * spec[None, :, None]
    )


# ----------------------------------------------------------------- direction pairs


def test_pair_weights_integrate_the_projected_measure():
    # ∫∫ cos θ_v dω_v dω_l over both upper hemispheres = π · 2π
    p = F.direction_pairs()
    assert abs(p.weight.sum() - 2 * math.pi**2) < MEASURE_RTOL * 2 * math.pi**2
    q = F.direction_pairs(F.ANISOTROPIC_GRID)
    assert abs(q.weight.sum() - 2 * math.pi**2) < 2 * MEASURE_RTOL * 2 * math.pi**2


def test_pairs_are_unit_above_the_horizon_and_mirror_about_their_half_vector():
    p = F.direction_pairs(SMALL_ANISO)
    for w in (p.wi, p.wo):
        assert np.allclose(np.linalg.norm(w, axis=1), 1, atol=1e-12)
        assert np.all(w[:, 2] > 0)
    h = (p.wi + p.wo) / np.linalg.norm(p.wi + p.wo, axis=1, keepdims=True)
    # wo = 2 (wi·h) h - wi
    assert np.allclose(2 * np.sum(p.wi * h, 1, keepdims=True) * h - p.wi, p.wo, atol=1e-12)
    assert np.all(p.weight > 0) and len(p) == len(p.wi)


def test_the_half_vector_grid_resolves_a_sharp_peak():
    # the first θ_h cell midpoint of the default grid: (π/2)(0.5/48)² rad
    p = F.direction_pairs()
    h = (p.wi + p.wo) / np.linalg.norm(p.wi + p.wo, axis=1, keepdims=True)
    th = np.arccos(np.clip(h[:, 2], -1, 1))
    assert th.min() == pytest.approx(0.5 * math.pi * (0.5 / 48) ** 2, rel=1e-6)


def test_uv_grid_midpoints():
    uv = F.uv_grid(2)
    assert sorted(map(tuple, uv.tolist())) == [
        (0.25, 0.25),
        (0.25, 0.75),
        (0.75, 0.25),
        (0.75, 0.75),
    ]
    assert F.uv_grid(1).tolist() == [[0.5, 0.5]]


def test_bad_grid_is_refused():
    with pytest.raises(ValueError):
        F.direction_pairs((0, 1, 4, 4))


# ----------------------------------------------------------------- the fitted model = the render's


@pytest.mark.parametrize("lobe", F.LOBES)
def test_lobe_basis_equals_the_render_kernel(rng, lobe):
    # the fit must optimise the model the renderer evaluates: energy_brdf × n·l
    n = 2000
    v, l = unit(rng, n, hemisphere=True), unit(rng, n, hemisphere=True)
    exponent = rng.uniform(0, 300, n)
    ours = np.concatenate(
        [F.lobe_basis(lobe, a, v[i : i + 1], l[i : i + 1]) for i, a in enumerate(exponent)]
    )
    _, f_s = K.energy_brdf(
        vec(np.tile([0, 0, 1.0], (n, 1))),
        vec(l),
        vec(v),
        col(np.zeros((n, 3))),
        col(np.ones((n, 3))),
        flt(exponent),
        lobe == "phong",
    )
    kernel = np3(f_s)[:, 0] * l[:, 2]
    assert np.allclose(ours, kernel, rtol=KERNEL_RTOL, atol=1e-6)


# (lobe, exponent, v, l) -> N(α)·max(x,0)^α·cos θ_l, hand-computed
LOBE_TABLE = [
    # Blinn-Phong at l = v = n: (α+8)/8π
    (("blinn-phong", 10.0, (0, 0, 1), (0, 0, 1)), 18 / (8 * math.pi)),
    # Phong at l = v = n: (α+2)/2π
    (("phong", 10.0, (0, 0, 1), (0, 0, 1)), 12 / (2 * math.pi)),
    # Phong mirror at 45°: r = v, cos θ_l = 1/√2
    (("phong", 10.0, (-S2, 0, S2), (S2, 0, S2)), 12 / (2 * math.pi) * S2),
    # α = 0: the lobe is 1 everywhere (0^0 = 1), N(0) = 1/π
    (("blinn-phong", 0.0, (1, 0, 0.0001), (0, 0, 1)), 1 / math.pi),
    # l = −v (|l + v| = 0): h undefined, 0 for α > 0 (and the light below the horizon)
    (("blinn-phong", 5.0, (S2, 0, S2), (-S2, 0, -S2)), 0.0),
    # r = (−0.6, 0, 0.8), r·v = −0.352 < 0: 0
    (("phong", 3.0, (0.96, 0, 0.28), (0.6, 0, 0.8)), 0.0),
    # α = 1e4 away from the peak underflows to 0, finite
    (("blinn-phong", 1e4, (0, 0, 1), (0.6, 0, 0.8)), 0.0),
]


@pytest.mark.parametrize("args,expected", LOBE_TABLE)
def test_lobe_basis_spot_values(args, expected):
    lobe, exponent, v, l = args
    got = F.lobe_basis(lobe, exponent, np.array([v], float), np.array([l], float))[0]
    assert math.isfinite(got)
    assert got == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_lobe_basis_rejects_an_unknown_lobe():
    with pytest.raises(ValueError):
        F.lobe_basis("ward", 1.0, np.zeros((1, 3)), np.zeros((1, 3)))


@pytest.mark.parametrize("lobe", F.LOBES)
def test_the_precomputed_lobe_basis_matches_the_direct_one(rng, lobe):
    p = F.direction_pairs(SMALL)
    b = F._LobeBasis(lobe, p.wi, p.wo)
    for exponent in (0.0, 1.0, 37.5, 1e4):
        assert np.allclose(
            b(exponent), F.lobe_basis(lobe, exponent, p.wi, p.wo), rtol=1e-10, atol=0
        )


# ----------------------------------------------------------------- the solver


def test_nnls2_cases():
    # unconstrained optimum (1, 2) is feasible
    G = np.tile(np.eye(2), (3, 1, 1))
    r = np.tile([1.0, 2.0], (3, 1))
    x, v = F._nnls2(G, r, np.full(3, 5.0))
    assert np.allclose(x, [[1, 2]] * 3) and np.allclose(v, 0)
    # optimum (−1, 2): the face x0 = 0 gives (0, 2), value 5 − 4 = 1
    r = np.tile([-1.0, 2.0], (3, 1))
    x, v = F._nnls2(G, r, np.full(3, 5.0))
    assert np.allclose(x, [[0, 2]] * 3) and np.allclose(v, 1)
    # singular G (the diffuse basis is 0 in a channel): the other unknown alone
    G = np.tile(np.diag([0.0, 2.0]), (3, 1, 1))
    r = np.tile([0.0, 2.0], (3, 1))
    x, v = F._nnls2(G, r, np.full(3, 3.0))
    assert np.allclose(x, [[0, 1]] * 3) and np.allclose(v, 1)


def test_golden_section_finds_a_parabola_minimum():
    x = F.golden_section(lambda x: (x - 0.3) ** 2, -1.0, 2.0, 1e-6)
    assert abs(x - 0.3) < 1e-5


@pytest.mark.parametrize("loss", F.LOSSES)
@pytest.mark.parametrize(
    "lobe,k_d,k_s,exponent",
    [
        ("blinn-phong", (0.5, 0.3, 0.1), (0.04, 0.05, 0.06), 120.0),
        ("phong", (0.2, 0.2, 0.2), (0.5, 0.4, 0.3), 12.0),
        ("blinn-phong", (0.0, 0.0, 0.0), (0.9, 0.6, 0.3), 2000.0),  # a conductor's k_d = 0
    ],
)
def test_fit_recovers_the_parameters_of_a_local_model_target(loss, lobe, k_d, k_s, exponent):
    p = F.direction_pairs(F.ISOTROPIC_GRID)
    S = F.fit_samples(synthetic(p, k_d, k_s, exponent, lobe), np.ones((1, 3)), p, loss)
    fit = F.fit_from_samples(S, "constant", 1)
    got = fit.lobes[lobe]
    assert fit.best == lobe
    assert got.residual < 1e-4
    assert got.exponent == pytest.approx(exponent, rel=RECOVER_RTOL)
    assert np.allclose(got.k_d, k_d, rtol=RECOVER_RTOL, atol=1e-4)
    assert np.allclose(got.k_s, k_s, rtol=RECOVER_RTOL, atol=1e-4)


def test_fit_recovers_a_texture_scale_over_uv_samples(rng):
    # k_d(uv) = s ⊙ t(uv): the fit returns s, not a mean reflectance
    p = F.direction_pairs(SMALL)
    t = rng.uniform(0.05, 0.9, (9, 3))
    s = np.array([0.8, 0.9, 1.1])
    y = synthetic(p, s, (0.05, 0.05, 0.05), 60.0, "blinn-phong", t)
    fit = F.fit_from_samples(F.fit_samples(y, t, p), "texture", 9)
    got = fit.lobes["blinn-phong"]
    assert np.allclose(got.k_d, s, rtol=RECOVER_RTOL)
    assert got.residual < 1e-4


def test_residual_is_zero_when_exact_and_one_for_a_black_model():
    p = F.direction_pairs(SMALL)
    y = synthetic(p, (0.5,) * 3, (0.1,) * 3, 30.0, "phong")
    S = F.fit_samples(y, np.ones((1, 3)), p)
    assert F.residual(S, (0.5,) * 3, (0.1,) * 3, 30.0, "phong") == pytest.approx(0, abs=1e-9)
    assert F.residual(S, (0,) * 3, (0,) * 3, 30.0, "phong") == pytest.approx(1)
    # a black target: 0 for a black model, 1 for anything else
    Z = F.fit_samples(np.zeros_like(y), np.ones((1, 3)), p)
    assert F.residual(Z, (0,) * 3, (0,) * 3, 1.0, "phong") == 0
    assert F.residual(Z, (0.1,) * 3, (0,) * 3, 1.0, "phong") == 1


def test_a_black_target_fits_zero_exactly():
    p = F.direction_pairs(SMALL)
    S = F.fit_samples(np.zeros((1, len(p), 3)), np.ones((1, 3)), p)
    fit = F.fit_from_samples(S, "constant", 1)
    for lf in fit.lobes.values():
        assert lf.k_d == (0, 0, 0) and lf.k_s == (0, 0, 0) and lf.residual == 0


def test_unknown_loss_is_refused():
    p = F.direction_pairs(SMALL)
    with pytest.raises(ValueError):
        F.loss_transform("l1", np.zeros((1, len(p), 3)), p.weight)


# ----------------------------------------------------------------- against Mitsuba


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
def test_fit_of_localillums_own_plugins_is_exact(plugin, tmp_path, monkeypatch):
    # the plugins are the local model: the fit must find their parameters,
    # which checks Mitsuba's wi/wo convention and the cos θ_o factor end to end
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    b = mi.load_dict(
        {
            "type": plugin,
            "diffuse_reflectance": {"type": "rgb", "value": [0.6, 0.3, 0.2]},
            "specular_reflectance": {"type": "rgb", "value": [0.2, 0.25, 0.3]},
            "exponent": 40.0,
        }
    )
    fit = F.fit_bsdf(b, diffuse_basis="texture", spatially_varying=False, grid=SMALL)
    lobe = "phong" if plugin == "phong" else "blinn-phong"
    got = fit.lobes[lobe]
    assert fit.best == lobe
    assert got.residual < EXACT_RESIDUAL
    assert got.exponent == pytest.approx(40.0, rel=RECOVER_RTOL)
    assert np.allclose(got.k_d, 1.0, rtol=RECOVER_RTOL)  # a scale of the texture
    assert np.allclose(got.k_s, [0.2, 0.25, 0.3], rtol=RECOVER_RTOL)


def test_sample_bsdf_evaluates_mitsuba_in_its_conventions():
    # diffuse: f·cos θ_o = R/π·cos θ_o at every pair, and the texture R
    b = mi.load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.4, 0.8]}})
    p = F.direction_pairs(SMALL)
    y, t = F.sample_bsdf(b, p, F.uv_grid(1))
    assert y.shape == (1, len(p), 3) and t.shape == (1, 3)
    expected = np.array([0.2, 0.4, 0.8])[None, :] / np.pi * p.wo[:, 2:3]
    assert np.allclose(y[0], expected, rtol=1e-5)
    assert np.allclose(t[0], [0.2, 0.4, 0.8], rtol=1e-6)


@pytest.mark.parametrize("plugin", ["conductor", "dielectric", "thindielectric"])
def test_delta_lobes_are_invisible_to_eval(plugin):
    # the claim k_d = k_s = 0 is exact for delta-only BSDFs: Mitsuba's eval is 0
    b = mi.load_dict({"type": plugin})
    p = F.direction_pairs(SMALL)
    y, _ = F.sample_bsdf(b, p, F.uv_grid(1))
    assert y.shape == (1, len(p), 3) and not np.any(y)


def test_plastic_coating_is_invisible_to_eval():
    # plastic's delta coating: its specular_reflectance does not change eval
    p = F.direction_pairs(SMALL)
    a, _ = F.sample_bsdf(mi.load_dict({"type": "plastic"}), p, F.uv_grid(1))
    b, _ = F.sample_bsdf(
        mi.load_dict({"type": "plastic", "specular_reflectance": 0.2}), p, F.uv_grid(1)
    )
    assert np.any(a > 0) and np.array_equal(a, b)


# ----------------------------------------------------------------- the cache


def _rough(exponent=0.2):
    return mi.load_dict({"type": "roughconductor", "alpha": exponent, "material": "Cu"})


def test_fit_is_cached_on_disk_and_keyed_by_the_parameters(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    kw = dict(diffuse_basis="constant", spatially_varying=False, grid=SMALL)
    first = F.fit_bsdf(_rough(), **kw)
    assert not first.cached and first.time_s > 0
    again = F.fit_bsdf(_rough(), **kw)
    assert again.cached and again.lobes == first.lobes and again.best == first.best
    other = F.fit_bsdf(_rough(0.4), **kw)
    assert not other.cached and other.key != first.key
    assert other.lobes["blinn-phong"].exponent < first.lobes["blinn-phong"].exponent
    # the hand rule's parameters are part of the key too
    mapped = F.fit_bsdf(_rough(), mapped=((0, 0, 0), (0.9, 0.6, 0.5), 48.0, "blinn-phong"), **kw)
    assert not mapped.cached and mapped.mapped_residual is not None
    assert len(list((tmp_path / "fits").glob("*.json"))) == 3


@pytest.mark.parametrize(
    "damage",
    [
        lambda d: "{not json",
        lambda d: json.dumps({**d, "key": "0" * 32}),
        lambda d: json.dumps({**d, "version": "fit-v0"}),
        lambda d: json.dumps(
            {
                **d,
                "lobes": {**d["lobes"], "phong": {**d["lobes"]["phong"], "exponent": float("nan")}},
            }
        ),
        lambda d: json.dumps({**d, "lobes": {"phong": d["lobes"]["phong"]}}),
    ],
)
def test_a_damaged_cache_entry_is_recomputed(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    kw = dict(diffuse_basis="constant", spatially_varying=False, grid=SMALL)
    first = F.fit_bsdf(_rough(), **kw)
    path = tmp_path / "fits" / f"{first.key}.json"
    path.write_text(damage(json.loads(path.read_text())))
    again = F.fit_bsdf(_rough(), **kw)
    assert not again.cached
    assert again.lobes == first.lobes
    assert json.loads(path.read_text())["key"] == first.key  # rewritten
