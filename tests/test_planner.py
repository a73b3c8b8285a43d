"""``--model auto``: scenes whose answer is known, the chosen configuration's
full-resolution error, honesty when nothing meets the tolerance."""

from __future__ import annotations

import pytest

from localillum.commands import main
from localillum.errors import BadInputError
from localillum.outputs.exr import read_exr
from localillum.render import render
from localillum.scene.loader import load_scene
from localillum.validation.direct import render_direct_centres
from localillum.validation.metrics import delta_e2000_mean
from localillum.validation.planner import format_table, no_slower, parse_tolerance, plan

TOL = ("delta_e2000_mean", 1.0)
RES = (128, 128)


def _full_resolution_error(spec, p, spp):
    c = p.chosen
    loaded = load_scene(spec)
    ref = render_direct_centres(loaded, spp, seed=11, resolution=RES)
    return delta_e2000_mean(render(loaded, c.at(RES)).beauty, ref.image)


def _near_pareto(p):
    """No candidate at least as accurate is faster than the choice beyond the
    timing noise of both (the planner's own notion of "as fast")."""
    c = p.chosen
    return all(no_slower(c, o) for o in p.candidates if o.error <= c.error)


def test_diffuse_sun_needs_no_shadows_no_specular_and_no_per_pixel_shading():
    # at the scene's own 256x256 the per-pixel work exceeds the per-vertex work
    # (96x96 grid); at tiny resolutions all three modes cost the same trace
    p = plan("builtin:diffuse-sun", resolution=(256, 256), tolerance=TOL)
    table = format_table(p)  # shown when an assertion fails
    assert p.met and not p.analysis.has_specular and not p.analysis.has_occluders, table
    assert p.chosen.config.shadows is False, table
    assert p.chosen.config.shading in ("flat", "gouraud"), table
    c = p.chosen
    loaded = load_scene("builtin:diffuse-sun")
    ref = render_direct_centres(loaded, 1, seed=11, resolution=(256, 256))
    assert delta_e2000_mean(render(loaded, c.at((256, 256))).beauty, ref.image) <= TOL[1]
    assert _near_pareto(p)


def test_shadowed_sphere_needs_shadows():
    p = plan("builtin:shadowed-sphere", resolution=RES, tolerance=TOL)
    assert p.met and p.chosen.config.shadows is True
    assert _full_resolution_error("builtin:shadowed-sphere", p, 1) <= TOL[1]
    assert _near_pareto(p)
    # the cheaper failures: every configuration without shadows (flat with
    # per-fragment shadows may be the runner-up since shadows left the vertices)
    assert p.runner_up is not None
    assert all(not c.passed for c in p.candidates if not c.config.shadows), format_table(p)


def test_coarse_sphere_with_tight_highlight_needs_phong_shading():
    p = plan("builtin:coarse-sphere", resolution=RES, tolerance=TOL)
    assert p.met and p.analysis.coarse_for_highlight
    assert p.chosen.config.shading == "phong"
    assert _full_resolution_error("builtin:coarse-sphere", p, 1) <= TOL[1]
    assert _near_pareto(p)


@pytest.mark.slow
def test_cornell_box_picks_enough_area_samples():
    p = plan("builtin:cornell-box", resolution=RES, tolerance=TOL)
    assert p.met and p.chosen.area_samples is not None
    fewer = [
        c
        for c in p.candidates
        if c.config == p.chosen.config and (c.area_samples or 0) < p.chosen.area_samples
    ]
    assert fewer and all(not c.passed for c in fewer)  # fewer samples would not do
    assert _full_resolution_error("builtin:cornell-box", p, 512) <= TOL[1]
    assert _near_pareto(p)


def test_calibration_is_cached_per_scene_content():
    a = plan("builtin:coarse-sphere", resolution=(64, 64), tolerance=TOL)
    b = plan("builtin:coarse-sphere", resolution=(64, 64), tolerance=TOL)
    assert b.cached and b.chosen.label == a.chosen.label


def test_cli_auto_explains_and_records_the_choice(tmp_path, capsys):
    out = tmp_path / "auto.exr"
    assert (
        main(
            [
                "render",
                "builtin:shadowed-sphere",
                "-o",
                str(out),
                "--model",
                "auto",
                "--resolution",
                "64x64",
                "--explain",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "auto: chose" in err and "analysis:" in err and "verdict" in err
    _, attrs = read_exr(out)
    assert attrs["localillum.auto.choice"] == "phong/shadows"
    assert "runner-up" in attrs["localillum.auto.summary"]
    assert float(attrs["localillum.auto.predicted_error"]) <= 1.0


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


@pytest.mark.parametrize(
    "text", ["rmse=1", "delta_e2000_mean", "flip_mean=-1", "flip_mean=nan", "delta_e2000_mean=abc"]
)
def test_bad_tolerance_is_bad_input(text):
    with pytest.raises(BadInputError, match="--tolerance"):
        parse_tolerance(text)
