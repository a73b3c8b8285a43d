"""The per-light breakdown on every documentation scene with two or more
emitters (issue 18, "must show": every ``validate`` report's per-light
images sum to its total).

For each scene and configuration, the images are rendered here, not taken
from the breakdown: the local image of light j is the ``ambient + diffuse +
specular`` layers of the scene lit by light j alone
(:meth:`~localillum.scene.loader.LoadedScene.with_emitters`), and

- Σ_j L_j + ``emission`` equals the full render's ``beauty`` to float32
  rounding (:data:`SUM_RTOL`; every configuration here is additive: light
  transport and every local term are linear in the emitters);
- the ``emission`` layer is what Mitsuba's own sensor (the scene loaded by
  Mitsuba at that film) sees of the emitters at the pixel centres
  (``si.emitter(scene).eval(si)``; at 1 spp), so the emission taken out of the
  breakdown is the emission, not a share of some light's lighting;
- the breakdown (report.json's ``per_light``) states it: ``additive``, its
  ``sum_residual`` within the bound, ``emission_excluded``, and each light's
  ``local_luminance`` is that of L_j here.

One scene goes through ``li.validate`` whole, so report.json (checked
against its schema by the report builder) carries the same statement.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_corpus_framing import (
    CORPUS,
    FULL,
    NOT_LOADABLE,
    SCENES,
    load_with_defines,
    mitsuba_scene,
)

#: a small film of the corpus' 4:3 aspect (docs scenes are 4:3, 3:2, 1:1)
RESOLUTION = (16, 12)
#: configurations broken down: the defaults (SH9 environment with its
#: occlusion rays, shadows, pixel centres), and Blinn-Phong everywhere with
#: the classic formulas, ambient occlusion and 2 spp through the film's filter
#: (Gouraud and flat shading refuse the analytic shapes most of these have)
CONFIGS = (
    {},
    {"model": "blinn-phong", "normalization": "classic", "ao_samples": 4, "spp": 2},
)
#: Σ_j L_j + emission against beauty: float32 rounding of a sum of at most
#: ~10 terms, relative to the image's peak
SUM_RTOL = 1e-5
#: the local emission layer at 1 spp against Mitsuba's emitter.eval at the
#: same pixel-centre rays (float32 evaluation of the same expression)
EMISSION_RTOL = 1e-5
#: Rec. 709 luminance
Y = np.array([0.2126, 0.7152, 0.0722])
#: layers a breakdown adds up
PARTS = "beauty,ambient,diffuse,specular,emission"


def _local(layers) -> np.ndarray:
    return sum(layers[k].astype(np.float64) for k in ("ambient", "diffuse", "specular"))


def _mitsuba_visible_emission(path, defines) -> np.ndarray:
    """Radiance of the emitters that Mitsuba's own sensor's pixel-centre rays
    see (H, W, 3), through the scene Mitsuba loads at :data:`RESOLUTION`."""
    import mitsuba as mi
    from test_corpus_framing import _pixel_positions, _rgb

    scene, hide = mitsuba_scene(path, RESOLUTION, defines)
    w, h = RESOLUTION
    if hide:
        return np.zeros((h, w, 3))
    sensor = scene.sensors()[0]
    pos = _pixel_positions(RESOLUTION, 1)
    ray, _ = sensor.sample_ray(mi.Float(sensor.shutter_open()), 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    return _rgb(mi.Color3f(si.emitter(scene).eval(si))).reshape(h, w, 3)


@pytest.mark.slow
@pytest.mark.skipif(CORPUS is None, reason="shared/scenes/mitsuba-data is not beside the repo")
@pytest.mark.parametrize("name", SCENES)
def test_per_light_images_and_emission_sum_to_the_render(name):
    from localillum.renderer import RenderConfig
    from localillum.renderer import render as render_layers
    from localillum.validation.per_light import BREAKDOWN_SUM_RTOL, light_breakdown

    if name in NOT_LOADABLE:
        pytest.skip(NOT_LOADABLE[name])
    path = CORPUS / name
    loaded, defines = load_with_defines(path)
    n = len(loaded.emitter_keys)
    if n < 2:
        pytest.skip(f"{n} emitter: no breakdown to add up")
    emission_mitsuba = _mitsuba_visible_emission(path, defines)
    entry = {"resolution": list(RESOLUTION), "reference": {"spp": 4}, "results": []}
    # one configuration per scene, alternating (both on ~8 scenes each): each
    # adds n + 2 renders' kernels to compile, minutes on a cold 2-core machine
    for config in CONFIGS if FULL else [CONFIGS[SCENES.index(name) % len(CONFIGS)]]:
        cfg = RenderConfig(**config, resolution=RESOLUTION, layers=PARTS)
        full = render_layers(loaded, cfg).layers
        beauty, emission = full["beauty"].astype(np.float64), full["emission"].astype(np.float64)
        scale = max(np.abs(beauty).max(), 1e-30)
        if cfg.spp == 1:  # at more, the film's filter averages the emission too
            assert np.abs(emission - emission_mitsuba).max() <= EMISSION_RTOL * scale, name
        per = [_local(render_layers(loaded.with_emitters([j]), cfg).layers) for j in range(n)]
        residual = np.abs(sum(per) + emission - beauty).max() / scale
        assert residual <= SUM_RTOL, (name, config, residual)
        pl = light_breakdown(loaded, entry, use_cache=False, config=config)
        assert pl["additive"] and pl["emission_excluded"], (name, config, pl["sum_residual"])
        assert pl["sum_residual"] <= BREAKDOWN_SUM_RTOL, (name, config, pl["sum_residual"])
        assert [x["emitter"] for x in pl["lights"]] == loaded.emitter_keys
        got = [x["local_luminance"] for x in pl["lights"]]
        want = [float((img @ Y).sum()) for img in per]
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-9 * scale, err_msg=name)


@pytest.mark.slow
@pytest.mark.skipif(CORPUS is None, reason="shared/scenes/mitsuba-data is not beside the repo")
def test_validate_report_states_that_the_per_light_images_add_up(tmp_path):
    """``li.validate`` of a docs scene with a visible ``constant`` sky and
    two spot lights: report.json's ``per_light`` (schema-checked when built)
    says the images add up, and its lights' luminances without emission add
    up with the emission to the render's."""
    import localillum as li

    report = li.validate(
        str(CORPUS / "emitter_spot_no_texture.xml"),
        quick=True,
        max_side=16,
        reference_spp=4,
        runs=1,
        cache=False,
        per_light=True,
    ).to_dict()
    scene = report["scenes"][0]
    pl = scene["per_light"]
    assert pl["additive"] and pl["emission_excluded"] and pl["sum_residual"] <= 1e-4, pl
    assert len(pl["lights"]) == 3 and all(x["local_luminance"] > 0 for x in pl["lights"])
    assert tuple(scene["resolution"]) == (16, 12)
