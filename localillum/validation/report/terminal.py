"""What ``validate`` and ``demo`` print per scene: the recommendations, the
configurations (★ on the Pareto front, identical results merged) and
Mitsuba's spp ladder, in a terminal's width."""

from __future__ import annotations

from typing import Any

from .assets import merged_results
from .recommend import recommendation_text

__all__ = ["scene_summary"]


def _ratio(m: dict) -> str:
    """The bias column: local / reference mean luminance (– when undefined)."""
    r = m.get("mean_ratio")
    return f"{r:7.3f}" if r is not None else f"{'–':>7s}"


def scene_summary(entry: dict[str, Any], width: int = 100) -> list[str]:
    """The lines of one scene's summary (labels cut to fit ``width`` columns)."""
    w, h = entry["resolution"]
    numbers = {r["label"]: i for i, r in enumerate(entry["results"], 1)}
    lines = [f"{entry['scene']} ({w}x{h}): recommended"]
    for rec in entry.get("recommendations", []):
        lines.append("  " + recommendation_text(rec, numbers.get(rec["label"])))
    label_w = max(24, min(48, width - 58))
    lines.append(
        f"{'#':>3s} {'configuration':{label_w}s} {'kind':14s} {'time [ms]':>9s} "
        f"{'ΔE2000':>9s} {'ratio':>7s} {'ꟻLIP':>8s} {'z-test':>7s}"
    )
    for group in merged_results(entry["results"]):
        r = group[0]
        m = r["metrics"]
        num = numbers[r["label"]]
        label = r["label"] if len(group) == 1 else f"{r['label']} (= {len(group) - 1} more)"
        if len(label) > label_w:
            label = "…" + label[-(label_w - 1) :]
        z = m.get("ztest_pass_fraction")
        lines.append(
            f"{num:3d} {label:{label_w}s} {r['kind']:14s} {r['time_s'] * 1e3:9.2f} "
            f"{m['delta_e2000_mean']:9.3g} {_ratio(m)} {m['flip_mean']:8.3g} "
            + (f"{z:7.4f}" if z is not None else f"{'–':>7s}")
            + ("  ★" if any(x.get("pareto") for x in group) else "")
        )
        for other in group[1:]:
            lines.append(f"{numbers[other['label']]:3d}   identical: {other['label']}")
    for x in entry.get("mitsuba_ladder", []):
        m = x["metrics"]
        lines.append(
            f"{'':3s} {'Mitsuba direct ' + str(x['spp']) + ' spp':{label_w}s} {'ladder':14s} "
            f"{x['time_s'] * 1e3:9.2f} {m['delta_e2000_mean']:9.3g} {_ratio(m)} "
            f"{m['flip_mean']:8.3g}" + ("  ★" if x.get("pareto") else "")
        )
    return lines
