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
