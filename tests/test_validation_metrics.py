"""Tests of localillum.validation.metrics: spot values, ΔE2000, ꟻLIP, the z-test."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from localillum.errors import BadInputError
from localillum.validation import metrics as V

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # colour-science notes, once, that SciPy is absent
    import colour

#: Hand-computed spot values are exact up to float64 rounding.
SPOT_RTOL = 1e-12
#: Sharma et al. (2005) print ΔE00 to 4 decimals.
SHARMA_ATOL = 5e-5
#: ΔE of a grey pair through RGB → XYZ → Lab: float64 round-off of the cube root.
GREY_ATOL = 1e-9
#: colour.sRGB_to_XYZ uses the 4-decimal IEC matrix, whose white misses D65 by ~1e-4.
IEC_MATRIX_RTOL = 1e-3
#: ΔE of images scaled together: the scale cancels up to float64 rounding.
SCALE_RTOL = 1e-9
#: Spot values printed to 10 significant digits (Šidák level, normal quantiles).
PRINTED_RTOL = 1e-9
#: Side of the synthetic images (small: ꟻLIP runs in milliseconds).
SIDE = 64
#: Per-sample variance range and sample count of the synthetic z-test render.
VAR_LO, VAR_HI, SPP = 0.01, 0.1, 16
#: Bias of the "wrong" render, in standard deviations of its pixel mean.
BIAS_SIGMA = 5.0


def _image(rng, side=SIDE, lo=0.05, hi=2.0):
    return rng.uniform(lo, hi, (side, side, 3))


def _grey(L):
    """Linear grey with CIE 1976 lightness L* (Y = ((L* + 16) / 116)³ above the knee)."""
    return np.full((1, 1, 3), ((L + 16.0) / 116.0) ** 3)


def _s_l(L_bar):
    """CIEDE2000 lightness weight S_L (Sharma et al. 2005, eq. 10)."""
    return 1.0 + 0.015 * (L_bar - 50.0) ** 2 / math.sqrt(20.0 + (L_bar - 50.0) ** 2)


# ------------------------------------------------------------------------- pixel errors

# Two pixels, three channels; per value: img, ref.
IMG = np.array([[[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]])
REF = np.array([[[1.0, 2.0, 5.0], [0.0, 0.0, 4.0]]])


def test_rmse_relmse_smape_spot_values():
    # squared errors: 0, 0, 4 (3 vs 5), 0, 0, 16 (0 vs 4)  -> mean 20/6
    assert V.rmse(IMG, REF) == pytest.approx(math.sqrt(20 / 6), rel=SPOT_RTOL)
    # relMSE terms: 0/1.01, 0/4.01, 4/25.01, 0/0.01, 0/0.01, 16/16.01
    assert V.relmse(IMG, REF) == pytest.approx((4 / 25.01 + 16 / 16.01) / 6, rel=SPOT_RTOL)
    # SMAPE terms: 0, 0, 2·2/(3+5) = 0.5, 0/0 := 0, 0/0 := 0, 2·4/(0+4) = 2
    assert V.smape(IMG, REF) == pytest.approx(2.5 / 6, rel=SPOT_RTOL)


def test_relmse_eps_and_smape_bounds():
    one, zero = np.ones((1, 1, 3)), np.zeros((1, 1, 3))
    # (1 - 0)² / (0 + ε) with ε = 0.5
    assert V.relmse(one, zero, eps=0.5) == pytest.approx(2.0, rel=SPOT_RTOL)
    # exactly one of the two is zero: the upper bound 2
    assert V.smape(one, zero) == 2.0
    assert V.smape(zero, zero) == 0.0


def test_mask_selects_pixels():
    first = np.array([[True, False]])
    second = np.array([[False, True]])
    # pixel 0: squared errors 0, 0, 4 -> mean 4/3
    assert V.rmse(IMG, REF, mask=first) == pytest.approx(math.sqrt(4 / 3), rel=SPOT_RTOL)
    # pixel 1: SMAPE terms 0, 0, 2 -> 2/3
    assert V.smape(IMG, REF, mask=second) == pytest.approx(2 / 3, rel=SPOT_RTOL)
    m = V.compute_metrics(IMG, REF, mask=first)
    assert m["rmse"] == pytest.approx(math.sqrt(4 / 3), rel=SPOT_RTOL)


@pytest.mark.parametrize(
    "mask",
    [np.ones((1, 3), bool), np.ones((1, 2), np.int32), np.zeros((1, 2), bool)],
    ids=["shape", "dtype", "empty"],
)
def test_bad_mask_rejected(mask):
    with pytest.raises(BadInputError, match="mask"):
        V.rmse(IMG, REF, mask=mask)


def test_identical_images_give_zero_and_pass(rng):
    ref = _image(rng)
    var = np.full_like(ref, VAR_LO)
    for kw in ({}, {"ref_variance": var, "spp": SPP}):
        m = V.compute_metrics(ref.copy(), ref, **kw)
        assert tuple(m) == V.METRIC_NAMES
        assert all(type(v) is float and math.isfinite(v) for v in m.values())
        assert {k: v for k, v in m.items() if k != "ztest_pass_fraction"} == dict.fromkeys(
            V.METRIC_NAMES[:-1], 0.0
        )
        assert m["ztest_pass_fraction"] == 1.0


# ------------------------------------------------------------------------- ΔE2000

# Sharma, Wu, Dalal (2005), Table 1: (L1, a1, b1), (L2, a2, b2), ΔE00.
SHARMA_2005 = [
    ((50.0, 2.6772, -79.7751), (50.0, 0.0, -82.7485), 2.0425),  # pair 1: blue, hue
    ((50.0, 3.1571, -77.2803), (50.0, 0.0, -82.7485), 2.8615),  # pair 2
    ((50.0, 0.0, 0.0), (50.0, -1.0, 2.0), 2.3669),  # pair 7: from neutral
    ((50.0, 2.49, -0.001), (50.0, -2.49, 0.0009), 7.1792),  # pair 13: hue-angle wrap
    ((50.0, 2.49, -0.001), (50.0, -2.49, 0.0011), 7.2195),  # pair 15: other side of wrap
    ((50.0, 2.5, 0.0), (73.0, 25.0, -18.0), 27.1492),  # pair 17: large difference
    ((60.2574, -34.0099, 36.2677), (60.4626, -34.1751, 39.4387), 1.2644),  # pair 25
    ((2.0776, 0.0795, -1.1350), (0.9033, -0.0636, -0.5514), 0.9082),  # pair 34: near black
]


@pytest.mark.parametrize("lab1, lab2, expected", SHARMA_2005)
def test_colour_delta_e_method_is_ciede2000(lab1, lab2, expected):
    got = float(colour.delta_E(np.array(lab1), np.array(lab2), method="CIE 2000"))
    assert got == pytest.approx(expected, abs=SHARMA_ATOL)


@pytest.mark.parametrize(
    "L1, L2",
    [
        (45.0, 55.0),  # mean L* 50: S_L = 1, ΔE00 = CIE76 |ΔL*| = 10
        (20.0, 30.0),  # mean L* 25: S_L = 1 + 0.015·625/√645
        (80.0, 95.0),  # mean L* 87.5
    ],
)
def test_delta_e_of_greys_is_lightness_difference(L1, L2):
    got = V.delta_e2000_map(_grey(L1), _grey(L2), white=1.0)[0, 0]
    assert got == pytest.approx(abs(L1 - L2) / _s_l(0.5 * (L1 + L2)), abs=GREY_ATOL)


def test_delta_e_grey_pair_at_mid_lightness_equals_cie76():
    img, ref = _grey(45.0), _grey(55.0)
    lab = [
        colour.XYZ_to_Lab(colour.sRGB_to_XYZ(x[0, 0], apply_cctf_decoding=False))
        for x in (img, ref)
    ]
    cie76 = float(colour.delta_E(lab[0], lab[1], method="CIE 1976"))
    assert V.delta_e2000_mean(img, ref, white=1.0) == pytest.approx(cie76, rel=IEC_MATRIX_RTOL)


def test_delta_e_grows_with_the_error(rng):
    ref = _image(rng)
    means = [V.delta_e2000_mean(ref * (1.0 + k), ref) for k in (0.0, 0.01, 0.05, 0.2, 0.5)]
    assert means[0] == 0.0
    assert all(b > a for a, b in zip(means, means[1:]))
    assert V.delta_e2000_p95(ref * 1.2, ref) >= V.delta_e2000_mean(ref * 1.2, ref)


def test_delta_e_is_invariant_to_a_common_scale(rng):
    ref = _image(rng)
    img = ref * rng.uniform(0.9, 1.1, ref.shape)
    base = V.delta_e2000_map(img, ref)
    np.testing.assert_allclose(V.delta_e2000_map(1e3 * img, 1e3 * ref), base, rtol=SCALE_RTOL)
    np.testing.assert_allclose(V.delta_e2000_map(1e-6 * img, 1e-6 * ref), base, rtol=SCALE_RTOL)


def test_exposure_scale_fallbacks(rng):
    ref = _image(rng)
    y = ref @ np.array(V.LUMINANCE_WEIGHTS)
    assert V.exposure_scale(ref, ref) == pytest.approx(np.percentile(y, 99.0), rel=SPOT_RTOL)
    sparse = np.zeros_like(ref)
    sparse[0, 0] = 2.0  # one lit pixel: p99 is 0, the maximum is used
    assert V.exposure_scale(sparse, sparse) == pytest.approx(2.0, rel=SPOT_RTOL)
    black = np.zeros_like(ref)
    assert V.exposure_scale(sparse, black) == pytest.approx(2.0, rel=SPOT_RTOL)
    assert V.exposure_scale(black, black) == 1.0
    assert V.exposure_scale(black, black, white=3.0) == 3.0


def test_negative_values_are_clipped(rng):
    ref = _image(rng)
    img = ref.copy()
    img[0, 0] = -1.0
    clipped = img.copy()
    clipped[0, 0] = 0.0
    np.testing.assert_array_equal(V.delta_e2000_map(img, ref), V.delta_e2000_map(clipped, ref))


# ------------------------------------------------------------------------- ꟻLIP


def test_flip_identical_is_zero(rng):
    ref = _image(rng)
    assert V.flip_mean(ref.copy(), ref) == 0.0
    black = np.zeros((8, 8, 3))
    assert V.flip_mean(black, black) == 0.0


def test_flip_grows_with_noise(rng):
    ref = _image(rng)
    noise = rng.standard_normal(ref.shape)
    means = [V.flip_mean(np.maximum(ref * (1 + s * noise), 0), ref) for s in (0.02, 0.1, 0.3)]
    assert 0.0 < means[0] < means[1] < means[2] <= 1.0


def test_flip_is_deterministic_and_works_on_8x8(rng):
    ref = _image(rng, side=8)
    img = ref * rng.uniform(0.8, 1.2, ref.shape)
    a, b = V.flip_map(img, ref), V.flip_map(img, ref)
    assert a.shape == (8, 8) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    assert np.all((a >= 0) & (a <= 1))


def test_flip_black_reference_does_not_abort(rng):
    black = np.zeros((16, 16, 3))
    lit = _image(rng, side=16)
    # flip-evaluator alone exits the process here; the fallback exposure range is the test's
    assert 0.5 < V.flip_mean(lit, black) <= 1.0
    # more than half of the reference black: ꟻLIP's median floor path
    half = lit.copy()
    half[:10] = 0.0
    assert 0.0 < V.flip_mean(half * 1.05, half) < 1.0


def test_flip_bad_parameters_raise_instead_of_exiting(rng):
    ref = _image(rng, side=8)
    with pytest.raises(BadInputError, match="tonemapper"):
        V.flip_map(ref * 1.1, ref, parameters={"tonemapper": "filmic"})
    with pytest.raises(BadInputError, match="startExposure"):
        V.flip_map(ref * 1.1, ref, parameters={"startExposure": 2.0, "stopExposure": 1.0})
    with pytest.raises(BadInputError, match="unknown"):
        V.flip_map(ref * 1.1, ref, parameters={"exposure": 1.0})


# ------------------------------------------------------------------------- z-test


def test_sidak_alpha_values():
    # n = 1: no correction
    assert V.sidak_alpha(0.01, 1) == pytest.approx(0.01, rel=SPOT_RTOL)
    # 1 − 0.99^(1/4096) = −expm1(ln 0.99 / 4096) = 2.453692266…e-6 (series: x − x²/2)
    assert V.sidak_alpha(0.01, 4096) == pytest.approx(2.4536922663e-6, rel=PRINTED_RTOL)
    # n tests at α_s have family-wise level α
    assert 1 - (1 - V.sidak_alpha(0.05, 1000)) ** 1000 == pytest.approx(0.05, rel=PRINTED_RTOL)


def test_ztest_critical_value():
    # two-sided 5 %: the familiar 1.959964; 1 %: 2.575829
    assert V.ztest_critical_value(0.05) == pytest.approx(1.959963985, rel=PRINTED_RTOL)
    assert V.ztest_critical_value(0.01) == pytest.approx(2.575829304, rel=PRINTED_RTOL)
    z = V.ztest_critical_value(V.sidak_alpha(0.01, SIDE * SIDE))
    assert math.erfc(z / math.sqrt(2)) == pytest.approx(
        V.sidak_alpha(0.01, SIDE * SIDE), rel=PRINTED_RTOL
    )


def _ztest_scene(rng):
    ref = _image(rng, lo=0.5, hi=1.5)
    var = rng.uniform(VAR_LO, VAR_HI, ref.shape)  # per-sample variance
    sigma_mean = np.sqrt(var / SPP)
    return ref, var, sigma_mean


def test_ztest_unbiased_render_passes(rng):
    ref, var, sigma_mean = _ztest_scene(rng)
    img = ref + sigma_mean * rng.standard_normal(ref.shape)
    frac = V.ztest_pass_fraction(img, ref, var, SPP)
    assert frac >= V.ZTEST_REQUIRED_PASS_FRACTION
    # the same test fed the variance of the mean
    assert V.ztest_pass_fraction(img, ref, var / SPP, SPP, variance_of_mean=True) == frac


def test_ztest_biased_render_fails(rng):
    ref, var, sigma_mean = _ztest_scene(rng)
    img = ref + BIAS_SIGMA * sigma_mean + sigma_mean * rng.standard_normal(ref.shape)
    assert V.ztest_pass_fraction(img, ref, var, SPP) < V.ZTEST_REQUIRED_PASS_FRACTION
    m = V.compute_metrics(img, ref, ref_variance=var, spp=SPP)
    assert m["ztest_pass_fraction"] < V.ZTEST_REQUIRED_PASS_FRACTION


def test_ztest_statistic_formula_and_floor():
    ref = np.zeros((1, 2, 3))
    img = np.full((1, 2, 3), 0.3)
    var = np.array([[0.09, 0.0]])  # (H, W): broadcast over channels; 0 is floored to 1e-4
    z = V.ztest_statistic(img, ref, var, 4)
    # |0.3| · √(4 / 0.09) = 2;  |0.3| · √(4 / 1e-4) = 60
    np.testing.assert_allclose(z[0, :, 0], [2.0, 60.0], rtol=SPOT_RTOL)
    # the variance of the mean: spp · var_mean is floored the same way
    z_mean = V.ztest_statistic(img, ref, var / 4, 4, variance_of_mean=True)
    np.testing.assert_allclose(z_mean, z, rtol=SPOT_RTOL)


def test_ztest_map_and_mask():
    ref = np.ones((2, 2, 3))
    img = ref.copy()
    img[0, 0, 1] += 1.0  # one channel of one pixel is far off
    var = np.full((2, 2, 3), 0.01)
    passed = V.ztest_map(img, ref, var, 1)
    assert passed.shape == (2, 2) and passed.dtype == np.bool_
    np.testing.assert_array_equal(passed, [[False, True], [True, True]])
    assert V.ztest_pass_fraction(img, ref, var, 1) == 0.75
    assert (
        V.ztest_pass_fraction(img, ref, var, 1, mask=np.array([[False, True], [True, True]])) == 1.0
    )


def test_ztest_exact_mode_for_deterministic_renders(rng):
    ref = _image(rng)
    assert V.ztest_pass_fraction(ref * (1 + 1e-6), ref) == 1.0  # float error: passes
    assert V.ztest_pass_fraction(ref * (1 + 1e-3), ref) == 0.0  # a real difference: fails
    black = np.zeros_like(ref)
    assert V.ztest_pass_fraction(black, black) == 1.0
    with pytest.raises(BadInputError, match="spp"):
        V.ztest_pass_fraction(ref, ref, np.ones_like(ref))


# ------------------------------------------------------------------------- API and inputs


def test_registry_and_directions(rng):
    ref = _image(rng, side=16)
    img = ref * 1.1
    assert tuple(V.METRICS) == V.METRIC_NAMES == V.ALL_METRICS[: len(V.METRIC_NAMES)]
    # every metric has a direction but the bias (mean_ratio), which is better closer to 1
    assert (*V.LOWER_IS_BETTER, V.BIAS_METRIC) == V.ALL_METRICS
    assert [k for k, low in V.LOWER_IS_BETTER.items() if not low] == ["ztest_pass_fraction"]
    m = V.compute_metrics(img, ref)
    for name, fn in V.METRICS.items():
        value = fn(img, ref)
        assert type(value) is float
        assert value == pytest.approx(m[name], rel=SPOT_RTOL, abs=0.0)
    with pytest.raises(TypeError):
        V.METRICS["rmse"] = V.smape  # read-only


def test_noise_floor_and_error_maps(rng):
    a = _image(rng, side=16)
    b = a * rng.uniform(0.95, 1.05, a.shape)
    floor = V.noise_floor(a, b)
    assert set(floor) == {"rmse", "delta_e2000_mean", "flip_mean"}
    assert all(type(v) is float and v > 0 for v in floor.values())
    maps = V.error_maps(a, b)
    assert set(maps) == {"delta_e", "flip"}
    assert all(m.shape == (16, 16) and np.all(np.isfinite(m)) for m in maps.values())
    metrics, maps2 = V.metrics_and_maps(a, b)
    np.testing.assert_array_equal(maps2["flip"], maps["flip"])
    assert metrics["flip_mean"] == pytest.approx(float(maps["flip"].mean()), rel=SPOT_RTOL)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("arg", ["img", "ref"])
def test_non_finite_input_is_rejected(bad, arg):
    x = np.ones((4, 4, 3))
    y = x.copy()
    y[1, 2, 0] = bad
    args = (y, x) if arg == "img" else (x, y)
    for fn in V.METRICS.values():
        with pytest.raises(BadInputError, match=f"^{arg} contains 1 non-finite"):
            fn(*args)


def test_non_finite_variance_and_bad_shapes_are_rejected():
    x = np.ones((4, 4, 3))
    var = np.ones((4, 4, 3))
    var[0, 0, 0] = np.nan
    with pytest.raises(BadInputError, match="ref_variance"):
        V.ztest_pass_fraction(x, x, var, 4)
    with pytest.raises(BadInputError, match="shape"):
        V.rmse(np.ones((4, 4, 3)), np.ones((4, 5, 3)))
    with pytest.raises(BadInputError, match=r"\(H, W, 3\)"):
        V.rmse(np.ones((4, 4)), np.ones((4, 4)))
    with pytest.raises(BadInputError, match="spp"):
        V.ztest_pass_fraction(x, x, np.ones((4, 4)), 0)
