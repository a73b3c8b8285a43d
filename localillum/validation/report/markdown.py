"""report.md: the tables, with the chart, images, maps and colour bars as
PNG files under ``<scene>/png/``."""

from __future__ import annotations

import html
import re

from .assets import (
    _KIND_TEXT,
    _PER_LIGHT_HEAD,
    COLUMNS,
    LADDER_HEAD,
    MAP_SCALES,
    TIES_HEAD,
    WHITE_POINT_TEXT,
    _fmt,
    _ladder_rows,
    _ms,
    _noise_text,
    _per_light_rows,
    _ties,
    _verdict,
    merged_results,
    timing_text,
)

# ----------------------------------------------------------------- markdown


def _md_table(head, rows) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


def _md_scene(s: dict, imgs: dict, bars: dict) -> str:
    r = s["reference"]
    out = [f"## {s['scene']}", ""]
    out.append(
        f"{s['resolution'][0]}×{s['resolution'][1]} · reference: Mitsuba `direct`, one emitter "
        f"at a time, pixel-centre rays, {r['spp']} spp ({r['time_s']:.2f} s) · "
        + _noise_text(s)
        + f" · seed {s.get('seed', '–')} · content hash `{str(s.get('content_hash', '–'))[:16]}`"
    )
    if s.get("failure_case"):
        out.append(f"\nFailure case: **{s['failure_case']}** — expected: {s.get('expectation')}")
    if s.get("materials"):
        out.append(
            "\nMaterial mapping: "
            + "; ".join(f"`{m['shape']}`: {m['mapping']}" for m in s["materials"])
        )
    out += ["", f"{timing_text(s)}. {WHITE_POINT_TEXT}."]
    out += ["", f"![speed–accuracy chart]({imgs['chart']})", ""]
    numbers = {x["label"]: i for i, x in enumerate(s["results"], 1)}
    key = [c for c in COLUMNS if c[0] in ("delta_e2000_mean", "flip_mean")]
    rest = [c for c in COLUMNS if c not in key]
    head = ["#", "time [ms] (min–max)"] + [h for _, h in key] + ["configuration", "kind", "Pareto"]
    head += [TIES_HEAD] + [h for _, h in rest] + ["check"]
    rows = []
    for group in merged_results(s["results"]):
        x = group[0]
        rows.append(
            ["=".join(str(numbers[g["label"]]) for g in group), _ms(x)]
            + [_fmt(x["metrics"].get(k)) for k, _ in key]
            + [
                "<br>".join(f"`{g['label']}`" for g in group),
                _KIND_TEXT.get(x.get("kind"), x.get("kind")),
                "★" if any(g.get("pareto") for g in group) else "",
                _ties(s, x),
            ]
            + [_fmt(x["metrics"].get(k)) for k, _ in rest]
            + [_verdict(x)]
        )
    out += ["### Configurations (numbers as on the chart)", ""] + _md_table(head, rows)
    out += ["", "### Mitsuba `direct` spp ladder (all emitters, one pass)", ""]
    out += _md_table(LADDER_HEAD, _ladder_rows(s))
    if s.get("notes"):  # what the local model approximates or ignores in this scene
        out.append("\nApproximations: " + "; ".join(s["notes"]))
    pl = _per_light_rows(s)
    if pl:
        note, prow = pl
        out += ["", "### Per-light breakdown", "", _strip_tags(note), ""]
        out += _md_table(_PER_LIGHT_HEAD, prow)
    out += [
        "",
        "### Images",
        "",
        f"Reference ([EXR]({imgs['reference_exr']})): ![reference]({imgs['reference']})",
        "",
        f"Error maps on one fixed scale for every configuration — ΔE2000 colour bar "
        f"0–{_fmt(MAP_SCALES['delta_e'][1])} (ΔE units): ![ΔE2000 colour bar]({bars['delta_e']}) "
        f"· ꟻLIP colour bar 0–{_fmt(MAP_SCALES['flip'][1])}: ![ꟻLIP colour bar]({bars['flip']})",
        "",
    ]
    out += _md_table(
        ["#", "configuration", "local", "ΔE2000 map", "ꟻLIP map"],
        [
            [
                i,
                f"`{x['label']}` ([EXR]({x['exr']}))",
                f"![local]({imgs['rows'][i - 1]['local']})",
                f"![ΔE2000]({imgs['rows'][i - 1]['delta_e']})",
                f"![ꟻLIP]({imgs['rows'][i - 1]['flip']})",
            ]
            for i, x in enumerate(s["results"], 1)
        ],
    )
    return "\n".join(out)


def _strip_tags(text: str) -> str:

    return html.unescape(re.sub(r"<code>(.*?)</code>", r"`\1`", re.sub(r"</?i>", "*", text)))
