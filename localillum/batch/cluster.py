"""Dask distributed: one task per pending job, the variant set once per worker."""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from dataclasses import asdict
from pathlib import Path

from ..errors import BadInputError
from .jobs import ensure_variant, run_job
from .manifest import Job, Manifest

__all__ = [
    "SCHEDULER_TIMEOUT_S",
    "WORKER_TIMEOUT_S",
    "ClusterError",
    "connect",
    "run_on_cluster",
]

#: seconds to wait for a Dask scheduler
SCHEDULER_TIMEOUT_S = 10.0
#: how long a batch waits with no worker in the cluster before it fails
#: (``--worker-timeout``) [s]
WORKER_TIMEOUT_S = 60.0
#: how often the client looks at the cluster while jobs run [s]
POLL_S = 0.5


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
                ensure_variant(self.variant)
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


def connect(address: str):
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
        with _quiet_distributed():  # its retries log a traceback each
            return Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise BadInputError(f"--scheduler {address}: cannot connect ({msg[:300]})") from None


def close(client) -> None:
    """Close a client we opened, quietly and in bounded time (its scheduler
    may be gone)."""
    with _quiet_distributed(), contextlib.suppress(Exception):
        client.close(timeout=SCHEDULER_TIMEOUT_S)


class ClusterError(ConnectionError):
    """The cluster cannot run the batch's jobs: no worker for
    ``worker_timeout`` seconds, or the scheduler is gone (one line, exit 1;
    the jobs not done stay pending in the summary, a rerun resumes them)."""


@contextlib.contextmanager
def _quiet_distributed():
    """distributed's own log lines (a lost worker or scheduler is dozens of
    them) are off while the batch runs: localillum reports it in one line."""
    names = {"distributed", "tornado", "asyncio"}
    names |= {  # its modules' loggers may carry levels of their own (its config)
        n for n in logging.root.manager.loggerDict if n.split(".")[0] in names
    }
    loggers = [logging.getLogger(n) for n in sorted(names)]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _workers(client) -> int:
    """How many workers the scheduler has (ClusterError when it is gone)."""
    try:
        return len(client.scheduler_info(n_workers=-1).get("workers", {}))
    except TypeError:  # older distributed: no n_workers
        return len(client.scheduler_info().get("workers", {}))


def run_on_cluster(
    client,
    manifest: Manifest,
    pending: list[Job],
    out: Path,
    finished,
    *,
    worker_timeout: float = WORKER_TIMEOUT_S,
    address: str = "the scheduler",
) -> None:
    """One task per job; ``finished(result)`` per job as each ends. A worker
    lost mid-job: the scheduler runs its task again on another worker (or on
    the next one to join); no worker at all for ``worker_timeout`` [s], or
    the scheduler gone: :class:`ClusterError`."""
    with _quiet_distributed():
        _run_on_cluster(client, manifest, pending, out, finished, worker_timeout, address)


def _run_on_cluster(client, manifest, pending, out, finished, worker_timeout, address) -> None:
    from . import cluster as this

    def lost(why: str, left: int) -> ClusterError:
        return ClusterError(
            f"--scheduler {address}: {why}; {left} of {len(pending)} jobs not done "
            "(pending in summary.json: run the batch again to resume them)"
        )

    try:
        client.register_plugin(this.VariantPlugin(manifest.variant), name="localillum-variant")
    except Exception as e:  # noqa: BLE001 - the scheduler went away
        raise lost(f"the scheduler is gone ({type(e).__name__})", len(pending)) from None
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
    waiting = set(futures)
    last_worker = time.monotonic()
    while waiting:
        done = [f for f in futures if f in waiting and f.done()]  # in submission order
        for fut in done:
            result = _result(fut, futures[fut])
            if result is not None:  # None: its result was on a worker now lost
                waiting.discard(fut)
                finished(result)
        if not waiting:
            break
        if not done:
            time.sleep(POLL_S)
        if client.status not in ("running", "connecting"):
            raise lost("the connection to the scheduler is lost", len(waiting))
        try:
            n = _workers(client)
        except Exception as e:  # noqa: BLE001 - the scheduler went away
            raise lost(f"the scheduler is gone ({type(e).__name__})", len(waiting)) from None
        now = time.monotonic()
        if n:
            last_worker = now
        elif now - last_worker > worker_timeout:
            raise lost(f"no Dask worker for {worker_timeout:g} s (--worker-timeout)", len(waiting))


def _result(fut, job: Job) -> dict | None:
    """A finished task's result; a task that failed on the cluster (its
    workers died: KilledWorker) is a failed job with the reason. None when
    the result cannot be gathered within :data:`POLL_S`: the worker that held
    it is gone and the scheduler runs the task again (``fut.result()`` with
    no timeout waits for that run, forever when no worker is left, so the
    batch would never reach its ``--worker-timeout``)."""
    try:
        return fut.result(timeout=POLL_S)
    except TimeoutError:  # distributed.TimeoutError is the builtin
        return None
    except Exception as e:  # noqa: BLE001 - a worker died or the task was lost
        msg = " ".join(str(e).split())[:300]
        return {
            "id": job.id,
            "status": "failed",
            "error": f"internal error: {type(e).__name__}: {msg}",
            "bad_input": False,
            "metrics": {},
            "time_s": None,
            "worker": None,
        }
