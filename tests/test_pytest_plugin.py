"""The pytest plugin (localillum/pytest_plugin.py), run as a user runs it:
the example test of examples/ passes, fails on a changed render (naming the
metrics and a folder with the images) and updates with --localillum-update."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "test_user_regression.py"


@pytest.fixture
def user_project(pytester):
    pytester.makepyfile(test_user_regression=EXAMPLE.read_text())
    return pytester


def _run(pytester, *args):
    # a subprocess: Mitsuba, Dr.Jit and NumPy's extension modules load once per process
    return pytester.runpytest_subprocess("-p", "localillum.pytest_plugin", "-q", *args)


@pytest.mark.slow  # five pytest processes, each importing Mitsuba (~60 s on 2 shared cores)
def test_example_passes_fails_on_a_changed_render_and_updates(user_project):
    p = user_project
    # no baseline yet: fails and says how to make one
    r = _run(p)
    r.assert_outcomes(failed=2)
    assert "--localillum-update" in r.stdout.str()
    # --localillum-update writes them; then the same renders pass
    _run(p, "--localillum-update").assert_outcomes(passed=2)
    base = p.path / "baselines" / "test_user_regression"
    assert sorted(x.name for x in base.iterdir()) == [
        "test_spheres_gouraud_within_a_looser_tolerance.exr",
        "test_spheres_phong.exr",
    ]
    _run(p).assert_outcomes(passed=2)
    # a changed render (flat instead of phong shading) fails with the metrics and images
    src = p.path / "test_user_regression.py"
    src.write_text(src.read_text().replace('shading="phong"', 'shading="flat"'))
    r = _run(p)
    r.assert_outcomes(passed=1, failed=1)
    out = r.stdout.str()
    assert "test_spheres_phong.exr differs: delta_e2000_mean" in out
    folder = p.path / "localillum-results" / "test_user_regression.py_test_spheres_phong" / "check1"
    assert str(folder) in out.replace("\n", "")
    assert {x.name for x in folder.iterdir()} >= {
        "actual.exr",
        "baseline.exr",
        "error.exr",
        "error_flip.png",
        "error_delta_e.png",
        "actual.png",
        "baseline.png",
    }
    # accepted with --localillum-update (the baseline is the new render)
    _run(p, "--localillum-update").assert_outcomes(passed=2)
