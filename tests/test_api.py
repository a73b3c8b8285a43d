"""The Python API (localillum.api): what notebooks call and the CLI is built on."""

from __future__ import annotations

import io
import json
import os
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import localillum as li
from localillum.commands import main
from localillum.errors import BadInputError
from localillum.outputs.exr import read_exr

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def test_import_does_nothing_but_find_libllvm():
    code = (
        "import sys, localillum\n"
        "assert 'mitsuba' not in sys.modules and 'drjit' not in sys.modules, 'eager import'\n"
        "assert 'localillum.api' not in sys.modules\n"
        "assert callable(localillum.load) and 'localillum.api' in sys.modules\n"
        "assert {'load', 'render', 'validate', 'diff'} <= set(dir(localillum))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)


@pytest.fixture(scope="module")
def scene():
    return li.load(EXAMPLES / "phong_spheres.xml", width=48, height=36)


def test_load_takes_defines(scene):
    assert scene.resolution == (48, 36)  # $width / $height filled, as -D does
    assert scene.emitters == ["key", "spot", "fill", "sun"]
    assert "phong_spheres.xml" in repr(scene) and len(scene.content_hash()) == 64
    assert li.load(scene) is scene
    other = li.load(EXAMPLES / "phong_spheres.xml", width=48, height=36, exponent=5.0)
    assert other.content_hash() != scene.content_hash()  # the defines are content


def test_render_layers(scene):
    img = li.render(scene, shading="gouraud", shadows=False, spp=2, layers="all")
    L = img.layers
    assert L["beauty"].shape == (36, 48, 3) and L["beauty"].dtype == np.float32
    assert L["depth"].shape == (36, 48) and L["coverage"].shape == (36, 48)
    np.testing.assert_allclose(
        L["beauty"], L["ambient"] + L["diffuse"] + L["specular"], rtol=1e-6, atol=1e-7
    )
    assert img.config.shading == "gouraud" and not img.config.shadows and img.config.spp == 2
    assert img.attributes["localillum.shading"] == "gouraud"
    assert img.resolution == (48, 36)


def test_render_settings_are_checked(scene):
    unknown = r"render\(\): unknown keyword 'shadow' \(did you mean 'shadows'\?\)"
    with pytest.raises(BadInputError, match=unknown):
        li.render(scene, shadow=False)
    with pytest.raises(BadInputError, match=r"shading='smooth': choose one of phong"):
        li.render(scene, shading="smooth")
    assert li.render(scene, resolution="24x18").resolution == (24, 18)


def test_repr_png_is_the_srgb_preview(scene):
    from PIL import Image as PILImage

    img = li.render(scene)
    png = PILImage.open(io.BytesIO(img._repr_png_()))
    assert png.format == "PNG" and png.size == (48, 36)
    np.testing.assert_array_equal(np.asarray(png.convert("RGB")), img.srgb())


def test_cli_render_is_the_api_render(scene, tmp_path):
    """The CLI is a thin layer: the same EXR bits from both."""
    out = tmp_path / "cli.exr"
    argv = ["render", str(EXAMPLES / "phong_spheres.xml"), "-o", str(out)]
    assert main(argv + ["-D", "width=48", "-D", "height=36", "--shading", "flat"]) == 0
    img = li.render(scene, shading="flat")
    img.save(tmp_path / "api.exr")
    a, b = read_exr(out)[0], read_exr(tmp_path / "api.exr")[0]
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_save_suffixes(scene, tmp_path):
    img = li.render(scene)
    img.save(tmp_path / "x.png")
    assert (tmp_path / "x.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(BadInputError, match="save as .exr"):
        img.save(tmp_path / "x.tif")


def test_diff_api(scene):
    a, b = li.render(scene), li.render(scene, shading="flat")
    same = li.diff(a, a, tolerances={"rmse": 0.0})
    assert same.passed and same.metrics["rmse"] == 0
    d = li.diff(b, a, tolerances={"delta_e2000_mean": 1e-3})
    assert not d.passed and d.checks["delta_e2000_mean"][0] > 1e-3


@pytest.mark.slow
def test_validate_of_a_loaded_scene_does_not_load_it_again(tmp_path):
    """Found by bench's load counts: ``localillum demo`` loaded its scene twice
    (api.validate took only specs)."""
    from localillum import counters

    loaded = li.load("builtin:spheres")
    counters.reset()
    rep = li.validate(loaded, quick=True, max_side=24, runs=1, per_light=False)
    assert counters.counts().get("load_scene", 0) == 0
    assert rep.scenes[0]["scene"] == "builtin:spheres" and rep.scenes[0]["results"]


def test_notebook_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """examples/notebook.py — the README's notebook example — from a copy of the
    repository root; then the report it saved is checked."""
    shutil.copytree(EXAMPLES, tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    runpy.run_path(str(tmp_path / "examples" / "notebook.py"), run_name="__main__")
    out = capsys.readouterr().out
    assert "(120, 160, 3) float32" in out
    assert read_exr(tmp_path / "sphere.exr")[0]["beauty"].shape == (120, 160, 3)
    report = json.loads((tmp_path / "sphere-report" / "report.json").read_text())
    s = report["scenes"][0]
    assert report["provenance"]["command"].startswith("localillum.validate(")
    assert s["seed"] == 0 and len(s["content_hash"]) == 64
    for r in s["results"]:  # the EXRs were copied beside the reports
        assert (tmp_path / "sphere-report" / r["exr"]).is_file()
    assert (tmp_path / "sphere-report" / "report.html").stat().st_size > 10_000


def test_readme_shows_the_notebook_example():
    """The README's Python block is examples/notebook.py, so the example the
    test runs is the one users read."""
    readme = (ROOT / "README.md").read_text()
    body = (EXAMPLES / "notebook.py").read_text().split("\n", 2)[2]  # without the 2-line header
    assert body.strip() in readme


_EDITABLE = """<scene version="3.0.0">
 <sensor type="perspective">
  <transform name="to_world"><lookat origin="0,2,4" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="24"/></film>
 </sensor>
 <emitter type="directional" id="sun"><vector name="direction" x="0" y="-1" z="-0.3"/>
  <rgb name="irradiance" value="{irradiance}"/></emitter>
 <emitter type="point" id="pt"><point name="position" x="{x}" y="2" z="1"/>
  <rgb name="intensity" value="3"/></emitter>
 <shape type="sphere" id="ball"><bsdf type="diffuse"><rgb name="reflectance" value="{rho}"/></bsdf>
 </shape>
 <shape type="rectangle">
  <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/><translate y="-1"/>
  </transform><bsdf type="diffuse"/></shape>
</scene>"""


def test_render_follows_mi_traverse_edits_and_validate_refuses_them(tmp_path):
    """Issue 18 item 4: an irradiance ×4, a reflectance and a light position
    edited through ``mi.traverse`` + ``params.update()`` render as a fresh load
    of the edited scene (before: the load-time values, mean 0.35 for 1.38);
    references, rendered from the source, refuse the edited scene."""
    import mitsuba as mi

    path = tmp_path / "scene.xml"
    path.write_text(_EDITABLE.format(irradiance="1", x="1", rho="0.5"))
    scene = li.load(str(path))
    before = li.render(scene, shadows=True).beauty
    params = mi.traverse(scene.mi_scene)
    params["sun.irradiance.value"] = mi.Color3f(4.0)
    params["ball.bsdf.reflectance.value"] = mi.Color3f(0.9, 0.2, 0.2)
    params["pt.position"] = mi.Point3f(-1, 2, 1)
    params.update()
    after = li.render(scene, shadows=True).beauty
    edited = tmp_path / "edited.xml"
    edited.write_text(_EDITABLE.format(irradiance="4", x="-1", rho="0.9,0.2,0.2"))
    fresh = li.render(li.load(str(edited)), shadows=True).beauty
    assert after.mean() > 2 * before.mean()
    np.testing.assert_array_equal(after, fresh)
    np.testing.assert_array_equal(li.render(scene, shadows=True).beauty, fresh)  # stays
    with pytest.raises(li.BadInputError, match=r"edited through mi.traverse \(ball\.bsdf"):
        li.validate(scene, quick=True)
    with pytest.raises(li.BadInputError, match="edited through mi.traverse"):
        li.light_breakdown(scene, {"results": []})


def test_an_unedited_scene_is_not_read_again(tmp_path):
    from localillum.counters import counts

    path = tmp_path / "scene.xml"
    path.write_text(_EDITABLE.format(irradiance="1", x="1", rho="0.5"))
    scene = li.load(str(path))
    loaded = scene.loaded
    n = counts().get("follow_edits", 0)
    li.render(scene)
    li.render(scene)
    assert scene.loaded is loaded and not loaded.edited
    assert counts().get("follow_edits", 0) == n


def test_software_and_render_time_attributes_and_html_reprs(tmp_path):
    """OpenEXR's ``software`` and ``localillum.render_s`` in the file; notebook reprs."""
    import mitsuba as mi

    from localillum.outputs.exr import read_exr

    img = li.render(li.load("builtin:spheres"), resolution="16x12")
    _, attrs = read_exr(img.save(tmp_path / "a.exr"))
    assert attrs["software"] == f"localillum {li.__version__} (Mitsuba {mi.__version__})"
    assert 0 < attrs["localillum.render_s"] == pytest.approx(img.timings["total_s"], rel=1e-6)
    assert img._repr_html_().startswith("<figure") and "data:image/png;base64," in img._repr_html_()
