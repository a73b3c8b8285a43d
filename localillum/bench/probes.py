"""Benchmark probes that run in a child process: compile times from scratch,
peak memory and the CUDA run (``python -m localillum.bench PROBE SPEC``, see
:mod:`localillum.bench.__main__`), and the command line itself (``python -m
localillum ARGV``: scene loads per command, process start-up). The parent
reads the child's JSON and peak RSS.

The bench never imports :mod:`localillum.commands`: the command line is the
floor above it (``localillum bench`` runs the bench), so a command is run as
a child process, as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .measure import _proc_kib, _sync, _synthetic_points, bench_scene

#: Python code of the start-up probe: what a ``localillum`` process does
#: before its command (import the command line, set the variant ``argv[1]``)
STARTUP_CODE = (
    "import sys, localillum.commands, localillum.variant as v; v.set_variant(sys.argv[1])"
)


#: this checkout's root: the children's working folder (``python -m`` and
#: ``python -c`` put the working folder first on ``sys.path``, so started
#: elsewhere they could import another checkout's localillum)
CHECKOUT = str(Path(__file__).resolve().parent.parent.parent)


def python_env() -> dict:
    """The environment of a child process: this checkout first on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["PYTHONPATH"] = CHECKOUT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def wall_time(cmd: list[str], env: dict) -> float:
    """Wall time [s] of ``cmd``, a child process started in :data:`CHECKOUT`
    (a failure is an error of the bench)."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=CHECKOUT)
    t = time.perf_counter() - t0
    if p.returncode != 0:
        tail = " ".join(p.stderr.strip().splitlines()[-2:])[:300]
        raise RuntimeError(f"bench: {' '.join(cmd[1:5])} failed ({p.returncode}): {tail}")
    return t


def _run_child(cmd: list[str], env: dict, tmp: str) -> tuple[int, str, str, int]:
    """Run ``cmd``: its exit status, stdout, stderr and peak RSS [B].

    The peak RSS is the child's own (``os.wait4``), so the parent's memory
    does not count.
    """
    with open(Path(tmp) / "stderr.txt", "w+") as err:
        p = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=err, env=env, text=True, cwd=CHECKOUT
        )
        out = p.stdout.read()
        p.stdout.close()
        _, status, usage = os.wait4(p.pid, 0)
        err.seek(0)
        err_text = err.read()
    return os.waitstatus_to_exitcode(status), out, err_text, int(usage.ru_maxrss) * 1024  # kB


def _tail(text: str) -> str:
    return " ".join(text.strip().splitlines()[-3:])[:400]


def child(probe: str, spec: dict, *, no_disk_cache: bool = False) -> tuple[dict, int]:
    """Run ``python -m localillum.bench PROBE SPEC``; its JSON and peak RSS [B]."""
    env = python_env()
    cmd = [sys.executable, "-m", "localillum.bench", probe, json.dumps(spec)]
    with tempfile.TemporaryDirectory(prefix="localillum-bench-") as tmp:
        if no_disk_cache:  # a path that cannot be a folder: Dr.Jit turns its disk cache off
            blocker = Path(tmp) / "file"
            blocker.write_text("")
            env["DRJIT_CACHE_DIR"] = str(blocker / "cache")
        status, out, err, maxrss = _run_child(cmd, env, tmp)
    if status != 0:
        raise RuntimeError(f"bench probe {probe!r} failed (status {status}): {_tail(err)}")
    return json.loads(out.strip().splitlines()[-1]), maxrss


def cli(argv: list[str]) -> tuple[dict, int]:
    """Run ``python -m localillum ARGV`` in a child process.

    Returns its ``{"status", "counts", "time_s"}`` (exit status,
    :mod:`localillum.counters` and the command's own time, written by
    ``python -m localillum`` to ``LOCALILLUM_COUNTS_FILE``) and its peak RSS [B].
    A command that fails is data (its status), not an error of the bench.
    """
    env = python_env()
    with tempfile.TemporaryDirectory(prefix="localillum-bench-") as tmp:
        counts_file = Path(tmp) / "counts.json"
        env["LOCALILLUM_COUNTS_FILE"] = str(counts_file)
        status, _, err, maxrss = _run_child([sys.executable, "-m", "localillum", *argv], env, tmp)
        if not counts_file.exists():
            raise RuntimeError(f"bench: localillum {argv[0]} did not run ({status}): {_tail(err)}")
        data = json.loads(counts_file.read_text())
    return {"status": status, **data}, maxrss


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


def json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    return str(x)
