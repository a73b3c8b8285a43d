"""The validation suite (``validation/suite.toml``): scenes, settings and the
expected direction of each failure case."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from ..errors import BadInputError

__all__ = ["Suite", "SuiteScene", "load_suite", "check_expectations"]

_SETTINGS = {"max_side", "runs", "reference_spp"}
_SCENE_KEYS = {"name", "covers", "expect"}
_EXPECT_KEYS = {"worse", "better", "metric"}


@dataclass
class SuiteScene:
    name: str
    covers: str = ""
    expect: list[dict] = field(default_factory=list)


@dataclass
class Suite:
    path: Path
    scenes: list[SuiteScene]
    max_side: int | None = None
    runs: int | None = None
    reference_spp: int | None = None


def load_suite(path: str | Path) -> Suite:
    """Parse a suite file; unknown keys are bad input."""
    p = Path(path)
    if not p.is_file():
        raise BadInputError(f"{path}: suite file not found")
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as e:
        raise BadInputError(f"{path}: cannot read suite file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise BadInputError(f"{path}: malformed TOML ({e})") from None
    unknown = set(data) - {"settings", "scene"}
    if unknown:
        raise BadInputError(f"{path}: unknown top-level key(s) {sorted(unknown)}")
    settings = data.get("settings", {})
    if not isinstance(settings, dict):
        raise BadInputError(f"{path}: 'settings' must be a table ([settings])")
    bad = set(settings) - _SETTINGS
    if bad:
        raise BadInputError(f"{path}: [settings] has unknown key(s) {sorted(bad)}")
    entries = data.get("scene", [])
    if not isinstance(entries, list) or not all(isinstance(s, dict) for s in entries):
        raise BadInputError(f"{path}: 'scene' must be an array of tables ([[scene]])")
    scenes = []
    for i, s in enumerate(entries):
        bad = set(s) - _SCENE_KEYS
        if bad or "name" not in s:
            raise BadInputError(
                f"{path}: scene #{i + 1} has unknown key(s) {sorted(bad)} or no 'name'"
            )
        if not isinstance(s["name"], str) or not isinstance(s.get("covers", ""), str):
            raise BadInputError(f"{path}: scene #{i + 1}: 'name' and 'covers' must be strings")
        expect = s.get("expect", [])
        if not isinstance(expect, list) or not all(isinstance(e, dict) for e in expect):
            raise BadInputError(f"{path}: scene {s['name']!r}: 'expect' must be an array of tables")
        for e in expect:
            if (
                set(e) - _EXPECT_KEYS
                or not {"worse", "better"} <= set(e)
                or not all(isinstance(v, str) for v in e.values())
            ):
                raise BadInputError(
                    f"{path}: scene {s['name']!r}: an expect entry needs "
                    "'worse' and 'better' (and optional 'metric'), all strings"
                )
        scenes.append(SuiteScene(s["name"], s.get("covers", ""), list(expect)))
    for k in _SETTINGS & set(settings):
        if not isinstance(settings[k], int) or isinstance(settings[k], bool) or settings[k] < 1:
            raise BadInputError(f"{path}: [settings] {k} = {settings[k]!r} must be an integer >= 1")
    return Suite(
        p, scenes, settings.get("max_side"), settings.get("runs"), settings.get("reference_spp")
    )


def check_expectations(report: dict, suite: Suite) -> list[str]:
    """Broken expectations: a configuration that should be worse is not."""
    failures = []
    by_scene = {s["scene"]: s for s in report["scenes"]}
    for sc in suite.scenes:
        s = by_scene.get(sc.name)
        if s is None:
            continue
        results = {r["label"]: r for r in s["results"]}
        for e in sc.expect:
            metric = e.get("metric", "delta_e2000_mean")
            w, b = results.get(e["worse"]), results.get(e["better"])
            if w is None or b is None:
                failures.append(
                    f"{sc.name}: expectation names a configuration not in the grid "
                    f"({e['worse']!r} / {e['better']!r})"
                )
                continue
            if not w["metrics"][metric] > b["metrics"][metric]:
                failures.append(
                    f"{sc.name}: expected {e['worse']} ({w['metrics'][metric]:.4g}) "
                    f"worse than {e['better']} ({b['metrics'][metric]:.4g}) in {metric}"
                )
    return failures
