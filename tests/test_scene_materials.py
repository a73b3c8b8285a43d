"""The local-model material of a shape: validated on construction; every
parameter of every BSDF read under Mitsuba 3.9's names (changing it changes
the local model or is a recorded approximation); mapped, fitted and auto."""

from __future__ import annotations

import math
import re
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from localillum.errors import BadInputError
from localillum.scene import materials as M
from localillum.scene.materials import ShapeMaterial, fitted_material, plugin_name, shape_material

#: a small direction grid: fast fits (tests/test_scene_fit.py checks the solver)
SMALL = (16, 1, 8, 8)
SMALL_ANISO = (12, 4, 6, 6)
#: two local models differ when a value moves by more than this (relative)
CHANGED_RTOL = 1e-4


def material(**kw) -> ShapeMaterial:
    args = dict(
        shape_id="ball",
        bsdf_id="red",
        bsdf_type="blinnphong",
        lobe="blinn-phong",
        k_s=[0.2] * 3,
        exponent=30.0,
        two_sided=False,
        mapped_from="exact (plugin)",
    )
    return ShapeMaterial(**{**args, **kw})


BAD = [
    # (kwargs, words the message must contain)
    (dict(exponent=-1), ["ball", "red", "exponent", "-1"]),
    (dict(exponent=math.nan), ["exponent", "nan"]),
    (dict(exponent=math.inf), ["exponent", "inf"]),
    (dict(k_s=[0.5, math.nan, 0.5]), ["specular_reflectance", "nan"]),
    (dict(k_s=-0.1), ["specular_reflectance", "-0.1"]),
    (dict(lobe="cook-torrance"), ["lobe", "cook-torrance"]),
    (dict(kd_scale=[1, -1, 1]), ["diffuse scale", "-1"]),
    (dict(kd_offset=math.nan), ["diffuse offset", "nan"]),
]


@pytest.mark.parametrize("kwargs,words", BAD)
def test_bad_parameters_are_rejected_with_a_clear_message(kwargs, words):
    with pytest.raises(BadInputError) as e:
        material(**kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_extreme_but_valid_values_are_accepted():
    assert material(exponent=0).exponent == 0 and material(exponent=1e4).exponent == 1e4
    assert material(k_s=0).has_specular is False
    assert material(k_s=[0, 0, 0.1]).has_specular is True
    assert material(kd_scale=0).kd_zero and not material().kd_zero


# ----------------------------------------------------------------- helpers


def _shape():
    return mi.load_dict({"type": "rectangle", "id": "probe"})


def mapped(spec: dict) -> ShapeMaterial:
    return shape_material("test.xml", _shape(), mi.load_dict(spec))


def fitted(spec: dict) -> ShapeMaterial:
    m = mapped(spec)
    grid = SMALL_ANISO if M._anisotropic(m.bsdf) else SMALL
    return fitted_material("test.xml", m, use_cache=False, grid=grid)


def signature(m: ShapeMaterial) -> np.ndarray:
    """What the renderer uses: k_d at a point (scale·texture + offset), k_s, α,
    lobe, sides."""
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    si.uv = mi.Point2f(0.3, 0.6)
    t = np.asarray(m.bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)
    t = np.broadcast_to(t if t.size != 1 else np.full(3, t[0]), 3)[:3]
    k_d = np.where(m.kd_scale > 0, m.kd_scale * t, 0) + m.kd_offset
    return np.concatenate([k_d, m.k_s, [m.exponent, m.lobe == "phong", m.two_sided]])


def changed(a: ShapeMaterial, b: ShapeMaterial) -> bool:
    sa, sb = signature(a), signature(b)
    return not np.allclose(sa, sb, rtol=CHANGED_RTOL, atol=1e-7)


def names(m: ShapeMaterial, param: str) -> bool:
    """The approximations of ``m`` name ``param`` (as a word)."""
    return re.search(rf"\b{re.escape(param)}\b", " ".join(m.approximations)) is not None


RGB = lambda *v: {"type": "rgb", "value": list(v)}  # noqa: E731
CHECKER = {"type": "checkerboard", "color0": 0.1, "color1": 0.3}

# ----------------------------------------------------------------- the Found bullet


def test_roughconductor_roughness_is_read_under_mitsubas_names():
    # Mitsuba 3.9 traverses it as exponent.value: the base commit looked for
    # "alpha" and silently used α_b = 0.1 (α = 198) whatever the scene said
    walter = lambda a: 2 / a**2 - 2  # noqa: E731
    assert mapped({"type": "roughconductor", "alpha": 0.3}).exponent == pytest.approx(walter(0.3))
    assert mapped({"type": "roughconductor", "alpha": 0.05}).exponent == pytest.approx(walter(0.05))
    aniso = mapped({"type": "roughconductor", "alpha_u": 0.1, "alpha_v": 0.4})
    assert aniso.exponent == pytest.approx(walter(0.2))
    assert names(aniso, "alpha_u") and names(aniso, "alpha_v")
    tex = mapped({"type": "roughconductor", "alpha": CHECKER})
    assert tex.exponent == pytest.approx(walter(0.2))  # the checkerboard's mean
    assert names(tex, "alpha")


def test_roughplastic_nonlinear_and_distribution_are_not_silently_ignored():
    lin = mapped({"type": "roughplastic", "nonlinear": False})
    nl = mapped({"type": "roughplastic", "nonlinear": True})
    assert names(nl, "nonlinear") and "k_d/(1 − k_d·F_dr)" in " ".join(nl.approximations)
    assert changed(
        fitted({"type": "roughplastic", "nonlinear": False}),
        fitted({"type": "roughplastic", "nonlinear": True}),
    )
    ggx = mapped({"type": "roughplastic", "distribution": "ggx"})
    assert names(ggx, "distribution") and "ggx" in " ".join(ggx.approximations)
    assert names(lin, "nonlinear")


# ----------------------------------------------------------------- every parameter


#: (base BSDF, parameter, another value): under the hand rule each change
#: changes the local model or is named among the approximations
MAPPED_PARAMS = [
    ({"type": "diffuse"}, "reflectance", RGB(0.2, 0.3, 0.4)),
    ({"type": "roughplastic"}, "diffuse_reflectance", RGB(0.1, 0.2, 0.3)),
    ({"type": "roughplastic"}, "specular_reflectance", 0.5),
    ({"type": "roughplastic"}, "alpha", 0.3),
    ({"type": "roughplastic"}, "int_ior", 1.8),
    ({"type": "roughplastic"}, "ext_ior", 1.2),
    ({"type": "roughplastic"}, "distribution", "ggx"),
    ({"type": "roughplastic"}, "nonlinear", True),
    ({"type": "plastic"}, "diffuse_reflectance", RGB(0.1, 0.2, 0.3)),
    ({"type": "plastic"}, "specular_reflectance", 0.5),
    ({"type": "plastic"}, "int_ior", 1.8),
    ({"type": "plastic"}, "ext_ior", 1.2),
    ({"type": "plastic"}, "nonlinear", True),
    ({"type": "roughconductor"}, "alpha", 0.3),
    ({"type": "roughconductor"}, "alpha_u", None),  # alpha_u / alpha_v replace alpha
    ({"type": "roughconductor"}, "material", "Cu"),
    ({"type": "roughconductor"}, "eta", RGB(0.2, 0.9, 1.1)),
    ({"type": "roughconductor", "eta": 0.5}, "k", RGB(3.0, 2.5, 2.0)),  # η = 0: F0 = 1 for any k
    ({"type": "roughconductor"}, "specular_reflectance", 0.5),
    ({"type": "roughconductor"}, "distribution", "ggx"),
    ({"type": "conductor"}, "eta", RGB(0.2, 0.9, 1.1)),
    ({"type": "conductor"}, "k", RGB(3.0, 2.5, 2.0)),
    ({"type": "conductor"}, "material", "Cu"),
    ({"type": "conductor"}, "specular_reflectance", 0.5),
    ({"type": "dielectric"}, "int_ior", 1.8),
    ({"type": "dielectric"}, "ext_ior", 1.2),
    ({"type": "dielectric"}, "specular_reflectance", 0.5),
    ({"type": "dielectric"}, "specular_transmittance", 0.5),
    ({"type": "thindielectric"}, "int_ior", 1.8),
    ({"type": "thindielectric"}, "specular_transmittance", 0.5),
]


def _with(base: dict, param: str, value) -> dict:
    if param == "alpha_u":
        return {**base, "alpha_u": 0.05, "alpha_v": 0.3}
    return {**base, param: value}


def _id(p):
    return f"{p[0]['type']}-{p[1]}"


@pytest.mark.parametrize("base,param,value", MAPPED_PARAMS, ids=map(_id, MAPPED_PARAMS))
def test_every_mapped_parameter_changes_the_model_or_is_a_recorded_approximation(
    base, param, value
):
    a, b = mapped(base), mapped(_with(base, param, value))
    assert changed(a, b) or names(b, param), (param, a.mapped_from, b.approximations)


#: coloured, with a clearcoat and sheen (so clearcoat_gloss, spec_tint, sheen_tint act)
PRINCIPLED = {
    "type": "principled",
    "base_color": RGB(0.7, 0.3, 0.1),
    "clearcoat": 0.3,
    "sheen": 0.3,
}
#: spec_trans > 0: principledthin's specular reflection is weighted by it (eta, spec_tint act)
PRINCIPLED_THIN = {
    "type": "principledthin",
    "base_color": RGB(0.7, 0.3, 0.1),
    "sheen": 0.5,
    "spec_trans": 0.5,
}
BLEND = {
    "type": "blendbsdf",
    "weight": 0.3,
    "a": {"type": "diffuse"},
    "b": {"type": "roughconductor"},
}

#: (base BSDF, parameter, another value): each changes Mitsuba's eval, so it must change the fit
FITTED_PARAMS = [
    *[(b, p, v) for b, p, v in MAPPED_PARAMS if b["type"] in ("roughplastic", "roughconductor")],
    ({"type": "plastic"}, "diffuse_reflectance", RGB(0.1, 0.2, 0.3)),
    ({"type": "plastic"}, "int_ior", 1.8),
    ({"type": "plastic"}, "nonlinear", True),
    *[
        (PRINCIPLED, p, v)
        for p, v in [
            ("base_color", RGB(0.2, 0.5, 0.7)),
            ("roughness", 0.2),
            ("metallic", 0.6),
            ("specular", 0.9),
            ("spec_tint", 0.8),
            ("anisotropic", 0.7),
            ("sheen", 0.9),
            ("sheen_tint", 0.9),
            ("clearcoat", 0.9),
            ("clearcoat_gloss", 0.1),
            ("spec_trans", 0.5),
            ("flatness", 0.8),
        ]
    ],
    *[
        (PRINCIPLED_THIN, p, v)
        for p, v in [
            ("base_color", RGB(0.2, 0.5, 0.7)),
            ("roughness", 0.2),
            ("eta", 1.9),
            ("spec_tint", 0.8),
            ("anisotropic", 0.7),
            ("sheen", 0.9),
            ("sheen_tint", 0.9),
            ("spec_trans", 0.9),
            ("diff_trans", 0.5),
            ("flatness", 0.8),
        ]
    ],
    ({"type": "roughdielectric"}, "alpha", 0.3),
    ({"type": "roughdielectric"}, "int_ior", 1.8),
    ({"type": "roughdielectric"}, "distribution", "ggx"),
    (BLEND, "weight", 0.7),
]


@pytest.mark.slow
@pytest.mark.parametrize("base,param,value", FITTED_PARAMS, ids=map(_id, FITTED_PARAMS))
def test_every_fitted_parameter_changes_the_fit(base, param, value):
    from localillum.scene import fit as F

    # the change is visible to Mitsuba's eval (else there is nothing to honour) ...
    p = F.direction_pairs(SMALL_ANISO)
    ya, _ = F.sample_bsdf(mi.load_dict(base), p, F.uv_grid(1))
    yb, _ = F.sample_bsdf(mi.load_dict(_with(base, param, value)), p, F.uv_grid(1))
    assert not np.allclose(ya, yb, rtol=1e-3, atol=1e-6)
    # ... and to the fit
    a, b = fitted(base), fitted(_with(base, param, value))
    assert a.mode == b.mode == "fitted"
    assert changed(a, b), (param, a.mapped_from, b.mapped_from)


@pytest.mark.parametrize(
    "spec,notes",
    [
        # parameters that shape nothing Mitsuba's eval returns are recorded
        ({"type": "plastic", "specular_reflectance": 0.5}, ["delta", "mirror image"]),
        ({"type": "roughdielectric", "specular_transmittance": 0.5}, ["specular_transmittance"]),
        ({"type": "roughconductor", "alpha_u": 0.05, "alpha_v": 0.3}, ["anisotropic"]),
        ({"type": "roughconductor", "alpha": CHECKER}, ["textured"]),
        ({"type": "principled"}, ["no hand rule"]),
    ],
)
def test_what_a_fit_cannot_honour_is_recorded(spec, notes):
    m = fitted(spec)
    text = " ".join(m.approximations)
    for w in notes:
        assert w in text, (w, m.approximations)
    assert not any(n.startswith("distribution = ") for n in m.approximations)


@pytest.mark.parametrize(
    "spec,param",
    [
        ({"type": "roughplastic"}, "sample_visible"),
        ({"type": "roughconductor"}, "sample_visible"),
    ],
)
def test_sampling_only_parameters_do_not_change_mitsubas_eval(spec, param):
    # why they need no approximation note: eval, the fit's target, ignores them
    from localillum.scene import fit as F

    p = F.direction_pairs(SMALL)
    a, _ = F.sample_bsdf(mi.load_dict({**spec, param: True}), p, F.uv_grid(1))
    b, _ = F.sample_bsdf(mi.load_dict({**spec, param: False}), p, F.uv_grid(1))
    assert np.array_equal(a, b)


# ----------------------------------------------------------------- the rules


@pytest.mark.parametrize(
    "spec",
    [
        {"type": "diffuse"},
        {"type": "roughplastic"},
        {"type": "plastic"},
        {"type": "roughconductor"},
        {"type": "conductor"},
        {"type": "dielectric"},
        {"type": "roughdielectric"},
        {"type": "thindielectric"},
        {"type": "principled"},
        {"type": "principledthin"},
        {"type": "blendbsdf", "a": {"type": "diffuse"}, "b": {"type": "conductor"}, "weight": 0.5},
        {"type": "twosided", "bsdf": {"type": "diffuse"}},
        {"type": "mask", "opacity": 0.5, "bsdf": {"type": "diffuse"}},
        {"type": "bumpmap", "arbitrary": {"type": "checkerboard"}, "bsdf": {"type": "diffuse"}},
        {"type": "null"},
        {"type": "pplastic"},
    ],
    ids=lambda s: s["type"],
)
def test_plugin_names_are_the_xml_names(spec):
    assert plugin_name(mi.load_dict(spec)) == spec["type"]


def test_delta_only_bsdfs_are_exactly_black_and_say_what_is_not_modelled():
    for kind in ("conductor", "dielectric", "thindielectric"):
        m = mapped({"type": kind})
        assert m.mode == "exact" and m.kd_zero and not m.has_specular
        text = " ".join(m.approximations)
        assert "mirror image of the environment" in text and "rendered exactly" in text
        assert "mirror image of area lights is not modelled" in text
        if kind != "conductor":  # issue 20 item 4: the transmission note carries its error
            assert "ΔE2000 4.6 / 4.6 / 4.3 vs Mitsuba direct" in text


def test_hand_rules_spot_values():
    # roughplastic defaults: η = 1.49/1.000277 (polypropylene/air), α_b = 0.1
    m = mapped({"type": "roughplastic", "int_ior": 1.5, "ext_ior": 1.0, "alpha": 0.2})
    assert np.allclose(m.k_s, 0.04) and m.exponent == pytest.approx(48.0)
    assert np.allclose(m.kd_scale, 1) and np.allclose(m.kd_offset, 0)
    # roughconductor: F0 = ((η−1)² + k²)/((η+1)² + k²) = (1 + 1)/(1 + 1) = 1 for η = 0, k = 1
    c = mapped({"type": "roughconductor", "eta": 0.0, "k": 1.0, "alpha": 0.1})
    assert np.allclose(c.k_s, 1.0) and c.kd_zero and c.exponent == pytest.approx(198.0)
    # η = 2, k = 0: F0 = 1/9; specular_reflectance scales it
    c = mapped({"type": "roughconductor", "eta": 2.0, "k": 0.0, "specular_reflectance": 0.5})
    assert np.allclose(c.k_s, 0.5 / 9)
    # α_b below 0.01 is clamped, and says so
    s = mapped({"type": "roughconductor", "alpha": 0.001})
    assert s.exponent == pytest.approx(19998.0) and names(s, "alpha")


def test_twosided_and_wrappers_carry_the_nested_material():
    m = mapped({"type": "twosided", "bsdf": {"type": "roughplastic", "alpha": 0.2}})
    assert m.two_sided and m.bsdf_type == "roughplastic" and m.exponent == pytest.approx(48.0)
    d = mapped({"type": "twosided", "a": {"type": "diffuse"}, "b": {"type": "roughplastic"}})
    assert d.two_sided and d.bsdf_type == "diffuse"
    assert "back BSDF (roughplastic)" in " ".join(d.approximations)
    ramp = np.linspace(0, 1, 64, dtype=np.float32).reshape(8, 8, 1)
    height = {"type": "bitmap", "bitmap": mi.Bitmap(ramp)}
    b = mapped({"type": "bumpmap", "arbitrary": height, "bsdf": {"type": "roughconductor"}})
    assert b.bsdf_type == "roughconductor" and b.surface.perturbation.kind == "bumpmap"
    # a height texture without a gradient: Mitsuba cannot evaluate the bump map either
    with pytest.raises(BadInputError, match="bumpmap.*Checkerboard"):
        mapped({"type": "bumpmap", "arbitrary": CHECKER, "bsdf": {"type": "roughconductor"}})


def test_no_hand_rule_is_a_placeholder_until_fitted():
    m = mapped({"type": "principled"})
    assert m.needs_fit and m.has_specular and "no hand rule" in m.mapped_from
    f = fitted({"type": "principled"})
    assert f.mode == "fitted" and not f.needs_fit and f.fit.residual < 1
    assert f.mapped_residual is None


def test_fitted_material_records_its_fit_and_lobes():
    f = fitted({"type": "roughplastic", "alpha": 0.2})
    assert f.lobe == f.fit.best and f.fit.residual == f.fit.lobes[f.lobe].residual
    assert f.mapped_residual is not None and f.fit.residual <= f.mapped_residual
    # --model phong / blinn-phong: that lobe's own fit
    other = "phong" if f.lobe == "blinn-phong" else "blinn-phong"
    g = f.with_lobe(other)
    assert g.lobe == other and g.exponent == pytest.approx(f.fit.lobes[other].exponent)
    assert np.allclose(g.k_s, f.fit.lobes[other].k_s)
    # a hand-mapped material keeps k_s and α under a forced lobe
    m = mapped({"type": "roughplastic", "alpha": 0.2}).with_lobe("phong")
    assert m.lobe == "phong" and m.exponent == pytest.approx(48.0)
    d = f.report_dict()
    for key in ("shape", "bsdf", "mode", "mapping", "lobe", "k_d_scale", "k_d_offset", "k_s",
                "exponent", "approximations", "fit", "mapped_residual"):  # fmt: skip
        assert key in d
    assert d["fit"]["residual"] == f.fit.residual and set(d["fit"]["lobes"]) == set(M.LOBES)


def test_a_conductor_fit_has_a_constant_diffuse_and_a_plastic_a_texture_scale():
    c = fitted({"type": "roughconductor", "alpha": 0.2})
    assert c.fit.diffuse_basis == "constant" and np.all(c.kd_scale == 0)
    p = fitted({"type": "roughplastic", "diffuse_reflectance": CHECKER})
    assert p.fit.diffuse_basis == "texture" and np.all(p.kd_offset == 0) and np.all(p.kd_scale > 0)
    assert p.fit.uv_samples > 1


# ----------------------------------------------------------------- per scene


class _Loaded:
    """The part of a LoadedScene that scene_materials reads."""

    def __init__(self, specs):
        self.label = "test.xml"
        self.caches = {}
        self.materials = [mapped(s) for s in specs]


def test_scene_materials_modes(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    monkeypatch.setattr(M._fit, "ISOTROPIC_GRID", SMALL)
    specs = [
        {"type": "diffuse"},
        {"type": "roughplastic", "alpha": 0.2},
        {"type": "principled"},
    ]
    lo = _Loaded(specs)
    mp = M.scene_materials(lo, "mapped")
    assert [m.mode for m in mp] == ["exact", "mapped", "fitted"]  # no hand rule → fitted
    ft = M.scene_materials(lo, "fitted")
    assert [m.mode for m in ft] == ["exact", "fitted", "fitted"]
    au = M.scene_materials(lo, "auto")
    # auto: per material the smaller residual (the fit includes the hand rule as a candidate)
    assert au[1].mode == ("fitted" if ft[1].fit.residual < ft[1].mapped_residual else "mapped")
    assert M.scene_materials(lo, "auto") is au  # computed once per scene and mode
    with pytest.raises(BadInputError, match="--materials"):
        M.scene_materials(lo, "measured")


def test_auto_keeps_the_hand_rules_where_no_lobe_is_lit(tmp_path, monkeypatch):
    """Under a light seen through k_d only (lobes_lit False) auto is the hand
    rule wherever there is one, even where the fit's residual is smaller; a
    material with no hand rule stays fitted; the other modes do not change."""
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    monkeypatch.setattr(M._fit, "ISOTROPIC_GRID", SMALL)
    specs = [{"type": "diffuse"}, {"type": "plastic"}, {"type": "principled"}]
    lo = _Loaded(specs)
    lit = M.scene_materials(lo, "auto")
    assert lit[1].mode == "fitted"  # the smaller residual: what lit lobes choose
    unlit = M.scene_materials(lo, "auto", lobes_lit=False)
    assert [m.mode for m in unlit] == ["exact", "mapped", "fitted"]
    assert M.scene_materials(lo, "auto") is lit  # cached apart
    for mode in ("mapped", "fitted"):
        assert M.scene_materials(lo, mode, lobes_lit=False) is M.scene_materials(lo, mode)


def test_auto_keeps_the_hand_rule_of_an_anisotropic_bsdf(tmp_path, monkeypatch):
    """An anisotropic rough conductor: both rules are one isotropic lobe, and
    auto keeps the hand rule (α = √(α_u α_v)) even where the fit's residual is
    smaller and the lobes are lit; the isotropic one keeps the residual's choice."""
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    monkeypatch.setattr(M._fit, "ISOTROPIC_GRID", SMALL)
    monkeypatch.setattr(M._fit, "ANISOTROPIC_GRID", SMALL)
    aniso = {"type": "roughconductor", "alpha_u": 0.05, "alpha_v": 0.3}
    iso = {"type": "roughconductor", "alpha": 0.2}
    lo = _Loaded([aniso, iso])
    assert M._anisotropic(lo.materials[0].bsdf) and not M._anisotropic(lo.materials[1].bsdf)
    ft = M.scene_materials(lo, "fitted")
    assert ft[0].fit.residual < ft[0].mapped_residual  # the fit is closer by its measure
    au = M.scene_materials(lo, "auto")
    assert au[0].mode == "mapped" and au[0].exponent == M.scene_materials(lo, "mapped")[0].exponent
    want = "fitted" if ft[1].fit.residual < ft[1].mapped_residual else "mapped"
    assert au[1].mode == want


@pytest.mark.parametrize(
    "kinds, environment, want",
    [
        ({"constant"}, "sh9", False),
        ({"environment"}, "sh9", False),
        ({"environment"}, "ambient", False),
        ({"environment", "constant"}, "sh9", False),
        ({"environment"}, "prefiltered", False),
        ({"environment", "spot"}, "prefiltered", True),
        ({"environment"}, "directional", True),
        ({"environment", "point"}, "sh9", True),
        ({"area"}, "sh9", True),
        (set(), "sh9", True),
    ],
)
def test_which_lights_leave_the_lobes_unlit(kinds, environment, want):
    from types import SimpleNamespace

    from localillum.renderer import RenderConfig, lobes_lit

    loaded = SimpleNamespace(emitters=list(kinds), light_kinds=set(kinds))
    assert lobes_lit(loaded, RenderConfig(environment=environment)) is want


@pytest.mark.slow
@pytest.mark.parametrize("environment", ["sh9", "prefiltered"])
@pytest.mark.parametrize("name", ["bsdf_plastic_shiny.xml", "bsdf_plastic_default.xml"])
def test_auto_under_an_environment_is_no_worse_than_the_hand_rule(
    name, environment, tmp_path, monkeypatch
):
    """Found: under the documentation scenes' envmap, lit as SH9 (k_d only),
    auto chose the fitted plastic (a wide lobe holding reflectance SH9 does
    not light): mean ΔE2000 11.7 and 14.6 against the hand rule's 6.5 and 6.3;
    prefiltered, the wide lobe is looked up about the reflected direction:
    6.67 and 6.82 against 6.06 and 6.12 (96×72)."""
    from test_scene_source import _corpus

    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.metrics.colour import delta_e2000_mean
    from localillum.validation.references import get_reference

    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    loaded = load_scene(_corpus() / name)
    res = (48, 36)
    ref = get_reference(loaded, 16, 0, resolution=res)

    def cfg(mode):
        return RenderConfig(resolution=res, materials=mode, environment=environment)

    de = {m: delta_e2000_mean(render(loaded, cfg(m)).beauty, ref.image) for m in M.MATERIAL_MODES}
    margin = {"sh9": 2.0, "prefiltered": 0.2}[environment]
    assert de["auto"] == de["mapped"] < de["fitted"] - margin, de


# ----------------------------------------------------------------- in renders

#: the issue's target for builtin:physically-based (mean ΔE2000 at the validate --quick size)
PB_TARGET_DELTA_E = 1.5
#: the validate --quick resolution of builtin:physically-based
PB_QUICK = (160, 80)


@pytest.fixture
def small_fits(tmp_path, monkeypatch):
    """Fits on the small grid into a private cache (fast, independent of ~/.cache)."""
    from localillum.scene import fit as F

    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    monkeypatch.setattr(F, "ISOTROPIC_GRID", SMALL)
    monkeypatch.setattr(F, "ANISOTROPIC_GRID", SMALL_ANISO)


def test_rendered_albedo_is_the_fitted_scale_of_the_texture_plus_offset(small_fits):
    # NumPy oracle of the per-point k_d = scale ⊙ eval_diffuse_reflectance + offset
    from localillum.gbuffer import trace_frame
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene

    res = (48, 24)
    loaded = load_scene("builtin:physically-based")
    out = render(loaded, RenderConfig(layers="all", resolution=res, materials="fitted"))
    _, hit = trace_frame(loaded, res)
    index = np.asarray(hit.shape_index.numpy()).reshape(res[1], res[0])
    valid = np.asarray(hit.valid.numpy()).reshape(res[1], res[0])
    albedo = out.layers["albedo"]
    for i, m in enumerate(M.scene_materials(loaded, "fitted")):
        texture = _texture_rgb_of(m.bsdf)
        expected = m.kd_scale * texture + m.kd_offset
        px = albedo[valid & (index == i)]
        assert len(px) and np.allclose(px, expected, rtol=1e-5, atol=1e-6), (m.shape_id, m.mode)
    kinds = {m.bsdf_type: m for m in M.scene_materials(loaded, "fitted")}
    assert np.any(kinds["roughconductor"].kd_offset > 0)  # the fit gives a conductor a diffuse term


def _texture_rgb_of(bsdf) -> np.ndarray:
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    t = np.asarray(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)
    return np.where(np.isfinite(t), t, 0)[:3] if t.size >= 3 else np.full(3, t[0])


def test_exact_materials_render_identically_under_every_mode(small_fits):
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene

    for name in ("builtin:diffuse-only-pb", "builtin:spheres"):
        loaded = load_scene(name)
        assert all(m.mode == "exact" for m in loaded.materials)
        imgs = [
            render(loaded, RenderConfig(layers="all", resolution=(40, 20), materials=mode)).beauty
            for mode in M.MATERIAL_MODES
        ]
        for img in imgs[1:]:
            assert np.array_equal(img, imgs[0])


def test_cli_render_materials_flag_and_header(tmp_path, small_fits):
    from localillum.commands import main
    from localillum.outputs.exr import read_exr

    outs = {}
    for mode in ("mapped", "fitted"):
        out = tmp_path / f"{mode}.exr"
        argv = ["render", "builtin:physically-based", "--resolution", "32x16"]
        assert main([*argv, "--materials", mode, "-o", str(out)]) == 0
        layers, attrs = read_exr(out)
        assert attrs["localillum.materials"] == mode
        outs[mode] = layers["beauty"]
    assert not np.allclose(outs["mapped"], outs["fitted"])


def test_batch_materials_key(tmp_path):
    from dataclasses import asdict

    from localillum.batch import parse_manifest
    from localillum.batch.jobs import config_for_job

    text = '[[render]]\nscene = "builtin:physically-based"\nmaterials = ["mapped", "fitted"]\n'
    jobs = parse_manifest(text, base_dir=tmp_path).jobs
    assert [j.options["materials"] for j in jobs] == ["mapped", "fitted"]
    assert config_for_job(asdict(jobs[1])).materials == "fitted"
    with pytest.raises(BadInputError, match="materials"):
        parse_manifest(text.replace('"fitted"', '"measured"'), path="m.toml", base_dir=tmp_path)


@pytest.mark.slow
def test_fitted_materials_meet_the_physically_based_target(tmp_path, monkeypatch):
    # issue 12: builtin:physically-based's best ΔE2000 from 2.9 (mapped) to ≤ 1.5
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.metrics.colour import delta_e2000_mean
    from localillum.validation.references import get_reference

    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    loaded = load_scene("builtin:physically-based")
    ref = get_reference(loaded, 1, 0, resolution=PB_QUICK)
    de = {
        mode: delta_e2000_mean(
            render(loaded, RenderConfig(layers="all", resolution=PB_QUICK, materials=mode)).beauty,
            ref.image,
        )
        for mode in M.MATERIAL_MODES
    }
    assert de["fitted"] <= PB_TARGET_DELTA_E < de["mapped"], de
    assert de["auto"] <= de["fitted"] + 1e-9, de


# ------------------------------------------------- blendbsdf weights per point (issue 18)


def _attribute_sphere(tmp_path, attr: str, channels: int):
    from scenes import uv_sphere

    V, F, N = uv_sphere(12, 24)
    mesh = mi.Mesh("m", len(V), len(F), has_vertex_normals=True)
    p = mi.traverse(mesh)
    p["vertex_positions"] = mi.Float(V.ravel())
    p["faces"] = mi.UInt32(F.ravel())
    p["vertex_normals"] = mi.Float(N.ravel())
    p.update()
    n = len(F) if attr.startswith("face_") else len(V)
    values = np.random.default_rng(7).uniform(0, 1, n * channels).astype(np.float32)
    mesh.add_attribute(attr, channels, mi.Float(values))
    path = tmp_path / f"{attr}.ply"
    mesh.write_ply(str(path))
    return path


_WEIGHTS = {
    "face_weight": '<texture type="mesh_attribute" name="weight">'
    '<string name="name" value="face_weight"/></texture>',
    "vertex_weight": '<texture type="mesh_attribute" name="weight">'
    '<string name="name" value="vertex_weight"/></texture>',
    "checkerboard": '<texture type="checkerboard" name="weight">'
    '<rgb name="color0" value="0.1"/><rgb name="color1" value="0.9"/>'
    '<transform name="to_uv"><scale x="6" y="6"/></transform></texture>',
    "bitmap": '<texture type="bitmap" name="weight"><string name="filename" value="{png}"/>'
    '<boolean name="raw" value="true"/></texture>',
}


@pytest.mark.parametrize("weight", list(_WEIGHTS))
def test_blend_of_diffuse_bsdfs_follows_its_weight_texture_per_point(tmp_path, weight):
    """``blendbsdf`` of two ``diffuse``: k_d is its blended reflectance at each
    shading point, whatever the weight texture (before: a one-channel face or
    vertex attribute was replaced by the fit's constant, red 0 where Mitsuba
    has 0.058). Delta light, shadows, pixel centres: equal to Mitsuba direct,
    and validate has an implementation check for it."""
    from scenes import checker_texture

    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation import sweep
    from localillum.validation.direct import render_direct_centres

    ply = _attribute_sphere(tmp_path, weight if "weight" in weight else "vertex_w", 1)
    png = checker_texture(tmp_path / "w.exr", 8, 4, (0.2, 0.9))
    path = tmp_path / "blend.xml"
    path.write_text(f"""<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="40"/>
  <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/></film>
 </sensor>
 <emitter type="point"><point name="position" x="2" y="2" z="3"/><rgb name="intensity" value="20"/>
 </emitter>
 <shape type="ply"><string name="filename" value="{ply}"/>
  <bsdf type="blendbsdf">{_WEIGHTS[weight].format(png=png)}
   <bsdf type="diffuse"><rgb name="reflectance" value="0.8,0.1,0.1"/></bsdf>
   <bsdf type="diffuse"><rgb name="reflectance" value="0.1,0.8,0.1"/></bsdf>
  </bsdf>
 </shape>
</scene>""")
    loaded = load_scene(str(path))
    assert loaded.materials[0].mode == "exact"
    img = render(loaded, RenderConfig(shadows=True)).beauty
    ref = render_direct_centres(loaded, 1, 0).image
    np.testing.assert_allclose(img, ref, atol=1e-5 * float(ref.max()))
    assert ref[..., 1].max() > 0.1 and ref[..., 0].max() > 0.1  # both lobes are seen
    an = sweep.analyze(loaded, (16, 16), probe=False)
    assert an.exact_materials
    assert any(c.kind == "implementation" for c in sweep.auto_candidates(an))


def test_an_anisotropic_hand_rule_has_both_exponents(tmp_path, monkeypatch):
    """roughconductor α_u = 0.05, α_v = 0.3: the hand rule keeps the
    isotropic exponent from √(α_u α_v) and adds (2/α_u² − 2, 2/α_v² − 2); the
    Phong lobe (``--model phong``) and a fit are isotropic."""
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path))
    monkeypatch.setattr(M._fit, "ANISOTROPIC_GRID", SMALL)
    lo = _Loaded([{"type": "roughconductor", "alpha_u": 0.05, "alpha_v": 0.3}])
    (m,) = M.scene_materials(lo, "mapped")
    assert m.exponent == pytest.approx(2 / (0.05 * 0.3) - 2, rel=1e-6)
    assert m.exponent_uv == pytest.approx((2 / 0.05**2 - 2, 2 / 0.3**2 - 2), rel=1e-6)
    assert "anisotropic" in m.mapped_from and m.report_dict()["exponent_uv"] is not None
    assert m.with_lobe("phong").exponent_uv is None
    assert m.with_lobe("blinn-phong").exponent_uv == m.exponent_uv
    (f,) = M.scene_materials(lo, "fitted")
    assert f.exponent_uv is None
    iso = _Loaded([{"type": "roughconductor", "alpha_u": 0.2, "alpha_v": 0.2}])
    assert M.scene_materials(iso, "mapped")[0].exponent_uv is None


def _docs_copy(tmp_path: Path, name: str, replace: dict) -> Path:
    """The documentation scene ``name`` with text replaced, beside links to
    its includes and the common folder (so its relative paths resolve)."""
    from test_scene_source import _corpus

    src = _corpus()
    scenes = tmp_path / "docs" / "scenes"
    scenes.mkdir(parents=True)
    (scenes / "include").symlink_to(src / "include")
    (tmp_path / "common").symlink_to(src.parent.parent / "common")
    text = (src / name).read_text()
    for a, b in replace.items():
        assert a in text
        text = text.replace(a, b)
    (scenes / name).write_text(text)
    return scenes / name


@pytest.mark.slow
def test_the_anisotropic_lobe_is_closer_to_mitsuba_than_one_isotropic_lobe(tmp_path, monkeypatch):
    """``bsdf_roughconductor_anisotropic_aluminium`` (α_u 0.05, α_v 0.3) under
    its envmap as 64 directional lights: the anisotropic lobe, oriented as
    Mitsuba's α_u (the shading frame's first tangent), is closer to Mitsuba
    ``direct`` than the isotropic lobe of √(α_u α_v) and than the same lobe
    with its axes swapped (96×72 measured: 4.39 against 4.88 and 5.51)."""
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.metrics.colour import delta_e2000_mean
    from localillum.validation.references import get_reference

    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    name = "bsdf_roughconductor_anisotropic_aluminium.xml"
    u, v = '<float name="alpha_u" value="0.05"/>', '<float name="alpha_v" value="0.3"/>'
    ab = f"{math.sqrt(0.05 * 0.3):.6f}"
    scenes = {
        "anisotropic": _docs_copy(tmp_path / "a", name, {}),
        "isotropic": _docs_copy(
            tmp_path / "i", name, {u: f'<float name="alpha" value="{ab}"/>', v: ""}
        ),
        "swapped": _docs_copy(
            tmp_path / "s", name, {u: u.replace("0.05", "0.3"), v: v.replace("0.3", "0.05")}
        ),
    }
    res = (64, 48)
    reference = get_reference(
        load_scene(scenes["anisotropic"], {"spp": "4"}), 32, 0, resolution=res
    )
    cfg = RenderConfig(
        resolution=res, environment="directional", env_samples=64, materials="mapped"
    )
    de = {}
    for k, path in scenes.items():
        loaded = load_scene(path, {"spp": "4"})
        de[k] = delta_e2000_mean(render(loaded, cfg).beauty, reference.image)
    assert de["anisotropic"] < de["isotropic"] - 0.2 and de["anisotropic"] < de["swapped"] - 0.4, de
