"""``localillum validate --quick`` end to end: the three reports, the §7
schema, implementation checks passing, the chart and the HTML page."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from localillum.commands import main

ROOT = Path(__file__).resolve().parents[1]
METRICS = {
    "rmse",
    "relmse",
    "smape",
    "delta_e2000_mean",
    "delta_e2000_p95",
    "flip_mean",
    "ztest_pass_fraction",
}
CONFIG = {"model", "normalization", "shading", "shadows", "ao_samples", "spp"}


def _num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_schema(report: dict) -> None:
    """design.md §7 report.json (extra keys allowed)."""
    assert isinstance(report["localillum_version"], str)
    assert isinstance(report["mitsuba_version"], str)
    assert isinstance(report["scenes"], list) and report["scenes"]
    for s in report["scenes"]:
        assert isinstance(s["scene"], str)
        assert len(s["resolution"]) == 2 and all(isinstance(v, int) for v in s["resolution"])
        ref = s["reference"]
        assert isinstance(ref["spp"], int) and _num(ref["time_s"])
        assert {"rmse", "delta_e2000_mean", "flip_mean"} <= set(ref["noise_floor"])
        assert all(_num(v) for v in ref["noise_floor"].values())
        assert s["results"]
        for r in s["results"]:
            assert CONFIG <= set(r["config"])
            c = r["config"]
            assert isinstance(c["shadows"], bool) and isinstance(c["ao_samples"], int)
            assert isinstance(c["spp"], int) and c["shading"] in ("phong", "gouraud", "flat")
            assert _num(r["time_s"]) and isinstance(r["finite"], bool)
            assert METRICS <= set(r["metrics"]) and all(_num(r["metrics"][m]) for m in METRICS)
        for x in s["mitsuba_ladder"]:
            assert isinstance(x["spp"], int) and _num(x["time_s"])
            assert all(_num(v) for v in x["metrics"].values())


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["validate", "builtin:spheres", "-o", str(out), "--quick"]) == 0
    return out


def test_quick_validate_writes_three_reports(quick_report):
    for name in ("report.json", "report.md", "report.html"):
        assert (quick_report / name).stat().st_size > 1000, name
    report = json.loads((quick_report / "report.json").read_text())
    check_schema(report)


def test_implementation_results_pass_the_ztest(quick_report):
    report = json.loads((quick_report / "report.json").read_text())
    s = report["scenes"][0]
    impl = [r for r in s["results"] if r["kind"] == "implementation"]
    assert impl, "the spheres scene has an exact-by-construction configuration"
    for r in impl:
        assert r["passed"] and r["metrics"]["ztest_pass_fraction"] >= 0.9975
    assert all(r["finite"] for r in s["results"])
    # model results (other shading modes) are measurably worse than the exact one
    by = {r["label"]: r["metrics"]["delta_e2000_mean"] for r in s["results"]}
    assert by["scene/energy/flat/shadows/1spp"] > by["scene/energy/phong/shadows/1spp"]
    # one configuration at least is on the Pareto front, and the ladder converges
    assert any(r["pareto"] for r in s["results"])
    lad = [x["metrics"]["rmse"] for x in s["mitsuba_ladder"]]
    assert lad[-1] < lad[0]


def test_html_is_self_contained(quick_report):
    page = (quick_report / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 4  # chart + image strips
    assert "src='http" not in page and 'src="http' not in page


@pytest.mark.slow
def test_diffuse_only_physically_based_scene_matches_within_noise_floor(tmp_path):
    out = tmp_path / "pb"
    assert main(["validate", "builtin:diffuse-only-pb", "-o", str(out), "--quick"]) == 0
    s = json.loads((out / "report.json").read_text())["scenes"][0]
    best = next(r for r in s["results"] if r["label"] == "scene/energy/phong/shadows/1spp")
    nf = s["reference"]["noise_floor"]
    # diffuse + point lights: the local model is exact, only the reference's noise remains
    assert best["metrics"]["rmse"] <= 2.0 * nf["rmse"] + 1e-6
    assert best["metrics"]["delta_e2000_mean"] <= 2.0 * nf["delta_e2000_mean"] + 1e-3


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian package chromium absent")
def test_report_renders_in_headless_chromium(quick_report):
    """The page as a person sees it: a screenshot that is not blank."""
    from PIL import Image

    png = quick_report / "report.png"
    subprocess.run(
        [str(ROOT / "tools" / "screenshot_report.sh"), str(quick_report / "report.html"), str(png)],
        check=True,
        timeout=120,
    )
    img = np.asarray(Image.open(png).convert("RGB"), np.float64)
    assert img.shape[0] >= 2000 and img.shape[1] >= 1000
    assert img.std() > 20  # charts and images, not an empty white page
    # some pixels are the chart's orange ladder curve (matplotlib tab:orange)
    orange = (np.abs(img - [255, 127, 14]).sum(-1) < 60).sum()
    assert orange > 200
