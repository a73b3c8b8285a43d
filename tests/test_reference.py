"""Mitsuba references: per-emitter sums, variance estimates, the cache."""

from __future__ import annotations

import numpy as np
import pytest

from localillum.commands import main
from localillum.outputs.exr import read_exr
from localillum.scene.loader import load_scene
from localillum.validation.direct import render_direct, render_direct_centres
from localillum.validation.references import get_reference

#: the variance estimate must agree with seed-to-seed scatter to this ratio
VARIANCE_RATIO = 0.15
RES = (48, 32)


@pytest.fixture(scope="module")
def ambient():
    return load_scene("builtin:spheres-ambient")


@pytest.mark.parametrize("pixel_centres", [True, False])
def test_variance_of_the_mean_matches_seed_to_seed_scatter(ambient, pixel_centres):
    a = render_direct_centres(ambient, 32, seed=1, resolution=RES, pixel_centres=pixel_centres)
    b = render_direct_centres(ambient, 32, seed=2, resolution=RES, pixel_centres=pixel_centres)
    empirical = np.mean((a.image.astype(np.float64) - b.image) ** 2) / 2
    estimate = 0.5 * (a.variance.mean() + b.variance.mean())
    assert abs(estimate / empirical - 1) < VARIANCE_RATIO


def test_delta_light_reference_is_deterministic_and_equals_mitsuba_film():
    loaded = load_scene("builtin:spheres")
    a = render_direct_centres(loaded, 1, seed=1, resolution=RES)
    b = render_direct_centres(loaded, 1, seed=2, resolution=RES)
    assert np.array_equal(a.image, b.image)  # delta lights: no randomness at all
    film = render_direct(loaded, resolution=RES)  # mi.render, stratified pixel centres, box filter
    assert np.allclose(a.image, film.image, rtol=1e-5, atol=1e-7)
    assert sorted(a.per_emitter) == sorted(loaded.emitter_keys)


def test_reference_cache_and_cli(tmp_path, ambient, monkeypatch, capsys):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    first = get_reference(ambient, 8, seed=3, resolution=RES)
    again = get_reference(ambient, 8, seed=3, resolution=RES)
    assert not first.cached and again.cached
    assert np.array_equal(first.image, again.image)
    out = tmp_path / "ref.exr"
    args = [
        "reference",
        "builtin:spheres-ambient",
        "-o",
        str(out),
        "--spp",
        "8",
        "--resolution",
        "48x32",
    ]
    assert main(args) == 0 and main(args) == 0
    assert "(cached)" in capsys.readouterr().err
    layers, attrs = read_exr(out)
    assert {"beauty", "variance"} <= set(layers) and attrs["localillum.reference"] == "box-filter"
