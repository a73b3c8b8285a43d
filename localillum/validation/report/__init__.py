"""Reports of ``validate``: report.json (docs/design.md §7), report.md and report.html.

- **report.json**: the data, with ``provenance`` (:func:`provenance`) and per
  scene ``content_hash``, ``seed`` and ``path`` (:func:`scene_provenance`).
- **report.html**: one self-contained page (images as data URIs; nothing
  is fetched), responsive (``<meta name=viewport>``, charts 100 % wide,
  tables scroll sideways on a phone). Per scene: the speed–accuracy chart
  with a numbered marker per local configuration and the numbers explained
  in the table under it, the per-light breakdown, the reference once, and per
  configuration the local image with its ΔE2000 and ꟻLIP maps, each with a
  colour bar on **one fixed scale for every configuration**
  (:data:`MAP_SCALES`: ΔE2000 0–10, ꟻLIP 0–1; values above are shown at the
  top colour). A click on any image shows it enlarged (pixels kept sharp);
  without JavaScript the click opens the full-size PNG.
- **report.md**: the same tables, with the chart, images, maps and colour
  bars as PNG files under ``<scene>/png/``.

Every file is written atomically with the process umask (0644 under the
usual 022), like the EXRs.

Modules: :mod:`.provenance` (who ran what, where), :mod:`.chart` (the
speed–accuracy chart), :mod:`.markdown` (report.md), :mod:`.page`
(report.html), :mod:`.assets` (scales, number formats, PNGs and colour bars,
per-light rows); this module writes the three files.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np

from ...outputs.exr import read_exr
from ...outputs.files import atomic_write
from .assets import (
    MAP_SCALES,
    MAX_EMBEDDED_SIDE,
    REPORT_METRIC,
    _gradient_css,
    _Images,
    _safe,
    _uri,
    _write_colour_bars,
)
from .chart import chart_layout, place_labels, speed_accuracy_chart
from .markdown import _md_scene, _md_table
from .page import _CSS, _JS, _html_scene, recommendations_html
from .provenance import _provenance_rows, provenance, scene_provenance
from .recommend import recommendation_text

__all__ = [
    "write_reports",
    "speed_accuracy_chart",
    "chart_layout",
    "place_labels",
    "provenance",
    "scene_provenance",
    "REPORT_METRIC",
    "MAP_SCALES",
    "MAX_EMBEDDED_SIDE",
]


def write_reports(report: dict, out_dir: Path) -> dict[str, Path]:
    """Write report.json, report.md and report.html (and their PNGs) into ``out_dir``.

    The EXRs the results name (``exr`` keys, relative to ``out_dir``) and
    each scene's ``reference.exr`` beside them must exist.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {k: out_dir / f"report.{k}" for k in ("json", "md", "html")}
    atomic_write(paths["json"], json.dumps(report, indent=2, allow_nan=False, default=_json))
    bars = _write_colour_bars(out_dir)
    md_scenes, html_scenes, toc = [], [], []
    for n, s in enumerate(report["scenes"]):
        sid = f"scene-{n + 1}-{_safe(s['scene'])}"
        files, uris = _scene_images(s, out_dir)
        md_scenes.append(_md_scene(s, files, bars))
        html_scenes.append(_html_scene(s, sid, uris["chart"], files, uris))
        toc.append(f"<a href='#{sid}'>{html.escape(s['scene'])}</a>")
    prov = _provenance_rows(report)
    md = [
        "# localillum validation report",
        "",
        "[report.html](report.html) · [report.json](report.json) · the EXRs are linked below",
        "",
    ]
    md += ["## Recommended", ""]
    md += _md_recommendations(report)
    md += _md_table(["", ""], [(f"**{k}**", f"`{v}`" if k == "command" else v) for k, v in prov])
    md += [
        "",
        "*Implementation* checks (same BRDF, delta lights) must match Mitsuba (z-test ≥ 99.75 %, "
        "exact for delta lights); *model* rows measure how far the local model is from "
        "Mitsuba's physically based direct lighting. ★ = on the Pareto front of time vs mean "
        "ΔE2000.",
        "",
    ]
    md += [m + "\n" for m in md_scenes]
    atomic_write(paths["md"], "\n".join(md))
    prov_html = "".join(
        f"<tr><th>{html.escape(k)}</th><td><code>{html.escape(v)}</code></td></tr>" for k, v in prov
    )
    page = (
        "<!doctype html><html lang=en><head><meta charset=utf-8>"
        "<meta name=viewport content='width=device-width, initial-scale=1'>"
        "<title>localillum validation report</title><style>"
        + _CSS.replace("GRADIENT", _gradient_css())
        + "</style></head><body><header><h1>localillum validation report</h1>"
        "<nav><b>report.html</b> · <a href='report.md'>report.md</a> · "
        "<a href='report.json'>report.json</a> · scenes: "
        + " ".join(toc)
        + "</nav>"
        + _html_recommendations(report)
        + "<div class=scroll><table class=prov>"
        + prov_html
        + "</table></div><p class=note><b>Implementation</b> checks (same BRDF via the "
        "<code>phong</code>/<code>blinnphong</code> plugins, delta lights, shadows) must match "
        "Mitsuba (z-test ≥ 99.75 % of pixels, exact for delta lights); <b>model</b> rows measure "
        "how far the local model is from Mitsuba's physically based direct lighting. ★ = on the "
        "Pareto front of time vs mean ΔE2000.</p></header>"
        + "\n".join(html_scenes)
        + "<div id=zoom hidden><img alt='enlarged image'><div class=zbar></div><p></p></div>"
        + "<script>"
        + _JS
        + "</script></body></html>"
    )
    atomic_write(paths["html"], page)
    return paths


def _md_recommendations(report: dict) -> list[str]:
    out = []
    for s in report["scenes"]:
        numbers = {x["label"]: i for i, x in enumerate(s["results"], 1)}
        out.append(f"**{s['scene']}**")
        out.append("")
        out += [
            f"- {recommendation_text(rec, numbers.get(rec['label']))}"
            for rec in s.get("recommendations", [])
        ]
        out.append("")
    out += [
        "Speed-up: Mitsuba's spp ladder time interpolated (log–log) at the configuration's "
        "error; ≥ where the configuration is more accurate than the ladder's best rung.",
        "",
    ]
    return out


def _html_recommendations(report: dict) -> str:
    parts = ["<h2>Recommended</h2>"]
    for s in report["scenes"]:
        parts.append(f"<h4>{html.escape(s['scene'])}</h4>" + recommendations_html(s, False))
    parts.append(
        "<p class=note>For each tolerance, the cheapest configuration that meets it; speed-up: "
        "Mitsuba's spp ladder time interpolated (log–log) at the configuration's error "
        "(≥ where it is more accurate than the ladder's best rung).</p>"
    )
    return "".join(parts)


def _scene_images(s: dict, out_dir: Path) -> tuple[dict, dict]:
    """Write a scene's PNGs; (relative file paths, data URIs) of each."""
    im = _Images(s, out_dir)
    chart = speed_accuracy_chart(s)
    chart_path = im.png_dir / "chart.png"
    atomic_write(chart_path, chart)
    narrow = speed_accuracy_chart(s, size="narrow")
    ref_exr = im.scene_dir / "reference.exr"
    ref_layers, _ = read_exr(ref_exr)
    files: dict[str, Any] = {"chart": im.rel(chart_path), "reference_exr": im.rel(ref_exr)}
    uris: dict[str, Any] = {"chart": _uri(chart), "chart_narrow": _uri(narrow)}
    files["reference"], uris["reference"] = im.picture("reference.png", ref_layers["beauty"])
    uris["reference_rgbe"] = im.rgbe(ref_layers["beauty"])
    files["rows"], uris["rows"] = [], []
    de_max, fl_max = MAP_SCALES["delta_e"][1], MAP_SCALES["flip"][1]
    for x in s["results"]:
        layers, _ = read_exr(out_dir / x["exr"])
        stem = _safe(Path(x["exr"]).stem)
        row, urow = {}, {}
        row["local"], urow["local"] = im.picture(f"{stem}.png", layers["beauty"])
        urow["local_rgbe"] = im.rgbe(layers["beauty"])
        row["delta_e"], urow["delta_e"] = im.error_map(
            f"{stem}_delta_e.png", layers["delta_e"], de_max
        )
        row["flip"], urow["flip"] = im.error_map(f"{stem}_flip.png", layers["flip"], fl_max)
        row["de_max"] = float(np.max(layers["delta_e"]))
        files["rows"].append(row)
        uris["rows"].append(urow)
    return files, uris


def _json(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    raise TypeError(type(x))
