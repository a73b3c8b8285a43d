"""Scenes resolved as Mitsuba resolves them (issue 10): includes, ``$params``
and ``-D``, per-emitter references from the parse, the dependency closure as
the scene's identity in every cache, one file resolver per scene, and the
input checks Mitsuba does not do (PLY indices, empty meshes, FIFOs)."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest
from scenes import uv_sphere, write_ply

from localillum import cache
from localillum.batch import parse_manifest
from localillum.batch.jobs import run_jobs
from localillum.commands import main
from localillum.errors import BadInputError
from localillum.gbuffer import make_sensor
from localillum.outputs.exr import read_exr, write_exr
from localillum.renderer import RenderConfig, render
from localillum.scene.loader import load_scene, scene_copy_with_emitter
from localillum.scene.source import object_name, read_source
from localillum.validation.direct import render_direct_centres
from localillum.validation.references import get_reference, reference_key

#: pixel-centre Mitsuba ``direct`` with delta lights and the phong /
#: blinnphong plugins equals the local model to float32 rounding (docs/design.md §5)
EXACT_RTOL, EXACT_ATOL = 1e-4, 1e-6
RES = (24, 16)

ROOM = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,-5,2.5" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="16"/>
      <rfilter type="box"/></film>
  </sensor>
  <include filename="inc/lights.xml"/>
  <emitter type="point" id="key">
    <point name="position" value="2,-2,3"/><rgb name="intensity" value="12"/>
  </emitter>
  <emitter type="point">
    <point name="position" value="-2,-1,2"/><rgb name="intensity" value="6"/>
  </emitter>
  <shape type="ply" id="mesh">
    <string name="filename" value="mesh.ply"/>
    <bsdf type="blinnphong"><float name="exponent" value="40"/></bsdf>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><scale value="4"/><translate value="0,0,-1"/></transform>
    <bsdf type="phong"><rgb name="diffuse_reflectance" value="0.3,0.5,0.2"/></bsdf>
  </shape>
</scene>
"""
LIGHTS = """<scene version="3.0.0">
  <default name="power" value="8"/>
  <emitter type="point" id="included">
    <point name="position" value="0,-3,3"/><rgb name="intensity" value="$power"/>
  </emitter>
</scene>
"""


def make_room(folder: Path, rings: int = 8, *, lights: str = LIGHTS, radius: float = 1.0) -> Path:
    """``folder/room.xml`` with ``inc/lights.xml`` and ``mesh.ply`` (a UV sphere)."""
    (folder / "inc").mkdir(parents=True, exist_ok=True)
    (folder / "inc" / "lights.xml").write_text(lights)
    V, F, N = uv_sphere(rings, 2 * rings, radius)
    write_ply(folder / "mesh.ply", V, F, N)
    path = folder / "room.xml"
    path.write_text(ROOM)
    return path


def _first(value) -> float:
    """The first component of a Mitsuba colour / array parameter."""
    return float(np.asarray(value, np.float64).ravel()[0])


def _beauty(loaded) -> np.ndarray:
    return render(loaded, RenderConfig(resolution=RES)).beauty


# --------------------------------------------------------------------------- includes


def test_included_emitters_are_each_counted_once(tmp_path):
    """Found: an emitter in an <include> was invisible to the per-emitter
    references and, with top-level emitters too, counted once per top-level
    emitter. The reference must equal the local model exactly here."""
    loaded = load_scene(make_room(tmp_path))
    assert len(loaded.emitter_keys) == 3
    assert "included" in loaded.emitter_keys and "key" in loaded.emitter_keys
    for key in loaded.emitter_keys:
        assert len(scene_copy_with_emitter(loaded, key).emitters()) == 1
    ref = render_direct_centres(loaded, 1, resolution=RES)
    np.testing.assert_allclose(ref.image, _beauty(loaded), rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_docs_scene_with_emitters_only_in_an_include():
    """integrator_direct_both.xml: five area lights, all in include/veach_mis.xml."""
    path = _corpus() / "integrator_direct_both.xml"
    loaded = load_scene(path, {"spp": "4"})
    assert len(loaded.emitter_keys) == 5
    ref = render_direct_centres(loaded, 1, resolution=RES)
    radiances = set()
    for key in loaded.emitter_keys:
        (e,) = scene_copy_with_emitter(loaded, key).emitters()
        radiances.add(_first(mi.traverse(e)["radiance.value"]))
        assert np.any(ref.per_emitter[key] > 0), key
    assert sorted(radiances) == pytest.approx(sorted([800, 100, 901.803, 11.1111, 1.23457]))
    assert ref.image.max() > 0


def test_parse_equals_mitsuba_load_file():
    """The parse-then-instantiate path gives what mi.load_file gives: the
    same shapes and emitters, and the same pixels of Mitsuba's own render."""
    path = _corpus() / "integrator_direct_both.xml"
    loaded = load_scene(path, {"spp": "1"})
    theirs = mi.load_file(str(path), optimize=False, spp="1")
    assert [s.class_name() for s in loaded.mi_scene.shapes()] == [
        s.class_name() for s in theirs.shapes()
    ]
    assert len(loaded.mi_scene.emitters()) == len(theirs.emitters())
    images = [
        mi.render(s, sensor=make_sensor(s.sensors()[0], RES, 1, 3, "scene"), spp=1, seed=3)
        for s in (loaded.mi_scene, theirs)
    ]
    np.testing.assert_array_equal(np.asarray(images[0]), np.asarray(images[1]))


def test_defines_reach_included_files(tmp_path):
    path = make_room(tmp_path)
    bright = load_scene(path, {"power": "16"})
    default = load_scene(path)
    assert bright.content_hash() != default.content_hash()
    i = bright.emitter_keys.index("included")
    assert np.allclose(bright.emitters[i].fixed[0].intensity, 16)
    assert np.allclose(default.emitters[i].fixed[0].intensity, 8)
    ours = bright.mi_scene.emitters()[i]
    theirs = mi.load_file(str(path), power="16").emitters()
    assert _first(mi.traverse(ours)["intensity.value"]) == 16
    assert 16 in {_first(mi.traverse(e)["intensity.value"]) for e in theirs}


@pytest.mark.parametrize(
    "defines, words",
    [({"nosuch": "1"}, ["unused", "nosuch"]), ({}, ["undefined parameter", "$level"])],
)
def test_bad_defines_are_one_line(tmp_path, capfd, defines, words):
    lights = LIGHTS.replace("$power", "$level").replace('name="power"', 'name="other"')
    path = make_room(tmp_path, lights=LIGHTS if defines else lights)
    argv = ["render", str(path), "-o", str(tmp_path / "o.exr")]
    argv += [a for k, v in defines.items() for a in ("-D", f"{k}={v}")]
    assert main(argv) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not (tmp_path / "o.exr").exists()


# --------------------------------------------------------------------------- identity


def test_content_hash_covers_every_file_read(tmp_path):
    """Found: caches keyed on the XML text only. Each file the scene reads —
    mesh, include, texture, spectrum — changes the identity when it changes."""
    path = make_room(tmp_path)
    texture = tmp_path / "tex.exr"
    mi.Bitmap(np.full((4, 4, 3), 0.5, np.float32)).write(str(texture))
    (tmp_path / "eta.spd").write_text("400 1.5\n700 1.5\n")
    text = ROOM.replace(
        '<bsdf type="phong"><rgb name="diffuse_reflectance" value="0.3,0.5,0.2"/></bsdf>',
        '<bsdf type="diffuse"><texture type="bitmap" name="reflectance">'
        '<string name="filename" value="tex.exr"/></texture></bsdf>',
    ).replace(
        "</scene>",
        '<shape type="sphere"><point name="center" value="2,0,0"/><float name="radius" '
        'value="0.3"/><bsdf type="roughconductor"><spectrum name="eta" filename="eta.spd"/>'
        '<spectrum name="k" value="1"/></bsdf></shape></scene>',
    )
    path.write_text(text)
    source = read_source(path)
    names = {p.name for p in source.dependencies}
    assert names == {"room.xml", "lights.xml", "mesh.ply", "tex.exr", "eta.spd"}
    before = source.content_hash()
    assert read_source(path).content_hash() == before  # deterministic
    edits = {
        "mesh.ply": lambda: write_ply(tmp_path / "mesh.ply", *uv_sphere(5, 10)),
        "inc/lights.xml": lambda: (tmp_path / "inc/lights.xml").write_text(
            LIGHTS.replace("0,-3,3", "0,-3,4")
        ),
        "tex.exr": lambda: mi.Bitmap(np.full((4, 4, 3), 0.25, np.float32)).write(str(texture)),
        "eta.spd": lambda: (tmp_path / "eta.spd").write_text("400 1.4\n700 1.5\n"),
    }
    seen = {before}
    for name, edit in edits.items():
        edit()
        h = read_source(path).content_hash()
        assert h not in seen, f"editing {name} left the scene's identity unchanged"
        seen.add(h)


def test_reference_cache_is_not_served_after_a_mesh_edit(tmp_path, monkeypatch):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    path = make_room(tmp_path / "scene")
    first = get_reference(load_scene(path), 1, resolution=RES)
    assert get_reference(load_scene(path), 1, resolution=RES).cached
    write_ply(tmp_path / "scene" / "mesh.ply", *uv_sphere(8, 16, 1.3))
    edited = load_scene(path)
    again = get_reference(edited, 1, resolution=RES)
    assert not again.cached and not np.array_equal(again.image, first.image)
    np.testing.assert_allclose(again.image, _beauty(edited), rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_batch_job_hash_follows_the_files_the_scene_reads(tmp_path):
    path = make_room(tmp_path)
    manifest = f'[[render]]\nscene = "{path}"\nresolution = "24x16"\n'
    (before,) = parse_manifest(manifest).jobs
    (tmp_path / "inc" / "lights.xml").write_text(LIGHTS.replace('value="8"', 'value="9"'))
    (after,) = parse_manifest(manifest).jobs
    assert before.hash != after.hash and before.id == after.id


def test_each_scene_has_its_own_file_resolver(tmp_path):
    """Found: Mitsuba's global resolver carried over between scenes, so one
    process rendered scene B (or A again) with the other folder's mesh.ply."""
    resolver_before = [str(p) for p in mi.file_resolver()]
    a_path = make_room(tmp_path / "a", rings=8, radius=1.0)
    b_path = make_room(tmp_path / "b", rings=8, radius=1.4)
    assert a_path.read_text() == b_path.read_text()
    a = load_scene(a_path)
    image_a = _beauty(a)
    b = load_scene(b_path)
    image_b = _beauty(b)
    a_again = load_scene(a_path)
    assert a.content_hash() == a_again.content_hash() != b.content_hash()
    assert not np.array_equal(image_a, image_b)
    np.testing.assert_array_equal(_beauty(a_again), image_a)
    ref = render_direct_centres(a, 1, resolution=RES)  # per-emitter copies of A, after B
    np.testing.assert_allclose(ref.image, image_a, rtol=EXACT_RTOL, atol=EXACT_ATOL)
    assert [str(p) for p in mi.file_resolver()] == resolver_before


# --------------------------------------------------------------------------- cache entries


@pytest.mark.parametrize("damage", ["wrong-shape", "truncated", "foreign", "negative-variance"])
def test_unusable_reference_entries_are_recomputed(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("LOCALILLUM_CACHE", str(tmp_path / "cache"))
    loaded = load_scene(make_room(tmp_path / "scene"))
    good = get_reference(loaded, 1, resolution=RES)
    layers, attrs = read_exr(good.path)
    beauty, variance = layers["beauty"].copy(), layers["variance"].copy()
    if damage == "wrong-shape":
        beauty, variance = beauty[:-1], variance[:-1]
    elif damage == "foreign":
        attrs[cache.KEY_ATTRIBUTE] = reference_key(loaded, 2, 0, resolution=RES)
        beauty = beauty * 2
    else:
        variance[0, 0, 0] = -1.0
    attrs = {k: v for k, v in attrs.items() if k.startswith(("localillum.", "mitsuba."))}
    write_exr(good.path, {"beauty": beauty, "variance": variance}, attrs)
    if damage == "truncated":
        good.path.write_bytes(good.path.read_bytes()[:-100])
    again = get_reference(loaded, 1, resolution=RES)
    assert not again.cached
    np.testing.assert_array_equal(again.image, good.image)
    assert get_reference(loaded, 1, resolution=RES).cached  # rewritten, usable again


# --------------------------------------------------------------------------- input checks


def _bad(argv, capfd) -> str:
    assert main(argv) == 2
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_ply_faces_past_the_vertex_count_are_bad_input(tmp_path, capfd):
    """Found: exit 0 and different pixels on every run."""
    path = make_room(tmp_path)
    V, F, N = uv_sphere(8, 16)
    F = F.copy()
    F[5, 1] = len(V) + 40
    write_ply(tmp_path / "mesh.ply", V, F, N)
    msg = _bad(["render", str(path), "-o", str(tmp_path / "o.exr")], capfd)
    assert "mesh.ply" in msg and "'mesh'" in msg and str(len(V) + 40) in msg
    assert not (tmp_path / "o.exr").exists()


PLY_HEADER = (
    "ply\nformat ascii 1.0\nelement vertex {v}\nproperty float x\nproperty float y\n"
    "property float z\nelement face {f}\nproperty list uchar int vertex_indices\nend_header\n"
)


@pytest.mark.parametrize(
    "name, text, words",
    [
        ("nofaces.ply", PLY_HEADER.format(v=3, f=0) + "0 0 0\n1 0 0\n0 1 0\n", ["no faces"]),
        ("empty.ply", PLY_HEADER.format(v=0, f=0), ["no vertices"]),
        ("nofaces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", ["no vertices", "no faces"]),
        ("empty.obj", "", ["no vertices"]),
    ],
)
def test_empty_meshes_are_bad_input(tmp_path, capfd, name, text, words):
    """Found: Mitsuba's internal 'jit_var_fma … incompatible sizes' message."""
    path = make_room(tmp_path)
    (tmp_path / name).write_text(text)
    kind = name.rsplit(".", 1)[1]
    path.write_text(
        ROOM.replace('type="ply" id="mesh"', f'type="{kind}"').replace("mesh.ply", name)
    )
    msg = _bad(["render", str(path), "-o", str(tmp_path / "o.exr")], capfd)
    assert name in msg and any(w in msg for w in words), msg
    assert "room.xml:" in msg  # the unnamed shape by file and line
    assert "jit_var" not in msg


@pytest.mark.parametrize("kind", ["fifo", "device", "include-fifo"])
def test_non_regular_scene_files_are_refused_without_reading(tmp_path, kind):
    """Found: a FIFO or /dev/zero as the scene was read without bound."""
    if kind == "device":
        scene = tmp_path / "zero.xml"
        scene.symlink_to("/dev/zero")
    elif kind == "fifo":
        scene = tmp_path / "pipe.xml"
        os.mkfifo(scene)
    else:
        scene = make_room(tmp_path)
        (tmp_path / "inc" / "lights.xml").unlink()
        os.mkfifo(tmp_path / "inc" / "lights.xml")
    cmd = [sys.executable, "-m", "localillum", "render", str(scene), "-o", str(tmp_path / "o.exr")]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "not a regular file" in lines[0], p.stderr
    assert ("lights.xml" if kind == "include-fifo" else scene.name) in lines[0]


def test_unnamed_objects_are_named_by_file_and_line(tmp_path, capfd):
    path = make_room(tmp_path, lights=LIGHTS.replace('type="point" id="included"', 'type="nope"'))
    msg = _bad(["render", str(path), "-o", str(tmp_path / "o.exr")], capfd)
    shown = str(tmp_path / "inc" / "lights.xml")
    assert f"emitter at {shown}:3" in msg and "'nope'" in msg, msg
    loaded = load_scene(make_room(tmp_path))
    rect = [s for s in loaded.shapes if not s.id()][0]
    assert object_name("shape", rect) == f"shape at {path}:19"
    assert object_name("bsdf", rect.bsdf()) == f"bsdf at {path}:21"
    assert object_name("shape", loaded.shapes[0]) == "shape 'mesh'"
    assert "'shape'" not in object_name("shape", rect)


def test_paths_in_messages_are_relative_to_the_scene_as_typed(tmp_path, capfd, monkeypatch):
    make_room(tmp_path / "s", lights=LIGHTS.replace('type="point" id="included"', 'type="nope"'))
    monkeypatch.chdir(tmp_path)
    msg = _bad(["render", "s/room.xml", "-o", "o.exr"], capfd)
    assert msg.startswith("localillum render: error: s/room.xml: emitter at s/inc/lights.xml:3")


# --------------------------------------------------------------------------- batch


def test_batch_defines_sweep_and_check(tmp_path):
    path = make_room(tmp_path)
    text = (
        f'[[render]]\nscene = "{path}"\nresolution = "24x16"\n'
        "defines = [{power = 4}, {power = 8}]\n"
    )
    manifest = parse_manifest(text)
    assert [j.options["defines"] for j in manifest.jobs] == [{"power": "4"}, {"power": "8"}]
    assert len({j.id for j in manifest.jobs}) == 2 and len({j.hash for j in manifest.jobs}) == 2
    out = tmp_path / "out"
    out.mkdir()
    results = run_jobs([asdict(j) for j in manifest.jobs], str(out))
    assert [r["status"] for r in results] == ["done", "done"], results
    dim, bright = (read_exr(out / f"{j.id}.exr")[0]["beauty"] for j in manifest.jobs)
    loaded = load_scene(path, {"power": "4"})
    np.testing.assert_array_equal(dim, _beauty(loaded))
    assert not np.array_equal(dim, bright)
    with pytest.raises(BadInputError, match="only XML scenes"):
        parse_manifest('[[render]]\nscene = "builtin:spheres"\ndefines = {spp = 4}\n')
    with pytest.raises(BadInputError, match="defines"):
        parse_manifest(f'[[render]]\nscene = "{path}"\ndefines = {{"a b" = 1}}\n')


def test_batch_refuses_a_scene_changed_after_the_manifest_was_read(tmp_path):
    path = make_room(tmp_path)
    (job,) = parse_manifest(f'[[render]]\nscene = "{path}"\nresolution = "24x16"\n').jobs
    write_ply(tmp_path / "mesh.ply", *uv_sphere(5, 10))
    out = tmp_path / "out"
    out.mkdir()
    (result,) = run_jobs([asdict(job)], str(out))
    assert result["status"] == "failed" and result["bad_input"] and "changed" in result["error"]


def _corpus() -> Path:
    for folder in Path(__file__).resolve().parents:
        corpus = folder / "shared" / "scenes" / "mitsuba-data" / "docs" / "scenes"
        if corpus.is_dir():
            return corpus
    pytest.skip("shared/scenes/mitsuba-data is not beside the repository")
