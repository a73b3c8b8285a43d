"""The command line as a user meets it: help and defaults on every option,
one --shadows/--no-shadows, -D and -m where a scene is loaded, progress that
names its stage, and README coverage of every option."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from localillum.commands import COMMANDS, build_parser, main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "phong_spheres.xml"

#: commands that load a scene, and so take -D KEY=VALUE and -m VARIANT
SCENE_COMMANDS = ("render", "reference", "validate", "mitsuba")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _options(p: argparse.ArgumentParser):
    for a in p._actions:
        if isinstance(a, argparse._HelpAction) or a.help == argparse.SUPPRESS:
            continue
        yield a


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_option_has_help_and_a_default(command):
    p = _subparsers()[command]
    for a in _options(p):
        name = a.option_strings[-1] if a.option_strings else a.dest
        assert a.help and len(a.help) > 10, f"{command} {name}: no help"
        if a.option_strings and not a.required:
            # the default is stated in brackets: [16], [off], [the scene's film], ...
            assert re.search(r"\[[^\]]+\]", a.help), f"{command} {name}: no [default] in help"


@pytest.mark.parametrize("command", SCENE_COMMANDS)
def test_scene_commands_take_defines_and_variant(command):
    flags = {s for a in _subparsers()[command]._actions for s in a.option_strings}
    assert {"-D", "-m", "--variant"} <= flags, command


def test_shadows_is_one_boolean_option():
    p = _subparsers()["render"]
    from localillum.commands.render import config_of

    ns = p.parse_args(["s.xml", "-o", "o.exr"])
    assert ns.shadows is None and config_of(ns).shadows is True  # not given: the default
    assert p.parse_args(["s.xml", "-o", "o.exr", "--no-shadows"]).shadows is False
    assert p.parse_args(["s.xml", "-o", "o.exr", "--shadows"]).shadows is True
    [action] = [a for a in p._actions if a.dest == "shadows"]
    assert action.option_strings == ["--shadows", "--no-shadows"]


def test_contradicting_shadow_flags_are_bad_input(capsys):
    with pytest.raises(SystemExit) as info:  # a usage error, as argparse's own
        main(["render", str(EXAMPLE), "-o", "x.exr", "--shadows", "--no-shadows"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--shadows and --no-shadows contradict" in err and not Path("x.exr").exists()


def test_define_changes_the_scene(tmp_path):
    from localillum.outputs.exr import read_exr

    out = tmp_path / "d.exr"
    assert main(["render", str(EXAMPLE), "-o", str(out), "-D", "width=32", "-D", "height=20"]) == 0
    assert read_exr(out)[0]["beauty"].shape == (20, 32, 3)
    assert main(["render", str(EXAMPLE), "-o", str(out), "-D", "width"]) == 2


@pytest.fixture
def terminal(monkeypatch):
    """Pretend stderr is a terminal so that the bars draw (into capsys)."""
    import localillum.progress as progress

    monkeypatch.setattr(progress, "enabled", lambda: True)


def test_render_progress_names_each_stage(tmp_path, capsys, terminal):
    out = tmp_path / "p.exr"
    assert main(["render", str(EXAMPLE), "-o", str(out), "--resolution", "32x24"]) == 0
    err = capsys.readouterr().err
    for stage in ("render: load", "render: trace + shade", "render: write"):
        assert stage in err, stage


def test_reference_progress_names_each_emitter(tmp_path, capsys, terminal):
    out = tmp_path / "r.exr"
    argv = ["reference", str(EXAMPLE), "-o", str(out), "--resolution", "16x12", "--no-cache"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    for key in ("key", "spot", "fill", "sun"):
        assert f"reference: emitter '{key}'" in err, key


def test_no_bars_when_stderr_is_not_a_terminal(tmp_path, capsys):
    out = tmp_path / "q.exr"
    assert main(["render", str(EXAMPLE), "-o", str(out), "--resolution", "32x24"]) == 0
    err = capsys.readouterr().err
    assert "render: load" not in err and len(err.strip().splitlines()) == 1


def test_batch_names_each_job(tmp_path, capsys, terminal):
    manifest = tmp_path / "b.toml"
    manifest.write_text(
        '[[render]]\nscene = "builtin:spheres"\nresolution = "32x24"\nshading = ["phong", "flat"]\n'
    )
    assert main(["batch", str(manifest), "-o", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "batch [1/2] spheres__shading=phong: done" in err
    assert "batch [2/2] spheres__shading=flat: done" in err


def test_every_help_option_appears_in_the_readme():
    """Each option of each command's --help is documented in README.md."""
    readme = (ROOT / "README.md").read_text()
    missing = []
    for command, p in _subparsers().items():
        if f"localillum {command}" not in readme:
            missing.append(f"localillum {command}")
        for a in _options(p):
            for flag in a.option_strings:
                if not re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", readme):
                    missing.append(f"{command} {flag}")
    assert not missing, f"README.md does not mention: {', '.join(missing)}"


def test_quiet_verbose_and_threads_are_global_options(tmp_path, capsys):
    """``-q`` drops notes and progress lines, ``--threads N`` sets Dr.Jit's
    worker count (at least 2 on LLVM: the calling thread computes denormals
    differently), and ``-q`` with ``-v`` contradict each other."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from localillum.progress import set_verbosity

    out = tmp_path / "a.exr"
    scene = str(EXAMPLE)
    import shutil

    shutil.copytree(EXAMPLE.parent, tmp_path, dirs_exist_ok=True)  # the scene's meshes
    mi.Bitmap(np.full((4, 8, 3), 0.5, np.float32)).write(str(tmp_path / "sky.exr"))
    sky = tmp_path / "sky.xml"  # an envmap: render notes how the local model represents it
    sky.write_text(
        EXAMPLE.read_text().replace(
            "</scene>",
            '<emitter type="envmap"><string name="filename" value="sky.exr"/></emitter></scene>',
        )
    )
    try:
        assert main(["render", str(sky), "-o", str(out), "--resolution", "8x6"]) == 0
        assert "note:" in capsys.readouterr().err
        assert main(["-q", "--threads", "3", "render", str(sky), "-o", str(out)]) == 0
        err = capsys.readouterr().err
        assert "note:" not in err and out.exists()
        assert dr.thread_count() == 3
        assert main(["--threads", "1", "render", scene, "-o", str(out)]) == 0
        assert dr.thread_count() == 2
    finally:
        set_verbosity(0)
    with pytest.raises(SystemExit) as e:
        main(["-q", "-v", "render", scene, "-o", str(out)])
    assert e.value.code == 2


def test_progress_bars_name_a_scene_file_by_its_name():
    """Found: validate's bars were prefixed with the absolute scene path, which
    filled a terminal line before the bar began."""
    from localillum.progress import short_label

    assert short_label("/very/long/path/to/scenes/cbox.xml") == "cbox.xml"
    assert short_label("builtin:spheres") == "builtin:spheres"
    assert short_label("<dict>") == "<dict>"


#: modules a ``localillum render`` process must not import: colour-science
#: pulls in Matplotlib and SciPy (seconds of start-up; only the metrics need it)
HEAVY_MODULES = ("colour", "matplotlib", "scipy")


def test_render_process_does_not_import_the_metrics_stack(tmp_path):
    import json
    import os
    import subprocess
    import sys

    code = (
        "import sys, json, localillum.commands as c; c.build_parser(); "
        f"print(json.dumps([m for m in {HEAVY_MODULES!r} if m in sys.modules]))"
    )
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
    # and a metric still works (colour-science imported on first use)
    import numpy as np

    from localillum.validation.metrics import delta_e2000_mean

    a = np.full((4, 4, 3), 0.5)
    assert delta_e2000_mean(a, a) == 0.0 and delta_e2000_mean(a * 0.5, a) > 1.0
