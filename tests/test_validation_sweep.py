"""The sweep engine of validate and --model auto: ladders from the scene's
emitters and materials, implementation checks wherever the local model is
exact, shared traces, interleaved timing, Mitsuba's ladder timed as a user
runs it, the noise floor's z-test with both references' variances."""

from __future__ import annotations

import json
from dataclasses import replace

import drjit as dr
import mitsuba as mi
import pytest

import localillum.renderer as render_mod
from localillum.renderer import RenderConfig
from localillum.scene.loader import load_scene
from localillum.timing import Timing, time_interleaved
from localillum.validation import sweep
from localillum.validation.references import get_reference
from localillum.validation.runner import validate_scene

#: a delta-light scene of plugin BSDFs, meshes, specular (the analysis a scene
#: like builtin:spheres gets), as a starting point for synthetic analyses
PLUGIN_SCENE = sweep.SceneAnalysis(
    label="synthetic",
    light_kinds=("directional", "point"),
    bsdf_types=("blinnphong", "phong"),
    all_meshes=True,
    has_specular=True,
    has_light_ambient=False,
    has_occluders=True,
)
#: what the z-test of two independent references must reach (each pixel's two
#: estimates differ by their noise only; Šidák-corrected α = 0.01 over the image)
NOISE_FLOOR_ZTEST_MIN = 0.99


def _labels(cands):
    return [c.label for c in cands]


# ----------------------------------------------------------------------------- ladders


def test_delta_light_plugin_scene_varies_no_sample_axis():
    cands = sweep.validate_candidates(PLUGIN_SCENE)
    assert len(set(_labels(cands))) == len(cands)  # labels identify candidates
    assert {c.config.ao_samples for c in cands} == {0}
    assert {(c.config.environment, c.config.env_samples) for c in cands} == {("sh9", 16)}
    assert {c.config.materials for c in cands} == {"auto"}
    assert cands[0].config == RenderConfig()  # the default first
    assert cands[0].kind == "implementation"


def test_envmap_scenes_get_the_environment_ladder():
    an = replace(PLUGIN_SCENE, light_kinds=(sweep.ENVMAP_KIND, "point"))
    val = sweep.validate_candidates(an)
    envs = {(c.config.environment, c.config.env_samples) for c in val}
    assert {("ambient", 16), ("sh9", 16), ("directional", 4), ("directional", 64)} <= envs
    assert ("prefiltered", 16) in envs
    assert "scene/energy/phong/shadows/1spp/env-dir64" in _labels(val)
    assert "scene/energy/phong/shadows/1spp/env-prefiltered" in _labels(val)
    # --quick tries what wins on the documentation envmap scenes (README table)
    quick = {
        (c.config.environment, c.config.env_samples) for c in sweep.validate_candidates(an, True)
    }
    assert {("prefiltered", 16), ("directional", 64)} <= quick
    assert not any(c.kind == "implementation" for c in val)  # an envmap is never exact
    auto = sweep.auto_candidates(an)
    # crossed with shading x shadows: every environment at every shading mode
    assert len(auto) == 3 * 2 * len(sweep.ENV_LADDER)
    assert len(set(_labels(auto))) == len(auto)
    assert len({c.complexity for c in auto}) == len(auto)  # every mode has a cost (prefiltered)


def test_approximated_materials_get_the_material_axis():
    an = replace(PLUGIN_SCENE, bsdf_types=("roughplastic", "diffuse"))
    mats = {c.config.materials for c in sweep.validate_candidates(an)}
    assert mats == {"auto", "mapped", "fitted"}
    assert {c.config.materials for c in sweep.auto_candidates(an)} == mats
    # exact BSDFs (plugins, Lambert) have nothing to map or fit
    exact = replace(PLUGIN_SCENE, bsdf_types=("diffuse", "phong"))
    assert {c.config.materials for c in sweep.validate_candidates(exact)} == {"auto"}


def test_ambient_and_area_ladders_follow_the_emitters():
    amb = replace(PLUGIN_SCENE, light_kinds=("ambient", "point"), has_specular=False)
    assert {c.config.ao_samples for c in sweep.validate_candidates(amb)} == {0, *sweep.AO_LADDER}
    area = replace(PLUGIN_SCENE, light_kinds=("area",))
    ks = {c.config.area_samples for c in sweep.auto_candidates(area)}
    assert ks == set(sweep.AREA_LADDER)
    # --quick tries 64 and 256 area points too (they won on docs scenes with
    # mesh lamps), its other configurations keep 16; the full grid's keep 64
    quick = sweep.validate_candidates(area, quick=True)
    assert {c.config.area_samples for c in quick} == {4, 16, 64, 256}
    assert [c.config.area_samples for c in quick].count(64) == 1
    assert [c.config.area_samples for c in quick].count(256) == 1
    assert sweep.ladders(area, quick=True).default.area_samples == 16
    assert sweep.ladders(area).default.area_samples == 64
    full = sweep.validate_candidates(area)
    assert [c.config.area_samples for c in full].count(256) == 2  # shadows on and off
    # --quick tries 64 AO rays too (they won on a constant-lit docs scene),
    # its other configurations keep 16
    quick = sweep.validate_candidates(amb, quick=True)
    assert {c.config.ao_samples for c in quick} == {0, 16, 64}
    assert [c.config.ao_samples for c in quick].count(64) == 1
    assert sweep.ladders(amb, quick=True).default.ao_samples == 16
    assert sweep.ladders(amb).default.ao_samples == 64
    # nothing occludes: auto does not try shadows
    open_scene = replace(PLUGIN_SCENE, has_occluders=False)
    assert {c.config.shadows for c in sweep.auto_candidates(open_scene)} == {False}
    # … and --quick times every area rung without them too (the same image:
    # on the analytic sphere lamp's docs scene, 64 directions with shadow
    # rays were 1.04x slower than Mitsuba at 16 spp, and as accurate)
    open_area = replace(area, has_occluders=False)
    quick = sweep.validate_candidates(open_area, quick=True)
    unshadowed = {c.config.area_samples for c in quick if not c.config.shadows}
    assert unshadowed == {4, 16, 64, 256}
    assert not any(not c.config.shadows and c.config.area_samples == 64 for c in
                   sweep.validate_candidates(area, quick=True))  # fmt: skip


@pytest.mark.parametrize(
    "changes, exact",
    [
        ({}, True),  # plugins + delta lights
        ({"bsdf_types": ("diffuse", "diffuse"), "has_specular": False}, True),
        ({"bsdf_types": ("diffuse", "roughplastic")}, False),
        ({"light_kinds": ("area", "point")}, False),
        ({"light_kinds": ("envmap",)}, False),
        ({"light_kinds": ("ambient", "point")}, False),  # specular + constant: no
    ],
)
def test_implementation_checks_wherever_the_local_model_is_exact(changes, exact):
    an = replace(PLUGIN_SCENE, **changes)
    assert sweep.is_implementation(an, RenderConfig()) is exact
    # never for an approximate mode
    assert not sweep.is_implementation(an, RenderConfig(shading="gouraud"))
    assert not sweep.is_implementation(an, RenderConfig(shadows=False))


def test_classic_normalization_is_exact_without_specular():
    diffuse = replace(PLUGIN_SCENE, bsdf_types=("diffuse",), has_specular=False)
    # classic diffuse is Lambert: E/pi * k_d * cos = energy's k_d/pi * E * cos
    assert sweep.is_implementation(diffuse, RenderConfig(normalization="classic"))
    assert not sweep.is_implementation(PLUGIN_SCENE, RenderConfig(normalization="classic"))


# ----------------------------------------------------------------------------- rules


def test_downscale_and_reference_spp_rules():
    assert sweep.downscale((1024, 768), 160) == (160, 120)
    assert sweep.downscale((64, 48), 160) == (64, 48)  # never up
    assert sweep.downscale((1000, 10), 100) == (100, 8)  # never below 8 pixels
    assert sweep.downscale((300, 200), None) == (300, 200)
    assert sweep.reference_spp(True, override=4096) == 1  # delta lights: exact at 1 spp
    assert sweep.reference_spp(False) == sweep.REFERENCE_SPP
    assert sweep.reference_spp(False, quick=True) == sweep.REFERENCE_SPP_QUICK
    assert sweep.reference_spp(False, override=64) == 64


def _worst(de, significant=None):
    import numpy as np

    sig = de > 0 if significant is None else significant
    _, stat = sweep.TAIL_METRICS["delta_e2000_worst_feature"]  # (map it needs, statistic)
    return stat({"delta_e": de, "ztest_pass": ~np.asarray(sig, bool)})


def test_worst_feature_ignores_lone_pixels_and_keeps_small_features():
    import numpy as np

    de = np.zeros((32, 32))
    de[5, 7] = 80.0  # outlier pixels, none beside another
    de[9, 20] = de[11, 20] = de[9, 22] = 70.0
    m_lone = _worst(de)
    de[20:22, 10:12] = 60.0  # a 2x2 shadow: 0.4 % of the image
    m_feature = _worst(de)
    de[25:27, 3] = 65.0  # a small sphere's shadow, two pixels tall
    assert m_lone == 0.0 and m_feature == 60.0 and _worst(de) == 65.0
    assert np.percentile(de, 99) == 0.0  # a percentile hides it


def test_worst_feature_keeps_a_one_pixel_wide_line():
    """A shadow line one pixel wide (straight or diagonal) is a feature; the
    2×2 erosion it replaces scored it 0 (issue 18 item 5)."""
    import numpy as np

    de = np.zeros((48, 48))
    de[30, 5:40] = 50.0  # horizontal line
    assert _worst(de) == 50.0
    de[:] = 0.0
    idx = np.arange(10, 30)
    de[idx, idx] = 45.0  # a diagonal: 8-connected only
    assert _worst(de) == 45.0
    de[idx, idx] = np.linspace(20, 60, idx.size)  # graded: the 2nd-highest value
    assert _worst(de) == pytest.approx(np.sort(de[idx, idx])[-2])


def test_worst_feature_counts_only_significant_pixels():
    """A blob of large ΔE that the z-test explains as noise is not a feature;
    the same blob significant is."""
    import numpy as np

    de = np.zeros((32, 32))
    de[10:14, 10:14] = 30.0
    assert _worst(de, np.zeros_like(de, bool)) == 0.0
    assert _worst(de, de > 0) == 30.0
    sig = de > 0
    sig[11:13, :] = False  # the blob cut into two 1x4 rows: features still
    assert _worst(de, sig) == 30.0
    sig[:, 11:13] = False  # now four lone corners
    assert _worst(de, sig) == 0.0


def test_mean_ratio_is_the_luminance_bias():
    import numpy as np

    ref = np.full((4, 5, 3), 0.5)
    assert sweep.mean_ratio(ref * 1.38, ref) == pytest.approx(1.38)
    assert sweep.mean_ratio(np.zeros_like(ref), np.zeros_like(ref)) == 1.0
    assert sweep.mean_ratio(ref, np.zeros_like(ref)) is None


# ----------------------------------------------------------------------------- timing


def test_timing_is_warm_and_interleaved_round_robin():
    calls = []
    t = time_interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 3)
    assert calls == ["a", "b"] + ["a", "b"] * 3  # one cold call each, then rounds
    assert list(t) == ["a", "b"] and all(x.runs == 3 for x in t.values())


def test_timing_statistics():
    t = Timing(cold=5.0, times=(3.0, 1.0, 2.0, 10.0, 2.5))
    assert (t.warm, t.min, t.max, t.runs) == (2.5, 1.0, 10.0, 5)
    assert t.noise == 1.5 and t.compile == 2.5
    assert t.to_dict() == {
        "runs": 5,
        "median_s": 2.5,
        "min_s": 1.0,
        "max_s": 10.0,
        "cold_s": 5.0,
        "q1_s": 2.0,
        "q3_s": 3.0,
        "ci_low_s": 1.0,  # 5 runs: no narrower interval reaches 95 %
        "ci_high_s": 10.0,
        "resolved": None,
    }
    with pytest.raises(ValueError):
        Timing(1.0, ())


# ----------------------------------------------------------------------------- scenes


def test_candidates_of_one_camera_share_one_trace(monkeypatch):
    loaded = load_scene("builtin:spheres")
    res = (24, 16)
    an = sweep.analyze(loaded, res, probe=False)
    cands = [c.at(res) for c in sweep.validate_candidates(an)]
    ref = get_reference(loaded, 1, 0, resolution=res)
    lanes = []  # lanes of every trace: the frame's, and the driver's few-lane type probes
    real = render_mod.trace
    monkeypatch.setattr(
        render_mod, "trace", lambda *a, **k: lanes.append(dr.width(a[2])) or real(*a, **k)
    )
    evs = list(sweep.evaluate(loaded, cands, ref, deterministic=True))
    frames = [n for n in lanes if n > 16]
    assert len(evs) == len(cands) > 5 and frames == [res[0] * res[1]], lanes


@pytest.mark.slow
def test_diffuse_scene_gets_an_implementation_check_that_passes(tmp_path):
    entry = validate_scene("builtin:diffuse-only-pb", tmp_path, max_side=32, runs=1)
    impl = [r for r in entry["results"] if r["kind"] == "implementation"]
    assert "scene/energy/phong/shadows/1spp" in {r["label"] for r in impl}
    assert all(r["passed"] for r in impl), [(r["label"], r["metrics"]) for r in impl]


@pytest.fixture(scope="module")
def ambient_entry(tmp_path_factory):
    """validate on a scene with a constant emitter (a Monte Carlo reference),
    counting Mitsuba's ``mi.render`` calls."""
    calls = []
    real = mi.render
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mi, "render", lambda *a, **k: calls.append(k.get("spp")) or real(*a, **k))
        entry = validate_scene(
            "builtin:spheres-ambient",
            tmp_path_factory.mktemp("ambient"),
            max_side=24,
            reference_spp=64,
            runs=2,
        )
    return entry, calls


@pytest.mark.slow
def test_ladder_times_mi_render_with_the_same_runs_as_the_configurations(ambient_entry):
    entry, calls = ambient_entry
    ladder, results = entry["mitsuba_ladder"], entry["results"]
    assert [x["spp"] for x in ladder] == [1, 2, 4, 8, 16, 32, 64]
    # mi.render per rung: one cold call and the same warm runs as the local configurations
    assert sorted(calls) == sorted(s for x in ladder for s in [x["spp"]] * 3)
    for x in ladder + results:
        t = x["timing"]
        assert t["runs"] == 2 and t["min_s"] <= t["median_s"] == x["time_s"] <= t["max_s"]
    assert entry["timing_method"]["statistic"] == "median"
    json.dumps(entry)  # report.json material


@pytest.mark.slow
def test_noise_floor_ztest_uses_both_references_variances(ambient_entry):
    entry, _ = ambient_entry
    floor = entry["reference"]["noise_floor_all"]
    assert not entry["reference"]["exact"]
    assert floor["ztest_pass_fraction"] >= NOISE_FLOOR_ZTEST_MIN
    assert floor["delta_e2000_mean"] > 0  # the references do differ


def test_candidate_labels_name_each_setting_once():
    """Found: materials were named twice (``…/fitted/1spp/fitted``), once by
    RenderConfig.label() and once by the sweep."""
    loaded = load_scene("builtin:physically-based")
    an = sweep.analyze(loaded, (24, 12), probe=False)
    labels = [c.label for c in sweep.validate_candidates(an)]
    assert len(set(labels)) == len(labels)
    for mode in ("mapped", "fitted"):
        assert any(lb.endswith(f"/{mode}/1spp") for lb in labels), labels
    assert all(lb.count("fitted") + lb.count("mapped") <= 1 for lb in labels), labels
