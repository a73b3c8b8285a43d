"""The settings schema (localillum/settings.py, docs/design.md §7): one type,
bound and default per setting, the same from the CLI, a manifest and Python,
each error worded for its caller; settings that cannot apply are refused."""

from __future__ import annotations

import dataclasses
import inspect
import json
import pydoc

import pytest

import localillum as li
from localillum import commands as cli
from localillum.batch import parse_manifest
from localillum.errors import BadInputError
from localillum.renderer import RenderConfig
from localillum.settings import (
    AUTO_SETTINGS,
    MAX_SAMPLES,
    MAX_SPP,
    RENDER_SETTINGS,
    VALIDATE_SETTINGS,
)

#: every integer render setting and a value just past each bound
INT_SETTINGS = [s for s in RENDER_SETTINGS.values() if s.kind == "int"]
#: values an integer setting must refuse from Python and manifests alike
NOT_INTEGERS = [2.5, "4", True]


def _manifest(key: str, value) -> str:
    toml_value = json.dumps(value) if not isinstance(value, bool) else str(value).lower()
    return f'[[render]]\nscene = "builtin:spheres"\n{key} = {toml_value}\n'


def _run(argv, capsys) -> tuple[int, str]:
    status = cli.main(argv)
    return status, capsys.readouterr().err


# ----------------------------------------------------------------- the schema is the source


def test_render_config_fields_are_the_schema():
    fields = dataclasses.fields(RenderConfig)
    assert [f.name for f in fields] == list(RENDER_SETTINGS)
    for f in fields:
        assert f.default == RENDER_SETTINGS[f.name].default, f.name


def test_every_api_and_batch_setting_has_a_cli_flag():
    parser = cli.build_parser()
    sub = parser._subparsers._group_actions[0].choices  # argparse's subcommand table
    render_flags = {o for a in sub["render"]._actions for o in a.option_strings}
    validate_flags = {o for a in sub["validate"]._actions for o in a.option_strings}
    for s in RENDER_SETTINGS.values():
        assert f"--{s.flag}" in render_flags, s.name
    for s in VALIDATE_SETTINGS.values():
        assert f"--{s.flag}" in validate_flags, s.name
    assert "--exponent" in render_flags


# ----------------------------------------------------------------- exact types, one bound


@pytest.mark.parametrize("setting", INT_SETTINGS, ids=lambda s: s.name)
@pytest.mark.parametrize("value", NOT_INTEGERS, ids=repr)
def test_integer_settings_refuse_non_integers_from_python(setting, value):
    with pytest.raises(BadInputError, match=rf"^{setting.name}={value!r}: must be an integer"):
        RenderConfig(**{setting.name: value})


@pytest.mark.parametrize("setting", INT_SETTINGS, ids=lambda s: s.name)
@pytest.mark.parametrize("value", NOT_INTEGERS, ids=repr)
def test_integer_settings_refuse_non_integers_from_a_manifest(setting, value):
    with pytest.raises(BadInputError, match=rf"m\.toml:3: \[\[render\]\] #1: {setting.name} = "):
        parse_manifest(_manifest(setting.name, value), path="m.toml")


@pytest.mark.parametrize("setting", INT_SETTINGS, ids=lambda s: s.name)
@pytest.mark.parametrize("word", ["2.5", "four", "true"])
def test_integer_settings_refuse_non_integers_from_the_cli(setting, word, tmp_path, capsys):
    argv = ["render", "builtin:spheres", "-o", str(tmp_path / "a.exr"), f"--{setting.flag}", word]
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2
    assert f"--{setting.flag} {word}: must be an integer" in err
    assert not (tmp_path / "a.exr").exists()


@pytest.mark.parametrize("setting", INT_SETTINGS, ids=lambda s: s.name)
def test_the_same_bound_everywhere(setting, tmp_path, capsys):
    over = int(setting.maximum) + 1
    with pytest.raises(BadInputError, match=rf"{setting.name}={over}: must be in"):
        RenderConfig(**{setting.name: over})
    with pytest.raises(BadInputError, match=rf"{setting.name} = {over}: must be in"):
        parse_manifest(_manifest(setting.name, over), path="m.toml")
    argv = ["render", "builtin:spheres", "-o", str(tmp_path / "a.exr"), f"--{setting.flag}"]
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, str(over)])
    assert e.value.code == 2 and f"--{setting.flag} {over}: must be in" in capsys.readouterr().err
    # the bound itself is accepted everywhere
    assert getattr(RenderConfig(**{setting.name: int(setting.maximum)}), setting.name) == int(
        setting.maximum
    )
    parse_manifest(_manifest(setting.name, int(setting.maximum)), path="m.toml")


def test_spp_bound_is_uint32_everywhere():
    # was 2^32 - 1 in RenderConfig but 65536 in manifests
    assert RENDER_SETTINGS["spp"].maximum == MAX_SPP == 2**32 - 1
    job = parse_manifest(_manifest("spp", 100_000), path="m.toml").jobs[0]
    assert job.options["spp"] == 100_000
    assert RENDER_SETTINGS["ao_samples"].maximum == MAX_SAMPLES


def test_api_errors_are_worded_for_python(capsys):
    scene = li.load("builtin:spheres")
    with pytest.raises(BadInputError, match=r"^spp=0: must be in 1\.\.4294967295") as e:
        li.render(scene, spp=0)
    assert "--spp" not in str(e.value)
    with pytest.raises(BadInputError, match=r"^spp=2\.5: must be an integer"):
        li.render(scene, spp=2.5)
    with pytest.raises(BadInputError, match=r"^exponent='40': must be a number"):
        li.render(scene, exponent="40")
    with pytest.raises(BadInputError, match=r"^seed=-1: must be in 0\.\."):
        li.render(scene, seed=-1)
    assert li.render(scene, exponent=40, resolution=(8, 6)).config.exponent == 40.0


def test_validate_settings_are_checked_from_python():
    with pytest.raises(BadInputError, match=r"validate\(\): unknown keyword 'quik' \(did you"):
        li.validate("builtin:spheres", quik=True)
    with pytest.raises(BadInputError, match=r"^runs=2\.0: must be an integer"):
        li.validate("builtin:spheres", runs=2.0)


def test_exponent_from_the_cli_reaches_the_render(tmp_path, capsys):
    from localillum.outputs.exr import read_exr

    out = tmp_path / "a.exr"
    argv = ["render", "builtin:spheres", "-o", str(out), "--exponent", "7.5"]
    assert cli.main([*argv, "--resolution", "16x12"]) == 0
    _, attrs = read_exr(out)
    assert attrs["localillum.exponent"] == pytest.approx(7.5)


# ----------------------------------------------------------------- settings that cannot apply


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--tolerance", "delta_e2000_mean=1"], "--tolerance"),
        (["--explain"], "--explain"),
        (["--best-effort"], "--best-effort"),
        (["--visibility", "vertex"], "--visibility"),
        (["--model", "auto", "--shading", "flat"], "--shading"),
    ],
)
def test_settings_that_cannot_apply_are_refused(extra, flag, tmp_path, capsys):
    out = tmp_path / "a.exr"
    status, err = _run(["render", "builtin:spheres", "-o", str(out), *extra], capsys)
    assert status == 2, err
    assert flag in err and err.count("\n") == 1
    assert not out.exists()


def test_visibility_applies_with_gouraud(tmp_path, capsys):
    out = tmp_path / "a.exr"
    argv = ["render", "builtin:spheres", "-o", str(out), "--shading", "gouraud"]
    assert cli.main([*argv, "--visibility", "vertex", "--resolution", "16x12"]) == 0


def test_a_manifest_setting_that_applies_to_no_job_is_refused():
    text = '[[render]]\nscene = "builtin:spheres"\nvisibility = "vertex"\n'
    with pytest.raises(BadInputError, match=r"m\.toml:3: \[\[render\]\] #1: visibility applies"):
        parse_manifest(text, path="m.toml")
    # a sweep where some jobs use it is fine
    sweep = text + 'shading = ["phong", "gouraud"]\n'
    assert len(parse_manifest(sweep, path="m.toml").jobs) == 2


def test_scene_no_ops_get_one_warning(tmp_path, capsys):
    out = tmp_path / "a.exr"
    argv = ["render", "builtin:spheres", "-o", str(out), "--area-samples", "4"]
    assert cli.main([*argv, "--resolution", "16x12"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "area_samples has no effect" in err
    assert out.exists()


# ----------------------------------------------------------------- li.render is a function


def test_li_render_is_a_plain_function_with_its_own_help():
    assert inspect.isfunction(li.render)
    import localillum.renderer  # noqa: F401 - importing the stage must not shadow it

    assert inspect.isfunction(li.render)
    params = inspect.signature(li.render).parameters
    assert list(params)[:3] == ["scene", "config", "max_memory"]
    text = pydoc.render_doc(li.render)
    assert "Render ``scene`` with the local model" in text and "max_memory" in text


def test_error_types_are_exported():
    assert li.BadInputError is BadInputError
    assert issubclass(li.Interrupted, KeyboardInterrupt)
    assert issubclass(li.LLVMNotFoundError, RuntimeError)


def test_auto_settings_are_cli_only_and_need_auto():
    assert all(s.applies == "model=auto" for s in AUTO_SETTINGS.values())
