"""``localillum batch``: scenes × configurations from a TOML manifest (docs/design.md §9).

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
  they are rewritten (atomically) as jobs finish — at most once a second, and
  at most a tenth of the time (a summary lists every job, so a rewrite after
  each job made a batch O(N²)) — and when the batch ends, however it ends.

Resume: a job is skipped when its outputs are complete *and valid* — the EXR
decodes, has every layer, is finite and carries the job's hash; the report
parses, names the scene and the marker holds the hash. The hash covers the
job's settings, the scene file's bytes, the variant and the localillum
version, so editing the manifest or the scene redoes the affected jobs.
The temporary files a killed run left (``.NAME.<12 hex>.localillum-tmp``, a
name only localillum makes) are removed first; nobody else's files are touched.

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

import contextlib
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import BadInputError
from ..outputs.files import TEMPORARY_NAME
from ..outputs.safety import OWNER_MARKER, FolderLock, claim
from .jobs import (
    REQUIRED_LAYERS,
    check_shading,
    config_for_job,
    ensure_variant,
    job_complete,
    load_for_job,
    run_job,
    run_jobs,
)
from .manifest import (
    DEFAULTS_KEYS,
    MAX_JOBS,
    RENDER_KEYS,
    VALIDATE_KEYS,
    Job,
    Manifest,
    load_manifest,
    parse_manifest,
)
from .summary import Summary

__all__ = [
    "RENDER_KEYS",
    "VALIDATE_KEYS",
    "DEFAULTS_KEYS",
    "MAX_JOBS",
    "REQUIRED_LAYERS",
    "Job",
    "Manifest",
    "BatchResult",
    "load_manifest",
    "parse_manifest",
    "run_batch",
    "run_job",
    "job_complete",
    "check_output_dir",
]

#: the temporaries a killed run leaves: atomic_output's names, which no one else
#: makes (``.NAME.<12 hex>.localillum-tmp``); other ``.*.tmp`` files are not ours
_TEMP = TEMPORARY_NAME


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
    """Remove the temporary files a killed run left behind (only names that
    :func:`~localillum.outputs.files.atomic_output` makes, :data:`_TEMP`)."""
    n = 0
    for root, _, files in os.walk(out_dir):
        for name in files:
            if _TEMP.match(name) and os.path.isfile(os.path.join(root, name)):
                try:
                    os.unlink(os.path.join(root, name))
                    n += 1
                except OSError:
                    pass
    return n


def _precheck(manifest: Manifest) -> list[Path]:
    """Load every distinct scene once (kept for the run: each scene is loaded
    once per process) and check every job's configuration against it: bad
    scenes and settings fail before any output. Returns the files the
    scenes read."""
    from ..renderer.point_materials import material_table

    ensure_variant(manifest.variant)
    inputs: dict[Path, None] = {}
    for job in manifest.jobs:
        try:
            as_dict = asdict(job)  # a deep copy: once per job
            loaded = load_for_job(as_dict)
            inputs.update(dict.fromkeys(loaded.dependencies))
            if job.kind == "render":
                cfg = config_for_job(as_dict)
                check_shading(loaded, cfg.shading)
                loaded.resolution(cfg.resolution)
                material_table(loaded, cfg.model, cfg.exponent, cfg.materials)
        except BadInputError as e:
            raise BadInputError(
                f"{manifest.path}: {job.table} (job {job.id}): {' '.join(str(e).split())}"
            ) from None
    return list(inputs)


def check_outputs(manifest: Manifest, out: Path, inputs: list) -> None:
    """Bad input, before any work, when the batch would replace a file it did
    not make or an input of the batch (see the module docs, "Ownership")."""
    from ..outputs.safety import check_claimable, check_not_input, check_not_inside, is_owned

    inputs = [manifest.path, *inputs]
    inputs += [j.scene for j in manifest.jobs if not j.scene.startswith("builtin:")]
    owned = is_owned(out)
    files = [out / "summary.json", out / "summary.csv"]
    files += [out / f"{j.id}.exr" for j in manifest.jobs if j.kind == "render"]
    for f in files:
        check_not_input(f, inputs, "batch output")
        if not owned and os.path.lexists(f):
            raise BadInputError(
                f"{f}: exists and was not written by localillum batch ({out} has no "
                f"{OWNER_MARKER}); it is left as it is: choose another output folder"
            )
    for j in manifest.jobs:
        if j.kind != "render":
            job_dir = out / j.id
            check_not_inside(job_dir, inputs, f"the folder of validate job {j.id!r}")
            check_claimable(job_dir, f"the folder of validate job {j.id!r}")


def run_batch(
    manifest: Manifest,
    out_dir: str | os.PathLike,
    *,
    scheduler: str | Any | None = None,
    precheck: bool = True,
    on_progress: Callable[[dict], None] | None = None,
    max_memory: int | None = None,
    worker_timeout: float | None = None,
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
    max_memory
        Memory budget of each render job [B] (default: the process's,
        :func:`localillum.renderer.tiles.memory_budget`); a job over it fails
        alone, before rendering. Dask workers use their own default.
    worker_timeout
        Dask: how long the batch waits while the cluster has no worker [s]
        (default :data:`~localillum.batch.cluster.WORKER_TIMEOUT_S`); then, or
        when the scheduler is gone, :class:`~localillum.batch.cluster.ClusterError`
        (the jobs not done stay pending; a rerun resumes them). A worker lost
        mid-job: its task runs again on another worker.
    """
    from ..progress import progress

    out = check_output_dir(out_dir)
    if precheck:
        inputs = _precheck(manifest)
    else:
        inputs = []
        ensure_variant(manifest.variant)
    if out.is_dir():  # bad input before the lock file is made
        check_outputs(manifest, out, inputs)
    client = own_client = None
    if isinstance(scheduler, str):
        from .cluster import connect

        client = own_client = connect(scheduler)
    elif scheduler is not None:
        client = scheduler
    lock = contextlib.ExitStack()
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise BadInputError(f"{out_dir}: cannot create output folder ({e.strerror})") from None
        lock.enter_context(FolderLock(out, "batch"))
        check_outputs(manifest, out, inputs)  # again, under the lock
        claim(out, "batch")
        _clean_temporaries(out)
        label = None if client is None else (scheduler if isinstance(scheduler, str) else "dask")
        summary = Summary(manifest, out, label)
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
            summary.write_soon()
            bar.update(1)
            if result["status"] == "failed":
                failures.append(result)
            if on_progress is not None:
                on_progress(result)

        ran = False
        try:
            if client is None:
                run_jobs(
                    [asdict(j) for j in pending],
                    str(out),
                    on_result=finished,
                    max_memory=max_memory,
                )
            else:
                from .cluster import WORKER_TIMEOUT_S, run_on_cluster

                run_on_cluster(
                    client,
                    manifest,
                    pending,
                    out,
                    finished,
                    worker_timeout=WORKER_TIMEOUT_S if worker_timeout is None else worker_timeout,
                    address=label,
                )
            ran = True
        finally:
            bar.close()
            try:
                summary.write()  # every finished job, however the batch ends
            except OSError:
                if ran:  # else the error that ended the batch is the one to report
                    raise
        return BatchResult(
            out,
            list(summary.rows.values()),
            summary.counts(),
            time.perf_counter() - summary.t0,
            failures,
        )
    finally:
        lock.close()
        if own_client is not None:
            from .cluster import close

            close(own_client)
