"""Bench rows of scale in the number of lights (issue 21 item 5, issue 19 item 5).

- ``load``: ``li.load`` of a scene of N point lights (a plane, a sphere, a
  16×16 film) next to Mitsuba's own ``mi.load_file`` of the same file (the
  floor: localillum parses it with Mitsuba's parser, instantiates it and
  reads every emitter and parameter), best of two each, interleaved;
- ``per_emitter_reference``: the per-emitter Mitsuba reference
  (:func:`~localillum.validation.direct.render_direct_centres`) of that scene
  at 16×16 and 1 spp, on the loaded scene's own objects
  (:class:`~localillum.scene.loader.EmitterScenes`) and — up to
  :data:`OLD_PATH_MAX` lights, as it grows as N² — the path before, a scene
  instantiated per emitter, interleaved. ``per_light_ms`` constant in N is
  linear.

On a shared machine only the ratios within one run mean something.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["lights_scene_xml", "scale_section", "scale_tables", "OLD_PATH_MAX"]

#: the most lights the per-emitter path before (one instantiation per
#: emitter, O(N²)) is timed at
OLD_PATH_MAX = 200


def lights_scene_xml(n: int, seed: int = 0, size: int = 16) -> str:
    """A Mitsuba XML scene of ``n`` point lights over a plane and a sphere."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-2, 0.5, -2], [2, 3, 2], (n, 3))
    rgb = rng.uniform(0.1, 1.0, (n, 3)) * (20.0 / max(n, 1))
    lights = "\n".join(
        f'<emitter type="point"><point name="position" x="{p[0]:.4f}" y="{p[1]:.4f}" '
        f'z="{p[2]:.4f}"/><rgb name="intensity" value="{c[0]:.5f}, {c[1]:.5f}, {c[2]:.5f}"/>'
        "</emitter>"
        for p, c in zip(pos, rgb)
    )
    return f"""<scene version="3.0.0">
<sensor type="perspective"><float name="fov" value="45"/>
<transform name="to_world"><lookat origin="0, 2, 6" target="0, 0.5, 0" up="0, 1, 0"/></transform>
<film type="hdrfilm"><integer name="width" value="{size}"/><integer name="height" value="{size}"/>
<rfilter type="box"/></film></sensor>
<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="5"/>
</transform><bsdf type="diffuse"/></shape>
<shape type="sphere"><point name="center" x="0" y="0.7" z="0"/><float name="radius" value="0.7"/>
<bsdf type="roughplastic"/></shape>
{lights}
</scene>
"""


#: (load row light counts, per-emitter reference light counts) per bench mode
SIZES = {
    "full": ((1000, 3000, 10000), (50, 100, 200, 400, 1000)),
    "quick": ((500, 1000), (50, 100)),
    "smoke": ((50, 100), (4, 8)),
}


def _best(fn, runs: int = 2) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _load_rows(folder: Path, counts, step) -> list[dict]:
    import mitsuba as mi

    from ..scene.loader import load_scene

    rows = []
    for n in counts:
        path = folder / f"lights{n}.xml"
        path.write_text(lights_scene_xml(n))
        t_mi = _best(lambda: mi.load_file(str(path), optimize=False))  # noqa: B023
        t_li = _best(lambda: load_scene(path))  # noqa: B023
        rows.append(
            {
                "lights": n,
                "mitsuba_load_file_s": t_mi,
                "load_s": t_li,
                "per_light_ms": 1e3 * t_li / n,
                "ratio_to_mitsuba": t_li / t_mi,
            }
        )
        step(f"load {n} lights")
    return rows


def _reference_rows(folder: Path, counts, step) -> list[dict]:
    from ..scene import loader
    from ..validation.direct import render_direct_centres

    rows = []
    for n in counts:
        path = folder / f"ref{n}.xml"
        path.write_text(lights_scene_xml(n))
        loaded = loader.load_scene(path)
        keys = loaded.emitter_keys
        render_direct_centres(loaded, 1, 0, resolution=(16, 16), emitters=keys[:2])  # warm
        t0 = time.perf_counter()
        render_direct_centres(loaded, 1, 0, resolution=(16, 16))
        t_new = time.perf_counter() - t0
        row = {"lights": n, "time_s": t_new, "per_light_ms": 1e3 * t_new / n}
        if n <= OLD_PATH_MAX:
            before = loader.EmitterScenes.scene, loader.EmitterScenes.calls
            try:  # the path before: the source instantiated again per emitter
                loader.EmitterScenes.scene = lambda self, key: loader.scene_copy_with_emitter(
                    self.loaded, key
                )
                loader.EmitterScenes.calls = lambda self: _null()
                t0 = time.perf_counter()
                render_direct_centres(loaded, 1, 0, resolution=(16, 16))
                t_old = time.perf_counter() - t0
            finally:
                loader.EmitterScenes.scene, loader.EmitterScenes.calls = before
            row.update(instantiated_per_emitter_s=t_old, speedup=t_old / t_new)
        rows.append(row)
        step(f"per-emitter reference {n} lights")
    for r in rows:
        r["per_light_ratio_to_first"] = r["per_light_ms"] / rows[0]["per_light_ms"]
    return rows


def _null():
    import contextlib

    return contextlib.nullcontext()


def scale_section(cfg, step) -> dict:
    """The two tables (see module docs); sizes by ``cfg.mode``."""
    loads, refs = SIZES.get(cfg.mode, SIZES["full"])
    with tempfile.TemporaryDirectory(prefix="localillum-bench-scale-") as d:
        return {
            "load": _load_rows(Path(d), loads, step),
            "per_emitter_reference": _reference_rows(Path(d), refs, step),
        }


def scale_tables(r: dict) -> list[str]:
    """The text tables of :func:`scale_section` (``r["scale"]``)."""
    s = r.get("scale")
    if not s:
        return []
    out = ["", "load time vs point lights (li.load vs Mitsuba's mi.load_file, best of 2)"]
    out.append(f"{'lights':>7} {'mi.load_file':>13} {'li.load':>9} {'ratio':>6} {'ms/light':>9}")
    for x in s["load"]:
        out.append(
            f"{x['lights']:>7} {x['mitsuba_load_file_s']:>12.2f}s {x['load_s']:>8.2f}s "
            f"{x['ratio_to_mitsuba']:>6.2f} {x['per_light_ms']:>9.3f}"
        )
    out += ["", "per-emitter reference, 16x16, 1 spp (one scene; before: one per emitter)"]
    out.append(
        f"{'lights':>7} {'time':>9} {'ms/light':>9} {'vs first':>9} {'before':>9} {'speedup':>8}"
    )
    for x in s["per_emitter_reference"]:
        old = x.get("instantiated_per_emitter_s")
        tail = f" {old:>8.2f}s {x['speedup']:>7.1f}x" if old is not None else f" {'-':>9} {'-':>8}"
        out.append(
            f"{x['lights']:>7} {x['time_s']:>8.2f}s {x['per_light_ms']:>9.1f} "
            f"{x['per_light_ratio_to_first']:>9.2f}" + tail
        )
    return out
