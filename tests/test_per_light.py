"""The per-light breakdown with visible emitters (issue 18 item 2): each
light's images exclude emission, so its bias is that of its lighting alone,
and the per-light local images plus the ``emission`` layer sum to the render.

The by-hand figures: the local image of light j alone is its ambient +
diffuse + specular layers; its reference is Mitsuba ``direct`` with emitter j
alone and ``hide_emitters`` (the same seeds and rays: the emission term draws
no samples), so nothing of the breakdown's own subtraction is reused."""

from __future__ import annotations

import numpy as np
import pytest

from localillum.renderer import RenderConfig
from localillum.renderer import render as render_layers
from localillum.scene.loader import load_scene, scene_copy_with_emitter
from localillum.validation.direct import _direct, pixel_centre_rays, sample_direct
from localillum.validation.metrics import LUMINANCE_WEIGHTS
from localillum.validation.per_light import light_breakdown

SCENE = """<scene version="3.0.0">
 <sensor type="perspective"><float name="fov" value="60"/>
  <transform name="to_world"><lookat origin="0,1.2,3.5" target="0,0.4,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="18"/></film>
 </sensor>
 <emitter type="constant" id="sky"><rgb name="radiance" value="0.3"/></emitter>
 <emitter type="point" id="key"><point name="position" x="-1" y="2.5" z="1.5"/>
  <rgb name="intensity" value="6"/></emitter>
 <shape type="rectangle" id="lamp_shape">
  <transform name="to_world"><scale value="0.4"/><rotate x="1" angle="90"/>
   <translate y="1.6"/></transform>
  <emitter type="area" id="lamp"><rgb name="radiance" value="12"/></emitter>
 </shape>
 <shape type="rectangle" id="panel_shape">
  <transform name="to_world"><scale value="0.3"/><translate x="1.0" y="0.7" z="0.2"/></transform>
  <emitter type="area" id="panel"><rgb name="radiance" value="5"/></emitter>
 </shape>
 <shape type="sphere"><float name="radius" value="0.4"/><point name="center" x="0" y="0.4" z="0"/>
  <bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
 <shape type="rectangle" id="floor">
  <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
  <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf></shape>
</scene>"""

SPP = 16
CONFIG = {"shadows": True, "spp": 1, "area_samples": 16}


@pytest.fixture(scope="module")
def breakdown(tmp_path_factory):
    path = tmp_path_factory.mktemp("pl") / "scene.xml"
    path.write_text(SCENE)
    loaded = load_scene(str(path))
    entry = {"resolution": [24, 18], "reference": {"spp": SPP}, "results": []}
    return loaded, light_breakdown(loaded, entry, use_cache=False, config=CONFIG)


def test_lamps_and_sky_are_in_view(breakdown):
    loaded, _ = breakdown
    out = render_layers(loaded, RenderConfig(**CONFIG, resolution=(24, 18), layers="all"))
    em = out.layers["emission"]
    assert (em > 10).any() and (np.abs(em - 0.3) < 1e-6).any()  # lamp and sky seen


def test_biases_match_a_by_hand_computation(breakdown):
    loaded, pl = breakdown
    Y = np.asarray(LUMINANCE_WEIGHTS, np.float64)
    res = (24, 18)
    cfg = RenderConfig(**CONFIG, resolution=res, layers="all")
    rays = pixel_centre_rays(loaded, res)
    by = {x["emitter"]: x for x in pl["lights"]}
    assert set(by) == {"sky", "key", "lamp", "panel"}
    for j, key in enumerate(loaded.emitter_keys):
        layers = render_layers(loaded.with_emitters([j]), cfg).layers
        local = sum(layers[k].astype(np.float64) for k in ("ambient", "diffuse", "specular"))
        scene = scene_copy_with_emitter(loaded, key)
        ref, _ = sample_direct(scene, rays, SPP, 7919 * j, _direct(hide_emitters=True))
        bias = (local @ Y).sum() / (ref @ Y).sum() - 1.0
        assert by[key]["bias"] == pytest.approx(bias, abs=1e-5), key
        assert abs(by[key]["bias"]) < 0.9, key  # before: +7000 % for a lit lamp's light


def test_per_light_images_plus_emission_sum_to_the_render(breakdown):
    _, pl = breakdown
    assert pl["emission_excluded"] is True
    assert pl["additive"] and pl["sum_residual"] <= 1e-5


@pytest.mark.parametrize("config", [{"ao_samples": 4, "spp": 2}, {"ao_samples": 1, "spp": 3}])
def test_breakdown_with_ambient_occlusion_at_several_spp_adds_up(breakdown, config):
    """Ambient occlusion draws rays only where there is an ambient term (the
    sky here), so with one random stream per pixel the film samples of the
    render with the sky and of the lamps alone fell elsewhere: the per-light
    images summed to the render only within 9.3 % / 4.7 % of its peak here
    (18 % on the docs' ``shape_sphere_light_mesh.xml``) instead of float
    rounding, and each light's bias mixed its error with other samples'
    noise. The film and the AO rays draw from separate streams now."""
    loaded, _ = breakdown
    entry = {"resolution": [24, 18], "reference": {"spp": SPP}, "results": []}
    pl = light_breakdown(loaded, entry, use_cache=False, config={**CONFIG, **config})
    assert pl["additive"] and pl["sum_residual"] <= 1e-5, pl["sum_residual"]
