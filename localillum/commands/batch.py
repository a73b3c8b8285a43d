"""``localillum batch``: the command line of :mod:`localillum.batch`."""

from __future__ import annotations

import argparse
import sys

from ..errors import BadInputError

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``batch`` command to the CLI's subparsers."""
    p = subparsers.add_parser(
        "batch",
        help="render / validate scenes × configurations from a TOML manifest",
        description="Run every job of a TOML manifest (scenes × configurations), in this "
        "process or on a Dask cluster; complete, valid outputs are kept (resume). Exit 0 "
        "when every job is done, 1 when one failed, 2 on bad input.",
    )
    p.add_argument("manifest", metavar="MANIFEST.toml", help="the batch manifest")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="Dask scheduler (tcp://HOST:PORT) [none: run in this process]",
    )
    p.add_argument(
        "--worker-timeout",
        metavar="S",
        type=_seconds,
        default=None,
        help="with --scheduler: how long to wait while the cluster has no worker before "
        "failing (jobs not done stay pending; a rerun resumes them) [60]",
    )
    from .arguments import add_memory_arg, add_variant_arg

    add_variant_arg(p)
    add_memory_arg(p)
    return p


def _seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--worker-timeout {text!r} is not a number") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"--worker-timeout {text} must be > 0 and finite")
    return v


def run(args) -> int:
    """The ``batch`` command: 0 all jobs done, 2 bad input, 1 a job failed."""
    from ..batch import check_output_dir, load_manifest, run_batch
    from ..progress import enabled, write
    from .arguments import apply_memory_arg

    max_memory = apply_memory_arg(args)
    if args.scheduler is None:  # the jobs run in this process
        from ..batch.jobs import retain_freed_memory

        retain_freed_memory()
    manifest = load_manifest(args.manifest, variant=args.variant)
    check_output_dir(args.output)
    if args.worker_timeout is not None and args.scheduler is None:
        raise BadInputError("--worker-timeout applies only with --scheduler")
    n, finished = len(manifest.jobs), []

    def named(result: dict) -> None:  # one line per job above the bar, on a terminal
        finished.append(result["id"])
        if enabled():
            t = result.get("time_s")
            took = f" in {t:.2f} s" if isinstance(t, (int, float)) else ""
            write(f"batch [{len(finished)}/{n}] {result['id']}: {result['status']}{took}")

    result = run_batch(
        manifest,
        args.output,
        scheduler=args.scheduler,
        on_progress=named,
        max_memory=max_memory,
        worker_timeout=args.worker_timeout,
    )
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
