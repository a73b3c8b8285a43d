"""Mapped vs fitted materials, per material: ΔE2000 and ꟻLIP against Mitsuba.

For each scene, every shape's material is rendered by the local model with
``--materials mapped`` and ``--materials fitted`` (model ``scene``, Phong
shading, shadows, pixel centres) and compared with Mitsuba's pixel-centre
reference (``direct``, one emitter at a time, as ``validate``) over the pixels
where that shape is the first hit. Environment maps are lit as K = 64
directional lights with shadows (the local lighting closest to Mitsuba's, so
that the table measures the material, not the light), against a 256-spp
reference. Next to the metrics: the fit residual of each lobe, the hand
rule's residual on the same direction pairs, and the lobe chosen
(:mod:`localillum.scene.fit`).

Usage::

    python tools/material_table.py [SCENE ...] [--max-side 96] [-D KEY=VALUE]

(default: ``builtin:physically-based``); prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys

import localillum  # noqa: F401  (sets DRJIT_LIBLLVM_PATH before drjit loads)

#: local lighting of environment maps for this table, and the reference's spp
ENV_SAMPLES, ENV_REFERENCE_SPP = 64, 256


def shape_masks(loaded, res):
    """``(H, W)`` boolean mask of each shape (first hit at the pixel centre)."""
    import numpy as np

    from localillum.gbuffer import trace_frame

    frame, hit = trace_frame(loaded, res)
    w, h = frame.resolution
    index = np.asarray(hit.shape_index.numpy()).reshape(h, w)
    valid = np.asarray(hit.valid.numpy()).reshape(h, w)
    return [valid & (index == j) for j in range(len(loaded.materials))]


def _fmt(x) -> str:
    return "—" if x is None else f"{x:.3g}"


def scene_rows(spec: str, max_side: int, defines: dict) -> list[list[str]]:
    import numpy as np

    from localillum.renderer import RenderConfig, render
    from localillum.scene.loader import load_scene
    from localillum.scene.materials import scene_materials
    from localillum.validation.metrics import delta_e2000_map, flip_map
    from localillum.validation.references import get_reference
    from localillum.validation.sweep import downscale

    loaded = load_scene(spec, defines)
    res = downscale(loaded.film_resolution, max_side)
    env = "envmap" in loaded.light_kinds
    ref = get_reference(loaded, 1 if loaded.delta_only else ENV_REFERENCE_SPP, resolution=res)
    masks = shape_masks(loaded, res)
    maps = {}
    for mode in ("mapped", "fitted"):
        cfg = RenderConfig(
            resolution=res, materials=mode, environment="directional", env_samples=ENV_SAMPLES
        )
        img = render(loaded, cfg).beauty
        maps[mode] = (delta_e2000_map(img, ref.image), flip_map(img, ref.image))
    rows = []
    chosen = scene_materials(loaded, "auto")  # default --materials: the smaller residual
    for j, (m, f) in enumerate(zip(loaded.materials, scene_materials(loaded, "fitted"))):
        if not masks[j].any() or m.mode == "exact":
            continue
        fit = f.fit
        lobes = {} if fit is None else {k: v.residual for k, v in fit.lobes.items()}
        cells = [f"`{spec.rsplit('/', 1)[-1]}`", f"`{m.shape_id or j}`", m.bsdf_type]
        for mode in ("mapped", "fitted"):
            de, fl = maps[mode]
            cells += [f"{float(np.mean(de[masks[j]])):.3g}", f"{float(np.mean(fl[masks[j]])):.3g}"]
        cells += [
            "(none)" if m.needs_fit else _fmt(f.mapped_residual),
            _fmt(lobes.get("phong")),
            _fmt(lobes.get("blinn-phong")),
            fit.best if fit is not None else "—",
            chosen[j].mode,
            str(int(masks[j].sum())),
        ]
        rows.append(cells)
    if env:
        rows.append(
            [f"`{spec.rsplit('/', 1)[-1]}`", "(lighting)", f"envmap as K={ENV_SAMPLES}"] + [""] * 9
        )
    return rows


HEAD = [
    "scene",
    "shape",
    "BSDF",
    "ΔE mapped",
    "ꟻLIP mapped",
    "ΔE fitted",
    "ꟻLIP fitted",
    "residual (rule)",
    "residual phong",
    "residual blinn-phong",
    "lobe",
    "auto picks",
    "pixels",
]


def main(argv=None) -> int:
    from localillum.scene.source import parse_defines
    from localillum.variant import set_variant

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenes", nargs="*", default=["builtin:physically-based"])
    p.add_argument("--max-side", type=int, default=96)
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    set_variant(None)
    defines = parse_defines(args.defines)
    print("| " + " | ".join(HEAD) + " |")
    print("|" + "---|" * len(HEAD))
    for spec in args.scenes:
        for row in scene_rows(spec, args.max_side, defines):
            print("| " + " | ".join(row) + " |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
