"""Bench sections of the render pipeline: the spp ladder against Mitsuba,
the sweep gain of a batch, load counts per command, read-back and EXR write.

- **spp ladder**: ``render()`` (read-back included) against Mitsuba
  ``direct`` one emitter at a time at the same spp, both with the scene's
  Gaussian film filter and shadows, at 1, 4, 16, 64 spp.
- **sweep**: a 12-job exponent sweep of one scene in one batch
  (:func:`localillum.batch.run_batch` in this process) against the 12 jobs as
  single-job batches, each ``localillum batch`` in a fresh process, net of
  process start-up (a process that imports localillum and sets the variant,
  timed alongside); and the share of the primary-ray trace in a multi-sample
  frame (why ``render_iter`` traces once only at 1 spp).
- **loads**: how many times each command loads and traces a scene
  (:mod:`localillum.counters`, a fresh process per command).
- **exr**: read-back and ``write_exr`` per megapixel for every compression
  (time and size), and the read time.
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from .config import BenchConfig
from .measure import _measure, _stats, bench_scene
from .probes import STARTUP_CODE, cli, python_env, wall_time

#: Mitsuba ``direct`` as the references use it (docs/design.md §3)
_DIRECT = {"type": "direct", "hide_emitters": True, "emitter_samples": 1, "bsdf_samples": 1}


def ladder_scene(resolution: tuple[int, int]) -> dict:
    """:func:`bench_scene` with Mitsuba's default film filter (``gaussian``)
    and an ``independent`` sampler (Mitsuba renders any spp, not squares)."""
    d = bench_scene(resolution)
    d["sensor"]["film"]["rfilter"] = {"type": "gaussian"}
    d["sensor"]["sampler"] = {"type": "independent", "sample_count": 1}
    return d


def _spp_ladder_section(cfg: BenchConfig, step) -> dict:
    """Local render vs Mitsuba ``direct`` one emitter at a time, same spp."""
    import mitsuba as mi
    import numpy as np

    from .. import renderer as R
    from ..scene.loader import load_scene
    from ..scene.source import instantiate

    w, h = cfg.ladder_size
    loaded = load_scene(ladder_scene((w, h)))
    integrator = mi.load_dict(_DIRECT)
    per_emitter = [
        instantiate(loaded.source, loaded.source.with_only_emitter(k)) for k in loaded.emitter_keys
    ]
    rows = []
    images = {}
    for spp in cfg.ladder_spp:
        step(f"spp ladder {w}x{h}: {spp} spp")
        rc = R.RenderConfig(spp=spp, shadows=True)

        def local(rc=rc, spp=spp):
            out = R.render(loaded, rc)
            images[("local", spp)] = out.beauty
            t = out.timings
            return {
                "kernel_s": t["prepare_s"] + t["kernel_s"],
                "readback_s": t["readback_s"],
                "launches": float(out.tiling["launches"]),
            }

        def mitsuba(spp=spp):
            img = None
            for j, s in enumerate(per_emitter):
                x = mi.render(s, integrator=integrator, spp=spp, seed=7919 * j)
                img = x if img is None else img + x
            images[("mitsuba", spp)] = img
            return img

        rays = _rays_only(loaded, spp)
        m = _measure({"local": local, "mitsuba": mitsuba, "rays": rays}, cfg.ladder_runs)
        lo, mt = m["local"], m["mitsuba"]
        rows.append(
            {
                "spp": spp,
                "local_s": lo["median_s"],
                "local_cold_s": lo["cold_s"],
                "local_kernel_s": lo["kernel_s"]["median_s"],
                "local_readback_s": lo["readback_s"]["median_s"],
                "local_launches": int(lo["launches"]["median_s"]),
                "mitsuba_s": mt["median_s"],
                "mitsuba_cold_s": mt["cold_s"],
                "speedup": mt["median_s"] / lo["median_s"],
                "rays_s": m["rays"]["median_s"],
                "local_over_rays": lo["median_s"] / m["rays"]["median_s"],
                "speedup_cold": mt["cold_s"] / lo["cold_s"],
                "local_ns_per_pixel_sample": lo["median_s"] / (w * h * spp) * 1e9,
                "local_times_s": lo["times_s"],
                "mitsuba_times_s": mt["times_s"],
            }
        )
    top = max(cfg.ladder_spp)
    a = np.asarray(images[("local", top)], np.float64)
    b = np.asarray(images[("mitsuba", top)], np.float64)[..., :3]
    t1 = next(r for r in rows if r["spp"] == min(cfg.ladder_spp))
    return {
        "resolution": [w, h],
        "lights": len(loaded.lights()),
        "film_filter": "gaussian",
        "rows": rows,
        # both estimate the same filtered image: their means agree to noise
        "mean_rel_diff_at_top_spp": float(abs(a.mean() - b.mean()) / max(b.mean(), 1e-30)),
        "time_per_spp_vs_1spp": {
            str(r["spp"]): r["local_s"] / (t1["local_s"] * r["spp"] / t1["spp"]) for r in rows
        },
    }


def _rays_only(loaded, spp: int):
    """The rays of a local frame alone: per sample the primary ray (film
    sample, ``ray_intersect``, surface interaction) and one ``ray_test`` per
    light, as :func:`~localillum.renderer.occlusion.visibility` casts them
    (every valid lane; no shading, no layers, no read-back) — the floor a
    ``render()`` at ``spp`` cannot go under."""
    import drjit as dr
    import mitsuba as mi

    from .. import renderer as R
    from ..gbuffer import make_frame, trace
    from ..renderer.occlusion import lane_rng, visibility
    from ..shading.model import light_sample

    cfg = R.RenderConfig(spp=spp, shadows=True)
    frame = make_frame(loaded, None, spp, 0)
    lights = R._packed_lights(loaded, cfg)
    lookup = R._lookup(loaded)
    groups = list(lights.groups())

    def sample(pixel, rng):
        h = trace(loaded.mi_scene, frame, pixel, lookup, rng if spp > 1 else None)
        vis = visibility(loaded.mi_scene, h.si, lights, h.valid)
        hits = dr.select(h.valid, 1.0, 0.0)
        for kind, count in groups:
            for i in range(count):
                l, d, _, _ = light_sample(lights, kind, mi.UInt32(i), h.si.p)
                hits += dr.select(vis(kind, i, l, d, h.valid), 1.0, 0.0)
        return h.weight * hits

    def run():
        pixel = dr.arange(mi.UInt32, frame.pixels)
        if spp == 1:
            return sample(pixel, None)

        def body(s, rng, acc):
            return s + 1, rng, acc + sample(pixel, rng)

        state = (
            dr.zeros(mi.UInt32, frame.pixels),
            lane_rng(0, pixel),
            dr.zeros(mi.Float, frame.pixels),
        )
        return dr.while_loop(state, lambda s, *_: s < spp, body)[2]

    return run


def _exponents(n: int) -> list[float]:
    """``n`` Blinn-Phong exponents from 2 to 1024, log-spaced."""
    return [round(2.0 ** (1 + 9 * k / max(n - 1, 1)), 3) for k in range(n)]


def _manifest(scene: str, resolution: tuple[int, int], exponents: list[float]) -> str:
    values = ", ".join(repr(e) for e in exponents)
    return (
        f'[[render]]\nscene = "{scene}"\nresolution = "{resolution[0]}x{resolution[1]}"\n'
        f"exponent = [{values}]\n"
    )


def _sweep_section(cfg: BenchConfig, variant: str, step) -> dict:
    """One batch of ``sweep_jobs`` exponents vs as many single-job batches."""
    import drjit as dr

    from .. import counters
    from ..batch import jobs as batch_jobs
    from ..batch import load_manifest, run_batch

    scene, size, n = "builtin:three-spheres", cfg.sweep_size, cfg.sweep_jobs
    exps = _exponents(n)
    env = python_env()
    out: dict = {"scene": scene, "resolution": list(size), "jobs": n, "exponents": exps}
    with tempfile.TemporaryDirectory(prefix="localillum-sweep-") as tmp:
        t = Path(tmp)
        sweep = t / "sweep.toml"
        sweep.write_text(_manifest(scene, size, exps))
        py = sys.executable
        startup_cmd = [py, "-c", STARTUP_CODE, variant]
        singles, startups, times = [], [], {}

        def single(k: int, e: float) -> None:
            m = t / f"single{k}.toml"
            m.write_text(_manifest(scene, size, [e]))
            cmd = [py, "-m", "localillum", "batch", str(m), "-o", str(t / f"single{k}")]
            singles.append(wall_time([*cmd, "--variant", variant], env))
            startups.append(wall_time(startup_cmd, env))  # interleaved: the same load

        def batch(label: str) -> None:
            step(f"sweep: {n} jobs in one batch ({label})")
            if label == "cold":  # the batch loads its scene, its kernels from disk
                batch_jobs._SCENES.clear()
                dr.flush_kernel_cache()
            counters.reset()
            t0 = time.perf_counter()
            res = run_batch(load_manifest(sweep, variant=variant), t / f"sweep-{label}")
            times[label] = time.perf_counter() - t0
            if res.counts["done"] != n:
                raise RuntimeError(f"bench sweep: {res.counts} (expected {n} done)")
            if label == "cold":
                out["counts"] = counters.counts()
                out["per_job_s"] = [r["time_s"] for r in res.jobs]

        # singles and batches alternate (half the singles, the cold batch, the
        # other half, the warm batch) so a drifting machine load hits both
        load = [os.getloadavg()[0]]
        half = (n + 1) // 2
        step(f"sweep: {n} single-job batches (fresh processes)")
        for k in range(half):
            single(k, exps[k])
        batch("cold")
        load.append(os.getloadavg()[0])
        for k in range(half, n):
            single(k, exps[k])
        batch("warm")
        load.append(os.getloadavg()[0])
        out["load_average"] = load
    start = statistics.median(startups)
    net = sum(max(s - start, 0.0) for s in singles)
    out.update(
        sweep_cold_s=times["cold"],
        sweep_warm_s=times["warm"],
        singles=_stats(singles),
        singles_total_s=sum(singles),
        startup=_stats(startups),
        singles_net_s=net,
        gain_cold=net / times["cold"],
        gain_warm=net / times["warm"],
        method=(
            "sweep: localillum.batch.run_batch in this process (cold: scene cache and "
            "in-memory kernel cache cleared, kernels from Dr.Jit's disk cache as in a fresh "
            "process; warm: a second run); singles: `python -m localillum batch` per job in a "
            "fresh process, minus the median start-up of a process that imports localillum and "
            "sets the variant (timed after each single)"
        ),
    )
    out["trace_share"] = _trace_share(cfg, step)
    return out


def _trace_share(cfg: BenchConfig, step) -> dict:
    """Time of the primary rays alone (film sampling, intersection, surface
    interaction) against the whole frame, at the ladder's middle spp."""
    import drjit as dr
    import mitsuba as mi

    from .. import renderer as R
    from ..gbuffer import make_frame, trace
    from ..renderer.occlusion import lane_rng
    from ..scene.loader import load_scene

    spp = 16 if 16 in cfg.ladder_spp else max(cfg.ladder_spp)
    loaded = load_scene(ladder_scene(cfg.ladder_size))
    frame = make_frame(loaded, None, spp, 0)
    lookup = R._lookup(loaded)
    step(f"sweep: primary-ray share at {spp} spp")

    def primary():
        pixel = dr.arange(mi.UInt32, frame.pixels)

        def body(s, rng, acc):
            h = trace(loaded.mi_scene, frame, pixel, lookup, rng)
            si = h.si
            x = si.p.x + si.sh_frame.n.y + si.uv.x + dr.select(h.valid, 1.0, 0.0)
            return s + 1, rng, acc + h.weight * x

        state = (
            dr.zeros(mi.UInt32, frame.pixels),
            lane_rng(0, pixel),
            dr.zeros(mi.Float, frame.pixels),
        )
        return dr.while_loop(state, lambda s, *_: s < spp, body)[2]

    def full():
        R.render(loaded, R.RenderConfig(spp=spp))
        return {}

    m = _measure({"primary": primary, "frame": full}, cfg.ladder_runs)
    return {
        "spp": spp,
        "primary_s": m["primary"]["median_s"],
        "frame_s": m["frame"]["median_s"],
        "share": m["primary"]["median_s"] / m["frame"]["median_s"],
    }


#: the commands whose scene loads are counted, and their arguments (``{tmp}``
#: is a temporary folder)
LOAD_COMMANDS = {
    "render": ["render", "builtin:spheres", "--resolution", "64x48", "-o", "{tmp}/r.exr"],
    "render --model auto": [
        "render",
        "builtin:diffuse-sun",
        "--model",
        "auto",
        "--resolution",
        "48x48",
        "-o",
        "{tmp}/a.exr",
    ],
    "validate": ["validate", "builtin:shadowed-sphere", "--quick", "-o", "{tmp}/v"],
    "demo": ["demo", "-o", "{tmp}/d"],
    "batch": ["batch", "{tmp}/m.toml", "-o", "{tmp}/b"],
}
#: the batch of the load count: 2 scenes, 4 render jobs
LOAD_BATCH = """[defaults]
resolution = "32x24"
[[render]]
scene = "builtin:spheres"
exponent = [8, 64]
[[render]]
scene = "builtin:coarse-sphere"
shading = ["flat", "phong"]
"""
#: distinct scenes each command above loads
LOAD_SCENES = {"render": 1, "render --model auto": 1, "validate": 1, "demo": 1, "batch": 2}


def _loads_section(cfg: BenchConfig, variant: str, step) -> list[dict]:
    """Scene loads and traces per command, each in a fresh process."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="localillum-loads-") as tmp:
        (Path(tmp) / "m.toml").write_text(LOAD_BATCH)
        for name in cfg.load_commands:
            step(f"loads: {name}")
            argv = [a.format(tmp=tmp) for a in LOAD_COMMANDS[name]]
            data, _ = cli(argv + ["--variant", variant])
            c = data["counts"]
            rows.append(
                {
                    "command": name,
                    "argv": " ".join(LOAD_COMMANDS[name]),
                    "status": data["status"],
                    "scenes": LOAD_SCENES[name],
                    "load_scene": c.get("load_scene", 0),
                    "trace": c.get("trace", 0),
                    "loads_per_scene": c.get("load_scene", 0) / LOAD_SCENES[name],
                    "time_s": data["time_s"],
                }
            )
    return rows


def _exr_section(cfg: BenchConfig, step) -> dict:
    """Read-back and EXR write per megapixel, per compression (time, size)."""
    import numpy as np

    from .. import renderer as R
    from ..outputs.exr import COMPRESSIONS, DEFAULT_COMPRESSION, read_exr, write_exr
    from ..scene.loader import load_scene

    w, h = cfg.exr_size
    mp = w * h / 1e6
    loaded = load_scene(bench_scene((w, h)))
    step(f"exr: read-back {w}x{h}")
    res = {}

    def readback():
        res["out"] = R.render(loaded, R.RenderConfig(layers="all"))  # every channel
        return {"readback_s": res["out"].timings["readback_s"]}

    rb = _measure({"render": readback}, cfg.runs)["render"]["readback_s"]
    layers, attrs = res["out"].layers, res["out"].attributes
    rows = []
    with tempfile.TemporaryDirectory(prefix="localillum-exr-") as tmp:
        for name in COMPRESSIONS:
            step(f"exr: write {name}")
            path = Path(tmp) / f"{name}.exr"

            def write(path=path, name=name) -> dict:
                write_exr(path, layers, attrs, compression=name)
                return {}  # NumPy and file I/O: nothing for Dr.Jit to wait for

            def read(path=path) -> dict:
                read_exr(path)
                return {}

            write()  # the read case needs the file
            m = _measure({"write": write, "read": read}, cfg.runs)
            back, _ = read_exr(path)
            diff = max(float(np.abs(back[k] - layers[k]).max()) for k in layers)
            size = path.stat().st_size
            rows.append(
                {
                    "compression": name,
                    "write_s_per_mp": m["write"]["median_s"] / mp,
                    "read_s_per_mp": m["read"]["median_s"] / mp,
                    "mb_per_mp": size / 1e6 / mp,
                    "ratio": sum(a.size * 4 for a in layers.values()) / size,
                    "lossless": diff == 0.0,
                    "max_abs_diff": diff,
                }
            )
    return {
        "resolution": [w, h],
        "channels": sum(1 if a.ndim == 2 else a.shape[2] for a in layers.values()),
        "readback_s_per_mp": rb["median_s"] / mp,
        "rows": rows,
        "default": DEFAULT_COMPRESSION,
        "layer_sets": _layer_set_rows(cfg, loaded, res["out"], step),
    }


def _layer_set_rows(cfg: BenchConfig, loaded, everything, step) -> list[dict]:
    """EXR size and write time (default compression) per layer set: the
    default, the default + normal and depth, and every layer."""
    import numpy as np

    from ..outputs.exr import read_exr, write_exr
    from ..settings import DEFAULT_LAYERS, parse_layers

    w, h = cfg.exr_size
    mp = w * h / 1e6
    sets = {
        "default": parse_layers(DEFAULT_LAYERS),
        "default,normal,depth": parse_layers([*parse_layers(DEFAULT_LAYERS), "normal", "depth"]),
        "all": parse_layers("all"),
    }
    rows = []
    with tempfile.TemporaryDirectory(prefix="localillum-exr-layers-") as tmp:
        for name, chosen in sets.items():
            step(f"exr: layers {name}")
            layers = {k: everything.layers[k] for k in chosen}
            path = Path(tmp) / f"{len(rows)}.exr"

            def write(path=path, layers=layers) -> dict:
                write_exr(path, layers, everything.attributes)
                return {}

            m = _measure({"write": write}, cfg.runs)["write"]
            back, _ = read_exr(path)
            rows.append(
                {
                    "layers": name,
                    "names": list(chosen),
                    "channels": sum(1 if a.ndim == 2 else a.shape[2] for a in layers.values()),
                    "bytes": path.stat().st_size,
                    "mb_per_mp": path.stat().st_size / 1e6 / mp,
                    "write_s": m["median_s"],
                    "write_s_per_mp": m["median_s"] / mp,
                    "lossless": all(np.array_equal(back[k], layers[k]) for k in layers),
                }
            )
    return rows
