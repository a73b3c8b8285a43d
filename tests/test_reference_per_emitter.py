"""Per-emitter references instantiate the scene once (issue 19 item 5, issue
21 item 5): every emitter's image is the one a scene holding it alone gives,
bit for bit, the scene's own sampling weights are back afterwards, and no
emitter's render instantiates the scene again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from localillum.scene import loader
from localillum.scene.loader import EmitterScenes, edited_parameters, load_scene
from localillum.validation.direct import (
    _direct,
    pixel_centre_rays,
    render_direct,
    render_direct_centres,
    sample_direct,
)
from localillum.validation.references import get_reference

HEAD = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-6,3" target="0,0,0.5" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="12"/><integer name="height" value="10"/>
      <rfilter type="box"/></film></sensor>
  <shape type="rectangle"><transform name="to_world"><scale value="5"/></transform>
    <bsdf type="diffuse"/></shape>
  <shape type="sphere"><point name="center" x="0" y="0" z="0.7"/>
    <float name="radius" value="0.7"/><bsdf type="roughplastic"/></shape>
"""

DELTA = """
  <emitter type="point" id="p1"><point name="position" value="1,-1,3"/>
    <rgb name="intensity" value="6,5,4"/></emitter>
  <emitter type="point" id="p2"><point name="position" value="-2,0,2"/>
    <rgb name="intensity" value="2,3,4"/><float name="sampling_weight" value="3"/></emitter>
  <emitter type="spot" id="spot"><transform name="to_world">
      <lookat origin="0,-3,4" target="0,0,0" up="0,0,1"/></transform>
    <rgb name="intensity" value="20,20,20"/><float name="cutoff_angle" value="25"/></emitter>
  <emitter type="spot" id="checker"><transform name="to_world">
      <lookat origin="2,-2,3" target="0,0,0" up="0,0,1"/></transform>
    <rgb name="intensity" value="10,10,10"/>
    <texture type="checkerboard" name="texture"/></emitter>
  <emitter type="directional" id="sun"><vector name="direction" value="-1,1,-2"/>
    <rgb name="irradiance" value="0.5,0.6,0.7"/></emitter>
  <emitter type="projector" id="projector"><float name="fov" value="30"/>
    <transform name="to_world"><lookat origin="3,0,4" target="0,0,0" up="0,0,1"/></transform>
    <rgb name="irradiance" value="4,3,2"/></emitter>
"""

AREA = """
  <shape type="sphere"><point name="center" x="1.5" y="1" z="2.5"/>
    <float name="radius" value="0.3"/>
    <emitter type="area"><rgb name="radiance" value="5,5,5"/></emitter></shape>
"""


def _scene(tmp_path: Path, body: str, name: str = "s.xml"):
    p = tmp_path / name
    p.write_text(HEAD + body + "</scene>\n")
    return load_scene(p)


def _alone(self, key):
    return loader.scene_copy_with_emitter(self.loaded, key)


def _points(n: int) -> str:
    rng = np.random.default_rng(n)
    return "".join(
        f'<emitter type="point"><point name="position" value="{x:.3f},{y:.3f},{z:.3f}"/>'
        f'<rgb name="intensity" value="{a:.3f},{b:.3f},{c:.3f}"/></emitter>\n'
        for (x, y, z), (a, b, c) in zip(
            rng.uniform(-2, 2, (n, 3)) + [0, 0, 3], rng.uniform(0.1, 2, (n, 3))
        )
    )


BACKGROUND = """
  <emitter type="constant" id="sky"><rgb name="radiance" value="0.2,0.3,0.4"/></emitter>
"""


@pytest.mark.parametrize(
    ("spp", "body", "calls"),
    [(1, "delta", "symbolic"), (1, "delta", "evaluated"), (4, "delta+background", "evaluated")],
)
def test_each_emitter_of_the_shared_scene_is_bit_identical_to_it_alone(
    spp, body, calls, tmp_path, monkeypatch
):
    if calls == "evaluated":  # as a scene of EVALUATED_CALLS_MIN or more emitters
        monkeypatch.setattr(loader, "EVALUATED_CALLS_MIN", 0)
    loaded = _scene(tmp_path, DELTA + (BACKGROUND if "background" in body else ""))
    rays = pixel_centre_rays(loaded, loaded.film_resolution)
    scenes = EmitterScenes(loaded)
    assert scenes.shared  # point, spot (textured too), directional, projector, constant
    for j, key in enumerate(loaded.emitter_keys):
        integrator = _direct(hide_emitters=loaded.hide_emitters)
        with scenes.calls():
            shared = sample_direct(scenes.scene(key), rays, spp, 11 + j, integrator)
        alone = loader.scene_copy_with_emitter(loaded, key)
        alone = sample_direct(alone, rays, spp, 11 + j, integrator)
        assert np.array_equal(shared[0], alone[0]), key
        assert np.array_equal(shared[1], alone[1]), key
        assert shared[0].max() > 0, key  # every emitter lights something
    # the loaded scene itself is untouched (load_dict renames the objects it
    # is given: their names are back, so no parameter looks edited)
    assert edited_parameters(loaded) == []
    assert len(loaded.mi_scene.emitters()) == len(loaded.emitter_keys)


def test_render_direct_of_the_shared_scene_equals_it_alone(tmp_path, monkeypatch):
    loaded = _scene(tmp_path, DELTA)
    shared = render_direct(loaded, 2, 5)
    monkeypatch.setattr(EmitterScenes, "scene", _alone)  # the path before
    alone = render_direct(loaded, 2, 5)
    assert np.array_equal(shared.image, alone.image)
    for key in loaded.emitter_keys:
        assert np.array_equal(shared.per_emitter[key], alone.per_emitter[key]), key


def test_a_scene_with_an_area_light_keeps_one_instantiation_per_emitter(tmp_path):
    """An area light is hit by BSDF and primary rays whatever its weight: such
    a scene is not shared (each emitter instantiated alone, as before)."""
    loaded = _scene(tmp_path, DELTA + AREA)
    scenes = EmitterScenes(loaded)
    assert not scenes.shared
    assert len(scenes.scene(loaded.emitter_keys[0]).emitters()) == 1


def test_a_reference_instantiates_the_scene_once_whatever_the_number_of_lights(
    tmp_path, monkeypatch
):
    """Structural linearity: instantiations during a per-emitter reference do
    not grow with the number of emitters (was: one per emitter)."""
    made = [0]
    instantiate = loader.instantiate

    def counting(*a, **k):
        made[0] += 1
        return instantiate(*a, **k)

    monkeypatch.setattr(loader, "instantiate", counting)
    counts = {}
    for n in (10, 40):
        loaded = _scene(tmp_path, _points(n), f"p{n}.xml")
        made[0] = 0
        ref = render_direct_centres(loaded, 1, 0)
        counts[n] = made[0]
        assert len(ref.per_emitter) == n
    assert counts == {10: 0, 40: 0}, counts


def test_a_cached_reference_of_the_shared_scene_equals_a_fresh_one(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    loaded = _scene(tmp_path, _points(8))
    fresh = get_reference(loaded, 1, 0, use_cache=False)
    monkeypatch.setattr(EmitterScenes, "scene", _alone)
    old = get_reference(loaded, 1, 0, use_cache=False)
    assert np.array_equal(fresh.image, old.image)
    assert np.array_equal(fresh.variance, old.variance)


def test_the_bench_scale_rows_time_both_paths(tmp_path):
    """The bench's per-emitter rows (tiny counts here): both paths timed,
    the same scene generator as the load rows."""
    from localillum.bench.scale import _load_rows, _reference_rows, scale_tables

    steps = []
    refs = _reference_rows(tmp_path, (3, 6), steps.append)
    loads = _load_rows(tmp_path, (5,), steps.append)
    assert [r["lights"] for r in refs] == [3, 6] and len(steps) == 3
    assert all(r["instantiated_per_emitter_s"] > 0 and r["speedup"] > 0 for r in refs)
    assert loads[0]["load_s"] > 0 and loads[0]["mitsuba_load_file_s"] > 0
    text = "\n".join(scale_tables({"scale": {"load": loads, "per_emitter_reference": refs}}))
    assert "per-emitter reference" in text and "mi.load_file" in text


def test_evaluated_calls_on_a_mesh_print_nothing(monkeypatch, capfd):
    """Dr.Jit's notice that it kept a mesh's nested calls symbolic, printed
    on every launch, is not shown (it filled validate's terminal)."""
    monkeypatch.setattr(loader, "EVALUATED_CALLS_MIN", 0)
    loaded = load_scene("builtin:coarse-sphere")
    assert EmitterScenes(loaded).shared
    capfd.readouterr()
    ref = render_direct_centres(loaded, 1, 0, resolution=(8, 8))
    assert ref.image.max() > 0
    assert capfd.readouterr().err == ""
