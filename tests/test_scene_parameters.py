"""A scene's parameters read once per load (localillum.scene.parameters,
issue 21 item 5): the values equal Mitsuba's own (the NumPy oracle), the
emitters read from them equal the emitters read one traversal each, and the
number of traversals does not grow with the number of lights."""

from __future__ import annotations

import shutil
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest

from localillum import counters
from localillum.scene import emitters as emitters_module
from localillum.scene.loader import load_scene
from localillum.scene.parameters import numeric, read_parameters

DATA = Path("/work/shared/scenes/mitsuba-data")


def _lights_xml(n: int, extra: str = "") -> str:
    rng = np.random.default_rng(n)
    lights = "\n".join(
        f'<emitter type="point"><point name="position" x="{p[0]:.4f}" y="{p[1]:.4f}" '
        f'z="{p[2]:.4f}"/><rgb name="intensity" value="{c[0]:.5f}, {c[1]:.5f}, {c[2]:.5f}"/>'
        "</emitter>"
        for p, c in zip(rng.uniform(-2, 2, (n, 3)) + [0, 0, 4], rng.uniform(0.1, 2, (n, 3)))
    )
    return f"""<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-6,2" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>
      <rfilter type="box"/></film></sensor>
  <shape type="rectangle"><transform name="to_world"><scale value="5"/></transform>
    <bsdf type="diffuse"/></shape>
  <shape type="sphere"><point name="center" x="0" y="0" z="0.7"/>
    <float name="radius" value="0.7"/><bsdf type="roughplastic"/></shape>
  {extra}
  {lights}
</scene>
"""


def _write(tmp_path: Path, n: int, extra: str = "") -> Path:
    p = tmp_path / f"lights{n}.xml"
    p.write_text(_lights_xml(n, extra))
    return p


def _oracle(value):
    """What the loader read before: ``np.asarray`` of the traversed value."""
    return (
        value if not hasattr(value, "__array__") or isinstance(value, float) else np.asarray(value)
    )


@pytest.mark.parametrize("variant_scene", ["builtin:spheres", "builtin:cornell-box", "lights"])
def test_bulk_values_equal_numpy_of_each_traversed_value(variant_scene, tmp_path):
    """NumPy oracle: every value :func:`read_parameters` gives equals
    ``np.asarray`` of ``mi.traverse(scene)[key]``, shape and dtype included."""
    if variant_scene == "lights":
        scene = load_scene(_write(tmp_path, 12)).mi_scene
    else:
        scene = load_scene(variant_scene).mi_scene
    read = read_parameters(scene).values
    params = mi.traverse(scene)
    assert set(read) == set(params.keys())
    for key in params.keys():
        want, got = _oracle(params[key]), read[key]
        if isinstance(want, np.ndarray):
            assert isinstance(got, np.ndarray), key
            assert got.dtype == want.dtype and got.shape == want.shape, key
            np.testing.assert_array_equal(got, want, err_msg=key)
        else:
            assert type(got) is type(want), key


def test_numeric_of_one_element_arrays_keeps_shape_dtype_and_bits():
    """float32 values that are not exact in decimal, ints, a wider array."""
    import drjit as dr

    values = [
        mi.Float(0.1),
        mi.Color3f(1e-38, 3.4e38, 0.3),
        mi.Point3f(-0.0, 1 / 3, 2.5),
        mi.UInt32(7),
        mi.Float([1.5, 2.5, 3.5]),
        dr.scalar.Array3f(1, 2, 3),
    ]
    for v in values:
        want, got = np.asarray(v), numeric(v)
        assert got.dtype == want.dtype and got.shape == want.shape, v
        assert got.tobytes() == want.tobytes(), v


def _lights(loaded):
    return [(e.key, e.kind, [repr(x) for x in e.fixed]) for e in loaded.emitters]


def test_emitters_read_from_the_scene_traversal_equal_one_traversal_each(tmp_path, monkeypatch):
    path = _write(tmp_path, 40)
    bulk = _lights(load_scene(path))
    # the path before: every emitter traversed on its own
    monkeypatch.setattr(emitters_module, "_SCENE_KEYS", {})
    each = _lights(load_scene(path))
    assert bulk == each and len(bulk) == 40


def test_a_shared_intensity_texture_is_read_for_every_light(tmp_path):
    """A ``<ref>``'d intensity appears once in the scene's traversal (under its
    first owner): the other lights must still get it, not lose it."""
    extra = '<texture type="srgb" id="warm"><rgb name="color" value="0.9, 0.6, 0.3"/></texture>'
    text = _lights_xml(0, extra).replace(
        "</scene>",
        '<emitter type="point" id="a"><point name="position" value="1,0,3"/>'
        '<ref id="warm" name="intensity"/></emitter>'
        '<emitter type="point" id="b"><point name="position" value="-1,0,3"/>'
        '<ref id="warm" name="intensity"/></emitter></scene>',
    )
    p = tmp_path / "shared.xml"
    p.write_text(text)
    loaded = load_scene(p)
    got = {e.key: e.fixed[0].intensity for e in loaded.emitters}
    want = np.asarray(mi.traverse(loaded.mi_scene.emitters()[0])["intensity.value"]).reshape(-1)
    for key in ("a", "b"):
        np.testing.assert_allclose(got[key], want, rtol=0, atol=0)
    np.testing.assert_allclose(want, [0.9, 0.6, 0.3], rtol=1e-6)


def test_loading_traverses_the_scene_once_whatever_the_number_of_lights(tmp_path, monkeypatch):
    """Structural linearity: the expensive call (``mi.traverse``, ~0.1 ms each
    with the NumPy conversion of its values) is made a fixed number of times
    per load, not once per light (was: 3 + N, 8 s at 10,000 lights)."""
    calls = [0]
    traverse = mi.traverse

    def counting(obj):
        calls[0] += 1
        return traverse(obj)

    monkeypatch.setattr(mi, "traverse", counting)
    made = {}
    for n in (50, 200):
        path = _write(tmp_path, n)
        calls[0] = 0
        counters.reset()
        assert len(load_scene(path).emitters) == n
        made[n] = (calls[0], counters.counts())
    assert made[200][0] == made[50][0] <= 4, made  # the scene once, each material
    assert made[200][1].get("traverse_scene") == 1, made


DOC_SCENES = [
    "emitter_spot_texture.xml",
    "emitter_projector_constant.xml",
    "bsdf_diffuse_textured.xml",
]


@pytest.fixture(scope="module")
def doc_scenes(tmp_path_factory):
    """A copy of Mitsuba's documentation scenes and their common folder."""
    if not (DATA / "docs" / "scenes").is_dir():
        pytest.skip(f"{DATA} is not on this machine")
    root = tmp_path_factory.mktemp("mitsuba-data")
    shutil.copytree(DATA / "common", root / "common")
    shutil.copytree(DATA / "docs" / "scenes", root / "docs" / "scenes")
    return root / "docs" / "scenes"


@pytest.mark.parametrize("name", DOC_SCENES)
def test_scenes_we_did_not_write_read_the_same_both_ways(name, doc_scenes, monkeypatch):
    """Mitsuba's documentation scenes (textured spot, projector, textures):
    the bulk values equal NumPy of each traversed value and the emitters equal
    those read one traversal each."""
    loaded = load_scene(doc_scenes / name)
    params = mi.traverse(loaded.mi_scene)
    read = read_parameters(loaded.mi_scene).values
    for key in params.keys():
        want = _oracle(params[key])
        if isinstance(want, np.ndarray):
            assert read[key].tobytes() == want.tobytes(), key
    bulk = _lights(loaded)
    monkeypatch.setattr(emitters_module, "_SCENE_KEYS", {})
    assert _lights(load_scene(doc_scenes / name)) == bulk


def test_a_large_scene_shows_its_load_stages_by_file_name(tmp_path, monkeypatch, capsys):
    from localillum import progress
    from localillum.scene.loader import PROGRESS_EMITTERS

    monkeypatch.setattr(progress, "enabled", lambda: True)  # as on a terminal
    load_scene(_write(tmp_path, PROGRESS_EMITTERS))
    err = capsys.readouterr().err
    name = f"lights{PROGRESS_EMITTERS}.xml"
    assert f"load {name}: instantiate" in err and f"load {name}: emitters" in err, err[-500:]
    assert str(tmp_path) not in err  # the file's name, not its absolute path
