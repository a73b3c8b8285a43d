"""Whole-process bench rows: what a user pays for a ``localillum`` command,
start-up, load, JIT and write included (:mod:`localillum.bench`).

- **process** (:func:`_process_section`): ``localillum render`` of
  :func:`process_scene` (an XML file: 2 point lights, a spot and a sun;
  ``diffuse`` and ``roughplastic`` spheres on a ``diffuse`` ground; shadows;
  default layers) against a plain-Mitsuba process doing the same
  (:data:`MITSUBA_CODE`: import, load, ``mi.render``, write its EXR), one
  emitter at a time (the equal-quality baseline, docs/design.md §3) and all
  emitters at once. Each command runs at the full size and at 8×8; the net
  cost is the difference of the medians (imports, load, JIT and the fixed
  part of the write cancel). Runs interleaved, case by case.
- **batch process** (:func:`_batch_process_section`): an N-exponent sweep in
  one ``localillum batch`` process against the same N jobs as N
  ``localillum render`` processes; the sweep's marginal cost per job
  ((T(N jobs) − T(1 job)) / (N − 1)) against a single job's net cost (a
  render process minus the same at 8×8).
- **start-up** (:func:`_startup_section`): the stages of a process up to its
  first pixel, timed inside one child process (:data:`STARTUP_CODE`).

Every command is a child process (the bench never imports
:mod:`localillum.commands`): its wall time is what the user waits for.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from .config import BenchConfig
from .measure import _stats
from .probes import CHECKOUT, python_env, wall_time

#: the film size the start-up of a process is measured at ("net of an 8×8 run")
SMALL = (8, 8)

#: the whole-process scene: ``$width``, ``$height``, ``$spp`` and ``$exponent``
#: filled with ``-D`` (localillum) or ``mi.load_file`` keywords (Mitsuba);
#: ``{emitters}`` is the emitter XML (all four, or one)
_SCENE_XML = """<scene version="3.0.0">
  <default name="width" value="1024"/>
  <default name="height" value="768"/>
  <default name="spp" value="16"/>
  <integrator type="direct"><boolean name="hide_emitters" value="true"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="45"/>
    <transform name="to_world">
      <lookat origin="0, 3.5, 7" target="0, 0.8, 0" up="0, 1, 0"/>
    </transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm">
      <integer name="width" value="$width"/><integer name="height" value="$height"/>
    </film>
  </sensor>
  <shape type="sphere"><point name="center" x="-2.2" y="1" z="0"/><float name="radius" value="1"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.2, 0.15"/></bsdf>
  </shape>
  <shape type="sphere"><point name="center" x="0" y="1" z="0"/><float name="radius" value="1"/>
    <bsdf type="roughplastic">
      <string name="distribution" value="ggx"/><float name="alpha" value="0.2"/>
      <rgb name="diffuse_reflectance" value="0.2, 0.6, 0.25"/>
    </bsdf>
  </shape>
  <shape type="sphere"><point name="center" x="2.2" y="1" z="0"/><float name="radius" value="1"/>
    <bsdf type="roughplastic">
      <string name="distribution" value="beckmann"/><float name="alpha" value="0.1"/>
      <rgb name="diffuse_reflectance" value="0.15, 0.3, 0.7"/>
    </bsdf>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><scale x="6" y="4"/><rotate x="1" angle="-90"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf>
  </shape>
{emitters}
</scene>
"""
#: the four delta emitters of :data:`_SCENE_XML`
_EMITTERS = (
    '  <emitter type="point"><point name="position" x="-3.5" y="5" z="3"/>'
    '<rgb name="intensity" value="14"/></emitter>',
    '  <emitter type="point"><point name="position" x="3.5" y="3" z="3.5"/>'
    '<rgb name="intensity" value="4, 3.7, 3.3"/></emitter>',
    '  <emitter type="spot"><transform name="to_world">'
    '<lookat origin="0.5, 6, 1.5" target="0, 0.5, 0" up="0, 1, 0"/></transform>'
    '<rgb name="intensity" value="12"/><float name="cutoff_angle" value="35"/></emitter>',
    '  <emitter type="directional"><vector name="direction" x="0.45" y="-1" z="-0.35"/>'
    '<rgb name="irradiance" value="0.25, 0.25, 0.3"/></emitter>',
)


#: the sweep's material in place of ``roughplastic`` (an exponent sweep needs
#: ``blinnphong`` BSDFs, localillum's plugin: ``--exponent`` overrides theirs)
_BLINNPHONG = (
    '<bsdf type="blinnphong"><rgb name="diffuse_reflectance" value="0.2, 0.6, 0.25"/>'
    '<rgb name="specular_reflectance" value="0.4"/><float name="exponent" value="60"/></bsdf>'
)


def sweep_scene(folder: Path) -> Path:
    """The whole-process scene with ``blinnphong`` spheres for an exponent sweep."""
    import re

    text = _SCENE_XML.format(emitters="\n".join(_EMITTERS))
    text = re.sub(r'<bsdf type="roughplastic">.*?</bsdf>', _BLINNPHONG, text, flags=re.S)
    path = folder / "sweep_scene.xml"
    path.write_text(text)
    return path


def process_scene(folder: Path) -> tuple[Path, list[Path]]:
    """Write the whole-process scene into ``folder``: the scene with its four
    emitters, and one file per emitter (the scene with only that emitter, as
    a Mitsuba user renders one emitter at a time)."""
    full = folder / "scene.xml"
    full.write_text(_SCENE_XML.format(emitters="\n".join(_EMITTERS)))
    singles = []
    for k, e in enumerate(_EMITTERS):
        p = folder / f"scene_emitter{k}.xml"
        p.write_text(_SCENE_XML.format(emitters=e))
        singles.append(p)
    return full, singles


#: a plain-Mitsuba process: ``argv = variant out.exr spp width height SCENE...``;
#: renders each scene (Mitsuba ``direct``, as in the file), sums the images
#: and writes the sum as Mitsuba writes a tensor (``mi.Bitmap(img).write``)
MITSUBA_CODE = """import sys
import mitsuba as mi
variant, out, spp, w, h, *scenes = sys.argv[1:]
mi.set_variant(variant)
img = None
for k, path in enumerate(scenes):
    scene = mi.load_file(path, width=w, height=h, spp=spp)
    x = mi.render(scene, spp=int(spp), seed=k)
    img = x if img is None else img + x
mi.Bitmap(img).write(out)
"""


#: the children's working folder (:data:`~localillum.bench.probes.CHECKOUT`)
_CWD = CHECKOUT


def _mitsuba_env() -> dict:
    """A plain-Mitsuba child's environment: the libLLVM localillum found (a
    Mitsuba user on this machine sets ``DRJIT_LIBLLVM_PATH`` by hand)."""
    from .. import LIBLLVM_PATH

    env = dict(os.environ)
    if LIBLLVM_PATH:
        env["DRJIT_LIBLLVM_PATH"] = LIBLLVM_PATH
    return env


def _interleaved(cases: dict[str, Callable[[], tuple[list[str], dict]]], cfg: BenchConfig) -> dict:
    """Each case once to warm the disk caches (``cfg.process_warmup``), then
    ``cfg.process_runs`` rounds of every case in turn (the order rotated each
    round); the stats of each case. A case is a callable giving the command
    and its environment."""
    times: dict[str, list[float]] = {k: [] for k in cases}
    names, runs = list(cases), cfg.process_runs
    for k in names if cfg.process_warmup else ():  # kernels into Dr.Jit's disk cache
        wall_time(*cases[k]())
    for r in range(runs):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            times[k].append(wall_time(*cases[k]()))
    return {k: _stats(v) for k, v in times.items()}


def _mean_beauty(path: Path) -> float:
    """Mean of an EXR's beauty (R, G, B): the three processes render the same
    image, so their means agree (a missing emitter or a wrong sum would not)."""
    import numpy as np

    from ..outputs.exr import read_exr

    return float(np.mean(read_exr(path)[0]["beauty"], dtype=np.float64))


def _render_argv(scene: Path, size, spp: int, out: Path, variant: str, *extra: str) -> list[str]:
    w, h = size
    return [
        sys.executable,
        "-m",
        "localillum",
        "-q",
        "render",
        str(scene),
        "-D",
        f"width={w}",
        "-D",
        f"height={h}",
        "--spp",
        str(spp),
        *extra,
        "-o",
        str(out),
        "--variant",
        variant,
    ]


def _process_section(cfg: BenchConfig, variant: str, step) -> dict:
    """``localillum render`` vs plain-Mitsuba processes (module docs), net of 8×8."""
    size, spp, runs = cfg.process_size, cfg.process_spp, cfg.process_runs
    env, menv = python_env(), _mitsuba_env()
    with tempfile.TemporaryDirectory(prefix="localillum-process-") as tmp:
        t = Path(tmp)
        full, singles = process_scene(t)

        def mitsuba(scenes: list[Path], s, name: str):
            argv = [sys.executable, "-c", MITSUBA_CODE, variant, str(t / f"{name}.exr")]
            argv += [str(spp), str(s[0]), str(s[1]), *map(str, scenes)]
            return lambda: (argv, menv)

        def local(s, name: str):
            argv = _render_argv(full, s, spp, t / f"{name}.exr", variant)
            return lambda: (argv, env)

        cases = {}
        for label, s in (("full", size), ("small", SMALL)):
            cases[f"local_{label}"] = local(s, f"l_{label}")
            cases[f"mitsuba_equal_{label}"] = mitsuba(singles, s, f"me_{label}")
            cases[f"mitsuba_all_{label}"] = mitsuba([full], s, f"ma_{label}")
        step(f"process: localillum render vs Mitsuba at {size[0]}x{size[1]}, {spp} spp")
        m = _interleaved(cases, cfg)
        files = {"local": "l_full", "mitsuba_equal": "me_full", "mitsuba_all": "ma_full"}
        sizes = {k: (t / f"{f}.exr").stat().st_size for k, f in files.items()}
        means = {k: _mean_beauty(t / f"{f}.exr") for k, f in files.items()}
    net = {
        k: m[f"{k}_full"]["median_s"] - m[f"{k}_small"]["median_s"]
        for k in ("local", "mitsuba_equal", "mitsuba_all")
    }
    rows = [
        {
            "case": k,
            "full_s": m[f"{k}_full"]["median_s"],
            "small_s": m[f"{k}_small"]["median_s"],
            "net_s": net[k],
            "exr_bytes": sizes[k],
            "mean_beauty": means[k],
            "full": m[f"{k}_full"],
            "small": m[f"{k}_small"],
        }
        for k in net
    ]
    warmup = "after one warm-up run of each" if cfg.process_warmup else "no warm-up"
    floor = 1e-3  # a net time under 1 ms is noise: no ratio
    return {
        "resolution": list(size),
        "small_resolution": list(SMALL),
        "spp": spp,
        "runs": runs,
        "lights": len(_EMITTERS),
        "rows": rows,
        "ratios": {
            "mitsuba_equal_over_local": net["mitsuba_equal"] / net["local"]
            if net["local"] > floor
            else None,
            "mitsuba_all_over_local": net["mitsuba_all"] / net["local"]
            if net["local"] > floor
            else None,
            "whole_mitsuba_equal_over_local": m["mitsuba_equal_full"]["median_s"]
            / m["local_full"]["median_s"],
        },
        "method": (
            f"wall time of each process (python -m localillum -q render SCENE.xml --spp {spp} "
            "-D width=W -D height=H, default layers, shadows; Mitsuba: python -c "
            "MITSUBA_CODE: import mitsuba, load each one-emitter scene file, mi.render with the "
            "file's direct integrator, sum, mi.Bitmap(img).write), median of "
            f"{runs} interleaved runs ({warmup}); net = median at "
            f"{size[0]}x{size[1]} minus median at {SMALL[0]}x{SMALL[1]}"
        ),
    }


def _sweep_manifest(scene: Path, size, exponents: list[float]) -> str:
    values = ", ".join(repr(e) for e in exponents)
    return (
        f'[[render]]\nscene = "{scene.as_posix()}"\nresolution = "{size[0]}x{size[1]}"\n'
        f"shadows = true\nexponent = [{values}]\n"
    )


def _batch_process_section(cfg: BenchConfig, variant: str, step) -> dict:
    """An N-exponent sweep in one ``localillum batch`` process vs N
    ``localillum render`` processes; marginal cost per job (module docs)."""
    from .pipeline import _exponents

    size, n, runs = cfg.sweep_size, cfg.sweep_jobs, cfg.process_runs
    exps = _exponents(n)
    env = python_env()
    py = [sys.executable, "-m", "localillum", "-q"]
    with tempfile.TemporaryDirectory(prefix="localillum-sweep-process-") as tmp:
        t = Path(tmp)
        scene = sweep_scene(t)
        (t / "sweep.toml").write_text(_sweep_manifest(scene, size, exps))
        (t / "one.toml").write_text(_sweep_manifest(scene, size, exps[:1]))
        count = [0]

        def batch(manifest: str):
            def argv():  # a fresh output folder per run (a rerun into the same one resumes)
                count[0] += 1
                out = t / f"batch{count[0]}"
                return [*py, "batch", str(t / manifest), "-o", str(out), "--variant", variant], env

            return argv

        def render(e: float, s):
            argv = [*py, "render", str(scene), "--resolution", f"{s[0]}x{s[1]}", "--shadows"]
            argv += ["--exponent", repr(e), "-o", str(t / "r.exr"), "--variant", variant]
            return lambda: (argv, env)

        cases = {"batch_n": batch("sweep.toml"), "batch_1": batch("one.toml")}
        cases |= {f"render_{k}": render(e, size) for k, e in enumerate(exps)}
        cases["render_small"] = render(exps[0], SMALL)
        step(f"process: {n}-job sweep in one batch vs {n} render processes")
        m = _interleaved(cases, cfg)
    singles = [m[f"render_{k}"]["median_s"] for k in range(n)]
    t_n, t_1 = m["batch_n"]["median_s"], m["batch_1"]["median_s"]
    single_net = statistics.median(singles) - m["render_small"]["median_s"]
    marginal = (t_n - t_1) / max(n - 1, 1)
    return {
        "resolution": list(size),
        "jobs": n,
        "exponents": exps,
        "runs": runs,
        "batch_s": t_n,
        "batch_one_job_s": t_1,
        "renders_total_s": sum(singles),
        "render_small_s": m["render_small"]["median_s"],
        "render_s": _stats(singles),
        "gain": sum(singles) / t_n,
        "marginal_per_job_s": marginal,
        "single_job_net_s": single_net,
        "marginal_over_single": marginal / single_net if single_net > 1e-3 else None,
        "raw": m,
        "method": (
            f"wall times of processes, median of {runs} interleaved runs after a warm-up: one "
            f"`localillum batch` of {n} exponents (shadows on, a fresh output folder each run) "
            f"vs {n} `localillum render --exponent E` processes (gain = sum of the renders / "
            "the batch); marginal = (T(batch of N) - T(batch of 1)) / (N - 1); single job net "
            f"= median render minus a render at {SMALL[0]}x{SMALL[1]}"
        ),
    }


#: the start-up probe (``argv = variant scene.xml``): the stages of a
#: ``localillum render`` process up to its first pixel, each timed
STARTUP_CODE = """import time
t_start = time.time()
marks = [("interpreter start", t_start)]
def mark(name):
    marks.append((name, time.time()))
import sys, json
import numpy
mark("import numpy")
import localillum
mark("import localillum (libLLVM search)")
import drjit as dr
mark("import drjit")
import mitsuba as mi
mark("import mitsuba")
import localillum.commands
mark("import localillum.commands (CLI)")
mi.set_variant(sys.argv[1])
mark("mitsuba variant")
from localillum.scene import plugins
plugins.register()
from localillum.variant import ensure_kernel_threads
ensure_kernel_threads()
mark("plugin registration")
from localillum.scene.loader import load_scene
loaded = load_scene(sys.argv[2], {"width": sys.argv[3], "height": sys.argv[4]})
mark("scene load")
from localillum.renderer import RenderConfig, render
cfg = RenderConfig(shadows=True)
render(loaded, cfg)
mark("first frame (JIT from the disk cache, trace, shade, read-back)")
render(loaded, cfg)
mark("second frame (warm)")
print(json.dumps(marks))
"""


def _startup_section(cfg: BenchConfig, variant: str, step) -> dict:
    """The stages of a process to its first pixel (a child process; the
    median of ``process_runs`` runs after one warm-up)."""
    env = python_env()
    size = cfg.startup_size
    step(f"process: start-up stages to the first pixel at {size[0]}x{size[1]}")
    runs: list[list[tuple[str, float]]] = []
    walls = []
    with tempfile.TemporaryDirectory(prefix="localillum-startup-") as tmp:
        scene, _ = process_scene(Path(tmp))
        cmd = [sys.executable, "-c", STARTUP_CODE, variant, str(scene), *map(str, size)]
        warm = 1 if cfg.process_warmup else 0
        for r in range(cfg.process_runs + warm):
            t0 = time.time()
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=_CWD)
            walls.append(time.time() - t0)
            if p.returncode != 0:
                raise RuntimeError(f"bench start-up probe failed: {p.stderr.strip()[-300:]}")
            marks = json.loads(p.stdout.strip().splitlines()[-1])
            marks.insert(0, ("process spawn", t0))
            if r >= warm:  # the first run warms the caches
                runs.append(marks)
    names = [n for n, _ in runs[0]][1:]
    stages = []
    for i, name in enumerate(names, start=1):
        d = [m[i][1] - m[i - 1][1] for m in runs]
        stages.append({"stage": name, **_stats(d)})
    return {
        "resolution": list(size),
        "runs": len(runs),
        "stages": stages,
        "to_first_pixel_s": sum(s["median_s"] for s in stages[:-1]),
        "wall": _stats(walls[warm:]),
        "method": (
            "one child process per run (python -c STARTUP_CODE): time.time() marks after each "
            "stage; 'interpreter start' is from the parent's spawn to the first line; "
            "the median of each stage over the runs after one warm-up run"
        ),
    }
