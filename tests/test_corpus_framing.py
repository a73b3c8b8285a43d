"""Framing on films of another aspect ratio, on every documentation scene
(issue 18, "must show"): ``--resolution`` / ``--max-side`` re-create the
sensor (:func:`localillum.gbuffer.make_sensor`); the oracle is the scene
loaded *by Mitsuba* with its film's ``width`` and ``height`` changed in the
parse (``mi.parser``: the properties as the XML would give them, includes
and ``$parameters`` resolved by Mitsuba), so no localillum code frames it.

Per scene and per film (wide 32×16 and tall 16×32; the corpus' films are
4:3, 1:1 and 3:2):

- the G-buffer: localillum's pixel-centre coverage and hit positions
  (:func:`~localillum.gbuffer.trace_frame`) equal Mitsuba's sensor's
  pixel-centre rays intersected with the same scene;
- the reference (``localillum reference --resolution``:
  :func:`~localillum.validation.references.get_reference`, box filter) agrees
  with Mitsuba ``direct`` through Mitsuba's sensor (uniform positions in each
  pixel, the aperture sampled, one emitter picked per sample) in mean
  luminance and in each block of a 4 × 4 grid (where zoom or crop shows):
  ``|z| < Z_BOUND``, z the difference over the standard error from both
  images' per-pixel sample variances.

Scenes that neither Mitsuba (in this variant) nor localillum can load are
:data:`NOT_LOADABLE`, each with its reason; the test checks both refuse them.

Framing is a function of the sensor and the film alone, and the 86 loadable
scenes have 10 distinct ones (66 share ``include/matpreview.xml``'s). Rendering every
scene costs ~40 minutes of kernel compilation on a cold 2-core machine, so by
default a scene whose sensor and film equal (:func:`sensor_signature`, their
parsed properties) those of a scene checked before it in this run asserts
that equality instead of rendering again; ``LOCALILLUM_CORPUS_FULL=1``
renders every scene (measured once: 86 passed, 11 refused by both). A scene
run alone (``-k NAME``) is always rendered.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path

import numpy as np
import pytest
from test_corpus import CORPUS, SCENES, corpus_table  # the corpus walk's tool and scenes

#: films of an aspect ratio none of the corpus' films has (4:3, 1:1, 3:2);
#: 4 × 4 blocks of 8 × 4 and 4 × 8 pixels
RESOLUTIONS = ((32, 16), (16, 32))
#: samples per pixel of both estimates (32 per pixel, 1024 per block)
SPP = 32
#: |z| bound of each of the 17 luminance tests (image mean, 16 blocks) per
#: film: about 2 900 tests over the corpus, a Gaussian false alarm
#: probability of 6e-7 each (0.2 % for the whole corpus); a zoom or crop of a
#: few per cent moves blocks by tens of standard errors
Z_BOUND = 5.0
#: pixel-centre hit positions [scene units, the corpus' scenes span ~1-10]:
#: the same ray in float32, intersected with the same geometry
POSITION_ATOL = 1e-4
#: pixels whose coverage may differ: a ray grazing a silhouette edge
COVERAGE_PIXELS = 1
#: Rec. 709 luminance
Y = np.array([0.2126, 0.7152, 0.0722])

_MISSING = "a file it reads is not in the data repository's copy"
#: scene → why neither Mitsuba nor localillum loads it here (checked)
NOT_LOADABLE = {
    "bsdf_hair_blonde.xml": f"material_hair.m3hair: {_MISSING}",
    "bsdf_hair_brown.xml": f"material_hair.m3hair: {_MISSING}",
    "bsdf_measured_polarized_fakegold.xml": "measured_polarized needs a spectral variant",
    "bsdf_measured_polarized_fakegold_stokes.xml": f"pbsdfs/*.pbsdf: {_MISSING}",
    "bsdf_measured_polarized_gold.xml": "measured_polarized needs a spectral variant",
    "bsdf_measured_polarized_gold_stokes.xml": f"pbsdfs/*.pbsdf: {_MISSING}",
    "bsdf_pplastic_diffuse_stokes.xml": "the stokes integrator needs a polarized variant",
    "bsdf_pplastic_specular_stokes.xml": "the stokes integrator needs a polarized variant",
    "integrator_stokes_cbox.xml": "the stokes integrator needs a polarized variant",
    "sensor_orthographic.xml": f"meshes/matpreview.serialized: {_MISSING}",
    "sensor_orthographic_2.xml": f"cbox_luminaire.obj: {_MISSING}",
}


def load_with_defines(scene: Path):
    """localillum's load of a corpus scene and the ``-D`` values it needed for
    the ``$parameters`` the scene leaves undefined (as the corpus walk:
    :data:`corpus_table.PARAMETER_VALUES`)."""
    from localillum.errors import BadInputError
    from localillum.scene.loader import load_scene

    defines: dict[str, str] = {}
    while True:
        try:
            return load_scene(str(scene), defines), defines
        except BadInputError as e:
            m = corpus_table._UNDEFINED.search(str(e))
            if m is None or m.group(1) in defines:
                raise
            defines[m.group(1)] = corpus_table.PARAMETER_VALUES.get(m.group(1), "1")


@contextlib.contextmanager
def _files_of(scene: Path):
    """Mitsuba's file resolver with the scene's folder first (as
    ``mi.load_file`` has it while it parses and instantiates)."""
    import mitsuba as mi

    resolver = mi.FileResolver(mi.file_resolver())
    resolver.prepend(str(scene.parent))
    previous = mi.file_resolver()
    mi.set_file_resolver(resolver)
    try:
        yield
    finally:
        mi.set_file_resolver(previous)


def mitsuba_scene(scene: Path, resolution: tuple[int, int], defines: dict):
    """The scene as Mitsuba loads it with its film ``resolution`` pixels
    (``mi.load_file(optimize=False)`` with the film node's ``width`` and
    ``height`` replaced in the parse), and its integrator's ``hide_emitters``."""
    import mitsuba as mi

    config = mi.parser.ParserConfig(mi.variant())
    config.merge_equivalent = config.merge_meshes = False
    with _files_of(scene):
        state = mi.parser.parse_file(config, str(scene), **defines)
        films = [n for n in state.nodes if n.type == mi.ObjectType.Film]
        assert len(films) == 1, f"{scene.name}: {len(films)} films"
        films[0].props["width"], films[0].props["height"] = resolution
        integrators = [n for n in state.nodes if n.type == mi.ObjectType.Integrator]
        hide = bool(integrators[0].props.get("hide_emitters", False)) if integrators else False
        mi.parser.transform_all(config, state)
        loaded = mi.parser.instantiate(config, state)
    return loaded, hide


#: render every scene, not one per distinct sensor and film
FULL = os.environ.get("LOCALILLUM_CORPUS_FULL", "") not in ("", "0")
#: sensor signature → the scene of this run whose framing was checked with it
_CHECKED: dict[str, str] = {}


def sensor_signature(scene: Path, defines: dict) -> str:
    """The parsed properties of the scene's sensors and films (includes and
    ``$parameters`` resolved by Mitsuba's parser; references to other nodes,
    whose indices differ between files, left out): equal signatures frame
    every film size alike."""
    import mitsuba as mi

    with _files_of(scene):
        state = mi.parser.parse_file(mi.parser.ParserConfig(mi.variant()), str(scene), **defines)
    kinds = (mi.ObjectType.Sensor, mi.ObjectType.Film)
    props = [repr(n.props) for n in state.nodes if n.type in kinds]
    return re.sub(r".*resolved ref.*\n?", "", "\n".join(props))


def _pixel_positions(resolution, spp: int, sampler=None):
    """Film positions in [0, 1)² of ``spp`` samples per pixel, pixel-major:
    pixel centres (no sampler) or uniform in each pixel."""
    import drjit as dr
    import mitsuba as mi

    w, h = resolution
    pix = dr.arange(mi.UInt32, w * h * spp) // spp
    y = pix // w
    x = pix - y * w
    offset = mi.Point2f(0.5) if sampler is None else sampler.next_2d()
    return (mi.Point2f(mi.Float(x), mi.Float(y)) + offset) * mi.ScalarVector2f(1 / w, 1 / h)


def _rgb(c) -> np.ndarray:
    return np.stack([np.asarray(c.x, np.float64), np.asarray(c.y), np.asarray(c.z)], -1)


def mitsuba_direct(scene, hide: bool, resolution, spp: int, seed: int):
    """Mitsuba ``direct`` through the scene's own sensor, box-filtered: per
    pixel the mean and the variance of the mean (H, W, 3) of ``spp`` samples
    at uniform film positions (and aperture positions) in the pixel."""
    import mitsuba as mi

    w, h = resolution
    sensor = scene.sensors()[0]
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, w * h * spp)
    pos = _pixel_positions(resolution, spp, sampler)
    time = mi.Float(sensor.shutter_open())
    ray, _ = sensor.sample_ray(time, sampler.next_1d(), pos, sampler.next_2d())
    integrator = mi.load_dict({"type": "direct", "hide_emitters": hide})
    L, _, _ = integrator.sample(scene, sampler, ray)
    a = _rgb(L).reshape(h, w, spp, 3)
    assert np.isfinite(a).all()
    return a.mean(2), a.var(2, ddof=1) / spp


def mitsuba_gbuffer(scene, resolution):
    """Coverage (H·W,) and hit positions (H·W, 3) of the scene's own sensor's
    pixel-centre rays (through the aperture's centre)."""
    import mitsuba as mi

    sensor = scene.sensors()[0]
    pos = _pixel_positions(resolution, 1)
    ray, _ = sensor.sample_ray(mi.Float(sensor.shutter_open()), 0.5, pos, mi.Point2f(0.5))
    si = scene.ray_intersect(ray)
    return np.asarray(si.is_valid()), _rgb(si.p)


def luminance_variance(var: np.ndarray) -> np.ndarray:
    """An upper bound of the variance of the luminance from per-channel
    variances (H, W, 3): (Σ_c Y_c σ_c)², Cauchy-Schwarz (the channels of one
    sample are correlated, and only their variances are kept)."""
    return (np.sqrt(np.maximum(var.astype(np.float64), 0.0)) @ Y) ** 2


def block_z(a, var_a, b, var_b, grid: int) -> np.ndarray:
    """z of the difference of the block means of images ``a`` and ``b``
    (H, W) on a ``grid`` × ``grid`` block grid, from the per-pixel variances
    of the means (pixels independent): (grid, grid)."""
    h, w = a.shape
    n = (h // grid) * (w // grid)

    def blocks(x):
        return x.reshape(grid, h // grid, grid, w // grid).sum(axis=(1, 3)) / n

    diff = blocks(a) - blocks(b)
    se = np.sqrt((blocks(var_a) + blocks(var_b)) / n)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(se > 0, diff / se, np.where(diff == 0, 0.0, np.inf))


@pytest.mark.slow
@pytest.mark.skipif(CORPUS is None, reason="shared/scenes/mitsuba-data is not beside the repo")
@pytest.mark.parametrize("name", SCENES)
def test_docs_scene_on_another_aspect_is_framed_as_mitsuba_frames_it(name):
    import mitsuba as mi

    from localillum.errors import BadInputError
    from localillum.gbuffer import trace_frame
    from localillum.validation.references import get_reference

    path = CORPUS / name
    if name in NOT_LOADABLE:
        with pytest.raises(BadInputError):
            load_with_defines(path)
        with pytest.raises(Exception):  # noqa: B017 (whatever Mitsuba raises)
            mi.load_file(str(path), optimize=False, **corpus_table.PARAMETER_VALUES)
        pytest.skip(NOT_LOADABLE[name])
    loaded, defines = load_with_defines(path)
    signature = sensor_signature(path, defines)
    if not FULL and _CHECKED.get(signature, name) != name:
        return  # framed as _CHECKED[signature] (the same sensor and film) was
    _CHECKED[signature] = name
    for res in RESOLUTIONS:
        scene, hide = mitsuba_scene(path, res, defines)
        assert hide == loaded.hide_emitters, name
        # G-buffer: pixel-centre coverage and positions
        _, hit = trace_frame(loaded, res)
        covered, p = np.asarray(hit.valid), _rgb(hit.si.p)
        want_covered, want_p = mitsuba_gbuffer(scene, res)
        assert (covered != want_covered).sum() <= COVERAGE_PIXELS, (name, res)
        both = covered & want_covered
        assert np.abs(p[both] - want_p[both]).max(initial=0) < POSITION_ATOL, (name, res)
        # the reference against Mitsuba direct through Mitsuba's sensor
        ref = get_reference(loaded, SPP, 1, resolution=res, use_cache=False, pixel_centres=False)
        mean, var = mitsuba_direct(scene, hide, res, SPP, seed=20261220)
        a, var_a = ref.image.astype(np.float64) @ Y, luminance_variance(ref.variance)
        b, var_b = mean @ Y, luminance_variance(var)
        for grid in (1, 4):
            z = block_z(a, var_a, b, var_b, grid)
            worst = np.unravel_index(np.argmax(np.abs(z)), z.shape)
            assert np.abs(z).max() < Z_BOUND, (name, res, grid, worst, float(z[worst]))
