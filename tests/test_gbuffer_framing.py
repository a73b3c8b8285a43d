"""Framing on a film of another size (issue 18 item 1): ``make_sensor`` gives
the sensor the horizontal field of view Mitsuba's ``parse_fov`` gives it on
that film (``fov_axis`` x, y, diagonal, smaller, larger; a focal length is a
diagonal field of view; no field of view at all is a 50 mm lens), an
orthographic sensor keeps its width, and a cropped film keeps its window.

The oracle is Mitsuba itself: the same scene written with the new film size,
loaded by ``mi.load_string`` (no localillum code in between)."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import localillum as li
from localillum.errors import BadInputError
from localillum.gbuffer import make_sensor
from localillum.scene.loader import load_scene

CAMERAS = {
    **{
        a: f'<float name="fov" value="40"/><string name="fov_axis" value="{a}"/>'
        for a in ("x", "y", "diagonal", "smaller", "larger")
    },
    "focal_length": '<string name="focal_length" value="35mm"/>',
    "no_fov": "",  # Mitsuba's default: a 50 mm lens (diagonal)
    "thinlens": '<float name="fov" value="40"/><string name="fov_axis" value="smaller"/>'
    '<float name="aperture_radius" value="0.05"/><float name="focus_distance" value="4"/>',
    "orthographic": "",
}


def _xml(camera: str, film: tuple[int, int], crop: str = "") -> str:
    typ = {"orthographic": "orthographic", "thinlens": "thinlens"}.get(camera, "perspective")
    scale = '<scale x="1.5" y="1.5"/>' if typ == "orthographic" else ""
    return f"""<scene version="3.0.0">
 <integrator type="direct"/>
 <sensor type="{typ}">{CAMERAS[camera]}
  <transform name="to_world">{scale}<lookat origin="0,1,4" target="0,0,0" up="0,1,0"/></transform>
  <sampler type="stratified"><integer name="sample_count" value="1"/>
   <boolean name="jitter" value="false"/></sampler>
  <film type="hdrfilm">
   <integer name="width" value="{film[0]}"/><integer name="height" value="{film[1]}"/>
   {crop}<rfilter type="box"/></film>
 </sensor>
 <emitter type="point"><point name="position" x="1" y="3" z="2"/>
  <rgb name="intensity" value="20"/></emitter>
 <shape type="sphere"><float name="radius" value="0.6"/><bsdf type="diffuse"/></shape>
 <shape type="rectangle">
  <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/>
   <translate y="-0.6"/></transform>
  <bsdf type="diffuse"/>
 </shape>
</scene>"""


def _rays(sensor):
    u = np.linspace(0.02, 0.98, 9)
    uu, vv = np.meshgrid(u, u)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(uu.ravel(), vv.ravel()), mi.Point2f(0.3, 0.7))
    return np.asarray(ray.o).T, np.asarray(ray.d).T


@pytest.mark.parametrize("camera", list(CAMERAS))
@pytest.mark.parametrize("film", [(40, 30), (30, 40)])
@pytest.mark.parametrize("resolution", [(48, 24), (24, 48), (40, 40)])
def test_resized_sensor_traces_mitsubas_rays(tmp_path, camera, film, resolution):
    path = tmp_path / "scene.xml"
    path.write_text(_xml(camera, film))
    loaded = load_scene(str(path))
    got = make_sensor(loaded.sensor, resolution)
    want = mi.load_string(_xml(camera, resolution)).sensors()[0]
    (o1, d1), (o2, d2) = _rays(got), _rays(want)
    np.testing.assert_allclose(d1, d2, atol=2e-6)
    np.testing.assert_allclose(o1, o2, atol=2e-6)


@pytest.mark.parametrize("camera", ["smaller", "focal_length", "y", "orthographic"])
@pytest.mark.parametrize("resolution", [(48, 24), (20, 40)])
def test_render_at_other_aspect_equals_mitsuba_direct_on_that_film(tmp_path, camera, resolution):
    """A delta light on diffuse surfaces with shadows: the local model is
    Mitsuba's ``direct`` at pixel centres, so the images agree pixel by pixel
    (before the fix: the lamp-lit floor framed 1.3-1.9x too close)."""
    path = tmp_path / "scene.xml"
    path.write_text(_xml(camera, (32, 24)))
    img = li.render(str(path), resolution=resolution, shadows=True).beauty
    ref = np.asarray(mi.render(mi.load_string(_xml(camera, resolution)), spp=1))[..., :3]
    assert img.shape == ref.shape
    assert img.mean() / ref.mean() == pytest.approx(1.0, abs=1e-4)
    assert np.mean(np.abs(img - ref) > 1e-3) < 0.01  # silhouette pixels at most


def test_traverse_edit_of_fov_keeps_the_axis(tmp_path):
    """An ``x_fov`` set through ``mi.traverse`` is the field of view at the
    film's own aspect; at another aspect the XML's axis still applies."""
    path = tmp_path / "scene.xml"
    path.write_text(_xml("y", (40, 30)))
    loaded = load_scene(str(path))
    params = mi.traverse(loaded.sensor)
    new_x = float(np.degrees(2 * np.arctan(np.tan(np.radians(15.0)) * 40 / 30)))  # y: 30°
    params["x_fov"] = new_x
    params.update()
    got = make_sensor(loaded.sensor, (24, 48))
    want = mi.load_string(_xml("y", (24, 48)).replace('value="40"/><string', 'value="30"/><string'))
    (_, d1), (_, d2) = _rays(got), _rays(want.sensors()[0])
    np.testing.assert_allclose(d1, d2, atol=1e-5)


def test_cropped_film_keeps_its_window(tmp_path):
    crop = (
        '<integer name="crop_offset_x" value="10"/><integer name="crop_offset_y" value="6"/>'
        '<integer name="crop_width" value="20"/><integer name="crop_height" value="15"/>'
    )
    path = tmp_path / "scene.xml"
    path.write_text(_xml("x", (40, 30), crop))
    loaded = load_scene(str(path))
    assert loaded.film_resolution == (20, 15)
    want = mi.load_string(_xml("x", (40, 30), crop)).sensors()[0]
    for res, scale in (((20, 15), 1), ((40, 30), 2)):
        got = make_sensor(loaded.sensor, res)
        assert tuple(got.film().crop_size()) == res
        assert tuple(got.film().crop_offset()) == (10 * scale, 6 * scale)
        (_, d1), (_, d2) = _rays(got), _rays(want)
        np.testing.assert_allclose(d1, d2, atol=2e-6)
    with pytest.raises(BadInputError, match="crop window 20x15"):
        make_sensor(loaded.sensor, (17, 15))


def test_a_sensor_at_a_freed_sensors_address_keeps_its_own_framing(tmp_path):
    """Found (CI): a scene with ``fov_axis="smaller"`` loaded and freed, then
    ``mi.load_file`` of another: its sensor, allocated at the freed one's
    address, was framed with the first scene's field of view (the registry of
    parsed fields of view was keyed by address alone), 1.8x brighter, exit 0.
    Each round frees a registered sensor and makes one outside the loader;
    its rays at another aspect are Mitsuba's for that film."""
    import gc

    first, other = tmp_path / "first.xml", tmp_path / "other.xml"
    first.write_text(_xml("smaller", (30, 40)))
    other.write_text(_xml("x", (40, 30)))
    resolution = (48, 24)
    wide = tmp_path / "wide.xml"
    wide.write_text(_xml("x", resolution))
    want = _rays(mi.load_file(str(wide)).sensors()[0])
    for _ in range(8):
        loaded = load_scene(first)
        del loaded
        gc.collect()
        theirs = mi.load_file(str(other))
        got = _rays(make_sensor(theirs.sensors()[0], resolution))
        np.testing.assert_allclose(got[1], want[1], atol=1e-5)
        del theirs
        gc.collect()
