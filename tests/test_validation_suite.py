"""Accuracy regression tests: the validation suite at small resolution
against validation/baselines.json, the expected direction of every failure
case, and finite outputs everywhere."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from localillum.commands import main
from localillum.validation.baselines import check_baselines, load_baselines
from localillum.validation.suite import check_expectations, load_suite
from localillum.validation.sweep import SWEEP_METRICS

ROOT = Path(__file__).resolve().parents[1]
SUITE = ROOT / "validation" / "suite.toml"
BASELINES = ROOT / "validation" / "baselines.json"


@pytest.fixture(scope="module")
def suite_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    # one warm timing run: the gate checks error metrics only, which timing runs do not change
    argv = ["validate", "--suite", str(SUITE), "-o", str(out), "--baselines", str(BASELINES)]
    rc = main([*argv, "--runs", "1"])
    report = json.loads((out / "report.json").read_text())
    return rc, report


@pytest.mark.slow
def test_suite_matches_baselines(suite_report):
    rc, report = suite_report
    failures, checked = check_baselines(report, load_baselines(BASELINES))
    assert not failures, "\n".join(failures)
    # every scene, every configuration, every metric (report.json's seven and the tails)
    n = sum(len(s["results"]) for s in report["scenes"])
    assert checked == n * len(SWEEP_METRICS) and n >= 100
    assert rc == 0


def test_baselines_hold_every_suite_scene_by_content():
    """The gate checks what the suite runs: each suite scene's identity (its
    content hash) has an entry. Fails when a scene, or what its hash covers,
    changes: re-record with
    ``localillum validate --suite validation/suite.toml -o DIR --write-baselines
    validation/baselines.json`` (and review the diff)."""
    from localillum.scene.loader import load_scene

    entries = load_baselines(BASELINES)["scenes"]
    for sc in load_suite(SUITE).scenes:
        key = load_scene(sc.name).content_hash()
        assert key in entries, f"{sc.name}: no baseline for content hash {key[:16]}"
        assert entries[key]["scene"] == sc.name


@pytest.mark.slow
def test_suite_covers_every_light_lobe_normalization_and_mode(suite_report):
    _, report = suite_report
    lights = set().union(*(s["lights"] for s in report["scenes"]))
    assert {"point", "spot", "directional", "ambient", "area"} <= lights
    configs = [r["config"] for s in report["scenes"] for r in s["results"]]
    assert {c["shading"] for c in configs} == {"phong", "gouraud", "flat"}
    assert {c["normalization"] for c in configs} == {"energy", "classic"}
    assert {c["shadows"] for c in configs} == {True, False}
    bsdfs = {m["bsdf"] for s in report["scenes"] for m in s["materials"]}
    assert {"phong", "blinnphong", "diffuse", "roughplastic", "roughconductor"} <= bsdfs


@pytest.mark.slow
def test_failure_cases_fail_in_the_expected_direction(suite_report):
    _, report = suite_report
    broken = check_expectations(report, load_suite(SUITE))
    assert not broken, "\n".join(broken)
    by = {s["scene"]: {r["label"]: r["metrics"] for r in s["results"]} for s in report["scenes"]}
    de, exact = "delta_e2000_mean", "scene/energy/phong/shadows/1spp"
    # Gouraud misses a highlight inside a large triangle; Phong shading does not
    lt = by["builtin:large-triangle-highlight"]
    assert lt["scene/energy/gouraud/shadows/1spp"][de] > 10 * lt[exact][de] + 1.0
    # flat shading on a coarse sphere is worse than Gouraud, which is worse than Phong
    cs = by["builtin:coarse-sphere"]
    assert cs["scene/energy/flat/shadows/1spp"][de] > cs["scene/energy/gouraud/shadows/1spp"][de]
    assert cs["scene/energy/gouraud/shadows/1spp"][de] > cs[exact][de]


def test_M_transformed_normals_are_worse_than_G_against_the_true_geometry():
    """Both scenes hold the same sheared ellipsoid; only the normals differ.
    Mitsuba rendering the G-normal mesh is the truth for that geometry."""
    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.validation.direct import render_direct
    from localillum.validation.metrics import delta_e2000_mean

    good = load_scene("builtin:normal-matrix")
    wrong = load_scene("builtin:normal-matrix-wrong")
    res = (64, 64)
    truth = render_direct(good, resolution=res).image
    e_g = delta_e2000_mean(render(good, RenderConfig(resolution=res)).beauty, truth)
    e_m = delta_e2000_mean(render(wrong, RenderConfig(resolution=res)).beauty, truth)
    assert e_g < 1e-3  # exact by construction
    assert e_m > 0.5  # visibly wrong shading


@pytest.mark.slow
def test_every_output_is_finite_and_implementation_checks_pass(suite_report):
    _, report = suite_report
    for s in report["scenes"]:
        for r in s["results"]:
            assert r["finite"], (s["scene"], r["label"])
            if r["kind"] == "implementation":
                assert r["passed"], (s["scene"], r["label"], r["metrics"])
