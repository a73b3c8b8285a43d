"""``--model auto``: scenes whose answer is known, the chosen configuration's
full-resolution error, a mean and a tail criterion (a small shadow is not
traded away), the cheapest failure as runner-up, the summary printed once,
honesty when nothing meets the tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import floating_sphere_scene

import localillum.scene.loader as loader_mod
from localillum.commands import main
from localillum.errors import BadInputError
from localillum.outputs.exr import read_exr
from localillum.renderer import RenderConfig, render
from localillum.scene.loader import load_scene
from localillum.validation.direct import render_direct_centres
from localillum.validation.metrics import delta_e2000_mean
from localillum.validation.planner import (
    DEFAULT_TOLERANCES,
    format_table,
    parse_tolerances,
    plan,
)

MEAN_ONLY = {"delta_e2000_mean": 1.0}
RES = (128, 128)
#: the choice may be slower than an as-accurate candidate by timing noise, not
#: by this factor (its fastest run against the other's slowest)
NEAR_PARETO_FACTOR = 2.0


def _full_resolution_error(spec, p, spp, res=RES):
    loaded = load_scene(spec)
    ref = render_direct_centres(loaded, spp, seed=11, resolution=res)
    cfg = p.chosen.config
    assert cfg.resolution == res
    return delta_e2000_mean(render(loaded, cfg).beauty, ref.image)


def _near_pareto(p):
    """No passing candidate is clearly faster than the choice."""
    c = p.chosen
    return all(c.timing.min <= NEAR_PARETO_FACTOR * o.timing.max for o in p.candidates if o.passed)


def test_diffuse_sun_needs_no_shadows_no_specular_and_no_per_pixel_shading():
    # at the scene's own 256x256 the per-pixel work exceeds the per-vertex work
    # (96x96 grid); at tiny resolutions all three modes cost the same trace
    p = plan("builtin:diffuse-sun", resolution=(256, 256))
    table = format_table(p)  # shown when an assertion fails
    assert p.met and not p.analysis.has_specular and not p.analysis.has_occluders, table
    assert p.chosen.config.shadows is False, table
    # per-vertex shading is chosen where the timing resolves it as faster;
    # where it cannot tell them apart, the more accurate per-pixel one is
    per_vertex = [c for c in p.candidates if c.passed and c.config.shading != "phong"]
    assert p.chosen.config.shading in ("flat", "gouraud") or all(
        c.timing.overlaps(p.chosen.timing) or c.time_s > p.chosen.time_s for c in per_vertex
    ), table
    assert (
        _full_resolution_error("builtin:diffuse-sun", p, 1, (256, 256))
        <= MEAN_ONLY["delta_e2000_mean"]
    )
    assert _near_pareto(p), table


def test_shadowed_sphere_needs_shadows_and_names_the_cheapest_failure():
    p = plan("builtin:shadowed-sphere", resolution=RES)
    table = format_table(p)
    assert p.met and p.chosen.config.shadows is True, table
    assert _full_resolution_error("builtin:shadowed-sphere", p, 1) <= 1.0
    assert _near_pareto(p), table
    failed = [c for c in p.candidates if not c.passed]
    assert failed and p.runner_up is min(failed, key=lambda c: c.time_s), table
    assert f"runner-up (the cheapest that failed): {p.runner_up.label}" in p.summary()


def test_floating_sphere_keeps_its_small_shadow(tmp_path):
    """One directional light, a sphere over a plane: the shadow is a few per cent
    of the pixels, so the mean ΔE of dropping it is below 1 (a mean-only
    criterion picks a configuration without shadows); the default's tail
    criterion keeps it."""
    loaded = load_scene(str(floating_sphere_scene(tmp_path)))
    lit = render(loaded, RenderConfig()).beauty
    dark = render(loaded, RenderConfig(shadows=False)).beauty
    shadow = np.any(np.abs(lit - dark) > 1e-3, axis=-1)
    assert 0 < shadow.mean() < 0.05
    assert delta_e2000_mean(dark, lit) < 1.0  # the mean alone cannot see it

    p = plan(loaded)
    assert p.tolerances == dict(DEFAULT_TOLERANCES)
    assert p.met and p.chosen.config.shadows, format_table(p)
    out = render(loaded, p.chosen.config).beauty
    assert np.all(out[shadow] < 0.5 * dark[shadow])  # the shadow is there
    # a mean-only tolerance lets a configuration without the shadow pass (and
    # be chosen where it is resolved as faster): what the tail criterion prevents
    q = plan(loaded, tolerances=MEAN_ONLY)
    dark_passing = [c for c in q.candidates if c.passed and not c.config.shadows]
    assert q.met and dark_passing, format_table(q)
    assert not any(c.passed for c in p.candidates if not c.config.shadows), format_table(p)


#: issue 18 item 5: features one pixel wide at 96×96 under a directional
#: light (a sphere whose shadow is two pixels tall; a rod whose shadow is a
#: line one pixel wide); the old 2×2-erosion tail scored both 0
THIN_SHADOWS = {
    "small_sphere": '<shape type="sphere"><float name="radius" value="0.05"/>'
    '<point name="center" x="0" y="0.9" z="0"/>'
    '<bsdf type="diffuse"><rgb name="reflectance" value="0.7"/></bsdf></shape>',
    "rod": '<shape type="cylinder"><float name="radius" value="0.024"/>'
    '<point name="p0" x="-1.5" y="0.8" z="0.5"/><point name="p1" x="1.5" y="0.8" z="0.5"/>'
    '<bsdf type="diffuse"><rgb name="reflectance" value="0.7"/></bsdf></shape>',
}


@pytest.mark.parametrize("occluder", list(THIN_SHADOWS))
def test_auto_keeps_a_shadow_one_pixel_wide(tmp_path, occluder):
    path = tmp_path / "thin.xml"
    path.write_text(
        f"""<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="35"/>
  <transform name="to_world"><lookat origin="0,4,6" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="96"/><integer name="height" value="96"/></film>
 </sensor>
 <emitter type="directional"><vector name="direction" x="0" y="-1" z="0"/>
  <rgb name="irradiance" value="3"/></emitter>
 {THIN_SHADOWS[occluder]}
 <shape type="rectangle">
  <transform name="to_world"><scale value="4"/><rotate x="1" angle="-90"/></transform>
  <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
</scene>"""
    )
    loaded = load_scene(str(path))
    lit = render(loaded, RenderConfig()).beauty
    dark = render(loaded, RenderConfig(shadows=False)).beauty
    shadow = np.any(np.abs(lit - dark) > 1e-3, axis=-1)
    assert 2 <= shadow.sum() and shadow.sum(axis=0).max() <= 2  # at most 2 pixels tall
    p = plan(loaded, use_cache=False)
    by = {c.label: c for c in p.candidates}
    no_shadows = [c for lab, c in by.items() if "no-shadows" in lab]
    assert no_shadows and all(
        c.metrics["delta_e2000_worst_feature"] > 50 and not c.passed for c in no_shadows
    ), format_table(p)
    assert p.met and p.chosen.config.shadows, format_table(p)


def test_coarse_sphere_with_tight_highlight_needs_phong_shading():
    p = plan("builtin:coarse-sphere", resolution=RES)
    assert p.met and p.analysis.coarse_for_highlight
    assert p.chosen.config.shading == "phong"
    assert _full_resolution_error("builtin:coarse-sphere", p, 1) <= 1.0
    assert _near_pareto(p)


@pytest.mark.slow
def test_cornell_box_picks_enough_area_samples():
    p = plan("builtin:cornell-box", resolution=RES)
    table = format_table(p)
    assert p.met and p.analysis.has_area, table
    k = p.chosen.config.area_samples
    fewer = [
        c
        for c in p.candidates
        if c.config.shading == p.chosen.config.shading
        and c.config.shadows == p.chosen.config.shadows
        and c.config.area_samples < k
    ]
    assert fewer and all(not c.passed for c in fewer), table  # fewer samples would not do
    assert _full_resolution_error("builtin:cornell-box", p, 512) <= 1.0
    assert _near_pareto(p), table


def test_calibration_is_cached_per_scene_content():
    a = plan("builtin:coarse-sphere", resolution=(64, 64))
    b = plan("builtin:coarse-sphere", resolution=(64, 64))
    assert b.cached and b.chosen.label == a.chosen.label
    # the cache holds metrics, not verdicts: another tolerance reuses it
    c = plan("builtin:coarse-sphere", resolution=(64, 64), tolerances={"flip_mean": 0.5})
    assert c.cached and c.tolerances == {"flip_mean": 0.5}


def test_cli_auto_loads_once_explains_records_and_prints_the_summary_once(
    tmp_path, capsys, monkeypatch
):
    loads = []
    real = loader_mod.load_scene
    monkeypatch.setattr(loader_mod, "load_scene", lambda *a, **k: loads.append(a) or real(*a, **k))
    out = tmp_path / "auto.exr"
    args = ["render", "builtin:shadowed-sphere", "-o", str(out), "--model", "auto"]
    assert main([*args, "--resolution", "64x64", "--explain"]) == 0
    assert len(loads) == 1  # analysis, calibration, timing and the render share it
    err = capsys.readouterr().err
    assert err.count("auto: chose") == 1 and "analysis:" in err and "verdict" in err
    _, attrs = read_exr(out)
    assert attrs["localillum.auto.choice"] == "scene/energy/phong/shadows/1spp"
    assert "runner-up" in attrs["localillum.auto.summary"]
    predicted = attrs["localillum.auto.predicted"]
    assert "delta_e2000_mean" in predicted and "delta_e2000_worst_feature" in predicted


def test_cli_auto_is_honest_when_nothing_meets_the_tolerance(tmp_path, capsys):
    out = tmp_path / "none.exr"
    args = [
        "render",
        "builtin:grazing",
        "-o",
        str(out),
        "--model",
        "auto",
        "--resolution",
        "64x32",
        "--tolerance",
        "delta_e2000_mean=1e-6",
    ]
    assert main(args) == 1 and not out.exists()
    assert "no configuration meets" in capsys.readouterr().err
    assert main(args + ["--best-effort"]) == 0 and out.exists()
    _, attrs = read_exr(out)
    assert "closest is" in attrs["localillum.auto.summary"]


def test_tolerances_parse_and_replace_the_defaults():
    assert parse_tolerances(None) == dict(DEFAULT_TOLERANCES)
    assert set(DEFAULT_TOLERANCES) == {"delta_e2000_mean", "delta_e2000_worst_feature"}
    got = parse_tolerances(["delta_e2000_p95=3", "flip_mean=0.1"])
    assert got == {"delta_e2000_p95": 3.0, "flip_mean": 0.1}


@pytest.mark.parametrize(
    "text",
    [
        "rmsee=1",
        "ztest_pass_fraction=0.9",  # higher is better: not a tolerance
        "delta_e2000_mean",
        "flip_mean=-1",
        "flip_mean=nan",
        "delta_e2000_mean=abc",
    ],
)
def test_bad_tolerance_is_bad_input(text):
    with pytest.raises(BadInputError, match="--tolerance"):
        parse_tolerances([text])


def test_a_metric_given_twice_is_bad_input():
    with pytest.raises(BadInputError, match="twice"):
        parse_tolerances(["flip_mean=0.1", "flip_mean=0.2"])


#: loose enough that flat, Gouraud and Phong shading with shadows all pass on
#: builtin:shadowed-sphere (ΔE2000 mean 2.0, 3.9 and 0; worst 2×2 10, 14, 0)
LOOSE = {"delta_e2000_mean": 6.0, "delta_e2000_worst_feature": 30.0}


def _timings(times_of):
    """A stand-in for sweep.time_candidates: each candidate's warm runs from
    ``times_of(candidate)`` (no timing runs, no dependence on the machine)."""
    from localillum.timing import Timing

    def fake(loaded, cands, runs, **_):
        return {c.label: Timing(1.0, tuple(times_of(c))) for c in cands}, {}

    return fake


def test_overlapping_times_choose_the_more_accurate_and_say_so(monkeypatch):
    """Found: --model auto chose a configuration at 8.09 ms over a more accurate
    one at 7.24 ms whose range overlapped it (the simplest model won a tie)."""
    from localillum.validation import planner

    # every candidate's runs overlap every other's: timing cannot order them;
    # the complexity makes the simpler one's median a little faster
    noise = (0.9, 1.0, 1.1, 1.2, 0.95, 1.05, 1.15, 1.0)
    monkeypatch.setattr(
        planner.sweep,
        "time_candidates",
        _timings(lambda c: [1e-3 * (x + 0.001 * sum(c.complexity)) for x in noise]),
    )
    p = plan("builtin:shadowed-sphere", resolution=(32, 32), tolerances=LOOSE, use_cache=False)
    passing = [c for c in p.candidates if c.passed]
    assert len(passing) > 1, format_table(p)
    most_accurate = min(
        passing, key=lambda c: max(c.metrics[m] / t for m, t in p.tolerances.items())
    )
    assert p.chosen is most_accurate, format_table(p)
    assert "as fast within timing resolution" in p.summary()
    assert [c.label for c in p.as_fast_as_chosen] == [c.label for c in passing if c is not p.chosen]


def test_resolved_faster_candidate_wins_over_a_more_accurate_slower_one(monkeypatch):
    from localillum.validation import planner

    # runs far apart: each candidate's interval is narrow, the simplest clearly fastest
    monkeypatch.setattr(
        planner.sweep,
        "time_candidates",
        _timings(lambda c: [1e-3 * (1 + sum(c.complexity)) * (1 + 1e-3 * i) for i in range(8)]),
    )
    p = plan("builtin:shadowed-sphere", resolution=(32, 32), tolerances=LOOSE, use_cache=False)
    passing = [c for c in p.candidates if c.passed]
    assert p.chosen is min(passing, key=lambda c: c.time_s), format_table(p)
    assert not p.as_fast_as_chosen and "as fast within" not in p.summary()
