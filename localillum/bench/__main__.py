"""``python -m localillum.bench PROBE SPEC``: one benchmark probe in this
(child) process, its JSON on stdout (:func:`localillum.bench.probes.child`
starts it and reads the JSON and the peak RSS).

Probes: ``compile`` (compile times from scratch), ``memory`` (one render's
peak memory) and ``bench`` (the CUDA run: every section but the probes).
"""

from __future__ import annotations

import json
import sys


def run_probe(probe: str, spec: dict) -> int:
    """Run one probe in this process and print its JSON on stdout."""
    from ..variant import set_variant
    from . import BENCH_CONFIGS, run_bench
    from .probes import _probe_compile, _probe_memory, json_default

    set_variant(spec.get("variant"))
    if probe == "compile":
        data = _probe_compile(spec)
    elif probe == "memory":
        data = _probe_memory(spec)
    elif probe == "bench":
        data = run_bench(BENCH_CONFIGS[spec["mode"]], spec["variant"], subprocesses=False)
    else:
        raise SystemExit(f"unknown bench probe {probe!r}")
    sys.stdout.write(json.dumps(data, default=json_default) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover - the child process of ``probes.child``
    import localillum  # noqa: F401  (libLLVM before drjit)

    sys.exit(run_probe(sys.argv[1], json.loads(sys.argv[2])))
