"""``localillum bench``: how fast the local model is, measured in one run.

A benchmark, not a test: it measures on this machine, prints a table and
writes JSON (``-o BENCH.json``); it never fails on a slow result. Sections:

- **kernel**: :func:`~localillum.shading.model.shade` alone on a fixed
  synthetic G-buffer (1 MP; 1, 8, 64, 512 lights) against the NumPy oracle
  (:func:`localillum.oracle.shade_points`), warm; JIT compile time apart.
- **light loops**: unrolled Python loop against the Dr.Jit symbolic loop per
  light count (warm time, compile time): the measurement behind
  :data:`~localillum.shading.model.UNROLL_MAX`.
- **specialization**: a kernel built for what the scene needs against a
  generic one (specular code, per-lane lobe select, both spot falloffs,
  ambient code, shadow rays); same values, different speed.
- **frame**: G-buffer trace + shade at 1 MP with 4 delta lights, shadows on
  and off, against Mitsuba ``direct`` one emitter at a time (the
  equal-quality baseline, docs/design.md §3) and a single noisy all-lights 1-spp
  ``direct`` pass.
- **scaling**: time per pixel·light from 256² to 2048² pixels and 1 to 512
  lights; compile time against the light count (a subprocess with Dr.Jit's
  disk cache off, so every kernel is compiled from scratch).
- **memory**: peak RSS of a 3840×2160 render (a subprocess) against the
  tile planner's estimate, and a 16384×16384 render under an 8 GiB limit
  (refused before rendering, or rendered in tiles).
- **spp ladder**, **sweep**, **loads**, **exr** (:mod:`localillum.bench.pipeline`):
  ``render()`` vs Mitsuba ``direct`` at 1, 4, 16, 64 spp with the film
  filter; a 12-job sweep in one batch vs 12 single-job batches; scene loads
  per command; read-back and EXR write per megapixel and compression.
- **process**, **batch process**, **start-up** (:mod:`localillum.bench.process`):
  whole ``localillum render`` / ``batch`` processes against plain-Mitsuba
  processes, net of an 8×8 run; a sweep in one batch process against as many
  render processes; the stages of a process up to its first pixel.
- **cuda**: the same on ``cuda_ad_rgb`` when a GPU is present (skipped with
  a note otherwise; no section needs one).

Timings are the median of ``runs`` (>= 5) warm runs, candidates measured
round-robin so they share the machine's noise, with ``dr.sync_thread()``
before the clock stops; every ratio is against a baseline of the same run.
"""

from __future__ import annotations

import math
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .config import BENCH_CONFIGS, TARGETS, BenchConfig
from .measure import _proc_kib
from .pipeline import _exr_section, _loads_section, _spp_ladder_section, _sweep_section
from .process import _batch_process_section, _process_section, _startup_section
from .report import format_report
from .scale import scale_section
from .sections import (
    _compile_section,
    _cuda_section,
    _frame_section,
    _kernel_rows,
    _light_loop_rows,
    _memory_section,
    _scaling_rows,
    _small_frame_section,
    _specialization_rows,
)

__all__ = ["BenchConfig", "BENCH_CONFIGS", "TARGETS", "run_bench", "format_report"]


def _machine() -> dict:
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from .. import LIBLLVM_PATH, __version__

    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = _proc_kib("/proc/meminfo", "MemTotal:") * 1024 or None
    return {
        "localillum_version": __version__,
        "mitsuba_version": mi.__version__,
        "drjit_version": dr.__version__,
        "numpy_version": np.__version__,
        "python": platform.python_version(),
        "machine": {
            "cpu_count": os.cpu_count(),
            "cpu": cpu,
            "platform": platform.platform(),
            "memory_bytes": mem,
            "libllvm": LIBLLVM_PATH,
            "load_average_start": list(os.getloadavg()),
        },
    }


def _target(key: str, measured: float | None, note: str = "") -> dict:
    desc, op, thr = next((d, o, t) for k, d, o, t in TARGETS if k == key)
    ok = None
    if measured is not None and math.isfinite(measured):
        ok = measured >= thr if op == ">=" else measured <= thr
    return {
        "key": key,
        "target": f"{desc} {op} {thr:g}",
        "threshold": thr,
        "comparison": op,
        "measured": measured,
        "pass": ok,
        "note": note,
    }


def _targets(report: dict, cfg: BenchConfig) -> list[dict]:
    out = []
    k8 = next((r for r in report["kernel"] if r["lights"] == 8), None)
    full_kernel = cfg.kernel_size == (1024, 1024)
    out.append(
        _target(
            "kernel_vs_numpy_8",
            k8["speedup_vs_numpy"] if k8 and "speedup_vs_numpy" in k8 else None,
            "" if full_kernel else f"measured at {cfg.kernel_size[0]}x{cfg.kernel_size[1]}",
        )
    )
    fr = report.get("frame")
    note = "trace + shade (device image) vs mi.render sum (device image)"
    if fr:
        r = fr["ratios"]
        size = "" if cfg.frame_size == (1024, 1024) else f"; at {fr['resolution']}"
        out.append(_target("frame_noshadow_vs_equal", r["noshadow_vs_equal"], note + size))
        out.append(_target("frame_shadow_vs_equal", r["shadow_vs_equal"], note + size))
        out.append(_target("frame_shadow_vs_single", r["shadow_over_single"], note + size))
        out.append(
            _target("frame_noise_free", fr["accuracy"]["local_vs_equal_max_rel"], "floor 1e-3")
        )
    rows = [r for r in report["kernel"] if 64 <= r["lights"] <= 512]
    if len(rows) >= 2:
        ns = [r["ns_per_pixel_light"] for r in rows]
        out.append(
            _target(
                "pixel_light_64_512",
                max(ns) / min(ns),
                f"lights {[r['lights'] for r in rows]} at {cfg.kernel_size}",
            )
        )
    comp = report.get("compile")
    if comp:
        auto = {r["lights"]: r["compile_s"] for r in comp["rows"] if r["light_loop"] == "auto"}
        if 8 in auto and 512 in auto:
            out.append(
                _target(
                    "compile_512_vs_8",
                    auto[512] / max(auto[8], 1e-9),
                    f"{auto[512]:.3f} s vs {auto[8]:.3f} s, from scratch",
                )
            )
    lad = report.get("spp_ladder")
    if lad:
        row = next((r for r in lad["rows"] if r["spp"] == 16), None)
        size = "" if tuple(lad["resolution"]) == (1024, 768) else f"at {lad['resolution']}"
        out.append(_target("spp16_vs_mitsuba", row["speedup"] if row else None, size or "1024x768"))
        for spp in (1, 16):
            row = next((r for r in lad["rows"] if r["spp"] == spp), None)
            out.append(
                _target(
                    f"render_over_rays_{spp}spp",
                    row["local_over_rays"] if row else None,
                    size or "1024x768",
                )
            )
    sw = report.get("sweep")
    if sw:
        out.append(
            _target(
                "sweep_gain",
                sw["gain_cold"] if sw["jobs"] == 12 else None,
                f"{sw['jobs']} jobs at {sw['resolution']}; warm {sw['gain_warm']:.2f}x",
            )
        )
    pr = report.get("process")
    if pr:
        w, h = pr["resolution"]
        out.append(
            _target(
                "process_render_vs_mitsuba_equal",
                pr["ratios"]["mitsuba_equal_over_local"] if pr["spp"] == 16 else None,
                f"{w}x{h}, {pr['spp']} spp, median of {pr['runs']}",
            )
        )
    bp = report.get("batch_process")
    if bp:
        w, h = bp["resolution"]
        note = f"{bp['jobs']} jobs at {w}x{h}, median of {bp['runs']}"
        full = bp["jobs"] == 12
        out.append(_target("process_sweep_gain", bp["gain"] if full else None, note))
        out.append(
            _target("process_sweep_marginal", bp["marginal_over_single"] if full else None, note)
        )
    sf = report.get("small_frame")
    if sf:
        out.append(
            _target("small_frame_vs_direct4", sf["local_vs_direct_4spp"], "bench scene at 48x48")
        )
    loads = report.get("loads")
    if loads:
        worst = max(loads, key=lambda r: r["loads_per_scene"])
        out.append(_target("loads_per_scene", worst["loads_per_scene"], worst["command"]))
    mem = report.get("memory")
    if mem:
        ok_size = tuple(mem["size"]) == (3840, 2160)
        out.append(
            _target(
                "rss_4k_gb",
                mem["peak_rss_gb"] if ok_size else None,
                f"{mem['peak_rss_bytes'] / 2**30:.2f} GiB" if ok_size else "not at 3840x2160",
            )
        )
    return out


def run_bench(cfg: BenchConfig, variant: str | None = None, *, subprocesses: bool = True) -> dict:
    """Run every section of ``cfg`` under the active (or given) variant; the report dict."""
    import mitsuba as mi

    from ..progress import progress
    from ..variant import set_variant

    variant = set_variant(variant) if variant else (mi.variant() or set_variant(None))
    n_steps = (
        len(cfg.kernel_lights)
        + len(cfg.loop_lights)
        + 5
        + 2
        + len(cfg.scaling_sizes) * len(cfg.scaling_lights)
        + 2
        + len(cfg.ladder_spp)
        + 2
        + 5
        + 4
        + len(cfg.load_commands)
        + 1
        + 3  # process, batch process, start-up
        + 3  # EXR layer sets
        + 7  # scale_section
    )
    bar = progress(total=n_steps, desc=f"bench ({cfg.mode})")

    def step(name: str):
        bar.set_postfix_str(name)
        bar.update(1)

    t_start = time.perf_counter()
    report: dict[str, Any] = {**_machine(), "variant": variant, "mode": cfg.mode}
    report["settings"] = asdict(cfg)
    try:
        report["kernel"] = _kernel_rows(
            cfg, cfg.kernel_size, cfg.kernel_lights, oracle=True, step=step
        )
        report["light_loops"] = _light_loop_rows(cfg, step)
        report["specialization"] = _specialization_rows(cfg, step)
        report["frame"] = _frame_section(cfg, step)
        report["small_frame"] = _small_frame_section(cfg, step)
        report["scaling"] = {"pixel_light": _scaling_rows(cfg, report["kernel"], step)}
        report["spp_ladder"] = _spp_ladder_section(cfg, step)
        report["exr"] = _exr_section(cfg, step)
        report["scale"] = scale_section(cfg, step)  # lights: load and per-emitter references
        if subprocesses:
            report["sweep"] = _sweep_section(cfg, variant, step)
            report["loads"] = _loads_section(cfg, variant, step)
            report["compile"] = _compile_section(cfg, variant, step)
            report["scaling"]["compile"] = [
                r for r in report["compile"]["rows"] if r["light_loop"] == "auto"
            ]
            report["memory"] = _memory_section(cfg, variant, step)
            report["process"] = _process_section(cfg, variant, step)
            report["batch_process"] = _batch_process_section(cfg, variant, step)
            report["startup"] = _startup_section(cfg, variant, step)
            report["cuda"] = _cuda_section(cfg, variant)
    finally:
        bar.close()
    from ..shading import model

    report["light_loop_policy"] = {
        "unroll_max": model.UNROLL_MAX,
        "loop_chunk": model.LOOP_CHUNK,
        "loop_chunk_shadowed": model.LOOP_CHUNK_SHADOWED,
    }
    report["targets"] = _targets(report, cfg)
    report["machine"]["load_average_end"] = list(os.getloadavg())
    report["elapsed_s"] = time.perf_counter() - t_start
    return report
