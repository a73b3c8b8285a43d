"""Issue 18 item 8: the smaller wrong answers — an output on a virtual file
system, C++ class names in mapping notes, a background behind glass without a
note, and li.load after the user's own unsupported Mitsuba variant."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import localillum as li

_SCENE = """<scene version="3.0.0">
 <sensor type="perspective">
  <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
  <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
 </sensor>
 {emitters}
 <emitter type="point"><point name="position" x="1" y="2" z="3"/>
  <rgb name="intensity" value="3"/></emitter>
 <shape type="sphere" id="ball"><bsdf type="{bsdf}"/></shape>
</scene>"""


def _scene(tmp_path, bsdf="diffuse", emitters=""):
    path = tmp_path / f"{bsdf}.xml"
    path.write_text(_SCENE.format(bsdf=bsdf, emitters=emitters))
    return path


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="no /proc")
def test_output_on_proc_is_bad_input_not_a_full_disk(tmp_path, capsys):
    from localillum.commands import main

    rc = main(["render", str(_scene(tmp_path)), "-o", "/proc/localillum-test.exr"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err, err
    assert "not a writable file system" in err and "No space" not in err
    assert not os.path.exists("/proc/localillum-test.exr")


@pytest.mark.parametrize("bsdf", ["polarizer", "dielectric", "retarder"])
def test_mapping_notes_name_bsdfs_by_their_xml_plugin_name(tmp_path, bsdf):
    from localillum.renderer.point_materials import material_table

    loaded = li.load(str(_scene(tmp_path, bsdf))).loaded
    m = material_table(loaded, "blinn-phong", None, "auto").materials[0]
    text = " ".join([m.bsdf_type, m.mapped_from, *m.approximations])
    assert m.bsdf_type == bsdf
    for cls in ("LinearPolarizer", "SmoothDielectric", "LinearRetarder"):
        assert cls not in text, text


def test_a_background_behind_glass_gets_a_note(tmp_path):
    sky = '<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'
    glass = li.load(str(_scene(tmp_path, "dielectric", sky))).loaded
    assert any("behind shape 'ball'" in n and "delta" in n for n in glass.notes), glass.notes
    plain = li.load(str(_scene(tmp_path, "diffuse", sky))).loaded
    assert not any("behind" in n for n in plain.notes)


def test_load_after_the_users_scalar_variant_switches_and_says_so(tmp_path):
    """In a fresh process (the variant is process-wide): mi.set_variant('scalar_rgb')
    then li.load renders, with a warning naming the switch."""
    code = (
        "import warnings, mitsuba as mi\n"
        "mi.set_variant('scalar_rgb')\n"
        "import localillum as li\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        f"    s = li.load({str(_scene(tmp_path))!r})\n"
        "print(mi.variant(), li.render(s).beauty.mean() > 0,\n"
        "      any('switched to' in str(x.message) for x in w))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=os.environ
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-3:] == ["llvm_ad_rgb", "True", "True"], out.stdout
