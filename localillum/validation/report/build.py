"""The one builder of report.json's data, for ``validate``, ``li.validate``
and batch ``[[validate]]`` jobs alike (docs/design.md §7).

Each scene is validated (:func:`~localillum.validation.runner.validate_scene`),
gets its provenance keys (:func:`.provenance.scene_provenance`) and, unless
``per_light`` is off, its per-light breakdown
(:func:`~localillum.validation.per_light.light_breakdown`); the top level
has the versions, the variant and :func:`.provenance.provenance`. The result
is checked against the schema (:mod:`.schema`) before anyone writes it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ...settings import PYTHON, VALIDATE_SETTINGS
from .provenance import provenance, scene_provenance
from .schema import check_report

__all__ = ["build_report"]


def build_report(
    scenes: Sequence[Any],
    directory: Path,
    settings: Mapping[str, Any],
    *,
    command: str,
    variant: str,
    job: Mapping[str, str] | None = None,
    log: Callable[[str], None] | None = None,
    recommend_for: Sequence[Mapping[str, float]] | None = None,
) -> dict:
    """report.json's data for ``scenes`` (loaded scenes), their EXRs written
    under ``directory``.

    ``settings``: the validate settings (:data:`localillum.settings.VALIDATE_SETTINGS`,
    already checked; missing ones take their defaults); ``command`` is what
    ``provenance.command`` records; ``job`` (batch: ``{"id", "hash"}``) is
    recorded as ``job``. ``recommend_for``: the tolerances each scene's
    ``recommendations`` answer (:func:`.recommend.recommend`; None: the
    defaults, :data:`.recommend.DEFAULT_RECOMMEND_TOLERANCES`).
    """
    import mitsuba as mi

    from ... import __version__
    from ..per_light import light_breakdown
    from ..runner import validate_scene
    from .recommend import recommend

    o = {name: settings.get(name, s.default) for name, s in VALIDATE_SETTINGS.items()}
    if o["resolution"] is not None:  # a manifest keeps the "WxH" it was given
        o["resolution"] = VALIDATE_SETTINGS["resolution"].check(o["resolution"], PYTHON)
    entries = []
    for loaded in scenes:
        entry = validate_scene(
            loaded,
            directory,
            quick=o["quick"],
            reference_spp=o["reference_spp"],
            runs=o["runs"],
            seed=o["seed"],
            use_cache=o["cache"],
            max_side=o["max_side"],
            resolution=o["resolution"],
            log=log,
        )
        entry.update(scene_provenance(loaded, o["seed"]))
        # always present (None when off): the schema requires the key
        entry["per_light"] = (
            light_breakdown(loaded, entry, seed=o["seed"], use_cache=o["cache"])
            if o["per_light"]
            else None
        )
        entry["recommendations"] = recommend(entry, recommend_for)
        entries.append(entry)
    data: dict[str, Any] = {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "variant": variant,
        "quick": bool(o["quick"]),
        "settings": o,
        "provenance": provenance(command, variant),
    }
    if job is not None:
        data["job"] = dict(job)
    data["scenes"] = entries
    check_report(data)
    return data
