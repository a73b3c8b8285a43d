"""Tests for :mod:`localillum.scene.plugins` (docs/design.md §3–§5).

The plugins are checked against independent NumPy implementations of the
formulas in docs/design.md §4 (float64), against Mitsuba's own ``direct``
integrator per pixel, and their samplers with Mitsuba's χ² test.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import localillum  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before drjit loads)
from localillum.errors import BadInputError
from localillum.variant import set_variant

VARIANT = os.environ.get("LOCALILLUM_TEST_VARIANT", "llvm_ad_rgb")
if not VARIANT.endswith("_ad_rgb"):  # χ² and renders need a JIT variant
    VARIANT = "llvm_ad_rgb"

ROOT = Path(__file__).resolve().parents[1]

# -- named tolerances --------------------------------------------------------
#: eval vs the float64 NumPy oracle: float32 rounding of c = r·v (or n·h)
#: is amplified by α in c^α, so the relative tolerance grows with α.
EVAL_RTOL = 1e-5
EVAL_RTOL_PER_ALPHA = 2e-7
#: Mitsuba ``direct`` vs the closed form on Mitsuba's own G-buffer (docs/design.md §5).
DIRECT_RTOL = 1e-4
#: Absolute floor for near-zero pixels, relative to the image maximum.
DIRECT_ATOL_FRACTION = 1e-6
#: Pixels this close to a discontinuity (cone edge, terminator) are not
#: compared: float32 vs float64 may put them on different sides.
EDGE_EPS = 1e-5
#: Monte Carlo checks: allowed deviation in standard errors.
MC_SIGMAS = 5.0
#: χ² test significance level (Mitsuba's own BSDF tests use 0.01).
CHI2_SIGNIFICANCE = 0.01
CHI2_SAMPLES = 500_000

K_D = (0.6, 0.4, 0.2)
K_S = (0.3, 0.35, 0.4)

P_VALUES: dict[str, float] = {}  # filled by the χ² tests, printed with -s


@pytest.fixture(scope="module", autouse=True)
def variant():
    """Run this module under a JIT variant; restore the previous one after."""
    import mitsuba as mi

    previous = mi.variant()
    name = set_variant(VARIANT)
    yield name
    if previous is not None and previous != name:
        set_variant(previous)


@pytest.fixture
def mi(variant):
    import mitsuba

    return mitsuba


@pytest.fixture
def dr(variant):
    import drjit

    return drjit


# -- NumPy / Dr.Jit conversions ---------------------------------------------


def _vec(mi, a, cls=None):
    a = np.asarray(a, np.float32).reshape(-1, 3)
    return (cls or mi.Vector3f)(a[:, 0], a[:, 1], a[:, 2])


def _np3(x) -> np.ndarray:
    return np.asarray(x.numpy(), np.float64).reshape(3, -1).T


def _np1(x) -> np.ndarray:
    return np.asarray(x.numpy(), np.float64).reshape(-1)


def _unit(rng, n) -> np.ndarray:
    x = rng.normal(size=(n, 3))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _rgb(value) -> dict:
    return {"type": "rgb", "value": list(value)}


def _bsdf(mi, plugin: str, exponent: float, k_d=K_D, k_s=K_S):
    return mi.load_dict(
        {
            "type": plugin,
            "exponent": float(exponent),
            "diffuse_reflectance": _rgb(k_d),
            "specular_reflectance": _rgb(k_s),
        }
    )


def _si(mi, dr, wi):
    wi = np.asarray(wi, np.float64).reshape(-1, 3)
    si = dr.zeros(mi.SurfaceInteraction3f, len(wi))
    si.wi = _vec(mi, wi)
    return si


# -- NumPy oracles (float64, docs/design.md §4) -----------------------------------


def np_brdf_cos(plugin, wi, wo, k_d, k_s, exponent):
    """f·cos θ_o of ``phong``/``blinnphong`` in the local frame, one-sided."""
    wi, wo = np.asarray(wi, np.float64), np.asarray(wo, np.float64)
    k_d, k_s = np.asarray(k_d, np.float64), np.asarray(k_s, np.float64)
    cos_i, cos_o = wi[:, 2], wo[:, 2]
    if plugin == "phong":
        r = wo * [-1, -1, 1]  # mirror of wo about n = z
        c = np.sum(r * wi, axis=1)
        norm = (exponent + 2) / (2 * np.pi)
    else:
        s = wi + wo
        length = np.linalg.norm(s, axis=1)
        c = np.where(length > 0, s[:, 2] / np.where(length > 0, length, 1), 0)
        norm = (exponent + 8) / (8 * np.pi)
    lobe = np.maximum(c, 0) ** exponent  # 0^0 = 1
    f = k_d / np.pi + k_s * (norm * lobe)[:, None]
    front = (cos_i > 0) & (cos_o > 0)
    return np.where(front[:, None], f * np.maximum(cos_o, 0)[:, None], 0)


def np_attenuation(d, a, b, c):
    return 1 / (a + b * d + c * d * d)


# ---------------------------------------------------------------------------
# Registration and loading
# ---------------------------------------------------------------------------


def test_register_is_idempotent(mi, variant):
    from localillum.scene import plugins

    plugins.register()
    plugins.register()
    assert variant in plugins.registered_variants()
    classes = plugins.plugin_classes()
    assert set(classes) == {"phong", "blinnphong", "attenuated_point", "attenuated_spot"}
    assert isinstance(mi.load_dict({"type": "phong"}), classes["phong"])


XML_DEFAULTS = """<scene version="3.0.0">
  <bsdf type="phong" id="p"/>
  <bsdf type="blinnphong" id="b"/>
  <emitter type="attenuated_point" id="lp"/>
  <emitter type="attenuated_spot" id="ls"/>
  <shape type="sphere"><ref id="p"/></shape>
  <shape type="sphere"><point name="center" x="3" y="0" z="0"/><ref id="b"/></shape>
</scene>"""

XML_EXPLICIT = """<scene version="3.0.0">
  <bsdf type="blinnphong" id="mat">
    <rgb name="diffuse_reflectance" value="0.6, 0.4, 0.2"/>
    <spectrum name="specular_reflectance" value="0.3"/>
    <float name="exponent" value="64"/>
    <rgb name="ambient_reflectance" value="0.1, 0.2, 0.3"/>
  </bsdf>
  <emitter type="attenuated_point" id="bulb">
    <point name="position" x="1" y="2" z="3"/>
    <rgb name="intensity" value="10, 8, 6"/>
    <float name="constant_attenuation" value="0.5"/>
    <float name="linear_attenuation" value="0.25"/>
    <float name="quadratic_attenuation" value="2"/>
    <rgb name="ambient" value="0.01, 0.02, 0.03"/>
  </emitter>
  <emitter type="attenuated_spot" id="lamp">
    <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
    <float name="intensity" value="20"/>
    <float name="cutoff_angle" value="40"/>
    <float name="exponent" value="5"/>
    <float name="constant_attenuation" value="1"/>
    <float name="linear_attenuation" value="0"/>
    <float name="quadratic_attenuation" value="0"/>
    <rgb name="ambient" value="0.5"/>
  </emitter>
  <shape type="sphere"><ref id="mat"/></shape>
</scene>"""


def _by_type(scene, plugins):
    classes = plugins.plugin_classes()
    out = {}
    for e in scene.emitters():
        for name, cls in classes.items():
            if isinstance(e, cls):
                out[name] = e
    for s in scene.shapes():
        for name, cls in classes.items():
            if isinstance(s.bsdf(), cls):
                out[name] = s.bsdf()
    return out


def test_xml_defaults_match_design(mi, dr):
    """docs/design.md §4 defaults: k_d 0.5, k_s 0.2, α 30, k_a = k_d; (a, b, c) = (0, 0, 1)."""
    from localillum.scene import plugins

    scene = mi.load_string(XML_DEFAULTS, optimize=False)
    obj = _by_type(scene, plugins)
    assert set(obj) == {"phong", "blinnphong", "attenuated_point", "attenuated_spot"}
    si = dr.zeros(mi.SurfaceInteraction3f)
    for name in ("phong", "blinnphong"):
        bsdf = obj[name]
        assert bsdf.exponent == 30.0
        assert bsdf.lobe == ("phong" if name == "phong" else "blinn-phong")
        np.testing.assert_allclose(_np3(bsdf.diffuse_reflectance.eval(si)), [[0.5] * 3])
        np.testing.assert_allclose(_np3(bsdf.specular_reflectance.eval(si)), [[0.2] * 3])
        np.testing.assert_allclose(_np3(bsdf.eval_diffuse_reflectance(si)), [[0.5] * 3])
        assert bsdf.ambient_reflectance is bsdf.diffuse_reflectance
    for name in ("attenuated_point", "attenuated_spot"):
        e = obj[name]
        assert list(e.position) == [0, 0, 0]
        assert e.intensity_rgb == (1.0, 1.0, 1.0)
        assert e.ambient_rgb == (0.0, 0.0, 0.0)
        assert (e.constant_attenuation, e.linear_attenuation, e.quadratic_attenuation) == (
            0.0,
            0.0,
            1.0,
        )
        assert e.flags() & int(mi.EmitterFlags.DeltaPosition)
    spot = obj["attenuated_spot"]
    assert spot.cutoff_angle == 180.0 and not spot.has_cone
    assert spot.exponent == 0.0
    np.testing.assert_allclose(list(spot.direction), [0, 0, 1])


def test_xml_explicit_parameters(mi, dr):
    from localillum.scene import plugins

    scene = mi.load_string(XML_EXPLICIT, optimize=False)
    obj = _by_type(scene, plugins)
    si = dr.zeros(mi.SurfaceInteraction3f)
    bsdf = obj["blinnphong"]
    assert bsdf.exponent == 64.0
    np.testing.assert_allclose(_np3(bsdf.diffuse_reflectance.eval(si)), [K_D], rtol=1e-6)
    np.testing.assert_allclose(_np3(bsdf.specular_reflectance.eval(si)), [[0.3] * 3], rtol=1e-6)
    np.testing.assert_allclose(_np3(bsdf.ambient_reflectance.eval(si)), [[0.1, 0.2, 0.3]], 1e-6)
    point = obj["attenuated_point"]
    assert list(point.position) == [1, 2, 3]
    np.testing.assert_allclose(point.intensity_rgb, (10, 8, 6))
    np.testing.assert_allclose(point.ambient_rgb, (0.01, 0.02, 0.03), rtol=1e-6)
    assert (point.constant_attenuation, point.linear_attenuation) == (0.5, 0.25)
    assert point.quadratic_attenuation == 2.0
    spot = obj["attenuated_spot"]
    np.testing.assert_allclose(list(spot.position), [0, 0, 5], atol=1e-6)
    np.testing.assert_allclose(list(spot.direction), [0, 0, -1], atol=1e-6)
    assert (spot.cutoff_angle, spot.exponent, spot.has_cone) == (40.0, 5.0, True)
    assert spot.cos_cutoff == pytest.approx(math.cos(math.radians(40)))
    np.testing.assert_allclose(spot.intensity_rgb, (20, 20, 20))
    np.testing.assert_allclose(spot.ambient_rgb, (0.5, 0.5, 0.5))
    assert (spot.constant_attenuation, spot.linear_attenuation) == (1.0, 0.0)


@pytest.mark.parametrize(
    "intensity",
    [
        '<float name="intensity" value="20"/>',
        '<rgb name="intensity" value="3, 2, 1"/>',
        # An emitter's flat spectrum is a D65-white-balanced colour in RGB variants.
        '<spectrum name="intensity" value="20"/>',
    ],
)
def test_point_intensity_as_mitsuba_point(mi, dr, intensity):
    """With (a, b, c) = (0, 0, 1) the plugin gives what Mitsuba's ``point`` gives."""
    it = dr.zeros(mi.Interaction3f)
    it.p = mi.Point3f(0.3, -0.2, 1.5)
    weights = []
    for plugin in ("point", "attenuated_point"):
        xml = f'<emitter version="3.0.0" type="{plugin}">{intensity}</emitter>'
        e = mi.load_string(xml)
        ds, w = e.sample_direction(it, mi.Point2f(0.5))
        weights.append(_np3(w))
    np.testing.assert_allclose(weights[1], weights[0], rtol=1e-6)


def test_point_accepts_to_world_translation(mi):
    e = mi.load_dict(
        {"type": "attenuated_point", "to_world": mi.ScalarTransform4f().translate([1, -2, 0.5])}
    )
    assert list(e.position) == [1, -2, 0.5]
    assert list(e.bbox().min) == [1, -2, 0.5]


def test_traverse_exposes_and_updates_parameters(mi, dr):
    bsdf = _bsdf(mi, "blinnphong", 30)
    params = mi.traverse(bsdf)
    for key in ("exponent", "diffuse_reflectance.value", "specular_reflectance.value"):
        assert key in params
    wi = np.array([[0.3, 0.1, 0.9]]) / np.linalg.norm([0.3, 0.1, 0.9])
    wo = np.array([[-0.2, 0.0, 0.8]]) / np.linalg.norm([-0.2, 0.0, 0.8])
    params["exponent"] = mi.Float(7.0)
    params.update()
    assert bsdf.exponent == 7.0
    got = _np3(bsdf.eval(mi.BSDFContext(), _si(mi, dr, wi), _vec(mi, wo)))
    np.testing.assert_allclose(got, np_brdf_cos("blinnphong", wi, wo, K_D, K_S, 7.0), rtol=1e-5)

    spot = mi.load_dict({"type": "attenuated_spot", "cutoff_angle": 30})
    params = mi.traverse(spot)
    for key in ("intensity.value", "exponent", "to_world", "quadratic_attenuation", "ambient"):
        assert key in params, key
    params["quadratic_attenuation"] = mi.Float(4.0)
    params["to_world"] = mi.AffineTransform4f(mi.ScalarTransform4f().translate([0, 0, -2]))
    params.update()
    assert spot.quadratic_attenuation == 4.0
    assert list(spot.position) == [0, 0, -2]
    it = dr.zeros(mi.Interaction3f)
    ds, w = spot.sample_direction(it, mi.Point2f(0.5))
    np.testing.assert_allclose(
        _np3(w), [[1 / 16] * 3], rtol=1e-6
    )  # d = 2, θ = 0 (origin on the axis)


# ---------------------------------------------------------------------------
# BSDF evaluation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
@pytest.mark.parametrize("exponent", [0.0, 1.0, 30.0, 500.0])
def test_eval_matches_numpy_oracle(mi, dr, plugin, exponent):
    rng = np.random.default_rng(12345)
    n = 1 << 14
    wi, wo = _unit(rng, n), _unit(rng, n)
    # Half of the pairs near the specular peak, so the lobe is exercised.
    mirror = wi[: n // 2] * ([-1, -1, 1] if plugin == "phong" else [1, 1, 1])
    axis = mirror if plugin == "phong" else np.tile([0.0, 0, 1], (n // 2, 1))
    near = axis + 0.1 * rng.normal(size=axis.shape)
    if plugin == "blinnphong":  # wo = reflection of wi about a jittered normal h
        h = near / np.linalg.norm(near, axis=1, keepdims=True)
        near = 2 * np.sum(wi[: n // 2] * h, 1)[:, None] * h - wi[: n // 2]
    wo[: n // 2] = near / np.linalg.norm(near, axis=1, keepdims=True)
    wi, wo = wi.astype(np.float32), wo.astype(np.float32)  # what the plugin sees

    bsdf = _bsdf(mi, plugin, exponent)
    ctx = mi.BSDFContext()
    si = _si(mi, dr, wi)
    got = _np3(bsdf.eval(ctx, si, _vec(mi, wo)))
    value_pdf, _ = bsdf.eval_pdf(ctx, si, _vec(mi, wo))
    ref = np_brdf_cos(plugin, wi, wo, K_D, K_S, exponent)
    rtol = EVAL_RTOL + EVAL_RTOL_PER_ALPHA * exponent
    np.testing.assert_allclose(got, ref, rtol=rtol, atol=1e-7 * ref.max())
    np.testing.assert_array_equal(_np3(value_pdf), got)
    assert np.count_nonzero(ref[:, 0]) > n // 8  # the test saw lit pairs


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
def test_eval_hand_computed(mi, dr, plugin):
    """Spot values: wi = wo = n (lobe = 1) and α = 0 (f = (k_d + k_s)/π)."""
    ctx = mi.BSDFContext()
    up = [[0.0, 0.0, 1.0]]
    k_d, k_s = 0.5, 0.25
    # Normal incidence and exitance: f = k_d/π + k_s·N(α), cos θ_o = 1.
    exponent = 10.0
    norm = (exponent + 2) / (2 * math.pi) if plugin == "phong" else (exponent + 8) / (8 * math.pi)
    bsdf = _bsdf(mi, plugin, exponent, (k_d,) * 3, (k_s,) * 3)
    got = _np3(bsdf.eval(ctx, _si(mi, dr, up), _vec(mi, up)))[0, 0]
    assert got == pytest.approx(k_d / math.pi + k_s * norm, rel=1e-6)
    # α = 0: both lobes are constant, N(0) = 1/π; cos θ_o = 0.6.
    bsdf = _bsdf(mi, plugin, 0.0, (k_d,) * 3, (k_s,) * 3)
    wo = [[0.8, 0.0, 0.6]]
    got = _np3(bsdf.eval(ctx, _si(mi, dr, [[0.0, 0.6, 0.8]]), _vec(mi, wo)))[0, 0]
    assert got == pytest.approx((k_d + k_s) / math.pi * 0.6, rel=1e-6)


def test_textured_diffuse_reflectance(mi, dr):
    """A spatially varying k_d is evaluated at the hit's uv (eval and albedo)."""
    bsdf = mi.load_dict(
        {
            "type": "blinnphong",
            "diffuse_reflectance": {
                "type": "checkerboard",
                "color0": _rgb((0.1, 0.2, 0.3)),
                "color1": _rgb((0.7, 0.6, 0.5)),
            },
            "specular_reflectance": 0.0,
        }
    )
    si = _si(mi, dr, [[0, 0, 1], [0, 0, 1]])
    si.uv = mi.Point2f([0.25, 0.75], [0.25, 0.25])  # one square of each colour
    k_d = _np3(bsdf.eval_diffuse_reflectance(si))
    np.testing.assert_allclose(np.sort(k_d[:, 0]), [0.1, 0.7], rtol=1e-6)
    got = _np3(bsdf.eval(mi.BSDFContext(), si, _vec(mi, [[0, 0.6, 0.8]] * 2)))
    np.testing.assert_allclose(got, k_d / math.pi * 0.8, rtol=1e-6)


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
def test_one_sided_and_twosided(mi, dr, plugin):
    rng = np.random.default_rng(7)
    wi, wo = _unit(rng, 4096).astype(np.float32), _unit(rng, 4096).astype(np.float32)
    ctx = mi.BSDFContext()
    bsdf = _bsdf(mi, plugin, 20)
    got = _np3(bsdf.eval(ctx, _si(mi, dr, wi), _vec(mi, wo)))
    assert np.all(got[(wi[:, 2] <= 0) | (wo[:, 2] <= 0)] == 0)
    two = mi.load_dict(
        {
            "type": "twosided",
            "bsdf": {
                "type": plugin,
                "exponent": 20.0,
                "diffuse_reflectance": _rgb(K_D),
                "specular_reflectance": _rgb(K_S),
            },
        }
    )
    flip = np.array([1, 1, -1], np.float32)
    back = (wi[:, 2] < 0) & (wo[:, 2] < 0)
    got_two = _np3(two.eval(ctx, _si(mi, dr, wi), _vec(mi, wo)))
    ref = np_brdf_cos(plugin, wi * flip, wo * flip, K_D, K_S, 20.0)
    rtol = EVAL_RTOL + EVAL_RTOL_PER_ALPHA * 20
    np.testing.assert_allclose(got_two[back], ref[back], rtol=rtol, atol=1e-9)
    front = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    np.testing.assert_array_equal(got_two[front], got[front])
    # A sampled back-side direction is on the viewer's side.
    wi_back = wi[wi[:, 2] < 0][:256]
    bs, w = two.sample(ctx, _si(mi, dr, wi_back), mi.Float(0.5), mi.Point2f(0.3, 0.6))
    assert np.all(_np3(bs.wo)[:, 2][_np3(w)[:, 0] > 0] < 0)


# ---------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------

CHI2_CASES = [
    # (plugin, α, θ_i [deg], k_d)
    ("phong", 1.0, 30.0, K_D),
    ("phong", 100.0, 60.0, K_D),
    ("phong", 1000.0, 40.0, K_D),
    ("phong", 10.0, 85.0, K_D),  # grazing view
    ("phong", 0.0, 45.0, (0.0, 0.0, 0.0)),  # the lobe floor covers the whole hemisphere
    ("blinnphong", 1.0, 30.0, K_D),
    ("blinnphong", 100.0, 60.0, K_D),
    ("blinnphong", 1000.0, 40.0, K_D),
    ("blinnphong", 10.0, 85.0, K_D),
    ("blinnphong", 0.0, 45.0, (0.0, 0.0, 0.0)),
]


@pytest.mark.parametrize("plugin,exponent,theta_i,k_d", CHI2_CASES)
def test_sampling_chi2(mi, plugin, exponent, theta_i, k_d):
    from mitsuba.chi2 import BSDFAdapter, ChiSquareTest, SphericalDomain

    t = math.radians(theta_i)
    wi = [math.sin(t), 0.0, math.cos(t)]
    extra = {
        "type": plugin,
        "exponent": exponent,
        "diffuse_reflectance": _rgb(k_d),
        "specular_reflectance": _rgb(K_S),
    }
    sample_func, pdf_func = BSDFAdapter(plugin, extra, wi=wi)
    chi2 = ChiSquareTest(
        domain=SphericalDomain(),
        sample_func=sample_func,
        pdf_func=pdf_func,
        sample_dim=3,
        sample_count=CHI2_SAMPLES,
        res=101,
        ires=8,
        seed=3,
    )
    ok = chi2.run(CHI2_SIGNIFICANCE)
    label = f"{plugin} α={exponent:g} θi={theta_i:g}° k_d={k_d[0]:g}"
    P_VALUES[label] = chi2.p_value
    print(f"χ² {label}: p = {chi2.p_value:.4g}")
    assert ok, chi2.messages


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
def test_components_can_be_selected(mi, dr, plugin):
    """BSDFContext.component 0 is the diffuse term, 1 the specular lobe."""
    rng = np.random.default_rng(3)
    wi, wo = _unit(rng, 1024), _unit(rng, 1024)
    wi[:, 2], wo[:, 2] = np.abs(wi[:, 2]), np.abs(wo[:, 2])
    bsdf = _bsdf(mi, plugin, 15)
    si = _si(mi, dr, wi)
    ref_d = np_brdf_cos(plugin, wi, wo, K_D, (0, 0, 0), 15)
    ref_s = np_brdf_cos(plugin, wi, wo, (0, 0, 0), K_S, 15)
    for component, ref, flag in [
        (0, ref_d, mi.BSDFFlags.DiffuseReflection),
        (1, ref_s, mi.BSDFFlags.GlossyReflection),
    ]:
        ctx = mi.BSDFContext()
        ctx.component = component
        got = _np3(bsdf.eval(ctx, si, _vec(mi, wo)))
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-9)
        u1, u2, u3 = _uniform(mi, rng, len(wi), 3)
        bs, w = bsdf.sample(ctx, si, u1, mi.Point2f(u2, u3))
        sampled = np.broadcast_to(_np1(mi.Float(bs.sampled_type)), len(wi))[_np3(w)[:, 0] > 0]
        assert len(sampled) > 0
        assert np.all(sampled == int(flag))


def _uniform(mi, rng, n, dim):
    return [mi.Float(rng.random(n).astype(np.float32)) for _ in range(dim)]


def _mean_se(x):
    x = np.asarray(x, np.float64)
    return x.mean(axis=0), x.std(axis=0, ddof=1) / math.sqrt(len(x))


ALBEDO_CASES = [
    # (α, θ_i [deg], k_d, BSDFContext.component: None = both)
    (1.0, 20.0, K_D, None),
    (100.0, 55.0, K_D, None),
    (0.0, 40.0, (0.0, 0.0, 0.0), None),  # α = 0 Phong lobe extends beyond the cap around r
    (0.0, 40.0, K_D, 1),  # the specular component alone
]


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
@pytest.mark.parametrize("exponent,theta_i,k_d,component", ALBEDO_CASES)
def test_albedo_and_pdf_normalization(mi, dr, plugin, exponent, theta_i, k_d, component):
    """E[weight] = ∫ f cos dω; ∫ pdf over the sphere <= 1 and = P(sample is valid)."""
    rng = np.random.default_rng(99)
    n = 1 << 18
    t = math.radians(theta_i)
    wi = np.tile([math.sin(t), 0.0, math.cos(t)], (n, 1))
    bsdf = _bsdf(mi, plugin, exponent, k_d=k_d)
    ctx = mi.BSDFContext()
    if component is not None:
        ctx.component = component
    si = _si(mi, dr, wi)

    u1, u2, u3 = _uniform(mi, rng, n, 3)
    bs, weight = bsdf.sample(ctx, si, u1, mi.Point2f(u2, u3))
    w = _np3(weight)
    # Consistency with pdf(): the sample's pdf is the mixture pdf at bs.wo.
    pdf_at = _np1(bsdf.pdf(ctx, si, bs.wo))
    np.testing.assert_allclose(_np1(bs.pdf), pdf_at, rtol=1e-5, atol=0)
    value_at = _np3(bsdf.eval(ctx, si, bs.wo))
    ok = pdf_at > 0
    np.testing.assert_allclose(w[ok], value_at[ok] / pdf_at[ok, None], rtol=1e-5)
    assert np.all(w[~ok] == 0)

    # Reference albedo by uniform hemisphere sampling (pdf 1/2π).
    v1, v2 = _uniform(mi, rng, n, 2)
    wo_u = mi.warp.square_to_uniform_hemisphere(mi.Point2f(v1, v2))
    ref = _np3(bsdf.eval(ctx, si, wo_u)) * (2 * math.pi)
    m_w, se_w = _mean_se(w)
    m_r, se_r = _mean_se(ref)
    assert np.all(np.abs(m_w - m_r) <= MC_SIGMAS * np.hypot(se_w, se_r)), (m_w, m_r)

    # ∫ pdf over the sphere (uniform sphere sampling, pdf 1/4π).
    wo_s = mi.warp.square_to_uniform_sphere(mi.Point2f(*_uniform(mi, rng, n, 2)))
    mass, se_mass = _mean_se(_np1(bsdf.pdf(ctx, si, wo_s)) * (4 * math.pi))
    assert mass <= 1 + MC_SIGMAS * se_mass
    valid = np.mean(w[:, 0] > 0)
    se_valid = math.sqrt(valid * (1 - valid) / n)
    assert abs(mass - valid) <= MC_SIGMAS * math.hypot(se_mass, se_valid), (mass, valid)


@pytest.mark.parametrize("plugin", ["phong", "blinnphong"])
@pytest.mark.parametrize("exponent", [0.0, 1e4])
def test_edge_cases_are_finite(mi, dr, plugin, exponent):
    """α = 0, α = 10⁴, grazing wi, wo = −wi (|l + v| = 0), mirror directions."""
    g = 1e-4
    wis = np.array(
        [
            [0, 0, 1],
            [math.sqrt(1 - g * g), 0, g],  # grazing
            [1, 0, 0],  # on the horizon
            [0.6, 0, 0.8],
            [0, 0.6, -0.8],  # below
        ]
    )
    wi_list, wo_list = [], []
    for wi in wis:
        for wo in (-wi, wi * [-1, -1, 1], wi, np.array([0, 0, 1.0]), np.array([-0.6, 0.0, 0.8])):
            wi_list.append(wi)
            wo_list.append(wo)
    wi, wo = np.array(wi_list), np.array(wo_list)
    bsdf = _bsdf(mi, plugin, exponent)
    ctx = mi.BSDFContext()
    si = _si(mi, dr, wi)
    value = _np3(bsdf.eval(ctx, si, _vec(mi, wo)))
    pdf = _np1(bsdf.pdf(ctx, si, _vec(mi, wo)))
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(pdf))
    assert np.all(value >= 0) and np.all(pdf >= 0)
    assert np.all(value[wo[:, 2] == -wi[:, 2]] == 0)  # wo = −wi is below the horizon
    for u in ([0.0, 0.0, 0.0], [0.05, 0.999, 0.5], [0.95, 0.0, 0.25], [0.5, 0.5, 0.5]):
        n = len(wi)
        bs, w = bsdf.sample(
            ctx, si, mi.Float([u[0]] * n), mi.Point2f(mi.Float([u[1]] * n), mi.Float([u[2]] * n))
        )
        assert np.all(np.isfinite(_np3(w))) and np.all(np.isfinite(_np1(bs.pdf)))
        assert np.all(np.isfinite(_np3(bs.wo)))
    # α = 10⁴ exactly at the peak: f = k_d/π + k_s·N(α) is large but finite.
    if exponent == 1e4:
        norm = (
            (exponent + 2) / (2 * math.pi) if plugin == "phong" else (exponent + 8) / (8 * math.pi)
        )
        got = _np3(bsdf.eval(ctx, _si(mi, dr, [[0, 0, 1]]), _vec(mi, [[0, 0, 1]])))[0]
        np.testing.assert_allclose(got, np.array(K_D) / math.pi + np.array(K_S) * norm, rtol=1e-2)


# ---------------------------------------------------------------------------
# Emitters
# ---------------------------------------------------------------------------


def test_emitter_hand_computed(mi, dr):
    """Weights of sample_direction, computed by hand."""
    # Point: I = 10 at distance 2, (a, b, c) = (1, 0.5, 0.25): 10 / (1 + 1 + 1).
    point = mi.load_dict(
        {
            "type": "attenuated_point",
            "position": [0, 0, 2],
            "intensity": 10.0,
            "constant_attenuation": 1.0,
            "linear_attenuation": 0.5,
            "quadratic_attenuation": 0.25,
        }
    )
    it = dr.zeros(mi.Interaction3f)
    ds, w = point.sample_direction(it, mi.Point2f(0.5))
    np.testing.assert_allclose(_np3(w), [[10 / 3] * 3], rtol=1e-6)
    assert _np1(ds.pdf)[0] == 1 and bool(ds.delta[0])
    np.testing.assert_allclose(_np3(ds.d), [[0, 0, 1]])
    assert _np1(ds.dist)[0] == 2
    np.testing.assert_allclose(_np3(ds.p), [[0, 0, 2]])
    assert _np1(point.pdf_direction(it, ds))[0] == 0
    assert np.all(_np3(point.eval(dr.zeros(mi.SurfaceInteraction3f))) == 0)
    np.testing.assert_allclose(_np3(point.eval_direction(it, ds)), _np3(w))

    # Spot at the origin along +z, cutoff 40°, exponent 5, inverse square.
    spot = mi.load_dict(
        {"type": "attenuated_spot", "intensity": 4.0, "cutoff_angle": 40.0, "exponent": 5.0}
    )
    rows = [
        (0.0, 4.0 / 4),  # on the axis, d = 2: I/d²
        (30.0, 4.0 / 4 * math.cos(math.radians(30)) ** 5),  # inside the cone
        (50.0, 0.0),  # outside the cutoff
    ]
    for theta, expected in rows:
        t = math.radians(theta)
        it = dr.zeros(mi.Interaction3f)
        it.p = mi.Point3f(2 * math.sin(t), 0, 2 * math.cos(t))
        _, w = spot.sample_direction(it, mi.Point2f(0.5))
        assert _np3(w)[0, 0] == pytest.approx(expected, rel=1e-5, abs=1e-9), theta
    # Cutoff 180°: no cone, s = 1 even behind the light (OpenGL).
    wide = mi.load_dict({"type": "attenuated_spot", "exponent": 5.0})
    it = dr.zeros(mi.Interaction3f)
    it.p = mi.Point3f(0, 0, -2)
    _, w = wide.sample_direction(it, mi.Point2f(0.5))
    assert _np3(w)[0, 0] == pytest.approx(0.25, rel=1e-6)


def test_emitter_sample_ray_and_position(mi, dr):
    spot = mi.load_dict(
        {
            "type": "attenuated_spot",
            "to_world": mi.ScalarTransform4f().look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]),
            "cutoff_angle": 30.0,
            "exponent": 2.0,
        }
    )
    rng = np.random.default_rng(5)
    n = 4096
    u = _uniform(mi, rng, n, 5)
    ray, w = spot.sample_ray(mi.Float(0), u[0], mi.Point2f(u[1], u[2]), mi.Point2f(u[3], u[4]))
    d = _np3(ray.d)
    np.testing.assert_allclose(_np3(ray.o), [[0, 0, 3]], atol=1e-6)  # width 1: broadcast
    assert np.all(-d[:, 2] >= math.cos(math.radians(30)) - 1e-6)  # inside the cone
    # E[weight] = ∫ s(θ) dω = 2π (1 − cos^{e+1} θ_c)/(e + 1) for intensity 1.
    expected = 2 * math.pi * (1 - math.cos(math.radians(30)) ** 3) / 3
    m, se = _mean_se(_np3(w)[:, 0])
    assert abs(m - expected) <= MC_SIGMAS * se + 1e-6
    ps, pw = spot.sample_position(mi.Float(0), mi.Point2f(0.5))
    np.testing.assert_allclose(_np3(ps.p), [[0, 0, 3]], atol=1e-6)
    assert bool(ps.delta[0])
    box = spot.bbox()
    np.testing.assert_allclose(list(box.min), [0, 0, 3], atol=1e-6)


# ---------------------------------------------------------------------------
# Mitsuba `direct` vs the closed form on Mitsuba's G-buffer
# ---------------------------------------------------------------------------

WIDTH, HEIGHT = 80, 60
EYE = (0.0, 0.3, 4.0)

LIGHTS = {
    "point": {
        "type": "attenuated_point",
        "position": [1.5, 1.0, 2.5],
        "intensity": _rgb((8.0, 6.0, 4.0)),
        "constant_attenuation": 0.5,
        "linear_attenuation": 0.25,
        "quadratic_attenuation": 0.75,
    },
    "spot": {
        "type": "attenuated_spot",
        "origin": [0.8, 1.2, 2.6],
        "target": [1.2, 0.3, 0.0],  # off-centre: the cone's edge crosses the sphere
        "intensity": _rgb((20.0, 16.0, 12.0)),
        "cutoff_angle": 40.0,
        "exponent": 5.0,
        "constant_attenuation": 0.2,
        "linear_attenuation": 0.1,
        "quadratic_attenuation": 1.0,
    },
}
MATERIALS = {"blinnphong": 40.0, "phong": 25.0}


def _direct_scene(mi, light_name, plugin):
    T = mi.ScalarTransform4f
    light = dict(LIGHTS[light_name])
    if light["type"] == "attenuated_spot":
        light["to_world"] = T().look_at(light.pop("origin"), light.pop("target"), [0, 1, 0])
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "direct", "hide_emitters": True},
            "sensor": {
                "type": "perspective",
                "fov": 45,
                "to_world": T().look_at(EYE, [0, 0, 0], [0, 1, 0]),
                "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                "film": {
                    "type": "hdrfilm",
                    "width": WIDTH,
                    "height": HEIGHT,
                    "rfilter": {"type": "box"},
                },
            },
            "shape": {
                "type": "sphere",
                "bsdf": {
                    "type": plugin,
                    "exponent": MATERIALS[plugin],
                    "diffuse_reflectance": _rgb(K_D),
                    "specular_reflectance": _rgb(K_S),
                },
            },
            "light": light,
        }
    )


def _gbuffer(mi, dr, scene):
    """Pixel-centre primary rays traced with Mitsuba: p, shading n, v, valid."""
    sensor = scene.sensors()[0]
    x, y = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    pos = mi.Point2f(
        mi.Float(((x.ravel() + 0.5) / WIDTH).astype(np.float32)),
        mi.Float(((y.ravel() + 0.5) / HEIGHT).astype(np.float32)),
    )
    ray, _ = sensor.sample_ray(mi.Float(0), mi.Float(0.5), pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    return _np3(si.p), _np3(si.sh_frame.n), -_np3(ray.d), _np1(mi.Float(si.is_valid())) > 0


def _closed_form(light_name, plugin, p, n, v):
    """docs/design.md §5 energy normalization, delta light, float64."""
    cfg = LIGHTS[light_name]
    origin = np.array(cfg["position"] if "position" in cfg else cfg["origin"], np.float64)
    delta = origin - p
    d = np.linalg.norm(delta, axis=1)
    l = delta / d[:, None]
    I = np.array(cfg["intensity"]["value"], np.float64)
    E = (
        I
        * np_attenuation(
            d, cfg["constant_attenuation"], cfg["linear_attenuation"], cfg["quadratic_attenuation"]
        )[:, None]
    )
    edge = np.zeros(len(p), bool)
    if light_name == "spot":
        axis = np.array(cfg["target"]) - origin
        axis /= np.linalg.norm(axis)
        cos_t = np.sum(-l * axis, axis=1)
        cos_c = math.cos(math.radians(cfg["cutoff_angle"]))
        s = np.where(cos_t >= cos_c, np.maximum(cos_t, 0) ** cfg["exponent"], 0)
        E = E * s[:, None]
        edge |= np.abs(cos_t - cos_c) < EDGE_EPS
    exponent = MATERIALS[plugin]
    cos_o, cos_i = np.sum(n * l, 1), np.sum(n * v, 1)
    if plugin == "phong":
        r = 2 * cos_o[:, None] * n - l
        c = np.sum(r * v, 1)
        norm = (exponent + 2) / (2 * np.pi)
    else:
        h = (l + v) / np.linalg.norm(l + v, axis=1, keepdims=True)
        c = np.sum(n * h, 1)
        norm = (exponent + 8) / (8 * np.pi)
    f = np.array(K_D) / np.pi + np.array(K_S) * (norm * np.maximum(c, 0) ** exponent)[:, None]
    lit = (cos_o > 0) & (cos_i > 0)
    edge |= np.abs(cos_o) < EDGE_EPS
    return np.where(lit[:, None], f * cos_o[:, None] * E, 0), edge, lit


DIRECT_ERRORS: dict[str, float] = {}


@pytest.mark.parametrize("plugin", ["blinnphong", "phong"])
@pytest.mark.parametrize("light_name", ["point", "spot"])
def test_direct_matches_closed_form(mi, dr, light_name, plugin):
    scene = _direct_scene(mi, light_name, plugin)
    image = np.array(mi.render(scene, spp=1, seed=0), np.float64)
    again = np.array(mi.render(scene, spp=1, seed=17), np.float64)
    np.testing.assert_array_equal(image, again)  # delta light, pixel centres: deterministic

    p, n, v, valid = _gbuffer(mi, dr, scene)
    with np.errstate(invalid="ignore", divide="ignore"):  # missed pixels have no p
        ref, edge, lit = _closed_form(light_name, plugin, p, n, v)
    ref[~valid] = 0
    edge &= valid
    got = image[..., :3].reshape(-1, 3)
    compare = ~edge
    atol = DIRECT_ATOL_FRACTION * ref.max()
    err = np.abs(got - ref)[compare]
    rel = err / np.maximum(np.abs(ref[compare]), atol / DIRECT_RTOL)
    DIRECT_ERRORS[f"{light_name}/{plugin}"] = float(rel.max())
    print(
        f"direct {light_name}/{plugin}: max rel err {rel.max():.3g}, "
        f"{np.count_nonzero(ref[:, 0] > 0)} lit px, {np.count_nonzero(edge)} edge px skipped"
    )
    assert np.count_nonzero(ref[:, 0] > 0) > WIDTH * HEIGHT // 10  # the light hits the sphere
    if light_name == "spot":  # facing the light but outside the cone: both are tested
        assert np.count_nonzero(valid & lit & (ref[:, 0] == 0)) > 100
    np.testing.assert_allclose(got[compare], ref[compare], rtol=DIRECT_RTOL, atol=atol)
    assert np.all(got[~valid] == 0)


# ---------------------------------------------------------------------------
# Bad parameters
# ---------------------------------------------------------------------------

BAD = [
    # (scene dict, words the message must contain)
    ({"type": "attenuated_point", "intensity": float("nan")}, ["intensity", "nan"]),
    ({"type": "attenuated_point", "linear_attenuation": -1.0}, ["linear_attenuation", "-1"]),
    ({"type": "attenuated_spot", "cutoff_angle": 120.0}, ["cutoff_angle", "120"]),
    (
        {
            "type": "attenuated_spot",
            "constant_attenuation": 0.0,
            "linear_attenuation": 0.0,
            "quadratic_attenuation": 0.0,
        },
        ["attenuation", "(0, 0, 0)"],
    ),
    ({"type": "attenuated_spot", "exponent": -1.0}, ["exponent", "-1"]),
    ({"type": "blinnphong", "exponent": -1.0}, ["exponent", "-1"]),
    ({"type": "phong", "exponent": float("inf")}, ["exponent", "inf"]),
    ({"type": "phong", "diffuse_reflectance": _rgb((0.5, -0.1, 0.2))}, ["diffuse_reflectance"]),
    ({"type": "attenuated_point", "intensity": _rgb((1, -2, 1))}, ["intensity", "-2"]),
    ({"type": "attenuated_spot", "cutoff_angle": float("nan")}, ["cutoff_angle", "nan"]),
]


@pytest.mark.parametrize("params,words", BAD, ids=[f"{b[0]['type']}-{b[1][0]}" for b in BAD])
def test_bad_parameters_are_rejected(mi, params, words):
    from localillum.scene.plugins import unwrap_plugin_error

    with pytest.raises(Exception) as info:  # Mitsuba wraps it in a RuntimeError
        mi.load_dict(params)
    text = str(info.value)
    for word in [params["type"], *words]:
        assert word in text, (word, text)
    err = unwrap_plugin_error(info.value)
    assert isinstance(err, BadInputError)
    assert "\n" not in str(err) and "Traceback" not in str(err)
    for word in [params["type"], *words]:
        assert word in str(err), (word, str(err))


def test_bad_parameter_in_xml_names_the_object(mi):
    from localillum.scene.plugins import unwrap_plugin_error

    xml = """<scene version="3.0.0">
      <emitter type="attenuated_spot" id="lamp"><float name="cutoff_angle" value="120"/></emitter>
    </scene>"""
    with pytest.raises(Exception) as info:
        mi.load_string(xml)
    err = unwrap_plugin_error(info.value)
    assert "attenuated_spot 'lamp'" in str(err) and "120" in str(err)


def test_other_variant_registers_in_subprocess():
    """register() works in scalar_rgb too (checked in a fresh process)."""
    code = """
import json, localillum
from localillum.variant import set_variant
set_variant("scalar_rgb", plugins_only=True)
import drjit as dr, mitsuba as mi
from localillum.scene import plugins
plugins.register()
b = mi.load_dict({"type": "blinnphong", "exponent": 10.0})
si = dr.zeros(mi.SurfaceInteraction3f); si.wi = mi.Vector3f(0, 0, 1)
ctx = mi.BSDFContext()
value = b.eval(ctx, si, mi.Vector3f(0, 0, 1))[0]
bs, w = b.sample(ctx, si, 0.5, mi.Point2f(0.3, 0.7))
e = mi.load_dict({"type": "attenuated_spot", "intensity": 4.0, "cutoff_angle": 40.0})
it = dr.zeros(mi.Interaction3f); it.p = mi.Point3f(0, 0, 2)
ds, we = e.sample_direction(it, mi.Point2f(0.5))
print(json.dumps({"value": value, "w": w[0], "pdf": bs.pdf, "spot": we[0],
                  "variants": list(plugins.registered_variants())}))
"""
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["value"] == pytest.approx(0.5 / math.pi + 0.2 * 18 / (8 * math.pi), rel=1e-5)
    assert math.isfinite(res["w"]) and res["pdf"] > 0
    assert res["spot"] == pytest.approx(1.0, rel=1e-6)
    assert res["variants"] == ["scalar_rgb"]
