"""Batch jobs: run one job (in this process or on a Dask worker) and check
whether a job's outputs are complete and valid (resume)."""

from __future__ import annotations

import json
import os
import platform
import time
import traceback
from pathlib import Path
from typing import Any

from ..errors import BadInputError, LLVMNotFoundError, check_interrupt
from ..outputs.files import atomic_write
from ..outputs.safety import claim, remove_owned_tree
from .manifest import Job

__all__ = [
    "REQUIRED_LAYERS",
    "run_job",
    "run_jobs",
    "job_complete",
    "ensure_variant",
    "load_for_job",
    "config_for_job",
    "check_shading",
    "retain_freed_memory",
]

#: layers every render output has when the job chose none (the ``layers``
#: setting's default); a job's resume checks the layers it asked for
#: (:func:`job_layers`)
REQUIRED_LAYERS = ("beauty", "coverage")
#: writer threads of a batch: two, so that one job's serial part of a write
#: (the encoder's set-up, the file's write and fsync, the metrics) overlaps
#: another's compression; a 12-job 1024×768 sweep wrote a job every 98-108 ms
#: with two against 126-140 ms with one (docs/design.md §6)
WRITERS = 2
#: finished renders being written or waiting for a writer (bounded memory: a
#: batch holds at most this many frames besides the one it shades)
WRITE_QUEUE = WRITERS
#: frames whose layers are larger than this are written one at a time (one
#: frame waits besides the one shading): a 3840×2160 frame of every layer is
#: about 900 MB
PARALLEL_WRITE_BYTES = 256 * 2**20
_REPORTS = ("report.json", "report.md", "report.html")
_MARKER = ".complete"

#: glibc ``malloc`` settings of a batch process (:func:`retain_freed_memory`):
#: blocks under this size come from malloc's heaps, not fresh mappings
MALLOC_MMAP_THRESHOLD = 32 * 2**20
#: and up to this much freed memory stays mapped for the next job
MALLOC_TRIM_THRESHOLD = 256 * 2**20


def retain_freed_memory() -> bool:
    """Let this process reuse freed memory instead of returning it to the
    kernel (glibc ``mallopt``: :data:`MALLOC_MMAP_THRESHOLD`,
    :data:`MALLOC_TRIM_THRESHOLD`); True if set, False without glibc.

    A batch allocates the same buffers every job (a 1024×768 job's layers,
    12.6 MB; its encoded file, ~5 MB; OpenEXR's block buffers) in one thread
    and frees them in a writer thread. With glibc's defaults much of that
    memory went back to the kernel and came back as fresh pages, each
    faulted and zeroed: 460-650 page faults a job against 70-80 with these
    settings (``tests/test_batch_memory.py``). On the bench's 12-job
    1024×768 sweep (``perf``): the kernel's page zeroing (``clear_page_erms``)
    10.1 % -> 5.0 % of the batch's CPU samples, page faults 30-32 k -> 23-25
    k; the batch's wall time moved less than this machine's noise (±10 %,
    5 interleaved pairs). The price: up to :data:`MALLOC_TRIM_THRESHOLD` of
    freed memory stays in the
    process (its peak is unchanged). Called by the ``batch`` command, not by
    the API (a setting of the whole process is the caller's choice there).
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    # both or neither: setting one turns off glibc's adaptive thresholds
    ok = mallopt(m_mmap_threshold, MALLOC_MMAP_THRESHOLD) == 1
    return ok and mallopt(m_trim_threshold, MALLOC_TRIM_THRESHOLD) == 1


_VARIANT_SET: dict[str, str] = {}


def ensure_variant(variant: str) -> None:
    """Set the Mitsuba variant once per process (workers and the client)."""
    if _VARIANT_SET.get("name") == variant:
        return
    from ..variant import set_variant

    set_variant(variant)
    _VARIANT_SET["name"] = variant


#: loaded scenes of this process by (scene, defines), most recent last (a batch
#: loads each scene once)
_SCENES: dict[tuple[str, str], Any] = {}
#: how many loaded scenes a process keeps
SCENE_CACHE_SIZE = 4


def load_for_job(job: dict):
    """The job's loaded scene: loaded once per process, scene and content
    (a scene whose files changed since the manifest was read is bad input)."""
    from ..scene.loader import load_scene

    defines = job["options"].get("defines") or {}
    key = (job["scene"], json.dumps(defines, sort_keys=True), job.get("scene_hash", ""))
    if key in _SCENES:
        _SCENES[key] = _SCENES.pop(key)  # most recently used
        return _SCENES[key]
    loaded = load_scene(job["scene"], defines)
    if job.get("scene_hash") and not job["scene"].startswith("builtin:"):
        if loaded.content_hash() != job["scene_hash"]:
            raise BadInputError(
                f"{job['scene']}: the scene or a file it reads changed after the manifest "
                "was read (run the batch again)"
            )
    _SCENES[key] = loaded
    while len(_SCENES) > SCENE_CACHE_SIZE:
        _SCENES.pop(next(iter(_SCENES)))
    return loaded


def config_for_job(job: dict):
    """The :class:`~localillum.renderer.RenderConfig` of a render job (its
    options were checked against the schema when the manifest was read)."""
    from ..renderer import RenderConfig
    from ..settings import RENDER_SETTINGS

    return RenderConfig(**{k: v for k, v in job["options"].items() if k in RENDER_SETTINGS})


def check_shading(loaded, shading: str) -> None:
    if shading == "phong":
        return
    from ..renderer.elements import non_mesh

    why = non_mesh(loaded)
    if why is not None:
        raise BadInputError(
            f"{loaded.label}: {why}; "
            f'shading = {shading!r} needs triangle meshes (use shading = "phong")'
        )


def job_layers(job) -> tuple[str, ...]:
    """The layers a render job asked for (``options["layers"]``)."""
    from ..settings import RENDER_SETTINGS, parse_layers

    options = job["options"] if isinstance(job, dict) else job.options
    return parse_layers(options.get("layers", RENDER_SETTINGS["layers"].default))


def _render_metrics(layers: dict) -> dict:
    """A render job's summary metrics: size, mean and peak luminance
    (Rec. 709 weights, in float64), coverage.

    A batch's writer threads compute them for every job, so no float64 copy
    of the image is made (at 1024×768 it was 19 MB of fresh pages per job, a
    third of a sweep job's kernel time, ``perf``): the mean luminance is the
    weighted sum of the float64 channel means, the peak the float64
    luminance of the pixels whose float32 luminance is within 1e-5 of the
    float32 peak (the float32 luminance of non-negative channels is within
    1e-6 of the float64 one, so the float64 peak is among them; a negative
    channel keeps the float64 path).
    """
    import numpy as np

    h, w = next(iter(layers.values())).shape[:2]
    m: dict = {"width": int(w), "height": int(h)}
    if "beauty" in layers:
        rgb = np.asarray(layers["beauty"], np.float32)
        weights = (0.2126, 0.7152, 0.0722)
        lum = np.multiply(rgb[..., 0], np.float32(weights[0]))
        for c in (1, 2):
            lum += np.multiply(rgb[..., c], np.float32(weights[c]))
        peak = lum.max()
        near = rgb[lum >= peak - 1e-5 * abs(peak)] if rgb.min() >= 0 else rgb.reshape(-1, 3)
        near = near.astype(np.float64)
        lum64 = weights[0] * near[:, 0] + weights[1] * near[:, 1] + weights[2] * near[:, 2]
        mean = sum(wc * np.mean(rgb[..., c], dtype=np.float64) for c, wc in enumerate(weights))
        m.update(mean_luminance=float(mean), max_luminance=float(lum64.max()))
    if "coverage" in layers:  # the fraction of pixels a primary ray hit
        a = np.asarray(layers["coverage"])
        m["coverage"] = float(np.count_nonzero(a > 0) / a.size)
    elif "depth" in layers:
        d = np.asarray(layers["depth"])
        m["coverage"] = float(np.count_nonzero(d > 0) / d.size)
    return m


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


def _write_render(job: dict, result, out_dir: Path, gbuffer, ticket: int) -> dict:
    """Write a render job's EXR (its own layers; those a sweep shares go to
    the group's G-buffer file, :mod:`localillum.batch.gbuffer`, in the order
    of ``ticket``)."""
    from ..outputs.exr import write_exr

    own, refer = gbuffer.split(result.layers, ticket)
    attrs = {
        **result.attributes,
        **refer,
        "localillum.job": job["hash"],
        "localillum.job_id": job["id"],
        "localillum.render_s": float(result.timings.get("total_s", 0.0)),
    }
    write_exr(out_dir / f"{job['id']}.exr", own, attrs)
    return {**_render_metrics(result.layers), "render_s": result.timings.get("total_s")}


def _run_validate(job: dict, out_dir: Path) -> dict:
    import mitsuba as mi

    from ..settings import VALIDATE_SETTINGS
    from ..validation.report import write_reports
    from ..validation.report.build import build_report

    job_dir = out_dir / job["id"]
    # an interrupted or outdated run of this job: start clean, but only in a
    # folder localillum made (run_batch refused any other before work began)
    remove_owned_tree(job_dir, f"the folder of validate job {job['id']!r}")
    job_dir.mkdir()
    claim(job_dir, f"batch job {job['id']} {job['hash']}")
    loaded = load_for_job(job)
    settings = {k: v for k, v in job["options"].items() if k in VALIDATE_SETTINGS}
    report = build_report(
        [loaded],
        job_dir,
        settings,
        command=f"localillum batch (job {job['id']})",
        variant=mi.variant(),
        job={"id": job["id"], "hash": job["hash"]},
    )
    write_reports(report, job_dir)
    atomic_write(job_dir / _MARKER, job["hash"] + "\n")
    return _validate_metrics(report)


def _new_result(job: dict) -> dict:
    return {
        "id": job["id"],
        "status": "done",
        "error": None,
        "bad_input": False,
        "metrics": {},
        "worker": f"{platform.node()}:{os.getpid()}",
    }


def _failed(result: dict, e: BaseException) -> None:
    check_interrupt()  # an interrupt re-wrapped by Dr.Jit is no job failure: the batch ends
    if isinstance(e, (BadInputError, LLVMNotFoundError)):
        result.update(status="failed", error=" ".join(str(e).split()), bad_input=True)
        return
    if os.environ.get("LOCALILLUM_DEBUG"):
        traceback.print_exception(e)
    msg = " ".join(str(e).split())[:500]
    result.update(status="failed", error=f"internal error: {type(e).__name__}: {msg}")


def run_job(job: dict, out_dir: str) -> dict:
    """Run one job (``asdict(Job)``) and write its outputs into ``out_dir``.

    The Dask task: plain data in, plain data out; it never raises for a
    failing job (the result's ``status`` is ``"failed"`` with ``error``).
    """
    return run_jobs([job], out_dir)[0]


def run_jobs(
    jobs: list[dict], out_dir: str, on_result=None, max_memory: int | None = None
) -> list[dict]:
    """Run jobs, sharing work: render jobs are grouped by scene (loaded once
    per process) and, inside a scene, by camera (resolution, spp, seed):
    :func:`localillum.renderer.render_iter` traces a group's primary rays once
    at 1 spp and shades every configuration from that G-buffer. Results in job
    order; ``on_result(result)`` is called as each job finishes.

    A job that cannot render (its frame over ``max_memory`` [B], or any other
    error) fails alone, before rendering where it can be known in advance;
    the other jobs of its scene go on."""
    out = Path(out_dir)
    results: dict[int, dict] = {}

    def done(i, r):
        results[i] = r
        if on_result is not None:
            on_result(r)

    by_scene: dict[tuple, list[int]] = {}
    for i, job in enumerate(jobs):
        defines = json.dumps(job["options"].get("defines") or {}, sort_keys=True)
        scene = (job["kind"], job["scene"], defines, job["variant"])
        key = scene if job["kind"] == "render" else (i,)
        by_scene.setdefault(key, []).append(i)
    for idx in by_scene.values():
        first = jobs[idx[0]]
        if first["kind"] != "render":
            r = _new_result(first)
            t0 = time.perf_counter()
            try:
                ensure_variant(first["variant"])
                r["metrics"] = _run_validate(first, out)
            except Exception as e:  # noqa: BLE001 - reported per job; the batch goes on
                _failed(r, e)
            r["time_s"] = time.perf_counter() - t0
            done(idx[0], r)
            continue
        _run_render_group(jobs, idx, out, done, max_memory)
    return [results[i] for i in range(len(jobs))]


def _camera_groups(jobs: list[dict], idx: list[int], out: Path) -> dict:
    """One :class:`~localillum.batch.gbuffer.GroupGBuffer` per camera
    (resolution, spp, seed) of a scene's render jobs, by job index."""
    from .gbuffer import SHAREABLE, GroupGBuffer
    from .manifest import _safe

    by_camera: dict[tuple, list[int]] = {}
    for i in idx:
        o = jobs[i]["options"]
        by_camera.setdefault((o.get("resolution"), o.get("spp"), o.get("seed")), []).append(i)
    groups = {}
    for (res, spp, seed), members in by_camera.items():
        j = jobs[members[0]]
        key = f"{j['scene']}|{j.get('scene_hash', '')}|{j['variant']}|{res}|{spp}|{seed}"
        stem = (
            _safe(Path(j["scene"].split(":", 1)[-1]).stem) + f"__{res or 'film'}_{spp}spp_s{seed}"
        )
        asked = [job_layers(jobs[i]) for i in members]
        shared = tuple(k for k in SHAREABLE if sum(k in a for a in asked) >= 2)
        g = GroupGBuffer(out, stem, key, shared)
        groups.update({i: g for i in members})
    return groups


def _run_render_group(jobs: list[dict], idx: list[int], out: Path, done, max_memory) -> None:
    """The render jobs ``idx`` of one scene: one load, :func:`render_iter`
    (trace once per camera), one EXR per job; ``done(i, result)`` per job.

    :data:`WRITERS` writer threads write jobs N-1 and N while job N+1 shades
    (at most :data:`WRITE_QUEUE` finished frames wait; one where a frame is
    over :data:`PARALLEL_WRITE_BYTES`). Results are reported
    here, in job order. An interrupt or error cancels the writes not yet
    begun; those in flight complete or leave nothing (``atomic_output``)."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from ..renderer import render_iter

    t0 = time.perf_counter()
    pending = {i: _new_result(jobs[i]) for i in idx}
    gbuffers = _camera_groups(jobs, idx, out)
    writes: list = []  # (job index, future) in submission order

    def report(i: int, future=None, error: Exception | None = None) -> None:
        nonlocal t0
        r = pending.pop(i)
        if error is None:
            try:
                r["metrics"] = future.result()
            except Exception as e:  # noqa: BLE001 - reported per job
                error = e
        if error is not None:
            _failed(r, error)
        r["time_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        done(i, r)

    def drain(keep: int) -> None:
        while len(writes) > keep:
            i, f = writes.pop(0)
            f.exception()  # wait
            report(i, f)

    def failed(i: int, e: Exception) -> None:
        drain(0)  # results stay in order
        report(i, error=e)

    pool = ThreadPoolExecutor(max_workers=WRITERS, thread_name_prefix="localillum-exr")
    try:
        ensure_variant(jobs[idx[0]]["variant"])
        loaded = load_for_job(jobs[idx[0]])
        cfgs = [config_for_job(jobs[i]) for i in idx]
        for k, result in render_iter(
            loaded, cfgs, max_memory=max_memory, on_error=lambda k, e: failed(idx[k], e)
        ):
            i = idx[k]
            # submit first, then wait for the write before it: the writer never
            # idles while this thread reports a result (summary.json, .csv)
            g = gbuffers[i]
            size = sum(np.asarray(a).nbytes for a in result.layers.values())
            writes.append((i, pool.submit(_write_render, jobs[i], result, out, g, g.ticket())))
            del result
            drain(WRITE_QUEUE if size <= PARALLEL_WRITE_BYTES else 1)
        drain(0)
    except Exception as e:  # noqa: BLE001 - the scene failed: its remaining jobs
        drain(0)
        for i in list(pending):
            report(i, error=e)
    finally:  # an interrupt: cancel what has not begun, let the writes in flight end
        pool.shutdown(wait=True, cancel_futures=True)


def job_complete(job: Job, out_dir: str | os.PathLike) -> dict | None:
    """The metrics of a job whose outputs are complete and valid, else None.

    Render: the EXR decodes, has the layers the job asked for
    (:func:`job_layers`; in the file or in the sweep's G-buffer file it names,
    whose content hash must match), every value is finite and
    ``localillum.job`` is the job's hash. Validate: the marker
    holds the hash, the three reports exist and report.json names the scene.
    """
    out = Path(out_dir)
    if job.kind == "render":
        import numpy as np

        from ..outputs.exr import read_exr

        path = out / f"{job.id}.exr"
        if not path.is_file():
            return None
        try:
            layers, attrs = read_exr(path)
        except BadInputError:
            return None
        if attrs.get("localillum.job") != job.hash:
            return None
        from .gbuffer import check_reference

        shared = check_reference(path, attrs, layers)
        if shared is None:
            return None
        layers = {**layers, **shared}
        if any(k not in layers for k in job_layers(job)):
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
