"""examples/: the scenes and files the README uses, run as written."""

from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

from localillum.commands import main
from localillum.outputs.exr import read_exr

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
#: small sizes for every example scene (their $parameters)
SMALL = {
    "phong_spheres.xml": ["-D", "width=32", "-D", "height=24"],
    "floating_sphere.xml": ["-D", "width=32", "-D", "height_px=24"],
}


def test_every_example_scene_is_listed():
    assert {p.name for p in EXAMPLES.glob("*.xml")} == set(SMALL)


@pytest.mark.parametrize("name", sorted(SMALL))
@pytest.mark.parametrize("shading", ["phong", "gouraud", "flat"])
def test_example_scene_renders_in_every_shading_mode(tmp_path, name, shading):
    out = tmp_path / "x.exr"
    argv = ["render", str(EXAMPLES / name), "-o", str(out), "--shading", shading, *SMALL[name]]
    assert main(argv) == 0
    beauty = read_exr(out)[0]["beauty"]
    assert beauty.shape == (24, 32, 3) and beauty.max() > 0


@pytest.mark.parametrize("name", sorted(SMALL))
def test_example_scene_renders_with_mitsuba(tmp_path, name):
    out = tmp_path / "m.exr"
    assert main(["mitsuba", str(EXAMPLES / name), "-o", str(out), "--spp", "4", *SMALL[name]]) == 0
    assert np.isfinite(read_exr(out)[0]["beauty"]).all()


def test_floating_sphere_has_a_small_shadow(tmp_path):
    """What the scene is for: the sphere's shadow on the plane covers a few
    per cent of the pixels (a mean-only criterion can trade it away)."""
    on, off = tmp_path / "on.exr", tmp_path / "off.exr"
    scene = str(EXAMPLES / "floating_sphere.xml")
    assert main(["render", scene, "-o", str(on), "--resolution", "160x120"]) == 0
    assert main(["render", scene, "-o", str(off), "--resolution", "160x120", "--no-shadows"]) == 0
    a, b = read_exr(on)[0]["beauty"], read_exr(off)[0]["beauty"]
    shadow = (a.sum(-1) < 0.5 * b.sum(-1)).mean()
    assert 0.01 < shadow < 0.10, shadow


def _readme_commands() -> list[str]:
    """``localillum …`` lines of the sh blocks of the README's "Examples" section."""
    text = (ROOT / "README.md").read_text()
    section = re.search(r"\n#+ Examples\n(.*?)(?=\n#+ )", text + "\n# end", re.S)
    cmds = []
    for block in re.findall(r"```sh\n(.*?)```", section.group(1) if section else "", re.S):
        for line in block.splitlines():
            line = line.split("  #", 1)[0].strip()
            if line.startswith("localillum "):
                cmds.append(line)
    return cmds


@pytest.mark.slow
def test_readme_example_commands_run_as_written(tmp_path, monkeypatch):
    """Every README command on the shipped examples runs from a copy of the
    repository root and exits 0 (diff with a tolerance may exit 1 on purpose:
    the README says so with `# exit 1`)."""
    shutil.copytree(EXAMPLES, tmp_path / "examples")
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    cmds = _readme_commands()
    assert len(cmds) >= 4, cmds
    text = (ROOT / "README.md").read_text()
    for cmd in cmds:
        expect = 1 if re.search(re.escape(cmd) + r"\s+# exit 1", text) else 0
        assert main(shlex.split(cmd)[1:]) == expect, cmd


@pytest.mark.slow
def test_batch_example_runs(tmp_path):
    assert main(["batch", str(EXAMPLES / "batch.toml"), "-o", str(tmp_path / "b")]) == 0
    assert len(list((tmp_path / "b").glob("*.exr"))) == 9
    assert (tmp_path / "b" / "floating_sphere" / "report.html").is_file()
