"""Benchmark probes that run in a child process (``python -m
localillum.bench.probes PROBE SPEC``): compile times from scratch, peak
memory, scene loads per command, process start-up, the CUDA run. The parent
reads the child's JSON and peak RSS."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ._common import _proc_kib, _sync, _synthetic_points, bench_scene


def child(probe: str, spec: dict, *, no_disk_cache: bool = False) -> tuple[dict, int]:
    """Run ``python -m localillum.bench.probes PROBE SPEC``; its JSON and peak RSS [B].

    The peak RSS is the child's own (``os.wait4``), so the parent's memory
    does not count.
    """
    env = dict(os.environ)
    pkg_root = str(Path(__file__).resolve().parent.parent.parent)
    env["PYTHONPATH"] = pkg_root + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "localillum.bench.probes", probe, json.dumps(spec)]
    with tempfile.TemporaryDirectory(prefix="localillum-bench-") as tmp:
        if no_disk_cache:  # a path that cannot be a folder: Dr.Jit turns its disk cache off
            blocker = Path(tmp) / "file"
            blocker.write_text("")
            env["DRJIT_CACHE_DIR"] = str(blocker / "cache")
        with open(Path(tmp) / "stderr.txt", "w+") as err:
            p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, env=env, text=True)
            out = p.stdout.read()
            p.stdout.close()
            _, status, usage = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
            err.seek(0)
            err_text = err.read()
    if p.returncode != 0:
        tail = " ".join(err_text.strip().splitlines()[-3:])[:400]
        raise RuntimeError(f"bench probe {probe!r} failed (status {p.returncode}): {tail}")
    data = json.loads(out.strip().splitlines()[-1])
    return data, int(usage.ru_maxrss) * 1024  # Linux: kB


def _probe_compile(spec: dict) -> dict:
    """Compile times from scratch (caches flushed, disk cache off) per light count."""
    import drjit as dr

    from ..renderer import RenderConfig, render
    from ..scene.loader import load_scene
    from ..shading.model import pack_lights, shade
    from .synthetic import synthetic_lights

    pts, _ = _synthetic_points(64, 64)
    rows = []

    def compiled(fn):
        dr.flush_kernel_cache()
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
            dr.kernel_history()
            t0 = time.perf_counter()
            _sync(fn())
            cold = time.perf_counter() - t0
            hist = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
        return {
            "compile_s": sum(k.get("backend_time", 0.0) for k in hist) / 1e3,
            "codegen_s": sum(k.get("codegen_time", 0.0) for k in hist) / 1e3,
            "cold_s": cold,
            "kernels": len(hist),
            "ops": int(sum(k.get("operation_count", 0) for k in hist)),
            "disk_cache_hits": int(sum(bool(k.get("cache_disk", False)) for k in hist)),
        }

    for task in spec["tasks"]:
        packed = pack_lights(synthetic_lights(task["lights"]))
        r = compiled(lambda packed=packed, s=task["light_loop"]: shade(pts, packed, light_loop=s))
        rows.append({**task, **r})
    frames = []
    if spec.get("frame"):
        loaded = load_scene(bench_scene(tuple(spec["frame"])))
        for shadows in (False, True):

            def frame(s=shadows):
                render(loaded, RenderConfig(shadows=s))

            frames.append({"shadows": shadows, **compiled(frame)})
    return {"rows": rows, "frame": frames}


def _probe_memory(spec: dict) -> dict:
    """One render of :func:`bench_scene` at ``spec["size"]`` (this process only)."""
    import resource

    from ..renderer import RenderConfig, render
    from ..scene.loader import load_scene

    w, h = spec["size"]
    loaded = load_scene(bench_scene((w, h)))
    t0 = time.perf_counter()
    out = render(loaded, RenderConfig(shadows=True))
    elapsed = time.perf_counter() - t0
    hwm = _proc_kib("/proc/self/status", "VmHWM:") * 1024
    return {
        "size": [w, h],
        "time_s": elapsed,
        "timings": out.timings,
        "tiling": out.tiling,
        "vm_hwm_bytes": hwm,
        "ru_maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    }


def _probe_loads(spec: dict) -> dict:
    """Run one CLI command (``spec["argv"]``) in this process; its exit
    status, time and :mod:`localillum.counters` (scene loads, traces)."""
    import contextlib
    import io

    from .. import counters
    from ..commands import main

    counters.reset()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # stdout carries the JSON
        status = main(spec["argv"])
    return {"status": status, "counts": counters.counts(), "time_s": time.perf_counter() - t0}


def _probe_startup(spec: dict) -> dict:
    """What a ``localillum`` process does before its command: import the
    commands and set the variant (done by :func:`run_probe`)."""
    from .. import commands  # noqa: F401

    return {}


def run_probe(probe: str, spec: dict) -> int:
    """Run one probe in this process and print its JSON on stdout."""
    from ..variant import set_variant
    from . import BENCH_CONFIGS, run_bench

    set_variant(spec.get("variant"))
    if probe == "compile":
        data = _probe_compile(spec)
    elif probe == "memory":
        data = _probe_memory(spec)
    elif probe == "loads":
        data = _probe_loads(spec)
    elif probe == "startup":
        data = _probe_startup(spec)
    elif probe == "bench":  # the CUDA run: every section but the probes
        data = run_bench(BENCH_CONFIGS[spec["mode"]], spec["variant"], subprocesses=False)
    else:
        raise SystemExit(f"unknown bench probe {probe!r}")
    sys.stdout.write(json.dumps(data, default=json_default) + "\n")
    return 0


def json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    return str(x)


if __name__ == "__main__":  # pragma: no cover - the child process of ``child``
    import localillum  # noqa: F401  (libLLVM before drjit)

    sys.exit(run_probe(sys.argv[1], json.loads(sys.argv[2])))
