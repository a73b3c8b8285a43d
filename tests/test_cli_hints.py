"""Errors that name the fix: a misspelt option (the subcommand and "did you
mean"), an undefined $parameter (use -D; --spp does not fill $spp), Mitsuba's
parser errors in the one-line form for `localillum mitsuba` too."""

from __future__ import annotations

import pytest

from localillum.commands import main

SPP_SCENE = """<scene version="3.0.0">
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="6"/></film>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler></sensor>
  <emitter type="point"><point name="position" x="0" y="2" z="2"/></emitter>
  <shape type="sphere"/>
</scene>
"""


def _exit(argv) -> int:
    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code


def test_misspelt_option_names_the_subcommand_and_the_closest(tmp_path, capsys):
    assert _exit(["validate", "builtin:spheres", "--quik", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        "localillum validate: error: unknown option --quik (did you mean --quick?); "
        "see localillum validate --help"
    )
    assert _exit(["diff", "a.exr", "b.exr", "--jsn"]) == 2
    assert "localillum diff: error: unknown option --jsn (did you mean --json?)" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("command", ["render", "mitsuba"])
def test_undefined_parameter_says_use_D(tmp_path, capsys, command):
    scene = tmp_path / "spp.xml"
    scene.write_text(SPP_SCENE)
    out = tmp_path / "o.exr"
    assert main([command, str(scene), "--spp", "4", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{scene}:4: undefined parameter: $spp: give it a value with -D spp=VALUE" in err
    assert "--spp sets localillum's setting, it does not fill $spp" in err
    assert "[parser.cpp" not in err and "\n" not in err and not out.exists()
