"""Batch manifests: TOML tables of scenes × configurations, checked strictly.

A manifest lists render and validate jobs; a list value sweeps (the jobs of
a table are the cartesian product of its lists)::

    [defaults]                    # optional; applies to every job that knows the key
    resolution = "128x96"
    [[render]]
    scene = "builtin:spheres"     # or an XML path relative to the manifest
    shading = ["flat", "gouraud", "phong"]
    [[render]]
    scene = "scenes/room.xml"
    exponent = [8, 32, 128]       # sets α of every phong / blinnphong BSDF
    [[validate]]
    scene = "builtin:coarse-sphere"
    quick = true
    [[render]]
    scene = "docs/scenes/integrator_direct_both.xml"
    defines = {spp = 4}           # Mitsuba's -D spp=4 (XML scenes only; a list sweeps)

Keys (:data:`RENDER_KEYS`, :data:`VALIDATE_KEYS`; ``[defaults]`` takes any
of both, minus ``scene``/``name``, plus ``variant``) are checked strictly:
an unknown key, a wrong type or a bad value is a
:class:`~localillum.errors.BadInputError` naming the manifest, the table and
the key. Every scene is loaded once on the client before any output is
written, so bad scenes fail the batch up front (exit 2, nothing written).

What the jobs write and how they resume: :mod:`localillum.batch`.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import unicodedata
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import tomllib

from .. import __version__
from ..errors import BadInputError
from ..settings import RENDER_SETTINGS, VALIDATE_SETTINGS, Caller, Setting, manifest_caller

__all__ = [
    "RENDER_KEYS",
    "VALIDATE_KEYS",
    "DEFAULTS_KEYS",
    "MAX_JOBS",
    "Job",
    "Manifest",
    "load_manifest",
    "parse_manifest",
]

#: the most jobs one manifest may expand to
MAX_JOBS = 10_000
#: seconds to wait for a Dask scheduler
SCHEDULER_TIMEOUT_S = 10.0


# --------------------------------------------------------------------------- schema


@dataclass(frozen=True)
class _Key:
    """A manifest key: a setting of the schema (:mod:`localillum.settings`),
    or one of the manifest's own (``scene``, ``name``, ``defines``)."""

    kind: str  # "setting" | "scene" | "name" | "defines"
    default: Any = None
    setting: Setting | None = None


def _stored(setting: Setting, v: Any) -> Any:
    """A checked value as jobs store it (the form job ids and hashes use): a
    resolution as ``"WxH"``, layers as ``"beauty,coverage"`` (a TOML list is
    a sweep, so one layer set is one comma-separated string)."""
    if setting.kind == "resolution" and v is not None:
        return f"{v[0]}x{v[1]}"
    if setting.kind == "layers":
        return ",".join(v)
    return v


def _keys(settings: dict[str, Setting]) -> dict[str, _Key]:
    return {
        "scene": _Key("scene"),
        "name": _Key("name"),
        **{k: _Key("setting", _stored(s, s.default), s) for k, s in settings.items()},
        "defines": _Key("defines", {}),
    }


#: keys of a ``[[render]]`` table: the render settings (the ``render``
#: command's flags) and their defaults
RENDER_KEYS: dict[str, _Key] = _keys(RENDER_SETTINGS)
#: keys of a ``[[validate]]`` table (the ``validate`` command's flags)
VALIDATE_KEYS: dict[str, _Key] = _keys(VALIDATE_SETTINGS)
#: keys of ``[defaults]``
DEFAULTS_KEYS = (
    {k for k in RENDER_KEYS if k not in ("scene", "name")}
    | {k for k in VALIDATE_KEYS if k not in ("scene", "name")}
    | {"variant"}
)
_KINDS = {"render": RENDER_KEYS, "validate": VALIDATE_KEYS}


@dataclass(frozen=True)
class Job:
    """One job: plain data (it travels to Dask workers as ``asdict(job)``).

    ``scene`` is ``builtin:NAME`` or an absolute XML path; ``scene_as_written``
    is the manifest's value; ``options`` holds every setting of the job's
    kind (defaults filled in); ``swept`` the values of the table's lists.
    """

    id: str
    kind: str
    scene: str
    scene_as_written: str
    options: dict
    swept: dict
    variant: str
    hash: str
    table: str
    explicit: tuple = ()
    #: the scene's identity when the manifest was read (its content hash)
    scene_hash: str = ""

    @property
    def output(self) -> str:
        """The job's output, relative to DIR."""
        return f"{self.id}.exr" if self.kind == "render" else f"{self.id}/report.json"


@dataclass
class Manifest:
    path: str
    jobs: list[Job]
    variant: str


def _bad(where: str, key: str, value: Any, problem: str) -> BadInputError:
    return BadInputError(f"{where}: {key} = {_show(value)} {problem}")


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _check_value(where: Caller, key: str, spec: _Key, value: Any, base_dir: Path) -> Any:
    """One (non-list) value of ``key``, checked and normalized (a resolution
    as ``"WxH"``, the form job ids and hashes use)."""
    if spec.kind == "setting":
        return _stored(spec.setting, spec.setting.check(value, where))
    if spec.kind == "name":
        if not isinstance(value, str) or not value.strip():
            raise _bad(where.where, key, value, "must be a non-empty string")
        return value
    if spec.kind == "scene":
        return _check_scene(where.where, value, base_dir)
    if spec.kind == "defines":
        return _check_defines(where.where, value)
    raise AssertionError(spec.kind)  # pragma: no cover


def _check_scene(where: str, value: Any, base_dir: Path) -> tuple[str, str]:
    """``(scene spec, as written)``: ``builtin:NAME`` checked, a path resolved."""
    if not isinstance(value, str) or not value.strip():
        raise _bad(where, "scene", value, 'must be "builtin:NAME" or an XML file path')
    if value.startswith("builtin:"):
        from ..scene.builtin import get_builtin

        try:
            get_builtin(value)
        except BadInputError as e:
            raise BadInputError(f"{where}: scene = {_show(value)}: {e}") from None
        return value, value
    if "\x00" in value:
        raise _bad(where, "scene", value, "is not a valid path")
    path = Path(value).expanduser()
    if not path.is_absolute():
        path = base_dir / path
    try:
        path = path.resolve()
        ok = path.is_file()
    except (OSError, RuntimeError, ValueError):
        ok = False
    if not ok:
        raise _bad(where, "scene", value, f"is not a scene file ({path} not found)")
    if path.suffix.lower() != ".xml":
        raise _bad(where, "scene", value, "must be a Mitsuba XML file (.xml) or builtin:NAME")
    return str(path), value


def _check_defines(where: str, value: Any) -> dict[str, str]:
    """``defines = {spp = 4}``: ``$key`` values of an XML scene (``-D``), as strings."""
    if not isinstance(value, dict):
        raise _bad(where, "defines", value, "must be a table of $parameters, e.g. {spp = 4}")
    out = {}
    for k, v in sorted(value.items()):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k):
            raise _bad(where, "defines", value, f"has a key {k!r} that is not a $parameter name")
        if isinstance(v, float) and not math.isfinite(v):
            raise _bad(where, "defines", value, f"has a value {k} = {v!r} that is not finite")
        if not isinstance(v, (str, int, float, bool)):
            raise _bad(where, "defines", value, f"has a value {k} = {_show(v)}: not a scalar")
        out[k] = repr(v) if isinstance(v, float) else _fmt(v)
    return out


def _check_table(where: str, table: Any, allowed: set[str]) -> dict:
    if not isinstance(table, dict):
        raise BadInputError(f"{where}: must be a table of settings, got {_show(table)}")
    for key in table:
        if key not in allowed:
            raise BadInputError(
                f"{where}: unknown key {key!r} (known: {', '.join(sorted(allowed))})"
            )
    return table


def _values(where: Caller, key: str, spec: _Key, raw: Any, base_dir: Path) -> list:
    """The checked values of one key: a list sweeps, anything else is one value."""
    if isinstance(raw, list):
        if not raw:
            raise _bad(where.where, key, raw, "is an empty list (a sweep needs at least one value)")
        if key == "name":
            raise _bad(where.where, key, raw, "cannot be swept (give one name)")
        values = [_check_value(where, key, spec, v, base_dir) for v in raw]
        if len(set(map(repr, values))) != len(values):
            raise _bad(where.where, key, raw, "repeats a value (each job would run twice)")
        return values
    return [_check_value(where, key, spec, raw, base_dir)]


def _line_of(lines: list[str], header: str | None, index: int, key: str) -> int | None:
    """The 1-based line of ``key = ...`` in table ``index`` of ``[[header]]``
    (``header`` None: ``[defaults]``), for messages; None when not found."""
    start, n = None, -1
    for i, line in enumerate(lines):
        t = line.strip()
        if t.startswith("["):
            if start is not None:
                break
            if (header is None and t.startswith("[defaults]")) or (
                header is not None and re.match(rf"\[\[\s*{header}\s*\]\]", t)
            ):
                n += 1
                if header is None or n == index:
                    start = i
            continue
        if start is not None and re.match(rf"\s*{re.escape(key)}\s*=", line):
            return i + 1
    return None


def parse_manifest(
    text: str,
    *,
    path: str = "<manifest>",
    base_dir: str | os.PathLike = ".",
    variant: str | None = None,
) -> Manifest:
    """Parse and expand a manifest (see the module docs); every error is bad input.

    Parameters
    ----------
    text
        The TOML text.
    path
        The manifest's name in messages.
    base_dir
        Folder that relative scene paths are relative to.
    variant
        Overrides ``[defaults] variant`` (``None``: the manifest's, else
        ``$LOCALILLUM_VARIANT``, else ``llvm_ad_rgb``).
    """
    from ..variant import DEFAULT_VARIANT, SUPPORTED_VARIANTS

    base = Path(base_dir)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise BadInputError(f"{path}: malformed TOML ({' '.join(str(e).split())})") from None
    except RecursionError:
        raise BadInputError(f"{path}: malformed TOML (nested too deeply)") from None
    for key in data:
        if key not in ("defaults", "render", "validate"):
            raise BadInputError(
                f"{path}: unknown top-level key {key!r} (known: defaults, render, validate)"
            )
    defaults = dict(_check_table(f"{path}: [defaults]", data.get("defaults", {}), DEFAULTS_KEYS))
    manifest_variant = defaults.pop("variant", None)
    if manifest_variant is not None and (
        not isinstance(manifest_variant, str) or manifest_variant not in SUPPORTED_VARIANTS
    ):
        raise _bad(
            f"{path}: [defaults]",
            "variant",
            manifest_variant,
            f"is not one of {', '.join(SUPPORTED_VARIANTS)}",
        )
    chosen = variant or manifest_variant or os.environ.get("LOCALILLUM_VARIANT") or DEFAULT_VARIANT
    lines = text.splitlines()

    def caller(table: str, header: str | None, index: int, key: str) -> Caller:
        return manifest_caller(path, table, _line_of(lines, header, index, key))

    for key, raw in defaults.items():  # check once, with the [defaults] name in messages
        for keys in (RENDER_KEYS, VALIDATE_KEYS):
            if key in keys:
                _values(caller("[defaults]", None, 0, key), key, keys[key], raw, base)

    jobs: list[Job] = []
    total = 0
    digests: dict[tuple[str, str], str] = {}
    for kind, keys in _KINDS.items():
        tables = data.get(kind, [])
        if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
            raise BadInputError(
                f"{path}: {kind!r} must be an array of tables ([[{kind}]] sections), "
                f"got {_show(tables)}"
            )
        for i, table in enumerate(tables):
            label = f"[[{kind}]] #{i + 1}"
            where = f"{path}: {label}"
            _check_table(where, table, set(keys))
            if "scene" not in table:
                raise BadInputError(f"{where}: missing key 'scene'")
            merged = {k: v for k, v in defaults.items() if k in keys}
            merged.update(table)
            swept = [k for k, v in merged.items() if isinstance(v, list)]
            axes = {}
            for k, v in merged.items():
                c = caller(label, kind, i, k) if k in table else caller("[defaults]", None, 0, k)
                axes[k] = _values(c, k, keys[k], v, base)
            _check_applicable(kind, table, axes, caller(label, kind, i, "visibility"))
            count = math.prod(len(v) for v in axes.values())
            total += count
            if total > MAX_JOBS:
                raise BadInputError(
                    f"{path}: the sweeps expand to more than {MAX_JOBS} jobs (at {where})"
                )
            names = list(axes)
            for combo in itertools.product(*(axes[k] for k in names)):
                values = dict(zip(names, combo))
                jobs.append(
                    _make_job(kind, keys, values, swept, tuple(table), where, chosen, digests)
                )
    if not jobs:
        raise BadInputError(f"{path}: no jobs (add a [[render]] or [[validate]] table)")
    return Manifest(path, _unique_ids(jobs, path), chosen)


def load_manifest(path: str | os.PathLike, *, variant: str | None = None) -> Manifest:
    """Read and expand the manifest file ``path`` (:func:`parse_manifest`)."""
    p = Path(path)
    if not p.exists():
        raise BadInputError(f"{path}: manifest file not found")
    if p.is_dir():
        raise BadInputError(f"{path}: is a directory, not a manifest file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise BadInputError(f"{path}: cannot read manifest ({' '.join(str(e).split())})") from None
    return parse_manifest(text, path=str(path), base_dir=p.resolve().parent, variant=variant)


def _scene_digest(scene: str, defines: dict[str, str], where: str, digests: dict) -> str:
    """The scene's identity: its dependency closure and defines, hashed
    (``builtin:NAME`` is its name: its content comes with the version).
    ``digests`` remembers them: one parse per scene and defines."""
    if scene.startswith("builtin:"):
        if defines:
            raise BadInputError(f"{where}: defines: only XML scenes have $parameters")
        return scene
    from ..scene.source import read_source

    key = (scene, json.dumps(defines, sort_keys=True))
    if key not in digests:
        try:
            digests[key] = read_source(scene, defines).content_hash()
        except BadInputError as e:
            raise BadInputError(f"{where}: {' '.join(str(e).split())}") from None
    return digests[key]


def _check_applicable(kind: str, table: dict, axes: dict, where: Caller) -> None:
    """A setting the table gives that applies in none of its jobs is bad
    input (``visibility`` where every job has Phong shading)."""
    if kind != "render":
        return
    for name in table:
        s = RENDER_SETTINGS.get(name)
        if s is None or not s.applies:
            continue
        need, _, allowed = s.applies.partition("=")
        if not set(axes.get(need, [RENDER_SETTINGS[need].default])) & set(allowed.split("|")):
            raise BadInputError(
                f"{where.where}: {name} applies only with {need} = "
                f"{' or '.join(repr(a) for a in allowed.split('|'))} (it would be ignored here)"
            )


def _make_job(kind, keys, values, swept, explicit, where, variant, digests) -> Job:
    scene, as_written = values.pop("scene")
    name = values.pop("name", None)
    options = {k: spec.default for k, spec in keys.items() if k not in ("scene", "name")}
    options.update(values)
    digest = {
        "kind": kind,
        "scene": scene,
        "scene_content": _scene_digest(scene, options.get("defines") or {}, where, digests),
        "options": options,
        "variant": variant,
        "localillum": __version__,
    }
    h = hashlib.sha256(json.dumps(digest, sort_keys=True).encode()).hexdigest()
    scene_hash = digest["scene_content"]
    stem = name or (scene.split(":", 1)[1] if scene.startswith("builtin:") else Path(scene).stem)
    parts = [_safe(stem)] + [
        f"{k}={_safe(_fmt(options[k]))}" for k in swept if k not in ("scene", "name")
    ]
    return Job(
        "__".join(parts),
        kind,
        scene,
        as_written,
        options,
        {k: (as_written if k == "scene" else options[k]) for k in swept},
        variant,
        h,
        where.split(": ", 1)[1],
        tuple(k for k in explicit if k not in ("scene", "name") and k not in swept),
        scene_hash,
    )


def _fmt(value: Any) -> str:
    if isinstance(value, dict):
        return ",".join(f"{k}={_fmt(v)}" for k, v in value.items())
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _safe(text: str) -> str:
    """A filesystem-safe name that keeps the letters of every script: NFC;
    ASCII other than ``A-Za-z0-9._=+-`` (path separators, spaces, shell and
    Windows-reserved characters), control, format and space characters and
    lone surrogates become ``-``; a leading ``.`` gets a ``_``.

    >>> _safe("ünïcødé ☃ 名前")
    'ünïcødé-☃-名前'
    """
    text = unicodedata.normalize("NFC", text)

    def keep(c: str) -> bool:
        if c.isascii():
            return c.isalnum() or c in "._=+-"
        return unicodedata.category(c)[0] not in "CZ"

    s = re.sub("-+", "-", "".join(c if keep(c) else "-" for c in text)).strip("-") or "scene"
    return "_" + s if s.startswith(".") else s


def _cut(text: str, limit: int) -> str:
    """``text`` shortened to at most ``limit`` UTF-8 bytes (whole characters)."""
    return text.encode()[:limit].decode("utf-8", "ignore")


#: names in DIR that no job may take (the summary, the ownership marker, the lock)
RESERVED_NAMES = ("summary.json", "summary.csv", ".localillum-owned", ".localillum-lock")


def _entry(job: Job) -> str:
    """The name a job takes in DIR: ``ID.exr`` (render) or the folder ``ID``."""
    return f"{job.id}.exr" if job.kind == "render" else job.id


def _check_entries(jobs: list[Job], path: str) -> None:
    """Two jobs, or a job and the summary, that would write the same name in
    DIR (compared as a case-insensitive file system would) are bad input."""
    taken: dict[str, str] = {n: f"the batch's own {n}" for n in RESERVED_NAMES}
    for j in jobs:
        name = _entry(j)
        key = unicodedata.normalize("NFC", name).casefold()
        other = taken.get(key)
        if other is not None:
            raise BadInputError(
                f"{path}: {j.table} (job {j.id!r}) would write {name!r} in the output folder, "
                f"which is {other} (set name = ... to tell them apart)"
            )
        taken[key] = f"the output of {j.table} (job {j.id!r})"


def _unique_ids(jobs: list[Job], path: str) -> list[Job]:
    """Resolve clashing ids: + explicit settings, + kind, else + a short hash."""

    def clashes(js):
        seen: dict[str, int] = {}
        for j in js:
            seen[j.id] = seen.get(j.id, 0) + 1
        return {k for k, n in seen.items() if n > 1}

    def with_explicit(j: Job) -> Job:
        extra = [f"{k}={_safe(_fmt(j.options[k]))}" for k in j.explicit]
        return _replace_id(j, "__".join([j.id, *extra]))

    steps: list[Callable[[Job], Job]] = [
        with_explicit,
        lambda j: _replace_id(j, f"{j.id}__{j.kind}") if j.kind != "render" else j,
    ]
    for step in steps:
        dup = clashes(jobs)
        if not dup:
            break
        jobs = [step(j) if j.id in dup else j for j in jobs]
    dup = clashes(jobs)
    by_hash: dict[str, Job] = {}
    for j in jobs:
        if j.id in dup and j.hash in by_hash:
            raise BadInputError(
                f"{path}: {by_hash[j.hash].table} and {j.table} define the same job {j.id!r}"
            )
        by_hash.setdefault(j.hash, j)
    jobs = [_replace_id(j, f"{j.id}__{j.hash[:8]}") if j.id in dup else j for j in jobs]
    out = []
    for j in jobs:  # keep names short enough for every filesystem (255 bytes)
        long = len(j.id.encode()) > 200
        out.append(_replace_id(j, f"{_cut(j.id, 160)}__{j.hash[:8]}") if long else j)
    _check_entries(out, path)
    return out


def _replace_id(job: Job, new_id: str) -> Job:
    return Job(**{**asdict(job), "id": new_id})
