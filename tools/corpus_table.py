"""Walk a folder of Mitsuba scenes through ``localillum render`` and tabulate.

Every ``*.xml`` directly inside the folder (the documentation scenes of
Mitsuba's data repository: ``shared/scenes/mitsuba-data/docs/scenes``) is
rendered in this process at a tiny resolution, with ``-D name=value`` for each
``$parameter`` the scene leaves undefined (:data:`PARAMETER_VALUES`). Each
scene ends up as one of:

- ``rendered``: exit 0 and a finite EXR;
- ``refused``: exit 2 with one line (the reason: the unsupported feature);
- ``mitsuba``: refused, and Mitsuba's own ``mi.load_file`` cannot load the
  scene in this variant either (a plugin the variant lacks, e.g. polarized
  or spectral-only ones);
- ``failed``: anything else (an internal error, a non-finite image, a refusal
  on several lines) — the corpus test fails on these.

Usage::

    python tools/corpus_table.py [FOLDER] [--resolution 16x12] [--json OUT]

prints a Markdown table (scene → outcome: reason) and the counts, for the
README's support table.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import sys
import tempfile
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: where the corpus lies below ``shared/`` (a sibling of the repository or of
#: one of its parent folders)
CORPUS = Path("shared", "scenes", "mitsuba-data", "docs", "scenes")
#: values given to ``$parameters`` that a scene uses without a ``<default>``
PARAMETER_VALUES = {"spp": "1", "max_depth": "2", "rr_depth": "5", "res": "16"}
_UNDEFINED = re.compile(r"undefined parameter: \$([A-Za-z_][A-Za-z0-9_]*)")


@dataclass
class Outcome:
    """What ``localillum render`` made of one scene."""

    scene: str
    status: str  # rendered | refused | mitsuba | failed
    exit_code: int
    message: str = ""
    defines: dict = field(default_factory=dict)


def find_corpus() -> Path | None:
    """The documentation scenes: ``shared/`` beside the repository (CI) or
    beside one of its parent folders (a worktree); None when absent."""
    for folder in Path(__file__).resolve().parents[1:]:
        if (folder / CORPUS).is_dir():
            return folder / CORPUS
    return None


def _render(scene: Path, out: Path, resolution: str, defines: dict) -> tuple[int, str]:
    from localillum.commands import main

    argv = ["render", str(scene), "-o", str(out), "--resolution", resolution]
    for k, v in defines.items():
        argv += ["-D", f"{k}={v}"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(argv)
    lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
    return code, "\n".join(lines)


def _finite_exr(path: Path) -> bool:
    import numpy as np

    from localillum.outputs.exr import read_exr

    try:
        layers, _ = read_exr(path)
    except Exception:
        return False
    return all(np.all(np.isfinite(np.asarray(a))) for a in layers.values())


def mitsuba_loads(scene: Path, defines: dict) -> bool:
    """Whether Mitsuba itself loads the scene in the active variant."""
    import mitsuba as mi

    try:
        mi.load_file(str(scene), optimize=False, **defines)
    except Exception:
        return False
    return True


def walk_scene(scene: Path, resolution: str = "16x12") -> Outcome:
    """Render one scene (see module docs), filling undefined ``$parameters``."""
    defines: dict[str, str] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.exr"
        for _ in range(8):
            code, msg = _render(scene, out, resolution, defines)
            m = _UNDEFINED.search(msg) if code == 2 else None
            if m is None or m.group(1) in defines:
                break
            defines[m.group(1)] = PARAMETER_VALUES.get(m.group(1), "1")
        one_line = "\n" not in msg
        if code == 0:
            status = "rendered" if _finite_exr(out) else "failed"
            msg = "" if status == "rendered" else "non-finite or unreadable EXR"
        elif code == 2 and one_line:
            status = "refused" if mitsuba_loads(scene, defines) else "mitsuba"
        else:
            status = "failed"
    return Outcome(scene.name, status, code, msg, defines)


def walk(folder: Path, resolution: str = "16x12") -> list[Outcome]:
    """:func:`walk_scene` for every ``*.xml`` directly inside ``folder``."""
    from localillum.variant import set_variant

    set_variant(None)
    return [walk_scene(p, resolution) for p in sorted(Path(folder).glob("*.xml"))]


def short_reason(outcome: Outcome, folder: Path | None = None) -> str:
    """The refusal without ``localillum render: error: <scene path>:`` (and
    with paths relative to ``folder``)."""
    msg = re.sub(r"^localillum \w+: (?:internal )?error: ", "", outcome.message)
    head, sep, rest = msg.partition(": ")
    msg = rest if sep and head.endswith(outcome.scene) else msg
    return msg.replace(f"{folder}{os.sep}", "") if folder is not None else msg


def markdown(outcomes: list[Outcome], folder: Path | None = None) -> str:
    """The support table and the counts, as Markdown."""
    rows = ["| scene | outcome | reason |", "|---|---|---|"]
    for o in outcomes:
        reason = short_reason(o, folder).replace("|", "\\|") if o.status != "rendered" else ""
        defines = " ".join(f"-D {k}={v}" for k, v in o.defines.items())
        name = f"`{o.scene}`" + (f" ({defines})" if defines else "")
        rows.append(f"| {name} | {o.status} | {reason} |")
    counts = Counter(o.status for o in outcomes)
    summary = ", ".join(f"{counts[s]} {s}" for s in ("rendered", "refused", "mitsuba", "failed"))
    return "\n".join(rows) + f"\n\n{len(outcomes)} scenes: {summary}\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", nargs="?", default=None, help="default: shared/" + str(CORPUS))
    p.add_argument("--resolution", default="16x12")
    p.add_argument("--json", help="also write the outcomes as JSON")
    args = p.parse_args(argv)
    folder = Path(args.folder) if args.folder else find_corpus()
    if folder is None or not folder.is_dir():
        print(f"corpus folder not found ({args.folder or CORPUS})", file=sys.stderr)
        return 2
    outcomes = walk(folder, args.resolution)
    print(markdown(outcomes, folder.resolve()))
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(o) for o in outcomes], indent=1))
    return 1 if any(o.status == "failed" for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
