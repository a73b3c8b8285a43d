"""Bad input, everywhere (docs/design.md §7): every command, every kind of bad scene,
parameter, output path and manifest gives exit status 2, exactly one line on
stderr that names the file / object / value, no traceback and no output.
The XML, manifest and suite loaders are fuzzed: success or BadInputError only."""

from __future__ import annotations

import copy
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from localillum import batch
from localillum import commands as cli
from localillum.batch import parse_manifest
from localillum.errors import BadInputError
from localillum.outputs.exr import read_exr
from localillum.scene.loader import load_scene
from localillum.validation.suite import load_suite

GOOD_XML = """<scene version="3.0.0">
  <sensor type="perspective" id="cam">
    <float name="fov" value="45"/>
    <transform name="to_world"><lookat origin="0,-6,3" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="point" id="lamp">
    <point name="position" value="1,-2,3"/><rgb name="intensity" value="10,8,6"/>
  </emitter>
  <bsdf type="blinnphong" id="mat">
    <rgb name="diffuse_reflectance" value="0.5,0.4,0.3"/>
    <float name="exponent" value="30"/>
  </bsdf>
  <shape type="sphere" id="ball"><ref id="mat"/></shape>
</scene>
"""
_EMITTER = re.compile(r"<emitter.*?</emitter>", re.S)


def _with_emitter(xml: str) -> str:
    return _EMITTER.sub(xml, GOOD_XML)


#: case -> (scene XML or None for a missing file, words the message must contain)
#: "{file}" stands for the scene file's name.
SCENE_CASES = {
    "malformed-xml": (GOOD_XML.replace("</scene>", ""), ["{file}", "malformed XML"]),
    "missing-file": (None, ["{file}", "not found"]),
    "unknown-plugin": (
        GOOD_XML.replace('type="point"', 'type="nosuchlight"'),
        ["{file}", "'lamp'", "nosuchlight"],
    ),
    "unknown-bsdf-plugin": (
        GOOD_XML.replace('type="blinnphong"', 'type="nosuchbsdf"'),
        ["{file}:11", "nosuchbsdf", "not found"],
    ),
    "no-sensor": (re.sub(r"<sensor.*?</sensor>", "", GOOD_XML, flags=re.S), ["{file}", "sensor"]),
    "no-emitters": (_EMITTER.sub("", GOOD_XML), ["{file}", "emitters"]),
    # envmaps are supported now: a missing image is the error (file, line, plugin, value)
    "envmap-image-missing": (
        _with_emitter(
            '<emitter type="envmap" id="sky"><string name="filename" value="sky.exr"/></emitter>'
        ),
        ["{file}", "envmap", "sky.exr"],
    ),
    "nan-intensity": (
        GOOD_XML.replace("10,8,6", "nan,8,6"),
        ["{file}", "lamp", "intensity", "nan"],
    ),
    "negative-intensity": (
        GOOD_XML.replace("10,8,6", "-1,8,6"),
        ["{file}", "lamp", "intensity", "-1"],
    ),
    "inf-intensity": (
        GOOD_XML.replace("10,8,6", "inf,8,6"),
        ["{file}", "lamp", "intensity", "inf"],
    ),
    "negative-alpha": (
        GOOD_XML.replace('name="exponent" value="30"', 'name="exponent" value="-3"'),
        ["{file}", "'mat'", "exponent", "-3"],
    ),
    "nan-alpha": (
        GOOD_XML.replace('name="exponent" value="30"', 'name="exponent" value="nan"'),
        ["{file}", "'mat'", "exponent", "nan"],
    ),
    "nan-native-point-light": (
        GOOD_XML.replace('value="1,-2,3"', 'value="nan,-2,3"'),
        ["{file}", "lamp", "position", "nan"],
    ),
    "nan-sensor-fov": (
        GOOD_XML.replace('name="fov" value="45"', 'name="fov" value="nan"'),
        ["{file}", "'cam'", "fov", "nan"],
    ),
    "nan-native-diffuse": (
        GOOD_XML.replace('type="blinnphong"', 'type="diffuse"')
        .replace("diffuse_reflectance", "reflectance")
        .replace('<float name="exponent" value="30"/>', "")
        .replace("0.5,0.4,0.3", "0.5,nan,0.3"),
        ["{file}", "'mat'", "reflectance", "nan"],
    ),
    "film-size-0": (
        GOOD_XML.replace('name="width" value="32"', 'name="width" value="0"'),
        ["{file}", "'cam'", "0x24"],
    ),
}
COMMANDS = ("render", "reference", "validate", "batch")


def _run(argv: list[str], capfd) -> tuple[int, str, str]:
    try:
        if argv[0] == "batch":
            rc = cli.main(argv)
        else:
            rc = cli.main(argv)
    except SystemExit as e:  # argparse usage errors exit from the parser
        rc = e.code
    out, err = capfd.readouterr()
    return rc, out, err


def _files_under(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*") if p.is_file())


def _argv(command: str, tmp_path: Path, scene: str, *, flags=(), keys: str = "") -> list[str]:
    out = tmp_path / "out"
    out.mkdir(exist_ok=True)
    if command in ("render", "reference"):
        return [command, scene, "-o", str(out / "image.exr"), *flags]
    if command == "validate":
        return ["validate", scene, "-o", str(out / "report"), "--quick", *flags]
    manifest = tmp_path / "batch.toml"
    manifest.write_text(f"[[render]]\nscene = {scene!r}\n{keys}")
    return ["batch", str(manifest), "-o", str(out / "batch"), *flags]


def _check(rc, out, err, words, tmp_path):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err + out
    for w in words:
        assert w in lines[0], f"{w!r} not in: {lines[0]}"
    assert not _files_under(tmp_path / "out"), "bad input left output behind"


@pytest.mark.parametrize("case", SCENE_CASES)
@pytest.mark.parametrize("command", COMMANDS)
def test_bad_scene(command, case, tmp_path, capfd):
    text, words = SCENE_CASES[case]
    scene = tmp_path / f"{case}.xml"
    if text is not None:
        scene.write_text(text)
    rc, out, err = _run(_argv(command, tmp_path, str(scene)), capfd)
    words = [w.replace("{file}", scene.name) for w in words]
    if command == "batch":
        words.append("batch.toml")
    _check(rc, out, err, words, tmp_path)


@pytest.mark.parametrize("command", ["render", "reference", "batch"])
def test_resolution_zero(command, tmp_path, capfd):
    argv = _argv(
        command,
        tmp_path,
        "builtin:spheres",
        flags=() if command == "batch" else ("--resolution", "0x0"),
        keys='resolution = "0x0"\n',
    )
    rc, out, err = _run(argv, capfd)
    _check(rc, out, err, ["resolution", "0x0"], tmp_path)


@pytest.mark.parametrize(
    "command",
    [
        "render",
        "reference",
        "validate",
        "batch",
    ],
)
def test_unwritable_output_path(command, tmp_path, capfd):
    (tmp_path / "out").mkdir()
    blocker = tmp_path / "out" / "a-file"  # a path below a regular file cannot be created
    blocker.write_text("not a folder")
    target = {
        "render": blocker / "image.exr",
        "reference": blocker / "image.exr",
        "validate": blocker / "report",
        "batch": blocker / "batch",
    }[command]
    argv = _argv(command, tmp_path, "builtin:spheres")
    argv[argv.index("-o") + 1] = str(target)
    rc, out, err = _run(argv, capfd)
    blocker.unlink()
    _check(rc, out, err, [str(blocker)], tmp_path)


@pytest.mark.parametrize("command", ["render", "validate", "batch"])
def test_output_that_is_the_wrong_kind_of_file(command, tmp_path, capfd):
    (tmp_path / "out").mkdir()
    existing = tmp_path / "out" / ("folder.exr" if command == "render" else "a-file")
    if command == "render":
        existing.mkdir()
    else:
        existing.write_text("x")
    argv = _argv(command, tmp_path, "builtin:spheres")
    argv[argv.index("-o") + 1] = str(existing)
    rc, out, err = _run(argv, capfd)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and str(existing) in lines[0], err
    assert "Traceback" not in err


#: manifest text -> words of the message (batch only)
MANIFEST_CASES = {
    "unknown-top-level-key": ('jobz = 1\n[[render]]\nscene = "builtin:spheres"\n', ["'jobz'"]),
    "unknown-defaults-key": (
        '[defaults]\nresolutoin = "8x8"\n[[render]]\nscene = "builtin:spheres"\n',
        ["[defaults]", "'resolutoin'"],
    ),
    "unknown-render-key": (
        '[[render]]\nscene = "builtin:spheres"\nshadow = false\n',
        ["[[render]] #1", "'shadow'"],
    ),
    "unknown-validate-key": (
        '[[validate]]\nscene = "builtin:spheres"\nfast = true\n',
        ["[[validate]] #1", "'fast'"],
    ),
    "nan-exponent": ('[[render]]\nscene = "builtin:spheres"\nexponent = nan\n', ["exponent = nan"]),
    "inf-exponent": ('[[render]]\nscene = "builtin:spheres"\nexponent = inf\n', ["exponent = inf"]),
    "negative-alpha": (
        '[[render]]\nscene = "builtin:spheres"\nexponent = [8, -1]\n',
        ["exponent = -1", "negative"],
    ),
    "negative-spp": ('[[render]]\nscene = "builtin:spheres"\nspp = -4\n', ["spp = -4"]),
    "exponent-without-phong": (
        '[[render]]\nscene = "builtin:cornell-box"\nexponent = 8\n',
        ["builtin:cornell-box", "exponent", "none"],
    ),
    "analytic-shape-flat": (
        "[[render]]\nscene = 'ball.xml'\nshading = 'flat'\n",
        ["ball.xml", "'ball'", "flat"],
    ),
    "malformed-toml": ('[[render]\nscene = "builtin:spheres"\n', ["malformed TOML"]),
    "no-jobs": ("[defaults]\nspp = 2\n", ["no jobs"]),
}


@pytest.mark.parametrize("case", MANIFEST_CASES)
def test_bad_manifest(case, tmp_path, capfd):
    text, words = MANIFEST_CASES[case]
    (tmp_path / "ball.xml").write_text(GOOD_XML)
    manifest = tmp_path / "batch.toml"
    manifest.write_text(text)
    (tmp_path / "out").mkdir()
    rc, out, err = _run(["batch", str(manifest), "-o", str(tmp_path / "out" / "b")], capfd)
    _check(rc, out, err, [str(manifest), *words], tmp_path)


@pytest.mark.parametrize(
    "argv, words",
    [
        (["batch", "{tmp}/missing.toml", "-o", "{tmp}/out/b"], ["missing.toml", "not found"]),
        (["batch", "{tmp}", "-o", "{tmp}/out/b"], ["is a directory"]),
        (["scenes", "--bogus"], ["--bogus"]),
        (["render", "builtin:nope", "-o", "{tmp}/out/x.exr"], ["nope"]),
        (["render", "builtin:spheres", "-o", "{tmp}/out/x.png"], ["x.png", ".exr"]),
        (["render", "builtin:spheres", "-o", "{tmp}/out/x.exr", "--spp", "0"], ["--spp"]),
        (["render", "builtin:spheres", "-o", "{tmp}/out/x.exr", "--variant", "gpu"], ["gpu"]),
        (["render", "scene.ply", "-o", "{tmp}/out/x.exr"], ["scene.ply"]),
        (["validate", "-o", "{tmp}/out/v"], ["SCENE"]),
    ],
)
def test_other_bad_arguments(argv, words, tmp_path, capfd):
    (tmp_path / "out").mkdir()
    (tmp_path / "scene.ply").write_text("ply")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[1] == "scene.ply":
        argv[1] = str(tmp_path / "scene.ply")
    rc, out, err = _run(argv, capfd)
    _check(rc, out, err, words, tmp_path)


@pytest.mark.parametrize(
    "command, case",
    [("render", "nan-intensity"), ("reference", "envmap-image-missing"), ("batch", "no-sensor")],
)
def test_a_real_process_prints_one_line_and_no_traceback(command, case, tmp_path):
    text, _ = SCENE_CASES[case]
    scene = tmp_path / f"{case}.xml"
    scene.write_text(text)
    argv = _argv(command, tmp_path, str(scene))
    cmd = [sys.executable, "-m", "localillum", *argv]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "Traceback" not in p.stderr + p.stdout and scene.name in p.stderr
    assert not _files_under(tmp_path / "out")


# --------------------------------------------------------------------------- fuzzing

FUZZ = settings(
    max_examples=int(os.environ.get("LOCALILLUM_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)
NASTY = ["nan", "-nan", "inf", "-inf", "1e999", "-1", "0", "", "abc", "1,2", "$x", "99999999"]
TAGS = ["float", "integer", "rgb", "point", "vector", "string", "boolean", "ref", "transform"]
TYPES = ["point", "spot", "envmap", "area", "phong", "blinnphong", "diffuse", "sphere", "nope"]


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    (folder / "ball.xml").write_text(GOOD_XML)
    return folder


def _load_or_bad_input(path: Path) -> None:
    try:
        load_scene(str(path))
    except BadInputError:
        pass  # the only failure allowed


@FUZZ
@given(data=st.one_of(st.binary(max_size=200), st.text(max_size=200)))
def test_fuzz_xml_loader_random_input(fuzz_dir, data):
    path = fuzz_dir / "random.xml"
    path.write_bytes(data if isinstance(data, bytes) else data.encode("utf-8", "surrogatepass"))
    _load_or_bad_input(path)


@st.composite
def mutated_xml(draw):
    root = ET.fromstring(GOOD_XML)
    elements = list(root.iter())
    for _ in range(draw(st.integers(1, 4))):
        el = draw(st.sampled_from(elements))
        op = draw(st.sampled_from(["value", "type", "tag", "drop", "copy", "name"]))
        parent = next((p for p in root.iter() if el in list(p)), None)
        if op == "value":
            el.set("value", draw(st.one_of(st.sampled_from(NASTY), st.text(max_size=8))))
        elif op == "type":
            el.set("type", draw(st.sampled_from(TYPES)))
        elif op == "tag" and parent is not None:
            el.tag = draw(st.sampled_from(TAGS))
        elif op == "name":
            el.set("name", draw(st.sampled_from(["exponent", "intensity", "width", "x", ""])))
        elif op == "drop" and parent is not None:
            parent.remove(el)
            elements = list(root.iter())
        elif op == "copy" and parent is not None:
            parent.append(copy.deepcopy(el))
            elements = list(root.iter())
    return ET.tostring(root, encoding="unicode")


@FUZZ
@given(text=mutated_xml())
def test_fuzz_xml_loader_mutated_scene(fuzz_dir, text):
    path = fuzz_dir / "mutated.xml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _load_or_bad_input(path)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(v), repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return '"' + "".join(c if c.isalnum() or c in " .:-_x" else f"\\u{ord(c):04x}" for c in v) + '"'


def _toml(doc: dict) -> str:
    lines = []
    for key, value in doc.items():
        if isinstance(value, dict):
            lines.append(f"[{key}]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in value.items()]
        else:
            for table in value:
                lines.append(f"[[{key}]]")
                lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


_KEYS = sorted(set(batch.RENDER_KEYS) | set(batch.VALIDATE_KEYS) | {"variant", "bogus"})
_SCALARS = st.one_of(
    st.integers(-3, 300),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(alphabet=st.characters(codec="ascii"), max_size=10),
    st.sampled_from(
        ["builtin:spheres", "builtin:nope", "ball.xml", "missing.xml", "flat", "phong", "64x48"]
        + ["0x0", "energy", "classic", "llvm_ad_rgb", "blinn-phong", "area"]
    ),
)
_VALUES = st.one_of(_SCALARS, st.lists(_SCALARS, max_size=3))
_TABLE = st.dictionaries(st.sampled_from(_KEYS), _VALUES, max_size=5)
_MANIFESTS = st.fixed_dictionaries(
    {},
    optional={
        "defaults": _TABLE,
        "render": st.lists(_TABLE, max_size=3),
        "validate": st.lists(_TABLE, max_size=2),
    },
)


def _one_or_sweep(values):
    return st.one_of(st.sampled_from(values), st.lists(st.sampled_from(values), max_size=3))


#: mostly valid tables, so that expansion, ids and clash resolution run too
_PLAUSIBLE_TABLE = st.fixed_dictionaries(
    {"scene": _one_or_sweep(["builtin:spheres", "builtin:coarse-sphere", "ball.xml"])},
    optional={
        "shading": _one_or_sweep(["flat", "gouraud", "phong", "toon"]),
        "shadows": _one_or_sweep([True, False]),
        "spp": _one_or_sweep([1, 2, 4, 0]),
        "exponent": _one_or_sweep([0.0, 8, 32.5, 1e4, -1.0, float("nan")]),
        "resolution": _one_or_sweep(["64x48", "8x8", "0x0", "x"]),
        "name": st.sampled_from(["a", "a/b", "..", "x" * 300, ""]),
        "quick": st.booleans(),
    },
)
_PLAUSIBLE = st.fixed_dictionaries(
    {"render": st.lists(_PLAUSIBLE_TABLE, max_size=3)},
    optional={"validate": st.lists(_PLAUSIBLE_TABLE, max_size=2)},
)


def _parse_or_bad_input(text: str, folder: Path) -> None:
    try:
        m = parse_manifest(text, path="fuzz.toml", base_dir=folder)
    except BadInputError as e:
        assert str(e).startswith("fuzz.toml"), str(e)
        return
    assert m.jobs and len({j.id for j in m.jobs}) == len(m.jobs)
    assert all(re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9._=+-]*", j.id) for j in m.jobs)


@FUZZ
@given(doc=st.one_of(_MANIFESTS, _PLAUSIBLE))
def test_fuzz_manifest_structures(fuzz_dir, doc):
    _parse_or_bad_input(_toml(doc), fuzz_dir)


VALID_MANIFEST = """[defaults]
resolution = "64x48"
[[render]]
scene = "builtin:spheres"
shading = ["flat", "gouraud", "phong"]
[[render]]
scene = "ball.xml"
exponent = [8, 32, 128]
[[validate]]
scene = "builtin:coarse-sphere"
quick = true
"""


@FUZZ
@given(
    edits=st.lists(
        st.tuples(st.integers(0, len(VALID_MANIFEST)), st.integers(0, 3), st.text(max_size=4)),
        min_size=1,
        max_size=4,
    )
)
def test_fuzz_manifest_mutated_text(fuzz_dir, edits):
    text = VALID_MANIFEST
    for pos, cut, insert in edits:
        text = text[:pos] + insert + text[pos + cut :]
    _parse_or_bad_input(text, fuzz_dir)


@FUZZ
@given(data=st.one_of(st.text(max_size=200), _MANIFESTS.map(_toml)))
def test_fuzz_manifest_random_text_and_suite_loader(fuzz_dir, data):
    _parse_or_bad_input(data, fuzz_dir)
    path = fuzz_dir / "suite.toml"
    path.write_text(data, encoding="utf-8", errors="surrogatepass")
    try:
        load_suite(path)
    except BadInputError:
        pass


@pytest.mark.parametrize(
    "text, words",
    [
        ("[settings]\nmax_side = 64\nspeed = 2\n", ["[settings]", "speed"]),
        ('[[scene]]\nname = "builtin:spheres"\ncolour = 1\n', ["scene #1", "colour"]),
        ("settings = 3\n", ["settings", "table"]),
        ("scene = [1, 2]\n", ["scene", "array of tables"]),
    ],
)
def test_bad_validation_suite_file(text, words, tmp_path, capfd):
    suite = tmp_path / "suite.toml"
    suite.write_text(text)
    (tmp_path / "out").mkdir()
    rc, out, err = _run(
        ["validate", "--suite", str(suite), "-o", str(tmp_path / "out" / "v")], capfd
    )
    _check(rc, out, err, [str(suite), *words], tmp_path)


# --------------------------------------------------------------------------- output names


def test_a_245_character_output_name_is_legal(tmp_path, capfd):
    """Found: a legal 245-character name was refused after rendering: the
    temporary name (``.NAME.<hex>.tmp``) was longer than 255 bytes."""
    (tmp_path / "out").mkdir()
    stem = "a" * 241
    out, preview = tmp_path / "out" / f"{stem}.exr", tmp_path / "out" / f"{stem}.png"
    argv = ["render", "builtin:shadowed-sphere", "-o", str(out), "--resolution", "8x6"]
    rc, _, err = _run([*argv, "--preview", str(preview)], capfd)
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [out.name, preview.name]


@pytest.mark.parametrize("command", ["render", "reference", "validate-baselines"])
def test_an_output_name_too_long_for_the_file_system_is_bad_input(command, tmp_path, capfd):
    (tmp_path / "out").mkdir()
    suffix = ".json" if command == "validate-baselines" else ".exr"
    out = tmp_path / "out" / ("b" * (256 - len(suffix)) + suffix)
    if command == "validate-baselines":
        argv = ["validate", "builtin:shadowed-sphere", "-o", str(tmp_path / "out" / "v")]
        argv += ["--write-baselines", str(out)]
    else:
        argv = [command, "builtin:shadowed-sphere", "-o", str(out)]
    rc, out_text, err = _run(argv, capfd)
    _check(rc, out_text, err, ["256 bytes", "more than the 255"], tmp_path)


def test_a_variant_that_does_not_work_end_to_end_is_not_offered(tmp_path, capfd):
    """Found: ``--variant scalar_rgb`` was accepted and ended in a TypeError (exit 1)."""
    argv = _argv("render", tmp_path, "builtin:shadowed-sphere", flags=("--variant", "scalar_rgb"))
    rc, out, err = _run(argv, capfd)
    _check(rc, out, err, ["'scalar_rgb'", "llvm_ad_rgb, cuda_ad_rgb"], tmp_path)


# --------------------------------------------------------------------------- float32's range

#: the lamp of GOOD_XML, 1e29 times brighter: radiance ~1e29, its square 1e58
#: (float32 ends at 3.4e38)
HUGE_XML = GOOD_XML.replace("10,8,6", "1e30,8e29,6e29")
#: float32 products of the same inputs scaled by 1e29 agree to a few ulps
SCALED_RTOL = 1e-5


def test_a_reference_of_a_1e30_light_is_exact_in_float64(tmp_path, capfd):
    """Found: intensity 1e30 rendered, but ``reference`` and ``validate``
    exited 1: the sum of squared radiance overflowed float32."""
    (tmp_path / "huge.xml").write_text(HUGE_XML)
    (tmp_path / "plain.xml").write_text(GOOD_XML)
    out = tmp_path / "out"
    out.mkdir()
    images = {}
    for name in ("huge", "plain"):
        # 64 spp of a delta light: identical samples, whose variance is 0 however large
        argv = ["reference", str(tmp_path / f"{name}.xml"), "-o", str(out / f"{name}.exr")]
        rc, _, err = _run([*argv, "--pixel-centres", "--spp", "64", "--no-cache"], capfd)
        assert rc == 0, err
        images[name], _ = read_exr(out / f"{name}.exr")
    huge, plain = images["huge"], images["plain"]
    assert np.isfinite(huge["beauty"]).all() and huge["beauty"].max() > 1e27
    np.testing.assert_allclose(huge["beauty"] / 1e29, plain["beauty"], rtol=SCALED_RTOL)
    assert not huge["variance"].any() and not plain["variance"].any()


def test_a_reference_variance_beyond_float32_is_bad_input_with_the_bound(tmp_path, capfd):
    # the box filter integrates over pixels across the ball's silhouette: a real
    # variance ~(1e29)², which float32 cannot hold
    scene = tmp_path / "huge.xml"
    scene.write_text(HUGE_XML)
    argv = _argv("reference", tmp_path, str(scene), flags=("--spp", "4", "--no-cache"))
    rc, out, err = _run(argv, capfd)
    _check(rc, out, err, ["huge.xml", "'lamp'", "variance", "3.4e+38", "at least"], tmp_path)


@pytest.mark.slow
def test_validate_of_a_1e30_light(tmp_path, capfd):
    scene = tmp_path / "huge.xml"
    scene.write_text(HUGE_XML)
    argv = ["validate", str(scene), "-o", str(tmp_path / "v"), "--quick", "--max-side", "16"]
    rc, _, err = _run([*argv, "--runs", "1"], capfd)
    assert rc == 0, err
    report = json.loads((tmp_path / "v" / "report.json").read_text())
    impl = [r for r in report["scenes"][0]["results"] if r.get("kind") == "implementation"]
    assert impl and all(r["passed"] for r in impl)
