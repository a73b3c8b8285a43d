"""The accuracy regression gate can fail: baselines keyed by scene identity
(content hash, not the path as typed), a scene without an entry or a file
that matches nothing exits 1, tolerances in each metric's own units (the
z-test pass fraction from its binomial standard error)."""

from __future__ import annotations

import copy
import json
import math
import os

import pytest
from scenes import floating_sphere_scene

import localillum.scene.loader as loader_mod
from localillum.commands import main
from localillum.errors import BadInputError
from localillum.validation.baselines import (
    NOISE_FLOORS,
    check_baselines,
    load_baselines,
    make_baselines,
    pass_fraction_tolerance,
)

W, H = 64, 43
LABEL = "scene/energy/phong/no-shadows/1spp"


def _report(hash_="abc123", pass_fraction=0.64, de_mean=2.66, floors=None) -> dict:
    """A one-scene, one-configuration validate report (the keys baselines read)."""
    return {
        "localillum_version": "0",
        "mitsuba_version": "3.9.1",
        "scenes": [
            {
                "scene": "builtin:spheres",
                "content_hash": hash_,
                "seed": 0,
                "resolution": [W, H],
                "reference": {"spp": 1, "noise_floor_all": floors or {}},
                "results": [
                    {
                        "label": LABEL,
                        "metrics": {
                            "rmse": 0.0386,
                            "delta_e2000_mean": de_mean,
                            "delta_e2000_p95": 19.3,
                            "ztest_pass_fraction": pass_fraction,
                        },
                    }
                ],
            }
        ],
    }


def _tol(baselines, metric):
    (entry,) = baselines["scenes"].values()
    return entry["configs"][LABEL][metric]["tolerance"]


def test_identical_report_passes_and_checks_every_metric():
    r = _report()
    failures, checked = check_baselines(r, make_baselines(r))
    assert failures == [] and checked == 4


def test_pass_fraction_tolerance_is_binomial_in_its_own_units():
    n = W * H
    # 0.64 of 2752 pixels: three standard errors, sqrt(0.64 * 0.36 / 2752) = 0.00915
    assert math.isclose(pass_fraction_tolerance(0.64, n), 3 * 0.0091499, rel_tol=1e-4)
    # at 0 or 1 the standard error vanishes: three pixels
    assert pass_fraction_tolerance(1.0, n) == pass_fraction_tolerance(0.0, n) == 3 / n
    assert pass_fraction_tolerance(0.5, 1) == 1.0  # never beyond the metric's range
    b = make_baselines(_report())
    assert _tol(b, "ztest_pass_fraction") < 0.05  # not 3.002 for a value in [0, 1]


def test_a_drop_of_the_pass_fraction_is_a_regression():
    b = make_baselines(_report(pass_fraction=1.0))
    failures, _ = check_baselines(_report(pass_fraction=0.99), b)  # 28 pixels fail now
    assert len(failures) == 1 and "ztest_pass_fraction" in failures[0]
    ok, _ = check_baselines(_report(pass_fraction=1.0 - 2 / (W * H)), b)  # two pixels: noise
    assert ok == []


def test_error_metric_tolerances_use_their_own_noise_floor():
    floors = {"delta_e2000_p95": 2.0, "rmse": 1e-3}
    b = make_baselines(_report(floors=floors))
    assert _tol(b, "delta_e2000_p95") >= NOISE_FLOORS * 2.0
    assert _tol(b, "rmse") < 0.01  # not the p95's floor
    assert _tol(b, "delta_e2000_mean") < 0.01  # no floor of its own: drift only
    failures, _ = check_baselines(_report(de_mean=2.70, floors=floors), b)
    assert len(failures) == 1 and "delta_e2000_mean" in failures[0]


def test_a_scene_without_an_entry_fails():
    b = make_baselines(_report(hash_="abc123"))
    failures, checked = check_baselines(_report(hash_="another-scene"), b)
    assert checked == 0
    assert any("no baseline for this scene" in f for f in failures)
    assert any("matched no scene" in f for f in failures)


def test_configurations_missing_on_either_side_fail():
    r = _report()
    b = make_baselines(r)
    extra = copy.deepcopy(r)
    extra["scenes"][0]["results"].append({"label": "x/y", "metrics": {"rmse": 0.0}})
    failures, _ = check_baselines(extra, b)
    assert failures == ["builtin:spheres: configuration x/y has no baseline (re-record)"]
    missing = copy.deepcopy(r)
    missing["scenes"][0]["results"] = []
    failures, _ = check_baselines(missing, b)
    assert any(f"baseline configuration {LABEL} was not run" in f for f in failures)


def test_a_different_resolution_or_seed_fails():
    b = make_baselines(_report())
    r = _report()
    r["scenes"][0]["resolution"] = [32, 21]
    r["scenes"][0]["seed"] = 3
    failures, checked = check_baselines(r, b)
    assert checked == 0 and any("resolution" in f for f in failures)
    assert any("seed" in f for f in failures)


def test_non_finite_values_fail():
    b = make_baselines(_report())
    r = _report(de_mean=float("nan"))
    failures, _ = check_baselines(r, b)
    assert any("not a finite number" in f for f in failures)


def test_old_format_baselines_are_bad_input(tmp_path):
    p = tmp_path / "old.json"
    p.write_text(json.dumps({"scenes": {"builtin:spheres": {"configs": {}}}}))
    with pytest.raises(BadInputError, match="format"):
        load_baselines(p)


# ----------------------------------------------------------------------------- the CLI


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A scene validated once with --write-baselines (counting scene loads)."""
    tmp = tmp_path_factory.mktemp("gate")
    scene = floating_sphere_scene(tmp, 24, 16)
    loads = []
    real = loader_mod.load_scene
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(loader_mod, "load_scene", lambda *a, **k: loads.append(a) or real(*a, **k))
        mp.chdir(tmp)
        rc = main(
            ["validate", "./floating_sphere.xml", "-o", "v0", "--runs", "1"]
            + ["--write-baselines", "b.json"]
        )
    return tmp, scene, rc, loads


def _validate(tmp, scene, capfd, *extra):
    rc = main(["validate", str(scene), "-o", str(tmp / "v"), "--runs", "1", *extra])
    return rc, capfd.readouterr().err


@pytest.mark.slow
def test_validate_loads_the_scene_once(recorded):
    _, _, rc, loads = recorded
    assert rc == 0 and len(loads) == 1


@pytest.mark.slow
def test_baselines_match_the_scene_however_its_path_is_typed(recorded, capfd):
    tmp, scene, _, _ = recorded
    rc, err = _validate(tmp, scene.resolve(), capfd, "--baselines", str(tmp / "b.json"))
    assert rc == 0, err
    checked = int(err.split("baselines: ")[1].split(" metrics checked")[0])
    assert checked > 0 and "0 failures" in err
    rel = os.path.relpath(scene, os.getcwd())
    rc, err = _validate(tmp, rel, capfd, "--baselines", str(tmp / "b.json"))
    assert rc == 0, err


@pytest.mark.slow
def test_an_edited_scene_has_no_baseline_and_fails(recorded, capfd):
    tmp, scene, _, _ = recorded
    edited = tmp / "edited.xml"
    edited.write_text(scene.read_text().replace('value="3,3,3"', 'value="2,2,2"'))
    rc, err = _validate(tmp, edited, capfd, "--baselines", str(tmp / "b.json"))
    assert rc == 1
    assert "no baseline for this scene" in err and "0 metrics checked" in err
