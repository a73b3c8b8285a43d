"""The speed–accuracy chart: numbered markers, labels placed without
overlap, the Pareto front, the noise floor, min–max timing bars (matplotlib)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .assets import _METRIC_LABEL, REPORT_METRIC, _timing

# ----------------------------------------------------------------- the chart

#: candidate label offsets [px]: 12 directions at growing distances
_RADII = (9, 14, 21, 30, 42, 58, 80, 110, 150)
_ANGLES = np.radians((45, 135, 315, 225, 0, 180, 90, 270, 20, 160, 340, 200))
#: cost per px² of overlap: another label (never acceptable), a marker or
#: a curve (avoid), outside the axes (never)
_COST_LABEL, _COST_OBSTACLE, _COST_OUTSIDE = 1e4, 10.0, 1e6


def _overlaps(boxes: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Total overlap area [px²] of each of ``boxes`` (K, 4) with ``others`` (M, 4)."""
    if len(others) == 0:
        return np.zeros(len(boxes))
    w = np.minimum(boxes[:, None, 2], others[None, :, 2]) - np.maximum(
        boxes[:, None, 0], others[None, :, 0]
    )
    h = np.minimum(boxes[:, None, 3], others[None, :, 3]) - np.maximum(
        boxes[:, None, 1], others[None, :, 1]
    )
    return (np.clip(w, 0, None) * np.clip(h, 0, None)).sum(axis=1)


def place_labels(
    anchors: list[tuple[float, float]],
    sizes: list[tuple[float, float]],
    obstacles: list[tuple[float, float, float, float]],
    bounds: tuple[float, float, float, float],
) -> list[tuple[float, float, float, float]]:
    """Greedy label placement in display pixels: one box per anchor, at the
    nearest candidate offset (:data:`_RADII` × :data:`_ANGLES`) that stays
    inside ``bounds`` and overlaps no label already placed and no obstacle
    (markers, curves, notes); where none is free, the least-overlapping one
    (other labels weigh :data:`_COST_LABEL` per px², obstacles
    :data:`_COST_OBSTACLE`).

    Returns the boxes (x0, y0, x1, y1), centred on their chosen positions.
    """
    obst = np.asarray(obstacles, np.float64).reshape(-1, 4)
    placed = np.zeros((0, 4))
    r = np.repeat(np.asarray(_RADII, np.float64), len(_ANGLES))
    a = np.tile(_ANGLES, len(_RADII))
    out = []
    for (x, y), (w, h) in zip(anchors, sizes):
        cx, cy = x + r * np.cos(a), y + r * np.sin(a)
        boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
        outside = (
            np.clip(bounds[0] - boxes[:, 0], 0, None)
            + np.clip(boxes[:, 2] - bounds[2], 0, None)
            + np.clip(bounds[1] - boxes[:, 1], 0, None)
            + np.clip(boxes[:, 3] - bounds[3], 0, None)
        )
        cost = (
            _COST_OUTSIDE * outside
            + _COST_LABEL * _overlaps(boxes, placed)
            + _COST_OBSTACLE * _overlaps(boxes, obst)
            + r * 1e-3  # among free spots, the nearest
        )
        best = boxes[int(np.argmin(cost))]
        placed = np.vstack([placed, best])
        out.append(tuple(float(v) for v in best))
    return out


def _segment_boxes(xs, ys, step: float = 4.0, half: float = 1.5):
    """Small boxes along a polyline in pixels (obstacles for labels)."""
    boxes = []
    for (x0, y0), (x1, y1) in zip(zip(xs, ys), zip(xs[1:], ys[1:])):
        n = max(1, int(math.hypot(x1 - x0, y1 - y0) / step))
        for k in range(n + 1):
            x, y = x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n
            boxes.append((x - half, y - half, x + half, y + half))
    return boxes


def _points(scene: dict, metric: str):
    """(number, time, error, result) of each local result and (spp, time,
    error) of each ladder point; 0 errors flagged, to be drawn at the floor."""
    res = [
        (i + 1, _timing(r), float(r["metrics"][metric]), r) for i, r in enumerate(scene["results"])
    ]
    lad = [
        (x["spp"], float(x["time_s"]), float(x["metrics"][metric]), x)
        for x in scene.get("mitsuba_ladder", [])
    ]
    return res, lad


#: chart sizes [inches at 110 dpi]: (figure, axes rectangle, legend columns)
CHART_SIZES = {
    "wide": ((9.0, 5.6), (0.085, 0.24, 0.895, 0.69), 4),
    "narrow": ((4.6, 6.4), (0.2, 0.37, 0.76, 0.5), 1),
}


#: text scale per size: the narrow chart (506 px) shows at ~380 px on a
#: 400 px phone; 7 pt × 1.5 at 110 dpi is 16 px, shown there at 12 px (the
#: smallest text: the point labels)
CHART_FONT_SCALE = {"wide": 1.0, "narrow": 1.5}


@dataclass
class _Chart:
    """What the steps of :func:`chart_layout` share: the points (as
    :func:`_points` gives them), the noise floor ``nf``, the axis floor that
    zero errors are drawn on, and what the drawing step leaves for the legend
    and the labels."""

    res: list
    lad: list
    nf: float | None
    floor: float
    front: list = field(default_factory=list)
    clipped: list[int] = field(default_factory=list)
    markers_xy: list = field(default_factory=list)
    floor_drawn: float | None = None
    note: Any = None
    #: font scale: the narrow chart is shown ~400 px wide, its labels >= 10 px
    fs: float = 1.0

    def y(self, e: float) -> float:
        """Where an error is drawn: errors of 0 sit on the axis floor."""
        return max(e, self.floor)


def _chart_data(scene: dict, metric: str) -> _Chart:
    """The points, the noise floor, the axis floor and the Pareto front."""
    res, lad = _points(scene, metric)
    nf = scene.get("reference", {}).get("noise_floor", {}).get(metric)
    # the y axis spans the model points and the ladder: an implementation
    # check (ΔE ~1e-5) would squeeze them into the top of the chart, so it
    # is drawn on the axis floor (▼) with its value in the title
    span = [e for _, _, e, r in res if e > 0 and r.get("kind") != "implementation"]
    span += [e for _, _, e, _ in lad if e > 0]
    if not span:
        span = [e for _, _, e, _ in res if e > 0]
    if nf and nf > 0 and (not span or nf >= min(span) / 100):
        span.append(nf)
    floor = min(span) / 3.0 if span else 1e-6
    c = _Chart(res, lad, nf, floor)
    c.front = sorted(
        [(t[0], c.y(e)) for _, t, e, r in res if r.get("pareto")]
        + [(t, c.y(e)) for _, t, e, x in lad if x.get("pareto")]
    )
    return c


def _chart_axes(c: _Chart, size: str):
    """The figure and its log–log axes, spanning every point with a margin."""
    import matplotlib.pyplot as plt
    from matplotlib import ticker

    res, lad, nf = c.res, c.lad, c.nf
    times = [t[1] for _, t, _, _ in res] + [t for _, t, _, _ in lad]
    times += [t[2] for _, t, _, _ in res]
    times = [t for t in times if t > 0] or [1e-3]
    ys = [c.y(e) for _, _, e, _ in res] + [c.y(e) for _, _, e, _ in lad]
    ys += [nf] if nf and nf > c.floor else []
    ys = ys or [1.0]

    dpi = 110
    figsize, rect, _ = CHART_SIZES[size]
    fig = plt.figure(figsize=figsize, dpi=dpi)
    ax = fig.add_axes(rect)  # legend below the axes, outside the data
    lx0, lx1 = math.log10(min(times)), math.log10(max(times))
    ly0, ly1 = math.log10(min(ys)), math.log10(max(ys))
    padx, pady = max(0.25, 0.12 * (lx1 - lx0)), max(0.25, 0.12 * (ly1 - ly0))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(10 ** (lx0 - padx), 10 ** (lx1 + padx))
    ax.set_ylim(10 ** (ly0 - pady), 10 ** (ly1 + pady))
    for axis, span in ((ax.xaxis, lx1 - lx0 + 2 * padx), (ax.yaxis, ly1 - ly0 + 2 * pady)):
        subs = (1.0, 2.0, 5.0) if span <= 3.5 else (1.0,)
        axis.set_major_locator(ticker.LogLocator(base=10, subs=subs))
        axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_locator(ticker.LogLocator(base=10, subs=np.arange(1, 10)))
        axis.set_minor_formatter(ticker.NullFormatter())
    ax.tick_params(labelsize=8 * c.fs)
    ax.grid(True, which="major", alpha=0.3)
    ax.grid(True, which="minor", alpha=0.08)
    return fig, ax


def _draw_results(ax, c: _Chart) -> None:
    """The local configurations: a marker each (▼ on the floor for error 0,
    outlined on the Pareto front) with its min–max timing bar."""
    colours = {"implementation": "tab:green", "model": "tab:blue"}
    for num, (med, tmin, tmax, _), e, r in c.res:
        kind = r.get("kind", "model")
        y = c.y(e)
        zero = e < c.floor
        if zero:
            c.clipped.append(num)
        colour = colours.get(kind, "tab:blue")
        if tmax > tmin:
            ax.errorbar(
                [med],
                [y],
                xerr=[[med - tmin], [tmax - med]],
                fmt="none",
                ecolor=colour,
                elinewidth=1.0,
                capsize=2.5,
                alpha=0.7,
                zorder=2,
            )
        ax.scatter(
            [med],
            [y],
            marker="v" if zero else ("D" if kind == "implementation" else "o"),
            s=30,
            color=colour,
            edgecolors="k" if r.get("pareto") else "none",
            linewidths=1.1,
            zorder=4,
        )
        c.markers_xy.append((med, y))


def _draw_references(ax, c: _Chart) -> None:
    """Mitsuba's spp ladder, the Pareto front and the noise floor (or a note
    that it is 0)."""
    if c.lad:
        lt = [t for _, t, _, _ in c.lad]
        le = [c.y(e) for _, _, e, _ in c.lad]
        ax.plot(lt, le, "-s", ms=4, color="tab:orange", zorder=3)
        c.markers_xy += list(zip(lt, le))
    if c.front:
        ax.step(
            [f[0] for f in c.front],
            [f[1] for f in c.front],
            where="post",
            color="k",
            lw=0.9,
            ls="--",
            zorder=1,
        )
    if c.nf and c.nf > c.floor:
        ax.axhline(c.nf, color="gray", lw=0.9, ls=":", zorder=1)
        c.floor_drawn = float(c.nf)
    else:
        c.note = ax.text(
            0.01,
            0.01,
            "reference noise floor = 0 (exact reference: delta lights only)"
            if not c.nf
            else f"reference noise floor {c.nf:.2g} (below the axis)",
            transform=ax.transAxes,
            fontsize=7 * c.fs,
            color="dimgray",
            va="bottom",
        )


def _legend_handles(c: _Chart) -> list:
    """Legend entries: only what the chart shows."""
    from matplotlib.lines import Line2D

    kinds = {r.get("kind") for *_, r in c.res}
    handles = []
    if "model" in kinds or None in kinds:
        handles.append(
            Line2D([], [], ls="none", marker="o", color="tab:blue", label="local model (# = table)")
        )
    if "implementation" in kinds:
        handles.append(
            Line2D([], [], ls="none", marker="D", color="tab:green", label="implementation check")
        )
    if c.clipped:
        handles.append(
            Line2D([], [], ls="none", marker="v", color="gray", label="below the axis (title)")
        )
    if any(t[2] > t[1] for _, t, _, _ in c.res):
        handles.append(Line2D([], [], color="gray", marker="|", label="timing min–max"))
    if c.lad:
        handles.append(
            Line2D([], [], color="tab:orange", marker="s", ms=4, label="Mitsuba direct (spp)")
        )
    if c.front:
        handles.append(Line2D([], [], color="k", ls="--", lw=0.9, label="Pareto front"))
    if c.floor_drawn is not None:
        handles.append(Line2D([], [], color="gray", ls=":", label="reference noise floor"))
    return handles


def _annotate_axes(ax, c: _Chart, scene: dict, metric: str, size: str) -> None:
    """Axis labels, the legend (below the axes) and the title."""
    handles = _legend_handles(c)
    spread = any(t[2] > t[1] for _, t, _, _ in c.res)
    sep = "\n" if size == "narrow" else "; "
    ax.set_xlabel(
        "time per frame [s], warm median" + (f"{sep}bars: min–max over runs" if spread else ""),
        fontsize=8.5 * c.fs,
    )
    ax.legend(
        handles=handles,
        fontsize=7.5 * c.fs,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.13 if size == "wide" else -0.19),
        ncol=CHART_SIZES[size][2],
        frameon=False,
    )
    ax.set_ylabel(_METRIC_LABEL.get(metric, metric) + " (log)", fontsize=8.5 * c.fs)
    w, h = scene["resolution"]
    name = scene["scene"]
    longest = 48 if size == "wide" else 24
    if len(name) > longest:  # a long path: its file name (the page's heading has it whole)
        name = "…/" + name.replace("\\", "/").rsplit("/", 1)[-1]
    title = f"{name} — speed vs accuracy ({w}×{h})"
    if size == "narrow":
        title = f"{name}\nspeed vs accuracy ({w}×{h})"
    below = [(num, e) for num, _, e, _ in c.res if num in c.clipped]
    if below:
        title += "\n▼ below the axis: " + ", ".join(
            f"#{num} {_METRIC_LABEL.get(metric, metric) if size == 'wide' else ''} {e:.2g}"
            for num, e in below[:4]
        )
    ax.set_title(title, fontsize=9.5 * c.fs)


def _label_obstacles(c: _Chart, to_px, bounds, marker_boxes, renderer) -> list:
    """Boxes (display pixels) a label must not cover: markers, the note, the
    front's steps, the ladder's segments, the timing bars, the noise floor."""
    obstacles = list(marker_boxes)
    if c.note is not None:
        e = c.note.get_window_extent(renderer)
        obstacles.append((e.x0, e.y0, e.x1, e.y1))
    if c.front:
        fx, fy = zip(*(to_px(p) for p in c.front))
        # the step path: horizontal to the next time, then vertical
        sx, sy = [fx[0]], [fy[0]]
        for i in range(1, len(fx)):
            sx += [fx[i], fx[i]]
            sy += [fy[i - 1], fy[i]]
        obstacles += _segment_boxes(sx, sy)
    if c.lad:
        lpx = [to_px((t, c.y(e))) for _, t, e, _ in c.lad]
        obstacles += _segment_boxes([p[0] for p in lpx], [p[1] for p in lpx])
    for _, (_med, tmin, tmax, _), e, _r in c.res:  # the timing bars
        if tmax > tmin:
            (x0, y0), (x1, _) = to_px((tmin, c.y(e))), to_px((tmax, c.y(e)))
            obstacles += _segment_boxes([x0, x1], [y0, y0], step=5, half=2.5)
    if c.floor_drawn is not None:
        y = to_px((1.0, c.floor_drawn))[1]
        obstacles += _segment_boxes([bounds[0], bounds[2]], [y, y], step=6)
    return obstacles


def _place_point_labels(fig, ax, c: _Chart) -> tuple[dict, list]:
    """Numbers for the local configurations, "N spp" for the ladder, placed
    clear of each other and of the drawing; (text → box, marker boxes)."""
    renderer = fig.canvas.get_renderer()  # text sizes need no full draw
    to_px = ax.transData.transform
    bbox = ax.get_window_extent(renderer)
    bounds = (bbox.x0 + 2, bbox.y0 + 2, bbox.x1 - 2, bbox.y1 - 2)
    texts, anchors = [], []
    for num, (med, *_), e, _r in c.res:
        texts.append((str(num), "black"))
        anchors.append(tuple(to_px((med, c.y(e)))))
    for spp, t, e, _x in c.lad:
        texts.append((f"{spp} spp", "tab:orange"))
        anchors.append(tuple(to_px((t, c.y(e)))))
    sizes = []
    for text, _ in texts:
        probe = ax.text(0, 0, text, fontsize=7 * c.fs, transform=None)
        ext = probe.get_window_extent(renderer)
        probe.remove()
        sizes.append((ext.width + 4, ext.height + 2))
    marker_boxes = [(x - 5, y - 5, x + 5, y + 5) for x, y in (to_px(p) for p in c.markers_xy)]
    obstacles = _label_obstacles(c, to_px, bounds, marker_boxes, renderer)
    boxes = place_labels(anchors, sizes, obstacles, bounds)
    inv = ax.transData.inverted().transform
    labels = {}
    for (text, colour), (ax_px, ay_px), b in zip(texts, anchors, boxes):
        cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
        ax.annotate(
            text,
            xy=inv((ax_px, ay_px)),
            xytext=inv((cx, cy)),
            fontsize=7 * c.fs,
            color=colour,
            ha="center",
            va="center",
            zorder=5,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85},
            arrowprops=(
                {"arrowstyle": "-", "color": "0.55", "lw": 0.6, "shrinkA": 0, "shrinkB": 2}
                if math.hypot(cx - ax_px, cy - ay_px) > 16
                else None
            ),
        )
        labels[text] = b
    return labels, marker_boxes


def chart_layout(scene: dict, metric: str = REPORT_METRIC, size: str = "wide") -> dict[str, Any]:
    """Build the speed–accuracy chart; returns the figure and its label boxes.

    ``size``: ``wide`` (a desktop page) or ``narrow`` (a phone: the same chart
    with larger text relative to its width, legend in two columns).

    Keys: ``figure`` (matplotlib), ``labels`` (text → box in display pixels),
    ``markers`` (boxes of the plotted points), ``noise_floor`` (the value, or
    None when it is 0 and only noted), ``clipped`` (numbers of the results
    whose error is 0, drawn on the axis floor as ▼).
    """
    import matplotlib

    matplotlib.use("Agg")

    c = _chart_data(scene, metric)
    c.fs = CHART_FONT_SCALE[size]
    fig, ax = _chart_axes(c, size)
    _draw_results(ax, c)
    _draw_references(ax, c)
    _annotate_axes(ax, c, scene, metric, size)
    labels, marker_boxes = _place_point_labels(fig, ax, c)
    return {
        "figure": fig,
        "labels": labels,
        "markers": marker_boxes,
        "noise_floor": c.floor_drawn,
        "clipped": c.clipped,
    }


def speed_accuracy_chart(
    scene: dict[str, Any], metric: str = REPORT_METRIC, size: str = "wide"
) -> bytes:
    """PNG bytes of :func:`chart_layout`'s chart: time (log) vs error (log),
    numbered local configurations with min–max timing bars, Mitsuba's spp
    ladder, the Pareto front and the reference noise floor."""
    import io

    import matplotlib.pyplot as plt

    layout = chart_layout(scene, metric, size)
    buf = io.BytesIO()
    layout["figure"].savefig(buf, format="png")
    plt.close(layout["figure"])
    return buf.getvalue()
