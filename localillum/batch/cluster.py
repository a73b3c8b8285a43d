"""Dask distributed: one task per pending job, the variant set once per worker."""

from __future__ import annotations

import uuid
from dataclasses import asdict
from pathlib import Path

from ..errors import BadInputError
from .jobs import ensure_variant, run_job
from .manifest import Job, Manifest

__all__ = ["SCHEDULER_TIMEOUT_S", "connect", "run_on_cluster"]

#: seconds to wait for a Dask scheduler
SCHEDULER_TIMEOUT_S = 10.0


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
        return Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        raise BadInputError(f"--scheduler {address}: cannot connect ({msg[:300]})") from None


def run_on_cluster(client, manifest: Manifest, pending: list[Job], out: Path, finished) -> None:
    from distributed import as_completed

    from . import cluster as this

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
