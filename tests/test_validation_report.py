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
    """docs/design.md §7 report.json (extra keys allowed)."""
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


# --- the report as a person reads it (synthetic data: no rendering) ----------

import os  # noqa: E402
import re  # noqa: E402
from datetime import datetime  # noqa: E402

from localillum.outputs.exr import write_exr  # noqa: E402
from localillum.validation.report import (  # noqa: E402
    MAP_SCALES,
    chart_layout,
    place_labels,
    write_reports,
)

RH, RW = 12, 16


def _metrics(de: float) -> dict:
    return {
        "rmse": de / 50,
        "relmse": de / 40,
        "smape": de / 30,
        "delta_e2000_mean": de,
        "delta_e2000_p95": 3 * de,
        "flip_mean": de / 20,
        "ztest_pass_fraction": 1.0 if de == 0 else 0.5,
    }


def synthetic_scene(out: Path, n: int = 12, crowd: bool = True, floor: float = 0.0, timing=True):
    """A report.json scene entry with ``n`` results (clustered in time and error
    when ``crowd``) and the EXRs it names, written under ``out``."""
    d = out / "scene_x"
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(3)
    ref = rng.random((RH, RW, 3)).astype(np.float32)
    write_exr(d / "reference.exr", {"beauty": ref, "variance": np.zeros_like(ref)})
    results = []
    for i in range(n):
        de = 0.0 if i == 0 else (2.0 + 0.05 * i if crowd else 0.5 * i)
        t = 0.010 + (0.0002 * i if crowd else 0.004 * i)
        maps = {"delta_e": np.full((RH, RW), 4.0 * i), "flip": np.full((RH, RW), 0.05 * i)}
        name = f"cfg{i}"
        write_exr(d / f"{name}.exr", {"beauty": ref * (1 + 0.1 * i), **maps})
        r = {
            "config": {"model": "scene", "normalization": "energy", "shading": "phong"},
            "label": f"scene/energy/{name}",
            "kind": "implementation" if i == 0 else "model",
            "time_s": t,
            "finite": True,
            "metrics": _metrics(de),
            "exr": f"scene_x/{name}.exr",
            "pareto": i in (0, 1),
        }
        if i == 0:
            r["passed"] = True
        if timing:
            r["timing"] = {"runs": 5, "median_s": t, "min_s": 0.8 * t, "max_s": 1.3 * t}
        results.append(r)
    ladder = [
        {"spp": s, "time_s": 0.012 * s, "metrics": _metrics(12.0 / s**0.5), "pareto": False}
        for s in (1, 2, 4, 8)
    ]
    return {
        "scene": "builtin:x",
        "resolution": [RW, RH],
        "reference": {
            "spp": 1,
            "time_s": 0.5,
            "noise_floor": {"rmse": floor, "delta_e2000_mean": floor, "flip_mean": floor},
        },
        "results": results,
        "mitsuba_ladder": ladder,
        "seed": 0,
        "content_hash": "ab" * 32,
    }


def _report(out: Path, **kw) -> dict:
    return {
        "localillum_version": "0",
        "mitsuba_version": "3.9.1",
        "variant": "llvm_ad_rgb",
        "provenance": {"command": "localillum validate x", "created": "2026-12-15T00:00:00+00:00"},
        "scenes": [synthetic_scene(out, **kw)],
    }


def _overlap(a, b) -> bool:
    return min(a[2], b[2]) > max(a[0], b[0]) and min(a[3], b[3]) > max(a[1], b[1])


def test_chart_numbers_every_point_without_overlapping_labels(tmp_path):
    scene = synthetic_scene(tmp_path, n=12, crowd=True)
    layout = chart_layout(scene)
    labels = layout["labels"]
    assert set(labels) == {str(i) for i in range(1, 13)} | {"1 spp", "2 spp", "4 spp", "8 spp"}
    boxes = list(labels.values())
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not _overlap(a, b), (a, b)
    # no label hides a marker (each marker box is 10 px around its point)
    for box in boxes:
        assert not any(_overlap(box, m) for m in layout["markers"])
    layout["figure"].clf()


def test_place_labels_spreads_identical_anchors():
    boxes = place_labels([(100.0, 100.0)] * 8, [(12.0, 10.0)] * 8, [], (0, 0, 400, 400))
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not _overlap(a, b)


def _legend(layout) -> list[str]:
    return [t.get_text() for t in layout["figure"].axes[0].get_legend().get_texts()]


def test_chart_legend_and_noise_floor(tmp_path):
    scene = synthetic_scene(tmp_path, floor=0.5)
    layout = chart_layout(scene)
    assert layout["noise_floor"] == 0.5 and "reference noise floor" in _legend(layout)
    assert "implementation check" in _legend(layout) and "timing min–max" in _legend(layout)
    scene["results"] = [r for r in scene["results"] if r["kind"] != "implementation"]
    scene["reference"]["noise_floor"] = {"rmse": 0.0, "delta_e2000_mean": 0.0, "flip_mean": 0.0}
    layout = chart_layout(scene)
    assert "implementation check" not in _legend(layout)  # none in the chart
    texts = [t.get_text() for t in layout["figure"].axes[0].texts]
    assert layout["noise_floor"] is None and any("noise floor = 0" in t for t in texts)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """One synthetic report (12 configurations), written under umask 022."""
    out = tmp_path_factory.mktemp("synthetic")
    old = os.umask(0o022)
    try:
        report = _report(out)
        paths = write_reports(report, out)
    finally:
        os.umask(old)
    return out, report, paths


def test_error_maps_share_one_fixed_scale(tmp_path):
    """A map's colours do not depend on the other configurations: the PNG of
    configuration k is the same with and without a far worse configuration."""
    from PIL import Image

    a, b = tmp_path / "a", tmp_path / "b"
    ra, rb = _report(a, n=4, crowd=False), _report(b, n=12, crowd=False)
    write_reports(ra, a)
    write_reports(rb, b)
    for k in range(1, 4):
        pa = np.asarray(Image.open(a / "scene_x" / "png" / f"cfg{k}_delta_e.png"))
        pb = np.asarray(Image.open(b / "scene_x" / "png" / f"cfg{k}_delta_e.png"))
        np.testing.assert_array_equal(pa, pb)
    # ΔE 4 on a 0–10 bar is 40 % up magma, not the top colour; ΔE 12 (k = 3) is clipped
    from matplotlib import colormaps

    top = np.asarray(colormaps["magma"](1.0, bytes=True)[:3])
    pix = np.asarray(Image.open(a / "scene_x" / "png" / "cfg1_delta_e.png").convert("RGB"))
    np.testing.assert_array_equal(pix[0, 0], colormaps["magma"](0.4, bytes=True)[:3])
    pix3 = np.asarray(Image.open(a / "scene_x" / "png" / "cfg3_delta_e.png").convert("RGB"))
    np.testing.assert_array_equal(pix3[0, 0], top)
    assert MAP_SCALES["delta_e"][1] == 10.0 and MAP_SCALES["flip"][1] == 1.0


def test_every_map_has_a_colour_bar_and_the_reference_beside_each_row(written):
    from localillum.validation.report.assets import merged_results

    out, report, paths = written
    page = paths["html"].read_text()
    n = len(merged_results(report["scenes"][0]["results"]))  # one card per distinct result
    assert page.count("<figcaption>ΔE2000 0–10</figcaption>") == n
    assert page.count("<figcaption>ꟻLIP 0–1</figcaption>") == n
    assert page.count("class=cbar") >= 2 * n
    # the reference's radiance is embedded once; every card shows it beside the
    # local image (B) and flickers the local image with it (A/B)
    assert page.count("-ref' alt='' src='data:image/png") == 1
    assert page.count("class='view ab'") == n and page.count("<figcaption>B: reference") == n
    assert "type=range class=ev" in page and "output class=px" in page
    assert page.count("class=zoom") >= 2 * n + 1  # every map can be enlarged
    assert "id=zoom" in page and "http" not in page.split("<script>")[1]


def test_responsive_layout(written):
    _, _, paths = written
    page = paths["html"].read_text()
    assert "<meta name=viewport content='width=device-width, initial-scale=1'>" in page
    assert "figure.chart img{width:100%" in page
    assert page.count("<table") == page.count("<div class=scroll><table")
    assert "media='(max-width: 700px)'" in page  # a narrow chart for phones


def test_links_between_reports_and_to_the_exrs(written):
    out, _, paths = written
    page, md = paths["html"].read_text(), paths["md"].read_text()
    assert "href='report.md'" in page and "href='report.json'" in page
    assert "(report.html)" in md and "(report.json)" in md
    for href in re.findall(r"href='([^'#]+\.(?:exr|png))'", page):
        assert (out / href).is_file(), href
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(images) >= 3 * 12 + 2  # chart, reference, colour bars, 3 per configuration
    for src in images + re.findall(r"\[EXR\]\(([^)]+)\)", md):
        assert (out / src).is_file(), src


def test_report_files_are_world_readable(written):
    out, _, paths = written
    files = list(paths.values()) + list((out / "scene_x" / "png").iterdir())
    for f in files:
        assert (f.stat().st_mode & 0o777) == 0o644, f


def test_timing_spread_in_tables_and_chart(written, tmp_path):
    _, report, paths = written
    t = report["scenes"][0]["results"][1]["timing"]
    shown = f"({t['min_s'] * 1e3:.3g}–{t['max_s'] * 1e3:.3g})"
    assert shown in paths["html"].read_text() and shown in paths["md"].read_text()
    layout = chart_layout(synthetic_scene(tmp_path / "nt", timing=False))
    assert "timing min–max" not in _legend(layout)
    assert "bars" not in layout["figure"].axes[0].get_xlabel()


def test_provenance_and_scene_keys(quick_report):
    from localillum.scene.loader import load_scene

    report = json.loads((quick_report / "report.json").read_text())
    p = report["provenance"]
    assert p["command"].startswith("localillum validate builtin:spheres")
    assert datetime.fromisoformat(p["created"]).tzinfo is not None
    for key in ("host", "cpu", "localillum_version", "mitsuba_version", "drjit_version", "variant"):
        assert isinstance(p[key], str) and p[key], key
    s = report["scenes"][0]
    assert s["content_hash"] == load_scene("builtin:spheres").content_hash()
    assert s["seed"] == 0


def test_per_light_breakdown(quick_report):
    from localillum.outputs.exr import read_exr

    s = json.loads((quick_report / "report.json").read_text())["scenes"][0]
    pl = s["per_light"]
    lights = pl["lights"]
    assert len(lights) == 5 and pl["additive"]
    assert sum(x["radiance_share"] for x in lights) == pytest.approx(1.0, abs=1e-9)
    assert sum(x["error_share"] for x in lights) == pytest.approx(1.0, abs=1e-9)
    # the best configuration is the exact one: every light matches Mitsuba alone
    assert pl["label"] == "scene/energy/phong/shadows/1spp"
    ref = read_exr(quick_report / "builtin_spheres" / "reference.exr")[0]["beauty"]
    assert all(x["rmse"] <= 1e-4 * float(ref.max()) for x in lights)
    assert all(abs(x["bias"]) < 1e-3 for x in lights)
    page = (quick_report / "report.html").read_text()
    assert "Per-light breakdown" in page and "share of error" in page


def test_times_are_at_the_film_resolution_and_say_how(quick_report):
    """--quick computes errors at 160 px but times at the film's 384×256 (what a
    user renders at); report.json says how, the tables name timing ties."""
    report = json.loads((quick_report / "report.json").read_text())
    (s,) = report["scenes"]
    tm = s["timing_method"]
    assert tm["resolution"] == [384, 256] and tm["error_resolution"] == s["resolution"]
    assert s["resolution"] == [160, 107]
    assert tm["statistic"] == "median" and tm["resolve"]["rel_ci"] > 0
    for x in s["results"] + s["mitsuba_ladder"]:
        t = x["timing"]
        assert t["min_s"] <= t["q1_s"] <= t["median_s"] <= t["q3_s"] <= t["max_s"]
        assert t["ci_low_s"] <= t["median_s"] <= t["ci_high_s"]
        assert isinstance(t["resolved"], bool)
    labels = {r["label"] for r in s["results"]}
    for r in s["results"]:
        assert set(r["time_overlaps"]) <= labels - {r["label"]}
    md = (quick_report / "report.md").read_text()
    assert "Times at 384×256 (the film's resolution; errors at 160×107)" in md
    assert "as fast as (95 % CIs overlap)" in md
    assert "Times at 384×256" in (quick_report / "report.html").read_text()


def test_resolution_sets_the_timed_frame_at_another_aspect(tmp_path):
    """``validate --resolution 48x64`` (taller than the 3:2 film) times every
    configuration and ladder rung at 48×64, computes the errors on that frame
    (framed as ``render --resolution`` frames it), and says so."""
    out = tmp_path / "v"
    args = ["validate", "builtin:spheres", "-o", str(out), "--quick", "--runs", "1"]
    assert main(args + ["--resolution", "48x64", "--no-per-light"]) == 0
    (s,) = json.loads((out / "report.json").read_text())["scenes"]
    tm = s["timing_method"]
    assert tm["resolution"] == [48, 64] and tm["frame"] == "--resolution"
    assert s["resolution"] == [48, 64] == tm["error_resolution"]
    from localillum.outputs.exr import read_exr

    ref, _ = read_exr(out / s["scene"].replace(":", "_") / "reference.exr")
    assert ref["beauty"].shape[:2] == (64, 48)
    assert "Times at 48×64 (--resolution)" in (out / "report.md").read_text()


def test_resolution_is_checked_like_renders(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["validate", "builtin:spheres", "-o", str(tmp_path / "v"), "--resolution", "0x5"])
    assert e.value.code == 2 and not (tmp_path / "v").exists()
    assert "--resolution 0x5" in capsys.readouterr().err


def test_manifest_resolution_of_a_validate_job(tmp_path):
    """A ``[[validate]]`` job's ``resolution = "WxH"`` is the timed frame too."""
    m = tmp_path / "m.toml"
    m.write_text(
        '[[validate]]\nscene = "builtin:spheres"\nquick = true\nruns = 1\n'
        'per_light = false\nresolution = "40x30"\n'
    )
    assert main(["-q", "batch", str(m), "-o", str(tmp_path / "out")]) == 0
    (report,) = (tmp_path / "out").rglob("report.json")
    data = json.loads(report.read_text())
    assert data["settings"]["resolution"] == [40, 30]
    assert data["scenes"][0]["timing_method"]["resolution"] == [40, 30]
