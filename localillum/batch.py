"""``localillum batch``: scenes × configurations from a TOML manifest (design.md §9).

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

Keys (:data:`RENDER_KEYS`, :data:`VALIDATE_KEYS`; ``[defaults]`` takes any
of both, minus ``scene``/``name``, plus ``variant``) are checked strictly:
an unknown key, a wrong type or a bad value is a
:class:`~localillum.errors.BadInputError` naming the manifest, the table and
the key. Every scene is loaded once on the client before any output is
written, so bad scenes fail the batch up front (exit 2, nothing written).

Outputs in ``DIR``:

- a render job writes ``DIR/<job>.exr`` (the ``render`` layers and header,
  plus ``localillum.job`` = the job's hash and ``localillum.job_id``);
- a validate job writes ``DIR/<job>/report.{json,md,html}`` and its EXRs,
  then ``DIR/<job>/.complete`` (the job's hash) last;
- ``DIR/summary.json`` and ``DIR/summary.csv`` list every job with its
  status (``done``, ``skipped``, ``failed``, ``pending``), time and metrics;
  they are rewritten (atomically) each time a job finishes.

Resume: a job is skipped when its outputs are complete *and valid* — the EXR
decodes, has every layer, is finite and carries the job's hash; the report
parses, names the scene and the marker holds the hash. The hash covers the
job's settings, the scene file's bytes, the variant and the localillum
version, so editing the manifest or the scene redoes the affected jobs.
Hidden temporary files (``.*.tmp``) left by a killed run are removed first.

Job ids are readable and filesystem-safe: the scene's name (``builtin:NAME``
→ ``NAME``, a file → its stem, or the table's ``name``) and the swept values,
e.g. ``spheres__shading=flat``. Ids that would clash get the table's other
explicit settings, then the job kind, then a short hash.

Material override ``exponent``: after loading, the ``exponent`` of every
``phong`` / ``blinnphong`` plugin BSDF is set through ``mi.traverse`` (XML,
dict and builtin scenes alike) and the local model's α with it. Mapped
standard BSDFs (``roughplastic`` …) keep their α; a scene without a plugin
BSDF is bad input. Render jobs only (the validation runner re-loads scenes
from their source).

Distributed: with ``--scheduler ADDRESS`` every pending job is one task on a
Dask distributed cluster (:func:`run_job`, plain data in and out); each
worker sets the Mitsuba variant once (:class:`VariantPlugin`, and a
per-process cache in :func:`run_job`). Workers write into ``DIR`` directly,
so ``DIR`` must be on storage that the workers share with the client; the
client checks, resumes and writes the summary.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import itertools
import json
import math
import os
import platform
import re
import shutil
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from . import __version__
from .errors import BadInputError, LLVMNotFoundError

__all__ = [
    "RENDER_KEYS",
    "VALIDATE_KEYS",
    "DEFAULTS_KEYS",
    "MAX_JOBS",
    "Job",
    "Manifest",
    "BatchResult",
    "load_manifest",
    "parse_manifest",
    "run_batch",
    "run_job",
    "job_complete",
    "add_parser",
    "run",
    "main",
]

#: the most jobs one manifest may expand to
MAX_JOBS = 10_000
#: upper bounds of the integer settings (a typo must not allocate the machine)
_MAX_SAMPLES = 1 << 16
_MAX_SIDE = 1 << 14
#: seconds to wait for a Dask scheduler
SCHEDULER_TIMEOUT_S = 10.0
#: layers every render output must have (design.md §6)
REQUIRED_LAYERS = (
    "beauty",
    "ambient",
    "diffuse",
    "specular",
    "albedo",
    "position",
    "normal",
    "depth",
)
_REPORTS = ("report.json", "report.md", "report.html")
_MARKER = ".complete"
#: temporaries of atomic_output (``.NAME.<12 hex>.tmp``) and of the reports (mkstemp)
_TEMP = re.compile(r"^\..+\.(?:[0-9a-f]{12}|[a-z0-9_]{8})\.tmp$")


# --------------------------------------------------------------------------- schema


def _choices(name: str) -> tuple[str, ...]:
    from .render import MODELS, NORMALIZATIONS, SHADING_MODES
    from .shading.normals import VERTEX_NORMAL_WEIGHTS

    return {
        "model": MODELS,
        "normalization": NORMALIZATIONS,
        "shading": SHADING_MODES,
        "vertex_normals": tuple(VERTEX_NORMAL_WEIGHTS),
    }[name]


@dataclass(frozen=True)
class _Key:
    kind: str  # "choice" | "bool" | "int" | "float" | "resolution" | "scene" | "name"
    default: Any = None
    minimum: int | float = 0
    maximum: int | float | None = None


#: keys of a ``[[render]]`` table (the ``render`` command's flags) and their defaults
RENDER_KEYS: dict[str, _Key] = {
    "scene": _Key("scene"),
    "name": _Key("name"),
    "model": _Key("choice", "scene"),
    "normalization": _Key("choice", "energy"),
    "shading": _Key("choice", "phong"),
    "shadows": _Key("bool", True),
    "ao_samples": _Key("int", 0, 0, _MAX_SAMPLES),
    "spp": _Key("int", 1, 1, _MAX_SAMPLES),
    "seed": _Key("int", 0, 0, (1 << 32) - 1),
    "resolution": _Key("resolution"),
    "area_samples": _Key("int", 16, 1, _MAX_SAMPLES),
    "vertex_normals": _Key("choice", "uniform"),
    "exponent": _Key("float", None, 0.0),
}
#: keys of a ``[[validate]]`` table (the ``validate`` command's flags)
VALIDATE_KEYS: dict[str, _Key] = {
    "scene": _Key("scene"),
    "name": _Key("name"),
    "quick": _Key("bool", False),
    "reference_spp": _Key("int", None, 1, _MAX_SAMPLES),
    "runs": _Key("int", None, 1, 100),
    "seed": _Key("int", 0, 0, (1 << 32) - 1),
    "max_side": _Key("int", None, 1, _MAX_SIDE),
    "cache": _Key("bool", True),
}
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


def _check_value(where: str, key: str, spec: _Key, value: Any, base_dir: Path) -> Any:
    """One (non-list) value of ``key``, checked and normalized."""
    if spec.kind == "choice":
        allowed = _choices(key)
        if not isinstance(value, str) or value not in allowed:
            raise _bad(where, key, value, f"is not one of {', '.join(allowed)}")
        return value
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise _bad(where, key, value, "must be true or false")
        return value
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _bad(where, key, value, "must be an integer")
        if value < spec.minimum or (spec.maximum is not None and value > spec.maximum):
            hi = "" if spec.maximum is None else f" and <= {spec.maximum}"
            raise _bad(where, key, value, f"must be >= {spec.minimum}{hi}")
        return value
    if spec.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _bad(where, key, value, "must be a number")
        x = float(value)
        if not math.isfinite(x):
            raise _bad(where, key, value, "is not finite")
        if x < spec.minimum:
            raise _bad(where, key, value, f"is negative (must be >= {spec.minimum})")
        return x
    if spec.kind == "resolution":
        m = isinstance(value, str) and re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", value)
        if not m:
            raise _bad(where, key, value, 'must be a string "WIDTHxHEIGHT", e.g. "128x96"')
        w, h = int(m.group(1)), int(m.group(2))
        if not (0 < w <= _MAX_SIDE and 0 < h <= _MAX_SIDE):
            raise _bad(where, key, value, f"needs a width and height in 1..{_MAX_SIDE}")
        return f"{w}x{h}"
    if spec.kind == "name":
        if not isinstance(value, str) or not value.strip():
            raise _bad(where, key, value, "must be a non-empty string")
        return value
    if spec.kind == "scene":
        return _check_scene(where, value, base_dir)
    raise AssertionError(spec.kind)  # pragma: no cover


def _check_scene(where: str, value: Any, base_dir: Path) -> tuple[str, str]:
    """``(scene spec, as written)``: ``builtin:NAME`` checked, a path resolved."""
    if not isinstance(value, str) or not value.strip():
        raise _bad(where, "scene", value, 'must be "builtin:NAME" or an XML file path')
    if value.startswith("builtin:"):
        from .scene.builtin import get_builtin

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


def _check_table(where: str, table: Any, allowed: set[str]) -> dict:
    if not isinstance(table, dict):
        raise BadInputError(f"{where}: must be a table of settings, got {_show(table)}")
    for key in table:
        if key not in allowed:
            raise BadInputError(
                f"{where}: unknown key {key!r} (known: {', '.join(sorted(allowed))})"
            )
    return table


def _values(where: str, key: str, spec: _Key, raw: Any, base_dir: Path) -> list:
    """The checked values of one key: a list sweeps, anything else is one value."""
    if isinstance(raw, list):
        if not raw:
            raise _bad(where, key, raw, "is an empty list (a sweep needs at least one value)")
        if key == "name":
            raise _bad(where, key, raw, "cannot be swept (give one name)")
        values = [_check_value(where, key, spec, v, base_dir) for v in raw]
        if len(set(map(repr, values))) != len(values):
            raise _bad(where, key, raw, "repeats a value (each job would run twice)")
        return values
    return [_check_value(where, key, spec, raw, base_dir)]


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
    from .variant import DEFAULT_VARIANT, SUPPORTED_VARIANTS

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
    for key, raw in defaults.items():  # check once, with the [defaults] name in messages
        spec = RENDER_KEYS.get(key) or VALIDATE_KEYS[key]
        _values(f"{path}: [defaults]", key, spec, raw, base)
        if key in RENDER_KEYS and key in VALIDATE_KEYS and RENDER_KEYS[key] != VALIDATE_KEYS[key]:
            _values(f"{path}: [defaults]", key, VALIDATE_KEYS[key], raw, base)

    jobs: list[Job] = []
    total = 0
    for kind, keys in _KINDS.items():
        tables = data.get(kind, [])
        if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
            raise BadInputError(
                f"{path}: {kind!r} must be an array of tables ([[{kind}]] sections), "
                f"got {_show(tables)}"
            )
        for i, table in enumerate(tables):
            where = f"{path}: [[{kind}]] #{i + 1}"
            _check_table(where, table, set(keys))
            if "scene" not in table:
                raise BadInputError(f"{where}: missing key 'scene'")
            merged = {k: v for k, v in defaults.items() if k in keys}
            merged.update(table)
            swept = [k for k, v in merged.items() if isinstance(v, list)]
            axes = {k: _values(where, k, keys[k], v, base) for k, v in merged.items()}
            count = math.prod(len(v) for v in axes.values())
            total += count
            if total > MAX_JOBS:
                raise BadInputError(
                    f"{path}: the sweeps expand to more than {MAX_JOBS} jobs (at {where})"
                )
            names = list(axes)
            for combo in itertools.product(*(axes[k] for k in names)):
                values = dict(zip(names, combo))
                jobs.append(_make_job(kind, keys, values, swept, tuple(table), where, chosen, path))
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


def _scene_digest(scene: str) -> str:
    if scene.startswith("builtin:"):
        return scene
    try:
        return hashlib.sha256(Path(scene).read_bytes()).hexdigest()
    except OSError as e:
        raise BadInputError(f"{scene}: cannot read scene file ({e.strerror})") from None


def _make_job(kind, keys, values, swept, explicit, where, variant, path) -> Job:
    scene, as_written = values.pop("scene")
    name = values.pop("name", None)
    options = {k: spec.default for k, spec in keys.items() if k not in ("scene", "name")}
    options.update(values)
    digest = {
        "kind": kind,
        "scene": scene,
        "scene_content": _scene_digest(scene),
        "options": options,
        "variant": variant,
        "localillum": __version__,
    }
    h = hashlib.sha256(json.dumps(digest, sort_keys=True).encode()).hexdigest()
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
    )


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _safe(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._=+-]+", "-", text).strip("-") or "scene"
    return "_" + s if s.startswith(".") else s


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
        out.append(_replace_id(j, f"{j.id[:160]}__{j.hash[:8]}") if len(j.id) > 200 else j)
    return out


def _replace_id(job: Job, new_id: str) -> Job:
    return Job(**{**asdict(job), "id": new_id})


# --------------------------------------------------------------------------- jobs

_VARIANT_SET: dict[str, str] = {}


def _ensure_variant(variant: str) -> None:
    """Set the Mitsuba variant once per process (workers and the client)."""
    if _VARIANT_SET.get("name") == variant:
        return
    from .variant import set_variant

    set_variant(variant)
    _VARIANT_SET["name"] = variant


def _load_for_job(job: dict):
    """The job's loaded scene, with its material override applied."""
    from .scene.loader import load_scene

    o = job["options"]
    res = None
    if o.get("resolution"):
        w, h = (int(x) for x in o["resolution"].split("x"))
        res = (w, h)
    loaded = load_scene(
        job["scene"], resolution=res, area_samples=o["area_samples"], seed=o["seed"]
    )
    if o.get("exponent") is not None:
        _set_exponent(loaded, float(o["exponent"]))
    return loaded


def _set_exponent(loaded, alpha: float) -> None:
    """Set α of every ``phong``/``blinnphong`` BSDF (Mitsuba object and local model)."""
    import mitsuba as mi

    done: set[int] = set()
    for m in loaded.materials:
        if m.bsdf_type not in ("phong", "blinnphong"):
            continue
        if id(m.bsdf) not in done:
            params = mi.traverse(m.bsdf)
            params["exponent"] = mi.Float(alpha)
            params.update()
            done.add(id(m.bsdf))
        m.alpha = alpha
    if not done:
        raise BadInputError(
            f"{loaded.label}: exponent = {alpha:g} overrides phong/blinnphong BSDFs, "
            "but the scene has none"
        )


def _check_shading(loaded, shading: str) -> None:
    if shading == "phong":
        return
    for sh in loaded.shapes:
        if not sh.is_mesh():
            raise BadInputError(
                f"{loaded.label}: shape '{sh.id()}' is an analytic {sh.class_name()}; "
                f'shading = {shading!r} needs triangle meshes (use shading = "phong")'
            )


def _render_metrics(layers: dict) -> dict:
    import numpy as np

    rgb = np.asarray(layers["beauty"], np.float32).astype(np.float64)
    lum = 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]
    h, w = lum.shape
    return {
        "width": int(w),
        "height": int(h),
        "mean_luminance": float(lum.mean()),
        "max_luminance": float(lum.max()),
        "coverage": float(np.mean(np.asarray(layers["depth"]) > 0)),
    }


def _validate_metrics(report: dict) -> dict:
    s = report["scenes"][0]
    results = s.get("results", [])
    impl = [r for r in results if r.get("kind") == "implementation"]
    best = min(results, key=lambda r: r["metrics"]["delta_e2000_mean"], default=None)
    return {
        "configs": len(results),
        "implementation_checks": len(impl),
        "implementation_failed": sum(1 for r in impl if not r.get("passed")),
        "best_delta_e2000_mean": None if best is None else best["metrics"]["delta_e2000_mean"],
        "best_config": None if best is None else best.get("label"),
        "reference_spp_used": s.get("reference", {}).get("spp"),
    }


def _run_render(job: dict, out_dir: Path) -> dict:
    from .outputs.exr import write_exr
    from .render import RenderConfig, render

    o = job["options"]
    loaded = _load_for_job(job)
    cfg = RenderConfig(
        model=o["model"],
        normalization=o["normalization"],
        shading=o["shading"],
        shadows=o["shadows"],
        ao_samples=o["ao_samples"],
        spp=o["spp"],
        seed=o["seed"],
        vertex_normals=o["vertex_normals"],
    )
    result = render(loaded, cfg)
    attrs = {
        **result.attributes,
        "localillum.job": job["hash"],
        "localillum.job_id": job["id"],
    }
    if o.get("exponent") is not None:
        attrs["localillum.exponent"] = repr(float(o["exponent"]))
    write_exr(out_dir / f"{job['id']}.exr", result.layers, attrs)
    return {**_render_metrics(result.layers), "render_s": result.timings.get("total_s")}


def _run_validate(job: dict, out_dir: Path) -> dict:
    import mitsuba as mi

    from .validation.report import write_reports
    from .validation.runner import validate_scene

    o = job["options"]
    job_dir = out_dir / job["id"]
    if job_dir.is_dir():  # an interrupted or outdated run: start clean
        shutil.rmtree(job_dir)
    job_dir.mkdir()
    entry = validate_scene(
        job["scene"],
        job_dir,
        quick=o["quick"],
        reference_spp=o["reference_spp"],
        runs=o["runs"],
        seed=o["seed"],
        use_cache=o["cache"],
        max_side=o["max_side"],
    )
    report = {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "variant": mi.variant(),
        "quick": bool(o["quick"]),
        "job": {"id": job["id"], "hash": job["hash"]},
        "scenes": [entry],
    }
    write_reports(report, job_dir)
    _atomic_text(job_dir / _MARKER, job["hash"] + "\n")
    return _validate_metrics(report)


def run_job(job: dict, out_dir: str) -> dict:
    """Run one job (``asdict(Job)``) and write its outputs into ``out_dir``.

    The Dask task: plain data in, plain data out; it never raises for a
    failing job (the result's ``status`` is ``"failed"`` with ``error``).
    """
    t0 = time.perf_counter()
    result: dict[str, Any] = {
        "id": job["id"],
        "status": "done",
        "error": None,
        "bad_input": False,
        "metrics": {},
        "worker": f"{platform.node()}:{os.getpid()}",
    }
    try:
        _ensure_variant(job["variant"])
        run = _run_render if job["kind"] == "render" else _run_validate
        result["metrics"] = run(job, Path(out_dir))
    except (BadInputError, LLVMNotFoundError) as e:
        result.update(status="failed", error=" ".join(str(e).split()), bad_input=True)
    except Exception as e:  # noqa: BLE001 - reported per job; the batch goes on
        if os.environ.get("LOCALILLUM_DEBUG"):
            traceback.print_exc()
        msg = " ".join(str(e).split())[:500]
        result.update(status="failed", error=f"internal error: {type(e).__name__}: {msg}")
    result["time_s"] = time.perf_counter() - t0
    return result


def job_complete(job: Job, out_dir: str | os.PathLike) -> dict | None:
    """The metrics of a job whose outputs are complete and valid, else None.

    Render: the EXR decodes, has :data:`REQUIRED_LAYERS`, every value is
    finite and ``localillum.job`` is the job's hash. Validate: the marker
    holds the hash, the three reports exist and report.json names the scene.
    """
    out = Path(out_dir)
    if job.kind == "render":
        import numpy as np

        from .outputs.exr import read_exr

        path = out / f"{job.id}.exr"
        if not path.is_file():
            return None
        try:
            layers, attrs = read_exr(path)
        except BadInputError:
            return None
        if attrs.get("localillum.job") != job.hash:
            return None
        if any(k not in layers for k in REQUIRED_LAYERS):
            return None
        if not all(bool(np.isfinite(a).all()) for a in layers.values()):
            return None
        return _render_metrics(layers)
    job_dir = out / job.id
    try:
        if (job_dir / _MARKER).read_text().strip() != job.hash:
            return None
        if not all((job_dir / name).is_file() for name in _REPORTS):
            return None
        report = json.loads((job_dir / "report.json").read_text())
        if [s.get("scene") for s in report["scenes"]] != [job.scene]:
            return None
        return _validate_metrics(report)
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError):
        return None


# --------------------------------------------------------------------------- Dask


def _make_variant_plugin():
    from distributed.diagnostics.plugin import WorkerPlugin

    class VariantPlugin(WorkerPlugin):
        """Sets the Mitsuba variant once when a worker starts (or joins later).

        A failure is left for :func:`run_job` to report per job.
        """

        name = "localillum-variant"

        def __init__(self, variant: str):
            self.variant = variant

        def setup(self, worker=None):
            try:
                _ensure_variant(self.variant)
            except Exception:  # noqa: BLE001 - run_job reports it with the job
                pass

    VariantPlugin.__module__ = __name__
    VariantPlugin.__qualname__ = "VariantPlugin"
    return VariantPlugin


def __getattr__(name: str):
    # VariantPlugin subclasses distributed's WorkerPlugin; it is built on first
    # use so that in-process batches do not import distributed. Pickle finds it
    # by name on the workers through this hook.
    if name == "VariantPlugin":
        cls = _make_variant_plugin()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _connect(address: str):
    try:
        from distributed import Client
    except ImportError as e:  # pragma: no cover - a dependency
        raise BadInputError(f"--scheduler {address}: dask distributed is not installed") from e
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:  # check the address first: a Client that fails to parse it hangs in __del__
        scheme, location = parse_address(address)
        get_backend(scheme)
        if scheme != "inproc":
            parse_host_port(location)
    except (ValueError, TypeError) as e:
        raise BadInputError(
            f"--scheduler {address!r}: not a scheduler address ({e}); expected tcp://HOST:PORT"
        ) from None
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise BadInputError(f"--scheduler {address}: cannot connect ({msg[:300]})") from None


# --------------------------------------------------------------------------- summary


def _atomic_text(path: Path, text: str) -> None:
    from .outputs.exr import atomic_output

    with atomic_output(path) as f:
        f.write(text.encode("utf-8"))


class _Summary:
    """``summary.json`` / ``summary.csv``, rewritten atomically after every job."""

    def __init__(self, manifest: Manifest, out_dir: Path, scheduler: str | None):
        import mitsuba as mi

        self.out_dir = out_dir
        self.t0 = time.perf_counter()
        self.head = {
            "localillum_version": __version__,
            "mitsuba_version": mi.__version__,
            "manifest": str(manifest.path),
            "output": str(out_dir),
            "variant": manifest.variant,
            "scheduler": scheduler or "in-process",
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        self.rows = {
            j.id: {
                "id": j.id,
                "kind": j.kind,
                "scene": j.scene_as_written,
                "status": "pending",
                "time_s": None,
                "output": j.output,
                "error": None,
                "worker": None,
                "hash": j.hash,
                "table": j.table,
                "swept": j.swept,
                "config": j.options,
                "metrics": {},
            }
            for j in manifest.jobs
        }
        self.previous = self._previous_rows()

    def _previous_rows(self) -> dict[tuple[str, str], dict]:
        """Rows of an earlier summary.json (their times and metrics), by (id, hash)."""
        try:
            old = json.loads((self.out_dir / "summary.json").read_text())
            return {
                (r["id"], r["hash"]): r
                for r in old["jobs"]
                if r.get("status") in ("done", "skipped") and isinstance(r.get("metrics"), dict)
            }
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return {}

    def skipped(self, job: Job, metrics: dict) -> None:
        old = self.previous.get((job.id, job.hash), {})
        self.rows[job.id].update(
            status="skipped",
            metrics={**old.get("metrics", {}), **metrics},
            time_s=old.get("time_s"),
            worker=old.get("worker"),
        )

    def finished(self, result: dict) -> None:
        row = self.rows[result["id"]]
        for k in ("status", "time_s", "error", "worker", "metrics"):
            row[k] = result.get(k)

    def counts(self) -> dict[str, int]:
        c = {"total": len(self.rows), "done": 0, "skipped": 0, "failed": 0, "pending": 0}
        for r in self.rows.values():
            c[r["status"]] += 1
        return c

    def write(self) -> None:
        doc = {
            **self.head,
            "wall_s": time.perf_counter() - self.t0,
            "counts": self.counts(),
            "jobs": list(self.rows.values()),
        }
        _atomic_text(self.out_dir / "summary.json", json.dumps(doc, indent=1, allow_nan=False))
        _atomic_text(self.out_dir / "summary.csv", self._csv())

    def _csv(self) -> str:
        fixed = ["id", "kind", "status", "scene", "time_s", "output", "error", "worker"]
        config_keys = [k for k in RENDER_KEYS if k not in ("scene", "name")]
        config_keys += [k for k in VALIDATE_KEYS if k not in ("scene", "name", *config_keys)]
        metric_keys: list[str] = []
        for r in self.rows.values():
            metric_keys += [k for k in r["metrics"] if k not in metric_keys]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(fixed + config_keys + metric_keys)
        for r in self.rows.values():
            w.writerow(
                [_cell(r[k]) for k in fixed]
                + [_cell(r["config"].get(k)) for k in config_keys]
                + [_cell(r["metrics"].get(k)) for k in metric_keys]
            )
        return buf.getvalue()


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


# --------------------------------------------------------------------------- the batch


@dataclass
class BatchResult:
    """What a batch did: the summary's rows and counts."""

    out_dir: Path
    jobs: list[dict]
    counts: dict[str, int]
    wall_s: float
    failures: list[dict] = field(default_factory=list)


def check_output_dir(path: str | os.PathLike) -> Path:
    """Reject an output folder that cannot be created or written (bad input)."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise BadInputError(f"{path}: output exists and is not a folder")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise BadInputError(f"{path}: output folder cannot be created ({probe} is not a folder)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise BadInputError(f"{path}: output folder {str(probe)!r} is not writable")
    return out


def _clean_temporaries(out_dir: Path) -> int:
    """Remove hidden ``.*.tmp`` files a killed run left behind."""
    n = 0
    for root, _, files in os.walk(out_dir):
        for name in files:
            if _TEMP.match(name):
                try:
                    os.unlink(os.path.join(root, name))
                    n += 1
                except OSError:
                    pass
    return n


def _precheck(manifest: Manifest) -> None:
    """Load every distinct scene once: bad scenes fail before any output."""
    from .scene.loader import load_scene

    _ensure_variant(manifest.variant)
    cache: dict[tuple, Any] = {}
    for job in manifest.jobs:
        o = job.options
        if job.kind == "render":
            key = (job.scene, o["resolution"], o["area_samples"], o["seed"], o["exponent"])
        else:
            key = (job.scene,)
        try:
            if key not in cache:
                cache[key] = (
                    _load_for_job(asdict(job)) if job.kind == "render" else load_scene(job.scene)
                )
            if job.kind == "render":
                _check_shading(cache[key], o["shading"])
                from .render import RenderConfig

                RenderConfig(
                    **{k: o[k] for k in ("model", "normalization", "shading", "vertex_normals")}
                )
        except BadInputError as e:
            raise BadInputError(
                f"{manifest.path}: {job.table} (job {job.id}): {' '.join(str(e).split())}"
            ) from None
    cache.clear()


def run_batch(
    manifest: Manifest,
    out_dir: str | os.PathLike,
    *,
    scheduler: str | Any | None = None,
    precheck: bool = True,
    on_progress: Callable[[dict], None] | None = None,
) -> BatchResult:
    """Run the manifest's jobs into ``out_dir``, skipping complete ones.

    Parameters
    ----------
    manifest
        From :func:`load_manifest`.
    out_dir
        The output folder (created).
    scheduler
        ``None``: in this process. A Dask scheduler address
        (``tcp://HOST:PORT``) or a ``distributed.Client``: one task per job.
    precheck
        Load every scene first (bad input before any output is written).
    on_progress
        Called with each finished job's result.
    """
    from .progress import progress

    out = check_output_dir(out_dir)
    if precheck:
        _precheck(manifest)
    else:
        _ensure_variant(manifest.variant)
    client = own_client = None
    if isinstance(scheduler, str):
        client = own_client = _connect(scheduler)
    elif scheduler is not None:
        client = scheduler
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BadInputError(f"{out_dir}: cannot create output folder ({e.strerror})") from None
        _clean_temporaries(out)
        label = None if client is None else (scheduler if isinstance(scheduler, str) else "dask")
        summary = _Summary(manifest, out, label)
        pending = []
        for job in manifest.jobs:
            metrics = job_complete(job, out)
            if metrics is None:
                pending.append(job)
            else:
                summary.skipped(job, metrics)
        summary.write()
        bar = progress(total=len(manifest.jobs), desc="batch")
        bar.update(len(manifest.jobs) - len(pending))
        failures = []

        def finished(result: dict) -> None:
            summary.finished(result)
            summary.write()
            bar.update(1)
            if result["status"] == "failed":
                failures.append(result)
            if on_progress is not None:
                on_progress(result)

        try:
            if client is None:
                for job in pending:
                    finished(run_job(asdict(job), str(out)))
            else:
                _run_on_cluster(client, manifest, pending, out, finished)
        finally:
            bar.close()
        return BatchResult(
            out,
            list(summary.rows.values()),
            summary.counts(),
            time.perf_counter() - summary.t0,
            failures,
        )
    finally:
        if own_client is not None:
            own_client.close()


def _run_on_cluster(client, manifest: Manifest, pending: list[Job], out: Path, finished) -> None:
    from distributed import as_completed

    from . import batch as this

    client.register_plugin(this.VariantPlugin(manifest.variant), name="localillum-variant")
    futures = {}
    for job in pending:
        fut = client.submit(
            run_job,
            asdict(job),
            str(out),
            key=f"localillum-{job.id[:80]}-{uuid.uuid4().hex[:8]}",
            pure=False,
        )
        futures[fut] = job
    for fut in as_completed(list(futures), loop=client.loop):
        job = futures[fut]
        try:
            result = fut.result()
        except Exception as e:  # noqa: BLE001 - a worker died or the task was lost
            msg = " ".join(str(e).split())[:300]
            result = {
                "id": job.id,
                "status": "failed",
                "error": f"internal error: {type(e).__name__}: {msg}",
                "bad_input": False,
                "metrics": {},
                "time_s": None,
                "worker": None,
            }
        finished(result)


# --------------------------------------------------------------------------- command line


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``batch`` command to the CLI's subparsers."""
    p = subparsers.add_parser(
        "batch", help="render / validate scenes × configurations from a TOML manifest"
    )
    p.add_argument("manifest", metavar="MANIFEST.toml", help="the batch manifest")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="Dask scheduler (tcp://HOST:PORT); default: run in this process",
    )
    p.add_argument("--variant", default=None, help="Mitsuba variant [llvm_ad_rgb]")
    return p


def run(args) -> int:
    """The ``batch`` command: 0 all jobs done, 2 bad input, 1 a job failed."""
    manifest = load_manifest(args.manifest, variant=args.variant)
    check_output_dir(args.output)
    result = run_batch(manifest, args.output, scheduler=args.scheduler)
    c = result.counts
    for f in result.failures:
        print(f"job {f['id']} failed: {f['error']}", file=sys.stderr)
    impl_failed = [
        r["id"] for r in result.jobs if (r["metrics"] or {}).get("implementation_failed")
    ]
    for job_id in impl_failed:
        print(f"job {job_id}: implementation check FAILED (see its report)", file=sys.stderr)
    print(
        f"{result.out_dir}: {c['total']} jobs, {c['done']} done, {c['skipped']} skipped, "
        f"{c['failed']} failed in {result.wall_s:.1f} s; summary.json, summary.csv",
        file=sys.stderr,
    )
    if any(not f.get("bad_input") for f in result.failures) or impl_failed:
        return 1
    return 2 if result.failures else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m localillum.batch ...``: the same as ``localillum batch ...``."""
    from . import cli

    return cli.main(["batch", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":  # pragma: no cover - ``python -m localillum.batch``
    from localillum.batch import main as _main  # the importable module, not __main__

    sys.exit(_main())
