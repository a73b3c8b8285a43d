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

With ``--validate``, every rendered scene is also run through
``localillum validate --quick --max-side 16 --reference-spp 16 --runs 1``
(the whole pipeline: references, the grid, the ladder, the reports); the
table gains a ``validate`` column (``ok``: exit 0 and a report.json; else
the exit status and the message's last line).

Usage::

    python tools/corpus_table.py [FOLDER] [--resolution 16x12] [--json OUT] [--validate]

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
    validated: str = ""  # with --validate: "ok", or "exit N: last line"


def find_corpus() -> Path | None:
    """The documentation scenes: ``shared/`` beside the repository (CI) or
    beside one of its parent folders (a worktree); None when absent."""
    for folder in Path(__file__).resolve().parents[1:]:
        if (folder / CORPUS).is_dir():
            return folder / CORPUS
    return None


def _command(argv: list[str], defines: dict) -> tuple[int, list[str]]:
    """Run ``localillum ARGV -D k=v …`` in this process: (exit status, the
    non-blank lines it wrote on stderr); its stdout is dropped."""
    from localillum.commands import main

    for k, v in defines.items():
        argv = [*argv, "-D", f"{k}={v}"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, [ln for ln in err.getvalue().splitlines() if ln.strip()]


def _render(scene: Path, out: Path, resolution: str, defines: dict) -> tuple[int, str]:
    argv = ["render", str(scene), "-o", str(out), "--resolution", resolution]
    code, lines = _command(argv, defines)
    return code, "\n".join(lines)


def _validate(scene: Path, out: Path, defines: dict) -> str:
    """``localillum validate`` of a rendered scene at a tiny size: ``ok`` or
    ``exit N: <last line of stderr>``."""
    argv = ["validate", str(scene), "-o", str(out), "--quick", "--max-side", "16"]
    argv += ["--reference-spp", "16", "--runs", "1", "--no-per-light"]
    code, lines = _command(argv, defines)
    if code == 0 and (out / "report.json").is_file():
        return "ok"
    return f"exit {code}: {lines[-1] if lines else ''}"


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


def walk_scene(scene: Path, resolution: str = "16x12", validate: bool = False) -> Outcome:
    """Render one scene (see module docs), filling undefined ``$parameters``;
    ``validate``: also validate it when it renders."""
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
        checked = _validate(scene, Path(tmp) / "v", defines) if validate and code == 0 else ""
    return Outcome(scene.name, status, code, msg, defines, checked)


def walk(folder: Path, resolution: str = "16x12", validate: bool = False) -> list[Outcome]:
    """:func:`walk_scene` for every ``*.xml`` directly inside ``folder``."""
    from localillum.variant import set_variant

    set_variant(None)
    scenes = sorted(Path(folder).glob("*.xml"))
    return [walk_scene(p, resolution, validate) for p in scenes]


def short_reason(outcome: Outcome, folder: Path | None = None) -> str:
    """The refusal without ``localillum render: error: <scene path>:`` (and
    with paths relative to ``folder``)."""
    msg = re.sub(r"^localillum \w+: (?:internal )?error: ", "", outcome.message)
    head, sep, rest = msg.partition(": ")
    msg = rest if sep and head.endswith(outcome.scene) else msg
    return msg.replace(f"{folder}{os.sep}", "") if folder is not None else msg


def markdown(outcomes: list[Outcome], folder: Path | None = None) -> str:
    """The support table and the counts, as Markdown."""
    validated = any(o.validated for o in outcomes)
    rows = ["| scene | outcome | reason |", "|---|---|---|"]
    if validated:
        rows = ["| scene | outcome | validate | reason |", "|---|---|---|---|"]
    for o in outcomes:
        reason = short_reason(o, folder).replace("|", "\\|") if o.status != "rendered" else ""
        defines = " ".join(f"-D {k}={v}" for k, v in o.defines.items())
        name = f"`{o.scene}`" + (f" ({defines})" if defines else "")
        check = f" {o.validated.replace('|', chr(92) + '|')} |" if validated else ""
        rows.append(f"| {name} | {o.status} |{check} {reason} |")
    counts = Counter(o.status for o in outcomes)
    summary = ", ".join(f"{counts[s]} {s}" for s in ("rendered", "refused", "mitsuba", "failed"))
    if validated:
        ok = sum(o.validated == "ok" for o in outcomes)
        summary += f"; {ok} of {counts['rendered']} rendered validate"
    return "\n".join(rows) + f"\n\n{len(outcomes)} scenes: {summary}\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", nargs="?", default=None, help="default: shared/" + str(CORPUS))
    p.add_argument("--resolution", default="16x12")
    p.add_argument("--json", help="also write the outcomes as JSON")
    p.add_argument("--validate", action="store_true", help="also validate every rendered scene")
    args = p.parse_args(argv)
    folder = Path(args.folder) if args.folder else find_corpus()
    if folder is None or not folder.is_dir():
        print(f"corpus folder not found ({args.folder or CORPUS})", file=sys.stderr)
        return 2
    outcomes = walk(folder, args.resolution, args.validate)
    print(markdown(outcomes, folder.resolve()))
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(o) for o in outcomes], indent=1))
    bad = any(o.status == "failed" or o.validated not in ("", "ok") for o in outcomes)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
