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


_THINLENS = """<scene version="3.0.0">
 <sensor type="thinlens"><float name="fov" value="40"/>
  <float name="aperture_radius" value="0.3"/><float name="focus_distance" value="10"/>
  <transform name="to_world"><lookat origin="0,1,4" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/>
   <rfilter type="box"/></film>
 </sensor>
 <emitter type="point"><point name="position" x="1" y="3" z="2"/>
  <rgb name="intensity" value="20"/></emitter>
 <shape type="sphere"><float name="radius" value="0.6"/><bsdf type="diffuse"/></shape>
 <shape type="rectangle"><transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/>
  <translate y="-0.6"/></transform><bsdf type="diffuse"/></shape>
</scene>"""


def test_box_filter_reference_of_a_thinlens_camera_has_its_depth_of_field(tmp_path):
    """A thinlens camera focused 10 away from a sphere 4 away (aperture 0.3):
    the box-filter reference (``localillum reference`` without
    ``--pixel-centres``) agrees with Mitsuba ``direct`` through the sensor
    with its aperture sampled, in each block of a 4 × 4 grid (|z| < 5; it
    traced through the aperture's centre, a pinhole: |z| up to 9.8, the mean
    absolute difference to ``mi.render`` at 256 spp 9.1 % instead of 3.1 %)."""
    import mitsuba as mi
    from test_corpus_framing import Y, block_z, luminance_variance, mitsuba_direct

    path = tmp_path / "thinlens.xml"
    path.write_text(_THINLENS)
    res, spp = (32, 24), 64
    ref = get_reference(load_scene(str(path)), spp, 1, use_cache=False, pixel_centres=False)
    mean, var = mitsuba_direct(mi.load_file(str(path)), False, res, spp, seed=777)
    a, var_a = ref.image.astype(np.float64) @ Y, luminance_variance(ref.variance)
    b, var_b = mean @ Y, luminance_variance(var)
    assert np.abs(block_z(a, var_a, b, var_b, 4)).max() < 5.0
