"""The corpus rule (issue 10): every documentation scene of Mitsuba's data
repository is either rendered with a finite image, or refused with exit
status 2 and one line that names the unsupported feature by its XML plugin
name and the object by id or by file and line. Which scenes render is not
encoded here (it grows as features land): the rule is.

The walk itself is ``tools/corpus_table.py`` (which also prints the README's
support table); scenes render at 16×12 with ``-D`` for undefined
``$parameters``."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

_TOOL = Path(__file__).resolve().parents[1] / "tools" / "corpus_table.py"
_spec = importlib.util.spec_from_file_location("corpus_table", _TOOL)
corpus_table = sys.modules.setdefault("corpus_table", importlib.util.module_from_spec(_spec))
_spec.loader.exec_module(corpus_table)

CORPUS = corpus_table.find_corpus()
SCENES = sorted(p.name for p in CORPUS.glob("*.xml")) if CORPUS else []
#: C++ class names (``SmoothDielectric``, ``EnvironmentMapEmitter``): never the
#: way a message names a feature
_CLASS_NAME = re.compile(r"\b[A-Z][a-z]+(?:[A-Z][a-z]+)+\b")
#: an object named by id (``'floor'``) or by file and line (``scene.xml:12``)
_OBJECT = re.compile(r"'[^']+'|\"[^\"]+\"|\.xml:\d+")


def xml_plugins(scene: Path) -> set[str]:
    """The ``type="…"`` plugin names of a scene file and the files it includes."""
    names: set[str] = set()
    todo, seen = [scene], set()
    while todo:
        path = todo.pop()
        if path in seen or not path.is_file():
            continue
        seen.add(path)
        text = path.read_text(errors="replace")
        names |= set(re.findall(r'\btype="(\w+)"', text))
        todo += [scene.parent / f for f in re.findall(r'<include\s+filename="([^"$]+)"', text)]
    return names


@pytest.mark.slow
@pytest.mark.skipif(CORPUS is None, reason="shared/scenes/mitsuba-data is not beside the repo")
@pytest.mark.parametrize("name", SCENES)
def test_scene_is_rendered_or_refused_naming_plugin_and_object(name):
    outcome = corpus_table.walk_scene(CORPUS / name)
    assert outcome.status != "failed", outcome
    if outcome.status == "rendered":
        return  # exit 0 and every layer of the EXR finite (walk_scene checks)
    assert outcome.exit_code == 2 and "\n" not in outcome.message, outcome
    reason = corpus_table.short_reason(outcome)
    plugins = xml_plugins(CORPUS / name)
    named = [p for p in plugins if re.search(rf"['\"]{re.escape(p)}['\"]", reason)]
    assert named, f"{name}: the refusal names none of the plugins {sorted(plugins)}: {reason}"
    assert _OBJECT.search(reason.replace(f"'{named[0]}'", "")), f"no object named: {reason}"
    assert "'shape'" not in reason and "'bsdf'" not in reason, reason
    assert not _CLASS_NAME.search(reason), f"a C++ class name instead of a plugin: {reason}"


def test_support_table_lists_every_scene_and_the_counts():
    outcomes = [
        corpus_table.Outcome("a.xml", "rendered", 0),
        corpus_table.Outcome(
            "b.xml",
            "refused",
            2,
            "localillum render: error: /x/b.xml: emitter 'sky': type 'envmap' has no "
            "local-model meaning | (supported: point)",
            {"spp": "1"},
        ),
        corpus_table.Outcome("c.xml", "mitsuba", 2, "localillum render: error: c.xml: x"),
    ]
    table = corpus_table.markdown(outcomes)
    rows = [ln for ln in table.splitlines() if ln.startswith("| `")]
    assert len(rows) == 3
    assert rows[1] == (
        "| `b.xml` (-D spp=1) | refused | emitter 'sky': type 'envmap' has no "
        "local-model meaning \\| (supported: point) |"
    )
    assert "3 scenes: 1 rendered, 1 refused, 1 mitsuba, 0 failed" in table


def _docs_scene_copy(folder: Path, rfilter: str | None) -> Path:
    """``emitter_spot_no_texture.xml`` and its include, copied and edited to a
    scene the local model is exact for (a diffuse, delta-light scene): the
    constant emitter removed, the smooth plastic made diffuse, a 96×72 film
    with ``rfilter`` (None: Mitsuba's default, the Gaussian)."""
    common = (CORPUS / ".." / ".." / "common").resolve()
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "include").mkdir(exist_ok=True)
    top = (CORPUS / "emitter_spot_no_texture.xml").read_text()
    top = re.sub(r'<emitter type="constant">.*?</emitter>', "", top, flags=re.S)
    inc = (CORPUS / "include" / "emitter_scene.xml").read_text()
    inc = re.sub(
        r'<bsdf type="plastic" id="bsdf-matpreview">.*?</bsdf>',
        '<bsdf type="diffuse" id="bsdf-matpreview"><rgb name="reflectance" '
        'value="0.940, 0.271, 0.361"/></bsdf>',
        inc,
        flags=re.S,
    )
    inc = inc.replace('value="683"', 'value="96"').replace('value="512"', 'value="72"')
    film = "" if rfilter is None else f'<rfilter type="{rfilter}"/>'
    inc = re.sub(r'<rfilter type="box"\s*/>', film, inc)
    for name, text in (("scene.xml", top), ("include/emitter_scene.xml", inc)):
        text = text.replace('<path value="../../common"/>', f'<path value="{common}"/>')
        (folder / name).write_text(text)
    assert "constant" not in top and "plastic" not in inc and 'value="683"' not in inc
    return folder / "scene.xml"


@pytest.mark.slow
@pytest.mark.skipif(CORPUS is None, reason="shared/scenes/mitsuba-data is not beside the repo")
def test_gaussian_film_render_of_a_docs_scene_agrees_with_mitsuba(tmp_path):
    """Issue 10, must show: Mitsuba's Gaussian-filtered render of a docs scene
    and ``localillum render --spp 64`` of it agree within Monte Carlo noise:
    the RMSE to a Mitsuba render is within 1.25× that of two Mitsuba renders
    with different seeds at the same spp, the mean within 0.5 %. At 1024 spp
    the same holds, and the scene with a box film rendered by localillum is
    off by more than 1.5× the Gaussian render's error (measured: 1.8×): the
    filter is what is compared."""
    import mitsuba as mi
    import numpy as np

    from localillum.commands import main
    from localillum.outputs.exr import read_exr

    scene_xml = _docs_scene_copy(tmp_path / "gauss", None)
    scene = mi.load_file(str(scene_xml), spp=64)
    assert scene.sensors()[0].film().rfilter().class_name() == "GaussianFilter"
    direct = mi.load_dict({"type": "direct"})

    def mitsuba(spp: int) -> list[np.ndarray]:
        return [
            np.asarray(mi.render(scene, integrator=direct, spp=spp, seed=s), np.float64)[..., :3]
            for s in (1, 2)
        ]

    def local(xml: Path, spp: int) -> np.ndarray:
        out = tmp_path / f"{xml.parent.name}-{spp}.exr"
        assert main(["render", str(xml), "-o", str(out), "--spp", str(spp), "--seed", "3"]) == 0
        return read_exr(out)[0]["beauty"].astype(np.float64)

    def rmse(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)))

    m64, m1024 = mitsuba(64), mitsuba(1024)
    noise64, noise1024 = rmse(*m64), rmse(*m1024)
    gauss = local(scene_xml, 64)
    assert gauss.shape == m64[0].shape and noise64 > 0
    assert rmse(gauss, m64[0]) < 1.25 * noise64, (rmse(gauss, m64[0]), noise64)
    assert abs(gauss.mean() / m64[0].mean() - 1) < 5e-3, (gauss.mean(), m64[0].mean())
    gauss = local(scene_xml, 1024)
    assert rmse(gauss, m1024[0]) < 1.25 * noise1024, (rmse(gauss, m1024[0]), noise1024)
    box = local(_docs_scene_copy(tmp_path / "box", "box"), 1024)
    for m in m1024:  # same spp and seed: only the filter differs
        assert rmse(box, m) > 1.5 * rmse(gauss, m), (rmse(box, m), rmse(gauss, m))
