"""``localillum mitsuba``: Mitsuba's own renderer on localillum's plugin scenes."""

from __future__ import annotations

import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from localillum.commands import main
from localillum.outputs.exr import read_exr
from localillum.validation.metrics import EXACT_RTOL

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "phong_spheres.xml"
W, H = 40, 30
#: absolute floor of the equality test, relative to the image's maximum
#: (float32 sums of four emitters; black pixels compare absolutely)
EXACT_FLOOR = 1e-6


def _one_emitter_copy(tmp: Path, key: str) -> Path:
    """The example with only emitter ``key`` and one pixel-centre sample per pixel."""
    root = ET.parse(EXAMPLE).getroot()
    for el in list(root.findall("emitter")):
        if el.get("id") != key:
            root.remove(el)
    sensor = root.find("sensor")
    sensor.remove(sensor.find("sampler"))
    sampler = ET.SubElement(sensor, "sampler", type="stratified")
    ET.SubElement(sampler, "integer", name="sample_count", value="1")
    ET.SubElement(sampler, "boolean", name="jitter", value="false")
    # float32 on disk (Mitsuba's default is float16): the comparison is exact
    ET.SubElement(sensor.find("film"), "string", name="component_format", value="float32")
    path = tmp / f"only_{key}.xml"
    path.write_text(ET.tostring(root, encoding="unicode"))
    shutil.copy(EXAMPLE.parent / "sphere.ply", tmp / "sphere.ply")
    return path


def test_mitsuba_renders_the_plugin_scene_as_the_local_model(tmp_path):
    """Mitsuba's ``direct`` integrator (via ``localillum mitsuba``), one emitter at
    a time with pixel-centre rays, summed, equals ``localillum render`` of the
    same file: the plugins are the same BRDFs and lights in both renderers."""
    size = ["-D", f"width={W}", "-D", f"height={H}"]
    local = tmp_path / "local.exr"
    assert main(["render", str(EXAMPLE), "-o", str(local), *size]) == 0
    total = np.zeros((H, W, 3))
    for key in ("key", "spot", "fill", "sun"):
        out = tmp_path / f"{key}.exr"
        assert main(["mitsuba", str(_one_emitter_copy(tmp_path, key)), "-o", str(out), *size]) == 0
        layers, attrs = read_exr(out)
        assert attrs["generatedBy"].startswith("Mitsuba")
        total += layers["beauty"]
    got = read_exr(local)[0]["beauty"].astype(np.float64)
    floor = EXACT_FLOOR * np.abs(total).max()
    rel = np.abs(got - total) / np.maximum(np.abs(total), floor)
    assert rel.max() <= EXACT_RTOL, rel.max()
    assert (total > 0).any(axis=-1).mean() > 0.5


def test_mitsuba_writes_png_and_default_output(tmp_path, capsys):
    shutil.copy(EXAMPLE, tmp_path / "s.xml")
    shutil.copy(EXAMPLE.parent / "sphere.ply", tmp_path / "sphere.ply")
    args = ["-D", "width=16", "-D", "height=12", "--spp", "2"]
    assert main(["mitsuba", str(tmp_path / "s.xml"), *args]) == 0
    assert (tmp_path / "s.exr").is_file()  # beside the scene, as Mitsuba's CLI
    assert main(["mitsuba", str(tmp_path / "s.xml"), "-o", str(tmp_path / "s.png"), *args]) == 0
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    assert not list(tmp_path.glob(".*.tmp*"))  # no temporary file left


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["missing.xml"], "scene file not found"),
        ([str(EXAMPLE), str(EXAMPLE), "-o", "x.exr"], "give one scene"),
        ([str(EXAMPLE), "-o", "x.tif"], "must end in .exr or .png"),
        ([str(EXAMPLE), "--sensor", "3", "-o", "OUT"], "has 1 sensor"),
    ],
)
def test_bad_input(tmp_path, capsys, argv, needle):
    argv = [str(tmp_path / "x.exr") if a == "OUT" else a for a in argv]
    assert main(["mitsuba", *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1


def test_bad_scene_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><bsdf type="nosuchplugin"/></scene>')
    assert main(["mitsuba", str(bad), "-o", str(tmp_path / "b.exr")]) == 2
    err = capsys.readouterr().err
    assert "bad.xml" in err and "nosuchplugin" in err and len(err.strip().splitlines()) == 1


def test_mitsubas_own_executable_cannot_see_python_plugins(tmp_path):
    """Why the command exists: the C++ ``mitsuba`` executable fails on the
    plugin scene (scalar_rgb: no libLLVM needed to show it)."""
    exe = shutil.which("mitsuba") or str(Path(__import__("sys").executable).parent / "mitsuba")
    if not Path(exe).exists():
        pytest.skip("no mitsuba executable")
    r = subprocess.run(
        [exe, "-m", "scalar_rgb", str(EXAMPLE), "-o", str(tmp_path / "x.exr")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    # its parser instantiates in parallel: either plugin is the first it misses
    assert re.search(r'Plugin "attenuated_(point|spot)" not found', r.stdout + r.stderr)
    assert not (tmp_path / "x.exr").exists()


def test_integrator_override_and_missing_integrator(tmp_path, capsys):
    root = ET.parse(EXAMPLE).getroot()
    root.remove(root.find("integrator"))
    bare = tmp_path / "bare.xml"
    bare.write_text(ET.tostring(root, encoding="unicode"))
    shutil.copy(EXAMPLE.parent / "sphere.ply", tmp_path / "sphere.ply")
    size = ["-D", "width=16", "-D", "height=12", "--spp", "2"]
    assert main(["mitsuba", str(bare), "-o", str(tmp_path / "a.exr"), *size]) == 2
    assert "has no <integrator>" in capsys.readouterr().err
    out = tmp_path / "b.exr"
    assert main(["mitsuba", str(bare), "-o", str(out), "--integrator", "path", *size]) == 0
    assert main(["mitsuba", str(bare), "-o", str(out), "--integrator", "nosuch", *size]) == 2


def test_an_integrator_a_plugin_cannot_serve_is_bad_input_not_a_crash(tmp_path, capsys):
    """``ptracer`` traces from the lights and needs ``Emitter.sample_wavelengths``:
    either the plugins provide it (exit 0) or the user gets one line naming
    what is missing (exit 2) — never an internal error."""
    size = ["-D", "width=16", "-D", "height=12", "--spp", "2"]
    argv = ["mitsuba", str(EXAMPLE), "-o", str(tmp_path / "p.exr"), "--integrator", "ptracer"]
    status = main(argv + size)
    err = capsys.readouterr().err
    assert status in (0, 2), err
    if status == 2:
        assert "does not implement" in err and len(err.strip().splitlines()) == 1


def _channel_types(path: Path) -> set[str]:
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {str(c.pixels.dtype) for c in f.channels().values()}


def test_exr_component_format_is_mitsubas_and_half_forces_float16(tmp_path):
    """Found: ``localillum mitsuba`` wrote float32 where Mitsuba writes the film's
    ``component_format`` (float16 by default). Now it writes as Mitsuba does,
    and ``--half`` gives float16 also for a film that asks for float32."""
    size = ["-D", "width=8", "-D", "height=6"]
    plain = tmp_path / "plain.xml"
    plain.write_text(
        EXAMPLE.read_text().replace('<string name="component_format" value="float32"/>', "")
    )
    shutil.copy(EXAMPLE.parent / "sphere.ply", tmp_path / "sphere.ply")
    as_mitsuba, forced = tmp_path / "a.exr", tmp_path / "b.exr"
    assert main(["mitsuba", str(plain), "-o", str(as_mitsuba), *size]) == 0
    assert _channel_types(as_mitsuba) == {"float16"}
    assert main(["mitsuba", str(EXAMPLE), "-o", str(forced), "--half", *size]) == 0
    assert _channel_types(forced) == {"float16"}
